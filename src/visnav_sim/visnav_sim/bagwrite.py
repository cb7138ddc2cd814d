"""Offline output: a world's epochs as ROS messages and as a rosbag2 MCAP bag (SPEC §2–§6).

Public API::

    TOPIC_LOS, TOPIC_IMU, TOPIC_TRUTH        # "los", "imu", "truth/odom" (relative names)
    imu_message(sample, scenario) -> sensor_msgs/msg/Imu
    truth_odometry(truth, scenario, t_ns) -> nav_msgs/msg/Odometry
    epoch_messages(epoch, scenario) -> list[OutMessage]
    write_bag(world, out, namespace="/visnav") -> BagSummary

Time: every stamp is the world's integer-nanosecond stamp, unchanged (the world's
``start_time_ns`` sets the first epoch's ROS time; 0 by default). Every message is
logged at its own header stamp, in time order: an epoch's IMU samples
(``t_ns(k−1) < t_j ≤ t_ns(k)``), then its ``los`` cloud, then its ``truth/odom``.

Truth odometry follows SPEC §1: pose of the sensor in the target frame, quaternion of
``Aᵀ``, twist (``A v`` and ω) in the sensor frame, with a 1e-12 covariance floor (the
truth is exact but a published covariance is never all zeros). The IMU message carries
the white-noise variances of the scenario's IMU model.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from visnav_msgs_py.bag import BagWriter
from visnav_msgs_py.cdr import serialize
from visnav_msgs_py.los import LosSet, los_to_cdr
from visnav_msgs_py.types import IMU, ODOMETRY, POINTCLOUD2

from visnav_msgs_py import builders
from visnav_sim.imu import ImuSample
from visnav_sim.scenario import Scenario
from visnav_sim.trajectory import TruthState
from visnav_sim.world import Epoch, World

__all__ = [
    "TOPIC_IMU",
    "TOPIC_LOS",
    "TOPIC_TRUTH",
    "TRUTH_COVARIANCE",
    "BagSummary",
    "OutMessage",
    "epoch_messages",
    "imu_message",
    "measurement_messages",
    "truth_odometry",
    "write_bag",
]

TOPIC_LOS = "los"
TOPIC_IMU = "imu"
TOPIC_TRUTH = "truth/odom"

TRUTH_COVARIANCE = 1e-12
"""Diagonal of the truth's [p, σ, v, ω] covariance (the floor of SPEC §2)."""

_P12 = np.eye(12) * TRUTH_COVARIANCE


class OutMessage(NamedTuple):
    """One message ready to publish or log: relative topic, type, ROS time (ns), CDR bytes."""

    topic: str
    msgtype: str
    t_ns: int
    data: bytes


class BagSummary(NamedTuple):
    """What :func:`write_bag` wrote: the bag directory and messages per full topic name."""

    path: Path
    counts: dict[str, int]


def imu_message(sample: ImuSample, scenario: Scenario) -> Any:
    """``sensor_msgs/Imu`` of one sample, stamped ``sample.t_ns`` (the sensor frame)."""
    return builders.imu(
        sample.t_ns,
        scenario.sensor_frame,
        sample.accel,
        sample.gyro,
        scenario.imu.accel.white_sigma**2,
        scenario.imu.gyro.white_sigma**2,
    )


def truth_odometry(
    truth: TruthState, scenario: Scenario, t_ns: int, child_frame: str | None = None
) -> Any:
    """``nav_msgs/Odometry`` of a true state (T = 1) at ROS time ``t_ns`` (int ns).

    ``child_frame`` defaults to the scenario's sensor frame (the pose is the sensor's).
    """
    v_sensor = truth.A[0] @ truth.v[0]
    return builders.odometry(
        t_ns,
        scenario.target_frame,
        scenario.sensor_frame if child_frame is None else child_frame,
        truth.p[0],
        truth.sigma[0],
        v_sensor,
        truth.omega[0],
        _P12,
    )


def measurement_messages(
    los: LosSet | None, imu: list[ImuSample], truth: TruthState, t_ns: int, scenario: Scenario
) -> list[OutMessage]:
    """Messages of one epoch in publication order: IMU samples, ``los`` (when given),
    ``truth/odom``, each logged at its own stamp (``t_ns`` is the epoch's)."""
    out = [
        OutMessage(TOPIC_IMU, IMU, s.t_ns, serialize(imu_message(s, scenario), IMU)) for s in imu
    ]
    if los is not None:
        out.append(OutMessage(TOPIC_LOS, POINTCLOUD2, t_ns, los_to_cdr(los)))
    odom = serialize(truth_odometry(truth, scenario, t_ns), ODOMETRY)
    out.append(OutMessage(TOPIC_TRUTH, ODOMETRY, t_ns, odom))
    return out


def epoch_messages(epoch: Epoch, scenario: Scenario) -> list[OutMessage]:
    """All messages of one epoch in publication order: IMU samples, ``los``, ``truth/odom``."""
    return measurement_messages(epoch.los, epoch.imu, epoch.truth, epoch.t_ns, scenario)


def _full(namespace: str, topic: str) -> str:
    ns = "/" + namespace.strip("/")
    return (ns.rstrip("/") + "/" + topic) if ns != "/" else "/" + topic


def write_bag(world: World, out: str | Path, namespace: str = "/visnav") -> BagSummary:
    """Write every epoch of ``world`` to a new rosbag2 MCAP bag directory ``out``.

    Args:
        world: the world to run (beacons at their ideal powers); its ``start_time_ns``
            is the first epoch's stamp.
        out: bag directory; must not exist yet.
        namespace: topic namespace (``/visnav`` gives ``/visnav/los`` …).

    Raises:
        visnav_msgs_py.errors.BagError: the bag cannot be created or written.
    """
    sc = world.scenario
    topics = {TOPIC_LOS: POINTCLOUD2, TOPIC_IMU: IMU, TOPIC_TRUTH: ODOMETRY}
    full = {rel: _full(namespace, rel) for rel in topics}
    with BagWriter(out) as bag:
        for rel, msgtype in topics.items():
            bag.add_topic(full[rel], msgtype)
        for epoch in world.epochs():
            for m in epoch_messages(epoch, sc):
                bag.write(full[m.topic], m.t_ns, m.data)
        counts = bag.message_counts
    return BagSummary(Path(out), counts)
