"""Benchmark of visnav_sim: the 60 s approach bag (< 20 s), world build, accuracy figures.

Prints two tables and exits 0:

* speed (median of 3 runs, measured side by side in this run): world construction,
  epoch generation, the whole ``visnav-sim`` bag of the approach (6001 epochs, 8
  beacons, limit 20 s), and batched vs one-time-at-a-time truth evaluation;
* accuracy of the written bag read back with the wire package: each beacon's per-axis
  angular residual RMS against the truth pose (target 2e-3 rad ± 5 %), IMU white-noise
  ratios.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from _results import fmt, record
from visnav_msgs_py.bag import BagReader
from visnav_msgs_py.los import los_from_cdr
from visnav_sim.bagwrite import write_bag
from visnav_sim.scenario import load_scenario
from visnav_sim.sensor import ideal_los_dcm
from visnav_sim.trajectory import truth_at
from visnav_sim.world import World

REPEATS = 3
BAG_LIMIT_S = 20.0


def _median(fn: Callable[[int], object]) -> float:
    times = []
    for i in range(REPEATS):
        start = time.perf_counter()
        fn(i)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> int:
    with tempfile.TemporaryDirectory(prefix="bench_sim_") as tmp:
        return _run(Path(tmp))


def _run(tmp: Path) -> int:
    sc = load_scenario("approach")
    rows: list[tuple[str, float, str]] = []

    t_build = _median(lambda _i: World(sc, 1))
    rows.append(("World(approach) construction", t_build, "all draws, 6001 x 8"))
    world = World(sc, 1)
    t_epochs = _median(lambda _i: sum(1 for _ in world.epochs()))
    rows.append(("World.epochs() (6001 epochs)", t_epochs, ""))
    t_bag = _median(lambda i: write_bag(World(sc, 1), tmp / f"approach_{i}"))
    rows.append(("approach bag, build + write", t_bag, f"limit {BAG_LIMIT_S:.0f} s: "
                 f"{t_bag / BAG_LIMIT_S:.1%} of it"))

    times = np.arange(48_008) * 1.25e-3
    t_batch = _median(lambda _i: truth_at(sc, times))
    sample = times[:: len(times) // 2000][:2000]
    t_loop = _median(lambda _i: [truth_at(sc, float(t)) for t in sample]) * len(times) / 2000
    rows.append(("truth_at, 48k times batched", t_batch, ""))
    rows.append(("truth_at, 48k times one by one", t_loop,
                 f"batched is {t_loop / t_batch:.0f}x faster"))

    sec = "Simulator speed"
    record(sec, "`visnav-sim` approach bag, build + write (6001 epochs, 8 beacons), median of 3",
           fmt(t_bag, "s"), "", f"< {BAG_LIMIT_S:.0f} s", t_bag < BAG_LIMIT_S)
    record(sec, "World(approach) construction (all draws), median of 3", fmt(t_build, "s"))
    record(sec, "World.epochs() over 6001 epochs, median of 3", fmt(t_epochs, "s"))
    record(sec, "truth_at, 48k times batched (reference: one time at a time)", fmt(t_batch, "s"),
           fmt(t_loop, "s"))
    print("visnav_sim speed (median of 3 runs)")
    print(f"{'case':<34} {'seconds':>9}  note")
    for name, secs, note in rows:
        print(f"{name:<34} {secs:9.3f}  {note}")

    with BagReader(tmp / "approach_0") as bag:
        los = [los_from_cdr(m.data) for m in bag.messages(["/visnav/los"])]
    ids = np.concatenate([s.beacon_ids for s in los])
    t = np.concatenate([s.stamp * 1e-9 + s.t_offset for s in los])  # bag starts at 0 s
    vec = np.concatenate([s.vectors for s in los])
    tr = truth_at(sc, t)
    idx = np.searchsorted(sc.beacon_ids, ids)
    true = ideal_los_dcm(tr.p, tr.A, sc.beacon_positions[idx], per_beacon=True)
    angle = np.arccos(np.clip(np.sum(vec * true, axis=1), -1.0, 1.0))
    print()
    print(f"approach bag accuracy ({len(los)} los messages; target per-axis RMS 2.0e-3 rad)")
    print(f"{'beacon':>6} {'points':>7} {'RMS (rad)':>10} {'ratio':>7}")
    ok = len(los) == 6001 and t_bag < BAG_LIMIT_S
    ratios = []
    for bid in sc.beacon_ids:
        a = angle[ids == bid]
        rms = float(np.sqrt(np.mean(a**2) / 2.0))
        ok &= abs(rms / 2.0e-3 - 1.0) <= 0.05
        ratios.append(rms / 2.0e-3)
        print(f"{int(bid):>6} {a.size:>7} {rms:10.3e} {rms / 2.0e-3:7.3f}")
    worst = max(ratios, key=lambda r: abs(r - 1.0))
    record("Simulator accuracy", "line-of-sight per-axis RMS / configured, worst of 8 beacons",
           f"{worst:.3f}", "2.0e-3 rad (SPEC §7)", "1 ± 5 %", abs(worst - 1.0) <= 0.05)
    imu = world.imu_batch
    tr_i = truth_at(sc, imu.t)
    acc = imu.accel - np.einsum("mij,mj->mi", tr_i.A, tr_i.a) - imu.accel_bias
    gyr = imu.gyro - tr_i.omega - imu.gyro_bias
    print()
    print("IMU white noise, measured / configured (6001 samples per axis)")
    r_acc = np.std(acc, axis=0) / sc.imu.accel.white_sigma
    r_gyr = np.std(gyr, axis=0) / sc.imu.gyro.white_sigma
    print("accel", np.round(r_acc, 3))
    print("gyro ", np.round(r_gyr, 3))
    for name, r in (("accelerometer", r_acc), ("gyro", r_gyr)):
        record("Simulator accuracy", f"IMU {name} white noise, measured / configured (x, y, z)",
               " / ".join(f"{v:.3f}" for v in r), "1 (Table 6's values)")
    print()
    print("all checks passed" if ok else "CHECK FAILED: see the tables above")
    return 0


if __name__ == "__main__":
    sys.exit(main())
