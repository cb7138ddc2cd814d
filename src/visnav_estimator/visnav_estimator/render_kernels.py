"""Compiled arithmetic of the estimator's output messages: quaternions and covariances.

:func:`filter_values` computes the float64 values of one filter epoch's ``pose``,
``twist``, ``odom`` and ``pose_cov`` (the layout of
:func:`visnav_msgs_py.builders.filter_messages_from_values`), :func:`pose_values` those of
one ``PoseWithCovarianceStamped`` (``glsdc/pose``). The maths is the builders'
(:func:`visnav_msgs_py.builders.odometry`, :func:`~visnav_msgs_py.builders.pose_with_covariance`):

* the quaternion of the canonical MRP set ``c`` (``c = −σ/|σ|²`` when ``|σ| > 1``),
  ``q = [2c, 1 − cᵀc] / (1 + cᵀc)``;
* the orientation covariance mapped by ``J = 4 Aᵀ(c) Bᵀ(σ) / (1 + σᵀσ)²`` (the rotation
  vector about the target axes against the additive MRP error): ``T P Tᵀ`` with
  ``T = blockdiag(I₃, J, I)``, the input symmetrized first and the result after, every
  diagonal element at least :data:`visnav_msgs_py.builders.COVARIANCE_FLOOR`.

Only the σ rows and columns change under ``T``; they are three-term sums here, where the
builders' numpy code multiplies whole matrices through BLAS, so the two agree to rounding
(tested: within 8 eps of the sum of the absolute terms of each entry), not byte for
byte; the quaternion is the builders' operation for operation. The live node and
``visnav-estimate`` both render through this module, so their messages are identical.

An epoch whose values are not all finite, or whose covariance has a negative diagonal
element, is refused (``False``): the builders raise their error for it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from visnav_msgs_py.builders import COVARIANCE_FLOOR

from visnav_estimator import block_kernels as bk
from visnav_estimator._jit import kernel
from visnav_estimator.diagnostics_cdr import KvArrays, kv_epoch
from visnav_estimator.ekf_kernels import all_finite

__all__ = ["filter_values", "frame_records", "pose_values", "warm_up"]

FloatArray = NDArray[np.float64]


@kernel
def _quat_jacobian(s: FloatArray, quat: FloatArray, J: FloatArray) -> None:
    """Quaternion (4,) and orientation Jacobian (3, 3) of the MRPs ``s`` (3,), in place."""
    s0, s1, s2 = s[0], s[1], s[2]
    ss = s0 * s0 + s1 * s1 + s2 * s2
    c0, c1, c2 = s0, s1, s2
    if ss > 1.0:
        c0, c1, c2 = -s0 / ss, -s1 / ss, -s2 / ss
    cc = c0 * c0 + c1 * c1 + c2 * c2
    den = 1.0 + cc
    quat[0] = 2.0 * c0 / den
    quat[1] = 2.0 * c1 / den
    quat[2] = 2.0 * c2 / den
    quat[3] = (1.0 - cc) / den
    K = np.zeros((3, 3))
    K[0, 1], K[0, 2], K[1, 0], K[1, 2], K[2, 0], K[2, 1] = -c2, c1, c2, -c0, -c1, c0
    A = np.empty((3, 3))
    den2 = den * den
    for i in range(3):
        for j in range(3):
            kk = K[i, 0] * K[0, j] + K[i, 1] * K[1, j] + K[i, 2] * K[2, j]
            A[i, j] = (1.0 if i == j else 0.0) + (8.0 * kk - 4.0 * (1.0 - cc) * K[i, j]) / den2
    B = np.empty((3, 3))
    S = np.zeros((3, 3))
    S[0, 1], S[0, 2], S[1, 0], S[1, 2], S[2, 0], S[2, 1] = -s2, s1, s2, -s0, -s1, s0
    for i in range(3):
        for j in range(3):
            B[i, j] = (
                ((1.0 - ss) if i == j else 0.0) + 2.0 * S[i, j] + 2.0 * (s[i] * s[j])
            )
    scale = (1.0 + ss) * (1.0 + ss)
    for i in range(3):
        for j in range(3):
            # J = 4 Aᵀ Bᵀ / (1 + σᵀσ)²: (Aᵀ Bᵀ)[i, j] = Σ_k A[k, i] B[j, k]
            acc = A[0, i] * B[j, 0] + A[1, i] * B[j, 1] + A[2, i] * B[j, 2]
            J[i, j] = 4.0 * acc / scale


@kernel
def _map_into(P: FloatArray, n: int, J: FloatArray, out: FloatArray) -> None:
    """``out`` (n, n) = ``T sym(P[:n, :n]) Tᵀ`` symmetrized, ``T = blockdiag(I₃, J, I)``."""
    C = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            C[i, j] = 0.5 * (P[i, j] + P[j, i])
    TC = C.copy()  # T C: only rows 3..5 change
    for i in range(3):
        for j in range(n):
            TC[3 + i, j] = J[i, 0] * C[3, j] + J[i, 1] * C[4, j] + J[i, 2] * C[5, j]
    M = TC.copy()  # (T C) Tᵀ: only columns 3..5 change
    for i in range(n):
        for j in range(3):
            M[i, 3 + j] = TC[i, 3] * J[j, 0] + TC[i, 4] * J[j, 1] + TC[i, 5] * J[j, 2]
    for i in range(n):
        for j in range(n):
            out[i, j] = 0.5 * (M[i, j] + M[j, i])


@kernel
def _floored_block(M: FloatArray, r0: int, out: FloatArray, at: int) -> None:
    """The (6, 6) block of ``M`` at ``(r0, r0)``, row-major into ``out[at:at + 36]``, with
    the diagonal at least :data:`COVARIANCE_FLOOR`."""
    for i in range(6):
        for j in range(6):
            v = M[r0 + i, r0 + j]
            if i == j:
                v = max(v, COVARIANCE_FLOOR)
            out[at + 6 * i + j] = v


@kernel
def _valid(P: FloatArray, vectors: FloatArray) -> bool:
    """Finite ``P`` (n, n) with a non-negative diagonal, and finite ``vectors`` (m,)."""
    n = P.shape[0]
    for i in range(n):
        if not P[i, i] >= 0.0:
            return False
        if not all_finite(P[i]):
            return False
    return all_finite(vectors)


@kernel
def _pose_into(
    p: FloatArray, s: FloatArray, P: FloatArray, out: FloatArray, J: FloatArray
) -> None:
    """``out[0:43]``: position, quaternion and the floored (6, 6) map of ``P[:6, :6]``;
    ``J`` (3, 3) receives the orientation Jacobian."""
    quat = np.empty(4)
    _quat_jacobian(s, quat, J)
    M6 = np.empty((6, 6))
    _map_into(P, 6, J, M6)
    out[0:3] = p
    out[3:7] = quat
    _floored_block(M6, 0, out, 7)


@kernel
def filter_values(
    p: FloatArray, s: FloatArray, v: FloatArray, w: FloatArray, P: FloatArray,
    out: FloatArray,
) -> bool:
    """The 121 values of one filter epoch's messages into ``out`` (False: invalid epoch).

    Args:
        p, s, v, w: (3,) position (m), MRPs, sensor-frame velocity (m/s) and rate (rad/s).
        P: (12, 12) covariance of ``[p, σ, v, ω]``.
        out: (121,) output, the layout of ``builders.FILTER_VALUES``.
    """
    vec = np.empty(12)
    vec[0:3], vec[3:6], vec[6:9], vec[9:12] = p, s, v, w
    if not _valid(P, vec):
        return False
    J = np.empty((3, 3))
    pose = np.empty(43)  # also pose_cov's: the map of P[:6, :6] alone, as the builders make it
    _pose_into(p, s, P, pose, J)
    M = np.empty((12, 12))
    _map_into(P, 12, J, M)
    out[0:7] = pose[0:7]
    _floored_block(M, 0, out, 7)
    out[43:46] = v
    out[46:49] = w
    _floored_block(M, 6, out, 49)
    out[85:121] = pose[7:43]
    return True


@kernel
def pose_values(p: FloatArray, s: FloatArray, P: FloatArray, out: FloatArray) -> bool:
    """The 43 values of one ``PoseWithCovarianceStamped`` into ``out`` (False: invalid).

    Args:
        p, s: (3,) position (m) and MRPs.
        P: (6, 6) covariance of ``[p, σ]``.
        out: (43,) output, the layout of ``builders.POSE_VALUES``.
    """
    vec = np.empty(6)
    vec[0:3], vec[3:6] = p, s
    if not _valid(P, vec):
        return False
    _pose_into(p, s, P, out, np.empty((3, 3)))
    return True


# ------------------------------------------------------------------ record rendering
#: Topic index of each message :func:`frame_records` lays out (``outputs.OUTPUT_TOPICS``
#: order).
T_POSE, T_TWIST, T_ODOM, T_POSE_COV, T_GLSDC, T_DIAG = 0, 1, 2, 3, 4, 5


@kernel
def _put_head(out: NDArray[np.uint8], at: int, t_ns: int) -> int:
    """CDR encapsulation (little-endian) and ``header.stamp`` of ``t_ns``; the end."""
    sec = t_ns // 1_000_000_000
    nsec = t_ns - sec * 1_000_000_000
    out[at] = 0
    out[at + 1] = 1
    out[at + 2] = 0
    out[at + 3] = 0
    for b in range(4):
        out[at + 4 + b] = (sec >> (8 * b)) & 0xFF
        out[at + 8 + b] = (nsec >> (8 * b)) & 0xFF
    return at + 12


@kernel
def _put_bytes(out: NDArray[np.uint8], at: int, src: NDArray[np.uint8]) -> int:
    """``src`` at ``out[at:]``; the end."""
    n: int = src.shape[0]
    for b in range(n):
        out[at + b] = src[b]
    return at + n


@kernel
def _put_f8(out: NDArray[np.uint8], at: int, bits: NDArray[np.uint64], lo: int, hi: int) -> int:
    """The float64 values ``lo:hi`` (their bit patterns ``bits``), little-endian."""
    for i in range(lo, hi):
        v = bits[i]
        for b in range(8):
            out[at + b] = (v >> np.uint64(8 * b)) & np.uint64(0xFF)
        at += 8
    return at


@kernel
def _stamped(
    out: NDArray[np.uint8], at: int, t_ns: int, tail: NDArray[np.uint8],
    bits: NDArray[np.uint64], lo: int, hi: int,
) -> int:
    """A stamped message at ``out[at:]``: header, frame ids ``tail``, values ``lo:hi``."""
    return _put_f8(out, _put_bytes(out, _put_head(out, at, t_ns), tail), bits, lo, hi)


@kernel
def frame_records(
    rec_f: FloatArray,
    rec_i: NDArray[np.int64],
    t_ns: NDArray[np.int64],
    tails: tuple[NDArray[np.uint8], NDArray[np.uint8]],
    status: tuple[NDArray[np.uint8], NDArray[np.int64], NDArray[np.int64]],
    kv: KvArrays,
    head_room: int,
    out: NDArray[np.uint8],
    which: NDArray[np.int64],
    ends: NDArray[np.int64],
) -> int:
    """Every output message of K filter epochs' records, laid out for a bag writer.

    Per epoch, in publication order: ``pose``, ``twist``, ``odom``, ``pose_cov`` (the
    values of :func:`filter_values`), ``glsdc/pose`` when its GLSDC converged
    (:func:`pose_values`) and the ``/diagnostics`` array (stamp, the epoch's status head,
    then the key/value list of row ``e``, :func:`diagnostics_cdr.kv_epoch`). The bytes
    are those of ``outputs.render_epochs`` for the same epochs. Each message is preceded
    by ``head_room`` free bytes (a record head the writer fills).

    Args:
        rec_f, rec_i: (K, R_SIZE), (K, RI_SIZE) records (``block_kernels`` layouts).
        t_ns: (3, K) nanoseconds of each epoch's stamp (diagnostics), of its GLSDC pose
            and of its estimate.
        tails: the bytes after ``header.stamp`` up to the first value
            (``builders.frame_tails``) of the stamped poses and of the odometry.
        status: the status heads' bytes, their (S + 1,) offsets and each epoch's head.
        kv: the key/value lists (:func:`diagnostics_cdr.kv_arrays`).
        out: the output buffer; which, ends: (6K,) topic index (``T_*``) and end offset of
            each message written.

    Returns:
        The number of messages written, or ``-(e + 1)`` when epoch ``e`` cannot be
        rendered (values that are not finite, a negative variance): the caller renders
        the epochs another way, and the builders say what is wrong with it.
    """
    t_los, t_glsdc, t_est = t_ns[0], t_ns[1], t_ns[2]
    pose_tail, odom_tail = tails
    heads, head_offsets, status_id = status
    values = np.empty(121)
    bits = values.view(np.uint64)
    gvals = np.empty(43)
    gbits = gvals.view(np.uint64)
    scratch = np.empty(20, dtype=np.uint8)
    at = 0
    m = 0
    for e in range(rec_f.shape[0]):
        rf = rec_f[e]
        o = bk.R_OUT
        P = rf[bk.R_P_OUT:bk.R_P_OUT + 144].reshape((12, 12))
        if not filter_values(rf[o:o + 3], rf[o + 3:o + 6], rf[o + 6:o + 9], rf[o + 9:o + 12],
                             P, values):
            return -(e + 1)
        converged = rec_i[e, bk.RI_GLSDC] == bk.GLSDC_CONVERGED
        if converged:
            g = bk.R_POSE
            if not pose_values(rf[g:g + 3], rf[g + 3:g + 6],
                               rf[g + 6:g + 42].reshape((6, 6)), gvals):
                return -(e + 1)
        # pose: stamp, frame, position and orientation (values 0:7)
        at = _stamped(out, at + head_room, t_est[e], pose_tail, bits, 0, 7)
        which[m], ends[m] = T_POSE, at
        # twist: no header (values 43:49)
        at += head_room
        out[at], out[at + 1], out[at + 2], out[at + 3] = 0, 1, 0, 0
        at = _put_f8(out, at + 4, bits, 43, 49)
        which[m + 1], ends[m + 1] = T_TWIST, at
        # odom: stamp, frames, pose, covariance, twist, covariance (values 0:85)
        at = _stamped(out, at + head_room, t_est[e], odom_tail, bits, 0, 85)
        which[m + 2], ends[m + 2] = T_ODOM, at
        # pose_cov: stamp, frame, pose (0:7) and its own covariance (85:121)
        at = _stamped(out, at + head_room, t_est[e], pose_tail, bits, 0, 7)
        at = _put_f8(out, at, bits, 85, 121)
        which[m + 3], ends[m + 3] = T_POSE_COV, at
        m += 4
        if converged:
            at = _stamped(out, at + head_room, t_glsdc[e], pose_tail, gbits, 0, 43)
            which[m], ends[m] = T_GLSDC, at
            m += 1
        at += head_room
        at = _put_head(out, at, t_los[e])
        s = status_id[e]
        for b in range(head_offsets[s], head_offsets[s + 1]):
            out[at] = heads[b]
            at += 1
        at = kv_epoch(kv, e, out, at, scratch)
        which[m], ends[m] = T_DIAG, at
        m += 1
    return m


def warm_up() -> None:
    """Compile (or load from the cache) the kernels of this module once."""
    s = np.array([0.1, -0.2, 0.05])
    filter_values(np.zeros(3), s, np.zeros(3), np.zeros(3), np.eye(12), np.empty(121))
    pose_values(np.zeros(3), s, np.eye(6), np.empty(43))
