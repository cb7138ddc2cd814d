"""Output-message builders: rosbags typestore dataclasses in the SPEC §1 conventions (pure).

Every builder returns a :mod:`rosbags` typestore dataclass (``msg_class(...)``) that
:func:`visnav_msgs_py.cdr.serialize` turns into the CDR bytes of a bag or a topic.

Conventions (SPEC §1):

* Position ``p`` (m) is the sensor origin in the target frame (``header.frame_id``).
* The orientation quaternion is the ROS quaternion of ``Aᵀ`` (sensor → target), i.e.
  the seed's quaternion of ``A(σ)`` (:func:`visnav_msgs_py.attitude.mrp_to_quat`).
* State covariances come over the estimator's state ``[p, σ]`` (``P6``) or
  ``[p, σ, v, ω]`` (``P12``), ``σ`` an additive MRP error, ``v`` (m/s) and ``ω``
  (rad/s) in the sensor frame. The published pose covariance is over
  ``[x, y, z, dθx, dθy, dθz]`` with ``dθ`` the fixed-axis rotation about the target
  axes (``R_true = exp([dθ×]) R_est``), obtained with the linear map
  ``T = blockdiag(I₃, J(σ)[, I₃, I₃])``, ``J = 4 Aᵀ Bᵀ / (1 + σᵀσ)²``, as
  ``T P Tᵀ``. The twist covariance is the ``[v, ω]`` block (child = sensor frame).
* No published covariance is all zeros: after the mapping every diagonal element is
  floored at :data:`COVARIANCE_FLOOR` (``1e-12`` in the element's squared unit).

Every ``stamp`` is ROS time in integer nanoseconds (``sec * 10**9 + nanosec``,
:func:`check_stamp`): an output carries its input's ``header.stamp`` exactly. Float
seconds convert with :func:`stamp_to_ns`.

NaN or inf anywhere, wrong shapes, negative variances, float stamps and stamps that do
not fit ``builtin_interfaces/Time`` raise :class:`~visnav_msgs_py.errors.MessageBuildError`.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Mapping, Sequence
from enum import IntEnum
from functools import lru_cache
from itertools import chain
from operator import itemgetter
from types import MappingProxyType
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from visnav_msgs_py.attitude import _skew, mrp_to_quat, ros_orientation_jacobian
from visnav_msgs_py.cdr import serialize
from visnav_msgs_py.errors import AttitudeError, MessageBuildError
from visnav_msgs_py.types import (
    DIAGNOSTIC_ARRAY,
    ODOMETRY,
    POSE_COV_STAMPED,
    POSE_STAMPED,
    TWIST,
    msg_class,
)

__all__ = [
    "COVARIANCE_FLOOR",
    "FILTER_VALUES",
    "POSE_VALUES",
    "DiagLevel",
    "DiagStatus",
    "FilterMessagesCdr",
    "beacon_markers",
    "check_stamp",
    "clock",
    "diagnostic_array",
    "diagnostic_array_cdr",
    "diagnostics",
    "filter_messages_cdr",
    "filter_messages_cdr_many",
    "filter_messages_from_values",
    "frame_tails",
    "header",
    "imu",
    "ns_to_time",
    "odometry",
    "pose_stamped",
    "pose_stamped_cdr",
    "pose_values_cdr",
    "pose_with_covariance",
    "pose_with_covariance_cdr",
    "pose_with_covariance_cdr_many",
    "stamp_to_ns",
    "state_cov_to_ros",
    "time_to_ns",
    "time_to_stamp",
    "twist",
]

FloatArray = npt.NDArray[np.float64]

#: Smallest published variance (each diagonal element after mapping), in the element's
#: squared unit (m², rad², m²/s², rad²/s², m²/s⁴). Keeps a covariance from being all zeros.
COVARIANCE_FLOOR = 1e-12

_NS_PER_S = 1_000_000_000
_INT32_MAX = 2**31 - 1
_MAX_NS = _INT32_MAX * _NS_PER_S + _NS_PER_S - 1


class DiagLevel(IntEnum):
    """``diagnostic_msgs/DiagnosticStatus`` levels."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


class DiagStatus(NamedTuple):
    """One component's health, turned into a ``diagnostic_msgs/DiagnosticStatus``.

    Attributes:
        name: Component name, e.g. ``"visnav_estimator: glsdc"``; non-empty.
        level: :class:`DiagLevel` (or its int value 0..3).
        message: One-line human-readable summary.
        hardware_id: Hardware identifier (empty for software components).
        values: Key → value pairs (``str``, ``int``, ``float`` or ``bool``; floats finite),
            published as strings in insertion order.
    """

    name: str
    level: int
    message: str
    hardware_id: str = ""
    values: Mapping[str, str | int | float | bool] = MappingProxyType({})


# --------------------------------------------------------------------------- time stamps


def stamp_to_ns(stamp: float) -> int:
    """ROS time in float seconds → integer nanoseconds, rounded exactly to the nearest ns.

    The binary value of ``stamp`` is rounded (half to even) without intermediate
    floating-point error.

    Args:
        stamp: ROS time, s, finite and non-negative.

    Returns:
        Nanoseconds since the epoch of the clock.

    Raises:
        MessageBuildError: ``stamp`` is not a real number, NaN/inf, negative, or beyond
            ``builtin_interfaces/Time`` (``sec`` is int32).
    """
    if isinstance(stamp, bool) or not isinstance(stamp, int | float | np.floating | np.integer):
        raise MessageBuildError(f"stamp must be a real number of seconds, got {stamp!r}")
    value = float(stamp)
    if not math.isfinite(value) or value < 0.0:
        raise MessageBuildError(f"stamp must be finite and non-negative, got {stamp!r}")
    t_ns = _exact_ns(value)
    if t_ns > _MAX_NS:
        raise MessageBuildError(f"stamp does not fit builtin_interfaces/Time, got {stamp!r}")
    return t_ns


def _exact_ns(value: float) -> int:
    """``round(value · 10⁹)`` in exact arithmetic, ties to even, for a finite ``value >= 0``.

    The float is the fraction ``n / d`` (``d`` a power of two); ``n·10⁹ = q d + r`` and
    ``q`` goes up when ``2r > d`` or, on a tie, when ``q`` is odd. This is
    ``round(Fraction(value) * 10**9)`` without building fractions.
    """
    n, d = value.as_integer_ratio()
    q, r = divmod(n * _NS_PER_S, d)
    twice = 2 * r
    if twice > d or (twice == d and q & 1):
        q += 1
    return q


def ns_to_time(t_ns: int) -> Any:
    """Integer nanoseconds → ``builtin_interfaces/Time`` (``sec``, ``nanosec``).

    Args:
        t_ns: Nanoseconds, ``0 <= t_ns`` and ``sec`` within int32.

    Returns:
        ``builtin_interfaces/msg/Time`` dataclass.

    Raises:
        MessageBuildError: not an integer, negative or too large.
    """
    if isinstance(t_ns, bool) or not isinstance(t_ns, int | np.integer):
        raise MessageBuildError(f"t_ns must be an integer number of nanoseconds, got {t_ns!r}")
    value = int(t_ns)
    if value < 0 or value > _MAX_NS:
        raise MessageBuildError(
            f"t_ns must be within 0..{_MAX_NS} for builtin_interfaces/Time, got {t_ns!r}"
        )
    sec, nanosec = divmod(value, _NS_PER_S)
    return msg_class("builtin_interfaces/msg/Time")(sec=sec, nanosec=nanosec)


def check_stamp(stamp: object) -> int:
    """A message stamp as the builders take it: integer nanoseconds, checked.

    Every builder's ``stamp`` is ROS time in integer nanoseconds
    (``sec * 10**9 + nanosec``), so a stamp goes from a received header to the outputs
    derived from it without a floating-point round trip. Convert float seconds with
    :func:`stamp_to_ns` first.

    Args:
        stamp: ``int`` or numpy integer, ``0 <= stamp``, ``sec`` within int32.

    Returns:
        The stamp as a Python ``int``.

    Raises:
        MessageBuildError: a float, a bool, not an integer at all, negative or too large.
    """
    if stamp.__class__ is int:
        value: int = stamp
    elif isinstance(stamp, int | np.integer) and not isinstance(stamp, bool | np.bool_):
        value = int(stamp)
    else:
        raise MessageBuildError(
            f"stamp must be an integer of nanoseconds (sec * 10**9 + nanosec), got {stamp!r}"
        )
    if not 0 <= value <= _MAX_NS:
        raise MessageBuildError(
            f"stamp must be within 0..{_MAX_NS} ns for builtin_interfaces/Time, got {stamp!r}"
        )
    return value


def _time(stamp: object) -> Any:
    """``builtin_interfaces/Time`` of a stamp in integer ns, checked by :func:`check_stamp`."""
    sec, nanosec = divmod(check_stamp(stamp), _NS_PER_S)
    return msg_class("builtin_interfaces/msg/Time")(sec=sec, nanosec=nanosec)


def time_to_ns(time: Any) -> int:
    """``builtin_interfaces/Time`` (rosbags or rclpy message) → integer nanoseconds.

    Args:
        time: Object with integer ``sec`` (>= 0) and ``nanosec`` (0..999,999,999).

    Returns:
        ``sec * 10⁹ + nanosec``.

    Raises:
        MessageBuildError: missing fields or values out of range.
    """
    try:
        sec = int(time.sec)
        nanosec = int(time.nanosec)
    except (AttributeError, TypeError, ValueError) as err:
        raise MessageBuildError(f"not a builtin_interfaces/Time: {time!r}") from err
    if sec < 0 or not 0 <= nanosec < _NS_PER_S:
        raise MessageBuildError(f"time out of range: sec={sec!r}, nanosec={nanosec!r}")
    return sec * _NS_PER_S + nanosec


def time_to_stamp(time: Any) -> float:
    """``builtin_interfaces/Time`` → float seconds, correctly rounded (one rounding).

    For analysis and display: a stamp kept for matching or publishing stays integer
    nanoseconds (:func:`time_to_ns`).

    Args:
        time: Object with ``sec`` and ``nanosec``.

    Returns:
        ROS time, s.

    Raises:
        MessageBuildError: see :func:`time_to_ns`.
    """
    return time_to_ns(time) / _NS_PER_S


def header(stamp: int, frame_id: str) -> Any:
    """``std_msgs/Header`` with an exact stamp.

    Args:
        stamp: ROS time, integer ns (:func:`check_stamp`).
        frame_id: Frame name, non-empty.

    Returns:
        ``std_msgs/msg/Header`` dataclass.

    Raises:
        MessageBuildError: bad stamp or an empty / non-string ``frame_id``.
    """
    return msg_class("std_msgs/msg/Header")(stamp=_time(stamp), frame_id=_frame(frame_id))


# --------------------------------------------------------------------------- validation


def _frame(frame_id: object, name: str = "frame_id") -> str:
    if not isinstance(frame_id, str) or not frame_id:
        raise MessageBuildError(f"{name} must be a non-empty string, got {frame_id!r}")
    return frame_id


def _array(value: Any, shape: tuple[int, ...], name: str) -> FloatArray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise MessageBuildError(f"{name} is not a numeric array: {value!r}") from err
    if arr.shape != shape:
        raise MessageBuildError(f"{name} must have shape {shape!r}, got shape {arr.shape!r}")
    if not np.all(np.isfinite(arr)):
        raise MessageBuildError(f"{name} contains NaN or inf: {arr!r}")
    return arr


def _covariance(value: Any, size: int, name: str) -> FloatArray:
    """Validated symmetric ``(size, size)`` covariance with a non-negative diagonal."""
    p = _array(value, (size, size), name)
    diag = np.diagonal(p)
    if np.any(diag < 0.0):
        raise MessageBuildError(f"{name} has a negative variance on its diagonal: {diag!r}")
    out: FloatArray = 0.5 * (p + p.T)
    return out


def _floored(p: FloatArray) -> FloatArray:
    """Copy of ``p`` with every diagonal element at least ``COVARIANCE_FLOOR``."""
    out = p.copy()
    idx = np.arange(p.shape[0])
    out[idx, idx] = np.maximum(out[idx, idx], COVARIANCE_FLOOR)
    return out


def _variance3(value: Any, name: str) -> FloatArray:
    """Scalar, per-axis ``(3,)`` or full ``(3, 3)`` variance → ``(3, 3)`` covariance."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise MessageBuildError(f"{name} is not a numeric array: {value!r}") from err
    if arr.shape == ():
        arr = np.full(3, float(arr))
    if arr.shape == (3,):
        if not np.all(np.isfinite(arr)):
            raise MessageBuildError(f"{name} contains NaN or inf: {arr!r}")
        if np.any(arr < 0.0):
            raise MessageBuildError(f"{name} has a negative variance: {arr!r}")
        return np.diag(arr)
    if arr.shape == (3, 3):
        return _covariance(arr, 3, name)
    raise MessageBuildError(f"{name} must be a scalar, (3,) or (3, 3), got shape {arr.shape!r}")


def _sigma(value: Any) -> FloatArray:
    return _array(value, (3,), "sigma")


def _point(p: FloatArray) -> Any:
    return msg_class("geometry_msgs/msg/Point")(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _vector3(v: FloatArray) -> Any:
    return msg_class("geometry_msgs/msg/Vector3")(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _quaternion(q: FloatArray) -> Any:
    return msg_class("geometry_msgs/msg/Quaternion")(
        x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
    )


def _pose(position: Any, sigma: Any) -> Any:
    p = _array(position, (3,), "position")
    s = _sigma(sigma)
    try:
        q = mrp_to_quat(s)
    except AttitudeError as err:
        raise MessageBuildError(f"sigma is not a valid MRP: {sigma!r}") from err
    return msg_class("geometry_msgs/msg/Pose")(position=_point(p), orientation=_quaternion(q))


# --------------------------------------------------------------------------- covariance map


def state_cov_to_ros(sigma: Any, P: Any) -> FloatArray:
    """Map a ``[p, σ(, v, ω)]`` covariance to ``[p, dθ(, v, ω)]`` (SPEC §1), unfloored.

    ``T = blockdiag(I₃, J(σ), I₃, I₃)`` (first 6 rows/columns for a 6×6 ``P``) with
    ``J = 4 Aᵀ Bᵀ / (1 + σᵀσ)²`` (:func:`visnav_msgs_py.attitude.ros_orientation_jacobian`);
    returns ``T P Tᵀ``, so pose–twist cross terms are rotated with the pose.

    Args:
        sigma: Estimated MRPs ``σ``, shape ``(3,)``; the set in which ``P`` is expressed.
        P: Covariance, shape ``(6, 6)`` over ``[p (m, target), σ]`` or ``(12, 12)`` over
            ``[p, σ, v (m/s, sensor), ω (rad/s, sensor)]``; symmetrized here.

    Returns:
        Mapped covariance, same shape as ``P``; orientation rows in rad about the target axes.

    Raises:
        MessageBuildError: bad shapes, NaN/inf, negative diagonal.
    """
    return _state_cov_to_ros(sigma, P, "P")


def _state_cov_to_ros(sigma: Any, P: Any, name: str) -> FloatArray:
    s = _sigma(sigma)
    try:
        shape = np.shape(P)
    except ValueError as err:
        raise MessageBuildError(f"{name} is not a numeric array: {P!r}") from err
    if shape not in ((6, 6), (12, 12)):
        raise MessageBuildError(f"{name} must be (6, 6) or (12, 12), got shape {shape!r}")
    size = shape[0]
    p = _covariance(P, size, name)
    return _map_cov(ros_orientation_jacobian(s), p)


def _map_cov(J: FloatArray, p: FloatArray) -> FloatArray:
    """``T p Tᵀ`` symmetrized, ``T = blockdiag(I₃, J, I)``; ``p`` symmetric ``(n, n)``."""
    t = np.eye(p.shape[0])
    t[3:6, 3:6] = J
    out = t @ p @ t.T
    result: FloatArray = 0.5 * (out + out.T)
    return result


# --------------------------------------------------------------------------- builders


def pose_stamped(stamp: int, frame_id: str, position: Any, sigma: Any) -> Any:
    """``geometry_msgs/PoseStamped`` of the sensor in the target frame.

    Args:
        stamp: ROS time, integer ns.
        frame_id: Parent (target) frame.
        position: Sensor position in ``frame_id``, m, shape ``(3,)``.
        sigma: MRPs of ``A`` (target → sensor), shape ``(3,)``; the orientation is the
            ROS quaternion of ``Aᵀ``, ``w >= 0``.

    Returns:
        ``geometry_msgs/msg/PoseStamped`` dataclass.

    Raises:
        MessageBuildError: bad stamp, frame, shapes or non-finite values.
    """
    return msg_class("geometry_msgs/msg/PoseStamped")(
        header=header(stamp, frame_id), pose=_pose(position, sigma)
    )


def pose_with_covariance(stamp: int, frame_id: str, position: Any, sigma: Any, P6: Any) -> Any:
    """``geometry_msgs/PoseWithCovarianceStamped`` with the SPEC §1 covariance.

    Args:
        stamp: ROS time, integer ns.
        frame_id: Parent (target) frame.
        position: Sensor position in ``frame_id``, m, shape ``(3,)``.
        sigma: MRPs of ``A``, shape ``(3,)``.
        P6: Covariance of ``[p (m), σ (additive MRP)]``, shape ``(6, 6)``.

    Returns:
        ``geometry_msgs/msg/PoseWithCovarianceStamped``; ``covariance`` is the row-major
        6×6 over ``[x, y, z, rot x, rot y, rot z]`` (m², rad², target axes), each diagonal
        element floored at :data:`COVARIANCE_FLOOR`.

    Raises:
        MessageBuildError: bad stamp, frame, shapes, non-finite values, negative variance.
    """
    cov = _floored(_state_cov_to_ros(sigma, P6, "P6"))
    inner = msg_class("geometry_msgs/msg/PoseWithCovariance")(
        pose=_pose(position, sigma), covariance=cov.reshape(36)
    )
    return msg_class("geometry_msgs/msg/PoseWithCovarianceStamped")(
        header=header(stamp, frame_id), pose=inner
    )


def twist(velocity: Any, omega: Any) -> Any:
    """``geometry_msgs/Twist`` in the sensor frame.

    Args:
        velocity: Sensor velocity relative to the target, sensor-frame axes, m/s, ``(3,)``.
        omega: Angular rate of the sensor frame, sensor-frame axes, rad/s, ``(3,)``.

    Returns:
        ``geometry_msgs/msg/Twist`` dataclass.

    Raises:
        MessageBuildError: bad shapes or non-finite values.
    """
    v = _array(velocity, (3,), "velocity")
    w = _array(omega, (3,), "omega")
    return msg_class("geometry_msgs/msg/Twist")(linear=_vector3(v), angular=_vector3(w))


def odometry(
    stamp: int,
    frame_id: str,
    child_frame_id: str,
    position: Any,
    sigma: Any,
    velocity: Any,
    omega: Any,
    P12: Any,
) -> Any:
    """``nav_msgs/Odometry``: pose in ``frame_id`` (target), twist in ``child_frame_id`` (sensor).

    The 12×12 covariance is mapped with :func:`state_cov_to_ros`; the pose covariance is
    its ``[p, dθ]`` block and the twist covariance its ``[v, ω]`` block (the message has
    no field for the pose–twist cross terms). Each block's diagonal is floored at
    :data:`COVARIANCE_FLOOR`.

    Args:
        stamp: ROS time, integer ns.
        frame_id: Parent (target) frame.
        child_frame_id: Child (sensor) frame.
        position: Sensor position in the target frame, m, ``(3,)``.
        sigma: MRPs of ``A``, ``(3,)``.
        velocity: Sensor-frame velocity, m/s, ``(3,)``.
        omega: Sensor-frame angular rate, rad/s, ``(3,)``.
        P12: Covariance of ``[p, σ, v, ω]``, ``(12, 12)``.

    Returns:
        ``nav_msgs/msg/Odometry`` dataclass.

    Raises:
        MessageBuildError: bad stamp, frames, shapes, non-finite values, negative variance.
    """
    cov = _state_cov_to_ros(sigma, _array(P12, (12, 12), "P12"), "P12")
    pose_cov = _floored(cov[:6, :6])
    twist_cov = _floored(cov[6:, 6:])
    pose = msg_class("geometry_msgs/msg/PoseWithCovariance")(
        pose=_pose(position, sigma), covariance=pose_cov.reshape(36)
    )
    tw = msg_class("geometry_msgs/msg/TwistWithCovariance")(
        twist=twist(velocity, omega), covariance=twist_cov.reshape(36)
    )
    return msg_class("nav_msgs/msg/Odometry")(
        header=header(stamp, frame_id),
        child_frame_id=_frame(child_frame_id, "child_frame_id"),
        pose=pose,
        twist=tw,
    )


def imu(stamp: int, frame_id: str, accel: Any, gyro: Any, accel_var: Any, gyro_var: Any) -> Any:
    """``sensor_msgs/Imu`` without an orientation estimate.

    ``orientation`` is the identity and ``orientation_covariance[0] = -1``, which
    sensor_msgs/Imu defines as "no orientation estimate".

    Args:
        stamp: ROS time of the sample, integer ns.
        frame_id: IMU (sensor) frame.
        accel: Specific force, IMU frame, m/s², ``(3,)``.
        gyro: Angular rate, IMU frame, rad/s, ``(3,)``.
        accel_var: Accelerometer noise variance, (m/s²)²: a scalar, per axis ``(3,)`` or a
            full ``(3, 3)`` covariance.
        gyro_var: Gyro noise variance, (rad/s)², same forms.

    Returns:
        ``sensor_msgs/msg/Imu`` dataclass; covariance diagonals floored at
        :data:`COVARIANCE_FLOOR`.

    Raises:
        MessageBuildError: bad stamp, frame, shapes, non-finite or negative variances.
    """
    a = _array(accel, (3,), "accel")
    g = _array(gyro, (3,), "gyro")
    a_cov = _floored(_variance3(accel_var, "accel_var"))
    g_cov = _floored(_variance3(gyro_var, "gyro_var"))
    orientation_cov = np.zeros(9)
    orientation_cov[0] = -1.0
    return msg_class("sensor_msgs/msg/Imu")(
        header=header(stamp, frame_id),
        orientation=_quaternion(np.array([0.0, 0.0, 0.0, 1.0])),
        orientation_covariance=orientation_cov,
        angular_velocity=_vector3(g),
        angular_velocity_covariance=g_cov.reshape(9),
        linear_acceleration=_vector3(a),
        linear_acceleration_covariance=a_cov.reshape(9),
    )


def _diag_value(key: object, value: object, status: str) -> Any:
    if not isinstance(key, str) or not key:
        raise MessageBuildError(f"diagnostic key of {status!r} must be a non-empty str: {key!r}")
    if isinstance(value, bool | np.bool_ | str | int | np.integer):
        text = str(value)
    elif isinstance(value, float | np.floating):
        if not math.isfinite(value):
            raise MessageBuildError(f"diagnostic value {key!r} of {status!r} is {value!r}")
        text = repr(float(value))
    else:
        raise MessageBuildError(
            f"diagnostic value {key!r} of {status!r} must be str, int, float or bool: {value!r}"
        )
    return msg_class("diagnostic_msgs/msg/KeyValue")(key=key, value=text)


def _diag_status(status: DiagStatus) -> Any:
    if not isinstance(status, DiagStatus):
        raise MessageBuildError(f"expected a DiagStatus, got {status!r}")
    if not isinstance(status.name, str) or not status.name:
        raise MessageBuildError(f"diagnostic name must be a non-empty string: {status.name!r}")
    try:
        level = DiagLevel(status.level)
    except ValueError as err:
        raise MessageBuildError(
            f"diagnostic level of {status.name!r} must be 0..3, got {status.level!r}"
        ) from err
    for field, text in (("message", status.message), ("hardware_id", status.hardware_id)):
        if not isinstance(text, str):
            raise MessageBuildError(f"diagnostic {field} of {status.name!r} is not a str: {text!r}")
    values = [_diag_value(k, v, status.name) for k, v in status.values.items()]
    return msg_class("diagnostic_msgs/msg/DiagnosticStatus")(
        level=int(level),
        name=status.name,
        message=status.message,
        hardware_id=status.hardware_id,
        values=values,
    )


def diagnostic_array(stamp: int, statuses: Sequence[DiagStatus], frame_id: str = "") -> Any:
    """``diagnostic_msgs/DiagnosticArray`` from :class:`DiagStatus` records.

    Args:
        stamp: ROS time, integer ns.
        statuses: One record per component, published in this order.
        frame_id: Header frame; empty by convention for diagnostics.

    Returns:
        ``diagnostic_msgs/msg/DiagnosticArray`` dataclass; values as strings (floats with
        ``repr``, so they read back exactly).

    Raises:
        MessageBuildError: bad stamp, level outside 0..3, empty name or key, NaN/inf value,
            value of another type.
    """
    if not isinstance(frame_id, str):
        raise MessageBuildError(f"frame_id must be a string, got {frame_id!r}")
    hdr = msg_class("std_msgs/msg/Header")(stamp=_time(stamp), frame_id=frame_id)
    return msg_class("diagnostic_msgs/msg/DiagnosticArray")(
        header=hdr, status=[_diag_status(s) for s in statuses]
    )


#: The name docs/architecture.md lists for :func:`diagnostic_array`.
diagnostics = diagnostic_array


def clock(stamp: int) -> Any:
    """``rosgraph_msgs/Clock`` for ``/clock`` (sim time).

    Args:
        stamp: Simulated ROS time, integer ns.

    Returns:
        ``rosgraph_msgs/msg/Clock`` dataclass.

    Raises:
        MessageBuildError: bad stamp.
    """
    return msg_class("rosgraph_msgs/msg/Clock")(clock=_time(stamp))


def _marker(
    hdr: Any,
    ns: str,
    marker_id: int,
    kind: int,
    position: FloatArray,
    scale: FloatArray,
    color: FloatArray,
    text: str,
) -> Any:
    return msg_class("visualization_msgs/msg/Marker")(
        header=hdr,
        ns=ns,
        id=marker_id,
        type=kind,
        action=0,  # ADD
        pose=msg_class("geometry_msgs/msg/Pose")(
            position=_point(position), orientation=_quaternion(np.array([0.0, 0.0, 0.0, 1.0]))
        ),
        scale=_vector3(scale),
        color=msg_class("std_msgs/msg/ColorRGBA")(
            r=float(color[0]), g=float(color[1]), b=float(color[2]), a=float(color[3])
        ),
        lifetime=msg_class("builtin_interfaces/msg/Duration")(sec=0, nanosec=0),
        frame_locked=False,
        points=[],
        colors=[],
        texture_resource="",
        texture=msg_class("sensor_msgs/msg/CompressedImage")(
            header=msg_class("std_msgs/msg/Header")(
                stamp=msg_class("builtin_interfaces/msg/Time")(sec=0, nanosec=0), frame_id=""
            ),
            format="",
            data=np.zeros(0, dtype=np.uint8),
        ),
        uv_coordinates=[],
        text=text,
        mesh_resource="",
        mesh_file=msg_class("visualization_msgs/msg/MeshFile")(
            filename="", data=np.zeros(0, dtype=np.uint8)
        ),
        mesh_use_embedded_materials=False,
    )


def beacon_markers(
    stamp: int,
    frame_id: str,
    beacon_ids: Any,
    positions: Any,
    diameter: float = 0.1,
    color: Sequence[float] = (1.0, 0.6, 0.0, 1.0),
    ns: str = "visnav_beacons",
) -> Any:
    """``visualization_msgs/MarkerArray``: a sphere and a text id per beacon.

    Spheres are in namespace ``ns`` and labels in ``ns + "/ids"``, both with
    ``marker id = beacon id``; the label sits one diameter above the sphere (+z of the
    target frame) with text height = diameter. Lifetime 0 (until replaced).

    Args:
        stamp: ROS time, integer ns.
        frame_id: Target frame the positions are in.
        beacon_ids: Beacon identifiers, ``(N,)`` non-negative integers, unique, within int32.
        positions: Beacon positions in ``frame_id``, m, ``(N, 3)``.
        diameter: Sphere diameter, m, > 0.
        color: RGBA of the spheres, each in 0..1; labels are white.
        ns: Marker namespace, non-empty.

    Returns:
        ``visualization_msgs/msg/MarkerArray`` dataclass with ``2 N`` markers.

    Raises:
        MessageBuildError: bad stamp, frame, shapes, ids, diameter, colour or NaN/inf.
    """
    hdr = header(stamp, frame_id)
    ids = np.asarray(beacon_ids)
    if ids.ndim != 1 or (ids.size and not np.issubdtype(ids.dtype, np.integer)):
        raise MessageBuildError(f"beacon_ids must be a 1-D integer array, got {beacon_ids!r}")
    if ids.size and (ids.min() < 0 or ids.max() > _INT32_MAX):
        raise MessageBuildError(f"beacon_ids must be within 0..{_INT32_MAX}: {beacon_ids!r}")
    if np.unique(ids).size != ids.size:
        raise MessageBuildError(f"beacon_ids must be unique: {beacon_ids!r}")
    pos = _array(positions, (ids.size, 3), "positions")
    d = float(diameter)
    if not math.isfinite(d) or d <= 0.0:
        raise MessageBuildError(f"diameter must be finite and > 0 m, got {diameter!r}")
    rgba = _array(color, (4,), "color")
    if np.any((rgba < 0.0) | (rgba > 1.0)):
        raise MessageBuildError(f"color components must be within 0..1, got {color!r}")
    if not isinstance(ns, str) or not ns:
        raise MessageBuildError(f"ns must be a non-empty string, got {ns!r}")
    sphere_scale = np.full(3, d)
    text_scale = np.array([0.0, 0.0, d])
    white = np.ones(4)
    label_pos = pos + np.array([0.0, 0.0, d])
    marker_cls = msg_class("visualization_msgs/msg/Marker")
    markers = [
        _marker(hdr, ns, int(i), marker_cls.SPHERE, p, sphere_scale, rgba, "")
        for i, p in zip(ids, pos, strict=True)
    ] + [
        _marker(
            hdr, ns + "/ids", int(i), marker_cls.TEXT_VIEW_FACING, p, text_scale, white, str(int(i))
        )
        for i, p in zip(ids, label_pos, strict=True)
    ]
    return msg_class("visualization_msgs/msg/MarkerArray")(markers=markers)


# --------------------------------------------------------------------------- CDR fast path
#
# The estimator publishes four filter messages, a GLSDC pose and a DiagnosticArray per
# epoch. Building typestore dataclasses and running the generic serializer on them
# costs far more than the filter update, so the functions below write the CDR bytes
# directly: a cached byte template per frame (encapsulation, header frame string,
# alignment padding) around the stamp and the packed float64 values, and for the
# diagnostics a cached layout of the key/value list.
#
# The numbers are computed by the same numpy operations, on the same array layouts, as
# the builders above (``_quat_jacobian`` is the operation sequence of
# :func:`~visnav_msgs_py.attitude.mrp_to_quat` and
# :func:`~visnav_msgs_py.attitude.ros_orientation_jacobian` without their input checks),
# so the bytes equal ``serialize(builder(...), msgtype)`` exactly. They work on a stack
# of K epochs at once: an elementwise operation gives each epoch what it gives alone,
# and a stacked ``matmul`` multiplies each (3, 3), (6, 6) or (12, 12) slice by the same
# BLAS call as a single product, so K = 1 (the live node) and K = 64 (the offline tool)
# give identical bytes, at a numpy-call overhead shared by the K epochs. Any input the
# fast path does not accept as valid is handed to the builders, which raise the usual
# :class:`MessageBuildError` (or serialize what they accept).

#: CDR encapsulation header of little-endian plain CDR (as rosbags and rmw write it).
_CDR_LE = b"\x00\x01\x00\x00"
_TIME = struct.Struct("<iI")
_EYE3 = np.eye(3)
_EYE3.flags.writeable = False


class _SlowPathError(Exception):
    """Internal: the fast path does not take this input; the builders decide."""


class FilterMessagesCdr(NamedTuple):
    """CDR bytes of one filter epoch's messages (SPEC §2).

    Attributes:
        pose: ``geometry_msgs/msg/PoseStamped``.
        twist: ``geometry_msgs/msg/Twist``.
        odom: ``nav_msgs/msg/Odometry``.
        pose_cov: ``geometry_msgs/msg/PoseWithCovarianceStamped`` over the ``[p, σ]`` block.
    """

    pose: bytes
    twist: bytes
    odom: bytes
    pose_cov: bytes


def _cdr_string(text: str, pos: int) -> tuple[bytes, int]:
    """CDR string at body offset ``pos`` (4-aligned first); returns (bytes, end offset)."""
    pad = -pos % 4
    raw = text.encode() + b"\x00"
    chunk = b"\x00" * pad + struct.pack("<I", len(raw)) + raw
    return chunk, pos + len(chunk)


@lru_cache(maxsize=32)
def _frames_tail(frame_id: str, child_frame_id: str | None) -> bytes:
    """Bytes after ``header.stamp`` up to the first float64 (8-aligned).

    Holds ``header.frame_id``, then ``child_frame_id`` when given (Odometry).
    """
    chunk, pos = _cdr_string(frame_id, 8)
    if child_frame_id is not None:
        child, pos = _cdr_string(child_frame_id, pos)
        chunk += child
    return chunk + b"\x00" * (-pos % 8)


def _frame_ok(frame_id: object) -> str:
    if not isinstance(frame_id, str) or not frame_id:
        raise _SlowPathError
    return frame_id


_STAMP_HEAD = struct.Struct("<4siI")  # encapsulation, header.stamp.sec, .nanosec


def _stamp_head(stamp: object) -> bytes:
    """Encapsulation and ``header.stamp`` bytes of a valid stamp (integer ns)."""
    if stamp.__class__ is not int or not 0 <= stamp <= _MAX_NS:
        raise _SlowPathError
    sec, nanosec = divmod(stamp, _NS_PER_S)
    return _STAMP_HEAD.pack(_CDR_LE, sec, nanosec)


def _sq(v: FloatArray) -> FloatArray:
    """``np.sum(v * v, axis=-1, keepdims=True)``, as :mod:`visnav_msgs_py.attitude` sums."""
    out: FloatArray = np.add.reduce(v * v, axis=-1, keepdims=True)
    return out


def _quat_jacobian(s: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Quaternions ``(K, 4)`` and orientation Jacobians ``J`` ``(K, 3, 3)`` of finite MRPs.

    Operation for operation :func:`~visnav_msgs_py.attitude.mrp_to_quat` (canonical set
    ``c``: ``q = [2c, 1 − cᵀc] / (1 + cᵀc)``) and
    :func:`~visnav_msgs_py.attitude.ros_orientation_jacobian`
    (``J = 4 Aᵀ(σ) Bᵀ(σ) / (1 + σᵀσ)²``, ``A`` from the canonical set, ``B`` from ``σ``
    itself), sharing the canonical set and the squared norms between the two.

    Args:
        s: MRPs ``σ`` of ``A`` (target → sensor), ``(K, 3)``, finite.
    """
    s2 = _sq(s)
    outside = s2 > 1.0
    safe = np.where(outside, s2, 1.0)
    c = np.where(outside, -s / safe, s)
    c2 = _sq(c)
    quat = np.concatenate((2.0 * c, 1.0 - c2), axis=-1) / (1.0 + c2)
    k = _skew(c)
    c2m = c2[..., None]
    a = _EYE3 + (8.0 * (k @ k) - 4.0 * (1.0 - c2m) * k) / (1.0 + c2m) ** 2
    s2m = s2[..., None]
    b = (1.0 - s2m) * _EYE3 + 2.0 * _skew(s) + 2.0 * (s[..., :, None] * s[..., None, :])
    jac = 4.0 * np.swapaxes(a, -1, -2) @ np.swapaxes(b, -1, -2) / (1.0 + s2m) ** 2
    return quat, jac


def _map_cov_stack(J: FloatArray, p: FloatArray) -> FloatArray:
    """:func:`_map_cov` of each epoch: ``T p Tᵀ`` symmetrized, ``T = blockdiag(I₃, J, I)``.

    Args:
        J: orientation Jacobians, ``(K, 3, 3)``.
        p: symmetric covariances, ``(K, n, n)``, ``n`` 6 or 12.
    """
    count, n = p.shape[0], p.shape[-1]
    t = np.zeros((count, n, n))
    idx = np.arange(n)
    t[:, idx, idx] = 1.0
    t[:, 3:6, 3:6] = J
    out = t @ p @ np.swapaxes(t, -1, -2)
    result: FloatArray = 0.5 * (out + np.swapaxes(out, -1, -2))
    return result


def _floored_stack(p: FloatArray) -> FloatArray:
    """:func:`_floored` of each ``(n, n)`` slice: the diagonal at least ``COVARIANCE_FLOOR``."""
    out = p.copy()
    idx = np.arange(p.shape[-1])
    out[:, idx, idx] = np.maximum(out[:, idx, idx], COVARIANCE_FLOOR)
    return out


#: Float64 values of one filter epoch's messages, in the order
#: :func:`filter_messages_from_values` lays them out: position (3), quaternion (4), odometry
#: pose covariance (36), velocity (3), rate (3), odometry twist covariance (36),
#: ``pose_cov`` covariance (36).
FILTER_VALUES = 121

#: Float64 values of one ``PoseWithCovarianceStamped`` (:func:`pose_values_cdr`): position
#: (3), quaternion (4), covariance (36).
POSE_VALUES = 43


def _both_stack(
    frame: str,
    child: str,
    filter_rows: tuple[list[bytes], FloatArray, FloatArray, FloatArray, FloatArray, FloatArray],
    pose_rows: tuple[list[bytes], FloatArray, FloatArray, FloatArray],
) -> tuple[list[FilterMessagesCdr], list[bytes]]:
    """The filter messages and the ``PoseWithCovarianceStamped`` of validated stacks.

    ``filter_rows`` are ``(heads, p, σ, v, ω, P12)`` of ``K`` epochs, ``pose_rows``
    ``(heads, p, σ, P6)`` of ``M`` poses. The quaternions and Jacobians of all ``K + M``
    attitudes come from one :func:`_quat_jacobian`, and the ``(6, 6)`` maps of the
    filters' ``[p, σ]`` blocks and of the poses from one :func:`_map_cov_stack`.
    """
    heads, p, s, v, w, P = filter_rows
    pose_heads, gp, gs, gP = pose_rows
    count, poses = p.shape[0], gp.shape[0]
    quat, jac = _quat_jacobian(np.concatenate((s, gs)))
    cov12 = 0.5 * (P + np.swapaxes(P, -1, -2))
    # 0.5 (P + Pᵀ) is elementwise, so its [p, σ] block is what _covariance makes of
    # P[:6, :6]; a contiguous copy, as that one is.
    cov6 = np.concatenate((cov12[:, :6, :6], 0.5 * (gP + np.swapaxes(gP, -1, -2))))
    m12 = _map_cov_stack(jac[:count], cov12)
    m6 = _floored_stack(_map_cov_stack(jac, cov6)).reshape(count + poses, 36)
    values = np.concatenate(
        (
            p,  # 0: pose (position, quaternion): 7
            quat[:count],
            _floored_stack(m12[:, :6, :6]).reshape(count, 36),  # 7: odom pose covariance
            v,  # 43: twist (v, ω): 6
            w,
            _floored_stack(m12[:, 6:, 6:]).reshape(count, 36),  # 49: odom twist covariance
            m6[:count],  # 85: pose_cov
        ),
        axis=1,
    )
    raw = values.astype("<f8", copy=False).tobytes()
    pose_tail = _frames_tail(frame, None)
    odom_tail = _frames_tail(frame, child)
    row = 8 * FILTER_VALUES
    filt = [
        _filter_bytes(head, pose_tail, odom_tail, raw[i * row : (i + 1) * row])
        for i, head in enumerate(heads)
    ]
    pose_raw = (
        np.concatenate((gp, quat[count:], m6[count:]), axis=1).astype("<f8", copy=False).tobytes()
    )
    row = 8 * 43
    return filt, [
        head + pose_tail + pose_raw[i * row : (i + 1) * row] for i, head in enumerate(pose_heads)
    ]


def filter_messages_from_values(
    stamp: int, frame_id: str, child_frame_id: str, values: bytes
) -> FilterMessagesCdr:
    """The four filter messages of one epoch from their float64 values, already computed.

    It is the byte layout of :func:`filter_messages_cdr` without its arithmetic, for a
    caller that computes the published numbers itself (quaternion, mapped and floored
    covariances as :func:`odometry` and :func:`pose_with_covariance` define them).

    Args:
        stamp: ROS time, integer ns.
        frame_id: Parent (target) frame.
        child_frame_id: Child (sensor) frame of the odometry.
        values: the :data:`FILTER_VALUES` little-endian float64 values (968 bytes).

    Raises:
        MessageBuildError: a stamp or frame id :func:`filter_messages_cdr` refuses, or
            ``values`` of the wrong length.
    """
    if len(values) != 8 * FILTER_VALUES:
        raise MessageBuildError(f"{len(values)} value bytes; {8 * FILTER_VALUES} expected")
    head, frame, child = _checked_head(stamp, frame_id, child_frame_id)
    return _filter_bytes(head, _frames_tail(frame, None), _frames_tail(frame, child), values)


def _filter_bytes(
    head: bytes, pose_tail: bytes, odom_tail: bytes, values: bytes
) -> FilterMessagesCdr:
    """The four messages from the stamp bytes, the frame tails (:func:`_frames_tail`) and
    the :data:`FILTER_VALUES` values: pose (0:56), twist (344:392), odometry (0:680),
    ``pose_cov`` (the pose, then 680:968)."""
    pose = values[:56]
    return FilterMessagesCdr(
        head + pose_tail + pose,
        _CDR_LE + values[344:392],
        head + odom_tail + values[:680],
        head + pose_tail + pose + values[680:],
    )


def frame_tails(frame_id: str, child_frame_id: str) -> tuple[bytes, bytes]:
    """The bytes after ``header.stamp`` up to the first value of a stamped pose message
    (``PoseStamped``, ``PoseWithCovarianceStamped``) and of an ``Odometry``.

    They are the frame ids as :func:`filter_messages_from_values` and
    :func:`pose_values_cdr` write them, for a caller that lays out many messages itself.

    Raises:
        MessageBuildError: a frame id those functions refuse.
    """
    _, frame, child = _checked_head(0, frame_id, child_frame_id)
    return _frames_tail(frame, None), _frames_tail(frame, child)


def pose_values_cdr(stamp: int, frame_id: str, values: bytes) -> bytes:
    """``PoseWithCovarianceStamped`` bytes from its :data:`POSE_VALUES` float64 values.

    Raises:
        MessageBuildError: as :func:`filter_messages_from_values`.
    """
    if len(values) != 8 * POSE_VALUES:
        raise MessageBuildError(f"{len(values)} value bytes; {8 * POSE_VALUES} expected")
    head, frame, _ = _checked_head(stamp, frame_id, frame_id)
    return head + _frames_tail(frame, None) + values


def _checked_head(stamp: int, frame_id: str, child_frame_id: str) -> tuple[bytes, str, str]:
    """Encapsulation and stamp bytes, and the two frame ids, checked as the builders do."""
    try:
        head = _stamp_head(stamp)
    except _SlowPathError:
        sec, nanosec = divmod(check_stamp(stamp), _NS_PER_S)  # raises for an invalid stamp
        head = _STAMP_HEAD.pack(_CDR_LE, sec, nanosec)
    try:
        return head, _frame_ok(frame_id), _frame_ok(child_frame_id)
    except _SlowPathError:
        raise MessageBuildError(
            f"frame ids must be non-empty strings, got {frame_id!r} and {child_frame_id!r}"
        ) from None


_NO_ROWS = np.zeros((0, 3))
_NO_COV6 = np.zeros((0, 6, 6))
_NO_COV12 = np.zeros((0, 12, 12))


def _filter_stack(
    heads: list[bytes],
    frame: str,
    child: str,
    p: FloatArray,
    s: FloatArray,
    v: FloatArray,
    w: FloatArray,
    P: FloatArray,
) -> list[FilterMessagesCdr]:
    """The four filter messages of K validated epochs (see :func:`filter_messages_cdr`)."""
    return _both_stack(frame, child, (heads, p, s, v, w, P), ([], _NO_ROWS, _NO_ROWS, _NO_COV6))[0]


def _pose_cov_stack(
    heads: list[bytes], frame: str, p: FloatArray, s: FloatArray, P: FloatArray
) -> list[bytes]:
    """``PoseWithCovarianceStamped`` bytes of K validated epochs."""
    return _both_stack(
        frame, frame, ([], _NO_ROWS, _NO_ROWS, _NO_ROWS, _NO_ROWS, _NO_COV12), (heads, p, s, P)
    )[1]


def _filter_slow(
    stamp: Any,
    frame_id: Any,
    child_frame_id: Any,
    position: Any,
    sigma: Any,
    velocity: Any,
    omega: Any,
    P12: Any,
) -> FilterMessagesCdr:
    """The four filter messages through the builders and the generic serializer."""
    # The builders in the order the messages were always built, so the first invalid
    # value is reported as before.
    pose_b = serialize(pose_stamped(stamp, frame_id, position, sigma), POSE_STAMPED)
    odom_b = serialize(
        odometry(stamp, frame_id, child_frame_id, position, sigma, velocity, omega, P12),
        ODOMETRY,
    )
    pose_cov_b = serialize(
        pose_with_covariance(stamp, frame_id, position, sigma, np.asarray(P12)[:6, :6]),
        POSE_COV_STAMPED,
    )
    return FilterMessagesCdr(pose_b, serialize(twist(velocity, omega), TWIST), odom_b, pose_cov_b)


def _row(value: Any, shape: tuple[int, ...]) -> FloatArray:
    """One epoch's ``value`` as a float64 ``(1, *shape)`` stack (a wrong shape: slow path)."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise _SlowPathError from err
    if arr.shape != shape:
        raise _SlowPathError
    return arr.reshape(1, *shape)


def _stack(value: Any, count: int, shape: tuple[int, ...]) -> FloatArray:
    """``value`` as a float64 ``(count, *shape)`` stack (a wrong shape: slow path)."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise _SlowPathError from err
    if arr.shape != (count, *shape):
        raise _SlowPathError
    return arr


def _valid_rows(cov: FloatArray, *arrays: FloatArray) -> npt.NDArray[np.bool_]:
    """Epochs whose values are all finite and whose covariance diagonal is non-negative."""
    count = cov.shape[0]
    flat = np.concatenate([cov.reshape(count, -1), *arrays], axis=1)
    ok: npt.NDArray[np.bool_] = np.isfinite(flat).all(axis=1)
    ok &= ~(np.diagonal(cov, axis1=-2, axis2=-1) < 0.0).any(axis=-1)
    return ok


_POSE_VALUES = struct.Struct("<7d")


def pose_stamped_cdr(stamp: int, frame_id: str, position: Any, sigma: Any) -> bytes:
    """CDR bytes of :func:`pose_stamped` for one pose, built from Python floats.

    The bytes equal ``serialize(pose_stamped(stamp, frame_id, position, sigma))`` and the
    ``pose`` of :func:`filter_messages_cdr`: the quaternion is computed operation for
    operation as :func:`~visnav_msgs_py.attitude.mrp_to_quat` computes it (canonical set
    ``c``, ``q = [2c, 1 − cᵀc] / (1 + cᵀc)``). It costs a few microseconds, so a node can
    publish the pose before it renders its other messages.

    Args:
        stamp: ROS time, integer ns.
        frame_id: Parent (target) frame.
        position: Sensor position in the target frame, m, ``(3,)``.
        sigma: MRPs of ``A``, ``(3,)``.

    Raises:
        MessageBuildError: as :func:`pose_stamped`.
    """
    try:
        head = _stamp_head(stamp)
        frame = _frame_ok(frame_id)
        p0, p1, p2 = (float(v) for v in position)
        s0, s1, s2 = (float(v) for v in sigma)
        values = (p0, p1, p2, s0, s1, s2)
        if not all(math.isfinite(v) for v in values):
            raise _SlowPathError
    except (_SlowPathError, TypeError, ValueError):
        return serialize(
            pose_stamped(stamp, frame_id, position, sigma), "geometry_msgs/msg/PoseStamped"
        )
    ss = s0 * s0 + s1 * s1 + s2 * s2
    if ss > 1.0:
        s0, s1, s2 = -s0 / ss, -s1 / ss, -s2 / ss
        ss = s0 * s0 + s1 * s1 + s2 * s2
    den = 1.0 + ss
    quat = (2.0 * s0 / den, 2.0 * s1 / den, 2.0 * s2 / den, (1.0 - ss) / den)
    return head + _frames_tail(frame, None) + _POSE_VALUES.pack(p0, p1, p2, *quat)


def filter_messages_cdr(
    stamp: int,
    frame_id: str,
    child_frame_id: str,
    position: Any,
    sigma: Any,
    velocity: Any,
    omega: Any,
    P12: Any,
) -> FilterMessagesCdr:
    """CDR bytes of ``pose``, ``twist``, ``odom`` and ``pose_cov`` for one filter estimate.

    The bytes equal ``serialize(pose_stamped(stamp, frame_id, position, sigma))``,
    ``serialize(twist(velocity, omega))``, ``serialize(odometry(stamp, frame_id,
    child_frame_id, position, sigma, velocity, omega, P12))`` and
    ``serialize(pose_with_covariance(stamp, frame_id, position, sigma, P12[:6, :6]))``.

    Args:
        stamp: ROS time, integer ns.
        frame_id: Parent (target) frame.
        child_frame_id: Child (sensor) frame of the odometry.
        position: Sensor position in the target frame, m, ``(3,)``.
        sigma: MRPs of ``A``, ``(3,)``.
        velocity: Sensor-frame velocity, m/s, ``(3,)``.
        omega: Sensor-frame angular rate, rad/s, ``(3,)``.
        P12: Covariance of ``[p, σ, v, ω]``, ``(12, 12)``.

    Returns:
        The four messages' bytes.

    Raises:
        MessageBuildError: as the builders (bad stamp, frames, shapes, non-finite values,
            negative variance, invalid MRP).
    """
    try:
        head = _stamp_head(stamp)
        frame, child = _frame_ok(frame_id), _frame_ok(child_frame_id)
        p, s = _row(position, (3,)), _row(sigma, (3,))
        v, w = _row(velocity, (3,)), _row(omega, (3,))
        P = _row(P12, (12, 12))
        if not _valid_rows(P, p, s, v, w)[0]:
            raise _SlowPathError
    except _SlowPathError:
        return _filter_slow(stamp, frame_id, child_frame_id, position, sigma, velocity, omega, P12)
    return _filter_stack([head], frame, child, p, s, v, w, P)[0]


def filter_messages_cdr_many(
    stamps: Sequence[int],
    frame_id: str,
    child_frame_id: str,
    positions: Any,
    sigmas: Any,
    velocities: Any,
    omegas: Any,
    P12s: Any,
) -> list[FilterMessagesCdr]:
    """:func:`filter_messages_cdr` of K epochs at once: the same bytes, epoch by epoch.

    Args:
        stamps: ROS times, integer ns, one per epoch.
        frame_id: Parent (target) frame.
        child_frame_id: Child (sensor) frame of the odometry.
        positions: ``(K, 3)`` sensor positions, target frame, m.
        sigmas: ``(K, 3)`` MRPs of ``A``.
        velocities: ``(K, 3)`` sensor-frame velocities, m/s.
        omegas: ``(K, 3)`` sensor-frame angular rates, rad/s.
        P12s: ``(K, 12, 12)`` covariances of ``[p, σ, v, ω]``.

    Returns:
        Each epoch's four messages, in order.

    Raises:
        MessageBuildError: an epoch is invalid (the first one, as
            :func:`filter_messages_cdr` reports it).
    """
    count = len(stamps)
    try:
        frame, child = _frame_ok(frame_id), _frame_ok(child_frame_id)
        p, s = _stack(positions, count, (3,)), _stack(sigmas, count, (3,))
        v, w = _stack(velocities, count, (3,)), _stack(omegas, count, (3,))
        P = _stack(P12s, count, (12, 12))
    except _SlowPathError:
        return [
            filter_messages_cdr(
                stamps[i], frame_id, child_frame_id, positions[i], sigmas[i], velocities[i],
                omegas[i], P12s[i],
            )
            for i in range(count)
        ]
    if count == 0:
        return []
    heads: list[bytes | None] = []
    for stamp in stamps:
        try:
            heads.append(_stamp_head(stamp))
        except _SlowPathError:
            heads.append(None)
    ok = _valid_rows(P, p, s, v, w).tolist()
    rows = [i for i in range(count) if ok[i] and heads[i] is not None]
    good = [h for h in heads if h is not None]
    if len(rows) == count:
        return _filter_stack(good, frame, child, p, s, v, w, P)
    fast = dict(
        zip(
            rows,
            _filter_stack(
                [heads[i] or b"" for i in rows], frame, child, p[rows], s[rows], v[rows],
                w[rows], P[rows],
            ) if rows else [],
            strict=True,
        )
    )
    return [
        fast[i] if i in fast
        else _filter_slow(stamps[i], frame_id, child_frame_id, p[i], s[i], v[i], w[i], P[i])
        for i in range(count)
    ]


def pose_with_covariance_cdr(
    stamp: int, frame_id: str, position: Any, sigma: Any, P6: Any
) -> bytes:
    """CDR bytes of :func:`pose_with_covariance` (``PoseWithCovarianceStamped``).

    Args:
        stamp: ROS time, integer ns.
        frame_id: Parent (target) frame.
        position: Sensor position in ``frame_id``, m, ``(3,)``.
        sigma: MRPs of ``A``, ``(3,)``.
        P6: Covariance of ``[p (m), σ (additive MRP)]``, ``(6, 6)``.

    Returns:
        Bytes equal to ``serialize(pose_with_covariance(...), POSE_COV_STAMPED)``.

    Raises:
        MessageBuildError: as :func:`pose_with_covariance`.
    """
    try:
        head = _stamp_head(stamp)
        frame = _frame_ok(frame_id)
        p, s, P = _row(position, (3,)), _row(sigma, (3,)), _row(P6, (6, 6))
        if not _valid_rows(P, p, s)[0]:
            raise _SlowPathError
    except _SlowPathError:
        return serialize(
            pose_with_covariance(stamp, frame_id, position, sigma, P6), POSE_COV_STAMPED
        )
    return _pose_cov_stack([head], frame, p, s, P)[0]


def pose_with_covariance_cdr_many(
    stamps: Sequence[int], frame_id: str, positions: Any, sigmas: Any, P6s: Any
) -> list[bytes]:
    """:func:`pose_with_covariance_cdr` of K epochs at once: the same bytes, epoch by epoch.

    Args:
        stamps: ROS times, integer ns, one per epoch.
        frame_id: Parent (target) frame.
        positions: ``(K, 3)`` sensor positions in ``frame_id``, m.
        sigmas: ``(K, 3)`` MRPs of ``A``.
        P6s: ``(K, 6, 6)`` covariances of ``[p (m), σ (additive MRP)]``.

    Returns:
        Each epoch's message bytes, in order.

    Raises:
        MessageBuildError: an epoch is invalid (the first one, as
            :func:`pose_with_covariance_cdr` reports it).
    """
    count = len(stamps)
    try:
        frame = _frame_ok(frame_id)
        p, s = _stack(positions, count, (3,)), _stack(sigmas, count, (3,))
        P = _stack(P6s, count, (6, 6))
    except _SlowPathError:
        return [
            pose_with_covariance_cdr(stamps[i], frame_id, positions[i], sigmas[i], P6s[i])
            for i in range(count)
        ]
    if count == 0:
        return []
    heads: list[bytes | None] = []
    for stamp in stamps:
        try:
            heads.append(_stamp_head(stamp))
        except _SlowPathError:
            heads.append(None)
    ok = _valid_rows(P, p, s).tolist()
    rows = [i for i in range(count) if ok[i] and heads[i] is not None]
    if len(rows) == count:
        return _pose_cov_stack([h or b"" for h in heads], frame, p, s, P)
    fast = dict(
        zip(
            rows,
            _pose_cov_stack([heads[i] or b"" for i in rows], frame, p[rows], s[rows], P[rows])
            if rows else [],
            strict=True,
        )
    )
    return [
        fast[i] if i in fast
        else serialize(
            pose_with_covariance(stamps[i], frame_id, p[i], s[i], P[i]), POSE_COV_STAMPED
        )
        for i in range(count)
    ]


# --------------------------------------------------------------------------- diagnostics
#
# A DiagnosticArray is header.stamp, header.frame_id, then per status: level (uint8),
# name, message, hardware_id, and the key/value list (a uint32 count, then key and
# value strings). Every item but the level byte is 4-aligned, so within a status each
# string can carry its own padding to 4; the level byte follows the previous status's
# last string directly and the message ends without padding.
#
# The text is built as one ``str`` whose characters are the message's bytes (Latin-1:
# one character per byte), and encoded once. Strings enter as their UTF-8 bytes read as
# Latin-1 (ASCII unchanged). The list of keys, and which values are strings and which
# numbers, is fixed per estimator mode, so its layout (a %-template holding the key
# strings, and where each value goes) is cached. Numbers are formatted by one ``repr``
# of a list: ``str`` of an int or bool and ``repr`` of a float, as :func:`_diag_value`
# formats them; a non-finite float (``inf``, ``nan``, the only reprs with an ``n``)
# leaves the fast path, and the builders raise.

_TEXT_U32 = struct.Struct("<I")
#: Length prefix (``n + 1``) and NUL plus padding to 4 of a string of ``n < 256`` bytes.
_LEN_TEXT = [_TEXT_U32.pack(n + 1).decode("latin-1") for n in range(256)]
_END_TEXT = ["\x00" * (1 + (-(n + 1)) % 4) for n in range(256)]
_NUMBER_TYPES = frozenset((int, bool, float))


def _latin(text: str) -> str:
    """``text``'s UTF-8 bytes as a Latin-1 ``str`` (one character per byte)."""
    return text if text.isascii() else text.encode().decode("latin-1")


def _string_text(text: str) -> str:
    """A CDR string (4-aligned) with its padding to 4, as Latin-1 text."""
    raw = _latin(text)
    n = len(raw)
    return _TEXT_U32.pack(n + 1).decode("latin-1") + raw + "\x00" * (1 + (-(n + 1)) % 4)


class _DiagLayout(NamedTuple):
    """How the values of one key list with one pattern of value types are written."""

    template: str  # the key/value list with three %s per value (length, text, end)
    order: Callable[[Sequence[str]], Any]  # (string texts + number texts) -> value order
    strings: Callable[[Sequence[Any]], Any]  # values -> the string values
    numbers: Callable[[Sequence[Any]], Any]  # values -> the numeric values
    n_strings: int
    n_numbers: int


_DIAG_LAYOUTS: dict[tuple[tuple[str, ...], tuple[type, ...]], _DiagLayout] = {}
_DIAG_LAYOUTS_MAX = 64


def _getter(indexes: list[int]) -> Callable[[Sequence[Any]], Any]:
    """``seq -> tuple(seq[i] for i in indexes)`` (a C-level :func:`operator.itemgetter`)."""
    if not indexes:
        return lambda _seq: ()
    if len(indexes) == 1:
        only = indexes[0]
        return lambda seq: (seq[only],)
    return itemgetter(*indexes)


def _diag_layout(keys: tuple[str, ...], types: tuple[type, ...]) -> _DiagLayout:
    """The cached :class:`_DiagLayout` of a key list and value types (slow path if invalid)."""
    layout = _DIAG_LAYOUTS.get((keys, types))
    if layout is not None:
        return layout
    if any(not isinstance(k, str) or not k for k in keys):
        raise _SlowPathError
    if any(t is not str and t not in _NUMBER_TYPES for t in types):
        raise _SlowPathError
    strings = [i for i, t in enumerate(types) if t is str]
    numbers = [i for i, t in enumerate(types) if t is not str]
    where = {i: j for j, i in enumerate(strings + numbers)}
    template = "".join(_string_text(k).replace("%", "%%") + "%s%s%s" for k in keys)
    layout = _DiagLayout(
        template,
        _getter([where[i] for i in range(len(keys))]),
        _getter(strings),
        _getter(numbers),
        len(strings),
        len(numbers),
    )
    if len(_DIAG_LAYOUTS) >= _DIAG_LAYOUTS_MAX:
        _DIAG_LAYOUTS.pop(next(iter(_DIAG_LAYOUTS)))
    _DIAG_LAYOUTS[(keys, types)] = layout
    return layout


def _status_text(status: object) -> tuple[int, str, int]:
    """One status as ``(level, text from name on, trailing padding)``, or slow path."""
    if status.__class__ is not DiagStatus:
        raise _SlowPathError
    name, level, message, hardware_id, values = status
    if (
        name.__class__ is not str
        or not name
        or message.__class__ is not str
        or hardware_id.__class__ is not str
        or not isinstance(level, int)
        or isinstance(level, bool)
        or not 0 <= level <= 3
    ):
        raise _SlowPathError
    vals = tuple(values.values())
    layout = _diag_layout(tuple(values), tuple(map(type, vals)))
    strings = layout.strings(vals)
    if layout.n_strings and not "".join(strings).isascii():
        strings = tuple(map(_latin, strings))
    if layout.n_numbers:
        listed = repr(list(layout.numbers(vals)))
        if "n" in listed:
            raise _SlowPathError  # inf or nan: the builders reject it
        texts = layout.order((*strings, *listed[1:-1].split(", ")))
    else:
        texts = layout.order(strings)
    lengths = list(map(len, texts))
    body = layout.template % tuple(
        chain.from_iterable(
            zip(
                map(_LEN_TEXT.__getitem__, lengths),
                texts,
                map(_END_TEXT.__getitem__, lengths),
                strict=True,
            )
        )
    )
    head = (
        _string_text(name)
        + _string_text(message)
        + _string_text(hardware_id)
        + _TEXT_U32.pack(len(vals)).decode("latin-1")
    )
    trailing = len(_END_TEXT[lengths[-1]]) - 1 if lengths else 0
    return int(level), head + body, trailing


def diagnostic_array_cdr(
    stamp: int, statuses: Sequence[DiagStatus], frame_id: str = ""
) -> bytes:
    """CDR bytes of :func:`diagnostic_array` (``diagnostic_msgs/msg/DiagnosticArray``).

    Args:
        stamp: ROS time, integer ns.
        statuses: One record per component, published in this order.
        frame_id: Header frame; empty by convention for diagnostics.

    Returns:
        Bytes equal to ``serialize(diagnostic_array(stamp, statuses, frame_id),
        DIAGNOSTIC_ARRAY)``.

    Raises:
        MessageBuildError: as :func:`diagnostic_array`.
    """
    try:
        if frame_id.__class__ is not str:
            raise _SlowPathError
        head = _stamp_head(stamp)
        text = _string_text(frame_id) + _TEXT_U32.pack(len(statuses)).decode("latin-1")
        trailing = 0
        for status in statuses:
            level, body, after = _status_text(status)
            if trailing:
                text = text[:-trailing]
            text += chr(level) + "\x00" * ((trailing - 1) % 4) + body
            trailing = after
        if trailing:
            text = text[:-trailing]
        return head + text.encode("latin-1")
    except (_SlowPathError, IndexError, UnicodeError, TypeError, AttributeError, ValueError):
        pass
    return serialize(diagnostic_array(stamp, statuses, frame_id), DIAGNOSTIC_ARRAY)
