"""The VisNav sensor emulator: the simulated world spoken over a pseudo-terminal.

``sensor_emulator`` (executable) opens a pseudo-terminal, points a stable symlink (default
``/tmp/visnav_sensor``) at its slave device, prints the device path, and streams the
serial protocol of ``docs/serial_protocol.md`` as the real sensor would, one beacon cycle
per scenario epoch, paced at ``rate_factor`` × real time:

- per beacon sample: a MEASUREMENT frame with the four PSD terminal voltages
  (:func:`visnav_sim.psd.terminal_voltages` of the world's true, noisy normalized
  voltages and the received level of :mod:`visnav_sim.energy`), the received level, the
  SATURATED / AMBIENT_HIGH flags, END_OF_CYCLE on the cycle's last sample; a beacon is
  sampled when it is switched on, in the field of view, allowed by the dropout windows,
  and either received above the detection threshold or saturating the amplifier;
- a STATUS frame once per sensor second.

It reads BEACON_COMMAND frames from the line and obeys them from the next cycle on:
SET_LEVEL, STEP_UP / STEP_DOWN (relative), ON / OFF, the power clamped to
``[min_power, 1]`` like the firmware; rejected command frames are counted in STATUS.
At start every beacon is on at the world's ideal power for the first epoch (as if the
sensor had been tracking already), unless ``initial_power`` is given.

Unplug / replug: :meth:`PtyEndpoint.close` removes the symlink and closes the
pseudo-terminal (the host sees the device vanish); :meth:`PtyEndpoint.open` creates a new
one at the same symlink path. The sensor keeps running meanwhile, so the frames of the
outage are lost and show as a sequence gap. The executable toggles this on ``SIGUSR1``.

The emulator uses the protocol only through its documented byte format
(:mod:`visnav_msgs_py.serial_protocol`); it never imports the driver.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import os
import signal
import sys
import threading
import time
import tty
from collections.abc import Sequence
from pathlib import Path
from types import FrameType

import numpy as np
import numpy.typing as npt
from visnav_msgs_py.serial_protocol import (
    SEQ_MODULO,
    TIMESTAMP_MODULO,
    BeaconCommand,
    BeaconOp,
    FrameParser,
    Measurement,
    MeasurementFlags,
    Status,
    StatusFlags,
    encode,
)

from visnav_sim.errors import SimError, WorldError
from visnav_sim.psd import terminal_voltages
from visnav_sim.scenario import load_scenario
from visnav_sim.world import World

FloatArray = npt.NDArray[np.float64]

DEFAULT_LINK = "/tmp/visnav_sensor"
#: Ambient level (fraction of saturation) above which samples carry AMBIENT_HIGH.
AMBIENT_HIGH_LEVEL = 0.1

_EOC = int(MeasurementFlags.END_OF_CYCLE)
_SAT = int(MeasurementFlags.SATURATED)
_AMB = int(MeasurementFlags.AMBIENT_HIGH)


class EmulatedSensor:
    """The sensor firmware's output and command handling, on the simulated world (pure).

    Args:
        world: The simulated world (scenario + seed).
        start_epoch: First epoch to emit.
        initial_power: ``(N,)`` or scalar starting power fractions (scenario beacon order);
            ``None``: the world's ideal power of ``start_epoch``.

    Raises:
        WorldError: ``start_epoch`` outside the run or powers outside ``[0, 1]``.
    """

    def __init__(
        self,
        world: World,
        start_epoch: int = 0,
        initial_power: float | npt.ArrayLike | None = None,
    ) -> None:
        if not 0 <= start_epoch < world.n_epochs:
            raise WorldError(f"start_epoch must be in [0, {world.n_epochs}), got {start_epoch!r}")
        self.world = world
        sc = world.scenario
        self.beacon_ids = sc.beacon_ids.astype(np.int64)
        n = self.beacon_ids.size
        if initial_power is None:
            power = world.batch.power[start_epoch].copy()
        else:
            power = np.broadcast_to(np.asarray(initial_power, dtype=np.float64), (n,)).copy()
            if not np.all((power >= 0.0) & (power <= 1.0)):
                raise WorldError(f"initial_power must be in [0, 1], got {initial_power!r}")
        self.min_power = sc.energy.min_power
        self.power: FloatArray = np.clip(power, self.min_power, 1.0)
        self.on = np.ones(n, dtype=bool)
        self.k = start_epoch
        self.seq = 0
        self.cmd_errors = 0
        self.commands_applied = 0
        self._cmd_parser = FrameParser()
        self._rate = sc.sensor.epoch_rate
        self._status_every = max(1, round(self._rate))
        self._order = np.argsort(self.beacon_ids)
        self._sorted = self.beacon_ids[self._order]

    @property
    def done(self) -> bool:
        """True once the last epoch was emitted."""
        return self.k >= self.world.n_epochs

    @property
    def epoch_rate(self) -> float:
        """Beacon-cycle rate, Hz."""
        return float(self._rate)

    def _next_seq(self) -> int:
        s = self.seq
        self.seq = (s + 1) % SEQ_MODULO
        return s

    # ----------------------------------------------------------------- commands

    def feed_commands(self, data: bytes) -> list[BeaconCommand]:
        """Parse host bytes and apply every BEACON_COMMAND; returns the applied commands."""
        before = self._cmd_parser.stats
        applied: list[BeaconCommand] = []
        for frame in self._cmd_parser.feed(data):
            cmd = frame.payload
            if not isinstance(cmd, BeaconCommand) or not self._apply(cmd):
                self.cmd_errors += 1
                continue
            applied.append(cmd)
        after = self._cmd_parser.stats
        self.cmd_errors += (
            after.crc_errors - before.crc_errors
            + after.bad_lengths - before.bad_lengths
            + after.unknown_types - before.unknown_types
            + after.bad_versions - before.bad_versions
        )  # fmt: skip
        self.commands_applied += len(applied)
        return applied

    def _apply(self, cmd: BeaconCommand) -> bool:
        pos = int(np.searchsorted(self._sorted, cmd.beacon_id))
        if pos >= self._sorted.size or self._sorted[pos] != cmd.beacon_id:
            return False
        i = int(self._order[pos])
        value = float(cmd.value)
        if cmd.op == BeaconOp.SET_LEVEL:
            if not 0.0 <= value <= 1.0:
                return False
            p = value
        elif cmd.op == BeaconOp.STEP_UP:
            if not 0.0 < value < 1.0:
                return False
            p = self.power[i] * (1.0 + value)
        elif cmd.op == BeaconOp.STEP_DOWN:
            if not 0.0 < value < 1.0:
                return False
            p = self.power[i] * (1.0 - value)
        elif cmd.op == BeaconOp.ON:
            self.on[i] = True
            return True
        elif cmd.op == BeaconOp.OFF:
            self.on[i] = False
            return True
        else:
            return False
        self.power[i] = min(max(p, self.min_power), 1.0)
        return True

    # ----------------------------------------------------------------- frames

    def next_cycle(self) -> bytes:
        """Frames of the next epoch's beacon cycle (plus a STATUS once a second).

        Returns:
            The bytes to send (empty when no beacon was sampled).

        Raises:
            WorldError: The run is over (:attr:`done`).
        """
        if self.done:
            raise WorldError(f"the run has {self.world.n_epochs} epochs; none is left")
        k = self.k
        self.k += 1
        world = self.world
        B = world.batch
        en = world.scenario.energy
        ep = world.run_epoch(k, np.where(self.on, self.power, 0.0))
        sampled = self.on & B.visible[k] & (ep.measured | ep.saturated)
        idx = np.flatnonzero(sampled)
        out = bytearray()
        if idx.size:
            # measured beacons: the world's noisy voltages; saturated: the clipped centroid
            v = np.clip(B.v_true[k, idx], -1.0, 1.0)
            pos = np.searchsorted(np.flatnonzero(ep.measured), idx)
            meas = ep.measured[idx]
            v[meas, 0] = ep.los.v_y[pos[meas]]
            v[meas, 1] = ep.los.v_z[pos[meas]]
            level = ep.level[idx]
            V = terminal_voltages(v[:, 0], v[:, 1], level, en.terminal_full_scale)
            t_us = np.round((B.t[k] + B.t_offset[idx]) * 1e6).astype(np.int64) % TIMESTAMP_MODULO
            flags = np.where(ep.saturated[idx], _SAT, 0) | (
                _AMB if en.ambient > AMBIENT_HIGH_LEVEL else 0
            )
            flags[-1] |= _EOC
            cycle = k % TIMESTAMP_MODULO
            for j, i in enumerate(idx):
                out += encode(
                    Measurement(
                        int(t_us[j]), int(self.beacon_ids[i]), cycle, int(i), int(flags[j]),
                        float(V[j, 0]), float(V[j, 1]), float(V[j, 2]), float(V[j, 3]),
                        float(level[j]),
                    ),
                    self._next_seq(),
                )  # fmt: skip
        if k % self._status_every == 0:
            amb = en.ambient
            out += encode(
                Status(
                    round(B.t[k] * 1e6) % TIMESTAMP_MODULO,
                    min(round(self._rate), 0xFFFF),
                    int(np.count_nonzero(self.on)),
                    int(StatusFlags.AMBIENT_HIGH) if amb > AMBIENT_HIGH_LEVEL else 0,
                    float(amb),
                    self.cmd_errors % (1 << 32),
                ),
                self._next_seq(),
            )
        return bytes(out)


class PtyEndpoint:
    """The sensor's end of a pseudo-terminal, reachable through a stable symlink.

    The slave side is put in raw mode and kept open here too, so the line settings hold
    and the master never reports a hang-up while the host is not connected.

    Args:
        link: Symlink path the host opens (replaced atomically on each :meth:`open`).
        max_pending: Bound of the transmit queue, bytes (64 KiB ≈ 2 s of 8 beacons at
            100 Hz).
    """

    def __init__(self, link: str | os.PathLike[str], max_pending: int = 1 << 16) -> None:
        self.link = Path(link)
        self.max_pending = max_pending
        self._pending = bytearray()
        self._master = -1
        self._slave = -1
        self.device = ""
        self.bytes_dropped = 0

    @property
    def is_open(self) -> bool:
        """True while the pseudo-terminal exists."""
        return self._master >= 0

    def open(self) -> str:
        """Create the pseudo-terminal and point the symlink at it; returns the device path.

        Raises:
            SimError: The symlink cannot be created.
        """
        if self.is_open:
            return self.device
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        device = os.ttyname(slave)
        tmp = self.link.with_name(f".{self.link.name}.{os.getpid()}.tmp")
        try:
            tmp.unlink(missing_ok=True)
            tmp.symlink_to(device)
            os.replace(tmp, self.link)
        except OSError as err:
            os.close(master)
            os.close(slave)
            raise SimError(f"cannot create the sensor symlink {str(self.link)!r}: {err}") from err
        self._master, self._slave, self.device = master, slave, device
        return device

    def close(self) -> None:
        """Remove the symlink and close the pseudo-terminal (the device disappears)."""
        if self.link.is_symlink() and os.readlink(self.link) == self.device:
            self.link.unlink(missing_ok=True)
        for fd in (self._master, self._slave):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = -1
        self.bytes_dropped += len(self._pending)
        self._pending.clear()

    @property
    def pending(self) -> int:
        """Bytes queued for the line (not yet taken by the pseudo-terminal)."""
        return len(self._pending)

    def write(self, data: bytes) -> None:
        """Queue ``data`` and send what the line takes now, without blocking.

        The queue stands for the sensor's transmit FIFO and the host adapter's buffer:
        when it holds ``max_pending`` bytes, new data is dropped whole (counted in
        :attr:`bytes_dropped`), so frames are never cut. Closed: everything is dropped.
        """
        if not self.is_open:
            self.bytes_dropped += len(data)
            return
        if len(self._pending) + len(data) > self.max_pending:
            self.bytes_dropped += len(data)
        else:
            self._pending += data
        self.flush()

    def flush(self) -> int:
        """Send as much of the queue as the line takes now; returns the bytes sent."""
        if not self.is_open or not self._pending:
            return 0
        try:
            n = os.write(self._master, self._pending)
        except BlockingIOError:
            return 0
        except OSError as err:
            if err.errno != errno.EIO:
                raise
            return 0
        del self._pending[:n]
        return n

    def read(self) -> bytes:
        """Whatever the host sent (non-blocking; empty when nothing)."""
        if not self.is_open:
            return b""
        try:
            return os.read(self._master, 65536)
        except (BlockingIOError, OSError):
            return b""

    def __enter__(self) -> PtyEndpoint:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class EmulatorRunner:
    """Run an :class:`EmulatedSensor` over a :class:`PtyEndpoint` in real time.

    Args:
        sensor: The emulated sensor.
        endpoint: The pseudo-terminal endpoint (opened by :meth:`run` if closed).
        rate_factor: Speed-up over real time (> 0; 1 = the scenario's epoch rate).
    """

    def __init__(
        self, sensor: EmulatedSensor, endpoint: PtyEndpoint, rate_factor: float = 1.0
    ) -> None:
        if not (np.isfinite(rate_factor) and rate_factor > 0.0):
            raise SimError(f"rate_factor must be a positive number, got {rate_factor!r}")
        self.sensor = sensor
        self.endpoint = endpoint
        self.rate_factor = float(rate_factor)
        self.stop = threading.Event()
        self._lock = threading.RLock()  # the SIGUSR1 handler may run inside run()
        self.cycles_sent = 0
        self.cycles_unplugged = 0

    def unplug(self) -> None:
        """Close the pseudo-terminal and remove the symlink; the sensor keeps running."""
        with self._lock:
            self.endpoint.close()

    def replug(self) -> str:
        """Recreate the pseudo-terminal at the same symlink path; returns the device."""
        with self._lock:
            return self.endpoint.open()

    def run(self, wait_for_host: bool = False) -> None:
        """Emit cycles until the run ends or :attr:`stop` is set.

        Args:
            wait_for_host: hold the first cycle until the host has sent a beacon command
                (a driver sends one when it activates with an initial power), so a host
                that is not listening yet misses nothing.
        """
        if not self.endpoint.is_open:
            self.endpoint.open()
        while wait_for_host and not self.stop.is_set():
            with self._lock:
                if self.sensor.feed_commands(self.endpoint.read()):
                    break
            if self.stop.wait(0.01):
                return
        period = 1.0 / (self.sensor.epoch_rate * self.rate_factor)
        start = time.monotonic()
        n = 0
        while not self.stop.is_set() and not self.sensor.done:
            delay = start + n * period - time.monotonic()
            while delay > 0:
                with self._lock:
                    self.endpoint.flush()
                if self.stop.wait(min(delay, 0.002 if self.endpoint.pending else delay)):
                    return
                delay = start + n * period - time.monotonic()
            with self._lock:
                self.sensor.feed_commands(self.endpoint.read())
                data = self.sensor.next_cycle()
                if self.endpoint.is_open:
                    self.endpoint.write(data)
                    self.cycles_sent += 1
                else:
                    self.cycles_unplugged += 1
            n += 1


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sensor_emulator",
        description="Emulate the VisNav serial sensor on a pseudo-terminal from a simulated "
        "scenario (docs/serial_protocol.md). Prints the device path; SIGUSR1 unplugs / replugs.",
    )
    p.add_argument("--scenario", default="approach", help="scenario name or YAML path")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--rate-factor", type=float, default=1.0, help="speed-up over real time")
    p.add_argument("--link", default=DEFAULT_LINK, help=f"symlink path (default {DEFAULT_LINK})")
    p.add_argument("--start-time", type=float, default=0.0, help="scenario time to start at, s")
    p.add_argument(
        "--initial-power", type=float, default=None,
        help="starting power fraction of every beacon (default: the ideal power)",
    )  # fmt: skip
    p.add_argument(
        "--wait-for-host", action="store_true",
        help="send nothing until the host's first beacon command (driver_node sends one on "
        "activation when its initial_power > 0)",
    )  # fmt: skip
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the emulator until the scenario ends or SIGINT/SIGTERM; return the exit status."""
    args = list(sys.argv[1:] if argv is None else argv)
    if "--ros-args" in args:
        args = args[: args.index("--ros-args")]
    ns = _parser().parse_args(args)
    try:
        scenario = load_scenario(ns.scenario)
        world = World(scenario, ns.seed)
        k0 = round(ns.start_time * scenario.sensor.epoch_rate)
        sensor = EmulatedSensor(world, k0, ns.initial_power)
        endpoint = PtyEndpoint(ns.link)
        runner = EmulatorRunner(sensor, endpoint, ns.rate_factor)
        device = endpoint.open()
    except SimError as err:
        print(f"sensor_emulator: error: {err}", file=sys.stderr, flush=True)
        return 2

    def on_stop(signum: int, frame: FrameType | None) -> None:
        runner.stop.set()

    def on_toggle(signum: int, frame: FrameType | None) -> None:
        if endpoint.is_open:
            runner.unplug()
            print("sensor_emulator: unplugged", flush=True)
        else:
            print(f"sensor_emulator: replugged {runner.replug()}", flush=True)

    signal.signal(signal.SIGINT, on_stop)
    signal.signal(signal.SIGTERM, on_stop)
    signal.signal(signal.SIGUSR1, on_toggle)
    print(f"{endpoint.link} -> {device}", flush=True)
    try:
        runner.run(wait_for_host=ns.wait_for_host)
    finally:
        endpoint.close()
    print(
        f"sensor_emulator: {runner.cycles_sent} cycles sent, {sensor.commands_applied} "
        f"commands applied, {sensor.cmd_errors} rejected",
        flush=True,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
