r"""Compiled Gauss–Newton iteration of GLSDC (seed §4.4).

:mod:`visnav_estimator.glsdc` defines the solve (problem, stopping rule, guards, starts,
result); this module is its per-epoch arithmetic as numba kernels
(:func:`visnav_estimator._jit.kernel`), so that a warm-started epoch costs microseconds
instead of the tens of numpy calls per iteration it costs written with arrays. One call
of :func:`solve_attempt` is one attempt from one start: input check, cost, normal
equations, Cholesky solve, retraction, shadow switch, step halving, stopping rule, and
at the solution ``AᵀWA`` in ``[p, σ]`` coordinates, its eigenvalues and condition number,
the mirror check and the covariance.

Weighted residual and Jacobian
------------------------------
With ``Q_i = (I − b̃_i b̃_iᵀ)/σ_i`` (``Q_iᵀQ_i = W_i``) the weighted residual of beacon ``i``
is ``e_i = Q_i (b̃_i − h_i) = −Q_i h_i`` and ``J = ½ Σ_i |Q_i h_i|²`` (eq. 4.30). Its
Jacobian is formed in sensor-frame perturbation coordinates ``[δq, δθ]`` (``δq = A δp``,
``δθ = M(σ) δσ``)::

    G'_i = [ (Q_i h_i) h_iᵀ/ρ_i − Q_i/ρ_i ,  Q_i [h_i×] ]      (3, 6)   (eq. 4.22, 4.29)

and the primed normal equations ``N' = Σ_i G'_iᵀ G'_i``, ``g' = −Σ_i G'_iᵀ Q_i h_i`` are
accumulated beacon by beacon (no ``3N × 6`` matrix is formed). The step ``N' x = g'``
(eq. 4.38) is solved by Cholesky; it also gives ``g'ᵀx``, twice the decrease of ``J``
that eq. 4.37 predicts. At the solution ``AᵀWA = Dᵀ N' D`` with
``D = blkdiag(A, M)``, ``M = 4 Bᵀ(σ)/(1 + σᵀσ)²``.

Retraction
----------
A correction ``α [δq, δθ]`` is applied by exact MRP composition (eq. 4.24) with
``δσ = α δθ/4`` (eq. 4.28), and the position keeps the sensor-frame vector to the beacon
centroid consistent with the step: ``c = A (X̄ − p)``, ``δc = c × δθ − δq``,
``p' = X̄ − A'ᵀ (c + α δc)``. To first order this is ``x + α Δx`` (eq. 4.31). The MRPs
are then switched to the shadow set when ``|σ| > 1``.

Eigenvalues and covariance
--------------------------
The condition number ``λ_max/λ_min`` of the symmetric 6×6 ``AᵀWA`` comes from cyclic
Jacobi rotations (values only; Rutishauser's formulation), which resolve the small
eigenvalues of a badly scaled matrix to relative accuracy. The covariance
``P = (AᵀWA)⁻¹`` (eq. 4.39) is ``L⁻ᵀ L⁻¹`` from the Cholesky factor ``L`` of ``AᵀWA``
(invariant to the scaling of position against attitude), computed on one triangle and
mirrored, so ``P`` is exactly symmetric.

Every kernel works on float64 arrays and Python floats/ints, without ``fastmath``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from visnav_estimator._jit import kernel
from visnav_estimator.model import UNIT_TOLERANCE
from visnav_estimator.shared_kernels import cholesky_factor, dcm

__all__ = [
    "BEACONS_NOT_FINITE",
    "CONVERGED",
    "COST_NOT_FINITE",
    "DIVERGED",
    "ILL_CONDITIONED",
    "LOS_NOT_FINITE",
    "LOS_NOT_UNIT",
    "MAX_ITERATIONS",
    "MIRROR",
    "NOT_POSITIVE_DEFINITE",
    "POSE_SIZE",
    "SIGMA_INVALID",
    "START_NOT_FINITE",
    "TOO_FEW_BEACONS",
    "check_epoch",
    "cost",
    "dcm",
    "normal_equations",
    "solve_attempt",
    "spd_inverse",
    "symmetric_eigenvalues",
    "warm_up",
]

FloatArray = NDArray[np.float64]

#: Outcomes of :func:`solve_attempt` (and, for the input errors, :func:`check_epoch`).
CONVERGED = 0
MAX_ITERATIONS = 1
NOT_POSITIVE_DEFINITE = 2
DIVERGED = 3
COST_NOT_FINITE = 4
ILL_CONDITIONED = 5
MIRROR = 6
TOO_FEW_BEACONS = 7
START_NOT_FINITE = 8
#: Malformed input (codes >= 10): the row of the first bad value is reported with them.
LOS_NOT_FINITE = 10
SIGMA_INVALID = 11
LOS_NOT_UNIT = 12
BEACONS_NOT_FINITE = 13

#: Length of the pose output of :func:`solve_attempt`: ``p`` (3), ``σ`` (3), ``P`` (36).
POSE_SIZE = 42

_EPS = float(np.finfo(np.float64).eps)
_RES_FLOOR = 16.0 * _EPS
_ABS_FLOOR_UNIT = (64.0 * _EPS) ** 2
_UNIT_TOLERANCE = float(UNIT_TOLERANCE)
_JACOBI_SWEEPS = 50


@kernel
def check_epoch(b: FloatArray, sig: FloatArray, X: FloatArray) -> tuple[int, int]:
    """Check one epoch's values (the shapes are the caller's): ``(code, row)``.

    Args:
        b: (N, 3) measured LOS vectors, sensor frame.
        sig: (N,) 1-sigma angular noise, rad.
        X: (N, 3) beacon positions, target frame, m.

    Returns:
        ``(0, -1)`` when every ``b`` is finite with ``|‖b_i‖ − 1| <= UNIT_TOLERANCE``,
        every ``σ_i`` finite and > 0 and every ``X_i`` finite; otherwise the first failed
        check (:data:`LOS_NOT_FINITE`, :data:`SIGMA_INVALID`, :data:`LOS_NOT_UNIT`,
        :data:`BEACONS_NOT_FINITE`, in this order) and its row.
    """
    n = b.shape[0]
    for i in range(n):
        if not (math.isfinite(b[i, 0]) and math.isfinite(b[i, 1]) and math.isfinite(b[i, 2])):
            return LOS_NOT_FINITE, i
    for i in range(n):
        s = sig[i]
        if not (math.isfinite(s) and s > 0.0):
            return SIGMA_INVALID, i
    for i in range(n):
        norm = math.sqrt(b[i, 0] * b[i, 0] + b[i, 1] * b[i, 1] + b[i, 2] * b[i, 2])
        if abs(norm - 1.0) > _UNIT_TOLERANCE:
            return LOS_NOT_UNIT, i
    for i in range(n):
        if not (math.isfinite(X[i, 0]) and math.isfinite(X[i, 1]) and math.isfinite(X[i, 2])):
            return BEACONS_NOT_FINITE, i
    return 0, -1


@kernel
def cost(
    X: FloatArray,
    Q: FloatArray,
    p: FloatArray,
    A: FloatArray,
    h: FloatArray,
    inv_rho: FloatArray,
    qh: FloatArray,
) -> float:
    """Cost ``J = ½ Σ_i |Q_i h_i|²`` (eq. 4.30) at position ``p`` and attitude ``A``.

    Args:
        X: (N, 3) beacon positions, target frame, m.
        Q: (N, 3, 3) square-root weights ``(I − b̃_i b̃_iᵀ)/σ_i``, 1/rad.
        p: (3,) sensor position, target frame, m.
        A: (3, 3) attitude matrix, target -> sensor.
        h: (N, 3) output: predicted LOS ``A (X_i − p)/ρ_i`` (eq. 4.18).
        inv_rho: (N,) output: ``1/ρ_i``, 1/m.
        qh: (N, 3) output: ``Q_i h_i`` (``= −e_i``), 1/rad.

    Returns:
        ``J`` (dimensionless); ``inf`` (outputs unspecified) when a beacon coincides
        with ``p``, and not finite when the arithmetic overflows.
    """
    acc = 0.0
    for i in range(X.shape[0]):
        d0 = X[i, 0] - p[0]
        d1 = X[i, 1] - p[1]
        d2 = X[i, 2] - p[2]
        rr = d0 * d0 + d1 * d1 + d2 * d2
        if rr == 0.0:  # the sensor on a beacon
            return math.inf
        r = 1.0 / math.sqrt(rr)  # IEEE-exact operations, unlike pow
        inv_rho[i] = r
        d0 *= r
        d1 *= r
        d2 *= r
        h0 = d0 * A[0, 0] + d1 * A[0, 1] + d2 * A[0, 2]
        h1 = d0 * A[1, 0] + d1 * A[1, 1] + d2 * A[1, 2]
        h2 = d0 * A[2, 0] + d1 * A[2, 1] + d2 * A[2, 2]
        h[i, 0] = h0
        h[i, 1] = h1
        h[i, 2] = h2
        for j in range(3):
            e = Q[i, j, 0] * h0 + Q[i, j, 1] * h1 + Q[i, j, 2] * h2
            qh[i, j] = e
            acc += e * e
    return 0.5 * acc


@kernel
def normal_equations(
    Q: FloatArray,
    h: FloatArray,
    inv_rho: FloatArray,
    qh: FloatArray,
    Np: FloatArray,
    gp: FloatArray,
    G: FloatArray,
) -> None:
    """Primed normal equations ``N' = Σ G'_iᵀG'_i`` (6, 6) and ``g' = −Σ G'_iᵀ Q_i h_i`` (6,).

    ``G'_i`` is the (3, 6) weighted Jacobian of the module docstring, in ``[δq, δθ]``
    coordinates, formed in the work array ``G`` (3, 6); the inputs are the outputs of
    :func:`cost` at the iterate. ``Np`` and ``gp`` are overwritten; ``Np`` is filled on
    both triangles.
    """
    for a in range(6):
        gp[a] = 0.0
        for c in range(6):
            Np[a, c] = 0.0
    for i in range(Q.shape[0]):
        r = inv_rho[i]
        h0 = h[i, 0]
        h1 = h[i, 1]
        h2 = h[i, 2]
        u0 = h0 * r
        u1 = h1 * r
        u2 = h2 * r
        for j in range(3):
            e = qh[i, j]
            q0 = Q[i, j, 0]
            q1 = Q[i, j, 1]
            q2 = Q[i, j, 2]
            # Q_i (h hᵀ − I)/ρ (eq. 4.22) and Q_i [h×] (eq. 4.29), row j
            G[j, 0] = e * u0 - q0 * r
            G[j, 1] = e * u1 - q1 * r
            G[j, 2] = e * u2 - q2 * r
            G[j, 3] = -q2 * h1 + q1 * h2
            G[j, 4] = q2 * h0 - q0 * h2
            G[j, 5] = q0 * h1 - q1 * h0
        for a in range(6):
            ga0 = G[0, a]
            ga1 = G[1, a]
            ga2 = G[2, a]
            gp[a] -= ga0 * qh[i, 0] + ga1 * qh[i, 1] + ga2 * qh[i, 2]
            for c in range(a, 6):
                Np[a, c] += ga0 * G[0, c] + ga1 * G[1, c] + ga2 * G[2, c]
    for a in range(6):
        for c in range(a):
            Np[a, c] = Np[c, a]


@kernel
def _cholesky_solve(N: FloatArray, g: FloatArray, L: FloatArray, x: FloatArray) -> float:
    """Solve the 6×6 SPD system ``N x = g`` by Cholesky, ``N = L Lᵀ``; returns ``gᵀx``.

    ``L`` (6, 6) holds the factor (lower triangle; its diagonal holds the reciprocals of
    the pivots' square roots) and ``x`` (6,) the solution. Returns NaN when ``N`` is not
    numerically positive definite (a pivot <= 0 or NaN); ``x`` is then unspecified.
    """
    for j in range(6):
        d = N[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return math.nan
        inv = 1.0 / math.sqrt(d)
        L[j, j] = inv
        for i in range(j + 1, 6):
            v = N[i, j]
            for k in range(j):
                v -= L[i, k] * L[j, k]
            L[i, j] = v * inv
    for i in range(6):
        v = g[i]
        for k in range(i):
            v -= L[i, k] * x[k]
        x[i] = v * L[i, i]
    for i in range(5, -1, -1):
        v = x[i]
        for k in range(i + 1, 6):
            v -= L[k, i] * x[k]
        x[i] = v * L[i, i]
    gx = 0.0
    for i in range(6):
        gx += g[i] * x[i]
    return gx


@kernel
def _retract(
    p: FloatArray,
    s: FloatArray,
    A: FloatArray,
    step: FloatArray,
    alpha: float,
    centre: FloatArray,
    p_new: FloatArray,
    s_new: FloatArray,
    A_new: FloatArray,
) -> None:
    """Apply ``alpha`` times the primed correction ``step = [δq, δθ]`` to ``(p, σ, A)``.

    Writes ``p_new`` (3,), ``s_new`` (3,, shadow set: ``|σ| <= 1``) and ``A_new`` (3, 3);
    see the module docstring for the retraction.
    """
    q0 = alpha * step[0]
    q1 = alpha * step[1]
    q2 = alpha * step[2]
    t0 = alpha * step[3]
    t1 = alpha * step[4]
    t2 = alpha * step[5]
    e0 = centre[0] - p[0]
    e1 = centre[1] - p[1]
    e2 = centre[2] - p[2]
    c0 = A[0, 0] * e0 + A[0, 1] * e1 + A[0, 2] * e2
    c1 = A[1, 0] * e0 + A[1, 1] * e1 + A[1, 2] * e2
    c2 = A[2, 0] * e0 + A[2, 1] * e1 + A[2, 2] * e2
    n0 = c0 + (c1 * t2 - c2 * t1) - q0
    n1 = c1 + (c2 * t0 - c0 * t2) - q1
    n2 = c2 + (c0 * t1 - c1 * t0) - q2
    d0 = 0.25 * t0
    d1 = 0.25 * t1
    d2 = 0.25 * t2
    s0 = s[0]
    s1 = s[1]
    s2 = s[2]
    dd = d0 * d0 + d1 * d1 + d2 * d2
    ss = s0 * s0 + s1 * s1 + s2 * s2
    den = 1.0 + ss * dd - 2.0 * (s0 * d0 + s1 * d1 + s2 * d2)
    a = 1.0 - ss
    bb = 1.0 - dd
    if den == 0.0:
        # The composition is a rotation by 2π (|σ'| infinite): the identity, σ' = 0.
        r0 = 0.0
        r1 = 0.0
        r2 = 0.0
    else:
        # eq. 4.24: σ' = [(1−|σ|²) δ + (1−|δ|²) σ − 2 δ × σ] / (1 + |σ|²|δ|² − 2 σ·δ)
        r0 = (a * d0 + bb * s0 - 2.0 * (d1 * s2 - d2 * s1)) / den
        r1 = (a * d1 + bb * s1 - 2.0 * (d2 * s0 - d0 * s2)) / den
        r2 = (a * d2 + bb * s2 - 2.0 * (d0 * s1 - d1 * s0)) / den
    rr = r0 * r0 + r1 * r1 + r2 * r2
    if rr > 1.0:  # shadow set: same attitude, |σ| <= 1
        r0 = -r0 / rr
        r1 = -r1 / rr
        r2 = -r2 / rr
    s_new[0] = r0
    s_new[1] = r1
    s_new[2] = r2
    dcm(r0, r1, r2, A_new)
    p_new[0] = centre[0] - (A_new[0, 0] * n0 + A_new[1, 0] * n1 + A_new[2, 0] * n2)
    p_new[1] = centre[1] - (A_new[0, 1] * n0 + A_new[1, 1] * n1 + A_new[2, 1] * n2)
    p_new[2] = centre[2] - (A_new[0, 2] * n0 + A_new[1, 2] * n1 + A_new[2, 2] * n2)


@kernel
def symmetric_eigenvalues(S: FloatArray, w: FloatArray) -> None:
    """Eigenvalues of a symmetric ``S`` (n, n), ascending, into ``w`` (n,), by cyclic Jacobi.

    Rutishauser's rotations on a copy of the upper triangle of ``S``: each annihilates
    ``S_pq`` with ``t = tan φ`` the smaller root of ``t² + 2θt − 1 = 0``,
    ``θ = (S_qq − S_pp)/(2 S_pq)``, and the diagonal changes are accumulated apart and
    added once per sweep. An entry is negligible, and left alone, when
    ``|S_pq| <= eps·√|S_pp S_qq| + eps²·max_i |S_ii|``; the sweeps end when every entry
    is (at most 50 sweeps; a 6×6 matrix needs 3 to 5). This relative criterion
    (Demmel and Veselić) gives the small eigenvalues of a graded positive definite matrix,
    such as ``AᵀWA`` with position and attitude of very different scales, to a few
    ``eps`` relative, where a tridiagonal QR solver is only accurate to ``eps·λ_max``.
    The products ``S_pp S_qq`` must not overflow (entries below 1e154); a non-finite
    entry gives NaN eigenvalues.
    """
    n = S.shape[0]
    work = np.empty((n + 3, n))
    a = work[0:n]
    d = work[n]
    acc = work[n + 1]
    z = work[n + 2]
    scale = 0.0
    for i in range(n):
        for j in range(i, n):
            if not math.isfinite(S[i, j]):
                for k in range(n):
                    w[k] = math.nan
                return
            a[i, j] = S[i, j]
        d[i] = S[i, i]
        acc[i] = S[i, i]
        z[i] = 0.0
        scale = max(scale, abs(S[i, i]))
    floor = _EPS * _EPS * scale
    for _ in range(_JACOBI_SWEEPS):
        rotated = False
        for ip in range(n - 1):
            for iq in range(ip + 1, n):
                apq = a[ip, iq]
                if abs(apq) <= _EPS * math.sqrt(abs(d[ip] * d[iq])) + floor:
                    continue
                rotated = True
                hd = d[iq] - d[ip]
                if abs(hd) + 100.0 * abs(apq) == abs(hd):
                    t = apq / hd  # θ² would overflow: t = 1/(2θ)
                else:
                    theta = 0.5 * hd / apq
                    t = 1.0 / (abs(theta) + math.sqrt(1.0 + theta * theta))
                    if theta < 0.0:
                        t = -t
                c = 1.0 / math.sqrt(1.0 + t * t)
                s = t * c
                tau = s / (1.0 + c)
                hh = t * apq
                z[ip] -= hh
                z[iq] += hh
                d[ip] -= hh
                d[iq] += hh
                a[ip, iq] = 0.0
                for j in range(ip):
                    g1 = a[j, ip]
                    h1 = a[j, iq]
                    a[j, ip] = g1 - s * (h1 + g1 * tau)
                    a[j, iq] = h1 + s * (g1 - h1 * tau)
                for j in range(ip + 1, iq):
                    g1 = a[ip, j]
                    h1 = a[j, iq]
                    a[ip, j] = g1 - s * (h1 + g1 * tau)
                    a[j, iq] = h1 + s * (g1 - h1 * tau)
                for j in range(iq + 1, n):
                    g1 = a[ip, j]
                    h1 = a[iq, j]
                    a[ip, j] = g1 - s * (h1 + g1 * tau)
                    a[iq, j] = h1 + s * (g1 - h1 * tau)
        for i in range(n):
            acc[i] += z[i]
            d[i] = acc[i]
            z[i] = 0.0
        if not rotated:
            break
    for i in range(n):
        w[i] = d[i]
    w.sort()


@kernel
def spd_inverse(S: FloatArray, P: FloatArray) -> bool:
    """``P = S⁻¹`` (n, n) of a symmetric positive definite ``S`` via its Cholesky factor.

    ``S = L Lᵀ``, ``S⁻¹ = L⁻ᵀ L⁻¹``: the upper triangle of ``P`` is formed and mirrored,
    so ``P`` is exactly symmetric. Only the lower triangle of ``S`` is read. Returns
    False (``P`` unspecified) when ``S`` is not numerically positive definite.
    """
    n = S.shape[0]
    work = np.zeros((2, n, n))
    L = work[0]
    Li = work[1]  # L⁻¹, lower triangular
    if not cholesky_factor(S, L):
        return False
    for j in range(n):
        Li[j, j] = 1.0 / L[j, j]
        for i in range(j + 1, n):
            v = 0.0
            for k in range(j, i):
                v += L[i, k] * Li[k, j]
            Li[i, j] = -v / L[i, i]
    for i in range(n):
        for j in range(i, n):
            v = 0.0
            for k in range(j, n):
                v += Li[k, i] * Li[k, j]
            P[i, j] = v
            P[j, i] = v
    return True


@kernel
def _mrp_to_map(s0: float, s1: float, s2: float, A: FloatArray, D: FloatArray) -> None:
    """``D = blkdiag(A, M(σ))`` (6, 6): ``[δq, δθ] = D [δp, δσ]`` (eq. 4.14, 4.29).

    ``A`` (3, 3) is ``A(σ)``, already at hand; ``M = 4 Bᵀ(σ)/(1 + σᵀσ)²``.
    """
    for i in range(6):
        for j in range(6):
            D[i, j] = 0.0
    for i in range(3):
        for j in range(3):
            D[i, j] = A[i, j]
    ss = s0 * s0 + s1 * s1 + s2 * s2
    den = 1.0 / ((1.0 + ss) * (1.0 + ss))
    k = 4.0 * (1.0 - ss) * den
    m = 8.0 * den
    D[3, 3] = k + m * s0 * s0
    D[3, 4] = m * (s0 * s1 + s2)
    D[3, 5] = m * (s0 * s2 - s1)
    D[4, 3] = m * (s0 * s1 - s2)
    D[4, 4] = k + m * s1 * s1
    D[4, 5] = m * (s1 * s2 + s0)
    D[5, 3] = m * (s0 * s2 + s1)
    D[5, 4] = m * (s1 * s2 - s0)
    D[5, 5] = k + m * s2 * s2


@kernel
def solve_attempt(
    b: FloatArray,
    sig: FloatArray,
    X: FloatArray,
    x0: FloatArray,
    max_iterations: int,
    max_halvings: int,
    tolerance: float,
    max_condition: float,
    min_beacons: int,
    pose: FloatArray,
) -> tuple[int, int, int, int, float, float]:
    """One Gauss–Newton run of GLSDC from one start, with its checks at the solution.

    Args:
        b: (N, 3) measured unit LOS vectors, sensor frame.
        sig: (N,) 1-sigma angular noise, rad.
        X: (N, 3) beacon positions, target frame, m.
        x0: (6,) start ``[p (m), σ]``.
        max_iterations: most corrections (>= 1).
        max_halvings: most halvings of a correction that increases ``J`` (>= 0).
        tolerance: ε of the stopping rule eq. 4.40 (> 0).
        max_condition: largest accepted condition number of ``AᵀWA``.
        min_beacons: fewest beacons for a pose.
        pose: (42,) output, written only on :data:`CONVERGED`: ``p`` (m), ``σ``
            (``|σ| <= 1``) and the row-major (6, 6) covariance ``P`` of ``[p, σ]``.

    Returns:
        ``(status, row, iterations, halvings, J, condition_number)``. ``status`` is
        :data:`CONVERGED` or why there is no pose; for the input errors of
        :func:`check_epoch` ``row`` is the bad row (else −1). ``J`` is the cost at the
        last iterate (``inf`` when not finite at the start) and the condition number
        that of ``AᵀWA`` there (``inf`` when not evaluated or singular).

    The stopping rule, halving and guards are those of :mod:`visnav_estimator.glsdc`:
    converged when the predicted (eq. 4.37) or the measured change of ``J`` is below
    ``ε J/‖W‖`` plus the resolution of ``J``, ``16·eps·√(2J·3N·‖W‖) + N·(64·eps)²·‖W‖``.
    """
    code, row = check_epoch(b, sig, X)
    if code != 0:
        return code, row, 0, 0, 0.0, math.inf
    for k in range(6):
        if not math.isfinite(x0[k]):
            return START_NOT_FINITE, -1, 0, 0, 0.0, math.inf
    n = b.shape[0]
    if n < min_beacons or n == 0:
        return TOO_FEW_BEACONS, -1, 0, 0, 0.0, math.inf

    # Work arrays: one allocation per shape.
    Q = np.empty((n, 3, 3))
    per_beacon = np.empty((4, n, 3))
    h = per_beacon[0]
    h_new = per_beacon[1]
    qh = per_beacon[2]
    qh_new = per_beacon[3]
    ranges = np.empty((2, n))
    inv_rho = ranges[0]
    inv_rho_new = ranges[1]
    v3 = np.zeros((5, 3))
    p = v3[0]
    s = v3[1]
    p_new = v3[2]
    s_new = v3[3]
    centre = v3[4]
    m3 = np.empty((2, 3, 3))
    A = m3[0]
    A_new = m3[1]
    v6 = np.empty((3, 6))
    gp = v6[0]
    step = v6[1]
    lam = v6[2]
    m6 = np.empty((6, 6, 6))
    Np = m6[0]
    L = m6[1]
    D = m6[2]
    T = m6[3]
    N = m6[4]
    P = m6[5]
    G = np.empty((3, 6))

    sig_min = sig[0]
    for i in range(n):
        si = sig[i]
        if si < sig_min:
            sig_min = si
        for j in range(3):
            centre[j] += X[i, j]
            for k in range(3):
                eye = 1.0 if j == k else 0.0
                Q[i, j, k] = (eye - b[i, j] * b[i, k]) / si
    inv_n = 1.0 / n
    for j in range(3):
        centre[j] *= inv_n
    inv_sig = 1.0 / sig_min
    w_norm = inv_sig * inv_sig  # ‖W‖ = max_i 1/σ_i² (inf, not 1/0, for σ below 1e-154)
    rel_tol = tolerance / w_norm
    res_scale = _RES_FLOOR * math.sqrt(6.0 * n * w_norm)
    abs_floor = n * _ABS_FLOOR_UNIT * w_norm

    for k in range(3):
        p[k] = x0[k]
    s0 = x0[3]
    s1 = x0[4]
    s2 = x0[5]
    ss = s0 * s0 + s1 * s1 + s2 * s2
    if ss > 1.0:  # shadow set
        s0 = -s0 / ss
        s1 = -s1 / ss
        s2 = -s2 / ss
    s[0] = s0
    s[1] = s1
    s[2] = s2
    dcm(s0, s1, s2, A)
    J = cost(X, Q, p, A, h, inv_rho, qh)
    if not math.isfinite(J):
        return COST_NOT_FINITE, -1, 0, 0, math.inf, math.inf
    normal_equations(Q, h, inv_rho, qh, Np, gp, G)
    iterations = 0
    halvings = 0
    status = MAX_ITERATIONS
    while iterations < max_iterations:
        gx = _cholesky_solve(Np, gp, L, step)  # eq. 4.38 in primed coordinates
        if math.isnan(gx):
            status = NOT_POSITIVE_DEFINITE
            break
        resolution = res_scale * math.sqrt(J) + abs_floor
        threshold = rel_tol * J + resolution
        # eq. 4.40 with J_{k+1} from its prediction eq. 4.37: ½ Δxᵀ(AᵀWA)Δx = ½ gᵀΔx
        if 0.5 * gx <= threshold:
            status = CONVERGED
            break
        limit = J + resolution
        scale = 1.0
        accepted = False
        J_new = J
        for _ in range(max_halvings + 1):
            _retract(p, s, A, step, scale, centre, p_new, s_new, A_new)
            J_new = cost(X, Q, p_new, A_new, h_new, inv_rho_new, qh_new)
            if J_new <= limit:  # False for NaN
                accepted = True
                break
            scale *= 0.5
            halvings += 1
        if not accepted:
            status = DIVERGED
            break
        iterations += 1
        change = J - J_new
        p, p_new = p_new, p
        s, s_new = s_new, s
        A, A_new = A_new, A
        h, h_new = h_new, h
        inv_rho, inv_rho_new = inv_rho_new, inv_rho
        qh, qh_new = qh_new, qh
        J = J_new
        normal_equations(Q, h, inv_rho, qh, Np, gp, G)
        if abs(change) <= threshold:  # eq. 4.40 on the measured change
            status = CONVERGED
            break

    # A^T W A = Dᵀ N' D in [p, σ] coordinates, its eigenvalues and condition number.
    # (D is block diagonal: the sums run over its nonzero block only.)
    _mrp_to_map(s[0], s[1], s[2], A, D)
    for i in range(6):
        k0 = 0 if i < 3 else 3
        for j in range(6):
            v = 0.0
            for k in range(k0, k0 + 3):
                v += D[k, i] * Np[k, j]
            T[i, j] = v  # Dᵀ N'
    for i in range(6):
        for j in range(i, 6):
            k0 = 0 if j < 3 else 3
            v = 0.0
            for k in range(k0, k0 + 3):
                v += T[i, k] * D[k, j]
            N[i, j] = v
            N[j, i] = v  # symmetric to the last bit
    symmetric_eigenvalues(N, lam)
    cond = lam[5] / lam[0] if lam[0] > 0.0 else math.inf
    if math.isnan(cond):
        cond = math.inf
    if status != CONVERGED:
        return status, -1, iterations, halvings, J, cond
    if cond > max_condition:
        return ILL_CONDITIONED, -1, iterations, halvings, J, cond
    for i in range(n):
        if b[i, 0] * h[i, 0] + b[i, 1] * h[i, 1] + b[i, 2] * h[i, 2] <= 0.0:
            return MIRROR, -1, iterations, halvings, J, cond
    if not spd_inverse(N, P):  # eq. 4.39
        return NOT_POSITIVE_DEFINITE, -1, iterations, halvings, J, cond
    for k in range(3):
        pose[k] = p[k]
        pose[3 + k] = s[k]
    for i in range(6):
        for j in range(6):
            pose[6 + 6 * i + j] = P[i, j]
    return CONVERGED, -1, iterations, halvings, J, cond


def warm_up() -> None:
    """Compile (or load from the cache) every kernel of this module by calling it once.

    Uses a small valid problem: five beacons seen without noise from 6 m, solved from a
    start 0.2 m and about 1° off; the helper kernels are called on its matrices.
    """
    X = np.array(
        [[2.0, 1.0, 1.0], [2.0, -1.0, 1.0], [2.0, -1.0, -1.0], [2.0, 1.0, -1.0], [3.0, 0.0, 0.5]]
    )
    p_true = np.array([-4.0, 0.2, 0.1])
    A = np.empty((3, 3))
    dcm(0.01, -0.02, 0.005, A)
    d = X - p_true
    b = (d / np.sqrt(np.sum(d * d, axis=1))[:, None]) @ A.T
    sig = np.full(X.shape[0], 2e-3)
    check_epoch(b, sig, X)
    x0 = np.array([-3.8, 0.3, 0.0, 0.0, 0.0, 0.0])
    pose = np.empty(POSE_SIZE)
    solve_attempt(b, sig, X, x0, 20, 5, 1e-10, 1e10, 4, pose)
    Q = np.empty((X.shape[0], 3, 3))
    for i in range(X.shape[0]):
        Q[i] = (np.eye(3) - np.outer(b[i], b[i])) / sig[i]
    h = np.empty_like(b)
    inv_rho = np.empty(X.shape[0])
    qh = np.empty_like(b)
    cost(X, Q, p_true, A, h, inv_rho, qh)
    Np = np.empty((6, 6))
    gp = np.empty(6)
    normal_equations(Q, h, inv_rho, qh, Np, gp, np.empty((3, 6)))
    w = np.empty(6)
    symmetric_eigenvalues(Np, w)
    P = np.empty((6, 6))
    spd_inverse(Np, P)
