r"""VisNav line-of-sight measurement model, its Jacobian and its weights (seed §4.2–4.3).

State and measurement
---------------------
The static state is ``x = [p, σ]`` (6,): ``p`` (3,) the sensor position in the target
frame (m) and ``σ`` (3,) the MRPs of the attitude matrix ``A(σ)`` that maps target-frame
vectors into the sensor frame (eq. 4.12, 4.14)::

    A(σ) = I + (8 [σ×]² − 4 (1 − σᵀσ) [σ×]) / (1 + σᵀσ)²            (4.14)

Beacon ``i`` at ``X_i`` (target frame, m) is seen along the unit vector::

    r_i(p) = (X_i − p) / ρ_i,   ρ_i = ‖X_i − p‖                      (target frame)
    h_i(x) = A(σ) r_i(p)                                            (4.18, sensor frame)
    b̃_i   = h_i(x) + v_i                                           (4.17)

Jacobian (eq. 4.21, 4.22, 4.29), ``H_i = [∂h_i/∂p, ∂h_i/∂σ]`` (3, 6)::

    ∂h_i/∂p = −A (I − r_i r_iᵀ) / ρ_i = −(A − h_i r_iᵀ) / ρ_i          (4.22)
    ∂h_i/∂σ = 4 [h_i×] Bᵀ(σ) / (1 + σᵀσ)²,                           (4.29)
    Bᵀ(σ)   = (1 − σᵀσ) I − 2 [σ×] + 2 σσᵀ                           (transpose of 4.16)

The second line is the exact derivative of ``A(σ) r`` with respect to an *additive* MRP
change: ``B(σ)⁻¹ = Bᵀ(σ)/(1+σᵀσ)²`` (eq. 4.25 inverted) and ``A(δσ) ≈ I − 4[δσ×]``
(eq. 4.28). Both blocks are evaluated for all beacons at once (numpy broadcasting, no
loop over beacons) and are checked against central finite differences in the tests.

Measurement covariance and weights
----------------------------------
A unit vector has two degrees of freedom: its noise lies (to first order) in the plane
normal to it, so a full-rank 3×3 covariance would claim information along the radial
direction that the sensor does not provide. The covariance is handled with the QUEST
measurement model (Shuster)::

    R_i = σ_i² (I − b_i b_iᵀ)              (3, 3), rank 2, rad²

and the weight is its Moore–Penrose pseudo-inverse, which, because ``I − b bᵀ`` is an
orthogonal projector, is simply::

    W_i = R_i⁺ = (I − b_i b_iᵀ) / σ_i²     (3, 3), 1/rad²          (:func:`los_weights`)

``b_i`` is the *measured* vector, so ``W`` is fixed during a GLSDC solve. With this ``W``
the cost of eq. 4.30 becomes ``J = ½ Σ ‖b̃_i × h_i‖² / σ_i²`` (the squared sine of the
angular residual), blind to the radial component of ``b̃_i − h_i`` that noise on a unit
vector cannot produce. The same information in an equivalent, full-rank 2N form is the
tangent-plane projection: with ``T_i`` (2, 3) an orthonormal basis of the plane normal to
``b_i`` (:func:`tangent_basis`), ``T_iᵀ T_i = I − b_i b_iᵀ``, so::

    e_i = T_i (b̃_i − h_i),   H̄_i = T_i H_i (2, 6),   R̄_i = σ_i² I₂

gives exactly the same normal matrix ``Σ H̄_iᵀ R̄_i⁻¹ H̄_i = Σ H_iᵀ W_i H_i = AᵀWA`` and the
same correction as the 3N form, and an invertible innovation covariance for a Kalman
filter. Because each column of ``H_i`` is normal to ``h_i ≈ b_i``, the projection loses
no information to first order, and ``(AᵀWA)⁻¹`` (eq. 4.39) is the Cramér–Rao bound of
the pose; the tests check it against the Monte Carlo scatter of GLSDC solutions.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav_estimator.errors import MeasurementError

__all__ = [
    "UNIT_TOLERANCE",
    "LosPrediction",
    "attitude_matrix",
    "check_los",
    "los_prediction",
    "los_weights",
    "mrp_sensitivity",
    "tangent_basis",
]

FloatArray = NDArray[np.float64]

#: Largest accepted deviation of a measured line-of-sight vector's norm from 1.
UNIT_TOLERANCE = 1e-6


class LosPrediction(NamedTuple):
    """Predicted line-of-sight vectors and their Jacobian for one pose.

    Attributes:
        h: (N, 3) predicted unit LOS vectors ``A(σ) r_i`` in the sensor frame.
        H: (N, 3, 6) Jacobians ``∂h_i/∂[p, σ]``; columns 0–2 per metre of position
            (target frame), columns 3–5 per unit of additive MRP.
        r: (N, 3) unit vectors from the sensor to each beacon in the target frame.
        ranges: (N,) distances from the sensor to each beacon, m.
    """

    h: FloatArray
    H: FloatArray
    r: FloatArray
    ranges: FloatArray


def _as_vec3(value: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,):
        raise MeasurementError(f"{name} must have shape (3,), got shape {arr.shape!r}")
    if not np.all(np.isfinite(arr)):
        raise MeasurementError(f"{name} must be finite, got {arr!r}")
    return arr


def _as_points(value: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise MeasurementError(f"{name} must have shape (N, 3), got shape {arr.shape!r}")
    if not np.all(np.isfinite(arr)):
        raise MeasurementError(f"{name} must be finite, got {arr!r}")
    return arr


def _skew(v: FloatArray) -> FloatArray:
    """Cross-product matrices ``[v×]`` (eq. 4.10) of ``v`` (..., 3) -> (..., 3, 3)."""
    out = np.zeros((*v.shape[:-1], 3, 3))
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    out[..., 0, 1] = -z
    out[..., 0, 2] = y
    out[..., 1, 0] = z
    out[..., 1, 2] = -x
    out[..., 2, 0] = -y
    out[..., 2, 1] = x
    return out


def attitude_matrix(sigma: ArrayLike) -> FloatArray:
    """Attitude matrix of MRPs, eq. 4.14 (target frame -> sensor frame, ``b = A r``).

    Args:
        sigma: (..., 3) MRPs, dimensionless.

    Returns:
        (..., 3, 3) proper orthogonal matrices ``A(σ)``; ``A(σ).T`` equals scipy's
        ``Rotation.from_mrp(σ).as_matrix()``.

    Raises:
        MeasurementError: if ``sigma`` is not (..., 3) or not finite.
    """
    s = np.asarray(sigma, dtype=np.float64)
    if s.ndim == 0 or s.shape[-1] != 3:
        raise MeasurementError(f"sigma must have shape (..., 3), got shape {s.shape!r}")
    if not np.all(np.isfinite(s)):
        raise MeasurementError(f"sigma must be finite, got {s!r}")
    ss = np.sum(s * s, axis=-1)[..., None, None]
    S = _skew(s)
    S2 = s[..., :, None] * s[..., None, :] - ss * np.eye(3)
    result: FloatArray = np.eye(3) + (8.0 * S2 - 4.0 * (1.0 - ss) * S) / (1.0 + ss) ** 2
    return result


def mrp_sensitivity(sigma: ArrayLike) -> FloatArray:
    """The factor ``M(σ) = 4 Bᵀ(σ) / (1 + σᵀσ)²`` of eq. 4.29, so ``∂h_i/∂σ = [h_i×] M``.

    Args:
        sigma: (3,) MRPs, dimensionless.

    Returns:
        (3, 3) matrix, rad per unit of additive MRP.

    Raises:
        MeasurementError: if ``sigma`` is not a finite (3,) vector.
    """
    s = _as_vec3(sigma, "sigma")
    ss = float(s @ s)
    Bt = (1.0 - ss) * np.eye(3) - 2.0 * _skew(s) + 2.0 * np.outer(s, s)
    result: FloatArray = (4.0 / (1.0 + ss) ** 2) * Bt
    return result


def los_prediction(p: ArrayLike, sigma: ArrayLike, beacons: ArrayLike) -> LosPrediction:
    """Predict the LOS vectors of every beacon and their Jacobian (eq. 4.18, 4.22, 4.29).

    Args:
        p: (3,) sensor position in the target frame, m.
        sigma: (3,) MRPs of ``A`` (target -> sensor).
        beacons: (N, 3) beacon positions in the target frame, m.

    Returns:
        The :class:`LosPrediction` (``h`` (N, 3), ``H`` (N, 3, 6), ``r`` (N, 3),
        ``ranges`` (N,)).

    Raises:
        MeasurementError: if an array has the wrong shape or is not finite, or if the
            sensor sits on a beacon (zero range).
    """
    p_arr = _as_vec3(p, "p")
    s_arr = _as_vec3(sigma, "sigma")
    X = _as_points(beacons, "beacons")
    d = X - p_arr
    ranges = np.sqrt(np.einsum("ij,ij->i", d, d))
    if np.any(ranges <= 0.0):
        bad = np.flatnonzero(ranges <= 0.0)
        raise MeasurementError(f"sensor position {p_arr!r} coincides with beacon(s) {bad!r}")
    r = d / ranges[:, None]
    A = attitude_matrix(s_arr)
    h = r @ A.T
    H = np.empty((X.shape[0], 3, 6))
    H[:, :, :3] = (h[:, :, None] * r[:, None, :] - A) / ranges[:, None, None]
    H[:, :, 3:] = _skew(h) @ mrp_sensitivity(s_arr)
    return LosPrediction(h=h, H=H, r=r, ranges=ranges)


def check_los(b: ArrayLike, sigma: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Validate measured LOS vectors and their angular noise.

    Args:
        b: (N, 3) measured unit LOS vectors, sensor frame.
        sigma: (N,) 1-sigma angular noise of each vector, rad.

    Returns:
        ``(b, sigma)`` as float64 arrays.

    Raises:
        MeasurementError: if the shapes disagree, a value is not finite, a vector's norm
            differs from 1 by more than :data:`UNIT_TOLERANCE`, or a sigma is not > 0.
    """
    b_arr = _as_points(b, "b")
    s_arr = np.asarray(sigma, dtype=np.float64)
    if s_arr.shape != (b_arr.shape[0],):
        raise MeasurementError(
            f"sigma must have shape ({b_arr.shape[0]},) to match b, got shape {s_arr.shape!r}"
        )
    if not np.all(np.isfinite(s_arr)) or np.any(s_arr <= 0.0):
        raise MeasurementError(f"sigma must be finite and > 0 rad, got {s_arr!r}")
    norms = np.sqrt(np.einsum("ij,ij->i", b_arr, b_arr))
    bad = np.abs(norms - 1.0) > UNIT_TOLERANCE
    if np.any(bad):
        raise MeasurementError(
            f"LOS vectors must be unit length, got norms {norms[bad]!r} at rows "
            f"{np.flatnonzero(bad)!r}"
        )
    return b_arr, s_arr


def los_weights(b: ArrayLike, sigma: ArrayLike) -> FloatArray:
    """QUEST weights ``W_i = (I − b_i b_iᵀ) / σ_i²``, the pseudo-inverse of ``R_i``.

    Args:
        b: (N, 3) measured unit LOS vectors, sensor frame.
        sigma: (N,) 1-sigma angular noise, rad.

    Returns:
        (N, 3, 3) symmetric positive semi-definite weights of rank 2, 1/rad².

    Raises:
        MeasurementError: if the inputs fail :func:`check_los`.
    """
    b_arr, s_arr = check_los(b, sigma)
    proj = np.eye(3) - b_arr[:, :, None] * b_arr[:, None, :]
    result: FloatArray = proj / (s_arr * s_arr)[:, None, None]
    return result


def tangent_basis(b: ArrayLike) -> FloatArray:
    """Orthonormal bases ``T_i`` (2, 3) of the planes normal to unit vectors ``b_i``.

    The rows of ``T_i`` are orthonormal and normal to ``b_i``, so ``T_i T_iᵀ = I₂`` and
    ``T_iᵀ T_i = I − b_i b_iᵀ``. The helper axis for each vector is the coordinate axis
    least aligned with it, which keeps the construction well conditioned everywhere.

    Args:
        b: (N, 3) unit vectors (any frame; the basis is in the same frame).

    Returns:
        (N, 2, 3) bases.

    Raises:
        MeasurementError: if ``b`` is not (N, 3), not finite, or not unit length.
    """
    b_arr = _as_points(b, "b")
    check_los(b_arr, np.ones(b_arr.shape[0]))
    n = b_arr.shape[0]
    axis = np.zeros((n, 3))
    axis[np.arange(n), np.argmin(np.abs(b_arr), axis=1)] = 1.0
    e1 = np.cross(b_arr, axis)
    e1 /= np.sqrt(np.einsum("ij,ij->i", e1, e1))[:, None]
    e2 = np.cross(b_arr, e1)
    out = np.empty((n, 2, 3))
    out[:, 0, :] = e1
    out[:, 1, :] = e2
    return out
