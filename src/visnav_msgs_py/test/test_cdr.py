"""Tests of the CDR helpers: the direct ``sensor_msgs/Imu`` decoder against the generic one."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from visnav_msgs_py.cdr import CdrFormatError, deserialize, imu_from_cdr, serialize
from visnav_msgs_py.errors import VisnavMsgsError
from visnav_msgs_py.types import IMU

from visnav_msgs_py import builders


def _imu_bytes(stamp: int, frame: str, accel: list[float], gyro: list[float]) -> bytes:
    return serialize(builders.imu(stamp, frame, accel, gyro, 1e-4, 1e-6), IMU)


def test_hand_written_imu_bytes() -> None:
    data = (
        bytes.fromhex("00010000")  # CDR encapsulation: little-endian, options 0
        + struct.pack("<iI", 7, 250_000_000)  # header.stamp = 7.25 s
        + struct.pack("<I", 4) + b"imu\x00"  # header.frame_id "imu" (length with NUL)
        # body offset 16: 8-aligned already, no padding
        + struct.pack("<4d", 0.0, 0.0, 0.0, 1.0)  # orientation
        + struct.pack("<9d", -1.0, *[0.0] * 8)  # orientation_covariance
        + struct.pack("<3d", 0.1, -0.2, 0.3)  # angular_velocity, rad/s
        + struct.pack("<9d", *[0.0] * 9)  # angular_velocity_covariance
        + struct.pack("<3d", 1.5, 2.5, 9.75)  # linear_acceleration, m/s²
        + struct.pack("<9d", *[0.0] * 9)  # linear_acceleration_covariance
    )
    sample = imu_from_cdr(data)
    assert sample.t_ns == 7_250_000_000 and sample.t_ns.__class__ is int
    assert sample.frame_id == "imu"
    assert sample.linear_acceleration == (1.5, 2.5, 9.75)
    assert sample.angular_velocity == (0.1, -0.2, 0.3)
    assert deserialize(data, IMU).linear_acceleration.z == 9.75


@pytest.mark.parametrize("frame", ["s", "ab", "abc", "visnav_sensor", "é"])
def test_agrees_with_the_generic_deserializer(frame: str) -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        stamp = int(rng.integers(0, 2 * 10**18))
        accel, gyro = rng.normal(size=3) * 10.0, rng.normal(size=3)
        data = _imu_bytes(stamp, frame, list(accel), list(gyro))
        ref = deserialize(data, IMU)
        sample = imu_from_cdr(memoryview(data))
        assert sample.t_ns == builders.time_to_ns(ref.header.stamp) == stamp
        assert sample.frame_id == ref.header.frame_id == frame
        a, w = ref.linear_acceleration, ref.angular_velocity
        assert sample.linear_acceleration == (a.x, a.y, a.z)
        assert sample.angular_velocity == (w.x, w.y, w.z)


def test_non_finite_values_are_passed_on() -> None:
    data = _imu_bytes(1_000_000_000, "imu", [1.0, 2.0, 3.0], [0.0, 0.0, 0.0])
    values = data[:-296 + 25 * 8] + struct.pack("<d", float("nan")) + data[-296 + 26 * 8 :]
    assert np.isnan(imu_from_cdr(values).linear_acceleration[0])


def test_bytes_in_another_layout_go_through_the_generic_deserializer() -> None:
    data = _imu_bytes(2_500_000_000, "imu", [1.0, 2.0, 3.0], [0.5, 0.25, 0.125])
    padded = data + b"\x00\x00"  # trailing bytes the generic reader ignores
    assert imu_from_cdr(padded) == imu_from_cdr(data)


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (b"", "not an Imu"),
        (b"\x00\x01\x00\x00" + bytes(10), "not an Imu"),
        (_imu_bytes(1_000_000_000, "imu", [0.0] * 3, [0.0] * 3)[:-8], "not an Imu"),
        (b"\x00\x01\x00\x00" + struct.pack("<iII", -1, 0, 4) + b"imu\x00" + bytes(296),
         "sec=-1"),
        (b"\x00\x01\x00\x00" + struct.pack("<iII", 1, 10**9, 4) + b"imu\x00" + bytes(296),
         "nanosec=1000000000"),
        (b"\x00\x01\x00\x00" + struct.pack("<iII", 1, 0, 4) + b"\xff\xfeu\x00" + bytes(296),
         "not UTF-8"),
    ],
)
def test_malformed_bytes_raise(data: bytes, match: str) -> None:
    with pytest.raises(CdrFormatError, match=match) as info:
        imu_from_cdr(data)
    assert isinstance(info.value, VisnavMsgsError)
