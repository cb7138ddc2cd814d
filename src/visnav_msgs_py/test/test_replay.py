"""``visnav-replay`` over localhost DDS at wall-clock times: ``/clock`` and every
republished message exact to the nanosecond and to the byte."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, PointCloud2
from visnav_msgs_py.bag import BagWriter
from visnav_msgs_py.cdr import serialize
from visnav_msgs_py.los import LosSet, los_from_cdr, los_to_cdr
from visnav_msgs_py.types import IMU, POINTCLOUD2, msg_class
from visualization_msgs.msg import MarkerArray

MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"

TIMEOUT = 30.0
WALL = 1_800_000_000 * 10**9 + 123_456_789  # ns: no float holds this exactly


def _imu(t_ns: int) -> bytes:
    sec, nanosec = divmod(t_ns, 10**9)
    msg = msg_class(IMU)(
        header=msg_class("std_msgs/msg/Header")(
            stamp=msg_class("builtin_interfaces/msg/Time")(sec=sec, nanosec=nanosec),
            frame_id="visnav_sensor",
        ),
        orientation=msg_class("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=np.array([-1.0] + [0.0] * 8),
        angular_velocity=msg_class("geometry_msgs/msg/Vector3")(x=0.0, y=0.0, z=0.0),
        angular_velocity_covariance=np.zeros(9),
        linear_acceleration=msg_class("geometry_msgs/msg/Vector3")(x=0.0, y=0.0, z=9.8),
        linear_acceleration_covariance=np.zeros(9),
    )
    return serialize(msg, IMU)


def _los(t_ns: int) -> bytes:
    return los_to_cdr(
        LosSet(
            stamp=t_ns, beacon_ids=np.array([1, 2], dtype=np.uint32),
            vectors=np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]), sigma=np.full(2, 1e-3),
            v_y=np.zeros(2), v_z=np.zeros(2), intensity=np.ones(2), t_offset=np.zeros(2),
        )
    )


@pytest.fixture
def listener() -> Iterator[tuple[Node, SingleThreadedExecutor]]:
    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node("replay_test", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield node, executor
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_replay_publishes_exact_clock_and_messages_at_wall_clock_times(
    tmp_path: Path, listener: tuple[Node, SingleThreadedExecutor]
) -> None:
    node, executor = listener
    bag = tmp_path / "wall"
    sent: list[tuple[str, int, bytes]] = []
    latched = [{
        "history": "keep_last", "depth": 1, "reliability": "reliable",
        "durability": "transient_local", "deadline": {"sec": 0, "nsec": 0},
        "lifespan": {"sec": 0, "nsec": 0}, "liveliness": "automatic",
        "liveliness_lease_duration": {"sec": 0, "nsec": 0},
        "avoid_ros_namespace_conventions": False,
    }]  # fmt: skip
    markers = serialize(msg_class(MARKER_ARRAY)(markers=[]), MARKER_ARRAY)
    with BagWriter(bag) as writer:
        writer.add_topic("/rp/los", POINTCLOUD2)
        writer.add_topic("/rp/imu", IMU)
        writer.add_topic("/rp/beacons", MARKER_ARRAY, latched)
        writer.write("/rp/beacons", WALL - 1, markers)
        for k in range(40):
            t_ns = WALL + 2_500_001 * k  # odd nanoseconds throughout
            topic, data = ("/rp/imu", _imu(t_ns)) if k % 2 else ("/rp/los", _los(t_ns))
            writer.write(topic, t_ns, data)
            sent.append((topic, t_ns, data))
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                     history=HistoryPolicy.KEEP_ALL)  # fmt: skip
    got: list[tuple[str, bytes]] = []
    clocks: list[int] = []
    node.create_subscription(PointCloud2, "/rp/los", lambda d: got.append(("/rp/los", d)), qos,
                             raw=True)  # fmt: skip
    node.create_subscription(Imu, "/rp/imu", lambda d: got.append(("/rp/imu", d)), qos, raw=True)
    node.create_subscription(
        Clock, "/clock", lambda m: clocks.append(m.clock.sec * 10**9 + m.clock.nanosec), qos
    )
    beacons: list[bytes] = []
    node.create_subscription(MarkerArray, "/rp/beacons", beacons.append, qos, raw=True)
    durability: list[object] = []

    def offered() -> bool:  # the replay's beacons publisher, as the graph shows it
        infos = node.get_publishers_info_by_topic("/rp/beacons")
        durability[:] = [i.qos_profile.durability for i in infos]
        return bool(infos)

    proc = subprocess.Popen(
        [sys.executable, "-m", "visnav_msgs_py.replay", "--bag", str(bag), "--rate", "0",
         "--topics", "/rp/beacons", "/rp/los", "/rp/imu"],
        env=dict(os.environ), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + TIMEOUT
        while (len(got) < len(sent) or len(clocks) < len(sent) + 1) and (
            time.monotonic() < deadline
        ):
            executor.spin_once(timeout_sec=0.05)
            if not durability:
                offered()
        output = proc.communicate(timeout=TIMEOUT)[0]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, output
    assert clocks == [WALL - 1] + [t for _, t, _ in sent]  # the bag's log times, to the ns
    assert [b[: len(markers)] for b in beacons] == [markers]
    assert durability == [DurabilityPolicy.TRANSIENT_LOCAL]  # recorded latched: replayed so
    for name in ("/rp/los", "/rp/imu"):  # each topic in order, the bytes as recorded
        received = [d for t, d in got if t == name]
        recorded = [d for t, _, d in sent if t == name]
        assert len(received) == len(recorded)
        for r, d in zip(received, recorded, strict=True):
            # DDS pads a serialized payload to a multiple of 4 bytes
            assert r[: len(d)] == d and r[len(d) :] == bytes(len(r) - len(d)) and len(r) % 4 == 0
    stamps = [los_from_cdr(d).stamp for topic, d in got if topic == "/rp/los"]
    assert stamps == [t for topic, t, _ in sent if topic == "/rp/los"]
