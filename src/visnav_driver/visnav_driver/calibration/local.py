"""Weighted averaging of locally valid surfaces (seed §3.3, eq. 3.22–3.24).

The scaled voltage box ``[-1, 1]²`` is cut into ``G_y × G_z`` unit cells (12 × 12 by
default). In cell units ``c = (u + 1) G / 2`` a point lies in cell ``(i, j)`` at local
coordinates ``(s, t) ∈ [0, 1]²``. Each *mesh point* (cell corner) ``(I, J)`` carries a
low-order preliminary surface ``x_IJ(ξ, η)``, a bivariate Chebyshev polynomial of total
degree ``q`` in ``ξ = c_y − I``, ``η = c_z − J`` (``[-1, 1]`` over its 2 × 2-cell block),
fitted by weighted least squares (SVD of ``W^½ H``) to the data of that block.

Inside cell ``(i, j)`` the final surface is the weighted average of the four surfaces of
its corners (eq. 3.22)::

    x(s, t) = Σ_k w_k(s, t) x_k(s, t),     Σ_k w_k = 1                    (3.23)
    w_1 = s² t² (3 − 2s)(3 − 2t),  w_2 = w_1(1−s, t),
    w_3 = w_1(1−s, 1−t),           w_4 = w_1(s, 1−t)                       (3.24)

``w_1`` belongs to corner ``(i+1, j+1)``. With ``h(x) = x²(3 − 2x)``, ``h(0) = 0``,
``h(1) = 1`` and ``h'(0) = h'(1) = 0``: on a cell edge only the two surfaces centred on
its end points contribute, to the value and to both slopes, identically from either
side, so the surface is C¹ everywhere. Since ``h(x) + h(1 − x) = 1`` the weights sum to
one, so any polynomial of degree ``≤ q`` (which every preliminary fit reproduces) is
reproduced exactly.

A mesh point whose block holds fewer than ``min_points`` data points (beyond the border
of the data, e.g. the corners of the square box around a circular field) gets a zero
surface and is marked invalid; a cell is *in domain* only where its four corner
surfaces are valid and it holds data (the overlap pattern of §3.3). A zero surface is
exactly what the two-step model (§3.4) wants where no residuals are known.

:meth:`LocalCalibration.apply` is compiled (numba, cached on disk like the estimator's
kernels): point by point, the operations of :meth:`LocalCalibration.cells` and
:func:`blend`, which give the same bits (tested); :func:`blend` stays the reference and
gives the slopes. About 5 × the throughput of the array form, and for the few points of
an epoch no array overhead at all.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav_driver.calibration.base import (
    Calibration,
    CalibrationError,
    FloatArray,
    RadialSigma,
    VoltageDomain,
    as_voltages,
    get_array,
    get_integer,
)
from visnav_driver.calibration.chebyshev import (
    axis_weights,
    basis_indices,
    chebyshev_table,
    chebyshev_table_derivative,
    check_order,
    coefficient_matrix,
    design_matrix,
    fit_coefficients,
    n_terms,
)

DEFAULT_GRID = (12, 12)
DEFAULT_LOCAL_ORDER = 3


def smoothstep(x: FloatArray) -> FloatArray:
    """``h(x) = x² (3 − 2x)``, the factor of the weights of eq. 3.24."""
    out: FloatArray = x * x * (3.0 - 2.0 * x)
    return out


def smoothstep_derivative(x: FloatArray) -> FloatArray:
    """``h'(x) = 6 x (1 − x)``."""
    out: FloatArray = 6.0 * x * (1.0 - x)
    return out


def blend(
    coef: FloatArray,
    order: int,
    cy: FloatArray,
    cz: FloatArray,
    iy: NDArray[np.intp],
    iz: NDArray[np.intp],
    derivative: bool = False,
) -> tuple[FloatArray, FloatArray | None]:
    """Weighted average (eq. 3.22) of the four corner surfaces of given cells.

    Args:
        coef: ``(G_y+1, G_z+1, n_terms(q), k)`` mesh-point surface coefficients
            (:func:`~.chebyshev.basis_indices` order).
        order: Degree ``q`` of the surfaces.
        cy, cz: ``(N,)`` positions in cell units (``0 … G``).
        iy, iz: ``(N,)`` cell indices to evaluate with (normally ``floor(c)`` clipped);
            forcing them lets a caller evaluate the same edge from both sides.
        derivative: Also return the slopes.

    Returns:
        ``(values (N, k), slopes (N, k, 2) per cell unit or None)``.
    """
    nt = coef.shape[2]
    p, q = basis_indices(order)
    stride = coef.shape[1]
    flat = coef.reshape(-1, nt, coef.shape[3])
    s = cy - iy
    t = cz - iz
    hs = (smoothstep(1.0 - s), smoothstep(s))
    ht = (smoothstep(1.0 - t), smoothstep(t))
    if derivative:
        ty = [chebyshev_table_derivative(s - a, order) for a in (0, 1)]
        tz = [chebyshev_table_derivative(t - b, order) for b in (0, 1)]
    else:
        ty = [(chebyshev_table(s - a, order), s) for a in (0, 1)]
        tz = [(chebyshev_table(t - b, order), t) for b in (0, 1)]
    k = coef.shape[3]
    value = np.zeros((cy.shape[0], k))
    slope = np.zeros((cy.shape[0], k, 2)) if derivative else None
    if derivative:
        dhs = (-smoothstep_derivative(1.0 - s), smoothstep_derivative(s))
        dht = (-smoothstep_derivative(1.0 - t), smoothstep_derivative(t))
    for a in (0, 1):  # the four corners of each cell
        for b in (0, 1):
            c = flat[(iy + a) * stride + (iz + b)]  # (N, nt, k)
            basis = ty[a][0][:, p] * tz[b][0][:, q]
            x = np.einsum("nt,ntk->nk", basis, c)
            w = hs[a] * ht[b]
            value += w[:, None] * x
            if slope is not None:
                xs = np.einsum("nt,ntk->nk", ty[a][1][:, p] * tz[b][0][:, q], c)
                xt = np.einsum("nt,ntk->nk", ty[a][0][:, p] * tz[b][1][:, q], c)
                slope[:, :, 0] += (dhs[a] * ht[b])[:, None] * x + w[:, None] * xs
                slope[:, :, 1] += (hs[a] * dht[b])[:, None] * x + w[:, None] * xt
    return value, slope


@numba.njit(cache=True, nogil=True)
def _chebyshev_into(row: FloatArray, x: float) -> None:  # pragma: no cover  (compiled)
    """:func:`~.chebyshev.chebyshev_table` of one point into ``row`` (its recurrence)."""
    row[0] = 1.0
    if row.shape[0] > 1:
        row[1] = x
    two_x = 2.0 * x
    for k in range(2, row.shape[0]):
        row[k] = two_x * row[k - 1] - row[k - 2]


@numba.njit(cache=True, nogil=True)
def _blend_values(  # pragma: no cover  (compiled; tested against blend)
    v: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
    gy: int,
    gz: int,
    flat: FloatArray,
    stride: int,
    p: NDArray[np.intp],
    q: NDArray[np.intp],
    order: int,
    out: FloatArray,
) -> None:
    """:meth:`LocalCalibration.cells` and :func:`blend`'s values for ``v`` ``(N, 2)``, point
    by point: the same operations in the same order, so the same bits (tested)."""
    n1 = order + 1
    ty = np.empty((2, n1))
    tz = np.empty((2, n1))
    hs = np.empty(2)
    ht = np.empty(2)
    x = np.empty(2)
    acc = np.empty(2)
    s_lo, d_lo = lo[0] + hi[0], hi[0] - lo[0]
    s_hi, d_hi = lo[1] + hi[1], hi[1] - lo[1]
    half_y, half_z = 0.5 * gy, 0.5 * gz
    for i in range(v.shape[0]):
        cy = ((2.0 * v[i, 0] - s_lo) / d_lo + 1.0) * half_y
        cz = ((2.0 * v[i, 1] - s_hi) / d_hi + 1.0) * half_z
        iy = int(min(max(math.floor(cy), 0.0), gy - 1.0))
        iz = int(min(max(math.floor(cz), 0.0), gz - 1.0))
        s = cy - iy
        t = cz - iz
        for a in range(2):
            xs = 1.0 - s if a == 0 else s
            xt = 1.0 - t if a == 0 else t
            hs[a] = xs * xs * (3.0 - 2.0 * xs)
            ht[a] = xt * xt * (3.0 - 2.0 * xt)
            _chebyshev_into(ty[a], s - a)
            _chebyshev_into(tz[a], t - a)
        acc[0] = 0.0
        acc[1] = 0.0
        for a in range(2):
            for b in range(2):
                c = (iy + a) * stride + (iz + b)
                x[0] = 0.0
                x[1] = 0.0
                for m in range(p.shape[0]):
                    basis = ty[a, p[m]] * tz[b, q[m]]
                    x[0] += basis * flat[c, m, 0]
                    x[1] += basis * flat[c, m, 1]
                w = hs[a] * ht[b]
                acc[0] += w * x[0]
                acc[1] += w * x[1]
        out[i, 0] = acc[0]
        out[i, 1] = acc[1]


class LocalCalibration(Calibration):
    """Weighted-averaging local model (§3.3) on a ``G_y × G_z`` grid.

    Args:
        focal_length: m.
        domain: Voltage box mapped onto ``[-1, 1]²`` and cut into cells.
        grid: ``(G_y, G_z)`` cells per axis.
        order: Total degree ``q`` of the preliminary surfaces.
        coefficients: ``(G_y+1, G_z+1, n_terms(q), 2)`` mesh-point surface coefficients
            (image coordinates, m), :func:`~.chebyshev.basis_indices` order.
        valid: ``(G_y+1, G_z+1)`` bool, surfaces fitted from enough data.
        covered: ``(G_y, G_z)`` bool, cells that hold data.
        sigma: Image-plane noise ``σ(r)``.
        provenance: Metadata.
    """

    model: ClassVar[str] = "local"

    def __init__(
        self,
        focal_length: float,
        domain: VoltageDomain,
        grid: tuple[int, int],
        order: int,
        coefficients: ArrayLike,
        valid: ArrayLike,
        covered: ArrayLike,
        sigma: RadialSigma | None = None,
        provenance: Mapping[str, str] | None = None,
    ) -> None:
        super().__init__(focal_length, sigma, provenance)
        if not isinstance(domain, VoltageDomain):
            raise CalibrationError(f"domain must be a VoltageDomain, got {domain!r}")
        self.domain = domain
        self.grid = _check_grid(grid)
        self.order = check_order(order, "local order")
        gy, gz = self.grid
        coef = np.array(coefficients, dtype=np.float64)
        shape = (gy + 1, gz + 1, n_terms(self.order), 2)
        if coef.shape != shape or not np.all(np.isfinite(coef)):
            raise CalibrationError(
                f"local coefficients must be finite with shape {shape!r}, got {coef.shape!r}"
            )
        val = np.array(valid, dtype=bool)
        cov = np.array(covered, dtype=bool)
        if val.shape != (gy + 1, gz + 1) or cov.shape != (gy, gz):
            raise CalibrationError(
                f"valid/covered must have shapes {(gy + 1, gz + 1)!r}/{(gy, gz)!r}, "
                f"got {val.shape!r}/{cov.shape!r}"
            )
        for arr in (coef, val, cov):
            arr.setflags(write=False)
        self.coefficients: FloatArray = coef
        self.valid: NDArray[np.bool_] = val
        self.covered: NDArray[np.bool_] = cov
        self._cell_ok = cov & val[:-1, :-1] & val[1:, :-1] & val[:-1, 1:] & val[1:, 1:]
        # The compiled evaluation's arguments (apply).
        self._flat = np.ascontiguousarray(coef.reshape(-1, coef.shape[2], 2))
        self._pq = basis_indices(self.order)
        self._lo = np.array(domain.lo, dtype=np.float64)
        self._hi = np.array(domain.hi, dtype=np.float64)

    @property
    def n_coefficients(self) -> int:
        """Coefficients of the valid mesh-point surfaces (both axes)."""
        return int(np.count_nonzero(self.valid)) * n_terms(self.order) * 2

    def cells(
        self, v: FloatArray
    ) -> tuple[FloatArray, FloatArray, NDArray[np.intp], NDArray[np.intp]]:
        """Cell-unit positions ``(cy, cz)`` and cell indices ``(iy, iz)`` of ``(N, 2)`` voltages."""
        u = self.domain.to_unit(v)
        gy, gz = self.grid
        cy = (u[:, 0] + 1.0) * (0.5 * gy)
        cz = (u[:, 1] + 1.0) * (0.5 * gz)
        iy = np.clip(np.floor(cy), 0, gy - 1).astype(np.intp)
        iz = np.clip(np.floor(cz), 0, gz - 1).astype(np.intp)
        return cy, cz, iy, iz

    def apply(self, v: ArrayLike) -> FloatArray:
        """``(N, 2)`` image coordinates (m) of ``(N, 2)`` voltages (eq. 3.22)."""
        arr = np.ascontiguousarray(as_voltages(v))
        out = np.empty_like(arr)
        p, q = self._pq
        _blend_values(
            arr, self._lo, self._hi, self.grid[0], self.grid[1], self._flat,
            self.coefficients.shape[1], p, q, self.order, out,
        )
        return out

    def jacobian(self, v: ArrayLike) -> FloatArray:
        """``(N, 2, 2)`` derivative ``∂(ȳ, z̄)/∂(V_y, V_z)``, m per unit voltage."""
        arr = as_voltages(v)
        cy, cz, iy, iz = self.cells(arr)
        _, slope = blend(self.coefficients, self.order, cy, cz, iy, iz, derivative=True)
        assert slope is not None
        width = (np.asarray(self.domain.hi) - np.asarray(self.domain.lo)) / np.asarray(self.grid)
        out: FloatArray = slope / width
        return out

    def in_domain(self, v: ArrayLike) -> NDArray[np.bool_]:
        """``(N,)`` True inside the box, in cells whose four corner surfaces are valid."""
        arr = as_voltages(v)
        _, _, iy, iz = self.cells(arr)
        out: NDArray[np.bool_] = self.domain.contains(arr) & self._cell_ok[iy, iz]
        return out

    def params(self) -> dict[str, Any]:
        """``{"order", "grid", "domain", "coefficients", "valid", "covered"}``."""
        return {
            "order": self.order,
            "grid": list(self.grid),
            "domain": self.domain.to_dict(),
            "weights": "eq. 3.24, w1 = s^2 t^2 (3-2s)(3-2t) at corner (i+1, j+1)",
            "coefficients": self.coefficients.tolist(),
            "valid": self.valid.astype(int).tolist(),
            "covered": self.covered.astype(int).tolist(),
        }

    @classmethod
    def from_params(
        cls,
        params: Mapping[str, Any],
        focal_length: float,
        sigma: RadialSigma,
        provenance: Mapping[str, str],
    ) -> LocalCalibration:
        """Rebuild from :meth:`params`, checking every shape against grid and order."""
        order = check_order(get_integer(params, "order"), "local order")
        grid_a = get_array(params, "grid", (2,))
        if not np.all(grid_a == np.round(grid_a)):
            raise CalibrationError(f"'grid' must hold integers, got {grid_a.tolist()!r}")
        grid = _check_grid((int(grid_a[0]), int(grid_a[1])))
        if "domain" not in params:
            raise CalibrationError("calibration parameters lack 'domain'")
        domain = VoltageDomain.from_dict(params["domain"])
        gy, gz = grid
        coef = get_array(params, "coefficients", (gy + 1, gz + 1, n_terms(order), 2))
        valid = get_array(params, "valid", (gy + 1, gz + 1))
        covered = get_array(params, "covered", (gy, gz))
        return cls(
            focal_length, domain, grid, order, coef, valid != 0, covered != 0, sigma, provenance
        )


def _check_grid(grid: tuple[int, int]) -> tuple[int, int]:
    try:
        gy, gz = grid
    except (TypeError, ValueError) as err:
        raise CalibrationError(f"grid must be a pair of cell counts, got {grid!r}") from err
    for g in (gy, gz):
        if isinstance(g, bool) or not isinstance(g, int | np.integer) or not 1 <= g <= 200:
            raise CalibrationError(f"grid cell counts must be integers in 1..200, got {grid!r}")
    return int(gy), int(gz)


def fit_local(
    v: ArrayLike,
    yz: ArrayLike,
    focal_length: float,
    weights: ArrayLike | None = None,
    grid: tuple[int, int] = DEFAULT_GRID,
    order: int = DEFAULT_LOCAL_ORDER,
    domain: VoltageDomain | None = None,
    min_points: int | None = None,
    sigma: RadialSigma | None = None,
    provenance: Mapping[str, str] | None = None,
) -> LocalCalibration:
    """Fit the weighted-averaging model: one WLS surface per mesh point (§3.3).

    Args:
        v: ``(N, 2)`` normalized voltages.
        yz: ``(N, 2)`` target values, m (ideal image coordinates, or the residuals of a
            global model in the two-step process).
        focal_length: m.
        weights: ``(N,)`` or ``(N, 2)`` weights ``1/σ²``; ``None`` for equal.
        grid: ``(G_y, G_z)`` cells.
        order: Total degree ``q`` of the preliminary surfaces.
        domain: Voltage box; the bounding box of ``v`` by default.
        min_points: Fewest points a block needs for its surface; ``3 · n_terms(q)`` by
            default.
        sigma: Noise model stored with the result.
        provenance: Metadata.

    Raises:
        CalibrationError: Bad shapes, or no mesh point has enough data.
    """
    vv = as_voltages(v)
    gg = as_voltages(yz, "yz")
    if gg.shape != vv.shape:
        raise CalibrationError(f"v {vv.shape!r} and yz {gg.shape!r} must have the same shape")
    order = check_order(order, "local order")
    grid = _check_grid(grid)
    w = axis_weights(weights, vv.shape[0])
    nt = n_terms(order)
    need = 3 * nt if min_points is None else int(min_points)
    if need < nt:
        raise CalibrationError(f"min_points must be >= {nt} for order {order}, got {min_points!r}")
    dom = domain if domain is not None else VoltageDomain.of(vv)
    gy, gz = grid
    u = dom.to_unit(vv)
    cy = (u[:, 0] + 1.0) * (0.5 * gy)
    cz = (u[:, 1] + 1.0) * (0.5 * gz)
    coef = np.zeros((gy + 1, gz + 1, nt, 2))
    valid = np.zeros((gy + 1, gz + 1), dtype=bool)
    inside = dom.contains(vv)
    iy = np.clip(np.floor(cy), 0, gy - 1).astype(np.intp)
    iz = np.clip(np.floor(cz), 0, gz - 1).astype(np.intp)
    covered = np.zeros((gy, gz), dtype=bool)
    covered[iy[inside], iz[inside]] = True
    # Bucket the points by cell once; a block is the union of its (up to) four cells.
    order_idx = np.lexsort((iz, iy))
    cell_id = iy[order_idx] * gz + iz[order_idx]
    starts = np.searchsorted(cell_id, np.arange(gy * gz + 1))
    for mi in range(gy + 1):
        for mj in range(gz + 1):
            parts = [
                order_idx[starts[ci * gz + cj] : starts[ci * gz + cj + 1]]
                for ci in (mi - 1, mi)
                for cj in (mj - 1, mj)
                if 0 <= ci < gy and 0 <= cj < gz
            ]
            idx = np.concatenate(parts)
            if idx.size < need:
                continue
            local = np.column_stack((cy[idx] - mi, cz[idx] - mj))
            H = design_matrix(local, order)
            if np.linalg.matrix_rank(H) < nt:
                continue
            coef[mi, mj] = fit_coefficients(H, gg[idx], None if w is None else w[idx])
            valid[mi, mj] = True
    if not valid.any():
        raise CalibrationError(
            f"no mesh point of the {gy}x{gz} grid has {need} data points; "
            f"use a coarser grid or more data (got {vv.shape[0]} points)"
        )
    return LocalCalibration(
        focal_length, dom, grid, order, coef, valid, covered, sigma, provenance
    )


__all__ = [
    "DEFAULT_GRID",
    "DEFAULT_LOCAL_ORDER",
    "LocalCalibration",
    "blend",
    "coefficient_matrix",
    "fit_local",
    "smoothstep",
]
