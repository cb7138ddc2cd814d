"""Closed-loop docking: offline speed, the acceptance table, and the live loop's latency.

1. Offline speed: one docking of the reference controller on ``ekf_imu`` in the offline
   closed loop (:mod:`visnav_testbed.loop`), run time / wall time, split into the world
   (``ClosedLoopWorld.step_block``) and the rest (estimator, rendering, controller).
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
    try:
        run_closed_loop(_controller(), LoopConfig(seed=seed, max_time_s=1.0))  # warm
        spent[0] = 0.0
        r = run_closed_loop(_controller(), LoopConfig(seed=seed))
    finally:
        ClosedLoopWorld.step_block = step  # type: ignore[method-assign]
    rest = r.wall_time_s - spent[0]
    print(f"offline closed loop, seed {seed}: {r.time_s:.1f} s of run in {r.wall_time_s:.1f} s "
          f"wall = {r.real_time_factor:.1f} x real time (docked {r.docked})")
    print(f"  world.step_block {spent[0]:.1f} s ({r.time_s / max(spent[0], 1e-9):.1f} x alone), "
          f"estimator + rendering + controller {rest:.1f} s "
          f"({r.time_s / max(rest, 1e-9):.1f} x alone)")


def _row(name: str, values: list[float], fmt: str, scale: float = 1.0) -> str:
    v = np.asarray(values) * scale
    return (f"  {name:<22} worst {fmt.format(float(np.max(v)))}  median "
            f"{fmt.format(float(np.median(v)))}")


def acceptance(seeds: int) -> None:
    from visnav_testbed.loop import LoopConfig, run_closed_loop

    print(f"\nacceptance: {seeds} seeds from the approach start, Table 6 IMU, SPEC dropouts")
    for truth in (False, True):
        results = [run_closed_loop(_controller(), LoopConfig(seed=s, truth_navigation=truth))
                   for s in range(1, seeds + 1)]
        docked = [r for r in results if r.docked]
        label = "ideal navigation (truth)" if truth else "ekf_imu"
        print(f" {label}: docked {len(docked)}/{seeds}, within 120 s "
              f"{sum(r.time_s <= 120.0 for r in docked)}/{seeds}")
        if not docked:
            continue
        c = [r.contact for r in docked]
        print(_row("time (s)", [r.time_s for r in docked], "{:7.2f}"))
        print(_row("closing speed (cm/s)", [x.closing_speed_m_s for x in c], "{:7.3f}", 100))
        print(_row("lateral miss (cm)", [x.lateral_miss_m for x in c], "{:7.3f}", 100))
        print(_row("misalignment (deg)", [x.misalignment_deg for x in c], "{:7.4f}"))
        print(_row("worst corridor (cm)", [r.worst_lateral_error_m for r in docked], "{:7.2f}",
                   100))
        print(f"  {'retries':<22} total {sum(r.retries for r in docked)}; real time factor "
              f"median {statistics.median(r.real_time_factor for r in results):.1f} x")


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
    if offline is not None:
        print(f"  offline:      {offline.time_s:.2f} s, {offline.closing_speed_m_s * 100:.2f} cm/s"
              f"  (difference {contact.time_s - offline.time_s:+.2f} s, "
              f"{100 * (contact.closing_speed_m_s / offline.closing_speed_m_s - 1):+.1f} %)")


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
