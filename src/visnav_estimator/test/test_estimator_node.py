"""Tests of the live ``estimator_node`` over real rclpy and localhost DDS.

Each test runs an :class:`~visnav_estimator.estimator_node.EstimatorNode` in its own rclpy
context, in one executor with a test node that publishes ``los``/``imu`` (the bytes of a
short simulated approach) and listens to every output. The test thread spins that
executor until an awaited event happens (a message arrived, a future completed), within
a bound; there are no fixed sleeps. Start-up refusals run the node as a process, where
the exit status is the point.
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, Twist
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, PointCloud2
from std_srvs.srv import Trigger
from visnav_estimator.estimator import Estimator
from visnav_estimator.estimator_node import IMU_SYNC_WAIT, EstimatorNode
from visnav_estimator.outputs import render_epoch
from visnav_msgs_py.bag import BagReader
from visnav_msgs_py.cdr import deserialize, serialize
from visnav_msgs_py.los import LosSet, los_from_cdr, los_to_cdr, los_to_pointcloud
from visnav_msgs_py.ros import OUTPUT_DEPTH, measurement_qos
from visualization_msgs.msg import MarkerArray

from visnav_estimator.config import EstimatorConfig
from visnav_msgs_py import builders
from visnav_sim import cli as sim_cli

pytestmark = pytest.mark.ros

NS = "/visnav"
FQN = f"{NS}/estimator_node"
#: The station-keeping scenario's parameters in the zero-acceleration mode: at 5 m the
#: filter is consistent from its first second on (the 60 m approach start is not: its
#: filter runs at 4-5 sigma for the first 4 s, offline alike).
HOLD_PARAMS = Path(__file__).resolve().parents[1] / "config" / "hold.yaml"
CONFIG = EstimatorConfig.from_ros_yaml(HOLD_PARAMS).with_updates(mode="ekf")
EVENT_TIMEOUT = 10.0  # s, bound of every wait for an event


# --------------------------------------------------------------------------- data
@dataclass(frozen=True)
class Epoch:
    """One simulated epoch as wire bytes: the IMU sample, the line-of-sight set, truth."""

    stamp: int
    imu: bytes
    los: bytes
    truth: Any


@pytest.fixture(scope="module")
def epochs(tmp_path_factory: pytest.TempPathFactory) -> list[Epoch]:
    """2 s of station keeping at 5 m (201 epochs) from ``visnav-sim``."""
    bag = tmp_path_factory.mktemp("sim") / "hold"
    assert sim_cli.main(
        ["--scenario", "hold", "--seed", "3", "--duration", "2", "--out", str(bag)]
    ) == 0
    by_topic: dict[str, list[bytes]] = defaultdict(list)
    with BagReader(bag) as reader:
        for msg in reader.messages():
            by_topic[msg.topic].append(msg.data)
    out = []
    for imu, los, truth in zip(
        by_topic["/visnav/imu"], by_topic["/visnav/los"], by_topic["/visnav/truth/odom"],
        strict=True,
    ):
        stamp = los_from_cdr(los).stamp
        out.append(Epoch(stamp, imu, los, deserialize(truth, "nav_msgs/msg/Odometry")))
    return out


# --------------------------------------------------------------------------- harness
@dataclass
class Harness:
    """An estimator node and a test node sharing one executor in a private context."""

    ctx: Context
    node: EstimatorNode
    probe: Node
    executor: SingleThreadedExecutor
    received: dict[str, list[Any]] = field(default_factory=lambda: defaultdict(list))
    pubs: dict[str, Any] = field(default_factory=dict)

    def spin_until(self, done: Callable[[], bool], timeout: float = EVENT_TIMEOUT,
                   what: str = "event") -> None:
        """Spin until ``done()``; fail naming ``what`` after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while not done():
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            self.executor.spin_once(timeout_sec=0.02)

    def count(self, topic: str) -> int:
        return len(self.received[topic])

    def feed(self, epochs: list[Epoch], outputs: bool = True) -> None:
        """Publish epochs one by one (IMU, then LOS), each after the previous one's output."""
        for epoch in epochs:
            before = self.count("glsdc/pose")
            self.pubs["imu"].publish(epoch.imu)
            self.pubs["los"].publish(epoch.los)
            if outputs:
                self.spin_until(lambda b=before: self.count("glsdc/pose") > b, what="glsdc/pose")

    def status(self) -> dict[str, str]:
        """Key/values of the node's newest once-a-second summary on /diagnostics."""
        return self.summaries()[-1][1]

    def summaries(self) -> list[tuple[float, dict[str, str]]]:
        """(header stamp s, values) of every summary of this node received so far."""
        out = []
        for msg in self.received["/diagnostics"]:
            for status in msg.status:
                if status.name == FQN:
                    stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
                    values = {kv.key: kv.value for kv in status.values}
                    values["message"] = status.message
                    out.append((stamp, values))
        return out

    def wait_status(self, done: Callable[[dict[str, str]], bool], what: str) -> dict[str, str]:
        """Spin until a new summary satisfies ``done``; return its values."""
        seen = len(self.summaries())

        def ok() -> bool:
            return any(done(v) for _, v in self.summaries()[seen:])

        self.spin_until(ok, timeout=EVENT_TIMEOUT, what=what)
        return next(v for _, v in self.summaries()[seen:] if done(v))

    def call(self, srv_type: Any, name: str, request: Any) -> Any:
        """Call a service of the estimator node over DDS and return the response."""
        client = self.probe.create_client(srv_type, name)
        self.spin_until(client.service_is_ready, what=f"service {name}")
        future = client.call_async(request)
        self.spin_until(future.done, what=f"response of {name}")
        self.probe.destroy_client(client)
        return future.result()

    def set_parameters(self, **values: Any) -> list[Any]:
        """Set parameters through the node's set_parameters service; return the results."""
        request = SetParameters.Request()
        request.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        return list(self.call(SetParameters, f"{FQN}/set_parameters", request).results)

    def get_parameter(self, name: str) -> Any:
        request = GetParameters.Request(names=[name])
        (value,) = self.call(GetParameters, f"{FQN}/get_parameters", request).values
        return Parameter.from_parameter_msg(ParameterMsg(name=name, value=value)).value


OUTPUTS: dict[str, Any] = {
    "pose": PoseStamped,
    "twist": Twist,
    "odom": Odometry,
    "pose_cov": PoseWithCovarianceStamped,
    "glsdc/pose": PoseWithCovarianceStamped,
    "/diagnostics": DiagnosticArray,
}


@pytest.fixture
def harness_factory() -> Iterator[Callable[..., Harness]]:
    """Make harnesses (CONFIG, then the given overrides); tear them all down after."""
    made: list[Harness] = []

    def make(**params: Any) -> Harness:
        ctx = Context()
        rclpy.init(context=ctx)
        values = CONFIG.to_parameter_dict() | params
        overrides = [Parameter(k, value=v) for k, v in values.items()]
        node = EstimatorNode(context=ctx, namespace=NS, parameter_overrides=overrides)
        probe = rclpy.create_node("estimator_probe", namespace=NS, context=ctx)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        executor.add_node(probe)
        h = Harness(ctx, node, probe, executor)
        made.append(h)
        keep_all = QoSProfile(
            history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE
        )
        for topic, cls in OUTPUTS.items():
            probe.create_subscription(
                cls, topic, lambda m, t=topic: h.received[t].append(m), keep_all
            )
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        probe.create_subscription(
            MarkerArray, "beacons", lambda m: h.received["beacons"].append(m), latched
        )
        h.pubs["los"] = probe.create_publisher(PointCloud2, "los", measurement_qos())
        h.pubs["imu"] = probe.create_publisher(Imu, "imu", measurement_qos())
        h.pubs["clock"] = probe.create_publisher(Clock, "/clock", 10)
        h.spin_until(
            lambda: h.pubs["los"].get_subscription_count() > 0
            and h.pubs["imu"].get_subscription_count() > 0
            and all(s.get_publisher_count() > 0 for s in probe.subscriptions),
            what="discovery",
        )
        return h

    yield make
    for h in made:
        h.executor.shutdown()
        h.node.close()
        h.node.destroy_node()
        h.probe.destroy_node()
        rclpy.try_shutdown(context=h.ctx)


# --------------------------------------------------------------------------- helpers
def _cov(values: Any) -> np.ndarray:
    c = np.asarray(values, dtype=np.float64).reshape(6, 6)
    assert np.any(c != 0.0)
    np.testing.assert_allclose(c, c.T, rtol=0.0, atol=1e-12 * np.max(np.abs(c)))
    assert np.all(np.diag(c) > 0.0)
    return c


def _stamp(t: Any) -> float:
    return float(t.sec + t.nanosec * 1e-9)


def _xyz(v: Any) -> np.ndarray:
    return np.array([v.x, v.y, v.z], dtype=np.float64)


def _quat(q: Any) -> np.ndarray:
    return np.array([q.w, q.x, q.y, q.z], dtype=np.float64)


def _angle_between(q1: np.ndarray, q2: np.ndarray) -> float:
    """Rotation angle of q1^-1 q2, rad."""
    return 2.0 * math.acos(min(1.0, abs(float(np.dot(q1, q2)))))


def _finite_pose(msg: PoseStamped) -> bool:
    p, q = msg.pose.position, msg.pose.orientation
    return all(math.isfinite(v) for v in (p.x, p.y, p.z, q.x, q.y, q.z, q.w))


def _los_bytes(los: LosSet, patch: Callable[[Any], None] | None = None) -> bytes:
    """Encode a set as PointCloud2 bytes, optionally editing the message first."""
    msg = los_to_pointcloud(los)
    if patch is not None:
        patch(msg)
    return serialize(msg, "sensor_msgs/msg/PointCloud2")


def _restamped(los: LosSet, stamp: float) -> LosSet:
    return los._replace(stamp=stamp)


# --------------------------------------------------------------------------- outputs
def test_outputs_frames_covariances_and_accuracy(
    harness_factory: Callable[..., Harness], epochs: list[Epoch]
) -> None:
    h = harness_factory()
    h.feed(epochs[:150])
    h.spin_until(lambda: all(h.count(t) >= 150 for t in ("pose", "twist", "odom", "pose_cov")),
                 what="every output of 150 epochs")
    for t in ("pose", "twist", "odom", "pose_cov", "glsdc/pose"):
        assert h.count(t) == 150, t

    assert {m.header.frame_id for m in h.received["pose"]} == {"visnav_target"}
    assert {m.header.frame_id for m in h.received["pose_cov"]} == {"visnav_target"}
    assert {m.header.frame_id for m in h.received["glsdc/pose"]} == {"visnav_target"}
    assert {(m.header.frame_id, m.child_frame_id) for m in h.received["odom"]} == {
        ("visnav_target", "visnav_sensor")
    }
    for m in h.received["odom"][::10]:
        _cov(m.pose.covariance)
        _cov(m.twist.covariance)
    for m in h.received["pose_cov"][::10] + h.received["glsdc/pose"][::10]:
        _cov(m.pose.covariance)
    assert all(_finite_pose(m) for m in h.received["pose"])
    twist = h.received["twist"][-1]
    assert math.isfinite(twist.linear.x) and math.isfinite(twist.angular.z)

    # Every output carries its los stamp exactly (SPEC §2).
    los_stamps = [e.stamp for e in epochs[:150]]
    for t in ("pose", "odom", "pose_cov", "glsdc/pose"):
        assert [builders.time_to_ns(m.header.stamp) for m in h.received[t]] == los_stamps, t
    # After convergence the filter pose is within 3 sigma of the truth, epoch by epoch
    # (truth interpolated to the time the estimate refers to, the epoch's last beacon
    # sample time).
    t_true = np.array([_stamp(e.truth.header.stamp) for e in epochs])
    p_true = np.array([_xyz(e.truth.pose.pose.position) for e in epochs])
    q_true = np.array([_quat(e.truth.pose.pose.orientation) for e in epochs])
    last_offset = {e.stamp: float(np.max(los_from_cdr(e.los).t_offset)) for e in epochs}
    checked = 0
    for m in h.received["odom"][100:]:
        t_ns = builders.time_to_ns(m.header.stamp)
        t = t_ns / 1e9 + last_offset[t_ns]
        k = int(np.searchsorted(t_true, t, side="right")) - 1
        w = (t - t_true[k]) / (t_true[k + 1] - t_true[k])
        assert 0.0 <= w < 1.0
        p_t = np.array([np.interp(t, t_true, p_true[:, i]) for i in range(3)])
        q_t = (1.0 - w) * q_true[k] + w * q_true[k + 1] * np.sign(q_true[k] @ q_true[k + 1])
        c = _cov(m.pose.covariance)
        err = _xyz(m.pose.pose.position) - p_t
        assert np.all(np.abs(err) <= 3.0 * np.sqrt(np.diag(c)[:3])), (t, err)
        angle = _angle_between(_quat(m.pose.pose.orientation), q_t / np.linalg.norm(q_t))
        assert angle <= 3.0 * math.sqrt(float(np.trace(c[3:, 3:]))), (t, angle)
        checked += 1
    assert checked == 50

    # Beacons: latched, one sphere and one label per configured beacon, target frame.
    h.spin_until(lambda: h.count("beacons") > 0, what="beacons")
    markers = h.received["beacons"][-1].markers
    assert len(markers) == 2 * len(CONFIG.beacon_ids)
    assert {m.header.frame_id for m in markers} == {"visnav_target"}
    spheres = sorted((m.id, m.pose.position.x, m.pose.position.y, m.pose.position.z)
                     for m in markers if m.ns == "visnav_beacons")
    np.testing.assert_allclose(np.array(spheres)[:, 1:], CONFIG.beacons, atol=1e-12)
    assert [s[0] for s in spheres] == list(CONFIG.beacon_ids)

    status = h.wait_status(lambda v: v.get("poses_published") == "150", "summary of 150 poses")
    assert status["health"] == "ok"
    assert status["los_received"] == "150" and status["imu_received"] == "150"
    assert status["rejected_total"] == "0"


# --------------------------------------------------------------------------- parameters
@pytest.mark.parametrize(
    ("values", "reason"),
    [
        ({"beacon_ids": [1, 2, 3]}, r"beacon_positions has 24 values; 3 per beacon id \(9\)"),
        ({"beacon_ids": [1, 1, 2, 3, 4, 5, 6, 7]}, r"beacon_ids .* contain duplicates"),
        ({"default_sigma": -1.0e-3}, r"default_sigma -0\.001 must be finite and > 0"),
        ({"q_velocity": -1.0}, r"q_velocity -1\.0 must be finite and >= 0"),
        ({"mode": "kalman"}, r"mode 'kalman' is not one of"),
        ({"outlier_gate": 1.5}, r"outlier_gate 1\.5 must be in \(0, 1\]"),
        ({"record_path": "/tmp/x"}, r"\['record_path'\] are fixed at start"),
    ],
)
def test_invalid_parameter_is_refused_with_its_reason(
    harness_factory: Callable[..., Harness], values: dict[str, Any], reason: str
) -> None:
    h = harness_factory()
    (result,) = h.set_parameters(**values)
    assert not result.successful
    assert re.search(reason, result.reason), result.reason
    name = next(iter(values))
    value = h.get_parameter(name)
    assert (list(value) if name == "beacon_ids" else value) == CONFIG.to_parameter_dict()[name]


def test_run_time_mode_changes_keep_publishing(
    harness_factory: Callable[..., Harness], epochs: list[Epoch]
) -> None:
    h = harness_factory()
    h.feed(epochs[:40])
    for mode, chunk in (("glsdc", epochs[40:80]), ("ekf_imu", epochs[80:160])):
        (result,) = h.set_parameters(mode=mode)
        assert result.successful, result.reason
        want = h.count("pose") + len(chunk)
        h.feed(chunk)
        h.spin_until(lambda w=want: h.count("pose") >= w,
                     what=f"poses in mode {mode}")
        status = h.wait_status(lambda v, m=mode: v.get("mode") == m, f"mode {mode} reported")
        assert status["health"] in ("ok", "initializing", "reinitialized")
    assert h.count("pose") == 160
    assert all(_finite_pose(m) for m in h.received["pose"])
    assert h.get_parameter("mode") == "ekf_imu"
    # The IMU filter reports its bias estimates in the per-epoch status.
    epoch_status = [
        {kv.key for kv in s.values}
        for m in h.received["/diagnostics"] for s in m.status if s.name == "visnav_estimator"
    ]
    assert any("gyro_bias_x" in keys for keys in epoch_status)


def test_reset_service_reinitializes(
    harness_factory: Callable[..., Harness], epochs: list[Epoch]
) -> None:
    h = harness_factory()
    h.feed(epochs[:30])
    h.wait_status(lambda v: v.get("health") == "ok", "healthy filter")
    response = h.call(Trigger, f"{FQN}/reset", Trigger.Request())
    assert response.success
    assert "re-initializes" in response.message
    status = h.wait_status(lambda v: "health" not in v, "summary after the reset")
    assert status["message"] == "no line-of-sight epoch yet"
    assert status["poses_published"] == "30"  # counters survive; the state does not
    # The filter starts again from the next GLSDC pose and keeps publishing.
    h.feed(epochs[30:40])
    h.spin_until(lambda: h.count("pose") >= 40, what="poses after the reset")
    assert all(_finite_pose(m) for m in h.received["pose"])


# --------------------------------------------------------------------------- bad input
def test_bad_messages_are_rejected_and_counted(
    harness_factory: Callable[..., Harness], epochs: list[Epoch]
) -> None:
    h = harness_factory()
    h.feed(epochs[:20])
    last = los_from_cdr(epochs[19].los)

    def nan_vector(msg: Any) -> None:
        points = np.frombuffer(bytes(msg.data), dtype=np.float64).copy()
        points[0] = np.nan  # x of the first point
        msg.data = np.frombuffer(points.tobytes(), dtype=np.uint8)

    def without_y(msg: Any) -> None:
        msg.fields = [f for f in msg.fields if f.name != "y"]

    unknown = last._replace(
        stamp=last.stamp + 1_000_000,
        beacon_ids=np.where(last.beacon_ids == last.beacon_ids[0], 99, last.beacon_ids).astype(
            np.uint32
        ),
    )
    bad_los = [
        _los_bytes(_restamped(last, last.stamp + 2_000_000), nan_vector),
        _los_bytes(_restamped(last, last.stamp + 3_000_000), without_y),
        los_to_cdr(unknown),
        los_to_cdr(_restamped(last, last.stamp - 50_000_000)),  # older than the last processed
        b"\x00\x01\x00\x00garbage",
    ]
    imu = deserialize(epochs[20].imu, "sensor_msgs/msg/Imu")
    imu.linear_acceleration.x = float("nan")
    bad_imu = [serialize(imu, "sensor_msgs/msg/Imu"), epochs[20].imu[:30]]
    for data in bad_los:
        h.pubs["los"].publish(data)
    for data in bad_imu:
        h.pubs["imu"].publish(data)
    want = {
        "rejected_malformed": "3",  # missing field, undecodable cloud and imu
        "rejected_unknown_beacon": "1",
        "rejected_stale_stamp": "1",
        "rejected_non_finite": "2",  # NaN vector, NaN acceleration
    }
    status = h.wait_status(
        lambda v: all(v.get(k) == n for k, n in want.items()), f"rejection counts {want}"
    )
    assert status["rejected_total"] == "7"
    assert status["los_received"] == str(20 + len(bad_los))
    assert status["imu_received"] == str(20 + len(bad_imu))
    # Nothing of it reached the filter: good epochs go on, no pose is ever NaN.
    h.feed(epochs[21:40])
    h.spin_until(lambda: h.count("pose") >= 39, what="poses after the bad input")
    assert h.count("pose") == 39
    assert all(_finite_pose(m) for m in h.received["pose"])
    assert h.node.context.ok()


# --------------------------------------------------------------------------- time
def test_use_sim_time_follows_clock(harness_factory: Callable[..., Harness]) -> None:
    h = harness_factory(use_sim_time=True)
    h.spin_until(lambda: h.pubs["clock"].get_subscription_count() > 0, what="/clock reader")
    start = 5000.0
    state = {"t": start}

    def advance() -> None:
        state["t"] += 0.1
        sec, frac = divmod(state["t"], 1.0)
        h.pubs["clock"].publish(Clock(clock=TimeMsg(sec=int(sec), nanosec=int(frac * 1e9))))

    timer = h.probe.create_timer(0.02, advance)  # 5x real time on /clock
    h.spin_until(lambda: len(h.summaries()) >= 2, what="two summaries in sim time")
    h.probe.destroy_timer(timer)
    stamps = [s for s, _ in h.summaries()]
    assert all(start <= s <= state["t"] for s in stamps), (stamps, state["t"])
    # The once-a-second timer runs on /clock: consecutive summaries 1 s of sim time apart.
    assert stamps[1] - stamps[0] == pytest.approx(1.0, abs=0.15)


def test_clock_jump_back_resets_and_stamps_ahead_of_the_clock_are_refused(
    harness_factory: Callable[..., Harness], epochs: list[Epoch]
) -> None:
    """Under use_sim_time: a stamp more than max_clock_ahead past /clock is a future stamp;
    /clock jumping back (a bag replayed in a loop) resets the estimator, logged once."""
    h = harness_factory(use_sim_time=True)
    h.spin_until(lambda: h.pubs["clock"].get_subscription_count() > 0, what="/clock reader")
    state = {"t": epochs[0].stamp + 40 * 10**9}  # the inputs lag the clock: allowed

    def advance() -> None:  # /clock at 5x real time, from state["t"] on
        state["t"] += 100_000_000
        sec, nanosec = divmod(state["t"], 10**9)
        h.pubs["clock"].publish(Clock(clock=TimeMsg(sec=sec, nanosec=nanosec)))

    timer = h.probe.create_timer(0.02, advance)
    h.spin_until(lambda: h.node.get_clock().now().nanoseconds > 0, what="/clock")
    h.feed(epochs[:20])
    now = h.node.get_clock().now().nanoseconds
    ahead = _restamped(los_from_cdr(epochs[20].los), now + 5 * 10**9)
    h.pubs["los"].publish(los_to_cdr(ahead))  # 5 s past the clock: max_clock_ahead is 1 s
    h.wait_status(lambda v: v.get("rejected_future_stamp") == "1", "rejected_future_stamp")
    h.feed(epochs[20:40])  # the filter never saw it
    state["t"] -= 30 * 10**9  # /clock jumps back by 30 s
    status = h.wait_status(lambda v: v.get("events_time_jump_back") == "1", "a jump back")
    h.probe.destroy_timer(timer)
    assert status["rejected_total"] == "1"
    assert h.count("pose") == 40
    assert h.node.context.ok()


# --------------------------------------------------------------------------- process
def _run_node(tmp_path: Path, yaml_text: str, *extra: str) -> subprocess.CompletedProcess[str]:
    params = tmp_path / "params.yaml"
    params.write_text(yaml_text, encoding="utf-8")
    return subprocess.run(
        [sys.executable, "-m", "visnav_estimator.estimator_node", "--ros-args",
         "-r", "__ns:=/visnav", "--params-file", str(params), *extra],
        capture_output=True, text=True, timeout=60, check=False,
    )


@pytest.mark.parametrize(
    ("yaml_text", "extra", "message"),
    [
        ("/**/estimator_node:\n  ros__parameters:\n    default_sigma: -1.0\n", (),
         "default_sigma -1.0 must be finite and > 0"),
        ("/**:\n  ros__parameters:\n    beacon_ids: [1, 2]\n", (),
         "beacon_positions has 24 values; 3 per beacon id (6) expected"),
        ("/**/estimator_node:\n  ros__parameters:\n    mode: ekf\n", ("-p", "mode:=bogus"),
         "mode 'bogus' is not one of"),
        # a value of the wrong type: refused in one line, as a bad value is
        ("/**/estimator_node:\n  ros__parameters:\n    q_velocity: fast\n", (),
         "parameter 'q_velocity' to 'fast' of type 'STRING', expecting type 'DOUBLE'"),
        ("/**/estimator_node:\n  ros__parameters:\n    mode: ekf\n",
         ("-p", "output_depth:=5"), "output_depth 5 must be an integer >= 10"),
        ("/**/estimator_node:\n  ros__parameters:\n    mode: ekf\n",
         ("-p", "output_depth:=deep"), "'output_depth' to 'deep' of type 'STRING'"),
    ],
)
def test_invalid_start_exits_2_with_one_line(
    tmp_path: Path, yaml_text: str, extra: tuple[str, ...], message: str
) -> None:
    proc = _run_node(tmp_path, yaml_text, *extra)
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("estimator_node: invalid parameter: ")
    assert message in lines[0]


def test_help_lists_every_parameter() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "visnav_estimator.estimator_node", "--help"],
        capture_output=True, text=True, timeout=60, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    listed = {line.split()[0] for line in proc.stdout.splitlines() if line.startswith("  ")}
    # every estimator parameter, plus the node's own sync_wait, spin and output_depth
    assert listed == set(CONFIG.to_parameter_dict()) | {"sync_wait", "spin", "output_depth"}


@pytest.mark.parametrize(("given", "depth"), [({}, OUTPUT_DEPTH), ({"output_depth": 400}, 400)])
def test_output_depth_sets_the_output_publishers_history(
    harness_factory: Callable[..., Harness], given: dict[str, int], depth: int
) -> None:
    h = harness_factory(**given)
    outputs = {t if t.startswith("/") else f"{NS}/{t}"
               for t in ("pose", "twist", "odom", "pose_cov", "glsdc/pose", "/diagnostics")}
    depths = {pub.topic_name: (pub.qos_profile.history, pub.qos_profile.depth)
              for pub in h.node.publishers if pub.topic_name in outputs}
    assert depths == dict.fromkeys(outputs, (HistoryPolicy.KEEP_LAST, depth))


def test_parameter_type_mismatch_is_refused(harness_factory: Callable[..., Harness]) -> None:
    h = harness_factory()
    request = SetParameters.Request()
    request.parameters = [
        ParameterMsg(
            name="default_sigma",
            value=ParameterValue(type=ParameterType.PARAMETER_STRING, string_value="big"),
        )
    ]
    (result,) = h.call(SetParameters, f"{FQN}/set_parameters", request).results
    assert not result.successful
    assert "expected 'Type.DOUBLE' got 'Type.STRING'" in result.reason
    assert h.get_parameter("default_sigma") == CONFIG.default_sigma


# --------------------------------------------------------------------------- ordering
def _expected_odom(epochs: list[Epoch], config: EstimatorConfig) -> list[bytes]:
    """The odom bytes of the epochs fed in bag order (IMU before LOS at equal stamps)."""
    est = Estimator(config)
    out = []
    for e in epochs:
        imu = deserialize(e.imu, "sensor_msgs/msg/Imu")
        a, w = imu.linear_acceleration, imu.angular_velocity
        est.on_imu(builders.time_to_ns(imu.header.stamp), (a.x, a.y, a.z), (w.x, w.y, w.z))
        result = est.on_los(los_from_cdr(e.los, default_sigma=config.default_sigma))
        out += [m.data for m in render_epoch(result, config, diagnostics=False)
                if m.topic == "odom"]
    return out


@pytest.mark.parametrize("imu_lead", [0, 1, 3])
def test_imu_ahead_of_its_epoch_is_put_back_in_order(
    harness_factory: Callable[..., Harness], epochs: list[Epoch], imu_lead: int
) -> None:
    """IMU samples delivered ``imu_lead`` epochs early give the bag-order result exactly."""
    h = harness_factory(mode="ekf_imu")
    chunk = epochs[:60]
    n = len(chunk)
    # Arrival order: the IMU stream runs imu_lead samples ahead of the line of sight.
    order = [("imu", k) for k in range(min(imu_lead, n))]
    for k in range(n):
        if k + imu_lead < n:
            order.append(("imu", k + imu_lead))
        order.append(("los", k))
    for topic, k in order:
        if topic == "imu":
            h.node._on_imu_raw(chunk[k].imu)
        else:
            h.node._on_los_raw(chunk[k].los)
    h.spin_until(lambda: h.count("odom") >= n, what=f"{n} odom messages")
    expected = [
        deserialize_message(data, Odometry)
        for data in _expected_odom(chunk, CONFIG.with_updates(mode="ekf_imu"))
    ]
    got = h.received["odom"]
    assert len(got) == len(expected) == n
    assert got == expected  # every field equal (CDR padding bytes aside)


def test_imu_dropout_does_not_stall_the_line_of_sight(
    harness_factory: Callable[..., Harness], epochs: list[Epoch]
) -> None:
    h = harness_factory(mode="ekf_imu")
    h.feed(epochs[:20])
    start = time.monotonic()
    for e in epochs[20:30]:  # no IMU: each epoch waits out the IMU's silence, then goes
        before = h.count("glsdc/pose")
        h.pubs["los"].publish(e.los)
        h.spin_until(lambda b=before: h.count("glsdc/pose") > b, what="epoch without IMU")
    assert h.count("glsdc/pose") == 30
    assert time.monotonic() - start < 10 * (IMU_SYNC_WAIT + 0.5)
    status = h.wait_status(lambda v: v.get("los_received") == "30", "summary of 30 epochs")
    assert status["epochs_waiting_for_imu"] == "0"
    assert status["imu_received"] == "20"


@pytest.mark.parametrize("value", ["0.0", "-1.0"])
def test_nonpositive_sync_wait_refused_at_start(value: str) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "visnav_estimator.estimator_node", "--ros-args",
         "-p", f"sync_wait:={value}"],
        capture_output=True, text=True, timeout=60, check=False,
    )
    assert proc.returncode == 2
    assert "sync_wait" in proc.stderr and "must be finite and > 0" in proc.stderr


def test_unknown_spin_mode_refused_at_start() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "visnav_estimator.estimator_node", "--ros-args",
         "-p", "spin:=spinning"],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "spin 'spinning' must be one of ('predict', 'wait', 'busy')" in proc.stderr
