"""Tests of the rclpy layer: message conversion through CDR and the QoS profiles."""

from __future__ import annotations

import os
import signal
from typing import Any

import numpy as np
import pytest
import rclpy
from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy
from visnav_msgs_py.cdr import serialize
from visnav_msgs_py.los import LosSet, los_from_pointcloud, los_to_pointcloud
from visnav_msgs_py.ros import (
    StopSignals,
    from_rclpy,
    measurement_qos,
    msgtype_of,
    output_qos,
    rclpy_class,
    to_rclpy,
)
from visnav_msgs_py.types import IMU, ODOMETRY, POINTCLOUD2, msg_class


def _odometry() -> Any:
    rng = np.random.default_rng(5)
    pose_cov = rng.normal(size=(6, 6))
    twist_cov = rng.normal(size=(6, 6))
    geo = "geometry_msgs/msg/"
    return msg_class(ODOMETRY)(
        header=msg_class("std_msgs/msg/Header")(
            stamp=msg_class("builtin_interfaces/msg/Time")(sec=17, nanosec=250),
            frame_id="visnav_target",
        ),
        child_frame_id="visnav_sensor",
        pose=msg_class(geo + "PoseWithCovariance")(
            pose=msg_class(geo + "Pose")(
                position=msg_class(geo + "Point")(x=1.5, y=-2.0, z=0.25),
                orientation=msg_class(geo + "Quaternion")(x=0.0, y=0.6, z=0.0, w=0.8),
            ),
            covariance=(pose_cov @ pose_cov.T).ravel(),
        ),
        twist=msg_class(geo + "TwistWithCovariance")(
            twist=msg_class(geo + "Twist")(
                linear=msg_class(geo + "Vector3")(x=0.1, y=0.2, z=0.3),
                angular=msg_class(geo + "Vector3")(x=-0.01, y=0.0, z=0.02),
            ),
            covariance=(twist_cov @ twist_cov.T).ravel(),
        ),
    )


def test_odometry_to_rclpy_keeps_every_value() -> None:
    msg = _odometry()
    ros = to_rclpy(msg, ODOMETRY)
    assert type(ros).__name__ == "Odometry"
    assert (ros.header.stamp.sec, ros.header.stamp.nanosec) == (17, 250)
    assert (ros.header.frame_id, ros.child_frame_id) == ("visnav_target", "visnav_sensor")
    p = ros.pose.pose.position
    assert (p.x, p.y, p.z) == (1.5, -2.0, 0.25)
    assert (ros.pose.pose.orientation.y, ros.pose.pose.orientation.w) == (0.6, 0.8)
    np.testing.assert_array_equal(ros.pose.covariance, msg.pose.covariance)
    np.testing.assert_array_equal(ros.twist.covariance, msg.twist.covariance)
    assert (ros.twist.twist.angular.x, ros.twist.twist.angular.z) == (-0.01, 0.02)


def test_round_trip_back_to_the_typestore_is_byte_identical() -> None:
    msg = _odometry()
    back = from_rclpy(to_rclpy(msg, ODOMETRY), ODOMETRY)
    assert serialize(back, ODOMETRY) == serialize(msg, ODOMETRY)
    inferred = from_rclpy(to_rclpy(msg, ODOMETRY))
    assert serialize(inferred, ODOMETRY) == serialize(msg, ODOMETRY)


def test_los_pointcloud_through_rclpy() -> None:
    rng = np.random.default_rng(9)
    vectors = rng.normal(size=(5, 3))
    vectors /= np.linalg.norm(vectors, axis=1, keepdims=True)
    los = LosSet(
        stamp=2_500_000_000,
        beacon_ids=np.array([1, 2, 3, 5, 8], dtype=np.uint32),
        vectors=vectors,
        sigma=np.full(5, 2e-3),
        v_y=np.full(5, np.nan),
        v_z=np.linspace(-1, 1, 5),
        intensity=np.full(5, 0.5),
        t_offset=np.zeros(5),
    )
    ros = los_to_pointcloud(los, to_rclpy)
    assert type(ros).__name__ == "PointCloud2"
    assert (ros.width, ros.point_step) == (5, 68)
    back = los_from_pointcloud(ros)
    np.testing.assert_array_equal(back.vectors, vectors)
    np.testing.assert_array_equal(back.beacon_ids, los.beacon_ids)
    assert np.isnan(back.v_y).all()
    assert back.stamp == 2_500_000_000


def test_class_lookup_and_type_names() -> None:
    imu_cls = rclpy_class(IMU)
    assert imu_cls.__name__ == "Imu"
    assert msgtype_of(imu_cls) == IMU
    assert msgtype_of(imu_cls()) == IMU
    assert msgtype_of(rclpy_class(POINTCLOUD2)) == POINTCLOUD2
    with pytest.raises(ValueError, match="must look like 'pkg/msg/Name', got 'Imu'"):
        rclpy_class("Imu")
    with pytest.raises(ValueError, match="got 'sensor_msgs/foo/Imu'"):
        rclpy_class("sensor_msgs/foo/Imu")
    with pytest.raises(ValueError, match="no rclpy message class for 'no_such_pkg/msg/X'"):
        rclpy_class("no_such_pkg/msg/X")
    with pytest.raises(ValueError, match="no rclpy message class for 'sensor_msgs/msg/Nope'"):
        rclpy_class("sensor_msgs/msg/Nope")


def test_measurement_and_output_qos() -> None:
    reliable = measurement_qos("reliable")
    assert reliable.reliability == ReliabilityPolicy.RELIABLE
    assert reliable.history == HistoryPolicy.KEEP_ALL  # no epoch lost to a burst
    assert measurement_qos() == reliable
    sensor = measurement_qos("sensor_data")
    assert sensor.reliability == ReliabilityPolicy.BEST_EFFORT
    assert sensor.durability == DurabilityPolicy.VOLATILE
    out = output_qos()
    assert out.reliability == ReliabilityPolicy.RELIABLE
    assert out.history == HistoryPolicy.KEEP_LAST
    assert out.depth >= 10
    assert output_qos(400).depth == 400 and output_qos(400).reliability == out.reliability
    with pytest.raises(ValueError, match=r"output depth 9 is below SPEC's 10"):
        output_qos(9)
    with pytest.raises(ValueError, match=r"one of \['reliable', 'sensor_data'\], got 'best'"):
        measurement_qos("best")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_stop_signal_is_latched_not_raised(sig: int) -> None:
    before = {s: signal.getsignal(s) for s in StopSignals.SIGNALS}
    try:
        with StopSignals([]) as stop:
            assert stop.running and stop.signal is None
            # A callback that is running when the signal comes finishes; nothing is raised
            # into it (rclpy's handlers raise KeyboardInterrupt wherever the thread is).
            os.kill(os.getpid(), sig)
            finished = sum(range(1000))
            assert finished == 499500
            assert stop.signal == sig and not stop.running
            # rclpy stays up for the clean-up; a second signal is the forced stop.
            assert rclpy.ok()
            with pytest.raises(KeyboardInterrupt):
                os.kill(os.getpid(), sig)
                sum(range(1000))
    finally:
        rclpy.try_shutdown()
    assert {s: signal.getsignal(s) for s in StopSignals.SIGNALS} == before
