"""The estimator's output messages for one epoch, as CDR bytes (SPEC §2).

One function turns an :class:`~visnav_estimator.estimator.EstimatorOutput` into the
messages of every output topic, so the live node and ``visnav-estimate`` publish exactly
the same bytes for the same epoch.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from visnav_msgs_py.cdr import serialize

from visnav_estimator.config import EstimatorConfig
from visnav_estimator.estimator import EstimatorOutput
from visnav_msgs_py import builders

__all__ = ["DIAG_NAME", "OUTPUT_TOPICS", "OutputMessage", "diagnostic_status", "render_epoch"]

#: Output topics relative to the namespace (``/diagnostics`` is absolute), with types.
OUTPUT_TOPICS: dict[str, str] = {
    "pose": "geometry_msgs/msg/PoseStamped",
    "twist": "geometry_msgs/msg/Twist",
    "odom": "nav_msgs/msg/Odometry",
    "pose_cov": "geometry_msgs/msg/PoseWithCovarianceStamped",
    "glsdc/pose": "geometry_msgs/msg/PoseWithCovarianceStamped",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}

#: Name of the estimator's diagnostic status.
DIAG_NAME = "visnav_estimator"

_LEVELS = {
    "ok": builders.DiagLevel.OK,
    "initializing": builders.DiagLevel.OK,
    "reinitialized": builders.DiagLevel.WARN,
    "coasting": builders.DiagLevel.WARN,
    "degraded": builders.DiagLevel.WARN,
    "no_pose": builders.DiagLevel.ERROR,
}


class OutputMessage(NamedTuple):
    """One serialized output message.

    Attributes:
        topic: topic relative to the namespace (``/diagnostics`` is absolute).
        msgtype: ROS type name, e.g. ``"nav_msgs/msg/Odometry"``.
        data: CDR bytes.
    """

    topic: str
    msgtype: str
    data: bytes


def _finite(value: float) -> float | str:
    """A float for the diagnostics, or its text when not finite (``inf``)."""
    return float(value) if math.isfinite(value) else repr(float(value))


def diagnostic_status(out: EstimatorOutput, rejected: int = 0) -> builders.DiagStatus:
    """The estimator's ``DiagnosticStatus`` for one epoch.

    Keys: ``mode``, ``health``, ``beacons_seen``, ``beacons_used``, ``glsdc_converged``,
    ``glsdc_iterations``, ``glsdc_condition_number``, ``glsdc_J``, ``glsdc_reason``,
    ``nis``, ``nis_dof``, ``time_since_update`` (s), ``rejected_inputs``, and in
    ``ekf_imu`` mode ``accel_bias_{x,y,z}`` (m/s²), ``gyro_bias_{x,y,z}`` (rad/s) with their
    1-sigma ``*_std``. Non-finite numbers are written as text (``'inf'``).

    Args:
        out: the epoch's estimator output.
        rejected: inputs rejected so far.
    """
    g = out.glsdc
    values: dict[str, str | int | float | bool] = {
        "mode": out.mode,
        "health": out.health,
        "beacons_seen": out.n_beacons,
        "beacons_used": out.n_used,
        "glsdc_converged": g.converged,
        "glsdc_iterations": g.iterations,
        "glsdc_condition_number": _finite(g.condition_number),
        "glsdc_J": _finite(g.J),
        "glsdc_reason": g.reason,
        "nis": _finite(out.nis),
        "nis_dof": out.nis_dof,
        "time_since_update": _finite(out.time_since_update),
        "rejected_inputs": rejected,
    }
    est = out.estimate
    if est is not None and est.accel_bias is not None and est.gyro_bias is not None:
        if est.P_bias is None:
            raise ValueError("an estimate with biases must carry P_bias")
        std = [math.sqrt(max(v, 0.0)) for v in est.P_bias.diagonal()]
        for i, axis in enumerate("xyz"):
            values[f"accel_bias_{axis}"] = float(est.accel_bias[i])
            values[f"accel_bias_{axis}_std"] = std[i]
        for i, axis in enumerate("xyz"):
            values[f"gyro_bias_{axis}"] = float(est.gyro_bias[i])
            values[f"gyro_bias_{axis}_std"] = std[3 + i]
    message = out.health if not out.message else f"{out.health}: {out.message}"
    return builders.DiagStatus(
        name=DIAG_NAME, level=int(_LEVELS[out.health]), message=message, values=values
    )


def render_epoch(
    out: EstimatorOutput,
    config: EstimatorConfig,
    rejected: int = 0,
    diagnostics: bool = True,
) -> list[OutputMessage]:
    """Serialize every output message of one epoch, in publication order.

    The filter topics (``pose``, ``twist``, ``odom``, ``pose_cov``) are present when the
    epoch has an estimate, ``glsdc/pose`` when GLSDC converged, ``/diagnostics`` when
    ``diagnostics`` is true.

    Args:
        out: the epoch's estimator output.
        config: the estimator parameters (frame ids).
        rejected: inputs rejected so far (reported in the diagnostics).
        diagnostics: include the per-epoch ``/diagnostics`` message.

    Raises:
        visnav_msgs_py.errors.MessageBuildError: a non-finite value in the estimate (the
            estimator never produces one; this is the last guard before the wire).
    """
    target, sensor = config.target_frame, config.sensor_frame
    msgs: list[OutputMessage] = []
    e = out.estimate
    if e is not None:
        # Bytes equal serialize(builders.pose_stamped / twist / odometry /
        # pose_with_covariance(..., e.P[:6, :6])), written without the generic serializer.
        filt = builders.filter_messages_cdr(
            e.stamp, target, sensor, e.position, e.sigma, e.velocity, e.omega, e.P
        )
        msgs += [
            OutputMessage("pose", OUTPUT_TOPICS["pose"], filt.pose),
            OutputMessage("twist", OUTPUT_TOPICS["twist"], filt.twist),
            OutputMessage("odom", OUTPUT_TOPICS["odom"], filt.odom),
            OutputMessage("pose_cov", OUTPUT_TOPICS["pose_cov"], filt.pose_cov),
        ]
    g = out.glsdc
    if g.converged:
        glsdc = builders.pose_with_covariance_cdr(out.glsdc_stamp, target, g.p, g.sigma, g.P)
        msgs.append(OutputMessage("glsdc/pose", OUTPUT_TOPICS["glsdc/pose"], glsdc))
    if diagnostics:
        array = builders.diagnostic_array(out.stamp, [diagnostic_status(out, rejected)])
        msgs.append(
            OutputMessage(
                "/diagnostics", OUTPUT_TOPICS["/diagnostics"],
                serialize(array, OUTPUT_TOPICS["/diagnostics"]),
            )
        )
    return msgs
