"""docking_controller: the reference docking controller as an rclpy node.

A thin adapter over :class:`visnav_docking_controller.state_machine.DockingController`:

- subscribes ``odom`` (nav_msgs/Odometry, the estimator's), ``/diagnostics`` (the
  estimator's status, by its ``estimator_status`` name, key ``health``) and
  ``dock/contact`` (diagnostic_msgs/DiagnosticStatus, key ``captured``);
- runs the state machine on every ``control_every``-th odometry message (and on a
  ``watchdog_rate`` timer while the odometry is silent, so that a silent estimator is
  noticed) and publishes the command on ``cmd_accel``
  (geometry_msgs/AccelStamped) or ``cmd_vel`` (geometry_msgs/Twist), by ``command_kind``;
- offers ``dock/start`` and ``dock/stop`` (std_srvs/Trigger);
- publishes its state on ``/diagnostics`` (status name: the node's full name) at every
  transition and once a second.

Time: the node's clock (``use_sim_time`` follows ``/clock``), never behind the stamp of the
odometry it acts on. Parameters: every field of
:class:`~visnav_docking_controller.state_machine.DockingConfig` (same names, same
defaults) plus the topic names; a bad value is refused with its reason, and a start with a
bad parameter file exits with status 2 and one line.
"""

from __future__ import annotations

import dataclasses
import sys
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import AccelStamped, Twist
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger

from visnav_docking_controller.state_machine import (
    Command,
    DockingConfig,
    DockingController,
    DockState,
    NavHealth,
    NavState,
)

NODE_NAME = "docking_controller"

#: Node parameters besides the controller's, with defaults and descriptions.
NODE_PARAMS: dict[str, tuple[Any, str]] = {
    "odom_topic": ("odom", "estimator odometry (nav_msgs/Odometry)"),
    "contact_topic": ("dock/contact", "contact event (diagnostic_msgs/DiagnosticStatus)"),
    "estimator_status": ("visnav_estimator", "name of the estimator's status on /diagnostics"),
    "control_every": (5, "act on every n-th odometry message (5: 20 Hz at 100 Hz epochs)"),
    "watchdog_rate": (10.0, "Hz: without odometry for odom_timeout / 2 the state machine "
                            "runs this often (to hold on a silent estimator)"),
    "auto_start": (False, "start docking at once instead of waiting for dock/start"),
}


def _config_params() -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in dataclasses.fields(DockingConfig):
        value = getattr(DockingConfig(), f.name)
        out[f.name] = list(value) if isinstance(value, tuple) else value
    return out


def _help() -> str:
    lines = [f"usage: ros2 run visnav_docking_controller {NODE_NAME} [--ros-args -p NAME:=VALUE]",
             "", (__doc__ or "").splitlines()[0], "", "parameters:"]
    for name, value in _config_params().items():
        lines.append(f"  {name} (default {value!r})")
    for name, (value, doc) in NODE_PARAMS.items():
        lines.append(f"  {name} (default {value!r}): {doc}")
    return "\n".join(lines)


def nav_state(msg: Any) -> NavState:
    """The :class:`NavState` of a ``nav_msgs/Odometry`` message."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    v, w = msg.twist.twist.linear, msg.twist.twist.angular
    stamp = msg.header.stamp
    return NavState(
        int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec),
        np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w]),
        np.array([v.x, v.y, v.z]), np.array([w.x, w.y, w.z]),
        np.asarray(msg.pose.covariance, dtype=np.float64).reshape(6, 6),
        np.asarray(msg.twist.covariance, dtype=np.float64).reshape(6, 6),
    )


def nav_health(status: Any, stamp_ns: int) -> NavHealth:
    """The :class:`NavHealth` of the estimator's ``DiagnosticStatus``."""
    values = {kv.key: kv.value for kv in status.values}
    return NavHealth(stamp_ns, int.from_bytes(bytes(status.level), "little")
                     if isinstance(status.level, bytes) else int(status.level),
                     values.get("health", ""), status.message)


class DockingControllerNode(Node):
    """The node (module docstring).

    Raises:
        ValueError: invalid parameters at start.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        values = {name: self.declare_parameter(name, default, ParameterDescriptor(
            description=name.replace("_", " "))).value
            for name, default in _config_params().items()}
        node_values = {name: self.declare_parameter(name, default, ParameterDescriptor(
            description=doc, read_only=True)).value
            for name, (default, doc) in NODE_PARAMS.items()}
        self._controller = DockingController(self._config(values))
        self._status_name = str(node_values["estimator_status"])
        kind = self._controller.config.command_kind
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self._accel_pub = self.create_publisher(AccelStamped, "cmd_accel", qos)
        self._vel_pub = self.create_publisher(Twist, "cmd_vel", qos)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", qos)
        self.create_subscription(Odometry, str(node_values["odom_topic"]), self._on_odom, qos)
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, qos)
        self.create_subscription(DiagnosticStatus, str(node_values["contact_topic"]),
                                 self._on_contact, qos)
        self.create_service(Trigger, "dock/start", self._on_start)
        self.create_service(Trigger, "dock/stop", self._on_stop)
        rate = float(node_values["watchdog_rate"])
        if not rate > 0.0:
            raise ValueError(f"watchdog_rate must be > 0 Hz, got {rate!r}")
        self.create_timer(1.0 / rate, self._watchdog)
        self.create_timer(1.0, self._publish_status)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._last_odom_ns = 0
        self._odom_count = 0
        self._every = int(node_values["control_every"])
        if self._every < 1:
            raise ValueError(f"control_every must be >= 1, got {self._every!r}")
        self._transitions_published = 0
        if node_values["auto_start"]:
            self._controller.start()
        self.get_logger().info(
            f"docking controller ready ({kind} commands on "
            f"{self.resolve_topic_name('cmd_accel' if kind == 'accel' else 'cmd_vel')}); "
            f"call {self.resolve_service_name('dock/start')} to dock"
        )

    @staticmethod
    def _config(values: dict[str, Any]) -> DockingConfig:
        kw = {k: tuple(float(x) for x in v) if isinstance(v, list | tuple) else v
              for k, v in values.items()}
        return DockingConfig(**kw)

    def _on_set_parameters(self, params: list[Any]) -> SetParametersResult:
        if self._controller.state in (DockState.APPROACH, DockState.ALIGN,
                                      DockState.FINAL_APPROACH, DockState.CONTACT,
                                      DockState.HOLD, DockState.RETREAT):
            return SetParametersResult(successful=False,
                                       reason="parameters are fixed while docking")
        known = set(_config_params())
        values = {f.name: getattr(self._controller.config, f.name)
                  for f in dataclasses.fields(DockingConfig)}
        values.update({p.name: p.value for p in params if p.name in known})
        try:
            config = self._config(values)
            config.validate()
        except (TypeError, ValueError) as err:
            return SetParametersResult(successful=False, reason=str(err))
        old = self._controller
        self._controller = DockingController(config)
        self._controller.transitions = old.transitions
        return SetParametersResult(successful=True)

    def _now_ns(self, floor_ns: int = 0) -> int:
        return max(int(self.get_clock().now().nanoseconds), floor_ns)

    def _on_odom(self, msg: Odometry) -> None:
        nav = nav_state(msg)
        self._last_odom_ns = nav.stamp_ns
        self._controller.on_odometry(nav)
        self._odom_count += 1
        if self._odom_count % self._every == 0:
            self._step(self._now_ns(nav.stamp_ns))

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
        for status in msg.status:
            if status.name == self._status_name:
                self._controller.on_health(nav_health(status, stamp))

    def _on_contact(self, msg: DiagnosticStatus) -> None:
        values = {kv.key: kv.value for kv in msg.values}
        captured = values.get("captured", "").strip().lower() in ("true", "1", "yes")
        self._controller.on_contact(captured, self._now_ns())
        self._step(self._now_ns())

    def _watchdog(self) -> None:
        now = self._now_ns(self._last_odom_ns)
        if (now - self._last_odom_ns) * 1e-9 > 0.5 * self._controller.config.odom_timeout:
            self._step(now)

    def _step(self, t_ns: int) -> None:
        cmd = self._controller.update(t_ns)
        if cmd is not None:
            self._publish_command(cmd, t_ns)
        if len(self._controller.transitions) != self._transitions_published:
            for tr in self._controller.transitions[self._transitions_published:]:
                self.get_logger().info(f"{tr.source.name} -> {tr.target.name}: {tr.reason}")
            self._transitions_published = len(self._controller.transitions)
            self._publish_status()

    def _publish_command(self, cmd: Command, t_ns: int) -> None:
        lin, ang = (float(x) for x in cmd.linear), (float(x) for x in cmd.angular)
        if cmd.kind == "vel":
            tw = Twist()
            tw.linear.x, tw.linear.y, tw.linear.z = lin
            tw.angular.x, tw.angular.y, tw.angular.z = ang
            self._vel_pub.publish(tw)
            return
        msg = AccelStamped()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
        msg.header.frame_id = cmd.frame_id
        msg.accel.linear.x, msg.accel.linear.y, msg.accel.linear.z = lin
        msg.accel.angular.x, msg.accel.angular.y, msg.accel.angular.z = ang
        self._accel_pub.publish(msg)

    def _publish_status(self) -> None:
        level, message, values = self._controller.status()
        status = DiagnosticStatus()
        status.level = bytes([level])
        status.name = self.get_fully_qualified_name()
        status.message = message
        status.hardware_id = "visnav"
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [status]
        self._diag_pub.publish(array)

    def _on_start(self, _req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        res.success, res.message = self._controller.start()
        self.get_logger().info(f"dock/start: {res.message}")
        self._step(self._now_ns(self._last_odom_ns))
        return res

    def _on_stop(self, _req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        self._controller.stop(self._now_ns(self._last_odom_ns))
        res.success, res.message = True, f"state {self._controller.state.name}"
        self._step(self._now_ns(self._last_odom_ns))
        return res


def main(args: list[str] | None = None) -> int:
    """Run the node until interrupted; exit 2 with one line on invalid parameters."""
    argv = list(sys.argv if args is None else args)
    if "--help" in argv[1:] or "-h" in argv[1:]:
        print(_help())
        return 0
    rclpy.init(args=argv)
    node: DockingControllerNode | None = None
    try:
        node = DockingControllerNode()
        rclpy.spin(node)
    except (ValueError, TypeError) as err:
        print(f"{NODE_NAME}: invalid parameter: {err}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
