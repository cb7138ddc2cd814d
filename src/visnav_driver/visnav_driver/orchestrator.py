"""Beacon orchestration: per-beacon power control (seed §2.4.1–2.4.2).

The seed's DSP keeps the peak received signal of every beacon at a fixed fraction of the
amplifier saturation ("about 25 % less than 100 %", i.e. 0.75; ±5 % around it has a
negligible effect on the signal-to-noise ratio) by commanding "a small percentage
increase or decrease (1 % in the current prototype) in each beacon's emitted power 100
times per second". Received energy falls with the square of the distance, so the ≈ 26×
range change of the approach needs a ≈ 700× power change; relative (multiplicative)
steps cover it with a constant relative resolution.

Control law, for each beacon sampled in a cycle (vectorized over the beacons), with the
received level ``e`` (fraction of saturation), set point ``s`` and dead band ``d``:

* saturated sample (the level is unknown, only ``≥ 1``): step down;
* ``e > s (1 + d)``: step down (``P ← P (1 − step)``);
* ``e < s (1 − d)`` and ``P < 1``: step up (``P ← P (1 + step)``);
* otherwise: no command.

One step per beacon per cycle, so the command rate equals the measurement rate. Steps
sent after a sample was taken are not yet visible in it; given the sample times, the
decision uses the level predicted from those pending steps (see :meth:`update`), which
keeps the loop stable when the host reads the line late. The
orchestrator keeps its own model of each beacon's commanded power (clamped to
``[min_power, 1]`` like the sensor, once an absolute level was commanded), so it never
asks for a step the beacon cannot take.
It emits :class:`visnav_msgs_py.serial_protocol.BeaconCommand` records; the driver frames
and sends them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from visnav_msgs_py.serial_protocol import BeaconCommand, BeaconOp

from visnav_driver.errors import OrchestratorError

FloatArray = npt.NDArray[np.float64]

#: Steps remembered per beacon for the pending-step prediction: the prediction covers a
#: level up to 1.01^128 = 3.6 times off the set point (32 covered only 1.37: stale
#: samples 0.57 of saturation asked for more steps than it remembered, and got them).
PENDING_SLOTS = 128


@dataclass(frozen=True)
class OrchestratorSettings:
    """Power-control settings.

    Attributes:
        set_point: Target peak received level, fraction of saturation (0 < s < 1).
        step: Relative power step per command (0.01 = 1 %).
        deadband: Relative half-width of the no-command band around the set point.
        initial_power: Absolute power commanded at start, fraction of the beacon's
            maximum; ``None`` leaves the sensor's powers as they are (the control law
            only uses relative steps, so it needs no absolute power).
        min_power: Smallest power the beacon accepts, fraction of maximum.
    """

    set_point: float = 0.75
    step: float = 0.01
    deadband: float = 0.01
    initial_power: float | None = None
    min_power: float = 1e-4

    def __post_init__(self) -> None:
        if not 0.0 < self.set_point < 1.0:
            raise OrchestratorError(f"set_point must be in (0, 1), got {self.set_point!r}")
        if not 0.0 < self.step < 0.5:
            raise OrchestratorError(f"step must be in (0, 0.5), got {self.step!r}")
        if not 0.0 <= self.deadband < 0.5:
            raise OrchestratorError(f"deadband must be in [0, 0.5), got {self.deadband!r}")
        if not 0.0 < self.min_power <= 1.0:
            raise OrchestratorError(f"min_power must be in (0, 1], got {self.min_power!r}")
        if self.initial_power is not None and not self.min_power <= self.initial_power <= 1.0:
            raise OrchestratorError(
                f"initial_power must be in [min_power, 1], got {self.initial_power!r}"
            )


class BeaconOrchestrator:
    """Hold every beacon's received level near the set point with 1 % power steps.

    Args:
        beacon_ids: The beacons to control (distinct ids, u16).
        settings: Control settings.

    Raises:
        OrchestratorError: Empty, duplicate or out-of-range ids.
    """

    def __init__(
        self, beacon_ids: Sequence[int], settings: OrchestratorSettings | None = None
    ) -> None:
        ids = np.asarray(list(beacon_ids), dtype=np.int64)
        if ids.ndim != 1 or ids.size == 0:
            raise OrchestratorError(f"beacon_ids must be a non-empty list, got {beacon_ids!r}")
        if np.unique(ids).size != ids.size:
            raise OrchestratorError(f"beacon_ids must be distinct, got {beacon_ids!r}")
        if np.any((ids < 0) | (ids > 0xFFFF)):
            raise OrchestratorError(f"beacon ids must be 0..65535, got {beacon_ids!r}")
        self.settings = settings if settings is not None else OrchestratorSettings()
        self._ids = ids
        self._order = np.argsort(ids)
        self._sorted = ids[self._order]
        p0 = self.settings.initial_power
        self._power = np.full(ids.size, np.nan if p0 is None else p0)
        self._level = np.full(ids.size, np.nan)
        self._saturated = np.zeros(ids.size, dtype=np.int64)
        self._samples = np.zeros(ids.size, dtype=np.int64)
        # Ring buffers of the last PENDING_SLOTS steps per beacon: send time, log factor.
        self._sent_t = np.full((ids.size, PENDING_SLOTS), -np.inf)
        self._sent_lf = np.zeros((ids.size, PENDING_SLOTS))
        self._sent_pos = np.zeros(ids.size, dtype=np.intp)
        self._log_up = float(np.log1p(self.settings.step))
        self._log_down = float(np.log1p(-self.settings.step))

    @property
    def beacon_ids(self) -> npt.NDArray[np.int64]:
        """``(N,)`` controlled beacon ids."""
        return self._ids.copy()

    @property
    def power(self) -> FloatArray:
        """``(N,)`` commanded power of each beacon, fraction of maximum (NaN: unknown,
        no absolute level commanded yet)."""
        return self._power.copy()

    @property
    def level(self) -> FloatArray:
        """``(N,)`` last received level of each beacon, fraction of saturation (NaN: none)."""
        return self._level.copy()

    @property
    def saturated_counts(self) -> npt.NDArray[np.int64]:
        """``(N,)`` saturated samples seen per beacon."""
        return self._saturated.copy()

    def start(self) -> list[BeaconCommand]:
        """Commands that switch every beacon on (at the initial power, when set)."""
        on = [BeaconCommand(int(i), int(BeaconOp.ON), 0.0) for i in self._ids]
        p = self.settings.initial_power
        if p is None:
            return on
        return on + [BeaconCommand(int(i), int(BeaconOp.SET_LEVEL), p) for i in self._ids]

    def resume(self) -> list[BeaconCommand]:
        """Commands that switch every beacon on at its current commanded power (after a
        reconnection: the sensor may have been power-cycled)."""
        known = np.isfinite(self._power)
        return [BeaconCommand(int(i), int(BeaconOp.ON), 0.0) for i in self._ids] + [
            BeaconCommand(int(i), int(BeaconOp.SET_LEVEL), float(p))
            for i, p in zip(self._ids[known], self._power[known], strict=True)
        ]

    def stop(self) -> list[BeaconCommand]:
        """Commands that switch every beacon off."""
        return [BeaconCommand(int(i), int(BeaconOp.OFF), 0.0) for i in self._ids]

    def _index(
        self, beacon_ids: npt.ArrayLike
    ) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.bool_]]:
        ids = np.asarray(beacon_ids, dtype=np.int64).reshape(-1)
        pos = np.searchsorted(self._sorted, ids)
        pos_c = np.minimum(pos, self._sorted.size - 1)
        known = self._sorted[pos_c] == ids
        return self._order[pos_c], known

    def update(
        self,
        beacon_ids: npt.ArrayLike,
        energy: npt.ArrayLike,
        saturated: npt.ArrayLike,
        sample_time: npt.ArrayLike | None = None,
        now: float | None = None,
    ) -> list[BeaconCommand]:
        """Control step for the beacons sampled in one cycle.

        With ``sample_time`` and ``now`` the steps already sent but not yet visible in a
        sample (sent after it was taken) are accounted for: the decision uses the
        predicted level ``e · Π(1 ± step)`` of those pending steps, so a host that reads
        the line late (a backlog of cycles) does not pile up steps and overshoot.

        Args:
            beacon_ids: ``(M,)`` sampled beacon ids (unknown ids are ignored).
            energy: ``(M,)`` received peak level, fraction of saturation.
            saturated: ``(M,)`` bool, sample flagged SATURATED.
            sample_time: ``(M,)`` host time each sample was taken, s (the sensor clock
                mapped to the host, :class:`visnav_driver.assembler.SensorClock`).
            now: Host time the returned commands are sent, s.

        Returns:
            The step commands to send (at most one per beacon).

        Raises:
            OrchestratorError: The arrays differ in length.
        """
        e = np.asarray(energy, dtype=np.float64).reshape(-1)
        sat = np.asarray(saturated, dtype=bool).reshape(-1)
        idx, known = self._index(beacon_ids)
        if not idx.shape == e.shape == sat.shape:
            raise OrchestratorError(
                f"beacon_ids, energy and saturated differ in length: "
                f"{idx.shape!r}, {e.shape!r}, {sat.shape!r}"
            )
        valid = known & (sat | np.isfinite(e))
        idx, e, sat = idx[valid], e[valid], sat[valid]
        s = self.settings
        self._samples[idx] += 1
        self._saturated[idx] += sat
        self._level[idx] = np.where(sat, np.maximum(e, 1.0), e)
        predicted = e
        timed = sample_time is not None and now is not None
        if timed:
            te = np.asarray(sample_time, dtype=np.float64).reshape(-1)
            if te.shape != valid.shape:
                raise OrchestratorError(
                    f"sample_time must have shape {valid.shape!r}, got {te.shape!r}"
                )
            # a sample read before the steps went out (taken at or before `now`) is stale
            pending = self._sent_t[idx] >= te[valid][:, None]
            predicted = e * np.exp(np.sum(np.where(pending, self._sent_lf[idx], 0.0), axis=1))
        power = self._power[idx]
        # An unknown (NaN) power never blocks a step: the sensor clamps it.
        down = (sat | (predicted > s.set_point * (1.0 + s.deadband))) & ~(power <= s.min_power)
        up = ~sat & (predicted < s.set_point * (1.0 - s.deadband)) & ~(power >= 1.0)
        if timed and now is not None:
            stepped = down | up
            rows = idx[stepped]
            cols = self._sent_pos[rows]
            self._sent_t[rows, cols] = now
            self._sent_lf[rows, cols] = np.where(down[stepped], self._log_down, self._log_up)
            self._sent_pos[rows] = (cols + 1) % self._sent_t.shape[1]
        self._power[idx] = np.clip(
            np.where(down, power * (1.0 - s.step), np.where(up, power * (1.0 + s.step), power)),
            s.min_power,
            1.0,
        )
        ids = self._ids[idx]
        cmds = [BeaconCommand(int(i), int(BeaconOp.STEP_DOWN), s.step) for i in ids[down]]
        cmds += [BeaconCommand(int(i), int(BeaconOp.STEP_UP), s.step) for i in ids[up]]
        return cmds

    def within(self, tolerance: float = 0.05) -> npt.NDArray[np.bool_]:
        """``(N,)`` True where the last level is within ``±tolerance`` of the set point.

        Args:
            tolerance: Relative tolerance (0.05 = ±5 % of the set point).
        """
        sp = self.settings.set_point
        out: npt.NDArray[np.bool_] = np.abs(self._level - sp) <= tolerance * sp
        return out
