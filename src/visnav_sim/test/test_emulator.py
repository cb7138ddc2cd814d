"""Tests of the sensor emulator: pure frame generation and command handling, the closed
power loop over the approach, and the hardware path over pseudo-terminals
(emulator → pyserial → driver_node → los), with a corrupting relay and an unplug/replug.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.context import Context
from rclpy.executors import MultiThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import PointCloud2
from visnav_driver.calibration import LinearCalibration
from visnav_driver.core import DriverCore
from visnav_driver.driver_node import DriverNode
from visnav_driver.orchestrator import OrchestratorSettings
from visnav_estimator.glsdc import solve
from visnav_msgs_py.los import LosSet, los_from_pointcloud
from visnav_msgs_py.ros import measurement_qos, output_qos
from visnav_msgs_py.serial_protocol import (
    BeaconCommand,
    BeaconOp,
    Frame,
    FrameParser,
    Measurement,
    MeasurementFlags,
    Status,
    encode,
)
from visnav_sim.emulator import EmulatedSensor, EmulatorRunner, PtyEndpoint, main
from visnav_sim.errors import SimError, WorldError
from visnav_sim.psd import normalized_from_terminals
from visnav_sim.scenario import load_scenario
from visnav_sim.world import World

DATA = Path(__file__).resolve().parents[1] / "visnav_sim" / "data"


@pytest.fixture(scope="module")
def world() -> World:
    return World(load_scenario("approach"), seed=3)


def _ideal_psd_scenario(tmp_path: Path) -> Path:
    """The approach with a distortion-free PSD, so the linear calibration is exact."""
    doc = yaml.safe_load((DATA / "approach.yaml").read_text())
    doc["psd"].update(
        {"offset": [0.0, 0.0], "fisheye": 0.0, "radial": [0.0, 0.0], "gain": [1.0, 1.0],
         "cross_coupling": [0.0, 0.0], "ripples": []}
    )  # fmt: skip
    path = tmp_path / "approach_ideal_psd.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _measurements(frames: list[Frame]) -> list[Measurement]:
    return [f.payload for f in frames if isinstance(f.payload, Measurement)]


# --------------------------------------------------------------------------- pure


def test_cycle_frames_carry_the_world_voltages(world: World) -> None:
    sensor = EmulatedSensor(world, start_epoch=100)
    frames = FrameParser().feed(sensor.next_cycle())
    ms = _measurements(frames)
    ep = world.run_epoch(100, world.batch.power[100])
    assert [m.beacon_id for m in ms] == list(ep.los.beacon_ids)
    V = np.array([[m.v_left, m.v_right, m.v_up, m.v_down] for m in ms])
    vy, vz = normalized_from_terminals(V)
    np.testing.assert_allclose(vy, ep.los.v_y, atol=1e-6)
    np.testing.assert_allclose(vz, ep.los.v_z, atol=1e-6)
    np.testing.assert_allclose([m.energy for m in ms], ep.los.intensity, rtol=1e-6)
    assert [m.t_us for m in ms] == [round((1.0 + o) * 1e6) for o in ep.los.t_offset]
    assert all(m.cycle == 100 for m in ms)
    flags = [m.flags for m in ms]
    assert flags[-1] == int(MeasurementFlags.END_OF_CYCLE) and not any(flags[:-1])
    assert [f.seq for f in frames] == list(range(len(frames)))
    assert isinstance(frames[-1].payload, Status)  # epoch 100 opens a sensor second


def test_commands_are_obeyed_from_the_next_cycle(world: World) -> None:
    sensor = EmulatedSensor(world, start_epoch=200, initial_power=0.01)
    cmds = (
        encode(BeaconCommand(1, BeaconOp.STEP_DOWN, 0.01), 0)
        + encode(BeaconCommand(2, BeaconOp.SET_LEVEL, 0.02), 1)
        + encode(BeaconCommand(3, BeaconOp.OFF, 0.0), 2)
        + encode(BeaconCommand(99, BeaconOp.ON, 0.0), 3)  # no such beacon: rejected
        + b"\xa5\x5a\x01\x10\x08\x00\x04\x00garbage!"  # a corrupted frame: rejected
        + encode(BeaconCommand(4, BeaconOp.STEP_UP, 0.01), 5)
    )
    applied = sensor.feed_commands(cmds)
    assert [c.beacon_id for c in applied] == [1, 2, 3, 4]
    assert sensor.cmd_errors == 2
    np.testing.assert_allclose(sensor.power[:4], [0.0099, 0.02, 0.01, 0.0101])
    ms = _measurements(FrameParser().feed(sensor.next_cycle()))
    assert 3 not in [m.beacon_id for m in ms]
    ep = world.run_epoch(200, np.where(sensor.on, sensor.power, 0.0))
    by_id = {m.beacon_id: m.energy for m in ms}
    assert by_id[2] == pytest.approx(float(ep.level[1]), rel=1e-6)
    sensor.feed_commands(encode(BeaconCommand(1, BeaconOp.SET_LEVEL, 5.0), 6))
    assert sensor.cmd_errors == 3  # out-of-range level refused
    sensor.feed_commands(encode(BeaconCommand(1, BeaconOp.STEP_DOWN, 0.5), 7) * 30)
    assert sensor.power[0] == pytest.approx(world.scenario.energy.min_power)  # clamped


def test_saturated_beacons_are_flagged(world: World) -> None:
    k = world.n_epochs - 1  # docked: full power saturates every beacon in view
    sensor = EmulatedSensor(world, start_epoch=k, initial_power=1.0)
    ms = _measurements(FrameParser().feed(sensor.next_cycle()))
    assert ms and all(m.flags & MeasurementFlags.SATURATED for m in ms)
    assert all(m.energy == 1.0 for m in ms)
    assert sensor.done
    with pytest.raises(WorldError, match="none is left"):
        sensor.next_cycle()


def test_bad_arguments(world: World, tmp_path: Path) -> None:
    with pytest.raises(WorldError, match="-1"):
        EmulatedSensor(world, start_epoch=-1)
    with pytest.raises(WorldError, match=r"2\.0"):
        EmulatedSensor(world, initial_power=2.0)
    with pytest.raises(SimError, match="rate_factor"):
        EmulatorRunner(EmulatedSensor(world), PtyEndpoint(tmp_path / "x"), rate_factor=0.0)
    with pytest.raises(SimError, match="symlink"):
        PtyEndpoint(tmp_path / "no" / "dir" / "link").open()


def test_closed_loop_holds_level_over_the_approach(world: World) -> None:
    # Driver core + emulated sensor, no port: the full 66 m → 2.5 m approach at CPU speed,
    # starting 40 % below the ideal powers.
    sensor = EmulatedSensor(world, 0, initial_power=world.batch.power[0] * 0.6)
    core = DriverCore(LinearCalibration(0.01, 0.01 / 0.7), world.scenario.beacon_ids.tolist(),
                      OrchestratorSettings(set_point=0.75))  # fmt: skip
    parser = FrameParser()
    levels: list[tuple[float, int, float, bool]] = []
    while not sensor.done:
        k = sensor.k
        data = sensor.next_cycle()
        out = core.feed(data, host_time=k / 100.0)
        sensor.feed_commands(out.commands)
        for m in _measurements(parser.feed(data)):
            sat = bool(m.flags & MeasurementFlags.SATURATED)
            levels.append((k / 100.0, m.beacon_id, m.energy, sat))
    t, bid, e, sat = (np.array(x) for x in zip(*levels, strict=True))
    gain = world.batch.gain
    assert gain[0].max() / gain[-1].max() < 1 / 600  # ≈ 700× change in received energy
    # Settling: 5 s from the start, and 0.25 s after a beacon reappears from a gap (the
    # scenario's dropout windows hide beacons for 1 s: no feedback while hidden).
    since = np.full(t.size, np.inf)
    for b in np.unique(bid):
        i = np.flatnonzero(bid == b)
        gap = np.diff(t[i], prepend=-np.inf) > 0.015
        start = np.maximum.accumulate(np.where(gap, t[i], -np.inf))
        since[i] = t[i] - start
    settled = (t > 5.0) & (since > 0.25)
    assert np.count_nonzero(settled) > 0.85 * t.size  # the first 5 s are 8 % of the run
    assert not sat[settled].any()
    assert np.all(np.abs(e[settled] - 0.75) <= 0.05 * 0.75)
    assert core.counters.saturated_dropped == int(sat.sum())


# --------------------------------------------------------------------------- over a pty


class Listener:
    """Collects los sets and the driver's link diagnostics; waits on conditions.

    It listens in the driver's own namespace and keeps only the diagnostics naming the
    test's port, so another test session on the same ROS domain cannot interfere.
    """

    def __init__(self, ctx: Context, namespace: str, port: str) -> None:
        self.port = port
        self.node = Node("emulator_test_listener", namespace=namespace, context=ctx)
        self.cond = threading.Condition()
        self.los: list[LosSet] = []
        self.link: dict[str, str] = {}
        # A deep reader queue: a driver working off a backlog publishes in bursts.
        qos = measurement_qos()
        qos.depth = 10000
        self.node.create_subscription(PointCloud2, "los", self._on_los, qos)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, output_qos())

    def _on_los(self, msg: PointCloud2) -> None:
        with self.cond:
            self.los.append(los_from_pointcloud(msg))
            self.cond.notify_all()

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for s in msg.status:
            values = {kv.key: kv.value for kv in s.values}
            if s.name == "driver_node: link" and values.get("port") == self.port:
                with self.cond:
                    self.link = values
                    self.cond.notify_all()

    def wait(self, pred: Callable[[], bool], timeout: float = 15.0) -> bool:
        with self.cond:
            return self.cond.wait_for(pred, timeout)


_RIG_IDS = itertools.count()


class Rig:
    """rclpy context, driver node, listener and an executor thread."""

    def __init__(self, port: Path, **params: Any) -> None:
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        values: dict[str, Any] = {
            "port": str(port),
            "diagnostics_period": 0.1,
            "stamp_source": "sensor",
            "reconnect_max_delay": 0.2,
        }
        values.update(params)
        namespace = f"/emulator_test_{os.getpid()}_{next(_RIG_IDS)}"
        self.driver = DriverNode(
            context=self.ctx,
            namespace=namespace,
            parameter_overrides=[Parameter(k, value=v) for k, v in values.items()],
        )
        self.listener = Listener(self.ctx, namespace, str(port))
        self.executor = MultiThreadedExecutor(num_threads=2, context=self.ctx)
        self.executor.add_node(self.driver)
        self.executor.add_node(self.listener.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def start(self) -> None:
        assert self.driver.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert self.driver.trigger_activate() == TransitionCallbackReturn.SUCCESS

    def close(self) -> None:
        self.driver.close()
        self.executor.shutdown()
        self.thread.join(5)
        self.driver.destroy_node()
        self.listener.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


@pytest.fixture
def rig_factory() -> Iterator[Callable[..., Rig]]:
    rigs: list[Rig] = []

    def make(port: Path, **params: Any) -> Rig:
        rigs.append(Rig(port, **params))
        return rigs[-1]

    yield make
    for r in rigs:
        r.close()


def _start(runner: EmulatorRunner) -> threading.Thread:
    th = threading.Thread(target=runner.run, daemon=True)
    th.start()
    return th


# The emulator holds its first cycle until the driver's start commands arrive, as a sensor
# powered with its host would. Otherwise its transmit queue holds up to 2 s of cycles when
# the driver opens the port, and those stale levels, at twice real time, have sent the
# power loop into saturation past the 1 s settling window (see README, power control).
def test_end_to_end_estimates_agree_with_direct_los(tmp_path: Path) -> None:
    # Emulator and driver each run as their own process, as on the robot: the emulator
    # 45 s into the approach at twice real time, beacons 20 % below the ideal power.
    path = _ideal_psd_scenario(tmp_path)
    scenario = load_scenario(path)
    world = World(scenario, seed=11)
    k0 = 4500
    p0 = float(world.batch.power[k0].mean()) * 0.8
    link = tmp_path / "sensor"
    ns = f"/emulator_e2e_{os.getpid()}"
    emu = subprocess.Popen(
        [sys.executable, "-m", "visnav_sim.emulator", "--scenario", str(path), "--seed", "11",
         "--rate-factor", "2", "--link", str(link), "--start-time", "45",
         "--initial-power", repr(p0), "--wait-for-host"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    drv: subprocess.Popen[str] | None = None
    ctx = Context()
    rclpy.init(context=ctx)
    listener = Listener(ctx, ns, str(link))
    executor = MultiThreadedExecutor(num_threads=2, context=ctx)
    executor.add_node(listener.node)
    spin = threading.Thread(target=executor.spin, daemon=True)
    spin.start()
    try:
        assert emu.stdout is not None and emu.stdout.readline().startswith(str(link))
        drv = subprocess.Popen(
            [sys.executable, "-m", "visnav_driver.driver_node", "--ros-args",
             "-r", f"__ns:={ns}", "-p", f"port:={link}", "-p", "stamp_source:=sensor",
             "-p", "diagnostics_period:=0.2"],
            stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert listener.wait(lambda: len(listener.los) >= 300, 30.0)
        link_diag = dict(listener.link)
    finally:
        for proc in (drv, emu):
            if proc is not None:
                proc.terminate()
                proc.communicate(timeout=10)
        executor.shutdown()
        spin.join(5)
        listener.node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    assert drv is not None and drv.returncode == 0
    assert link_diag["frames_missed"] == "0" or link_diag["sequence_gaps"] == "1"
    positions = {int(i): p for i, p in zip(scenario.beacon_ids, scenario.beacon_positions,
                                            strict=True)}  # fmt: skip
    z_p: list[np.ndarray] = []
    z_s: list[np.ndarray] = []
    levels: list[np.ndarray] = []
    k_first = listener.los[0].stamp // 10_000_000  # integer ns, 100 Hz epochs
    for los in listener.los:
        k = los.stamp // 10_000_000
        if k < k_first + 100:  # 1 s for the power loop to settle from its start
            continue
        levels.append(los.intensity)
        direct = world.epoch(k).los
        truth = world.truth(k)
        x0 = (truth.p[0], truth.sigma[0])
        hw = solve(los.vectors, los.sigma, np.array([positions[int(i)] for i in los.beacon_ids]),
                   x0=x0)  # fmt: skip
        ref = solve(direct.vectors, direct.sigma,
                    np.array([positions[int(i)] for i in direct.beacon_ids]), x0=x0)  # fmt: skip
        assert hw.converged and ref.converged, repr((k, los.beacon_ids, los.intensity))
        s = np.sqrt(np.diag(hw.P) + np.diag(ref.P))
        d = np.concatenate((hw.p - ref.p, hw.sigma - ref.sigma)) / s
        z_p.append(d[:3])
        z_s.append(d[3:])
    zp, zs = np.array(z_p), np.array(z_s)
    assert zp.shape[0] >= 150
    # the two paths' difference, in units of their combined 1-sigma: typically within 1σ
    assert np.median(np.abs(zp)) < 1.0 and np.median(np.abs(zs)) < 1.0
    assert np.all(np.abs(zp.mean(axis=0)) < 0.35) and np.all(np.abs(zs.mean(axis=0)) < 0.35)
    lv = np.concatenate(levels)
    assert np.all(np.abs(lv - 0.75) <= 0.05 * 0.75)  # the power loop over the real line


class Relay:
    """A man in the middle between two ptys: flips bytes, injects garbage, truncates.

    Measurement frames are re-encoded from the parsed stream (the encoding is exact), so
    the relay knows every frame it forwards intact. Damage starts after ``clean_head``
    frames and stops when :meth:`finish` is called (the tail stays intact), so the first
    and last frames seen by the driver are intact and every loss is visible to it.
    """

    def __init__(self, upstream: Path, downstream: PtyEndpoint, seed: int) -> None:
        self.up = os.open(os.readlink(upstream), os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        self.down = downstream
        self.rng = np.random.default_rng(seed)
        self.parser = FrameParser()
        self.check = FrameParser()  # an independent parse of what the driver is sent
        self.sent_intact: set[tuple[int, int]] = set()
        self.n_intact = 0
        self.n_damaged = 0
        self.n_bursts = 0
        self.n_frames = 0
        self.damage = True
        self.clean_head = 100
        self.cmds = bytearray()
        self.error: Exception | None = None
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _forward_commands(self) -> None:
        self.cmds += self.down.read()
        if self.cmds:
            with contextlib.suppress(BlockingIOError):
                del self.cmds[: os.write(self.up, self.cmds)]

    def _damage(self, raw: bytes) -> bytes:
        buf = np.frombuffer(raw, dtype=np.uint8).copy()
        flips = self.rng.random(buf.size) < 0.01
        buf[flips] ^= self.rng.integers(1, 256, size=int(flips.sum())).astype(np.uint8)
        out = buf.tobytes()
        if self.rng.random() < 0.02:
            cut = int(self.rng.integers(1, len(out)))
            if cut == len(out) - 1 and out[-1] == 0xA5:
                # the next frame's first sync byte would complete this frame on the wire
                # (docs/serial_protocol.md §5): the damage would move to the next frame
                cut -= 1
            out = out[:cut]
        return out

    def _run(self) -> None:
        try:
            self._loop()
        except Exception as err:  # surfaced by the test through self.error
            self.error = err
            raise

    def wait_frames(self, n: int, timeout: float) -> bool:
        """Wait until ``n`` frames went through (or the relay failed)."""
        deadline = time.monotonic() + timeout
        while self.n_frames < n and self.error is None and time.monotonic() < deadline:
            self.stop.wait(0.005)
        return self.n_frames >= n

    def _loop(self) -> None:
        # One non-blocking event loop: commands up, frames down, never waiting on a write.
        while not self.stop.is_set():
            self._forward_commands()
            data = b""
            if self.down.pending < 16384:
                with contextlib.suppress(BlockingIOError):
                    data = os.read(self.up, 65536)
            if data:
                out = self._relay(data)
                self.check.feed(out)
                self.down.write(out)
            if not self.down.flush() and not data:
                time.sleep(0.001)

    def _relay(self, data: bytes) -> bytes:
        out = bytearray()
        for frame in self.parser.feed(data):
            raw = encode(frame.payload, frame.seq)
            self.n_frames += 1
            m = frame.payload
            if self.damage and self.n_frames > self.clean_head and isinstance(m, Measurement):
                if self.rng.random() < 0.02:
                    n = int(self.rng.integers(5, 60))
                    out += self.rng.integers(0, 256, n, dtype=np.uint8).tobytes()
                    self.n_bursts += 1
                bad = self._damage(raw)
                if bad != raw:
                    out += bad
                    self.n_damaged += 1
                    continue
            out += raw
            self.n_intact += 1
            if isinstance(m, Measurement):
                self.sent_intact.add((m.t_us, m.beacon_id))
        return bytes(out)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)
        os.close(self.up)


# Three real-time threads (emulator, relay, driver reader) and the executor share one
# interpreter: on a loaded 2-core machine the relay sometimes falls behind and the
# emulator's pty buffer overflows before 1500 frames, which fails the wait below rather
# than the accounting this test is about. One rerun is allowed for that; a failure of the
# frame accounting itself fails every run.
@pytest.mark.flaky(reruns=1)
def test_corrupting_relay_loses_only_damaged_frames(
    tmp_path: Path, rig_factory: Callable[..., Rig], world: World
) -> None:
    sensor = EmulatedSensor(world, 3000)
    upstream = PtyEndpoint(tmp_path / "sensor_up")
    upstream.open()
    downstream = PtyEndpoint(tmp_path / "sensor_down", max_pending=1 << 24)
    downstream.open()
    relay = Relay(upstream.link, downstream, seed=7)
    runner = EmulatorRunner(sensor, upstream, rate_factor=1.0)
    rig = rig_factory(downstream.link)
    rig.start()
    th = _start(runner)
    try:
        # ≈ 1.8 s of 800 frames/s with damage, then an intact tail
        assert relay.wait_frames(1500, 20.0), repr((relay.error, relay.n_frames, rig.listener.link))
        relay.damage = False
        assert relay.wait_frames(1700, 20.0), repr((relay.error, relay.n_frames))
        runner.stop.set()
        th.join(5)

        def drained() -> bool:  # the relay forwards what is left, the driver takes it all
            return rig.listener.link.get("frames") == str(relay.n_intact)

        assert rig.listener.wait(drained, 15.0), repr(
            (rig.listener.link, relay.n_intact, relay.n_damaged, relay.check.stats)
        )
        core = rig.driver.core
        assert core is not None and core.connected  # the node never lost the link or crashed
        link = dict(rig.listener.link)
        published = core.counters.los_published
        received = rig.listener.wait(lambda: len(rig.listener.los) >= published, 20.0)
        assert received, repr((published, len(rig.listener.los)))
        los_sets = list(rig.listener.los)
    finally:
        runner.stop.set()
        relay.close()
        upstream.close()
        downstream.close()
    assert relay.n_damaged > 250 and relay.n_bursts > 10
    assert downstream.bytes_dropped == 0 and upstream.bytes_dropped == 0
    assert relay.check.stats.frames == relay.n_intact  # no damaged frame passes a CRC
    assert int(link["frames_missed"]) == relay.n_damaged  # counted exactly
    assert int(link["crc_errors"]) > 0 and int(link["bytes_discarded"]) > 0
    delivered = {
        (los.stamp // 1000 + round(off * 1e6), int(b))
        for los in los_sets
        for off, b in zip(los.t_offset, los.beacon_ids, strict=True)
    }
    missing = sorted(relay.sent_intact - delivered)[:5]
    extra = sorted(delivered - relay.sent_intact)[:5]
    assert delivered == relay.sent_intact, (
        missing,
        extra,
        published,
        len(los_sets),
    )  # every intact frame, only those
    assert link["outages"] == "0"


# Timing-sensitive like the relay test above (real-time threads sharing one interpreter):
# one rerun is allowed for a slow scheduling window; a reconnection failure fails both.
@pytest.mark.flaky(reruns=1)
def test_unplug_replug_reconnects_within_2_s(
    tmp_path: Path, rig_factory: Callable[..., Rig], world: World
) -> None:
    sensor = EmulatedSensor(world, 1000)
    endpoint = PtyEndpoint(tmp_path / "sensor")
    endpoint.open()
    runner = EmulatorRunner(sensor, endpoint, rate_factor=1.0)
    rig = rig_factory(endpoint.link)
    rig.start()
    th = _start(runner)
    li = rig.listener
    try:
        assert li.wait(lambda: len(li.los) >= 20)
        runner.unplug()
        assert li.wait(lambda: li.link.get("state") == "disconnected")
        time.sleep(0.5)  # the device stays away for a while (no event to wait for)
        t_replug = sensor.k / sensor.epoch_rate  # sensor time, s: los after it are new
        runner.replug()
        replugged = time.monotonic()
        assert li.wait(lambda: any(s.stamp >= t_replug for s in li.los[-10:]), 5.0)
        first_after = time.monotonic() - replugged
        # ≥ 0.5 s of 8 beacons at 100 Hz were lost: the gap shows in the diagnostics
        assert li.wait(lambda: int(li.link.get("frames_missed", "0")) >= 8 * 40), repr(li.link)
        link = dict(li.link)
    finally:
        runner.stop.set()
        th.join(5)
        endpoint.close()
    assert first_after < 2.0
    assert link["outages"] == "1" and link["state"] == "connected" and link["connects"] == "2"
    assert float(link["last_outage_s"]) >= 0.5
    assert link["sequence_gaps"] == "1"


def test_executable_prints_device_and_streams(tmp_path: Path) -> None:
    link = tmp_path / "sensor"
    proc = subprocess.Popen(
        [sys.executable, "-m", "visnav_sim.emulator", "--scenario", "hold", "--link", str(link),
         "--rate-factor", "1", "--seed", "2"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline().strip()
        assert line == f"{link} -> {os.readlink(link)}" and os.readlink(link).startswith("/dev/")
        fd = os.open(link, os.O_RDONLY | os.O_NOCTTY)
        parser = FrameParser()
        frames: list[Frame] = []
        deadline = time.monotonic() + 10.0
        while len(_measurements(frames)) < 40 and time.monotonic() < deadline:
            frames += parser.feed(os.read(fd, 4096))
        os.close(fd)
        assert len(_measurements(frames)) >= 40
        proc.send_signal(signal.SIGUSR1)  # unplug: the device and its link disappear
        assert proc.stdout.readline().strip() == "sensor_emulator: unplugged"
        assert not link.exists()
        proc.send_signal(signal.SIGUSR1)  # replug at the same path
        line = proc.stdout.readline().strip()
        assert line == f"sensor_emulator: replugged {os.readlink(link)}"
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0 and "cycles sent" in out
    assert not link.exists()
    assert main(["--scenario", "no-such-scenario", "--link", str(link)]) == 2


def test_wait_for_host_holds_the_first_cycle_until_a_command(
    world: World, tmp_path: Path
) -> None:
    import serial

    sensor = EmulatedSensor(world, start_epoch=0)
    endpoint = PtyEndpoint(str(tmp_path / "sensor"))
    runner = EmulatorRunner(sensor, endpoint, rate_factor=10.0)
    endpoint.open()
    thread = threading.Thread(target=runner.run, kwargs={"wait_for_host": True}, daemon=True)
    thread.start()
    try:
        with serial.Serial(str(tmp_path / "sensor"), timeout=0.3) as port:
            assert port.read(64) == b""  # silent while the host has said nothing
            assert runner.cycles_sent == 0
            port.write(encode(BeaconCommand(1, BeaconOp.SET_LEVEL, 0.5), 0))
            deadline = time.monotonic() + 5.0
            got = b""
            while len(got) < 64 and time.monotonic() < deadline:
                got += port.read(64)
            assert FrameParser().feed(got), "cycles flow after the first command"
            assert sensor.power[0] == pytest.approx(0.5)
    finally:
        runner.stop.set()
        thread.join(timeout=5.0)
        endpoint.close()
