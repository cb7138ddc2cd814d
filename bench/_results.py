"""Benchmark results: each bench script records its figures, ``run_all.py`` renders them.

A bench script calls :func:`record` for every figure it prints, with the figure's
side-by-side reference (what it is compared with in the same run: the generic path, the
seed's value, the floor, ...) and its target. When the environment variable
:data:`RESULTS_ENV` names a directory (``run_all.py`` sets it), the rows go to
``<dir>/<script>.json``; without it :func:`record` does nothing, so a script run on its
own only prints.

``run_all.py`` then merges the run's files into ``docs/performance.json`` (one entry per
script: machine, date, commit, exit status, rows; a script not run keeps its previous
entry) and renders ``docs/performance.md`` from it with :func:`render`, deterministically:
the same data give the same bytes, and a rerun changes only figures, dates and commits.
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import sys
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, TypedDict

#: Environment variable naming the run's results directory.
RESULTS_ENV = "VISNAV_BENCH_RESULTS"

#: The columns of a row, in table order.
COLUMNS = ("what", "measured", "reference", "target", "verdict")


class Row(TypedDict):
    """One recorded figure."""

    section: str
    what: str
    measured: str
    reference: str
    target: str
    verdict: str


class ScriptRun(TypedDict):
    """One script's entry in ``performance.json``."""

    script: str
    date: str
    commit: str
    machine: str
    exit: int
    rows: list[Row]


def fmt(value: float, unit: str = "", digits: int = 3) -> str:
    """``value`` to ``digits`` significant digits with its unit: ``4.41 s``, ``20.5 µs``,
    ``12,345 µs``; below 1e-3 and from 1e5 on in powers of ten, ``2.06e6 points/s``."""
    if not math.isfinite(value):
        text = "n/a"
    elif value != 0 and (abs(value) >= 1e5 or abs(value) < 1e-3):
        mantissa, exponent = f"{value:.{max(digits - 1, 0)}e}".split("e")
        text = f"{mantissa}e{int(exponent)}"
    else:
        decimals = max(digits - 1 - math.floor(math.log10(abs(value))), 0) if value else 0
        text = f"{value:,.{decimals}f}"
    return f"{text} {unit}".rstrip()


def verdict(ok: bool | None) -> str:
    """``met`` / ``NOT met`` (empty for a figure without a target)."""
    return "" if ok is None else ("met" if ok else "NOT met")


def _script_name() -> str:
    return Path(sys.argv[0]).stem or "interactive"


def record(
    section: str,
    what: str,
    measured: str,
    reference: str = "",
    target: str = "",
    ok: bool | None = None,
    script: str | None = None,
) -> None:
    """Record one figure of the running bench script (a no-op outside ``run_all.py``).

    Args:
        section: the table it belongs in (scripts may record several).
        what: the quantity, with its conditions.
        measured: the figure, formatted with its unit.
        reference: the side-by-side reference of the same run, or the seed's value.
        target: the requirement, as text.
        ok: whether the target is met (``None``: no target).
        script: the file's stem (default: the running script's).
    """
    directory = os.environ.get(RESULTS_ENV)
    if not directory:
        return
    name = script or _script_name()
    path = Path(directory) / f"{name}.json"
    rows: list[dict[str, str]] = []
    if path.is_file():
        rows = json.loads(path.read_text(encoding="utf-8"))
    rows.append({"section": section, "what": what, "measured": measured,
                 "reference": reference, "target": target, "verdict": verdict(ok)})
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(rows, ensure_ascii=False, indent=1) + "\n", encoding="utf-8")
    tmp.replace(path)


def _row(r: Mapping[str, Any]) -> Row:
    return Row(section=str(r["section"]), what=str(r["what"]), measured=str(r["measured"]),
               reference=str(r["reference"]), target=str(r["target"]),
               verdict=str(r["verdict"]))


def read_rows(path: Path) -> list[Row]:
    """The rows a script recorded (empty when it recorded none)."""
    if not path.is_file():
        return []
    raw: Any = json.loads(path.read_text(encoding="utf-8"))
    return [_row(r) for r in raw]


def machine() -> str:
    """CPU model and logical cores of this machine, and its OS and Python."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8").splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (f"{model}, {os.cpu_count()} logical cores, {platform.system()} "
            f"{platform.release()}, Python {platform.python_version()}")


def commit(repo: Path) -> str:
    """Short commit of ``repo``'s HEAD, ``+dirty`` when tracked files changed; ``unknown``."""
    try:
        head = subprocess.run(["git", "-C", str(repo), "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(repo), "status", "--porcelain",
                                "--untracked-files=no"],
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def now() -> str:
    """The current UTC time, to the minute."""
    return datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")


def load_runs_text(text: str) -> dict[str, ScriptRun]:
    """The runs of a ``performance.json`` text: script -> its last run."""
    raw: Any = json.loads(text)
    return {str(k): ScriptRun(script=str(v["script"]), date=str(v["date"]),
                              commit=str(v["commit"]), machine=str(v["machine"]),
                              exit=int(v["exit"]), rows=[_row(r) for r in v["rows"]])
            for k, v in raw.items()}


def load_runs(path: Path) -> dict[str, ScriptRun]:
    """``performance.json``: script -> its last run (empty when there is none yet)."""
    if not path.is_file():
        return {}
    return load_runs_text(path.read_text(encoding="utf-8"))


def dump_runs(runs: Mapping[str, ScriptRun]) -> str:
    """``performance.json``'s text: scripts sorted, stable formatting."""
    return json.dumps({k: runs[k] for k in sorted(runs)}, ensure_ascii=False, indent=1) + "\n"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ").strip()


HEADER = """\
# Performance

<!-- Generated by `make bench` (bench/run_all.py) from docs/performance.json; do not edit.
     A rerun changes the figures, dates and commits, not the layout. -->

Every figure below was measured by the benchmark script named in its section's heading,
in the run that the table of runs dates; the *reference* column is what the same run
measured side by side (the generic path, the floor, another solver) or the seed's value,
and the *target* is the requirement. `make bench` runs every script and rewrites this
file; `bench/run_all.py NAME ...` runs the scripts it names (`calibration` is
`bench_calibration.py`) and rewrites their sections only. The benchmarks share the
machine's cores with whatever else runs, so timings of one run are noisy: compare figures
within a run.
"""


def render(runs: Mapping[str, ScriptRun]) -> str:
    """``performance.md`` from the runs: the table of runs, then one table per section."""
    lines = [HEADER, "## Runs", "",
             "| script | date | commit | machine | exit |", "|---|---|---|---|---|"]
    for name in sorted(runs):
        r = runs[name]
        lines.append(f"| `{r['script']}.py` | {r['date']} | `{r['commit']}` | "
                     f"{_cell(r['machine'])} | {r['exit']} |")
    for name in sorted(runs):
        r = runs[name]
        sections: dict[str, list[Row]] = {}
        for row in r["rows"]:
            sections.setdefault(row["section"], []).append(row)
        if not sections:
            lines += ["", f"## `{name}.py`", "", "(no figures recorded: see its exit status)"]
        for section, rows in sections.items():
            lines += ["", f"## {_cell(section)} (`{name}.py`)", "",
                      "| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
            for row in rows:
                cells = (row["what"], row["measured"], row["reference"], row["target"],
                         row["verdict"])
                lines.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return "\n".join(lines) + "\n"


def merge(previous: Mapping[str, ScriptRun], new: Sequence[ScriptRun]) -> dict[str, ScriptRun]:
    """The previous runs with the scripts of this run replaced."""
    out = dict(previous)
    for r in new:
        out[r["script"]] = r
    return out
