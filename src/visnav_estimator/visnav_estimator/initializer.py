r"""Closed-form pose initializer for lost lock: P3P + absolute orientation.

GLSDC converges from a start within roughly 45° of attitude and 20 % of range (seed
§4.4). After a loss of lock no such start exists, so this module computes one from the
measurements alone, without a guess. It works for coplanar beacons (the seed's beacons
1–4 lie in the plane x = 2 m) as well as for general ones.

Method
------
1. **Triples.** For every triple of measured beacons the spread of its unit LOS vectors
   is scored by the area of the triangle they span (sensor frame); triples whose
   beacons are collinear in the target frame score zero. The best
   ``max_triples`` triples are used.
2. **P3P (Grunert).** For a triple with LOS ``b_1, b_2, b_3`` and beacon distances
   ``a = |X_2 − X_3|``, ``b = |X_1 − X_3|``, ``c = |X_1 − X_2|``, the unknown ranges
   ``s_i`` satisfy the law of cosines::

       s_1² + s_2² − 2 s_1 s_2 cos γ = c²,   cos γ = b_1·b_2
       s_1² + s_3² − 2 s_1 s_3 cos β = b²,   cos β = b_1·b_3
       s_2² + s_3² − 2 s_2 s_3 cos α = a²,   cos α = b_2·b_3

   With ``s_2 = u s_1``, ``s_3 = v s_1`` and ``Q(v) = 1 + v² − 2 v cos β``, subtracting
   the normalized first and third equations gives
   ``u = (v² − 1 + K Q(v)) / (2 (v cos α − cos γ))``, ``K = (c² − a²)/b²``, and
   substituting back into ``u² − 2 u cos γ + 1 − (c²/b²) Q(v) = 0`` gives a quartic in
   ``v`` (built with numpy polynomial arithmetic, solved by its companion matrix). Each
   positive root gives ``s_1 = b / √Q(v)`` and the three points ``s_i b_i``.
3. **Absolute orientation (Kabsch/Horn).** The sensor-frame points ``P_i = s_i b_i``
   and target-frame beacons satisfy ``P_i = A (X_i − p)``. With centred sets,
   ``A = V diag(1, 1, det(V Uᵀ)) Uᵀ`` from the SVD ``U S Vᵀ`` of ``Σ X̃_i P̃_iᵀ``, and
   ``p = X̄ − Aᵀ P̄``.
4. **Disambiguation.** Each candidate pose is scored on *all* beacons by
   ``Σ ‖b̃_i × A r_i(p)‖²``; candidates that put a beacon behind its measured direction
   (``b̃_i · A r_i ≤ 0``) are discarded. The best candidate is returned, for GLSDC to
   refine.
"""

from __future__ import annotations

from itertools import combinations

import numpy as np
from numpy.polynomial import polynomial as npoly
from numpy.typing import ArrayLike, NDArray

from visnav_estimator.errors import InitializerError, MeasurementError
from visnav_estimator.model import check_los

__all__ = ["dcm_to_mrp", "initial_pose", "p3p"]

FloatArray = NDArray[np.float64]

_MAX_TRIPLES = 4


def dcm_to_mrp(A: ArrayLike) -> FloatArray:
    """MRPs (|σ| <= 1) of an attitude matrix, the inverse of eq. 4.14 (Shepperd's method).

    Args:
        A: (3, 3) proper orthogonal matrix, target frame -> sensor frame.

    Returns:
        (3,) MRPs ``σ`` with ``A(σ) = A`` and ``|σ| <= 1``.

    Raises:
        MeasurementError: if ``A`` is not a finite (3, 3) array.
    """
    M = np.asarray(A, dtype=np.float64)
    if M.shape != (3, 3) or not np.all(np.isfinite(M)):
        raise MeasurementError(f"A must be a finite (3, 3) matrix, got {M!r}")
    # Quaternion of A (seed eq. 4.7: A[0,1] = 2(q1 q2 + q3 q4), ...), vector part first.
    tr = float(np.trace(M))
    diag = np.diag(M)
    k = int(np.argmax([diag[0], diag[1], diag[2], tr]))
    q = np.empty(4)
    if k == 3:
        q[3] = 0.5 * np.sqrt(1.0 + tr)
        f = 0.25 / q[3]
        q[0] = (M[1, 2] - M[2, 1]) * f
        q[1] = (M[2, 0] - M[0, 2]) * f
        q[2] = (M[0, 1] - M[1, 0]) * f
    else:
        i, j, m = k, (k + 1) % 3, (k + 2) % 3
        q[i] = 0.5 * np.sqrt(1.0 + 2.0 * M[i, i] - tr)
        f = 0.25 / q[i]
        q[j] = (M[i, j] + M[j, i]) * f
        q[m] = (M[i, m] + M[m, i]) * f
        q[3] = (M[j, m] - M[m, j]) * f
    if q[3] < 0.0:
        q = -q
    q /= np.linalg.norm(q)
    result: FloatArray = q[:3] / (1.0 + q[3])
    return result


def p3p(b: ArrayLike, beacons: ArrayLike) -> list[tuple[FloatArray, FloatArray]]:
    """All P3P poses of three LOS measurements (Grunert's quartic + Kabsch).

    Args:
        b: (3, 3) measured unit LOS vectors (rows), sensor frame.
        beacons: (3, 3) positions of those beacons (rows), target frame, m.

    Returns:
        Up to four candidate poses ``(p (3,) m, A (3, 3))`` with ``b_i ≈ A (X_i − p)/ρ_i``;
        empty when the triple admits no real solution.
    """
    bv = np.asarray(b, dtype=np.float64)
    X = np.asarray(beacons, dtype=np.float64)
    ca = float(bv[1] @ bv[2])
    cb = float(bv[0] @ bv[2])
    cg = float(bv[0] @ bv[1])
    a2 = float(np.sum((X[1] - X[2]) ** 2))
    b2 = float(np.sum((X[0] - X[2]) ** 2))
    c2 = float(np.sum((X[0] - X[1]) ** 2))
    K = (c2 - a2) / b2
    Q = np.array([1.0, -2.0 * cb, 1.0])
    Nu = npoly.polyadd(np.array([-1.0, 0.0, 1.0]), K * Q)
    Du = np.array([-2.0 * cg, 2.0 * ca])
    quartic = npoly.polyadd(
        npoly.polysub(npoly.polymul(Nu, Nu), 2.0 * cg * npoly.polymul(Nu, Du)),
        npoly.polymul(npoly.polysub(np.array([1.0]), (c2 / b2) * Q), npoly.polymul(Du, Du)),
    )
    quartic = npoly.polytrim(quartic, tol=0.0)
    if quartic.size < 2:
        return []
    roots = npoly.polyroots(quartic)
    out: list[tuple[FloatArray, FloatArray]] = []
    for root in roots:
        v = float(root.real)
        if v <= 0.0 or abs(root.imag) > 0.1 * abs(v):
            continue
        du = float(npoly.polyval(v, Du))
        qv = float(npoly.polyval(v, Q))
        if abs(du) < 1e-12 or qv <= 0.0:
            continue
        u = float(npoly.polyval(v, Nu)) / du
        if u <= 0.0:
            continue
        s1 = np.sqrt(b2 / qv)
        P = np.array([s1, u * s1, v * s1])[:, None] * bv
        out.append(_absolute_orientation(P, X))
    return out


def _absolute_orientation(P: FloatArray, X: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Kabsch: ``A``, ``p`` minimizing ``Σ‖P_i − A (X_i − p)‖²`` for (n, 3) point sets."""
    Pm = P.mean(axis=0)
    Xm = X.mean(axis=0)
    Hm = (X - Xm).T @ (P - Pm)
    U, _, Vt = np.linalg.svd(Hm)
    V = Vt.T
    D = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(V @ U.T))) or 1.0])
    A = V @ D @ U.T
    p = Xm - A.T @ Pm
    return p, A


def initial_pose(
    b: ArrayLike, beacons: ArrayLike, max_triples: int = _MAX_TRIPLES
) -> tuple[FloatArray, FloatArray]:
    """A pose consistent with the measurements, found without an initial guess.

    Args:
        b: (N, 3) measured unit LOS vectors, sensor frame, N >= 3.
        beacons: (N, 3) positions of the measured beacons, target frame, m.
        max_triples: number of best-spread beacon triples tried (>= 1).

    Returns:
        ``(p, σ)``: position (3,) in the target frame, m, and MRPs (3,) of ``A``
        (target -> sensor), ``|σ| <= 1``.

    Raises:
        MeasurementError: if the arrays are malformed.
        InitializerError: with fewer than 3 beacons, only collinear beacon triples, or
            no P3P candidate that keeps every beacon in front of its measurement.
    """
    b_arr, _ = check_los(b, np.ones(np.asarray(b).shape[0] if np.ndim(b) == 2 else 0))
    X = np.asarray(beacons, dtype=np.float64)
    if X.shape != b_arr.shape or not np.all(np.isfinite(X)):
        raise MeasurementError(
            f"beacons must be finite with shape {b_arr.shape!r}, got {X!r}"
        )
    if max_triples < 1:
        raise InitializerError(f"max_triples must be >= 1, got {max_triples!r}")
    n = b_arr.shape[0]
    if n < 3:
        raise InitializerError(f"needs at least 3 beacons, got {n!r}")
    tri = np.array(list(combinations(range(n), 3)), dtype=np.intp)
    bi, bj, bk = b_arr[tri[:, 0]], b_arr[tri[:, 1]], b_arr[tri[:, 2]]
    area_b = np.linalg.norm(np.cross(bj - bi, bk - bi), axis=1)
    Xi, Xj, Xk = X[tri[:, 0]], X[tri[:, 1]], X[tri[:, 2]]
    area_x = np.linalg.norm(np.cross(Xj - Xi, Xk - Xi), axis=1)
    scale = float(np.max(np.linalg.norm(X - X.mean(axis=0), axis=1))) ** 2
    score = np.where(area_x > 1e-9 * max(scale, 1e-300), area_b, 0.0)
    order = np.argsort(-score)[:max_triples]
    order = order[score[order] > 0.0]
    if order.size == 0:
        raise InitializerError(f"all beacon triples are collinear: beacons {X!r}")
    best: tuple[float, FloatArray, FloatArray] | None = None
    for t in order:
        idx = tri[t]
        for p, A in p3p(b_arr[idx], X[idx]):
            d = X - p
            rho = np.linalg.norm(d, axis=1)
            if np.any(rho <= 0.0):
                continue
            h = (d / rho[:, None]) @ A.T
            if np.any(np.einsum("ij,ij->i", h, b_arr) <= 0.0):
                continue
            cost = float(np.sum(np.cross(b_arr, h) ** 2))
            if best is None or cost < best[0]:
                best = (cost, p, A)
    if best is None:
        raise InitializerError(
            f"no P3P pose keeps all {n} beacons in front of their measurements"
        )
    return best[1], dcm_to_mrp(best[2])
