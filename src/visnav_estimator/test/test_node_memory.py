"""Bounded memory and log lines of an ``estimator_node`` process under huge malformed sets.

The node runs as its own process (``python -m visnav_estimator.estimator_node``) on the
synthetic approach of the fault tests, stamped near 1.8e9 s, its output captured. After
a warm-up of normal epochs its resident set (``VmRSS`` of ``/proc/PID/status``) is read;
then 100 sets of about 100 000 points arrive: half one point above ``max_los_points``
(refused from the CDR header, before decoding) and half at the limit with NaN ``x``
(decoded, refused by the checks). Once ``/diagnostics`` counts every one of them under
its reason, normal epochs follow. The node must publish a pose for each of them, be
back within 10 MB of its resident set before the huge sets, and never have written a
line longer than 400 characters.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu, PointCloud2
from visnav_estimator.estimator_node import bounded_log_message
from visnav_estimator.reasons import Reason
from visnav_msgs_py.cdr import serialize
from visnav_msgs_py.los import POINT_STEP, LosSet, los_to_cdr
from visnav_msgs_py.ros import measurement_qos

from visnav_estimator.config import EstimatorConfig
from visnav_msgs_py import builders

sys.path.insert(0, str(Path(__file__).resolve().parent))
from estimator_synthetic import BEACON_IDS, IMU_CFG, NOISE, imu_truth, measure

pytestmark = pytest.mark.ros

NS = "/visnav_memory"
FQN = f"{NS}/estimator_node"
T0 = 1_800_000_000_123_456_789  # ns: a wall-clock start
DT_NS = 10_000_000
N = 200
#: The node's limit here: high enough that a set at it is decoded (and its NaN found).
MAX_POINTS = 100_000
HUGE_SETS = 100
MAX_RSS_GROWTH_KB = 10 * 1024
MAX_LINE = 400
TIMEOUT = 20.0
#: 680 MB through loopback DDS: 8-13 s on an idle 2-core machine, far longer when loaded.
BURST_TIMEOUT = 120.0


class Run:
    """The synthetic approach as wire bytes: per epoch the IMU sample and the los set."""

    def __init__(self) -> None:
        truth = imu_truth(np.random.default_rng(71), N)
        rng = np.random.default_rng(72)
        nan = np.full(8, np.nan)
        self.stamps = [T0 + k * DT_NS for k in range(N)]
        self.los = [
            los_to_cdr(LosSet(t, BEACON_IDS, measure(rng, truth.truth.p[k], truth.truth.R[k]),
                              np.full(8, NOISE), nan, nan, nan, np.zeros(8), "visnav_sensor"))
            for k, t in enumerate(self.stamps)
        ]
        self.imu = [
            serialize(builders.imu(t, "visnav_sensor", truth.accel[k], truth.gyro[k], 1e-6, 1e-8),
                      "sensor_msgs/msg/Imu")
            for k, t in enumerate(self.stamps)
        ]


def huge_set(stamp: int, points: int) -> bytes:
    """The CDR bytes of a los set of ``points`` points whose every ``x`` is NaN."""
    ids = np.arange(1, points + 1, dtype=np.uint32)
    nan = np.full(points, np.nan)
    raw = bytearray(los_to_cdr(LosSet(
        stamp, ids, np.tile([1.0, 0.0, 0.0], (points, 1)), np.full(points, NOISE), nan, nan,
        nan, np.zeros(points), "visnav_sensor")))
    start = len(raw) - 1 - points * POINT_STEP  # the point data, then is_dense
    assert int.from_bytes(raw[start - 4:start], "little") == points * POINT_STEP
    points_bytes = np.frombuffer(raw, dtype=np.uint8, count=points * POINT_STEP, offset=start)
    x = points_bytes.reshape(points, POINT_STEP)[:, :8]  # x: the first field, float64
    assert np.all(x.copy().view(np.float64) == 1.0)
    x[:] = np.frombuffer(np.float64(np.nan).tobytes(), dtype=np.uint8)
    return bytes(raw)


def rss_kb(pid: int) -> int:
    """``VmRSS`` of process ``pid``, kB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError(f"no VmRSS in /proc/{pid}/status")


class NodeProcess:
    """``estimator_node`` as a process, every line it writes collected."""

    def __init__(self, params: Path) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "visnav_estimator.estimator_node", "--ros-args",
             "-r", f"__ns:={NS}", "--params-file", str(params)],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=dict(os.environ),
        )
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for raw in self.proc.stdout:
            self.lines.append(raw.decode("utf-8", "replace").rstrip("\n"))

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            status = self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            status = self.proc.wait()
        self._reader.join(timeout=5)
        return status


class Probe:
    """The test's publishers and listeners, in a private context."""

    def __init__(self, node: NodeProcess) -> None:
        self.process = node
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node("memory_probe", namespace=NS, context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.poses: list[PoseWithCovarianceStamped] = []
        self.counters: dict[str, str] = {}
        keep = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(PoseWithCovarianceStamped, "pose_cov",
                                      self.poses.append, keep)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, keep)
        self.los = self.node.create_publisher(PointCloud2, "los", measurement_qos())
        self.imu = self.node.create_publisher(Imu, "imu", measurement_qos())

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == FQN:
                self.counters = {kv.key: kv.value for kv in status.values}

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)

    def spin_until(self, done: Callable[[], bool], what: str, timeout: float = TIMEOUT) -> None:
        deadline = time.monotonic() + timeout
        while not done():
            assert self.process.proc.poll() is None, (
                f"estimator_node exited ({self.process.proc.returncode}) waiting for {what}: "
                + "\n".join(self.process.lines[-20:]))
            assert time.monotonic() < deadline, (
                f"timed out waiting for {what}; /diagnostics: {self.counters}")
            self.executor.spin_once(timeout_sec=0.02)

    def feed(self, run: Run, ks: range) -> None:
        """Publish epochs ``ks`` (IMU, then los), each after the previous one's pose."""
        for k in ks:
            before = len(self.poses)
            self.imu.publish(run.imu[k])
            self.los.publish(run.los[k])
            self.spin_until(lambda b=before: len(self.poses) > b, f"pose_cov of epoch {k}")

    def counter(self, reason: Reason) -> int:
        return int(self.counters.get(reason.counter, "0"))


@pytest.fixture
def node_and_probe(tmp_path: Path) -> Iterator[tuple[NodeProcess, Probe]]:
    cfg = EstimatorConfig(mode="ekf_imu", max_los_points=MAX_POINTS, **IMU_CFG)
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(
        {"/**/estimator_node": {"ros__parameters": cfg.to_parameter_dict()}}), encoding="utf-8")
    node = NodeProcess(params)
    probe = Probe(node)
    try:
        yield node, probe
    finally:
        probe.close()
        node.stop()


def test_huge_malformed_sets_leave_memory_and_log_lines_bounded(
    node_and_probe: tuple[NodeProcess, Probe],
) -> None:
    node, probe = node_and_probe
    run = Run()
    probe.spin_until(lambda: probe.los.get_subscription_count() > 0
                     and probe.imu.get_subscription_count() > 0
                     and all(s.get_publisher_count() > 0 for s in probe.node.subscriptions),
                     "discovery", timeout=60.0)
    probe.feed(run, range(0, 100))
    before = rss_kb(node.proc.pid)

    last = run.stamps[99]
    above = huge_set(last + 1, MAX_POINTS + 1)  # refused from its header
    at_limit = huge_set(last + 2, MAX_POINTS)  # decoded; every x is NaN
    t_start = time.monotonic()
    for i in range(HUGE_SETS):
        probe.los.publish(above if i % 2 == 0 else at_limit)
    probe.spin_until(lambda: probe.counter(Reason.TOO_MANY_POINTS) >= HUGE_SETS // 2
                     and probe.counter(Reason.NON_FINITE) >= HUGE_SETS // 2,
                     "every huge set counted on /diagnostics", timeout=BURST_TIMEOUT)
    t_rejected = time.monotonic() - t_start
    counted = rss_kb(node.proc.pid)

    poses = len(probe.poses)
    probe.feed(run, range(100, N))
    after = rss_kb(node.proc.pid)
    print(f"estimator_node VmRSS: {before} kB before, {counted} kB once the {HUGE_SETS} huge "
          f"sets were counted ({t_rejected:.1f} s), {after} kB after {N - 100} more epochs")

    assert probe.counter(Reason.TOO_MANY_POINTS) == HUGE_SETS // 2
    assert probe.counter(Reason.NON_FINITE) == HUGE_SETS // 2
    assert int(probe.counters["rejected_total"]) == HUGE_SETS
    # Poses resume at once, each stamped with its los stamp.
    assert [builders.time_to_ns(m.header.stamp) for m in probe.poses[poses:]] == \
        run.stamps[100:N]
    assert after - before < MAX_RSS_GROWTH_KB, (before, counted, after)

    assert node.stop() == 0
    lines = node.lines
    assert any(f"({Reason.TOO_MANY_POINTS.value})" in line for line in lines), lines
    assert any(f"({Reason.NON_FINITE.value})" in line for line in lines), lines
    longest = max(lines, key=len)
    print(f"longest of the node's {len(lines)} lines: {len(longest)} characters")
    assert len(longest) <= MAX_LINE, (len(longest), longest[:600])


@pytest.mark.parametrize("text_chars", [0, 100, 400, 800_000])
def test_a_log_line_is_cut_to_its_bound_saying_so(text_chars: int) -> None:
    name = "visnav_memory.estimator_node"
    text = "x" * text_chars
    message = bounded_log_message("rejected input (malformed): ", text, " (+3 more)", name)
    # The line rcutils writes with its default format, at a 10-digit wall-clock time.
    line = f"[ERROR] [1800000000.123456789] [{name}]: {message}"
    assert len(line) <= MAX_LINE
    assert message.startswith("rejected input (malformed): x" if text_chars else
                              "rejected input (malformed):  (+3 more)")
    assert message.endswith(" (+3 more)")
    if len(line) < MAX_LINE - 20:
        assert text in message
    else:
        assert message.endswith(f"... ({text_chars} characters) (+3 more)")
