"""The driver's processing core: serial bytes in, ``los`` sets and beacon commands out.

Pure (no rclpy, no port): :class:`DriverCore` owns the frame parser
(:class:`visnav_msgs_py.serial_protocol.FrameParser`), the cycle assembler, the sensor
clock map, the calibration and the beacon orchestrator, and keeps every counter the
``/diagnostics`` status reports. ``driver_node`` feeds it the bytes its reader thread
reads and publishes what it returns; the benchmark drives it directly.

Per closed beacon cycle:

1. the orchestrator sees every sample (saturated ones included) and returns its 1 %
   power steps, framed as BEACON_COMMAND frames to write back to the sensor;
2. :func:`visnav_driver.assembler.cycle_to_los` computes the calibrated set, dropping
   (and counting) saturated samples, so none reaches the estimator;
3. a non-empty set is returned for publication, stamped with the host time of the
   cycle's first sample (:class:`visnav_driver.assembler.SensorClock`).

Host times are integers of nanoseconds of ROS time (``Time.nanoseconds``), and a set's
stamp is derived from them in integers, so a wall-clock stamp (about 1.8e9 s) is exact.
The orchestrator's timing arithmetic uses float seconds relative to the first host time
the core saw, where a double resolves far below a microsecond.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from visnav_msgs_py.builders import DiagLevel, DiagStatus
from visnav_msgs_py.los import LosSet
from visnav_msgs_py.serial_protocol import (
    SEQ_MODULO,
    BeaconCommand,
    FrameParser,
    Measurement,
    MeasurementNormalized,
    Solution,
    Status,
    encode,
)

from visnav_driver.assembler import (
    Cycle,
    CycleAssembler,
    LineOfSightModel,
    SensorClock,
    cycle_to_los,
)
from visnav_driver.errors import AssemblyError
from visnav_driver.orchestrator import BeaconOrchestrator, OrchestratorSettings

STAMP_SOURCES = ("host", "sensor")


@dataclass
class DriverCounters:
    """Counters beyond the parser's (all since construction)."""

    cycles: int = 0
    cycles_incomplete: int = 0
    los_published: int = 0
    los_empty: int = 0
    samples: int = 0
    saturated_dropped: int = 0
    unknown_beacon: int = 0
    invalid: int = 0
    out_of_domain: int = 0
    processing_errors: int = 0
    solution_frames: int = 0
    status_frames: int = 0
    commands_sent: int = 0
    command_write_timeouts: int = 0
    connects: int = 0
    outages: int = 0
    outage_seconds: float = 0.0
    last_outage_seconds: float = 0.0
    last_status: Status | None = None
    last_solution: Solution | None = None
    link_errors: list[str] = field(default_factory=list)


class CoreOutput:
    """What one :meth:`DriverCore.feed` returns: sets to publish and bytes to send."""

    __slots__ = ("commands", "los")

    def __init__(self, los: list[LosSet], commands: bytes) -> None:
        self.los = los
        self.commands = commands


class DriverCore:
    """Bytes → frames → cycles → calibrated ``los`` sets (and power commands).

    Args:
        calibration: Voltage → LOS model.
        beacon_ids: Configured beacons (the orchestrator controls them; samples of other
            ids are dropped and counted).
        orchestrator: Power-control settings; ``None`` disables power control.
        frame_id: ``los`` header frame id (the sensor frame).
        stamp_source: ``"host"``: stamps are host (ROS) times through the sensor-clock
            map; ``"sensor"``: stamps are the sensor clock itself, s (replays, emulators
            that run on scenario time).
    """

    def __init__(
        self,
        calibration: LineOfSightModel,
        beacon_ids: Sequence[int],
        orchestrator: OrchestratorSettings | None = None,
        frame_id: str = "visnav_sensor",
        stamp_source: str = "host",
    ) -> None:
        if stamp_source not in STAMP_SOURCES:
            raise AssemblyError(
                f"stamp_source must be one of {STAMP_SOURCES}, got {stamp_source!r}"
            )
        self.stamp_source = stamp_source
        self.calibration = calibration
        self.beacon_ids = np.asarray(list(beacon_ids), dtype=np.int64)
        self.frame_id = frame_id
        self.parser = FrameParser()
        self.assembler = CycleAssembler()
        self.clock = SensorClock()
        self.orchestrator = (
            BeaconOrchestrator(list(beacon_ids), orchestrator) if orchestrator is not None else None
        )
        self.counters = DriverCounters()
        self._cmd_seq = 0
        self.connected = False
        self._down_since: int | None = None
        self._t_ref: int | None = None  # first host time seen, ns: the orchestrator's zero

    # ----------------------------------------------------------------- commands

    def encode_commands(self, commands: Sequence[BeaconCommand]) -> bytes:
        """Frame beacon commands with the driver's own sequence counter."""
        out = bytearray()
        for cmd in commands:
            out += encode(cmd, self._cmd_seq)
            self._cmd_seq = (self._cmd_seq + 1) % SEQ_MODULO
        self.counters.commands_sent += len(commands)
        return bytes(out)

    def start_commands(self) -> bytes:
        """Frames that switch the configured beacons on at the initial power (empty
        without power control)."""
        if self.orchestrator is None:
            return b""
        return self.encode_commands(self.orchestrator.start())

    def resume_commands(self) -> bytes:
        """Frames that switch the beacons on at their current powers (after a reconnection)."""
        if self.orchestrator is None:
            return b""
        return self.encode_commands(self.orchestrator.resume())

    # ----------------------------------------------------------------- link events

    def _host(self, host_ns: int | None, host_time: float | None) -> int:
        """Host time as integer ns from either argument (exactly one given)."""
        if (host_ns is None) == (host_time is None):
            raise AssemblyError("give exactly one of host_ns (int ns) and host_time (s)")
        if host_ns is None:
            assert host_time is not None
            value = round(float(host_time) * 1e9)
        elif isinstance(host_ns, bool) or not isinstance(host_ns, int | np.integer):
            raise AssemblyError(f"host_ns must be an integer of nanoseconds, got {host_ns!r}")
        else:
            value = int(host_ns)
        if self._t_ref is None:
            self._t_ref = value
        return value

    def _rel(self, t_ns: int) -> float:
        """Seconds since the core's reference time (the first host time it saw)."""
        assert self._t_ref is not None
        return (t_ns - self._t_ref) * 1e-9

    def _rel_array(self, t_ns: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
        """:meth:`_rel` of an integer array (exact differences, then seconds)."""
        assert self._t_ref is not None
        out: npt.NDArray[np.float64] = (t_ns - self._t_ref).astype(np.float64) * 1e-9
        return out

    def link_up(self, host_ns: int | None = None, *, host_time: float | None = None) -> None:
        """The port was (re)opened at host time ``host_ns`` (integer ns of ROS time).

        ``host_time`` (float seconds) is accepted instead, rounded to the nanosecond.
        """
        now = self._host(host_ns, host_time)
        self.counters.connects += 1
        if self._down_since is not None:
            gap = max(now - self._down_since, 0) * 1e-9
            self.counters.last_outage_seconds = gap
            self.counters.outage_seconds += gap
            self._down_since = None
        self.connected = True
        self.clock.reset()

    def link_down(
        self, host_ns: int | None = None, reason: str = "", *, host_time: float | None = None
    ) -> list[LosSet]:
        """The port was lost at ``host_ns`` (integer ns); returns the set of the open cycle."""
        now = self._host(host_ns, host_time)
        out: list[LosSet] = []
        if self.connected:
            self.counters.outages += 1
            self._down_since = now
            self.counters.link_errors = [*self.counters.link_errors[-4:], reason]
        self.connected = False
        self.parser.flush()
        cycle = self.assembler.flush()
        if cycle is not None:
            out += self._process(cycle)[0]
        self.assembler.reset()
        return out

    # ----------------------------------------------------------------- data

    def feed(
        self, data: bytes, host_ns: int | None = None, *, host_time: float | None = None
    ) -> CoreOutput:
        """Process bytes that arrived at host time ``host_ns`` (integer ns of ROS time).

        ``host_time`` (float seconds) is accepted instead, rounded to the nanosecond.

        Raises:
            AssemblyError: neither or both of ``host_ns`` and ``host_time`` given, or
                ``host_ns`` is not an integer.
        """
        now = self._host(host_ns, host_time)
        los: list[LosSet] = []
        commands: list[BeaconCommand] = []
        push = self.assembler.push
        cycles: list[Cycle] = []
        for frame in self.parser.feed(data):
            payload = frame.payload
            if isinstance(payload, Measurement | MeasurementNormalized):
                self.counters.samples += 1
                cycles += push(payload)
            elif isinstance(payload, Status):
                self.counters.status_frames += 1
                self.counters.last_status = payload
            elif isinstance(payload, Solution):
                self.counters.solution_frames += 1
                self.counters.last_solution = payload
        # Every cycle of the read bounds the clock offset before any is mapped: in a backlog
        # (a port opened while the sensor streams, a host that fell behind), the newest
        # cycle shows that the older ones were taken earlier than their own arrival says,
        # so the orchestrator sees its steps of the read's first cycles as still pending
        # in the later ones, and host stamps are as early as the data allows.
        for cycle in cycles:
            self.clock.observe(int(cycle.t_us[-1]), now)
        for cycle in cycles:
            sets, cmds = self._process(cycle, now)
            los += sets
            commands += cmds
        return CoreOutput(los, self.encode_commands(commands) if commands else b"")

    def _process(
        self, cycle: Cycle, host_ns: int | None = None
    ) -> tuple[list[LosSet], list[BeaconCommand]]:
        c = self.counters
        c.cycles += 1
        c.cycles_incomplete += 0 if cycle.complete else 1
        cmds: list[BeaconCommand] = []
        if self.orchestrator is not None:
            offset = self.clock.offset
            if offset is not None and host_ns is not None:
                taken = self._rel_array(cycle.t_us.astype(np.int64) * 1000 + offset)
                cmds = self.orchestrator.update(
                    cycle.beacon_ids, cycle.energy, cycle.saturated, taken, self._rel(host_ns)
                )
            else:
                cmds = self.orchestrator.update(cycle.beacon_ids, cycle.energy, cycle.saturated)
        t0 = int(cycle.t_us[0])
        if self.stamp_source == "host" and self.clock.offset is not None:
            stamp = self.clock.to_host(t0)
        else:
            stamp = t0 * 1000
        res = cycle_to_los(cycle, self.calibration, stamp, self.frame_id, self.beacon_ids)
        c.saturated_dropped += res.saturated
        c.unknown_beacon += res.unknown_beacon
        c.invalid += res.invalid
        c.out_of_domain += res.out_of_domain
        if res.los.beacon_ids.shape[0] == 0:
            c.los_empty += 1
            return [], cmds
        c.los_published += 1
        return [res.los], cmds

    # ----------------------------------------------------------------- diagnostics

    def diagnostics(
        self, name: str, port: str, rates: tuple[float, float], hardware_id: str = ""
    ) -> list[DiagStatus]:
        """The driver's ``/diagnostics`` statuses.

        Args:
            name: Node name, prefix of the status names.
            port: Port path, reported as a value.
            rates: ``(frames_per_s, bytes_per_s)`` over the last reporting period.
            hardware_id: Reported hardware id (the device path).

        Returns:
            Three statuses: link (state, rates, every parser error count, outages),
            measurements (cycles, dropped samples by reason) and beacons (per-beacon
            received level, commanded power, saturated count).
        """
        s = self.parser.stats
        c = self.counters
        errors = s.crc_errors + s.bad_lengths + s.unknown_types + s.bad_versions
        if not self.connected:
            level, msg = DiagLevel.ERROR, "disconnected"
        elif errors or s.frames_missed:
            level, msg = DiagLevel.WARN, "connected, link errors seen"
        else:
            level, msg = DiagLevel.OK, "connected"
        link = DiagStatus(
            name=f"{name}: link",
            level=int(level),
            message=msg,
            hardware_id=hardware_id,
            values={
                "port": port,
                "state": "connected" if self.connected else "disconnected",
                "frames_per_s": float(rates[0]),
                "bytes_per_s": float(rates[1]),
                "frames": s.frames,
                "bytes_in": s.bytes_in,
                "bytes_discarded": s.bytes_discarded,
                "crc_errors": s.crc_errors,
                "bad_lengths": s.bad_lengths,
                "unknown_types": s.unknown_types,
                "bad_versions": s.bad_versions,
                "sequence_gaps": s.sequence_gaps,
                "frames_missed": s.frames_missed,
                "connects": c.connects,
                "outages": c.outages,
                "outage_s": float(c.outage_seconds),
                "last_outage_s": float(c.last_outage_seconds),
                "last_link_error": c.link_errors[-1] if c.link_errors else "",
                "status_frames": c.status_frames,
                "solution_frames": c.solution_frames,
                "commands_sent": c.commands_sent,
                "command_write_timeouts": c.command_write_timeouts,
                "sensor_cmd_errors": c.last_status.cmd_errors if c.last_status else 0,
            },
        )
        meas = DiagStatus(
            name=f"{name}: measurements",
            level=int(DiagLevel.OK),
            message=f"{c.los_published} los sets",
            hardware_id=hardware_id,
            values={
                "cycles": c.cycles,
                "cycles_incomplete": c.cycles_incomplete,
                "los_published": c.los_published,
                "los_empty": c.los_empty,
                "samples": c.samples,
                "saturated_dropped": c.saturated_dropped,
                "unknown_beacon": c.unknown_beacon,
                "invalid": c.invalid,
                "out_of_domain": c.out_of_domain,
                "processing_errors": c.processing_errors,
            },
        )
        out = [link, meas]
        orch = self.orchestrator
        if orch is not None:
            values: dict[str, str | int | float | bool] = {
                "set_point": orch.settings.set_point,
            }
            within = orch.within(0.05)
            for bid, lvl, pwr, sat, ok in zip(
                orch.beacon_ids, orch.level, orch.power, orch.saturated_counts, within, strict=True
            ):
                values[f"beacon_{bid}_level"] = float(lvl) if np.isfinite(lvl) else "none"
                if np.isfinite(pwr):
                    values[f"beacon_{bid}_power"] = float(pwr)
                values[f"beacon_{bid}_saturated"] = int(sat)
                values[f"beacon_{bid}_in_band"] = bool(ok)
            n_seen = int(np.count_nonzero(np.isfinite(orch.level)))
            n_ok = int(np.count_nonzero(within))
            out.append(
                DiagStatus(
                    name=f"{name}: beacons",
                    level=int(DiagLevel.OK if n_ok == n_seen else DiagLevel.WARN),
                    message=f"{n_ok}/{orch.beacon_ids.size} beacons within ±5 % of the set point",
                    hardware_id=hardware_id,
                    values=values,
                )
            )
        return out
