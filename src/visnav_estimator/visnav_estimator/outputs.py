"""The estimator's output messages for one epoch, as CDR bytes (SPEC §2).

:func:`render_epochs` turns :class:`~visnav_estimator.estimator.EstimatorOutput` records
into the messages of every output topic; :func:`render_epoch` is the same for one epoch.
The live node renders each epoch as it comes, ``visnav-estimate`` a block of epochs at a
time; an epoch's bytes do not depend on the block, so both publish exactly the same bytes
for the same epoch. The numbers of the filter messages and of ``glsdc/pose`` (quaternion,
mapped covariances) come from one compiled call per message set
(:mod:`visnav_estimator.render_kernels`), laid out by
:func:`visnav_msgs_py.builders.filter_messages_from_values`; they equal the builders'
numpy arithmetic to rounding (``pose`` and ``twist`` byte for byte). An estimate the
kernels refuse (not finite, a negative variance) goes through the builders, which raise
their error for it.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator, Sequence
from functools import lru_cache
from itertools import chain
from operator import attrgetter
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from visnav_estimator import block_kernels as bk
from visnav_estimator import diagnostics_cdr, render_kernels
from visnav_estimator.config import EstimatorConfig
from visnav_estimator.estimator import (
    COASTING_MESSAGE,
    EstimatorOutput,
    StateEstimate,
    degraded_message,
)
from visnav_estimator.glsdc import GlsdcSettings, too_few_result
from visnav_msgs_py import builders

__all__ = [
    "DIAG_NAME",
    "OUTPUT_TOPICS",
    "OutputMessage",
    "diagnostic_status",
    "render_epoch",
    "render_epochs",
    "render_records",
    "warm_up",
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
    return _status_text(out.health, out.message)


def _status_text(health: str, message: str) -> str:
    """The status message of a health and its detail."""
    return health if not message else f"{health}: {message}"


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


#: The keys of the diagnostics before the bias keys, with their value kinds.
_HEAD_KEYS = (
    "mode", "health", "beacons_seen", "beacons_used", "glsdc_converged", "glsdc_iterations",
    "glsdc_condition_number", "glsdc_J", "glsdc_reason", "nis", "nis_dof",
    "time_since_update", "rejected_inputs",
)
_F, _I, _S = diagnostics_cdr.FLOAT, diagnostics_cdr.INT, diagnostics_cdr.STRING
_HEAD_KINDS = (_S, _S, _I, _I, _S, _I, _F, _F, _S, _F, _I, _F, _I)


@lru_cache(maxsize=64)
def _status_head(level: int, message: str, n_values: int) -> bytes:
    """The bytes of the estimator's DiagnosticArray after ``header.stamp`` up to its values.

    Taken from the builders' serializer: an array of one status without values ends with
    that status's value count (``uint32`` 0), replaced by ``n_values``.
    """
    empty = builders.diagnostic_array_cdr(0, [builders.DiagStatus(DIAG_NAME, level, message)])
    return bytes(empty[12:-4]) + n_values.to_bytes(4, "little")


_FLOAT_FIELDS = attrgetter("glsdc.condition_number", "glsdc.J", "nis", "time_since_update")
_INT_FIELDS = attrgetter("n_beacons", "n_used", "glsdc.iterations", "nis_dof")
_TEXT_FIELDS = attrgetter("mode", "health", "glsdc.converged", "glsdc.reason")


def _has_biases(out: EstimatorOutput) -> bool:
    e = out.estimate
    return e is not None and e.accel_bias is not None and e.gyro_bias is not None


def _float_rows(outs: Sequence[EstimatorOutput], biases: bool) -> npt.NDArray[np.float64]:
    """:func:`_numbers` of each epoch as one ``(K, 4)`` or ``(K, 16)`` array.

    The 1-sigma of a bias is ``sqrt(where(var < 0, 0, var))``, elementwise what
    ``math.sqrt(max(var, 0.0))`` gives (a ``-0.0`` variance stays ``-0.0``, NaN stays NaN).
    """
    head = np.array([_FLOAT_FIELDS(out) for out in outs], dtype=np.float64)
    if not biases:
        return head
    ests = [out.estimate for out in outs]
    if any(e is None or e.P_bias is None for e in ests):
        raise ValueError("an estimate with biases must carry P_bias")
    accel = np.array([e.accel_bias for e in ests if e is not None], dtype=np.float64)
    gyro = np.array([e.gyro_bias for e in ests if e is not None], dtype=np.float64)
    var = np.array([e.P_bias for e in ests if e is not None], dtype=np.float64)
    var = np.diagonal(var, axis1=1, axis2=2)
    rows = np.empty((len(outs), 16), dtype=np.float64)
    rows[:, :4] = head
    _bias_columns(np.concatenate((accel, gyro), axis=1), var, rows)
    return rows


def _bias_columns(
    bias: npt.NDArray[np.float64], var: npt.NDArray[np.float64], rows: npt.NDArray[np.float64]
) -> None:
    """Each bias (K, 6) and its 1-sigma from its variance (K, 6) into ``rows[:, 4:16]``,
    value then 1-sigma (the order of :data:`_BIAS_KEYS`)."""
    rows[:, 4::2] = bias
    rows[:, 5::2] = np.sqrt(np.where(var < 0.0, 0.0, var))


def _diagnostics_cdr(outs: Sequence[EstimatorOutput], rejected: Sequence[int]) -> list[bytes]:
    """The ``/diagnostics`` bytes of each epoch (those of :func:`diagnostic_status` serialized).

    The key/value lists of the epochs are written by one
    :func:`visnav_estimator.diagnostics_cdr.kv_blocks` call per key list (with and without
    the bias keys); the rest of the message (stamp, status name, level, message) is the
    builders' bytes. Epochs whose values are not of the expected types, or with a
    non-finite bias value (which the builders refuse), go through
    :func:`diagnostic_status` and the builders, which raise for them as they always did.
    """
    result: list[bytes | None] = [None] * len(outs)
    biased = [_has_biases(out) for out in outs]
    for biases in (False, True):
        members = [i for i, b in enumerate(biased) if b is biases]
        if not members:
            continue
        sub = [outs[i] for i in members]
        floats = _float_rows(sub, biases)
        ints = [(*_INT_FIELDS(out), rejected[i]) for i, out in zip(members, sub, strict=True)]
        fields = [_TEXT_FIELDS(out) for out in sub]
        texts = [(mode, health, str(converged), reason) for mode, health, converged, reason
                 in fields]
        if not set(map(type, chain.from_iterable(ints))) <= {int} or not set(
            map(type, chain.from_iterable(texts))
        ) <= {str}:
            continue  # left to the builders
        finite = np.isfinite(floats[:, 4:]).all(axis=1)
        if not finite.all():
            keep: list[int] = np.flatnonzero(finite).tolist()
            members, sub = [members[k] for k in keep], [sub[k] for k in keep]
            floats, ints, texts = floats[keep], [ints[k] for k in keep], [texts[k] for k in keep]
        if not members:
            continue
        strings: dict[str, int] = {}
        ids = [[strings.setdefault(t, len(strings)) for t in row] for row in texts]
        keys: tuple[str, ...] = _HEAD_KEYS
        kinds: tuple[int, ...] = _HEAD_KINDS
        if biases:
            keys, kinds = keys + _BIAS_KEYS, kinds + (_F,) * len(_BIAS_KEYS)
        blocks = diagnostics_cdr.kv_blocks(
            diagnostics_cdr.kv_layout(keys, kinds),
            floats,
            np.array(ints, dtype=np.int64),
            np.array(ids, dtype=np.int64),
            [t.encode() for t in strings],
        )
        for i, out, kv in zip(members, sub, blocks, strict=True):
            sec, nanosec = divmod(out.stamp, 1_000_000_000)
            head = _status_head(int(_LEVELS[out.health]), _message(out), len(keys))
            result[i] = _STAMP_HEAD.pack(_CDR_LE, sec, nanosec) + head + kv
    return [
        data if data is not None
        else builders.diagnostic_array_cdr(out.stamp, [diagnostic_status(out, count)])
        for data, out, count in zip(result, outs, rejected, strict=True)
    ]


#: CDR encapsulation (little-endian plain CDR) and ``header.stamp`` (sec, nanosec).
_STAMP_HEAD = struct.Struct("<4siI")
_CDR_LE = b"\x00\x01\x00\x00"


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


_F8 = np.dtype("<f8")


def _filter_messages(
    stamp: int, e: StateEstimate, target: str, sensor: str
) -> builders.FilterMessagesCdr:
    """The filter messages of one estimate, stamped ``stamp`` (the epoch's, ns; values:
    :func:`render_kernels.filter_values`)."""
    values = np.empty(builders.FILTER_VALUES)
    if render_kernels.filter_values(e.position, e.sigma, e.velocity, e.omega, e.P, values):
        return builders.filter_messages_from_values(
            stamp, target, sensor, values.astype(_F8, copy=False).tobytes()
        )
    # Not publishable as it is: the builders say why (or take what their checks allow).
    return builders.filter_messages_cdr(
        stamp, target, sensor, e.position, e.sigma, e.velocity, e.omega, e.P
    )


def _glsdc_pose(out: EstimatorOutput, target: str) -> bytes:
    """The ``glsdc/pose`` bytes of a converged epoch (:func:`render_kernels.pose_values`)."""
    g = out.glsdc
    values = np.empty(builders.POSE_VALUES)
    if render_kernels.pose_values(g.p, g.sigma, g.P, values):
        return builders.pose_values_cdr(
            out.stamp, target, values.astype(_F8, copy=False).tobytes()
        )
    return builders.pose_with_covariance_cdr(out.stamp, target, g.p, g.sigma, g.P)


def render_epochs(
    outs: Sequence[EstimatorOutput],
    config: EstimatorConfig,
    rejected: Sequence[int],
    diagnostics: bool = True,
) -> list[list[OutputMessage]]:
    """:func:`render_epoch` of K epochs: the same messages, epoch by epoch.

    The filter messages of the epochs with an estimate and the GLSDC poses of the
    converged epochs come from :mod:`visnav_estimator.render_kernels`, one call each; the
    diagnostics of all epochs come from one compiled call per key list
    (:func:`visnav_estimator.diagnostics_cdr.kv_blocks`).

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
    ests = [out.estimate for out in outs]
    converged = [out.glsdc.converged for out in outs]
    filt: Iterator[builders.FilterMessagesCdr] = iter(
        [_filter_messages(out.stamp, out.estimate, target, sensor)
         for out in outs if out.estimate is not None]
    )
    glsdc: Iterator[bytes] = iter(
        [_glsdc_pose(out, target) for out, ok in zip(outs, converged, strict=True) if ok]
    )
    diag = iter(_diagnostics_cdr(outs, rejected) if diagnostics else [])
    new = tuple.__new__
    rendered: list[list[OutputMessage]] = []
    for e, ok in zip(ests, converged, strict=True):
        msgs: list[OutputMessage] = []
        if e is not None:
            pose, tw, odom, pose_cov = next(filt)
            msgs += [
                new(OutputMessage, (*_POSE, pose)),
                new(OutputMessage, (*_TWIST, tw)),
                new(OutputMessage, (*_ODOM, odom)),
                new(OutputMessage, (*_POSE_COV, pose_cov)),
            ]
        if ok:
            msgs.append(new(OutputMessage, (*_GLSDC, next(glsdc))))
        if diagnostics:
            msgs.append(new(OutputMessage, (*_DIAG, next(diag))))
        rendered.append(msgs)
    return rendered


_HEALTHS = ("ok", "coasting", "degraded")  # by block_kernels.HEALTH_* code


def render_records(
    records: tuple[npt.NDArray[np.float64], npt.NDArray[np.int64], npt.NDArray[np.int64]],
    mode: str,
    config: EstimatorConfig,
    glsdc_settings: GlsdcSettings,
    rejected: npt.NDArray[np.int64],
    head_room: int,
) -> tuple[bytearray, npt.NDArray[np.int64], npt.NDArray[np.int64]] | None:
    """:func:`render_epochs` of K filter epochs given as the compiled block's records.

    The messages are those :func:`render_epochs` gives for the outputs
    :meth:`~visnav_estimator.estimator.Estimator.process_block` makes of the same
    records, byte for byte, laid out as :meth:`visnav_msgs_py.bag.BagWriter.write_block`
    takes them (one compiled call, :func:`render_kernels.frame_records`).

    Args:
        records: ``(rec_f, rec_i, stamps)`` of
            :class:`~visnav_estimator.estimator.BlockRecords` (``ekf`` or ``ekf_imu``
            mode); every message of a record carries its epoch stamp (ns).
        mode: the records' mode.
        config: the estimator parameters (frame ids).
        glsdc_settings: the estimator's GLSDC settings (the too-few-beacons reason).
        rejected: (K,) inputs rejected before each epoch.
        head_room: free bytes to leave before each message.

    Returns:
        ``(buffer, which, ends)``: the messages, each after ``head_room`` bytes; the index
        in :data:`OUTPUT_TOPICS` of each message's topic; each message's end in
        ``buffer``. ``None`` when an epoch cannot be rendered so (a value that is not
        finite, a stamp beyond ``builtin_interfaces/Time``): :func:`render_epochs` of
        the outputs then renders them, or raises the builders' error.

    Raises:
        ValueError: a mode without filter records, or arrays of the wrong shapes.
        visnav_msgs_py.errors.MessageBuildError: a frame id the builders refuse.
    """
    rec_f, rec_i, rec_ns = records
    count = rec_f.shape[0]
    if mode not in ("ekf", "ekf_imu"):
        raise ValueError(f"render_records renders filter records, not mode {mode!r}")
    if rec_f.shape != (count, bk.R_SIZE) or rec_i.shape != (count, bk.RI_SIZE) or (
        np.shape(rejected) != (count,) or np.shape(rec_ns) != (count,)
    ):
        raise ValueError(
            f"records of shapes {rec_f.shape!r}, {rec_i.shape!r} and {np.shape(rejected)!r} "
            f"rejected counts"
        )
    pose_tail, odom_tail = builders.frame_tails(config.target_frame, config.sensor_frame)
    no_room = np.zeros(0, dtype=np.int64)
    if count == 0:
        return bytearray(), no_room, no_room
    stamps = np.asarray(rec_ns, dtype=np.int64)
    if count and not (int(stamps.min()) >= 0 and int(stamps.max()) < 2**31 * 1_000_000_000):
        return None
    # Every message of an epoch carries the epoch's stamp (SPEC §2).
    t_ns = np.ascontiguousarray(np.broadcast_to(stamps, (3, count)))
    converged = rec_i[:, bk.RI_GLSDC] == bk.GLSDC_CONVERGED
    biases = mode == "ekf_imu"
    floats = np.empty((count, 4 + 12 * biases))
    floats[:, 0] = np.where(converged, rec_f[:, bk.R_COND], math.inf)
    floats[:, 1] = np.where(converged, rec_f[:, bk.R_J], 0.0)
    floats[:, 2] = rec_f[:, bk.R_NIS]
    floats[:, 3] = rec_f[:, bk.R_SINCE]
    keys: tuple[str, ...] = _HEAD_KEYS
    kinds: tuple[int, ...] = _HEAD_KINDS
    if biases:
        keys, kinds = keys + _BIAS_KEYS, kinds + (_F,) * len(_BIAS_KEYS)
        _bias_columns(rec_f[:, bk.R_BIAS:bk.R_BIAS + 6],
                      rec_f[:, bk.R_P_BIAS + 7 * np.arange(6)], floats)
        if not np.isfinite(floats[:, 4:]).all():
            return None
    n = rec_i[:, bk.RI_N]
    used = rec_i[:, bk.RI_USED]
    dof = rec_i[:, bk.RI_DOF]
    health = rec_i[:, bk.RI_HEALTH]
    ints = np.column_stack(
        (n, used, np.where(converged, rec_i[:, bk.RI_ITERATIONS], 0), dof, rejected)
    ).astype(np.int64)
    # strings: mode, the healths, str(converged), "converged", the too-few reasons
    texts = [mode, *_HEALTHS, "True", "False", "converged"]
    too_few = sorted(set(n[~converged].tolist()))
    texts += [too_few_result(k, glsdc_settings, "warm").reason for k in too_few]
    reason = np.full(count, 6, dtype=np.int64)
    if too_few:
        reason[~converged] = 7 + np.searchsorted(np.array(too_few), n[~converged])
    string_ids = np.column_stack(
        (np.zeros(count, dtype=np.int64), 1 + health, np.where(converged, 4, 5), reason)
    ).astype(np.int64)
    raw = [t.encode() for t in texts]
    # status heads: level and message of each health; a degraded epoch's message is its own
    heads = [
        _status_head(int(_LEVELS["ok"]), "ok", len(keys)),
        _status_head(int(_LEVELS["coasting"]), _status_text("coasting", COASTING_MESSAGE),
                     len(keys)),
    ]
    status_id = np.where(health == bk.HEALTH_COASTING, 1, 0).astype(np.int64)
    for e in np.flatnonzero(health == bk.HEALTH_DEGRADED).tolist():
        message = _status_text("degraded", degraded_message(
            int(n[e]), int(used[e]), float(rec_f[e, bk.R_NIS]), int(dof[e])
        ))
        status_id[e] = len(heads)
        heads.append(_status_head(int(_LEVELS["degraded"]), message, len(keys)))
    head_offsets = np.zeros(len(heads) + 1, dtype=np.int64)
    head_offsets[1:] = np.cumsum([len(h) for h in heads])
    kv, kv_bytes = diagnostics_cdr.kv_arrays(
        diagnostics_cdr.kv_layout(keys, kinds), floats, ints, string_ids, raw
    )
    per_epoch = (
        6 * head_room + 5 * 12 + 4 + len(pose_tail) * 3 + len(odom_tail)
        + 8 * (7 + 6 + 85 + 43 + 43) + max(len(h) for h in heads) + kv_bytes
    )
    buffer = bytearray(count * per_epoch)
    which = np.empty(6 * count, dtype=np.int64)
    ends = np.empty(6 * count, dtype=np.int64)
    written = render_kernels.frame_records(
        rec_f, rec_i, t_ns.reshape(3, count),
        (np.frombuffer(pose_tail, dtype=np.uint8), np.frombuffer(odom_tail, dtype=np.uint8)),
        (np.frombuffer(b"".join(heads), dtype=np.uint8), head_offsets, status_id),
        kv, head_room, np.frombuffer(buffer, dtype=np.uint8), which, ends,
    )
    if written < 0:
        return None
    del buffer[int(ends[written - 1]):]
    return buffer, which[:written], ends[:written]


def warm_up() -> None:
    """Compile, or load from the on-disk cache, the kernels rendering uses (diagnostics).

    Otherwise they compile at the first rendered epoch; a node or tool calls this, with
    :func:`visnav_estimator.estimator.warm_up`, before its first epoch.
    """
    from visnav_estimator import reprs

    reprs.warm_up()
    diagnostics_cdr.warm_up()
    render_kernels.warm_up()
    # render_records' kernels, with the argument types of a real block
    rec_f = np.zeros((1, bk.R_SIZE))
    rec_f[0, bk.R_P_OUT:bk.R_P_OUT + 144] = np.eye(12).ravel()
    rec_f[0, bk.R_POSE + 6:bk.R_POSE + 42] = np.eye(6).ravel()
    rec_f[0, bk.R_P_BIAS:bk.R_P_BIAS + 36] = np.eye(6).ravel()
    rec_i = np.zeros((1, bk.RI_SIZE), dtype=np.int64)
    got = render_records((rec_f, rec_i, np.zeros(1, dtype=np.int64)), "ekf_imu",
                         EstimatorConfig(), GlsdcSettings(),
                         np.zeros(1, dtype=np.int64), 1)
    assert got is not None
