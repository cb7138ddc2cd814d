r"""Zero-acceleration extended Kalman filter on VisNav lines of sight (seed §5.1–5.2).

State (12,) ``x = [p, σ, v, ω]``
--------------------------------
* ``p`` (3,) sensor position in the target frame, m.
* ``σ`` (3,) MRPs of ``A(σ)`` mapping target-frame vectors into the sensor frame
  (eq. 4.12, 4.14); kept in the set ``|σ| <= 1``.
* ``v`` (3,) sensor velocity ``ṗ`` in the **target** frame, m/s (constant between
  measurements; the published twist rotates it into the sensor frame, ``v_s = A(σ) v``).
* ``ω`` (3,) sensor angular rate in the **sensor** frame, rad/s (body rates).

Model (eq. 5.16), with white noises ``d_v``, ``d_ω`` of densities ``q_v``, ``q_ω`` (eq. 6.2)::

    ṗ = v,   σ̇ = ¼ B(σ) ω,   v̇ = d_v,   ω̇ = d_ω,
    B(σ) = (1 − σᵀσ) I + 2[σ×] + 2σσᵀ                                   (4.16)

    F = [[0, 0,        I, 0     ],                                    (5.17)
         [0, ∂σ̇/∂σ,   0, ¼B(σ) ],
         [0, 0,        0, 0     ],
         [0, 0,        0, 0     ]],
    ∂σ̇/∂σ = ½ (−ωσᵀ − [ω×] + (σᵀω) I + σωᵀ)                            (5.18)

    Q_c = diag(0₃, 0₃, q_v I₃, q_ω I₃)   (G of §5.2: no noise on the exact kinematics)

Measurement (eq. 4.17–4.18, 4.22, 4.29 via :mod:`visnav_estimator.model`), used directly
(not the GLSDC pose), in the full-rank tangent-plane form: for beacon ``i`` with measured
unit vector ``b̃_i``, ``T_i`` (2, 3) an orthonormal basis normal to ``b̃_i``::

    e_i = T_i (b̃_i − A(σ) r_i(p))      (2,)   innovation
    H_i = T_i [∂h_i/∂p, ∂h_i/∂σ, 0, 0] (2, 12)
    R_i = σ_i² I₂                        (2, 2), rad²

Update (eq. 5.11–5.14) with the Joseph form instead of eq. 5.12, so ``P`` stays symmetric
positive definite under round-off and with the sub-optimal gains of a gated update::

    S = H P⁻ Hᵀ + R,   K = P⁻ Hᵀ S⁻¹,   x⁺ = x⁻ + K e,
    P⁺ = (I − K H) P⁻ (I − K H)ᵀ + K R Kᵀ,   NIS = eᵀ S⁻¹ e  (χ² with 2M dof)

Second-order terms (the Gaussian second-order filter): at long range the
lateral-translation/rotation direction is weakly observable (about 5 m of position 1-sigma
at 67 m on the approach) and the bearings curve along it, so a first-order update started
from the GLSDC pose (itself metres off along that direction) takes the curvature for
information: on the approach (seed 1) 76 % / 69 % of the position+attitude error
components lay within 3 sigma in t = 0–5 s / 5–10 s, against 98.6–100 % when the same
filter started from the true pose with GLSDC's covariance. While ``tr(P_pp)/ρ²`` is not
negligible against the LOS noise (:data:`SECOND_ORDER_THRESHOLD`), the update adds the
second-order mean ``½ tr(G_k P₆)`` to the prediction and ``½ tr(G_k P₆ G_l P₆)`` to ``S``
(``G_k`` the Hessian of residual component ``k`` in ``[p, σ]``, ``P₆`` that block of
``P⁻``), both before the gate, and the Joseph form takes ``R`` plus that term as the
measurement covariance; the terms fade by themselves as ``P`` shrinks.

Outlier gate: each beacon's own 2-dof statistic ``e_iᵀ S_ii⁻¹ e_i`` is compared with the
chi-square quantile ``−2 ln(1 − P_gate)``; the beacons beyond it are left out of the update.
The gate opens only after the first :data:`GATE_WARMUP_UPDATES` updates following an
initialization: while a filter started far off (the seed's 80 % start with ``P0 = 1e3 I``)
is still converging, its linearization errors exceed its covariance and a gate would
reject the very measurements that correct it.

Shadow set: when ``|σ| > 1`` after a propagation or an update, ``σ → σˢ = −σ/|σ|²`` (same
attitude) and the covariance follows with the exact Jacobian of that map::

    ∂σˢ/∂σ = (2σσᵀ − |σ|² I) / |σ|⁴,   P → T P Tᵀ,   T = diag(I, ∂σˢ/∂σ, I, I)

Time-multiplexed beacons (``t_offset``): each beacon is predicted at its own sample time
``t_i``. Two equivalent methods are provided (:meth:`LosEkf.update_epoch`):

* ``sequential``: group the beacons by sample time, propagate to each group's time and
  update there, in time order (one propagation and one update per group).
* ``batch`` (default): propagate once to the latest sample time ``t_ref`` and update all
  beacons together, each predicted from the state carried back deterministically to its
  own time, ``x_i = f(x(t_ref), τ_i)``, ``τ_i = t_i − t_ref <= 0``, with Jacobian
  ``H_i Φ(τ_i)``, ``Φ(τ) = I + Fτ + F²τ²/2`` (``|F τ| <= 1e-2`` here, so the truncation is
  below 1e-7). The two agree up to the process noise entering within the epoch's spread
  (a few ms), which the batch form neglects: for the reference scenario (7 ms,
  ``q_v = 1e-2``, 2.5 m range) that is below 1e-4 of the measurement variance, while the
  batch form costs one propagation and one update per epoch instead of one per beacon.
  A sample time earlier than the filter's time (negative ``t_offset``) is handled the
  same way in both methods.

Implementation: the per-epoch arithmetic (propagation, update, shadow set, outputs) is
compiled, :mod:`visnav_estimator.ekf_kernels`; the classes here hold the state and the
bookkeeping.

Discretization (better than eq. 5.10's ``Φ ≈ I + F Δt``)
-------------------------------------------------------
* The **state** is propagated with the exact solution of the kinematics for constant
  ``v`` and ``ω``: ``p ← p + v Δt`` and ``A(σ) ← exp(−[ω×] Δt) A(σ)``, i.e. the MRP
  composition ``σ ← σ_δ ⊗ σ`` with ``σ_δ = tan(|ω|Δt/4) ω/|ω|`` (eq. 4.24), so the
  attitude never drifts off the rotation group, whatever the step.
* The **covariance** uses Van Loan's method: the exponential of
  ``[[−F, Q_c], [0, Fᵀ]] Δt`` gives both ``Φ = e^{FΔt}`` and
  ``Q_d = ∫₀^Δt e^{Fs} Q_c e^{Fᵀs} ds`` exactly for the linearization held over the step;
  :func:`transition_and_noise` sums the two series that block exponential consists of,
  with scaling and squaring, to round-off (:mod:`visnav_estimator.ekf_kernels`). ``F`` is
  evaluated at the mid-step attitude, so ``Φ`` agrees
  with the Jacobian of the exact discrete flow to ``O(Δt³)`` (``I + FΔt``: ``O(Δt²)``);
  the position–velocity blocks of ``Φ`` and ``Q_d`` are exact.
  ``I + FΔt`` drops the ``F²Δt²/2`` terms; worse, pairing it with ``Q_c Δt`` puts no process
  noise on position and attitude at all within a step, whereas the exact ``Q_d`` has the
  ``q_v Δt³/3`` position and ``q_v Δt²/2`` position–velocity terms (and their attitude–rate
  counterparts through ``¼B``). Those are what keep the filter honest through a dropout
  (long ``Δt``) and what make its NEES consistent.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav_estimator import ekf_kernels as k
from visnav_estimator.errors import EstimatorError, MeasurementError

__all__ = [
    "EkfSettings",
    "EpochStep",
    "EpochUpdate",
    "LosEkf",
    "LosUpdate",
    "ZeroAccelEkf",
    "chi2_gate_2dof",
    "dcm",
    "mrp_B",
    "mrp_M",
    "mrp_exp_step",
    "mrp_rate_jacobian",
    "pose_covariance_second_order",
    "shadow_jacobian",
    "skew",
    "tangent_frames",
    "transition_and_noise",
]

FloatArray = NDArray[np.float64]

#: Updates after an initialization before the outlier gate applies.
GATE_WARMUP_UPDATES = 20

#: ``tr(P_pp)/ρ²`` (rad², position variance over squared beacon range), as a fraction of
#: the smallest LOS 1-sigma (rad), below which the second-order terms are left out.
SECOND_ORDER_THRESHOLD = 0.1

#: Largest ``√tr(P_pp)/ρ`` for which the second-order expansion is applied.
SECOND_ORDER_MAX_RELATIVE = 0.25

#: Central-difference step of the second-order terms, in units of each state's 1-sigma.
SECOND_ORDER_STEP = 1e-3

#: Sample times closer than this are one group of a time-multiplexed epoch, s.
TIME_GROUP_TOLERANCE = 1e-9


# ---------------------------------------------------------------------------- MRP maths
def skew(v: FloatArray) -> FloatArray:
    """Cross-product matrix ``[v×]`` (eq. 4.10) of a (3,) vector -> (3, 3)."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _vec3(v: ArrayLike) -> FloatArray:
    return np.ascontiguousarray(v, dtype=np.float64).reshape(3)


def tangent_frames(b: ArrayLike) -> FloatArray:
    """Orthonormal bases (N, 2, 3) of the planes normal to unit vectors ``b`` (N, 3).

    Same contract as :func:`visnav_estimator.model.tangent_basis` (rows orthonormal and
    normal to ``b_i``), built without cross products for the filters' hot path: the
    branch-free construction of Duff et al. (2017), well conditioned for every ``b``.
    """
    return k.tangent_frames(np.ascontiguousarray(b, dtype=np.float64).reshape(-1, 3))


def dcm(sigma: ArrayLike) -> FloatArray:
    """``A(σ)`` of eq. 4.14 for one (3,) MRP vector (no input checks; the hot-path form of
    :func:`visnav_estimator.model.attitude_matrix`)."""
    return k._dcm(_vec3(sigma))


def mrp_M(sigma: ArrayLike) -> FloatArray:
    """``M(σ) = 4 Bᵀ(σ)/(1+σᵀσ)²`` of eq. 4.29 (3, 3): ``∂(A r)/∂σ = [A r ×] M``."""
    return k._mrp_M(_vec3(sigma))


def mrp_B(sigma: ArrayLike) -> FloatArray:
    """``B(σ) = (1 − σᵀσ) I + 2[σ×] + 2σσᵀ`` (eq. 4.16), (3, 3); ``σ̇ = ¼ B ω``."""
    return k._mrp_B(_vec3(sigma))


def mrp_rate_jacobian(sigma: ArrayLike, omega: ArrayLike) -> FloatArray:
    """``∂σ̇/∂σ = ½(−ωσᵀ − [ω×] + (σᵀω) I + σωᵀ)`` (eq. 5.18 / 5.25), (3, 3), 1/s.

    Args:
        sigma: (3,) MRPs.
        omega: (3,) angular rate, sensor frame, rad/s.
    """
    out = np.empty((3, 3))
    k._rate_jacobian(_vec3(sigma), _vec3(omega), out)
    return out


def mrp_exp_step(sigma: ArrayLike, omega: ArrayLike, dt: float) -> FloatArray:
    """Exact MRP propagation for a constant body rate: ``A(σ') = exp(−[ω×]dt) A(σ)``.

    ``σ_δ = tan(|ω| dt / 4) ω / |ω|`` is the MRP of the incremental rotation (eq. 4.12 with
    angle ``|ω| dt``, its series ``dt/4 (1 + (|ω|dt)²/48)`` below 1e-4 rad) and
    ``σ' = σ_δ ⊗ σ`` is the composition of eq. 4.24::

        σ' = ((1 − |σ|²) σ_δ + (1 − |σ_δ|²) σ − 2 σ_δ × σ) / (1 + |σ|²|σ_δ|² − 2 σ·σ_δ)

    The result is not switched to the shadow set; ``dt`` may be negative.

    Args:
        sigma: (3,) MRPs at the start.
        omega: (3,) constant angular rate, sensor frame, rad/s.
        dt: step, s.

    Returns:
        (3,) MRPs at ``t + dt``.
    """
    return k.mrp_exp_step(_vec3(sigma), _vec3(omega), float(dt))


def shadow_jacobian(sigma: ArrayLike) -> FloatArray:
    """Jacobian of the shadow-set map ``σ → −σ/|σ|²``: ``(2σσᵀ − |σ|² I)/|σ|⁴`` (3, 3).

    Raises:
        EstimatorError: for ``σ = 0`` (which has no shadow set).
    """
    s = np.asarray(sigma, dtype=np.float64)
    ss = float(s @ s)
    if ss == 0.0:
        raise EstimatorError(f"sigma {s!r} has no shadow set")
    result: FloatArray = (2.0 * np.outer(s, s) - ss * np.eye(3)) / (ss * ss)
    return result


def chi2_gate_2dof(probability: float) -> float:
    """Chi-square quantile for 2 degrees of freedom: ``−2 ln(1 − p)``; ``inf`` for p = 1.

    Raises:
        EstimatorError: if ``probability`` is not in (0, 1].
    """
    if not 0.0 < probability <= 1.0:
        raise EstimatorError(f"gate probability {probability!r} must be in (0, 1]")
    if probability == 1.0:
        return math.inf
    return -2.0 * math.log1p(-probability)


def transition_and_noise(F: ArrayLike, Qc: ArrayLike, dt: float) -> tuple[FloatArray, FloatArray]:
    """``Φ = e^{F dt}`` and ``Q_d = ∫₀^dt e^{Fs} Q_c e^{Fᵀs} ds`` (n, n) each.

    The two series of Van Loan's block exponential, with scaling and squaring, summed to
    round-off (:mod:`visnav_estimator.ekf_kernels`).
    """
    return k.phi_qd(
        np.ascontiguousarray(F, dtype=np.float64), np.ascontiguousarray(Qc, dtype=np.float64),
        float(dt),
    )


def _second_order_terms(
    x6: FloatArray, P6: FloatArray, T: FloatArray, beacons: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Second-order terms of the tangent-plane LOS model (Gaussian second-order filter).

    With ``G_k`` (6, 6) the Hessian of residual component ``k`` of ``T h(p, σ)`` and
    ``P₆`` the ``[p, σ]`` covariance of the prior at the group's mean sample time, the
    prediction's mean shifts by ``½ tr(G_k P₆)`` and the innovation covariance gains
    ``½ tr(G_k P₆ G_l P₆)`` (Gaussian second-order filter). At long range the
    lateral-translation/rotation direction is weakly observable (metres of position
    uncertainty at 60 m) and the curvature of the bearings along it is what a first-order
    update ignores. The Hessians are central differences of the analytic Jacobian (step
    ``SECOND_ORDER_STEP`` relative to each state's 1-sigma).

    They are left out when the position uncertainty relative to the nearest beacon range,
    ``tr(P_pp)/ρ²``, is below ``SECOND_ORDER_THRESHOLD`` of the smallest LOS 1-sigma
    (rad): the added variance, of order ``(tr(P_pp)/ρ²)²``, is then below 1 % of ``R``;
    and beyond the range of a local expansion, ``√tr(P_pp)/ρ > SECOND_ORDER_MAX_RELATIVE``
    (a start from far off with ``P0 = 1e3 I``, which the first-order update with its gate
    warm-up handles).

    Args:
        x6: (6,) prior pose ``[p, σ]`` at the (mean) sample time.
        P6: (6, 6) its covariance.
        T: (N, 2, 3) tangent bases of the measured lines of sight.
        beacons: (N, 3) beacon positions, target frame, m.

    Returns:
        ``(dh (N, 2), dS (2N, 2N))``.

    Raises:
        MeasurementError: a perturbed pose on a beacon.
    """
    dh, dS, ok = k.second_order_terms(x6, P6, T, beacons, SECOND_ORDER_STEP)
    if not ok:
        raise MeasurementError("a second-order perturbation of the pose sits on a beacon")
    return dh, dS


def pose_covariance_second_order(
    p: ArrayLike,
    sigma: ArrayLike,
    P: ArrayLike,
    b: FloatArray,
    sigma_los: FloatArray,
    beacons: FloatArray,
    iterations: int = 3,
) -> FloatArray:
    """Covariance of a least-squares pose with the bearing model's second-order terms.

    GLSDC's ``P = (AᵀWA)⁻¹`` (eq. 4.39) is first order. At long range its weakly
    observable lateral-translation/rotation directions span metres, the bearings curve
    along them, and the narrow directions of ``P`` are far too narrow: on the approach at
    67 m the NEES of ``P`` is about 90 for 6 dof (400 noise draws), while each component
    lies within 3 sigma. A filter started with that ``P`` stays overconfident until its
    own information dominates. This solves the fixed point
    ``P = (Hᵀ (R + ΔS(P))⁻¹ H)⁻¹`` with ``H`` (2N, 6) the tangent-plane Jacobian at the
    pose and ``ΔS`` the second-order covariance of :func:`_second_order_terms`, starting
    from ``P`` (NEES then 5.7; the marginal sigmas grow by about 1 %). Where the
    second-order terms are negligible ``P`` is returned as it is.

    Args:
        p: (3,) position, target frame, m.
        sigma: (3,) MRPs of ``A``.
        P: (6, 6) first-order covariance of ``[p, σ]``.
        b: (N, 3) measured unit LOS vectors, sensor frame.
        sigma_los: (N,) their 1-sigma, rad.
        beacons: (N, 3) beacon positions, target frame, m.
        iterations: fixed-point iterations (three reach round-off on the approach).

    Returns:
        (6, 6) covariance of ``[p (m), σ]``.

    Raises:
        EstimatorError: ``P`` not (6, 6), or an information matrix that is singular.
    """
    x6 = np.concatenate([np.ravel(p), np.ravel(sigma)]).astype(np.float64)
    P6 = np.array(P, dtype=np.float64)
    if P6.shape != (6, 6) or x6.shape != (6,):
        raise EstimatorError(f"pose shapes {x6.shape!r}, {P6.shape!r}; (6,), (6, 6) expected")
    X = np.ascontiguousarray(beacons, dtype=np.float64)
    T = tangent_frames(b)
    n_b = X.shape[0]
    h = np.empty((n_b, 3))
    H3 = np.empty((n_b, 3, 6))
    if not k.los_prediction(x6[:3], x6[3:], X, h, H3):
        raise MeasurementError(f"sensor position {x6[:3]!r} coincides with a beacon")
    H = np.matmul(T, H3).reshape(-1, 6)
    R = np.diag(np.repeat(sigma_los * sigma_los, 2))
    for _ in range(iterations):
        if not k.second_order_applies(
            x6[:3], P6, X, float(np.min(sigma_los)), SECOND_ORDER_THRESHOLD,
            SECOND_ORDER_MAX_RELATIVE,
        ):
            break
        dS = _second_order_terms(x6, P6, T, X)[1]
        try:
            info = H.T @ np.linalg.solve(R + dS, H)
            P6 = np.linalg.inv(info)
        except np.linalg.LinAlgError as err:
            raise EstimatorError("second-order pose information is singular") from err
        P6 = 0.5 * (P6 + P6.T)
    return P6


# ---------------------------------------------------------------------------- records
@dataclass(frozen=True)
class EkfSettings:
    """Tuning of the line-of-sight filters.

    Attributes:
        initial_covariance: ``c`` of ``P0 = c I`` (eq. 6.1 / 6.3).
        q_velocity: velocity random-walk density ``q_v``, m²/s³ (eq. 6.2).
        q_rate: angular-rate random-walk density ``q_ω``, rad²/s³ (eq. 6.2).
        outlier_gate: per-beacon chi-square gate probability (2 dof), in (0, 1].
    """

    initial_covariance: float = 1.0e3
    q_velocity: float = 1.0e-5
    q_rate: float = 1.0e-3
    outlier_gate: float = 0.99999

    def __post_init__(self) -> None:
        """Validate.

        Raises:
            EstimatorError: a non-positive covariance or noise density, a bad gate.
        """
        if not (math.isfinite(self.initial_covariance) and self.initial_covariance > 0):
            raise EstimatorError(
                f"initial_covariance {self.initial_covariance!r} must be finite and > 0"
            )
        for name in ("q_velocity", "q_rate"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise EstimatorError(f"{name} {value!r} must be finite and >= 0")
        chi2_gate_2dof(self.outlier_gate)


class LosUpdate(NamedTuple):
    """Internals of one line-of-sight update at one sample time (FilterPy-style).

    ``M`` is the number of accepted beacons, ``N`` the number offered, ``n`` the state size.

    Attributes:
        t: sample time of the group, s.
        beacon_index: (N,) indices (into the epoch's arrays) of the beacons offered.
        accepted: (N,) bool, beacons that passed the gate.
        beacon_nis: (N,) each beacon's own 2-dof NIS ``e_iᵀ S_ii⁻¹ e_i``.
        prior_x: (n,) state before the update.
        prior_P: (n, n) covariance before the update.
        innovation: (2M,) tangent-plane residuals of the accepted beacons, rad.
        H: (2M, n) measurement Jacobian.
        S: (2M, 2M) innovation covariance, rad².
        K: (n, 2M) gain.
        nis: ``eᵀ S⁻¹ e`` of the accepted beacons (0 when none).
        dof: ``2M``.
    """

    t: float
    beacon_index: NDArray[np.intp]
    accepted: NDArray[np.bool_]
    beacon_nis: FloatArray
    prior_x: FloatArray
    prior_P: FloatArray
    innovation: FloatArray
    H: FloatArray
    S: FloatArray
    K: FloatArray
    nis: float
    dof: int


class EpochUpdate(NamedTuple):
    """The updates of one epoch (one per distinct sample time) and their totals.

    Attributes:
        groups: the :class:`LosUpdate` of each sample time, in time order.
        nis: total NIS of the epoch (sum over groups).
        dof: total degrees of freedom (2 per accepted beacon).
        n_offered: beacons offered.
        n_accepted: beacons that passed the gate.
    """

    groups: tuple[LosUpdate, ...]
    nis: float
    dof: int
    n_offered: int
    n_accepted: int


class EpochStep(NamedTuple):
    """One epoch by :meth:`LosEkf.step_epoch`: the totals of its update and the published
    state after it.

    Attributes:
        nis: total NIS of the epoch.
        dof: degrees of freedom (2 per accepted beacon).
        n_offered: beacons offered.
        n_accepted: beacons that passed the gate.
        out: ``[p, σ, v_s, ω]`` (12,) as :meth:`ZeroAccelEkf.output` gives it.
        P_out: its (12, 12) covariance.
    """

    nis: float
    dof: int
    n_offered: int
    n_accepted: int
    out: FloatArray
    P_out: FloatArray


# ---------------------------------------------------------------------------- filters
class LosEkf(abc.ABC):
    """Shared machinery of the line-of-sight EKFs: state, LOS update, gate, shadow set.

    Subclasses define the state size, the dynamics (:meth:`_transition`) and the process
    noise; the first six states are always ``[p, σ]``.
    """

    #: State dimension.
    n: int = 0

    def __init__(self, outlier_gate: float) -> None:
        """Create an uninitialized filter.

        Args:
            outlier_gate: per-beacon chi-square gate probability (2 dof), in (0, 1].
        """
        self._gate = chi2_gate_2dof(outlier_gate)
        self._x: FloatArray | None = None
        self._P: FloatArray | None = None
        self._t = math.nan
        self._updates = 0

    # -- state access
    @property
    def initialized(self) -> bool:
        """True once :meth:`initialize` has been called."""
        return self._x is not None

    @property
    def t(self) -> float:
        """Time of the current state, s (NaN before initialization)."""
        return self._t

    @property
    def x(self) -> FloatArray:
        """(n,) current state (a copy)."""
        return self._state()[0].copy()

    @property
    def P(self) -> FloatArray:
        """(n, n) current covariance (a copy)."""
        return self._state()[1].copy()

    def covariance_view(self) -> FloatArray:
        """The current covariance itself (not a copy): read it, do not keep or modify it."""
        return self._state()[1]

    @property
    def gate(self) -> float:
        """Per-beacon 2-dof NIS threshold."""
        return self._gate

    def set_gate(self, probability: float) -> None:
        """Change the outlier-gate probability (in (0, 1]; 1 disables the gate)."""
        self._gate = chi2_gate_2dof(probability)

    def _state(self) -> tuple[FloatArray, FloatArray]:
        if self._x is None or self._P is None:
            raise EstimatorError("filter used before initialize()")
        return self._x, self._P

    def kernel_state(self) -> tuple[float, int, FloatArray, FloatArray]:
        """Time, updates since the start (the gate's warm-up count) and copies of ``x``,
        ``P``: the state a compiled block of epochs advances
        (:func:`visnav_estimator.block_kernels.run_block`)."""
        x, P = self._state()
        return self._t, self._updates, x.copy(), P.copy()

    def adopt_kernel_state(self, t: float, updates: int, x: FloatArray, P: FloatArray) -> None:
        """Take back the state of :meth:`kernel_state`, advanced by this filter's own
        kernels (so without the checks of :meth:`set_state`)."""
        self._t = float(t)
        self._updates = int(updates)
        self._x = x
        self._P = P

    def set_state(self, t: float, x: ArrayLike, P: ArrayLike) -> None:
        """Replace time, state and covariance (e.g. to start from a known state).

        Args:
            t: time, s.
            x: (n,) state.
            P: (n, n) symmetric positive definite covariance.

        Raises:
            EstimatorError: wrong shapes, non-finite values or P not positive definite.
        """
        x_arr = np.array(x, dtype=np.float64)
        P_arr = np.array(P, dtype=np.float64)
        if x_arr.shape != (self.n,) or P_arr.shape != (self.n, self.n):
            raise EstimatorError(
                f"state shapes {x_arr.shape!r}, {P_arr.shape!r} do not match n = {self.n}"
            )
        if not (np.all(np.isfinite(x_arr)) and np.all(np.isfinite(P_arr)) and math.isfinite(t)):
            raise EstimatorError(f"state at t = {t!r} must be finite")
        P_arr = 0.5 * (P_arr + P_arr.T)
        try:
            np.linalg.cholesky(P_arr)
        except np.linalg.LinAlgError as err:
            raise EstimatorError("covariance P is not positive definite") from err
        self._t = float(t)
        self._x = x_arr
        self._P = P_arr
        self._updates = 0
        self._shadow_switch()

    # -- dynamics (subclasses)
    @abc.abstractmethod
    def _transition(self, x: FloatArray, dt: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Deterministic state at ``t + dt`` (dt > 0), ``Φ`` (n, n) and ``Q_d`` (n, n)."""

    @abc.abstractmethod
    def _propagate(self, x: FloatArray, P: FloatArray, dt: float) -> None:
        """Propagate ``x``, ``P`` in place by ``dt > 0`` (then the shadow-set switch)."""

    @abc.abstractmethod
    def _epoch(
        self,
        x: FloatArray,
        P: FloatArray,
        times: FloatArray,
        b: FloatArray,
        sigma: FloatArray,
        beacons: FloatArray,
        use_gate: bool,
    ) -> k.EpochResult:
        """Propagate ``x``, ``P`` in place to the latest of ``times`` and run the update
        (:func:`visnav_estimator.ekf_kernels.los_update`, each beacon carried back to its
        time through the deterministic transition); its results and the new time."""

    def propagate_to(self, t: float) -> None:
        """Propagate state and covariance to time ``t`` (no-op if ``t`` is not later).

        Args:
            t: target time, s.
        """
        x, P = self._state()
        dt = t - self._t
        if dt <= 0.0:
            return
        self._propagate(x, P, dt)
        self._t = float(t)

    def _shadow_switch(self) -> None:
        """Switch σ to its shadow set when |σ| > 1, transforming P with the exact Jacobian."""
        x, P = self._state()
        k.shadow_switch(x, P)

    # -- measurement update
    def update_los(
        self,
        t: float | FloatArray,
        b: FloatArray,
        sigma: FloatArray,
        beacons: FloatArray,
        index: NDArray[np.intp] | None = None,
    ) -> LosUpdate:
        """Gate and apply lines of sight, each predicted at its own sample time.

        The filter propagates to the latest sample time (if later than its own); beacons
        sampled earlier are predicted through the deterministic transition back to their
        time (module docstring, "batch"). The arithmetic is
        :func:`visnav_estimator.ekf_kernels.los_update`.

        Args:
            t: sample time, s: a float for all beacons or an (N,) array.
            b: (N, 3) measured unit LOS vectors, sensor frame.
            sigma: (N,) 1-sigma angular noise, rad.
            beacons: (N, 3) positions of the measured beacons, target frame, m.
            index: (N,) indices reported back in :attr:`LosUpdate.beacon_index`.

        Returns:
            The update's internals.

        Raises:
            MeasurementError: the predicted sensor position coincides with a beacon.
            EstimatorError: the innovation covariance is not positive definite.
        """
        n_b = b.shape[0]
        times = np.asarray(t, dtype=np.float64)
        if times.ndim == 0:
            times = np.full(n_b, float(times))
        elif times.shape != (n_b,):
            raise MeasurementError(f"sample times {times.shape!r} do not match ({n_b},)")
        x, P = self._state()
        idx = np.arange(n_b) if index is None else index
        use_gate = self._updates >= GATE_WARMUP_UPDATES
        self._updates += 1
        # Propagation to the latest sample time (x, P in place) and the update, one call.
        status, accepted, beacon_nis, e, H, S, K, nis, x_new, P_new, t_new = self._epoch(
            x,
            P,
            times,
            np.ascontiguousarray(b, dtype=np.float64),
            np.ascontiguousarray(sigma, dtype=np.float64),
            np.ascontiguousarray(beacons, dtype=np.float64),
            use_gate,
        )
        self._t = float(t_new)
        t_out = float(self._t)
        if status == k.UPDATE_ZERO_RANGE:
            raise MeasurementError(f"sensor position {x[0:3]!r} coincides with a beacon")
        if status == k.UPDATE_NOT_POSITIVE_DEFINITE:
            raise EstimatorError(
                f"innovation covariance at t = {t_out!r} is not positive definite (NIS {nis!r})"
            )
        if status == k.UPDATE_OK:
            self._x = x_new
            self._P = P_new
        return LosUpdate(
            t=t_out,
            beacon_index=idx,
            accepted=accepted,
            beacon_nis=beacon_nis,
            # After an update the filter holds new arrays, so the old ones are the prior.
            prior_x=x if status == k.UPDATE_OK else x_new,
            prior_P=P if status == k.UPDATE_OK else P_new,
            innovation=e,
            H=H,
            S=S,
            K=K,
            nis=float(nis),
            dof=int(e.shape[0]),
        )

    def update_epoch(
        self,
        stamp: float,
        b: FloatArray,
        sigma: FloatArray,
        beacons: FloatArray,
        t_offset: FloatArray | None = None,
        sequential: bool = False,
    ) -> EpochUpdate:
        """Apply one epoch of lines of sight, each beacon at its own sample time.

        Args:
            stamp: epoch time, s.
            b: (N, 3) measured unit LOS vectors, sensor frame.
            sigma: (N,) 1-sigma angular noise, rad.
            beacons: (N, 3) positions of the measured beacons, target frame, m.
            t_offset: (N,) sample time minus ``stamp``, s; ``None`` means all zero.
            sequential: one propagation and update per distinct sample time instead of
                the batch form (module docstring).

        Returns:
            The epoch's updates and totals.

        Raises:
            MeasurementError: mismatched array shapes.
        """
        n_b = b.shape[0]
        if b.shape != (n_b, 3) or sigma.shape != (n_b,) or beacons.shape != (n_b, 3):
            raise MeasurementError(
                f"epoch arrays disagree: b {b.shape!r}, sigma {sigma.shape!r}, "
                f"beacons {beacons.shape!r}"
            )
        if n_b == 0:
            self.propagate_to(stamp)
            return EpochUpdate(groups=(), nis=0.0, dof=0, n_offered=0, n_accepted=0)
        offsets = np.zeros(n_b) if t_offset is None else np.asarray(t_offset, dtype=np.float64)
        if offsets.shape != (n_b,):
            raise MeasurementError(f"t_offset shape {offsets.shape!r} does not match ({n_b},)")
        spread = float(offsets.max() - offsets.min())
        if spread <= TIME_GROUP_TOLERANCE:
            groups = [self.update_los(stamp + float(offsets[0]), b, sigma, beacons)]
        elif not sequential:
            groups = [self.update_los(stamp + offsets, b, sigma, beacons)]
        else:
            order = np.argsort(offsets, kind="stable")
            breaks = np.flatnonzero(np.diff(offsets[order]) > TIME_GROUP_TOLERANCE) + 1
            groups = [
                self.update_los(
                    stamp + offsets[members],
                    b[members],
                    sigma[members],
                    beacons[members],
                    index=members,
                )
                for members in np.split(order, breaks)
            ]
        if len(groups) == 1:
            g = groups[0]
            return EpochUpdate(
                groups=(g,), nis=g.nis, dof=g.dof, n_offered=n_b,
                n_accepted=int(np.count_nonzero(g.accepted)),
            )
        n_acc = int(sum(int(np.count_nonzero(g.accepted)) for g in groups))
        return EpochUpdate(
            groups=tuple(groups),
            nis=float(sum(g.nis for g in groups)),
            dof=int(sum(g.dof for g in groups)),
            n_offered=n_b,
            n_accepted=n_acc,
        )

    def step_epoch(
        self, stamp: float, b: FloatArray, sigma: FloatArray, beacons: FloatArray,
        t_offset: FloatArray,
    ) -> EpochStep:
        """:meth:`update_epoch` (batch form) then :meth:`output` at ``stamp``, in one kernel
        call: the filter stands at the epoch's latest sample time afterwards, its published
        state refers to ``stamp``.

        The same arithmetic and the same state afterwards as the two calls; only the
        per-group internals (:class:`LosUpdate`) are not returned. It is the estimator's
        per-epoch path.

        Args:
            stamp: epoch time, s.
            b: (N, 3) measured unit LOS vectors, sensor frame, C-contiguous float64.
            sigma: (N,) 1-sigma angular noise, rad, likewise.
            beacons: (N, 3) positions of the measured beacons, target frame, m, likewise.
            t_offset: (N,) sample time minus ``stamp``, s, likewise.

        Raises:
            MeasurementError: mismatched shapes, or the predicted sensor position
                coincides with a beacon.
            EstimatorError: the innovation covariance is not positive definite.
        """
        n_b = b.shape[0]
        if (
            b.shape != (n_b, 3) or sigma.shape != (n_b,) or beacons.shape != (n_b, 3)
            or t_offset.shape != (n_b,)
        ):
            raise MeasurementError(
                f"epoch arrays disagree: b {b.shape!r}, sigma {sigma.shape!r}, "
                f"beacons {beacons.shape!r}, t_offset {t_offset.shape!r}"
            )
        if n_b == 0:
            self.propagate_to(stamp)
            out, P_out = self.output(stamp)
            return EpochStep(0.0, 0, 0, 0, out, P_out)
        x, P = self._state()
        use_gate = self._updates >= GATE_WARMUP_UPDATES
        self._updates += 1
        status, n_acc, nis, dof, t_new, x_new, P_new, out, P_out = self._step(
            x, P, float(stamp), t_offset, b, sigma, beacons, use_gate
        )
        self._t = float(t_new)
        if status == k.UPDATE_ZERO_RANGE:
            raise MeasurementError(f"sensor position {x[0:3]!r} coincides with a beacon")
        if status == k.UPDATE_NOT_POSITIVE_DEFINITE:
            raise EstimatorError(
                f"innovation covariance at t = {self._t!r} is not positive definite "
                f"(NIS {nis!r})"
            )
        if status == k.UPDATE_OK:
            self._x = x_new
            self._P = P_new
        return EpochStep(float(nis), int(dof), n_b, int(n_acc), out, P_out)

    @abc.abstractmethod
    def _step(
        self,
        x: FloatArray,
        P: FloatArray,
        stamp: float,
        off: FloatArray,
        b: FloatArray,
        sigma: FloatArray,
        beacons: FloatArray,
        use_gate: bool,
    ) -> k.StepResult:
        """The filter's step kernel (:func:`visnav_estimator.ekf_kernels.zero_accel_step`
        or :func:`~visnav_estimator.ekf_kernels.imu_step`) on ``x``, ``P`` in place."""

    @abc.abstractmethod
    def output(self, t: float | None = None) -> tuple[FloatArray, FloatArray]:
        """Published state ``[p, σ, v_s, ω]`` (12,) and its covariance (12, 12) at time
        ``t`` (default: the filter's time :attr:`t`).

        The filter's state brought from its own time to ``t`` with its own motion model
        and ``Φ P Φᵀ`` (no process noise); the filter itself does not move. An epoch's
        outputs are this at the epoch's stamp, a few ms before the latest sample time
        the filter stands at (:meth:`step_epoch`).
        """

    def _output_dt(self, t: float | None) -> float:
        """``t − t_filter`` of :meth:`output` (0 for ``None``); ``t`` must be finite."""
        if t is None:
            return 0.0
        dt = float(t) - self._t
        if not math.isfinite(dt):
            raise MeasurementError(f"output time {t!r} is not finite")
        return dt

    # -- outputs
    def sensor_velocity(self) -> tuple[FloatArray, FloatArray]:
        """Velocity in the sensor frame ``v_s = A(σ) v`` and its Jacobian wrt ``[σ, v]``.

        Returns:
            ``(v_s (3,), J (3, 6))`` with ``J = [∂v_s/∂σ, ∂v_s/∂v] = [[v_s×] M(σ), A(σ)]``,
            ``M`` the MRP sensitivity of eq. 4.29.
        """
        x, _ = self._state()
        A = dcm(x[3:6])
        v_s = A @ x[6:9]
        J = np.empty((3, 6))
        J[:, :3] = skew(v_s) @ mrp_M(x[3:6])
        J[:, 3:] = A
        return v_s, J


class ZeroAccelEkf(LosEkf):
    """The 12-state zero-acceleration EKF (seed §5.2, eq. 5.16–5.18, Q eq. 6.2, P0 eq. 6.1).

    Typical use: :meth:`initialize` from a GLSDC pose, then :meth:`update_epoch` for each
    line-of-sight epoch (it propagates to the sample times itself), :meth:`propagate_to`
    to predict ahead, and :meth:`output` for the published state.
    """

    n = 12

    def __init__(self, settings: EkfSettings | None = None) -> None:
        """Create an uninitialized filter with ``settings`` (defaults: the seed's)."""
        self.settings = settings or EkfSettings()
        super().__init__(self.settings.outlier_gate)
        self._qv = float(self.settings.q_velocity)
        self._qw = float(self.settings.q_rate)
        self._zero3 = np.zeros(3)

    def initialize(
        self,
        t: float,
        p: ArrayLike,
        sigma: ArrayLike,
        v: ArrayLike = (0.0, 0.0, 0.0),
        omega: ArrayLike = (0.0, 0.0, 0.0),
        P0: ArrayLike | None = None,
    ) -> None:
        """Start the filter at time ``t``.

        Args:
            t: time, s.
            p: (3,) position, target frame, m.
            sigma: (3,) MRPs of A.
            v: (3,) velocity, target frame, m/s.
            omega: (3,) body rate, sensor frame, rad/s.
            P0: (12, 12) covariance; default ``initial_covariance * I`` (eq. 6.1).
        """
        x = np.concatenate([np.ravel(p), np.ravel(sigma), np.ravel(v), np.ravel(omega)])
        P = self.settings.initial_covariance * np.eye(12) if P0 is None else P0
        self.set_state(t, x, P)

    @property
    def process_noise(self) -> tuple[float, float]:
        """``(q_velocity, q_rate)`` of Q (eq. 6.2)."""
        return self._qv, self._qw

    def _transition(self, x: FloatArray, dt: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        # Exact state; F held at the mid-step attitude, Φ and Q_d by the Van Loan series.
        return k.zero_accel_transition(
            np.ascontiguousarray(x, dtype=np.float64), float(dt), self._qv, self._qw
        )

    def _propagate(self, x: FloatArray, P: FloatArray, dt: float) -> None:
        k.zero_accel_propagate(x, P, dt, self._qv, self._qw)

    def _epoch(
        self,
        x: FloatArray,
        P: FloatArray,
        times: FloatArray,
        b: FloatArray,
        sigma: FloatArray,
        beacons: FloatArray,
        use_gate: bool,
    ) -> k.EpochResult:
        return k.zero_accel_epoch(
            x, P, self._t, times, b, sigma, beacons, self._qv, self._qw, self._gate, use_gate,
            SECOND_ORDER_THRESHOLD, SECOND_ORDER_MAX_RELATIVE, SECOND_ORDER_STEP,
        )

    def _step(
        self,
        x: FloatArray,
        P: FloatArray,
        stamp: float,
        off: FloatArray,
        b: FloatArray,
        sigma: FloatArray,
        beacons: FloatArray,
        use_gate: bool,
    ) -> k.StepResult:
        return k.zero_accel_step(
            x, P, self._t, stamp, off, b, sigma, beacons, self._qv, self._qw, self._gate,
            use_gate, SECOND_ORDER_THRESHOLD, SECOND_ORDER_MAX_RELATIVE, SECOND_ORDER_STEP,
            TIME_GROUP_TOLERANCE,
        )

    def output(self, t: float | None = None) -> tuple[FloatArray, FloatArray]:
        """Published state ``[p, σ, v_s, ω]`` (12,) and its covariance (12, 12) at ``t``
        (default: the filter's time), :func:`visnav_estimator.ekf_kernels.zero_accel_output`.

        ``p + v·Δt``, σ by the exact rotation of ``ω`` over ``Δt = t − t_filter``,
        ``Φ P Φᵀ``; ``v_s = A(σ) v`` is the velocity in the sensor frame (SPEC §1), the
        covariance mapped with the Jacobian of that change of frame.
        """
        x, P = self._state()
        return k.zero_accel_output(x, P, self._output_dt(t))
