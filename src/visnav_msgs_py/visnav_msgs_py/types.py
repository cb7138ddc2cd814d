"""The message type store shared by all pure code (rosbags, ROS 2 Jazzy definitions).

Pure modules build messages as the store's dataclasses and serialize them to CDR;
nodes turn CDR into rclpy messages (``visnav_msgs_py.ros``) or publish it raw.
"""

from __future__ import annotations

from typing import Any

from rosbags.typesys import Stores, get_typestore

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
IMU = "sensor_msgs/msg/Imu"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_COV_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
TWIST = "geometry_msgs/msg/Twist"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
CLOCK = "rosgraph_msgs/msg/Clock"


def msg_class(msgtype: str) -> Any:
    """Return the typestore dataclass of ``msgtype`` (e.g. ``"nav_msgs/msg/Odometry"``)."""
    return TYPESTORE.types[msgtype]


def msgdef(msgtype: str) -> str:
    """Return the concatenated ``ros2msg`` schema text of ``msgtype`` (as rosbag2 writes it)."""
    text, _digest = TYPESTORE.generate_msgdef(msgtype)
    return str(text)
