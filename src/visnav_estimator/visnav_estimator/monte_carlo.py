r"""Monte Carlo consistency and accuracy of the estimator over simulated runs.

For each seed the simulator's world (``visnav_sim.world.World``) is run in-process (no
bags) through one :class:`visnav_estimator.estimator.Estimator` per filter mode; the GLSDC
results come with every epoch. Per epoch, against the exact truth at the estimate's own
stamp (``visnav_sim.trajectory.truth_at``):

* NEES of position+attitude, ``ε = eᵀ P⁻¹ e`` with ``e = [p̂ − p, σ̂ − σ]`` and the filter's
  own 6×6 ``[p, σ]`` covariance (6 dof);
* per-axis errors and 1-sigma in the SPEC §1 conventions (attitude about the target axes);
* for ``ekf_imu``, the bias errors against the simulator's true biases.

NEES test (Bar-Shalom): with ``N`` runs the run-averaged NEES ``ε̄(t) = (1/N) Σ ε_i(t)`` of a
consistent filter is distributed as ``χ²(6N)/N``, whose two-sided 95 % interval is
``[χ²_{6N}(0.025), χ²_{6N}(0.975)] / N``. The reported value is the time average of
``ε̄(t)`` after ``t_min`` (5 s by default). A time average has the same mean as ``ε̄(t)`` and
a smaller spread, so the single-time interval is a conservative acceptance interval for
it; the fraction of epochs whose ``ε̄(t)`` lies in the interval is reported too.

This is the one module of the estimator package that uses the simulator; it imports
:mod:`visnav_sim` inside :func:`simulate_seed` only, so the rest of the package (and the
live node) never depends on it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation
from scipy.stats import chi2
from visnav_msgs_py.builders import state_cov_to_ros

from visnav_estimator.config import EstimatorConfig
from visnav_estimator.estimator import Estimator, EstimatorOutput, InputBlock
from visnav_estimator.report import BANDS, DOCK_SECONDS

__all__ = [
    "ModeRun",
    "MonteCarloResult",
    "NeesResult",
    "SeedWorld",
    "format_monte_carlo",
    "nees_interval",
    "pool_runs",
    "prepare_seed",
    "run_monte_carlo",
    "run_seed",
    "simulate_seed",
]

FloatArray = NDArray[np.float64]


class ModeRun(NamedTuple):
    """Per-epoch results of one source (a filter mode or GLSDC) over one seed (K epochs).

    Attributes:
        t: (K,) estimate stamps, s; epoch: (K,) epoch indices.
        range: (K,) true distance to the beacon centroid, m.
        nees: (K,) NEES of ``[p, σ]`` (6 dof).
        dp, sp: (K, 3) position error and 1-sigma, m.
        dth, sth: (K, 3) attitude error and 1-sigma about the target axes, rad.
        bias_err, bias_std: (K, 6) ``[b_a, b_g]`` error and 1-sigma (``ekf_imu``), else None.
        iterations: (K,) GLSDC iterations (GLSDC source), else None.
    """

    t: FloatArray
    epoch: NDArray[np.intp]
    range: FloatArray
    nees: FloatArray
    dp: FloatArray
    sp: FloatArray
    dth: FloatArray
    sth: FloatArray
    bias_err: FloatArray | None = None
    bias_std: FloatArray | None = None
    iterations: FloatArray | None = None


class NeesResult(NamedTuple):
    """Run-averaged NEES of one filter mode.

    Attributes:
        mode: filter mode; runs: number of seeds; dof: 6.
        value: time average of the run-averaged NEES after ``t_min``.
        interval: two-sided 95 % interval of the run-averaged NEES.
        fraction_inside: fraction of epochs (after ``t_min``) whose run average lies inside.
        inside: ``value`` lies inside ``interval``.
    """

    mode: str
    runs: int
    dof: int
    value: float
    interval: tuple[float, float]
    fraction_inside: float
    inside: bool


class MonteCarloResult(NamedTuple):
    """Pooled results of a Monte Carlo study.

    Attributes:
        scenario: scenario name; seeds: the seeds run.
        nees: mode -> :class:`NeesResult`.
        band_rms: source -> band -> (position m, attitude deg) per-axis RMS, pooled over
            the seeds, epochs after ``t_min``.
        band_sigma: source -> band -> (position m, attitude deg) RMS of the predicted 1-sigma.
        within_3sigma: source -> fraction of error components within 3 sigma (after t_min).
        dropout_within_3sigma: mode -> the same fraction inside the dropout windows.
        bias_error_at: mode -> (6,) worst |bias error| over seeds at ``bias_time``, in units
            of the scenario's bias amplitudes (``ekf_imu`` only).
        bias_time: s.
        glsdc_iterations_le10: fraction of GLSDC solves (as run, warm) with <= 10 iterations.
        wall_s: mode -> seconds spent in the estimator.
        epochs: epochs per run.
        t_min: start of the statistics window, s.
    """

    scenario: str
    seeds: tuple[int, ...]
    nees: dict[str, NeesResult]
    band_rms: dict[str, dict[str, tuple[float, float]]]
    band_sigma: dict[str, dict[str, tuple[float, float]]]
    within_3sigma: dict[str, float]
    dropout_within_3sigma: dict[str, float]
    bias_error_at: dict[str, FloatArray]
    bias_time: float
    glsdc_iterations_le10: float
    wall_s: dict[str, float]
    epochs: int
    t_min: float = 5.0


def nees_interval(dof: int, runs: int, probability: float = 0.95) -> tuple[float, float]:
    """Two-sided interval of the run-averaged NEES, ``χ²_{dof·runs}`` quantiles / runs."""
    a = 0.5 * (1.0 - probability)
    lo, hi = chi2.ppf([a, 1.0 - a], dof * runs)
    return float(lo) / runs, float(hi) / runs


def _errors(
    t: FloatArray, p: FloatArray, s: FloatArray, P6: FloatArray, truth: Any
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """(nees, dp, sp, dth, sth) of estimates against truth sampled at the same stamps."""
    dp = p - truth.p
    s_true = np.asarray(truth.sigma, dtype=np.float64)
    ds = s - s_true
    # Compare in the same MRP set (both canonical; near |σ| = 1 they may differ by a switch).
    far = np.einsum("ij,ij->i", ds, ds) > 0.25
    if np.any(far):
        sh = -s_true[far] / np.einsum("ij,ij->i", s_true[far], s_true[far])[:, None]
        ds[far] = s[far] - sh
    e = np.concatenate([dp, ds], axis=1)
    nees = np.einsum("ni,ni->n", e, np.linalg.solve(P6, e[:, :, None])[:, :, 0])
    dth = np.asarray(
        (Rotation.from_mrp(s_true) * Rotation.from_mrp(s).inv()).as_rotvec(), dtype=np.float64
    )
    ros = np.stack([state_cov_to_ros(si, Pi) for si, Pi in zip(s, P6, strict=True)])
    sd = np.sqrt(np.maximum(np.diagonal(ros, axis1=1, axis2=2), 0.0))
    return nees, dp, sd[:, :3], dth, sd[:, 3:]


class SeedWorld(NamedTuple):
    """One seed's simulated world, prepared once and run through any number of configurations.

    Attributes:
        scenario: the loaded scenario; seed: the simulator seed.
        world: the simulator's ``World``; epochs: its epochs, in order.
        centroid: (3,) beacon centroid, target frame, m.
    """

    scenario: Any
    seed: int
    world: Any
    epochs: list[Any]
    centroid: FloatArray


def prepare_seed(scenario: str, seed: int) -> SeedWorld:
    """Simulate every epoch of one seed of ``scenario`` (shipped name or YAML path)."""
    from visnav_sim.scenario import load_scenario
    from visnav_sim.world import World

    sc = load_scenario(scenario)
    world = World(sc, seed=seed)
    epochs = [world.epoch(k) for k in range(world.n_epochs)]
    centroid = np.asarray(sc.beacon_positions, dtype=np.float64).mean(axis=0)
    return SeedWorld(sc, seed, world, epochs, centroid)


def simulate_seed(
    scenario: str,
    seed: int,
    config: EstimatorConfig,
    modes: Sequence[str] = ("ekf", "ekf_imu"),
) -> tuple[dict[str, ModeRun], dict[str, float], Any]:
    """Run one seed of ``scenario`` through an estimator per mode.

    Args:
        scenario: shipped scenario name or YAML path (``visnav_sim.scenario.load_scenario``).
        seed: simulator seed.
        config: estimator parameters (the mode is set per run).
        modes: filter modes to run; the GLSDC source comes from the first mode's run.

    Returns:
        ``(source -> ModeRun, mode -> estimator seconds, the World)``.
    """
    prepared = prepare_seed(scenario, seed)
    runs, wall = run_seed(prepared, config, modes)
    return runs, wall, prepared.world


#: Inputs per :meth:`Estimator.process_block` call.
_BLOCK = 256


def _estimate(est: Estimator, epochs: Sequence[Any]) -> list[EstimatorOutput]:
    """Each epoch's output: its IMU samples, then its line-of-sight set, a block of
    inputs at a time (:meth:`Estimator.process_block`, the results of ``on_imu`` and
    ``on_los`` one by one).

    Raises:
        RejectedMeasurement: the estimator rejected an input (simulated inputs are valid).
    """
    inputs: list[Any] = []
    for ep in epochs:
        inputs += [(smp.t_ns, smp.accel, smp.gyro) for smp in ep.imu]
        inputs.append(ep.los)
    outs: list[EstimatorOutput] = []
    for i in range(0, len(inputs), _BLOCK):
        for res in est.process_block(InputBlock.from_inputs(inputs[i : i + _BLOCK])):
            if isinstance(res, Exception):
                raise res
            if res is not None:
                outs.append(res)
    return outs


def run_seed(
    prepared: SeedWorld,
    config: EstimatorConfig,
    modes: Sequence[str] = ("ekf", "ekf_imu"),
) -> tuple[dict[str, ModeRun], dict[str, float]]:
    """:func:`simulate_seed` on a world already simulated: ``(source -> ModeRun, mode ->
    estimator seconds)``. The world is not changed, so it can be run again."""
    import time

    from visnav_sim.trajectory import truth_at

    sc, world, epochs = prepared.scenario, prepared.world, prepared.epochs
    centroid = prepared.centroid
    imu = world.imu_batch
    runs: dict[str, ModeRun] = {}
    wall: dict[str, float] = {}
    for i, mode in enumerate(modes):
        est = Estimator(config.with_updates(mode=mode))
        start = time.perf_counter()
        outs = _estimate(est, epochs)
        wall[mode] = time.perf_counter() - start
        idx = np.array([k for k, o in enumerate(outs) if o.estimate is not None], dtype=np.intp)
        ests = [outs[k].estimate for k in idx]
        t = np.array([e.stamp for e in ests if e is not None]) / 1e9
        tr = truth_at(sc, t)
        nees, dp, sp, dth, sth = _errors(
            t,
            np.array([e.position for e in ests if e is not None]),
            np.array([e.sigma for e in ests if e is not None]),
            np.array([e.P[:6, :6] for e in ests if e is not None]),
            tr,
        )
        bias_err = bias_std = None
        if mode == "ekf_imu":
            true_b = np.column_stack(
                [np.interp(t, imu.t, imu.accel_bias[:, j]) for j in range(3)]
                + [np.interp(t, imu.t, imu.gyro_bias[:, j]) for j in range(3)]
            )
            b_est = np.array([np.r_[e.accel_bias, e.gyro_bias] for e in ests if e is not None])
            bias_err = b_est - true_b
            bias_std = np.sqrt(
                np.array(
                    [np.diag(e.P_bias) for e in ests if e is not None and e.P_bias is not None]
                )
            )
        runs[mode] = ModeRun(
            t,
            idx,
            np.linalg.norm(tr.p - centroid, axis=1),
            nees,
            dp,
            sp,
            dth,
            sth,
            bias_err,
            bias_std,
        )
        if i == 0:
            gidx = np.array([k for k, o in enumerate(outs) if o.glsdc.converged], dtype=np.intp)
            gt = np.array([outs[k].glsdc_stamp for k in gidx]) / 1e9
            gtr = truth_at(sc, gt)
            g = [outs[k].glsdc for k in gidx]
            nees, dp, sp, dth, sth = _errors(
                gt,
                np.array([r.p for r in g]),
                np.array([r.sigma for r in g]),
                np.array([r.P for r in g]),
                gtr,
            )
            runs["glsdc"] = ModeRun(
                gt,
                gidx,
                np.linalg.norm(gtr.p - centroid, axis=1),
                nees,
                dp,
                sp,
                dth,
                sth,
                iterations=np.array([float(o.glsdc.iterations) for o in outs]),
            )
    return runs, wall


def _rms(x: FloatArray) -> float:
    return math.sqrt(float(np.mean(np.sum(x * x, axis=1)) / 3.0)) if x.size else math.nan


def run_monte_carlo(
    scenario: str,
    seeds: Sequence[int],
    config: EstimatorConfig,
    modes: Sequence[str] = ("ekf", "ekf_imu"),
    t_min: float = 5.0,
    bias_time: float = 40.0,
    progress: Callable[[int, float], None] | None = None,
) -> MonteCarloResult:
    """Run every seed and pool the results (module docstring).

    Args:
        scenario: scenario name or path.
        seeds: simulator seeds.
        config: estimator parameters.
        modes: filter modes.
        t_min: NEES and 3-sigma statistics use epochs after this time, s.
        bias_time: time of the bias-convergence check, s.
        progress: called with (seed, seconds) after each seed.
    """
    import time

    per_seed: list[dict[str, ModeRun]] = []
    walls: dict[str, float] = {m: 0.0 for m in modes}
    prepared: SeedWorld | None = None
    for seed in seeds:
        start = time.perf_counter()
        prepared = prepare_seed(scenario, seed)
        runs, wall = run_seed(prepared, config, modes)
        per_seed.append(runs)
        for m in modes:
            walls[m] += wall[m]
        if progress is not None:
            progress(seed, time.perf_counter() - start)
    if prepared is None:
        raise ValueError("run_monte_carlo needs at least one seed")
    return pool_runs(
        scenario, seeds, per_seed, prepared.world, modes, walls, t_min=t_min, bias_time=bias_time
    )


def pool_runs(
    scenario: str,
    seeds: Sequence[int],
    per_seed: Sequence[dict[str, ModeRun]],
    world: Any,
    modes: Sequence[str],
    walls: dict[str, float],
    t_min: float = 5.0,
    bias_time: float = 40.0,
) -> MonteCarloResult:
    """Pool the per-seed results of :func:`run_seed` into a :class:`MonteCarloResult`.

    Args:
        scenario: scenario name (reported); seeds: the seeds, in the order of ``per_seed``.
        per_seed: one ``source -> ModeRun`` dict per seed, all with the sources of ``modes``.
        world: the simulator ``World`` of any of the seeds (its dropout windows, bias
            amplitudes and epoch count are the scenario's, the same for every seed).
        modes: filter modes; walls: mode -> estimator seconds over the seeds.
        t_min, bias_time: as :func:`run_monte_carlo`.
    """
    windows = world.windows
    imu_model = world.scenario.imu
    amplitudes = np.r_[imu_model.accel.bias_amplitude, imu_model.gyro.bias_amplitude]
    n_epochs = world.n_epochs
    sources = ["glsdc", *modes]
    nees: dict[str, NeesResult] = {}
    for m in modes:
        # Run average at each epoch index that every run estimated.
        common = set(per_seed[0][m].epoch.tolist())
        for runs in per_seed[1:]:
            common &= set(runs[m].epoch.tolist())
        ks = np.array(sorted(common), dtype=np.intp)
        stack = []
        for runs in per_seed:
            r = runs[m]
            pos = np.searchsorted(r.epoch, ks)
            stack.append(r.nees[pos])
        t_ref = per_seed[0][m].t[np.searchsorted(per_seed[0][m].epoch, ks)]
        avg = np.mean(np.array(stack), axis=0)[t_ref > t_min]
        lo, hi = nees_interval(6, len(per_seed))
        value = float(np.mean(avg)) if avg.size else math.nan
        nees[m] = NeesResult(
            m,
            len(per_seed),
            6,
            value,
            (lo, hi),
            float(np.mean((avg >= lo) & (avg <= hi))) if avg.size else math.nan,
            lo <= value <= hi,
        )
    band_rms: dict[str, dict[str, tuple[float, float]]] = {}
    band_sigma: dict[str, dict[str, tuple[float, float]]] = {}
    within: dict[str, float] = {}
    drop_within: dict[str, float] = {}
    bias_at: dict[str, FloatArray] = {}
    for s in sources:
        cat = {
            f: np.concatenate([getattr(r[s], f) for r in per_seed])
            for f in ("t", "range", "dp", "sp", "dth", "sth")
        }
        # Band statistics after the start-up transient, like the NEES.
        settled = cat["t"] > t_min
        t_end = max(float(r[s].t[-1]) for r in per_seed if r[s].t.size)
        masks = {f"{c:g}": settled & (np.abs(cat["range"] - c) <= 0.1 * c) for c in BANDS}
        masks["dock"] = settled & (cat["t"] >= t_end - DOCK_SECONDS)
        band_rms[s] = {
            b: (_rms(cat["dp"][mk]), math.degrees(_rms(cat["dth"][mk]))) for b, mk in masks.items()
        }
        band_sigma[s] = {
            b: (_rms(cat["sp"][mk]), math.degrees(_rms(cat["sth"][mk]))) for b, mk in masks.items()
        }
        after = cat["t"] > t_min
        ok = np.concatenate(
            [np.abs(cat["dp"]) <= 3 * cat["sp"], np.abs(cat["dth"]) <= 3 * cat["sth"]], axis=1
        )
        within[s] = float(np.mean(ok[after])) if np.any(after) else math.nan
        if s != "glsdc" and windows:
            inw = np.zeros(cat["t"].shape, dtype=bool)
            for w in windows:
                inw |= (cat["t"] >= w.t_start) & (cat["t"] < w.t_end + 1.0)
            drop_within[s] = float(np.mean(ok[inw])) if np.any(inw) else math.nan
        if per_seed[0][s].bias_err is not None:
            worst = np.full(6, math.nan)
            for seed_runs in per_seed:
                be = seed_runs[s].bias_err
                assert be is not None
                k = int(np.searchsorted(seed_runs[s].t, bias_time))
                if k < be.shape[0]:
                    worst = np.fmax(worst, np.abs(be[k]))
            if np.all(np.isfinite(worst)):  # the runs last until bias_time
                bias_at[s] = worst / np.where(amplitudes > 0, amplitudes, 1.0)
    iters = np.concatenate(
        [r["glsdc"].iterations for r in per_seed if r["glsdc"].iterations is not None]
    )
    return MonteCarloResult(
        scenario=scenario,
        seeds=tuple(int(s) for s in seeds),
        nees=nees,
        band_rms=band_rms,
        band_sigma=band_sigma,
        within_3sigma=within,
        dropout_within_3sigma=drop_within,
        bias_error_at=bias_at,
        bias_time=bias_time,
        glsdc_iterations_le10=float(np.mean(iters <= 10)) if iters.size else math.nan,
        wall_s=walls,
        epochs=n_epochs,
        t_min=t_min,
    )


def format_monte_carlo(result: MonteCarloResult) -> str:
    """Printable summary: NEES with intervals, pooled band RMS beside the GLSDC 1-sigma."""
    lines = [
        f"Monte Carlo: scenario {result.scenario!r}, {len(result.seeds)} seeds, "
        f"{result.epochs} epochs each"
    ]
    for m, r in result.nees.items():
        lines.append(
            f"  NEES {m:8s} (pos+att, 6 dof, t > {result.t_min:g} s): {r.value:7.3f}"
            "   95 % interval "
            f"[{r.interval[0]:.3f}, {r.interval[1]:.3f}]  {'inside' if r.inside else 'OUTSIDE'}"
            f"  ({100 * r.fraction_inside:.1f} % of epochs inside)"
        )
    lines.append(
        f"  per-axis RMS error (predicted 1-sigma) by range band, t > {result.t_min:g} s, "
        "pooled over seeds:"
    )
    head = f"  {'band':>5} | " + " | ".join(f"{s + ' pos [m]':>24}" for s in result.band_rms)
    head += " || " + " | ".join(f"{s + ' att [deg]':>24}" for s in result.band_rms)
    lines.append(head)
    bands = list(next(iter(result.band_rms.values())))
    for b in bands:
        if all(math.isnan(result.band_rms[s][b][0]) for s in result.band_rms):
            continue  # no epoch of this scenario in that band
        pos = " | ".join(
            f"{result.band_rms[s][b][0]:10.5f} ({result.band_sigma[s][b][0]:10.5f})"
            for s in result.band_rms
        )
        att = " | ".join(
            f"{result.band_rms[s][b][1]:10.5f} ({result.band_sigma[s][b][1]:10.5f})"
            for s in result.band_rms
        )
        lines.append(f"  {b:>5} | {pos} || {att}")
    lines.append(
        f"  within 3 sigma (t > {result.t_min:g} s): "
        + ", ".join(f"{s} {100 * f:.2f} %" for s, f in result.within_3sigma.items())
    )
    if result.dropout_within_3sigma:
        lines.append(
            "  within 3 sigma through the dropouts (+1 s): "
            + ", ".join(f"{s} {100 * f:.2f} %" for s, f in result.dropout_within_3sigma.items())
        )
    for m, worst in result.bias_error_at.items():
        lines.append(
            f"  {m} worst bias error at t = {result.bias_time:g} s / Table 6 amplitude: accel "
            + ", ".join(f"{100 * v:.1f} %" for v in worst[:3])
            + "; gyro "
            + ", ".join(f"{100 * v:.1f} %" for v in worst[3:])
        )
    lines.append(
        f"  GLSDC solves with <= 10 iterations: {100 * result.glsdc_iterations_le10:.2f} %"
    )
    return "\n".join(lines)
