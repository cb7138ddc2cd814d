"""What a docking controller node receives, decoded from the bytes the estimator publishes.

A controller subscribes ``odom`` (``nav_msgs/Odometry``) and reads the estimator's status
on ``/diagnostics``; the offline closed loop hands its controller the same two things,
decoded from the same bytes the estimator node publishes
(:func:`visnav_estimator.outputs.render_epoch`), so that nothing a node would not see
leaks into the controller.

Public API::

    NavState(stamp_ns, position, orientation, velocity, angular_velocity,
             pose_covariance (6, 6), twist_covariance (6, 6))
    NavHealth(stamp_ns, level, health, message)
    odometry_from_cdr(data) -> NavState          # nav_msgs/msg/Odometry CDR bytes
    truth_nav_state(t_ns, p, sigma, v_target, omega) -> NavState   # ideal navigation

The field names are those of the reference controller's ``NavState`` / ``NavHealth``
(``examples/visnav_docking_controller``), so a controller written for the node runs in
the offline loop unchanged.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from visnav_msgs_py.attitude import mrp_to_dcm, mrp_to_quat

from visnav_testbed.errors import VisnavTestbedError

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "TRUTH_VARIANCE",
    "NavHealth",
    "NavMessageError",
    "NavState",
    "odometry_from_cdr",
    "truth_nav_state",
]

#: Variances of the ideal navigation's covariance (the truth's floor, SPEC §2).
TRUTH_VARIANCE = 1e-12


class NavMessageError(VisnavTestbedError):
    """Bytes that are not a well-formed ``nav_msgs/Odometry``."""


class NavState(NamedTuple):
    """The estimator's odometry (``nav_msgs/Odometry``, SPEC §1/§2).

    Attributes:
        stamp_ns: ``header.stamp``, integer ns.
        position: (3,) sensor position, target frame, m.
        orientation: (4,) quaternion ``x, y, z, w`` of the sensor in the target frame.
        velocity: (3,) linear velocity, sensor frame, m/s.
        angular_velocity: (3,) angular rate, sensor frame, rad/s.
        pose_covariance: (6, 6) of ``[position (target frame), rotation about the target
            axes]``, m², rad².
        twist_covariance: (6, 6) of ``[velocity, rate]`` (sensor frame).
    """

    stamp_ns: int
    position: FloatArray
    orientation: FloatArray
    velocity: FloatArray
    angular_velocity: FloatArray
    pose_covariance: FloatArray
    twist_covariance: FloatArray


class NavHealth(NamedTuple):
    """The estimator's status on ``/diagnostics`` (its ``visnav_estimator`` status).

    Attributes:
        stamp_ns: the array's ``header.stamp``, integer ns.
        level: 0 OK, 1 WARN, 2 ERROR.
        health: the ``health`` key (``ok``, ``initializing``, ``coasting``, ``degraded``,
            ``reinitialized``, ``no_pose``).
        message: the status message.
    """

    stamp_ns: int
    level: int
    health: str
    message: str = ""


_U32 = struct.Struct("<I")
_TIME = struct.Struct("<iI")


def _string_end(data: bytes, at: int) -> int:
    """Offset after the CDR string at body offset ``at`` (4-aligned)."""
    at += -at % 4
    (length,) = _U32.unpack_from(data, 4 + at)
    return at + 4 + int(length)


def odometry_from_cdr(data: bytes | bytearray | memoryview) -> NavState:
    """Decode ``nav_msgs/msg/Odometry`` CDR bytes (little-endian, as rosbag2 and the rmw
    write them).

    Layout of the body (after the 4-byte encapsulation header): ``header.stamp`` (int32
    sec, uint32 nanosec), ``header.frame_id`` and ``child_frame_id`` (strings), then,
    8-aligned, 7 + 36 doubles of the pose and 6 + 36 of the twist.

    Raises:
        NavMessageError: not little-endian CDR, or too short.
    """
    raw = bytes(data)
    if len(raw) < 12 or raw[1] != 1:
        raise NavMessageError(f"not little-endian CDR ({len(raw)} bytes, header {raw[:4]!r})")
    try:
        sec, nanosec = _TIME.unpack_from(raw, 4)
        at = _string_end(raw, 8)
        at = _string_end(raw, at)
        at += -at % 8
        values = np.frombuffer(raw, dtype="<f8", count=85, offset=4 + at)
    except (struct.error, ValueError) as err:
        raise NavMessageError(f"odometry bytes end early ({len(raw)} bytes)") from err
    return NavState(
        sec * 1_000_000_000 + nanosec,
        values[0:3].copy(), values[3:7].copy(), values[43:46].copy(), values[46:49].copy(),
        values[7:43].reshape(6, 6).copy(), values[49:85].reshape(6, 6).copy(),
    )


def truth_nav_state(
    t_ns: int, p: FloatArray, sigma: FloatArray, v_target: FloatArray, omega: FloatArray
) -> NavState:
    """The odometry of ideal navigation: the true state, covariance at the truth's floor.

    Args:
        t_ns: the stamp, ns.
        p: (3,) true sensor position, target frame, m.
        sigma: (3,) true MRPs of ``A`` (target → sensor).
        v_target: (3,) true velocity, target frame, m/s.
        omega: (3,) true rate, sensor frame, rad/s.
    """
    A = mrp_to_dcm(np.asarray(sigma, dtype=np.float64))
    cov = np.eye(6) * TRUTH_VARIANCE
    return NavState(
        int(t_ns), np.array(p, dtype=np.float64), mrp_to_quat(sigma),
        A @ np.asarray(v_target, dtype=np.float64), np.array(omega, dtype=np.float64),
        cov, cov.copy(),
    )
