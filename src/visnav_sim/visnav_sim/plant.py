"""The chaser's rigid-body plant: compiled fixed-step integration (numba, float64).

Public API (arrays only, so the kernels compile; :mod:`visnav_sim.closed_loop` wraps
them)::

    STATE = 13                        # x = [r (3), v (3), q (4), w (3)]
    run_segment(x0, t0, h, n, cmd (8,), noise (n, 6), par (PAR,)) -> (X, D, n_done, dist)
    partial_step(x0, t0, h, cmd, noise (6,), par) -> x
    derivative(t, x, cmd, noise (6,), par) -> dx (13,)
    target_rotation(t, spin) -> R (3, 3)            # target → inertial
    sensor_kinematics(t, x, dx, par, s_b, A_sb) -> (p, v, a, A_st, ω, α, a_i, A_si, ω_si)
    attitude(q) -> A (3, 3)                         # inertial → body
    dcm_mrp(A) -> σ (3,)                            # |σ| ≤ 1

State, inertial frame (the target frame at t = 0): ``r`` the body origin (m), ``v`` its
velocity (m/s), ``q = (e, w)`` the scalar-last quaternion of ``A_BI`` (inertial → body,
``A = (w² − |e|²) I + 2 e eᵀ − 2 w [e×]``, ``q̇ = ½ (w I + [e×], −eᵀ) ω``, so
``Ȧ = −[ω×] A`` as the simulator's attitude convention), ``ω`` the body rate (body frame,
rad/s). ``t`` is s since the start of the run.

Commands (``cmd = [mode, frame, lin (3), ang (3)]``): mode 0 is acceleration (lin m/s²,
ang rad/s²), mode 1 velocity (lin m/s, ang rad/s, tracked by the first-order inner loop
``a = (v_ref − v_rel) / τ``, ``α = (ω_ref − ω_rel) / τ`` with ``v_rel``, ``ω_rel`` relative
to the target). Frame 0 is the body, 1 the target frame (rotated into the body at every
stage). The commanded body-frame accelerations are clipped per axis to the limits, then

    v̇ = A_BIᵀ (a + f_n / m)                      (the actuators hold gravity: SPEC §8's
    ω̇ = α + I⁻¹ (τ_n − ω × I ω)                   commands exclude it)

with the actuator noise ``f_n, τ_n`` held over each step (``noise[:, 0:3] = f_n / m``,
``noise[:, 3:6] = τ_n / I`` precomputed). RK4, the quaternion renormalized after each
step; a constant acceleration in a non-rotating body is integrated exactly.

Parameters ``par`` (:data:`PAR` floats): accel limit (3), angular accel limit (3),
inertia (3), τ, spin rate (3), spin centre (3), probe (3, body), port position (3),
port axis (3), all as in :class:`visnav_sim.dock_scenario.DockScenario`.
``run_segment`` stops after the first step whose end has the probe on or behind the
port plane (signed distance ``n · (probe_T − port) ≤ 0``) and returns it in ``n_done``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba
import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
F = TypeVar("F", bound=Callable[..., Any])

__all__ = [
    "PAR",
    "STATE",
    "attitude",
    "dcm_mrp",
    "derivative",
    "partial_step",
    "probe_distance",
    "run_segment",
    "sensor_kinematics",
    "target_rotation",
]

STATE = 13
PAR = 28
# Offsets into par.
P_ACC, P_ANG, P_INERTIA, P_TAU, P_SPIN, P_CENTER, P_PROBE, P_PORT, P_AXIS = (
    0, 3, 6, 9, 10, 13, 16, 19, 22,
)
P_PROBE_AXIS = 25


def _kernel(fn: F) -> F:
    return cast(F, numba.njit(cache=True, nogil=True)(fn))


@_kernel
def attitude(q: FloatArray) -> FloatArray:
    """``A_BI`` of the scalar-last quaternion ``q`` (inertial → body)."""
    e0, e1, e2, w = q[0], q[1], q[2], q[3]
    A = np.empty((3, 3))
    s = w * w - (e0 * e0 + e1 * e1 + e2 * e2)
    A[0, 0] = s + 2.0 * e0 * e0
    A[0, 1] = 2.0 * e0 * e1 + 2.0 * w * e2
    A[0, 2] = 2.0 * e0 * e2 - 2.0 * w * e1
    A[1, 0] = 2.0 * e1 * e0 - 2.0 * w * e2
    A[1, 1] = s + 2.0 * e1 * e1
    A[1, 2] = 2.0 * e1 * e2 + 2.0 * w * e0
    A[2, 0] = 2.0 * e2 * e0 + 2.0 * w * e1
    A[2, 1] = 2.0 * e2 * e1 - 2.0 * w * e0
    A[2, 2] = s + 2.0 * e2 * e2
    return A


@_kernel
def target_rotation(t: float, spin: FloatArray) -> FloatArray:
    """``R_IT(t)`` (target → inertial): a turn of ``|spin| t`` about ``spin``."""
    rate = math.sqrt(spin[0] ** 2 + spin[1] ** 2 + spin[2] ** 2)
    R = np.eye(3)
    if rate == 0.0:
        return R
    k = spin / rate
    ang = rate * t
    c, s = math.cos(ang), math.sin(ang)
    for i in range(3):
        for j in range(3):
            R[i, j] = c * (1.0 if i == j else 0.0) + (1.0 - c) * k[i] * k[j]
    R[0, 1] -= s * k[2]
    R[0, 2] += s * k[1]
    R[1, 0] += s * k[2]
    R[1, 2] -= s * k[0]
    R[2, 0] -= s * k[1]
    R[2, 1] += s * k[0]
    return R


@_kernel
def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    out = np.empty(3)
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


@_kernel
def _clip(v: FloatArray, lim: FloatArray) -> FloatArray:
    out = np.empty(3)
    for i in range(3):
        out[i] = min(max(v[i], -lim[i]), lim[i])
    return out


@_kernel
def commanded(t: float, x: FloatArray, cmd: FloatArray, par: FloatArray) -> FloatArray:
    """The clipped commanded body-frame (a, α) of ``cmd`` in state ``x`` at ``t`` → (6,)."""
    A = attitude(x[6:10])
    spin = par[P_SPIN:P_SPIN + 3]
    lin = cmd[2:5].copy()
    ang = cmd[5:8].copy()
    if cmd[1] == 1.0:
        AR = A @ target_rotation(t, spin)
        lin = AR @ lin
        ang = AR @ ang
    if cmd[0] == 1.0:
        tau = par[P_TAU]
        rel = x[0:3] - par[P_CENTER:P_CENTER + 3]
        v_rel = A @ (x[3:6] - _cross(spin, rel))
        w_rel = x[10:13] - A @ spin
        lin = (lin - v_rel) / tau
        ang = (ang - w_rel) / tau
    out = np.empty(6)
    out[0:3] = _clip(lin, par[P_ACC:P_ACC + 3])
    out[3:6] = _clip(ang, par[P_ANG:P_ANG + 3])
    return out


@_kernel
def derivative(
    t: float, x: FloatArray, cmd: FloatArray, noise: FloatArray, par: FloatArray
) -> FloatArray:
    """``ẋ`` at ``(t, x)`` under ``cmd`` with the step's actuator noise."""
    acc = commanded(t, x, cmd, par)
    A = attitude(x[6:10])
    e = x[6:9]
    qw = x[9]
    w = x[10:13]
    inertia = par[P_INERTIA:P_INERTIA + 3]
    dx = np.empty(STATE)
    dx[0:3] = x[3:6]
    dx[3:6] = A.T @ (acc[0:3] + noise[0:3])
    ex = _cross(e, w)
    dx[6:9] = 0.5 * (qw * w + ex)
    dx[9] = -0.5 * (e[0] * w[0] + e[1] * w[1] + e[2] * w[2])
    gyro = _cross(w, inertia * w) / inertia
    dx[10:13] = acc[3:6] + noise[3:6] - gyro
    return dx


@_kernel
def partial_step(
    x0: FloatArray, t0: float, h: float, cmd: FloatArray, noise: FloatArray, par: FloatArray
) -> FloatArray:
    """One RK4 step of length ``h`` from ``(t0, x0)``, quaternion renormalized."""
    k1 = derivative(t0, x0, cmd, noise, par)
    k2 = derivative(t0 + 0.5 * h, x0 + 0.5 * h * k1, cmd, noise, par)
    k3 = derivative(t0 + 0.5 * h, x0 + 0.5 * h * k2, cmd, noise, par)
    k4 = derivative(t0 + h, x0 + h * k3, cmd, noise, par)
    x = x0 + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    nq = math.sqrt(x[6] ** 2 + x[7] ** 2 + x[8] ** 2 + x[9] ** 2)
    x[6:10] /= nq
    return x


@_kernel
def probe_distance(t: float, x: FloatArray, par: FloatArray) -> float:
    """Signed distance of the probe tip from the port plane (> 0 on the approach side), m."""
    A = attitude(x[6:10])
    c = par[P_CENTER:P_CENTER + 3]
    probe_i = x[0:3] + A.T @ par[P_PROBE:P_PROBE + 3]
    probe_t = c + target_rotation(t, par[P_SPIN:P_SPIN + 3]).T @ (probe_i - c)
    d = probe_t - par[P_PORT:P_PORT + 3]
    n = par[P_AXIS:P_AXIS + 3]
    return float(n[0] * d[0] + n[1] * d[1] + n[2] * d[2])


@_kernel
def run_segment(
    x0: FloatArray, t0: float, h: float, n: int, cmd: FloatArray, noise: FloatArray,
    par: FloatArray,
) -> tuple[FloatArray, FloatArray, int, FloatArray]:
    """Up to ``n`` steps of ``h`` from ``(t0, x0)`` under ``cmd``.

    Returns ``(X (n+1, 13), D (n+1, 13), n_done, dist (n+1,))``: the states at the step
    ends (``X[0] = x0``), ``D[j]`` the derivative at ``X[j]`` under this command (the
    left limit at the step end, the right limit at ``X[0]``), the steps completed before
    the probe reached the port plane (``n`` when it did not) and the probe's signed
    distances.
    """
    X = np.empty((n + 1, STATE))
    D = np.empty((n + 1, STATE))
    dist = np.empty(n + 1)
    X[0] = x0
    D[0] = derivative(t0, x0, cmd, noise[0], par)
    dist[0] = probe_distance(t0, x0, par)
    done = n
    for j in range(n):
        t = t0 + j * h
        X[j + 1] = partial_step(X[j], t, h, cmd, noise[j], par)
        D[j + 1] = derivative(t + h, X[j + 1], cmd, noise[j], par)
        dist[j + 1] = probe_distance(t + h, X[j + 1], par)
        if dist[j + 1] <= 0.0 < dist[j]:
            done = j
            break
    return X, D, done, dist


@_kernel
def sensor_kinematics(
    t: float, x: FloatArray, dx: FloatArray, par: FloatArray, s_b: FloatArray,
    A_sb: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray,
           FloatArray, FloatArray, FloatArray]:
    """The sensor's motion at ``(t, x)`` with ``dx`` the state derivative there.

    ``s_b`` (3,) and ``A_sb`` (3, 3) are the sensor's position and attitude in the body.
    Returns, relative to the target (target frame for p, v, a; sensor frame for the
    rates): ``p, v, a, A_st`` (target → sensor), ``omega, alpha``; and inertial:
    ``a_i`` (sensor point, inertial frame), ``A_si`` (inertial → sensor), ``w_si``
    (inertial rate, sensor frame).
    """
    A_bi = attitude(x[6:10])
    w_b = x[10:13]
    dw_b = dx[10:13]
    r_s = x[0:3] + A_bi.T @ s_b
    v_s = x[3:6] + A_bi.T @ _cross(w_b, s_b)
    a_s = dx[3:6] + A_bi.T @ (_cross(dw_b, s_b) + _cross(w_b, _cross(w_b, s_b)))
    spin = par[P_SPIN:P_SPIN + 3]
    c = par[P_CENTER:P_CENTER + 3]
    R = target_rotation(t, spin)
    rel = r_s - c
    v_rel = v_s - _cross(spin, rel)
    a_rel = a_s - 2.0 * _cross(spin, v_rel) - _cross(spin, _cross(spin, rel))
    A_si = A_sb @ A_bi
    A_st = A_si @ R
    w_si = A_sb @ w_b
    spin_s = A_si @ spin
    omega = w_si - spin_s
    alpha = A_sb @ dw_b + _cross(w_si, spin_s)
    return c + R.T @ rel, R.T @ v_rel, R.T @ a_rel, A_st, omega, alpha, a_s, A_si, w_si


@_kernel
def dcm_mrp(A: FloatArray) -> FloatArray:
    """MRP σ (|σ| ≤ 1) of the attitude matrix ``A`` (the convention of :func:`attitude`)."""
    tr = A[0, 0] + A[1, 1] + A[2, 2]
    q = np.empty(4)
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q[3] = 0.25 * s
        q[0] = (A[1, 2] - A[2, 1]) / s
        q[1] = (A[2, 0] - A[0, 2]) / s
        q[2] = (A[0, 1] - A[1, 0]) / s
    else:
        i = 0
        if A[1, 1] > A[i, i]:
            i = 1
        if A[2, 2] > A[i, i]:
            i = 2
        j = (i + 1) % 3
        k = (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + A[i, i] - A[j, j] - A[k, k])
        q[i] = 0.25 * s
        q[3] = (A[j, k] - A[k, j]) / s
        q[j] = (A[i, j] + A[j, i]) / s
        q[k] = (A[i, k] + A[k, i]) / s
    if q[3] < 0.0:
        q = -q
    n = math.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
    out: FloatArray = q[0:3] / (n + q[3])
    return out
