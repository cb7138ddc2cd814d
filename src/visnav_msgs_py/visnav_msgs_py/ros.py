"""The rclpy layer: typestore ↔ rclpy message conversion and the project's QoS profiles.

Pure code builds :data:`visnav_msgs_py.types.TYPESTORE` dataclasses; nodes convert them
to rclpy messages (and back) through their common CDR form, so both sides agree byte for
byte. QoS follows SPEC §2: measurement topics (``los``, ``imu``) are reliable by default
with a ``sensor_data`` (best-effort, REP-2003) alternative for subscribers; outputs are
reliable with depth 100 (:data:`OUTPUT_DEPTH`) unless a node is given another.
"""

from __future__ import annotations

import importlib
import signal
import sys
from collections.abc import Callable, Mapping, Sequence
from functools import lru_cache
from types import FrameType, TracebackType
from typing import Any, Protocol, TypeVar

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from rclpy.serialization import deserialize_message, serialize_message
from rclpy.signals import SignalHandlerOptions

from visnav_msgs_py.cdr import deserialize, serialize

__all__ = [
    "EXIT_BAD_PARAMETER",
    "MEASUREMENT_QOS_NAMES",
    "StopSignals",
    "from_rclpy",
    "measurement_qos",
    "msgtype_of",
    "offered_qos_profile",
    "output_qos",
    "rclpy_class",
    "run_node",
    "to_rclpy",
]

def _duration(value: Any) -> dict[str, int]:
    """``{sec, nsec}`` of an rclpy Duration (rmw_time_t as rosbag2 writes it)."""
    sec, nsec = divmod(int(value.nanoseconds), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def offered_qos_profile(profile: QoSProfile) -> dict[str, Any]:
    """A publisher's QoS as rosbag2 (metadata version 9, ROS 2 Jazzy) records it.

    Args:
        profile: e.g. ``node.get_publishers_info_by_topic(topic)[i].qos_profile``.

    Returns:
        ``{history, depth, reliability, durability, deadline, lifespan, liveliness,
        liveliness_lease_duration, avoid_ros_namespace_conventions}``: policies by their
        lower-case names (``"keep_last"``, ``"transient_local"``, ...), durations as
        ``{sec, nsec}`` (an infinite one is ``{sec: 9223372036, nsec: 854775807}``, rmw's
        ``RMW_DURATION_INFINITE``), for :meth:`visnav_msgs_py.bag.BagWriter.add_topic`.
    """
    return {
        "history": profile.history.name.lower(),
        "depth": int(profile.depth),
        "reliability": profile.reliability.name.lower(),
        "durability": profile.durability.name.lower(),
        "deadline": _duration(profile.deadline),
        "lifespan": _duration(profile.lifespan),
        "liveliness": profile.liveliness.name.lower(),
        "liveliness_lease_duration": _duration(profile.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(profile.avoid_ros_namespace_conventions),
    }


#: Accepted values of a node's ``measurement_qos`` parameter.
MEASUREMENT_QOS_NAMES: tuple[str, ...] = ("reliable", "sensor_data")

#: Depth hint of reliable measurement topics. The history is KEEP_ALL: a KEEP_LAST
#: reader silently overwrites the oldest unread sample when a burst outruns its callback
#: (a 5000-message burst into a depth-100 reader kept 137 of them), which would lose
#: epochs on a healthy link; KEEP_ALL keeps every sample and, at its resource limits,
#: pushes back on the writer instead.
MEASUREMENT_DEPTH = 100

#: History depth of output publishers (SPEC §2: depth >= 10). A reliable KEEP_LAST writer
#: keeps only this many unacknowledged samples per reader: a reader that lags further (a
#: recorder starved for a moment on a busy machine) loses the oldest. 100 is 1 s at
#: 100 Hz epochs and 0.25 s at the demo's 400 Hz; at 10 the demo's recorder lost 31
#: epochs of outputs in one run. Fast DDS reserves the history ahead: depth 1000 on the
#: estimator's six output writers made its process 54 MB larger (339 against 285 MB), so
#: a node that publishes faster takes a larger depth as a parameter instead
#: (``estimator_node``'s ``output_depth``; the demo's is 1 s of its epochs).
OUTPUT_DEPTH = 100


@lru_cache(maxsize=256)
def rclpy_class(msgtype: str) -> Any:
    """Return the rclpy message class of ``msgtype``.

    Args:
        msgtype: a ROS 2 type name ``"pkg/msg/Name"``, e.g. ``"sensor_msgs/msg/Imu"``.

    Raises:
        ValueError: the name is malformed or no installed package provides the type.
    """
    parts = msgtype.split("/")
    if len(parts) != 3 or not all(parts) or parts[1] not in ("msg", "srv", "action"):
        raise ValueError(f"message type must look like 'pkg/msg/Name', got {msgtype!r}")
    package, kind, name = parts
    try:
        module = importlib.import_module(f"{package}.{kind}")
        cls = getattr(module, name)
    except (ImportError, AttributeError) as err:
        raise ValueError(f"no rclpy message class for {msgtype!r}") from err
    return cls


def msgtype_of(msg: Any) -> str:
    """Return the ``"pkg/msg/Name"`` type name of an rclpy message (or message class)."""
    cls = msg if isinstance(msg, type) else type(msg)
    package = cls.__module__.split(".")[0]
    return f"{package}/msg/{cls.__name__}"


def to_rclpy(msg: Any, msgtype: str) -> Any:
    """Convert a typestore message to the equivalent rclpy message.

    Args:
        msg: a :data:`~visnav_msgs_py.types.TYPESTORE` dataclass of ``msgtype``.
        msgtype: its type name, e.g. ``"nav_msgs/msg/Odometry"``.

    Returns:
        An instance of the rclpy class of ``msgtype`` with the same field values.

    Raises:
        ValueError: ``msgtype`` has no rclpy class.
    """
    return deserialize_message(serialize(msg, msgtype), rclpy_class(msgtype))


def from_rclpy(msg: Any, msgtype: str | None = None) -> Any:
    """Convert an rclpy message to the equivalent typestore message.

    Args:
        msg: an rclpy message.
        msgtype: its type name; taken from the message's class when ``None``.

    Returns:
        The :data:`~visnav_msgs_py.types.TYPESTORE` dataclass with the same field values.
    """
    return deserialize(serialize_message(msg), msgtype or msgtype_of(msg))


def measurement_qos(name: str = "reliable") -> QoSProfile:
    """Return the QoS of a measurement (``los``, ``imu``) subscription or publisher.

    Args:
        name: ``"reliable"`` (the default: reliable, keep all, volatile) or
            ``"sensor_data"`` (rclpy's best-effort sensor-data profile, REP-2003).

    Raises:
        ValueError: ``name`` is neither of them.
    """
    if name == "reliable":
        return QoSProfile(
            history=HistoryPolicy.KEEP_ALL,
            depth=MEASUREMENT_DEPTH,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE,
        )
    if name == "sensor_data":
        return QoSProfile(
            history=qos_profile_sensor_data.history,
            depth=qos_profile_sensor_data.depth,
            reliability=qos_profile_sensor_data.reliability,
            durability=qos_profile_sensor_data.durability,
        )
    raise ValueError(
        f"measurement QoS must be one of {list(MEASUREMENT_QOS_NAMES)!r}, got {name!r}"
    )


#: The least output history depth (SPEC §2).
MIN_OUTPUT_DEPTH = 10


def output_qos(depth: int = OUTPUT_DEPTH) -> QoSProfile:
    """Return the QoS of output publishers: reliable, keep last ``depth`` (by default
    :data:`OUTPUT_DEPTH`), volatile (SPEC §2).

    Raises:
        ValueError: ``depth`` is below :data:`MIN_OUTPUT_DEPTH`.
    """
    if depth < MIN_OUTPUT_DEPTH:
        raise ValueError(f"output depth {depth!r} is below SPEC's {MIN_OUTPUT_DEPTH}")
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


class StopSignals:
    """SIGINT / SIGTERM as a request to end a node process's spin loop.

    rclpy's own handlers raise ``KeyboardInterrupt`` wherever the main thread happens to
    be: in a callback, or inside rclpy's C++ while it builds a message, where pybind11
    turns it into a ``TypeError`` (a driver stopped with SIGINT while publishing its
    diagnostics exited 1 this way). Here rclpy is initialised without its handlers, a
    signal only latches :attr:`signal`, the running callback finishes, and the loop, which
    spins in slices, ends at the next one. A second signal raises ``KeyboardInterrupt``,
    for a process that does not stop on the first.

    Use as ``with StopSignals(argv) as stop: ... while stop.running: spin_once(...)``;
    leaving the block restores the previous handlers (rclpy is shut down by the caller).
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, args: Sequence[str] | None = None) -> None:
        self.args = None if args is None else list(args)
        self.signal: int | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> StopSignals:
        rclpy.init(args=self.args, signal_handler_options=SignalHandlerOptions.NO)
        self._previous = {sig: signal.signal(sig, self._latch) for sig in self.SIGNALS}
        return self

    def __exit__(
        self,
        _type: type[BaseException] | None,
        _value: BaseException | None,
        _tb: TracebackType | None,
    ) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}

    def _latch(self, signum: int, _frame: FrameType | None) -> None:
        if self.signal is not None:
            raise KeyboardInterrupt
        self.signal = signum

    @property
    def running(self) -> bool:
        """No stop signal yet and the default context not shut down."""
        return self.signal is None and rclpy.ok()


#: Exit status of a node process that refused its parameters.
EXIT_BAD_PARAMETER = 2


class _Destroyable(Protocol):
    def destroy_node(self) -> Any: ...


NodeT = TypeVar("NodeT", bound=_Destroyable)


def run_node(
    args: Sequence[str] | None,
    name: str,
    make: Callable[[], NodeT],
    spin: Callable[[NodeT, StopSignals], None],
    refused: Mapping[type[Exception], str],
    close: Callable[[NodeT], None] | None = None,
) -> int:
    """The life of a node process: rclpy up, the node made and spun, everything closed.

    Args:
        args: the process arguments (rclpy takes its ``--ros-args``).
        name: the executable's name, for the refusal line.
        make: builds the node; it raises one of ``refused`` for bad parameters.
        spin: runs the node until ``stop.running`` is false (or its work is done).
        refused: exception type -> the words before its message on the refusal line
            (``"error: "``); the process then prints ``name: words message`` on stderr
            and exits :data:`EXIT_BAD_PARAMETER`. The first matching type wins.
        close: called with the node before it is destroyed (it may still log).

    Returns:
        The exit status: 0 after a stop signal or the end of the work.
    """
    node: NodeT | None = None
    status = 0
    with StopSignals(args) as stop:
        try:
            node = make()
            spin(node, stop)
        except tuple(refused) as err:
            words = next(w for kind, w in refused.items() if isinstance(err, kind))
            print(f"{name}: {words}{err}", file=sys.stderr, flush=True)
            status = EXIT_BAD_PARAMETER
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            try:
                if node is not None:
                    try:
                        if close is not None:
                            close(node)
                    finally:
                        node.destroy_node()
            finally:
                rclpy.try_shutdown()
    return status
