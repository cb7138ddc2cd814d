"""Record chosen topics of any type to a rosbag2 MCAP bag (``recorder_node``, SPEC §5, §6).

Parameters (read-only once the node runs; invalid values are refused with a reason and
an invalid start exits with status 2 and a one-line explanation):

- ``topics`` (string array): full topic names to record, e.g. ``['/visnav/los']``.
- ``output`` (string): the bag directory to create; it must not exist yet.
- ``qos`` (string): ``reliable`` (default) or ``sensor_data`` subscriptions.

Each topic's type is discovered from the ROS graph; a topic that appears only later is
recorded from then on. The QoS profiles its publishers offer at that moment are kept in
the bag (``offered_qos_profiles`` of ``metadata.yaml`` and of the MCAP channel, as
rosbag2 writes them), so a player can offer the same QoS; when every publisher offers
transient-local durability (a latched topic such as ``beacons``), the subscription asks
for it too, as ``ros2 bag record`` does, and so records the sample published before.
Messages are taken as serialized CDR bytes (no decoding, any type known to the ROS 2
Jazzy type store) and logged at the node clock's time as integer nanoseconds (exact at
wall-clock times), so ``use_sim_time`` is honoured. SIGINT and SIGTERM close the bag
cleanly (summary and ``metadata.yaml`` written) after taking the messages already
delivered. Per-topic counts are published on ``/diagnostics`` once a second and logged
at exit.

Usage::

    recorder_node --ros-args -p topics:="[/visnav/los, /visnav/imu]" -p output:=run1
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidParameterTypeException, InvalidTopicNameException
from rclpy.executors import Executor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile
from rclpy.validate_full_topic_name import validate_full_topic_name

from visnav_msgs_py.bag import BagWriter
from visnav_msgs_py.errors import BagError
from visnav_msgs_py.node_cli import ParamDoc, usage_text, wants_help
from visnav_msgs_py.ros import (
    MEASUREMENT_QOS_NAMES,
    StopSignals,
    measurement_qos,
    offered_qos_profile,
    output_qos,
    rclpy_class,
    run_node,
)
from visnav_msgs_py.types import TYPESTORE

NODE_NAME = "recorder_node"

#: Seconds between two looks at the ROS graph for topics not yet subscribed.
DISCOVERY_PERIOD = 0.1

#: Seconds between two ``/diagnostics`` publications.
DIAGNOSTICS_PERIOD = 1.0

#: Exit status of a start refused for a bad parameter or output.


#: The node's parameters, for ``--help``.
PARAMETERS: dict[str, ParamDoc] = {
    "topics": ParamDoc([], "full names of the topics to record, e.g. [/visnav/los, /visnav/imu]"),
    "output": ParamDoc("", "bag directory to create (rosbag2, MCAP); must not exist yet"),
    "qos": ParamDoc("reliable", f"subscription QoS, one of {list(MEASUREMENT_QOS_NAMES)}"),
    "use_sim_time": ParamDoc(False, "log messages at /clock time instead of system time"),
}


class RecorderError(Exception):
    """The recorder cannot start: a parameter or the output directory is invalid."""


def _check_topics(value: Any) -> str | None:
    """Return why ``value`` is not a valid ``topics`` parameter, or ``None``."""
    topics = list(value)
    if not topics:
        return "topics must list at least one full topic name, got []"
    for topic in topics:
        try:
            validate_full_topic_name(topic)
        except InvalidTopicNameException as err:
            reason = str(err).splitlines()[0].rstrip(": ")
            return f"topics entry {topic!r} is not a full topic name ({reason})"
    duplicates = sorted({t for t in topics if topics.count(t) > 1})
    if duplicates:
        return f"topics lists {duplicates!r} more than once"
    return None


def _check_output(value: str) -> str | None:
    """Return why ``value`` is not a valid ``output`` parameter, or ``None``."""
    if not value:
        return "output must name the bag directory to create, got ''"
    if Path(value).exists():
        return f"output {value!r} exists already; a bag is never overwritten"
    return None


def _check_qos(value: str) -> str | None:
    """Return why ``value`` is not a valid ``qos`` parameter, or ``None``."""
    if value not in MEASUREMENT_QOS_NAMES:
        return f"qos must be one of {list(MEASUREMENT_QOS_NAMES)!r}, got {value!r}"
    return None


_CHECKS = {"topics": _check_topics, "output": _check_output, "qos": _check_qos}


class RecorderNode(Node):
    """Subscribe to the chosen topics as raw CDR and write them to a rosbag2 MCAP bag.

    Raises:
        RecorderError: a parameter is invalid or the bag cannot be created.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **{"namespace": "/visnav", **kwargs})  # SPEC §2, __ns wins
        self._started = False
        try:
            topics = self.declare_parameter(
                "topics",
                Parameter.Type.STRING_ARRAY,
                ParameterDescriptor(
                    type=ParameterType.PARAMETER_STRING_ARRAY,
                    description=PARAMETERS["topics"].description,
                    read_only=True,
                ),
            ).value
            output = self.declare_parameter(
                "output",
                "",
                ParameterDescriptor(
                    type=ParameterType.PARAMETER_STRING,
                    description=PARAMETERS["output"].description,
                    read_only=True,
                ),
            ).value
            qos = self.declare_parameter(
                "qos",
                "reliable",
                ParameterDescriptor(
                    type=ParameterType.PARAMETER_STRING,
                    description=PARAMETERS["qos"].description,
                    read_only=True,
                ),
            ).value
        except InvalidParameterTypeException as err:
            # rclpy appends ": <parameter name>" to the explanation.
            raise RecorderError(str(err).rsplit(": ", 1)[0]) from err
        reason = (
            _check_topics(topics or [])
            or _check_output(str(output))
            or _check_qos(str(qos))
        )
        if reason:
            raise RecorderError(reason)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self.topics: list[str] = list(topics)
        self.output = Path(output)
        self._qos = measurement_qos(qos)
        try:
            self.bag = BagWriter(self.output).open()
        except BagError as err:
            raise RecorderError(str(err)) from err
        self.counts: dict[str, int] = dict.fromkeys(self.topics, 0)
        self._types: dict[str, str] = {}
        self._skipped: set[str] = set()
        self._recording_subscriptions: list[Any] = []
        self._started = True

        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", output_qos())
        self._discovery_timer = self.create_timer(DISCOVERY_PERIOD, self._discover, clock=steady)
        self._diagnostics_timer = self.create_timer(
            DIAGNOSTICS_PERIOD, self.publish_diagnostics, clock=steady
        )
        self.get_logger().info(
            f"recording {self.topics!r} to {str(self.output)!r} (qos {qos})"
        )
        self._discover()

    # ------------------------------------------------------------------ parameters

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        for param in params:
            check = _CHECKS.get(param.name)
            if check is None:
                continue
            reason = check(param.value) or f"{param.name} cannot change while recording"
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ recording

    def _discover(self) -> None:
        """Subscribe to every wanted topic that has appeared in the graph since last time."""
        pending = [t for t in self.topics if t not in self._types and t not in self._skipped]
        if not pending:
            self._discovery_timer.cancel()
            return
        graph = dict(self.get_topic_names_and_types())
        for topic in pending:
            types = graph.get(topic)
            if not types:
                continue
            msgtype = types[0]
            if len(types) > 1:
                self.get_logger().warning(
                    f"topic {topic!r} has several types {types!r}; recording {msgtype!r}"
                )
            self._subscribe(topic, msgtype)

    def _subscribe(self, topic: str, msgtype: str) -> None:
        if msgtype not in TYPESTORE.types:
            self._skipped.add(topic)
            self.get_logger().error(
                f"not recording {topic!r}: type {msgtype!r} is not a ROS 2 Jazzy type known "
                "to the bag writer"
            )
            return
        publishers = self.get_publishers_info_by_topic(topic)
        offered = [offered_qos_profile(info.qos_profile) for info in publishers]
        qos = self._qos
        if publishers and all(
            info.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for info in publishers
        ):
            qos = QoSProfile(
                history=qos.history, depth=qos.depth, reliability=qos.reliability,
                durability=DurabilityPolicy.TRANSIENT_LOCAL,
            )  # fmt: skip
        try:
            cls = rclpy_class(msgtype)
            self.bag.add_topic(topic, msgtype, offered)
        except (ValueError, BagError) as err:
            self._skipped.add(topic)
            self.get_logger().error(f"not recording {topic!r}: {err}")
            return
        self._types[topic] = msgtype

        def on_message(data: bytes) -> None:
            self._write(topic, data)

        self._recording_subscriptions.append(
            self.create_subscription(cls, topic, on_message, qos, raw=True)
        )
        durability = "transient-local" if qos is not self._qos else "volatile"
        self.get_logger().info(
            f"recording {topic!r} ({msgtype}; {len(offered)} publisher(s), {durability})"
        )

    def _write(self, topic: str, data: bytes) -> None:
        t_ns = self.get_clock().now().nanoseconds
        try:
            self.bag.write(topic, t_ns, data)
        except BagError as err:
            self.get_logger().error(f"cannot record a message of {topic!r}: {err}")
            return
        self.counts[topic] += 1
        if self.counts[topic] == 1:
            self.get_logger().info(f"first message on {topic!r}")

    @property
    def callbacks_taken(self) -> int:
        """Messages recorded so far, over all topics."""
        return sum(self.counts.values())

    def publish_diagnostics(self) -> None:
        """Publish the recorder's health and per-topic counts on ``/diagnostics``."""
        missing = [t for t in self.topics if t not in self._types]
        status = DiagnosticStatus(
            level=DiagnosticStatus.WARN if missing else DiagnosticStatus.OK,
            name=f"{self.get_name()}: bag",
            message=(
                f"waiting for {missing!r}" if missing else f"recording {len(self.topics)} topics"
            ),
            hardware_id=str(self.output),
            values=[KeyValue(key=t, value=str(n)) for t, n in self.counts.items()],
        )
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics.publish(array)

    def summary(self) -> str:
        """One line: how many messages of which topic went to which bag."""
        parts = ", ".join(f"{t}: {n}" for t, n in self.counts.items())
        never = [t for t in self.topics if t not in self._types]
        tail = f"; never seen: {never!r}" if never else ""
        return f"recorded {self.callbacks_taken} messages to {str(self.output)!r} ({parts}){tail}"

    def close(self) -> None:
        """Close the bag (writes its summary and ``metadata.yaml``); idempotent."""
        if self._started and self.bag.is_open:
            self.bag.close()


def _drain(executor: Executor, node: RecorderNode) -> None:
    """Take the messages already delivered to the subscriptions (bounded)."""
    for _ in range(10_000):
        before = node.callbacks_taken
        executor.spin_once(timeout_sec=0.01)
        if node.callbacks_taken == before:
            return


def _spin(node: RecorderNode, stop: StopSignals) -> None:
    # rclpy's events executor dispatches each message from C++: the default executor's
    # per-callback cost made a recorder of the demo's 4000 messages/s fall more than the
    # output writers' KEEP_LAST history (ros.OUTPUT_DEPTH) behind, and lose messages.
    executor = EventsExecutor()
    executor.add_node(node)
    while stop.running:
        executor.spin_once(timeout_sec=0.1)
    if stop.signal is not None and rclpy.ok():
        _drain(executor, node)


def _close(node: RecorderNode) -> None:
    node.close()
    node.get_logger().info(node.summary())


def main(args: list[str] | None = None) -> int:
    """Run the recorder until SIGINT or SIGTERM; return the process exit status."""
    argv = sys.argv if args is None else args
    if wants_help(argv):
        print(usage_text(NODE_NAME, __doc__.strip().splitlines()[0] if __doc__ else "", PARAMETERS))
        return 0
    return run_node(argv, NODE_NAME, RecorderNode, _spin, {RecorderError: "error: "},
                    close=_close)  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
