"""IMU model (seed eq. 5.20, Table 6; SPEC §7), vectorized over samples.

Public API::

    ImuSample(stamp, accel (3,), gyro (3,))
    ImuBatch(t (M,), accel (M, 3), gyro (M, 3), accel_bias (M, 3), gyro_bias (M, 3))
    imu_times(rate, duration) -> (M,) s              # j / rate, j = 0..round(duration·rate)
    simulate_imu(imu, truth, gravity, rng_accel, rng_gyro) -> ImuBatch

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

from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from visnav_sim.errors import SensorModelError
from visnav_sim.scenario import AxisErrorModel, ImuSettings
from visnav_sim.trajectory import TruthState

FloatArray = npt.NDArray[np.float64]

__all__ = ["ImuBatch", "ImuSample", "imu_times", "simulate_imu"]


class ImuSample(NamedTuple):
    """IMU sample: stamp (s), specific force (3,) m/s², angular rate (3,) rad/s, sensor frame."""

    stamp: float
    accel: FloatArray
    gyro: FloatArray


class ImuBatch(NamedTuple):
    """M IMU samples with the true biases that went into them (sensor frame, SI units)."""

    t: FloatArray
    accel: FloatArray
    gyro: FloatArray
    accel_bias: FloatArray
    gyro_bias: FloatArray

    def sample(self, j: int) -> ImuSample:
        """The j-th sample as an :class:`ImuSample`."""
        return ImuSample(float(self.t[j]), self.accel[j].copy(), self.gyro[j].copy())


def imu_times(rate: float, duration: float) -> FloatArray:
    """Sample times ``j / rate`` for j = 0..round(duration · rate), s.

    Raises:
        SensorModelError: rate or duration not positive.
    """
    if not (rate > 0.0 and duration >= 0.0):
        raise SensorModelError(f"need rate > 0 and duration >= 0, got {rate!r}, {duration!r}")
    n = round(duration * rate)
    return np.arange(n + 1, dtype=np.float64) / rate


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
) -> ImuBatch:
    """Simulate IMU samples at the times of ``truth``.

    Args:
        imu: IMU error models.
        truth: true state at the sample times (M samples).
        gravity: (3,) gravitational acceleration, target frame, m/s².
        rng_accel: generator of the accelerometer's noise (white, then bias walk).
        rng_gyro: generator of the gyro's noise (white, then bias walk).

    Raises:
        SensorModelError: gravity is not a finite (3,) vector.
    """
    g = np.asarray(gravity, dtype=np.float64)
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        raise SensorModelError(f"gravity must be a finite (3,) vector, got {gravity!r}")
    t = truth.t
    white_a = rng_accel.standard_normal((t.size, 3)) * imu.accel.white_sigma
    white_g = rng_gyro.standard_normal((t.size, 3)) * imu.gyro.white_sigma
    b_a = _bias(imu.accel, t, rng_accel)
    b_g = _bias(imu.gyro, t, rng_gyro)
    specific = np.einsum("mij,mj->mi", truth.A, truth.a - g)
    return ImuBatch(t, specific + b_a + white_a, truth.omega + b_g + white_g, b_a, b_g)
