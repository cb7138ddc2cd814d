"""``visnav-estimate``: run the estimator over a bag, write its topics to a new bag (SPEC §5).

Usage::

    visnav-estimate --bag IN --out OUT --params FILE [--mode glsdc|ekf|ekf_imu]
                    [--node-name estimator_node] [--namespace /visnav]

Reads ``<ns>/los`` (``sensor_msgs/PointCloud2``, SPEC §3) and ``<ns>/imu``
(``sensor_msgs/Imu``) from ``IN`` in log-time order and feeds them to one
:class:`visnav_estimator.estimator.Estimator` (the object the live node wraps). For every
line-of-sight epoch it writes to ``OUT`` (a new rosbag2 MCAP bag), with the log time of
the input message:

* ``<ns>/pose`` (PoseStamped), ``<ns>/twist`` (Twist), ``<ns>/odom`` (Odometry),
  ``<ns>/pose_cov`` (PoseWithCovarianceStamped): the filter estimate, when there is one;
* ``<ns>/glsdc/pose`` (PoseWithCovarianceStamped): the epoch's GLSDC pose, when it
  converged;
* ``/diagnostics`` (DiagnosticArray): one status per epoch
  (:func:`visnav_estimator.outputs.diagnostic_status`),
  whether or not there is a pose.

Rejected inputs (unknown beacon, stale stamp, malformed cloud) are counted and skipped.
The run is deterministic. Exit status 0 on success; 2 with a one-line reason on bad input.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

# Small dense matrices: a multi-threaded BLAS only adds contention (set before numpy loads).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

from visnav_msgs_py.bag import BagReader, BagWriter
from visnav_msgs_py.cdr import deserialize
from visnav_msgs_py.errors import VisnavMsgsError
from visnav_msgs_py.los import los_from_cdr

from visnav_estimator.config import MODES, EstimatorConfig
from visnav_estimator.errors import EstimatorError
from visnav_estimator.estimator import Estimator, RejectedMeasurement
from visnav_estimator.outputs import OUTPUT_TOPICS, diagnostic_status, render_epoch
from visnav_msgs_py import builders

__all__ = ["OUTPUT_TOPICS", "RunSummary", "diagnostic_status", "main", "run"]

class RunSummary(dict[str, Any]):
    """Counts of one run: epochs, imu, outputs, rejected (by reason), wall time, ratio."""


def _topic(namespace: str, rel: str) -> str:
    return rel if rel.startswith("/") else f"{namespace.rstrip('/')}/{rel}"


def run(
    bag_in: Path,
    bag_out: Path,
    config: EstimatorConfig,
    namespace: str = "/visnav",
) -> RunSummary:
    """Estimate over ``bag_in`` and write the outputs to the new bag ``bag_out``.

    Args:
        bag_in: input rosbag2 directory with the ``los`` (and ``imu``) topics.
        bag_out: output bag directory (must not exist).
        config: estimator parameters.
        namespace: topic namespace of inputs and outputs.

    Returns:
        Counts of the run.

    Raises:
        EstimatorError: the input bag has no line-of-sight topic.
        VisnavMsgsError: unreadable input bag, or the output exists already.
    """
    los_topic = _topic(namespace, config.los_topic)
    imu_topic = _topic(namespace, config.imu_topic)
    est = Estimator(config)
    rejected: dict[str, int] = {}
    n_los = n_imu = n_pose = n_glsdc = 0
    first_ns = last_ns = None
    start = time.perf_counter()
    with BagReader(bag_in) as reader:
        if los_topic not in reader.topics:
            raise EstimatorError(
                f"input bag {str(bag_in)!r} has no {los_topic!r} topic "
                f"(topics: {sorted(reader.topics)!r})"
            )
        with BagWriter(bag_out) as writer:
            names = {rel: _topic(namespace, rel) for rel in OUTPUT_TOPICS}
            for rel, msgtype in OUTPUT_TOPICS.items():
                writer.add_topic(names[rel], msgtype)
            for msg in reader.messages([los_topic, imu_topic]):
                first_ns = msg.t_ns if first_ns is None else first_ns
                last_ns = msg.t_ns
                if msg.topic == imu_topic:
                    n_imu += 1
                    try:
                        imu = deserialize(msg.data, "sensor_msgs/msg/Imu")
                        a, w = imu.linear_acceleration, imu.angular_velocity
                        est.on_imu(
                            builders.time_to_stamp(imu.header.stamp),
                            (a.x, a.y, a.z),
                            (w.x, w.y, w.z),
                        )
                    except RejectedMeasurement as err:
                        rejected[err.reason] = rejected.get(err.reason, 0) + 1
                    except VisnavMsgsError:
                        rejected["malformed"] = rejected.get("malformed", 0) + 1
                    continue
                n_los += 1
                try:
                    los = los_from_cdr(msg.data, default_sigma=config.default_sigma)
                    out = est.on_los(los)
                except RejectedMeasurement as err:
                    rejected[err.reason] = rejected.get(err.reason, 0) + 1
                    continue
                except VisnavMsgsError:
                    rejected["malformed"] = rejected.get("malformed", 0) + 1
                    continue
                for rendered in render_epoch(out, config, sum(rejected.values())):
                    writer.write(names[rendered.topic], msg.t_ns, rendered.data)
                n_pose += out.estimate is not None
                n_glsdc += out.glsdc.converged
    wall = time.perf_counter() - start
    span = (last_ns - first_ns) * 1e-9 if first_ns is not None and last_ns is not None else 0.0
    summary = RunSummary(
        los=n_los,
        imu=n_imu,
        poses=n_pose,
        glsdc_poses=n_glsdc,
        rejected=dict(sorted(rejected.items())),
        wall_s=wall,
        bag_s=span,
        realtime_ratio=span / wall if wall > 0 else math.inf,
    )
    return summary


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="visnav-estimate",
        description=(
            "Run the VisNav estimator (GLSDC, zero-acceleration EKF or VisNav/IMU EKF) over "
            "the los and imu topics of a rosbag2 bag and write pose, twist, odom, pose_cov, "
            "glsdc/pose and /diagnostics to a new MCAP bag."
        ),
    )
    p.add_argument("--bag", required=True, type=Path, help="input rosbag2 directory")
    p.add_argument("--out", required=True, type=Path, help="output bag directory (must not exist)")
    p.add_argument("--params", required=True, type=Path, help="ROS 2 parameter YAML file")
    p.add_argument("--mode", choices=MODES, help="override the mode parameter")
    p.add_argument(
        "--node-name", default="estimator_node", help="node section of the parameter file"
    )
    p.add_argument("--namespace", default="/visnav", help="topic namespace (default /visnav)")
    p.add_argument("--quiet", action="store_true", help="do not print the run summary")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``visnav-estimate``; returns the exit status."""
    args = _parser().parse_args(argv)
    try:
        if not args.bag.is_dir():
            raise EstimatorError(f"input bag {str(args.bag)!r} is not a directory")
        if args.out.exists():
            raise EstimatorError(f"output {str(args.out)!r} exists already, not overwriting")
        config = EstimatorConfig.from_ros_yaml(args.params, node_name=args.node_name)
        if args.mode:
            config = config.with_updates(mode=args.mode)
        summary = run(args.bag, args.out, config, namespace=args.namespace)
    except (EstimatorError, VisnavMsgsError, OSError) as err:
        print(f"visnav-estimate: error: {err}", file=sys.stderr)
        return 2
    if not args.quiet:
        print(
            f"visnav-estimate: {summary['los']} epochs, {summary['imu']} IMU samples, "
            f"{summary['poses']} poses, {summary['glsdc_poses']} GLSDC poses, rejected "
            f"{summary['rejected'] or 0}; {summary['wall_s']:.2f} s for "
            f"{summary['bag_s']:.1f} s of data ({summary['realtime_ratio']:.1f}x real time) "
            f"-> {args.out}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
