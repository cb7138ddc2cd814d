r"""Gaussian Least Squares Differential Correction of the VisNav pose (seed §4.4, Fig. 28).

Problem
-------
Given ``N`` measured unit LOS vectors ``b̃_i`` (sensor frame) of beacons at known
target-frame positions ``X_i``, find ``x = [p, σ]`` (position in the target frame, m;
MRPs of ``A``, target -> sensor) minimizing (eq. 4.30)::

    J(x) = ½ Σ_i (b̃_i − h_i(x))ᵀ W_i (b̃_i − h_i(x)),   h_i = A(σ) r_i(p)   (4.18)

with the QUEST weights ``W_i = (I − b̃_i b̃_iᵀ)/σ_i²`` of :mod:`visnav_estimator.model`.

Iteration (Gauss–Newton)
------------------------
With ``A_k`` the stacked Jacobians ``H_i`` (eq. 4.36) and ``ΔY_k`` the residuals::

    Δx  = P_k A_kᵀ W ΔY_k,   P_k = (A_kᵀ W A_k)⁻¹                     (4.38, 4.39)

The weighted system uses the square root of the weight, ``Q_i = (I − b̃_i b̃_iᵀ)/σ_i``
(``Q_iᵀ Q_i = W_i``): ``G = [Q_i H_i]`` (3N, 6), ``e = [Q_i (b̃_i − h_i)]`` (3N,), so
``AᵀWA = GᵀG`` and ``AᵀWΔY = Gᵀe`` exactly. The 6×6 normal equations are solved by a
hand-unrolled Cholesky factorization (never an explicit inverse in the step); ``P`` is
inverted once, at the solution, because it is the output.

The correction is applied by a retraction that equals eq. 4.31 (``x_{k+1} = x_k + Δx``)
to first order, which is all Gauss–Newton uses, but is exact in the rotation: the
attitude is composed with the small rotation ``δθ = M(σ) Δσ`` (eq. 4.24, 4.28) and the
position keeps the sensor-frame vector to the beacon centroid consistent with the
step, so a rotation moves the sensor on a sphere around the beacons. At long range the
lateral-position/attitude direction is weakly observable and ``J`` has a curved valley
along it; the straight update ``x + Δx`` leaves the valley, overshoots by a factor of
about four and needs two or three halvings per step, while the retraction follows it
(from the Table 5 guess on the approach: 94 % of epochs within 10 iterations instead of
60 %, no halvings on warm starts). After each step the MRPs are switched to the shadow
set when ``|σ| > 1`` (same attitude, ``|σ| <= 1``).

Stopping rule (eq. 4.40) and guards
-----------------------------------
The solve stops as converged when::

    |J_k − J_{k−1}| / J_k < ε / ‖W‖                                    (4.40)

with ``ε = settings.tolerance`` and ``‖W‖ = max_i 1/σ_i²`` (the spectral norm of the
block-diagonal weight). The test is applied to the measured change of the last step
and, before each step, to the change eq. 4.37 predicts for it,
``½ Δxᵀ(AᵀWA)Δx = ½ (AᵀWΔY)ᵀΔx``: when even the predicted change is below the
threshold, ``x_k`` is returned without evaluating a step that cannot change ``J``.
``ε/‖W‖`` can lie below the floating-point resolution of ``J`` (``ε = 1e-10`` with
``σ = 2e-3`` rad gives 4e-16 relative), so the threshold has a floor at that resolution,
``16·eps·√(2J·3N·‖W‖) + N·(64·eps)²·‖W‖`` (each weighted residual is a small
difference of unit-size numbers; the second term is for noise-free data). A step that
increases ``J`` beyond that resolution is halved, at most ``max_halvings`` times; if
``J`` still increases the solve stops and reports the failure. It also stops after
``max_iterations`` corrections.

A converged solve is refused (no pose) when fewer than ``min_beacons`` beacons were
measured, when the condition number of ``AᵀWA`` at the solution exceeds
``max_condition`` (degenerate geometry: collinear beacons, beacons at angular
co-location), or when a predicted LOS points opposite to its measurement (the QUEST
cost cannot tell ``h`` from ``−h``, so such a "solution" is a mirror, not a pose).

Starting point
--------------
Warm start from ``x0`` (the previous solution). Without ``x0`` the solve starts from
the seed's Table 5 guess (``p = (−1, 1, 1)`` m, ``σ = 0``) or, with
``settings.cold_start == "closed_form"``, from
:func:`visnav_estimator.initializer.initial_pose` (P3P + absolute orientation, no guess
needed). When a warm or Table 5 start fails and ``settings.fallback`` is set, the solve
is repeated from the closed-form initializer (``result.start`` says which start gave
the result; ``result.iterations`` counts the corrections of every attempt).

Result
------
:class:`GlsdcResult` always carries the diagnostics (iterations, condition number, J,
beacons used, converged, reason). Only a converged result has a pose: its ``p``,
``sigma`` and ``P`` properties raise :class:`~visnav_estimator.errors.GlsdcError` on a
result without one, so a failed solve can never be mistaken for a pose (no NaN poses).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav_estimator.errors import ConfigError, GlsdcError, InitializerError, MeasurementError
from visnav_estimator.initializer import initial_pose
from visnav_estimator.model import UNIT_TOLERANCE, check_los

__all__ = [
    "TABLE5_POSITION",
    "TABLE5_SIGMA",
    "GlsdcResult",
    "GlsdcSettings",
    "solve",
]

FloatArray = NDArray[np.float64]
ColdStart = Literal["table5", "closed_form"]
Start = Literal["warm", "table5", "closed_form"]

#: Seed Table 5 initial guess: position (m, target frame) and MRPs.
TABLE5_POSITION: tuple[float, float, float] = (-1.0, 1.0, 1.0)
TABLE5_SIGMA: tuple[float, float, float] = (0.0, 0.0, 0.0)

_EPS = float(np.finfo(np.float64).eps)
_RES_FLOOR = 16.0 * _EPS
_EYE3 = np.eye(3)
_ABS_FLOOR_UNIT = (64.0 * _EPS) ** 2


@dataclass(frozen=True)
class GlsdcSettings:
    """GLSDC settings.

    Attributes:
        max_iterations: most Gauss–Newton corrections per attempt (>= 1).
        tolerance: ε of the stopping rule eq. 4.40 (> 0, dimensionless).
        max_condition: largest accepted condition number of ``AᵀWA`` (> 1).
        min_beacons: fewest beacons for a pose (>= 3; 4 by default as in the seed).
        max_halvings: most step halvings when a correction increases ``J`` (>= 0).
        cold_start: start without ``x0``: ``"table5"`` (seed Table 5 guess) or
            ``"closed_form"`` (:func:`visnav_estimator.initializer.initial_pose`).
        fallback: retry from the closed-form initializer when a warm or Table 5 start
            fails.

    Raises:
        ConfigError: on construction with an out-of-range value.
    """

    max_iterations: int = 20
    tolerance: float = 1e-10
    max_condition: float = 1e10
    min_beacons: int = 4
    max_halvings: int = 5
    cold_start: ColdStart = "table5"
    fallback: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.max_iterations, int) or self.max_iterations < 1:
            raise ConfigError(f"max_iterations must be an int >= 1, got {self.max_iterations!r}")
        if not math.isfinite(self.tolerance) or self.tolerance <= 0.0:
            raise ConfigError(f"tolerance must be finite and > 0, got {self.tolerance!r}")
        if not self.max_condition > 1.0:
            raise ConfigError(f"max_condition must be > 1, got {self.max_condition!r}")
        if not isinstance(self.min_beacons, int) or self.min_beacons < 3:
            raise ConfigError(f"min_beacons must be an int >= 3, got {self.min_beacons!r}")
        if not isinstance(self.max_halvings, int) or self.max_halvings < 0:
            raise ConfigError(f"max_halvings must be an int >= 0, got {self.max_halvings!r}")
        if self.cold_start not in ("table5", "closed_form"):
            raise ConfigError(
                f"cold_start must be 'table5' or 'closed_form', got {self.cold_start!r}"
            )


@dataclass(frozen=True)
class GlsdcResult:
    """Outcome of one GLSDC solve.

    Attributes:
        converged: True if and only if the result carries a pose.
        reason: ``"converged"`` or why there is no pose.
        iterations: Gauss–Newton corrections applied (all attempts).
        condition_number: condition number of ``AᵀWA`` (== that of ``P``) at the last
            iterate; ``inf`` when singular or not evaluated (too few beacons).
        J: cost eq. 4.30 at the last iterate (dimensionless; about ``N − 3`` at the
            optimum for correctly weighted data).
        n_beacons: beacons in the measurement set.
        start: the start of the attempt that produced this result: ``"warm"``,
            ``"table5"`` or ``"closed_form"``.
        halvings: step halvings taken because a correction increased ``J`` (all
            attempts).
    """

    converged: bool
    reason: str
    iterations: int
    condition_number: float
    J: float
    n_beacons: int
    start: Start
    halvings: int = 0
    _p: FloatArray | None = field(default=None, repr=False)
    _sigma: FloatArray | None = field(default=None, repr=False)
    _P: FloatArray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        has_pose = self._p is not None and self._sigma is not None and self._P is not None
        if has_pose != self.converged:
            raise GlsdcError(
                f"a result has a pose if and only if it converged (converged="
                f"{self.converged!r}, pose given={has_pose!r})"
            )

    def _pose_part(self, value: FloatArray | None, name: str) -> FloatArray:
        if value is None:
            raise GlsdcError(f"GLSDC result has no {name}: {self.reason}")
        return value

    @property
    def p(self) -> FloatArray:
        """(3,) sensor position in the target frame, m. Raises GlsdcError without a pose."""
        return self._pose_part(self._p, "position")

    @property
    def sigma(self) -> FloatArray:
        """(3,) MRPs of ``A`` (target -> sensor), ``|σ| <= 1``. Raises GlsdcError without a pose."""
        return self._pose_part(self._sigma, "attitude")

    @property
    def P(self) -> FloatArray:
        """(6, 6) covariance ``(AᵀWA)⁻¹`` of ``[p (m), σ]``, eq. 4.39.

        Raises GlsdcError without a pose.
        """
        return self._pose_part(self._P, "covariance")


_Mat3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
_Vec3 = tuple[float, float, float]


def _l_from_p() -> FloatArray:
    """Constant (9, 36) map from a flattened 3×3 ``Q`` to the flattened (12, 3) ``[Q; Q[·×]]``.

    Row ``3 + 3j + l`` of the result, applied to ``h``, gives ``(Q [h×])_{jl}``, since
    ``[h×]_{ml} = ε_{mql} h_q``.
    """
    eps3 = np.zeros((3, 3, 3))
    for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        eps3[i, j, k] = 1.0
        eps3[i, k, j] = -1.0
    out = np.zeros((3, 3, 12, 3))
    for j in range(3):
        for m in range(3):
            out[j, m, j, m] = 1.0  # rows 0-2: Q itself
            for l in range(3):
                out[j, m, 3 + 3 * j + l, :] = eps3[m, :, l]
    return out.reshape(9, 36)


_L_FROM_P = _l_from_p()


class _Trial(NamedTuple):
    """Cost at one iterate and what the normal equations need from it."""

    J: float
    h: FloatArray  # (N, 3) predicted LOS
    inv_rho: FloatArray  # (N,) 1/range, 1/m
    out: FloatArray  # (N, 13, 1): [Q_i h_i (3), Q_i[h_i×] (9), b_i·h_i]
    qh: FloatArray  # (3N,) stacked Q_i h_i (contiguous)


class _Problem:
    """Per-solve constants and work buffers.

    The weighted residual and Jacobian use the 3N projector form: with
    ``Q_i = W_i^{1/2} = (I − b̃_i b̃_iᵀ)/σ_i`` (a scaled projector, ``Q_iᵀQ_i = W_i``),
    ``e_i = Q_i (b̃_i − h_i) = −Q_i h_i`` and ``G_i = Q_i H_i``, so ``GᵀG = AᵀWA`` and
    ``Gᵀe = AᵀWΔY`` exactly (eq. 4.38, 4.39). ``H_i`` is formed in sensor-frame
    perturbation coordinates ``[δq, δθ]`` with ``δq = A δp`` and ``δθ = M(σ) δσ``:
    ``H_i δp = (h_i h_iᵀ − I) δq/ρ_i`` (eq. 4.22) and ``H_i δσ = [h_i×] δθ`` (eq. 4.29).
    Then ``G = G' D`` with ``D = blkdiag(A, M)``; the step ``[δq, δθ]`` is solved from
    ``N' = G'ᵀG'`` and applied by :func:`_retract` (to first order ``δp = Aᵀ δq``,
    ``δσ = M⁻¹ δθ = ¼ B(σ) δθ``, as ``B Bᵀ = (1+σᵀσ)² I``), and ``AᵀWA = Dᵀ N' D`` is
    formed once, at the solution. This saves a 3×3 product per beacon per iteration.
    """

    __slots__ = ("G", "Gf", "L", "Q", "X", "abs_floor", "centre", "n", "rel_tol", "res_scale")

    def __init__(self, b: FloatArray, sig: FloatArray, X: FloatArray, tolerance: float) -> None:
        n = X.shape[0]
        self.n = n
        self.X = X
        self.centre = X.sum(axis=0) * (1.0 / n)
        Q = (_EYE3 - b[:, :, None] * b[:, None, :]) / sig[:, None, None]
        self.Q = Q
        L = np.empty((n, 13, 3))
        L[:, 0:12, :] = (Q.reshape(n, 9) @ _L_FROM_P).reshape(n, 12, 3)
        L[:, 12, :] = b
        self.L = L
        self.G = np.empty((n, 3, 6))
        self.Gf = self.G.reshape(3 * n, 6)
        w_norm = 1.0 / float(sig.min()) ** 2  # ‖W‖ = max_i 1/σ_i²
        self.rel_tol = tolerance / w_norm
        self.res_scale = _RES_FLOOR * math.sqrt(6.0 * n * w_norm)
        self.abs_floor = n * _ABS_FLOOR_UNIT * w_norm

    def resolution(self, J: float) -> float:
        """Floating-point resolution of ``J``: ``16 eps·√(2J·3N·‖W‖)`` plus the absolute floor.

        Each weighted residual ``Q_i h_i`` carries an absolute rounding error of a few
        ``eps/σ_i`` (it is a small difference of unit-size numbers), so ``J = ½‖e‖²`` is
        resolved only to about ``‖e‖·‖δe‖``.
        """
        return float(self.res_scale * math.sqrt(J) + self.abs_floor)

    def cost(self, p: FloatArray, A: _Mat3) -> _Trial:
        """Cost ``J`` (eq. 4.30) at ``p`` (3,) m and attitude ``A`` (rows, target -> sensor)."""
        d = self.X - p
        inv_rho = np.einsum("ij,ij->i", d, d) ** -0.5
        d *= inv_rho[:, None]
        h = np.dot(d, np.array(A).T)  # (N, 3) predicted LOS, eq. 4.18
        out = np.matmul(self.L, h[:, :, None])
        qh = out[:, 0:3, 0].reshape(3 * self.n)  # Q_i h_i = −e_i, stacked (3N,)
        return _Trial(0.5 * float(qh @ qh), h, inv_rho, out, qh)

    def normal(self, tr: _Trial) -> tuple[FloatArray, FloatArray]:
        """Primed normal equations ``N' = G'ᵀG'`` (6, 6) and ``g' = G'ᵀe`` (6,)."""
        n = self.n
        G = self.G
        G[:, :, 3:6] = tr.out[:, 3:12, 0].reshape(n, 3, 3)
        Gp = G[:, :, 0:3]
        inv_rho = tr.inv_rho
        np.multiply(tr.qh.reshape(n, 3, 1), (tr.h * inv_rho[:, None])[:, None, :], out=Gp)
        Gp -= self.Q * inv_rho[:, None, None]
        Gf = self.Gf
        return Gf.T @ Gf, -(tr.qh @ Gf)


def _dcm(s: _Vec3) -> _Mat3:
    """Attitude matrix eq. 4.14 in scalar arithmetic (3×3 is too small for numpy to pay)."""
    s1, s2, s3 = s
    ss = s1 * s1 + s2 * s2 + s3 * s3
    den = 1.0 / ((1.0 + ss) * (1.0 + ss))
    c8 = 8.0 * den
    c4 = 4.0 * (1.0 - ss) * den
    return (
        (1.0 + c8 * (s1 * s1 - ss), c8 * s1 * s2 + c4 * s3, c8 * s1 * s3 - c4 * s2),
        (c8 * s1 * s2 - c4 * s3, 1.0 + c8 * (s2 * s2 - ss), c8 * s2 * s3 + c4 * s1),
        (c8 * s1 * s3 + c4 * s2, c8 * s2 * s3 - c4 * s1, 1.0 + c8 * (s3 * s3 - ss)),
    )


def _retract(
    p: FloatArray, s: _Vec3, A: _Mat3, step: list[float], alpha: float, centre: FloatArray
) -> tuple[FloatArray, _Vec3, _Mat3]:
    """Apply ``alpha`` times a primed correction ``[δq, δθ]`` (``δq = A δp``, ``δθ = M δσ``).

    To first order this is ``x + α Δx`` (eq. 4.31). The attitude is updated by exact MRP
    composition (eq. 4.24) with ``δσ = α δθ/4`` (eq. 4.28), and the position by keeping
    the sensor-frame vector to the beacon centroid, ``c = A (X̄ − p)``, consistent with
    the step: ``δc = c × δθ − δq``, ``p' = X̄ − A'ᵀ (c + α δc)``. Rotating the sensor
    then moves it on a sphere around the beacons, along the curved valley of ``J`` that
    the weakly observable lateral-position/attitude direction forms at long range, where
    a straight step ``p + α Aᵀδq`` overshoots and must be halved several times.
    """
    q0, q1, q2, t0, t1, t2 = step[0:6]
    q0, q1, q2 = alpha * q0, alpha * q1, alpha * q2
    t0, t1, t2 = alpha * t0, alpha * t1, alpha * t2
    e0, e1, e2 = (centre - p).tolist()
    c0 = A[0][0] * e0 + A[0][1] * e1 + A[0][2] * e2
    c1 = A[1][0] * e0 + A[1][1] * e1 + A[1][2] * e2
    c2 = A[2][0] * e0 + A[2][1] * e1 + A[2][2] * e2
    n0 = c0 + (c1 * t2 - c2 * t1) - q0
    n1 = c1 + (c2 * t0 - c0 * t2) - q1
    n2 = c2 + (c0 * t1 - c1 * t0) - q2
    d0, d1, d2 = 0.25 * t0, 0.25 * t1, 0.25 * t2
    s0, s1, s2 = s
    dd = d0 * d0 + d1 * d1 + d2 * d2
    ss = s0 * s0 + s1 * s1 + s2 * s2
    den = 1.0 + ss * dd - 2.0 * (s0 * d0 + s1 * d1 + s2 * d2)
    a = 1.0 - ss
    b = 1.0 - dd
    # eq. 4.24: σ' = [(1−|σ|²) δ + (1−|δ|²) σ − 2 δ × σ] / (1 + |σ|²|δ|² − 2 σ·δ)
    s_new = _shadow(
        (
            (a * d0 + b * s0 - 2.0 * (d1 * s2 - d2 * s1)) / den,
            (a * d1 + b * s1 - 2.0 * (d2 * s0 - d0 * s2)) / den,
            (a * d2 + b * s2 - 2.0 * (d0 * s1 - d1 * s0)) / den,
        )
    )
    A_new = _dcm(s_new)
    p_new = centre - np.array(
        (
            A_new[0][0] * n0 + A_new[1][0] * n1 + A_new[2][0] * n2,
            A_new[0][1] * n0 + A_new[1][1] * n1 + A_new[2][1] * n2,
            A_new[0][2] * n0 + A_new[1][2] * n1 + A_new[2][2] * n2,
        )
    )
    return p_new, s_new, A_new


def _cholesky_solve(N: FloatArray, g: FloatArray) -> list[float] | None:
    """Solve the 6×6 SPD system ``N x = g`` by a hand-unrolled Cholesky factorization.

    ``N = L Lᵀ``, then ``L y = g`` and ``Lᵀ x = y``. Returns ``[x_0..x_5, gᵀx]`` (the
    last entry is twice the decrease of J predicted by eq. 4.37). Returns None when ``N`` is not
    numerically positive definite (a pivot <= 0). Straight-line scalar code: for a 6×6
    system it is several times faster than a sequence of numpy calls.
    """
    a: list[float] = N.ravel().tolist()
    g0, g1, g2, g3, g4, g5 = g.tolist()
    d = a[0]
    if not d > 0.0:
        return None
    l00 = math.sqrt(d)
    i0 = 1.0 / l00
    l10 = (a[6]) * i0
    l20 = (a[12]) * i0
    l30 = (a[18]) * i0
    l40 = (a[24]) * i0
    l50 = (a[30]) * i0
    d = a[7] - l10 * l10
    if not d > 0.0:
        return None
    l11 = math.sqrt(d)
    i1 = 1.0 / l11
    l21 = (a[13] - l20 * l10) * i1
    l31 = (a[19] - l30 * l10) * i1
    l41 = (a[25] - l40 * l10) * i1
    l51 = (a[31] - l50 * l10) * i1
    d = a[14] - l20 * l20 - l21 * l21
    if not d > 0.0:
        return None
    l22 = math.sqrt(d)
    i2 = 1.0 / l22
    l32 = (a[20] - l30 * l20 - l31 * l21) * i2
    l42 = (a[26] - l40 * l20 - l41 * l21) * i2
    l52 = (a[32] - l50 * l20 - l51 * l21) * i2
    d = a[21] - l30 * l30 - l31 * l31 - l32 * l32
    if not d > 0.0:
        return None
    l33 = math.sqrt(d)
    i3 = 1.0 / l33
    l43 = (a[27] - l40 * l30 - l41 * l31 - l42 * l32) * i3
    l53 = (a[33] - l50 * l30 - l51 * l31 - l52 * l32) * i3
    d = a[28] - l40 * l40 - l41 * l41 - l42 * l42 - l43 * l43
    if not d > 0.0:
        return None
    l44 = math.sqrt(d)
    i4 = 1.0 / l44
    l54 = (a[34] - l50 * l40 - l51 * l41 - l52 * l42 - l53 * l43) * i4
    d = a[35] - l50 * l50 - l51 * l51 - l52 * l52 - l53 * l53 - l54 * l54
    if not d > 0.0:
        return None
    l55 = math.sqrt(d)
    i5 = 1.0 / l55
    y0 = (g0) * i0
    y1 = (g1 - l10 * y0) * i1
    y2 = (g2 - l20 * y0 - l21 * y1) * i2
    y3 = (g3 - l30 * y0 - l31 * y1 - l32 * y2) * i3
    y4 = (g4 - l40 * y0 - l41 * y1 - l42 * y2 - l43 * y3) * i4
    y5 = (g5 - l50 * y0 - l51 * y1 - l52 * y2 - l53 * y3 - l54 * y4) * i5
    x5 = (y5) * i5
    x4 = (y4 - l54 * x5) * i4
    x3 = (y3 - l43 * x4 - l53 * x5) * i3
    x2 = (y2 - l32 * x3 - l42 * x4 - l52 * x5) * i2
    x1 = (y1 - l21 * x2 - l31 * x3 - l41 * x4 - l51 * x5) * i1
    x0 = (y0 - l10 * x1 - l20 * x2 - l30 * x3 - l40 * x4 - l50 * x5) * i0
    return [x0, x1, x2, x3, x4, x5, g0 * x0 + g1 * x1 + g2 * x2 + g3 * x3 + g4 * x4 + g5 * x5]


def _shadow(s: _Vec3) -> _Vec3:
    ss = s[0] * s[0] + s[1] * s[1] + s[2] * s[2]
    if ss > 1.0:
        return (-s[0] / ss, -s[1] / ss, -s[2] / ss)
    return s


class _Attempt(NamedTuple):
    """Outcome of one Gauss–Newton run from one start."""

    ok: bool
    reason: str
    iterations: int
    p: FloatArray
    sigma: _Vec3
    J: float
    N_primed: FloatArray | None
    halvings: int
    trial: _Trial | None


def _run(prob: _Problem, p0: FloatArray, s0: _Vec3, settings: GlsdcSettings) -> _Attempt:
    p = p0.copy()
    s = _shadow(s0)
    A = _dcm(s)
    tr = prob.cost(p, A)
    J = tr.J
    if not math.isfinite(J):
        return _Attempt(False, f"cost not finite at the start p={p!r}", 0, p, s, J, None, 0, None)
    Np, gp = prob.normal(tr)
    iterations = 0
    halvings = 0
    while True:
        if iterations >= settings.max_iterations:
            return _Attempt(
                False,
                f"not converged after max_iterations={settings.max_iterations} (J={J:.6g})",
                iterations, p, s, J, Np, halvings, tr,
            )
        step = _cholesky_solve(Np, gp)  # eq. 4.38 in primed coordinates
        if step is None:
            return _Attempt(
                False,
                "degenerate geometry: normal matrix A^T W A is not positive definite",
                iterations, p, s, J, Np, halvings, tr,
            )
        # Eq. 4.40 with J_{k+1} from its linear prediction eq. 4.37: the predicted decrease
        # is ½ Δxᵀ(AᵀWA)Δx = ½ (AᵀWΔY)ᵀΔx. Below the threshold the correction cannot
        # change J measurably, so x_k is the solution and the step is not taken.
        threshold = prob.rel_tol * J + prob.resolution(J)
        predicted = 0.5 * step[6]
        if predicted <= threshold:
            return _Attempt(True, "converged", iterations, p, s, J, Np, halvings, tr)
        limit = J + prob.resolution(J)
        scale = 1.0
        for _ in range(settings.max_halvings + 1):
            p_new, s_new, A_new = _retract(p, s, A, step, scale, prob.centre)
            tr_new = prob.cost(p_new, A_new)
            cost_new = tr_new.J
            if cost_new <= limit:  # False for NaN
                break
            scale *= 0.5
            halvings += 1
        else:
            return _Attempt(
                False,
                f"J increased on every step after max_halvings={settings.max_halvings} "
                f"halvings (J={J:.6g})",
                iterations, p, s, J, Np, halvings, tr,
            )
        iterations += 1
        change = J - tr_new.J
        p, s, A, tr, J = p_new, s_new, A_new, tr_new, tr_new.J
        Np, gp = prob.normal(tr)
        if abs(change) <= threshold:  # eq. 4.40 on the measured change
            return _Attempt(True, "converged", iterations, p, s, J, Np, halvings, tr)


def _check_inputs(
    b: ArrayLike, sigma: ArrayLike, beacons: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Cheap validation for the per-epoch path; the full diagnosis only on failure."""
    b_arr = np.asarray(b, dtype=np.float64)
    s_arr = np.asarray(sigma, dtype=np.float64)
    X = np.asarray(beacons, dtype=np.float64)
    ok = (
        b_arr.ndim == 2
        and b_arr.shape[1:] == (3,)
        and s_arr.shape == (b_arr.shape[0],)
        and X.shape == b_arr.shape
    )
    if ok and b_arr.shape[0] > 0:
        ok = (
            float(np.abs(np.einsum("ij,ij->i", b_arr, b_arr) - 1.0).max()) <= 2.0 * UNIT_TOLERANCE
            and float(s_arr.min()) > 0.0
            and math.isfinite(float(s_arr.sum()) + float(X.sum()))
        )
    if ok:
        return b_arr, s_arr, X
    b_arr, s_arr = check_los(b_arr, s_arr)
    if X.shape != b_arr.shape:
        raise MeasurementError(
            f"beacons must have shape {b_arr.shape!r} to match b, got shape {X.shape!r}"
        )
    if not np.all(np.isfinite(X)):
        raise MeasurementError(f"beacons must be finite, got {X!r}")
    return b_arr, s_arr, X  # valid, but the fast sum check overflowed


def _as_start(x0: tuple[ArrayLike, ArrayLike]) -> tuple[FloatArray, _Vec3]:
    try:
        p_raw, s_raw = x0
    except (TypeError, ValueError) as err:
        raise GlsdcError(f"x0 must be a (position, mrp) pair, got {x0!r}") from err
    p0 = np.asarray(p_raw, dtype=np.float64)
    s0 = np.asarray(s_raw, dtype=np.float64)
    if p0.shape != (3,) or s0.shape != (3,):
        raise GlsdcError(f"x0 must be ((3,), (3,)), got shapes {p0.shape!r} and {s0.shape!r}")
    if not (np.all(np.isfinite(p0)) and np.all(np.isfinite(s0))):
        raise GlsdcError(f"x0 must be finite, got p={p0!r}, sigma={s0!r}")
    sv = s0.tolist()
    return p0, (sv[0], sv[1], sv[2])


def solve(
    b: ArrayLike,
    sigma: ArrayLike,
    beacons: ArrayLike,
    x0: tuple[ArrayLike, ArrayLike] | None = None,
    settings: GlsdcSettings | None = None,
) -> GlsdcResult:
    """Estimate the sensor pose from one epoch of LOS measurements by GLSDC.

    Args:
        b: (N, 3) measured unit LOS vectors, sensor frame.
        sigma: (N,) 1-sigma angular noise of each vector, rad.
        beacons: (N, 3) positions of the measured beacons, target frame, m (row ``i``
            is the beacon seen along ``b[i]``).
        x0: warm start ``(p (3,) m, σ (3,) MRPs)``, normally the previous solution;
            None for a cold start (``settings.cold_start``).
        settings: iteration settings; defaults to :class:`GlsdcSettings`.

    Returns:
        The :class:`GlsdcResult`; ``converged`` False (with a reason, and no pose) for
        too few beacons, degenerate geometry, divergence or a mirror solution.

    Raises:
        MeasurementError: if ``b``, ``sigma`` or ``beacons`` are malformed.
        GlsdcError: if ``x0`` is malformed.
    """
    cfg = settings if settings is not None else _DEFAULT_SETTINGS
    b_arr, s_arr, X = _check_inputs(b, sigma, beacons)
    n = b_arr.shape[0]
    warm = _as_start(x0) if x0 is not None else None
    first: Start = "warm" if warm is not None else cfg.cold_start
    if n < cfg.min_beacons:
        return GlsdcResult(
            converged=False,
            reason=f"too few beacons: {n} measured, min_beacons={cfg.min_beacons}",
            iterations=0,
            condition_number=math.inf,
            J=0.0,
            n_beacons=n,
            start=first,
        )
    prob = _Problem(b_arr, s_arr, X, cfg.tolerance)
    starts: list[Start] = [first]
    if cfg.fallback and first != "closed_form":
        starts.append("closed_form")
    total = 0
    halvings = 0
    reasons: list[str] = []
    result: GlsdcResult | None = None
    for start in starts:
        if start == "warm" and warm is not None:
            p0, s0 = warm
        elif start == "table5":
            p0, s0 = np.array(TABLE5_POSITION), TABLE5_SIGMA
        else:
            try:
                p_init, s_init = initial_pose(b_arr, X)
            except InitializerError as err:
                reasons.append(f"closed-form initializer failed: {err}")
                break
            sv = s_init.tolist()
            p0, s0 = p_init, (sv[0], sv[1], sv[2])
        attempt = _run(prob, p0, s0, cfg)
        total += attempt.iterations
        halvings += attempt.halvings
        result = _finish(attempt, cfg, n, total, start, halvings)
        if result.converged:
            return result
        reasons.append(f"{start} start: {result.reason}")
    return GlsdcResult(
        converged=False,
        reason="; ".join(reasons),
        iterations=total,
        condition_number=result.condition_number if result is not None else math.inf,
        J=result.J if result is not None else math.inf,
        n_beacons=n,
        start=result.start if result is not None else starts[-1],
        halvings=halvings,
    )


def _finish(
    attempt: _Attempt,
    cfg: GlsdcSettings,
    n: int,
    total: int,
    start: Start,
    halvings: int,
) -> GlsdcResult:
    Np = attempt.N_primed
    tr = attempt.trial
    if Np is None or tr is None:
        return GlsdcResult(False, attempt.reason, total, math.inf, math.inf, n, start, halvings)
    s1, s2, s3 = attempt.sigma
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = _dcm(attempt.sigma)
    ss = s1 * s1 + s2 * s2 + s3 * s3
    den = 1.0 / ((1.0 + ss) * (1.0 + ss))
    k = 4.0 * (1.0 - ss) * den
    m = 8.0 * den
    # D = blkdiag(A, M), M = 4 Bᵀ(σ)/(1+σᵀσ)² (eq. 4.29): A^T W A = Dᵀ N' D.
    D = np.array(
        [
            [a00, a01, a02, 0.0, 0.0, 0.0],
            [a10, a11, a12, 0.0, 0.0, 0.0],
            [a20, a21, a22, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, k + m * s1 * s1, m * (s1 * s2 + s3), m * (s1 * s3 - s2)],
            [0.0, 0.0, 0.0, m * (s1 * s2 - s3), k + m * s2 * s2, m * (s2 * s3 + s1)],
            [0.0, 0.0, 0.0, m * (s1 * s3 + s2), m * (s2 * s3 - s1), k + m * s3 * s3],
        ]
    )
    N = D.T @ Np @ D  # A^T W A in [p, σ] coordinates
    lam = np.linalg.eigvalsh(N)
    cond = float(lam[-1] / lam[0]) if lam[0] > 0.0 else math.inf
    if not attempt.ok:
        return GlsdcResult(False, attempt.reason, total, cond, attempt.J, n, start, halvings)
    if cond > cfg.max_condition:
        return GlsdcResult(
            False,
            f"degenerate geometry: condition number {cond:.3g} exceeds "
            f"max_condition={cfg.max_condition:.3g}",
            total, cond, attempt.J, n, start, halvings,
        )
    if float(tr.out[:, 12, 0].min()) <= 0.0:  # b̃_i · h_i
        return GlsdcResult(
            False,
            "mirror solution: a predicted line of sight points opposite to its measurement",
            total, cond, attempt.J, n, start, halvings,
        )
    P = np.linalg.inv(N)  # eq. 4.39: the covariance itself is the output
    P = 0.5 * (P + P.T)
    return GlsdcResult(
        converged=True,
        reason="converged",
        iterations=total,
        condition_number=cond,
        J=attempt.J,
        n_beacons=n,
        start=start,
        halvings=halvings,
        _p=attempt.p,
        _sigma=np.array(attempt.sigma),
        _P=P,
    )


_DEFAULT_SETTINGS = GlsdcSettings()
