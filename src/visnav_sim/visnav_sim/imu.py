"""IMU model (seed eq. 5.20, Table 6; SPEC §7), vectorized over samples.

Public API::

    ImuSample(t_ns, accel (3,), gyro (3,))
    ImuBatch(t (M,), accel (M, 3), gyro (M, 3), accel_bias (M, 3), gyro_bias (M, 3),
             t_ns (M,) int64)
    period_ns(rate) -> int                           # 10⁹ / rate, exact or refused
    imu_times(rate, duration) -> (M,) s              # j / rate, j = 0..round(duration·rate)
    imu_times_ns(rate, duration) -> (M,) int64 ns    # j · period_ns(rate), same j
    simulate_imu(imu, truth, gravity, rng_accel, rng_gyro, t_ns=None) -> ImuBatch

Time: a sample is stamped in integer nanoseconds (``t_ns``, ROS time: the run's start
plus ``j · period_ns``, no float accumulation); ``truth.t`` and the bias model use float
seconds since the start of the run, ``(j · period_ns) / 10⁹`` (the correctly rounded
``j / rate`` when the period is a whole number of ns).

Measurement model, sensor frame (the body frame), A the attitude (target → sensor):

    f̃ = A (a − g) + b_a(t) + η_a          specific force, m/s²
    ω̃ = ω + b_ω(t) + η_ω                  angular rate, rad/s
    b(t) = amp ⊙ sin(freq t + phase) + w(t)   sinusoidal bias (Table 6) + random walk
    w(t_{j+1}) = w(t_j) + σ_w sqrt(Δt) n_j,  w(0) = 0

``a`` and ``g`` are in the target frame (g = 0 in space; a ground robot sets
(0, 0, −9.80665) and its accelerometer then reads +9.80665 up). ``η`` is white with the
per-sample 1-sigma of the scenario (Table 6 gives standard deviations per sample).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from visnav_sim.errors import SensorModelError
from visnav_sim.scenario import AxisErrorModel, ImuSettings
from visnav_sim.trajectory import TruthState

FloatArray = npt.NDArray[np.float64]

IntArray = npt.NDArray[np.int64]

__all__ = ["ImuBatch", "ImuSample", "imu_times", "imu_times_ns", "period_ns", "simulate_imu"]


class ImuSample(NamedTuple):
    """IMU sample: stamp (int ns, ROS time), specific force (3,) m/s², rate (3,) rad/s.

    Vectors are in the sensor frame.
    """

    t_ns: int
    accel: FloatArray
    gyro: FloatArray


class ImuBatch(NamedTuple):
    """M IMU samples with the true biases that went into them (sensor frame, SI units).

    ``t`` is s since the start of the run; ``t_ns`` the samples' ROS stamps, int ns.
    """

    t: FloatArray
    accel: FloatArray
    gyro: FloatArray
    accel_bias: FloatArray
    gyro_bias: FloatArray
    t_ns: IntArray

    def sample(self, j: int) -> ImuSample:
        """The j-th sample as an :class:`ImuSample`."""
        return ImuSample(int(self.t_ns[j]), self.accel[j].copy(), self.gyro[j].copy())


def period_ns(rate: float) -> int:
    """The period of ``rate`` (Hz) in whole nanoseconds.

    Raises:
        SensorModelError: rate not positive, or 10⁹ / rate not a whole number of ns
            (stamps ``k · period`` would drift from ``k / rate``).
    """
    if not (math.isfinite(rate) and rate > 0.0):
        raise SensorModelError(f"rate must be a finite number > 0 Hz, got {rate!r}")
    period = round(1e9 / rate)
    if period < 1 or abs(period * rate - 1e9) > 1e-6 * 1e9 / period:
        raise SensorModelError(
            f"rate {rate!r} Hz has no whole-nanosecond period (1e9 / rate = {1e9 / rate!r})"
        )
    return int(period)


def imu_times(rate: float, duration: float) -> FloatArray:
    """Sample times ``j / rate`` for j = 0..round(duration · rate), s.

    Raises:
        SensorModelError: rate or duration not positive.
    """
    if not (rate > 0.0 and duration >= 0.0):
        raise SensorModelError(f"need rate > 0 and duration >= 0, got {rate!r}, {duration!r}")
    n = round(duration * rate)
    return np.arange(n + 1, dtype=np.float64) / rate


def imu_times_ns(rate: float, duration: float, start_time_ns: int = 0) -> IntArray:
    """Sample stamps ``start_time_ns + j · period_ns(rate)``, j as :func:`imu_times`, int ns.

    Raises:
        SensorModelError: bad rate or duration (see :func:`imu_times`, :func:`period_ns`).
    """
    n = imu_times(rate, duration).size
    return start_time_ns + np.arange(n, dtype=np.int64) * period_ns(rate)


def _bias(model: AxisErrorModel, t: FloatArray, rng: np.random.Generator) -> FloatArray:
    shape = model.bias_shape(t)
    dt = np.diff(t, prepend=t[:1])
    steps = rng.standard_normal((t.size, 3)) * model.bias_walk_sigma * np.sqrt(dt)[:, None]
    return shape + np.cumsum(steps, axis=0)


def simulate_imu(
    imu: ImuSettings,
    truth: TruthState,
    gravity: npt.ArrayLike,
    rng_accel: np.random.Generator,
    rng_gyro: np.random.Generator,
    t_ns: npt.ArrayLike | None = None,
) -> ImuBatch:
    """Simulate IMU samples at the times of ``truth``.

    Args:
        imu: IMU error models.
        truth: true state at the sample times (M samples).
        gravity: (3,) gravitational acceleration, target frame, m/s².
        rng_accel: generator of the accelerometer's noise (white, then bias walk).
        rng_gyro: generator of the gyro's noise (white, then bias walk).
        t_ns: (M,) ROS stamps of the samples, int ns; default ``round(truth.t · 10⁹)``.

    Raises:
        SensorModelError: gravity is not a finite (3,) vector, or ``t_ns`` is not M
            integer stamps.
    """
    g = np.asarray(gravity, dtype=np.float64)
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        raise SensorModelError(f"gravity must be a finite (3,) vector, got {gravity!r}")
    t = truth.t
    if t_ns is None:
        stamps = np.round(t * 1e9).astype(np.int64)
    else:
        stamps = np.asarray(t_ns)
        if stamps.shape != t.shape or stamps.dtype.kind not in "iu":
            raise SensorModelError(f"t_ns must be {t.size} integer stamps, got {t_ns!r}")
        stamps = stamps.astype(np.int64)
    white_a = rng_accel.standard_normal((t.size, 3)) * imu.accel.white_sigma
    white_g = rng_gyro.standard_normal((t.size, 3)) * imu.gyro.white_sigma
    b_a = _bias(imu.accel, t, rng_accel)
    b_g = _bias(imu.gyro, t, rng_gyro)
    specific = np.einsum("mij,mj->mi", truth.A, truth.a - g)
    return ImuBatch(
        t, specific + b_a + white_a, truth.omega + b_g + white_g, b_a, b_g, stamps
    )
