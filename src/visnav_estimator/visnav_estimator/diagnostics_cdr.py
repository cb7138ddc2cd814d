"""The key/value lists of many ``DiagnosticStatus`` records as CDR, compiled.

A ``diagnostic_msgs/msg/KeyValue`` list is a sequence of CDR strings, key then value,
each a ``uint32`` length (bytes + 1), the UTF-8 bytes, a NUL, and padding to the next
4-byte boundary (every string starts 4-aligned; the list starts 4-aligned after its
``uint32`` count). The estimator's list has the same keys, each holding the same kind
of value, every epoch, so :func:`kv_blocks` takes the keys once and, per epoch, a row of
floats, a row of ints and a row of string ids, and writes every epoch's list with one
kernel call: floats as Python's ``repr`` (:mod:`visnav_estimator.reprs`), ints as
``str``, strings as given. The last value is not padded (the list ends the message).
The bytes are those of :func:`visnav_msgs_py.builders.diagnostic_array` serialized.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from visnav_estimator._jit import kernel
from visnav_estimator.reprs import MAX_REPR_LENGTH, _write_repr

__all__ = [
    "FLOAT", "INT", "STRING", "KvArrays", "KvLayout", "kv_arrays", "kv_blocks", "kv_epoch",
    "kv_layout", "warm_up",
]

#: Value kinds of a key.
FLOAT, INT, STRING = 0, 1, 2


class KvLayout(NamedTuple):
    """The keys of a key/value list and which column of its kind each value comes from.

    Attributes:
        keys: encoded key strings, each with its CDR length, NUL and padding to 4.
        key_offsets: ``(n + 1,)`` offsets of each key in ``keys``.
        kinds: ``(n,)`` :data:`FLOAT`, :data:`INT` or :data:`STRING` per key.
        columns: ``(n,)`` column of the key's value in the float, int or string-id rows.
    """

    keys: npt.NDArray[np.uint8]
    key_offsets: npt.NDArray[np.int64]
    kinds: npt.NDArray[np.int64]
    columns: npt.NDArray[np.int64]


@lru_cache(maxsize=16)
def kv_layout(keys: tuple[str, ...], kinds: tuple[int, ...]) -> KvLayout:
    """The :class:`KvLayout` of ``keys`` holding values of ``kinds`` (cached).

    Raises:
        ValueError: no keys, an empty key, a length mismatch or an unknown kind.
    """
    if not keys or len(keys) != len(kinds):
        raise ValueError(f"{len(keys)} keys for {len(kinds)} kinds; at least one of each")
    blob = bytearray()
    offsets = [0]
    for key in keys:
        if not isinstance(key, str) or not key:
            raise ValueError(f"a key must be a non-empty string, got {key!r}")
        raw = key.encode()
        blob += (len(raw) + 1).to_bytes(4, "little") + raw + b"\x00"
        blob += b"\x00" * (-len(blob) % 4)
        offsets.append(len(blob))
    counts = {FLOAT: 0, INT: 0, STRING: 0}
    columns = []
    for kind in kinds:
        if kind not in counts:
            raise ValueError(f"unknown value kind {kind!r}")
        columns.append(counts[kind])
        counts[kind] += 1
    return KvLayout(
        np.frombuffer(bytes(blob), dtype=np.uint8),
        np.array(offsets, dtype=np.int64),
        np.array(kinds, dtype=np.int64),
        np.array(columns, dtype=np.int64),
    )


@kernel
def _write_int(value: int, out: npt.NDArray[np.uint8], at: int) -> int:
    """Write ``str(value)`` at ``out[at:]``; returns the end offset."""
    if value < 0:
        out[at] = 45  # -
        at += 1
        value = -value
    digits = 1
    scale = 1
    while value // scale >= 10:
        scale *= 10
        digits += 1
    for _ in range(digits):
        out[at] = 48 + (value // scale) % 10
        at += 1
        scale //= 10
    return at


#: The key/value lists' arrays as the kernels take them: ``keys``, ``key_offsets``,
#: ``kinds``, ``columns`` (the :class:`KvLayout`), ``floats`` and their bit patterns
#: ``float_bits``, ``ints``, the string bytes ``strings`` with their ``string_offsets``,
#: and ``string_ids`` (:func:`kv_arrays`).
KvArrays = tuple[
    npt.NDArray[np.uint8], npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.int64],
    npt.NDArray[np.float64], npt.NDArray[np.uint64], npt.NDArray[np.int64], npt.NDArray[np.uint8],
    npt.NDArray[np.int64], npt.NDArray[np.int64],
]


@kernel
def kv_epoch(
    kv: KvArrays, e: int, out: npt.NDArray[np.uint8], at: int, scratch: npt.NDArray[np.uint8]
) -> int:
    """Write row ``e``'s key/value list at ``out[at:]`` (``scratch``: 20 bytes); returns
    its end offset. The padding is relative to ``at``, which must be 4-aligned in the
    message."""
    (keys, key_offsets, kinds, columns, floats, float_bits, ints, strings, string_offsets,
     string_ids) = kv
    n_keys = kinds.shape[0]
    start = at
    for j in range(n_keys):
        for b in range(key_offsets[j], key_offsets[j + 1]):
            out[at] = keys[b]
            at += 1
        text = at + 4
        kind = kinds[j]
        col = columns[j]
        if kind == 0:
            end = _write_repr(floats[e, col], float_bits[e, col], out, text, scratch)
        elif kind == 1:
            end = _write_int(ints[e, col], out, text)
        else:
            sid = string_ids[e, col]
            end = text
            for b in range(string_offsets[sid], string_offsets[sid + 1]):
                out[end] = strings[b]
                end += 1
        size = end - text + 1
        out[at] = size & 0xFF
        out[at + 1] = (size >> 8) & 0xFF
        out[at + 2] = (size >> 16) & 0xFF
        out[at + 3] = (size >> 24) & 0xFF
        out[end] = 0
        at = end + 1
        if j < n_keys - 1:
            while (at - start) % 4:
                out[at] = 0
                at += 1
    return at


@kernel
def _kv_blocks(kv: KvArrays, out: npt.NDArray[np.uint8], ends: npt.NDArray[np.int64]) -> None:
    scratch = np.empty(20, dtype=np.uint8)
    at = 0
    for e in range(ends.shape[0]):
        at = kv_epoch(kv, e, out, at, scratch)
        ends[e] = at


def kv_arrays(
    layout: KvLayout,
    floats: npt.NDArray[np.float64],
    ints: npt.NDArray[np.int64],
    string_ids: npt.NDArray[np.int64],
    strings: Sequence[bytes],
) -> tuple[KvArrays, int]:
    """The kernels' arrays of the key/value lists of K rows, and the most bytes a row's
    list can take (:func:`kv_blocks` describes the arguments).

    Raises:
        ValueError: arrays of the wrong shape or a string id out of range.
    """
    count = floats.shape[0]
    n_kind = [int((layout.kinds == kind).sum()) for kind in (FLOAT, INT, STRING)]
    for name, arr, width in (("floats", floats, n_kind[0]), ("ints", ints, n_kind[1]),
                             ("string_ids", string_ids, n_kind[2])):
        if arr.shape != (count, width):
            raise ValueError(f"{name} must have shape ({count}, {width}), got {arr.shape!r}")
    if string_ids.size and not 0 <= int(string_ids.min()) <= int(string_ids.max()) < len(strings):
        raise ValueError(f"string ids must be within 0..{len(strings) - 1}")
    offsets = np.zeros(len(strings) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([len(s) for s in strings])
    blob = np.frombuffer(b"".join(strings) or b"\x00", dtype=np.uint8)
    longest = max((len(s) for s in strings), default=0)
    per_row = (
        int(layout.key_offsets[-1])
        + n_kind[0] * (MAX_REPR_LENGTH + 8)
        + n_kind[1] * (20 + 8)
        + n_kind[2] * (longest + 8)
    )
    f = np.ascontiguousarray(floats, dtype=np.float64)
    kv = (
        layout.keys, layout.key_offsets, layout.kinds, layout.columns, f, f.view(np.uint64),
        np.ascontiguousarray(ints, dtype=np.int64), blob, offsets,
        np.ascontiguousarray(string_ids, dtype=np.int64),
    )
    return kv, per_row


def kv_blocks(
    layout: KvLayout,
    floats: npt.NDArray[np.float64],
    ints: npt.NDArray[np.int64],
    string_ids: npt.NDArray[np.int64],
    strings: Sequence[bytes],
) -> list[bytes]:
    """Each epoch's key/value list as CDR bytes (from the list's first key on).

    Args:
        layout: the keys and value kinds (:func:`kv_layout`).
        floats: ``(K, n_float)`` float values, any value (non-finite ones read ``inf``,
            ``-inf``, ``nan`` as ``repr`` writes them).
        ints: ``(K, n_int)`` int64 values.
        string_ids: ``(K, n_string)`` indexes into ``strings``.
        strings: the UTF-8 bytes of every string value.

    Returns:
        ``K`` byte strings; a value's text is what ``str`` (``repr`` for floats) gives.

    Raises:
        ValueError: arrays of the wrong shape or a string id out of range.
    """
    kv, per_row = kv_arrays(layout, floats, ints, string_ids, strings)
    count = floats.shape[0]
    if count == 0:
        return []
    out = np.empty(count * per_row, dtype=np.uint8)
    ends = np.empty(count, dtype=np.int64)
    _kv_blocks(kv, out, ends)
    bounds = [0, *ends.tolist()]
    raw = out[: bounds[-1]].tobytes()
    return [raw[bounds[i] : bounds[i + 1]] for i in range(count)]


def warm_up() -> None:
    """Compile (or load from the cache) the kernels with a call on a small list."""
    layout = kv_layout(("f", "i", "s"), (FLOAT, INT, STRING))
    kv_blocks(
        layout,
        np.array([[1.5], [np.inf]]),
        np.array([[-12], [0]], dtype=np.int64),
        np.array([[0], [1]], dtype=np.int64),
        [b"ok", b""],
    )
