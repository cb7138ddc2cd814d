"""``driver_node``: the VisNav serial sensor → calibrated ``los`` (a lifecycle node).

Lifecycle (``rclpy.lifecycle``):

- ``configure``: validate the parameters, load the calibration (``calibration_file``;
  empty: the ideal linear map of eq. 3.5–3.6 from ``focal_length``, ``voltage_scale``,
  ``voltage_offset``), open the port with pyserial, create the ``los`` lifecycle
  publisher and the ``/diagnostics`` publisher. A bad value, a malformed calibration
  file or a missing device fails the transition, with the reason logged.
- ``activate``: start the reader thread; ``los`` is published from now on, and the
  beacons are switched on at the orchestrator's powers.
- ``deactivate``: stop the reader thread (the port stays open).
- ``cleanup`` / ``shutdown``: stop and close the port, destroy the publishers.

While active, the reader thread reads the port, feeds :class:`visnav_driver.core.DriverCore`
(frames → cycles → eq. 2.11 → calibration → eq. 2.7 → sigma(r) → one ``los`` message per
beacon cycle with each beacon's ``t_offset``; saturated samples dropped and counted),
publishes the sets and writes the 1 % power steps back to the sensor. When the device
disappears it closes the port and retries with a back-off capped at
``reconnect_max_delay``; the outage is counted and shown on ``/diagnostics`` (link state,
frames/s, every parser error count, per-beacon received level), published every
``diagnostics_period`` seconds from configure to cleanup.

Run as an executable it configures and activates itself (``autostart``, default true),
retrying ``configure`` every ``reconnect_max_delay`` seconds until the device is there.
"""

from __future__ import annotations

import sys
import threading
import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.executors import SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.lifecycle import Node as LifecycleNode
from rclpy.lifecycle import State, TransitionCallbackReturn
from rclpy.parameter import Parameter
from sensor_msgs.msg import PointCloud2
from visnav_msgs_py.builders import diagnostic_array
from visnav_msgs_py.errors import VisnavMsgsError
from visnav_msgs_py.los import LosSet, los_to_pointcloud
from visnav_msgs_py.node_cli import usage_text, wants_help
from visnav_msgs_py.ros import (
    StopSignals,
    measurement_qos,
    output_qos,
    run_node,
    to_rclpy,
)

from visnav_driver.calibration import (
    Calibration,
    CalibrationError,
    LinearCalibration,
    load_calibration,
)
from visnav_driver.core import DriverCore
from visnav_driver.errors import (
    DriverError,
    DriverParameterError,
    SerialLinkError,
    SerialWriteTimeoutError,
)
from visnav_driver.orchestrator import OrchestratorSettings
from visnav_driver.serial_link import Backoff, SerialLink
from visnav_driver.settings import PARAMETERS, DriverSettings, check_parameter, settings_from_values

NODE_NAME = "driver_node"
#: Longest time the spin loop stays in the executor, so that SIGINT/SIGTERM end the run, s.
SPIN_SLICE = 0.1

_TYPES = {
    bool: ParameterType.PARAMETER_BOOL,
    int: ParameterType.PARAMETER_INTEGER,
    float: ParameterType.PARAMETER_DOUBLE,
    str: ParameterType.PARAMETER_STRING,
}


def _param_type(default: Any) -> int:
    if isinstance(default, list):
        ints = all(isinstance(x, int) and not isinstance(x, bool) for x in default)
        return (
            ParameterType.PARAMETER_INTEGER_ARRAY if ints else ParameterType.PARAMETER_DOUBLE_ARRAY
        )
    return _TYPES[type(default)]


class DriverNode(LifecycleNode):
    """The serial driver lifecycle node (see the module docstring).

    Args:
        node_name: Node name.
        **kwargs: Passed to :class:`rclpy.lifecycle.Node` (``parameter_overrides``,
            ``namespace``, ``context``, ...).

    Raises:
        DriverParameterError: A parameter override is invalid.
    """

    def __init__(self, node_name: str = NODE_NAME, **kwargs: Any) -> None:
        super().__init__(node_name, **{"namespace": "/visnav", **kwargs})  # SPEC §2, __ns wins
        for name, doc in PARAMETERS.items():
            default = doc.default
            if name == "voltage_offset":
                default = [float(x) for x in default]  # type: ignore[attr-defined]
            try:
                self.declare_parameter(
                    name,
                    default,
                    ParameterDescriptor(
                        name=name, type=_param_type(default), description=doc.description
                    ),
                )
            except InvalidParameterTypeException as err:
                raise DriverParameterError(
                    f"{name} has the wrong type: {str(err).splitlines()[0]}"
                ) from err
        self._values: dict[str, Any] = {name: self.get_parameter(name).value for name in PARAMETERS}
        settings_from_values(self._values)  # refuse an invalid start
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._lock = threading.Lock()
        self._settings: DriverSettings | None = None
        self._core: DriverCore | None = None
        self._link: SerialLink | None = None
        self._los_pub: Any = None
        self._diag_pub: Any = None
        self._diag_timer: Any = None
        self._reader: threading.Thread | None = None
        self._stop = threading.Event()
        self._rate_mark: tuple[float, int, int] = (time.monotonic(), 0, 0)

    # ----------------------------------------------------------------- parameters

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            reason = check_parameter(p.name, p.value)
            if reason is not None:
                return SetParametersResult(successful=False, reason=reason)
        for p in params:
            if p.name in PARAMETERS:
                self._values[p.name] = p.value
        return SetParametersResult(successful=True)

    # ----------------------------------------------------------------- state

    @property
    def core(self) -> DriverCore | None:
        """The processing core (``None`` while unconfigured)."""
        return self._core

    @property
    def link(self) -> SerialLink | None:
        """The serial link (``None`` while unconfigured)."""
        return self._link

    def _now(self) -> int:
        """ROS time now, integer ns (exact at wall-clock magnitudes)."""
        return int(self.get_clock().now().nanoseconds)

    # ----------------------------------------------------------------- transitions

    def on_configure(self, state: State) -> TransitionCallbackReturn:
        """Validate, load the calibration, open the port, create publishers."""
        try:
            settings = settings_from_values(self._values)
            calibration: Calibration
            if settings.calibration_file:
                calibration = load_calibration(settings.calibration_file, settings.focal_length)
            else:
                calibration = LinearCalibration(
                    settings.focal_length, settings.voltage_scale, settings.voltage_offset
                )
            # Its compiled evaluation (a two-step or local model) is loaded now, not at
            # the first epoch.
            calibration.apply(np.zeros((1, 2)))
            link = SerialLink(settings.port, settings.baud)
            link.open()
        except (DriverParameterError, CalibrationError, SerialLinkError) as err:
            self.get_logger().error(f"configure refused: {err}")
            return TransitionCallbackReturn.FAILURE
        orch = (
            OrchestratorSettings(
                set_point=settings.set_point,
                step=settings.power_step,
                deadband=settings.power_deadband,
                initial_power=settings.initial_power if settings.initial_power > 0.0 else None,
            )
            if settings.power_control
            else None
        )
        self._settings = settings
        self._link = link
        self._core = DriverCore(
            calibration, settings.beacon_ids, orch, settings.sensor_frame, settings.stamp_source
        )
        self._core.link_up(self._now())
        self._los_pub = self.create_lifecycle_publisher(
            PointCloud2, settings.los_topic, measurement_qos(settings.measurement_qos)
        )
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", output_qos())
        self._rate_mark = (time.monotonic(), 0, 0)
        self._diag_timer = self.create_timer(settings.diagnostics_period, self.publish_diagnostics)
        self.get_logger().info(
            f"configured: {settings.port} ({link.device}) at {settings.baud} baud, "
            f"calibration {calibration!r}"
        )
        return super().on_configure(state)

    def on_activate(self, state: State) -> TransitionCallbackReturn:
        """Start the reader thread and switch the beacons on."""
        ret = super().on_activate(state)
        if ret != TransitionCallbackReturn.SUCCESS:
            return ret
        assert self._core is not None
        with self._lock:
            self._core.parser.reset_sequence()  # frames skipped while inactive are no loss
        self._stop.clear()
        self._reader = threading.Thread(
            target=self._read_loop, name="visnav_driver_reader", daemon=True
        )
        self._reader.start()
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: State) -> TransitionCallbackReturn:
        """Stop the reader thread (the port stays open)."""
        self._stop_reader()
        return super().on_deactivate(state)

    def on_cleanup(self, state: State) -> TransitionCallbackReturn:
        """Close the port and destroy the publishers."""
        self._teardown()
        return super().on_cleanup(state)

    def on_shutdown(self, state: State) -> TransitionCallbackReturn:
        """Stop everything."""
        self._teardown()
        return super().on_shutdown(state)

    def close(self) -> None:
        """Stop the reader thread, close the port and destroy the publishers (any state)."""
        self._teardown()

    def _stop_reader(self) -> None:
        self._stop.set()
        if self._reader is not None:
            self._reader.join(timeout=5.0)
            self._reader = None

    def _teardown(self) -> None:
        self._stop_reader()
        if self._link is not None:
            self._link.close()
            self._link = None
        if self._diag_timer is not None:
            self.destroy_timer(self._diag_timer)
            self._diag_timer = None
        if self._los_pub is not None:
            self.destroy_lifecycle_publisher(self._los_pub)
            self._los_pub = None
        if self._diag_pub is not None:
            self.destroy_publisher(self._diag_pub)
            self._diag_pub = None
        self._core = None
        self._settings = None

    # ----------------------------------------------------------------- reader

    def los_subscriptions(self) -> int:
        """Matched subscriptions of the ``los`` publisher (0 before ``configure``)."""
        return 0 if self._los_pub is None else int(self._los_pub.get_subscription_count())

    def _publish(self, sets: list[LosSet]) -> None:
        pub = self._los_pub
        if pub is None:
            return
        for los in sets:
            try:
                msg = los_to_pointcloud(los, to_rclpy)
            except VisnavMsgsError as err:
                self._processing_error(err)
                continue
            try:
                pub.publish(msg)
            except _rclpy.RCLError:
                if self.context.ok():
                    raise
                return  # shutting down: the context went away under the reader thread

    def _processing_error(self, err: Exception) -> None:
        with self._lock:
            if self._core is not None:
                self._core.counters.processing_errors += 1
        self.get_logger().error(f"cycle dropped: {err}", throttle_duration_sec=1.0)

    def _read_loop(self) -> None:
        core, link, settings = self._core, self._link, self._settings
        assert core is not None and link is not None and settings is not None
        backoff = Backoff(0.02, settings.reconnect_max_delay)
        log = self.get_logger()
        with self._lock:
            start = core.start_commands()
        self._write(link, start)
        while not self._stop.is_set():
            if not link.is_open:
                if self._stop.wait(backoff.next_delay()):
                    break
                try:
                    link.open()
                except SerialLinkError:
                    continue
                backoff.reset()
                with self._lock:
                    core.link_up(self._now())
                    resume = core.resume_commands()
                log.info(f"reconnected to {settings.port} ({link.device})")
                self._write(link, resume)
                continue
            try:
                data = link.read(8192)
            except SerialLinkError as err:
                with self._lock:
                    sets = core.link_down(self._now(), str(err))
                log.warning(f"link lost: {err}; reconnecting")
                self._publish(sets)
                continue
            if not data:
                continue
            try:
                with self._lock:
                    out = core.feed(data, self._now())
            except (CalibrationError, DriverError) as err:
                self._processing_error(err)
                continue
            self._publish(out.los)
            if out.commands:
                self._write(link, out.commands)

    def _write(self, link: SerialLink, data: bytes) -> None:
        if not data or not link.is_open:
            return
        try:
            link.write(data)
        except SerialWriteTimeoutError as err:
            with self._lock:  # commands are relative steps: losing some is corrected later
                if self._core is not None:
                    self._core.counters.command_write_timeouts += 1
            self.get_logger().warning(f"{err}; commands dropped", throttle_duration_sec=1.0)
        except SerialLinkError as err:
            with self._lock:
                sets = self._core.link_down(self._now(), str(err)) if self._core else []
            self._publish(sets)
            self.get_logger().warning(f"link lost on write: {err}; reconnecting")

    # ----------------------------------------------------------------- diagnostics

    def publish_diagnostics(self) -> None:
        """Publish the driver's ``/diagnostics`` (link, measurements, beacons)."""
        core, pub, settings = self._core, self._diag_pub, self._settings
        if core is None or pub is None or settings is None:
            return
        now = time.monotonic()
        with self._lock:
            stats = core.parser.stats
            t0, f0, b0 = self._rate_mark
            dt = max(now - t0, 1e-6)
            rates = ((stats.frames - f0) / dt, (stats.bytes_in - b0) / dt)
            self._rate_mark = (now, stats.frames, stats.bytes_in)
            device = self._link.device if self._link is not None else ""
            statuses = core.diagnostics(self.get_name(), settings.port, rates, device)
        msg = diagnostic_array(self._now(), statuses)
        pub.publish(to_rclpy(msg, "diagnostic_msgs/msg/DiagnosticArray"))


def _autostart(node: DriverNode, executor: SingleThreadedExecutor, stop: StopSignals) -> None:
    """Configure (retrying until the device is there) and activate."""
    delay = float(node.get_parameter("reconnect_max_delay").value)
    while stop.running:
        if node.trigger_configure() == TransitionCallbackReturn.SUCCESS:
            break
        executor.spin_once(timeout_sec=delay)
    # A new publisher is matched by DDS discovery some time after it is created; what it
    # publishes before that is lost to the late subscribers.
    wanted = int(node.get_parameter("wait_for_subscribers").value)
    while stop.running and wanted > 0 and node.los_subscriptions() < wanted:
        executor.spin_once(timeout_sec=0.05)
    if stop.running:
        node.trigger_activate()


def _spin(node: DriverNode, stop: StopSignals) -> None:
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    if node.get_parameter("autostart").value:
        _autostart(node, executor, stop)
    while stop.running:
        executor.spin_once(timeout_sec=SPIN_SLICE)


def main(args: list[str] | None = None) -> int:
    """Run the driver; return the process exit status."""
    argv = sys.argv if args is None else args
    if wants_help(argv):
        print(usage_text(NODE_NAME, __doc__.strip().splitlines()[0] if __doc__ else "", PARAMETERS))
        return 0
    return run_node(argv, NODE_NAME, DriverNode, _spin, {DriverParameterError: "error: "},
                    close=DriverNode.close)  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
