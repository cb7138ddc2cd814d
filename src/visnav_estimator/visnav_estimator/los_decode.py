"""One compiled call to decode a line-of-sight set from the bytes the driver publishes.

:func:`decode_los` returns what :func:`visnav_msgs_py.los.los_from_cdr` returns, equal
array for array: it parses the encoder's own layout (``visnav_msgs_py.los.los_to_cdr``:
little-endian CDR, one row of :data:`~visnav_msgs_py.los.POINT_STEP`-byte points, the
canonical field list) and checks the values in one kernel call, where the general decoder
makes a dozen numpy calls. Anything else, and every set the checks reject or that sits
within rounding of the unit-norm tolerance, goes to ``los_from_cdr``, which decodes it or
raises its error. ``estimator_node`` decodes each epoch with it: the decoding is on the
path from a line of sight to its pose, and after the node has idled between 100 Hz
epochs a dozen numpy calls cost several times what they cost back to back.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from visnav_msgs_py.los import (
    LOS_FIELDS,
    POINT_STEP,
    UNIT_TOLERANCE,
    LosSet,
    los_from_cdr,
    los_to_cdr,
)

from visnav_estimator._jit import kernel

__all__ = ["decode_los", "warm_up"]

FloatArray = NDArray[np.float64]
U8Array = NDArray[np.uint8]

#: Status of :func:`_parse`: decoded, or left to the general decoder.
_OK = 0
_GENERAL = 1


def _unit_square_bounds() -> tuple[float, float]:
    """Squared norms ``[lo, hi]`` whose root is within ``UNIT_TOLERANCE`` of 1, shrunk by
    64 ulp at both ends: a square outside goes to the general decoder, which decides it
    with its own summation order."""
    lo = (1.0 - UNIT_TOLERANCE) ** 2
    hi = (1.0 + UNIT_TOLERANCE) ** 2
    for _ in range(64):
        lo = math.nextafter(lo, 2.0)
        hi = math.nextafter(hi, 0.0)
    return lo, hi


_SQ_LO, _SQ_HI = _unit_square_bounds()


def _fields_block() -> U8Array:
    """The CDR bytes of the canonical field list, as the encoder writes them.

    Every alignment inside the block is 4 and it starts 4-aligned, so the same bytes
    follow ``width`` in every message of that layout: the body ends with the block, then
    ``is_bigendian`` (1 byte, 3 of padding), ``point_step``, ``row_step``, the data
    length (4 bytes each), the data and ``is_dense``.
    """
    nan = np.full(1, np.nan)
    one = LosSet(1_000_000_000, np.array([1], dtype=np.uint32), np.array([[1.0, 0.0, 0.0]]),
                 np.array([2e-3]), nan, nan, nan, np.zeros(1), "f")
    body = np.frombuffer(los_to_cdr(one), dtype=np.uint8)[4:]
    start = 24  # stamp (8), frame_id length (4) and "f\0" padded to 4, height, width
    end = body.shape[0] - (4 + 12 + POINT_STEP + 1)
    return body[start:end].copy()


_FIELDS = _fields_block()
assert len(LOS_FIELDS) == 9 and POINT_STEP == 68  # the offsets read below


@kernel
def _u32(b: U8Array, at: int) -> int:
    return int(b[at]) | (int(b[at + 1]) << 8) | (int(b[at + 2]) << 16) | (int(b[at + 3]) << 24)


@kernel
def _f64(b: U8Array, at: int) -> float:
    value: float = b[at : at + 8].view(np.float64)[0]
    return value


@kernel
def _parse(
    raw: U8Array, fields: U8Array, sq_lo: float, sq_hi: float
) -> tuple[int, np.int64, int, int, NDArray[np.uint32], FloatArray, FloatArray]:
    """Decode the encoder's layout from CDR bytes ``raw``.

    Returns:
        ``(status, stamp, frame_start, frame_end, ids (N,), vectors (N, 3), columns (5, N))``:
        the frame id is ``raw[frame_start:frame_end]`` (UTF-8), the columns are sigma,
        v_y, v_z, intensity and t_offset. ``status`` :data:`_GENERAL`: leave the bytes
        to the general decoder (the arrays are then empty).
    """
    empty_ids = np.empty(0, dtype=np.uint32)
    empty = (_GENERAL, np.int64(0), 0, 0, empty_ids, np.empty((0, 3)), np.empty((5, 0)))
    n_raw = raw.shape[0]
    if n_raw < 4 + 12 or raw[0] != 0 or raw[1] != 1:
        return empty
    b = raw[4:]
    size = n_raw - 4
    sec = _u32(b, 0)
    if sec >= 2**31:
        sec -= 2**32  # int32
    nanosec = _u32(b, 4)
    if sec < 0 or nanosec >= 1_000_000_000:
        return empty  # the general decoder says why
    length = _u32(b, 8)
    end = 12 + length
    if length == 0 or end > size or b[end - 1] != 0:
        return empty
    pos = end + (-end % 4)
    n_fields = fields.shape[0]
    if pos + 8 + n_fields + 16 > size:
        return empty
    height = _u32(b, pos)
    width = _u32(b, pos + 4)
    pos += 8
    for i in range(n_fields):
        if b[pos + i] != fields[i]:
            return empty
    pos += n_fields
    if b[pos] != 0:  # big-endian data
        return empty
    pos += 4
    point_step = _u32(b, pos)
    row_step = _u32(b, pos + 4)
    n_data = _u32(b, pos + 8)
    start = pos + 12
    tail = start + n_data + 1  # the data, then is_dense
    if tail > size or tail + 3 < size:
        return empty
    if width == 0 or height != 1 or point_step != 68 or row_step != width * 68:
        return empty
    if n_data != row_step:
        return empty
    ids = np.empty(width, dtype=np.uint32)
    vectors = np.empty((width, 3))
    columns = np.empty((5, width))
    for i in range(width):
        at = start + 68 * i
        x, y, z = _f64(b, at), _f64(b, at + 8), _f64(b, at + 16)
        sq = x * x + y * y + z * z
        if not (sq_lo <= sq <= sq_hi):  # also NaN: the general decoder decides
            return empty
        vectors[i, 0], vectors[i, 1], vectors[i, 2] = x, y, z
        for c in range(5):
            columns[c, i] = _f64(b, at + 24 + 8 * c)
        if not columns[0, i] >= 0.0 or not math.isfinite(columns[4, i]):
            return empty
        ids[i] = _u32(b, at + 64)
        for j in range(i):
            if ids[j] == ids[i]:
                return empty
    stamp = np.int64(sec) * np.int64(1_000_000_000) + np.int64(nanosec)
    return _OK, stamp, 4 + 12, 4 + end - 1, ids, vectors, columns


def decode_los(data: bytes, default_sigma: float | None = None) -> LosSet:
    """:func:`visnav_msgs_py.los.los_from_cdr` of ``data``, in one compiled call when the
    bytes have the encoder's layout (module docstring).

    Raises:
        LosFormatError: as ``los_from_cdr``.
    """
    if default_sigma is not None and not (default_sigma >= 0.0 and math.isfinite(default_sigma)):
        return los_from_cdr(data, default_sigma)  # which says why
    raw = np.frombuffer(data, dtype=np.uint8)
    status, stamp, f0, f1, ids, vectors, columns = _parse(raw, _FIELDS, _SQ_LO, _SQ_HI)
    if status != _OK:
        return los_from_cdr(data, default_sigma)
    try:
        frame_id = bytes(raw[f0:f1]).decode()
    except UnicodeDecodeError:
        return los_from_cdr(data, default_sigma)
    sigma, v_y, v_z, intensity, t_offset = columns
    return LosSet(int(stamp), ids, vectors, sigma, v_y, v_z, intensity, t_offset, frame_id)


def warm_up() -> None:
    """Compile (or load from the cache) the kernel once."""
    nan = np.full(2, np.nan)
    los = LosSet(1_500_000_000, np.array([3, 4], dtype=np.uint32),
                 np.array([[1.0, 0, 0], [0, 1.0, 0]]), np.full(2, 2e-3), nan, nan, nan,
                 np.zeros(2), "visnav_sensor")
    decode_los(los_to_cdr(los), 2e-3)
