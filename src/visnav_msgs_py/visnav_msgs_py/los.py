"""The ``los`` codec: line-of-sight sets as ``sensor_msgs/PointCloud2`` (SPEC §3).

One point per beacon measured in an epoch. The encoder writes the fields in this order,
little-endian, ``point_step`` 68 bytes, ``height`` 1, ``is_dense`` true:

==========  =========  ======  =====================================================
field       datatype   offset  meaning
==========  =========  ======  =====================================================
x, y, z     FLOAT64    0/8/16  unit line-of-sight vector ``b_i``, sensor frame (eq. 2.7)
sigma       FLOAT64    24      1-sigma angular noise of ``b_i``, rad (eq. 3.27)
v_y, v_z    FLOAT64    32/40   raw normalized PSD voltages (eq. 2.11), NaN when unknown
intensity   FLOAT64    48      received signal as a fraction of saturation, NaN when unknown
t_offset    FLOAT64    56      beacon sample time minus ``header.stamp``, s
beacon_id   UINT32     64      beacon identifier
==========  =========  ======  =====================================================

The decoder finds fields by name and offset as the message declares them, so clouds
with extra fields or another field order are read too. It accepts the typestore
dataclass of :mod:`rosbags` and the rclpy message alike (duck-typed: only attributes
``header``, ``height``, ``width``, ``fields``, ``is_bigendian``, ``point_step``,
``row_step`` and a bytes-like ``data`` are used).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Sequence
from fractions import Fraction
from functools import lru_cache
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from visnav_msgs_py.cdr import deserialize, serialize
from visnav_msgs_py.errors import LosFormatError
from visnav_msgs_py.types import POINTCLOUD2, msg_class

__all__ = [
    "LOS_DTYPE",
    "LOS_FIELDS",
    "POINT_STEP",
    "UNIT_TOLERANCE",
    "LosFormatError",
    "LosSet",
    "los_from_cdr",
    "los_from_cdr_many",
    "los_from_pointcloud",
    "los_to_cdr",
    "los_to_pointcloud",
]

#: ``sensor_msgs/PointField`` datatype codes used by the layout.
UINT32 = 6
FLOAT64 = 8

#: Field names in the order the encoder writes them (SPEC §3).
LOS_FIELDS: tuple[str, ...] = (
    "x",
    "y",
    "z",
    "sigma",
    "v_y",
    "v_z",
    "intensity",
    "t_offset",
    "beacon_id",
)

_DATATYPES: dict[str, int] = {name: FLOAT64 for name in LOS_FIELDS[:-1]} | {"beacon_id": UINT32}
_FORMATS: dict[int, str] = {FLOAT64: "<f8", UINT32: "<u4"}
_SIZES: dict[int, int] = {FLOAT64: 8, UINT32: 4}
_REQUIRED: frozenset[str] = frozenset(("x", "y", "z", "beacon_id"))

#: Bytes per point of the encoded layout.
POINT_STEP = 68

#: The structured dtype of one encoded point (little-endian, packed, 68 bytes).
LOS_DTYPE: np.dtype[np.void] = np.dtype(
    {
        "names": list(LOS_FIELDS),
        "formats": [_FORMATS[_DATATYPES[name]] for name in LOS_FIELDS],
        "offsets": [8 * i for i in range(len(LOS_FIELDS))],
        "itemsize": POINT_STEP,
    }
)

#: Largest accepted deviation of ``|b_i|`` from 1.
UNIT_TOLERANCE = 1e-6

FloatArray = npt.NDArray[np.float64]
IdArray = npt.NDArray[np.uint32]


class LosSet(NamedTuple):
    """The calibrated line-of-sight set of one measurement epoch.

    Attributes:
        stamp: ROS time of the epoch, integer nanoseconds (``sec * 10**9 + nanosec``),
            kept exact from the message to every output derived from it.
        beacon_ids: ``(N,)`` uint32 beacon identifiers, pairwise distinct.
        vectors: ``(N, 3)`` float64 unit line-of-sight vectors ``b_i``, sensor frame.
        sigma: ``(N,)`` float64 1-sigma angular noise of each vector, rad.
        v_y: ``(N,)`` float64 raw normalized PSD voltage along y, NaN when unknown.
        v_z: ``(N,)`` float64 raw normalized PSD voltage along z, NaN when unknown.
        intensity: ``(N,)`` float64 received signal / saturation, NaN when unknown.
        t_offset: ``(N,)`` float64 sample time of each beacon minus ``stamp``, s.
        frame_id: the sensor frame the vectors are expressed in.
    """

    stamp: int
    beacon_ids: IdArray
    vectors: FloatArray
    sigma: FloatArray
    v_y: FloatArray
    v_z: FloatArray
    intensity: FloatArray
    t_offset: FloatArray
    frame_id: str = "visnav_sensor"


class _Layout(NamedTuple):
    """The decoding plan of one field list: a structured dtype and which fields exist."""

    dtype: np.dtype[np.void]
    present: frozenset[str]


# --------------------------------------------------------------------------- checks


def _check_values(
    ids: npt.NDArray[Any],
    vectors: FloatArray,
    sigma: FloatArray,
    t_offset: FloatArray,
) -> None:
    """Raise :class:`LosFormatError` unless the per-beacon values are well formed.

    Args:
        ids: ``(N,)`` beacon identifiers.
        vectors: ``(N, 3)`` line-of-sight vectors, sensor frame.
        sigma: ``(N,)`` angular noise, rad.
        t_offset: ``(N,)`` sample time offsets, s.
    """
    if not np.isfinite(vectors).all():
        bad = int(np.flatnonzero(~np.isfinite(vectors).all(axis=1))[0])
        raise LosFormatError(
            f"line-of-sight vector of beacon {int(ids[bad])} is not finite: "
            f"{vectors[bad].tolist()!r}"
        )
    norms = np.sqrt(np.einsum("ij,ij->i", vectors, vectors))
    non_unit = np.abs(norms - 1.0) > UNIT_TOLERANCE
    if non_unit.any():
        bad = int(np.flatnonzero(non_unit)[0])
        raise LosFormatError(
            f"line-of-sight vector of beacon {int(ids[bad])} is not a unit vector: "
            f"|b| = {float(norms[bad])!r}"
        )
    if not (sigma >= 0.0).all():  # also catches NaN
        bad = int(np.flatnonzero(~(sigma >= 0.0))[0])
        raise LosFormatError(
            f"sigma of beacon {int(ids[bad])} must be non-negative, got {float(sigma[bad])!r}"
        )
    if not np.isfinite(t_offset).all():
        bad = int(np.flatnonzero(~np.isfinite(t_offset))[0])
        raise LosFormatError(
            f"t_offset of beacon {int(ids[bad])} is not finite: {float(t_offset[bad])!r}"
        )
    if ids.shape[0] > 1:
        ordered = np.sort(ids)
        same = ordered[1:] == ordered[:-1]
        if same.any():
            raise LosFormatError(f"duplicate beacon_id {int(ordered[1:][same][0])!r}")


def _unit_bounds(tolerance: float) -> tuple[float, float]:
    """Doubles ``ulo``, ``uhi``: ``ulo <= u <= uhi`` exactly when ``|sqrt(u) − 1| <= tolerance``.

    ``u`` is a squared norm and ``sqrt`` the correctly rounded square root (numpy's and
    :func:`math.sqrt` are). For a double ``n = sqrt(u)`` in ``[0.5, 2]`` the difference
    ``n − 1`` is exact (Sterbenz), so the unit test is the real interval
    ``[1 − tolerance, 1 + tolerance]`` for ``n``, i.e. the doubles ``lo..hi`` just inside
    it; every ``n`` outside ``[0.5, 2]`` fails it. As the rounded square root is
    monotone, the ``u`` whose root lies in ``lo..hi`` form the interval ``ulo..uhi``,
    found here by stepping from ``lo²`` and ``hi²`` one double at a time.
    """
    tol = Fraction(tolerance)
    hi = 1.0 + tolerance
    while Fraction(hi) - 1 > tol:
        hi = math.nextafter(hi, 0.0)
    while Fraction(math.nextafter(hi, 2.0)) - 1 <= tol:
        hi = math.nextafter(hi, 2.0)
    lo = 1.0 - tolerance
    while 1 - Fraction(lo) > tol:
        lo = math.nextafter(lo, 2.0)
    while 1 - Fraction(math.nextafter(lo, 0.0)) <= tol:
        lo = math.nextafter(lo, 0.0)
    uhi = hi * hi
    while math.sqrt(uhi) > hi:
        uhi = math.nextafter(uhi, 0.0)
    while math.sqrt(math.nextafter(uhi, 4.0)) <= hi:
        uhi = math.nextafter(uhi, 4.0)
    ulo = lo * lo
    while math.sqrt(ulo) < lo:
        ulo = math.nextafter(ulo, 4.0)
    while math.sqrt(math.nextafter(ulo, 0.0)) >= lo:
        ulo = math.nextafter(ulo, 0.0)
    return ulo, uhi


_UNIT_SQ_LO, _UNIT_SQ_HI = _unit_bounds(UNIT_TOLERANCE)
_min = np.minimum.reduce
_max = np.maximum.reduce


def _values_ok(
    ids: IdArray, vectors: FloatArray, sigma: FloatArray, t_offset: FloatArray
) -> bool:
    """Whether :func:`_check_values` passes, tested with a few whole-array reductions.

    The squared norms are the ones :func:`_check_values` takes the root of (the same
    ``einsum``) and are compared with :func:`_unit_bounds`, which is its unit test
    exactly. A NaN makes a minimum or maximum NaN and its comparison false, and a
    non-finite vector has no finite squared norm, so every set :func:`_check_values`
    rejects fails here and every other passes. ``ids`` has ``N >= 1`` entries.
    """
    squares = np.einsum("ij,ij->i", vectors, vectors)
    return bool(
        _min(squares) >= _UNIT_SQ_LO
        and _max(squares) <= _UNIT_SQ_HI
        and _min(sigma) >= 0.0
        and -math.inf < _min(t_offset)
        and _max(t_offset) < math.inf
        and len(set(ids.tolist())) == ids.shape[0]
    )


def _check_default_sigma(default_sigma: float | None) -> float | None:
    """Validate the fallback angular noise (rad); ``None`` means no fallback."""
    if default_sigma is None:
        return None
    value = float(default_sigma)
    if not value >= 0.0 or math.isinf(value):
        raise LosFormatError(f"default_sigma must be finite and non-negative, got {value!r}")
    return value


# --------------------------------------------------------------------------- encoder


def _as_float_column(name: str, values: Any, n: int) -> FloatArray:
    """Return ``values`` as a ``(n,)`` float64 array or raise naming the field."""
    array = np.asarray(values, dtype=np.float64)
    if array.shape != (n,):
        raise LosFormatError(f"{name} must have shape ({n},), got {array.shape!r}")
    return array


def _stamp_to_time(stamp: int) -> tuple[int, int]:
    """Split integer nanoseconds into ``(sec, nanosec)`` of ``builtin_interfaces/Time``."""
    if isinstance(stamp, bool) or not isinstance(stamp, int | np.integer):
        raise LosFormatError(f"stamp must be an integer of nanoseconds, got {stamp!r}")
    stamp = int(stamp)
    if stamp < 0:
        raise LosFormatError(f"stamp must be non-negative, got {stamp!r}")
    sec, nanosec = divmod(stamp, 1_000_000_000)
    if sec > 2**31 - 1:
        raise LosFormatError(f"stamp does not fit builtin_interfaces/Time, got {stamp!r}")
    return sec, nanosec


def _encode_points(los: LosSet) -> npt.NDArray[np.uint8]:
    """Validate ``los`` and return its points as ``(68 N,)`` little-endian bytes."""
    vectors = np.asarray(los.vectors, dtype=np.float64)
    if vectors.ndim != 2 or vectors.shape[1] != 3:
        raise LosFormatError(f"vectors must have shape (N, 3), got {vectors.shape!r}")
    n = vectors.shape[0]
    raw_ids = np.asarray(los.beacon_ids)
    if raw_ids.shape != (n,):
        raise LosFormatError(f"beacon_ids must have shape ({n},), got {raw_ids.shape!r}")
    if n and (
        not np.issubdtype(raw_ids.dtype, np.integer)
        or raw_ids.min() < 0
        or raw_ids.max() > np.iinfo(np.uint32).max
    ):
        raise LosFormatError(f"beacon_ids must be uint32 integers, got {raw_ids.tolist()!r}")
    ids = raw_ids.astype(np.uint32)
    sigma = _as_float_column("sigma", los.sigma, n)
    t_offset = _as_float_column("t_offset", los.t_offset, n)
    _check_values(ids, vectors, sigma, t_offset)
    points = np.empty(n, dtype=LOS_DTYPE)
    points["x"] = vectors[:, 0]
    points["y"] = vectors[:, 1]
    points["z"] = vectors[:, 2]
    points["sigma"] = sigma
    points["v_y"] = _as_float_column("v_y", los.v_y, n)
    points["v_z"] = _as_float_column("v_z", los.v_z, n)
    points["intensity"] = _as_float_column("intensity", los.intensity, n)
    points["t_offset"] = t_offset
    points["beacon_id"] = ids
    return points.view(np.uint8).reshape(-1)


def los_to_pointcloud(
    los: LosSet,
    factory: Callable[[Any, str], Any] | None = None,
) -> Any:
    """Encode a line-of-sight set as a ``sensor_msgs/msg/PointCloud2``.

    Args:
        los: the set to encode; ``vectors`` ``(N, 3)`` unit, sensor frame; every other
            array ``(N,)``; ``stamp`` integer nanoseconds, non-negative.
        factory: optional converter ``factory(msg, msgtype)`` applied to the typestore
            message, e.g. :func:`visnav_msgs_py.ros.to_rclpy` to get an rclpy message.

    Returns:
        The rosbags typestore ``PointCloud2`` dataclass, or ``factory``'s result.

    Raises:
        LosFormatError: a shape mismatch, a non-finite or non-unit vector, a negative or
            NaN sigma, a non-finite t_offset, duplicate or non-uint32 beacon ids, or a
            stamp that does not fit ``builtin_interfaces/Time``.
    """
    data = _encode_points(los)
    sec, nanosec = _stamp_to_time(los.stamp)
    n = data.shape[0] // POINT_STEP
    point_field = msg_class("sensor_msgs/msg/PointField")
    msg = msg_class(POINTCLOUD2)(
        header=msg_class("std_msgs/msg/Header")(
            stamp=msg_class("builtin_interfaces/msg/Time")(sec=sec, nanosec=nanosec),
            frame_id=str(los.frame_id),
        ),
        height=1,
        width=n,
        fields=[
            point_field(name=name, offset=8 * i, datatype=_DATATYPES[name], count=1)
            for i, name in enumerate(LOS_FIELDS)
        ],
        is_bigendian=False,
        point_step=POINT_STEP,
        row_step=POINT_STEP * n,
        data=data,
        is_dense=True,
    )
    return msg if factory is None else factory(msg, POINTCLOUD2)


def los_to_cdr(los: LosSet) -> bytes:
    """Encode a line-of-sight set as CDR bytes of ``sensor_msgs/msg/PointCloud2``.

    Args:
        los: the set to encode (see :func:`los_to_pointcloud`).

    Returns:
        Little-endian CDR bytes, as rosbag2 stores and DDS carries them.

    Raises:
        LosFormatError: as :func:`los_to_pointcloud`.
    """
    return serialize(los_to_pointcloud(los), POINTCLOUD2)


# --------------------------------------------------------------------------- decoder


@lru_cache(maxsize=64)
def _layout(fields: tuple[tuple[str, int, int, int], ...], point_step: int) -> _Layout:
    """Build the decoding dtype of a field list ``(name, offset, datatype, count)``.

    Raises:
        LosFormatError: a required field is missing, a layout field is declared twice,
            has the wrong datatype or count, or extends beyond ``point_step``.
    """
    seen: dict[str, tuple[int, int, int]] = {}
    for name, offset, datatype, count in fields:
        if name not in _DATATYPES:
            continue
        if name in seen:
            raise LosFormatError(f"field {name!r} is declared more than once")
        seen[name] = (offset, datatype, count)
    missing = sorted(_REQUIRED - seen.keys(), key=LOS_FIELDS.index)
    if missing:
        raise LosFormatError(f"PointCloud2 lacks required field(s) {missing!r}")
    names: list[str] = []
    formats: list[str] = []
    offsets: list[int] = []
    for name, (offset, datatype, count) in seen.items():
        expected = _DATATYPES[name]
        if datatype != expected:
            raise LosFormatError(
                f"field {name!r} has datatype {datatype!r}, expected {expected!r}"
            )
        if count != 1:
            raise LosFormatError(f"field {name!r} has count {count!r}, expected 1")
        end = offset + _SIZES[datatype]
        if offset < 0 or end > point_step:
            raise LosFormatError(
                f"field {name!r} at offset {offset!r} extends beyond point_step {point_step!r}"
            )
        names.append(name)
        formats.append(_FORMATS[datatype])
        offsets.append(offset)
    try:
        dtype = np.dtype(
            {"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step}
        )
    except (ValueError, TypeError, OverflowError) as err:
        # e.g. a corrupted point_step beyond what numpy can lay out (>= 2**31)
        raise LosFormatError(f"point_step {point_step!r} cannot hold the fields: {err}") from err
    return _Layout(dtype, frozenset(names))


def _field_key(fields: Sequence[Any]) -> tuple[tuple[str, int, int, int], ...]:
    """Return the hashable ``(name, offset, datatype, count)`` list of message fields."""
    return tuple(
        (str(f.name), int(f.offset), int(f.datatype), int(f.count)) for f in fields
    )


def los_from_pointcloud(msg: Any, default_sigma: float | None = None) -> LosSet:
    """Decode a ``sensor_msgs/PointCloud2`` into a line-of-sight set.

    Args:
        msg: a rosbags typestore or rclpy ``PointCloud2`` (duck-typed).
        default_sigma: angular noise, rad, used for every beacon when the cloud has no
            ``sigma`` field; ``None`` makes such a cloud an error.

    Returns:
        The decoded set; arrays are fresh native-endian copies independent of ``msg``.
        Missing ``t_offset`` reads as 0; missing ``v_y``, ``v_z``, ``intensity`` as NaN.

    Raises:
        LosFormatError: a missing ``x``/``y``/``z``/``beacon_id`` (or ``sigma`` without a
            ``default_sigma``), a wrong datatype or count, a big-endian cloud, a
            ``height``/``width``/``point_step``/``row_step``/data length mismatch, a field
            beyond ``point_step``, a non-finite or non-unit vector, a negative or NaN
            sigma, or duplicate beacon ids.
    """
    try:
        height = int(msg.height)
        width = int(msg.width)
        point_step = int(msg.point_step)
        row_step = int(msg.row_step)
        big_endian = bool(msg.is_bigendian)
        key = _field_key(msg.fields)
        header = msg.header
        sec = int(header.stamp.sec)
        nanosec = int(header.stamp.nanosec)
        frame_id = str(header.frame_id)
        raw = msg.data
    except (AttributeError, TypeError, ValueError) as err:
        raise LosFormatError(f"not a PointCloud2 message: {type(msg).__name__!r}") from err
    if sec < 0 or not 0 <= nanosec < 1_000_000_000:
        raise LosFormatError(f"header.stamp out of range: sec={sec!r}, nanosec={nanosec!r}")
    stamp = sec * 1_000_000_000 + nanosec
    return _decode_cloud(
        _Cloud(height, width, point_step, row_step, big_endian, key, stamp, frame_id, raw),
        default_sigma,
    )


class _Cloud(NamedTuple):
    """The PointCloud2 attributes the decoder reads, already converted."""

    height: int
    width: int
    point_step: int
    row_step: int
    big_endian: bool
    key: tuple[tuple[str, int, int, int], ...]
    stamp: int
    frame_id: str
    raw: Any


def _decode_cloud(cloud: _Cloud, default_sigma: float | None) -> LosSet:
    """Validate a cloud's layout and values and return its line-of-sight set.

    Raises:
        LosFormatError: as :func:`los_from_pointcloud`.
    """
    height, width, point_step, row_step, big_endian, key, stamp, frame_id, raw = cloud
    if big_endian:
        raise LosFormatError("big-endian PointCloud2 (is_bigendian=True) is not supported")
    if width < 0 or height < 0:
        raise LosFormatError(f"negative cloud size: height {height!r}, width {width!r}")
    if width > 0 and height != 1:
        raise LosFormatError(f"height must be 1 for an unordered cloud, got {height!r}")
    rows = 1 if width > 0 else height
    if (
        key == _CANONICAL_KEY
        and point_step == POINT_STEP
        and row_step == width * POINT_STEP
        and width > 0
        and raw.__class__ is memoryview
        and raw.nbytes == row_step
    ):
        fast = _decode_canonical(raw, width, stamp, frame_id)
        if fast is not None:
            _check_default_sigma(default_sigma)
            return fast
    layout = _layout(key, point_step)
    if row_step != width * point_step:
        raise LosFormatError(
            f"row_step {row_step!r} != width {width!r} * point_step {point_step!r}"
        )
    try:
        buffer = np.frombuffer(raw, dtype=np.uint8)
    except (TypeError, ValueError) as err:
        raise LosFormatError(f"data is not bytes-like: {type(raw).__name__!r}") from err
    if buffer.shape[0] != row_step * rows:
        raise LosFormatError(
            f"data length {buffer.shape[0]!r} != row_step {row_step!r} * height {rows!r}"
        )
    default = _check_default_sigma(default_sigma)
    if "sigma" not in layout.present and default is None:
        raise LosFormatError("PointCloud2 lacks field 'sigma' and no default_sigma is given")
    points = np.frombuffer(buffer, dtype=layout.dtype, count=width)
    ids: IdArray = points["beacon_id"].astype(np.uint32)
    vectors: FloatArray = np.empty((width, 3), dtype=np.float64)
    vectors[:, 0] = points["x"]
    vectors[:, 1] = points["y"]
    vectors[:, 2] = points["z"]
    present = layout.present
    sigma: FloatArray = (
        points["sigma"].astype(np.float64)
        if "sigma" in present
        else np.full(width, default, dtype=np.float64)
    )
    t_offset: FloatArray = (
        points["t_offset"].astype(np.float64)
        if "t_offset" in present
        else np.zeros(width, dtype=np.float64)
    )
    _check_values(ids, vectors, sigma, t_offset)
    nan = np.full(width, np.nan, dtype=np.float64)
    return LosSet(
        stamp=stamp,
        beacon_ids=ids,
        vectors=vectors,
        sigma=sigma,
        v_y=points["v_y"].astype(np.float64) if "v_y" in present else nan,
        v_z=points["v_z"].astype(np.float64) if "v_z" in present else nan.copy(),
        intensity=(
            points["intensity"].astype(np.float64) if "intensity" in present else nan.copy()
        ),
        t_offset=t_offset,
        frame_id=frame_id,
    )


#: The field list the encoder writes, as :func:`_field_key` reads it.
_CANONICAL_KEY: tuple[tuple[str, int, int, int], ...] = tuple(
    (name, 8 * i, _DATATYPES[name], 1) for i, name in enumerate(LOS_FIELDS)
)

_F8: np.dtype[np.float64] = np.dtype("<f8")
_U4: np.dtype[np.uint32] = np.dtype("<u4")


def _decode_canonical(raw: Any, width: int, stamp: int, frame_id: str) -> LosSet | None:
    """Decode ``width >= 1`` points of the encoder's own layout by three strided copies.

    ``raw`` holds exactly ``68 width`` bytes. The vectors are one ``(N, 3)`` copy, the
    five other float columns one ``(5, N)`` copy whose rows are the returned arrays
    (each contiguous), the ids one copy. Returns ``None`` when a value fails
    :func:`_values_ok`; the general decoder then reports it.
    """
    vectors: FloatArray = np.ndarray((width, 3), _F8, raw, 0, (POINT_STEP, 8)).copy()
    columns: FloatArray = np.ndarray((5, width), _F8, raw, 24, (8, POINT_STEP)).copy()
    ids: IdArray = np.ndarray((width,), _U4, raw, 64, (POINT_STEP,)).copy()
    sigma, v_y, v_z, intensity, t_offset = columns
    if not _values_ok(ids, vectors, sigma, t_offset):
        return None
    return LosSet(stamp, ids, vectors, sigma, v_y, v_z, intensity, t_offset, frame_id)


def los_from_cdr(
    data: bytes | bytearray | memoryview, default_sigma: float | None = None
) -> LosSet:
    """Decode CDR bytes of a ``sensor_msgs/msg/PointCloud2`` into a line-of-sight set.

    Args:
        data: little-endian CDR bytes (a bag record or a raw DDS sample).
        default_sigma: fallback angular noise, rad (see :func:`los_from_pointcloud`).

    Returns:
        The decoded set.

    Raises:
        LosFormatError: the bytes are not a PointCloud2, or the cloud is malformed.
    """
    try:
        cloud = _parse_cdr(data)
    except _NotFastPathError:
        pass
    else:
        return _decode_cloud(cloud, default_sigma)
    try:
        msg = deserialize(data, POINTCLOUD2)
    except Exception as err:  # rosbags raises assorted errors on short or garbled bytes
        raise LosFormatError(
            f"CDR bytes ({len(data)!r} bytes) are not a PointCloud2: {err}"
        ) from err
    return los_from_pointcloud(msg, default_sigma)


def los_from_cdr_many(
    datas: Sequence[bytes | bytearray | memoryview], default_sigma: float | None = None
) -> list[LosSet | LosFormatError]:
    """:func:`los_from_cdr` of many messages, the clouds of the encoder's layout together.

    The points of every such cloud are copied out by three strided copies over all of
    them and checked by per-cloud reductions (``reduceat``) of the same values
    :func:`los_from_cdr` checks; each set's arrays are contiguous slices of those
    copies, apart from the other sets'. Any other message, and any cloud that fails a
    check, goes through :func:`los_from_cdr` on its own.

    Args:
        datas: CDR bytes of ``sensor_msgs/msg/PointCloud2`` messages.
        default_sigma: fallback angular noise, rad (see :func:`los_from_pointcloud`).

    Returns:
        For each message its set, or the :class:`LosFormatError` that
        :func:`los_from_cdr` raises for it.
    """
    results: list[LosSet | LosFormatError | None] = [None] * len(datas)
    batch: list[tuple[int, _Cloud]] = []
    try:
        _check_default_sigma(default_sigma)
        batch_ok = True
    except LosFormatError:
        batch_ok = False
    for i, data in enumerate(datas):
        if not batch_ok:
            break
        try:
            cloud = _parse_cdr(data)
        except _NotFastPathError:
            continue
        if (
            not cloud.big_endian
            and cloud.height == 1
            and cloud.width > 0
            and cloud.key == _CANONICAL_KEY
            and cloud.point_step == POINT_STEP
            and cloud.row_step == cloud.width * POINT_STEP
            and cloud.raw.nbytes == cloud.row_step
        ):
            batch.append((i, cloud))
    if batch:
        widths = [cloud.width for _, cloud in batch]
        starts = np.cumsum([0, *widths[:-1]])
        raw = b"".join([cloud.raw for _, cloud in batch])
        total = len(raw) // POINT_STEP
        vectors: FloatArray = np.ndarray((total, 3), _F8, raw, 0, (POINT_STEP, 8)).copy()
        columns: FloatArray = np.ndarray((5, total), _F8, raw, 24, (8, POINT_STEP)).copy()
        ids: IdArray = np.ndarray((total,), _U4, raw, 64, (POINT_STEP,)).copy()
        squares = np.einsum("ij,ij->i", vectors, vectors)
        ok = (
            (np.minimum.reduceat(squares, starts) >= _UNIT_SQ_LO)
            & (np.maximum.reduceat(squares, starts) <= _UNIT_SQ_HI)
            & (np.minimum.reduceat(columns[0], starts) >= 0.0)
            & (np.minimum.reduceat(columns[4], starts) > -np.inf)
            & (np.maximum.reduceat(columns[4], starts) < np.inf)
        )
        owner = np.repeat(np.arange(len(batch), dtype=np.uint64), widths)
        keys = np.sort((owner << np.uint64(32)) | ids.astype(np.uint64))
        repeated = keys[1:][keys[1:] == keys[:-1]] >> np.uint64(32)
        ok[repeated.astype(np.int64)] = False
        sigma, v_y, v_z, intensity, t_offset = columns
        for k, ((i, cloud), start, good) in enumerate(
            zip(batch, starts.tolist(), ok.tolist(), strict=True)
        ):
            if not good:
                continue
            end = start + widths[k]
            results[i] = LosSet(
                cloud.stamp, ids[start:end], vectors[start:end], sigma[start:end],
                v_y[start:end], v_z[start:end], intensity[start:end], t_offset[start:end],
                cloud.frame_id,
            )
    out: list[LosSet | LosFormatError] = []
    for data, result in zip(datas, results, strict=True):
        if result is None:
            try:
                result = los_from_cdr(data, default_sigma)
            except LosFormatError as err:
                result = err
        out.append(result)
    return out


# --------------------------------------------------------------------------- CDR fast path
#
# The live estimator decodes one cloud per epoch. The generic deserializer builds a
# typestore dataclass per PointField; this parser reads the few values the decoder needs
# straight from little-endian CDR bytes. It takes only input it reads exactly as
# rosbags does (little-endian encapsulation, NUL-terminated UTF-8 strings, nothing left
# over but up to 3 bytes of padding); anything else goes through ``deserialize``, so
# every error is reported as before.

_U32 = struct.Struct("<I")
_TIME = struct.Struct("<iI")
_HEIGHT_WIDTH = struct.Struct("<II")
_FIELD_TAIL = struct.Struct("<IBxxxI")  # offset, datatype, (pad to 4), count
_STEPS = struct.Struct("<II")


class _NotFastPathError(Exception):
    """Internal: these bytes are left to the generic deserializer."""


def _align4(pos: int) -> int:
    return pos + (-pos % 4)


def _cdr_str(buf: bytes, pos: int) -> tuple[str, int]:
    """String at body offset ``pos`` (4-aligned); returns (text, end offset)."""
    (length,) = _U32.unpack_from(buf, pos)
    end = pos + 4 + length
    if length == 0 or end > len(buf) or buf[end - 1] != 0:
        raise _NotFastPathError
    try:
        text = buf[pos + 4 : end - 1].decode()
    except UnicodeDecodeError as err:
        raise _NotFastPathError from err
    return text, end


#: Field lists seen recently: their CDR bytes (from the sequence length on) → the list.
#: A publisher sends the same list every epoch, so it is parsed once.
_FIELD_BLOCKS: dict[bytes, tuple[tuple[str, int, int, int], ...]] = {}
_FIELD_BLOCKS_MAX = 8


def _field_block(buf: bytes, pos: int) -> tuple[tuple[tuple[str, int, int, int], ...], int]:
    """The ``fields`` sequence at 4-aligned body offset ``pos``; returns (list, end).

    Every alignment inside the block is 4, so its bytes alone determine the list.
    """
    for block, known in _FIELD_BLOCKS.items():
        if buf.startswith(block, pos):
            return known, pos + len(block)
    start = pos
    (n_fields,) = _U32.unpack_from(buf, pos)
    pos += 4
    if n_fields > len(buf):
        raise _NotFastPathError
    fields: list[tuple[str, int, int, int]] = []
    for _ in range(n_fields):  # the cloud's field list, not beacons
        name, pos = _cdr_str(buf, pos)
        pos = _align4(pos)
        offset, datatype, count = _FIELD_TAIL.unpack_from(buf, pos)
        pos += _FIELD_TAIL.size
        fields.append((name, offset, datatype, count))
    known = tuple(fields)
    if len(_FIELD_BLOCKS) >= _FIELD_BLOCKS_MAX:
        _FIELD_BLOCKS.pop(next(iter(_FIELD_BLOCKS)))
    _FIELD_BLOCKS[buf[start:pos]] = known
    return known, pos


def _parse_cdr(data: bytes | bytearray | memoryview) -> _Cloud:
    """Read the decoder's PointCloud2 attributes from little-endian CDR bytes.

    CDR aligns relative to the body, which starts after the 4-byte encapsulation header;
    positions below are body offsets and read ``raw`` at ``4 + pos``.

    Raises:
        _NotFastPathError: not plain little-endian CDR of a PointCloud2 read exactly.
    """
    raw = data if data.__class__ is bytes else bytes(data)
    if len(raw) < 4 or raw[0] != 0 or raw[1] != 1:
        raise _NotFastPathError
    buf = raw[4:]
    try:
        sec, nanosec = _TIME.unpack_from(buf, 0)
        frame_id, pos = _cdr_str(buf, 8)
        pos = _align4(pos)
        height, width = _HEIGHT_WIDTH.unpack_from(buf, pos)
        pos += 8
        fields, pos = _field_block(buf, pos)
        big_endian = buf[pos] != 0
        pos = _align4(pos + 1)
        point_step, row_step = _STEPS.unpack_from(buf, pos)
        (n_data,) = _U32.unpack_from(buf, pos + 8)
        start = pos + 12
        pos = start + n_data + 1  # data, then is_dense
        if pos > len(buf):
            raise _NotFastPathError
    except (struct.error, IndexError) as err:
        raise _NotFastPathError from err
    if pos + 3 < len(buf) or sec < 0 or nanosec >= 1_000_000_000:
        raise _NotFastPathError
    return _Cloud(
        height, width, point_step, row_step, big_endian, fields,
        sec * 1_000_000_000 + nanosec, frame_id, memoryview(buf)[start : start + n_data],
    )
