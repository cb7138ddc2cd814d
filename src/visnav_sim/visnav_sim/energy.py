"""Received beacon energy: power / range², emission pattern, lens pattern, ambient, saturation.

Public API::

    received_level(beacons, p, A, power, energy, axes) -> ReceivedEnergy(level, signal, saturated)
    ideal_power(beacons, p, A, energy, axes) -> power (N,)   # what a perfect control loop commands
    snr_factor(signal, energy) -> (N,)                       # noise inflation away from the target

Model (seed §2.4.2: a distance-squared law; amplifier saturation; ambient light; the
beacon's radiation pattern): for beacon i at ``r_i`` with unit emission axis ``a_i``
(target frame), sensor at ``p`` with attitude A (target → sensor),

    d_i      = p − r_i,  R_i = |d_i|                      (m)
    pattern  = max(0, a_i · d_i / R_i) ^ m                 (beacon emission, cos^m)
    lens     = max(0, b_x,i) ^ k                           (incidence off the boresight)
    signal_i = power_i · pattern · lens · (R_sat / R_i)²   (fraction of saturation)
    total_i  = signal_i + ambient,  saturated_i = total_i >= 1
    level_i  = min(total_i, 1)

``R_sat`` is the range at which a beacon at full power, on both axes, exactly saturates
the amplifier. Power fractions are in ``[0, 1]`` of the beacon's maximum.

Signal-to-noise (seed §2.2: keep the level near ~70 % of saturation): below the target
level the centroid noise grows as shot noise, ``sqrt(target / signal)``; at or above the
target (and below saturation) it is nominal.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from visnav_sim.errors import SensorModelError
from visnav_sim.scenario import EnergySettings

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

__all__ = ["ReceivedEnergy", "geometric_gain", "ideal_power", "received_level", "snr_factor"]


class ReceivedEnergy(NamedTuple):
    """Received energy per beacon.

    Attributes:
        level: (..., N) amplifier level, fraction of saturation, clipped to 1.
        signal: (..., N) beacon signal alone (no ambient, not clipped), fraction of saturation.
        saturated: (..., N) True where beacon signal + ambient reaches saturation.
    """

    level: FloatArray
    signal: FloatArray
    saturated: BoolArray


def geometric_gain(
    beacons: npt.ArrayLike, p: npt.ArrayLike, A: npt.ArrayLike, energy: EnergySettings,
    axes: npt.ArrayLike, *, per_beacon: bool = False,
) -> FloatArray:
    """Signal per unit power ``pattern · lens · (R_sat / R)²``, (..., N).

    Args:
        beacons: (N, 3) beacon positions, target frame, m.
        p: (..., 3) sensor position, target frame, m.
        A: (..., 3, 3) attitude matrices, target → sensor.
        energy: energy settings.
        axes: (N, 3) unit emission axes, target frame.
        per_beacon: p is (..., N, 3) and A (..., N, 3, 3), one pose per beacon (time
            multiplexing).

    Raises:
        SensorModelError: bad shapes or a beacon at the sensor.
    """
    bb = np.asarray(beacons, dtype=np.float64)
    pp = np.asarray(p, dtype=np.float64)
    AA = np.asarray(A, dtype=np.float64)
    ax = np.asarray(axes, dtype=np.float64)
    if bb.ndim != 2 or bb.shape[1] != 3 or ax.shape != bb.shape:
        raise SensorModelError(
            f"beacons and axes must be (N, 3), got {bb.shape!r} and {ax.shape!r}"
        )
    if pp.shape[-1:] != (3,) or AA.shape[-2:] != (3, 3):
        raise SensorModelError(
            f"p must be (..., 3) and A (..., 3, 3), got {pp.shape!r}, {AA.shape!r}"
        )
    if per_beacon and (
        pp.ndim < 2 or pp.shape[-2] != bb.shape[0] or AA.shape[:-2] != pp.shape[:-1]
    ):
        raise SensorModelError(
            f"per-beacon poses need p (..., N, 3), A (..., N, 3, 3), got {pp.shape!r}, {AA.shape!r}"
        )
    d = (pp if per_beacon else pp[..., None, :]) - bb  # (..., N, 3) beacon → sensor
    R = np.linalg.norm(d, axis=-1)
    if np.any(R < 1e-9):
        raise SensorModelError(f"a beacon coincides with the sensor (range {float(R.min())!r} m)")
    cos_e = np.clip(np.sum(d * ax, axis=-1) / R, 0.0, None)
    if per_beacon:
        b = -np.einsum("...ij,...j->...i", AA, d) / R[..., None]
    else:
        b = -np.einsum("...ij,...nj->...ni", AA, d) / R[..., None]  # unit LOS, sensor frame
    cos_i = np.clip(b[..., 0], 0.0, None)
    gain = cos_e**energy.emission_exponent * cos_i**energy.incidence_exponent * (
        energy.saturation_range / R
    ) ** 2
    return np.asarray(gain, dtype=np.float64)


def received_level(
    beacons: npt.ArrayLike, p: npt.ArrayLike, A: npt.ArrayLike, power: npt.ArrayLike,
    energy: EnergySettings, axes: npt.ArrayLike, *, per_beacon: bool = False,
) -> ReceivedEnergy:
    """Received level of each beacon for the given power fractions.

    Args:
        beacons: (N, 3) beacon positions, target frame, m.
        p: (..., 3) sensor position, target frame, m.
        A: (..., 3, 3) attitude, target → sensor.
        power: (..., N) emitted power, fraction of the beacon's maximum, in [0, 1].
        energy: energy settings.
        axes: (N, 3) unit emission axes, target frame.
        per_beacon: one pose per beacon, as in :func:`geometric_gain`.

    Raises:
        SensorModelError: power outside [0, 1], or bad shapes.
    """
    pw = np.asarray(power, dtype=np.float64)
    if not np.all((pw >= 0.0) & (pw <= 1.0)):
        raise SensorModelError(f"power fractions must lie in [0, 1], got {pw.tolist()!r}")
    signal = pw * geometric_gain(beacons, p, A, energy, axes, per_beacon=per_beacon)
    total = signal + energy.ambient
    return ReceivedEnergy(np.minimum(total, 1.0), signal, total >= 1.0)


def ideal_power(
    beacons: npt.ArrayLike, p: npt.ArrayLike, A: npt.ArrayLike, energy: EnergySettings,
    axes: npt.ArrayLike, *, per_beacon: bool = False,
) -> FloatArray:
    """Power fractions (..., N) that put each beacon's signal at the target level.

    Clipped to ``[min_power, 1]``; a beacon the sensor cannot see at all gets full power.
    Arguments as in :func:`geometric_gain`.
    """
    gain = geometric_gain(beacons, p, A, energy, axes, per_beacon=per_beacon)
    with np.errstate(divide="ignore"):
        want = np.where(gain > 0.0, energy.target_level / np.where(gain > 0, gain, 1.0), 1.0)
    return np.asarray(np.clip(want, energy.min_power, 1.0), dtype=np.float64)


def snr_factor(signal: npt.ArrayLike, energy: EnergySettings) -> FloatArray:
    """Centroid-noise multiplier (..., N): ``sqrt(target / signal)`` below the target, else 1."""
    s = np.asarray(signal, dtype=np.float64)
    with np.errstate(divide="ignore"):
        f = np.sqrt(energy.target_level / np.maximum(s, 1e-300))
    return np.asarray(np.maximum(f, 1.0), dtype=np.float64)
