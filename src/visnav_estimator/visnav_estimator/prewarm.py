"""Warm the pose path just before the next epoch: ``estimator_node``'s ``spin:=predict``.

After a process has idled, the same code runs several times slower for its first
pass (caches, TLB and branch predictors refilled by whatever ran meanwhile); at 100 Hz
the node idles about 9 ms between epochs, so every epoch's pose path (decode, filter
step, pose bytes) ran cold: 3-5 times its hot cost. Polling without running that code
does not help; running it does. So the node learns when the next epoch will arrive
(:class:`ArrivalPredictor`) and, shortly before, runs the pose path on the previous
epoch's input through a second, private estimator (:class:`Rehearsal`), then polls for
the epoch over a short bounded window. The live estimator and its outputs are untouched:
the rehearsal's estimator is a separate object fed the same inputs one epoch later, and
whatever it computes is dropped.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import Any

from visnav_msgs_py.cdr import imu_from_cdr

from visnav_estimator.config import EstimatorConfig
from visnav_estimator.estimator import Estimator, RejectedMeasurement, StateEstimate
from visnav_estimator.los_decode import decode_los

__all__ = ["ArrivalPredictor", "Rehearsal"]

#: Intervals the predictor keeps to learn the epoch period.
HISTORY = 16
#: Intervals it needs before it predicts.
MIN_INTERVALS = 8
#: Shortest and longest period it predicts for, s: above 1 kHz-like rates a node is hot
#: anyway (the gap is shorter than a rehearsal), below 2 Hz a rehearsal warms little.
MIN_PERIOD = 0.003
MAX_PERIOD = 0.5
#: A stream is regular when this share of its recent intervals lies within
#: PERIOD_TOLERANCE of their median.
REGULAR_SHARE = 0.75
PERIOD_TOLERANCE = 0.25
#: The latest intervals must each lie within PERIOD_TOLERANCE of the period: a stream
#: that has just changed its rate (or paused) is not predicted from its past.
RECENT = 2
#: Quantile of the recent arrivals (brought to one epoch) taken as the stream's phase.
PHASE_QUANTILE = 0.25
#: Periods after the last arrival beyond which no epoch is predicted (a dropout or the
#: stream's end: the node then blocks until one arrives).
MAX_MISSED = 2


class ArrivalPredictor:
    """When the next epoch of a regular stream will arrive, from its recent arrivals.

    The period is the median of the recent intervals; the phase is a low quantile
    (PHASE_QUANTILE) of the recent arrivals brought forward by whole periods: an epoch
    the process took late (woken late, busy with the one before) arrived no later than
    that, so late takes do not shift the prediction, and a single early one does not
    either.
    """

    def __init__(self) -> None:
        self._arrivals: deque[float] = deque(maxlen=HISTORY + 1)
        self._fit: tuple[float, float] | None = None  # (period, phase) of the arrivals
        self._fitted = True  # whether _fit is up to date

    def observe(self, t: float) -> None:
        """An epoch arrived at ``t`` (monotonic s)."""
        self._arrivals.append(t)
        self._fitted = False

    @property
    def last_arrival(self) -> float | None:
        """The latest arrival (monotonic s), ``None`` before the first."""
        return self._arrivals[-1] if self._arrivals else None

    def clear(self) -> None:
        """Forget the history (the stream is restarting)."""
        self._arrivals.clear()
        self._fit, self._fitted = None, True

    def _refit(self) -> tuple[float, float] | None:
        """(period, phase) of the recent arrivals, once per new arrival."""
        if self._fitted:
            return self._fit
        self._fitted = True
        self._fit = None
        a = self._arrivals
        if len(a) < MIN_INTERVALS + 1:
            return None
        steps = sorted(a[i + 1] - a[i] for i in range(len(a) - 1))
        p = steps[len(steps) // 2]
        if not MIN_PERIOD <= p <= MAX_PERIOD:
            return None
        close = sum(abs(s - p) <= PERIOD_TOLERANCE * p for s in steps)
        if close < REGULAR_SHARE * len(steps):
            return None
        n = len(a)
        if any(abs(a[i] - a[i - 1] - p) > PERIOD_TOLERANCE * p for i in range(n - RECENT, n)):
            return None  # the stream is changing (a new rate, a gap): wait until it settles
        last = a[-1]
        shifted = sorted(t + round((last - t) / p) * p for t in a)
        self._fit = (p, shifted[int(PHASE_QUANTILE * (len(shifted) - 1))])
        return self._fit

    def period(self) -> float | None:
        """The stream's period (s), or ``None`` unless it is regular and in range."""
        fit = self._refit()
        return None if fit is None else fit[0]

    def next_arrival(self, now: float, late: float = 0.0) -> float | None:
        """The predicted arrival (monotonic s) of the first epoch still to come: the
        earliest one after the last arrival that is not more than ``late`` s in the past
        at ``now``. ``None`` when the stream is not regular, or that epoch would be more
        than MAX_MISSED periods after the last arrival (a dropout, the stream's end)."""
        fit = self._refit()
        if fit is None:
            return None
        p, phase = fit
        k = max(1, math.floor((now - late - phase) / p) + 1)
        if k > MAX_MISSED:
            return None
        return phase + k * p


class _StopRehearsalError(Exception):
    """Raised from the rehearsal's ``on_estimate``: the pose path is done, stop there."""


class Rehearsal:
    """The pose path run again on the previous epoch's inputs, in a private estimator.

    :meth:`record` takes each input the live estimator was fed, in its order, and
    :attr:`last_los` / :attr:`last_imu` the latest CDR bytes the node decoded; :meth:`run`
    decodes those bytes again, as the node does, and feeds the recorded inputs to a
    second :class:`Estimator` of the same configuration: each in full, except the last
    epoch, which runs up to its estimate and ``pose_bytes`` of it (where the live pose
    is published) and stops there. That estimator follows the live one's inputs one
    epoch late; it is rebuilt whenever the live one is replaced, reset or reconfigured
    (:meth:`follow`), and after any failure of its own. Nothing it computes leaves this
    object.

    Args:
        pose_bytes: the node's pose message of an estimate, ``(stamp ns, estimate)``.
        max_pending: inputs kept between two runs; beyond it the oldest are dropped and
            the private estimator starts afresh.
    """

    def __init__(self, pose_bytes: Callable[[int, StateEstimate], object],
                 max_pending: int = 64) -> None:
        self._pose_bytes = pose_bytes
        self._max_pending = max_pending
        self._pending: deque[tuple[bool, Any]] = deque()
        self._estimator: Estimator | None = None
        # The live estimator's configuration and reset generation this one follows.
        self._followed: tuple[EstimatorConfig | None, int] = (None, -1)
        self._default_sigma = 0.0
        self._stamp = 0  # the rehearsed epoch's stamp, ns
        #: CDR bytes of the latest line-of-sight set and IMU sample the node decoded.
        self.last_los: bytes | None = None
        self.last_imu: bytes | None = None
        #: Rehearsals run so far.
        self.runs = 0

    def follow(self, live: Estimator, generation: int) -> None:
        """Rebuild the private estimator when ``live`` has another configuration object
        (a rebuild, a mode or gate change) or ``generation`` changed (a reset)."""
        config, (followed, gen) = live.config, self._followed
        if config is not followed or generation != gen:
            self._followed = (config, generation)
            self._estimator = None  # made afresh at the next run
            self._pending.clear()
            self._default_sigma = config.default_sigma

    def drop(self) -> None:
        """Forget the pending inputs and the private estimator (inputs are not being
        recorded: it starts afresh from the next one recorded)."""
        if self._pending or self._estimator is not None:
            self._pending.clear()
            self._estimator = None

    def record(self, is_los: bool, payload: Any) -> None:
        """The live estimator took ``payload``: a LosSet, or an IMU sample
        ``(t_ns, accel, gyro)``."""
        if len(self._pending) >= self._max_pending:
            self._pending.clear()
            self._estimator = None  # it missed inputs: start afresh
        self._pending.append((is_los, payload))

    def run(self) -> None:
        """Feed the pending inputs, the last epoch only up to its pose. Never raises."""
        config = self._followed[0]
        if not self._pending or config is None:
            return
        est = self._estimator
        if est is None:
            est = self._estimator = Estimator(config)
        items = list(self._pending)
        self._pending.clear()
        last = max((i for i, (is_los, _) in enumerate(items) if is_los), default=-1)
        try:
            if self.last_imu is not None and not all(is_los for is_los, _ in items):
                imu_from_cdr(self.last_imu)  # the node's IMU decoding
            for i, (is_los, payload) in enumerate(items):
                try:
                    if not is_los:
                        est.on_imu(*payload)
                    elif i != last:
                        est.on_los(payload)
                    else:
                        los = payload
                        if self.last_los is not None:  # the node's decoding
                            again = decode_los(self.last_los, default_sigma=self._default_sigma)
                            los = again if again.stamp == payload.stamp else payload
                        self._stamp = int(los.stamp)
                        est.on_los(los, self._to_pose)
                except (_StopRehearsalError, RejectedMeasurement):
                    pass  # the pose is made; or an input the live estimator rejects too
        except Exception:  # any other fault of the private copy: start it afresh
            self._estimator = None
        self.runs += 1

    def _to_pose(self, e: StateEstimate) -> None:
        self._pose_bytes(self._stamp, e)
        raise _StopRehearsalError
