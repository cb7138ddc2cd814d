"""Benchmark of the closed-loop world: µs per epoch of ``step()`` and of ``step_block(n)``.

Runs the dock scenario (8 beacons, 100 Hz epochs, 1 ms inner step, Table 6 IMU) from
the approach start for ``EPOCHS`` epochs, a target-frame acceleration command sent at
every controller call (every epoch for ``step()``, every ``n`` epochs for a block), and
prints the median of ``REPEATS`` runs side by side, with the real-time factor of the
world alone (10 ms of simulated time per epoch). Exits 0.

    nice .venv/bin/python bench/bench_closed_loop_world.py [EPOCHS]
"""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np
from visnav_sim.closed_loop import ClosedLoopWorld, Command, load_dock_scenario

REPEATS = 5
BLOCKS = (1, 5, 10, 50)
TARGET_US = 60.0


def _command(k: int) -> Command:
    return Command("accel", "visnav_target", np.array([0.02, -0.01, -0.01]) * (1 + k % 3),
                   np.zeros(3))


def _run_step(epochs: int) -> float:
    world = ClosedLoopWorld(load_dock_scenario("dock"), 3)
    start = time.process_time()
    for k in range(epochs):
        world.command(_command(k), world.t_ns)
        world.step()
    return (time.process_time() - start) / epochs * 1e6


def _run_block(epochs: int, n: int) -> float:
    world = ClosedLoopWorld(load_dock_scenario("dock"), 3)
    start = time.process_time()
    k = 0
    while k < epochs:
        world.command(_command(k), world.t_ns)
        k += len(world.step_block(min(n, epochs - k)))
    return (time.process_time() - start) / epochs * 1e6


def _median(fn: object, *args: int) -> float:
    assert callable(fn)
    return statistics.median(fn(*args) for _ in range(REPEATS))


def main(argv: list[str]) -> int:
    epochs = int(argv[1]) if len(argv) > 1 else 1000
    _run_step(20)  # compile / warm the kernels
    if hasattr(ClosedLoopWorld, "step_block"):
        _run_block(20, 10)
    period_us = 10_000.0
    rows = [("step()", _median(_run_step, epochs))]
    if hasattr(ClosedLoopWorld, "step_block"):
        rows += [(f"step_block({n})", _median(_run_block, epochs, n)) for n in BLOCKS]
    print(f"closed-loop world, dock scenario, {epochs} epochs, median of {REPEATS} "
          f"(target <= {TARGET_US:.0f} us/epoch amortized)")
    print(f"{'path':<16} {'us/epoch':>10} {'x real time':>12}")
    from _results import record

    for name, us in rows:
        print(f"{name:<16} {us:>10.1f} {period_us / us:>12.0f}")
        record("Closed-loop world (dock scenario), per epoch", name, f"{us:.1f} us",
               f"{period_us / us:.0f} x real time", f"<= {TARGET_US:.0f} us amortized")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
