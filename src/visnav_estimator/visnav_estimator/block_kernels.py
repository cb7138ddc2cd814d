"""The estimator's steady-state epochs, a block of inputs per compiled call.

:meth:`visnav_estimator.estimator.Estimator.process_block` hands a block of decoded
inputs (IMU samples and line-of-sight sets, in arrival order) to :func:`run_block`,
which does for each what :meth:`~visnav_estimator.estimator.Estimator.on_imu` and
:meth:`~visnav_estimator.estimator.Estimator.on_los` do while a filter runs normally
(in the ``glsdc`` mode: while GLSDC starts warm from its last solution): the same
checks, the same kernels called with the same arguments in the same order
(:func:`visnav_estimator.ekf_kernels.imu_propagate`,
:func:`~visnav_estimator.ekf_kernels.imu_step`,
:func:`~visnav_estimator.ekf_kernels.zero_accel_step`,
:func:`visnav_estimator.glsdc_kernels.solve_attempt`, ...) and the same health rules, so the
results are the same bits. It releases the GIL, so the offline tool reads and writes its
bags meanwhile.

Anything else stops the call *before* the input changes any state, and the estimator
takes that input through ``on_imu``/``on_los`` itself: an input those would reject, the
filter's start or restart (no filter yet, a divergence, a numerically failed update, a
coast beyond ``max_coast_time``), a GLSDC warm start that does not converge (the
fallback starts are the estimator's), a cold GLSDC start in the ``glsdc`` mode. Those are
rare; the common epoch costs no interpreter time.

The estimator's state travels in the arrays of :func:`run_block` (layout: the ``ST_*``
indices); the estimator copies it in before and out after each call.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from visnav_estimator import ekf_kernels as k
from visnav_estimator import glsdc_kernels as g
from visnav_estimator._jit import kernel

__all__ = ["mean_offset", "run_block", "warm_up"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

# Input kinds (``kind`` of :func:`run_block`).
KIND_IMU = 0
KIND_LOS = 1
KIND_SKIP = 2  # not an input (malformed): the estimator never sees it
KIND_TAKE = 3  # an input the estimator takes itself (it rejects it, saying why)

# What became of each input (``done`` of :func:`run_block`).
DONE_IMU = 0
DONE_LOS = 1
DONE_SKIPPED = 2
DONE_TAKEN = 3  # not written by run_block: the estimator took the input itself

# Modes (``cfg[CFG_MODE]``).
MODE_OTHER = 0
MODE_EKF = 1
MODE_EKF_IMU = 2
MODE_GLSDC = 3

# Health codes of a record.
HEALTH_OK = 0
HEALTH_COASTING = 1
HEALTH_DEGRADED = 2

# GLSDC outcome of a record.
GLSDC_CONVERGED = 0
GLSDC_TOO_FEW = 1

# State scalars ``st``.
ST_T = 0  # filter time, s
ST_UPDATES = 1  # filter updates since its start (the gate warm-up counts them)
ST_LAST_LOS = 2  # stamp of the last accepted line-of-sight set
ST_LAST_IMU = 3  # stamp of the last accepted IMU sample
ST_LAST_GOOD = 4  # filter time of the last accepted update
ST_BAD = 5  # consecutive bad epochs
ST_IMU_DT = 6  # the IMU filter's sample interval (NaN before two samples)
ST_HAS_HELD = 7  # the estimator holds an IMU sample (``held``)
ST_HAS_GLSDC = 8  # the last GLSDC solution converged (``last_glsdc``)
ST_FILTER_IMU = 9  # the IMU filter holds a sample (its stamp: ST_FILTER_IMU_STAMP)
ST_FILTER_IMU_STAMP = 10
ST_HAS_FILTER = 11
ST_JUST_REINIT = 12
ST_SIZE = 13

# Constants ``cfg``.
CFG_MODE = 0
CFG_GATE = 1  # the filter's per-beacon 2-dof NIS threshold
CFG_MAX_COAST = 2
CFG_DIVERGENCE_EPOCHS = 3
CFG_MAX_POSITION_STD = 4
CFG_UNIT_TOLERANCE = 5
CFG_MAX_ITERATIONS = 6
CFG_MAX_HALVINGS = 7
CFG_TOLERANCE = 8
CFG_MAX_CONDITION = 9
CFG_MIN_BEACONS = 10
CFG_Q_VELOCITY = 11
CFG_Q_RATE = 12
CFG_SO_THRESHOLD = 13
CFG_SO_MAX_RELATIVE = 14
CFG_SO_STEP = 15
CFG_GROUP_TOLERANCE = 16
CFG_GATE_WARMUP = 17
CFG_NG2 = slice(18, 21)  # the gyro's white-noise variances N_g², per axis
CFG_MAX_JUMP = 21  # a stamp this far (s) ahead of the last ones is the estimator's
CFG_ACCEL_RANGE = 22  # IMU plausibility (the estimator's checks; beyond: its input)
CFG_GYRO_RANGE = 23
CFG_ACCEL_STEP = 24
CFG_GYRO_STEP = 25
CFG_SIZE = 26

# Float record of a line-of-sight epoch (``rec_f``).
R_STAMP = 0
R_GLSDC_STAMP = 1
R_EST_STAMP = 2
R_NIS = 3
R_SINCE = 4
R_COND = 5
R_J = 6
R_OUT = 7  # (12,)
R_P_OUT = 19  # (144,)
R_BIAS = 163  # (6,)
R_P_BIAS = 169  # (36,)
R_POSE = 205  # (42,) GLSDC p, σ, P
R_SIZE = 247

# Integer record (``rec_i``).
RI_N = 0
RI_USED = 1
RI_DOF = 2
RI_HEALTH = 3
RI_GLSDC = 4
RI_ITERATIONS = 5
RI_HALVINGS = 6
RI_SIZE = 7


@kernel
def mean_offset(off: FloatArray) -> float:
    """Mean of an epoch's ``t_offset`` (0 for no beacons), summed in index order."""
    n: int = off.shape[0]
    if n == 0:
        return 0.0
    total = 0.0
    for i in range(n):
        total += off[i]
    mean: float = total / n
    return mean


@kernel
def _lookup(
    ids: IntArray, sorted_ids: IntArray, sorted_beacons: FloatArray
) -> tuple[bool, FloatArray]:
    """Beacon positions of ``ids``; False for a repeated or unknown id."""
    n = ids.shape[0]
    X = np.empty((n, 3))
    for i in range(n):
        for j in range(i):
            if ids[j] == ids[i]:
                return False, X
    m = sorted_ids.shape[0]
    for i in range(n):
        pos = np.searchsorted(sorted_ids, ids[i])
        if pos >= m or sorted_ids[pos] != ids[i]:
            return False, X
        for a in range(3):
            X[i, a] = sorted_beacons[pos, a]
    return True, X


@kernel
def _imu_plausible(a: FloatArray, w: FloatArray, held: FloatArray, has_held: bool,
                   cfg: FloatArray) -> bool:
    """Whether a finite sample is within the IMU's range and steps from the held one
    within the step limits (else the estimator judges it)."""
    for j in range(3):
        if abs(a[j]) > cfg[CFG_ACCEL_RANGE] or abs(w[j]) > cfg[CFG_GYRO_RANGE]:
            return False
        if has_held and (
            abs(a[j] - held[1 + j]) > cfg[CFG_ACCEL_STEP]
            or abs(w[j] - held[4 + j]) > cfg[CFG_GYRO_STEP]
        ):
            return False
    return True


@kernel
def run_block(
    kind: IntArray,
    stamps: FloatArray,
    imu: FloatArray,
    start: IntArray,
    count: IntArray,
    ids: IntArray,
    vec: FloatArray,
    sig: FloatArray,
    off: FloatArray,
    first: int,
    st: FloatArray,
    x: FloatArray,
    P: FloatArray,
    u: FloatArray,
    held: FloatArray,
    last_glsdc: FloatArray,
    cfg: FloatArray,
    nis_threshold: FloatArray,
    sorted_ids: IntArray,
    sorted_beacons: FloatArray,
    done: IntArray,
    rec_f: FloatArray,
    rec_i: IntArray,
) -> tuple[int, int]:
    """Process inputs ``first, first + 1, ...`` of the block while they are steady-state.

    Args:
        kind: (M,) ``KIND_*`` of each input.
        stamps: (M,) stamps, s after the run's time reference (the estimator's
            ``(t_ns - t0) / 1e9``).
        imu: (M, 6) specific force and rate of the IMU samples.
        start, count: (M,) the line-of-sight sets' rows in ``ids``, ``vec``, ``sig``,
            ``off`` (beacon ids, unit vectors (K, 3), 1-sigma, ``t_offset``).
        first: the first input to process.
        st, x, P, u, held, last_glsdc: the estimator's state (module docstring), updated
            in place: scalars ``ST_*``, the filter state and covariance, the IMU filter's
            model vector, the held sample ``[stamp, f, ω]``, the last GLSDC ``[p, σ]``.
        cfg: constants ``CFG_*``; ``nis_threshold``: the NIS gate of each dof.
        sorted_ids, sorted_beacons: the configured beacons, sorted by id.
        done: (M,) written ``DONE_*`` for each input processed.
        rec_f, rec_i: records of the processed line-of-sight sets, in order.

    Returns:
        ``(next input, records written)``: the first input not processed (``M`` when
        all were), which the estimator takes itself.
    """
    n_in = kind.shape[0]
    mode = int(cfg[CFG_MODE])
    n_rec = 0
    zero3 = np.zeros(3)
    pose = np.empty(g.POSE_SIZE)
    for i in range(first, n_in):
        what = kind[i]
        stamp = stamps[i]
        if what == KIND_SKIP:
            done[i] = DONE_SKIPPED
            continue
        if what == KIND_TAKE:
            return i, n_rec
        if stamp - max(st[ST_LAST_LOS], st[ST_LAST_IMU]) > cfg[CFG_MAX_JUMP]:
            return i, n_rec  # far ahead: a candidate time base, the estimator's
        if what == KIND_IMU:
            a = imu[i, 0:3]
            w = imu[i, 3:6]
            if not (math.isfinite(stamp) and k.all_finite(a) and k.all_finite(w)):
                return i, n_rec
            if stamp <= st[ST_LAST_IMU]:
                return i, n_rec
            if not _imu_plausible(a, w, held, st[ST_HAS_HELD] != 0.0, cfg):
                return i, n_rec
            st[ST_LAST_IMU] = stamp
            held[0] = stamp
            held[1:7] = imu[i]
            st[ST_HAS_HELD] = 1.0
            if mode == MODE_EKF_IMU and st[ST_HAS_FILTER] != 0.0:
                if st[ST_FILTER_IMU] != 0.0 and stamp > st[ST_FILTER_IMU_STAMP]:
                    st[ST_IMU_DT] = stamp - st[ST_FILTER_IMU_STAMP]
                dt = stamp - st[ST_T]
                if dt > 0.0:
                    k.imu_propagate(x, P, dt, u)
                    st[ST_T] = stamp
                st[ST_FILTER_IMU] = 1.0
                st[ST_FILTER_IMU_STAMP] = stamp
                u[k.IMU_ACCEL] = a
                u[k.IMU_GYRO] = w
            done[i] = DONE_IMU
            continue
        # ---- a line-of-sight set: in the ekf modes only while a filter runs
        if mode == MODE_OTHER:
            return i, n_rec
        if mode != MODE_GLSDC and (st[ST_HAS_FILTER] == 0.0 or st[ST_JUST_REINIT] != 0.0):
            return i, n_rec
        if not math.isfinite(stamp) or stamp <= st[ST_LAST_LOS]:
            return i, n_rec
        s0 = start[i]
        n = count[i]
        b = vec[s0:s0 + n]
        sg = sig[s0:s0 + n]
        of = off[s0:s0 + n]
        if k.check_epoch(b, sg, of, cfg[CFG_UNIT_TOLERANCE]) != k.EPOCH_OK:
            return i, n_rec
        known, X = _lookup(ids[s0:s0 + n], sorted_ids, sorted_beacons)
        if not known:
            return i, n_rec
        if mode == MODE_GLSDC:
            if st[ST_HAS_GLSDC] == 0.0:
                return i, n_rec  # a cold start: the estimator's
            status_g, _, iterations, halved, J, cond = g.solve_attempt(
                b, sg, X, last_glsdc.copy(), int(cfg[CFG_MAX_ITERATIONS]),
                int(cfg[CFG_MAX_HALVINGS]), cfg[CFG_TOLERANCE], cfg[CFG_MAX_CONDITION],
                int(cfg[CFG_MIN_BEACONS]), pose,
            )
            glsdc_stamp = stamp + mean_offset(of)
            if status_g == g.CONVERGED:
                st[ST_LAST_GOOD] = glsdc_stamp
                last_glsdc[:] = pose[0:6]
                outcome = GLSDC_CONVERGED
            elif status_g == g.TOO_FEW_BEACONS:
                outcome = GLSDC_TOO_FEW
            else:
                return i, n_rec  # the estimator's fallback starts
            st[ST_LAST_LOS] = stamp
            rf = rec_f[n_rec]
            ri = rec_i[n_rec]
            rf[R_STAMP] = stamp
            rf[R_GLSDC_STAMP] = glsdc_stamp
            rf[R_SINCE] = stamp - st[ST_LAST_GOOD]
            rf[R_COND] = cond
            rf[R_J] = J
            if outcome == GLSDC_CONVERGED:
                rf[R_POSE:R_POSE + g.POSE_SIZE] = pose
            ri[RI_N] = n
            ri[RI_GLSDC] = outcome
            ri[RI_ITERATIONS] = iterations
            ri[RI_HALVINGS] = halved
            n_rec += 1
            done[i] = DONE_LOS
            continue
        if n > 0 and stamp - st[ST_LAST_GOOD] > cfg[CFG_MAX_COAST]:
            return i, n_rec
        # GLSDC's warm start, taken before the filter moves
        x_start = np.empty(6)
        if st[ST_HAS_GLSDC] != 0.0:
            x_start[:] = last_glsdc
        else:
            x_start[:] = x[0:6]
        rate_var = zero3
        if mode == MODE_EKF_IMU and math.isfinite(st[ST_IMU_DT]) and st[ST_IMU_DT] > 0.0:
            rate_var = cfg[CFG_NG2] / st[ST_IMU_DT]
        # The filter on copies: the input may still go back to the estimator.
        xw = x.copy()
        Pw = P.copy()
        t = st[ST_T]
        updates = st[ST_UPDATES]
        nis = 0.0
        dof = 0
        n_acc = 0
        if n == 0:
            dt = stamp - t
            if mode == MODE_EKF_IMU:
                if dt > 0.0:
                    k.imu_propagate(xw, Pw, dt, u)
                    t = stamp
                gyro = u[k.IMU_GYRO] if st[ST_FILTER_IMU] != 0.0 else xw[12:15]
                out, P_out = k.output_state(xw, Pw, gyro - xw[12:15], 12, -1.0, rate_var)
            else:
                if dt > 0.0:
                    k.zero_accel_propagate(xw, Pw, dt, cfg[CFG_Q_VELOCITY], cfg[CFG_Q_RATE])
                    t = stamp
                out, P_out = k.output_state(xw, Pw, xw[9:12].copy(), 9, 1.0, zero3)
        else:
            use_gate = updates >= cfg[CFG_GATE_WARMUP]
            updates += 1.0
            if mode == MODE_EKF_IMU:
                status, n_acc, nis, dof, t, x_new, P_new, out, P_out = k.imu_step(
                    xw, Pw, t, stamp, of, b, sg, X, u, cfg[CFG_GATE], use_gate,
                    cfg[CFG_SO_THRESHOLD], cfg[CFG_SO_MAX_RELATIVE], cfg[CFG_SO_STEP],
                    cfg[CFG_GROUP_TOLERANCE], rate_var,
                )
            else:
                status, n_acc, nis, dof, t, x_new, P_new, out, P_out = k.zero_accel_step(
                    xw, Pw, t, stamp, of, b, sg, X, cfg[CFG_Q_VELOCITY], cfg[CFG_Q_RATE],
                    cfg[CFG_GATE], use_gate, cfg[CFG_SO_THRESHOLD], cfg[CFG_SO_MAX_RELATIVE],
                    cfg[CFG_SO_STEP], cfg[CFG_GROUP_TOLERANCE],
                )
            if status == k.UPDATE_ZERO_RANGE or status == k.UPDATE_NOT_POSITIVE_DEFINITE:
                return i, n_rec
            if status == k.UPDATE_OK:
                xw = x_new
                Pw = P_new
        last_good = st[ST_LAST_GOOD]
        if n_acc > 0:
            last_good = t
        bad = n > 0 and (n_acc == 0 or nis > nis_threshold[dof])
        n_bad = st[ST_BAD] + 1.0 if bad else 0.0
        v_max = max(Pw[0, 0], max(Pw[1, 1], Pw[2, 2]))
        if not math.isfinite(v_max) or v_max < 0.0:
            return i, n_rec
        if n_bad >= cfg[CFG_DIVERGENCE_EPOCHS] or math.sqrt(v_max) > cfg[CFG_MAX_POSITION_STD]:
            return i, n_rec
        status_g, _, iterations, halved, J, cond = g.solve_attempt(
            b, sg, X, x_start, int(cfg[CFG_MAX_ITERATIONS]), int(cfg[CFG_MAX_HALVINGS]),
            cfg[CFG_TOLERANCE], cfg[CFG_MAX_CONDITION], int(cfg[CFG_MIN_BEACONS]), pose,
        )
        if status_g == g.CONVERGED:
            outcome = GLSDC_CONVERGED
        elif status_g == g.TOO_FEW_BEACONS:
            outcome = GLSDC_TOO_FEW
        else:
            return i, n_rec  # the estimator's fallback starts
        # ---- commit
        x[:] = xw
        P[:, :] = Pw
        st[ST_T] = t
        st[ST_UPDATES] = updates
        st[ST_LAST_LOS] = stamp
        st[ST_LAST_GOOD] = last_good
        st[ST_BAD] = n_bad
        if outcome == GLSDC_CONVERGED:
            st[ST_HAS_GLSDC] = 1.0
            last_glsdc[:] = pose[0:6]
        rf = rec_f[n_rec]
        ri = rec_i[n_rec]
        rf[R_STAMP] = stamp
        rf[R_GLSDC_STAMP] = stamp + mean_offset(of)
        rf[R_EST_STAMP] = t
        rf[R_NIS] = nis
        rf[R_SINCE] = max(0.0, t - last_good)
        rf[R_COND] = cond
        rf[R_J] = J
        rf[R_OUT:R_OUT + 12] = out
        rf[R_P_OUT:R_P_OUT + 144] = P_out.ravel()
        if mode == MODE_EKF_IMU:
            rf[R_BIAS:R_BIAS + 6] = xw[9:15]
            for r in range(6):
                for c in range(6):
                    rf[R_P_BIAS + 6 * r + c] = Pw[9 + r, 9 + c]
        if outcome == GLSDC_CONVERGED:
            rf[R_POSE:R_POSE + g.POSE_SIZE] = pose
        ri[RI_N] = n
        ri[RI_USED] = n_acc
        ri[RI_DOF] = dof
        ri[RI_HEALTH] = HEALTH_COASTING if n == 0 else (HEALTH_DEGRADED if bad else HEALTH_OK)
        ri[RI_GLSDC] = outcome
        ri[RI_ITERATIONS] = iterations
        ri[RI_HALVINGS] = halved
        n_rec += 1
        done[i] = DONE_LOS
    return n_in, n_rec


def warm_up() -> None:
    """Compile (or load from the cache) :func:`run_block` and :func:`mean_offset`."""
    z_i = np.zeros(1, dtype=np.int64)
    kind = np.full(1, KIND_SKIP, dtype=np.int64)
    run_block(
        kind, np.zeros(1), np.zeros((1, 6)), z_i, z_i, np.zeros(0, dtype=np.int64),
        np.zeros((0, 3)), np.zeros(0), np.zeros(0), 0, np.zeros(ST_SIZE), np.zeros(15),
        np.zeros((15, 15)), np.zeros(k.IMU_MODEL_SIZE), np.zeros(7), np.zeros(6),
        np.zeros(CFG_SIZE), np.zeros(1), z_i, np.zeros((1, 3)), np.empty(1, dtype=np.int64),
        np.empty((0, R_SIZE)), np.empty((0, RI_SIZE), dtype=np.int64),
    )
    mean_offset(np.zeros(2))
