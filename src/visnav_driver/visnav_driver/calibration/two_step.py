"""Two-step calibration (seed §3.4, eq. 3.25–3.26).

Step 1 fits the global Chebyshev map of order 25 (:mod:`.chebyshev`). Step 2 fits the
weighted-averaging local model (:mod:`.local`) to the residuals of step 1 on the same
calibration points, ``Δȳ = ȳ − ȳ̂_global``, ``Δz̄ = z̄ − z̄̂_global``. The calibrated image
coordinates are the sum::

    ȳ̂ = ȳ̂_global(V) + Σ_k w_k Δȳ_k(V)          (3.25)
    z̄̂ = z̄̂_global(V) + Σ_k w_k Δz̄_k(V)          (3.26)

Where the local grid has no data the compensation surfaces are zero, so the model falls
back smoothly onto the global map.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav_driver.calibration.base import (
    Calibration,
    CalibrationError,
    FloatArray,
    RadialSigma,
    as_voltages,
)
from visnav_driver.calibration.chebyshev import ChebyshevCalibration, fit_chebyshev
from visnav_driver.calibration.local import (
    DEFAULT_GRID,
    DEFAULT_LOCAL_ORDER,
    LocalCalibration,
    fit_local,
)

DEFAULT_GLOBAL_ORDER = 25


class TwoStepCalibration(Calibration):
    """Global Chebyshev map plus local compensation of its residuals (§3.4).

    Args:
        global_map: The step-1 global model.
        local_map: The step-2 weighted-averaging model of the step-1 residuals (same
            focal length).
        sigma: Image-plane noise ``σ(r)``.
        provenance: Metadata.
    """

    model: ClassVar[str] = "two_step"

    def __init__(
        self,
        global_map: ChebyshevCalibration,
        local_map: LocalCalibration,
        sigma: RadialSigma | None = None,
        provenance: Mapping[str, str] | None = None,
    ) -> None:
        if not isinstance(global_map, ChebyshevCalibration):
            raise CalibrationError(f"global_map must be a ChebyshevCalibration, got {global_map!r}")
        if not isinstance(local_map, LocalCalibration):
            raise CalibrationError(f"local_map must be a LocalCalibration, got {local_map!r}")
        if global_map.focal_length != local_map.focal_length:
            raise CalibrationError(
                f"global and local focal lengths differ: {global_map.focal_length!r} "
                f"vs {local_map.focal_length!r}"
            )
        super().__init__(global_map.focal_length, sigma, provenance)
        self.global_map = global_map
        self.local_map = local_map

    @property
    def n_coefficients(self) -> int:
        """Global plus local coefficients."""
        return self.global_map.n_coefficients + self.local_map.n_coefficients

    def apply(self, v: ArrayLike) -> FloatArray:
        """``(N, 2)`` image coordinates (m) of ``(N, 2)`` voltages."""
        arr = as_voltages(v)
        out: FloatArray = self.global_map.apply(arr) + self.local_map.apply(arr)
        return out

    def jacobian(self, v: ArrayLike) -> FloatArray:
        """``(N, 2, 2)`` derivative ``∂(ȳ, z̄)/∂(V_y, V_z)``, m per unit voltage."""
        arr = as_voltages(v)
        out: FloatArray = self.global_map.jacobian(arr) + self.local_map.jacobian(arr)
        return out

    def in_domain(self, v: ArrayLike) -> NDArray[np.bool_]:
        """``(N,)`` True inside the global map's voltage box."""
        return self.global_map.in_domain(v)

    def params(self) -> dict[str, Any]:
        """``{"global": <chebyshev params>, "local": <local params>}``."""
        return {"global": self.global_map.params(), "local": self.local_map.params()}

    @classmethod
    def from_params(
        cls,
        params: Mapping[str, Any],
        focal_length: float,
        sigma: RadialSigma,
        provenance: Mapping[str, str],
    ) -> TwoStepCalibration:
        """Rebuild from :meth:`params`."""
        parts = []
        for key in ("global", "local"):
            body = params.get(key)
            if not isinstance(body, Mapping):
                raise CalibrationError(f"two-step parameters need a {key!r} object, got {body!r}")
            parts.append(body)
        g = ChebyshevCalibration.from_params(parts[0], focal_length, sigma, {})
        loc = LocalCalibration.from_params(parts[1], focal_length, sigma, {})
        return cls(g, loc, sigma, provenance)


def fit_two_step(
    v: ArrayLike,
    yz: ArrayLike,
    focal_length: float,
    weights: ArrayLike | None = None,
    order: int = DEFAULT_GLOBAL_ORDER,
    grid: tuple[int, int] = DEFAULT_GRID,
    local_order: int = DEFAULT_LOCAL_ORDER,
    min_points: int | None = None,
    sigma: RadialSigma | None = None,
    provenance: Mapping[str, str] | None = None,
) -> TwoStepCalibration:
    """Fit the two-step model (§3.4): global order ``order``, then local residuals.

    Args:
        v: ``(N, 2)`` normalized voltages.
        yz: ``(N, 2)`` ideal image coordinates, m.
        focal_length: m.
        weights: ``(N,)`` or ``(N, 2)`` weights ``1/σ²``.
        order: Global Chebyshev order (25 in the seed).
        grid: Local cells (12 × 12 in the seed).
        local_order: Preliminary-surface degree (3 in the seed).
        min_points: Fewest points per local block (see :func:`.local.fit_local`).
        sigma: Noise model stored with the result.
        provenance: Metadata.
    """
    vv = as_voltages(v)
    gg = as_voltages(yz, "yz")
    g = fit_chebyshev(vv, gg, order, focal_length, weights)
    residual = gg - g.apply(vv)
    loc = fit_local(
        vv,
        residual,
        focal_length,
        weights,
        grid=grid,
        order=local_order,
        domain=g.domain,
        min_points=min_points,
    )
    return TwoStepCalibration(g, loc, sigma, provenance)
