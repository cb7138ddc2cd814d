"""``visnav-replay``: republish a bag's measurement topics live, with ``/clock``.

A live estimator (or a docking controller) with ``use_sim_time:=true`` then runs on
recorded data exactly as on the vehicle. Messages are published as the serialized CDR
bytes stored in the bag, so the subscriber receives bit-identical messages.

Pacing:

- ``--rate R`` (R > 0): message ``k`` is published at wall time ``t0 + (t_k - t_first) / R``.
- ``--rate 0``: as fast as the subscribers keep up. Messages are published reliably with
  KEEP_ALL history, so DDS flow control holds the publisher back when a reader's
  history is full instead of dropping samples, and the tool exits only once every
  subscriber has acknowledged every message. A subscriber with reliable KEEP_ALL QoS
  (the VisNav nodes' default ``reliable`` measurement QoS) loses no message; a KEEP_LAST
  subscriber may drop the oldest unread ones if it falls behind.

``/clock`` carries the bag time of the message about to be published and is published
first, so a subscriber's clock never lags the message it receives. Times are the bag's
integer nanoseconds, exact at wall-clock magnitudes.

A topic whose recorded publishers all offered transient-local durability (a latched
topic such as ``beacons``; ``offered_qos_profiles`` in the bag's ``metadata.yaml``) is
republished transient-local too, as ``ros2 bag play`` does, so a late subscriber still
gets its last sample.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from visnav_msgs_py.ros import StopSignals

DEFAULT_TOPICS = ("/visnav/los", "/visnav/imu", "/visnav/truth/odom")


def _message_class(msgtype: str) -> Any:
    """Import the rclpy message class of ``"pkg/msg/Type"``."""
    package, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)


def build_parser() -> argparse.ArgumentParser:
    """Return the command-line parser of ``visnav-replay``."""
    parser = argparse.ArgumentParser(
        prog="visnav-replay",
        description="Republish a VisNav bag's topics with /clock so live nodes run on it.",
    )
    parser.add_argument("--bag", required=True, type=Path, help="rosbag2 MCAP directory")
    parser.add_argument(
        "--rate", type=float, default=1.0,
        help="playback rate relative to real time; 0 = as fast as subscribers keep up",
    )
    parser.add_argument(
        "--topics", nargs="+", default=list(DEFAULT_TOPICS),
        help="topics to republish (full names; default: %(default)s)",
    )
    parser.add_argument(
        "--wait-subscribers", type=float, default=10.0, metavar="SECONDS",
        help="wait up to this long for a subscriber on every replayed topic (0: don't wait)",
    )
    parser.add_argument(
        "--ack-timeout", type=float, default=60.0, metavar="SECONDS",
        help="after the last message, wait up to this long until every subscriber has "
        "acknowledged every message (a slow reader may still be taking them)",
    )
    parser.add_argument("--no-clock", action="store_true", help="do not publish /clock")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``visnav-replay``; returns the process exit status."""
    args_in = list(sys.argv[1:] if argv is None else argv)
    ros_args: list[str] = []
    if "--ros-args" in args_in:
        cut = args_in.index("--ros-args")
        args_in, ros_args = args_in[:cut], args_in[cut:]
    args = build_parser().parse_args(args_in)
    if args.rate < 0:
        print(f"visnav-replay: --rate must be >= 0, got {args.rate!r}", file=sys.stderr)
        return 2

    from visnav_msgs_py.bag import BagReader
    from visnav_msgs_py.errors import BagError

    try:
        with BagReader(args.bag) as reader:
            return _replay(args, reader, ros_args)
    except BagError as err:
        print(f"visnav-replay: {err}", file=sys.stderr)
        return 2


def _replay(args: argparse.Namespace, reader: Any, ros_args: list[str]) -> int:
    """Publish the bag's messages; ``reader`` is an open :class:`BagReader`."""
    from visnav_msgs_py.ros import StopSignals

    wanted = [t for t in args.topics if t in reader.topics]
    missing = [t for t in args.topics if t not in reader.topics]
    with StopSignals(["--ros-args", *ros_args[1:]] if ros_args else None) as stop:
        return _publish(args, reader, wanted, missing, stop)


def _publish(
    args: argparse.Namespace,
    reader: Any,
    wanted: list[str],
    missing: list[str],
    stop: StopSignals,
) -> int:
    """Publish ``wanted`` from ``reader`` until the end or a stop signal; exit status."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    node = rclpy.create_node("visnav_replay")
    status = 0
    try:
        for topic in missing:
            node.get_logger().warning(f"topic {topic!r} is not in {str(args.bag)!r}; skipped")
        if not wanted:
            node.get_logger().error(f"none of {args.topics!r} is in {str(args.bag)!r}")
            return 2
        qos = QoSProfile(
            depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_ALL
        )
        latched = QoSProfile(
            depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_ALL,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )  # fmt: skip
        offered = reader.offered_qos
        pubs = {}
        for t in wanted:
            profiles = offered.get(t, [])
            transient = bool(profiles) and all(
                p["durability"] == "transient_local" for p in profiles
            )
            if transient:
                node.get_logger().info(f"{t!r} was recorded transient-local: replayed so")
            pubs[t] = node.create_publisher(
                _message_class(reader.topics[t]), t, latched if transient else qos
            )
        clock_pub = None if args.no_clock else node.create_publisher(Clock, "/clock", qos)
        if args.wait_subscribers > 0:
            deadline = time.monotonic() + args.wait_subscribers
            while stop.running and time.monotonic() < deadline and any(
                p.get_subscription_count() == 0 for p in pubs.values()
            ):
                rclpy.spin_once(node, timeout_sec=0.05)
            idle = [t for t, p in pubs.items() if p.get_subscription_count() == 0]
            if idle:
                node.get_logger().warning(f"no subscriber on {idle!r}; replaying anyway")
        counts = dict.fromkeys(wanted, 0)
        first_ns: int | None = None
        wall0 = time.monotonic()
        for message in reader.messages(wanted):
            if first_ns is None:
                first_ns = message.t_ns
            if args.rate > 0:
                due = wall0 + (message.t_ns - first_ns) * 1e-9 / args.rate
                # in slices, so that a stop signal is seen during a long gap of the bag
                while stop.running and (delay := due - time.monotonic()) > 0:
                    time.sleep(min(delay, 0.1))
            if not stop.running:
                break
            if clock_pub is not None:
                clock = Clock()
                clock.clock.sec, clock.clock.nanosec = divmod(message.t_ns, 1_000_000_000)
                clock_pub.publish(clock)
            pubs[message.topic].publish(message.data)
            counts[message.topic] += 1
        # Reliable KEEP_ALL: an unacknowledged sample dies with its writer, so stay up until
        # every matched reader has every message (or the timeout says it never will).
        deadline = time.monotonic() + args.ack_timeout
        pending = list(pubs.values())
        while stop.running and pending and time.monotonic() < deadline:
            pending = [
                p for p in pending
                if not p.wait_for_all_acked(rclpy.duration.Duration(seconds=0.2))
            ]
        if pending and stop.signal is None:
            node.get_logger().error(
                f"{len(pending)} topic(s) not acknowledged within {args.ack_timeout} s"
            )
            status = 1
        summary = ", ".join(f"{t}: {n}" for t, n in counts.items())
        node.get_logger().info(f"replayed {summary}")
        if stop.signal is not None:
            status = 130
    except (KeyboardInterrupt, ExternalShutdownException):
        status = 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == "__main__":
    sys.exit(main())
