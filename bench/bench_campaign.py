"""Campaign runner benchmark: scaling from 1 to 2 workers, per-case overhead, cases per hour.

Printed, from one run, side by side on local clusters started the same way
(``visnav_testbed.runner.local_cluster``; each worker loads its kernels before the clock
starts):

1. the same approach campaign (60 s cases, ``glsdc``, ``ekf`` and ``ekf_imu``) on 1 worker
   and on 2 workers (``--cases`` cases each, default 12; different seeds, so neither run
   finds the other's rows): wall time from the first submission to the last stored row,
   throughput in cases per hour;
2. the speed-up, 2 workers over 1 (target >= 1.7x);
3. the per-case overhead of the 2-worker run: each worker's time between its first task's
   start and its last case's end that is not spent inside cases (scheduling,
   serialization, result transfer, waiting for the client to hand it the next task),
   ``1 − Σ case time / Σ worker span`` (target <= 5 %); beside it the whole run's idle
   fraction ``1 − Σ case time / (wall × workers)``, which adds the tail (one worker
   idle while the other finishes the last task);
4. approach cases per hour on 2 workers (target >= 1500), and the CPU time a case takes
   in its worker (what the rate would be on cores no other work shares).

On a machine whose cores other work shares, the figures move with that load; the
script prints the 1-minute load average beside them.

Usage: ``python bench/bench_campaign.py [--cases N]``; exits 0.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def _run(workers: int, first_seed: int, seeds: int, tmp: Path) -> tuple[Any, float, float]:
    from distributed import Client
    from visnav_testbed.runner import local_cluster, run_campaign
    from visnav_testbed.spec import campaign_from_dict

    campaign = campaign_from_dict(
        {
            "name": f"bench-{workers}",
            "scenarios": ["approach"],
            "modes": ["glsdc", "ekf", "ekf_imu"],
            "seeds": {"first": first_seed, "count": seeds},
        }
    )
    cluster = local_cluster(workers)
    client = Client(cluster)
    try:
        out = tmp / f"w{workers}"
        run = run_campaign(campaign, out, client=client, progress=None)
        return run, span_overhead(out), cpu_per_case(out)
    finally:
        client.close()
        cluster.close()


def cpu_per_case(directory: Path) -> float:
    """Mean CPU time of a case in its worker process, s."""
    from visnav_testbed.store import iter_rows

    cpu = [r["cpu_s"] for r in iter_rows(directory, ["cpu_s"])]
    return sum(cpu) / len(cpu)


def span_overhead(directory: Path) -> float:
    """``1 − Σ case time / Σ worker span`` from a run's rows (item 3)."""
    from visnav_testbed.store import iter_rows

    per: dict[str, list[tuple[int, int, float]]] = {}
    for r in iter_rows(directory, ["worker", "task_started_ns", "finished_ns", "wall_s"]):
        per.setdefault(r["worker"], []).append(
            (r["task_started_ns"], r["finished_ns"], r["wall_s"])
        )
    busy = sum(w for rows in per.values() for _, _, w in rows)
    span = sum(
        (max(f for _, f, _ in rows) - min(t for t, _, _ in rows)) * 1e-9 for rows in per.values()
    )
    return 1.0 - busy / span


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; always exits 0 (the verdicts are printed)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=12, help="cases per run (a multiple of 3)")
    args = ap.parse_args(argv)
    seeds = max(1, args.cases // 3)
    with tempfile.TemporaryDirectory(prefix="bench_campaign_") as d:
        tmp = Path(d)
        one, span1, cpu1 = _run(1, 0, seeds, tmp)
        two, span2, cpu2 = _run(2, seeds, seeds, tmp)
    load = os.getloadavg()[0]
    print(f"campaign runner, approach 60 s cases x 3 modes, {3 * seeds} cases per run "
          f"(1-minute load average {load:.1f} on {os.cpu_count()} cores)")
    print(f"   {'workers':>7s} {'cases':>5s} {'wall [s]':>9s} {'case mean [s]':>14s} "
          f"{'cases/h':>8s} {'per-case overhead':>18s} {'idle incl. tail':>16s}")
    for s, span in ((one, span1), (two, span2)):
        rate = s.ran / s.wall_s * 3600.0
        print(f"   {s.workers:7d} {s.ran:5d} {s.wall_s:9.1f} {s.busy_s / s.ran:14.2f} "
              f"{rate:8.0f} {100 * span:16.1f} % {100 * s.overhead:14.1f} %")
    r1 = one.ran / one.wall_s
    r2 = two.ran / two.wall_s
    speedup = r2 / r1
    rate2 = r2 * 3600.0
    verdicts = [
        ("2 workers >= 1.7x the throughput of 1", speedup >= 1.7, f"{speedup:.2f}x"),
        ("per-case overhead <= 5 % (2 workers)", span2 <= 0.05, f"{100 * span2:.1f} %"),
        (">= 1500 approach cases per hour (2 workers)", rate2 >= 1500, f"{rate2:.0f}/h"),
        ("every case stored, none failed", one.failed == two.failed == 0
         and one.ran + two.ran == 6 * seeds, f"{one.ran + two.ran} stored, "
         f"{one.failed + two.failed} failed"),
    ]
    cpu = (cpu1 + cpu2) / 2
    print(f"   CPU time per case in the worker: {cpu1:.2f} s (1 worker), {cpu2:.2f} s "
          f"(2 workers): {2 * 3600 / cpu:.0f} cases/h on 2 otherwise idle cores")
    print("acceptance")
    for text, ok, detail in verdicts:
        print(f"   {'PASS' if ok else 'FAIL'}  {text}: {detail}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
