"""The VisNav sensor's geometric layers, each usable alone (vectorized over beacons).

Public API::

    ideal_los(p, sigma, beacons) -> b (..., N, 3)        # b_i = A r_i, eq. 2.8-2.9
    ideal_los_dcm(p, A, beacons) -> b (..., N, 3)        # same with A given
    image_coordinates(b, f) -> yz (..., N, 2)            # co-linearity, eq. 2.5-2.6
    los_from_image(yz, f) -> b (..., N, 3)               # eq. 2.7
    in_fov(b, fov_half_angle) -> mask (..., N)
    multiplex_offsets(n, slot) -> t_offset (N,)          # seed §2.3
    los_sigma(b, f, noise) -> sigma (..., N)             # rad, from the noise model
    tangent_basis(b) -> (e1, e2) each (..., N, 3)
    add_los_noise(b, sigma, normals) -> b_noisy (..., N, 3)

Conventions: the sensor frame's +x is the boresight; an image point ``(ȳ, z̄)`` (m,
relative to the optical centre) sees the direction ``(f, −ȳ, −z̄)`` (eq. 2.1), so
``ȳ = −f b_y / b_x`` and ``z̄ = −f b_z / b_x`` (eq. 2.5–2.6 with ``b = A R``; the seed's
``A33`` in the denominator of eq. 2.6 is a misprint of ``A13``).

Calibrated-LOS noise. The scenario gives an image-plane 1-sigma ``σ_img(r)`` (m per axis,
constant, or eq. 3.27 of the radial image distance r). It is carried to the calibrated
unit vector as an angular 1-sigma ``σ = σ_img / f`` (rad per axis; SPEC §7:
2.0e-5 m ↔ 2e-3 rad), drawn isotropically in the plane perpendicular to ``b`` (the QUEST
measurement model behind eq. 4.17–4.20, covariance ``σ² (I − b bᵀ)``). The published
``sigma`` of each point is therefore exactly the per-axis standard deviation of its
angular error.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from visnav_msgs_py.attitude import mrp_to_dcm

from visnav_sim.errors import SensorModelError
from visnav_sim.scenario import NoiseModel

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

__all__ = [
    "add_los_noise",
    "ideal_los",
    "ideal_los_dcm",
    "image_coordinates",
    "in_fov",
    "los_from_image",
    "los_sigma",
    "multiplex_offsets",
    "tangent_basis",
]


def _last_dim(x: npt.ArrayLike, n: int, name: str) -> FloatArray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != n:
        raise SensorModelError(f"{name} must have a last axis of {n}, got shape {arr.shape!r}")
    return arr


def ideal_los_dcm(
    p: npt.ArrayLike, A: npt.ArrayLike, beacons: npt.ArrayLike, *, per_beacon: bool = False
) -> FloatArray:
    """Ideal unit LOS ``b_i = A r_i`` (eq. 2.8–2.9).

    Args:
        p: sensor position (..., 3), target frame, m; (..., N, 3) when ``per_beacon``
            (time multiplexing: each beacon seen from the pose of its own sample time).
        A: attitude matrices (..., 3, 3), target → sensor; (..., N, 3, 3) when ``per_beacon``.
        beacons: beacon positions (N, 3), target frame, m.
        per_beacon: p and A carry one pose per beacon.

    Returns:
        (..., N, 3) unit vectors, sensor frame.

    Raises:
        SensorModelError: bad shapes, or a beacon at the sensor position.
    """
    pp = _last_dim(p, 3, "p")
    AA = np.asarray(A, dtype=np.float64)
    if AA.shape[-2:] != (3, 3):
        raise SensorModelError(f"A must have trailing shape (3, 3), got {AA.shape!r}")
    bb = _last_dim(beacons, 3, "beacons")
    if per_beacon:
        if pp.ndim < 2 or pp.shape[-2] != bb.shape[-2] or AA.shape[:-2] != pp.shape[:-1]:
            raise SensorModelError(
                f"per-beacon poses need p (..., N, 3) and A (..., N, 3, 3) with N = "
                f"{bb.shape[-2]!r}, got {pp.shape!r} and {AA.shape!r}"
            )
        R = bb - pp
        rng1 = np.linalg.norm(R, axis=-1, keepdims=True)
        if np.any(rng1 < 1e-12):
            raise SensorModelError(
                f"a beacon coincides with the sensor (range {float(rng1.min())!r} m)"
            )
        out1: FloatArray = np.einsum("...ij,...j->...i", AA, R / rng1)
        return out1
    R = bb - pp[..., None, :]
    rng = np.linalg.norm(R, axis=-1, keepdims=True)
    if np.any(rng < 1e-12):
        raise SensorModelError(f"a beacon coincides with the sensor (range {float(rng.min())!r} m)")
    r = R / rng
    out: FloatArray = np.einsum("...ij,...nj->...ni", AA, r)
    return out


def ideal_los(p: npt.ArrayLike, sigma: npt.ArrayLike, beacons: npt.ArrayLike) -> FloatArray:
    """Ideal unit LOS ``b_i = A(σ) r_i`` with A from the MRPs σ (..., 3) (eq. 4.14).

    See :func:`ideal_los_dcm` for the shapes and frames.
    """
    return ideal_los_dcm(p, mrp_to_dcm(sigma), beacons)


def image_coordinates(b: npt.ArrayLike, f: float) -> FloatArray:
    """Ideal image coordinates ``(ȳ, z̄)`` (m) of LOS vectors, co-linearity eq. 2.5–2.6.

    Args:
        b: (..., N, 3) LOS vectors (any length), sensor frame, ``b_x > 0``.
        f: focal length, m.

    Returns:
        (..., N, 2) image coordinates relative to the optical centre, m.

    Raises:
        SensorModelError: a vector does not point into the front hemisphere.
    """
    bb = _last_dim(b, 3, "b")
    if np.any(bb[..., 0] <= 0.0):
        raise SensorModelError(
            f"image coordinates need b_x > 0, got min b_x {float(bb[..., 0].min())!r}"
        )
    return np.asarray(-f * bb[..., 1:] / bb[..., :1], dtype=np.float64)


def los_from_image(yz: npt.ArrayLike, f: float) -> FloatArray:
    """Unit LOS ``b = (f, −ȳ, −z̄) / sqrt(f² + ȳ² + z̄²)`` (eq. 2.7) from (..., 2) m."""
    q = _last_dim(yz, 2, "yz")
    B = np.concatenate([np.full((*q.shape[:-1], 1), float(f)), -q], axis=-1)
    return np.asarray(B / np.linalg.norm(B, axis=-1, keepdims=True), dtype=np.float64)


def in_fov(b: npt.ArrayLike, fov_half_angle: float) -> BoolArray:
    """True where a unit LOS is within ``fov_half_angle`` (rad) of the +x boresight."""
    bb = _last_dim(b, 3, "b")
    norm = np.linalg.norm(bb, axis=-1)
    return np.asarray(bb[..., 0] >= np.cos(fov_half_angle) * norm, dtype=np.bool_)


def multiplex_offsets(n: int, slot: float) -> FloatArray:
    """Sample-time offsets (N,) s of N beacons lit one after another, ``k · slot``.

    Beacon k (in the scenario's order) is lit in slot k of every epoch (seed §2.3), so
    its measurement is taken at ``stamp + k · slot`` and sees the pose of that time.
    """
    if n < 0 or slot <= 0.0:
        raise SensorModelError(f"need n >= 0 and slot > 0, got n={n!r}, slot={slot!r}")
    return np.arange(n, dtype=np.float64) * slot


def los_sigma(b: npt.ArrayLike, f: float, noise: NoiseModel) -> FloatArray:
    """Per-point angular 1-sigma (rad per axis) of the calibrated LOS: ``σ_img(r) / f``.

    Args:
        b: (..., N, 3) unit LOS, sensor frame (r is the radial image distance of b).
        f: focal length, m.
        noise: the scenario's noise model.
    """
    yz = image_coordinates(b, f)
    r = np.linalg.norm(yz, axis=-1)
    return np.asarray(noise.sigma_image_at(r) / f, dtype=np.float64)


def tangent_basis(b: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Two unit vectors (each (..., 3)) completing unit ``b`` (..., 3) to a right-handed frame."""
    bb = _last_dim(b, 3, "b")
    ref = np.where(
        (np.abs(bb[..., 2]) < 0.9)[..., None],
        np.array([0.0, 0.0, 1.0]),
        np.array([0.0, 1.0, 0.0]),
    )
    e1 = _cross(ref, bb)
    e1 /= np.linalg.norm(e1, axis=-1, keepdims=True)
    e2 = _cross(bb, e1)
    return e1, e2


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """``np.cross`` of (..., 3) arrays of one shape: the same operations, less overhead."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def add_los_noise(b: npt.ArrayLike, sigma: npt.ArrayLike, normals: npt.ArrayLike) -> FloatArray:
    """Perturb unit LOS by tangent-plane angular noise.

    ``b̃ = normalize(b + σ (n₁ e₁ + n₂ e₂))`` with ``(e₁, e₂)`` from :func:`tangent_basis`.

    Args:
        b: (..., N, 3) unit LOS, sensor frame.
        sigma: (..., N) angular 1-sigma per axis, rad.
        normals: (..., N, 2) standard normal draws.

    Raises:
        SensorModelError: shapes disagree.
    """
    bb = _last_dim(b, 3, "b")
    nn = _last_dim(normals, 2, "normals")
    ss = np.asarray(sigma, dtype=np.float64)
    if nn.shape[:-1] != bb.shape[:-1] or ss.shape != bb.shape[:-1]:
        raise SensorModelError(
            f"shapes disagree: b {bb.shape!r}, sigma {ss.shape!r}, normals {nn.shape!r}"
        )
    e1, e2 = tangent_basis(bb)
    out = bb + ss[..., None] * (nn[..., :1] * e1 + nn[..., 1:] * e2)
    return np.asarray(out / np.linalg.norm(out, axis=-1, keepdims=True), dtype=np.float64)
