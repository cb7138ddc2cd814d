"""Closed-loop docking: offline speed, the acceptance table, and the live loop's latency.

1. Offline speed: one docking of the reference controller on ``ekf_imu`` in the offline
   closed loop (:mod:`visnav_testbed.loop`), run time / wall time, the median of
   ``REPEATS`` runs, split into the world (``ClosedLoopWorld.step_block``) and the rest
   (estimator, rendering, controller).
2. Acceptance (issue 18): ``--seeds`` dockings from the approach start on ``ekf_imu`` and
   the same on ideal navigation, metric by metric (docked, time, closing speed, lateral
   miss, misalignment; worst and median over the seeds), and the three faults.
3. Live latency: the loop over localhost DDS (sim_node, estimator_node, the reference
   controller node) at real time; LOS arrival → command arrival at an observer node, p50
   and p90, and the live contact against the offline one of the same seed.

``python bench/bench_closed_loop.py`` (``make bench``) prints 1 and 3;
``--seeds 20 --faults`` adds the acceptance table and the faults (about 10 minutes on
two cores), ``--no-live`` leaves 3 out.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "examples" / "visnav_docking_controller" / "config" / "dock.yaml"
#: Timed runs of the offline speed (the median is the figure: the machine is shared).
REPEATS = 3


def _controller():  # type: ignore[no-untyped-def]
    from visnav_docking_controller.params import load_config
    from visnav_docking_controller.state_machine import DockingController

    return DockingController(load_config(CONFIG))


def offline_speed(seed: int) -> None:
    from visnav_sim.closed_loop import ClosedLoopWorld
    from visnav_testbed.loop import LoopConfig, run_closed_loop

    spent = [0.0]
    step = ClosedLoopWorld.step_block

    def timed(self: ClosedLoopWorld, n: int):  # type: ignore[no-untyped-def]
        t = time.perf_counter()
        try:
            return step(self, n)
        finally:
            spent[0] += time.perf_counter() - t

    ClosedLoopWorld.step_block = timed  # type: ignore[method-assign]
    runs = []
    try:
        run_closed_loop(_controller(), LoopConfig(seed=seed, max_time_s=1.0))  # warm
        for _ in range(REPEATS):
            spent[0] = 0.0
            r = run_closed_loop(_controller(), LoopConfig(seed=seed))
            runs.append((r.real_time_factor, spent[0], r))
    finally:
        ClosedLoopWorld.step_block = step  # type: ignore[method-assign]
    runs.sort(key=lambda item: item[0])
    _, spent[0], r = runs[len(runs) // 2]  # the median run
    rest = r.wall_time_s - spent[0]
    print(f"offline closed loop, seed {seed} (median of {REPEATS} runs): {r.time_s:.1f} s of run "
          f"in {r.wall_time_s:.2f} s wall = {r.real_time_factor:.1f} x real time (docked "
          f"{r.docked}; runs {', '.join(f'{x[0]:.1f}' for x in runs)} x)")
    print(f"  world.step_block {spent[0]:.1f} s ({r.time_s / max(spent[0], 1e-9):.1f} x alone), "
          f"estimator + rendering + controller {rest:.1f} s "
          f"({r.time_s / max(rest, 1e-9):.1f} x alone)")
    from _results import record

    record("Closed-loop docking: the offline loop (reference controller, ekf_imu)",
           f"seed {seed}: run time over wall time (median of {REPEATS} runs)",
           f"{r.real_time_factor:.1f} x",
           f"world alone {r.time_s / max(spent[0], 1e-9):.1f} x, estimator + controller alone "
           f"{r.time_s / max(rest, 1e-9):.1f} x", ">= 50 x", r.real_time_factor >= 50.0)


def acceptance(seeds: int) -> None:
    from visnav_testbed.loop import LoopConfig, run_closed_loop

    print(f"\nacceptance: {seeds} seeds from the approach start, Table 6 IMU, SPEC dropouts "
          "(worst / median over the seeds)")
    runs = {truth: [run_closed_loop(_controller(), LoopConfig(seed=s, truth_navigation=truth))
                    for s in range(1, seeds + 1)] for truth in (False, True)}
    head = f"  {'metric':<22} {'ekf_imu':>17} {'ideal navigation':>17} {'cost (median)':>14}"
    print(head)
    counts = {t: f"{sum(r.docked for r in rs)}/{sum(r.docked and r.time_s <= 120.0 for r in rs)}"
              for t, rs in runs.items()}
    print(f"  {'docked / within 120 s':<22} {counts[False]:>17} {counts[True]:>17}")
    metrics = (
        ("time (s)", lambda r: r.time_s, 1.0, "{:.2f}"),
        ("closing speed (cm/s)", lambda r: r.contact.closing_speed_m_s, 100.0, "{:.3f}"),
        ("lateral miss (cm)", lambda r: r.contact.lateral_miss_m, 100.0, "{:.3f}"),
        ("misalignment (deg)", lambda r: r.contact.misalignment_deg, 1.0, "{:.4f}"),
        ("worst corridor (cm)", lambda r: r.worst_lateral_error_m, 100.0, "{:.2f}"),
        ("retries", lambda r: r.retries, 1.0, "{:.0f}"),
    )
    for name, get, scale, fmt in metrics:
        cells, medians = [], []
        for truth in (False, True):
            v = np.asarray([get(r) for r in runs[truth] if r.docked], dtype=float) * scale
            if v.size == 0:
                cells.append("-")
                medians.append(float("nan"))
                continue
            cells.append(f"{fmt.format(float(v.max()))} / {fmt.format(float(np.median(v)))}")
            medians.append(float(np.median(v)))
        cost = fmt.format(medians[0] - medians[1])
        print(f"  {name:<22} {cells[0]:>17} {cells[1]:>17} {cost:>14}")
    rtf = [r.real_time_factor for rs in runs.values() for r in rs]
    print(f"  real time factor median {statistics.median(rtf):.1f} x")


def faults() -> None:
    from visnav_testbed.loop import Fault, LoopConfig, run_closed_loop

    print("\nfaults (ekf_imu):")
    for name, fault in (
        ("3 s blackout at 4 m", Fault("blackout", at_distance_m=4.0, duration_s=3.0)),
        ("estimator reset at 20 m", Fault("estimator_reset", at_distance_m=20.0)),
        ("command topic silent 1 s", Fault("command_silence", at_distance_m=10.0,
                                           duration_s=1.0)),
    ):
        r = run_closed_loop(_controller(), LoopConfig(seed=2, faults=(fault,)))
        c = r.contact
        text = "no contact" if c is None else (
            f"closing {c.closing_speed_m_s * 100:.2f} cm/s, lateral "
            f"{c.lateral_miss_m * 100:.2f} cm, {c.misalignment_deg:.3f} deg")
        print(f"  {name:<26} docked {r.docked}, {r.time_s:.1f} s, retries {r.retries}, "
              f"holds {sum(t.target.name == 'HOLD' for t in r.transitions)}, command "
              f"timeouts {r.commands.timeouts}: {text}")


def live(seed: int, rate: float) -> None:
    from visnav_testbed.dock_demo import controller_command
    from visnav_testbed.live import LiveStack
    from visnav_testbed.loop import LoopConfig, run_closed_loop

    with tempfile.TemporaryDirectory() as tmp:
        stack = LiveStack(Path(tmp), seed=seed, rate_factor=rate)
        try:
            stack.start(controller_command())
            contact = stack.wait_for_contact(600.0)
            lat = stack.latencies_s()
        finally:
            stack.stop()
    offline = run_closed_loop(_controller(), LoopConfig(seed=seed)).contact
    p50, p90 = (1e3 * float(v) for v in np.percentile(lat, [50, 90]))
    print(f"\nlive loop (rate {rate:g} x), seed {seed}: LOS -> command latency p50 {p50:.2f} ms, "
          f"p90 {p90:.2f} ms ({lat.size} commands, wall clock at an observer node)")
    print(f"  live contact: {contact.time_s:.2f} s, {contact.closing_speed_m_s * 100:.2f} cm/s, "
          f"captured {contact.captured}")
    from _results import record

    section = "Closed-loop docking: the live loop over localhost DDS (real time)"
    record(section, f"seed {seed}: LOS arrival -> command arrival, p50 / p90",
           f"{p50:.2f} / {p90:.2f} ms", f"{lat.size} commands")
    if offline is not None:
        print(f"  offline:      {offline.time_s:.2f} s, {offline.closing_speed_m_s * 100:.2f} cm/s"
              f"  (difference {contact.time_s - offline.time_s:+.2f} s, "
              f"{100 * (contact.closing_speed_m_s / offline.closing_speed_m_s - 1):+.1f} %)")
        dt = contact.time_s - offline.time_s
        dv = contact.closing_speed_m_s / offline.closing_speed_m_s - 1.0
        record(section, f"seed {seed}: live contact time and closing speed",
               f"{contact.time_s:.2f} s, {100 * contact.closing_speed_m_s:.2f} cm/s",
               f"offline {offline.time_s:.2f} s, {100 * offline.closing_speed_m_s:.2f} cm/s",
               "within 0.2 s and 10 %", bool(contact.captured) and abs(dt) <= 0.2
               and abs(dv) <= 0.1)


def main() -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--seeds", type=int, default=0,
                        help="seeds of the acceptance table (0: none)")
    parser.add_argument("--no-live", action="store_true", help="without the live loop")
    parser.add_argument("--faults", action="store_true", help="also the three faults")
    parser.add_argument("--rate", type=float, default=1.0, help="live play rate")
    parser.add_argument("--speed-only", action="store_true")
    args = parser.parse_args()
    from visnav_estimator.estimator import warm_up

    warm_up()
    offline_speed(1)
    if args.speed_only:
        return 0
    if args.seeds > 0:
        acceptance(args.seeds)
    if args.faults:
        faults()
    if not args.no_live:
        live(1, args.rate)
    return 0


if __name__ == "__main__":
    sys.exit(main())
