"""driver_node over real rclpy (localhost DDS) with serial bytes replayed through a pty."""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import threading
import time
import tty
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.context import Context
from rclpy.executors import MultiThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import PointCloud2
from visnav_driver.driver_node import DriverNode
from visnav_driver.errors import DriverParameterError
from visnav_msgs_py.los import LosSet, los_from_pointcloud
from visnav_msgs_py.ros import measurement_qos, output_qos
from visnav_msgs_py.serial_protocol import (
    BeaconCommand,
    BeaconOp,
    FrameParser,
    Measurement,
    MeasurementFlags,
    Solution,
    Status,
    encode,
)

EOC = int(MeasurementFlags.END_OF_CYCLE)
SAT = int(MeasurementFlags.SATURATED)
SCALE = 0.01 / 0.7  # the default linear map, m per unit voltage


class Pty:
    """A pseudo-terminal standing in for the sensor: raw mode, stable symlink."""

    def __init__(self, link: Path) -> None:
        self.link = link
        self.master = -1
        self.slave = -1
        self.plug()

    def plug(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        tmp = self.link.with_suffix(".tmp")
        tmp.unlink(missing_ok=True)
        tmp.symlink_to(os.ttyname(self.slave))
        os.replace(tmp, self.link)

    def unplug(self) -> None:
        self.link.unlink(missing_ok=True)
        for fd in (self.master, self.slave):
            if fd >= 0:
                os.close(fd)
        self.master = self.slave = -1

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                n = os.write(self.master, view)
            except BlockingIOError:
                time.sleep(0.001)
                continue
            view = view[n:]

    def read(self) -> bytes:
        try:
            return os.read(self.master, 65536)
        except (BlockingIOError, OSError):
            return b""


class Listener:
    """Collects los sets and diagnostics; waits on conditions, not fixed sleeps."""

    def __init__(
        self, ctx: Context, driver: DriverNode | None = None, ns: str = "", port: str = ""
    ) -> None:
        # the driver's namespace, and only diagnostics naming its port: another test
        # session on the same ROS domain cannot interfere
        self.port = driver.get_parameter("port").value if driver is not None else port
        namespace = driver.get_namespace() if driver is not None else ns
        self.node = Node("driver_test_listener", namespace=namespace, context=ctx)
        self.cond = threading.Condition()
        self.los: list[LosSet] = []
        self.diag: list[dict[str, dict[str, str]]] = []
        self.node.create_subscription(PointCloud2, "los", self._on_los, measurement_qos())
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, output_qos())

    def _on_los(self, msg: PointCloud2) -> None:
        with self.cond:
            self.los.append(los_from_pointcloud(msg))
            self.cond.notify_all()

    def _on_diag(self, msg: DiagnosticArray) -> None:
        statuses = {s.name: {kv.key: kv.value for kv in s.values} for s in msg.status}
        if statuses.get("driver_node: link", {}).get("port") != self.port:
            return
        with self.cond:
            self.diag.append(statuses)
            self.cond.notify_all()

    def wait(self, pred: Callable[[], bool], timeout: float = 10.0) -> bool:
        with self.cond:
            return self.cond.wait_for(pred, timeout)

    def last_link(self) -> dict[str, str]:
        for d in reversed(self.diag):
            if "driver_node: link" in d:
                return d["driver_node: link"]
        return {}


@pytest.fixture
def ros() -> Iterator[Context]:
    ctx = Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


@pytest.fixture
def pty(tmp_path: Path) -> Iterator[Pty]:
    p = Pty(tmp_path / "sensor")
    yield p
    p.unplug()


def _spin(ctx: Context, *nodes: Node) -> tuple[MultiThreadedExecutor, threading.Thread]:
    ex = MultiThreadedExecutor(num_threads=2, context=ctx)
    for n in nodes:
        ex.add_node(n)
    th = threading.Thread(target=ex.spin, daemon=True)
    th.start()
    return ex, th


_IDS = itertools.count()


def _driver(ctx: Context, port: Path, **params: Any) -> DriverNode:
    values: dict[str, Any] = {
        "port": str(port),
        "beacon_ids": [1, 2, 3],
        "diagnostics_period": 0.1,
        "stamp_source": "sensor",
    }
    values.update(params)
    return DriverNode(
        context=ctx,
        namespace=f"/driver_test_{os.getpid()}_{next(_IDS)}",
        parameter_overrides=[Parameter(k, value=v) for k, v in values.items()],
    )


def _cycle(k: int, seq0: int, energy: float = 0.75, sat_beacon: int = 0) -> bytes:
    """Three beacons; beacon b at V_y = 0.1 b, V_z = -0.05 b (terminal pairs sum to 4 V)."""
    out = bytearray()
    for j, b in enumerate((1, 2, 3)):
        vy, vz = 0.1 * b, -0.05 * b
        flags = (EOC if j == 2 else 0) | (SAT if b == sat_beacon else 0)
        m = Measurement(
            1_000_000 + 10_000 * k + 1000 * j, b, k, j, flags,
            2 * (1 - vy), 2 * (1 + vy), 2 * (1 + vz), 2 * (1 - vz), energy,
        )  # fmt: skip
        out += encode(m, (seq0 + j) % 65536)
    return bytes(out)


def _expected_vectors() -> np.ndarray:
    b = np.array([1.0, 2.0, 3.0])
    y, z = SCALE * 0.1 * b, SCALE * -0.05 * b
    v = np.column_stack((np.full(3, 0.01), -y, -z))
    return v / np.linalg.norm(v, axis=1)[:, None]


def test_replayed_frames_give_one_los_per_cycle(ros: Context, pty: Pty) -> None:
    driver = _driver(ros, pty.link)
    listener = Listener(ros, driver)
    ex, th = _spin(ros, driver, listener.node)
    try:
        assert driver.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert driver.trigger_activate() == TransitionCallbackReturn.SUCCESS
        data = b"".join(_cycle(k, 3 * k, energy=0.9) for k in range(20))
        data += encode(Status(2_000_000, 100, 3, 0, 0.01, 0), 60)
        data += encode(Solution(1.0, 2.0, 3.0, 0.0, 0.1, 0.0), 61)
        pty.write(data[:1000])
        pty.write(data[1000:])
        assert listener.wait(lambda: len(listener.los) >= 20)
        los = listener.los
        assert len(los) == 20
        for k, s in enumerate(los):
            np.testing.assert_array_equal(s.beacon_ids, [1, 2, 3])
            np.testing.assert_allclose(s.vectors, _expected_vectors(), atol=1e-7)
            np.testing.assert_allclose(s.t_offset, [0.0, 0.001, 0.002], atol=1e-12)
            assert s.stamp == 1_000_000_000 + 10_000_000 * k  # integer ns, exact
            np.testing.assert_allclose(s.intensity, 0.9, rtol=1e-6)
            assert np.all(s.sigma > 0)
        # level 0.9 > 0.75·1.01: the driver steps every beacon down, one step per cycle
        cmds: list[BeaconCommand] = []
        parser = FrameParser()

        deadline = time.monotonic() + 5.0
        quiet = 0
        while time.monotonic() < deadline and quiet < 10:  # until 0.2 s without commands
            new = [f.payload for f in parser.feed(pty.read())]
            cmds.extend(new)  # type: ignore[arg-type]
            steps = sum(c.op == BeaconOp.STEP_DOWN for c in cmds)
            quiet = quiet + 1 if not new and steps >= 51 else 0
            listener.wait(lambda: False, 0.02)
        assert cmds[:3] == [BeaconCommand(b, BeaconOp.ON, 0.0) for b in (1, 2, 3)]
        # The replayed level never responds; the pending-step prediction stops stepping
        # once 0.9 · 0.99ⁿ < 0.75 · 1.01, i.e. after 17 steps, when the 20 cycles arrive
        # faster than the steps could act; at most one step per cycle.
        for b in (1, 2, 3):
            n = sum(c.op == BeaconOp.STEP_DOWN and c.beacon_id == b for c in cmds)
            assert 17 <= n <= 20
        assert not any(c.op == BeaconOp.STEP_UP for c in cmds)
        assert parser.stats.crc_errors == 0 and parser.stats.sequence_gaps == 0

        def diag_done() -> bool:
            link = listener.last_link()
            return link.get("status_frames") == "1" and link.get("solution_frames") == "1"

        assert listener.wait(diag_done)
        link = listener.last_link()
        assert link["state"] == "connected"
        assert link["frames"] == "62" and link["crc_errors"] == "0"
        beacons = listener.diag[-1]["driver_node: beacons"]
        assert float(beacons["beacon_2_level"]) == pytest.approx(0.9, rel=1e-6)
        assert driver.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
        assert driver.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
        assert driver.link is None
    finally:
        driver.close()
        ex.shutdown()
        th.join(5)
        driver.destroy_node()
        listener.node.destroy_node()


def test_host_stamps_are_integer_ns_at_wall_clock_time(ros: Context, pty: Pty) -> None:
    # stamp_source host: the node's clock is system time (about 1.8e9 s), and a stamp is
    # the sensor time mapped by an integer offset, so the 10 ms between cycles is exact
    # whenever the offset holds (it only moves when a less delayed read comes)
    driver = _driver(ros, pty.link, stamp_source="host")
    listener = Listener(ros, driver)
    ex, th = _spin(ros, driver, listener.node)
    try:
        assert driver.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert driver.trigger_activate() == TransitionCallbackReturn.SUCCESS
        before = time.time_ns()
        pty.write(b"".join(_cycle(k, 3 * k) for k in range(10)))
        assert listener.wait(lambda: len(listener.los) >= 10)
        after = time.time_ns()
        stamps = [s.stamp for s in listener.los]
        assert all(type(t) is int for t in stamps)
        assert before - 200_000_000 <= stamps[0] and stamps[-1] <= after
        sensor_ns = [(1_000_000 + 10_000 * k) * 1000 for k in range(10)]
        offsets = [t - s for t, s in zip(stamps, sensor_ns, strict=True)]
        # from one cycle to the next the offset grows by at most the 100 ppm drift allowance
        assert all(b - a <= 1_000 for a, b in itertools.pairwise(offsets))
        assert all(b > a for a, b in itertools.pairwise(stamps))
    finally:
        driver.close()
        ex.shutdown()
        th.join(5)
        driver.destroy_node()
        listener.node.destroy_node()


def test_saturated_samples_never_published(ros: Context, pty: Pty) -> None:
    driver = _driver(ros, pty.link, power_control=False)
    listener = Listener(ros, driver)
    ex, th = _spin(ros, driver, listener.node)
    try:
        assert driver.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert driver.trigger_activate() == TransitionCallbackReturn.SUCCESS
        pty.write(b"".join(_cycle(k, 3 * k, sat_beacon=2) for k in range(10)))
        assert listener.wait(lambda: len(listener.los) >= 10)
        assert all(list(s.beacon_ids) == [1, 3] for s in listener.los)

        def counted() -> bool:
            return (
                listener.diag[-1].get("driver_node: measurements", {}).get("saturated_dropped")
                == "10"
                if listener.diag
                else False
            )

        assert listener.wait(counted)
        assert pty.read() == b""  # no power control: no commands
    finally:
        driver.close()
        ex.shutdown()
        th.join(5)
        driver.destroy_node()
        listener.node.destroy_node()


def test_unplug_replug_reconnects(ros: Context, pty: Pty) -> None:
    driver = _driver(ros, pty.link, power_control=False, reconnect_max_delay=0.2)
    listener = Listener(ros, driver)
    ex, th = _spin(ros, driver, listener.node)
    try:
        assert driver.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert driver.trigger_activate() == TransitionCallbackReturn.SUCCESS
        pty.write(b"".join(_cycle(k, 3 * k) for k in range(5)))
        assert listener.wait(lambda: len(listener.los) >= 5)
        pty.unplug()
        assert listener.wait(lambda: listener.last_link().get("state") == "disconnected")
        assert listener.last_link()["outages"] == "1"
        pty.plug()
        replugged = time.monotonic()
        k = 5
        while time.monotonic() - replugged < 3.0 and len(listener.los) < 6:
            pty.write(_cycle(k, 3 * k))
            k += 1
            listener.wait(lambda: len(listener.los) >= 6, 0.05)
        assert len(listener.los) >= 6
        assert time.monotonic() - replugged < 2.0
        assert listener.wait(lambda: listener.last_link().get("connects") == "2")
        link = listener.last_link()
        assert link["state"] == "connected" and float(link["last_outage_s"]) > 0.0
    finally:
        driver.close()
        ex.shutdown()
        th.join(5)
        driver.destroy_node()
        listener.node.destroy_node()


def test_bad_parameters_and_files_are_refused(ros: Context, tmp_path: Path) -> None:
    with pytest.raises(DriverParameterError, match=r"1\.5"):
        _driver(ros, tmp_path / "x", set_point=1.5)
    with pytest.raises(DriverParameterError, match="baud"):
        _driver(ros, tmp_path / "x", baud="fast")
    driver = _driver(ros, tmp_path / "absent")
    try:
        res = driver.set_parameters([Parameter("baud", value=12345)])
        assert not res[0].successful and "12345" in res[0].reason
        res = driver.set_parameters([Parameter("beacon_ids", value=[1, 1])])
        assert not res[0].successful and "distinct" in res[0].reason
        res = driver.set_parameters([Parameter("measurement_qos", value="fast")])
        assert not res[0].successful and "fast" in res[0].reason
        # the device is absent: configure fails with the reason, the node stays unconfigured
        assert driver.trigger_configure() == TransitionCallbackReturn.FAILURE
        bad = tmp_path / "cal.json"
        bad.write_text(json.dumps({"model": "no-such-model"}))
        pty = Pty(tmp_path / "present")
        try:
            res = driver.set_parameters(
                [
                    Parameter("port", value=str(pty.link)),
                    Parameter("calibration_file", value=str(bad)),
                ]
            )
            assert all(r.successful for r in res)
            assert driver.trigger_configure() == TransitionCallbackReturn.FAILURE
            driver.set_parameters([Parameter("calibration_file", value="")])
            assert driver.trigger_configure() == TransitionCallbackReturn.SUCCESS
            assert driver.link is not None and driver.link.is_open
            assert driver.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
        finally:
            pty.unplug()
    finally:
        driver.destroy_node()


DRIVER_YAML = Path(__file__).resolve().parents[1] / "config" / "driver.yaml"


def test_executable_autostarts_when_the_device_appears(ros: Context, tmp_path: Path) -> None:
    link = tmp_path / "late_sensor"
    ns = f"/driver_exe_{os.getpid()}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "visnav_driver.driver_node", "--ros-args",
         "--params-file", str(DRIVER_YAML), "-r", f"__ns:={ns}",
         "-p", f"port:={link}", "-p", "beacon_ids:=[1, 2, 3]", "-p", "stamp_source:=sensor",
         "-p", "reconnect_max_delay:=0.1", "-p", "diagnostics_period:=0.1"],
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    listener = Listener(ros, ns=ns, port=str(link))
    ex, th = _spin(ros, listener.node)
    pty: Pty | None = None
    try:
        # the device is absent at start: the node keeps retrying configure
        assert listener.wait(lambda: False, 0.3) is False and proc.poll() is None
        pty = Pty(link)
        k = 0
        deadline = time.monotonic() + 20.0
        while len(listener.los) < 5 and time.monotonic() < deadline:
            pty.write(_cycle(k, 3 * k))
            k += 1
            listener.wait(lambda: len(listener.los) >= 5, 0.05)
        assert len(listener.los) >= 5
        assert listener.wait(lambda: listener.last_link().get("state") == "connected")
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=15)
        assert proc.returncode == 0, err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        ex.shutdown()
        th.join(5)
        listener.node.destroy_node()
        if pty is not None:
            pty.unplug()


def test_executable_refuses_bad_parameters_and_prints_help() -> None:
    res = subprocess.run(
        [sys.executable, "-m", "visnav_driver.driver_node", "--ros-args", "-p",
         "set_point:=1.5"],
        capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        "driver_node: error: set_point must be in (0.0, 1.0), got 1.5"
    ]
    res = subprocess.run(
        [sys.executable, "-m", "visnav_driver.driver_node", "--help"],
        capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    assert res.returncode == 0 and "calibration_file" in res.stdout and "autostart" in res.stdout
