r"""Compiled per-epoch arithmetic of the two line-of-sight EKFs.

:mod:`visnav_estimator.ekf` and :mod:`visnav_estimator.ekf_imu` define the filters (the
models, their docstrings state the maths); this module holds the same arithmetic as
numba kernels (:func:`visnav_estimator._jit.kernel`) so that one epoch costs
microseconds: the propagation of state and covariance, the line-of-sight update with
its second-order terms, gate and Joseph form, the shadow-set switch and the published
outputs. Every kernel works on float64 arrays; the filters own the arrays and the
kernels update them in place where the docstring says so.

Transition matrix and process noise
-----------------------------------
For ``F`` held over a step ``Δt`` the filters need ``Φ = e^{FΔt}`` and
``Q_d = ∫₀^Δt e^{Fs} Q_c e^{Fᵀs} ds``. Van Loan's method obtains both from the exponential
of a ``2n × 2n`` block matrix; here they come from the two series that exponential
consists of, at a quarter of the cost and with the same accuracy::

    Φ   = Σ_{k>=0} (FΔt)^k / k!
    Q_d = Σ_{k>=1} Δt^k / k! · L^{k−1}(Q_c),   L(X) = F X + X Fᵀ

(the second is the Taylor series of the solution of ``Q̇ = F Q + Q Fᵀ + Q_c``, ``Q(0) = 0``,
which is what the Van Loan block computes). ``Δt`` is first halved ``s`` times until
``‖FΔt‖₁ <= ½`` (scaling and squaring: ``Φ(2h) = Φ(h)²``, ``Q_d(2h) = Q_d(h) + Φ(h) Q_d(h)
Φ(h)ᵀ``); after that each term is at most ``½/k`` (``Φ``) or ``1/k`` (``Q_d``) of the one
before, so each series stops at the first term whose largest entry is below the resolution of
double precision (``2⁻⁵²``) relative to the sum's largest entry, with a remainder of the
same order. The filters' ``F`` is sparse (the rows of the biases,
the columns of the position are zero); the series' products run over its nonzero
entries only. The remainder argument holds in the 1- and ∞-norms, so the scaling uses
the larger of the two and the stopping test compares largest entries.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from visnav_estimator._jit import kernel
from visnav_estimator.shared_kernels import cholesky_factor, dcm

__all__ = [
    "all_finite",
    "check_epoch",
    "epoch_times",
    "imu_epoch",
    "imu_jacobian",
    "imu_output",
    "imu_propagate",
    "imu_retro_terms",
    "imu_step",
    "imu_transition",
    "los_prediction",
    "los_update",
    "mrp_exp_step",
    "output_state",
    "phi_qd",
    "rotation_integrals",
    "second_order_applies",
    "second_order_terms",
    "shadow_switch",
    "tangent_frames",
    "warm_up",
    "zero_accel_epoch",
    "zero_accel_jacobian",
    "zero_accel_output",
    "zero_accel_propagate",
    "zero_accel_step",
    "zero_accel_transition",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Series terms below this fraction of the sum's largest entry end the series (the
#: double-precision resolution; see the module docstring).
_SERIES_TOLERANCE = 2.0**-52

#: Status codes of :func:`los_update`.
UPDATE_OK = 0
UPDATE_NONE_ACCEPTED = 1
UPDATE_ZERO_RANGE = 2
UPDATE_NOT_POSITIVE_DEFINITE = 3


#: Layout of the IMU model vector ``u`` (17,) the IMU kernels take: the held sample, the
#: gravity and the noise of :class:`visnav_estimator.ekf_imu.ImuEkf` in one array.
IMU_ACCEL = slice(0, 3)  # specific force of the held sample, sensor frame, m/s²
IMU_GYRO = slice(3, 6)  # angular rate of the held sample, sensor frame, rad/s
IMU_GRAVITY = slice(6, 9)  # gravity, target frame, m/s²
IMU_ACCEL_VAR = slice(9, 12)  # N_a², (m/s²)²/Hz
IMU_GYRO_VAR = slice(12, 15)  # N_g², (rad/s)²/Hz
IMU_Q_ACCEL_BIAS = 15  # m²/s⁵
IMU_Q_GYRO_BIAS = 16  # rad²/s³
IMU_MODEL_SIZE = 17

#: What :func:`los_update` returns: ``(status, accepted, beacon_nis, e, H, S, K, nis, x⁺,
#: P⁺)``; the epoch kernels append the new filter time.
UpdateResult = tuple[
    int, BoolArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, float,
    FloatArray, FloatArray,
]
EpochResult = tuple[
    int, BoolArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, float,
    FloatArray, FloatArray, float,
]
#: What :func:`zero_accel_step` and :func:`imu_step` return: ``(status, n_accepted, nis,
#: dof, t, x⁺, P⁺, out (12,), P_out (12, 12))``.
StepResult = tuple[int, int, float, int, float, FloatArray, FloatArray, FloatArray, FloatArray]


# ---------------------------------------------------------------------------- MRP maths
@kernel
def _dcm(s: FloatArray) -> FloatArray:
    """``A(σ)`` (eq. 4.14) of a (3,) MRP vector, (3, 3)."""
    A = np.empty((3, 3))
    dcm(s[0], s[1], s[2], A)
    return A


@kernel
def _mrp_B(s: FloatArray) -> FloatArray:
    """``B(σ) = (1 − σᵀσ) I + 2[σ×] + 2σσᵀ`` (eq. 4.16), (3, 3)."""
    s0, s1, s2 = s[0], s[1], s[2]
    ss = s0 * s0 + s1 * s1 + s2 * s2
    B = np.empty((3, 3))
    B[0, 0] = 1.0 - ss + 2.0 * s0 * s0
    B[1, 1] = 1.0 - ss + 2.0 * s1 * s1
    B[2, 2] = 1.0 - ss + 2.0 * s2 * s2
    B[0, 1] = 2.0 * (s0 * s1 - s2)
    B[1, 0] = 2.0 * (s0 * s1 + s2)
    B[0, 2] = 2.0 * (s0 * s2 + s1)
    B[2, 0] = 2.0 * (s0 * s2 - s1)
    B[1, 2] = 2.0 * (s1 * s2 - s0)
    B[2, 1] = 2.0 * (s1 * s2 + s0)
    return B


@kernel
def _mrp_M(s: FloatArray) -> FloatArray:
    """``M(σ) = 4 Bᵀ(σ)/(1 + σᵀσ)²`` (eq. 4.29), (3, 3)."""
    ss = s[0] * s[0] + s[1] * s[1] + s[2] * s[2]
    k = 4.0 / ((1.0 + ss) * (1.0 + ss))
    B = _mrp_B(s)
    M = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            M[i, j] = k * B[j, i]
    return M


@kernel
def _rate_jacobian(s: FloatArray, w: FloatArray, out: FloatArray) -> None:
    """``∂σ̇/∂σ = ½(−ωσᵀ − [ω×] + (σᵀω) I + σωᵀ)`` (eq. 5.18) into ``out`` (3, 3)."""
    sw = s[0] * w[0] + s[1] * w[1] + s[2] * w[2]
    for i in range(3):
        for j in range(3):
            out[i, j] = 0.5 * (s[i] * w[j] - w[i] * s[j])
        out[i, i] += 0.5 * sw
    out[0, 1] += 0.5 * w[2]
    out[0, 2] -= 0.5 * w[1]
    out[1, 0] -= 0.5 * w[2]
    out[1, 2] += 0.5 * w[0]
    out[2, 0] += 0.5 * w[1]
    out[2, 1] -= 0.5 * w[0]


@kernel
def mrp_exp_step(s: FloatArray, w: FloatArray, dt: float) -> FloatArray:
    """MRPs after a constant body rate ``w`` for ``dt``: ``A(σ') = exp(−[ω×]dt) A(σ)``.

    Same formula as :func:`visnav_estimator.ekf.mrp_exp_step` (composition with the MRP
    ``tan(|ω|dt/4) ω/|ω|`` of the increment, eq. 4.24); no shadow switch.
    """
    wn = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    angle = wn * dt
    if abs(angle) < 1e-4:
        k = 0.25 * dt * (1.0 + angle * angle / 48.0)
    else:
        k = math.tan(0.25 * angle) / wn
    d0, d1, d2 = w[0] * k, w[1] * k, w[2] * k
    ss = s[0] * s[0] + s[1] * s[1] + s[2] * s[2]
    dd = d0 * d0 + d1 * d1 + d2 * d2
    den = 1.0 + ss * dd - 2.0 * (s[0] * d0 + s[1] * d1 + s[2] * d2)
    out = np.empty(3)
    c0 = d1 * s[2] - d2 * s[1]
    c1 = d2 * s[0] - d0 * s[2]
    c2 = d0 * s[1] - d1 * s[0]
    out[0] = ((1.0 - ss) * d0 + (1.0 - dd) * s[0] - 2.0 * c0) / den
    out[1] = ((1.0 - ss) * d1 + (1.0 - dd) * s[1] - 2.0 * c1) / den
    out[2] = ((1.0 - ss) * d2 + (1.0 - dd) * s[2] - 2.0 * c2) / den
    return out


@kernel
def tangent_frames(b: FloatArray) -> FloatArray:
    """Orthonormal bases (N, 2, 3) normal to unit vectors ``b`` (N, 3) (Duff et al. 2017)."""
    n = b.shape[0]
    T = np.empty((n, 2, 3))
    for i in range(n):
        x, y, z = b[i, 0], b[i, 1], b[i, 2]
        sign = 1.0 if z >= 0.0 else -1.0
        a = -1.0 / (sign + z)
        c = x * y * a
        T[i, 0, 0] = 1.0 + sign * x * x * a
        T[i, 0, 1] = sign * c
        T[i, 0, 2] = -sign * x
        T[i, 1, 0] = c
        T[i, 1, 1] = sign + y * y * a
        T[i, 1, 2] = -y
    return T


@kernel
def los_prediction(
    p: FloatArray, s: FloatArray, X: FloatArray, h: FloatArray, H: FloatArray
) -> bool:
    """``h_i = A(σ) r_i`` (N, 3) and ``H_i = [∂h_i/∂p, ∂h_i/∂σ]`` (N, 3, 6) into ``h``, ``H``.

    ``∂h/∂p = (h rᵀ − A)/ρ`` and ``∂h/∂σ = [h×] M(σ)`` (eq. 4.22, 4.29). Returns False when
    the sensor sits on a beacon (zero range), leaving ``h``, ``H`` partly written.
    """
    A = _dcm(s)
    M = _mrp_M(s)
    for i in range(X.shape[0]):
        d0, d1, d2 = X[i, 0] - p[0], X[i, 1] - p[1], X[i, 2] - p[2]
        rho = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if not rho > 0.0:
            return False
        r0, r1, r2 = d0 / rho, d1 / rho, d2 / rho
        for a in range(3):
            h[i, a] = A[a, 0] * r0 + A[a, 1] * r1 + A[a, 2] * r2
        h0, h1, h2 = h[i, 0], h[i, 1], h[i, 2]
        for a in range(3):
            ha = h[i, a]
            H[i, a, 0] = (ha * r0 - A[a, 0]) / rho
            H[i, a, 1] = (ha * r1 - A[a, 1]) / rho
            H[i, a, 2] = (ha * r2 - A[a, 2]) / rho
        # [h×] M
        for j in range(3):
            m0, m1, m2 = M[0, j], M[1, j], M[2, j]
            H[i, 0, 3 + j] = -h2 * m1 + h1 * m2
            H[i, 1, 3 + j] = h2 * m0 - h0 * m2
            H[i, 2, 3 + j] = -h1 * m0 + h0 * m1
    return True


@kernel
def rotation_integrals(w: FloatArray, dt: float) -> tuple[FloatArray, FloatArray]:
    """``Γ₁``, ``Γ₂`` of :func:`visnav_estimator.ekf_imu.rotation_integrals` (3, 3) each."""
    wn = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    th = wn * dt
    if abs(th) < 1e-2:
        t2 = th * th
        c1 = dt * dt * (0.5 - t2 / 24.0 + t2 * t2 / 720.0)
        c2 = dt**3 * (1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0)
        c3 = dt**4 * (1.0 / 24.0 - t2 / 720.0 + t2 * t2 / 40320.0)
    else:
        c1 = (1.0 - math.cos(th)) / wn**2
        c2 = (th - math.sin(th)) / wn**3
        c3 = (0.5 * th * th - 1.0 + math.cos(th)) / wn**4
    W = np.zeros((3, 3))
    W[0, 1], W[0, 2], W[1, 2] = -w[2], w[1], -w[0]
    W[1, 0], W[2, 0], W[2, 1] = w[2], -w[1], w[0]
    W2 = W @ W
    G1 = c1 * W + c2 * W2
    G2 = c2 * W + c3 * W2
    for i in range(3):
        G1[i, i] += dt
        G2[i, i] += 0.5 * dt * dt
    return G1, G2


# ---------------------------------------------------------------------------- products
@kernel
def _norm1(A: FloatArray) -> float:
    """Largest absolute column sum."""
    best = 0.0
    for j in range(A.shape[1]):
        col = 0.0
        for i in range(A.shape[0]):
            col += abs(A[i, j])
        best = max(best, col)
    return best


@kernel
def phi_qd(F: FloatArray, Qc: FloatArray, dt: float) -> tuple[FloatArray, FloatArray]:
    """``Φ = e^{FΔt}`` and ``Q_d = ∫₀^Δt e^{Fs} Q_c e^{Fᵀs} ds`` (module docstring)."""
    n = F.shape[0]
    norm = max(_norm1(F), _norm1(F.T)) * abs(dt)
    s = 0
    if norm > 0.5:
        s = int(math.ceil(math.log2(norm / 0.5)))  # noqa: RUF046 (an int for numba too)
    h = dt / 2.0**s
    # Nonzero entries of F h: the products below run over them only.
    nz_i = np.empty(n * n, dtype=np.int64)
    nz_j = np.empty(n * n, dtype=np.int64)
    nz_v = np.empty(n * n)
    nnz = 0
    Phi = np.eye(n)
    T = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            v = F[i, j]
            if v != 0.0:
                nz_i[nnz], nz_j[nnz], nz_v[nnz] = i, j, v * h
                nnz += 1
                T[i, j] = v * h
                Phi[i, j] += v * h
    Y = (0.5 * h) * (Qc + Qc.T)
    Qd = Y.copy()
    phi_max = 0.0
    qd_max = 0.0
    for i in range(n):
        for j in range(n):
            phi_max = max(phi_max, abs(Phi[i, j]))
            qd_max = max(qd_max, abs(Qd[i, j]))
    Tn = np.empty((n, n))
    Z = np.empty((n, n))
    t_done = False
    for k in range(2, 60):
        inv_k = 1.0 / k
        if not t_done:
            Tn[:, :] = 0.0
            for e in range(nnz):
                i, j, v = nz_i[e], nz_j[e], nz_v[e]
                for c in range(n):
                    Tn[i, c] += v * T[j, c]
            t_max = 0.0
            for i in range(n):
                for j in range(n):
                    tv = Tn[i, j] * inv_k
                    T[i, j] = tv
                    Phi[i, j] += tv
                    t_max = max(t_max, abs(tv))
            t_done = t_max <= _SERIES_TOLERANCE * phi_max
        Z[:, :] = 0.0
        for e in range(nnz):
            i, j, v = nz_i[e], nz_j[e], nz_v[e]
            for c in range(n):
                Z[i, c] += v * Y[j, c]
        y_max = 0.0
        for i in range(n):  # Y and Qd stay exactly symmetric: fill both triangles at once
            for j in range(i, n):
                yv = (Z[i, j] + Z[j, i]) * inv_k
                Y[i, j] = yv
                Y[j, i] = yv
                Qd[i, j] += yv
                if j != i:
                    Qd[j, i] += yv
                y_max = max(y_max, abs(yv))
        if t_done and y_max <= _SERIES_TOLERANCE * qd_max:
            break
    for _ in range(s):
        W = Phi @ Qd
        Qd = Qd + W @ Phi.T
        Phi = Phi @ Phi
        for i in range(n):
            for j in range(i + 1, n):
                v = 0.5 * (Qd[i, j] + Qd[j, i])
                Qd[i, j] = v
                Qd[j, i] = v
    return Phi, Qd


@kernel
def _propagate_covariance(P: FloatArray, Phi: FloatArray, Qd: FloatArray) -> None:
    """``P ← Φ P Φᵀ + Q_d`` in place, symmetrized."""
    n = P.shape[0]
    out = (Phi @ P) @ Phi.T
    for i in range(n):
        for j in range(i, n):
            v = 0.5 * (out[i, j] + out[j, i]) + 0.5 * (Qd[i, j] + Qd[j, i])
            P[i, j] = v
            P[j, i] = v


@kernel
def shadow_switch(x: FloatArray, P: FloatArray) -> bool:
    """Switch ``σ = x[3:6]`` to its shadow set when ``|σ| > 1``, with ``P → T P Tᵀ``.

    ``T`` is the identity but for ``∂σˢ/∂σ = (2σσᵀ − |σ|² I)/|σ|⁴`` in the attitude block.
    In place; returns whether it switched.
    """
    s0, s1, s2 = x[3], x[4], x[5]
    ss = s0 * s0 + s1 * s1 + s2 * s2
    if ss <= 1.0:
        return False
    n = P.shape[0]
    J = np.empty((3, 3))
    sv = (s0, s1, s2)
    for i in range(3):
        for j in range(3):
            J[i, j] = 2.0 * sv[i] * sv[j] / (ss * ss)
        J[i, i] -= ss / (ss * ss)
    x[3], x[4], x[5] = -s0 / ss, -s1 / ss, -s2 / ss
    rows = np.empty((3, n))
    for i in range(3):
        for j in range(n):
            rows[i, j] = J[i, 0] * P[3, j] + J[i, 1] * P[4, j] + J[i, 2] * P[5, j]
    for i in range(3):
        for j in range(n):
            P[3 + i, j] = rows[i, j]
    cols = np.empty((n, 3))
    for i in range(n):
        for j in range(3):
            cols[i, j] = P[i, 3] * J[j, 0] + P[i, 4] * J[j, 1] + P[i, 5] * J[j, 2]
    for i in range(n):
        for j in range(3):
            P[i, 3 + j] = cols[i, j]
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = v
            P[j, i] = v
    return True


# ---------------------------------------------------------------------------- dynamics
@kernel
def zero_accel_jacobian(x: FloatArray) -> FloatArray:
    """``F`` (12, 12) of the zero-acceleration model (eq. 5.17–5.18) at ``x``."""
    F = np.zeros((12, 12))
    for i in range(3):
        F[i, 6 + i] = 1.0
    _rate_jacobian(x[3:6], x[9:12], F[3:6, 3:6])
    B = _mrp_B(x[3:6])
    for i in range(3):
        for j in range(3):
            F[3 + i, 9 + j] = 0.25 * B[i, j]
    return F


@kernel
def zero_accel_transition(
    x: FloatArray, dt: float, q_velocity: float, q_rate: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Exact state at ``t + dt`` (12,), ``Φ`` and ``Q_d`` (12, 12) of the mid-step ``F``."""
    x_new = x.copy()
    for i in range(3):
        x_new[i] = x[i] + x[6 + i] * dt
    x_new[3:6] = mrp_exp_step(x[3:6], x[9:12], dt)
    x_mid = x.copy()
    x_mid[3:6] = mrp_exp_step(x[3:6], x[9:12], 0.5 * dt)
    Qc = np.zeros((12, 12))
    for i in range(3):
        Qc[6 + i, 6 + i] = q_velocity
        Qc[9 + i, 9 + i] = q_rate
    Phi, Qd = phi_qd(zero_accel_jacobian(x_mid), Qc, dt)
    return x_new, Phi, Qd


@kernel
def zero_accel_propagate(
    x: FloatArray, P: FloatArray, dt: float, q_velocity: float, q_rate: float
) -> None:
    """Propagate ``x`` (12,) and ``P`` (12, 12) by ``dt`` in place (then the shadow set)."""
    x_new, Phi, Qd = zero_accel_transition(x, dt, q_velocity, q_rate)
    x[:] = x_new
    _propagate_covariance(P, Phi, Qd)
    shadow_switch(x, P)


@kernel
def imu_jacobian(x: FloatArray, accel: FloatArray, gyro: FloatArray) -> FloatArray:
    """``F`` (15, 15) of the VisNav/IMU model (eq. 5.24–5.25) for the held sample."""
    f = accel - x[9:12]
    w = gyro - x[12:15]
    s = x[3:6]
    A = _dcm(s)
    B = _mrp_B(s)
    M = _mrp_M(s)
    F = np.zeros((15, 15))
    for i in range(3):
        F[i, 6 + i] = 1.0
    _rate_jacobian(s, w, F[3:6, 3:6])
    # [f×] M
    fM = np.empty((3, 3))
    for j in range(3):
        fM[0, j] = -f[2] * M[1, j] + f[1] * M[2, j]
        fM[1, j] = f[2] * M[0, j] - f[0] * M[2, j]
        fM[2, j] = -f[1] * M[0, j] + f[0] * M[1, j]
    for i in range(3):
        for j in range(3):
            F[3 + i, 12 + j] = -0.25 * B[i, j]
            F[6 + i, 3 + j] = -(A[0, i] * fM[0, j] + A[1, i] * fM[1, j] + A[2, i] * fM[2, j])
            F[6 + i, 9 + j] = -A[j, i]
    return F


@kernel
def imu_transition(
    x: FloatArray, dt: float, u: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Exact state at ``t + dt`` (15,) for the held sample, ``Φ`` and ``Q_d`` (15, 15).

    ``u`` is the IMU model vector (``IMU_*`` layout);
    ``Q_c = G diag(0, N_g², N_a², q_ba I, q_bg I) Gᵀ`` at the mid-step attitude.
    """
    accel, gyro, gravity = u[IMU_ACCEL], u[IMU_GYRO], u[IMU_GRAVITY]
    accel_var, gyro_var = u[IMU_ACCEL_VAR], u[IMU_GYRO_VAR]
    f = accel - x[9:12]
    w = gyro - x[12:15]
    s = x[3:6]
    A = _dcm(s)
    G1, G2 = rotation_integrals(w, dt)
    g1f = G1 @ f
    g2f = G2 @ f
    x_new = x.copy()
    for i in range(3):
        At_g2f = A[0, i] * g2f[0] + A[1, i] * g2f[1] + A[2, i] * g2f[2]
        At_g1f = A[0, i] * g1f[0] + A[1, i] * g1f[1] + A[2, i] * g1f[2]
        x_new[i] = x[i] + x[6 + i] * dt + At_g2f + 0.5 * dt * dt * gravity[i]
        x_new[6 + i] = x[6 + i] + At_g1f + dt * gravity[i]
    x_new[3:6] = mrp_exp_step(s, w, dt)
    x_mid = x.copy()
    x_mid[3:6] = mrp_exp_step(s, w, 0.5 * dt)
    F = imu_jacobian(x_mid, accel, gyro)
    Qc = np.zeros((15, 15))
    for i in range(3):
        for j in range(3):
            qa = 0.0
            qg = 0.0
            for k in range(3):
                # Aᵀ diag(N_a²) A and (¼B) diag(N_g²) (¼B)ᵀ with Aᵀ = −F[6:9, 9:12],
                # ¼B = −F[3:6, 12:15].
                qa += F[6 + i, 9 + k] * accel_var[k] * F[6 + j, 9 + k]
                qg += F[3 + i, 12 + k] * gyro_var[k] * F[3 + j, 12 + k]
            Qc[6 + i, 6 + j] = qa
            Qc[3 + i, 3 + j] = qg
        Qc[9 + i, 9 + i] = u[IMU_Q_ACCEL_BIAS]
        Qc[12 + i, 12 + i] = u[IMU_Q_GYRO_BIAS]
    Phi, Qd = phi_qd(F, Qc, dt)
    return x_new, Phi, Qd


@kernel
def imu_propagate(x: FloatArray, P: FloatArray, dt: float, u: FloatArray) -> None:
    """Propagate ``x`` (15,) and ``P`` (15, 15) by ``dt`` in place (then the shadow set);
    ``u`` is the IMU model vector."""
    x_new, Phi, Qd = imu_transition(x, dt, u)
    x[:] = x_new
    _propagate_covariance(P, Phi, Qd)
    shadow_switch(x, P)


@kernel
def imu_retro_terms(x: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``ω̂``, ``Aᵀ f̂ + g`` and its rate ``Aᵀ(ω̂ × f̂)`` for the held sample (3,) each."""
    gravity = u[IMU_GRAVITY]
    f = u[IMU_ACCEL] - x[9:12]
    w = u[IMU_GYRO] - x[12:15]
    A = _dcm(x[3:6])
    wf = np.empty(3)
    wf[0] = w[1] * f[2] - w[2] * f[1]
    wf[1] = w[2] * f[0] - w[0] * f[2]
    wf[2] = w[0] * f[1] - w[1] * f[0]
    acc = np.empty(3)
    jerk = np.empty(3)
    for i in range(3):
        acc[i] = A[0, i] * f[0] + A[1, i] * f[1] + A[2, i] * f[2] + gravity[i]
        jerk[i] = A[0, i] * wf[0] + A[1, i] * wf[1] + A[2, i] * wf[2]
    return w, acc, jerk


# ---------------------------------------------------------------------------- update
@kernel
def _retrodict(
    x: FloatArray,
    tau: FloatArray,
    w: FloatArray,
    acc: FloatArray,
    jerk: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """``p_i = p + τv + τ²/2 a + τ³/6 j`` and ``σ_i = σ ⊗ exp(w τ)`` (N, 3) each."""
    n = tau.shape[0]
    p = np.empty((n, 3))
    s = np.empty((n, 3))
    for i in range(n):
        t = tau[i]
        for a in range(3):
            p[i, a] = x[a] + t * x[6 + a] + (0.5 * t * t) * acc[a] + (t**3 / 6.0) * jerk[a]
        s[i, :] = mrp_exp_step(x[3:6], w, t)
    return p, s


@kernel
def second_order_applies(
    p: FloatArray,
    P: FloatArray,
    X: FloatArray,
    sigma_min: float,
    threshold: float,
    max_relative: float,
) -> bool:
    """Whether ``threshold·σ_min <= tr(P_pp)/min ρ² <= max_relative²`` (see ``ekf``)."""
    best = math.inf
    for i in range(X.shape[0]):
        d0, d1, d2 = X[i, 0] - p[0], X[i, 1] - p[1], X[i, 2] - p[2]
        best = min(best, d0 * d0 + d1 * d1 + d2 * d2)
    rel = (P[0, 0] + P[1, 1] + P[2, 2]) / best
    return bool(threshold * sigma_min <= rel <= max_relative * max_relative)


@kernel
def second_order_terms(
    x6: FloatArray, P6: FloatArray, T: FloatArray, X: FloatArray, step: float
) -> tuple[FloatArray, FloatArray, bool]:
    """Mean shift ``½tr(G_k P₆)`` (N, 2) and covariance ``½tr(G_k P₆ G_l P₆)`` (2N, 2N).

    ``G_k`` is the Hessian of residual component ``k`` of ``T h(p, σ)``, by central
    differences of the analytic Jacobian with steps ``step·√P₆[j, j]``. The flag is False
    when a perturbed pose sits on a beacon.
    """
    n_b = X.shape[0]
    m = 2 * n_b
    G = np.empty((m, 6, 6))
    hp = np.empty((n_b, 3))
    hm = np.empty((n_b, 3))
    Hp = np.empty((n_b, 3, 6))
    Hm = np.empty((n_b, 3, 6))
    xp = np.empty(6)
    xm = np.empty(6)
    for j in range(6):
        dj = step * math.sqrt(P6[j, j])
        for q in range(6):
            xp[q] = x6[q]
            xm[q] = x6[q]
        xp[j] += dj
        xm[j] -= dj
        if not los_prediction(xp[0:3], xp[3:6], X, hp, Hp):
            return np.zeros((n_b, 2)), np.zeros((m, m)), False
        if not los_prediction(xm[0:3], xm[3:6], X, hm, Hm):
            return np.zeros((n_b, 2)), np.zeros((m, m)), False
        inv = 1.0 / (2.0 * dj)
        for i in range(n_b):
            for r in range(2):
                for a in range(6):
                    acc = 0.0
                    for c in range(3):
                        acc += T[i, r, c] * (Hp[i, c, a] - Hm[i, c, a])
                    G[2 * i + r, a, j] = acc * inv
    GP = np.empty((m, 6, 6))
    Gs = np.empty((6, 6))
    dh = np.empty((n_b, 2))
    for k in range(m):
        for a in range(6):
            for c in range(6):
                Gs[a, c] = 0.5 * (G[k, a, c] + G[k, c, a])
        GP[k] = Gs @ P6
        tr = 0.0
        for a in range(6):
            tr += GP[k, a, a]
        dh[k // 2, k % 2] = 0.5 * tr
    dS = np.empty((m, m))
    for k in range(m):
        for q in range(k, m):
            acc = 0.0
            for a in range(6):
                for c in range(6):
                    acc += GP[k, a, c] * GP[q, c, a]
            dS[k, q] = 0.5 * acc
            dS[q, k] = 0.5 * acc
    return dh, dS, True


@kernel
def _cholesky_solve(S: FloatArray, rhs: FloatArray) -> tuple[FloatArray, bool]:
    """Solve ``S Y = rhs`` for symmetric positive definite ``S`` (m, m); False if not SPD."""
    m = S.shape[0]
    L = np.zeros((m, m))
    if not cholesky_factor(S, L):
        return rhs.copy(), False
    Y = rhs.copy()
    c = Y.shape[1]
    for i in range(m):  # L z = rhs
        for k in range(i):
            lik = L[i, k]
            for q in range(c):
                Y[i, q] -= lik * Y[k, q]
        inv = 1.0 / L[i, i]
        for q in range(c):
            Y[i, q] *= inv
    for i in range(m - 1, -1, -1):  # Lᵀ y = z
        for k in range(i + 1, m):
            lki = L[k, i]
            for q in range(c):
                Y[i, q] -= lki * Y[k, q]
        inv = 1.0 / L[i, i]
        for q in range(c):
            Y[i, q] *= inv
    return Y, True


@kernel
def los_update(
    x: FloatArray,
    P: FloatArray,
    b: FloatArray,
    sig: FloatArray,
    X: FloatArray,
    tau: FloatArray,
    F: FloatArray,
    w_ret: FloatArray,
    acc: FloatArray,
    jerk: FloatArray,
    gate: float,
    use_gate: bool,
    so_threshold: float,
    so_max_relative: float,
    so_step: float,
) -> UpdateResult:
    """One gated line-of-sight update (the maths of :meth:`visnav_estimator.ekf.LosEkf.update_los`).

    Args:
        x, P: prior state (n,) and covariance (n, n) at the filter's time (not modified).
        b, sig, X: measured unit vectors (N, 3), 1-sigma (N,), beacon positions (N, 3).
        tau: (N,) sample time minus filter time, <= 0 (all zero: no retrodiction).
        F: (n, n) ``∂f/∂x`` at ``x`` (used when some ``τ != 0``).
        w_ret, acc, jerk: rate (sensor frame), acceleration and its rate (target frame)
            carrying the pose back to ``τ`` (zero ``acc``, ``jerk`` for the zero-acceleration
            model).
        gate: per-beacon 2-dof NIS threshold; ``use_gate`` False accepts every beacon.
        so_threshold, so_max_relative, so_step: second-order criteria and step.

    Returns:
        ``(status, accepted (N,), beacon_nis (N,), e (2M,), H (2M, n), S (2M, 2M),
        K (n, 2M), nis, x⁺ (n,), P⁺ (n, n))``; status is :data:`UPDATE_OK`,
        :data:`UPDATE_NONE_ACCEPTED` (``x⁺``, ``P⁺`` are the prior), :data:`UPDATE_ZERO_RANGE`
        or :data:`UPDATE_NOT_POSITIVE_DEFINITE`.
    """
    n = x.shape[0]
    n_b = b.shape[0]
    m_all = 2 * n_b
    T = tangent_frames(b)
    h0 = np.empty((n_b, 3))
    H0 = np.empty((n_b, 3, 6))
    accepted = np.ones(n_b, dtype=np.bool_)
    beacon_nis = np.zeros(n_b)
    if not los_prediction(x[0:3], x[3:6], X, h0, H0):
        return (
            UPDATE_ZERO_RANGE, accepted, beacon_nis, np.zeros(0), np.zeros((0, n)),
            np.zeros((0, 0)), np.zeros((n, 0)), 0.0, x.copy(), P.copy(),
        )
    any_tau = False
    for i in range(n_b):
        if tau[i] != 0.0:
            any_tau = True
    # T_i H_i, stacked (2N, 6)
    TH = np.empty((m_all, 6))
    for i in range(n_b):
        for r in range(2):
            for a in range(6):
                TH[2 * i + r, a] = T[i, r, 0] * H0[i, 0, a] + T[i, r, 1] * H0[i, 1, a] + (
                    T[i, r, 2] * H0[i, 2, a]
                )
    Hflat = np.zeros((m_all, n))
    h = h0
    F6 = np.ascontiguousarray(F[0:6, :])
    F6F = F6 @ F
    if any_tau:
        # H_i Φ(τ_i) with Φ(τ) = I + Fτ + F²τ²/2 (first six rows).
        THF = TH @ F6
        THFF = TH @ F6F
        p_i, s_i = _retrodict(x, tau, w_ret, acc, jerk)
        h = np.empty((n_b, 3))
        for i in range(n_b):
            d0, d1, d2 = X[i, 0] - p_i[i, 0], X[i, 1] - p_i[i, 1], X[i, 2] - p_i[i, 2]
            rho = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            A = _dcm(s_i[i])
            for a in range(3):
                h[i, a] = (A[a, 0] * d0 + A[a, 1] * d1 + A[a, 2] * d2) / rho
            t = tau[i]
            half_t2 = 0.5 * t * t
            for r in range(2 * i, 2 * i + 2):
                for c in range(n):
                    Hflat[r, c] = t * THF[r, c] + half_t2 * THFF[r, c]
                for a in range(6):
                    Hflat[r, a] += TH[r, a]
    else:
        for r in range(m_all):
            for a in range(6):
                Hflat[r, a] = TH[r, a]
    e_all = np.empty(m_all)
    for i in range(n_b):
        for r in range(2):
            e_all[2 * i + r] = (
                T[i, r, 0] * (b[i, 0] - h[i, 0])
                + T[i, r, 1] * (b[i, 1] - h[i, 1])
                + T[i, r, 2] * (b[i, 2] - h[i, 2])
            )
    var = np.empty(m_all)
    sigma_min = math.inf
    for i in range(n_b):
        var[2 * i] = sig[i] * sig[i]
        var[2 * i + 1] = sig[i] * sig[i]
        sigma_min = min(sigma_min, sig[i])
    PHt_all = P @ Hflat.T
    S_all = Hflat @ PHt_all
    for k in range(m_all):
        S_all[k, k] += var[k]
    second = second_order_applies(x[0:3], P, X, sigma_min, so_threshold, so_max_relative)
    dS = np.zeros((m_all, m_all))
    if second:
        x6 = x[0:6].copy()
        P6 = np.empty((6, 6))
        if any_tau:
            tau_m = np.empty(1)
            tau_m[0] = np.mean(tau)
            tm = tau_m[0]
            p_m, s_m = _retrodict(x, tau_m, w_ret, acc, jerk)
            x6[0:3] = p_m[0]
            x6[3:6] = s_m[0]
            Phi6 = tm * F6 + (0.5 * tm * tm) * F6F
            for a in range(6):
                Phi6[a, a] += 1.0
            P6 = Phi6 @ P @ Phi6.T
        else:
            for a in range(6):
                for c in range(6):
                    P6[a, c] = P[a, c]
        dh, dS, ok = second_order_terms(x6, P6, T, X, so_step)
        if not ok:
            return (
                UPDATE_ZERO_RANGE, accepted, beacon_nis, np.zeros(0), np.zeros((0, n)),
                np.zeros((0, 0)), np.zeros((n, 0)), 0.0, x.copy(), P.copy(),
            )
        for i in range(n_b):
            e_all[2 * i] -= dh[i, 0]
            e_all[2 * i + 1] -= dh[i, 1]
        S_all += dS
    n_acc = 0
    for i in range(n_b):
        a_ = S_all[2 * i, 2 * i]
        c_ = S_all[2 * i, 2 * i + 1]
        d_ = S_all[2 * i + 1, 2 * i + 1]
        e0, e1 = e_all[2 * i], e_all[2 * i + 1]
        beacon_nis[i] = (d_ * e0 * e0 - 2.0 * c_ * e0 * e1 + a_ * e1 * e1) / (a_ * d_ - c_ * c_)
        accepted[i] = (not use_gate) or beacon_nis[i] <= gate
        if accepted[i]:
            n_acc += 1
    if n_acc == 0:
        return (
            UPDATE_NONE_ACCEPTED, accepted, beacon_nis, np.zeros(0), np.zeros((0, n)),
            np.zeros((0, 0)), np.zeros((n, 0)), 0.0, x.copy(), P.copy(),
        )
    m = 2 * n_acc
    rows = np.empty(m, dtype=np.int64)
    k = 0
    for i in range(n_b):
        if accepted[i]:
            rows[k] = 2 * i
            rows[k + 1] = 2 * i + 1
            k += 2
    e = np.empty(m)
    H = np.empty((m, n))
    S = np.empty((m, m))
    R = np.empty(m)
    dSs = np.empty((m, m))
    rhs = np.empty((m, n + 1))
    for a in range(m):
        ra = rows[a]
        e[a] = e_all[ra]
        R[a] = var[ra]
        for c in range(n):
            H[a, c] = Hflat[ra, c]
            rhs[a, c] = PHt_all[c, ra]
        rhs[a, n] = e_all[ra]
        for c in range(m):
            S[a, c] = S_all[ra, rows[c]]
            dSs[a, c] = dS[ra, rows[c]]
    Y, ok = _cholesky_solve(S, rhs)
    if not ok:
        return (
            UPDATE_NOT_POSITIVE_DEFINITE, accepted, beacon_nis, e, H, S, np.zeros((n, m)),
            0.0, x.copy(), P.copy(),
        )
    K = np.empty((n, m))
    nis = 0.0
    for a in range(m):
        for c in range(n):
            K[c, a] = Y[a, c]
        nis += e[a] * Y[a, n]
    if not nis >= 0.0:
        return (
            UPDATE_NOT_POSITIVE_DEFINITE, accepted, beacon_nis, e, H, S, K, nis,
            x.copy(), P.copy(),
        )
    IKH = np.eye(n) - K @ H
    KR = K * R
    if second:
        KR = KR + K @ dSs
    KRK = KR @ K.T
    P_new = IKH @ P @ IKH.T + KRK
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (P_new[i, j] + P_new[j, i])
            P_new[i, j] = v
            P_new[j, i] = v
    x_new = x + K @ e
    shadow_switch(x_new, P_new)
    return UPDATE_OK, accepted, beacon_nis, e, H, S, K, nis, x_new, P_new


# ---------------------------------------------------------------------------- epochs
@kernel
def zero_accel_epoch(
    x: FloatArray,
    P: FloatArray,
    t: float,
    times: FloatArray,
    b: FloatArray,
    sig: FloatArray,
    X: FloatArray,
    q_velocity: float,
    q_rate: float,
    gate: float,
    use_gate: bool,
    so_threshold: float,
    so_max_relative: float,
    so_step: float,
) -> EpochResult:
    """One zero-acceleration epoch: propagate ``x``, ``P`` (in place) from ``t`` to the
    latest sample time, then :func:`los_update`; its results and the new filter time."""
    t_max = np.max(times)
    if t_max > t:
        zero_accel_propagate(x, P, t_max - t, q_velocity, q_rate)
        t = t_max
    tau = times - t
    z3 = np.zeros(3)
    F = zero_accel_jacobian(x) if np.any(tau != 0.0) else np.zeros((12, 12))
    r = los_update(
        x, P, b, sig, X, tau, F, x[9:12].copy(), z3, z3, gate, use_gate, so_threshold,
        so_max_relative, so_step,
    )
    return r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8], r[9], t


@kernel
def imu_epoch(
    x: FloatArray,
    P: FloatArray,
    t: float,
    times: FloatArray,
    b: FloatArray,
    sig: FloatArray,
    X: FloatArray,
    u: FloatArray,
    gate: float,
    use_gate: bool,
    so_threshold: float,
    so_max_relative: float,
    so_step: float,
) -> EpochResult:
    """One VisNav/IMU epoch with the held sample (IMU model vector ``u``): propagate
    ``x``, ``P`` (in place) from ``t`` to the latest sample time, then
    :func:`los_update`; its results and the new filter time."""
    t_max = np.max(times)
    if t_max > t:
        imu_propagate(x, P, t_max - t, u)
        t = t_max
    tau = times - t
    if np.any(tau != 0.0):
        F = imu_jacobian(x, u[IMU_ACCEL], u[IMU_GYRO])
        w, acc, jerk = imu_retro_terms(x, u)
    else:
        F = np.zeros((15, 15))
        w, acc, jerk = np.zeros(3), np.zeros(3), np.zeros(3)
    r = los_update(
        x, P, b, sig, X, tau, F, w, acc, jerk, gate, use_gate, so_threshold, so_max_relative,
        so_step,
    )
    return r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8], r[9], t


@kernel
def epoch_times(stamp: float, off: FloatArray, group_tolerance: float) -> FloatArray:
    """Sample times of an epoch's beacons, ``stamp + off``; one time for all beacons
    (``stamp + off[0]``) when the offsets spread no more than ``group_tolerance``."""
    n_b = off.shape[0]
    lo = off[0]
    hi = off[0]
    for i in range(n_b):
        lo = min(lo, off[i])
        hi = max(hi, off[i])
    times = np.empty(n_b)
    if hi - lo <= group_tolerance:
        t0 = stamp + off[0]
        for i in range(n_b):
            times[i] = t0
    else:
        for i in range(n_b):
            times[i] = stamp + off[i]
    return times


@kernel
def _step_totals(r: EpochResult) -> tuple[int, int, float, int, float, FloatArray, FloatArray]:
    accepted = r[1]
    n_acc = 0
    for i in range(accepted.shape[0]):
        if accepted[i]:
            n_acc += 1
    return r[0], n_acc, r[7], r[3].shape[0], r[10], r[8], r[9]


@kernel
def zero_accel_step(
    x: FloatArray,
    P: FloatArray,
    t: float,
    stamp: float,
    off: FloatArray,
    b: FloatArray,
    sig: FloatArray,
    X: FloatArray,
    q_velocity: float,
    q_rate: float,
    gate: float,
    use_gate: bool,
    so_threshold: float,
    so_max_relative: float,
    so_step: float,
    group_tolerance: float,
) -> StepResult:
    """A zero-acceleration epoch of ``N >= 1`` beacons at ``stamp + off`` (batch form,
    :func:`epoch_times`), :func:`zero_accel_epoch`, then the published state of the result
    brought to ``stamp`` (:func:`zero_accel_output`): the filter's ``update_epoch`` and
    ``output(stamp)`` in one call; the filter itself stays at its own time ``t_new``."""
    times = epoch_times(stamp, off, group_tolerance)
    status, n_acc, nis, dof, t_new, x_new, P_new = _step_totals(zero_accel_epoch(
        x, P, t, times, b, sig, X, q_velocity, q_rate, gate, use_gate, so_threshold,
        so_max_relative, so_step,
    ))
    out, P_out = zero_accel_output(x_new, P_new, stamp - t_new)
    return status, n_acc, nis, dof, t_new, x_new, P_new, out, P_out


@kernel
def imu_step(
    x: FloatArray,
    P: FloatArray,
    t: float,
    stamp: float,
    off: FloatArray,
    b: FloatArray,
    sig: FloatArray,
    X: FloatArray,
    u: FloatArray,
    gate: float,
    use_gate: bool,
    so_threshold: float,
    so_max_relative: float,
    so_step: float,
    group_tolerance: float,
    rate_var: FloatArray,
) -> StepResult:
    """:func:`zero_accel_step` for the VisNav/IMU filter with the held sample in ``u``:
    :func:`imu_epoch`, then the published state brought to ``stamp`` (:func:`imu_output`)
    with ``ω = ω̃ − b_g`` and the gyro's per-sample variance ``rate_var`` (3,) added to
    the rate variances."""
    times = epoch_times(stamp, off, group_tolerance)
    status, n_acc, nis, dof, t_new, x_new, P_new = _step_totals(imu_epoch(
        x, P, t, times, b, sig, X, u, gate, use_gate, so_threshold, so_max_relative, so_step,
    ))
    out, P_out = imu_output(x_new, P_new, stamp - t_new, u, True, rate_var)
    return status, n_acc, nis, dof, t_new, x_new, P_new, out, P_out


# ---------------------------------------------------------------------------- inputs
#: Codes of :func:`check_epoch`.
EPOCH_OK = 0
EPOCH_NON_FINITE = 1
EPOCH_BAD_SIGMA = 2
EPOCH_NON_UNIT = 3


@kernel
def check_epoch(b: FloatArray, sig: FloatArray, off: FloatArray, unit_tolerance: float) -> int:
    """Validate one epoch's arrays: finite vectors and offsets, finite ``sig > 0``, unit
    vectors within ``unit_tolerance`` (``| |b| − 1 |``); returns an ``EPOCH_*`` code."""
    for i in range(b.shape[0]):
        b0, b1, b2 = b[i, 0], b[i, 1], b[i, 2]
        if not (math.isfinite(b0) and math.isfinite(b1) and math.isfinite(b2)):
            return EPOCH_NON_FINITE
        if not math.isfinite(off[i]):
            return EPOCH_NON_FINITE
    for i in range(b.shape[0]):
        if not (math.isfinite(sig[i]) and sig[i] > 0.0):
            return EPOCH_BAD_SIGMA
    for i in range(b.shape[0]):
        norm = math.sqrt(b[i, 0] * b[i, 0] + b[i, 1] * b[i, 1] + b[i, 2] * b[i, 2])
        if abs(norm - 1.0) > unit_tolerance:
            return EPOCH_NON_UNIT
    return EPOCH_OK


@kernel
def all_finite(a: FloatArray) -> bool:
    """Whether every entry of the 1-D array ``a`` is finite."""
    for v in a:  # noqa: SIM110 (a plain loop: numba compiles no generator into all())
        if not math.isfinite(v):
            return False
    return True


# ---------------------------------------------------------------------------- outputs
@kernel
def output_state(
    x: FloatArray, P: FloatArray, rate: FloatArray, rate_col: int, rate_sign: float,
    rate_var: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Published ``[p, σ, v_s, ω]`` (12,) and covariance (12, 12) from ``x`` (n,), ``P``.

    ``v_s = A(σ) v`` with Jacobian ``[[v_s×] M(σ), A(σ)]`` wrt ``[σ, v]``; ``ω = rate``
    with Jacobian ``rate_sign·I`` on states ``rate_col:rate_col+3``; ``rate_var`` (3,) is
    added to the rate variances.
    """
    n = x.shape[0]
    s = x[3:6]
    A = _dcm(s)
    M = _mrp_M(s)
    v_s = A @ x[6:9]
    J = np.zeros((12, n))
    for i in range(6):
        J[i, i] = 1.0
    # [v_s×] M
    for j in range(3):
        J[6, 3 + j] = -v_s[2] * M[1, j] + v_s[1] * M[2, j]
        J[7, 3 + j] = v_s[2] * M[0, j] - v_s[0] * M[2, j]
        J[8, 3 + j] = -v_s[1] * M[0, j] + v_s[0] * M[1, j]
        for i in range(3):
            J[6 + i, 6 + j] = A[i, j]
        J[9 + j, rate_col + j] = rate_sign
    out = np.empty(12)
    out[0:6] = x[0:6]
    out[6:9] = v_s
    out[9:12] = rate
    P_out = J @ P @ J.T
    for i in range(3):
        P_out[9 + i, 9 + i] += rate_var[i]
    for i in range(12):
        for j in range(i + 1, 12):
            v = 0.5 * (P_out[i, j] + P_out[j, i])
            P_out[i, j] = v
            P_out[j, i] = v
    return out, P_out


@kernel
def _retro_covariance(Phi: FloatArray, P: FloatArray) -> FloatArray:
    """``Φ P Φᵀ``, symmetrized (no process noise: see :func:`zero_accel_output`)."""
    P_b = Phi @ P @ Phi.T
    n = P_b.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (P_b[i, j] + P_b[j, i])
            P_b[i, j] = v
            P_b[j, i] = v
    return P_b


@kernel
def zero_accel_output(x: FloatArray, P: FloatArray, dt: float) -> tuple[FloatArray, FloatArray]:
    """Published ``[p, σ, v_s, ω]`` (12,) and covariance (12, 12) of the zero-acceleration
    filter's ``x``, ``P`` brought ``dt`` s from the filter's time (the epoch's stamp minus
    its latest sample time: ``dt <= 0``, a few ms) with the filter's own model.

    The motion is :func:`zero_accel_transition`'s (``p + v·dt``, the exact rotation of the
    constant body rate ``ω`` over ``dt``, ``v`` and ``ω`` unchanged, then the shadow set),
    the covariance ``Φ P Φᵀ`` with that step's ``Φ`` and **no** process noise: the
    published covariance is the filter's own, carried along the model, not inflated by a
    ``Q_d`` that belongs to the forward prediction (over a few ms it would add
    ``q·|dt|³/3`` to the position variance, far below the filter's). ``x``, ``P`` are not
    changed; ``dt == 0`` gives :func:`output_state` of ``x``, ``P`` exactly.
    """
    if dt != 0.0:
        x_b, Phi, _ = zero_accel_transition(x, dt, 0.0, 0.0)
        P_b = _retro_covariance(Phi, P)
        shadow_switch(x_b, P_b)
    else:
        x_b = x
        P_b = P
    return output_state(x_b, P_b, x_b[9:12].copy(), 9, 1.0, np.zeros(3))


@kernel
def imu_output(
    x: FloatArray, P: FloatArray, dt: float, u: FloatArray, held: bool, rate_var: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """:func:`zero_accel_output` for the VisNav/IMU filter (IMU model vector ``u``).

    With a held sample (``held``) the state moves by :func:`imu_transition` over ``dt``
    (the held specific force less the accelerometer bias and gravity for the velocity and
    position, the bias-corrected gyro ``ω̃ − b_g`` for the attitude, the biases unchanged),
    the covariance by that step's ``Φ`` without process noise; the published rate is
    ``ω̃ − b_g`` with ``rate_var`` (3,) added to its variances. Without a held sample the
    filter has no motion model (it cannot propagate either: the estimator starts it only
    with a sample) and the state is published at the filter's time with rate zero.
    """
    if held and dt != 0.0:
        x_b, Phi, _ = imu_transition(x, dt, u)
        P_b = _retro_covariance(Phi, P)
        shadow_switch(x_b, P_b)
    else:
        x_b = x
        P_b = P
    gyro = u[IMU_GYRO] if held else x_b[12:15]
    return output_state(x_b, P_b, gyro - x_b[12:15], 12, -1.0, rate_var)


def warm_up() -> None:
    """Compile (or load from the cache) every kernel of this module once."""
    rng = np.random.default_rng(0)
    X = np.array([[2.0, 1.0, 1.0], [2.0, -1.0, 1.0], [2.0, -1.0, -1.0], [3.0, 0.5, 0.0]])
    for n in (12, 15):
        x = np.zeros(n)
        x[0:3] = (-10.0, 1.0, 0.5)
        x[3:6] = (0.01, 0.02, 0.03)
        P = np.eye(n) * 1e-4
        if n == 12:
            zero_accel_propagate(x, P, 0.01, 1e-2, 1e-4)
            F = zero_accel_jacobian(x)
        else:
            u = np.zeros(IMU_MODEL_SIZE)
            u[IMU_ACCEL_VAR] = u[IMU_GYRO_VAR] = 1e-8
            u[IMU_Q_ACCEL_BIAS] = u[IMU_Q_GYRO_BIAS] = 1e-8
            imu_propagate(x, P, 0.01, u)
            F = imu_jacobian(x, u[IMU_ACCEL], u[IMU_GYRO])
            imu_retro_terms(x, u)
        h = np.empty((4, 3))
        H = np.empty((4, 3, 6))
        los_prediction(x[0:3], x[3:6], X, h, H)
        b = h + 1e-3 * rng.standard_normal(h.shape)
        b /= np.linalg.norm(b, axis=1)[:, None]
        sig = np.full(4, 2e-3)
        for tau in (np.zeros(4), np.array([0.0, -1e-3, -2e-3, -3e-3])):
            los_update(
                x, P * 1e3, b, sig, X, tau, F, x[9:12].copy(), np.zeros(3), np.zeros(3),
                20.0, True, 0.1, 0.25, 1e-3,
            )
        output_state(x, P, np.zeros(3), 9, 1.0, np.zeros(3))
        if n == 12:
            zero_accel_output(x, P, -3e-3)
        else:
            imu_output(x, P, -3e-3, u, True, np.zeros(3))
        times = np.array([0.02, 0.019, 0.018, 0.017])
        if n == 12:
            zero_accel_epoch(x, P, 0.01, times, b, sig, X, 1e-2, 1e-4, 20.0, True, 0.1, 0.25, 1e-3)
        else:
            imu_epoch(x, P, 0.01, times, b, sig, X, u, 20.0, True, 0.1, 0.25, 1e-3)
        off = np.array([0.0, 1e-3, 2e-3, 3e-3])
        if n == 12:
            zero_accel_step(
                x, P, 0.03, 0.03, off, b, sig, X, 1e-2, 1e-4, 20.0, True, 0.1, 0.25, 1e-3, 1e-9
            )
        else:
            imu_step(
                x, P, 0.03, 0.03, off, b, sig, X, u, 20.0, True, 0.1, 0.25, 1e-3, 1e-9,
                np.zeros(3),
            )
    shadow_switch(np.array([0.0, 0.0, 0.0, 2.0, 0.0, 0.0]), np.eye(6))
    check_epoch(X / np.linalg.norm(X, axis=1)[:, None], np.full(4, 2e-3), np.zeros(4), 1e-6)
    all_finite(np.zeros(3))
