"""CDR (de)serialization of typestore messages, the byte form used in bags and on the wire.

Besides the generic :func:`serialize` / :func:`deserialize` of the type store, this
module decodes the one input message read at sensor rate, ``sensor_msgs/msg/Imu``,
straight from its bytes (:func:`imu_from_cdr`).

Little-endian plain CDR (XCDR1) as rosbag2 and the rmw layers write it: a 4-byte
encapsulation header ``00 01 <options>``, then the body, in which every primitive is
aligned to its size relative to the body start; a string is a ``uint32`` length that
counts the terminating NUL, the UTF-8 bytes and the NUL.
"""

from __future__ import annotations

import struct
from typing import Any, NamedTuple

from visnav_msgs_py.errors import VisnavMsgsError
from visnav_msgs_py.types import IMU, TYPESTORE

__all__ = ["CdrFormatError", "ImuSample", "deserialize", "imu_from_cdr", "serialize"]

_NS_PER_S = 1_000_000_000


class CdrFormatError(VisnavMsgsError, ValueError):
    """CDR bytes are not a well-formed message of the expected type."""


def serialize(msg: Any, msgtype: str) -> bytes:
    """Serialize a typestore message to little-endian CDR bytes (rosbag2's format)."""
    return bytes(TYPESTORE.serialize_cdr(msg, msgtype))


def deserialize(data: bytes | bytearray | memoryview, msgtype: str) -> Any:
    """Deserialize CDR bytes to a typestore message of ``msgtype``."""
    return TYPESTORE.deserialize_cdr(bytes(data), msgtype)


class ImuSample(NamedTuple):
    """The parts of a ``sensor_msgs/msg/Imu`` an inertial filter uses.

    Attributes:
        t_ns: ``header.stamp`` in integer nanoseconds (``sec * 10**9 + nanosec``).
        frame_id: ``header.frame_id``.
        linear_acceleration: specific force ``(x, y, z)``, m/s², ``frame_id`` axes.
        angular_velocity: angular rate ``(x, y, z)``, rad/s, ``frame_id`` axes.
    """

    t_ns: int
    frame_id: str
    linear_acceleration: tuple[float, float, float]
    angular_velocity: tuple[float, float, float]


# Body layout of sensor_msgs/msg/Imu after header.frame_id (8-aligned): orientation (4
# float64), orientation_covariance (9), angular_velocity (3), angular_velocity_covariance
# (9), linear_acceleration (3), linear_acceleration_covariance (9): 37 float64.
_IMU_HEAD = struct.Struct("<iII")  # header.stamp.sec, .nanosec, len(frame_id) + 1
_VEC3 = struct.Struct("<3d")
_IMU_VALUES = 37 * 8
_GYRO_AT = 13 * 8
_ACCEL_AT = 25 * 8


def imu_from_cdr(data: bytes | bytearray | memoryview) -> ImuSample:
    """Decode the stamp, frame, specific force and rate of a ``sensor_msgs/msg/Imu``.

    Reads little-endian CDR bytes directly (two ``struct`` reads); bytes laid out any
    other way the generic deserializer accepts (big-endian encapsulation, trailing
    padding) are decoded by it. The values are returned as they are, finite or not;
    judging them is the filter's task.

    Args:
        data: CDR bytes of one ``sensor_msgs/msg/Imu`` (a bag record or a DDS sample).

    Returns:
        The sample.

    Raises:
        CdrFormatError: the bytes are not an Imu (too short, too long, a frame string
            without its NUL or not UTF-8), or the stamp is not a valid
            ``builtin_interfaces/Time`` (negative ``sec``, ``nanosec`` >= 10⁹).
    """
    raw = data if data.__class__ is bytes else bytes(data)
    size = len(raw)
    if size >= 16 and raw[0] == 0 and raw[1] == 1:
        sec, nanosec, n_frame = _IMU_HEAD.unpack_from(raw, 4)
        frame_end = 16 + n_frame  # file offset just past the NUL
        body_end = 12 + n_frame
        values = 4 + body_end + (-body_end % 8)
        if n_frame and values + _IMU_VALUES == size and raw[frame_end - 1] == 0:
            try:
                frame_id = raw[16 : frame_end - 1].decode()
            except UnicodeDecodeError as err:
                raise CdrFormatError(f"Imu header.frame_id is not UTF-8: {err}") from err
            return ImuSample(
                _stamp_ns(sec, nanosec),
                frame_id,
                _VEC3.unpack_from(raw, values + _ACCEL_AT),
                _VEC3.unpack_from(raw, values + _GYRO_AT),
            )
    return _imu_generic(raw)


def _stamp_ns(sec: int, nanosec: int) -> int:
    if sec < 0 or nanosec >= _NS_PER_S:
        raise CdrFormatError(f"Imu stamp out of range: sec={sec!r}, nanosec={nanosec!r}")
    return sec * _NS_PER_S + nanosec


def _imu_generic(raw: bytes) -> ImuSample:
    """:func:`imu_from_cdr` through the type store's deserializer."""
    try:
        msg = TYPESTORE.deserialize_cdr(raw, IMU)
        sec, nanosec = int(msg.header.stamp.sec), int(msg.header.stamp.nanosec)
        frame_id = str(msg.header.frame_id)
        a, w = msg.linear_acceleration, msg.angular_velocity
        accel = (float(a.x), float(a.y), float(a.z))
        gyro = (float(w.x), float(w.y), float(w.z))
    except Exception as err:  # rosbags raises assorted errors on short or garbled bytes
        raise CdrFormatError(f"CDR bytes ({len(raw)!r} bytes) are not an Imu: {err}") from err
    return ImuSample(_stamp_ns(sec, nanosec), frame_id, accel, gyro)
