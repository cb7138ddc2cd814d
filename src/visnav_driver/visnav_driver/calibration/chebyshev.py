"""Global bivariate Chebyshev calibration (seed §3.2.2, eq. 3.7–3.13).

Inputs are scaled into ``[-1, 1]`` by the voltage domain of the data set,
``u = (V − centre) / half_width`` (:class:`~visnav_driver.calibration.base.VoltageDomain`),
and each image coordinate is a full bivariate polynomial of total degree ``n``::

    ȳ = Σ_{i=0..n} Σ_{j=0..i} a_ij T_{i−j}(u_y) T_j(u_z)        (3.7, 3.13)
    z̄ = Σ_{i=0..n} Σ_{j=0..i} b_ij T_{i−j}(u_y) T_j(u_z)

with ``(n+1)(n+2)/2`` coefficients per axis, in the seed's order ``a_00, a_10, a_11,
a_20, …`` (:func:`basis_indices`). The coefficients minimise the weighted sum of
squares of eq. 3.14 through the SVD of ``W^½ H`` (eq. 3.20–3.21,
:func:`~visnav_driver.calibration.base.weighted_lstsq`); the normal equations are never
formed.

Evaluation is vectorized over points: the tables ``T_k(u_y)``, ``T_k(u_z)`` ``(N, n+1)``
come from the three-term recurrence, the coefficients are laid out as a triangular
matrix ``C (n+1, n+1)`` with ``C[p, q] = a`` of ``T_p(u_y) T_q(u_z)``, and
``ȳ = Σ_q (Cᵀ T_y)[q] T_z[q]`` — one matrix product per chunk of points, on tables
stored as rows ``(n+1, N)`` so that every step runs over contiguous memory.
"""

from __future__ import annotations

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
    weighted_lstsq,
)

#: Points per chunk in evaluation (bounds the temporary tables to a few MB).
CHUNK = 32768
MAX_ORDER = 60


def n_terms(order: int) -> int:
    """Coefficients per axis of a total-degree ``order`` bivariate polynomial."""
    return (order + 1) * (order + 2) // 2


def check_order(order: int, name: str = "order") -> int:
    """Return ``order`` if it is an int in ``0 … MAX_ORDER``.

    Raises:
        CalibrationError: Not an integer in range.
    """
    if isinstance(order, bool) or not isinstance(order, int | np.integer):
        raise CalibrationError(f"{name} must be an integer, got {order!r}")
    if not 0 <= int(order) <= MAX_ORDER:
        raise CalibrationError(f"{name} must be in 0..{MAX_ORDER}, got {order!r}")
    return int(order)


def basis_indices(order: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Degrees ``(p, q)`` of ``T_p(u_y) T_q(u_z)`` for each basis function, seed order.

    Returns:
        Two ``(n_terms,)`` integer arrays: ``p = i − j``, ``q = j`` for ``i = 0..n``,
        ``j = 0..i``.
    """
    i = np.repeat(np.arange(order + 1), np.arange(1, order + 2))
    j = np.concatenate([np.arange(k + 1) for k in range(order + 1)])
    return (i - j).astype(np.intp), j.astype(np.intp)


def chebyshev_table(x: FloatArray, order: int) -> FloatArray:
    """``T_0(x) … T_order(x)`` by the three-term recurrence.

    Args:
        x: ``(...)`` points (any value; ``[-1, 1]`` is the orthogonality interval).
        order: Highest degree.

    Returns:
        ``(..., order + 1)`` table.
    """
    out = np.empty((*x.shape, order + 1))
    out[..., 0] = 1.0
    if order >= 1:
        out[..., 1] = x
    two_x = 2.0 * x
    for k in range(2, order + 1):
        out[..., k] = two_x * out[..., k - 1] - out[..., k - 2]
    return out


def chebyshev_rows(x: FloatArray, order: int) -> FloatArray:
    """``T_0(x) … T_order(x)`` as rows: ``(order + 1, N)`` for ``x`` ``(N,)``.

    The row layout keeps every recurrence step and the evaluation product contiguous,
    the fast path of :meth:`ChebyshevCalibration.apply`.
    """
    out = np.empty((order + 1, x.shape[0]))
    _rows_into(x, order, out)
    return out


@numba.njit(cache=True, nogil=True)
def _rows_into(x: FloatArray, order: int, out: FloatArray) -> None:  # pragma: no cover
    """:func:`chebyshev_rows` compiled: the same products and differences, element by
    element (the same bits as the array form), without one array pass per degree."""
    n = x.shape[0]
    for i in range(n):
        out[0, i] = 1.0
    if order >= 1:
        for i in range(n):
            out[1, i] = x[i]
    for k in range(2, order + 1):
        for i in range(n):
            out[k, i] = 2.0 * x[i] * out[k - 1, i] - out[k - 2, i]


def chebyshev_table_derivative(x: FloatArray, order: int) -> tuple[FloatArray, FloatArray]:
    """``T_k(x)`` and ``T_k'(x)`` for ``k = 0 … order``, each ``(..., order + 1)``.

    ``T'_k = 2 T_{k−1} + 2 x T'_{k−1} − T'_{k−2}`` (from the recurrence).
    """
    t = chebyshev_table(x, order)
    d = np.zeros_like(t)
    if order >= 1:
        d[..., 1] = 1.0
    for k in range(2, order + 1):
        d[..., k] = 2.0 * t[..., k - 1] + 2.0 * x * d[..., k - 1] - d[..., k - 2]
    return t, d


def design_matrix(u: FloatArray, order: int) -> FloatArray:
    """Least-squares matrix ``H`` of eq. 3.15 at scaled inputs ``u`` ``(N, 2)``.

    Returns:
        ``(N, n_terms(order))``, columns in :func:`basis_indices` order.
    """
    p, q = basis_indices(order)
    ty = chebyshev_table(u[:, 0], order)
    tz = chebyshev_table(u[:, 1], order)
    out: FloatArray = ty[:, p] * tz[:, q]
    return out


def coefficient_matrix(coef: FloatArray, order: int) -> FloatArray:
    """Triangular ``(order+1, order+1, k)`` layout ``C[p, q]`` of ``(n_terms, k)`` coefficients."""
    p, q = basis_indices(order)
    out = np.zeros((order + 1, order + 1, coef.shape[1]))
    out[p, q, :] = coef
    return out


def evaluate_tables(ty: FloatArray, tz: FloatArray, cmat: FloatArray) -> FloatArray:
    """``Σ_pq C[p, q, k] T_p(u_y) T_q(u_z)`` from precomputed tables.

    Args:
        ty: ``(N, n+1)`` table of ``u_y``.
        tz: ``(N, n+1)`` table of ``u_z``.
        cmat: ``(n+1, n+1, k)`` coefficient layout.

    Returns:
        ``(N, k)`` values.
    """
    n1, _, k = cmat.shape
    tmp = (ty @ cmat.reshape(n1, n1 * k)).reshape(ty.shape[0], n1, k)
    out: FloatArray = np.einsum("nqk,nq->nk", tmp, tz)
    return out


class ChebyshevCalibration(Calibration):
    """Global bivariate Chebyshev map of order ``n`` (eq. 3.7–3.13).

    Args:
        focal_length: Effective focal length, m.
        order: Total degree ``n``.
        domain: Voltage box mapped onto ``[-1, 1]²``.
        coefficients: ``(n_terms(n), 2)``: column 0 the ``a_ij`` of ``ȳ``, column 1 the
            ``b_ij`` of ``z̄``, m, in :func:`basis_indices` order.
        sigma: Image-plane noise ``σ(r)``.
        provenance: Metadata.
    """

    model: ClassVar[str] = "chebyshev"

    def __init__(
        self,
        focal_length: float,
        order: int,
        domain: VoltageDomain,
        coefficients: ArrayLike,
        sigma: RadialSigma | None = None,
        provenance: Mapping[str, str] | None = None,
    ) -> None:
        super().__init__(focal_length, sigma, provenance)
        self.order = check_order(order)
        if not isinstance(domain, VoltageDomain):
            raise CalibrationError(f"domain must be a VoltageDomain, got {domain!r}")
        self.domain = domain
        coef = np.array(coefficients, dtype=np.float64)
        expected = (n_terms(self.order), 2)
        if coef.shape != expected or not np.all(np.isfinite(coef)):
            raise CalibrationError(
                f"order {self.order} needs finite coefficients of shape {expected!r}, "
                f"got {coef.shape!r}"
            )
        coef.setflags(write=False)
        self.coefficients: FloatArray = coef
        self._cmat = coefficient_matrix(coef, self.order)
        n1 = self.order + 1
        # rows k * (n+1) + q, columns p: C[p, q, k]
        self._crows = np.ascontiguousarray(self._cmat.transpose(2, 1, 0).reshape(2 * n1, n1))

    @property
    def n_coefficients(self) -> int:
        """``(n+1)(n+2)`` (both axes)."""
        return int(self.coefficients.size)

    def apply(self, v: ArrayLike) -> FloatArray:
        """``(N, 2)`` image coordinates (m) of ``(N, 2)`` normalized voltages."""
        arr = as_voltages(v)
        out = np.empty_like(arr)
        n1 = self.order + 1
        for start in range(0, arr.shape[0], CHUNK):
            u = self.domain.to_unit(arr[start : start + CHUNK])
            ty = chebyshev_rows(u[:, 0], self.order)  # (n+1, M)
            tz = chebyshev_rows(u[:, 1], self.order)
            inner = (self._crows @ ty).reshape(2, n1, -1)  # Σ_p C[p, q, k] T_p(u_y)
            out[start : start + CHUNK] = np.sum(inner * tz, axis=1).T
        return out

    def jacobian(self, v: ArrayLike) -> FloatArray:
        """``(N, 2, 2)`` derivative ``∂(ȳ, z̄)/∂(V_y, V_z)``, m per unit voltage."""
        arr = as_voltages(v)
        u = self.domain.to_unit(arr)
        ty, dty = chebyshev_table_derivative(u[:, 0], self.order)
        tz, dtz = chebyshev_table_derivative(u[:, 1], self.order)
        half = 0.5 * (np.asarray(self.domain.hi) - np.asarray(self.domain.lo))
        out = np.empty((arr.shape[0], 2, 2))
        out[:, :, 0] = evaluate_tables(dty, tz, self._cmat) / half[0]
        out[:, :, 1] = evaluate_tables(ty, dtz, self._cmat) / half[1]
        return out

    def in_domain(self, v: ArrayLike) -> NDArray[np.bool_]:
        """``(N,)`` True inside the fitted voltage box."""
        return self.domain.contains(as_voltages(v))

    def params(self) -> dict[str, Any]:
        """``{"order", "domain", "coefficients_y", "coefficients_z"}``."""
        return {
            "order": self.order,
            "basis": "chebyshev T_{i-j}(u_y) T_j(u_z), i=0..n, j=0..i",
            "domain": self.domain.to_dict(),
            "coefficients_y": self.coefficients[:, 0].tolist(),
            "coefficients_z": self.coefficients[:, 1].tolist(),
        }

    @classmethod
    def from_params(
        cls,
        params: Mapping[str, Any],
        focal_length: float,
        sigma: RadialSigma,
        provenance: Mapping[str, str],
    ) -> ChebyshevCalibration:
        """Rebuild from :meth:`params`, checking the coefficient count against the order."""
        order = check_order(get_integer(params, "order"))
        if "domain" not in params:
            raise CalibrationError("calibration parameters lack 'domain'")
        domain = VoltageDomain.from_dict(params["domain"])
        m = n_terms(order)
        cy = get_array(params, "coefficients_y", (m,))
        cz = get_array(params, "coefficients_z", (m,))
        return cls(focal_length, order, domain, np.column_stack((cy, cz)), sigma, provenance)


def axis_weights(weights: ArrayLike | None, n: int) -> FloatArray | None:
    """Validate per-axis weights: ``None``, ``(N,)`` (both axes) or ``(N, 2)``.

    Returns:
        ``(N, 2)`` weights or ``None``.

    Raises:
        CalibrationError: Wrong shape, non-finite or non-positive values.
    """
    if weights is None:
        return None
    w = np.asarray(weights, dtype=np.float64)
    if w.shape == (n,):
        w = np.column_stack((w, w))
    if w.shape != (n, 2):
        raise CalibrationError(f"weights must have shape ({n},) or ({n}, 2), got {w.shape!r}")
    if not np.all(np.isfinite(w)) or np.any(w <= 0.0):
        raise CalibrationError("weights must be finite and > 0")
    return w


def fit_coefficients(H: FloatArray, yz: FloatArray, w: FloatArray | None) -> FloatArray:
    """Both axes' WLS coefficients ``(p, 2)``; one SVD when the axes share weights."""
    if w is None or np.array_equal(w[:, 0], w[:, 1]):
        return weighted_lstsq(H, yz, None if w is None else w[:, 0])
    return np.column_stack(
        (weighted_lstsq(H, yz[:, 0], w[:, 0]), weighted_lstsq(H, yz[:, 1], w[:, 1]))
    )


def fit_chebyshev(
    v: ArrayLike,
    yz: ArrayLike,
    order: int,
    focal_length: float,
    weights: ArrayLike | None = None,
    domain: VoltageDomain | None = None,
    sigma: RadialSigma | None = None,
    provenance: Mapping[str, str] | None = None,
) -> ChebyshevCalibration:
    """Fit the global Chebyshev model by weighted least squares (eq. 3.14–3.21).

    Args:
        v: ``(N, 2)`` measured normalized voltages.
        yz: ``(N, 2)`` ideal image coordinates, m (co-linearity equations).
        order: Total degree ``n``.
        focal_length: m.
        weights: ``(N,)`` or ``(N, 2)`` per-axis weights ``1/σ²``; ``None`` for equal.
        domain: Input scaling box; the bounding box of ``v`` by default.
        sigma: Noise model stored with the result.
        provenance: Metadata.

    Raises:
        CalibrationError: Bad shapes or fewer points than coefficients.
    """
    vv = as_voltages(v)
    gg = as_voltages(yz, "yz")
    if gg.shape != vv.shape:
        raise CalibrationError(f"v {vv.shape!r} and yz {gg.shape!r} must have the same shape")
    order = check_order(order)
    w = axis_weights(weights, vv.shape[0])
    dom = domain if domain is not None else VoltageDomain.of(vv)
    H = design_matrix(dom.to_unit(vv), order)
    coef = fit_coefficients(H, gg, w)
    return ChebyshevCalibration(focal_length, order, dom, coef, sigma, provenance)


def order_sweep(
    v: ArrayLike,
    yz: ArrayLike,
    orders: ArrayLike,
    v_val: ArrayLike,
    yz_val: ArrayLike,
    weights: ArrayLike | None = None,
) -> FloatArray:
    """Validation RMS per axis for each global order (the seed's Figures 18–19).

    The design matrix of the highest order is built once; lower orders use its leading
    columns (the basis is ordered by total degree).

    Args:
        v, yz: ``(N, 2)`` calibration voltages and ideal image coordinates (m).
        orders: ``(K,)`` orders to test.
        v_val, yz_val: ``(M, 2)`` validation voltages and image coordinates (m).
        weights: ``(N,)`` or ``(N, 2)`` fit weights.

    Returns:
        ``(K, 2)`` RMS of the validation residuals ``ȳ̂ − ȳ``, ``z̄̂ − z̄``, m.
    """
    vv, gg = as_voltages(v), as_voltages(yz, "yz")
    vval, gval = as_voltages(v_val, "v_val"), as_voltages(yz_val, "yz_val")
    ords = [check_order(int(o)) for o in np.atleast_1d(np.asarray(orders))]
    if not ords:
        raise CalibrationError("orders must not be empty")
    w = axis_weights(weights, vv.shape[0])
    dom = VoltageDomain.of(vv)
    top = max(ords)
    H = design_matrix(dom.to_unit(vv), top)
    Hv = design_matrix(dom.to_unit(vval), top)
    out = np.empty((len(ords), 2))
    for k, o in enumerate(ords):
        m = n_terms(o)
        coef = fit_coefficients(H[:, :m], gg, w)
        res = Hv[:, :m] @ coef - gval
        out[k] = np.sqrt(np.mean(res * res, axis=0))
    return out
