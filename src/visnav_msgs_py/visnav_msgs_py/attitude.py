"""Attitude maths: MRPs, attitude matrices, quaternions, rotation vectors (pure, vectorized).

Conventions (the seed, Chapter IV; SPEC §1):

* ``A(σ)`` (eq. 4.14) is the attitude matrix that maps target-frame vectors into the
  sensor frame, ``b = A r``::

      A(σ) = I + (8 [σ×]² − 4 (1 − σᵀσ) [σ×]) / (1 + σᵀσ)²

* ``[v×]`` is the cross-product matrix of eq. 4.10, ``[a×] b = a × b``.
* The seed's quaternion ``q = (q1, q2, q3, q4) = (ê sin(Φ/2), cos(Φ/2))`` of ``A``
  (eqs. 4.4–4.7, vector first, scalar last) is numerically the ROS quaternion
  ``(x, y, z, w)`` of ``Aᵀ`` (sensor → target, the orientation of the sensor in the target
  frame). It is also ``scipy.spatial.transform.Rotation.from_mrp(σ).as_quat()``, and
  ``Rotation.from_mrp(σ).as_matrix() == A(σ)ᵀ``.
* MRPs (eq. 4.12): ``σ = ê tan(Φ/4) = q13 / (1 + q4)``. ``σ`` and its shadow set
  ``−σ/|σ|²`` give the same ``A``; the canonical set has ``|σ| <= 1`` (``Φ <= 180°``).
* Kinematics (eqs. 4.15, 4.16): ``σ̇ = ¼ B(σ) ω`` with
  ``B(σ) = (1 − σᵀσ) I + 2 [σ×] + 2 σ σᵀ`` and ``ω`` the angular rate of the sensor
  frame relative to the target frame, in sensor-frame components (``Ȧ = −[ω×] A``).
  ``Bᵀ B = (1 + σᵀσ)² I``.
* Composition (eq. 4.24): ``A(σ_b ⊗ σ_a) = A(σ_b) A(σ_a)``.
* Rotation vector: the seed's principal rotation vector ``θ = Φ ê`` of ``A``, so that
  ``A = exp(−[θ×])`` (passive) and ``Aᵀ = exp([θ×])``; ``θ`` equals
  ``Rotation.from_mrp(σ).as_rotvec()``.
* ROS orientation covariance (SPEC §1): the small fixed-axis rotation ``dθ`` about the
  target-frame axes with ``R_true = exp([dθ×]) R_est``, ``R = Aᵀ``. For an additive MRP
  error ``σ_true = σ_est + δσ`` this is ``dθ = J δσ`` with
  ``J = 4 Aᵀ(σ) Bᵀ(σ) / (1 + σᵀσ)²``.

Every function accepts arrays with any number of leading axes (broadcast where two
inputs are taken) and returns ``float64`` arrays. Wrong trailing shapes and non-finite
values raise :class:`~visnav_msgs_py.errors.AttitudeError`.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from visnav_msgs_py.errors import AttitudeError

__all__ = [
    "attitude_error_angle",
    "dcm_to_mrp",
    "dcm_to_quat",
    "mrp_B",
    "mrp_canonical",
    "mrp_compose",
    "mrp_cov_to_ros_orientation_cov",
    "mrp_inverse",
    "mrp_shadow",
    "mrp_to_dcm",
    "mrp_to_quat",
    "mrp_to_rotvec",
    "quat_to_dcm",
    "quat_to_mrp",
    "ros_orientation_jacobian",
    "rotvec_to_mrp",
    "skew",
]

FloatArray = npt.NDArray[np.float64]
ArrayLike = npt.ArrayLike

#: Largest allowed deviation of ``A Aᵀ`` from ``I`` (any element) for an attitude matrix.
ORTHOGONALITY_TOLERANCE = 1e-6


def _vectors(x: ArrayLike, size: int, name: str) -> FloatArray:
    """Return ``x`` as a float64 array of shape ``(..., size)``, finite, or raise."""
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise AttitudeError(f"{name} is not a numeric array: {x!r}") from err
    if arr.ndim < 1 or arr.shape[-1] != size:
        raise AttitudeError(f"{name} must have shape (..., {size}), got shape {arr.shape!r}")
    if not np.all(np.isfinite(arr)):
        raise AttitudeError(f"{name} contains NaN or inf: {arr!r}")
    return arr


def _matrices(x: ArrayLike, name: str) -> FloatArray:
    """Return ``x`` as a float64 array of shape ``(..., 3, 3)``, finite, or raise."""
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise AttitudeError(f"{name} is not a numeric array: {x!r}") from err
    if arr.ndim < 2 or arr.shape[-2:] != (3, 3):
        raise AttitudeError(f"{name} must have shape (..., 3, 3), got shape {arr.shape!r}")
    if not np.all(np.isfinite(arr)):
        raise AttitudeError(f"{name} contains NaN or inf: {arr!r}")
    return arr


def _sq(v: FloatArray) -> FloatArray:
    """Squared norm over the last axis, keeping it: ``(..., 1)``."""
    out: FloatArray = np.sum(v * v, axis=-1, keepdims=True)
    return out


def _skew(v: FloatArray) -> FloatArray:
    """Cross-product matrices of already validated ``(..., 3)`` vectors."""
    out = np.zeros((*v.shape[:-1], 3, 3), dtype=np.float64)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    out[..., 0, 1] = -z
    out[..., 0, 2] = y
    out[..., 1, 0] = z
    out[..., 1, 2] = -x
    out[..., 2, 0] = -y
    out[..., 2, 1] = x
    return out


def _canonical(sigma: FloatArray) -> FloatArray:
    """Shadow-switch validated MRPs whose norm exceeds 1."""
    s2 = _sq(sigma)
    outside = s2 > 1.0
    safe = np.where(outside, s2, 1.0)
    return np.where(outside, -sigma / safe, sigma)


def skew(v: ArrayLike) -> FloatArray:
    """Cross-product matrix ``[v×]`` (eq. 4.10), so that ``[a×] b = a × b``.

    Args:
        v: Vectors, shape ``(..., 3)``, any unit.

    Returns:
        Skew-symmetric matrices, shape ``(..., 3, 3)``.

    Raises:
        AttitudeError: ``v`` is not ``(..., 3)`` or not finite.
    """
    return _skew(_vectors(v, 3, "v"))


def mrp_shadow(sigma: ArrayLike) -> FloatArray:
    """Shadow MRP set ``−σ / |σ|²`` (always switches; same attitude matrix).

    Args:
        sigma: MRPs, shape ``(..., 3)``, dimensionless; none may be zero.

    Returns:
        Shadow MRPs, shape ``(..., 3)``.

    Raises:
        AttitudeError: bad shape, non-finite, or a zero MRP (its shadow is at infinity).
    """
    s = _vectors(sigma, 3, "sigma")
    s2 = _sq(s)
    if np.any(s2 == 0.0):
        raise AttitudeError(f"the shadow set of a zero MRP is at infinity: sigma={s!r}")
    return -s / s2


def mrp_canonical(sigma: ArrayLike) -> FloatArray:
    """Canonical MRPs: switch to the shadow set only where ``|σ| > 1``.

    Args:
        sigma: MRPs, shape ``(..., 3)``, dimensionless.

    Returns:
        MRPs of the same attitudes with ``|σ| <= 1``, shape ``(..., 3)``.

    Raises:
        AttitudeError: bad shape or non-finite values.
    """
    return _canonical(_vectors(sigma, 3, "sigma"))


def mrp_inverse(sigma: ArrayLike) -> FloatArray:
    """MRPs of the inverse attitude, ``A(−σ) = A(σ)ᵀ``.

    Args:
        sigma: MRPs, shape ``(..., 3)``.

    Returns:
        ``−σ``, shape ``(..., 3)``.

    Raises:
        AttitudeError: bad shape or non-finite values.
    """
    return -_vectors(sigma, 3, "sigma")


def mrp_to_dcm(sigma: ArrayLike) -> FloatArray:
    """Attitude matrix ``A(σ)`` of eq. 4.14 (target → sensor, ``b = A r``).

    The MRPs are switched to the canonical set first, which keeps the result accurate
    for very large ``|σ|`` (rotations near 360°).

    Args:
        sigma: MRPs, shape ``(..., 3)``.

    Returns:
        Proper orthogonal matrices ``A``, shape ``(..., 3, 3)``.

    Raises:
        AttitudeError: bad shape or non-finite values.
    """
    s = _canonical(_vectors(sigma, 3, "sigma"))
    s2 = _sq(s)[..., None]
    k = _skew(s)
    eye = np.eye(3)
    return eye + (8.0 * (k @ k) - 4.0 * (1.0 - s2) * k) / (1.0 + s2) ** 2


def mrp_to_quat(sigma: ArrayLike) -> FloatArray:
    """Quaternion ``(x, y, z, w)``, ``w >= 0``: the seed's ``q`` of ``A`` = ROS quat of ``Aᵀ``.

    ``q13 = 2σ / (1 + σᵀσ)``, ``q4 = (1 − σᵀσ) / (1 + σᵀσ)`` on the canonical set.

    Args:
        sigma: MRPs, shape ``(..., 3)``.

    Returns:
        Unit quaternions, scalar last, shape ``(..., 4)``.

    Raises:
        AttitudeError: bad shape or non-finite values.
    """
    s = _canonical(_vectors(sigma, 3, "sigma"))
    s2 = _sq(s)
    return np.concatenate((2.0 * s, 1.0 - s2), axis=-1) / (1.0 + s2)


def _unit_quat(q: ArrayLike) -> FloatArray:
    """Validated, normalized ``(..., 4)`` quaternions with ``w >= 0``."""
    arr = _vectors(q, 4, "q")
    norm = np.sqrt(_sq(arr))
    if np.any(norm == 0.0):
        raise AttitudeError(f"a quaternion of zero norm is not a rotation: q={arr!r}")
    unit = arr / norm
    return np.where(unit[..., 3:4] < 0.0, -unit, unit)


def quat_to_mrp(q: ArrayLike) -> FloatArray:
    """MRPs ``σ = q13 / (1 + q4)`` (eq. 4.12) with ``|σ| <= 1``.

    Args:
        q: Quaternions ``(x, y, z, w)`` (seed ``q`` of ``A`` = ROS quat of ``Aᵀ``), shape
            ``(..., 4)``; normalized here, either sign accepted.

    Returns:
        Canonical MRPs, shape ``(..., 3)``.

    Raises:
        AttitudeError: bad shape, non-finite values or a zero quaternion.
    """
    u = _unit_quat(q)
    return u[..., :3] / (1.0 + u[..., 3:4])


def quat_to_dcm(q: ArrayLike) -> FloatArray:
    """Attitude matrix ``A`` of a seed quaternion (eq. 4.7).

    ``A = (q4² − |q13|²) I + 2 q13 q13ᵀ − 2 q4 [q13×]``.

    Args:
        q: Quaternions ``(x, y, z, w)``, shape ``(..., 4)``; normalized here.

    Returns:
        ``A`` (target → sensor), shape ``(..., 3, 3)``.

    Raises:
        AttitudeError: bad shape, non-finite values or a zero quaternion.
    """
    u = _unit_quat(q)
    v = u[..., :3]
    w = u[..., 3][..., None, None]
    vv: FloatArray = np.sum(v * v, axis=-1)[..., None, None]
    outer = v[..., :, None] * v[..., None, :]
    out: FloatArray = (w * w - vv) * np.eye(3) + 2.0 * outer - 2.0 * w * _skew(v)
    return out


def _check_rotation(a: FloatArray, name: str) -> None:
    """Raise unless every ``(3, 3)`` block is orthogonal within tolerance and ``det > 0``."""
    err = np.abs(a @ np.swapaxes(a, -1, -2) - np.eye(3))
    worst = float(np.max(err)) if err.size else 0.0
    if worst > ORTHOGONALITY_TOLERANCE:
        raise AttitudeError(
            f"{name} is not orthogonal: max |A Aᵀ − I| = {worst!r} > {ORTHOGONALITY_TOLERANCE!r}"
        )
    det = np.linalg.det(a)
    if np.any(det <= 0.0):
        raise AttitudeError(f"{name} is a reflection, det = {det!r}")


def dcm_to_quat(A: ArrayLike) -> FloatArray:
    """Seed quaternion of ``A`` by Shepperd's method, ``w >= 0``.

    With ``M[i, j] = 4 q_i q_j`` written in the elements of ``A`` (eq. 4.7), the row of
    the largest diagonal element gives every component by one division, which is
    well conditioned for every rotation (no loss near 180°, none near identity).

    Args:
        A: Attitude matrices (target → sensor), shape ``(..., 3, 3)``, orthogonal within
            ``ORTHOGONALITY_TOLERANCE`` with positive determinant.

    Returns:
        Unit quaternions ``(x, y, z, w)``, shape ``(..., 4)``.

    Raises:
        AttitudeError: bad shape, non-finite values, not a rotation.
    """
    a = _matrices(A, "A")
    _check_rotation(a, "A")
    a11, a12, a13 = a[..., 0, 0], a[..., 0, 1], a[..., 0, 2]
    a21, a22, a23 = a[..., 1, 0], a[..., 1, 1], a[..., 1, 2]
    a31, a32, a33 = a[..., 2, 0], a[..., 2, 1], a[..., 2, 2]
    tr = a11 + a22 + a33
    m = np.stack(
        (
            np.stack((1.0 + 2.0 * a11 - tr, a12 + a21, a13 + a31, a23 - a32), axis=-1),
            np.stack((a12 + a21, 1.0 + 2.0 * a22 - tr, a23 + a32, a31 - a13), axis=-1),
            np.stack((a13 + a31, a23 + a32, 1.0 + 2.0 * a33 - tr, a12 - a21), axis=-1),
            np.stack((a23 - a32, a31 - a13, a12 - a21, 1.0 + tr), axis=-1),
        ),
        axis=-2,
    )
    diag = np.diagonal(m, axis1=-2, axis2=-1)
    k = np.argmax(diag, axis=-1)[..., None, None]
    row = np.take_along_axis(m, k, axis=-2)[..., 0, :]
    pivot = np.take_along_axis(diag, k[..., 0], axis=-1)
    q = row / (2.0 * np.sqrt(pivot))
    q = q / np.sqrt(_sq(q))
    return np.where(q[..., 3:4] < 0.0, -q, q)


def dcm_to_mrp(A: ArrayLike) -> FloatArray:
    """Canonical MRPs (``|σ| <= 1``) of attitude matrices.

    Args:
        A: Attitude matrices (target → sensor), shape ``(..., 3, 3)``.

    Returns:
        MRPs, shape ``(..., 3)``.

    Raises:
        AttitudeError: bad shape, non-finite values, not a rotation.
    """
    q = dcm_to_quat(A)
    return q[..., :3] / (1.0 + q[..., 3:4])


def mrp_compose(sigma_b: ArrayLike, sigma_a: ArrayLike) -> FloatArray:
    """Composite MRPs with ``A(result) = A(σ_b) A(σ_a)`` (eq. 4.24; ``σ_b = δσ``, ``σ_a = σ̂``).

    ``σ = ((1 − |σ_a|²) σ_b + (1 − |σ_b|²) σ_a − 2 σ_b × σ_a)
    / (1 + |σ_a|² |σ_b|² − 2 σ_a·σ_b)``.

    The denominator is ``>= (1 − |σ_a||σ_b|)² >= 0`` and vanishes when the composite is a
    360° rotation in that representation; where the shadow set of ``σ_a`` gives a larger
    denominator, it is used instead. The result is returned canonical.

    Args:
        sigma_b: MRPs of the second (left) rotation, shape ``(..., 3)``.
        sigma_a: MRPs of the first (right) rotation, shape ``(..., 3)``; broadcast with
            ``sigma_b``.

    Returns:
        Canonical MRPs of the composite, shape = broadcast shape.

    Raises:
        AttitudeError: bad shapes (or shapes that do not broadcast), non-finite values.
    """
    b = _vectors(sigma_b, 3, "sigma_b")
    a = _vectors(sigma_a, 3, "sigma_a")
    try:
        a, b = np.broadcast_arrays(a, b)
    except ValueError as err:
        raise AttitudeError(
            f"sigma_b shape {b.shape!r} and sigma_a shape {a.shape!r} do not broadcast"
        ) from err
    a2 = _sq(a)
    nonzero = a2 > 0.0
    a_sh = np.where(nonzero, -a / np.where(nonzero, a2, 1.0), 0.0)
    den1 = 1.0 + a2 * _sq(b) - 2.0 * np.sum(a * b, axis=-1, keepdims=True)
    a_sh2 = _sq(a_sh)
    den2 = 1.0 + a_sh2 * _sq(b) - 2.0 * np.sum(a_sh * b, axis=-1, keepdims=True)
    use_shadow = nonzero & (den2 > den1)
    aa = np.where(use_shadow, a_sh, a)
    aa2 = np.where(use_shadow, a_sh2, a2)
    den = np.where(use_shadow, den2, den1)
    b2 = _sq(b)
    num = (1.0 - aa2) * b + (1.0 - b2) * aa - 2.0 * np.cross(b, aa)
    return _canonical(num / den)


def mrp_B(sigma: ArrayLike) -> FloatArray:
    """Kinematics matrix ``B(σ) = (1 − σᵀσ) I + 2 [σ×] + 2 σ σᵀ`` (eq. 4.16).

    ``σ̇ = ¼ B(σ) ω`` (eq. 4.15), ``ω`` in rad/s in the sensor frame.

    Args:
        sigma: MRPs, shape ``(..., 3)``.

    Returns:
        ``B``, shape ``(..., 3, 3)``.

    Raises:
        AttitudeError: bad shape or non-finite values.
    """
    s = _vectors(sigma, 3, "sigma")
    s2 = _sq(s)[..., None]
    return (1.0 - s2) * np.eye(3) + 2.0 * _skew(s) + 2.0 * (s[..., :, None] * s[..., None, :])


def mrp_to_rotvec(sigma: ArrayLike) -> FloatArray:
    """Principal rotation vector ``θ = Φ ê`` of ``A`` (``A = exp(−[θ×])``, ``Aᵀ = exp([θ×])``).

    ``Φ = 4 atan|σ|`` on the canonical set, so ``|θ| <= π``; equals
    ``Rotation.from_mrp(σ).as_rotvec()``.

    Args:
        sigma: MRPs, shape ``(..., 3)``.

    Returns:
        Rotation vectors, rad, shape ``(..., 3)``.

    Raises:
        AttitudeError: bad shape or non-finite values.
    """
    s = _canonical(_vectors(sigma, 3, "sigma"))
    n = np.sqrt(_sq(s))
    positive = n > 0.0
    scale = np.where(positive, 4.0 * np.arctan(n) / np.where(positive, n, 1.0), 4.0)
    return scale * s


def rotvec_to_mrp(rv: ArrayLike) -> FloatArray:
    """Canonical MRPs of a principal rotation vector ``θ = Φ ê`` (inverse of ``mrp_to_rotvec``).

    The angle is wrapped to ``(−π, π]`` about the same axis before ``σ = ê tan(Φ/4)``, so
    angles near 360° give small MRPs without overflow.

    Args:
        rv: Rotation vectors, rad, shape ``(..., 3)``; any magnitude.

    Returns:
        MRPs with ``|σ| <= 1``, shape ``(..., 3)``.

    Raises:
        AttitudeError: bad shape or non-finite values.
    """
    r = _vectors(rv, 3, "rv")
    n = np.sqrt(_sq(r))
    wrapped = n - 2.0 * np.pi * np.round(n / (2.0 * np.pi))
    positive = n > 0.0
    scale = np.where(positive, np.tan(wrapped / 4.0) / np.where(positive, n, 1.0), 0.25)
    return _canonical(scale * r)


def ros_orientation_jacobian(sigma: ArrayLike) -> FloatArray:
    """Jacobian ``J = ∂dθ/∂δσ = 4 Aᵀ(σ) Bᵀ(σ) / (1 + σᵀσ)²`` (SPEC §1 orientation error).

    ``dθ`` (rad, target-frame axes) is the fixed-axis rotation with
    ``R_true = exp([dθ×]) R_est``, ``R = Aᵀ``, for the additive MRP error
    ``σ_true = σ_est + δσ``: ``δσ = ¼ B(σ) A(σ) dθ`` to first order and
    ``B⁻¹ = Bᵀ / (1 + σᵀσ)²``.

    Args:
        sigma: Estimated MRPs ``σ_est``, shape ``(..., 3)`` (the set in which ``δσ`` is
            expressed; not switched).

    Returns:
        ``J``, rad per unit MRP, shape ``(..., 3, 3)``.

    Raises:
        AttitudeError: bad shape or non-finite values.
    """
    s = _vectors(sigma, 3, "sigma")
    s2 = _sq(s)[..., None]
    a = mrp_to_dcm(s)
    b = mrp_B(s)
    return 4.0 * np.swapaxes(a, -1, -2) @ np.swapaxes(b, -1, -2) / (1.0 + s2) ** 2


def mrp_cov_to_ros_orientation_cov(sigma: ArrayLike, P_sigma: ArrayLike) -> FloatArray:
    """Map an additive-MRP covariance to the ROS fixed-axis orientation covariance.

    ``P_ros = J P_σ Jᵀ`` with ``J`` of :func:`ros_orientation_jacobian`, symmetrized.

    Args:
        sigma: Estimated MRPs, shape ``(..., 3)``.
        P_sigma: Covariance of the additive MRP error ``δσ``, shape ``(..., 3, 3)``,
            broadcast with ``sigma``.

    Returns:
        Covariance of ``dθ`` about the target-frame axes, rad², shape ``(..., 3, 3)``.

    Raises:
        AttitudeError: bad shapes or non-finite values.
    """
    j = ros_orientation_jacobian(sigma)
    p = _matrices(P_sigma, "P_sigma")
    try:
        out = j @ p @ np.swapaxes(j, -1, -2)
    except ValueError as err:
        raise AttitudeError(
            f"sigma shape {np.shape(sigma)!r} and P_sigma shape {p.shape!r} do not broadcast"
        ) from err
    return 0.5 * (out + np.swapaxes(out, -1, -2))


def attitude_error_angle(sigma_est: ArrayLike, sigma_true: ArrayLike) -> FloatArray:
    """Angle of the error rotation ``A_true A_estᵀ``, rad in ``[0, π]``.

    Computed as ``4 atan|δσ|`` of the canonical ``δσ = σ_true ⊗ (−σ_est)``, accurate for
    tiny errors (no ``acos`` of a trace).

    Args:
        sigma_est: Estimated MRPs, shape ``(..., 3)``.
        sigma_true: True MRPs, shape ``(..., 3)``, broadcast with ``sigma_est``.

    Returns:
        Error angles, rad, shape = broadcast leading shape.

    Raises:
        AttitudeError: bad shapes or non-finite values.
    """
    est = _vectors(sigma_est, 3, "sigma_est")
    d = mrp_compose(sigma_true, -est)
    return np.asarray(4.0 * np.arctan(np.sqrt(np.sum(d * d, axis=-1))), dtype=np.float64)
