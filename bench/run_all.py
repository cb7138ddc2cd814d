"""Run the benchmark scripts (bench/bench_*.py) in turn and write docs/performance.md.

Usage: ``python bench/run_all.py [NAME ...] [--results DIR] [--no-docs]``. With NAMEs only
the scripts they name run: ``calibration`` is ``bench_calibration.py``, a NAME that names
no script exactly picks every script whose name contains it (``latency``). Each script
prints its own tables and records its figures (:mod:`_results`) into ``DIR/<script>.json`` (default
``build/bench/<UTC time>``); then the run's scripts replace their entries in
``docs/performance.json`` (machine, date, commit, exit status, figures) and
``docs/performance.md`` is rendered from it (scripts not run keep their last figures).

Exit status is non-zero when any benchmark script fails to run.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import _results

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
DOCS = ROOT / "docs"


def write_docs(runs: list[_results.ScriptRun], docs: Path = DOCS) -> Path:
    """Merge ``runs`` into ``docs/performance.json`` and render ``docs/performance.md``."""
    data = docs / "performance.json"
    merged = _results.merge(_results.load_runs(data), runs)
    data.write_text(_results.dump_runs(merged), encoding="utf-8")
    page = docs / "performance.md"
    page.write_text(_results.render(merged), encoding="utf-8")
    return page


def select(scripts: list[Path], names: list[str]) -> list[Path]:
    """The scripts a NAME picks: the one it names exactly (``calibration`` or
    ``bench_calibration``), else every one whose name contains it; all without NAMEs."""
    if not names:
        return scripts
    chosen: set[Path] = set()
    for name in names:
        exact = [s for s in scripts if s.stem in (name, f"bench_{name}")]
        chosen.update(exact or [s for s in scripts if name in s.stem])
    return [s for s in scripts if s in chosen]


def main(argv: list[str] | None = None) -> int:
    """Run each selected bench script as a subprocess with DDS kept on loopback."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help="run only scripts whose names contain one")
    parser.add_argument("--results", type=Path, help="directory for the run's JSON files")
    parser.add_argument("--no-docs", action="store_true", help="do not touch docs/")
    args = parser.parse_args(argv)
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    results = (args.results or ROOT / "build" / "bench" / stamp).resolve()
    results.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("ROS_DOMAIN_ID", str(os.getpid() % 100 + 1))
    env.setdefault("MPLBACKEND", "Agg")
    env[_results.RESULTS_ENV] = str(results)
    machine, commit = _results.machine(), _results.commit(ROOT)
    failed: list[str] = []
    runs: list[_results.ScriptRun] = []
    for script in select(sorted(HERE.glob("bench_*.py")), args.names):
        print(f"\n===== {script.name} =====", flush=True)
        start = time.perf_counter()
        date = _results.now()
        (results / f"{script.stem}.json").unlink(missing_ok=True)
        rc = subprocess.call([sys.executable, str(script)], env=env)
        print(f"----- {script.name}: exit {rc}, {time.perf_counter() - start:.1f} s", flush=True)
        if rc != 0:
            failed.append(script.name)
        runs.append(_results.ScriptRun(
            script=script.stem, date=date, commit=commit, machine=machine, exit=rc,
            rows=_results.read_rows(results / f"{script.stem}.json"),
        ))
    if not runs:
        print(f"no bench script matches {args.names!r}", file=sys.stderr)
        return 2
    if not args.no_docs:
        page = write_docs(runs)
        print(f"\nwrote {page.relative_to(ROOT)} ({sum(len(r['rows']) for r in runs)} figures "
              f"from {len(runs)} scripts; results in {results})")
    if failed:
        print("benchmarks that failed to run: " + ", ".join(failed))
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
