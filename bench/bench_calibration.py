"""Calibration benchmark (the seed's Chapter III): accuracy progression, sweep, speed, end to end.

Prints, measured side by side in one run:

1. the model table on the simulator's lab data set (scenario ``approach``): traditional,
   global Chebyshev 25, two-step, and the one-sample noise floor, in image metres and in
   parts of the field of view, against the seed's progression (1/100 → 1/900 → 1/1000);
2. the global order sweep 5…30 on the validation points (Figures 18–19);
3. invariants of the weighted-averaging surface (C¹ jumps, polynomial reproduction);
4. range-dependent sets (§3.5) interpolated by range against a single-range set;
5. evaluation speed (points/s, median of 5 runs of 10⁶ points);
6. end to end: GLSDC on the approach with LOS from the two-step calibration, from ideal
   (undistorted) image points with the same voltage noise, and from the linear map only.

Exits 0; the verdict columns only report.
"""

from __future__ import annotations

import math
import time

import numpy as np
from _results import fmt, record
from visnav_driver.calibrate_cli import evaluate, fov_span, noise_floor
from visnav_driver.calibration import (
    Calibration,
    LinearCalibration,
    RangeDependentCalibration,
    fit_chebyshev,
    fit_local,
    fit_traditional,
    fit_two_step,
    order_sweep,
)
from visnav_driver.calibration.chebyshev import basis_indices
from visnav_driver.calibration.dataset import LabDataset
from visnav_driver.calibration.local import blend
from visnav_sim.lab import LabSet, LabSettings, run_lab
from visnav_sim.psd import TrueDistortion, image_from_ideal_voltages
from visnav_sim.scenario import load_scenario

SEED = 2026


def to_dataset(s: LabSet, f: float) -> LabDataset:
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


def progression(label: str, dist: TrueDistortion) -> tuple[Calibration, LabDataset, LabDataset]:
    f = dist.f
    span = fov_span(f, math.degrees(dist.fov_half_angle))
    cal_s, val_s = run_lab(dist, LabSettings(), seed=SEED)
    cal, val = to_dataset(cal_s, f), to_dataset(val_s, f)
    w = cal.weights()
    t0 = time.perf_counter()
    trad = fit_traditional(cal.v, cal.yz, f, w)
    t1 = time.perf_counter()
    glob = fit_chebyshev(cal.v, cal.yz, 25, f, w)
    t2 = time.perf_counter()
    two = fit_two_step(cal.v, cal.yz, f, w)
    t3 = time.perf_counter()
    floor = noise_floor(glob, cal)
    assert floor is not None
    print(f"\n[{label}] {len(cal)} calibration points x 200 samples, {len(val)} validation "
          f"points x 1 sample; field of view span {span * 1e3:.1f} mm")
    print(f"{'model':<18}{'coeffs':>7}{'fit s':>7}{'rms (m)':>11}{'1 in':>7}{'seed':>7}"
          f"{'x floor':>9}  verdict")
    rows = [
        ("traditional", trad, t1 - t0, 100.0),
        ("chebyshev 25", glob, t2 - t1, 900.0),
        ("two-step 25+12x12", two, t3 - t2, 1000.0),
    ]
    for name, c, dt, seed_parts in rows:
        m = evaluate(c, val, span)
        if name == "traditional":
            ok = 0.7 <= seed_parts / m.parts <= 1.4
        elif name.startswith("chebyshev"):
            ok = 0.85 <= m.parts / seed_parts <= 1.15
        else:
            ok = m.rms <= 1.2 * floor
        print(f"{name:<18}{c.n_coefficients:>7d}{dt:>7.2f}{m.rms:>11.3e}{m.parts:>7.0f}"
              f"{seed_parts:>7.0f}{m.rms / floor:>9.2f}  {'meets' if ok else 'MISSES'}")
        goal = ("within 0.7-1.4 x the seed's" if name == "traditional"
                else "within ±15 % of the seed's" if name.startswith("chebyshev")
                else "<= 1.2 x the noise floor")
        record("Calibration accuracy (validation points, parts of the field of view)",
               f"{name}: RMS error", f"1 in {m.parts:.0f}",
               f"1 in {seed_parts:.0f} (seed); noise floor 1 in {span / floor:.0f}", goal, ok)
    print(f"{'noise floor':<18}{'':>7}{'':>7}{floor:>11.3e}{span / floor:>7.0f}{1000:>7.0f}"
          f"{1.0:>9.2f}")
    return two, cal, val


def sweep_table(cal: LabDataset, val: LabDataset, floor: float) -> None:
    orders = list(range(5, 31))
    sw = order_sweep(cal.v, cal.yz, orders, val.v, val.yz, cal.weights())
    comb = np.sqrt(0.5 * np.sum(sw * sw, axis=1))
    print("\norder sweep on the validation points")
    print(f"{'order':>6}{'rms y (m)':>11}{'rms z (m)':>11}{'x floor':>9}")
    for o, (ry, rz), c in zip(orders, sw, comb, strict=True):
        if o % 5 == 0 or o == orders[int(np.argmin(comb))]:
            print(f"{o:>6d}{ry:>11.3e}{rz:>11.3e}{c / floor:>9.3f}")
    best = int(np.argmin(comb))
    first = next(o for o, c in zip(orders, comb, strict=True) if c <= 1.02 * comb[best])
    print(f"minimum at order {orders[best]} ({comb[best] / floor:.3f} x floor); within 2 % of "
          f"it from order {first}")


def local_invariants() -> None:
    rng = np.random.default_rng(SEED)
    v = rng.uniform(-0.7, 0.7, (20000, 2))
    target = 1e-3 * np.column_stack(
        (np.sin(7 * v[:, 0]) * np.cos(5 * v[:, 1]), np.cos(9 * v[:, 0] * v[:, 1]))
    )
    cal = fit_local(v, target, 0.01)
    g = cal.grid[0]
    c_edge = np.repeat(np.arange(1, g).astype(float), 500)
    c_free = np.tile(rng.uniform(0, g, 500), g - 1)
    i_free = np.floor(c_free).astype(np.intp)
    lo, hi = (c_edge - 1).astype(np.intp), c_edge.astype(np.intp)
    a = blend(cal.coefficients, cal.order, c_edge, c_free, lo, i_free, True)
    b = blend(cal.coefficients, cal.order, c_edge, c_free, hi, i_free, True)
    assert a[1] is not None and b[1] is not None
    p, q = basis_indices(3)
    coeff = rng.standard_normal((p.size, 2))
    mono = v[:, 0:1] ** p * v[:, 1:2] ** q
    cub = fit_local(v, mono @ coeff, 0.01)
    t = rng.uniform(-0.69, 0.69, (20000, 2))
    err = np.max(np.abs(cub.apply(t) - (t[:, 0:1] ** p * t[:, 1:2] ** q) @ coeff))
    print("\nweighted-averaging surface (12x12 cells, cubic), 11 interior edges per axis")
    print(f"  max value jump {np.max(np.abs(a[0] - b[0])):.1e}, max slope jump "
          f"{np.max(np.abs(a[1] - b[1])):.1e} (limit 1e-9); cubic reproduced to {err:.1e}")


def range_dependence(dist: TrueDistortion) -> None:
    f = dist.f
    span = fov_span(f, math.degrees(dist.fov_half_angle))
    fits: dict[float, Calibration] = {}
    vals: dict[float, LabDataset] = {}
    for rng_m in (2.0, 5.0, 30.0):
        c_s, v_s = run_lab(dist, LabSettings(range_m=rng_m, pupil_offset=0.01), seed=SEED)
        cal, val = to_dataset(c_s, f), to_dataset(v_s, f)
        fits[rng_m] = fit_two_step(cal.v, cal.yz, f, cal.weights())
        vals[rng_m] = val
    inter = RangeDependentCalibration([2.0, 30.0], [fits[2.0], fits[30.0]])
    print("\nrange-dependent sets (entrance pupil 10 mm ahead of the table axes), at 5 m")
    for name, c in (
        ("set fitted at 30 m only", fits[30.0]),
        ("set fitted at 2 m only", fits[2.0]),
        ("2 m + 30 m, 1/range interp", inter),
        ("set fitted at 5 m (reference)", fits[5.0]),
    ):
        m = evaluate(c, vals[5.0], span)
        print(f"  {name:<31}{m.rms:>11.3e} m   1 in {m.parts:>5.0f}")


def speed(models: dict[str, Calibration]) -> None:
    rng = np.random.default_rng(SEED)
    v = rng.uniform(-0.7, 0.7, (1_000_000, 2))
    print("\nevaluation speed, 10^6 points, median of 5 runs (>= 1e6 points/s required)")
    for name, c in models.items():
        times = []
        for _ in range(5):
            t0 = time.perf_counter()
            c.apply(v)
            times.append(time.perf_counter() - t0)
        rate = 1e6 / float(np.median(times))
        record("Calibration evaluation speed", f"{name}, 10^6 points, median of 5",
               fmt(rate, "points/s"), "", ">= 1e6 points/s", rate >= 1e6)
        print(f"  {name:<22}{rate:>12.3e} points/s  {'meets' if rate >= 1e6 else 'MISSES'}")


def end_to_end(label: str, dist: TrueDistortion, two: Calibration) -> None:
    from visnav_estimator.glsdc import solve
    from visnav_msgs_py.attitude import attitude_error_angle
    from visnav_sim.sensor import ideal_los, image_coordinates, in_fov, los_from_image
    from visnav_sim.trajectory import truth_at

    sc = load_scenario("approach")
    f = dist.f
    beacons = np.asarray(sc.beacon_positions, dtype=np.float64)
    times = np.arange(0.0, 60.0, 0.25)
    truth = truth_at(sc, times)
    nominal_scale = float(image_from_ideal_voltages(np.array([1.0, 0.0]), f)[0])
    linear = LinearCalibration(f, nominal_scale)
    rng = np.random.default_rng(SEED)
    names = ("ideal", "two-step", "linear")
    err: dict[str, list[tuple[float, float, float]]] = {n: [] for n in names}
    x0: dict[str, tuple[np.ndarray, np.ndarray] | None] = dict.fromkeys(names)
    centroid = beacons.mean(axis=0)
    for k in range(times.size):
        b = ideal_los(truth.p[k], truth.sigma[k], beacons)
        vis = in_fov(b, sc.sensor.fov_half_angle)
        if np.count_nonzero(vis) < 4:
            continue
        yz = image_coordinates(b[vis], f)
        v_clean = dist.voltages(yz)
        noise = rng.standard_normal(yz.shape) * dist.voltage_sigma(yz)[:, None]
        v = v_clean + noise
        # the same voltage noise carried through the true inverse map (its Jacobian)
        jac = two.jacobian(v_clean)  # type: ignore[attr-defined]
        yz_ideal = yz + np.einsum("nij,nj->ni", jac, noise)
        sig = two.sigma_los(np.hypot(yz[:, 0], yz[:, 1]))
        sets = {
            "ideal": los_from_image(yz_ideal, f),
            "two-step": two.line_of_sight(v)[0],
            "linear": linear.line_of_sight(v)[0],
        }
        rng_c = float(np.linalg.norm(truth.p[k] - centroid))
        for name, los in sets.items():
            res = solve(los, sig, beacons[vis], x0[name])
            if not res.converged:
                x0[name] = None
                continue
            x0[name] = (res.p, res.sigma)
            dp = float(np.linalg.norm(res.p - truth.p[k]))
            da = float(attitude_error_angle(res.sigma, truth.sigma[k]))
            err[name].append((rng_c, dp, da))
    print(f"\nend to end [{label}]: GLSDC on the approach, {times.size} epochs at 4 Hz, "
          "PSD voltage noise, sigma(r) weights")
    print(f"  {'band':<11}{'LOS source':<10}{'epochs':>7}{'rms pos (m)':>13}"
          f"{'rms att (deg)':>15}{'pos/ideal':>11}{'att/ideal':>11}")
    bands = (("all", 0.0, 1e9), ("> 30 m", 30.0, 1e9), ("10-30 m", 10.0, 30.0),
             ("< 10 m", 0.0, 10.0))
    for band, lo, hi in bands:
        stats = {}
        for name in names:
            arr = np.array(err[name])
            sel = arr[(arr[:, 0] >= lo) & (arr[:, 0] < hi)]
            stats[name] = (sel.shape[0], np.sqrt(np.mean(sel[:, 1:] ** 2, axis=0)))
        ref = stats["ideal"][1]
        for name in ("two-step", "linear"):
            ratio = stats[name][1] / ref
            record("Calibration end to end (GLSDC on the approach, RMS over ideal-LOS RMS)",
                   f"{name}, band {band}: position / attitude", f"{ratio[0]:.3f} / {ratio[1]:.3f}",
                   "1 (ideal line of sight)")
        for name in names:
            n, rms = stats[name]
            print(f"  {band:<11}{name:<10}{n:>7d}{rms[0]:>13.4e}"
                  f"{math.degrees(rms[1]):>15.4e}{rms[0] / ref[0]:>11.3f}{rms[1] / ref[1]:>11.3f}")


def main() -> int:
    sc = load_scenario("approach")
    dist = TrueDistortion.from_scenario(sc)
    two_step, cal, val = progression("scenario approach.yaml PSD parameters", dist)
    glob = fit_chebyshev(cal.v, cal.yz, 25, cal.focal_length, cal.weights())
    floor = noise_floor(glob, cal)
    assert floor is not None
    sweep_table(cal, val, floor)
    local_invariants()
    range_dependence(dist)
    assert isinstance(two_step, Calibration)
    speed(
        {
            "traditional": fit_traditional(cal.v, cal.yz, cal.focal_length),
            "chebyshev 25": glob,
            "local 12x12 cubic": two_step.local_map,  # type: ignore[attr-defined]
            "two-step 25+12x12": two_step,
        }
    )
    try:
        import visnav_estimator.glsdc  # noqa: F401
    except ImportError as err:
        print(f"\nend to end: skipped, the estimator is not available ({err})")
        return 0
    end_to_end("approach.yaml PSD", dist, two_step)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
