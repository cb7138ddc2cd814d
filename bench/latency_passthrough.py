"""Pass-through node: the rclpy + DDS floor under the estimator's latency.

Subscribes ``los`` (sensor_msgs/PointCloud2) and ``imu`` (sensor_msgs/Imu, taken and
dropped) as raw CDR bytes with the estimator's measurement QoS and republishes each
message's ``header.stamp`` at once as a ``geometry_msgs/PoseStamped`` on ``pose``
(output QoS), so one hop through this process costs what the estimator node costs minus
decoding, estimation and rendering. It spins the estimator node's executor (rclpy's
events executor, in the same 0.1 s slices, or polling with ``--busy`` like the node's
``spin:=busy``), so the floor holds the same dispatch cost.

The PoseStamped bytes are a template made once (frame ``visnav_target``, identity
pose) whose 8 stamp bytes are overwritten with the cloud's: both messages begin with the
4-byte CDR encapsulation header followed by ``builtin_interfaces/Time`` (int32 ``sec``,
uint32 ``nanosec``), so bytes 4..12 are the stamp in both.

Run: ``python bench/latency_passthrough.py [--busy] --ros-args -r __ns:=/visnav_floor``.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from sensor_msgs.msg import Imu, PointCloud2
from visnav_msgs_py.cdr import serialize
from visnav_msgs_py.ros import measurement_qos, output_qos

from visnav_msgs_py import builders

#: Byte range of ``header.stamp`` in a CDR message that starts with a std_msgs/Header.
STAMP_BYTES = slice(4, 12)


def pose_template(frame_id: str = "visnav_target") -> bytes:
    """CDR bytes of an identity ``PoseStamped`` at stamp 0 in ``frame_id``."""
    msg = builders.pose_stamped(0, frame_id, np.zeros(3), np.zeros(3))
    return serialize(msg, "geometry_msgs/msg/PoseStamped")


class PassThroughNode(Node):
    """``los`` in, ``pose`` out with the same stamp, nothing computed in between."""

    def __init__(self) -> None:
        super().__init__("latency_passthrough")
        template = pose_template()
        self._head = template[: STAMP_BYTES.start]
        self._tail = template[STAMP_BYTES.stop :]
        self._pub = self.create_publisher(PoseStamped, "pose", output_qos())
        self.create_subscription(
            PointCloud2, "los", self._on_los, measurement_qos("reliable"), raw=True
        )
        # The IMU stream of an ekf_imu block is taken and dropped: the floor carries the
        # estimator's input traffic.
        self.create_subscription(Imu, "imu", self._on_imu, measurement_qos("reliable"), raw=True)
        self.forwarded = 0

    def _on_imu(self, data: bytes) -> None:
        pass

    def _on_los(self, data: bytes) -> None:
        self._pub.publish(self._head + data[STAMP_BYTES] + self._tail)
        self.forwarded += 1


def main(argv: Sequence[str] | None = None) -> int:
    """Spin the pass-through node until SIGINT; ``--busy`` (before ``--ros-args``) polls,
    as ``estimator_node`` does with ``spin:=busy``."""
    args = list(sys.argv if argv is None else argv)
    own = args[: args.index("--ros-args")] if "--ros-args" in args else args
    timeout = 0.0 if "--busy" in own else 0.1
    rclpy.init(args=args)
    node: PassThroughNode | None = None
    try:
        node = PassThroughNode()
        executor = EventsExecutor()
        executor.add_node(node)
        while rclpy.ok():
            executor.spin_once(timeout_sec=timeout)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.get_logger().info(f"forwarded {node.forwarded} messages")
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
