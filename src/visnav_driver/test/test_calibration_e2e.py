"""End to end: lab-fitted calibration → emulator bytes → DriverCore → GLSDC (issue 6).

A short segment of the ``approach`` scenario, 5–10 m from the beacon centroid (about
520 epochs at 100 Hz), goes the whole way a real sensor's data goes: the emulator's
MEASUREMENT frames (four PSD terminal voltages per sample), the driver's processing core
(eq. 2.11, calibration, LOS and sigma, cycle assembly) and a warm-started GLSDC solve per
epoch. Runs, all with the same flight seed (so the same voltage-noise draws), the same
``σ(r)`` (hence equal GLSDC weights) and beacon powers held at the ideal level:

* ``ideal``: the PSD without distortion (fisheye, radial, cross-coupling, ripples and
  offset zero, gains 1) and the exact linear map;
* ``two-step`` (seed grid 12 × 12) and ``two-step 30x30``: the true distorted PSD with the
  two-step model fitted on a simulated lab data set (0.99° grid, 6697 points × 200
  samples) and read back from its calibration file, as the driver loads it;
* ``linear``: the distorted PSD with only the driver's default linear map.

``bench/bench_calibration_e2e.py`` runs the whole approach by range band. On this segment
the RMS ratios to ``ideal`` (position, attitude) are 1.08, 1.06 (30 × 30), 1.30, 1.29
(12 × 12) and 4.5, 11.9 (linear) for the seed used here, and within ±0.03 of these
(linear ±0.3) over flight seeds 0–4; a perfect calibration (the true map inverted) gives
1.05–1.07, the noise the fisheye lens adds off the axis. The bounds below leave room
for that spread.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import pytest
from visnav_driver.assembler import LineOfSightModel
from visnav_driver.calibrate_cli import operational_sigma, with_sigma
from visnav_driver.calibration import (
    Calibration,
    LinearCalibration,
    fit_two_step,
    load_calibration,
    save_calibration,
)
from visnav_driver.calibration.dataset import LabDataset
from visnav_driver.core import DriverCore, DriverCounters
from visnav_driver.settings import DEFAULT_VOLTAGE_SCALE
from visnav_estimator.glsdc import solve
from visnav_msgs_py.attitude import attitude_error_angle
from visnav_sim.emulator import EmulatedSensor
from visnav_sim.lab import LabSet, LabSettings, run_lab
from visnav_sim.psd import TrueDistortion
from visnav_sim.scenario import Scenario, load_scenario
from visnav_sim.trajectory import truth_at
from visnav_sim.world import World

FloatArray = npt.NDArray[np.float64]

SEED = 2026
LAB_SEED = 7026  # run_lab's streams would coincide with the world's for an equal seed
RANGE_LO, RANGE_HI = 5.0, 10.0  # m, beacon-centroid range of the segment


class Segment(NamedTuple):
    """One run over the segment.

    Attributes:
        pos: per-axis RMS position error, m.
        att: per-axis RMS attitude error, rad.
        solved: epochs GLSDC solved.
        counters: the driver core's counters after the run.
    """

    pos: float
    att: float
    solved: int
    counters: DriverCounters


def _undistorted(scenario: Scenario) -> Scenario:
    psd = dataclasses.replace(
        scenario.psd,
        offset=(0.0, 0.0),
        fisheye=0.0,
        radial=(0.0, 0.0),
        gain=(1.0, 1.0),
        cross_coupling=(0.0, 0.0),
        ripples=(),
    )
    return dataclasses.replace(scenario, psd=psd)


def _dataset(s: LabSet, f: float) -> LabDataset:
    return LabDataset(
        s.name,
        f,
        np.column_stack((s.y, s.z)),
        np.column_stack((s.v_y, s.v_z)),
        np.column_stack((s.sigma_v_y, s.sigma_v_z)),
        s.n_samples,
        s.range_m,
        np.column_stack((s.azimuth_deg, s.elevation_deg)),
    )


def _lab_two_step(scenario: Scenario, directory: Path) -> tuple[Calibration, Calibration]:
    """Two-step 12 × 12 and 30 × 30 fits of one lab data set, through their files."""
    dist = TrueDistortion.from_scenario(scenario)
    f = dist.f
    cal_s, val_s = run_lab(dist, LabSettings(), seed=LAB_SEED)
    cal, val = _dataset(cal_s, f), _dataset(val_s, f)
    coarse = fit_two_step(cal.v, cal.yz, f, cal.weights(), grid=(12, 12))
    fine = fit_two_step(cal.v, cal.yz, f, cal.weights(), grid=(30, 30))
    sigma = operational_sigma(coarse.global_map, val, coarse.apply(val.v) - val.yz)
    out = []
    for name, two in (("coarse", coarse), ("fine", fine)):
        path = directory / f"{name}.json"
        save_calibration(with_sigma(two, sigma, {"data": "test lab"}), path)
        out.append(load_calibration(path, f))
    return out[0], out[1]


def _drive(world: World, calibration: LineOfSightModel, start: int, stop: int) -> Segment:
    """Epochs ``start..stop-1``: emulator bytes → DriverCore → warm-started GLSDC."""
    sc = world.scenario
    ids = sc.beacon_ids.astype(np.int64)
    order = np.argsort(ids)
    positions = np.asarray(sc.beacon_positions, dtype=np.float64)
    power = np.clip(world.batch.power, sc.energy.min_power, 1.0)
    sensor = EmulatedSensor(world, start)
    core = DriverCore(calibration, ids.tolist(), None, sc.sensor_frame, "sensor")
    core.link_up(0)
    x0: tuple[FloatArray, FloatArray] | None = None
    t_mid, p_est, s_est = [], [], []
    for k in range(start, stop):
        sensor.power[:] = power[k]
        for los in core.feed(sensor.next_cycle(), round(float(world.batch.t[k]) * 1e9)).los:
            rows = order[np.searchsorted(ids[order], los.beacon_ids.astype(np.int64))]
            res = solve(los.vectors, los.sigma, positions[rows], x0)
            if not res.converged:
                x0 = None
                continue
            x0 = (res.p, res.sigma)
            t_mid.append(los.stamp * 1e-9 + float(np.mean(los.t_offset)))
            p_est.append(res.p)
            s_est.append(res.sigma)
    truth = truth_at(sc, np.asarray(t_mid))
    dp = np.asarray(p_est) - truth.p
    dth = attitude_error_angle(np.asarray(s_est), truth.sigma)
    return Segment(
        pos=math.sqrt(float(np.mean(np.sum(dp * dp, axis=1))) / 3.0),
        att=math.sqrt(float(np.mean(dth * dth)) / 3.0),
        solved=len(t_mid),
        counters=core.counters,
    )


@pytest.fixture(scope="module")
def segment_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Segment]:
    sc = load_scenario("approach")
    distorted = World(sc, SEED)
    ideal = World(_undistorted(sc), SEED)
    rng_c = np.linalg.norm(distorted.truth_all.p - sc.beacon_centroid, axis=1)
    k = np.flatnonzero((rng_c >= RANGE_LO) & (rng_c <= RANGE_HI))
    start, stop = int(k[0]), int(k[-1]) + 1
    coarse, fine = _lab_two_step(sc, tmp_path_factory.mktemp("calibration_e2e"))
    f = sc.sensor.focal_length
    linear = LinearCalibration(f, f * math.tan(math.radians(45.0)) / 0.7, (0.0, 0.0), coarse.sigma)
    return {
        "ideal": _drive(ideal, linear, start, stop),
        "two-step": _drive(distorted, coarse, start, stop),
        "two-step 30x30": _drive(distorted, fine, start, stop),
        "linear": _drive(distorted, linear, start, stop),
    }


def _ratios(runs: dict[str, Segment], name: str) -> tuple[float, float]:
    ref = runs["ideal"]
    return runs[name].pos / ref.pos, runs[name].att / ref.att


def test_segment_goes_through_the_driver_whole(segment_runs: dict[str, Segment]) -> None:
    epochs = segment_runs["ideal"].solved
    assert epochs > 400
    for name, run in segment_runs.items():
        c = run.counters
        assert run.solved == epochs, name
        assert c.los_published == c.cycles == epochs, name
        assert c.cycles_incomplete == 0, name
        assert c.saturated_dropped == c.invalid == c.out_of_domain == c.unknown_beacon == 0, name
        assert c.samples == 8 * epochs, name  # every beacon sampled in every cycle


def test_linear_map_matches_the_driver_default() -> None:
    f = load_scenario("approach").sensor.focal_length
    assert f * math.tan(math.radians(45.0)) / 0.7 == pytest.approx(DEFAULT_VOLTAGE_SCALE, rel=1e-15)


def test_two_step_30x30_within_10_percent_of_ideal(segment_runs: dict[str, Segment]) -> None:
    pos, att = _ratios(segment_runs, "two-step 30x30")
    assert pos <= 1.10, f"position RMS {pos:.3f} x ideal"
    assert att <= 1.10, f"attitude RMS {att:.3f} x ideal"


def test_linear_map_clearly_worse(segment_runs: dict[str, Segment]) -> None:
    pos, att = _ratios(segment_runs, "linear")
    assert pos >= 1.5, f"position RMS only {pos:.3f} x ideal"
    assert att >= 1.5, f"attitude RMS only {att:.3f} x ideal"


def test_seed_grid_two_step_within_ten_percent_and_near_the_finer_grid(
    segment_runs: dict[str, Segment],
) -> None:
    # On this 5-10 m segment the seed's 12 x 12 two-step is within 10 % of ideal (1.08
    # measured) and within 0.1 of the 30 x 30 grid, which resolves the PSD's central
    # defects fully; both are far ahead of the linear map.
    coarse = _ratios(segment_runs, "two-step")
    fine = _ratios(segment_runs, "two-step 30x30")
    linear = _ratios(segment_runs, "linear")
    for c, f_, lin in zip(coarse, fine, linear, strict=True):
        assert c <= 1.10
        assert c <= f_ + 0.1
        assert c < 0.5 * lin
