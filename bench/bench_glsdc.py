"""GLSDC against OpenCV solvePnP (SQPNP, ITERATIVE) on the approach scenario epochs.

Every method solves the same epochs of ``visnav_sim.world.World(approach, seed)``; the
calls are interleaved epoch by epoch so that all methods run under the same machine
load. Printed, side by side from this one run:

* median time per epoch (µs) of GLSDC warm-started from the previous epoch's solution
  (default settings, eq. 4.40 with ε = 1e-10, and with a looser ε), of ``solvePnP`` with
  ``SOLVEPNP_SQPNP`` and with ``SOLVEPNP_ITERATIVE`` (no guess), and their ratios. The
  GLSDC time is the whole :func:`visnav_estimator.glsdc.solve` call (input checks, the
  compiled kernel, the result), after :func:`visnav_estimator.glsdc_kernels.warm_up`;
  the ``solvePnP`` time includes the conversion to image points and back to a pose;
* RMS position (m) and attitude (deg) errors against the truth, overall and by range
  band (60, 30, 10, 5 m ±10 %, dock = last 2 s);
* GLSDC convergence from the seed's Table 5 guess (no fallback): fraction of epochs
  converged, and converged within 10 iterations;
* a lost-lock case (sensor rolled 180° about its boresight): GLSDC from the closed-form
  initializer, GLSDC and ``SOLVEPNP_ITERATIVE`` started from the Table 5 guess.

Benchmark-only dependency: ``opencv-python-headless`` (requirements-bench.txt).
Usage: ``python bench/bench_glsdc.py [--seed N] [--stride K]``; exits 0.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import NamedTuple

import cv2
import numba
import numpy as np
from _results import fmt, record
from numpy.typing import NDArray
from visnav_estimator.glsdc import TABLE5_POSITION, GlsdcSettings, solve
from visnav_estimator.glsdc_kernels import warm_up
from visnav_estimator.initializer import dcm_to_mrp
from visnav_estimator.model import attitude_matrix
from visnav_sim.scenario import load_scenario
from visnav_sim.world import World

FloatArray = NDArray[np.float64]

# OpenCV camera axes (z forward, x right, y down) from the sensor frame (+x boresight):
# cam = C sensor, a proper rotation.
C_CAM = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
K_CAM = np.eye(3)
BANDS = ((60.0, "60 m"), (30.0, "30 m"), (10.0, "10 m"), (5.0, "5 m"))


class EpochData(NamedTuple):
    """One epoch: measurements, matching beacons and the truth."""

    t: float
    b: FloatArray
    sigma: FloatArray
    beacons: FloatArray
    p: FloatArray
    A: FloatArray
    range_m: float


class Method(NamedTuple):
    """Per-epoch outcomes of one method."""

    name: str
    times_us: list[float]
    pos_err: FloatArray
    att_err: FloatArray
    ok: NDArray[np.bool_]


def load_epochs(seed: int, stride: int) -> list[EpochData]:
    """Approach epochs with at least 4 beacons, every ``stride``-th one."""
    scenario = load_scenario("approach")
    world = World(scenario, seed)
    pos = {int(i): scenario.beacon_positions[k] for k, i in enumerate(scenario.beacon_ids)}
    centroid = scenario.beacon_positions.mean(axis=0)
    out: list[EpochData] = []
    for k, ep in enumerate(world.epochs()):
        if k % stride or ep.los.vectors.shape[0] < 4:
            continue
        X = np.array([pos[int(i)] for i in ep.los.beacon_ids])
        p = ep.truth.p[0]
        out.append(
            EpochData(
                ep.t, ep.los.vectors, ep.los.sigma, X, p, ep.truth.A[0],
                float(np.linalg.norm(p - centroid)),
            )
        )
    return out


def att_error_deg(A_est: FloatArray, A_true: FloatArray) -> float:
    """Angle of A_true A_estᵀ, degrees."""
    c = (np.trace(A_true @ A_est.T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def pnp_pose(
    b: FloatArray, X: FloatArray, flag: int, guess: tuple[FloatArray, FloatArray] | None = None
) -> tuple[bool, FloatArray, FloatArray]:
    """solvePnP on normalized image points; returns (ok, p target frame, A target->sensor)."""
    img = np.ascontiguousarray(b[:, 1:] / b[:, :1])
    if guess is None:
        ok, rvec, tvec = cv2.solvePnP(X, img, K_CAM, None, flags=flag)
    else:
        p0, A0 = guess
        R0 = C_CAM @ A0
        rv0, _ = cv2.Rodrigues(R0)
        tv0 = -(R0 @ p0).reshape(3, 1)
        ok, rvec, tvec = cv2.solvePnP(
            X, img, K_CAM, None, rv0, tv0, useExtrinsicGuess=True, flags=flag
        )
    R, _ = cv2.Rodrigues(rvec)
    A = C_CAM.T @ R
    p = -(A.T @ (C_CAM.T @ tvec.reshape(3)))
    return bool(ok), p, A


def run_methods(epochs: list[EpochData], loose: GlsdcSettings) -> list[Method]:
    """Solve every epoch with every method, interleaved; collect times and errors."""
    names = [
        "GLSDC warm (eps=1e-10)",
        f"GLSDC warm (eps={loose.tolerance:g})",
        "solvePnP SQPNP",
        "solvePnP ITERATIVE",
    ]
    n = len(epochs)
    times: list[list[float]] = [[] for _ in names]
    perr = np.full((len(names), n), np.nan)
    aerr = np.full((len(names), n), np.nan)
    ok = np.zeros((len(names), n), dtype=bool)
    prev: list[tuple[FloatArray, FloatArray] | None] = [None, None]
    settings = [GlsdcSettings(), loose]
    clock = time.perf_counter_ns
    for k, ep in enumerate(epochs):
        for m in (0, 1):
            t0 = clock()
            res = solve(ep.b, ep.sigma, ep.beacons, prev[m], settings[m])
            times[m].append((clock() - t0) / 1e3)
            if res.converged:
                prev[m] = (res.p, res.sigma)
                ok[m, k] = True
                perr[m, k] = float(np.linalg.norm(res.p - ep.p))
                aerr[m, k] = att_error_deg(attitude_matrix(res.sigma), ep.A)
            else:
                prev[m] = None
        for m, flag in ((2, cv2.SOLVEPNP_SQPNP), (3, cv2.SOLVEPNP_ITERATIVE)):
            t0 = clock()
            good, p, A = pnp_pose(ep.b, ep.beacons, flag)
            times[m].append((clock() - t0) / 1e3)
            ok[m, k] = good
            perr[m, k] = float(np.linalg.norm(p - ep.p))
            aerr[m, k] = att_error_deg(A, ep.A)
    return [Method(names[m], times[m], perr[m], aerr[m], ok[m]) for m in range(len(names))]


def rms(x: FloatArray) -> float:
    """Root mean square of the finite values."""
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def band_masks(epochs: list[EpochData]) -> list[tuple[str, NDArray[np.bool_]]]:
    """Range bands (±10 %) and the dock band (last 2 s)."""
    r = np.array([e.range_m for e in epochs])
    t = np.array([e.t for e in epochs])
    out = [(label, np.abs(r - c) <= 0.1 * c) for c, label in BANDS]
    out.append(("dock", t >= t.max() - 2.0))
    return out


def table5_stats(epochs: list[EpochData], settings: GlsdcSettings) -> tuple[float, float, int]:
    """Fractions converged and converged within 10 iterations from Table 5; max iterations."""
    conv = 0
    within = 0
    worst = 0
    for ep in epochs:
        res = solve(ep.b, ep.sigma, ep.beacons, None, settings)
        if res.converged:
            conv += 1
            within += res.iterations <= 10
            worst = max(worst, res.iterations)
    return conv / len(epochs), within / len(epochs), worst


def lost_lock_demo() -> list[tuple[str, bool, float, float]]:
    """Sensor 4 m in front of the beacons, rolled 180° about its boresight."""
    rng = np.random.default_rng(3)
    scenario = load_scenario("approach")
    X = scenario.beacon_positions
    p = np.array([-4.0, 0.5, 0.2])
    x = X.mean(axis=0) - p
    x /= np.linalg.norm(x)
    y = np.cross([0.0, 0.0, 1.0], x)
    y /= np.linalg.norm(y)
    A = np.diag([1.0, -1.0, -1.0]) @ np.array([x, y, np.cross(x, y)])
    d = X - p
    h = (d / np.linalg.norm(d, axis=1)[:, None]) @ A.T
    noise = 2e-3
    b = h + noise * rng.standard_normal(h.shape)
    b -= np.einsum("ij,ij->i", b, h)[:, None] * h - h  # keep the noise in the tangent plane
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    sig = np.full(X.shape[0], noise)
    out: list[tuple[str, bool, float, float]] = []
    for label, cfg in (
        ("GLSDC, closed-form start", GlsdcSettings(cold_start="closed_form")),
        ("GLSDC, Table 5 start", GlsdcSettings(fallback=False)),
    ):
        res = solve(b, sig, X, None, cfg)
        if res.converged:
            out.append((label, True, float(np.linalg.norm(res.p - p)),
                        att_error_deg(attitude_matrix(res.sigma), A)))
        else:
            out.append((label, False, float("nan"), float("nan")))
    good, pp, AA = pnp_pose(b, X, cv2.SOLVEPNP_ITERATIVE,
                            guess=(np.array(TABLE5_POSITION), np.eye(3)))
    out.append(("solvePnP ITERATIVE, Table 5 guess", good,
                float(np.linalg.norm(pp - p)), att_error_deg(AA, A)))
    good, pp, AA = pnp_pose(b, X, cv2.SOLVEPNP_SQPNP)
    out.append(("solvePnP SQPNP (global)", good, float(np.linalg.norm(pp - p)),
                att_error_deg(AA, A)))
    return out


def main() -> int:
    """Run the benchmark and print its tables."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="World seed (default 0)")
    parser.add_argument("--stride", type=int, default=1, help="use every K-th epoch")
    args = parser.parse_args()
    epochs = load_epochs(args.seed, max(1, args.stride))
    loose = GlsdcSettings(tolerance=2.5)
    warm_up()  # compile or load the GLSDC kernels
    # One untimed pass warms caches and imports; the timed pass follows.
    run_methods(epochs[:50], loose)
    methods = run_methods(epochs, loose)
    sq_median = float(np.median(methods[2].times_us))
    print(f"approach scenario, seed {args.seed}: {len(epochs)} epochs with >= 4 beacons "
          f"(numpy {np.__version__}, numba {numba.__version__}, OpenCV {cv2.__version__})")
    print()
    print(f"{'method':<28} {'median us':>10} {'x SQPNP':>8} {'ok %':>6} "
          f"{'RMS pos m':>10} {'RMS att deg':>12}")
    sec = "GLSDC against OpenCV solvePnP (approach epochs, interleaved)"
    sq = methods[2]
    for m in methods:
        med = float(np.median(m.times_us))
        print(f"{m.name:<28} {med:10.1f} {med / sq_median:8.2f} {100 * m.ok.mean():6.1f} "
              f"{rms(m.pos_err):10.4f} {rms(m.att_err):12.4f}")
        if m.name.startswith("GLSDC"):
            record(sec, f"{m.name}: median time per epoch (reference: SQPNP)", fmt(med, "µs"),
                   fmt(sq_median, "µs"), "within 2 x SQPNP", med <= 2.0 * sq_median)
            better = rms(m.pos_err) <= rms(sq.pos_err) and rms(m.att_err) <= rms(sq.att_err)
            record(sec, f"{m.name}: RMS position / attitude error, all epochs (ref.: SQPNP)",
                   f"{fmt(rms(m.pos_err), 'm')} / {fmt(rms(m.att_err), 'deg')}",
                   f"{fmt(rms(sq.pos_err), 'm')} / {fmt(rms(sq.att_err), 'deg')}",
                   "as accurate as SQPNP", better)
    print()
    print("RMS position (m) / attitude (deg) error by range band")
    header = f"{'band':<6} {'epochs':>6}" + "".join(f" {m.name[:22]:>24}" for m in methods)
    print(header)
    for label, mask in band_masks(epochs):
        cells = "".join(
            f" {rms(m.pos_err[mask]):11.4f} /{rms(m.att_err[mask]):10.4f}" for m in methods
        )
        print(f"{label:<6} {int(mask.sum()):6d}{cells}")
    print()
    print("GLSDC from the Table 5 guess (no closed-form fallback), every epoch:")
    for cfg, label in ((GlsdcSettings(fallback=False), "eps=1e-10"),
                       (GlsdcSettings(fallback=False, tolerance=loose.tolerance),
                        f"eps={loose.tolerance:g}")):
        conv, within, worst = table5_stats(epochs, cfg)
        record("GLSDC convergence", f"from the Table 5 guess, no fallback, {label}: "
               "converged within 10 iterations", fmt(100 * within, "%", 4), "",
               ">= 99 % of epochs", within >= 0.99)
        print(f"  {label:<10} converged {100 * conv:6.2f} %, within 10 iterations "
              f"{100 * within:6.2f} %, most iterations {worst}")
    warm_iters = [solve(e.b, e.sigma, e.beacons, (e.p, dcm_to_mrp(e.A))).iterations
                  for e in epochs[:: max(1, len(epochs) // 500)]]
    print(f"  warm start at the true pose: median {np.median(warm_iters):.0f} iterations")
    print()
    print("Lost lock: sensor rolled 180 deg about its boresight, 4 m from the beacons")
    for label, good, pe, ae in lost_lock_demo():
        status = "converged" if good else "no solution"
        print(f"  {label:<36} {status:<12} pos err {pe:10.4f} m  att err {ae:8.3f} deg")
    return 0


if __name__ == "__main__":
    sys.exit(main())
