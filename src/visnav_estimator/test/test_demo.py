"""Tests of the demo's judgement of its recorded bag (visnav_estimator.demo)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from visnav_estimator.demo import (
    HARDWARE_RATE,
    RECORDED_TOPICS,
    SIM_RATE,
    _check_bag,
    build_parser,
    play_rate,
)
from visnav_msgs_py.bag import BagWriter
from visnav_msgs_py.cdr import serialize
from visnav_msgs_py.los import LosSet, los_to_cdr

from visnav_msgs_py import builders

T1 = 1_000_000_000


def _record(path: Path, poses: int, odom: int) -> None:
    """A bag with every recorded topic: ``poses`` filter epochs, ``odom`` of them in odom."""
    z, s, P = np.zeros(3), np.array([0.0, 0.0, 0.1]), np.eye(12) * 1e-4
    types = {
        "/visnav/los": "sensor_msgs/msg/PointCloud2", "/visnav/imu": "sensor_msgs/msg/Imu",
        "/visnav/truth/odom": "nav_msgs/msg/Odometry", "/visnav/pose":
        "geometry_msgs/msg/PoseStamped", "/visnav/twist": "geometry_msgs/msg/Twist",
        "/visnav/odom": "nav_msgs/msg/Odometry", "/visnav/pose_cov":
        "geometry_msgs/msg/PoseWithCovarianceStamped", "/visnav/glsdc/pose":
        "geometry_msgs/msg/PoseWithCovarianceStamped", "/visnav/beacons":
        "visualization_msgs/msg/MarkerArray", "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    }
    assert set(types) == set(RECORDED_TOPICS)
    odometry = serialize(builders.odometry(T1, "t", "s", z, s, z, z, P), types["/visnav/odom"])
    pose_cov = serialize(builders.pose_with_covariance(T1, "t", z, s, P[:6, :6]),
                         types["/visnav/pose_cov"])
    once = {
        "/visnav/los": los_to_cdr(LosSet(T1, np.array([1], np.uint32), np.array([[1.0, 0, 0]]),
                                         np.array([2e-3]), *np.full((3, 1), np.nan),
                                         np.zeros(1))),
        "/visnav/imu": serialize(builders.imu(T1, "s", z, z, 1e-6, 1e-8), types["/visnav/imu"]),
        "/visnav/truth/odom": odometry,
        "/visnav/glsdc/pose": pose_cov,
        "/visnav/beacons": serialize(builders.beacon_markers(T1, "t", [1], np.zeros((1, 3))),
                                     types["/visnav/beacons"]),
        "/diagnostics": serialize(builders.diagnostic_array(T1, []), types["/diagnostics"]),
    }
    per_epoch = {
        "/visnav/pose": serialize(builders.pose_stamped(T1, "t", z, s), types["/visnav/pose"]),
        "/visnav/twist": serialize(builders.twist(z, z), types["/visnav/twist"]),
        "/visnav/pose_cov": pose_cov,
    }
    with BagWriter(path) as bag:
        for topic, msgtype in types.items():
            bag.add_topic(topic, msgtype)
        for topic, data in once.items():
            bag.write(topic, 1, data)
        for k in range(poses):
            for topic, data in per_epoch.items():
                bag.write(topic, 10 + k, data)
            if k < odom:
                bag.write("/visnav/odom", 10 + k, odometry)


def test_a_complete_recording_passes(tmp_path: Path) -> None:
    _record(tmp_path / "ok", poses=5, odom=5)
    assert _check_bag(tmp_path / "ok", hardware=False, poses=5) == ""


def test_a_recording_that_lost_filter_messages_fails(tmp_path: Path) -> None:
    _record(tmp_path / "lossy", poses=5, odom=3)
    problem = _check_bag(tmp_path / "lossy", hardware=False, poses=5)
    assert "lost filter messages" in problem and "'/visnav/odom': 3" in problem
    problem = _check_bag(tmp_path / "lossy", hardware=False, poses=6)  # the subscriber saw 6
    assert "'/visnav/pose': 5" in problem
    (tmp_path / "empty").mkdir()
    assert "no .mcap file" in _check_bag(tmp_path / "empty", hardware=False, poses=1)


def test_play_rate_defaults_per_path_and_keeps_an_explicit_rate() -> None:
    assert build_parser().parse_args([]).rate is None
    assert play_rate(None, False) == SIM_RATE == 4.0
    assert play_rate(None, True) == HARDWARE_RATE == 2.0
    assert play_rate(1.0, True) == 1.0
    assert play_rate(8.0, False) == 8.0
