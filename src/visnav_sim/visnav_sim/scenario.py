"""Scenarios as data: YAML files → frozen settings dataclasses.

A scenario names everything the simulated world needs: the beacons (ids, positions and
emission axes, target frame, m), the sensor (focal length, field of view, calibrated-LOS
noise model, epoch rate, time-multiplexing slot), the trajectory and attitude profile,
the IMU error model (the seed's Table 6), dropout windows, gravity, the *true* PSD
distortion and the received-energy model.

Public API::

    load_scenario(name_or_path) -> Scenario      # "approach", "hold", "flyaround",
                                                 # "waypoints", or a path to a YAML file
    scenario_from_dict(data, name) -> Scenario   # same validation, from parsed YAML
    SHIPPED_SCENARIOS                            # names of the files in visnav_sim/data/

    Scenario.beacon_ids        (N,) uint32
    Scenario.beacon_positions  (N, 3) m, target frame
    Scenario.sensor            SensorSettings (focal_length m, fov_half_angle rad,
                               epoch_rate Hz, multiplex_slot s, noise NoiseModel)
    Scenario.imu               ImuSettings (rate Hz, accel / gyro AxisErrorModel, SI units)
    Scenario.dropouts          tuple[DropoutSpec, ...]
    Scenario.gravity           (3,) m/s², target frame
    Scenario.psd               PsdSettings (true distortion and voltage-noise parameters)
    Scenario.energy            EnergySettings (received-energy model)

YAML layout (all lengths in m, times in s, rates in Hz; angles in degrees only where the
key ends in ``_deg`` or ``_deg_s``)::

    name: approach
    duration: 60.0
    frames: {target: visnav_target, sensor: visnav_sensor}
    beacons: {ids: [...], positions: [[x, y, z], ...], emission_axis: [-1, 0, 0]}
    sensor: {focal_length: 0.01, fov_half_angle_deg: 45, epoch_rate: 100,
             multiplex_slot: 0.001,
             noise: {model: constant, sigma_image: 2.0e-5}}   # or model: radial,
                                                              # coefficients: [c0, c1, c2]
    trajectory: {type: min_jerk, p0: [...], pe: [...], duration: 60}
              | {type: drift, center, velocity, amplitude, frequency, phase_deg}
              | {type: arc, center, radius, normal, start, start_angle_deg, rate_deg_s}
              | {type: spline, times, positions}
    attitude: {base: {type: look_at, point: centroid | [x, y, z], up: [0, 0, 1]}
                     | {type: none},
               perturbation: {type: sine_euler, roll_deg, pitch_deg, yaw_deg, duration}
                           | {type: euler_spline, times, yaw_pitch_roll_deg: [[...], ...]}
                           | {type: none}}
    imu: {rate, accel: {white_sigma, bias_amplitude, bias_frequency, bias_phase_deg,
                        bias_walk_sigma},
                gyro: {white_sigma_deg_s, bias_amplitude_deg_s, bias_frequency,
                       bias_phase_deg, bias_walk_sigma_deg_s}}
    dropouts: [{range: 37.0, duration: 1.0, visible: [1, 3]},
               {time: 20.0, duration: 1.0, visible: []}]
    gravity: [0, 0, 0]
    psd: {full_scale, offset, fisheye, radial, gain, cross_coupling,
          ripples: [{axis: y, amplitude, wavenumber: [ky, kz], phase,
                     centre: [cy, cz], width}], sigma_center, sigma_edge_ratio}
    energy: {saturation_range, emission_exponent, incidence_exponent, ambient,
             target_level, detect_threshold, min_power, terminal_full_scale}

Unknown keys are refused, so a typo never silently falls back to a default.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml

from visnav_sim.errors import ScenarioError

FloatArray = npt.NDArray[np.float64]

SHIPPED_SCENARIOS: tuple[str, ...] = ("approach", "hold", "flyaround", "waypoints")


@dataclass(frozen=True, eq=False)
class NoiseModel:
    """Calibrated-LOS noise model.

    Attributes:
        model: ``"constant"`` (``sigma_image`` everywhere) or ``"radial"`` (seed eq. 3.27,
            ``sigma(r) = c0 + c1 r + c2 r²`` with r the radial image distance in m).
        sigma_image: image-plane 1-sigma per axis for ``"constant"``, m.
        coefficients: ``(c0, c1, c2)`` of eq. 3.27 for ``"radial"`` (m, 1, 1/m).
    """

    model: str
    sigma_image: float
    coefficients: tuple[float, float, float]

    def sigma_image_at(self, r: FloatArray) -> FloatArray:
        """Image-plane 1-sigma (m) at radial image distances ``r`` (m), any shape."""
        r = np.asarray(r, dtype=np.float64)
        if self.model == "constant":
            return np.full(r.shape, self.sigma_image)
        c0, c1, c2 = self.coefficients
        return c0 + c1 * r + c2 * r * r


@dataclass(frozen=True, eq=False)
class SensorSettings:
    """VisNav sensor geometry and timing.

    Attributes:
        focal_length: effective focal length f, m.
        fov_half_angle: half-angle of the field-of-view cone about +x, rad.
        epoch_rate: measurement epochs per second, Hz.
        multiplex_slot: time each beacon is lit (seed §2.3), s.
        noise: calibrated-LOS noise model.
    """

    focal_length: float
    fov_half_angle: float
    epoch_rate: float
    multiplex_slot: float
    noise: NoiseModel


@dataclass(frozen=True, eq=False)
class MinJerkTrajectory:
    """``p(t) = p0 + (pe − p0) s(τ)``, ``τ = clip(t / duration, 0, 1)``, SPEC §7."""

    p0: FloatArray
    pe: FloatArray
    duration: float


@dataclass(frozen=True, eq=False)
class DriftTrajectory:
    """``p(t) = center + velocity t + amplitude ⊙ sin(frequency t + phase)`` (per axis).

    Units: m, m/s, m, rad/s, rad; all (3,) in the target frame.
    """

    center: FloatArray
    velocity: FloatArray
    amplitude: FloatArray
    frequency: FloatArray
    phase: FloatArray


@dataclass(frozen=True, eq=False)
class ArcTrajectory:
    """Circular arc ``p = center + radius (cos θ u + sin θ (n × u))``, ``θ = θ0 + rate t``.

    Attributes:
        center: arc centre (3,), m, target frame.
        radius: m.
        normal: unit normal n of the arc plane (3,).
        start: unit direction u ⊥ n at θ = 0 (3,).
        start_angle: θ0, rad.
        rate: dθ/dt, rad/s.
    """

    center: FloatArray
    radius: float
    normal: FloatArray
    start: FloatArray
    start_angle: float
    rate: float


@dataclass(frozen=True, eq=False)
class SplineTrajectory:
    """Timed waypoints (K,) s and (K, 3) m joined by a clamped cubic spline (C², v = 0 at ends)."""

    times: FloatArray
    positions: FloatArray


Trajectory = MinJerkTrajectory | DriftTrajectory | ArcTrajectory | SplineTrajectory


@dataclass(frozen=True, eq=False)
class LookAtBase:
    """Boresight toward ``point`` (3,) m, sensor y = normalize(up × x), z = x × y (SPEC §7)."""

    point: FloatArray
    up: FloatArray


@dataclass(frozen=True, eq=False)
class NoBase:
    """No base attitude: the perturbation alone is the attitude A."""


@dataclass(frozen=True, eq=False)
class SineEulerPerturbation:
    """3-2-1 Euler perturbation (roll, pitch, yaw, rad) scaled by ``sin(π t / duration)``."""

    roll: float
    pitch: float
    yaw: float
    duration: float


@dataclass(frozen=True, eq=False)
class EulerSplinePerturbation:
    """3-2-1 Euler angles (K, 3) rad as (yaw, pitch, roll) at times (K,) s, clamped cubic spline."""

    times: FloatArray
    yaw_pitch_roll: FloatArray


@dataclass(frozen=True, eq=False)
class NoPerturbation:
    """No perturbation: the attitude is the base attitude."""


AttitudeBase = LookAtBase | NoBase
Perturbation = SineEulerPerturbation | EulerSplinePerturbation | NoPerturbation


@dataclass(frozen=True, eq=False)
class AttitudeProfile:
    """``A(t) = P(t) L(t)``: the perturbation P rotates about the base sensor axes."""

    base: AttitudeBase
    perturbation: Perturbation


@dataclass(frozen=True, eq=False)
class AxisErrorModel:
    """Error model of one triad (accelerometer or gyro), SI units, each (3,).

    Attributes:
        white_sigma: per-sample white-noise 1-sigma (m/s² or rad/s).
        bias_amplitude: amplitude of the sinusoidal bias (m/s² or rad/s).
        bias_frequency: its angular frequency, rad/s (Table 6: 1/100, 1/200).
        bias_phase: its phase, rad (``cos`` is ``sin`` with phase π/2).
        bias_walk_sigma: bias random-walk density (units/√s).
    """

    white_sigma: FloatArray
    bias_amplitude: FloatArray
    bias_frequency: FloatArray
    bias_phase: FloatArray
    bias_walk_sigma: FloatArray

    def bias_shape(self, t: FloatArray) -> FloatArray:
        """Deterministic sinusoidal bias at times ``t`` (T,) s → (T, 3)."""
        t = np.asarray(t, dtype=np.float64).reshape(-1, 1)
        return np.asarray(
            self.bias_amplitude * np.sin(self.bias_frequency * t + self.bias_phase),
            dtype=np.float64,
        )


@dataclass(frozen=True, eq=False)
class ImuSettings:
    """IMU sampling rate (Hz, 1..1000) and the accelerometer / gyro error models."""

    rate: float
    accel: AxisErrorModel
    gyro: AxisErrorModel


@dataclass(frozen=True, eq=False)
class DropoutSpec:
    """A window in which only ``visible_ids`` may be measured.

    Exactly one of ``time`` (window centre, s) or ``range`` (centre at the first time
    the range to the beacon centroid falls to this value, m) is set.
    """

    visible_ids: tuple[int, ...]
    duration: float
    time: float | None
    range: float | None


@dataclass(frozen=True, eq=False)
class Ripple:
    """One term of the PSD fine structure: ``amplitude E(u) sin(ky u_y + kz u_z + phase)``.

    ``E = 1`` over the whole field when ``width`` is ``None``; otherwise the term is
    localized by the Gaussian envelope ``E(u) = exp(−|u − centre|² / (2 width²))``
    (wavenumber (0, 0) and phase π/2 make it a plain Gaussian bump).

    Attributes:
        axis: 0 for v_y, 1 for v_z.
        amplitude: normalized-voltage amplitude.
        wavenumber: (ky, kz), rad per unit normalized voltage.
        phase: rad.
        centre: (c_y, c_z) of the envelope, normalized voltage.
        width: envelope 1-sigma, normalized voltage, > 0; ``None`` for no envelope.
    """

    axis: int
    amplitude: float
    wavenumber: tuple[float, float]
    phase: float
    centre: tuple[float, float] = (0.0, 0.0)
    width: float | None = None


@dataclass(frozen=True, eq=False)
class PsdSettings:
    """Parameters of the *true* PSD distortion (the calibration issue fits models to it).

    Attributes:
        full_scale: ideal normalized voltage at the field-of-view edge (seed: ±0.7).
        offset: optical centre in voltage space (V_yo, V_zo) (seed: 0.0004, 0.0517).
        fisheye: lens blend, 0 = pinhole ``f tan θ`` … 1 = equidistant ``f θ``.
        radial: (k1, k2) PSD non-linearity ``u (1 + k1 ρ² + k2 ρ⁴)``, ρ = |u| / full_scale.
        gain: (g_y, g_z) axis gains.
        cross_coupling: (c_yz, c_zy) off-diagonal terms of the axis mixing matrix.
        ripples: fine structure a global polynomial cannot capture: sinusoids over the
            whole field, or localized by a Gaussian envelope (central defects).
        sigma_center: voltage-noise 1-sigma at the optical centre (normalized voltage).
        sigma_edge_ratio: sigma at the field-of-view edge / sigma at the centre (seed: ~3).
    """

    full_scale: float
    offset: tuple[float, float]
    fisheye: float
    radial: tuple[float, float]
    gain: tuple[float, float]
    cross_coupling: tuple[float, float]
    ripples: tuple[Ripple, ...]
    sigma_center: float
    sigma_edge_ratio: float


@dataclass(frozen=True, eq=False)
class EnergySettings:
    """Received-energy model (seed §2.4.2).

    Attributes:
        saturation_range: range (m) at which a beacon at full power, on its emission axis
            and on the boresight, exactly saturates the amplifier.
        emission_exponent: beacon pattern ``cos^m`` of the angle off its emission axis.
        incidence_exponent: lens pattern ``cos^k`` of the angle off the boresight.
        ambient: ambient light reaching the amplifier, fraction of saturation.
        target_level: received level the beacon power control aims at (seed: ~0.7).
        detect_threshold: minimum beacon signal (fraction of saturation) to be centroided.
        min_power: smallest commandable power fraction.
        terminal_full_scale: sum of a terminal pair's voltages at saturation, V.
    """

    saturation_range: float
    emission_exponent: float
    incidence_exponent: float
    ambient: float
    target_level: float
    detect_threshold: float
    min_power: float
    terminal_full_scale: float


@dataclass(frozen=True, eq=False)
class Scenario:
    """A complete simulated world (see the module docstring for the YAML layout).

    Attributes:
        name: scenario name.
        duration: length of the run, s (epochs at ``k / epoch_rate`` for k = 0..K).
        target_frame: target frame id.
        sensor_frame: sensor frame id.
        beacon_ids: (N,) uint32.
        beacon_positions: (N, 3) m, target frame.
        beacon_axes: (N, 3) unit emission axes, target frame.
        sensor: sensor settings.
        trajectory: position profile.
        attitude: attitude profile.
        imu: IMU settings.
        dropouts: dropout windows.
        gravity: (3,) m/s², target frame.
        psd: true PSD distortion.
        energy: received-energy model.
    """

    name: str
    duration: float
    target_frame: str
    sensor_frame: str
    beacon_ids: npt.NDArray[np.uint32]
    beacon_positions: FloatArray
    beacon_axes: FloatArray
    sensor: SensorSettings
    trajectory: Trajectory
    attitude: AttitudeProfile
    imu: ImuSettings
    dropouts: tuple[DropoutSpec, ...]
    gravity: FloatArray
    psd: PsdSettings
    energy: EnergySettings

    @property
    def beacon_centroid(self) -> FloatArray:
        """Mean beacon position (3,), m, target frame."""
        return np.asarray(self.beacon_positions.mean(axis=0), dtype=np.float64)

    @property
    def n_epochs(self) -> int:
        """Number of epochs: ``round(duration · epoch_rate) + 1``."""
        return round(self.duration * self.sensor.epoch_rate) + 1

    def with_duration(self, duration: float) -> Scenario:
        """Return a copy whose run is ``duration`` s long (0 < duration).

        Raises:
            ScenarioError: ``duration`` is not a positive finite number.
        """
        if not (math.isfinite(duration) and duration > 0.0):
            raise ScenarioError(f"duration must be positive and finite, got {duration!r}")
        return dataclasses.replace(self, duration=float(duration))


# ----------------------------------------------------------------------------- parsing


class _Section:
    """A YAML mapping whose keys are consumed one by one; leftovers are an error."""

    def __init__(self, data: Any, where: str) -> None:
        if not isinstance(data, dict):
            raise ScenarioError(f"{where}: expected a mapping, got {data!r}")
        self.data: dict[str, Any] = dict(data)
        self.where = where

    def take(self, key: str, default: Any = ...) -> Any:
        if key in self.data:
            return self.data.pop(key)
        if default is ...:
            raise ScenarioError(f"{self.where}: missing key {key!r}")
        return default

    def section(self, key: str, default: Any = ...) -> _Section:
        return _Section(self.take(key, default), f"{self.where}.{key}")

    def number(self, key: str, default: Any = ..., *, positive: bool = False) -> float:
        value = self.take(key, default)
        return _number(value, f"{self.where}.{key}", positive=positive)

    def vector(self, key: str, n: int, default: Any = ...) -> FloatArray:
        return _vector(self.take(key, default), n, f"{self.where}.{key}")

    def done(self) -> None:
        if self.data:
            raise ScenarioError(f"{self.where}: unknown key(s) {sorted(self.data)!r}")


def _number(value: Any, where: str, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ScenarioError(f"{where}: expected a number, got {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise ScenarioError(f"{where}: expected a finite number, got {value!r}")
    if positive and out <= 0.0:
        raise ScenarioError(f"{where}: must be > 0, got {value!r}")
    return out


def _vector(value: Any, n: int, where: str) -> FloatArray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ScenarioError(f"{where}: expected {n} numbers, got {value!r}") from err
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ScenarioError(f"{where}: expected {n} finite numbers, got {value!r}")
    return arr


def _matrix(value: Any, cols: int, where: str) -> FloatArray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ScenarioError(f"{where}: expected rows of {cols} numbers, got {value!r}") from err
    if arr.ndim != 2 or arr.shape[1] != cols or arr.shape[0] == 0 or not np.all(np.isfinite(arr)):
        raise ScenarioError(f"{where}: expected rows of {cols} finite numbers, got {value!r}")
    return arr


def _unit(vec: FloatArray, where: str) -> FloatArray:
    norm = float(np.linalg.norm(vec))
    if norm < 1e-12:
        raise ScenarioError(f"{where}: must be a nonzero vector, got {vec.tolist()!r}")
    return np.asarray(vec / norm, dtype=np.float64)


def _times(value: Any, where: str) -> FloatArray:
    if not isinstance(value, list):
        raise ScenarioError(f"{where}: expected a list of times, got {value!r}")
    arr = _vector(value, len(value), where)
    if arr.size < 2 or np.any(np.diff(arr) <= 0.0):
        raise ScenarioError(f"{where}: need >= 2 strictly increasing times, got {value!r}")
    return arr


def _parse_noise(sec: _Section) -> NoiseModel:
    model = sec.take("model")
    if model == "constant":
        noise = NoiseModel("constant", sec.number("sigma_image", positive=True), (0.0, 0.0, 0.0))
    elif model == "radial":
        c = sec.vector("coefficients", 3)
        if c[0] <= 0.0 or np.any(c < 0.0):
            raise ScenarioError(
                f"{sec.where}.coefficients: need c0 > 0 and c1, c2 >= 0, got {c.tolist()!r}"
            )
        noise = NoiseModel("radial", float(c[0]), (float(c[0]), float(c[1]), float(c[2])))
    else:
        raise ScenarioError(f"{sec.where}.model: expected 'constant' or 'radial', got {model!r}")
    sec.done()
    return noise


def _parse_sensor(sec: _Section, n_beacons: int) -> SensorSettings:
    f = sec.number("focal_length", positive=True)
    fov_deg = sec.number("fov_half_angle_deg", positive=True)
    if fov_deg >= 90.0:
        raise ScenarioError(f"{sec.where}.fov_half_angle_deg: must be < 90, got {fov_deg!r}")
    rate = sec.number("epoch_rate", positive=True)
    slot = sec.number("multiplex_slot", positive=True)
    if slot * n_beacons > 1.0 / rate + 1e-12:
        raise ScenarioError(
            f"{sec.where}.multiplex_slot: {n_beacons} beacons x {slot!r} s do not fit in "
            f"an epoch of {1.0 / rate!r} s"
        )
    noise = _parse_noise(sec.section("noise"))
    sec.done()
    return SensorSettings(f, math.radians(fov_deg), rate, slot, noise)


def _parse_trajectory(sec: _Section) -> Trajectory:
    kind = sec.take("type")
    traj: Trajectory
    if kind == "min_jerk":
        traj = MinJerkTrajectory(
            sec.vector("p0", 3), sec.vector("pe", 3), sec.number("duration", positive=True)
        )
    elif kind == "drift":
        traj = DriftTrajectory(
            sec.vector("center", 3),
            sec.vector("velocity", 3, [0.0, 0.0, 0.0]),
            sec.vector("amplitude", 3, [0.0, 0.0, 0.0]),
            sec.vector("frequency", 3, [0.0, 0.0, 0.0]),
            np.radians(sec.vector("phase_deg", 3, [0.0, 0.0, 0.0])),
        )
    elif kind == "arc":
        normal = _unit(sec.vector("normal", 3), f"{sec.where}.normal")
        start = sec.vector("start", 3)
        start = _unit(start - normal * float(start @ normal), f"{sec.where}.start (⊥ normal)")
        traj = ArcTrajectory(
            sec.vector("center", 3),
            sec.number("radius", positive=True),
            normal,
            start,
            math.radians(sec.number("start_angle_deg", 0.0)),
            math.radians(sec.number("rate_deg_s")),
        )
    elif kind == "spline":
        times = _times(sec.take("times"), f"{sec.where}.times")
        positions = _matrix(sec.take("positions"), 3, f"{sec.where}.positions")
        if positions.shape[0] != times.size:
            raise ScenarioError(
                f"{sec.where}: {positions.shape[0]!r} positions for {times.size!r} times"
            )
        traj = SplineTrajectory(times, positions)
    else:
        raise ScenarioError(
            f"{sec.where}.type: expected min_jerk, drift, arc or spline, got {kind!r}"
        )
    sec.done()
    return traj


def _parse_attitude(sec: _Section, centroid: FloatArray) -> AttitudeProfile:
    bsec = sec.section("base", {"type": "none"})
    bkind = bsec.take("type")
    base: AttitudeBase
    if bkind == "look_at":
        point_raw = bsec.take("point", "centroid")
        point = centroid.copy() if point_raw == "centroid" else _vector(
            point_raw, 3, f"{bsec.where}.point"
        )
        base = LookAtBase(point, _unit(bsec.vector("up", 3, [0.0, 0.0, 1.0]), bsec.where))
    elif bkind == "none":
        base = NoBase()
    else:
        raise ScenarioError(f"{bsec.where}.type: expected look_at or none, got {bkind!r}")
    bsec.done()
    psec = sec.section("perturbation", {"type": "none"})
    pkind = psec.take("type")
    pert: Perturbation
    if pkind == "sine_euler":
        pert = SineEulerPerturbation(
            math.radians(psec.number("roll_deg")),
            math.radians(psec.number("pitch_deg")),
            math.radians(psec.number("yaw_deg")),
            psec.number("duration", positive=True),
        )
    elif pkind == "euler_spline":
        times = _times(psec.take("times"), f"{psec.where}.times")
        ypr = _matrix(psec.take("yaw_pitch_roll_deg"), 3, f"{psec.where}.yaw_pitch_roll_deg")
        if ypr.shape[0] != times.size:
            raise ScenarioError(
                f"{psec.where}: {ypr.shape[0]!r} attitudes for {times.size!r} times"
            )
        pert = EulerSplinePerturbation(times, np.radians(ypr))
    elif pkind == "none":
        pert = NoPerturbation()
    else:
        raise ScenarioError(
            f"{psec.where}.type: expected sine_euler, euler_spline or none, got {pkind!r}"
        )
    psec.done()
    sec.done()
    return AttitudeProfile(base, pert)


def _parse_axis(sec: _Section, gyro: bool) -> AxisErrorModel:
    scale = math.pi / 180.0 if gyro else 1.0
    suffix = "_deg_s" if gyro else ""
    zero = [0.0, 0.0, 0.0]
    white = sec.vector("white_sigma" + suffix, 3) * scale
    model = AxisErrorModel(
        white_sigma=white,
        bias_amplitude=sec.vector("bias_amplitude" + suffix, 3, zero) * scale,
        bias_frequency=sec.vector("bias_frequency", 3, zero),
        bias_phase=np.radians(sec.vector("bias_phase_deg", 3, zero)),
        bias_walk_sigma=sec.vector("bias_walk_sigma" + suffix, 3, zero) * scale,
    )
    if np.any(model.white_sigma < 0.0) or np.any(model.bias_walk_sigma < 0.0):
        raise ScenarioError(f"{sec.where}: noise sigmas must be >= 0, got {white.tolist()!r}")
    sec.done()
    return model


def _parse_imu(sec: _Section) -> ImuSettings:
    rate = sec.number("rate", 100.0, positive=True)
    if rate > 1000.0:
        raise ScenarioError(f"{sec.where}.rate: at most 1000 Hz, got {rate!r}")
    imu = ImuSettings(
        rate, _parse_axis(sec.section("accel"), False), _parse_axis(sec.section("gyro"), True)
    )
    sec.done()
    return imu


def _parse_dropouts(value: Any, ids: npt.NDArray[np.uint32]) -> tuple[DropoutSpec, ...]:
    if not isinstance(value, list):
        raise ScenarioError(f"dropouts: expected a list, got {value!r}")
    out = []
    for k, item in enumerate(value):
        sec = _Section(item, f"dropouts[{k}]")
        visible_raw = sec.take("visible")
        if not isinstance(visible_raw, list) or not all(
            isinstance(v, int) and not isinstance(v, bool) for v in visible_raw
        ):
            raise ScenarioError(f"{sec.where}.visible: expected a list of ids, got {visible_raw!r}")
        unknown = sorted(set(visible_raw) - {int(i) for i in ids})
        if unknown:
            raise ScenarioError(f"{sec.where}.visible: unknown beacon id(s) {unknown!r}")
        duration = sec.number("duration", positive=True)
        time = sec.take("time", None)
        rng = sec.take("range", None)
        if (time is None) == (rng is None):
            raise ScenarioError(f"{sec.where}: give exactly one of 'time' or 'range', got {item!r}")
        out.append(
            DropoutSpec(
                tuple(int(v) for v in visible_raw),
                duration,
                None if time is None else _number(time, f"{sec.where}.time"),
                None if rng is None else _number(rng, f"{sec.where}.range", positive=True),
            )
        )
        sec.done()
    return tuple(out)


def _pair(sec: _Section, key: str, default: Any = ...) -> tuple[float, float]:
    v = sec.vector(key, 2, default)
    return float(v[0]), float(v[1])


def _parse_psd(sec: _Section) -> PsdSettings:
    ripples = []
    raw = sec.take("ripples", [])
    if not isinstance(raw, list):
        raise ScenarioError(f"{sec.where}.ripples: expected a list, got {raw!r}")
    for k, item in enumerate(raw):
        rs = _Section(item, f"{sec.where}.ripples[{k}]")
        axis = rs.take("axis")
        if axis not in ("y", "z"):
            raise ScenarioError(f"{rs.where}.axis: expected 'y' or 'z', got {axis!r}")
        width = rs.take("width", None)
        ripples.append(
            Ripple(0 if axis == "y" else 1, rs.number("amplitude"),
                   _pair(rs, "wavenumber", [0.0, 0.0]), rs.number("phase", 0.0),
                   _pair(rs, "centre", [0.0, 0.0]),
                   None if width is None else _number(width, f"{rs.where}.width",
                                                      positive=True))
        )
        rs.done()
    fisheye = sec.number("fisheye", 0.0)
    if not 0.0 <= fisheye <= 1.0:
        raise ScenarioError(f"{sec.where}.fisheye: must be in [0, 1], got {fisheye!r}")
    psd = PsdSettings(
        full_scale=sec.number("full_scale", 0.7, positive=True),
        offset=_pair(sec, "offset", [0.0, 0.0]),
        fisheye=fisheye,
        radial=_pair(sec, "radial", [0.0, 0.0]),
        gain=_pair(sec, "gain", [1.0, 1.0]),
        cross_coupling=_pair(sec, "cross_coupling", [0.0, 0.0]),
        ripples=tuple(ripples),
        sigma_center=sec.number("sigma_center", positive=True),
        sigma_edge_ratio=sec.number("sigma_edge_ratio", 3.0, positive=True),
    )
    sec.done()
    return psd


def _parse_energy(sec: _Section) -> EnergySettings:
    energy = EnergySettings(
        saturation_range=sec.number("saturation_range", positive=True),
        emission_exponent=sec.number("emission_exponent", 1.0),
        incidence_exponent=sec.number("incidence_exponent", 1.0),
        ambient=sec.number("ambient", 0.0),
        target_level=sec.number("target_level", 0.7, positive=True),
        detect_threshold=sec.number("detect_threshold", 0.01, positive=True),
        min_power=sec.number("min_power", 1e-4, positive=True),
        terminal_full_scale=sec.number("terminal_full_scale", 10.0, positive=True),
    )
    if not 0.0 <= energy.ambient < energy.target_level < 1.0:
        raise ScenarioError(
            f"{sec.where}: need 0 <= ambient < target_level < 1, got "
            f"{energy.ambient!r}, {energy.target_level!r}"
        )
    if energy.min_power > 1.0 or energy.emission_exponent < 0 or energy.incidence_exponent < 0:
        raise ScenarioError(f"{sec.where}: min_power must be <= 1 and exponents >= 0")
    sec.done()
    return energy


def scenario_from_dict(data: Any, name: str = "scenario") -> Scenario:
    """Validate parsed YAML ``data`` and build a :class:`Scenario`.

    Args:
        data: the mapping read from a scenario file.
        name: fallback name when ``data`` has no ``name`` key.

    Raises:
        ScenarioError: a key is missing, unknown, or holds an invalid value.
    """
    top = _Section(data, "scenario")
    sname = str(top.take("name", name))
    duration = top.number("duration", positive=True)
    frames = top.section("frames", {})
    target_frame = str(frames.take("target", "visnav_target"))
    sensor_frame = str(frames.take("sensor", "visnav_sensor"))
    frames.done()

    bsec = top.section("beacons")
    ids_raw = bsec.take("ids")
    if not isinstance(ids_raw, list) or not ids_raw or not all(
        isinstance(i, int) and not isinstance(i, bool) and 0 <= i < 2**32 for i in ids_raw
    ):
        raise ScenarioError(f"beacons.ids: expected a list of uint32 ids, got {ids_raw!r}")
    if len(set(ids_raw)) != len(ids_raw):
        raise ScenarioError(f"beacons.ids: ids must be unique, got {ids_raw!r}")
    ids = np.asarray(ids_raw, dtype=np.uint32)
    positions = _matrix(bsec.take("positions"), 3, "beacons.positions")
    if positions.shape[0] != ids.size:
        raise ScenarioError(
            f"beacons: {positions.shape[0]!r} positions for {ids.size!r} ids"
        )
    axis_raw = bsec.take("emission_axis", [-1.0, 0.0, 0.0])
    axes_arr = np.asarray(axis_raw, dtype=np.float64)
    if axes_arr.shape == (3,):
        axes_arr = np.tile(axes_arr, (ids.size, 1))
    axes = _matrix(axes_arr.tolist(), 3, "beacons.emission_axis")
    if axes.shape[0] != ids.size:
        raise ScenarioError(f"beacons.emission_axis: one axis or one per beacon, got {axis_raw!r}")
    norms = np.linalg.norm(axes, axis=1, keepdims=True)
    if np.any(norms < 1e-12):
        raise ScenarioError(f"beacons.emission_axis: zero vector in {axis_raw!r}")
    axes = axes / norms
    bsec.done()

    sensor = _parse_sensor(top.section("sensor"), ids.size)
    trajectory = _parse_trajectory(top.section("trajectory"))
    attitude = _parse_attitude(top.section("attitude"), positions.mean(axis=0))
    imu = _parse_imu(top.section("imu"))
    dropouts = _parse_dropouts(top.take("dropouts", []), ids)
    gravity = top.vector("gravity", 3, [0.0, 0.0, 0.0])
    psd = _parse_psd(top.section("psd"))
    energy = _parse_energy(top.section("energy"))
    top.done()
    return Scenario(
        name=sname,
        duration=duration,
        target_frame=target_frame,
        sensor_frame=sensor_frame,
        beacon_ids=ids,
        beacon_positions=positions,
        beacon_axes=axes,
        sensor=sensor,
        trajectory=trajectory,
        attitude=attitude,
        imu=imu,
        dropouts=dropouts,
        gravity=gravity,
        psd=psd,
        energy=energy,
    )


def read_scenario_yaml(
    name_or_path: str | Path, shipped: Sequence[str], what: str = "scenario"
) -> tuple[Any, str]:
    """The parsed YAML of a shipped scenario file (by name) or of a file (by path).

    Args:
        name_or_path: one of ``shipped`` (a file ``visnav_sim/data/<name>.yaml``), or a
            path to a YAML file.
        shipped: the shipped names; what: the kind named in errors.

    Returns:
        ``(data, name)``: the YAML document and the scenario's name (the file's stem).

    Raises:
        ScenarioError: unknown name, unreadable file or bad YAML.
    """
    text: str
    name = str(name_or_path)
    if isinstance(name_or_path, str) and name_or_path in shipped:
        text = (resources.files("visnav_sim") / "data" / f"{name_or_path}.yaml").read_text()
    else:
        path = Path(name_or_path)
        if not path.is_file():
            raise ScenarioError(
                f"unknown {what} {name!r}: not one of {list(shipped)!r} and not a file"
            )
        try:
            text = path.read_text()
        except OSError as err:
            raise ScenarioError(f"cannot read {what} file {name!r}: {err}") from err
        name = path.stem
    try:
        return yaml.safe_load(text), name
    except yaml.YAMLError as err:
        raise ScenarioError(f"{what} {name!r} is not valid YAML: {err}") from err


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a shipped scenario by name or a scenario YAML file by path.

    Args:
        name_or_path: one of :data:`SHIPPED_SCENARIOS`, or a path to a ``.yaml`` file.

    Raises:
        ScenarioError: unknown name, unreadable file, bad YAML or invalid content.
    """
    data, name = read_scenario_yaml(name_or_path, SHIPPED_SCENARIOS)
    return scenario_from_dict(data, name)
