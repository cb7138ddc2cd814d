"""``sim_node``: the simulated world, live, in real time or ``rate_factor`` × real time.

Publishes (relative names, so the namespace comes from ROS remapping; the demo starts
it with ``--ros-args -r __ns:=/visnav`` to get SPEC §2's ``/visnav/...``):

- ``los`` (sensor_msgs/PointCloud2, SPEC §3), ``imu`` (sensor_msgs/Imu) and
  ``truth/odom`` (nav_msgs/Odometry): reliable, keep last 100;
- ``/clock`` (rosgraph_msgs/Clock) when ``rate_factor != 1``: before the messages of a
  time, the clock is set to that time, so nodes with ``use_sim_time`` follow and the
  clock never goes backwards (also across ``loop`` restarts);
- ``/diagnostics`` once a second (wall time), at the start and at the end: scenario,
  seed, epoch, lap, epochs published, beacons seen in the last epoch.

The messages are built by the offline bag writer (:mod:`visnav_sim.bagwrite`): for the
same scenario, seed and start time they are byte for byte those of the bag. Stamps are
integer nanoseconds, ``base + k · period`` for epoch k (no float accumulation): with
``rate_factor == 1`` the base is the node's clock at the start; otherwise
``start_time_ns``, on ``/clock``.
Epochs are paced by a steady wall-clock timer; every epoch whose time has come is
published in order (a late tick catches up, none is skipped).

Parameters (all read-only once running; invalid values refused with a reason, an
invalid start exits with status 2 and a one-line explanation):

- ``scenario`` (string, ``approach``): shipped name or YAML path;
- ``seed`` (int, 0, >= 0);
- ``rate_factor`` (double, 1.0, > 0): simulated seconds per wall second;
- ``duration`` (double, 0.0): run length in s; 0 keeps the scenario's own;
- ``loop`` (bool, false): restart the scenario at its end instead of exiting;
- ``start_time_ns`` (int, 0, >= 0): ROS time of the first epoch on ``/clock``, ns
  (``1800000000000000000`` gives wall-clock-like stamps near 1.8e9 s);
- ``target_frame`` / ``sensor_frame`` (string, ``visnav_target`` / ``visnav_sensor``);
- ``wait_for_subscribers`` (int, 0, >= 0): hold the start until that many
  subscriptions match each of ``los``, ``imu``, ``truth/odom`` (and ``/clock`` when
  published), so a recorder or a test sees the first epoch.

At the end of the scenario (``loop: false``) the node logs one line and exits 0.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Imu, PointCloud2
from visnav_msgs_py.builders import DiagLevel, DiagStatus
from visnav_msgs_py.cdr import serialize
from visnav_msgs_py.node_cli import ParamDoc, usage_text, wants_help
from visnav_msgs_py.ros import (
    StopSignals,
    measurement_qos,
    output_qos,
    run_node,
)
from visnav_msgs_py.types import CLOCK, DIAGNOSTIC_ARRAY, msg_class

from visnav_msgs_py import builders
from visnav_sim.bagwrite import TOPIC_IMU, TOPIC_LOS, TOPIC_TRUTH, epoch_messages
from visnav_sim.errors import SimError
from visnav_sim.scenario import load_scenario
from visnav_sim.world import World, WorldError, check_start_time_ns

NODE_NAME = "sim_node"

#: Shortest wall-clock timer period, s (faster epochs are published in catch-up batches).
MIN_TIMER_PERIOD = 0.005
#: Wall seconds between two ``/diagnostics`` messages.
DIAGNOSTICS_PERIOD = 1.0
#: Wall seconds the node keeps spinning after the last epoch, so reliable delivery completes.
LINGER = 0.5

PARAMETERS: dict[str, ParamDoc] = {
    "scenario": ParamDoc("approach", "shipped scenario name or scenario YAML path"),
    "seed": ParamDoc(0, "random seed, >= 0"),
    "rate_factor": ParamDoc(1.0, "simulated seconds per wall second, > 0; != 1 publishes /clock"),
    "duration": ParamDoc(0.0, "run length, s; 0 keeps the scenario's own"),
    "loop": ParamDoc(False, "restart the scenario at its end instead of exiting"),
    "start_time_ns": ParamDoc(0, "ROS time of the first epoch on /clock, int ns, >= 0"),
    "target_frame": ParamDoc("visnav_target", "target (parent) frame id"),
    "sensor_frame": ParamDoc("visnav_sensor", "sensor (child) frame id"),
    "wait_for_subscribers": ParamDoc(0, "hold the start until this many subscriptions per topic"),
}

_TYPES = {
    "scenario": ParameterType.PARAMETER_STRING,
    "seed": ParameterType.PARAMETER_INTEGER,
    "rate_factor": ParameterType.PARAMETER_DOUBLE,
    "duration": ParameterType.PARAMETER_DOUBLE,
    "loop": ParameterType.PARAMETER_BOOL,
    "start_time_ns": ParameterType.PARAMETER_INTEGER,
    "target_frame": ParameterType.PARAMETER_STRING,
    "sensor_frame": ParameterType.PARAMETER_STRING,
    "wait_for_subscribers": ParameterType.PARAMETER_INTEGER,
}


class SimNodeError(SimError):
    """The node cannot start: a parameter is invalid."""


def check_parameter(name: str, value: Any) -> str | None:
    """Return why ``value`` is not valid for parameter ``name``, or ``None``."""
    if name == "seed" and value < 0:
        return f"seed must be >= 0, got {value!r}"
    if name == "rate_factor" and not (math.isfinite(value) and value > 0.0):
        return f"rate_factor must be a finite number > 0, got {value!r}"
    if name == "duration" and not (math.isfinite(value) and value >= 0.0):
        return f"duration must be >= 0 s (0: the scenario's own), got {value!r}"
    if name == "start_time_ns":
        try:
            check_start_time_ns(value)
        except WorldError as err:
            return str(err)
    if name in ("target_frame", "sensor_frame") and not value:
        return f"{name} must not be empty"
    if name == "wait_for_subscribers" and value < 0:
        return f"wait_for_subscribers must be >= 0, got {value!r}"
    if name == "scenario" and not value:
        return "scenario must name a shipped scenario or a YAML file"
    return None


class SimNode(Node):
    """Publish a :class:`~visnav_sim.world.World` live.

    Raises:
        SimNodeError: a parameter is invalid or the scenario cannot be loaded.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        values: dict[str, Any] = {}
        try:
            for name, doc in PARAMETERS.items():
                values[name] = self.declare_parameter(
                    name,
                    doc.default,
                    ParameterDescriptor(
                        type=_TYPES[name], description=doc.description, read_only=True
                    ),
                ).value
        except InvalidParameterTypeException as err:
            raise SimNodeError(str(err).rsplit(": ", 1)[0]) from err
        for name, value in values.items():
            reason = check_parameter(name, value)
            if reason:
                raise SimNodeError(reason)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        try:
            scenario = load_scenario(values["scenario"])
            if values["duration"] > 0.0:
                scenario = scenario.with_duration(values["duration"])
            scenario = dataclasses.replace(
                scenario, target_frame=values["target_frame"], sensor_frame=values["sensor_frame"]
            )
            self.world = World(scenario, int(values["seed"]))
        except SimError as err:
            raise SimNodeError(str(err)) from err
        self.scenario = scenario
        self.rate_factor = float(values["rate_factor"])
        self.loop = bool(values["loop"])
        self.sim_clock = self.rate_factor != 1.0
        self.wait_for = int(values["wait_for_subscribers"])
        self._start_time_ns = int(values["start_time_ns"])
        self.finished = False
        self.epochs_published = 0
        self.last_clock_ns = -1
        self._k = 0
        self._lap = 0
        self._beacons_seen = 0
        self._wall_start: float | None = None
        self._time_base_ns = 0

        qos = measurement_qos("reliable")
        self._pubs = {
            TOPIC_LOS: self.create_publisher(PointCloud2, TOPIC_LOS, qos),
            TOPIC_IMU: self.create_publisher(Imu, TOPIC_IMU, qos),
            TOPIC_TRUTH: self.create_publisher(Odometry, TOPIC_TRUTH, qos),
        }
        self._clock_pub = (
            self.create_publisher(ClockMsg, "/clock", output_qos()) if self.sim_clock else None
        )
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", output_qos())
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        period = max(MIN_TIMER_PERIOD, 1.0 / (scenario.sensor.epoch_rate * self.rate_factor))
        self._timer = self.create_timer(period, self._tick, clock=steady)
        self._diag_timer = self.create_timer(
            DIAGNOSTICS_PERIOD, self.publish_diagnostics, clock=steady
        )
        self.get_logger().info(
            f"scenario {scenario.name!r} seed {self.world.seed}: {self.world.n_epochs} epochs "
            f"over {scenario.duration:g} s at rate_factor {self.rate_factor:g}"
            + (" with /clock" if self.sim_clock else "")
        )

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        for param in params:
            if param.name in PARAMETERS:
                reason = check_parameter(param.name, param.value)
                return SetParametersResult(
                    successful=False, reason=reason or f"{param.name} is read-only while running"
                )
        return SetParametersResult(successful=True)

    @property
    def lap_length(self) -> float:
        """Scenario seconds from one lap's first epoch to the next lap's first epoch."""
        return self.lap_ns / 1e9

    @property
    def lap_ns(self) -> int:
        """Nanoseconds from one lap's first epoch to the next lap's first epoch."""
        return self.world.n_epochs * self.world.period_ns

    def _publish_clock(self, t_ns: int) -> None:
        if self._clock_pub is None or t_ns <= self.last_clock_ns:
            return
        self._clock_pub.publish(serialize(msg_class(CLOCK)(clock=builders.ns_to_time(t_ns)), CLOCK))
        self.last_clock_ns = t_ns

    def _tick(self) -> None:
        if self.finished:
            return
        if self._wall_start is None:
            pubs = list(self._pubs.values())
            if self._clock_pub is not None:
                pubs.append(self._clock_pub)
            if any(pub.get_subscription_count() < self.wait_for for pub in pubs):
                return
            self._wall_start = time.monotonic()
            self._time_base_ns = (
                self._start_time_ns if self.sim_clock else self.get_clock().now().nanoseconds
            )
            self.publish_diagnostics()
        elapsed_ns = round((time.monotonic() - self._wall_start) * self.rate_factor * 1e9)
        k_ns = self.world.epoch_t_ns - self.world.start_time_ns
        while not self.finished and self._lap * self.lap_ns + int(k_ns[self._k]) <= elapsed_ns:
            self._publish_epoch()

    def _publish_epoch(self) -> None:
        base = self._time_base_ns + self._lap * self.lap_ns - self.world.start_time_ns
        epoch = self.world.epoch(self._k).shifted(base)
        for msg in epoch_messages(epoch, self.scenario):
            self._publish_clock(msg.t_ns)
            self._pubs[msg.topic].publish(msg.data)
        self._beacons_seen = int(epoch.los.beacon_ids.size)
        self.epochs_published += 1
        self._k += 1
        if self._k == self.world.n_epochs:
            self._k = 0
            if self.loop:
                self._lap += 1
            else:
                self.finished = True
                self.get_logger().info(
                    f"scenario {self.scenario.name!r} finished: {self.epochs_published} epochs "
                    f"published, sim time {self.scenario.duration:g} s"
                )
                self.publish_diagnostics()

    def publish_diagnostics(self) -> None:
        """Publish the simulator's state on ``/diagnostics``."""
        stamp = (
            self.last_clock_ns if self.sim_clock and self.last_clock_ns >= 0
            else self.get_clock().now().nanoseconds
        )
        waiting = self._wall_start is None
        status = DiagStatus(
            level=DiagLevel.WARN if waiting else DiagLevel.OK,
            name=f"{self.get_name()}: world",
            message=(
                f"waiting for {self.wait_for} los subscriber(s)" if waiting
                else ("finished" if self.finished else "running")
            ),
            hardware_id=self.scenario.name,
            values={
                "scenario": self.scenario.name,
                "seed": self.world.seed,
                "rate_factor": self.rate_factor,
                "epoch": self._k,
                "lap": self._lap,
                "epochs_published": self.epochs_published,
                "beacons_seen": self._beacons_seen,
            },
        )
        self._diag_pub.publish(
            serialize(builders.diagnostic_array(stamp, [status]), DIAGNOSTIC_ARRAY)
        )


def _spin(node: SimNode, stop: StopSignals) -> None:
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    while stop.running and not node.finished:
        executor.spin_once(timeout_sec=0.1)
    end = time.monotonic() + LINGER
    while stop.running and time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)


def main(args: list[str] | None = None) -> int:
    """Run the simulator node; return the process exit status."""
    argv = sys.argv if args is None else args
    if wants_help(argv):
        print(usage_text(NODE_NAME, __doc__.split("\n\n")[0] if __doc__ else "", PARAMETERS))
        return 0
    return run_node(argv, NODE_NAME, SimNode, _spin, {SimNodeError: "error: "})


if __name__ == "__main__":
    sys.exit(main())
