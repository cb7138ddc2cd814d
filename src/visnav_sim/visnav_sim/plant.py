"""The chaser's rigid-body plant: compiled fixed-step integration (numba, float64).

Public API (arrays only, so the kernels compile; :mod:`visnav_sim.closed_loop` wraps
them)::

    STATE = 13                        # x = [r (3), v (3), q (4), w (3)]
    run_block(x0, dx0, j0, step_ns, n, seg_start (S,), seg_cmd (S, 8), noise (n, 6),
              par (PAR,)) -> (X, D, n_done, dist)     # commands switch at given steps
    partial_step(x0, t0, h, cmd, noise (6,), par) -> x
    derivative(t, x, cmd, noise (6,), par) -> dx (13,)
    target_rotation(t, spin) -> R (3, 3)            # target → inertial
    sensor_kinematics(t, x, dx, par, s_b, A_sb) -> (p, v, a, A_st, ω, α, a_i, A_si, ω_si)
    attitude(q) -> A (3, 3)                         # inertial → body
    dcm_mrp(A) -> σ (3,)                            # |σ| ≤ 1
    kinematics_batch(t (P,), X (P, 13), D (P, 13), par, s_b, A_sb) -> the same, stacked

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
``run_block`` stops after the first step whose end has the probe on or behind the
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
IntArray = npt.NDArray[np.int64]
F = TypeVar("F", bound=Callable[..., Any])

__all__ = [
    "PAR",
    "STATE",
    "attitude",
    "dcm_mrp",
    "derivative",
    "kinematics_batch",
    "partial_step",
    "probe_distance",
    "run_block",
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
def _attitude_into(x: FloatArray, A: FloatArray) -> None:
    """``A`` ← :func:`attitude` of the quaternion ``x[6:10]`` (the same operations)."""
    e0, e1, e2, w = x[6], x[7], x[8], x[9]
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


@_kernel
def _rotation_into(t: float, par: FloatArray, R: FloatArray) -> bool:
    """``R`` ← :func:`target_rotation` of the spin in ``par``; False when it is I."""
    s0, s1, s2 = par[P_SPIN], par[P_SPIN + 1], par[P_SPIN + 2]
    rate = math.sqrt(s0 ** 2 + s1 ** 2 + s2 ** 2)
    if rate == 0.0:
        for i in range(3):
            for j in range(3):
                R[i, j] = 1.0 if i == j else 0.0
        return False
    k0, k1, k2 = s0 / rate, s1 / rate, s2 / rate
    ang = rate * t
    c, s = math.cos(ang), math.sin(ang)
    k = (k0, k1, k2)
    for i in range(3):
        for j in range(3):
            R[i, j] = c * (1.0 if i == j else 0.0) + (1.0 - c) * k[i] * k[j]
    R[0, 1] -= s * k2
    R[0, 2] += s * k1
    R[1, 0] += s * k2
    R[1, 2] -= s * k0
    R[2, 0] -= s * k1
    R[2, 1] += s * k0
    return True


@_kernel
def _mv(A: FloatArray, v0: float, v1: float, v2: float) -> tuple[float, float, float]:
    """``A v`` of a (3, 3) matrix and three scalars."""
    return (A[0, 0] * v0 + A[0, 1] * v1 + A[0, 2] * v2,
            A[1, 0] * v0 + A[1, 1] * v1 + A[1, 2] * v2,
            A[2, 0] * v0 + A[2, 1] * v1 + A[2, 2] * v2)


@_kernel
def _mtv(A: FloatArray, v0: float, v1: float, v2: float) -> tuple[float, float, float]:
    """``Aᵀ v`` of a (3, 3) matrix and three scalars."""
    return (A[0, 0] * v0 + A[1, 0] * v1 + A[2, 0] * v2,
            A[0, 1] * v0 + A[1, 1] * v1 + A[2, 1] * v2,
            A[0, 2] * v0 + A[1, 2] * v1 + A[2, 2] * v2)


@_kernel
def _cx(a0: float, a1: float, a2: float, b0: float, b1: float, b2: float
        ) -> tuple[float, float, float]:
    """``a × b`` of scalars."""
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@_kernel
def _derivative_into(
    t: float, x: FloatArray, cmd: FloatArray, noise: FloatArray, par: FloatArray,
    A: FloatArray, R: FloatArray, out: FloatArray,
) -> None:
    """``out`` ← ``ẋ`` at ``(t, x)`` (:func:`derivative`); ``A``, ``R`` (3, 3) scratch."""
    _attitude_into(x, A)
    l0, l1, l2 = cmd[2], cmd[3], cmd[4]
    g0, g1, g2 = cmd[5], cmd[6], cmd[7]
    if cmd[1] == 1.0:  # target frame: rotated into the body
        if _rotation_into(t, par, R):
            l0, l1, l2 = _mv(R, l0, l1, l2)
            g0, g1, g2 = _mv(R, g0, g1, g2)
        l0, l1, l2 = _mv(A, l0, l1, l2)
        g0, g1, g2 = _mv(A, g0, g1, g2)
    w0, w1, w2 = x[10], x[11], x[12]
    if cmd[0] == 1.0:  # velocity: the first-order inner loop, relative to the target
        tau = par[P_TAU]
        sp0, sp1, sp2 = par[P_SPIN], par[P_SPIN + 1], par[P_SPIN + 2]
        c0, c1, c2 = _cx(sp0, sp1, sp2, x[0] - par[P_CENTER], x[1] - par[P_CENTER + 1],
                         x[2] - par[P_CENTER + 2])
        vr0, vr1, vr2 = _mv(A, x[3] - c0, x[4] - c1, x[5] - c2)
        as0, as1, as2 = _mv(A, sp0, sp1, sp2)
        l0, l1, l2 = (l0 - vr0) / tau, (l1 - vr1) / tau, (l2 - vr2) / tau
        g0, g1, g2 = (g0 - (w0 - as0)) / tau, (g1 - (w1 - as1)) / tau, (g2 - (w2 - as2)) / tau
    l0 = min(max(l0, -par[P_ACC]), par[P_ACC])
    l1 = min(max(l1, -par[P_ACC + 1]), par[P_ACC + 1])
    l2 = min(max(l2, -par[P_ACC + 2]), par[P_ACC + 2])
    g0 = min(max(g0, -par[P_ANG]), par[P_ANG])
    g1 = min(max(g1, -par[P_ANG + 1]), par[P_ANG + 1])
    g2 = min(max(g2, -par[P_ANG + 2]), par[P_ANG + 2])
    out[0], out[1], out[2] = x[3], x[4], x[5]
    out[3], out[4], out[5] = _mtv(A, l0 + noise[0], l1 + noise[1], l2 + noise[2])
    e0, e1, e2, qw = x[6], x[7], x[8], x[9]
    ex0, ex1, ex2 = _cx(e0, e1, e2, w0, w1, w2)
    out[6] = 0.5 * (qw * w0 + ex0)
    out[7] = 0.5 * (qw * w1 + ex1)
    out[8] = 0.5 * (qw * w2 + ex2)
    out[9] = -0.5 * (e0 * w0 + e1 * w1 + e2 * w2)
    i0, i1, i2 = par[P_INERTIA], par[P_INERTIA + 1], par[P_INERTIA + 2]
    y0, y1, y2 = _cx(w0, w1, w2, i0 * w0, i1 * w1, i2 * w2)
    out[10] = g0 + noise[3] - y0 / i0
    out[11] = g1 + noise[4] - y1 / i1
    out[12] = g2 + noise[5] - y2 / i2


@_kernel
def derivative(
    t: float, x: FloatArray, cmd: FloatArray, noise: FloatArray, par: FloatArray
) -> FloatArray:
    """``ẋ`` at ``(t, x)`` under ``cmd`` with the step's actuator noise."""
    dx = np.empty(STATE)
    _derivative_into(t, x, cmd, noise, par, np.empty((3, 3)), np.empty((3, 3)), dx)
    return dx


@_kernel
def _step_into(
    x0: FloatArray, t0: float, h: float, cmd: FloatArray, noise: FloatArray, par: FloatArray,
    work: FloatArray, A: FloatArray, R: FloatArray, out: FloatArray,
) -> None:
    """``out`` ← one RK4 step (:func:`partial_step`); ``work`` (5, 13) scratch."""
    k1, k2, k3, k4, xt = work[0], work[1], work[2], work[3], work[4]
    _derivative_into(t0, x0, cmd, noise, par, A, R, k1)
    for i in range(STATE):
        xt[i] = x0[i] + 0.5 * h * k1[i]
    _derivative_into(t0 + 0.5 * h, xt, cmd, noise, par, A, R, k2)
    for i in range(STATE):
        xt[i] = x0[i] + 0.5 * h * k2[i]
    _derivative_into(t0 + 0.5 * h, xt, cmd, noise, par, A, R, k3)
    for i in range(STATE):
        xt[i] = x0[i] + h * k3[i]
    _derivative_into(t0 + h, xt, cmd, noise, par, A, R, k4)
    h6 = h / 6.0
    for i in range(STATE):
        out[i] = x0[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    nq = math.sqrt(out[6] ** 2 + out[7] ** 2 + out[8] ** 2 + out[9] ** 2)
    for i in range(6, 10):
        out[i] /= nq


@_kernel
def partial_step(
    x0: FloatArray, t0: float, h: float, cmd: FloatArray, noise: FloatArray, par: FloatArray
) -> FloatArray:
    """One RK4 step of length ``h`` from ``(t0, x0)``, quaternion renormalized."""
    x = np.empty(STATE)
    _step_into(x0, t0, h, cmd, noise, par, np.empty((5, STATE)), np.empty((3, 3)),
               np.empty((3, 3)), x)
    return x


@_kernel
def _probe_distance(t: float, x: FloatArray, par: FloatArray, A: FloatArray,
                    R: FloatArray) -> float:
    """:func:`probe_distance` with ``A``, ``R`` (3, 3) scratch."""
    _attitude_into(x, A)
    q0, q1, q2 = _mtv(A, par[P_PROBE], par[P_PROBE + 1], par[P_PROBE + 2])
    c0, c1, c2 = par[P_CENTER], par[P_CENTER + 1], par[P_CENTER + 2]
    d0, d1, d2 = x[0] + q0 - c0, x[1] + q1 - c1, x[2] + q2 - c2
    if _rotation_into(t, par, R):
        d0, d1, d2 = _mtv(R, d0, d1, d2)
    d0 = c0 + d0 - par[P_PORT]
    d1 = c1 + d1 - par[P_PORT + 1]
    d2 = c2 + d2 - par[P_PORT + 2]
    return float(par[P_AXIS] * d0 + par[P_AXIS + 1] * d1 + par[P_AXIS + 2] * d2)


@_kernel
def probe_distance(t: float, x: FloatArray, par: FloatArray) -> float:
    """Signed distance of the probe tip from the port plane (> 0 on the approach side), m."""
    return float(_probe_distance(t, x, par, np.empty((3, 3)), np.empty((3, 3))))


@_kernel
def run_block(
    x0: FloatArray, dx0: FloatArray, j0: int, step_ns: int, n: int, seg_start: IntArray,
    seg_cmd: FloatArray, noise: FloatArray, par: FloatArray,
) -> tuple[FloatArray, FloatArray, int, FloatArray]:
    """Up to ``n`` steps from inner step ``j0`` under a schedule of commands.

    Step ``j`` (local, ``0 <= j < n``) runs from ``t = ((j0 + j) · step_ns) / 10⁹`` (s
    since the start, from the integer index, so a run cut into blocks anywhere gives the
    same bits) under ``seg_cmd[s]``, ``s`` the last segment with ``seg_start[s] <= j``
    (``seg_start[0] = 0``, increasing), with ``noise[j]``.

    Returns ``(X (n+1, 13), D (n+1, 13), n_done, dist (n+1,))``: the states at the step
    ends (``X[0] = x0``), ``D[j]`` the derivative at ``X[j]`` under the command of the
    step ending there (``D[0] = dx0``, the caller's), the steps completed before the
    probe reached the port plane (``n`` when it did not; step ``n_done`` is the one that
    crossed) and the probe's signed distances.
    """
    X = np.empty((n + 1, STATE))
    D = np.empty((n + 1, STATE))
    dist = np.empty(n + 1)
    work = np.empty((5, STATE))
    A = np.empty((3, 3))
    R = np.empty((3, 3))
    h = step_ns / 1e9
    X[0] = x0
    D[0] = dx0
    dist[0] = _probe_distance((j0 * step_ns) / 1e9, x0, par, A, R)
    done = n
    s = 0
    for j in range(n):
        while s + 1 < seg_start.size and seg_start[s + 1] <= j:
            s += 1
        cmd = seg_cmd[s]
        t = ((j0 + j) * step_ns) / 1e9
        t1 = ((j0 + j + 1) * step_ns) / 1e9
        _step_into(X[j], t, h, cmd, noise[j], par, work, A, R, X[j + 1])
        _derivative_into(t1, X[j + 1], cmd, noise[j], par, A, R, D[j + 1])
        dist[j + 1] = _probe_distance(t1, X[j + 1], par, A, R)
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
    k = kinematics_batch(np.array([t]), x.reshape(1, STATE), dx.reshape(1, STATE), par, s_b,
                         A_sb)
    return k[0][0], k[1][0], k[2][0], k[3][0], k[4][0], k[5][0], k[6][0], k[7][0], k[8][0]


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


@_kernel
def kinematics_batch(
    t: FloatArray, X: FloatArray, D: FloatArray, par: FloatArray, s_b: FloatArray,
    A_sb: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray,
           FloatArray, FloatArray, FloatArray, FloatArray]:
    """:func:`sensor_kinematics` at P points ``(t[i], X[i], D[i])``, stacked.

    Returns ``p, v, a (P, 3), A_st (P, 3, 3), omega, alpha, a_i (P, 3), A_si (P, 3, 3),
    w_si (P, 3)`` as :func:`sensor_kinematics`, and ``sigma (P, 3)``, the MRP of
    ``A_st`` (:func:`dcm_mrp`).
    """
    P = t.size
    p = np.empty((P, 3))
    v = np.empty((P, 3))
    a = np.empty((P, 3))
    A_st = np.empty((P, 3, 3))
    omega = np.empty((P, 3))
    alpha = np.empty((P, 3))
    a_i = np.empty((P, 3))
    A_si = np.empty((P, 3, 3))
    w_si = np.empty((P, 3))
    sigma = np.empty((P, 3))
    A = np.empty((3, 3))
    R = np.empty((3, 3))
    sb0, sb1, sb2 = s_b[0], s_b[1], s_b[2]
    sp0, sp1, sp2 = par[P_SPIN], par[P_SPIN + 1], par[P_SPIN + 2]
    c0, c1, c2 = par[P_CENTER], par[P_CENTER + 1], par[P_CENTER + 2]
    for i in range(P):
        x = X[i]
        _attitude_into(x, A)
        spun = _rotation_into(t[i], par, R)
        w0, w1, w2 = x[10], x[11], x[12]
        dw0, dw1, dw2 = D[i, 10], D[i, 11], D[i, 12]
        # sensor point, inertial: r_s, v_s, a_s
        q0, q1, q2 = _mtv(A, sb0, sb1, sb2)
        r0, r1, r2 = x[0] + q0, x[1] + q1, x[2] + q2
        u0, u1, u2 = _cx(w0, w1, w2, sb0, sb1, sb2)
        q0, q1, q2 = _mtv(A, u0, u1, u2)
        vs0, vs1, vs2 = x[3] + q0, x[4] + q1, x[5] + q2
        m0, m1, m2 = _cx(dw0, dw1, dw2, sb0, sb1, sb2)
        n0, n1, n2 = _cx(w0, w1, w2, u0, u1, u2)
        q0, q1, q2 = _mtv(A, m0 + n0, m1 + n1, m2 + n2)
        as0, as1, as2 = D[i, 3] + q0, D[i, 4] + q1, D[i, 5] + q2
        a_i[i, 0], a_i[i, 1], a_i[i, 2] = as0, as1, as2
        # relative to the (spinning) target, inertial axes
        e0, e1, e2 = r0 - c0, r1 - c1, r2 - c2
        y0, y1, y2 = _cx(sp0, sp1, sp2, e0, e1, e2)
        vr0, vr1, vr2 = vs0 - y0, vs1 - y1, vs2 - y2
        z0, z1, z2 = _cx(sp0, sp1, sp2, vr0, vr1, vr2)
        k0, k1, k2 = _cx(sp0, sp1, sp2, y0, y1, y2)
        ar0, ar1, ar2 = as0 - 2.0 * z0 - k0, as1 - 2.0 * z1 - k1, as2 - 2.0 * z2 - k2
        if spun:
            e0, e1, e2 = _mtv(R, e0, e1, e2)
            vr0, vr1, vr2 = _mtv(R, vr0, vr1, vr2)
            ar0, ar1, ar2 = _mtv(R, ar0, ar1, ar2)
        p[i, 0], p[i, 1], p[i, 2] = c0 + e0, c1 + e1, c2 + e2
        v[i, 0], v[i, 1], v[i, 2] = vr0, vr1, vr2
        a[i, 0], a[i, 1], a[i, 2] = ar0, ar1, ar2
        # attitudes: A_si = A_sb A_bi, A_st = A_si R
        for r in range(3):
            for col in range(3):
                A_si[i, r, col] = (A_sb[r, 0] * A[0, col] + A_sb[r, 1] * A[1, col]
                                   + A_sb[r, 2] * A[2, col])
        for r in range(3):
            for col in range(3):
                if spun:
                    A_st[i, r, col] = (A_si[i, r, 0] * R[0, col] + A_si[i, r, 1] * R[1, col]
                                       + A_si[i, r, 2] * R[2, col])
                else:
                    A_st[i, r, col] = A_si[i, r, col]
        ws0, ws1, ws2 = _mv(A_sb, w0, w1, w2)
        w_si[i, 0], w_si[i, 1], w_si[i, 2] = ws0, ws1, ws2
        ss0, ss1, ss2 = _mv(A_si[i], sp0, sp1, sp2)
        omega[i, 0], omega[i, 1], omega[i, 2] = ws0 - ss0, ws1 - ss1, ws2 - ss2
        d0, d1, d2 = _mv(A_sb, dw0, dw1, dw2)
        h0, h1, h2 = _cx(ws0, ws1, ws2, ss0, ss1, ss2)
        alpha[i, 0], alpha[i, 1], alpha[i, 2] = d0 + h0, d1 + h1, d2 + h2
        sigma[i] = dcm_mrp(A_st[i])
    return p, v, a, A_st, omega, alpha, a_i, A_si, w_si, sigma
