"""Calibration end to end through the driver (issue 6): serial bytes → DriverCore → GLSDC.

Three runs of the ``approach`` scenario, every epoch going the way a real sensor's data
goes: the sensor emulator (:class:`visnav_sim.emulator.EmulatedSensor`) writes the
MEASUREMENT frames (four PSD terminal voltages per beacon sample), the driver's processing
core (:class:`visnav_driver.core.DriverCore`) parses them, forms ``V_y, V_z`` from the
terminal voltages (eq. 2.11), applies the calibration, and builds the ``los`` set with its
sigma; :func:`visnav_estimator.glsdc.solve` then solves each epoch, warm-started from the
previous solution (seed Table 5 guess at the start and after a failed epoch).

1. ``two-step``: the scenario's true, distorted PSD, with the two-step calibration
   (global Chebyshev 25 + 12 × 12 cubic local, §3.4) fitted on a simulated lab data set
   of the same PSD (:func:`visnav_sim.lab.run_lab`, 0.99° table grid, 6697 points × 200
   samples; independent lab seed) and ``σ(r)`` fitted on its single-sample validation
   set, as ``visnav-calibrate`` writes it; the file is saved and read back with
   :func:`visnav_driver.calibration.load_calibration`, as the driver loads it.
2. ``linear``: the same distorted PSD with the linear map only, the driver's default
   without a calibration file: ``f_y = f_z = f tan 45° / 0.7``, offset 0 (eq. 3.5–3.6).
3. ``ideal``: the reference. The same scenario with every distortion term removed
   (fisheye, radial, cross-coupling, ripples and optical-centre offset zero, gains 1),
   so the linear map above is exact; the voltage noise is the same (same noise model,
   same seed, so the same draws epoch by epoch).

Two diagnostic runs on the distorted PSD explain the result:

4. ``exact``: the true PSD map inverted exactly (Newton on
   :meth:`visnav_sim.psd.TrueDistortion.voltages`, per sample) — a perfect calibration.
   It differs from ``ideal`` only because the distortion (mainly the fisheye lens)
   stretches the same voltage noise into more image-plane noise off the axis: the floor
   any calibration of this sensor can reach.
5. ``two-step 30x30``: the two-step model with a 30 × 30 local grid instead of the
   seed's 12 × 12 (the finest grid the lab's 0.99° data supports; at 36 × 36 blocks run
   short of points and fall back on the global map).

All LOS sets carry the same ``σ(r)`` (the two-step file's), so the GLSDC weights
are equal and the runs differ only in the line-of-sight vectors.

Power control: the emulator's beacon powers are held at the world's ideal level of
each epoch (received level = the scenario's target level), identical in the three runs;
the driver's orchestrator is off. Errors are taken against the truth at the mean sample
time of each set (the beacons are time-multiplexed over 8 ms).

Prints, per range band (±10 % of 60, 30, 10, 5 m to the beacon centroid, and the last
2 s as "dock"; :func:`visnav_estimator.report.band_masks`), the per-axis RMS position
(m) and attitude (deg) errors of each run, the ratios two-step/ideal and linear/ideal,
and two verdicts: two-step within 10 % of ideal in every band, and the linear map at
least 1.5 × worse than ideal in the near bands (10 m, 5 m, dock). Exits 0; the
verdicts only report.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from _results import record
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
from visnav_driver.core import DriverCore
from visnav_driver.settings import DEFAULT_VOLTAGE_SCALE
from visnav_estimator.glsdc import solve
from visnav_estimator.report import band_masks
from visnav_msgs_py.attitude import attitude_error_angle
from visnav_sim.emulator import EmulatedSensor
from visnav_sim.lab import LabSet, LabSettings, run_lab
from visnav_sim.psd import TrueDistortion
from visnav_sim.scenario import Scenario, load_scenario
from visnav_sim.trajectory import truth_at
from visnav_sim.world import World

FloatArray = npt.NDArray[np.float64]

#: Seed of the flight worlds (the same for the three runs).
SEED = 2026
#: Seed of the lab data set; distinct from :data:`SEED` because ``run_lab`` spawns its
#: streams from ``default_rng(seed)``, whose children coincide with the world's first
#: two streams for an equal seed.
LAB_SEED = 7026
#: Near bands in which the linear map must be clearly worse.
NEAR_BANDS = ("10", "5", "dock")
TWO_STEP_LIMIT = 1.10
LINEAR_MIN = 1.5
RUNS = ("ideal", "two-step", "linear")
DIAGNOSTIC_RUNS = ("exact", "two-step 30x30")
FINE_GRID = (30, 30)


class RunErrors(NamedTuple):
    """GLSDC errors of one run, one row per solved epoch (K rows).

    Attributes:
        t: (K,) epoch stamps (sensor clock = scenario time), s.
        range_m: (K,) true range from the sensor to the beacon centroid, m.
        dp: (K, 3) position error, estimate − truth, target frame, m.
        dth: (K,) attitude error angle, rad.
        epochs: epochs emitted by the emulator.
        failed: epochs with a ``los`` set that GLSDC did not solve.
        seconds: wall time of the run, s.
    """

    t: FloatArray
    range_m: FloatArray
    dp: FloatArray
    dth: FloatArray
    epochs: int
    failed: int
    seconds: float


def undistorted(scenario: Scenario) -> Scenario:
    """``scenario`` with an ideal PSD: no distortion, no offset, unit gains, same noise."""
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


def to_dataset(s: LabSet, f: float) -> LabDataset:
    """A simulated lab set as the calibration package's data set (f in m)."""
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


def lab_two_step(
    scenario: Scenario,
    directory: Path,
    seed: int = LAB_SEED,
    grids: tuple[tuple[int, int], ...] = ((12, 12),),
) -> list[Calibration]:
    """Fit two-step calibrations on a simulated lab data set of the scenario's PSD.

    One calibration per local grid (cells per axis), each with the global order 25 and
    cubic local surfaces. ``σ(r)`` is fitted to the single-sample validation residuals of
    the first one (:func:`visnav_driver.calibrate_cli.operational_sigma`) and given to
    all; each is written to ``directory`` and read back as the driver reads it.
    """
    dist = TrueDistortion.from_scenario(scenario)
    f = dist.f
    cal_s, val_s = run_lab(dist, LabSettings(), seed=seed)
    cal, val = to_dataset(cal_s, f), to_dataset(val_s, f)
    fits = [fit_two_step(cal.v, cal.yz, f, cal.weights(), grid=g) for g in grids]
    first = fits[0]
    sigma = operational_sigma(first.global_map, val, first.apply(val.v) - val.yz)
    out = []
    for g, two in zip(grids, fits, strict=True):
        path = directory / f"two_step_{g[0]}x{g[1]}.json"
        prov = {"data": f"visnav_sim.lab seed {seed}", "grid": f"{g[0]}x{g[1]}"}
        save_calibration(with_sigma(two, sigma, prov), path)
        out.append(load_calibration(path, f))
    return out


class ExactInverse:
    """A perfect calibration: the true PSD map inverted per sample (diagnostic).

    Newton iterations on :meth:`TrueDistortion.voltages` from the linear guess, with a
    central-difference ``(N, 2, 2)`` Jacobian; vectorized over the samples.

    Args:
        distortion: The sensor's true image → voltage map.
        like: Calibration whose ``σ(r)`` the LOS sets carry.
        iterations: Newton iterations (the map is smooth and near-linear: 8 reach the
            last bit).
    """

    def __init__(self, distortion: TrueDistortion, like: Calibration, iterations: int = 8) -> None:
        self.distortion = distortion
        self.like = like
        self.iterations = iterations
        psd = distortion.psd
        self._offset = np.asarray(psd.offset, dtype=np.float64)
        self._scale = distortion.f * math.tan(distortion.fov_half_angle) / psd.full_scale

    def apply(self, v: npt.ArrayLike) -> FloatArray:
        """``(N, 2)`` ideal image coordinates (m) of ``(N, 2)`` normalized voltages."""
        vv = np.asarray(v, dtype=np.float64)
        d = self.distortion
        yz: FloatArray = (vv - self._offset) * self._scale
        h = 1e-7  # m, central-difference step
        ey, ez = np.array([h, 0.0]), np.array([0.0, h])
        for _ in range(self.iterations):
            jac = np.stack(
                ((d.voltages(yz + ey) - d.voltages(yz - ey)) / (2 * h),
                 (d.voltages(yz + ez) - d.voltages(yz - ez)) / (2 * h)),
                axis=-1,
            )  # fmt: skip
            step = np.linalg.solve(jac, (d.voltages(yz) - vv)[..., None])[..., 0]
            yz = np.asarray(yz - step, dtype=np.float64)
        return yz

    def in_domain(self, v: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """Every voltage is inside (the true map is defined everywhere)."""
        return np.ones(np.asarray(v).shape[0], dtype=bool)

    def line_of_sight(self, v: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """``(N, 3)`` unit LOS (eq. 2.7) and ``(N,)`` sigma (rad) of ``(N, 2)`` voltages."""
        yz = self.apply(v)
        f = self.distortion.f
        b = np.column_stack((np.full(yz.shape[0], f), -yz[:, 0], -yz[:, 1]))
        b /= np.sqrt(f * f + np.sum(yz * yz, axis=1))[:, None]
        return b, self.like.sigma_los(np.hypot(yz[:, 0], yz[:, 1]))


def linear_map(scenario: Scenario, like: Calibration) -> LinearCalibration:
    """The driver's default linear map (``f tan 45° / 0.7`` m per unit voltage, offset 0)
    carrying the ``σ(r)`` of ``like``."""
    f = scenario.sensor.focal_length
    scale = f * math.tan(math.radians(45.0)) / 0.7
    return LinearCalibration(f, scale, (0.0, 0.0), like.sigma)


def drive(
    world: World, calibration: LineOfSightModel, start: int = 0, stop: int | None = None
) -> RunErrors:
    """Epochs ``start..stop`` of ``world``: emulator bytes → DriverCore → GLSDC.

    Args:
        world: The simulated world (scenario + seed).
        calibration: The driver's voltage → LOS model.
        start: First epoch.
        stop: One past the last epoch (default: the end of the run).

    Returns:
        The errors of every solved epoch.
    """
    t0 = time.perf_counter()
    sc = world.scenario
    stop = world.n_epochs if stop is None else stop
    ids = sc.beacon_ids.astype(np.int64)
    order = np.argsort(ids)
    positions = np.asarray(sc.beacon_positions, dtype=np.float64)
    power = np.clip(world.batch.power, sc.energy.min_power, 1.0)
    sensor = EmulatedSensor(world, start)
    core = DriverCore(calibration, ids.tolist(), None, sc.sensor_frame, "sensor")
    core.link_up(0)
    x0: tuple[FloatArray, FloatArray] | None = None
    stamps: list[float] = []
    p_est: list[FloatArray] = []
    s_est: list[FloatArray] = []
    failed = 0
    for k in range(start, stop):
        sensor.power[:] = power[k]  # powers held at the ideal level
        out = core.feed(sensor.next_cycle(), round(float(world.batch.t[k]) * 1e9))
        for los in out.los:
            rows = order[np.searchsorted(ids[order], los.beacon_ids.astype(np.int64))]
            res = solve(los.vectors, los.sigma, positions[rows], x0)
            if not res.converged:
                failed += 1
                x0 = None
                continue
            x0 = (res.p, res.sigma)
            stamps.append(los.stamp * 1e-9 + float(np.mean(los.t_offset)))
            p_est.append(res.p)
            s_est.append(res.sigma)
    t_mid = np.asarray(stamps, dtype=np.float64)
    truth = truth_at(sc, t_mid)
    p = np.asarray(p_est).reshape(-1, 3)
    s = np.asarray(s_est).reshape(-1, 3)
    return RunErrors(
        t=t_mid,
        range_m=np.linalg.norm(truth.p - sc.beacon_centroid, axis=1),
        dp=p - truth.p,
        dth=np.asarray(attitude_error_angle(s, truth.sigma), dtype=np.float64),
        epochs=stop - start,
        failed=failed,
        seconds=time.perf_counter() - t0,
    )


def band_rms(run: RunErrors, t_end: float) -> dict[str, tuple[int, float, float]]:
    """Per band: ``(epochs, per-axis RMS position m, per-axis RMS attitude deg)``."""
    out = {}
    for band, m in band_masks(run.t, run.range_m, t_end).items():
        n = int(np.count_nonzero(m))
        pos = math.sqrt(float(np.mean(np.sum(run.dp[m] ** 2, axis=1))) / 3.0) if n else math.nan
        att = math.degrees(math.sqrt(float(np.mean(run.dth[m] ** 2)) / 3.0)) if n else math.nan
        out[band] = (n, pos, att)
    return out


def ratios(
    stats: dict[str, dict[str, tuple[int, float, float]]], name: str, ref: str, band: str
) -> tuple[float, float]:
    """``(position, attitude)`` RMS ratios of run ``name`` to run ``ref`` in ``band``."""
    a, b = stats[name][band], stats[ref][band]
    return a[1] / b[1], a[2] / b[2]


def main() -> int:
    sc = load_scenario("approach")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        two, fine = lab_two_step(sc, Path(tmp), grids=((12, 12), FINE_GRID))
        fit_s = time.perf_counter() - t0
    lin = linear_map(sc, two)
    print("calibration end to end through the driver: approach scenario, emulator bytes -> "
          "DriverCore -> GLSDC per epoch (warm start)")
    print(f"  two-step 25 + 12x12 ({two.n_coefficients} coefficients) and 25 + 30x30, lab seed "
          f"{LAB_SEED}, both fits + file round trips {fit_s:.2f} s")
    terms = (f"{c:.3e} r^{k}" for k, c in enumerate(two.sigma.coefficients))
    print(f"  sigma(r) = {' + '.join(terms)} m, r in m (the two-step file's, every run)")
    print(f"  linear map f_y = f_z = {lin.scale[0]:.6e} m/V (driver default "
          f"{DEFAULT_VOLTAGE_SCALE:.6e}), offset 0; beacon powers held at the ideal level "
          f"(orchestrator off); flight seed {SEED} in every run")
    distorted = World(sc, SEED)
    models: dict[str, tuple[World, LineOfSightModel]] = {
        "ideal": (World(undistorted(sc), SEED), lin),
        "two-step": (distorted, two),
        "linear": (distorted, lin),
        "exact": (distorted, ExactInverse(TrueDistortion.from_scenario(sc), two)),
        "two-step 30x30": (distorted, fine),
    }
    runs = {name: drive(w, m) for name, (w, m) in models.items()}
    t_end = float(distorted.epoch_times[-1])
    for name, r in runs.items():
        print(f"  {name:<15} {r.epochs} epochs, {r.t.size} solved, {r.failed} unsolved, "
              f"{r.seconds:.1f} s ({1e3 * r.seconds / r.epochs:.2f} ms/epoch)")
    stats = {name: band_rms(r, t_end) for name, r in runs.items()}
    bands = list(stats["ideal"])

    print("\nGLSDC per-axis RMS errors by range band (position m, attitude deg)")
    print(f"{'band':<6}{'epochs':>7}" + "".join(f"{'pos ' + n:>15}" for n in RUNS)
          + f"{'2step/ideal':>12}{'lin/ideal':>10}" + "".join(f"{'att ' + n:>15}" for n in RUNS)
          + f"{'2step/ideal':>12}{'lin/ideal':>10}")
    worst_two, least_lin = 0.0, math.inf
    for band in bands:
        r_two = ratios(stats, "two-step", "ideal", band)
        r_lin = ratios(stats, "linear", "ideal", band)
        worst_two = max(worst_two, *r_two)
        if band in NEAR_BANDS:
            least_lin = min(least_lin, *r_lin)
        print(f"{band:<6}{stats['ideal'][band][0]:>7d}"
              + "".join(f"{stats[n][band][1]:>15.3e}" for n in RUNS)
              + f"{r_two[0]:>12.3f}{r_lin[0]:>10.2f}"
              + "".join(f"{stats[n][band][2]:>15.3e}" for n in RUNS)
              + f"{r_two[1]:>12.3f}{r_lin[1]:>10.2f}")
    two_ok = worst_two <= TWO_STEP_LIMIT
    sec = "Calibration end to end through the driver (GLSDC RMS over ideal-LOS RMS)"
    record(sec, "two-step 25 + 12x12, worst band ratio (position, attitude)", f"{worst_two:.3f}",
           "1 (ideal line of sight)", f"<= {TWO_STEP_LIMIT:g}", two_ok)
    record(sec, f"linear map only, least ratio in the bands {', '.join(NEAR_BANDS)}",
           f"{least_lin:.2f}", "1 (ideal line of sight)", f">= {LINEAR_MIN:g}",
           least_lin >= LINEAR_MIN)
    lin_ok = least_lin >= LINEAR_MIN
    print(f"two-step within {100 * (TWO_STEP_LIMIT - 1):.0f} % of ideal in every band "
          f"(worst ratio {worst_two:.3f}): {'PASS' if two_ok else 'FAIL'}")
    print(f"linear clearly worse (>= {LINEAR_MIN} x ideal) in the near bands "
          f"{', '.join(NEAR_BANDS)} (least ratio {least_lin:.2f}): {'PASS' if lin_ok else 'FAIL'}")

    print("\ndiagnosis: position / attitude RMS ratios")
    cols = (("exact", "ideal"), ("two-step", "exact"), ("two-step 30x30", "ideal"),
            ("two-step 30x30", "exact"))
    print(f"{'band':<6}" + "".join(f"{n + '/' + r:>28}" for n, r in cols))
    worst_fine = 0.0
    for band in bands:
        cells = [ratios(stats, n, r, band) for n, r in cols]
        worst_fine = max(worst_fine, *cells[2])
        print(f"{band:<6}" + "".join(f"{a:>18.3f} / {b:<7.3f}" for a, b in cells))
    print("exact = the true PSD map inverted per sample (a perfect calibration of this sensor)")
    record(sec, "two-step 25 + 30x30, worst band ratio (position, attitude)", f"{worst_fine:.3f}",
           "1 (ideal line of sight)", f"<= {TWO_STEP_LIMIT:g}", worst_fine <= TWO_STEP_LIMIT)
    print(f"two-step 30x30 within {100 * (TWO_STEP_LIMIT - 1):.0f} % of ideal in every band "
          f"(worst ratio {worst_fine:.3f}): {'PASS' if worst_fine <= TWO_STEP_LIMIT else 'FAIL'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
