r"""Accuracy of one filter mode over one simulated seed: the open-loop campaign case.

A seed's world (``visnav_sim.world.World``) is simulated in-process (no bags) and its
epochs run through one :class:`visnav_estimator.estimator.Estimator` in one filter mode
(``glsdc``, ``ekf`` or ``ekf_imu``), a block of inputs at a time
(:meth:`~visnav_estimator.estimator.Estimator.process_block`). Per estimate, against the
exact truth at the estimate's own stamp (``visnav_sim.trajectory.truth_at``):

* NEES of position+attitude, ``ε = eᵀ P⁻¹ e`` with ``e = [p̂ − p, σ̂ − σ]`` and the
  estimate's own 6×6 ``[p, σ]`` covariance (6 dof);
* per-axis errors and 1-sigma in the SPEC §1 conventions (position in the target frame,
  attitude about the target axes: ``J P_σσ Jᵀ``, ``J = 4 Aᵀ Bᵀ / (1 + σᵀσ)²``);
* for ``ekf_imu``, the bias errors against the simulator's true biases.

:func:`summarize` reduces a run to one result row of scalars (per range band of SPEC §7:
the number of estimates, the per-axis RMS error and the RMS of the predicted 1-sigma;
the 3-sigma containment counts; the bias errors at ``bias_time``) and the NEES series
after ``t_min`` that the campaign report pools over seeds.

NEES test (Bar-Shalom): with ``N`` runs the run-averaged NEES ``ε̄(t) = (1/N) Σ ε_i(t)``
of a consistent filter is distributed as ``χ²(6N)/N``, whose two-sided 95 % interval is
``[χ²_{6N}(0.025), χ²_{6N}(0.975)] / N`` (:func:`nees_interval`). The campaign report
compares the time average of ``ε̄(t)`` after ``t_min`` with it; a time average has the
same mean and a smaller spread, so the single-time interval is a conservative acceptance
interval for it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation
from scipy.stats import chi2
from visnav_estimator.estimator import NS_PER_S, Estimator, EstimatorOutput, InputBlock
from visnav_estimator.report import BANDS, DOCK_SECONDS
from visnav_msgs_py.attitude import ros_orientation_jacobian
from visnav_sim.scenario import Scenario, load_scenario
from visnav_sim.trajectory import truth_at
from visnav_sim.world import Epoch, World

from visnav_estimator.config import EstimatorConfig
from visnav_testbed.errors import CaseError

__all__ = [
    "BAND_NAMES",
    "ModeRun",
    "SeedWorld",
    "band_masks",
    "errors_against_truth",
    "nees_interval",
    "prepare_seed",
    "run_mode",
    "summarize",
]

FloatArray = NDArray[np.float64]

#: Range bands of SPEC §7 (±10 % around each range, m) and the last ``DOCK_SECONDS``.
BAND_NAMES: tuple[str, ...] = (*(f"{c:g}" for c in BANDS), "dock")

#: Inputs per :meth:`Estimator.process_block` call.
_BLOCK = 256


class ModeRun(NamedTuple):
    """Per-estimate results of one filter mode over one seed (K estimates).

    Attributes:
        t: (K,) estimate stamps, s; epoch: (K,) epoch indices.
        range: (K,) true distance to the beacon centroid, m.
        nees: (K,) NEES of ``[p, σ]`` (6 dof).
        dp, sp: (K, 3) position error and 1-sigma, target frame, m.
        dth, sth: (K, 3) attitude error and 1-sigma about the target axes, rad.
        bias_err, bias_std: (K, 6) ``[b_a, b_g]`` error and 1-sigma (``ekf_imu``), else None.
        iterations: (E,) GLSDC iterations of every epoch (E epochs), converged or not.
        estimator_s: seconds spent in the estimator.
    """

    t: FloatArray
    epoch: NDArray[np.intp]
    range: FloatArray
    nees: FloatArray
    dp: FloatArray
    sp: FloatArray
    dth: FloatArray
    sth: FloatArray
    bias_err: FloatArray | None
    bias_std: FloatArray | None
    iterations: FloatArray
    estimator_s: float


class SeedWorld(NamedTuple):
    """One seed's simulated world, prepared once and run through any number of settings.

    Attributes:
        scenario: the loaded scenario (with the campaign's duration, if it sets one).
        seed: the simulator seed.
        world: the simulator's ``World``; epochs: its epochs, in order.
        centroid: (3,) beacon centroid, target frame, m.
    """

    scenario: Scenario
    seed: int
    world: World
    epochs: list[Epoch]
    centroid: FloatArray


def nees_interval(dof: int, runs: int, probability: float = 0.95) -> tuple[float, float]:
    """Two-sided interval of the run-averaged NEES, ``χ²_{dof·runs}`` quantiles / runs."""
    if dof < 1 or runs < 1:
        raise CaseError(f"nees_interval needs dof >= 1 and runs >= 1, got {dof!r}, {runs!r}")
    a = 0.5 * (1.0 - probability)
    lo, hi = chi2.ppf([a, 1.0 - a], dof * runs)
    return float(lo) / runs, float(hi) / runs


def load_case_scenario(scenario: str, duration: float | None = None) -> Scenario:
    """``scenario`` (shipped name or YAML path), shortened to ``duration`` s when given.

    Raises:
        CaseError: ``duration`` is not positive or longer than the scenario.
    """
    sc = load_scenario(scenario)
    if duration is None:
        return sc
    if not duration > 0.0 or duration > sc.duration:
        raise CaseError(
            f"duration {duration!r} s must be > 0 and <= the scenario's {sc.duration!r} s"
        )
    return dataclasses.replace(sc, duration=float(duration))


def prepare_seed(scenario: str, seed: int, duration: float | None = None) -> SeedWorld:
    """Simulate every epoch of one seed of ``scenario`` (shipped name or YAML path).

    Args:
        scenario: shipped scenario name or YAML path.
        seed: simulator seed (>= 0).
        duration: run length, s (default: the scenario's own); the trajectory is the
            scenario's, cut short.
    """
    sc = load_case_scenario(scenario, duration)
    world = World(sc, seed=seed)
    epochs = [world.epoch(k) for k in range(world.n_epochs)]
    centroid = np.asarray(sc.beacon_positions, dtype=np.float64).mean(axis=0)
    return SeedWorld(sc, seed, world, epochs, centroid)


def errors_against_truth(
    p: FloatArray, s: FloatArray, P6: FloatArray, truth_p: FloatArray, truth_sigma: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Errors of K estimates against truth at the same stamps.

    Args:
        p: (K, 3) estimated positions, target frame, m; s: (K, 3) estimated MRPs.
        P6: (K, 6, 6) covariances of ``[p, σ]``.
        truth_p: (K, 3) true positions, m; truth_sigma: (K, 3) true MRPs.

    Returns:
        ``(nees (K,), dp (K,3) m, sp (K,3) m, dth (K,3) rad, sth (K,3) rad)``.
    """
    dp = p - truth_p
    s_true = np.asarray(truth_sigma, dtype=np.float64)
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
    sym = 0.5 * (P6 + np.swapaxes(P6, 1, 2))
    J = ros_orientation_jacobian(s)
    att = np.einsum("kij,kjl,kil->ki", J, sym[:, 3:6, 3:6], J)
    sp = np.sqrt(np.maximum(np.diagonal(sym[:, :3, :3], axis1=1, axis2=2), 0.0))
    sth = np.sqrt(np.maximum(att, 0.0))
    return nees, dp, sp, dth, sth


def _estimate(est: Estimator, epochs: Sequence[Epoch]) -> list[EstimatorOutput]:
    """Each epoch's output: its IMU samples, then its line-of-sight set (stamps in
    integer ns), a block of inputs at a time.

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


def run_mode(prepared: SeedWorld, config: EstimatorConfig, mode: str) -> ModeRun:
    """Run a prepared seed through one estimator in ``mode`` (the world is not changed,
    so it can be run again).

    Raises:
        CaseError: the run produced no estimate.
        ConfigError: ``mode`` is not a filter mode.
    """
    import time

    sc, world, epochs = prepared.scenario, prepared.world, prepared.epochs
    est = Estimator(config.with_updates(mode=mode))
    start = time.perf_counter()
    outs = _estimate(est, epochs)
    estimator_s = time.perf_counter() - start
    idx = np.array([k for k, o in enumerate(outs) if o.estimate is not None], dtype=np.intp)
    ests = [e for e in (o.estimate for o in outs) if e is not None]
    if not ests:
        raise CaseError(
            f"mode {mode!r} gave no estimate over {len(outs)} epochs of {sc.name!r} "
            f"seed {prepared.seed!r}"
        )
    # run time, s since the first epoch (the truth's and the IMU batch's time base)
    rel_ns = np.array([e.stamp for e in ests], dtype=np.int64) - world.start_time_ns
    t: FloatArray = rel_ns.astype(np.float64) / float(NS_PER_S)
    tr = truth_at(sc, t)
    nees, dp, sp, dth, sth = errors_against_truth(
        np.array([e.position for e in ests]),
        np.array([e.sigma for e in ests]),
        np.array([e.P[:6, :6] for e in ests]),
        tr.p,
        np.asarray(tr.sigma, dtype=np.float64),
    )
    bias_err = bias_std = None
    if mode == "ekf_imu":
        imu = world.imu_batch
        true_b = np.column_stack(
            [np.interp(t, imu.t, imu.accel_bias[:, j]) for j in range(3)]
            + [np.interp(t, imu.t, imu.gyro_bias[:, j]) for j in range(3)]
        )
        b_est = np.array([np.r_[e.accel_bias, e.gyro_bias] for e in ests])
        bias_err = b_est - true_b
        bias_std = np.sqrt(np.array([np.diag(e.P_bias) for e in ests if e.P_bias is not None]))
    return ModeRun(
        t=t,
        epoch=idx,
        range=np.linalg.norm(tr.p - prepared.centroid, axis=1),
        nees=nees,
        dp=dp,
        sp=sp,
        dth=dth,
        sth=sth,
        bias_err=bias_err,
        bias_std=bias_std,
        iterations=np.array([float(o.glsdc.iterations) for o in outs]),
        estimator_s=estimator_s,
    )


def band_masks(run: ModeRun, t_min: float) -> dict[str, NDArray[np.bool_]]:
    """Band name -> (K,) mask of the settled estimates (``t > t_min``) in that band: range
    within ±10 % of 60, 30, 10, 5 m, and ``dock``, the run's last ``DOCK_SECONDS``."""
    settled = run.t > t_min
    masks = {f"{c:g}": settled & (np.abs(run.range - c) <= 0.1 * c) for c in BANDS}
    t_end = float(run.t[-1]) if run.t.size else 0.0
    masks["dock"] = settled & (run.t >= t_end - DOCK_SECONDS)
    return masks


def _rms(x: FloatArray) -> float | None:
    """Per-axis RMS of (n, 3) rows, or None for no rows."""
    return math.sqrt(float(np.mean(np.sum(x * x, axis=1)) / 3.0)) if x.shape[0] else None


def summarize(
    run: ModeRun, prepared: SeedWorld, t_min: float = 5.0, bias_time: float = 40.0
) -> dict[str, Any]:
    """One result row of a run (the open-loop columns of
    :data:`visnav_testbed.store.OPEN_LOOP_SCHEMA`).

    Band columns ``b{band}_n`` (estimates), ``b{band}_pos_rms`` (m), ``b{band}_att_rms_deg``,
    ``b{band}_pos_sigma`` (RMS predicted 1-sigma, m), ``b{band}_att_sigma_deg``; the RMS
    values are None for an empty band. ``within3_n`` of ``within3_total`` error components
    lie within 3 sigma after ``t_min``; ``dropout_within3_*`` the same inside the dropout
    windows (+1 s). ``bias_err_at``: |bias error| at ``bias_time`` over the scenario's
    bias amplitudes (6,), None unless ``ekf_imu`` runs that long. ``nees_epoch`` /
    ``nees``: the NEES series after ``t_min``.
    """
    row: dict[str, Any] = {}
    for b, mk in band_masks(run, t_min).items():
        pos, att = _rms(run.dp[mk]), _rms(run.dth[mk])
        row[f"b{b}_n"] = int(np.count_nonzero(mk))
        row[f"b{b}_pos_rms"] = pos
        row[f"b{b}_att_rms_deg"] = None if att is None else math.degrees(att)
        row[f"b{b}_pos_sigma"] = _rms(run.sp[mk])
        s_att = _rms(run.sth[mk])
        row[f"b{b}_att_sigma_deg"] = None if s_att is None else math.degrees(s_att)
    after = run.t > t_min
    ok = np.concatenate([np.abs(run.dp) <= 3 * run.sp, np.abs(run.dth) <= 3 * run.sth], axis=1)
    row["estimates"] = int(run.t.size)
    row["settled"] = int(np.count_nonzero(after))
    pos, att = _rms(run.dp[after]), _rms(run.dth[after])
    row["pos_rms"] = pos
    row["att_rms_deg"] = None if att is None else math.degrees(att)
    row["within3_n"] = int(np.count_nonzero(ok[after]))
    row["within3_total"] = int(ok[after].size)
    inw = np.zeros(run.t.shape, dtype=bool)
    for w in prepared.world.windows:
        inw |= (run.t >= w.t_start) & (run.t < w.t_end + 1.0)
    row["dropout_within3_n"] = int(np.count_nonzero(ok[inw]))
    row["dropout_within3_total"] = int(ok[inw].size)
    row["nees_mean"] = float(np.mean(run.nees[after])) if np.any(after) else None
    row["nees_epoch"] = run.epoch[after].astype(np.int32)
    row["nees"] = run.nees[after].astype(np.float32)
    row["bias_err_at"] = None
    if run.bias_err is not None:
        k = int(np.searchsorted(run.t, bias_time))
        if k < run.bias_err.shape[0]:
            imu = prepared.scenario.imu
            amp = np.r_[imu.accel.bias_amplitude, imu.gyro.bias_amplitude]
            row["bias_err_at"] = np.abs(run.bias_err[k]) / np.where(amp > 0, amp, 1.0)
    row["glsdc_solves"] = int(run.iterations.size)
    row["glsdc_le10"] = int(np.count_nonzero(run.iterations <= 10))
    row["epochs"] = int(prepared.world.n_epochs)
    row["estimator_s"] = float(run.estimator_s)
    return row
