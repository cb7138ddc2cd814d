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
``AᵀWA = GᵀG`` and ``AᵀWΔY = Gᵀe`` exactly. ``H_i`` is formed in sensor-frame
perturbation coordinates ``[δq, δθ] = D [δp, δσ]``, ``D = blkdiag(A, M(σ))`` (eq. 4.22,
4.29), and the 6×6 normal equations are accumulated beacon by beacon and solved by
Cholesky (never an explicit inverse in the step); ``AᵀWA = Dᵀ N' D`` is formed, and
``P`` inverted, once, at the solution, because it is the output.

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

Implementation
--------------
One attempt (from one start) runs in the compiled kernel
:func:`visnav_estimator.glsdc_kernels.solve_attempt` (numba, float64, no fastmath):
input check, cost, normal equations, Cholesky step, retraction, shadow switch, halving,
stopping rule, and at the solution the condition number (Jacobi eigenvalues), the mirror
check and the covariance. This module validates the shapes, chooses the starts, runs
the closed-form initializer of :mod:`visnav_estimator.initializer` (numpy; lost lock
only) and turns the kernel's status into a :class:`GlsdcResult`; the inputs are passed
to the kernel as C-contiguous writeable float64 arrays (copied when they are not), so one
compiled version serves every caller. A warm-started epoch of 8 beacons costs about
10 µs, three quarters of it in the kernel, against about 45 µs for OpenCV's
``solvePnP`` SQPNP on the same epochs (``bench/bench_glsdc.py``). The condition number
comes from Jacobi eigenvalues, which resolve the smallest eigenvalue of ``AᵀWA`` to
about 1e-11 relative where LAPACK's tridiagonal solver is off by up to 1e-7 (condition
numbers up to 1e9 on the approach). Call :func:`visnav_estimator.glsdc_kernels.warm_up`
once before the first epoch to compile (or load from the cache) the kernels.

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
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav_estimator import glsdc_kernels as _k
from visnav_estimator.errors import ConfigError, GlsdcError, InitializerError, MeasurementError
from visnav_estimator.initializer import initial_pose
from visnav_estimator.model import UNIT_TOLERANCE

__all__ = [
    "TABLE5_POSITION",
    "TABLE5_SIGMA",
    "GlsdcResult",
    "GlsdcSettings",
    "pose_result",
    "solve",
    "too_few_result",
]

FloatArray = NDArray[np.float64]
ColdStart = Literal["table5", "closed_form"]
Start = Literal["warm", "table5", "closed_form"]

#: Seed Table 5 initial guess: position (m, target frame) and MRPs.
TABLE5_POSITION: tuple[float, float, float] = (-1.0, 1.0, 1.0)
TABLE5_SIGMA: tuple[float, float, float] = (0.0, 0.0, 0.0)

#: The Table 5 start as the kernel takes it, ``[p, σ]`` (6,); the kernel only reads it.
_TABLE5_X0 = np.array(TABLE5_POSITION + TABLE5_SIGMA, dtype=np.float64)

#: Settings passed to the kernel, with the Python type it is compiled for.
_NUMERIC_FIELDS: tuple[tuple[str, type[int] | type[float]], ...] = (
    ("max_iterations", int),
    ("tolerance", float),
    ("max_condition", float),
    ("min_beacons", int),
    ("max_halvings", int),
)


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
        # The kernel is compiled for int and float arguments: store exactly those types
        # (an int tolerance or a bool count would otherwise compile another version).
        for name, kind in _NUMERIC_FIELDS:
            object.__setattr__(self, name, kind(getattr(self, name)))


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


_new_result = object.__new__


def pose_result(
    iterations: int, cond: float, J: float, n: int, start: Start, halvings: int,
    pose: FloatArray,
) -> GlsdcResult:
    """The converged :class:`GlsdcResult` of a kernel pose (42,) ``[p, σ, P row-major]``.

    Equal to ``GlsdcResult(True, "converged", ...)`` with the pose as views of ``pose``;
    the fields are set on the instance directly because the generated ``__init__`` of a
    frozen dataclass (one ``object.__setattr__`` per field, then ``__post_init__``) is the
    largest single cost of a warm-started epoch. The invariant ``__post_init__`` checks
    (a pose if and only if converged) holds by construction here.
    """
    res = _new_result(GlsdcResult)
    res.__dict__.update(
        converged=True,
        reason="converged",
        iterations=iterations,
        condition_number=cond,
        J=J,
        n_beacons=n,
        start=start,
        halvings=halvings,
        _p=pose[0:3],
        _sigma=pose[3:6],
        _P=pose[6:42].reshape(6, 6),
    )
    return res


def _as_arrays(
    b: ArrayLike, sigma: ArrayLike, beacons: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The measurement arrays as C-contiguous, aligned, writeable float64 (shapes checked).

    Those are the array types the kernels are compiled for; any other array (read-only
    buffer of a decoded message, a strided view, another dtype) is copied.
    """
    b_arr = np.asarray(b, dtype=np.float64)
    s_arr = np.asarray(sigma, dtype=np.float64)
    X = np.asarray(beacons, dtype=np.float64)
    if b_arr.ndim != 2 or b_arr.shape[1] != 3:
        raise MeasurementError(f"b must have shape (N, 3), got shape {b_arr.shape!r}")
    n = b_arr.shape[0]
    if s_arr.shape != (n,):
        raise MeasurementError(
            f"sigma must have shape ({n},) to match b, got shape {s_arr.shape!r}"
        )
    if X.shape != b_arr.shape:
        raise MeasurementError(
            f"beacons must have shape {b_arr.shape!r} to match b, got shape {X.shape!r}"
        )
    if not b_arr.flags.carray:
        b_arr = np.array(b_arr, order="C")
    if not s_arr.flags.carray:
        s_arr = np.array(s_arr, order="C")
    if not X.flags.carray:
        X = np.array(X, order="C")
    return b_arr, s_arr, X


def _input_error(code: int, b: FloatArray, s: FloatArray, X: FloatArray) -> MeasurementError:
    """The :class:`MeasurementError` for an input code of :func:`~.glsdc_kernels.check_epoch`."""
    if code == _k.LOS_NOT_FINITE:
        return MeasurementError(f"b must be finite, got {b!r}")
    if code == _k.SIGMA_INVALID:
        return MeasurementError(f"sigma must be finite and > 0 rad, got {s!r}")
    if code == _k.LOS_NOT_UNIT:
        # The kernel's arithmetic, elementwise: the same rows fail.
        norms = np.sqrt(b[:, 0] * b[:, 0] + b[:, 1] * b[:, 1] + b[:, 2] * b[:, 2])
        bad = np.abs(norms - 1.0) > UNIT_TOLERANCE
        return MeasurementError(
            f"LOS vectors must be unit length, got norms {norms[bad]!r} at rows "
            f"{np.flatnonzero(bad)!r}"
        )
    return MeasurementError(f"beacons must be finite, got {X!r}")


def _check_values(b: FloatArray, s: FloatArray, X: FloatArray) -> None:
    code, _ = _k.check_epoch(b, s, X)
    if code != 0:
        raise _input_error(code, b, s, X)


def _as_start(x0: tuple[ArrayLike, ArrayLike]) -> FloatArray:
    """The warm start ``(p, σ)`` as the kernel's (6,) ``[p, σ]`` (finiteness: the kernel's)."""
    try:
        p_raw, s_raw = x0
    except (TypeError, ValueError) as err:
        raise GlsdcError(f"x0 must be a (position, mrp) pair, got {x0!r}") from err
    p0 = np.asarray(p_raw, dtype=np.float64)
    s0 = np.asarray(s_raw, dtype=np.float64)
    if p0.shape != (3,) or s0.shape != (3,):
        raise GlsdcError(f"x0 must be ((3,), (3,)), got shapes {p0.shape!r} and {s0.shape!r}")
    return np.concatenate((p0, s0))


def _reason(status: int, cfg: GlsdcSettings, J: float, cond: float, x: FloatArray) -> str:
    """Why a kernel attempt with ``status`` (not converged) gave no pose."""
    if status == _k.MAX_ITERATIONS:
        return f"not converged after max_iterations={cfg.max_iterations} (J={J:.6g})"
    if status == _k.NOT_POSITIVE_DEFINITE:
        return "degenerate geometry: normal matrix A^T W A is not positive definite"
    if status == _k.DIVERGED:
        return (
            f"J increased on every step after max_halvings={cfg.max_halvings} "
            f"halvings (J={J:.6g})"
        )
    if status == _k.COST_NOT_FINITE:
        return f"cost not finite at the start p={x[0:3]!r}"
    if status == _k.ILL_CONDITIONED:
        return (
            f"degenerate geometry: condition number {cond:.3g} exceeds "
            f"max_condition={cfg.max_condition:.3g}"
        )
    if status == _k.MIRROR:
        return "mirror solution: a predicted line of sight points opposite to its measurement"
    if status == _k.START_NOT_FINITE:
        return f"start not finite: p={x[0:3]!r}, sigma={x[3:6]!r}"
    raise GlsdcError(f"unknown GLSDC kernel status {status!r}")


def too_few_result(n: int, cfg: GlsdcSettings, start: Start) -> GlsdcResult:
    """The result of a solve refused for fewer than ``cfg.min_beacons`` beacons (``n``)."""
    return GlsdcResult(
        converged=False,
        reason=f"too few beacons: {n} measured, min_beacons={cfg.min_beacons}",
        iterations=0,
        condition_number=math.inf,
        J=0.0,
        n_beacons=n,
        start=start,
    )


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
    b_arr, s_arr, X = _as_arrays(b, sigma, beacons)
    n = b_arr.shape[0]
    first: Start
    if x0 is not None:
        try:
            x_start: FloatArray | None = _as_start(x0)
        except GlsdcError:
            _check_values(b_arr, s_arr, X)  # malformed measurements are reported first
            raise
        first = "warm"
    else:
        first = cfg.cold_start
        x_start = _TABLE5_X0 if first == "table5" else None
    pose = np.empty(_k.POSE_SIZE)
    total = 0
    halvings = 0
    reasons: list[str] = []
    last: tuple[float, float, Start] | None = None
    start = first
    while True:
        if x_start is None:  # the closed-form start
            if start == first:
                _check_values(b_arr, s_arr, X)
                if n < cfg.min_beacons:
                    return too_few_result(n, cfg, first)
            try:
                p_init, s_init = initial_pose(b_arr, X)
            except InitializerError as err:
                reasons.append(f"closed-form initializer failed: {err}")
                break
            x_start = np.concatenate((p_init, s_init))
        status, _, iterations, halved, J, cond = _k.solve_attempt(
            b_arr, s_arr, X, x_start, cfg.max_iterations, cfg.max_halvings, cfg.tolerance,
            cfg.max_condition, cfg.min_beacons, pose,
        )
        if status == _k.CONVERGED:
            return pose_result(total + iterations, cond, J, n, start, halvings + halved, pose)
        if status >= _k.LOS_NOT_FINITE:
            raise _input_error(status, b_arr, s_arr, X)
        if status == _k.TOO_FEW_BEACONS:
            return too_few_result(n, cfg, first)
        if status == _k.START_NOT_FINITE and start == "warm":
            raise GlsdcError(f"x0 must be finite, got p={x_start[0:3]!r}, sigma={x_start[3:6]!r}")
        total += iterations
        halvings += halved
        last = (cond, J, start)
        reasons.append(f"{start} start: {_reason(status, cfg, J, cond, x_start)}")
        if start == "closed_form" or not cfg.fallback:
            break
        start = "closed_form"
        x_start = None
    return GlsdcResult(
        converged=False,
        reason="; ".join(reasons),
        iterations=total,
        condition_number=last[0] if last is not None else math.inf,
        J=last[1] if last is not None else math.inf,
        n_beacons=n,
        start=last[2] if last is not None else start,
        halvings=halvings,
    )


_DEFAULT_SETTINGS = GlsdcSettings()
