"""Robot launch: simulator (or a real sensor driver), estimator and recorder under /visnav.

    ros2 launch visnav_estimator visnav.launch.py [params_file:=FILE] [record:=DIR]

The parameter file holds one section per node (``/**/sim_node``, ``/**/estimator_node``,
``/**/recorder_node``: rcl matches sections against the fully qualified node name, so a
plain ``estimator_node:`` key would not reach ``/visnav/estimator_node``); the default is
the shipped ``config/visnav.yaml``. ``record`` is the bag directory ``recorder_node``
creates (default ``/tmp/visnav_record``; it must not exist yet). On a robot with the real
sensor, replace the ``sim_node`` entry by ``driver_node`` of ``visnav_driver``.
"""

from __future__ import annotations

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    """Start sim_node, estimator_node and recorder_node with one parameter file."""
    default_params = os.path.join(
        get_package_share_directory("visnav_estimator"), "config", "visnav.yaml"
    )
    params = LaunchConfiguration("params_file")
    record = LaunchConfiguration("record")
    return LaunchDescription([
        DeclareLaunchArgument(
            "params_file", default_value=default_params,
            description="ROS 2 parameter file with a section per node",
        ),
        DeclareLaunchArgument(
            "record", default_value="/tmp/visnav_record",
            description="bag directory recorder_node creates (must not exist yet)",
        ),
        Node(package="visnav_sim", executable="sim_node", name="sim_node",
             namespace="visnav", parameters=[params], output="screen"),
        Node(package="visnav_estimator", executable="estimator_node", name="estimator_node",
             namespace="visnav", parameters=[params], output="screen"),
        Node(package="visnav_msgs_py", executable="recorder_node", name="recorder_node",
             namespace="visnav", parameters=[params, {"output": record}], output="screen"),
    ])
