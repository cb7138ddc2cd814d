"""Tests of sim_node over localhost DDS: every epoch arrives, /clock never goes backwards."""

from __future__ import annotations

import math
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, PointCloud2
from visnav_msgs_py.los import los_from_pointcloud
from visnav_msgs_py.ros import measurement_qos, output_qos
from visnav_sim.sim_node import SimNode, SimNodeError, check_parameter

pytestmark = pytest.mark.ros

SIM = [sys.executable, "-m", "visnav_sim.sim_node"]


@pytest.fixture()
def ros() -> Iterator[None]:
    rclpy.init()
    try:
        yield
    finally:
        rclpy.try_shutdown()


class Listener(Node):
    """Collects what the simulator publishes under /visnav; sets ``done`` on the last epoch."""

    def __init__(self, expected_epochs: int) -> None:
        super().__init__("sim_listener")
        self.expected = expected_epochs
        self.los_stamps: list[int] = []
        self.beacons: list[int] = []
        self.imu_stamps: list[int] = []
        self.odom_stamps: list[int] = []
        self.clock_ns: list[int] = []
        self.diagnostics: list[DiagnosticArray] = []
        self.done = threading.Event()
        self.create_subscription(PointCloud2, "/visnav/los", self._los, measurement_qos())
        self.create_subscription(Imu, "/visnav/imu", self._imu, measurement_qos())
        self.create_subscription(Odometry, "/visnav/truth/odom", self._odom, measurement_qos())
        self.create_subscription(Clock, "/clock", self._on_clock, output_qos())
        self.create_subscription(DiagnosticArray, "/diagnostics", self._diag, output_qos())

    @staticmethod
    def _ns(stamp: object) -> int:
        return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)  # type: ignore[attr-defined]

    def _los(self, msg: PointCloud2) -> None:
        los = los_from_pointcloud(msg)
        self.los_stamps.append(self._ns(msg.header.stamp))
        self.beacons.append(int(los.beacon_ids.size))
        self._check()

    def _imu(self, msg: Imu) -> None:
        self.imu_stamps.append(self._ns(msg.header.stamp))
        self._check()

    def _odom(self, msg: Odometry) -> None:
        self.odom_stamps.append(self._ns(msg.header.stamp))
        self._check()

    def _diag(self, msg: DiagnosticArray) -> None:
        self.diagnostics.append(msg)

    def _on_clock(self, msg: Clock) -> None:
        self.clock_ns.append(self._ns(msg.clock))

    def _check(self) -> None:
        if min(len(self.los_stamps), len(self.imu_stamps), len(self.odom_stamps)) >= self.expected:
            self.done.set()


WALL = 1_800_000_000_000_000_000  # 1.8e9 s in ns


def test_rate_factor_10_delivers_every_epoch_and_a_monotonic_clock(ros: None) -> None:
    listener = Listener(expected_epochs=201)
    executor = SingleThreadedExecutor()
    executor.add_node(listener)
    proc = subprocess.Popen(
        [*SIM, "--ros-args", "-r", "__ns:=/visnav", "-p", "rate_factor:=10.0",
         "-p", "duration:=2.0", "-p", "seed:=3", "-p", "wait_for_subscribers:=1",
         "-p", f"start_time_ns:={WALL}"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    try:
        deadline = time.monotonic() + 60.0
        last = WALL + 200 * 10_000_000

        def complete() -> bool:
            return (
                listener.done.is_set()
                and bool(listener.clock_ns) and listener.clock_ns[-1] == last
                and any(s.message == "finished" for d in listener.diagnostics for s in d.status)
            )

        while not complete() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        out, _ = proc.communicate(timeout=30.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        executor.shutdown()
        listener.destroy_node()
    assert listener.done.is_set(), out
    assert proc.returncode == 0, out
    assert "finished: 201 epochs published" in out
    # Wall-clock-like stamps, exact: start + k * 10 ms in int ns.
    expected = [WALL + k * 10_000_000 for k in range(201)]
    assert listener.los_stamps == expected  # every epoch, in order, none lost
    assert listener.imu_stamps == expected
    assert listener.odom_stamps == expected
    assert listener.beacons == [8] * 201
    clock = np.array(listener.clock_ns)
    assert clock.size >= 150
    assert np.all(np.diff(clock) >= 0)
    assert clock[-1] == expected[-1]
    final = [s for d in listener.diagnostics for s in d.status if s.message == "finished"]
    assert final and final[-1].name == "sim_node: world"
    values = {kv.key: kv.value for kv in final[-1].values}
    assert values["epochs_published"] == "201" and values["beacons_seen"] == "8"


def test_node_parameters_are_validated(ros: None) -> None:
    with pytest.raises(SimNodeError, match=r"rate_factor must be a finite number > 0, got 0\.0"):
        SimNode(parameter_overrides=[Parameter("rate_factor", value=0.0)])
    with pytest.raises(SimNodeError, match=r"unknown scenario 'mars'"):
        SimNode(parameter_overrides=[Parameter("scenario", value="mars")])
    node = SimNode(parameter_overrides=[Parameter("duration", value=0.5),
                                        Parameter("rate_factor", value=4.0)])
    try:
        assert node.world.n_epochs == 51 and node.sim_clock
        result = node.set_parameters([Parameter("rate_factor", value=2.0)])[0]
        assert not result.successful and "rate_factor" in result.reason
    finally:
        node.destroy_node()
    assert check_parameter("seed", -2) == "seed must be >= 0, got -2"
    assert check_parameter("sensor_frame", "") == "sensor_frame must not be empty"
    assert check_parameter("duration", 3.0) is None
    assert check_parameter("start_time_ns", WALL) is None
    reason = check_parameter("start_time_ns", -5)
    assert reason is not None and reason.startswith("start_time_ns must be in [0, ")


def test_invalid_start_exits_2_with_one_line_and_help_exits_0() -> None:
    bad = subprocess.run([*SIM, "--ros-args", "-p", "seed:=-4"], capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode == 2
    assert bad.stderr.strip() == "sim_node: error: seed must be >= 0, got -4"
    wrong_type = subprocess.run([*SIM, "--ros-args", "-p", "rate_factor:=fast"],
                                capture_output=True, text=True, timeout=60)
    assert wrong_type.returncode == 2
    assert wrong_type.stderr.strip().startswith("sim_node: error:")
    helped = subprocess.run([*SIM, "--help"], capture_output=True, text=True, timeout=60)
    assert helped.returncode == 0
    assert "rate_factor" in helped.stdout and "wait_for_subscribers" in helped.stdout


DOCK_YAML = """
name: dock_near
base: approach
duration: 60.0
chaser:
  velocity_time_constant: 0.3
  force_noise: [0.0, 0.0, 0.0]
  torque_noise: [0.0, 0.0, 0.0]
initial:
  position: [-0.3, 0.0, 0.0]
"""


class DockListener(Node):
    """Truth, diagnostics and the contact of a closed-loop sim_node; publishes commands."""

    def __init__(self) -> None:
        super().__init__("dock_listener")
        from diagnostic_msgs.msg import DiagnosticStatus
        from geometry_msgs.msg import AccelStamped, Twist
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        self.odom: list[Odometry] = []
        self.clock_ns: list[int] = []
        self.status: list[dict[str, str]] = []
        self.contact: list[DiagnosticStatus] = []
        self.create_subscription(Odometry, "/visnav/truth/odom", self.odom.append,
                                 measurement_qos())
        self.n_los = 0
        self.create_subscription(PointCloud2, "/visnav/los", self._los, measurement_qos())
        self.create_subscription(Imu, "/visnav/imu", lambda m: None, measurement_qos())
        self.create_subscription(Clock, "/clock", lambda m: self.clock_ns.append(
            Listener._ns(m.clock)), output_qos())
        self.create_subscription(DiagnosticArray, "/diagnostics", self._diag, output_qos())
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.create_subscription(DiagnosticStatus, "/visnav/dock/contact", self.contact.append,
                                 latched)
        self.accel = self.create_publisher(AccelStamped, "/visnav/cmd_accel", 10)
        self.vel = self.create_publisher(Twist, "/visnav/cmd_vel", 10)

    def _los(self, msg: PointCloud2) -> None:
        self.n_los += 1

    def _diag(self, msg: DiagnosticArray) -> None:
        for s in msg.status:
            if s.name == "sim_node: world":
                self.status.append({kv.key: kv.value for kv in s.values} | {"_msg": s.message})

    def send_accel(self, frame: str, x: float) -> None:
        from geometry_msgs.msg import AccelStamped

        msg = AccelStamped()
        msg.header.frame_id = frame
        msg.accel.linear.x = x
        self.accel.publish(msg)

    def send_vel(self, x: float) -> None:
        from geometry_msgs.msg import Twist

        msg = Twist()
        msg.linear.x = x
        self.vel.publish(msg)


def test_closed_loop_node_obeys_commands_times_out_and_reports_contact(
    ros: None, tmp_path: Path
) -> None:
    scenario = tmp_path / "dock_near.yaml"
    scenario.write_text(DOCK_YAML)
    li = DockListener()
    executor = SingleThreadedExecutor()
    executor.add_node(li)
    # rate_factor 2 and a 1 s (sim) timeout: the test's own publishing may pause up to
    # 0.5 s of wall time without a timeout the test did not ask for.
    proc = subprocess.Popen(
        [*SIM, "--ros-args", "-r", "__ns:=/visnav", "-p", "closed_loop:=true",
         "-p", f"dock_scenario:={scenario}", "-p", "rate_factor:=2.0",
         "-p", "command_timeout:=1.0", "-p", "wait_for_subscribers:=1",
         "-p", f"start_time_ns:={WALL}"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )

    def spin_until(cond: Any, timeout: float, each: Any = None) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if cond():
                return True
            if each is not None:
                each()
            executor.spin_once(timeout_sec=0.02)
        return bool(cond())

    def v_x() -> float:
        return float(li.odom[-1].twist.twist.linear.x) if li.odom else 0.0

    def last(key: str) -> int:
        return max((int(s.get(key, "0")) for s in li.status), default=0)

    ok = False
    try:
        assert spin_until(lambda: len(li.odom) > 5, 30.0), "no truth from the closed loop"
        # A target-frame acceleration toward the port: the chaser speeds up along +x.
        assert spin_until(lambda: v_x() > 0.004, 20.0,
                          lambda: li.send_accel("visnav_target", 0.02))
        # A NaN command is rejected (counted on /diagnostics) and does not renew the
        # held one: the acceleration times out, once, reported on /diagnostics.
        assert spin_until(lambda: last("commands_rejected") >= 1, 20.0,
                          lambda: li.send_accel("visnav_target", math.nan))
        assert spin_until(lambda: last("command_timeouts") >= 1, 20.0)
        timeout_diag = next(s for s in li.status if int(s["command_timeouts"]) >= 1)
        after_ns = WALL + round((float(timeout_diag["sim_time_s"]) + 0.011) * 1e9)
        # Zero command: the velocity holds (no noise in this scenario) for 0.3 s of sim.
        assert spin_until(lambda: Listener._ns(li.odom[-1].header.stamp) > after_ns + 3 * 10**8,
                          20.0)
        held = [float(o.twist.twist.linear.x) for o in li.odom
                if Listener._ns(o.header.stamp) >= after_ns]
        assert len(held) >= 30 and held[0] > 0.004
        np.testing.assert_allclose(held, held[0], rtol=0, atol=1e-12)
        assert last("command_timeouts") == 1
        # cmd_vel: the inner loop tracks 0.03 m/s to contact.
        assert spin_until(lambda: bool(li.contact), 60.0, lambda: li.send_vel(0.03))
        assert spin_until(lambda: any(s["_msg"] == "contact" for s in li.status), 10.0)
        ok = True
    finally:
        if proc.poll() is None:
            proc.terminate()
        out, _ = proc.communicate(timeout=30.0)
        executor.shutdown()
        li.destroy_node()
        if not ok:
            print(out)
    contact = li.contact[0]
    values = {kv.key: kv.value for kv in contact.values}
    assert set(values) == {"captured", "closing_speed_m_s", "lateral_miss_m",
                           "misalignment_deg", "time_s"}
    assert values["captured"] == "True" and contact.level == b"\x00", values  # OK
    assert 0.01 < float(values["closing_speed_m_s"]) <= 0.03
    assert float(values["lateral_miss_m"]) < 1e-6
    assert len(li.contact) == 1
    final = next(s for s in li.status if s["_msg"] == "contact")
    assert int(final["command_timeouts"]) == 1  # the one asked for, none while commanding
    assert int(final["commands_rejected"]) >= 1
    stamps = [Listener._ns(o.header.stamp) for o in li.odom]
    assert all((s - WALL) % 10_000_000 == 0 for s in stamps)  # exact epoch stamps
    assert np.all(np.diff(li.clock_ns) >= 0)
    assert out.count("command timeout at sim time") == 1
    assert "dock contact: captured=True" in out
