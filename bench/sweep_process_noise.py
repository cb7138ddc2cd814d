"""Process-noise sweeps behind the accuracy limits the README states (issue 4).

Every seed's world is simulated once (:func:`visnav_estimator.monte_carlo.prepare_seed`)
and run through each setting (:func:`~visnav_estimator.monte_carlo.run_seed`); the seeds
of a setting are pooled exactly as ``bench_estimator.py`` pools its Monte Carlo
(:func:`~visnav_estimator.monte_carlo.pool_runs`: epochs after 5 s, per-axis RMS by range
band, run-averaged NEES of position+attitude with its two-sided 95 % interval). Each
setting changes only the named parameters of the scenario's shipped parameter file.

1. ``approach``, zero-acceleration EKF, ``q_velocity`` x ``q_rate``: its RMS over
   GLSDC's per band, position / attitude (target <= 0.2 in every band); below each
   setting the same for ``flyaround`` (which uses the approach parameters) and the NEES
   of the ``waypoints`` template (timed poses joined by splines: a maneuvering path).
2. ``hold``, VisNav/IMU EKF, ``q_accel_bias`` x ``q_gyro_bias``: its RMS over the
   zero-acceleration EKF's (``hold.yaml``) per band (target <= 1 in every band).
3. ``hold``, zero-acceleration EKF, ``q_velocity`` (``q_rate`` in the shipped ratio):
   its RMS over GLSDC's and the shipped IMU filter's RMS over its own, per band, and its
   NEES: whether some tuning of the zero-acceleration filter meets both hold targets, and
   whether that tuning is consistent.

A setting is marked ``*`` when it meets the part's target in every band and its NEES lies
inside the interval. The shipped setting is marked ``(shipped)``.

Usage: ``python bench/sweep_process_noise.py [--seeds N] [--jobs J] [--parts 1,2,3]``
(defaults: 5 seeds, 2 processes, all parts: about 5 minutes on 2 cores, 20 with
``--seeds 20``); exits 0.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from visnav_estimator.monte_carlo import (
    ModeRun,
    MonteCarloResult,
    pool_runs,
    prepare_seed,
    run_seed,
)
from visnav_sim.scenario import load_scenario
from visnav_sim.world import World

from visnav_estimator.config import EstimatorConfig

CONFIG = Path(__file__).resolve().parents[1] / "src" / "visnav_estimator" / "config"


class Setting(NamedTuple):
    """One run of a part: its label, scenario, filter mode and parameter changes."""

    part: int
    scenario: str
    mode: str
    updates: tuple[tuple[str, float], ...]

    @property
    def label(self) -> str:
        return " ".join(f"{k}={v:g}" for k, v in self.updates)


def _config(scenario: str) -> EstimatorConfig:
    own = CONFIG / f"{scenario}.yaml"
    return EstimatorConfig.from_ros_yaml(own if own.is_file() else CONFIG / "approach.yaml")


def settings(parts: Sequence[int]) -> list[Setting]:
    """The settings of the chosen parts (the shipped ones included)."""
    out: list[Setting] = []
    if 1 in parts:
        grid = [(qv, qr) for qv in (1e-3, 3e-3, 1e-2, 3e-2) for qr in (1e-5, 3e-5, 1e-4, 3e-4)]
        for scenario in ("approach", "flyaround", "waypoints"):
            for qv, qr in [(1e-4, 1e-6), (3e-4, 3e-6), *grid]:
                out.append(Setting(1, scenario, "ekf", (("q_velocity", qv), ("q_rate", qr))))
    if 2 in parts or 3 in parts:
        # the hold references: the shipped zero-acceleration and IMU filters
        out.append(Setting(2, "hold", "ekf", ()))
        out.append(Setting(2, "hold", "ekf_imu", ()))
    if 2 in parts:
        for qa in (1e-6, 3e-6, 1e-5, 3e-5, 1e-4):
            for qg in (1e-8, 1e-7, 1e-6):
                out.append(
                    Setting(2, "hold", "ekf_imu", (("q_accel_bias", qa), ("q_gyro_bias", qg)))
                )
    if 3 in parts:
        base = _config("hold")
        ratio = base.q_rate / base.q_velocity
        for qv in (1e-5, 2e-5, 5e-5, 1e-4, 1e-3, 1e-2):
            out.append(
                Setting(3, "hold", "ekf", (("q_velocity", qv), ("q_rate", qv * ratio)))
            )
    return out


def _run_seed(job: tuple[str, int, list[Setting]]) -> tuple[str, list[dict[str, ModeRun]]]:
    scenario, seed, todo = job
    prepared = prepare_seed(scenario, seed)
    base = _config(scenario)
    results = []
    for s in todo:
        runs, _ = run_seed(prepared, base.with_updates(**dict(s.updates)), (s.mode,))
        results.append(runs)
    return scenario, results


def _bands(mc: MonteCarloResult, source: str) -> dict[str, tuple[float, float]]:
    return {b: v for b, v in mc.band_rms[source].items() if math.isfinite(v[0])}


def _ratios(
    num: dict[str, tuple[float, float]], den: dict[str, tuple[float, float]]
) -> dict[str, tuple[float, float]]:
    return {b: (num[b][0] / den[b][0], num[b][1] / den[b][1]) for b in num if b in den}


def _row(label: str, ratios: dict[str, tuple[float, float]], mc: MonteCarloResult, mode: str,
         target: float) -> str:
    nees = mc.nees[mode]
    ok = all(p <= target and a <= target for p, a in ratios.values()) and nees.inside
    cells = " ".join(f"{p:5.2f}/{a:4.2f}" for p, a in ratios.values())
    return (
        f"{'*' if ok else ' '} {label:38s} {cells}   NEES {nees.value:6.2f} "
        f"[{nees.interval[0]:.2f}, {nees.interval[1]:.2f}]"
    )


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--parts", default="1,2,3")
    args = p.parse_args(argv)
    parts = [int(x) for x in args.parts.split(",")]
    todo = settings(parts)
    seeds = list(range(args.seeds))
    scenarios = sorted({s.scenario for s in todo})
    jobs = [(sc, seed, [s for s in todo if s.scenario == sc]) for sc in scenarios for seed in seeds]
    start = time.perf_counter()
    with multiprocessing.get_context("fork").Pool(args.jobs) as pool:
        done = pool.map(_run_seed, jobs, chunksize=1)
    per: dict[Setting, list[dict[str, ModeRun]]] = {}
    for sc, results in done:
        for s, runs in zip([s for s in todo if s.scenario == sc], results, strict=True):
            per.setdefault(s, []).append(runs)
    worlds = {sc: World(load_scenario(sc), seed=0) for sc in scenarios}
    mcs: dict[Setting, MonteCarloResult] = {
        s: pool_runs(s.scenario, seeds, runs, worlds[s.scenario], (s.mode,), {s.mode: 0.0})
        for s, runs in per.items()
    }
    print(f"process-noise sweeps, {len(seeds)} seeds, {len(todo)} settings, "
          f"{time.perf_counter() - start:.0f} s")

    def header(title: str, mc: MonteCarloResult, source: str) -> None:
        print(f"\n{title}")
        print(f"  {'setting':38s} " + " ".join(f"{b:>10s}" for b in _bands(mc, source))
              + "   (position/attitude)")

    if 1 in parts:
        shipped = _config("approach")
        rows = [s for s in todo if s.part == 1 and s.scenario == "approach"]
        header("1. approach, zero-acceleration EKF RMS / GLSDC RMS (target <= 0.2); below "
               "each, the flyaround's (same parameters) and the NEES of the waypoints "
               "template", mcs[rows[0]], "glsdc")
        for s in rows:
            mc = mcs[s]
            mark = " (shipped)" if dict(s.updates) == {
                "q_velocity": shipped.q_velocity, "q_rate": shipped.q_rate} else ""
            print(_row(s.label + mark, _ratios(_bands(mc, "ekf"), _bands(mc, "glsdc")), mc,
                       "ekf", 0.2))
            fly = mcs[s._replace(scenario="flyaround")]
            wp = mcs[s._replace(scenario="waypoints")].nees["ekf"]
            fr = _ratios(_bands(fly, "ekf"), _bands(fly, "glsdc"))
            fn = fly.nees["ekf"]
            print("    flyaround " + " ".join(f"{b} {p:.2f}/{a:.2f}" for b, (p, a) in fr.items())
                  + f"  NEES {fn.value:.2f}{'' if fn.inside else ' outside'};"
                  f"  waypoints NEES {wp.value:.2f}{'' if wp.inside else ' outside'}")
    if 2 in parts or 3 in parts:
        za = mcs[Setting(2, "hold", "ekf", ())]
        imu = mcs[Setting(2, "hold", "ekf_imu", ())]
    if 2 in parts:
        shipped = _config("hold")
        header("2. hold, IMU EKF RMS / zero-acceleration EKF RMS (hold.yaml; target <= 1)",
               za, "ekf")
        for s in [x for x in todo if x.part == 2 and x.updates]:
            mc = mcs[s]
            mark = " (shipped)" if dict(s.updates) == {
                "q_accel_bias": shipped.q_accel_bias, "q_gyro_bias": shipped.q_gyro_bias} else ""
            print(_row(s.label + mark, _ratios(_bands(mc, "ekf_imu"), _bands(za, "ekf")), mc,
                       "ekf_imu", 1.0))
    if 3 in parts:
        header("3. hold, zero-acceleration EKF: its RMS / GLSDC (target <= 0.2), then the "
               "shipped IMU EKF's RMS / its RMS (target <= 1)", za, "ekf")
        imu_b = _bands(imu, "ekf_imu")
        for s in [Setting(2, "hold", "ekf", ()), *[x for x in todo if x.part == 3]]:
            mc = mcs[s]
            own = _bands(mc, "ekf")
            to_glsdc = _ratios(own, _bands(mc, "glsdc"))
            imu_over = _ratios(imu_b, own)
            both = all(p <= 0.2 and a <= 0.2 for p, a in to_glsdc.values()) and all(
                p <= 1.0 and a <= 1.0 for p, a in imu_over.values()
            )
            nees = mc.nees["ekf"]
            cells = " ".join(f"{p:5.2f}/{a:4.2f}" for p, a in to_glsdc.values())
            cells2 = " ".join(f"{p:5.2f}/{a:4.2f}" for p, a in imu_over.values())
            label = s.label or "(shipped hold.yaml)"
            print(f"{'*' if both and nees.inside else ' '} {label:38s} {cells} | IMU/it "
                  f"{cells2}   NEES {nees.value:6.2f} [{nees.interval[0]:.2f}, "
                  f"{nees.interval[1]:.2f}]{'' if nees.inside else ' outside'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
