"""Fault injection into a live ``estimator_node`` over localhost DDS, wall-clock stamps.

One node per filter mode gets a synthetic approach stamped near 1.8e9 s (IMU at each
epoch's stamp), with every fault class of the robot-grade input checks in between: a
far-future stamp, a jump back, NaN/Inf fields, huge sets, implausible IMU samples, a run
of bad IMU samples, clouds missing fields. The node must never die, never publish NaN
or a covariance that is not positive definite, count every rejection in
``/diagnostics``, publish again right after each fault, stamp every output with its
``los`` stamp exactly, and keep every pose within 10 sigma of the truth.
"""

from __future__ import annotations

import resource
import sys
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu, PointCloud2
from visnav_estimator.estimator_node import EstimatorNode
from visnav_msgs_py.cdr import serialize
from visnav_msgs_py.los import LosSet, los_to_cdr, los_to_pointcloud
from visnav_msgs_py.ros import measurement_qos

from visnav_estimator.config import EstimatorConfig
from visnav_msgs_py import builders

sys.path.insert(0, str(Path(__file__).resolve().parent))
from estimator_synthetic import BEACON_IDS, IMU_CFG, NOISE, imu_truth, measure

pytestmark = pytest.mark.ros

NS = "/visnav_faults"
FQN = f"{NS}/estimator_node"
T0 = 1_800_000_000_123_456_789  # ns: a wall-clock start, no float holds it exactly
DT_NS = 10_000_000
N = 400
TIMEOUT = 10.0


class Run:
    """The synthetic approach: per epoch the IMU bytes, the los set and the truth."""

    def __init__(self) -> None:
        self.truth = imu_truth(np.random.default_rng(71), N)
        rng = np.random.default_rng(72)
        self.sets: list[LosSet] = []
        self.imu: list[bytes] = []
        nan = np.full(8, np.nan)
        for k in range(N):
            t = T0 + k * DT_NS
            b = measure(rng, self.truth.truth.p[k], self.truth.truth.R[k])
            self.sets.append(LosSet(t, BEACON_IDS, b, np.full(8, NOISE), nan, nan, nan,
                                    np.zeros(8), "visnav_sensor"))
            self.imu.append(self.imu_bytes(t, self.truth.accel[k], self.truth.gyro[k]))

    @staticmethod
    def imu_bytes(t: int, accel: Any, gyro: Any) -> bytes:
        return serialize(builders.imu(t, "visnav_sensor", accel, gyro, 1e-6, 1e-8),
                         "sensor_msgs/msg/Imu")

    def position(self, t_ns: int) -> np.ndarray:
        k = (t_ns - T0) // DT_NS
        return np.asarray(self.truth.truth.p[k])


class Harness:
    def __init__(self, mode: str) -> None:
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        cfg = EstimatorConfig(mode=mode, **IMU_CFG)
        overrides = [Parameter(k, value=v) for k, v in cfg.to_parameter_dict().items()]
        self.node = EstimatorNode(context=self.ctx, namespace=NS, parameter_overrides=overrides)
        self.probe = rclpy.create_node("fault_probe", namespace=NS, context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.executor.add_node(self.probe)
        self.received: dict[str, list[Any]] = defaultdict(list)
        keep = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
        for topic, cls in (("pose", PoseStamped), ("pose_cov", PoseWithCovarianceStamped),
                           ("glsdc/pose", PoseWithCovarianceStamped),
                           ("/diagnostics", DiagnosticArray)):
            self.probe.create_subscription(
                cls, topic, lambda m, t=topic: self.received[t].append(m), keep)
        self.los = self.probe.create_publisher(PointCloud2, "los", measurement_qos())
        self.imu = self.probe.create_publisher(Imu, "imu", measurement_qos())
        self.spin_until(lambda: self.los.get_subscription_count() > 0
                        and self.imu.get_subscription_count() > 0
                        and all(s.get_publisher_count() > 0 for s in self.probe.subscriptions),
                        "discovery")

    def close(self) -> None:
        self.executor.shutdown()
        self.node.close()
        self.node.destroy_node()
        self.probe.destroy_node()
        rclpy.try_shutdown(context=self.ctx)

    def spin_until(self, done: Callable[[], bool], what: str, timeout: float = TIMEOUT) -> None:
        deadline = time.monotonic() + timeout
        while not done():
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            self.executor.spin_once(timeout_sec=0.02)

    def feed(self, run: Run, ks: range, shift: int = 0, wait: str = "pose_cov") -> None:
        """Publish epochs ``ks`` (IMU, then los; stamps + ``shift`` ns), each after the
        previous one's ``wait`` message."""
        for k in ks:
            before = len(self.received[wait])
            los = run.sets[k]
            t = los.stamp + shift
            self.imu.publish(run.imu_bytes(t, run.truth.accel[k], run.truth.gyro[k])
                             if shift else run.imu[k])
            self.los.publish(los_to_cdr(los._replace(stamp=t)))
            self.spin_until(lambda b=before: len(self.received[wait]) > b,
                            f"{wait} of epoch {k}")

    def counters(self) -> dict[str, str]:
        out: dict[str, str] = {}
        for msg in self.received["/diagnostics"]:
            for status in msg.status:
                if status.name == FQN:
                    out = {kv.key: kv.value for kv in status.values}
        return out

    def wait_counter(self, key: str, at_least: int) -> None:
        self.spin_until(lambda: int(self.counters().get(key, "0")) >= at_least,
                        f"{key} >= {at_least} on /diagnostics", timeout=2 * TIMEOUT)


@pytest.fixture(scope="module")
def run() -> Run:
    return Run()


@pytest.fixture(scope="module", params=["ekf", "ekf_imu"])
def harness(request: pytest.FixtureRequest) -> Iterator[Harness]:
    h = Harness(request.param)
    yield h
    h.close()


def _check_outputs(h: Harness, run: Run, shifts: dict[int, int]) -> None:
    """Every pose_cov finite, positive definite, stamped as a published los and within
    10 sigma of the truth (``shifts``: ns added to the epochs' stamps in a phase)."""
    msgs = h.received["pose_cov"]
    assert msgs, "no pose_cov at all"
    for msg in msgs:
        t = builders.time_to_ns(msg.header.stamp)
        base = next((t - s for s in shifts.values()
                     if 0 <= (t - s - T0) < N * DT_NS and (t - s - T0) % DT_NS == 0), None)
        assert base is not None, f"pose_cov stamped {t} ns is no los stamp"
        p = msg.pose.pose.position
        pos = np.array([p.x, p.y, p.z])
        cov = np.asarray(msg.pose.covariance, dtype=np.float64).reshape(6, 6)
        assert np.all(np.isfinite(pos)) and np.all(np.isfinite(cov))
        assert np.all(np.linalg.eigvalsh(0.5 * (cov + cov.T)) > 0.0)
        err = np.abs(pos - run.position(base))
        assert np.all(err <= 10.0 * np.sqrt(np.diag(cov)[:3])), (t, err, np.diag(cov)[:3])
    for msg in h.received["pose"]:
        v = msg.pose.position
        assert np.all(np.isfinite([v.x, v.y, v.z]))


def _rss_kb() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


def test_every_fault_is_rejected_counted_and_recovered(harness: Harness, run: Run) -> None:
    h = harness
    mode = h.node._config.mode
    shifts = {0: 0}
    h.feed(run, range(0, 60))
    # Pose stamps are the los stamps exactly (no float round trip at 1.8e9 s).
    los_stamps = {s.stamp for s in run.sets[:60]}
    assert {builders.time_to_ns(m.header.stamp) for m in h.received["pose"]} <= los_stamps

    # A far-future los set and IMU sample: dropped, and the next epochs go on.
    future = run.sets[60]._replace(stamp=run.sets[60].stamp + 10**6 * 10**9)
    h.los.publish(los_to_cdr(future))
    h.imu.publish(Run.imu_bytes(future.stamp, run.truth.accel[60], run.truth.gyro[60]))
    poses = len(h.received["pose_cov"])
    h.feed(run, range(60, 100))
    assert len(h.received["pose_cov"]) - poses == 40  # every epoch right after it
    h.wait_counter("rejected_future_stamp", 2)

    # NaN / Inf fields, a cloud missing a field, an undecodable cloud.
    last = run.sets[99]
    nan_cloud = los_to_pointcloud(last._replace(stamp=last.stamp + 1))
    points = np.frombuffer(bytes(nan_cloud.data), dtype=np.float64).copy()
    points[0] = np.nan  # x of the first point
    nan_cloud.data = np.frombuffer(points.tobytes(), dtype=np.uint8)
    inf_sigma = last._replace(stamp=last.stamp + 2, sigma=np.where(
        np.arange(8) == 1, np.inf, last.sigma))
    cloud = los_to_pointcloud(last._replace(stamp=last.stamp + 3))
    cloud.fields = [f for f in cloud.fields if f.name != "x"]
    for data in (serialize(nan_cloud, "sensor_msgs/msg/PointCloud2"), los_to_cdr(inf_sigma),
                 serialize(cloud, "sensor_msgs/msg/PointCloud2"), b"\x00\x01\x00\x00bad"):
        h.los.publish(data)
    nan_imu = builders.imu(last.stamp + 4, "visnav_sensor", [0.0] * 3, [0.0] * 3, 1e-6, 1e-8)
    nan_imu.linear_acceleration.x = float("nan")
    h.imu.publish(serialize(nan_imu, "sensor_msgs/msg/Imu"))
    h.feed(run, range(100, 120))
    h.wait_counter("rejected_non_finite", 3)
    h.wait_counter("rejected_malformed", 2)

    # Huge sets: refused before decoding, memory back where it was.
    huge = LosSet(last.stamp + 5, np.arange(20_000, dtype=np.uint32),
                  np.tile([1.0, 0.0, 0.0], (20_000, 1)), np.full(20_000, NOISE),
                  np.full(20_000, np.nan), np.full(20_000, np.nan), np.full(20_000, np.nan),
                  np.zeros(20_000), "visnav_sensor")
    raw = bytearray(los_to_cdr(huge))
    raw[-100:] = b"\xff" * 100  # malformed as well
    # This process holds the publisher's DDS history as well: a first 100 sets warm
    # those buffers, the next 100 must not make the process grow.
    seen = int(h.counters().get("rejected_too_many_points", "0"))
    for batch in (1, 2):
        if batch == 2:
            rss = _rss_kb()
        for _ in range(100):
            h.los.publish(bytes(raw))
        h.wait_counter("rejected_too_many_points", seen + 100 * batch)
    h.feed(run, range(120, 140))
    assert _rss_kb() - rss < 10 * 1024, "RSS grew by more than 10 MB"

    # Implausible IMU samples: one beyond range, one spike; both bridged.
    k = 140
    t = run.sets[k].stamp
    h.imu.publish(Run.imu_bytes(t - 5_000_000, [1e6, 0.0, 0.0], run.truth.gyro[k]))
    h.imu.publish(Run.imu_bytes(t - 4_000_000, np.asarray(run.truth.accel[k]) + 30.0,
                                run.truth.gyro[k]))
    h.feed(run, range(140, 170))
    h.wait_counter("rejected_imu_out_of_range", 1)
    h.wait_counter("rejected_imu_spike", 1)

    # A run of bad IMU samples: ekf_imu falls back to GLSDC poses, then recovers.
    for j in range(170, 200):
        t = run.sets[j].stamp
        h.imu.publish(Run.imu_bytes(t, [500.0, 0.0, 0.0], [0.0, 0.0, 50.0]))
        before = len(h.received["pose_cov"])
        h.los.publish(los_to_cdr(run.sets[j]))
        h.spin_until(lambda b=before: len(h.received["pose_cov"]) > b, f"pose_cov of {j}")
    h.wait_counter("rejected_imu_out_of_range", 31)
    if mode == "ekf_imu":
        h.wait_counter("events_imu_fault", 1)
    h.feed(run, range(200, 260))

    # A jump back in time (a bag replayed in a loop): reset, poses again at once.
    back = -60 * 10**9
    shifts[1] = back
    poses = len(h.received["pose_cov"])
    # (The first epoch of the new run may come before its IMU sample: GLSDC only.)
    h.feed(run, range(260, 300), shift=back, wait="glsdc/pose")
    h.spin_until(lambda: len(h.received["pose_cov"]) - poses >= 39, "poses after the jump")
    first = min(builders.time_to_ns(m.header.stamp) for m in h.received["pose_cov"][poses:])
    assert first - (run.sets[260].stamp + back) <= 500_000_000  # within 0.5 s
    h.wait_counter("events_time_jump_back", 1)

    _check_outputs(h, run, shifts)
    assert h.node.context.ok()
