"""End-to-end tests of ``recorder_node`` over localhost DDS (conftest sets the domain).

The recorder runs as a subprocess; a test node publishes known messages once the
recorder's subscriptions are matched, waits until the recorder's ``/diagnostics`` counts
show every message taken, then signals it and reads the bag back with the independent
``mcap-ros2-support`` decoder.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from mcap_ros2.reader import read_ros2_messages
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, PointCloud2
from visnav_msgs_py.bag import BagReader
from visnav_msgs_py.los import LosSet, los_from_pointcloud, los_to_pointcloud
from visnav_msgs_py.ros import measurement_qos, output_qos, to_rclpy

TIMEOUT = 30.0  # s, upper bound of every wait; the waits end on events, far earlier
WALL_S = 1_800_000_000  # header stamps at wall-clock times (2027), s
WALL = WALL_S * 10**9  # ns


class Recorder:
    """A ``recorder_node`` subprocess whose output lines are collected by a thread."""

    def __init__(self, *params: str) -> None:
        args = [sys.executable, "-m", "visnav_msgs_py.recorder_node", "--ros-args"]
        for param in params:
            args += ["-p", param]
        self.proc = subprocess.Popen(
            args,
            env=dict(os.environ),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def stop(self, sig: int) -> int:
        self.proc.send_signal(sig)
        code = self.proc.wait(timeout=TIMEOUT)
        self._reader.join(timeout=TIMEOUT)
        return code

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=TIMEOUT)

    @property
    def output(self) -> str:
        return "\n".join(self.lines)


@pytest.fixture
def test_node() -> Iterator[tuple[Node, SingleThreadedExecutor]]:
    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node("recorder_test", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield node, executor
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def _spin_until(executor: SingleThreadedExecutor, done: Callable[[], bool], what: str) -> None:
    deadline = time.monotonic() + TIMEOUT
    while not done():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        executor.spin_once(timeout_sec=0.05)


class Diagnostics:
    """The latest per-topic counts (and stamp) the recorder published on /diagnostics."""

    def __init__(self, node: Node) -> None:
        self.counts: dict[str, int] = {}
        self.stamp_ns = -1
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on, output_qos())

    def _on(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name.startswith("recorder_node"):
                self.counts = {kv.key: int(kv.value) for kv in status.values}
                self.stamp_ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def _los(i: int) -> LosSet:
    rng = np.random.default_rng(40 + i)
    vectors = rng.normal(size=(4, 3))
    vectors /= np.linalg.norm(vectors, axis=1, keepdims=True)
    return LosSet(
        stamp=WALL + 123_456_789 + 10_000_000 * i,
        beacon_ids=np.array([1, 2, 5, 7], dtype=np.uint32),
        vectors=vectors,
        sigma=np.full(4, 2e-3),
        v_y=rng.uniform(-1, 1, 4),
        v_z=np.full(4, np.nan),
        intensity=rng.uniform(0, 1, 4),
        t_offset=np.array([0.0, 0.001, 0.002, 0.003]),
    )


def _pose(i: int) -> PoseStamped:
    msg = PoseStamped()
    msg.header.stamp.sec = WALL_S + i
    msg.header.stamp.nanosec = 999_999_999
    msg.header.frame_id = "visnav_target"
    msg.pose.position.x = 1.0 + i
    msg.pose.position.y = -2.5
    msg.pose.position.z = 0.125 * i
    msg.pose.orientation.z = 0.6
    msg.pose.orientation.w = 0.8
    return msg


def _imu(i: int) -> Imu:
    msg = Imu()
    msg.header.stamp.sec = WALL_S + i
    msg.header.stamp.nanosec = 1
    msg.header.frame_id = "visnav_sensor"
    msg.linear_acceleration.x = 0.5 * i
    msg.linear_acceleration.z = -9.80665
    msg.angular_velocity.y = 0.01 * i
    msg.angular_velocity_covariance[4] = 1e-6
    return msg


def _metadata_counts(bag: Path) -> dict[str, tuple[str, int]]:
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return {
        e["topic_metadata"]["name"]: (e["topic_metadata"]["type"], e["message_count"])
        for e in info["topics_with_message_count"]
    }


def test_records_pose_los_and_late_imu_then_stops_on_sigint(
    tmp_path: Path, test_node: tuple[Node, SingleThreadedExecutor]
) -> None:
    node, executor = test_node
    out = tmp_path / "run"
    qos = measurement_qos("reliable")
    pose_pub = node.create_publisher(PoseStamped, "/rt/pose", qos)
    los_pub = node.create_publisher(PointCloud2, "/rt/los", qos)
    diagnostics = Diagnostics(node)
    recorder = Recorder("topics:=[/rt/pose, /rt/los, /rt/imu]", f"output:={out}")
    try:
        _spin_until(
            executor,
            lambda: pose_pub.get_subscription_count() > 0 and los_pub.get_subscription_count() > 0,
            "the recorder to subscribe to /rt/pose and /rt/los",
        )
        # /rt/imu appears only now, after the recorder started.
        imu_pub = node.create_publisher(Imu, "/rt/imu", qos)
        _spin_until(executor, lambda: imu_pub.get_subscription_count() > 0, "/rt/imu match")
        t_start = time.time_ns()
        n = 3
        for i in range(n):
            pose_pub.publish(_pose(i))
            los_pub.publish(los_to_pointcloud(_los(i), to_rclpy))
            imu_pub.publish(_imu(i))
        expected = {"/rt/pose": n, "/rt/los": n, "/rt/imu": n}
        _spin_until(executor, lambda: diagnostics.counts == expected, "the recorder's counts")
        t_end = time.time_ns()
        assert recorder.stop(signal.SIGINT) == 0, recorder.output
    finally:
        recorder.kill()
    assert "recorded 9 messages" in recorder.output
    assert "/rt/pose: 3, /rt/los: 3, /rt/imu: 3" in recorder.output

    assert _metadata_counts(out) == {
        "/rt/pose": ("geometry_msgs/msg/PoseStamped", 3),
        "/rt/los": ("sensor_msgs/msg/PointCloud2", 3),
        "/rt/imu": ("sensor_msgs/msg/Imu", 3),
    }
    decoded = list(read_ros2_messages(str(out / "run.mcap")))
    by_topic: dict[str, list[Any]] = {}
    for d in decoded:
        assert t_start <= d.log_time_ns <= t_end  # the node clock: system time here
        by_topic.setdefault(d.channel.topic, []).append(d.ros_msg)
    assert {t: len(v) for t, v in by_topic.items()} == expected
    for i, msg in enumerate(by_topic["/rt/pose"]):
        stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        assert (stamp, msg.header.frame_id) == ((WALL_S + i, 999_999_999), "visnav_target")
        p = msg.pose.position
        assert (p.x, p.y, p.z) == (1.0 + i, -2.5, 0.125 * i)
        assert (msg.pose.orientation.z, msg.pose.orientation.w) == (0.6, 0.8)
    for i, msg in enumerate(by_topic["/rt/imu"]):
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (WALL_S + i, 1)
        assert msg.linear_acceleration.x == 0.5 * i
        assert msg.linear_acceleration.z == -9.80665
        assert msg.angular_velocity.y == 0.01 * i
        assert msg.angular_velocity_covariance[4] == 1e-6
    for i, msg in enumerate(by_topic["/rt/los"]):
        sent = _los(i)
        assert (msg.width, msg.point_step) == (4, 68)
        got = los_from_pointcloud(msg)
        assert got.stamp == sent.stamp  # integer ns, exact at a wall-clock time
        np.testing.assert_array_equal(got.vectors, sent.vectors)
        np.testing.assert_array_equal(got.beacon_ids, sent.beacon_ids)
        np.testing.assert_array_equal(got.v_y, sent.v_y)
        assert np.isnan(got.v_z).all()


def test_offered_qos_of_a_latched_topic_is_recorded_and_honoured(
    tmp_path: Path, test_node: tuple[Node, SingleThreadedExecutor]
) -> None:
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from visualization_msgs.msg import Marker, MarkerArray

    node, executor = test_node
    out = tmp_path / "latched"
    latched = QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
    )
    pub = node.create_publisher(MarkerArray, "/rt/beacons", latched)
    beacons = MarkerArray(markers=[Marker(id=k, ns="beacons") for k in (1, 2, 3)])
    pub.publish(beacons)  # once, before the recorder exists (as the estimator does)
    diagnostics = Diagnostics(node)
    recorder = Recorder("topics:=[/rt/beacons]", f"output:={out}")
    try:
        _spin_until(
            executor, lambda: diagnostics.counts == {"/rt/beacons": 1},
            "the recorder to take the latched sample",
        )  # fmt: skip
        assert recorder.stop(signal.SIGINT) == 0, recorder.output
    finally:
        recorder.kill()
    assert "1 publisher(s), transient-local" in recorder.output
    info = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9
    (entry,) = info["topics_with_message_count"]
    (profile,) = entry["topic_metadata"]["offered_qos_profiles"]
    assert list(profile) == [
        "avoid_ros_namespace_conventions", "deadline", "depth", "durability", "history",
        "lifespan", "liveliness", "liveliness_lease_duration", "reliability",
    ]  # fmt: skip  (keys sorted, as rosbags writes metadata.yaml)
    assert profile["durability"] == "transient_local"
    assert profile["reliability"] == "reliable"
    assert profile["liveliness"] == "automatic"
    infinite = {"sec": 9223372036, "nsec": 854775807}  # RMW_DURATION_INFINITE
    assert profile["deadline"] == profile["lifespan"] == infinite
    assert profile["avoid_ros_namespace_conventions"] is False
    # The MCAP channel carries the same profiles as YAML text, as rosbag2's MCAP plugin.
    from mcap.reader import make_reader

    with (out / "latched.mcap").open("rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None
    (channel,) = summary.channels.values()
    assert yaml.safe_load(channel.metadata["offered_qos_profiles"]) == [profile]
    # ... and a rosbag2 reader (rosbags) reads the policies back.
    from rosbags.interfaces import QosDurability, QosReliability
    from rosbags.rosbag2 import Reader

    with Reader(out) as reader:
        (connection,) = reader.connections
        (qos,) = connection.ext.offered_qos_profiles
        assert qos.durability == QosDurability.TRANSIENT_LOCAL
        assert qos.reliability == QosReliability.RELIABLE
        assert [m[1] for m in reader.messages()] != []


def test_sigterm_closes_the_bag_cleanly(
    tmp_path: Path, test_node: tuple[Node, SingleThreadedExecutor]
) -> None:
    node, executor = test_node
    out = tmp_path / "term"
    pub = node.create_publisher(Imu, "/rt/term_imu", measurement_qos("reliable"))
    diagnostics = Diagnostics(node)
    recorder = Recorder("topics:=[/rt/term_imu]", f"output:={out}", "qos:=sensor_data")
    try:
        _spin_until(executor, lambda: pub.get_subscription_count() > 0, "subscription match")
        for i in range(2):
            pub.publish(_imu(i))
        _spin_until(
            executor, lambda: diagnostics.counts == {"/rt/term_imu": 2}, "the recorder's counts"
        )
        assert recorder.stop(signal.SIGTERM) == 0, recorder.output
    finally:
        recorder.kill()
    assert _metadata_counts(out) == {"/rt/term_imu": ("sensor_msgs/msg/Imu", 2)}
    with BagReader(out) as bag, warnings.catch_warnings():
        warnings.simplefilter("error")  # a cleanly closed bag is whole
        messages = list(bag.messages())
    assert [m.topic for m in messages] == ["/rt/term_imu"] * 2


def test_use_sim_time_stamps_messages_with_clock_time(
    tmp_path: Path, test_node: tuple[Node, SingleThreadedExecutor]
) -> None:
    node, executor = test_node
    out = tmp_path / "sim"
    clock_pub = node.create_publisher(Clock, "/clock", 10)
    pub = node.create_publisher(Imu, "/rt/sim_imu", measurement_qos("reliable"))
    diagnostics = Diagnostics(node)
    sim_ns = WALL + 123_456_789  # a /clock at a wall-clock time: logged to the nanosecond
    tick = Clock()
    tick.clock.sec, tick.clock.nanosec = divmod(sim_ns, 10**9)
    recorder = Recorder("topics:=[/rt/sim_imu]", f"output:={out}", "use_sim_time:=true")
    try:
        def clock_reached() -> bool:
            clock_pub.publish(tick)
            return diagnostics.stamp_ns == sim_ns

        _spin_until(executor, clock_reached, "the recorder to run on /clock time")
        _spin_until(executor, lambda: pub.get_subscription_count() > 0, "subscription match")
        pub.publish(_imu(0))
        _spin_until(
            executor, lambda: diagnostics.counts == {"/rt/sim_imu": 1}, "the recorder's counts"
        )
        assert recorder.stop(signal.SIGINT) == 0, recorder.output
    finally:
        recorder.kill()
    with BagReader(out) as bag:
        assert [m.t_ns for m in bag.messages()] == [sim_ns]


@pytest.mark.parametrize(
    ("params", "reason"),
    [
        (["output:=OUT"], r"topics must list at least one full topic name, got \[\]"),
        (["topics:=[/a, relative]", "output:=OUT"],
         "topics entry 'relative' is not a full topic name"),
        (["topics:=[/a, /a]", "output:=OUT"], r"topics lists \['/a'\] more than once"),
        (["topics:=[/a]"], "output must name the bag directory to create"),
        (["topics:=[/a]", "output:=EXISTS"], "output '.*exists' exists already"),
        (["topics:=[/a]", "output:=OUT", "qos:=fast"], "qos must be one of .* got 'fast'"),
        (["topics:=7", "output:=OUT"], "'topics' to '7' of type 'INTEGER'"),
    ],
)
def test_bad_parameters_exit_nonzero_with_one_line(
    tmp_path: Path, params: list[str], reason: str
) -> None:
    (tmp_path / "exists").mkdir()
    args = [sys.executable, "-m", "visnav_msgs_py.recorder_node", "--ros-args"]
    for param in params:
        value = param.replace("OUT", str(tmp_path / "out"))
        args += ["-p", value.replace("EXISTS", str(tmp_path / "exists"))]
    result = subprocess.run(
        args, env=dict(os.environ), capture_output=True, text=True, timeout=TIMEOUT, check=False
    )
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("recorder_node: error: ")
    assert re.search(reason, lines[0]), lines[0]
    assert not (tmp_path / "out").exists()


def test_help_prints_usage_without_starting_ros() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "visnav_msgs_py.recorder_node", "--help"],
        env=dict(os.environ), capture_output=True, text=True, timeout=TIMEOUT, check=False,
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("usage: recorder_node")
    for name in ("topics", "output", "qos", "use_sim_time"):
        assert f"  {name} " in result.stdout
