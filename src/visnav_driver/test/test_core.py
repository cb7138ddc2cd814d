"""Tests of the driver's processing core: bytes → los sets, commands, counters, diagnostics."""

from __future__ import annotations

import numpy as np
import pytest
from visnav_driver.calibration import LinearCalibration
from visnav_driver.core import DriverCore
from visnav_driver.errors import AssemblyError
from visnav_driver.orchestrator import OrchestratorSettings
from visnav_msgs_py.serial_protocol import (
    BeaconCommand,
    BeaconOp,
    FrameParser,
    Measurement,
    MeasurementFlags,
    Solution,
    Status,
    encode,
)

EOC = int(MeasurementFlags.END_OF_CYCLE)


def _cycle(k: int, seq: int, ids: tuple[int, ...] = (1, 2), energy: float = 0.75) -> bytes:
    out = b""
    for j, b in enumerate(ids):
        flags = EOC if j == len(ids) - 1 else 0
        m = Measurement(5_000_000 + 10_000 * k + 1000 * j, b, k, j, flags, 1.0, 1.0, 1.0, 1.0,
                        energy)  # fmt: skip
        out += encode(m, (seq + j) % 65536)
    return out


def _core(**kw: object) -> DriverCore:
    return DriverCore(LinearCalibration(0.01, 0.01 / 0.7), [1, 2], **kw)  # type: ignore[arg-type]


WALL = 1_800_000_000 * 10**9  # a wall-clock ROS time, ns (2027)


@pytest.mark.parametrize("base", [0, WALL])
def test_host_and_sensor_stamps(base: int) -> None:
    host = _core()
    host.link_up(base + 100_000_000_000)
    out = host.feed(_cycle(0, 0), base + 100_004_000_000)
    (los,) = out.los
    # the clock offset is host − sensor of the cycle's last sample: 100.004 − 5.001 s
    assert los.stamp == base + 100_004_000_000 - 5_001_000_000 + 5_000_000_000
    assert isinstance(los.stamp, int)
    np.testing.assert_allclose(los.vectors, [[1.0, 0.0, 0.0]] * 2)
    sensor = _core(stamp_source="sensor")
    (los,) = sensor.feed(_cycle(0, 0), base + 100_004_000_000).los
    assert los.stamp == 5_000_000_000
    with pytest.raises(AssemblyError, match="gps"):
        _core(stamp_source="gps")


def test_host_time_in_seconds_is_rounded_to_the_nanosecond() -> None:
    core = _core()
    core.link_up(host_time=100.0)
    (los,) = core.feed(_cycle(0, 0), host_time=100.004).los
    assert los.stamp == 100_004_000_000 - 5_001_000_000 + 5_000_000_000
    with pytest.raises(AssemblyError, match="exactly one"):
        core.feed(_cycle(1, 2), 100_014_000_000, host_time=100.014)
    with pytest.raises(AssemblyError, match="exactly one"):
        core.feed(_cycle(1, 2))
    with pytest.raises(AssemblyError, match="integer of nanoseconds"):
        core.feed(_cycle(1, 2), 100.014)  # type: ignore[arg-type]


def test_commands_framed_with_own_sequence() -> None:
    core = _core(orchestrator=OrchestratorSettings(initial_power=0.5))
    start = FrameParser().feed(core.start_commands())
    assert [f.seq for f in start] == [0, 1, 2, 3]
    assert [f.payload for f in start] == [
        BeaconCommand(1, BeaconOp.ON, 0.0), BeaconCommand(2, BeaconOp.ON, 0.0),
        BeaconCommand(1, BeaconOp.SET_LEVEL, 0.5), BeaconCommand(2, BeaconOp.SET_LEVEL, 0.5),
    ]  # fmt: skip
    out = core.feed(_cycle(0, 0, energy=0.5), 10 * 10**9)
    steps = FrameParser().feed(out.commands)
    assert [f.seq for f in steps] == [4, 5]
    assert sorted((f.payload.beacon_id, f.payload.op) for f in steps) == [  # type: ignore[union-attr]
        (1, BeaconOp.STEP_UP),
        (2, BeaconOp.STEP_UP),
    ]
    assert core.counters.commands_sent == 6
    assert _core().start_commands() == b""  # no power control: no commands


def test_outage_counters_and_diagnostics() -> None:
    core = _core(orchestrator=OrchestratorSettings())
    core.link_up(1_000_000_000)
    core.feed(_cycle(0, 0) + encode(Status(1, 100, 2, 0, 0.0, 3), 2)
              + encode(Solution(0.0, 0.0, 1.0, 0.0, 0.0, 0.0), 3), 1_010_000_000)  # fmt: skip
    core.feed(_cycle(1, 4)[:50], 1_020_000_000)  # a cycle cut by the outage
    sets = core.link_down(1_500_000_000, "unplugged")
    assert len(sets) == 1 and list(sets[0].beacon_ids) == [1]
    diag = {s.name: s for s in core.diagnostics("drv", "/dev/x", (10.0, 420.0))}
    link = diag["drv: link"]
    assert link.level == 2 and link.values["state"] == "disconnected"
    assert link.values["outages"] == 1 and link.values["last_link_error"] == "unplugged"
    assert link.values["status_frames"] == 1 and link.values["solution_frames"] == 1
    assert link.values["sensor_cmd_errors"] == 3
    core.link_up(2_250_000_000)
    core.feed(_cycle(9, 200), 2_300_000_000)
    diag = {s.name: s for s in core.diagnostics("drv", "/dev/x", (10.0, 420.0))}
    link = diag["drv: link"]
    assert link.values["state"] == "connected" and link.values["connects"] == 2
    assert link.values["last_outage_s"] == pytest.approx(0.75)
    assert link.values["frames_missed"] == 195  # seq 5 (cut) .. 199 never arrived whole
    assert link.level == 1  # connected, but losses were seen
    meas = diag["drv: measurements"].values
    assert meas["cycles"] == 3 and meas["cycles_incomplete"] == 1 and meas["los_published"] == 3
    beacons = diag["drv: beacons"].values
    assert beacons["beacon_1_level"] == pytest.approx(0.75) and beacons["beacon_1_in_band"]


#: The backlog test's levels and commands, per time base (the same at both, below).
runs: dict[int, tuple[np.ndarray, list[tuple[float, int, float]]]] = {}


@pytest.mark.parametrize("base", [0, WALL])
def test_power_loop_through_the_backlog_of_a_port_opened_late(base: int) -> None:
    # The sensor has streamed for 0.6 s when the driver opens the port: the first reads
    # hand over 60 stale cycles at once, and the clock map learnt from them takes those
    # samples for fresh ones. Steps still pending must not be sent again: the two beacons
    # (at 0.45 and 0.95 of saturation) reach the ±5 % band without overshoot, soon after
    # the backlog is read.
    gain = np.array([0.45, 0.95])
    offset = 100.0  # host − sensor, s
    applied: list[tuple[float, int, float]] = []  # sensor time, beacon index, factor
    core = _core(orchestrator=OrchestratorSettings())
    core.link_up(base + round((offset + 0.6) * 1e9))

    def cycle(k: int) -> tuple[bytes, np.ndarray]:
        t = 0.01 * k
        power = np.ones(2)
        for at, i, factor in applied:
            if at <= t:
                power[i] *= factor
        level = gain * power
        out = b""
        for j in range(2):
            m = Measurement(10_000 * k + 1000 * j, j + 1, k, j, EOC if j == 1 else 0,
                            1.0, 1.0, 1.0, 1.0, float(level[j]))  # fmt: skip
            out += encode(m, (2 * k + j) % 65536)
        return out, level

    def send(commands: bytes, host: float) -> None:
        for f in FrameParser().feed(commands):
            cmd = f.payload
            assert isinstance(cmd, BeaconCommand)
            factor = 1.0 + cmd.value if cmd.op == BeaconOp.STEP_UP else 1.0 - cmd.value
            applied.append((host - offset + 0.001, cmd.beacon_id - 1, factor))

    levels = []
    for r in range(3):  # the backlog, 20 cycles per read
        data = b"".join(cycle(k)[0] for k in range(20 * r, 20 * r + 20))
        host = offset + 0.6 + 0.001 * r
        send(core.feed(data, base + round(host * 1e9)).commands, host)
    for k in range(60, 120):  # then one fresh cycle per read, 2 ms after it was taken
        data, level = cycle(k)
        levels.append(level)
        host = offset + 0.01 * k + 0.002
        send(core.feed(data, base + round(host * 1e9)).commands, host)
    lv = np.array(levels)
    runs[base] = (lv, list(applied))
    assert lv.max() <= 0.95 and lv.min() >= 0.45  # no overshoot: never past the set point
    assert np.all(np.abs(lv[5:] - 0.75) <= 0.05 * 0.75)  # settled 50 ms after the backlog


def test_power_loop_is_the_same_at_wall_clock_times() -> None:
    if len(runs) < 2:  # run on its own: fill in the two runs
        for base in (0, WALL):
            test_power_loop_through_the_backlog_of_a_port_opened_late(base)
    (lv0, cmd0), (lv1, cmd1) = runs[0], runs[WALL]
    np.testing.assert_array_equal(lv0, lv1)
    assert cmd0 == cmd1
