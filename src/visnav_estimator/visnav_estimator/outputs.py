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
from visnav_estimator.reprs import float_reprs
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


#: The bias keys of the ``ekf_imu`` diagnostics, in order (values from :func:`_numbers`).
_BIAS_KEYS = tuple(
    f"{sensor}_bias_{axis}{std}"
    for sensor in ("accel", "gyro")
    for axis in "xyz"
    for std in ("", "_std")
)


def _numbers(out: EstimatorOutput) -> tuple[list[float], list[float]]:
    """The float values of an epoch's diagnostics, in key order.

    Returns:
        ``[glsdc_condition_number, glsdc_J, nis, time_since_update]`` and the twelve
        bias values and 1-sigma of :data:`_BIAS_KEYS` (empty without biases).
    """
    g = out.glsdc
    head = [float(g.condition_number), float(g.J), float(out.nis), float(out.time_since_update)]
    est = out.estimate
    if est is None or est.accel_bias is None or est.gyro_bias is None:
        return head, []
    if est.P_bias is None:
        raise ValueError("an estimate with biases must carry P_bias")
    std = [math.sqrt(max(v, 0.0)) for v in est.P_bias.diagonal().tolist()]
    bias = [*est.accel_bias.tolist(), *est.gyro_bias.tolist()]
    return head, [float(x) for i in range(6) for x in (bias[i], std[i])]


def _message(out: EstimatorOutput) -> str:
    return out.health if not out.message else f"{out.health}: {out.message}"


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
    (cond, cost, nis, since), bias = _numbers(out)
    values: dict[str, str | int | float | bool] = {
        "mode": out.mode,
        "health": out.health,
        "beacons_seen": out.n_beacons,
        "beacons_used": out.n_used,
        "glsdc_converged": g.converged,
        "glsdc_iterations": g.iterations,
        "glsdc_condition_number": _finite(cond),
        "glsdc_J": _finite(cost),
        "glsdc_reason": g.reason,
        "nis": _finite(nis),
        "nis_dof": out.nis_dof,
        "time_since_update": _finite(since),
        "rejected_inputs": rejected,
    }
    values.update(zip(_BIAS_KEYS, bias, strict=False))
    return builders.DiagStatus(
        name=DIAG_NAME, level=int(_LEVELS[out.health]), message=_message(out), values=values
    )


def _text_statuses(
    outs: Sequence[EstimatorOutput], rejected: Sequence[int]
) -> list[builders.DiagStatus]:
    """:func:`diagnostic_status` of each epoch with every value already as its text.

    The text is what :func:`visnav_msgs_py.builders.diagnostic_array` writes: ``str`` of
    the strings, ints and bools, ``repr`` of the floats, all the floats of the epochs
    formatted by one :func:`visnav_estimator.reprs.float_reprs` call. An epoch with a
    non-finite bias value (which the builders refuse) keeps its numbers, so the builders
    raise as for :func:`diagnostic_status`.
    """
    numbers = [_numbers(out) for out in outs]
    texts = iter(float_reprs([x for head, bias in numbers for x in (*head, *bias)]))
    statuses = []
    for out, count, (_, bias) in zip(outs, rejected, numbers, strict=True):
        g = out.glsdc
        cond, cost, nis, since = next(texts), next(texts), next(texts), next(texts)
        bias_texts = [next(texts) for _ in bias]
        if any(t in _NON_FINITE for t in bias_texts):
            statuses.append(diagnostic_status(out, count))
            continue
        values: dict[str, str | int | float | bool] = {
            "mode": str(out.mode),
            "health": str(out.health),
            "beacons_seen": str(out.n_beacons),
            "beacons_used": str(out.n_used),
            "glsdc_converged": str(g.converged),
            "glsdc_iterations": str(g.iterations),
            "glsdc_condition_number": cond,
            "glsdc_J": cost,
            "glsdc_reason": str(g.reason),
            "nis": nis,
            "nis_dof": str(out.nis_dof),
            "time_since_update": since,
            "rejected_inputs": str(count),
        }
        values.update(zip(_BIAS_KEYS, bias_texts, strict=False))
        statuses.append(
            builders.DiagStatus(DIAG_NAME, int(_LEVELS[out.health]), _message(out), "", values)
        )
    return statuses


_NON_FINITE = frozenset(("inf", "-inf", "nan"))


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
    are written per epoch (:func:`~visnav_msgs_py.builders.diagnostic_array_cdr`), their
    floats formatted together (:func:`visnav_estimator.reprs.float_reprs`).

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
    statuses = _text_statuses(outs, rejected) if diagnostics else []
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
            array = builders.diagnostic_array_cdr(out.stamp, [statuses[i]])
            msgs.append(new(OutputMessage, (*_DIAG, array)))
        rendered.append(msgs)
    return rendered
