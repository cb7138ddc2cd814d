"""Serial protocol and driver benchmark: parser fuzz (≥ 10⁶ frames), throughput, CPU per epoch.

1. Fuzz: 10⁶ random frames of every type (random field values), 1 % of their bytes
   flipped, 0.5 % truncated, random garbage bursts between frames, fed in random chunk
   sizes; then 8 MB of random bytes. The parser must never raise, must account for every
   byte, must deliver every intact frame and count every lost one (sequence gaps).
2. Throughput of :class:`visnav_msgs_py.serial_protocol.FrameParser`, frames/s, on a
   clean and on the corrupted stream, side by side (target ≥ 50 000 frames/s).
3. Driver CPU per epoch (8 beacons, the approach emulated by ``visnav_sim.emulator``):
   :class:`visnav_driver.core.DriverCore` (parse, eq. 2.11, calibration, eq. 2.7,
   sigma, power control), and the same plus the ``los`` PointCloud2 conversion the node
   publishes; medians over the run.

Prints a table; exits 1 only if an invariant of the fuzz run is violated.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from _results import fmt, record
from visnav_driver.calibration import LinearCalibration
from visnav_driver.core import DriverCore
from visnav_driver.orchestrator import OrchestratorSettings
from visnav_msgs_py.los import los_to_pointcloud
from visnav_msgs_py.ros import to_rclpy
from visnav_msgs_py.serial_protocol import (
    BeaconCommand,
    Frame,
    FrameParser,
    Measurement,
    MeasurementNormalized,
    Payload,
    Solution,
    Status,
    encode,
)
from visnav_sim.emulator import EmulatedSensor
from visnav_sim.scenario import load_scenario
from visnav_sim.world import World

N_FRAMES = 1_000_000
TARGET_FPS = 50_000
SEED = 20261214


def _random_records(rng: np.random.Generator, n: int) -> list[Payload]:
    """``n`` random payload records of random types (float fields exactly float32)."""
    kind = rng.integers(0, 5, n)
    u8 = rng.integers(0, 256, (n, 2)).tolist()
    u16 = rng.integers(0, 65536, (n, 2)).tolist()
    u32 = rng.integers(0, 1 << 32, (n, 2), dtype=np.int64).tolist()
    f = (rng.standard_normal((n, 6)) * 10.0).astype(np.float32).astype(np.float64).tolist()
    out: list[Payload] = []
    for k, a, b, c, x in zip(kind.tolist(), u8, u16, u32, f, strict=True):
        if k == 0:
            out.append(Measurement(c[0], b[0], c[1], a[0], a[1], x[0], x[1], x[2], x[3], x[4]))
        elif k == 1:
            out.append(MeasurementNormalized(c[0], b[0], c[1], a[0], a[1], x[0], x[1], x[2]))
        elif k == 2:
            out.append(Solution(x[0], x[1], x[2], x[3], x[4], x[5]))
        elif k == 3:
            out.append(BeaconCommand(b[0], a[0] % 5, x[0]))
        else:
            out.append(Status(c[0], b[0], a[0], a[1], x[0], c[1]))
    return out


def _corrupt(rng: np.random.Generator, frames: list[bytes]) -> tuple[bytes, np.ndarray, np.ndarray]:
    """Flip 1 % of the bytes, truncate 0.5 % of the frames, insert garbage bursts before
    0.5 % of them.

    Returns:
        The stream, the per-frame damaged mask (the first and last frames stay intact, so
        every loss between them is visible), and the frames a receiver must see swapped:
        a frame cut just before its last byte 0xA5, followed directly by a frame, is
        completed by that frame's first sync byte, which is then missing there; the wire
        bytes are identical to "this frame intact, the next one damaged".
    """
    n = len(frames)
    sizes = np.fromiter((len(fr) for fr in frames), dtype=np.int64, count=n)
    starts = np.concatenate(([0], np.cumsum(sizes)[:-1]))
    data = np.frombuffer(b"".join(frames), dtype=np.uint8).copy()
    flips = np.flatnonzero(rng.random(data.size) < 0.01)
    keep = (flips >= sizes[0]) & (flips < starts[-1])
    flips = flips[keep]
    data[flips] ^= rng.integers(1, 256, flips.size).astype(np.uint8)
    damaged = np.zeros(n, dtype=bool)
    damaged[np.searchsorted(starts, flips, side="right") - 1] = True
    truncate = rng.random(n) < 0.005
    burst = rng.random(n) < 0.005
    truncate[[0, -1]] = False
    burst[[0, -1]] = False
    cut = (sizes * rng.random(n)).astype(np.int64).clip(1, None)
    raw = data.tobytes()
    out = bytearray()
    prev = 0
    for i in np.flatnonzero(truncate | burst).tolist():
        out += raw[starts[prev] : starts[i]]
        if burst[i]:
            out += rng.integers(0, 256, int(rng.integers(5, 100)), dtype=np.uint8).tobytes()
        frame = raw[starts[i] : starts[i] + sizes[i]]
        if truncate[i]:
            frame = frame[: int(cut[i])]
            damaged[i] = True
        out += frame
        prev = i + 1
    out += raw[starts[prev] :]
    last = np.fromiter((fr[-1] for fr in frames), dtype=np.uint8, count=n)
    swapped = truncate & (cut == sizes - 1) & (last == 0xA5)
    swapped[:-1] &= ~burst[1:] & ~damaged[1:]
    swapped[-1] = False
    return bytes(out), damaged, swapped


def _feed(parser: FrameParser, data: bytes, rng: np.random.Generator) -> tuple[list[Frame], float]:
    """Feed ``data`` in random chunks of 1..4095 bytes; returns the frames and the time."""
    cuts = np.cumsum(rng.integers(1, 4096, len(data) // 1024 + 2))
    cuts = cuts[cuts < len(data)]
    frames: list[Frame] = []
    t0 = time.perf_counter()
    prev = 0
    for c in [*cuts.tolist(), len(data)]:
        frames += parser.feed(data[prev:c])
        prev = c
    return frames, time.perf_counter() - t0


def main() -> int:
    rng = np.random.default_rng(SEED)
    ok = True
    rows: list[tuple[str, str]] = []

    t0 = time.perf_counter()
    records = _random_records(rng, N_FRAMES)
    frames = [encode(r, i % 65536) for i, r in enumerate(records)]
    clean = b"".join(frames)
    corrupted, damaged, swapped = _corrupt(rng, frames)
    del frames
    t_gen = time.perf_counter() - t0

    p_clean = FrameParser()
    got_clean, dt_clean = _feed(p_clean, clean, rng)
    n_clean = len(got_clean)
    clean_ok = [f.payload for f in got_clean] == records
    del got_clean
    p_bad = FrameParser()
    got_bad, dt_bad = _feed(p_bad, corrupted, rng)
    n_bad = len(got_bad)
    # Map each delivered frame to its original (stream order, seq = index mod 65536): a
    # match is an intact frame; anything else got through the CRC-16 damaged (expected
    # about once per 65 536 damaged frames).
    delivered = np.zeros(N_FRAMES, dtype=bool)
    undetected = 0
    pos = 0
    for fr in got_bad:
        i = pos + (fr.seq - pos) % 65536
        if i < N_FRAMES and records[i] == fr.payload:
            delivered[i] = True
            pos = i + 1
        else:
            undetected += 1
    del got_bad
    s = p_bad.stats
    expected = ~damaged
    expected[swapped] = True
    expected[np.flatnonzero(swapped) + 1] = False
    checks = {
        "clean stream: every frame, exact, no error": n_clean == N_FRAMES
        and clean_ok
        and p_clean.stats.bytes_discarded == 0,
        "corrupted: every intact frame delivered": bool(np.all(delivered == expected)),
        "corrupted: no damaged frame beyond CRC-16 odds": undetected
        <= max(5, 4 * int(damaged.sum()) // 65536),
        "corrupted: lost frames counted exactly": undetected > 0
        or s.frames_missed == N_FRAMES - n_bad,
        "byte accounting": s.bytes_in == s.bytes_delivered + s.bytes_discarded + s.bytes_buffered,
    }
    noise = rng.integers(0, 256, 8 << 20, dtype=np.uint8).tobytes()
    p_noise = FrameParser()
    try:
        got_noise, dt_noise = _feed(p_noise, noise, rng)
        n_noise = len(got_noise)
        checks["8 MB random bytes: no exception"] = True
    except Exception as err:  # the property under test: nothing may escape the parser
        print(f"parser raised on random bytes: {err!r}", file=sys.stderr)
        checks["8 MB random bytes: no exception"] = False
        n_noise, dt_noise = 0, float("nan")
    ok = all(checks.values())

    fps_clean = n_clean / dt_clean
    fps_bad = n_bad / dt_bad
    rows += [
        ("fuzz frames (random types and payloads)", f"{N_FRAMES:,}"),
        ("frames damaged (1 % bytes flipped, 0.5 % truncated)", f"{int(damaged.sum()):,}"),
        ("damaged frames through the CRC-16 (undetected)", f"{undetected}"),
        ("truncations completed by the next sync byte", f"{int(swapped.sum())}"),
        ("stream bytes clean / corrupted", f"{len(clean):,} / {len(corrupted):,}"),
        ("parser CRC errors / bad lengths", f"{s.crc_errors:,} / {s.bad_lengths:,}"),
        ("parser sequence gaps / frames missed", f"{s.sequence_gaps:,} / {s.frames_missed:,}"),
        ("throughput, clean stream (frames/s)", f"{fps_clean:,.0f}"),
        ("throughput, corrupted stream (frames/s)", f"{fps_bad:,.0f}"),
        ("ratio corrupted / clean", f"{fps_bad / fps_clean:.2f}"),
        ("random bytes (MB/s), frames found", f"{len(noise) / dt_noise / 1e6:.1f}, {n_noise}"),
        (f"target ≥ {TARGET_FPS:,} frames/s", "met" if min(fps_clean, fps_bad) >= TARGET_FPS
         else "NOT met"),
    ]  # fmt: skip

    # driver CPU per epoch over the emulated approach
    world = World(load_scenario("approach"), seed=1)
    sensor = EmulatedSensor(world, 0)
    cycles = [sensor.next_cycle() for _ in range(3000)]
    core = DriverCore(LinearCalibration(0.01, 0.01 / 0.7), list(range(1, 9)),
                      OrchestratorSettings())  # fmt: skip
    per_core: list[float] = []
    per_node: list[float] = []
    for k, data in enumerate(cycles):
        t = time.perf_counter()
        out = core.feed(data, 100_000_000_000 + k * 10_000_000)
        t1 = time.perf_counter()
        for los in out.los:
            to_rclpy(los_to_pointcloud(los), "sensor_msgs/msg/PointCloud2")
        t2 = time.perf_counter()
        per_core.append(t1 - t)
        per_node.append(t2 - t)
    med_core = float(np.median(per_core)) * 1e6
    med_node = float(np.median(per_node)) * 1e6
    rows += [
        ("driver epochs (8 beacons, approach 0-30 s)", f"{len(cycles):,}"),
        ("driver core CPU per epoch, median (µs)", f"{med_core:.0f}"),
        ("  + los PointCloud2 conversion, median (µs)", f"{med_node:.0f}"),
        ("  ratio with / without conversion", f"{med_node / med_core:.2f}"),
        ("CPU share at 100 Hz epochs (one core)", f"{med_node * 100 / 1e4:.1f} %"),
        ("frame generation + corruption (s)", f"{t_gen:.1f}"),
    ]
    for name, passed in checks.items():
        rows.append((f"check: {name}", "ok" if passed else "FAILED"))

    sec = "Serial protocol and driver"
    target = f">= {TARGET_FPS:,} frames/s"
    record(sec, "frame parser throughput, clean stream", fmt(fps_clean, "frames/s"),
           "", target, fps_clean >= TARGET_FPS)
    record(sec, "frame parser throughput, 1 %-corrupted stream (reference: clean)",
           fmt(fps_bad, "frames/s"), fmt(fps_clean, "frames/s"), target, fps_bad >= TARGET_FPS)
    record(sec, f"parser fuzz, {N_FRAMES:,} frames + 8 MB random bytes: every invariant",
           f"{sum(checks.values())} of {len(checks)} hold", "", "all hold", ok)
    record(sec, "driver core CPU per 8-beacon epoch, median (reference: + los PointCloud2)",
           fmt(med_core, "µs"), fmt(med_node, "µs"))

    width = max(len(r[0]) for r in rows)
    print(f"{'quantity'.ljust(width)}  value")
    print(f"{'-' * width}  {'-' * 24}")
    for name, value in rows:
        print(f"{name.ljust(width)}  {value}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
