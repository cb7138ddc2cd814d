"""Campaign runner benchmark: scaling from 1 to 2 workers, per-case overhead, cases per hour.

Printed, from one run, side by side on local clusters started the same way
(``visnav_testbed.runner.local_cluster``; each worker loads its kernels before the clock
starts):

1. the same approach campaign (60 s cases, ``glsdc``, ``ekf`` and ``ekf_imu``) on 1 worker
   and on 2 workers (``--cases`` cases each, default 12; different seeds, so neither run
   finds the other's rows): wall time from the first submission to the last stored row,
   throughput in cases per hour;
2. the speed-up, 2 workers over 1 (target >= 1.7x);
3. the per-case overhead of the 2-worker run: the workers' time outside the cases
   (scheduling, serialization, result writing, idle) over their total,
   ``1 − Σ case time / (wall × workers)`` (target <= 5 %);
4. approach cases per hour on 2 workers (target >= 1500).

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

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def _run(workers: int, first_seed: int, seeds: int, tmp: Path):  # type: ignore[no-untyped-def]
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
        return run_campaign(campaign, tmp / f"w{workers}", client=client, progress=None)
    finally:
        client.close()
        cluster.close()


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; always exits 0 (the verdicts are printed)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=12, help="cases per run (a multiple of 3)")
    args = ap.parse_args(argv)
    seeds = max(1, args.cases // 3)
    with tempfile.TemporaryDirectory(prefix="bench_campaign_") as d:
        tmp = Path(d)
        one = _run(1, 0, seeds, tmp)
        two = _run(2, seeds, seeds, tmp)
    load = os.getloadavg()[0]
    print(f"campaign runner, approach 60 s cases x 3 modes, {3 * seeds} cases per run "
          f"(1-minute load average {load:.1f} on {os.cpu_count()} cores)")
    print(f"   {'workers':>7s} {'cases':>5s} {'wall [s]':>9s} {'case mean [s]':>14s} "
          f"{'cases/h':>8s} {'overhead':>9s}")
    for s in (one, two):
        rate = s.ran / s.wall_s * 3600.0
        print(f"   {s.workers:7d} {s.ran:5d} {s.wall_s:9.1f} {s.busy_s / s.ran:14.2f} "
              f"{rate:8.0f} {100 * s.overhead:8.1f} %")
    r1 = one.ran / one.wall_s
    r2 = two.ran / two.wall_s
    speedup = r2 / r1
    rate2 = r2 * 3600.0
    verdicts = [
        ("2 workers >= 1.7x the throughput of 1", speedup >= 1.7, f"{speedup:.2f}x"),
        ("per-case overhead <= 5 % (2 workers)", two.overhead <= 0.05,
         f"{100 * two.overhead:.1f} %"),
        (">= 1500 approach cases per hour (2 workers)", rate2 >= 1500, f"{rate2:.0f}/h"),
        ("every case stored, none failed", one.failed == two.failed == 0
         and one.ran + two.ran == 6 * seeds, f"{one.ran + two.ran} stored, "
         f"{one.failed + two.failed} failed"),
    ]
    print("acceptance")
    for text, ok, detail in verdicts:
        print(f"   {'PASS' if ok else 'FAIL'}  {text}: {detail}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
