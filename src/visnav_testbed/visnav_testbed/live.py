"""The closed loop live: ``sim_node`` (closed loop) and ``estimator_node`` as processes over
localhost DDS, around a controller process, for node tests and the docking demo.

Public API::

    LiveStack(workdir, scenario="dock", seed=0, mode=None, rate_factor=1.0,
              estimator_params=None, domain_id=None, sim_params=None, record=False,
              start_service="/visnav/dock/start", namespace="/visnav",
              startup_timeout_s=60.0)
        .start(controller_cmd)           # processes up, graph matched, docking started
        .wait_for_contact(timeout_s) -> LiveContact
        .call_trigger(service) -> (success, message)
        .latencies_s() -> (K,) LOS arrival -> next command arrival, wall s
        .stop()                          # every process stopped (idempotent)
        .bag, .logs                      # recording (record=True) and node logs

Every process inherits ``ROS_DOMAIN_ID`` (the ``domain_id`` given, else the session's,
which the project's ``conftest.py`` takes from ``VISNAV_TEST_DOMAIN_ID``) and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``; the stack's own observer node (contact,
latency) lives in a private rclpy context on the same domain. The stack waits on the ROS
graph (subscriptions matched, a service available), never on fixed delays, and stops
every process it started with SIGINT, then SIGTERM, then SIGKILL.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
from visnav_msgs_py.processes import Proc, ros_node

from visnav_testbed.errors import VisnavTestbedError

__all__ = ["LiveContact", "LiveStack", "LiveStackError", "Proc"]


class LiveStackError(VisnavTestbedError):
    """A live stack that did not come up, or a process that died."""


class LiveContact(NamedTuple):
    """The ``dock/contact`` event as the simulator published it (SPEC §8).

    Attributes:
        captured: inside the capture envelope.
        closing_speed_m_s, lateral_miss_m, misalignment_deg: the true contact conditions.
        time_s: run time of the contact (the simulator's ``time_s``), s.
        level: the status level (0 OK when captured, 2 ERROR otherwise).
        values: every key/value of the status.
    """

    captured: bool
    closing_speed_m_s: float
    lateral_miss_m: float
    misalignment_deg: float
    time_s: float
    level: int
    values: dict[str, str]


def contact_from_values(level: int, values: dict[str, str]) -> LiveContact:
    """The :class:`LiveContact` of a ``dock/contact`` status's level and values."""

    def number(key: str) -> float:
        try:
            return float(values.get(key, "nan"))
        except ValueError:
            return math.nan

    captured = values.get("captured", "").strip().lower() in ("true", "1", "yes")
    return LiveContact(captured, number("closing_speed_m_s"), number("lateral_miss_m"),
                       number("misalignment_deg"), number("time_s"), int(level), dict(values))


class _Observer:
    """The stack's own node: the contact event, LOS and command arrival times, the graph."""

    def __init__(self, domain_id: int, namespace: str) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticStatus
        from geometry_msgs.msg import AccelStamped, Twist
        from nav_msgs.msg import Odometry
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import Imu, PointCloud2

        self._rclpy = rclpy
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("visnav_live_stack_observer", context=self.context)
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        ns = namespace.rstrip("/")
        self.contact: LiveContact | None = None
        self.contact_event = threading.Event()
        self.los_wall: list[float] = []
        self.cmd_wall: list[float] = []
        self.truth_count = 0
        self.node.create_subscription(DiagnosticStatus, f"{ns}/dock/contact", self._on_contact,
                                      qos)
        self.node.create_subscription(PointCloud2, f"{ns}/los", self._on_los, qos, raw=True)
        self.node.create_subscription(AccelStamped, f"{ns}/cmd_accel", self._on_cmd, qos,
                                      raw=True)
        self.node.create_subscription(Twist, f"{ns}/cmd_vel", self._on_cmd, qos, raw=True)
        # sim_node's wait_for_subscribers counts every topic alike: with this node on
        # los and imu beside the estimator, and twice on truth/odom, it waits for 2
        # everywhere, that is for the estimator too (its first epoch reaches it).
        self.node.create_subscription(Imu, f"{ns}/imu", lambda _d: None, qos, raw=True)
        self.node.create_subscription(Clock, "/clock", lambda _d: None, qos, raw=True)
        for _ in range(2):
            self.node.create_subscription(Odometry, f"{ns}/truth/odom", self._on_truth, qos,
                                          raw=True)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while self.context.ok():
            try:
                self._executor.spin_once(timeout_sec=0.05)
            except Exception:  # the context went down under the executor: closing
                return

    def _on_contact(self, msg: Any) -> None:
        level = msg.level[0] if isinstance(msg.level, bytes | bytearray) else int(msg.level)
        self.contact = contact_from_values(level, {kv.key: kv.value for kv in msg.values})
        self.contact_event.set()

    def _on_los(self, _data: bytes) -> None:
        self.los_wall.append(time.monotonic())

    def _on_cmd(self, _data: bytes) -> None:
        self.cmd_wall.append(time.monotonic())

    def _on_truth(self, _data: bytes) -> None:
        self.truth_count += 1  # (each of the two subscriptions counts)

    def count_subscribers(self, topic: str) -> int:
        return int(self.node.count_subscribers(topic))

    def call_trigger(self, service: str, timeout: float) -> tuple[bool, str]:
        from std_srvs.srv import Trigger

        client = self.node.create_client(Trigger, service)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                raise LiveStackError(f"service {service!r} not available within {timeout} s")
            future = client.call_async(Trigger.Request())
            done = threading.Event()
            future.add_done_callback(lambda _f: done.set())
            if not done.wait(timeout):
                raise LiveStackError(f"service {service!r} did not answer within {timeout} s")
            result = future.result()
            return bool(result.success), str(result.message)
        finally:
            self.node.destroy_client(client)

    def close(self) -> None:
        try:
            self.node.destroy_node()
        finally:
            self._rclpy.try_shutdown(context=self.context)
            self._thread.join(timeout=2.0)


class LiveStack:
    """The live closed loop around a controller process (module docstring).

    Args:
        workdir: directory for logs and the recording (created).
        scenario: the closed-loop scenario of sim_node.
        seed: its seed.
        mode: estimator mode override (``None``: the parameter file's).
        rate_factor: sim_node's simulated seconds per wall second.
        estimator_params: estimator parameter file (default: visnav_estimator's
            approach.yaml).
        domain_id: ROS domain (default: ``ROS_DOMAIN_ID`` of this process).
        sim_params: further sim_node parameters (``name: value``).
        record: record the run with recorder_node into ``workdir/record``.
        start_service: the controller's Trigger service called once the simulation runs
            (``None``: do not call).
        namespace: topic namespace of sim_node and estimator_node.
        startup_timeout_s: time for the processes to match on the graph, s.
    """

    def __init__(
        self, workdir: Path, scenario: str = "dock", seed: int = 0, mode: str | None = None,
        rate_factor: float = 1.0, estimator_params: str | Path | None = None,
        domain_id: int | None = None, sim_params: dict[str, Any] | None = None,
        record: bool = False, start_service: str | None = "/visnav/dock/start",
        namespace: str = "/visnav", startup_timeout_s: float = 60.0,
    ) -> None:
        from visnav_testbed.loop import default_estimator_params

        if not (math.isfinite(rate_factor) and rate_factor > 0.0):
            raise LiveStackError(f"rate_factor must be finite and > 0, got {rate_factor!r}")
        self.workdir = Path(workdir)
        self.logs = self.workdir / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.bag = self.workdir / "record" if record else None
        self.scenario, self.seed, self.mode = scenario, int(seed), mode
        self.rate_factor = float(rate_factor)
        self.estimator_params = Path(estimator_params or default_estimator_params())
        env_domain = os.environ.get("ROS_DOMAIN_ID", "0")
        self.domain_id = int(domain_id if domain_id is not None else env_domain)
        self.sim_params = dict(sim_params or {})
        self.start_service = start_service
        self.namespace = "/" + namespace.strip("/")
        self.startup_timeout_s = float(startup_timeout_s)
        self.procs: list[Proc] = []
        self._observer: _Observer | None = None
        self.env = dict(os.environ)
        self.env.update({
            "ROS_DOMAIN_ID": str(self.domain_id), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
            "PYTHONUNBUFFERED": "1", "RCUTILS_LOGGING_BUFFERED_STREAM": "0",
        })
        self.env.pop("ROS_STATIC_PEERS", None)
        self.start_answer: tuple[bool, str] | None = None

    # ------------------------------------------------------------------ life cycle
    def start(self, controller_cmd: Sequence[str] | None) -> None:
        """Start recorder (if any), estimator, controller, then the simulator; start the
        docking through ``start_service``. Raises :class:`LiveStackError` (with the log
        tails) when something does not come up; the processes are stopped then."""
        try:
            self._start(controller_cmd)
        except BaseException:
            self.stop()
            raise

    def _start(self, controller_cmd: Sequence[str] | None) -> None:
        from visnav_estimator.estimator import warm_up

        warm_up()  # the node processes then load the compiled kernels, not compile them
        ns = self.namespace
        self._observer = _Observer(self.domain_id, ns)
        sim_time = "use_sim_time:=true"
        if self.bag is not None:
            topics = [f"{ns}/{t}" for t in ("los", "imu", "truth/odom", "pose", "twist", "odom",
                                             "pose_cov", "glsdc/pose", "cmd_accel", "cmd_vel",
                                             "dock/contact")] + ["/diagnostics"]
            self._add("recorder_node", ros_node(
                "visnav_msgs_py.recorder_node", "-p", f"topics:=[{','.join(topics)}]",
                "-p", f"output:={self.bag}", "-p", sim_time))
        est_args = ["-r", f"__ns:={ns}", "--params-file", str(self.estimator_params),
                    "-p", sim_time]
        if self.mode is not None:
            est_args += ["-p", f"mode:={self.mode}"]
        self._add("estimator_node", ros_node("visnav_estimator.estimator_node", *est_args))
        if controller_cmd:
            self._add("controller", list(controller_cmd))
        need = {f"{ns}/los": 2, f"{ns}/imu": 2}  # the estimator and this stack's observer
        if controller_cmd:
            need[f"{ns}/odom"] = 1
        self._wait_graph(need)
        if controller_cmd and self.start_service:
            self._wait_service(self.start_service)
        sim_args = ["-r", f"__ns:={ns}", "-p", "closed_loop:=true",
                    "-p", f"dock_scenario:={self.scenario}", "-p", f"seed:={self.seed}",
                    "-p", f"rate_factor:={self.rate_factor}",
                    # the first epoch waits for the estimator and the observer (los,
                    # imu, /clock) and the observer's two truth/odom subscriptions
                    "-p", "wait_for_subscribers:=2"]
        for name, value in self.sim_params.items():
            sim_args += ["-p", f"{name}:={value}"]
        self._add("sim_node", ros_node("visnav_sim.sim_node", *sim_args))
        if controller_cmd and self.start_service:
            assert self._observer is not None
            self.start_answer = self._observer.call_trigger(self.start_service,
                                                            self.startup_timeout_s)
            if not self.start_answer[0]:
                raise LiveStackError(f"{self.start_service} refused: {self.start_answer[1]}")

    def _add(self, name: str, argv: list[str]) -> None:
        self.procs.append(Proc(name, argv, self.env, self.logs))

    def _dead(self) -> list[Proc]:
        return [p for p in self.procs if not p.running()]

    def _failure(self, text: str) -> LiveStackError:
        tails = "\n".join(p.tail() for p in self.procs)
        return LiveStackError(f"{text}\n{tails}")

    def _wait_graph(self, need: dict[str, int]) -> None:
        assert self._observer is not None
        deadline = time.monotonic() + self.startup_timeout_s
        while True:
            missing = {t: n for t, n in need.items() if self._observer.count_subscribers(t) < n}
            if not missing:
                return
            dead = self._dead()
            if dead:
                raise self._failure(f"{[p.name for p in dead]!r} exited during start-up")
            if time.monotonic() > deadline:
                raise self._failure(f"subscriptions not matched within "
                                    f"{self.startup_timeout_s:g} s: {missing!r}")
            time.sleep(0.05)

    def _wait_service(self, service: str) -> None:
        assert self._observer is not None
        deadline = time.monotonic() + self.startup_timeout_s
        node = self._observer.node
        while not any(name == service for name, _ in node.get_service_names_and_types()):
            dead = self._dead()
            if dead:
                raise self._failure(f"{[p.name for p in dead]!r} exited during start-up")
            if time.monotonic() > deadline:
                raise self._failure(f"service {service!r} not offered within "
                                    f"{self.startup_timeout_s:g} s")
            time.sleep(0.05)

    def wait_for_contact(self, timeout_s: float) -> LiveContact:
        """Wait (wall clock) for ``dock/contact``.

        Raises:
            LiveStackError: no contact within ``timeout_s``, or a process died first.
        """
        assert self._observer is not None, "start() first"
        deadline = time.monotonic() + timeout_s
        while not self._observer.contact_event.wait(0.2):
            dead = [p for p in self._dead() if p.name != "sim_node"]
            sim_gone = any(p.name == "sim_node" for p in self._dead())
            if dead or (sim_gone and not self._observer.contact_event.wait(1.0)):
                raise self._failure(f"{[p.name for p in self._dead()]!r} exited before contact")
            if time.monotonic() > deadline:
                raise self._failure(f"no dock/contact within {timeout_s:g} s")
        assert self._observer.contact is not None
        return self._observer.contact

    def call_trigger(self, service: str, timeout_s: float = 10.0) -> tuple[bool, str]:
        """Call a ``std_srvs/Trigger`` service (e.g. the estimator's reset)."""
        assert self._observer is not None, "start() first"
        return self._observer.call_trigger(service, timeout_s)

    def latencies_s(self) -> npt.NDArray[np.float64]:
        """For each command the observer received: wall time since the last ``los`` it
        received before it (the LOS → command latency of the loop, seen from outside), s."""
        if self._observer is None:
            return np.zeros(0)
        los = np.asarray(self._observer.los_wall)
        cmd = np.asarray(self._observer.cmd_wall)
        if los.size == 0 or cmd.size == 0:
            return np.zeros(0)
        idx = np.searchsorted(los, cmd, side="right") - 1
        ok = idx >= 0
        result: npt.NDArray[np.float64] = cmd[ok] - los[idx[ok]]
        return result

    def stop(self) -> dict[str, int]:
        """Stop every process (last started first) and the observer; returns exit codes."""
        codes = {p.name: p.stop() for p in reversed(self.procs)}
        if self._observer is not None:
            self._observer.close()
            self._observer = None
        return codes
