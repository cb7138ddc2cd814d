"""The estimator's output messages for one epoch, as CDR bytes (SPEC §2).

:func:`render_epochs` turns :class:`~visnav_estimator.estimator.EstimatorOutput` records
into the messages of every output topic; :func:`render_epoch` is the same for one epoch.
The live node renders each epoch as it comes, ``visnav-estimate`` a block of epochs at a
time (the numbers of a block are computed by stacked numpy operations, which give every
epoch the bytes it gets alone: :mod:`visnav_msgs_py.builders`, CDR fast path), so both
publish exactly the same bytes for the same epoch.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

from visnav_estimator.config import EstimatorConfig
from visnav_estimator.estimator import EstimatorOutput
from visnav_msgs_py import builders

__all__ = [
    "DIAG_NAME",
    "OUTPUT_TOPICS",
    "OutputMessage",
    "diagnostic_status",
    "render_epoch",
    "render_epochs",
]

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
        std = [math.sqrt(max(v, 0.0)) for v in est.P_bias.diagonal().tolist()]
        accel = est.accel_bias.tolist()
        gyro = est.gyro_bias.tolist()
        for i, axis in enumerate("xyz"):
            values[f"accel_bias_{axis}"] = float(accel[i])
            values[f"accel_bias_{axis}_std"] = std[i]
        for i, axis in enumerate("xyz"):
            values[f"gyro_bias_{axis}"] = float(gyro[i])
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
    return render_epochs([out], config, [rejected], diagnostics)[0]


_POSE, _TWIST, _ODOM, _POSE_COV, _GLSDC, _DIAG = (
    (rel, msgtype) for rel, msgtype in OUTPUT_TOPICS.items()
)


def render_epochs(
    outs: Sequence[EstimatorOutput],
    config: EstimatorConfig,
    rejected: Sequence[int],
    diagnostics: bool = True,
) -> list[list[OutputMessage]]:
    """:func:`render_epoch` of K epochs: the same messages, with the numbers stacked.

    The filter messages of the epochs with an estimate come from one
    :func:`~visnav_msgs_py.builders.filter_messages_cdr_many` call, the GLSDC poses of
    the converged epochs from one
    :func:`~visnav_msgs_py.builders.pose_with_covariance_cdr_many` call; the diagnostics
    are written per epoch (:func:`~visnav_msgs_py.builders.diagnostic_array_cdr`).

    Args:
        outs: the epochs' estimator outputs, in order; their arrays are read here, so they
            must not have been changed since the estimator returned them.
        config: the estimator parameters (frame ids).
        rejected: inputs rejected so far at each epoch, one count per epoch.
        diagnostics: include each epoch's ``/diagnostics`` message.

    Returns:
        Each epoch's messages in publication order.

    Raises:
        ValueError: ``rejected`` does not have one count per epoch.
        visnav_msgs_py.errors.MessageBuildError: as :func:`render_epoch`, for the first
            unpublishable epoch.
    """
    if len(rejected) != len(outs):
        raise ValueError(f"{len(rejected)} rejected counts for {len(outs)} epochs")
    target, sensor = config.target_frame, config.sensor_frame
    with_estimate = [i for i, out in enumerate(outs) if out.estimate is not None]
    ests = [outs[i].estimate for i in with_estimate]
    filt = dict(
        zip(
            with_estimate,
            builders.filter_messages_cdr_many(
                [e.stamp for e in ests if e is not None],
                target,
                sensor,
                [e.position for e in ests if e is not None],
                [e.sigma for e in ests if e is not None],
                [e.velocity for e in ests if e is not None],
                [e.omega for e in ests if e is not None],
                [e.P for e in ests if e is not None],
            ),
            strict=True,
        )
    )
    converged = [i for i, out in enumerate(outs) if out.glsdc.converged]
    gl = [outs[i].glsdc for i in converged]
    glsdc = dict(
        zip(
            converged,
            builders.pose_with_covariance_cdr_many(
                [outs[i].glsdc_stamp for i in converged],
                target,
                [g.p for g in gl],
                [g.sigma for g in gl],
                [g.P for g in gl],
            ),
            strict=True,
        )
    )
    new = tuple.__new__
    rendered: list[list[OutputMessage]] = []
    for i, out in enumerate(outs):
        msgs: list[OutputMessage] = []
        f = filt.get(i)
        if f is not None:
            msgs += [
                new(OutputMessage, (*_POSE, f.pose)),
                new(OutputMessage, (*_TWIST, f.twist)),
                new(OutputMessage, (*_ODOM, f.odom)),
                new(OutputMessage, (*_POSE_COV, f.pose_cov)),
            ]
        g = glsdc.get(i)
        if g is not None:
            msgs.append(new(OutputMessage, (*_GLSDC, g)))
        if diagnostics:
            status = diagnostic_status(out, rejected[i])
            msgs.append(
                new(OutputMessage, (*_DIAG, builders.diagnostic_array_cdr(out.stamp, [status])))
            )
        rendered.append(msgs)
    return rendered
