"""Per-stage timing of ``estimator_node``, for finding where its latency goes.

Off unless the environment variable :data:`PROFILE_ENV` names a file: then the node wraps
its callbacks (nothing is added to them otherwise) and, at shutdown, writes one line per
stage to the end of it with the count, p50, p90, p99 and max of its duration in µs, plus the
garbage collector's pauses by generation and how the line-of-sight callbacks queued
(the gap before a callback that starts within 50 µs of the previous one's end is none:
it was waiting in the executor's queue), and the longest stages above 2 ms with their
start time (s since the node was made).

Stages: ``los`` (the whole callback), ``los_to_pose`` (callback start to the ``pose``
publish, when the pose goes out in that callback; the summary counts the poses each
callback published: in ``ekf_imu`` an epoch waiting for its IMU goes out in ``imu``),
``imu``, ``flush`` (the sync timer), ``diagnostics`` (1 Hz), ``beacons`` (5 s), ``gc<N>``
(one collection of generation N, from :data:`gc.callbacks`); under ``spin:=predict``
``rehearse`` (the pose path rehearsed before an epoch), ``poll`` (the polling after it,
with the epoch's callback when it came) and ``wake_to_arrival`` (from the planned
wake-up to the epoch's arrival, when the poll caught it), with how each wake-up ended
(:meth:`StageProfile.count_poll`).
"""

from __future__ import annotations

import gc
import os
import time
from collections.abc import Callable
from functools import wraps
from typing import Any

import numpy as np

__all__ = ["PROFILE_ENV", "StageProfile", "from_environment"]

#: Environment variable: the file the node writes its stage timing to at shutdown.
PROFILE_ENV = "VISNAV_NODE_PROFILE"

#: A callback that starts this soon after the previous one ended was queued, ns.
QUEUED_GAP_NS = 50_000

#: Stages longer than this are listed one by one with their time, ns.
SLOW_NS = 2_000_000

#: Longest list of slow stages written.
MAX_SLOW = 20


class StageProfile:
    """Durations (ns) of named stages, and the GC's pauses while it is installed."""

    def __init__(self, path: str) -> None:
        self.path = path
        self.samples: dict[str, list[int]] = {}
        self.queued = 0
        self.los_calls = 0
        self._last_end = 0
        self._gc_start = 0
        self._los_start = 0
        self._clock = time.perf_counter_ns
        self._t0 = self._clock()
        self.slow: list[tuple[int, str, int]] = []  # (start ns since creation, stage, ns)
        self.current = ""  # the callback running now
        self.poses_in: dict[str, int] = {}  # callback -> poses published inside it
        self.polls: dict[str, int] = {}  # spin:=predict: how each poll ended
        gc.callbacks.append(self._on_gc)

    def _on_gc(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            self._gc_start = self._clock()
        else:
            self._record(f"gc{info['generation']}", self._gc_start, self._clock())

    def _record(self, name: str, start: int, end: int) -> None:
        self.samples.setdefault(name, []).append(end - start)
        if end - start > SLOW_NS:
            self.slow.append((start - self._t0, name, end - start))

    def wrap(self, name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        """``fn`` with each call's duration recorded as stage ``name``."""
        clock = self._clock
        record = self._record
        is_los = name == "los"

        @wraps(fn)
        def timed(*args: Any) -> Any:
            t0 = clock()
            if is_los:
                self._los_start = t0
                self.los_calls += 1
                self.queued += t0 - self._last_end < QUEUED_GAP_NS
            outer, self.current = self.current, name
            try:
                return fn(*args)
            finally:
                self.current = outer
                t1 = clock()
                record(name, t0, t1)
                self._last_end = t1

        return timed

    def record(self, name: str, start: int, end: int) -> None:
        """Record one duration of stage ``name`` from ``start`` to ``end``
        (:func:`time.perf_counter_ns`)."""
        self._record(name, start, end)

    def count_poll(self, outcome: str) -> None:
        """``spin:=predict``: one epoch's wake-up ended with ``outcome`` (``caught``: the
        epoch came while polling after the rehearsal; ``early``: it came before the
        rehearsal; ``missed``: not within the window; ``skipped``: the node was still busy
        well into the lead, so it did not rehearse)."""
        self.polls[outcome] = self.polls.get(outcome, 0) + 1

    def mark_pose(self) -> None:
        """The ``pose`` of the current line-of-sight callback is published now."""
        self.poses_in[self.current] = self.poses_in.get(self.current, 0) + 1
        if self.current == "los":
            self._record("los_to_pose", self._los_start, self._clock())

    def write(self, title: str) -> None:
        """Append the summary under ``title`` to :attr:`path` (and stop timing the GC)."""
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)
        lines = [f"== {title} (pid {os.getpid()})",
                 f"{'stage':>12} {'count':>7} {'p50':>8} {'p90':>8} {'p99':>8} {'max':>9}"
                 f" {'total ms':>9}  (µs)"]
        for name, values in sorted(self.samples.items()):
            if not values:
                continue
            a = np.asarray(values, dtype=np.float64) * 1e-3
            p50, p90, p99 = np.percentile(a, (50, 90, 99))
            lines.append(f"{name:>12} {a.size:>7} {p50:>8.1f} {p90:>8.1f} {p99:>8.1f} "
                         f"{a.max():>9.1f} {a.sum() * 1e-3:>9.1f}")
        lines.append(f"los callbacks {self.los_calls}, queued behind the previous "
                     f"{self.queued}; gc thresholds {gc.get_threshold()}, frozen "
                     f"{gc.get_freeze_count()}; poses published in callbacks {self.poses_in}")
        if self.polls:
            lines.append(f"spin:=predict polls {self.polls}")
        longest = sorted(self.slow, key=lambda x: -x[2])[:MAX_SLOW]
        lines += [f"slow: {name} at {at * 1e-9:.3f} s took {ns * 1e-3:.0f} µs"
                  for at, name, ns in sorted(longest)]
        with open(self.path, "a", encoding="utf-8") as f:
            f.write("\n".join(lines) + "\n")


def from_environment() -> StageProfile | None:
    """A profile writing to ``$VISNAV_NODE_PROFILE``, or ``None`` when it is unset."""
    path = os.environ.get(PROFILE_ENV, "")
    return StageProfile(path) if path else None
