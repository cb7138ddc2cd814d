"""Self-contained synthetic truth and line-of-sight data for the estimator tests.

Truth follows the filters' own models (random-walk velocity and body rate, or an IMU
trajectory with known specific force), observed by the SPEC §7 beacons with 2e-3 rad
tangent-plane noise. Attitude uses scipy's ``Rotation`` as the independent reference:
``A(σ).T == Rotation.from_mrp(σ).as_matrix()``. :func:`los_set` wraps measurements in
the estimator's input type.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation
from visnav_msgs_py.los import LosSet

from visnav_msgs_py import builders

FloatArray = NDArray[np.float64]

BEACONS = np.array(
    [
        [2.0, 1.0, 1.0],
        [2.0, -1.0, 1.0],
        [2.0, -1.0, -1.0],
        [2.0, 1.0, -1.0],
        [3.0, 0.5, 0.0],
        [3.0, -0.5, 0.0],
        [3.0, 0.0, 0.6],
        [3.0, 0.0, -0.6],
    ]
)
BEACON_IDS = np.arange(1, 9, dtype=np.uint32)
NOISE = 2.0e-3


class Truth(NamedTuple):
    """True states at the epoch times: t (K,), p (K,3), R (Rotation, A.T), v (K,3), w (K,3)."""

    t: FloatArray
    p: FloatArray
    R: Rotation
    v: FloatArray
    w: FloatArray

    @property
    def sigma(self) -> FloatArray:
        """(K, 3) canonical MRPs of A."""
        return np.asarray(self.R.as_mrp(), dtype=np.float64)


def look_at(p: FloatArray, target: FloatArray) -> Rotation:
    """Rotation (A.T, sensor -> target) with the boresight +x from ``p`` toward ``target``."""
    x = target - p
    x = x / np.linalg.norm(x)
    y = np.cross([0.0, 0.0, 1.0], x)
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    return Rotation.from_matrix(np.column_stack([x, y, z]))


def random_walk_truth(
    rng: np.random.Generator,
    n: int,
    dt: float = 0.01,
    p0: tuple[float, float, float] = (-8.0, 3.0, 2.0),
    v0: tuple[float, float, float] = (0.8, -0.3, -0.2),
    w0: tuple[float, float, float] = (0.02, -0.03, 0.01),
    q_v: float = 1e-5,
    q_w: float = 1e-3,
) -> Truth:
    """Truth driven by white acceleration (density q_v) and angular acceleration (q_w).

    Position and velocity use the exact discrete noise of the constant-velocity model;
    the body rate is held constant within each step.
    """
    t = np.arange(n) * dt
    p = np.empty((n, 3))
    v = np.empty((n, 3))
    w = np.empty((n, 3))
    p[0], v[0], w[0] = p0, v0, w0
    rot = [look_at(np.asarray(p0), BEACONS.mean(axis=0))]
    Qpv = q_v * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    Lpv = np.linalg.cholesky(Qpv)
    for k in range(1, n):
        noise = Lpv @ rng.standard_normal((2, 3))
        p[k] = p[k - 1] + v[k - 1] * dt + noise[0]
        v[k] = v[k - 1] + noise[1]
        rot.append(rot[-1] * Rotation.from_rotvec(w[k - 1] * dt))
        w[k] = w[k - 1] + np.sqrt(q_w * dt) * rng.standard_normal(3)
    return Truth(t=t, p=p, R=Rotation.concatenate(rot), v=v, w=w)


def measure(
    rng: np.random.Generator,
    p: FloatArray,
    R: Rotation,
    beacons: FloatArray = BEACONS,
    noise: float = NOISE,
) -> FloatArray:
    """Noisy unit LOS vectors (N, 3) in the sensor frame, tangent-plane noise ``noise`` rad."""
    d = beacons - p
    r = d / np.linalg.norm(d, axis=1, keepdims=True)
    h = R.inv().apply(r)
    # Isotropic noise normal to h: project a 3-D Gaussian onto the tangent plane.
    g = rng.standard_normal(h.shape) * noise
    g -= np.sum(g * h, axis=1, keepdims=True) * h
    b = h + g
    return np.asarray(b / np.linalg.norm(b, axis=1, keepdims=True), dtype=np.float64)


def attitude_error(sigma_est: FloatArray, R_true: Rotation) -> FloatArray:
    """Small rotation (3,) rad between estimate and truth, sensor frame: A_est = exp(-[e×]) A."""
    R_est = Rotation.from_mrp(sigma_est)
    return np.asarray((R_true.inv() * R_est).as_rotvec(), dtype=np.float64)


class ImuRun(NamedTuple):
    """Truth with IMU samples: epochs t (K,), truth, accel (K,3), gyro (K,3), biases."""

    truth: Truth
    accel: FloatArray
    gyro: FloatArray
    accel_bias: FloatArray
    gyro_bias: FloatArray


def imu_truth(
    rng: np.random.Generator,
    n: int,
    dt: float = 0.01,
    p0: tuple[float, float, float] = (-8.0, 3.0, 2.0),
    v0: tuple[float, float, float] = (0.8, -0.3, -0.2),
    a0: tuple[float, float, float] = (-0.02, 0.01, 0.015),
    w0: tuple[float, float, float] = (0.02, -0.03, 0.01),
    accel_bias: tuple[float, float, float] = (0.05, -0.03, 0.04),
    gyro_bias: tuple[float, float, float] = (0.01, -0.02, 0.015),
    accel_noise: float = 1e-3,
    gyro_noise: float = 1e-4,
    gravity: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> ImuRun:
    """Constant target-frame acceleration and body rate; IMU with constant biases.

    ``accel_noise`` and ``gyro_noise`` are per-sample standard deviations (density =
    value * sqrt(dt)).
    """
    t = np.arange(n) * dt
    p = np.asarray(p0) + np.outer(t, v0) + 0.5 * np.outer(t * t, a0)
    v = np.asarray(v0) + np.outer(t, a0)
    R0 = look_at(np.asarray(p0), BEACONS.mean(axis=0))
    R = R0 * Rotation.from_rotvec(np.outer(t, w0))
    w = np.tile(np.asarray(w0, dtype=np.float64), (n, 1))
    f = R.inv().apply(np.asarray(a0) - np.asarray(gravity))
    ba = np.tile(np.asarray(accel_bias, dtype=np.float64), (n, 1))
    bg = np.tile(np.asarray(gyro_bias, dtype=np.float64), (n, 1))
    accel = f + ba + accel_noise * rng.standard_normal((n, 3))
    gyro = w + bg + gyro_noise * rng.standard_normal((n, 3))
    return ImuRun(Truth(t=t, p=p, R=R, v=v, w=w), accel, gyro, ba, bg)


def step_matches_update(
    a: object, s: object, t: float, b: FloatArray, sig: FloatArray, X: FloatArray,
    off: FloatArray,
) -> None:
    """Run one epoch through ``a.update_epoch`` + ``a.output()`` and through
    ``s.step_epoch`` (two filters in the same state) and assert identical results."""
    ref = a.update_epoch(t, b, sig, X, off)  # type: ignore[attr-defined]
    out, P_out = a.output()  # type: ignore[attr-defined]
    got = s.step_epoch(  # type: ignore[attr-defined]
        t, np.ascontiguousarray(b), np.ascontiguousarray(sig), np.ascontiguousarray(X),
        np.ascontiguousarray(off),
    )
    assert (got.nis, got.dof, got.n_offered, got.n_accepted) == (
        ref.nis, ref.dof, ref.n_offered, ref.n_accepted
    )
    assert s.t == a.t  # type: ignore[attr-defined]
    np.testing.assert_array_equal(s.x, a.x)  # type: ignore[attr-defined]
    np.testing.assert_array_equal(s.P, a.P)  # type: ignore[attr-defined]
    np.testing.assert_array_equal(got.out, out)
    np.testing.assert_array_equal(got.P_out, P_out)


def ns(t: float) -> int:
    """Float seconds of a test's time line -> the integer ns stamp the estimator takes."""
    return builders.stamp_to_ns(t)


def los_set(
    stamp: float | int,
    b: ArrayLike,
    ids: ArrayLike = BEACON_IDS,
    offsets: ArrayLike | None = None,
    sigma: float = NOISE,
) -> LosSet:
    """A line-of-sight set of unit vectors ``b`` (N, 3) seen from beacons ``ids``, each
    with 1-sigma ``sigma`` and sampled at ``stamp + offsets`` (zero when ``None``)."""
    n = len(np.asarray(ids))
    nan = np.full(n, np.nan)
    return LosSet(
        stamp=stamp if isinstance(stamp, int) else ns(stamp),
        beacon_ids=np.asarray(ids, dtype=np.uint32),
        vectors=np.asarray(b, dtype=np.float64),
        sigma=np.full(n, sigma),
        v_y=nan,
        v_z=nan,
        intensity=nan,
        t_offset=np.zeros(n) if offsets is None else np.asarray(offsets, dtype=np.float64),
    )


#: EstimatorConfig IMU settings matching :func:`imu_truth`'s defaults at 100 Hz (noise
#: densities = per-sample deviation * sqrt(dt)) with small bias walks.
IMU_CFG = dict(
    accel_noise=1e-3 * np.sqrt(0.01),
    gyro_noise=1e-4 * np.sqrt(0.01),
    q_accel_bias=1e-8,
    q_gyro_bias=1e-10,
)
