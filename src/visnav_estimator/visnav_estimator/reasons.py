"""The one vocabulary of input rejections and time events of the estimator.

Every place that refuses an input or reacts to a time jump names it with a
:class:`Reason`: :class:`visnav_estimator.estimator.RejectedMeasurement` carries one, the
node's log lines start with its value, ``/diagnostics`` counts it under
:attr:`Reason.counter`, and ``visnav-estimate`` prints the same counters. The table
(:func:`reason_table`) says what each means and what the estimator does about it.
"""

from __future__ import annotations

import re
from enum import StrEnum

__all__ = ["Reason", "classify_decode_error", "reason_table"]


class Reason(StrEnum):
    """A rejection reason or a time event; its value is the word logs and counters use."""

    MALFORMED = "malformed"
    TOO_MANY_POINTS = "too_many_points"
    NON_FINITE = "non_finite"
    BAD_VALUE = "bad_value"
    BAD_SHAPE = "bad_shape"
    UNKNOWN_BEACON = "unknown_beacon"
    DUPLICATE_BEACON = "duplicate_beacon"
    STALE_STAMP = "stale_stamp"
    FUTURE_STAMP = "future_stamp"
    TIME_JUMP_BACK = "time_jump_back"
    TIME_JUMP_FORWARD = "time_jump_forward"
    IMU_OUT_OF_RANGE = "imu_out_of_range"
    IMU_SPIKE = "imu_spike"
    IMU_FAULT = "imu_fault"
    NON_FINITE_ESTIMATE = "non_finite_estimate"
    UNPUBLISHABLE = "unpublishable"

    @property
    def counter(self) -> str:
        """The ``/diagnostics`` key (and ``visnav-estimate`` summary key) counting it."""
        return f"rejected_{self.value}" if self in _REJECTIONS else f"events_{self.value}"

    @property
    def meaning(self) -> str:
        """What the reason means."""
        return _TABLE[self][0]

    @property
    def action(self) -> str:
        """What the estimator (node) does about it."""
        return _TABLE[self][1]

    def __str__(self) -> str:
        return self.value


_DROP = "dropped; the estimator state is unchanged"
_TABLE: dict[Reason, tuple[str, str]] = {
    Reason.MALFORMED: (
        "the message does not decode (CDR or PointCloud2 layout, missing x/y/z/beacon_id)",
        _DROP,
    ),
    Reason.TOO_MANY_POINTS: (
        "a los set with more points than max_los_points (read from the CDR header)",
        "dropped before its points are decoded",
    ),
    Reason.NON_FINITE: ("a NaN or infinite value (vector, sigma, t_offset, IMU sample)", _DROP),
    Reason.BAD_VALUE: (
        "a finite but invalid value (sigma <= 0, a line of sight not of unit length)", _DROP
    ),
    Reason.BAD_SHAPE: ("arrays of a set or sample that do not agree in length", _DROP),
    Reason.UNKNOWN_BEACON: ("a beacon id that is not in beacon_ids", _DROP),
    Reason.DUPLICATE_BEACON: ("a set that names one beacon twice", _DROP),
    Reason.STALE_STAMP: (
        "a stamp not later than its stream's last one, by less than time_jump_back",
        _DROP,
    ),
    Reason.FUTURE_STAMP: (
        "a stamp more than max_stamp_jump ahead of the recent inputs (or, under "
        "use_sim_time, max_clock_ahead ahead of the node clock)",
        "dropped and held as a candidate time base; future_confirm consistent inputs "
        "make it the new time base (time_jump_forward)",
    ),
    Reason.TIME_JUMP_BACK: (
        "a stamp older than its stream's last one by more than time_jump_back, or /clock "
        "jumping back under use_sim_time (a bag replayed in a loop, a restarted clock)",
        "the estimator resets and starts a new run at the new stamps (logged once)",
    ),
    Reason.TIME_JUMP_FORWARD: (
        "future_confirm consistent inputs confirmed a candidate time base far ahead",
        "the estimator resets and starts a new run at the new stamps (logged once)",
    ),
    Reason.IMU_OUT_OF_RANGE: (
        "an IMU sample beyond accel_range or gyro_range (non-physical for the IMU)",
        "dropped; the filter bridges it with the last good sample",
    ),
    Reason.IMU_SPIKE: (
        "an IMU sample that jumps from the last good one by more than accel_max_step or "
        "gyro_max_step, not confirmed by the next sample",
        "dropped; the filter bridges it with the last good sample (a confirmed step is "
        "taken)",
    ),
    Reason.IMU_FAULT: (
        "imu_fault_run consecutive IMU samples rejected",
        "ekf_imu drops its filter and publishes GLSDC poses (health degraded) until the "
        "IMU gives good samples for imu_recover_time, then restarts the filter",
    ),
    Reason.NON_FINITE_ESTIMATE: (
        "the filter produced a non-finite estimate", "not published; the estimator resets"
    ),
    Reason.UNPUBLISHABLE: ("an output the message builders refuse", "not published"),
}

#: The reasons that drop an input (counted as ``rejected_*``); the others are events.
_REJECTIONS = frozenset(
    r for r in Reason
    if r not in (Reason.TIME_JUMP_BACK, Reason.TIME_JUMP_FORWARD, Reason.IMU_FAULT)
)


def classify_decode_error(message: str) -> Reason:
    """The reason of a line-of-sight decoder's error message
    (:class:`visnav_msgs_py.errors.LosFormatError`): a non-finite value, a finite but
    invalid one, a repeated beacon, or a malformed message."""
    text = message.lower()
    if re.search(r"not finite|\bnan\b|\binf\b", text):
        return Reason.NON_FINITE
    if "duplicate beacon" in text:
        return Reason.DUPLICATE_BEACON
    if "not a unit vector" in text or "must be non-negative" in text:
        return Reason.BAD_VALUE
    return Reason.MALFORMED


def reason_table() -> list[tuple[str, str, str, str]]:
    """``(reason, meaning, action, counter)`` of every reason, in definition order."""
    return [(r.value, r.meaning, r.action, r.counter) for r in Reason]
