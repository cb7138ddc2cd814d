"""Estimator acceptance benchmark: accuracy by range band, NEES, dropouts, biases, speed.

Printed, from one run:

1. Offline speed: ``visnav-sim`` writes the 60 s ``approach`` bag (seed 1), then
   ``visnav-estimate`` runs over it in ``glsdc``, ``ekf`` and ``ekf_imu`` mode, three
   times each with the modes interleaved (console script, timed from process start to
   exit, and the tool's own time from opening the input bag to closing the output bag;
   medians); the criterion (target >= 100x) is the median throughput of ``ekf_imu``,
   bag data seconds over the tool's own time. The process
   time adds a fixed start-up (interpreter, numpy, numba and its cached kernels, rosbags'
   type store: about 1.5 s whatever the bag's length), printed beside it.
2. ``visnav-report`` on those bags: the seed's Table 7 layout beside the seed's values.
3. Monte Carlo over ``--seeds`` seeds (default 20) on ``approach``, ``flyaround`` and
   ``hold``: one campaign (``visnav_testbed``, a local Dask cluster of one worker per
   core; GLSDC and both EKFs; parameters ``config/<scenario>.yaml`` when shipped, else
   ``approach.yaml``): run-averaged NEES of position+attitude after 5 s with
   its two-sided 95 % chi-square interval, pooled per-axis RMS by band beside the
   predicted 1-sigma, 3-sigma containment (overall and through the dropouts), bias errors
   at t = 40 s against the Table 6 amplitudes.
4. GLSDC from the Table 5 guess (approach.yaml settings, no fallback) on every epoch of
   approach seed 1:
   fraction converged within 10 iterations.
5. PASS/FAIL per acceptance criterion.

GLSDC against OpenCV ``solvePnP`` (SQPNP, ITERATIVE) is measured by ``bench_glsdc.py`` in
the same ``make bench`` run.

Usage: ``python bench/bench_estimator.py [--seeds N] [--scenarios approach,flyaround,hold]``;
exits 0.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np
from _results import fmt, record
from visnav_estimator.glsdc import GlsdcSettings, solve
from visnav_estimator.report import SEED_TABLE7, SOURCES, evaluate
from visnav_sim.scenario import load_scenario
from visnav_sim.world import World
from visnav_testbed.campaign_report import (
    AccuracyView,
    accuracy_view,
    format_view,
    summarize_campaign,
)
from visnav_testbed.runner import run_campaign
from visnav_testbed.spec import campaign_from_dict

from visnav_estimator.config import EstimatorConfig

ROOT = Path(__file__).resolve().parents[1]
PARAMS = ROOT / "src" / "visnav_estimator" / "config" / "approach.yaml"
BIN = Path(sys.executable).parent


def _params(scenario: str) -> Path:
    """The shipped parameter file of a scenario (``config/<scenario>.yaml``) or approach's."""
    own = PARAMS.with_name(f"{scenario}.yaml")
    return own if own.is_file() else PARAMS


def _exe(name: str) -> list[str]:
    path = BIN / name
    return [str(path)] if path.exists() else [sys.executable, "-m", _MODULES[name]]


_MODULES = {"visnav-sim": "visnav_sim.cli", "visnav-estimate": "visnav_estimator.estimate_cli"}


#: visnav-estimate runs per mode; the speed is their median.
SPEED_RUNS = 3

_MODES = ("glsdc", "ekf", "ekf_imu")


def speed_and_table(tmp: Path) -> tuple[dict[str, tuple[float, float]], list[str], dict[str, bool]]:
    """Write the approach bag, run visnav-estimate per mode, print the Table 7 layout."""
    bag = tmp / "approach"
    subprocess.run(
        [*_exe("visnav-sim"), "--scenario", "approach", "--seed", "1", "--out", str(bag)],
        check=True,
        capture_output=True,
    )
    speed: dict[str, tuple[float, float]] = {}
    runs: dict[str, list[tuple[float, float]]] = {mode: [] for mode in _MODES}
    outs = [tmp / f"est_{mode}" for mode in _MODES]
    for _ in range(SPEED_RUNS):  # the modes interleaved, so a slow spell hits them alike
        for mode, out in zip(_MODES, outs, strict=True):
            shutil.rmtree(out, ignore_errors=True)
            start = time.perf_counter()
            res = subprocess.run(
                [*_exe("visnav-estimate"), "--bag", str(bag), "--out", str(out), "--params",
                 str(PARAMS), "--mode", mode],
                check=True,
                capture_output=True,
                text=True,
            )
            wall = time.perf_counter() - start
            loop = float(res.stdout.split(" s for ")[0].rsplit("; ", 1)[1])
            runs[mode].append((wall, loop))
    for mode, timings in runs.items():
        speed[mode] = (
            float(np.median([w for w, _ in timings])), float(np.median([lp for _, lp in timings]))
        )
    print(f"1. offline visnav-estimate over the 60 s approach bag (6001 epochs, 6001 IMU "
          f"samples), median of {SPEED_RUNS} runs per mode, the modes interleaved")
    print(
        f"   {'mode':8s} {'process wall [s]':>17s} {'loop [s]':>9s} {'x real time':>12s}"
        f" {'loop x real time':>17s}   loop of each run [s]"
    )
    for mode, (wall, loop) in speed.items():
        each = " ".join(f"{lp:.2f}" for _, lp in runs[mode])
        print(f"   {mode:8s} {wall:17.2f} {loop:9.2f} {60.0 / wall:12.1f} {60.0 / loop:17.1f}"
              f"   {each}")
    sec = "Offline estimator: `visnav-estimate` over the 60 s approach bag"
    for mode, (wall, loop) in speed.items():
        record(sec, f"{mode}: real-time factor, bag in -> bag out, median of {SPEED_RUNS} "
               "(reference: the whole process, start-up included)",
               f"{60.0 / loop:.1f} x ({fmt(loop, 's')})", f"{60.0 / wall:.1f} x ({fmt(wall, 's')})",
               ">= 100 x" if mode == "ekf_imu" else "",
               60.0 / loop >= 100.0 if mode == "ekf_imu" else None)
    cfg = EstimatorConfig.from_ros_yaml(PARAMS)
    rep = evaluate(outs[1:], bag, cfg.beacons.mean(axis=0))
    for row in rep.rows:
        seed = SEED_TABLE7[row.band]
        for i, src in enumerate(SOURCES):
            record("Accuracy by range band, approach seed 1 (per-axis RMS, seed Table 7 beside)",
                   f"band {row.band}{' m' if row.band != 'dock' else ''}, {src}: position / "
                   "attitude", f"{fmt(row.position.get(src, math.nan), 'm')} / "
                   f"{fmt(row.attitude_deg.get(src, math.nan), 'deg')}",
                   f"{seed[0][i]:g} m / {seed[1][i]:g} deg (seed)")
    print("\n2. visnav-report, approach seed 1 (GLSDC column from the ekf bag's glsdc/pose)")
    print("   " + rep.text.replace("\n", "\n   "))
    return speed, rep.text.splitlines(), {"consistent": rep.consistent}


def glsdc_table5(seed: int = 1) -> tuple[float, float, int]:
    """Cold GLSDC from the Table 5 guess (no fallback) on every epoch with >= 4 beacons."""
    sc = load_scenario("approach")
    world = World(sc, seed=seed)
    ids = sc.beacon_ids.tolist()
    pos = np.asarray(sc.beacon_positions)
    # The estimator's own GLSDC settings (approach.yaml), without the closed-form fallback.
    cfg = EstimatorConfig.from_ros_yaml(PARAMS)
    settings = GlsdcSettings(
        max_iterations=cfg.max_iterations, tolerance=cfg.tolerance,
        max_condition=cfg.max_condition_number, fallback=False,
    )
    conv = within = n = 0
    for k in range(world.n_epochs):
        los = world.epoch(k).los
        if los.beacon_ids.size < 4:
            continue
        rows = [ids.index(int(i)) for i in los.beacon_ids]
        r = solve(los.vectors, los.sigma, pos[rows], None, settings)
        n += 1
        conv += int(r.converged)
        within += int(r.converged and r.iterations <= 10)
    return conv / n, within / n, n


def criteria(name: str, mc: AccuracyView) -> list[tuple[str, bool, str]]:
    """PASS/FAIL of the acceptance bullets on one scenario's Monte Carlo."""
    out: list[tuple[str, bool, str]] = []
    g, e, i = mc.band_rms["glsdc"], mc.band_rms["ekf"], mc.band_rms["ekf_imu"]
    gs = mc.band_sigma["glsdc"]
    bands = [b for b in g if math.isfinite(g[b][0])]
    worst = max(max(abs(g[b][k] / gs[b][k] - 1.0) for k in (0, 1)) for b in bands)
    out.append(
        (
            f"{name}: GLSDC RMS within 10 % of its predicted 1-sigma in every band",
            worst <= 0.10,
            f"worst deviation {100 * worst:.1f} %",
        )
    )
    ratio = max(max(e[b][k] / g[b][k] for k in (0, 1)) for b in bands)
    detail = ", ".join(f"{b}: {e[b][0] / g[b][0]:.2f}/{e[b][1] / g[b][1]:.2f}" for b in bands)
    out.append(
        (f"{name}: zero-accel EKF RMS <= 0.2 x GLSDC in every band (pos/att)", ratio <= 0.2, detail)
    )
    ok = all(i[b][k] <= e[b][k] for b in bands for k in (0, 1))
    detail = ", ".join(f"{b}: {i[b][0] / e[b][0]:.2f}/{i[b][1] / e[b][1]:.2f}" for b in bands)
    out.append((f"{name}: IMU EKF RMS <= zero-accel EKF in every band (pos/att)", ok, detail))
    if mc.dropout_within_3sigma.get("ekf_imu") is not None and not math.isnan(
        mc.dropout_within_3sigma["ekf_imu"]
    ):
        f = mc.dropout_within_3sigma["ekf_imu"]
        out.append(
            (
                f"{name}: IMU EKF within 3 sigma >= 99 % through the dropouts",
                f >= 0.99,
                f"{100 * f:.2f} %",
            )
        )
    f = mc.within_3sigma["ekf_imu"]
    out.append((f"{name}: IMU EKF within 3 sigma >= 99 % after 5 s", f >= 0.99, f"{100 * f:.2f} %"))
    if "ekf_imu" in mc.bias_error_at:
        b = mc.bias_error_at["ekf_imu"]
        out.append(
            (
                f"{name}: bias errors < 10 % of Table 6 amplitudes at t = 40 s",
                bool(np.all(b < 0.10)),
                f"worst {100 * float(np.max(b)):.1f} %",
            )
        )
    for m, r in mc.nees.items():
        out.append(
            (
                f"{name}: {m} NEES (pos+att, t > 5 s) in its 95 % interval",
                r.inside,
                f"{r.value:.3f} in [{r.interval[0]:.3f}, {r.interval[1]:.3f}]",
            )
        )
    return out


def main() -> int:
    """Run the benchmark; always exits 0 (the verdicts are printed)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--scenarios", default="approach,flyaround,hold")
    args = ap.parse_args()
    verdicts: list[tuple[str, bool, str]] = []
    with tempfile.TemporaryDirectory(prefix="bench_estimator_") as tmp:
        speed, _, _ = speed_and_table(Path(tmp))
    wall, loop = speed["ekf_imu"]
    verdicts.append(
        (
            "visnav-estimate ekf_imu >= 100x real time over the approach bag",
            60.0 / loop >= 100.0,
            f"{60.0 / loop:.1f}x bag in -> bag out ({loop:.3f} s); whole process "
            f"{60.0 / wall:.1f}x ({wall:.2f} s, {wall - loop:.2f} s of it start-up)",
        )
    )
    names = args.scenarios.split(",")
    campaign = campaign_from_dict(
        {
            "name": "bench-estimator",
            "scenarios": names,
            "modes": list(_MODES),
            "seeds": {"first": 0, "count": args.seeds},
        }
    )
    with tempfile.TemporaryDirectory(prefix="bench_estimator_mc_") as tmp:
        start = time.perf_counter()
        run = run_campaign(campaign, Path(tmp), progress=None)
        summary = summarize_campaign(Path(tmp))
    print(
        f"\n3. Monte Carlo campaign: {run.ran} cases on {run.workers} workers, "
        f"{time.perf_counter() - start:.0f} s"
    )
    for name in names:
        mc = accuracy_view(summary, name)
        print(f"\n   {name}, parameters {_params(name).name}")
        print("   " + format_view(mc).replace("\n", "\n   "))
        verdicts += criteria(name, mc)
    conv, within, n = glsdc_table5()
    print(
        f"\n4. GLSDC from the Table 5 guess, no fallback, approach seed 1: {n} epochs, "
        f"{100 * conv:.2f} % converged, {100 * within:.2f} % within 10 iterations"
    )
    verdicts.append(
        (
            "GLSDC from Table 5 converges in <= 10 iterations in >= 99 % of epochs",
            within >= 0.99,
            f"{100 * within:.2f} %",
        )
    )
    print("\n5. acceptance")
    for text, ok, detail in verdicts:
        print(f"   {'PASS' if ok else 'FAIL'}  {text}: {detail}")
        record(f"Estimator acceptance (Monte Carlo over {args.seeds} seeds per scenario)", text,
               detail, "", "", ok)
    return 0


if __name__ == "__main__":
    sys.exit(main())
