"""Traditional radial + decentering + thin-prism model with linear scaling (eq. 3.1–3.6).

The voltages are first mapped linearly (eq. 3.5–3.6)::

    ȳ' = f_y (V_y − V_yo),   z̄' = f_z (V_z − V_zo)

and then corrected by the photogrammetric distortion terms (eq. 3.1–3.4), with
``r² = ȳ'² + z̄'²``::

    ȳ̂ = ȳ' + k₁ ȳ' r² + k₂ ȳ' r⁴ + p₁ (3ȳ'² + z̄'²) + 2 p₂ ȳ' z̄' + q₁ r²
    z̄̂ = z̄' + k₁ z̄' r² + k₂ z̄' r⁴ + 2 p₁ ȳ' z̄' + p₂ (ȳ'² + 3 z̄'²) + q₂ r²

The ten parameters ``θ = (f_y, f_z, V_yo, V_zo, k₁, k₂, p₁, p₂, q₁, q₂)`` (units m, m,
1, 1, 1/m², 1/m⁴, 1/m, 1/m, 1/m, 1/m) enter non-linearly, so they are found by
Gauss–Newton differential correction: each step solves the linearised weighted problem
by the SVD of ``W^½ H`` (eq. 3.20–3.21) with ``H = ∂(ȳ̂, z̄̂)/∂θ`` stacked over both axes.
Internally the distortion coefficients are scaled by the data radius ``R`` (``k₁R²``,
``k₂R⁴``, ``p R``, ``q R``) so that every column of ``H`` has the size of an image
coordinate.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from visnav_driver.calibration.base import (
    Calibration,
    CalibrationError,
    FloatArray,
    LinearCalibration,
    RadialSigma,
    as_voltages,
    get_array,
    weighted_lstsq,
)
from visnav_driver.calibration.chebyshev import axis_weights

PARAMETER_NAMES = ("f_y", "f_z", "V_yo", "V_zo", "k1", "k2", "p1", "p2", "q1", "q2")


def distort(theta: FloatArray, v: FloatArray) -> FloatArray:
    """Evaluate eq. 3.1–3.6 for parameters ``theta`` ``(10,)`` at voltages ``v`` ``(N, 2)``.

    Returns:
        ``(N, 2)`` image coordinates, m.
    """
    return _distort(theta, v, jacobian=False)[0]


def _distort(
    theta: FloatArray, v: FloatArray, jacobian: bool
) -> tuple[FloatArray, FloatArray | None]:
    """Eq. 3.1–3.6 and, on request, ``∂(ȳ̂, z̄̂)/∂θ`` ``(N, 2, 10)``."""
    fy, fz, vyo, vzo, k1, k2, p1, p2, q1, q2 = theta
    y = fy * (v[:, 0] - vyo)
    z = fz * (v[:, 1] - vzo)
    r2 = y * y + z * z
    radial = k1 * r2 + k2 * r2 * r2
    dy = y * radial + p1 * (3.0 * y * y + z * z) + 2.0 * p2 * y * z + q1 * r2
    dz = z * radial + 2.0 * p1 * y * z + p2 * (y * y + 3.0 * z * z) + q2 * r2
    out = np.column_stack((y + dy, z + dz))
    if not jacobian:
        return out, None
    dr = 2.0 * (k1 + 2.0 * k2 * r2)  # d(radial)/d(r²) times 2
    Yy = 1.0 + radial + y * y * dr + 6.0 * p1 * y + 2.0 * p2 * z + 2.0 * q1 * y
    Yz = y * z * dr + 2.0 * p1 * z + 2.0 * p2 * y + 2.0 * q1 * z
    Zy = y * z * dr + 2.0 * p1 * z + 2.0 * p2 * y + 2.0 * q2 * y
    Zz = 1.0 + radial + z * z * dr + 2.0 * p1 * y + 6.0 * p2 * z + 2.0 * q2 * z
    zero = np.zeros_like(y)
    J = np.empty((v.shape[0], 2, 10))
    J[:, 0, 0] = Yy * (v[:, 0] - vyo)
    J[:, 0, 1] = Yz * (v[:, 1] - vzo)
    J[:, 0, 2] = -Yy * fy
    J[:, 0, 3] = -Yz * fz
    J[:, 1, 0] = Zy * (v[:, 0] - vyo)
    J[:, 1, 1] = Zz * (v[:, 1] - vzo)
    J[:, 1, 2] = -Zy * fy
    J[:, 1, 3] = -Zz * fz
    J[:, 0, 4:] = np.column_stack((y * r2, y * r2 * r2, 3.0 * y * y + z * z, 2.0 * y * z, r2, zero))
    J[:, 1, 4:] = np.column_stack((z * r2, z * r2 * r2, 2.0 * y * z, y * y + 3.0 * z * z, zero, r2))
    return out, J


def _scales(radius: float) -> FloatArray:
    """Multipliers turning scaled parameters into SI ones (see module docstring)."""
    inv = 1.0 / radius
    return np.array([1.0, 1.0, 1.0, 1.0, inv**2, inv**4, inv, inv, inv, inv])


class TraditionalCalibration(Calibration):
    """The radial + decentering + thin-prism map of eq. 3.1–3.6.

    Args:
        focal_length: Effective focal length, m.
        parameters: ``(10,)`` ``θ`` in :data:`PARAMETER_NAMES` order, SI units.
        sigma: Image-plane noise ``σ(r)``.
        provenance: Metadata.
    """

    model: ClassVar[str] = "traditional"

    def __init__(
        self,
        focal_length: float,
        parameters: ArrayLike,
        sigma: RadialSigma | None = None,
        provenance: Mapping[str, str] | None = None,
    ) -> None:
        super().__init__(focal_length, sigma, provenance)
        theta = np.array(parameters, dtype=np.float64)
        if theta.shape != (10,) or not np.all(np.isfinite(theta)):
            raise CalibrationError(
                f"traditional model needs 10 finite parameters, got {parameters!r}"
            )
        if theta[0] == 0.0 or theta[1] == 0.0:
            raise CalibrationError(f"scale factors f_y, f_z must be non-zero, got {theta[:2]!r}")
        theta.setflags(write=False)
        self.parameters: FloatArray = theta

    @property
    def n_coefficients(self) -> int:
        """Ten."""
        return 10

    def apply(self, v: ArrayLike) -> FloatArray:
        """``(N, 2)`` image coordinates (m) of ``(N, 2)`` voltages."""
        return distort(self.parameters, as_voltages(v))

    def params(self) -> dict[str, Any]:
        """``{"names": [...], "parameters": [...]}`` in SI units."""
        return {"names": list(PARAMETER_NAMES), "parameters": self.parameters.tolist()}

    @classmethod
    def from_params(
        cls,
        params: Mapping[str, Any],
        focal_length: float,
        sigma: RadialSigma,
        provenance: Mapping[str, str],
    ) -> TraditionalCalibration:
        """Rebuild from :meth:`params`."""
        names = params.get("names")
        if names != list(PARAMETER_NAMES):
            raise CalibrationError(f"'names' must be {list(PARAMETER_NAMES)!r}, got {names!r}")
        return cls(focal_length, get_array(params, "parameters", (10,)), sigma, provenance)


def _straight_lines(vv: FloatArray, gg: FloatArray, w: FloatArray | None) -> FloatArray:
    """Per-axis WLS lines ``ȳ ≈ f_y (V_y − V_yo)``: ``(f_y, f_z, V_yo, V_zo)``."""
    out = np.zeros(4)
    for axis in (0, 1):
        H = np.column_stack((np.ones(vv.shape[0]), vv[:, axis]))
        a, b = weighted_lstsq(H, gg[:, axis], None if w is None else w[:, axis])
        if b == 0.0:
            raise CalibrationError(f"voltage axis {axis} does not vary with the image coordinate")
        out[axis] = b
        out[2 + axis] = -a / b
    return out


def fit_linear(
    v: ArrayLike,
    yz: ArrayLike,
    focal_length: float,
    weights: ArrayLike | None = None,
    sigma: RadialSigma | None = None,
    provenance: Mapping[str, str] | None = None,
) -> LinearCalibration:
    """Fit the linear map of eq. 3.5–3.6 alone (per-axis WLS straight lines, SVD).

    Args:
        v: ``(N, 2)`` normalized voltages.
        yz: ``(N, 2)`` ideal image coordinates, m.
        focal_length: m.
        weights: ``(N,)`` or ``(N, 2)`` weights ``1/σ²``.
        sigma: Noise model stored with the result.
        provenance: Metadata.

    Raises:
        CalibrationError: Bad shapes, fewer than 2 points, or a constant voltage axis.
    """
    vv = as_voltages(v)
    gg = as_voltages(yz, "yz")
    if gg.shape != vv.shape:
        raise CalibrationError(f"v {vv.shape!r} and yz {gg.shape!r} must have the same shape")
    fy, fz, vyo, vzo = _straight_lines(vv, gg, axis_weights(weights, vv.shape[0]))
    return LinearCalibration(focal_length, (fy, fz), (vyo, vzo), sigma, provenance)


def fit_traditional(
    v: ArrayLike,
    yz: ArrayLike,
    focal_length: float,
    weights: ArrayLike | None = None,
    max_iterations: int = 50,
    tolerance: float = 1.0e-12,
    sigma: RadialSigma | None = None,
    provenance: Mapping[str, str] | None = None,
) -> TraditionalCalibration:
    """Fit eq. 3.1–3.6 by Gauss–Newton differential correction, each step by SVD WLS.

    The start is the per-axis straight-line fit ``ȳ ≈ f_y (V_y − V_yo)`` with zero
    distortion.

    Args:
        v: ``(N, 2)`` normalized voltages.
        yz: ``(N, 2)`` ideal image coordinates, m.
        focal_length: m.
        weights: ``(N,)`` or ``(N, 2)`` weights ``1/σ²``.
        max_iterations: Gauss–Newton step limit.
        tolerance: Stop when the RMS change of the prediction is below
            ``tolerance · R`` (R the largest image radius of the data).
        sigma: Noise model stored with the result.
        provenance: Metadata.

    Raises:
        CalibrationError: Bad shapes, too few points, or no convergence.
    """
    vv = as_voltages(v)
    gg = as_voltages(yz, "yz")
    if gg.shape != vv.shape:
        raise CalibrationError(f"v {vv.shape!r} and yz {gg.shape!r} must have the same shape")
    if vv.shape[0] < 10:
        raise CalibrationError(f"the traditional model needs >= 10 points, got {vv.shape[0]!r}")
    w = axis_weights(weights, vv.shape[0])
    ww = None if w is None else np.concatenate((w[:, 0], w[:, 1]))
    theta0 = np.zeros(10)
    theta0[:4] = _straight_lines(vv, gg, w)
    radius = float(np.max(np.hypot(gg[:, 0], gg[:, 1])))
    if radius <= 0.0:
        raise CalibrationError(f"image coordinates must not all be zero, got radius {radius!r}")
    scale = _scales(radius)
    x = theta0 / scale
    for _ in range(max_iterations):
        pred, J = _distort(x * scale, vv, jacobian=True)
        assert J is not None
        res = np.concatenate(((gg - pred)[:, 0], (gg - pred)[:, 1]))
        Js = np.concatenate((J[:, 0, :], J[:, 1, :])) * scale  # d(pred)/dx
        dx = weighted_lstsq(Js, res, ww)
        x = x + dx
        if np.sqrt(np.mean((Js @ dx) ** 2)) < tolerance * radius:
            break
    else:
        raise CalibrationError(
            f"traditional model did not converge in {max_iterations!r} Gauss-Newton steps"
        )
    return TraditionalCalibration(focal_length, x * scale, sigma, provenance)
