"""Tests of the ``los`` codec: hand-written bytes, round trips, every malformed cloud."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
from visnav_msgs_py.cdr import serialize
from visnav_msgs_py.errors import LosFormatError
from visnav_msgs_py.los import (
    LOS_DTYPE,
    LOS_FIELDS,
    POINT_STEP,
    UNIT_TOLERANCE,
    LosSet,
    los_from_cdr,
    los_from_pointcloud,
    los_to_cdr,
    los_to_pointcloud,
)
from visnav_msgs_py.types import POINTCLOUD2, msg_class

PointField = msg_class("sensor_msgs/msg/PointField")


def _one_point() -> LosSet:
    return LosSet(
        stamp=12_500_000_000,
        beacon_ids=np.array([7], dtype=np.uint32),
        vectors=np.array([[1.0, 0.0, 0.0]]),
        sigma=np.array([0.0625]),
        v_y=np.array([0.25]),
        v_z=np.array([-0.5]),
        intensity=np.array([0.75]),
        t_offset=np.array([0.125]),
    )


def _two_points() -> LosSet:
    return LosSet(
        stamp=3_000_000_001,
        beacon_ids=np.array([7, 0x01020304], dtype=np.uint32),
        vectors=np.array([[1.0, 0.0, 0.0], [0.6, 0.0, -0.8]]),
        sigma=np.array([0.0625, 0.0625]),
        v_y=np.array([0.25, np.nan]),
        v_z=np.array([-0.5, np.nan]),
        intensity=np.array([0.75, np.nan]),
        t_offset=np.array([0.125, 0.25]),
        frame_id="cam",
    )


def _random_set(rng: np.random.Generator, n: int) -> LosSet:
    vectors = rng.normal(size=(n, 3))
    vectors /= np.linalg.norm(vectors, axis=1, keepdims=True)
    v_y = rng.uniform(-1.0, 1.0, n)
    v_y[rng.random(n) < 0.3] = np.nan
    return LosSet(
        stamp=int(rng.integers(0, 2 * 10**18)),
        beacon_ids=rng.permutation(1000)[:n].astype(np.uint32),
        vectors=vectors,
        sigma=rng.uniform(1e-4, 1e-2, n),
        v_y=v_y,
        v_z=rng.uniform(-1.0, 1.0, n),
        intensity=rng.uniform(0.0, 1.0, n),
        t_offset=rng.uniform(0.0, 0.01, n),
        frame_id="visnav_sensor",
    )


def _assert_same(a: LosSet, b: LosSet) -> None:
    assert a.stamp == b.stamp and a.stamp.__class__ is int
    assert a.frame_id == b.frame_id
    np.testing.assert_array_equal(a.beacon_ids, b.beacon_ids)
    for name in ("vectors", "sigma", "v_y", "v_z", "intensity", "t_offset"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


# ----------------------------------------------------------------- hand-written bytes

ONE_POINT_CDR = bytes.fromhex(
    "00010000"  # CDR encapsulation: little-endian, options 0
    "0c000000"  # header.stamp.sec = 12
    "0065cd1d"  # header.stamp.nanosec = 500_000_000
    "0e000000"  # header.frame_id length = 14 (with NUL)
    "7669736e61765f73656e736f7200"  # "visnav_sensor\0"
    "0000"  # padding to 4
    "01000000"  # height = 1
    "01000000"  # width = 1
    "09000000"  # fields: 9 entries
    "02000000" "7800" "0000"  # name "x", padding
    "00000000" "08" "000000" "01000000"  # offset 0, FLOAT64, (pad), count 1
    "02000000" "7900" "0000"  # name "y"
    "08000000" "08" "000000" "01000000"  # offset 8, FLOAT64, count 1
    "02000000" "7a00" "0000"  # name "z"
    "10000000" "08" "000000" "01000000"  # offset 16, FLOAT64, count 1
    "06000000" "7369676d6100" "0000"  # name "sigma"
    "18000000" "08" "000000" "01000000"  # offset 24, FLOAT64, count 1
    "04000000" "765f7900"  # name "v_y"
    "20000000" "08" "000000" "01000000"  # offset 32, FLOAT64, count 1
    "04000000" "765f7a00"  # name "v_z"
    "28000000" "08" "000000" "01000000"  # offset 40, FLOAT64, count 1
    "0a000000" "696e74656e7369747900" "0000"  # name "intensity"
    "30000000" "08" "000000" "01000000"  # offset 48, FLOAT64, count 1
    "09000000" "745f6f666673657400" "000000"  # name "t_offset"
    "38000000" "08" "000000" "01000000"  # offset 56, FLOAT64, count 1
    "0a000000" "626561636f6e5f696400" "0000"  # name "beacon_id"
    "40000000" "06" "000000" "01000000"  # offset 64, UINT32, count 1
    "00" "000000"  # is_bigendian = false, padding
    "44000000"  # point_step = 68
    "44000000"  # row_step = 68
    "44000000"  # data: 68 bytes
    "000000000000f03f"  # x = 1.0
    "0000000000000000"  # y = 0.0
    "0000000000000000"  # z = 0.0
    "000000000000b03f"  # sigma = 0.0625 rad
    "000000000000d03f"  # v_y = 0.25
    "000000000000e0bf"  # v_z = -0.5
    "000000000000e83f"  # intensity = 0.75
    "000000000000c03f"  # t_offset = 0.125 s
    "07000000"  # beacon_id = 7
    "01"  # is_dense = true
)

TWO_POINT_DATA = bytes.fromhex(
    # point 0
    "000000000000f03f"  # x = 1.0
    "0000000000000000"  # y = 0.0
    "0000000000000000"  # z = 0.0
    "000000000000b03f"  # sigma = 0.0625 rad
    "000000000000d03f"  # v_y = 0.25
    "000000000000e0bf"  # v_z = -0.5
    "000000000000e83f"  # intensity = 0.75
    "000000000000c03f"  # t_offset = 0.125 s
    "07000000"  # beacon_id = 7
    # point 1
    "333333333333e33f"  # x = 0.6
    "0000000000000000"  # y = 0.0
    "9a9999999999e9bf"  # z = -0.8
    "000000000000b03f"  # sigma = 0.0625 rad
    "000000000000f87f"  # v_y = NaN (unknown)
    "000000000000f87f"  # v_z = NaN (unknown)
    "000000000000f87f"  # intensity = NaN (unknown)
    "000000000000d03f"  # t_offset = 0.25 s
    "04030201"  # beacon_id = 0x01020304
)


def test_one_point_cloud_cdr_bytes() -> None:
    assert los_to_cdr(_one_point()) == ONE_POINT_CDR


def test_one_point_cloud_decodes_from_hand_written_bytes() -> None:
    _assert_same(los_from_cdr(ONE_POINT_CDR), _one_point())


def test_two_point_cloud_layout_and_data_bytes() -> None:
    msg = los_to_pointcloud(_two_points())
    assert (msg.height, msg.width) == (1, 2)
    assert (msg.point_step, msg.row_step) == (68, 136)
    assert msg.is_bigendian is False
    assert msg.is_dense is True
    assert msg.header.frame_id == "cam"
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (3, 1)
    assert [(f.name, f.offset, f.datatype, f.count) for f in msg.fields] == [
        ("x", 0, 8, 1),
        ("y", 8, 8, 1),
        ("z", 16, 8, 1),
        ("sigma", 24, 8, 1),
        ("v_y", 32, 8, 1),
        ("v_z", 40, 8, 1),
        ("intensity", 48, 8, 1),
        ("t_offset", 56, 8, 1),
        ("beacon_id", 64, 6, 1),
    ]
    assert msg.data.tobytes() == TWO_POINT_DATA
    decoded = los_from_pointcloud(msg)
    _assert_same(decoded, _two_points())
    assert decoded.stamp == 3_000_000_001


def test_dtype_matches_the_declared_layout() -> None:
    assert LOS_DTYPE.itemsize == POINT_STEP == 68
    assert LOS_DTYPE.names == LOS_FIELDS
    assert [LOS_DTYPE.fields[n][1] for n in LOS_FIELDS] == [0, 8, 16, 24, 32, 40, 48, 56, 64]


# ----------------------------------------------------------------------- round trips


@pytest.mark.parametrize("n", [0, 1, 8, 57])
def test_round_trip_message_and_cdr(n: int) -> None:
    rng = np.random.default_rng(100 + n)
    los = _random_set(rng, n)
    via_msg = los_from_pointcloud(los_to_pointcloud(los))
    via_cdr = los_from_cdr(los_to_cdr(los))
    _assert_same(via_msg, los)
    _assert_same(via_cdr, los)
    assert via_cdr.beacon_ids.dtype == np.uint32
    assert via_cdr.vectors.shape == (n, 3)
    assert via_cdr.vectors.flags.c_contiguous
    assert via_cdr.vectors.flags.writeable


def test_stamp_is_split_into_sec_and_nanosec() -> None:
    los = _one_point()._replace(stamp=1_765_000_000_250_000_001)
    stamp = los_to_pointcloud(los).header.stamp
    assert (stamp.sec, stamp.nanosec) == (1_765_000_000, 250_000_001)
    assert los_from_cdr(los_to_cdr(los)).stamp == 1_765_000_000_250_000_001
    edge = los_to_pointcloud(los._replace(stamp=4_999_999_999)).header.stamp
    assert (edge.sec, edge.nanosec) == (4, 999_999_999)


def test_decoded_arrays_do_not_alias_the_message() -> None:
    msg = los_to_pointcloud(_two_points())
    los = los_from_pointcloud(msg)
    los.vectors[0, 0] = 5.0
    los.sigma[:] = 9.0
    assert los_from_pointcloud(msg).vectors[0, 0] == 1.0
    assert los_from_pointcloud(msg).sigma[0] == 0.0625


def test_factory_converts_the_message() -> None:
    seen: list[str] = []

    def factory(msg: Any, msgtype: str) -> bytes:
        seen.append(msgtype)
        return serialize(msg, msgtype)

    assert los_to_pointcloud(_one_point(), factory) == ONE_POINT_CDR
    assert seen == [POINTCLOUD2]


# ----------------------------------------------------- other layouts and missing fields


def _cloud(
    points: np.ndarray[Any, Any],
    fields: list[tuple[str, int, int, int]],
    **overrides: Any,
) -> Any:
    """Build a PointCloud2 from a structured array and an explicit field list."""
    base = los_to_pointcloud(_one_point())
    step = points.dtype.itemsize
    msg = dataclasses.replace(
        base,
        width=points.shape[0],
        fields=[PointField(name=n, offset=o, datatype=d, count=c) for n, o, d, c in fields],
        point_step=step,
        row_step=step * points.shape[0],
        data=np.frombuffer(points.tobytes(), dtype=np.uint8),
    )
    return dataclasses.replace(msg, **overrides)


def test_other_field_order_with_extra_fields_and_padding() -> None:
    dtype = np.dtype(
        {
            "names": ["beacon_id", "rgb", "t_offset", "z", "y", "x", "sigma", "ring"],
            "formats": ["<u4", "<f4", "<f8", "<f8", "<f8", "<f8", "<f8", "<u2"],
            "offsets": [0, 4, 8, 16, 24, 32, 40, 48],
            "itemsize": 56,
        }
    )
    points = np.zeros(3, dtype=dtype)
    points["beacon_id"] = [11, 3, 5]
    points["rgb"] = [1.5, 2.5, 3.5]
    points["t_offset"] = [0.0, 0.001, 0.002]
    points["x"] = [0.0, 1.0, 0.0]
    points["y"] = [1.0, 0.0, 0.0]
    points["z"] = [0.0, 0.0, -1.0]
    points["sigma"] = [1e-3, 2e-3, 3e-3]
    points["ring"] = [1, 2, 3]
    fields = [
        ("beacon_id", 0, 6, 1),
        ("rgb", 4, 7, 1),
        ("t_offset", 8, 8, 1),
        ("z", 16, 8, 1),
        ("y", 24, 8, 1),
        ("x", 32, 8, 1),
        ("sigma", 40, 8, 1),
        ("ring", 48, 4, 1),
    ]
    los = los_from_pointcloud(_cloud(points, fields))
    np.testing.assert_array_equal(los.beacon_ids, [11, 3, 5])
    np.testing.assert_array_equal(los.vectors, [[0, 1, 0], [1, 0, 0], [0, 0, -1]])
    np.testing.assert_array_equal(los.sigma, [1e-3, 2e-3, 3e-3])
    np.testing.assert_array_equal(los.t_offset, [0.0, 0.001, 0.002])
    assert np.isnan(los.v_y).all() and np.isnan(los.v_z).all()
    assert np.isnan(los.intensity).all()


def _minimal(n: int = 2) -> tuple[np.ndarray[Any, Any], list[tuple[str, int, int, int]]]:
    dtype = np.dtype(
        {"names": ["x", "y", "z", "beacon_id"], "formats": ["<f8"] * 3 + ["<u4"],
         "offsets": [0, 8, 16, 24], "itemsize": 28}
    )
    points = np.zeros(n, dtype=dtype)
    points["x"] = 1.0
    points["beacon_id"] = np.arange(1, n + 1)
    fields = [("x", 0, 8, 1), ("y", 8, 8, 1), ("z", 16, 8, 1), ("beacon_id", 24, 6, 1)]
    return points, fields


def test_missing_optional_fields_take_their_defaults() -> None:
    points, fields = _minimal()
    los = los_from_pointcloud(_cloud(points, fields), default_sigma=2e-3)
    np.testing.assert_array_equal(los.sigma, [2e-3, 2e-3])
    np.testing.assert_array_equal(los.t_offset, [0.0, 0.0])
    assert np.isnan(los.v_y).all() and np.isnan(los.v_z).all()
    assert np.isnan(los.intensity).all()
    los.v_y[0] = 1.0
    assert np.isnan(los.v_z[0]) and np.isnan(los.intensity[0])


def test_missing_sigma_without_default_is_an_error() -> None:
    points, fields = _minimal()
    with pytest.raises(LosFormatError, match="lacks field 'sigma' and no default_sigma"):
        los_from_pointcloud(_cloud(points, fields))


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf")])
def test_bad_default_sigma_is_an_error(bad: float) -> None:
    points, fields = _minimal()
    with pytest.raises(LosFormatError, match="default_sigma must be finite and non-negative"):
        los_from_pointcloud(_cloud(points, fields), default_sigma=bad)


def test_empty_cloud_decodes_to_empty_set() -> None:
    los = los_from_cdr(los_to_cdr(_random_set(np.random.default_rng(3), 0)))
    assert los.vectors.shape == (0, 3)
    assert los.beacon_ids.shape == (0,)
    empty = dataclasses.replace(los_to_pointcloud(_one_point()), height=0, width=0,
                                row_step=0, data=np.zeros(0, dtype=np.uint8))
    assert los_from_pointcloud(empty).vectors.shape == (0, 3)


# ------------------------------------------------------------------------ malformed


def _without(name: str) -> Any:
    msg = los_to_pointcloud(_two_points())
    return dataclasses.replace(msg, fields=[f for f in msg.fields if f.name != name])


def _with_field(name: str, **changes: Any) -> Any:
    msg = los_to_pointcloud(_two_points())
    fields = [dataclasses.replace(f, **changes) if f.name == name else f for f in msg.fields]
    return dataclasses.replace(msg, fields=fields)


def _with_point_value(name: str, index: int, value: float | int) -> Any:
    msg = los_to_pointcloud(_two_points())
    points = np.frombuffer(msg.data.tobytes(), dtype=LOS_DTYPE).copy()
    points[name][index] = value
    return dataclasses.replace(msg, data=points.view(np.uint8).reshape(-1))


def _good() -> Any:
    return los_to_pointcloud(_two_points())


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: _without("x"), r"lacks required field\(s\) \['x'\]"),
        (lambda: _without("y"), r"lacks required field\(s\) \['y'\]"),
        (lambda: _without("z"), r"lacks required field\(s\) \['z'\]"),
        (lambda: _without("beacon_id"), r"lacks required field\(s\) \['beacon_id'\]"),
        (lambda: _with_field("x", datatype=7), "field 'x' has datatype 7, expected 8"),
        (lambda: _with_field("beacon_id", datatype=5),
         "field 'beacon_id' has datatype 5, expected 6"),
        (lambda: _with_field("sigma", count=3), "field 'sigma' has count 3, expected 1"),
        (lambda: _with_field("beacon_id", offset=66),
         "field 'beacon_id' at offset 66 extends beyond point_step 68"),
        (lambda: _with_field("x", offset=-8), "field 'x' at offset -8 extends beyond"),
        (lambda: dataclasses.replace(
            _good(), fields=[*_good().fields, PointField(name="y", offset=0, datatype=8, count=1)]),
         "field 'y' is declared more than once"),
        (lambda: dataclasses.replace(_good(), is_bigendian=True), "big-endian"),
        (lambda: dataclasses.replace(_good(), height=2), "height must be 1 .* got 2"),
        (lambda: dataclasses.replace(_good(), height=0), "height must be 1 .* got 0"),
        (lambda: dataclasses.replace(_good(), row_step=130),
         r"row_step 130 != width 2 \* point_step 68"),
        (lambda: dataclasses.replace(_good(), width=3),
         r"row_step 136 != width 3 \* point_step 68"),
        (lambda: dataclasses.replace(_good(), data=_good().data[:-1]),
         r"data length 135 != row_step 136"),
        (lambda: dataclasses.replace(_good(), data=np.zeros(204, dtype=np.uint8)),
         r"data length 204 != row_step 136"),
        (lambda: dataclasses.replace(_good(), data=12), "data is not bytes-like: 'int'"),
        (lambda: _with_point_value("x", 1, np.nan), "vector of beacon 16909060 is not finite"),
        (lambda: _with_point_value("z", 0, np.inf), "vector of beacon 7 is not finite"),
        (lambda: _with_point_value("x", 0, 1.0 + 2e-6),
         r"beacon 7 is not a unit vector: \|b\| = 1.000002"),
        (lambda: _with_point_value("x", 1, 0.0), r"16909060 is not a unit vector: \|b\| = 0.8"),
        (lambda: _with_point_value("sigma", 1, -1e-3),
         "sigma of beacon 16909060 must be non-negative, got -0.001"),
        (lambda: _with_point_value("sigma", 0, np.nan),
         "sigma of beacon 7 must be non-negative, got nan"),
        (lambda: _with_point_value("t_offset", 0, np.nan), "t_offset of beacon 7 is not finite"),
        (lambda: _with_point_value("beacon_id", 1, 7), "duplicate beacon_id 7"),
        (lambda: object(), "not a PointCloud2 message: 'object'"),
    ],
)
def test_malformed_cloud_is_rejected(make: Any, match: str) -> None:
    with pytest.raises(LosFormatError, match=match):
        los_from_pointcloud(make())


def test_vector_within_unit_tolerance_is_accepted() -> None:
    los = los_from_pointcloud(_with_point_value("x", 0, 1.0 + 5e-7))
    assert los.vectors[0, 0] == 1.0 + 5e-7


def test_garbled_cdr_is_rejected() -> None:
    with pytest.raises(LosFormatError, match=r"CDR bytes \(40 bytes\) are not a PointCloud2"):
        los_from_cdr(ONE_POINT_CDR[:40])


def test_malformed_cloud_through_cdr_is_rejected() -> None:
    data = serialize(dataclasses.replace(_good(), is_bigendian=True), POINTCLOUD2)
    with pytest.raises(LosFormatError, match="big-endian"):
        los_from_cdr(data)


# ------------------------------------------------------------------- encoder errors


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"vectors": np.ones(3)}, r"vectors must have shape \(N, 3\), got \(3,\)"),
        ({"beacon_ids": np.array([1, 2, 3])}, r"beacon_ids must have shape \(2,\)"),
        ({"beacon_ids": np.array([1.0, 2.0])}, r"beacon_ids must be uint32 integers"),
        ({"beacon_ids": np.array([-1, 2])}, r"beacon_ids must be uint32 integers, got \[-1, 2\]"),
        ({"beacon_ids": np.array([2**32, 2])}, r"beacon_ids must be uint32 integers"),
        ({"sigma": np.ones(3)}, r"sigma must have shape \(2,\), got \(3,\)"),
        ({"v_z": np.ones(1)}, r"v_z must have shape \(2,\), got \(1,\)"),
        ({"vectors": np.array([[1.0, 0, 0], [0, 2.0, 0]])}, "not a unit vector"),
        ({"sigma": np.array([1e-3, -1e-3])}, "must be non-negative"),
        ({"beacon_ids": np.array([4, 4])}, "duplicate beacon_id 4"),
        ({"stamp": -1}, "stamp must be non-negative, got -1"),
        ({"stamp": 1.5}, "stamp must be an integer of nanoseconds, got 1.5"),
        ({"stamp": True}, "stamp must be an integer of nanoseconds, got True"),
        ({"stamp": 2**32 * 10**9}, "stamp does not fit builtin_interfaces/Time"),
    ],
)
def test_encoder_rejects_bad_sets(change: dict[str, Any], match: str) -> None:
    with pytest.raises(LosFormatError, match=match):
        los_to_pointcloud(_two_points()._replace(**change))


# ------------------------------------------------------------------------ rclpy


def test_decodes_a_real_rclpy_pointcloud2() -> None:
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import PointCloud2
    from sensor_msgs.msg import PointField as RosPointField

    los = _two_points()
    ros_msg = deserialize_message(los_to_cdr(los), PointCloud2)
    assert type(ros_msg.data).__name__ == "array"
    _assert_same(los_from_pointcloud(ros_msg), los)
    # rclpy leaves padding bytes unspecified: compare decoded values, not bytes.
    _assert_same(los_from_cdr(bytes(serialize_message(ros_msg))), los)

    # A cloud built directly with rclpy classes, another field order, no sigma.
    built = PointCloud2()
    built.header.stamp.sec = 4
    built.header.stamp.nanosec = 250_000_000
    built.header.frame_id = "visnav_sensor"
    built.height, built.width = 1, 2
    built.fields = [
        RosPointField(name="beacon_id", offset=0, datatype=6, count=1),
        RosPointField(name="x", offset=4, datatype=8, count=1),
        RosPointField(name="y", offset=12, datatype=8, count=1),
        RosPointField(name="z", offset=20, datatype=8, count=1),
    ]
    points = np.zeros(
        2,
        dtype=np.dtype({"names": ["beacon_id", "x", "y", "z"], "formats": ["<u4"] + ["<f8"] * 3,
                        "offsets": [0, 4, 12, 20], "itemsize": 28}),
    )
    points["beacon_id"] = [2, 9]
    points["z"] = [1.0, -1.0]
    built.point_step, built.row_step = 28, 56
    built.data = points.tobytes()
    decoded = los_from_pointcloud(built, default_sigma=1e-3)
    assert decoded.stamp == 4_250_000_000
    np.testing.assert_array_equal(decoded.beacon_ids, [2, 9])
    np.testing.assert_array_equal(decoded.vectors, [[0, 0, 1], [0, 0, -1]])
    np.testing.assert_array_equal(decoded.sigma, [1e-3, 1e-3])


@pytest.mark.parametrize("point_step", [2**31, 2**31 + 68, 2**40])
def test_huge_point_step_is_a_format_error_not_a_crash(point_step: int) -> None:
    msg = los_to_pointcloud(_two_points())
    bad = dataclasses.replace(msg, point_step=point_step, row_step=2 * point_step)
    with pytest.raises(LosFormatError, match="point_step"):
        los_from_pointcloud(bad)


# ------------------------------------------------------------- the decoder's fast path


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: _with_point_value("x", 1, np.nan), "vector of beacon 16909060 is not finite"),
        (lambda: _with_point_value("y", 0, -np.inf), "vector of beacon 7 is not finite"),
        (lambda: _with_point_value("x", 0, 1.0 + 2e-6),
         r"beacon 7 is not a unit vector: \|b\| = 1.000002"),
        (lambda: _with_point_value("x", 0, 1e200), r"beacon 7 is not a unit vector: \|b\| = inf"),
        (lambda: _with_point_value("sigma", 1, -1e-3),
         "sigma of beacon 16909060 must be non-negative, got -0.001"),
        (lambda: _with_point_value("sigma", 0, np.nan),
         "sigma of beacon 7 must be non-negative, got nan"),
        (lambda: _with_point_value("t_offset", 1, np.inf),
         "t_offset of beacon 16909060 is not finite: inf"),
        (lambda: _with_point_value("t_offset", 0, -np.inf), "t_offset of beacon 7 is not finite"),
        (lambda: _with_point_value("beacon_id", 1, 7), "duplicate beacon_id 7"),
    ],
)
def test_malformed_values_through_cdr_raise_as_from_a_message(make: Any, match: str) -> None:
    msg = make()
    with pytest.raises(LosFormatError, match=match):
        los_from_pointcloud(msg)
    with pytest.raises(LosFormatError, match=match):
        los_from_cdr(serialize(msg, POINTCLOUD2))


def test_offsets_whose_sum_overflows_are_accepted() -> None:
    msg = _good()
    points = np.frombuffer(msg.data.tobytes(), dtype=LOS_DTYPE).copy()
    points["t_offset"] = [1e308, 1e308]
    msg = dataclasses.replace(msg, data=points.view(np.uint8).reshape(-1))
    los = los_from_cdr(serialize(msg, POINTCLOUD2))
    assert los.t_offset.tolist() == [1e308, 1e308]


def test_fast_path_decodes_as_the_general_decoder() -> None:
    rng = np.random.default_rng(17)
    for n in (1, 2, 5, 8, 40):
        los = _random_set(rng, n)
        data = los_to_cdr(los)
        fast = los_from_cdr(data)
        general = los_from_pointcloud(los_to_pointcloud(los))
        _assert_same(fast, general)
        assert fast.stamp == general.stamp
        for name in ("beacon_ids", "vectors", "sigma", "v_y", "v_z", "intensity", "t_offset"):
            arr = getattr(fast, name)
            assert arr.flags.c_contiguous and arr.flags.writeable, name
            assert arr.dtype == getattr(general, name).dtype, name
        assert not np.shares_memory(fast.vectors, fast.sigma)


def test_unit_test_bounds_are_the_tolerance_exactly() -> None:
    from visnav_msgs_py import los as codec

    lo, hi = codec._UNIT_SQ_LO, codec._UNIT_SQ_HI
    for edge in (lo, hi):
        u = edge
        for _ in range(40):
            u = np.nextafter(u, 0.0)
        for _ in range(80):
            inside = lo <= u <= hi
            assert inside == (abs(float(np.sqrt(u)) - 1.0) <= UNIT_TOLERANCE), u
            u = np.nextafter(u, 4.0)


def test_many_clouds_decode_as_each_alone() -> None:
    from visnav_msgs_py.los import los_from_cdr_many

    rng = np.random.default_rng(19)
    good = [los_to_cdr(_random_set(rng, n)) for n in (1, 3, 8, 8, 40)]
    bad_values = [
        serialize(_with_point_value("x", 1, np.nan), POINTCLOUD2),
        serialize(_with_point_value("beacon_id", 1, 7), POINTCLOUD2),
        serialize(_with_point_value("sigma", 0, -1.0), POINTCLOUD2),
        serialize(_with_point_value("t_offset", 1, np.inf), POINTCLOUD2),
    ]
    other = [
        ONE_POINT_CDR[:40],  # garbled
        serialize(dataclasses.replace(_good(), is_bigendian=True), POINTCLOUD2),
        serialize(_without("intensity"), POINTCLOUD2),  # another field list
        serialize(dataclasses.replace(_good(), width=0, row_step=0,
                                      data=np.zeros(0, np.uint8)), POINTCLOUD2),
    ]
    datas = [good[0], *bad_values[:2], good[1], *other, good[2], *bad_values[2:], *good[3:]]
    for default in (None, 1e-3):
        decoded = los_from_cdr_many(datas, default_sigma=default)
        assert len(decoded) == len(datas)
        for data, result in zip(datas, decoded, strict=True):
            try:
                expected: Any = los_from_cdr(data, default_sigma=default)
            except LosFormatError as err:
                assert isinstance(result, LosFormatError) and str(result) == str(err)
                continue
            assert isinstance(result, LosSet)
            _assert_same(result, expected)
            assert result.stamp == expected.stamp
            for name in ("beacon_ids", "vectors", "sigma", "v_y", "v_z", "intensity",
                         "t_offset"):
                arr = getattr(result, name)
                assert arr.flags.c_contiguous and arr.dtype == getattr(expected, name).dtype
    bad_default = los_from_cdr_many(good[:2], default_sigma=-1.0)
    assert all(isinstance(r, LosFormatError) and "default_sigma" in str(r) for r in bad_default)
    assert los_from_cdr_many([]) == []
