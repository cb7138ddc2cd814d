"""Time ordering of live measurements, so a live run sees what an offline run sees.

DDS keeps each topic in order but not ``los`` against ``imu``. The IMU filter must take
every IMU sample up to an epoch's stamp before the epoch itself; offline, the bag's log
time gives that order. :class:`MeasurementSequencer` restores it live:

* IMU samples are released at once (after any held epoch they follow in time).
* An epoch is released at once unless IMU ordering is required and no IMU sample at or
  after its stamp has arrived yet; then it is held until one arrives, or until it has
  waited ``max_wait`` seconds (an IMU dropout must not stall the line of sight).

Releases follow ``(stamp, kind)`` with IMU before LOS at equal stamps — the order in
which the simulator and the recorder write bags.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Generic, TypeVar

__all__ = ["Kind", "MeasurementSequencer", "Released"]

T = TypeVar("T")


class Kind(IntEnum):
    """Measurement kinds, in their order at equal stamps."""

    IMU = 0
    LOS = 1


@dataclass(frozen=True)
class Released(Generic[T]):
    """One measurement released for processing.

    Attributes:
        kind: IMU or LOS.
        stamp: measurement time, s.
        payload: whatever the caller attached (decoded message, raw bytes).
    """

    kind: Kind
    stamp: float
    payload: T


@dataclass
class MeasurementSequencer(Generic[T]):
    """Hold line-of-sight epochs until the IMU has caught up with them.

    Attributes:
        order_imu: hold epochs for the IMU (``ekf_imu`` mode); when false every
            measurement is released as it arrives.
        max_wait: longest an epoch is held, in the caller's clock, s.
    """

    order_imu: bool = True
    max_wait: float = 0.05
    _held: deque[tuple[float, float, T]] = field(default_factory=deque)
    _imu_stamp: float = float("-inf")

    @property
    def held(self) -> int:
        """Number of epochs waiting for the IMU."""
        return len(self._held)

    def push_imu(self, stamp: float, payload: T) -> list[Released[T]]:
        """Take an IMU sample; return what can be processed now, in order."""
        self._imu_stamp = max(self._imu_stamp, stamp)
        out: list[Released[T]] = []
        while self._held and self._held[0][0] < stamp:
            s, _, p = self._held.popleft()
            out.append(Released(Kind.LOS, s, p))
        out.append(Released(Kind.IMU, stamp, payload))
        while self._held and self._held[0][0] <= self._imu_stamp:
            s, _, p = self._held.popleft()
            out.append(Released(Kind.LOS, s, p))
        return out

    def push_los(self, stamp: float, payload: T, now: float) -> list[Released[T]]:
        """Take an epoch received at ``now``; return what can be processed now, in order."""
        if not self.order_imu or (not self._held and stamp <= self._imu_stamp):
            return [*self.flush(now, force=True), Released(Kind.LOS, stamp, payload)]
        self._held.append((stamp, now, payload))
        return self.flush(now)

    def flush(self, now: float, force: bool = False) -> list[Released[T]]:
        """Release epochs held longer than ``max_wait`` (all of them when ``force``)."""
        out: list[Released[T]] = []
        while self._held and (force or now - self._held[0][1] >= self.max_wait):
            s, _, p = self._held.popleft()
            out.append(Released(Kind.LOS, s, p))
        return out
