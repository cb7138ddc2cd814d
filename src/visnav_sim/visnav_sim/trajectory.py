"""True sensor motion: analytic position, velocity, acceleration, attitude and rates.

Public API::

    truth_at(scenario, t) -> TruthState       # t: float or (T,) array of s
    TruthState(t, p, v, a, sigma, omega, alpha, A)
    dropout_windows(scenario) -> tuple[DropoutWindow, ...]
    euler321(yaw, pitch, roll) -> A (..., 3, 3)   # seed eq. 4.2

Position profiles (target frame, m) come with their exact derivatives (no numerical
differentiation): the quintic ``s(τ) = 10τ³ − 15τ⁴ + 6τ⁵`` of SPEC §7, a drifting
station-keeping point, a circular arc, and a clamped cubic spline through timed waypoints.

Attitude. The seed's matrix ``A`` (eq. 2.9, ``b = A r``) maps target-frame vectors into
the sensor frame. A profile is ``A(t) = P(t) L(t)``: ``L`` a base attitude (look-at: rows
``x = normalize(point − p)``, ``y = normalize(up × x)``, ``z = x × y``), ``P`` a 3-2-1
Euler perturbation (eq. 4.2) about the base sensor axes. ``A``, ``Ȧ`` and ``Ä`` are
computed in closed form; then (the kinematics behind eq. 4.15)

    Ȧ = −[ω×] A            ⇒  [ω×] = −Ȧ Aᵀ         (ω: sensor frame, rad/s)
    d[ω×]/dt = −Ä Aᵀ − Ȧ Ȧᵀ ⇒  [α×] = skew part of −Ä Aᵀ   (Ȧ Ȧᵀ is symmetric)

so integrating ``σ̇ = ¼ B(σ) ω`` (eq. 4.15–4.16) reproduces ``σ = dcm_to_mrp(A)``
(|σ| ≤ 1, shadow set switched when needed).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from scipy.interpolate import CubicSpline
from visnav_msgs_py.attitude import dcm_to_mrp

from visnav_sim.errors import TrajectoryError
from visnav_sim.scenario import (
    ArcTrajectory,
    AttitudeProfile,
    DriftTrajectory,
    EulerSplinePerturbation,
    LookAtBase,
    MinJerkTrajectory,
    Scenario,
    SineEulerPerturbation,
    SplineTrajectory,
    Trajectory,
)

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "DropoutWindow",
    "TruthState",
    "attitude_derivatives",
    "dropout_windows",
    "euler321",
    "position_derivatives",
    "truth_at",
]


class TruthState(NamedTuple):
    """True state at T times.

    Attributes:
        t: (T,) s.
        p: (T, 3) sensor position, target frame, m.
        v: (T, 3) velocity, target frame, m/s.
        a: (T, 3) acceleration, target frame, m/s².
        sigma: (T, 3) MRP of A (target → sensor), |σ| ≤ 1.
        omega: (T, 3) angular rate of the sensor w.r.t. the target, sensor frame, rad/s.
        alpha: (T, 3) angular acceleration dω/dt, sensor frame, rad/s².
        A: (T, 3, 3) attitude matrix (b = A r).
    """

    t: FloatArray
    p: FloatArray
    v: FloatArray
    a: FloatArray
    sigma: FloatArray
    omega: FloatArray
    alpha: FloatArray
    A: FloatArray


class DropoutWindow(NamedTuple):
    """A resolved dropout: during ``[t_start, t_end)`` only ``visible_ids`` are measured."""

    t_start: float
    t_end: float
    visible_ids: tuple[int, ...]


def _times(t: float | npt.ArrayLike) -> FloatArray:
    arr = np.atleast_1d(np.asarray(t, dtype=np.float64))
    if arr.ndim != 1 or not np.all(np.isfinite(arr)):
        raise TrajectoryError(f"times must be finite scalars or a 1-D array, got {t!r}")
    return arr


def _clamped_spline(times: FloatArray, values: FloatArray) -> CubicSpline:
    return CubicSpline(times, values, axis=0, bc_type="clamped")


def _spline_eval(
    spline: CubicSpline, times: FloatArray, t: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Spline value and derivatives, held constant (zero rates) outside [t0, tK]."""
    tc = np.clip(t, times[0], times[-1])
    inside = ((t >= times[0]) & (t <= times[-1]))[:, None]
    x = np.asarray(spline(tc), dtype=np.float64)
    dx = np.where(inside, np.asarray(spline(tc, 1), dtype=np.float64), 0.0)
    ddx = np.where(inside, np.asarray(spline(tc, 2), dtype=np.float64), 0.0)
    return x, dx, ddx


def position_derivatives(
    traj: Trajectory, t: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Position, velocity and acceleration (each (T, 3), target frame) at times t (T,) s."""
    if isinstance(traj, MinJerkTrajectory):
        T = traj.duration
        tau = np.clip(t / T, 0.0, 1.0)[:, None]
        s = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
        ds = 30.0 * tau**2 * (1.0 - tau) ** 2 / T
        dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / T**2
        d = traj.pe - traj.p0
        return traj.p0 + d * s, d * ds, d * dds
    if isinstance(traj, DriftTrajectory):
        ph = traj.frequency * t[:, None] + traj.phase
        p = traj.center + traj.velocity * t[:, None] + traj.amplitude * np.sin(ph)
        v = traj.velocity + traj.amplitude * traj.frequency * np.cos(ph)
        a = -traj.amplitude * traj.frequency**2 * np.sin(ph)
        return p, np.broadcast_to(v, p.shape).copy(), a
    if isinstance(traj, ArcTrajectory):
        u = traj.start
        w = np.cross(traj.normal, u)
        th = (traj.start_angle + traj.rate * t)[:, None]
        c, s = np.cos(th), np.sin(th)
        R, k = traj.radius, traj.rate
        p = traj.center + R * (c * u + s * w)
        v = R * k * (-s * u + c * w)
        a = -R * k * k * (c * u + s * w)
        return p, v, a
    return _spline_eval(_clamped_spline(traj.times, traj.positions), traj.times, t)


def _normalize_derivs(
    u: FloatArray, du: FloatArray, ddu: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """n = u/|u| with its first two time derivatives (all (T, 3))."""
    r = np.linalg.norm(u, axis=1, keepdims=True)
    if np.any(r < 1e-9):
        raise TrajectoryError(f"look-at direction degenerates (|u| = {float(r.min())!r} m)")
    n = u / r
    dr = np.sum(n * du, axis=1, keepdims=True)
    dn = (du - n * dr) / r
    ddr = np.sum(dn * du, axis=1, keepdims=True) + np.sum(n * ddu, axis=1, keepdims=True)
    ddn = (ddu - 2.0 * dn * dr - n * ddr) / r
    return n, dn, ddn


def _look_at(
    base: LookAtBase, p: FloatArray, v: FloatArray, a: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    x, dx, ddx = _normalize_derivs(base.point - p, -v, -a)
    up = np.broadcast_to(base.up, x.shape)
    y, dy, ddy = _normalize_derivs(np.cross(up, x), np.cross(up, dx), np.cross(up, ddx))
    z = np.cross(x, y)
    dz = np.cross(dx, y) + np.cross(x, dy)
    ddz = np.cross(ddx, y) + 2.0 * np.cross(dx, dy) + np.cross(x, ddy)
    return np.stack([x, y, z], axis=1), np.stack([dx, dy, dz], axis=1), np.stack(
        [ddx, ddy, ddz], axis=1
    )


_E = np.eye(3)
_SKEW_E = np.array(
    [
        [[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]],
        [[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]],
        [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
    ]
)


def _elementary(
    axis: int, ang: FloatArray, dang: FloatArray, ddang: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Passive rotation about ``axis``: R = eeᵀ + cos a (I − eeᵀ) − sin a [e×], with derivatives."""
    eet = np.outer(_E[axis], _E[axis])
    perp = np.eye(3) - eet
    sk = _SKEW_E[axis]
    c = np.cos(ang)[:, None, None]
    s = np.sin(ang)[:, None, None]
    R = eet + c * perp - s * sk
    R_a = -s * perp - c * sk
    R_aa = -(c * perp) + s * sk
    d1 = dang[:, None, None]
    d2 = ddang[:, None, None]
    return R, R_a * d1, R_aa * d1 * d1 + R_a * d2


def _product(
    X: tuple[FloatArray, FloatArray, FloatArray], Y: tuple[FloatArray, FloatArray, FloatArray]
) -> tuple[FloatArray, FloatArray, FloatArray]:
    x, dx, ddx = X
    y, dy, ddy = Y
    return x @ y, dx @ y + x @ dy, ddx @ y + 2.0 * (dx @ dy) + x @ ddy


def euler321(yaw: npt.ArrayLike, pitch: npt.ArrayLike, roll: npt.ArrayLike) -> FloatArray:
    """3(ψ)-2(θ)-1(φ) attitude matrix of eq. 4.2, ``A = R1(φ) R2(θ) R3(ψ)``, rad → (..., 3, 3)."""
    y, p, r = np.broadcast_arrays(
        np.asarray(yaw, dtype=np.float64),
        np.asarray(pitch, dtype=np.float64),
        np.asarray(roll, dtype=np.float64),
    )
    shape = y.shape
    z = np.zeros(y.size)
    A = _product(
        _product(_elementary(0, r.ravel(), z, z), _elementary(1, p.ravel(), z, z)),
        _elementary(2, y.ravel(), z, z),
    )[0]
    return np.asarray(A.reshape(*shape, 3, 3), dtype=np.float64)


def _euler_derivs(
    ypr: FloatArray, dypr: FloatArray, ddypr: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    R1 = _elementary(0, ypr[:, 2], dypr[:, 2], ddypr[:, 2])
    R2 = _elementary(1, ypr[:, 1], dypr[:, 1], ddypr[:, 1])
    R3 = _elementary(2, ypr[:, 0], dypr[:, 0], ddypr[:, 0])
    return _product(_product(R1, R2), R3)


def attitude_derivatives(
    profile: AttitudeProfile, t: FloatArray, p: FloatArray, v: FloatArray, a: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``A``, ``Ȧ``, ``Ä`` (each (T, 3, 3)) of the profile at times t (T,) s.

    ``p``, ``v``, ``a`` (T, 3) are the sensor's position and derivatives (needed by look-at).
    """
    T = t.size
    base: tuple[FloatArray, FloatArray, FloatArray]
    if isinstance(profile.base, LookAtBase):
        base = _look_at(profile.base, p, v, a)
    else:
        base = (np.broadcast_to(np.eye(3), (T, 3, 3)).copy(), np.zeros((T, 3, 3)),
                np.zeros((T, 3, 3)))
    pert = profile.perturbation
    if isinstance(pert, SineEulerPerturbation):
        k = np.pi / pert.duration
        amp = np.array([pert.yaw, pert.pitch, pert.roll])
        ypr = amp * np.sin(k * t)[:, None]
        dypr = amp * (k * np.cos(k * t))[:, None]
        ddypr = -amp * (k * k * np.sin(k * t))[:, None]
        return _product(_euler_derivs(ypr, dypr, ddypr), base)
    if isinstance(pert, EulerSplinePerturbation):
        spl = _clamped_spline(pert.times, pert.yaw_pitch_roll)
        return _product(_euler_derivs(*_spline_eval(spl, pert.times, t)), base)
    return base


def _vex(M: FloatArray) -> FloatArray:
    """Axial vector of the skew part of M (..., 3, 3) → (..., 3)."""
    return 0.5 * np.stack(
        [M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0], M[..., 1, 0] - M[..., 0, 1]],
        axis=-1,
    )


def truth_at(scenario: Scenario, t: float | npt.ArrayLike) -> TruthState:
    """Evaluate the true state at times ``t`` (float or (T,) array, s since the start).

    Raises:
        TrajectoryError: non-finite times or a degenerate look-at geometry.
    """
    tt = _times(t)
    p, v, a = position_derivatives(scenario.trajectory, tt)
    A, dA, ddA = attitude_derivatives(scenario.attitude, tt, p, v, a)
    At = np.swapaxes(A, -1, -2)
    omega = _vex(-dA @ At)
    alpha = _vex(-ddA @ At)
    sigma = np.asarray(dcm_to_mrp(A), dtype=np.float64)
    return TruthState(tt, p, v, a, sigma, omega, alpha, A)


def _horizon(scenario: Scenario) -> float:
    """End of the search for range crossings: the run, or the trajectory's own end if later."""
    traj = scenario.trajectory
    if isinstance(traj, MinJerkTrajectory):
        return max(scenario.duration, traj.duration)
    if isinstance(traj, SplineTrajectory):
        return max(scenario.duration, float(traj.times[-1]))
    return scenario.duration


def _first_range_crossing(scenario: Scenario, target: float) -> float:
    rate = scenario.sensor.epoch_rate
    horizon = _horizon(scenario)
    n = max(round(horizon * rate * 10), 2)
    grid = np.linspace(0.0, horizon, n + 1)
    p, _, _ = position_derivatives(scenario.trajectory, grid)
    rng = np.linalg.norm(p - scenario.beacon_centroid, axis=1) - target
    idx = np.flatnonzero(np.sign(rng[:-1]) != np.sign(rng[1:]))
    if idx.size == 0:
        raise TrajectoryError(
            f"dropout range {target!r} m is never reached in scenario {scenario.name!r} "
            f"(range spans {float(rng.min() + target):.3f}..{float(rng.max() + target):.3f} m)"
        )
    lo, hi = float(grid[idx[0]]), float(grid[idx[0] + 1])
    f_lo = float(rng[idx[0]])
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        pm, _, _ = position_derivatives(scenario.trajectory, np.array([mid]))
        f_mid = float(np.linalg.norm(pm[0] - scenario.beacon_centroid)) - target
        if np.sign(f_mid) == np.sign(f_lo):
            lo, f_lo = mid, f_mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def dropout_windows(scenario: Scenario) -> tuple[DropoutWindow, ...]:
    """Resolve the scenario's dropouts to time windows centred on their time or range.

    A range-defined window is centred on the first time the range to the beacon centroid
    crosses that value along the trajectory (searched to the end of the run or of the
    trajectory's own profile, whichever is later, so a shortened run keeps the windows
    of the full one; windows after the end of the run simply never apply).

    Raises:
        TrajectoryError: a dropout range is never reached.
    """
    out = []
    for spec in scenario.dropouts:
        centre = spec.time if spec.time is not None else _first_range_crossing(
            scenario, float(spec.range if spec.range is not None else 0.0)
        )
        half = 0.5 * spec.duration
        out.append(DropoutWindow(centre - half, centre + half, spec.visible_ids))
    return tuple(out)
