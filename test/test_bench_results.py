"""The benchmark results API (bench/_results.py) and docs/performance.md's renderer.

docs/performance.md is written by ``make bench`` only: it must equal the rendering of
docs/performance.json, the rendering must be deterministic, and a rerun with other
figures must change the figures (and the runs' dates and commits), never the layout.
"""

from __future__ import annotations

import importlib
import json
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "bench"


@pytest.fixture(scope="module")
def results() -> ModuleType:
    sys.path.insert(0, str(BENCH))
    try:
        return importlib.import_module("_results")
    finally:
        sys.path.remove(str(BENCH))


def _runs(results: ModuleType, measured: tuple[str, str, str], date: str) -> dict[str, dict]:
    def row(section: str, what: str, value: str, ref: str, target: str, ok: str) -> dict:
        return {"section": section, "what": what, "measured": value, "reference": ref,
                "target": target, "verdict": ok}

    return results.merge({}, [
        {"script": "bench_sim", "date": date, "commit": "abc1234", "machine": "CPU X, 2 cores",
         "exit": 0, "rows": [
             row("Simulator speed", "approach bag", measured[0], "", "< 20 s", "met"),
             row("Simulator speed", "truth_at batched", measured[1], "0.5 s", "", ""),
         ]},
        {"script": "bench_driver", "date": date, "commit": "abc1234",
         "machine": "CPU X, 2 cores", "exit": 0, "rows": [
             row("Serial | parser", "throughput", measured[2], "", ">= 50,000 frames/s", "met"),
         ]},
    ])


def test_fmt_and_verdict(results: ModuleType) -> None:
    assert results.fmt(4.4123, "s") == "4.41 s"
    assert results.fmt(323456.0, "frames/s") == "3.23e5 frames/s"
    assert results.fmt(12345.0, "µs") == "12,345 µs"
    assert results.fmt(20.46, "µs") == "20.5 µs"
    assert results.fmt(0.0123, "m") == "0.0123 m"
    assert results.fmt(2.5e-4, "m") == "2.50e-4 m"
    assert results.fmt(1.43e7, "points/s") == "1.43e7 points/s"
    assert results.fmt(float("nan"), "m") == "n/a m"
    assert results.fmt(0.0) == "0"
    assert (results.verdict(True), results.verdict(False), results.verdict(None)) == (
        "met", "NOT met", "")


def test_record_is_a_no_op_alone_and_appends_under_run_all(
    results: ModuleType, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv(results.RESULTS_ENV, raising=False)
    results.record("s", "w", "1 s", script="bench_x")
    assert not list(tmp_path.iterdir())
    monkeypatch.setenv(results.RESULTS_ENV, str(tmp_path / "run"))
    results.record("speed", "bag", "4.41 s", "", "< 20 s", True, script="bench_x")
    results.record("speed", "world", "0.2 s", "0.9 s", script="bench_x")
    rows = results.read_rows(tmp_path / "run" / "bench_x.json")
    assert [(r["what"], r["measured"], r["reference"], r["verdict"]) for r in rows] == [
        ("bag", "4.41 s", "", "met"), ("world", "0.2 s", "0.9 s", "")]
    assert results.read_rows(tmp_path / "run" / "missing.json") == []


def test_render_is_deterministic_and_round_trips_through_json(results: ModuleType) -> None:
    runs = _runs(results, ("4.41 s", "0.01 s", "323,456 frames/s"), "2026-12-18 14:00 UTC")
    page = results.render(runs)
    assert page == results.render(runs)
    assert page == results.render(results.load_runs_text(results.dump_runs(runs)))
    assert results.dump_runs(runs) == results.dump_runs(json.loads(results.dump_runs(runs)))
    # sections in script order, each table with its header; a | in a cell is escaped
    assert page.index("(`bench_driver.py`)") < page.index("(`bench_sim.py`)")
    assert "## Serial \\| parser (`bench_driver.py`)" in page
    assert "| approach bag | 4.41 s |  | < 20 s | met |" in page
    assert page.count("| what | measured | reference | target | verdict |") == 2


def test_a_rerun_changes_only_figures_dates_and_commits(results: ModuleType) -> None:
    before = results.render(
        _runs(results, ("4.41 s", "0.01 s", "323,456 frames/s"), "2026-12-18 14:00 UTC"))
    after_runs = _runs(results, ("5.02 s", "0.02 s", "298,001 frames/s"), "2026-12-19 09:30 UTC")
    for r in after_runs.values():
        r["commit"] = "def5678"
    after = results.render(after_runs)
    a, b = before.splitlines(), after.splitlines()
    assert len(a) == len(b)
    changed = [(x, y) for x, y in zip(a, b, strict=True) if x != y]
    assert len(changed) == 5  # two run rows, three figures
    for x, y in changed:
        assert x.startswith("| ") and y.startswith("| ")
        cx, cy = x.split(" | "), y.split(" | ")
        assert len(cx) == len(cy)
        assert sum(p != q for p, q in zip(cx, cy, strict=True)) <= 2  # date + commit, or figure


def test_merge_keeps_the_scripts_not_run(results: ModuleType, tmp_path: Path) -> None:
    sys.path.insert(0, str(BENCH))
    try:
        run_all = importlib.import_module("run_all")
    finally:
        sys.path.remove(str(BENCH))
    runs = _runs(results, ("4.41 s", "0.01 s", "323,456 frames/s"), "2026-12-18 14:00 UTC")
    run_all.write_docs(list(runs.values()), tmp_path)
    first = (tmp_path / "performance.md").read_text(encoding="utf-8")
    new_sim = dict(runs["bench_sim"], date="2026-12-19 09:30 UTC", exit=1, rows=[])
    run_all.write_docs([new_sim], tmp_path)
    merged = results.load_runs(tmp_path / "performance.json")
    assert merged["bench_driver"] == runs["bench_driver"]
    assert merged["bench_sim"]["exit"] == 1 and merged["bench_sim"]["rows"] == []
    second = (tmp_path / "performance.md").read_text(encoding="utf-8")
    assert "323,456 frames/s" in first and "323,456 frames/s" in second
    assert "4.41 s" in first and "4.41 s" not in second
    assert "(no figures recorded: see its exit status)" in second


def test_committed_page_is_the_rendering_of_its_data(results: ModuleType) -> None:
    data = ROOT / "docs" / "performance.json"
    page = ROOT / "docs" / "performance.md"
    assert page.read_text(encoding="utf-8") == results.render(results.load_runs(data)), (
        "docs/performance.md was edited by hand or not regenerated: run bench/run_all.py")


def test_run_all_rejects_a_name_that_matches_no_script(tmp_path: Path) -> None:
    res = subprocess.run([sys.executable, str(BENCH / "run_all.py"), "no_such_bench",
                          "--results", str(tmp_path)], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 2
    assert "no bench script matches ['no_such_bench']" in res.stderr
