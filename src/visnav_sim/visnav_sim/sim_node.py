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

Closed loop (``closed_loop: true``, SPEC §8): the world is a
:class:`~visnav_sim.closed_loop.ClosedLoopWorld` of ``dock_scenario``, stepped on
simulated time, always with ``/clock``. The node subscribes to ``cmd_accel``
(geometry_msgs/AccelStamped, vectors in ``header.frame_id``: the sensor/chaser body or
the target frame) and ``cmd_vel`` (geometry_msgs/Twist, body frame); a command applies
from its sim time of receipt (the ``/clock`` time when it is taken) plus the actuator
delay, is held, and drops to zero after the command timeout: each timeout is logged
once, counted and reported on ``/diagnostics`` at once. The world advances on a steady
timer, each tick stepping the epochs due (``step_block``) but at most twice the nominal
number per tick: the commands that arrived meanwhile are taken between ticks, so a node
that falls behind its schedule slows the simulated time down rather than running it
past the commands waiting in its queue (which would time them out). A bad command (NaN, unknown
frame) is rejected with a log line and counted. Each step publishes ``/clock`` (the new
sim time), then the epoch's ``imu``, ``los`` and ``truth/odom`` (stamped at the epoch,
one period earlier: the measurement cycle). On contact it publishes ``dock/contact``
(diagnostic_msgs/DiagnosticStatus, reliable and transient-local, keys ``captured``,
``closing_speed_m_s``, ``lateral_miss_m``, ``misalignment_deg``, ``time_s``; level OK
when captured, ERROR otherwise) once and stops stepping; it keeps spinning (diagnostics
"contact") until shut down. The scenario's duration without contact ends the same way,
without ``dock/contact``, diagnostics "time limit". Closed-loop parameters:

- ``closed_loop`` (bool, false); ``dock_scenario`` (string, ``dock``): name or YAML path;
- ``actuator_delay`` / ``command_timeout`` (double, -1.0): s, -1 keeps the scenario's;
- ``start_time_ns`` as above (0 keeps the scenario's own start time).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import AccelStamped, Twist
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Imu, PointCloud2
from visnav_msgs_py.builders import DiagLevel, DiagStatus
from visnav_msgs_py.cdr import deserialize, serialize
from visnav_msgs_py.node_cli import ParamDoc, usage_text, wants_help
from visnav_msgs_py.ros import (
    StopSignals,
    measurement_qos,
    output_qos,
    run_node,
)
from visnav_msgs_py.types import CLOCK, DIAGNOSTIC_ARRAY, TWIST, msg_class

from visnav_msgs_py import builders
from visnav_sim.bagwrite import (
    TOPIC_IMU,
    TOPIC_LOS,
    TOPIC_TRUTH,
    epoch_messages,
    measurement_messages,
)
from visnav_sim.closed_loop import ClosedLoopWorld, Command, ContactResult, StepResult
from visnav_sim.dock_scenario import load_dock_scenario
from visnav_sim.errors import SimError
from visnav_sim.scenario import load_scenario
from visnav_sim.world import World, WorldError, check_start_time_ns

NODE_NAME = "sim_node"

#: Closed loop: the contact result's topic (relative, SPEC §8).
TOPIC_CONTACT = "dock/contact"
ACCEL_STAMPED = "geometry_msgs/msg/AccelStamped"
DIAGNOSTIC_STATUS = "diagnostic_msgs/msg/DiagnosticStatus"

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
    "closed_loop": ParamDoc(False, "run the docking world driven by cmd_accel / cmd_vel"),
    "dock_scenario": ParamDoc("dock", "closed loop: shipped dock scenario name or YAML path"),
    "actuator_delay": ParamDoc(-1.0, "closed loop: command delay, s; -1 keeps the scenario's"),
    "command_timeout": ParamDoc(-1.0, "closed loop: zero command after, s; -1: the scenario's"),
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
    "closed_loop": ParameterType.PARAMETER_BOOL,
    "dock_scenario": ParameterType.PARAMETER_STRING,
    "actuator_delay": ParameterType.PARAMETER_DOUBLE,
    "command_timeout": ParameterType.PARAMETER_DOUBLE,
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
    if name in ("scenario", "dock_scenario") and not value:
        return f"{name} must name a shipped scenario or a YAML file"
    if name == "actuator_delay" and not (
        math.isfinite(value) and (value >= 0.0 or value == -1.0)
    ):
        return f"actuator_delay must be >= 0 s (or -1: the scenario's), got {value!r}"
    if name == "command_timeout" and not (
        math.isfinite(value) and (value > 0.0 or value == -1.0)
    ):
        return f"command_timeout must be > 0 s (or -1: the scenario's), got {value!r}"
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
        self.closed: ClosedLoopWorld | None = None
        if values["closed_loop"]:
            self._init_closed_loop(values)
            return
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

    def _init_closed_loop(self, values: dict[str, Any]) -> None:
        try:
            dock = load_dock_scenario(values["dock_scenario"])
            chaser = dock.chaser
            if values["actuator_delay"] >= 0.0:
                chaser = dataclasses.replace(chaser, actuator_delay=values["actuator_delay"])
            if values["command_timeout"] > 0.0:
                chaser = dataclasses.replace(chaser, command_timeout=values["command_timeout"])
            base = dataclasses.replace(
                dock.base, target_frame=values["target_frame"], sensor_frame=values["sensor_frame"]
            )
            duration = values["duration"] if values["duration"] > 0.0 else dock.duration
            dock = dataclasses.replace(dock, base=base, chaser=chaser, duration=duration)
            start = int(values["start_time_ns"]) or dock.start_time_ns
            self.closed = ClosedLoopWorld(dock, int(values["seed"]), start)
        except SimError as err:
            raise SimNodeError(str(err)) from err
        self.dock = dock
        self.scenario = base
        self.rate_factor = float(values["rate_factor"])
        self.loop = False
        self.sim_clock = True
        self.wait_for = int(values["wait_for_subscribers"])
        self.finished = False            # the node's spin loop keeps going (see _spin)
        self.stepping = True
        self.epochs_published = 0
        self.last_clock_ns = -1
        self.commands_received = 0
        self.commands_rejected = 0
        self._k = 0
        self._lap = 0
        self._beacons_seen = 0
        self._wall_start = None
        self._end_reason = ""
        self._timeouts_logged = 0
        qos = measurement_qos("reliable")
        self._pubs = {
            TOPIC_LOS: self.create_publisher(PointCloud2, TOPIC_LOS, qos),
            TOPIC_IMU: self.create_publisher(Imu, TOPIC_IMU, qos),
            TOPIC_TRUTH: self.create_publisher(Odometry, TOPIC_TRUTH, qos),
        }
        self._clock_pub = self.create_publisher(ClockMsg, "/clock", output_qos())
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", output_qos())
        latched = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self._contact_pub = self.create_publisher(DiagnosticStatus, TOPIC_CONTACT, latched)
        cmd_qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE
        )
        self.create_subscription(
            AccelStamped, "cmd_accel", self._on_cmd_accel, cmd_qos, raw=True
        )
        self.create_subscription(Twist, "cmd_vel", self._on_cmd_vel, cmd_qos, raw=True)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        period = max(MIN_TIMER_PERIOD, self.closed.period_ns / 1e9 / self.rate_factor)
        # Epochs due per tick at the nominal pace, and twice that to catch up.
        self.max_burst = 2 * max(
            1, math.ceil(period * self.rate_factor * 1e9 / self.closed.period_ns - 1e-9)
        )
        self._timer = self.create_timer(period, self._tick_closed, clock=steady)
        self._diag_timer = self.create_timer(
            DIAGNOSTICS_PERIOD, self.publish_diagnostics, clock=steady
        )
        self.get_logger().info(
            f"closed loop {dock.name!r} seed {self.closed.seed}: up to {dock.duration:g} s at "
            f"rate_factor {self.rate_factor:g} with /clock, delay "
            f"{chaser.actuator_delay:g} s, timeout {chaser.command_timeout:g} s"
        )

    def _command(self, cmd: Command) -> None:
        world = self.closed
        if world is None or not self.stepping:
            return
        try:
            world.command(cmd, world.t_ns)
        except WorldError as err:
            self.commands_rejected += 1
            self.get_logger().warning(
                f"command rejected ({self.commands_rejected} so far): {err}",
                throttle_duration_sec=1.0,
            )
            return
        self.commands_received += 1

    def _on_cmd_accel(self, data: bytes) -> None:
        try:
            msg = deserialize(data, ACCEL_STAMPED)
            a = msg.accel
            cmd = Command(
                "accel", str(msg.header.frame_id),
                np.array([a.linear.x, a.linear.y, a.linear.z], dtype=np.float64),
                np.array([a.angular.x, a.angular.y, a.angular.z], dtype=np.float64),
            )
        except Exception as err:
            self.commands_rejected += 1
            self.get_logger().warning(f"cmd_accel not decodable: {err}", throttle_duration_sec=1.0)
            return
        self._command(cmd)

    def _on_cmd_vel(self, data: bytes) -> None:
        try:
            msg = deserialize(data, TWIST)
            cmd = Command(
                "vel", self.dock.body_frame,
                np.array([msg.linear.x, msg.linear.y, msg.linear.z], dtype=np.float64),
                np.array([msg.angular.x, msg.angular.y, msg.angular.z], dtype=np.float64),
            )
        except Exception as err:
            self.commands_rejected += 1
            self.get_logger().warning(f"cmd_vel not decodable: {err}", throttle_duration_sec=1.0)
            return
        self._command(cmd)

    def _tick_closed(self) -> None:
        world = self.closed
        if world is None or not self.stepping:
            return
        if self._wall_start is None:
            pubs = [*self._pubs.values(), self._clock_pub]
            if any(pub.get_subscription_count() < self.wait_for for pub in pubs if pub):
                return
            self._wall_start = time.monotonic()
            self._publish_clock(world.t_ns)
            self.publish_diagnostics()
        elapsed_ns = round((time.monotonic() - self._wall_start) * self.rate_factor * 1e9)
        due = elapsed_ns // world.period_ns - world.epoch
        if due <= 0:
            return
        # At most max_burst epochs per tick: the commands that arrived meanwhile are
        # taken between ticks, so a node that fell behind slows the simulation down
        # instead of running it blind past a command (and into its timeout).
        results = world.step_block(int(min(due, self.max_burst)))
        for i, res in enumerate(results):
            self._publish_step(world, res, i == len(results) - 1)

    def _publish_step(self, world: ClosedLoopWorld, res: StepResult, last: bool) -> None:
        # /clock first: the time this step ends (the contact's time at contact).
        self._publish_clock(res.contact.t_ns if res.contact is not None
                            else res.t_ns + world.period_ns)
        for msg in measurement_messages(res.los, res.imu, res.truth, res.t_ns, self.scenario):
            self._pubs[msg.topic].publish(msg.data)
        self.epochs_published += 1
        self._k = world.epoch
        if res.los is not None:
            self._beacons_seen = int(res.los.beacon_ids.size)
        if res.command_timed_out:
            self._timeouts_logged += 1
            self.get_logger().warning(
                f"command timeout at sim time {(res.t_ns - world.start_time_ns) / 1e9:.3f} s "
                f"(the epoch's start): zero command ({self._timeouts_logged} timeout(s) so far)"
            )
            self.publish_diagnostics()
        if res.contact is not None:
            self._publish_contact(res.contact)
        if last and world.done:
            self.stepping = False
            self._end_reason = "contact" if res.contact is not None else "time limit"
            self.get_logger().info(
                f"closed loop ended ({self._end_reason}) at sim time {world.t:.3f} s after "
                f"{self.epochs_published} epochs, {world.timeouts} command timeout(s)"
            )
            self.publish_diagnostics()

    def _publish_contact(self, c: ContactResult) -> None:
        status = DiagStatus(
            level=DiagLevel.OK if c.captured else DiagLevel.ERROR,
            name=f"{self.get_name()}: dock contact",
            message="captured" if c.captured else "contact outside the capture envelope",
            hardware_id=self.dock.name,
            values=contact_values(c),
        )
        arr = builders.diagnostic_array(c.t_ns, [status])
        self._contact_pub.publish(serialize(arr.status[0], DIAGNOSTIC_STATUS))
        self.get_logger().info(
            f"dock contact: captured={c.captured} closing {c.closing_speed_m_s:.4f} m/s, "
            f"lateral {c.lateral_miss_m:.4f} m, misalignment {c.misalignment_deg:.3f} deg "
            f"at {c.time_s:.3f} s"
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
        if self.closed is not None:
            self._publish_closed_diagnostics(self.closed)
            return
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


    def _publish_closed_diagnostics(self, world: ClosedLoopWorld) -> None:
        waiting = self._wall_start is None
        level = DiagLevel.WARN if waiting or world.timeouts else DiagLevel.OK
        if world.contact is not None and not world.contact.captured:
            level = DiagLevel.ERROR
        message = (
            f"waiting for {self.wait_for} subscriber(s)" if waiting
            else (self._end_reason if not self.stepping else "running")
        )
        values: dict[str, str | int | float | bool] = {
            "scenario": self.dock.name,
            "seed": world.seed,
            "rate_factor": self.rate_factor,
            "epoch": world.epoch,
            "sim_time_s": world.t,
            "epochs_published": self.epochs_published,
            "beacons_seen": self._beacons_seen,
            "commands_received": self.commands_received,
            "commands_rejected": self.commands_rejected,
            "command_timeouts": world.timeouts,
        }
        if world.contact is not None:
            values.update(contact_values(world.contact))
        status = DiagStatus(
            level=level, name=f"{self.get_name()}: world", message=message,
            hardware_id=self.dock.name, values=values,
        )
        stamp = self.last_clock_ns if self.last_clock_ns >= 0 else world.t_ns
        self._diag_pub.publish(
            serialize(builders.diagnostic_array(stamp, [status]), DIAGNOSTIC_ARRAY)
        )


def contact_values(c: ContactResult) -> dict[str, str | int | float | bool]:
    """The SPEC §8 keys of ``dock/contact``."""
    return {
        "captured": c.captured,
        "closing_speed_m_s": c.closing_speed_m_s,
        "lateral_miss_m": c.lateral_miss_m,
        "misalignment_deg": c.misalignment_deg,
        "time_s": c.time_s,
    }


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
