"""Campaign runner benchmark: scaling from 1 to 2 workers, per-case overhead, cases per hour.

Printed, from one run: a 1-worker and a 2-worker local cluster are started once
(``visnav_testbed.runner.local_cluster``; each worker loads its kernels before any clock
starts), then ``--rounds`` rounds (default 3) each run an approach campaign (60 s cases,
``glsdc``, ``ekf`` and ``ekf_imu``; ``--cases`` cases, default 12, new seeds every run so
no run finds another's rows) on the 1-worker cluster and then on the 2-worker cluster.
Interleaved, so a spell of other load on the machine hits both alike.

1. per run: wall time from the first submission to the last stored row, mean case time,
   throughput in cases per hour;
2. the speed-up, 2 workers over 1: the median over the rounds of the rounds' throughput
   ratios (target >= 1.7x);
3. the per-case overhead of the 2-worker runs: each worker's time between its first
   task's start and its last case's end that is not spent inside cases (scheduling,
   serialization, result transfer, waiting for the client to hand it the next task),
   ``1 − Σ case time / Σ worker span`` (target <= 5 %); beside it the whole run's idle
   fraction ``1 − Σ case time / (wall × workers)``, which adds the tail (one worker idle
   while the other finishes the last task);
4. approach cases per hour on 2 workers, the best round (target >= 1500), and the CPU
   time a case takes in its worker (what the rate would be on cores no other work
   shares).

On a machine whose cores other work shares, the wall figures move with that load; the
script prints the 1-minute load average beside them.

Usage: ``python bench/bench_campaign.py [--cases N] [--rounds R]``; exits 0.
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
import sys
import tempfile
import warnings
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def _campaign(first_seed: int, seeds: int) -> Any:
    from visnav_testbed.spec import campaign_from_dict

    return campaign_from_dict(
        {
            "name": f"bench-{first_seed}",
            "scenarios": ["approach"],
            "modes": ["glsdc", "ekf", "ekf_imu"],
            "seeds": {"first": first_seed, "count": seeds},
        }
    )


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
    from distributed import Client
    from visnav_testbed.runner import local_cluster, run_campaign

    logging.getLogger("distributed").setLevel(logging.ERROR)
    warnings.filterwarnings("ignore", message="Port 8787 is already in use")  # 2nd cluster
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=12, help="cases per run (a multiple of 3)")
    ap.add_argument("--rounds", type=int, default=3, help="1-worker + 2-worker rounds")
    args = ap.parse_args(argv)
    seeds = max(1, args.cases // 3)
    clusters = {n: local_cluster(n) for n in (1, 2)}
    clients = {n: Client(c) for n, c in clusters.items()}
    runs: dict[int, list[tuple[Any, float, float]]] = {1: [], 2: []}
    loads = []
    try:
        with tempfile.TemporaryDirectory(prefix="bench_campaign_") as d:
            first = 0
            for r in range(args.rounds):
                for n in (1, 2):
                    out = Path(d) / f"r{r}w{n}"
                    res = run_campaign(
                        _campaign(first, seeds), out, client=clients[n], progress=None
                    )
                    first += seeds
                    runs[n].append((res, span_overhead(out), cpu_per_case(out)))
                    loads.append(os.getloadavg()[0])
    finally:
        for n in (1, 2):
            clients[n].close()
            clusters[n].close()
    print(
        f"campaign runner, approach 60 s cases x 3 modes, {3 * seeds} cases per run, "
        f"{args.rounds} rounds (1-minute load average {min(loads):.1f}..{max(loads):.1f} on "
        f"{os.cpu_count()} cores)"
    )
    print(
        f"   {'round':>5s} {'workers':>7s} {'cases':>5s} {'wall [s]':>9s} {'case mean [s]':>14s} "
        f"{'cases/h':>8s} {'per-case overhead':>18s} {'idle incl. tail':>16s}"
    )
    for r in range(args.rounds):
        for n in (1, 2):
            s, span, _ = runs[n][r]
            rate = s.ran / s.wall_s * 3600.0
            print(
                f"   {r:5d} {s.workers:7d} {s.ran:5d} {s.wall_s:9.1f} {s.busy_s / s.ran:14.2f} "
                f"{rate:8.0f} {100 * span:16.1f} % {100 * s.overhead:14.1f} %"
            )
    ratios = [
        (two.ran / two.wall_s) / (one.ran / one.wall_s)
        for (one, _, _), (two, _, _) in zip(runs[1], runs[2], strict=True)
    ]
    speedup = statistics.median(ratios)
    span2 = max(span for _, span, _ in runs[2])
    rate2 = max(s.ran / s.wall_s * 3600.0 for s, _, _ in runs[2])
    cpu = statistics.mean(c for n in (1, 2) for _, _, c in runs[n])
    print(
        "   speed-up per round: " + ", ".join(f"{x:.2f}x" for x in ratios)
        + f"; CPU time per case in its worker {cpu:.2f} s: {2 * 3600 / cpu:.0f} cases/h on 2 "
        "otherwise idle cores"
    )
    stored = sum(s.ran for n in (1, 2) for s, _, _ in runs[n])
    failed = sum(s.failed for n in (1, 2) for s, _, _ in runs[n])
    verdicts = [
        ("2 workers >= 1.7x the throughput of 1 (median round)", speedup >= 1.7,
         f"{speedup:.2f}x"),
        ("per-case overhead <= 5 % (2 workers, worst round)", span2 <= 0.05,
         f"{100 * span2:.1f} %"),
        (">= 1500 approach cases per hour (2 workers, best round)", rate2 >= 1500,
         f"{rate2:.0f}/h"),
        ("every case stored, none failed", failed == 0 and stored == 6 * seeds * args.rounds,
         f"{stored} stored, {failed} failed"),
    ]
    from _results import record

    print("acceptance")
    for text, ok, detail in verdicts:
        print(f"   {'PASS' if ok else 'FAIL'}  {text}: {detail}")
        record("Campaigns on Dask: 1 and 2 workers in interleaved rounds (approach cases)",
               text, detail, "", "", ok)
    return 0


if __name__ == "__main__":
    sys.exit(main())
