"""Tests of the estimation pipeline (visnav_estimator.estimator)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from visnav_estimator.errors import ConfigError, EstimatorError
from visnav_estimator.estimator import UNKNOWN_VARIANCE, Estimator, RejectedMeasurement

from visnav_estimator.config import EstimatorConfig

sys.path.insert(0, str(Path(__file__).resolve().parent))
from estimator_synthetic import BEACON_IDS, IMU_CFG, imu_truth, los_set, measure, ns

DT = 0.01


def _los(stamp, b, ids=BEACON_IDS, offsets=None):
    return los_set(stamp, b, ids, offsets)


def _feed(est, run, k0, k1, rng, mask_fn=None, imu=True):
    outs = []
    for k in range(k0, k1):
        t = run.truth.t[k]
        if imu:
            est.on_imu(ns(t), run.accel[k], run.gyro[k])
        mask = np.ones(8, bool) if mask_fn is None else mask_fn(k)
        b = measure(rng, run.truth.p[k], run.truth.R[k])[mask]
        outs.append(est.on_los(_los(t, b, BEACON_IDS[mask])))
    return outs


@pytest.fixture(scope="module")
def run():
    return imu_truth(np.random.default_rng(31), 700)


def _err(out, run, k):
    e = out.estimate
    return np.r_[e.position - run.truth.p[k], e.sigma - run.truth.sigma[k]]


def test_glsdc_mode_reports_the_geometric_pose(run) -> None:
    est = Estimator(EstimatorConfig(mode="glsdc"))
    outs = _feed(est, run, 0, 20, np.random.default_rng(1), imu=False)
    for k, out in enumerate(outs):
        assert out.glsdc.converged and out.health == "ok"
        np.testing.assert_array_equal(out.estimate.position, out.glsdc.p)
        np.testing.assert_array_equal(out.estimate.P[:6, :6], out.glsdc.P)
        assert np.all(np.diag(out.estimate.P)[6:] == UNKNOWN_VARIANCE)
        err = _err(out, run, k)
        assert float(err @ np.linalg.solve(out.glsdc.P, err)) < 30.0
    # Warm start after the first epoch: few iterations.
    assert max(o.glsdc.iterations for o in outs[1:]) <= 4


@pytest.mark.parametrize("mode", ["ekf", "ekf_imu"])
def test_filter_modes_initialize_from_glsdc_and_converge(run, mode) -> None:
    est = Estimator(EstimatorConfig(mode=mode, **IMU_CFG))
    outs = _feed(est, run, 0, 300, np.random.default_rng(2))
    assert outs[0].health == "initializing" and outs[0].n_used == 0
    # GLSDC's covariance with the second-order terms: never smaller, close at this range.
    P_init, P_glsdc = outs[0].estimate.P[:6, :6], outs[0].glsdc.P
    np.testing.assert_allclose(P_init, P_glsdc, rtol=2e-2, atol=1e-3 * np.max(np.diag(P_glsdc)))
    assert np.min(np.linalg.eigvalsh(P_init - P_glsdc)) > -1e-12 * np.max(np.diag(P_glsdc))
    assert all(o.health == "ok" for o in outs[1:])
    last = outs[-1]
    err = _err(last, run, 299)
    nees = float(err @ np.linalg.solve(last.estimate.P[:6, :6], err))
    assert nees < 25.0  # chi-square(6) 0.9997
    # Filtering beats the single-epoch geometry.
    assert np.trace(last.estimate.P[:3, :3]) < 0.2 * np.trace(last.glsdc.P[:3, :3])
    assert last.nis_dof == 16 and last.n_used == 8 and last.time_since_update == 0.0
    P = last.estimate.P
    np.testing.assert_array_equal(P, P.T)
    assert np.all(np.linalg.eigvalsh(P) > 0)
    if mode == "ekf_imu":
        assert last.estimate.accel_bias is not None and last.estimate.P_bias.shape == (6, 6)
        np.testing.assert_allclose(last.estimate.gyro_bias, run.gyro_bias[0], atol=5e-3)
    else:
        assert last.estimate.accel_bias is None
    np.testing.assert_allclose(
        last.estimate.velocity, run.truth.R[299].inv().apply(run.truth.v[299]), atol=0.05
    )


def test_ekf_imu_waits_for_imu_then_coasts_and_uses_two_beacons(run) -> None:
    est = Estimator(EstimatorConfig(mode="ekf_imu", **IMU_CFG))
    rng = np.random.default_rng(3)
    first = _feed(est, run, 0, 1, rng, imu=False)[0]
    assert first.estimate is None and first.health == "no_pose"
    assert "waiting for the first IMU sample" in first.message
    _feed(est, run, 1, 300, rng)
    two = _feed(est, run, 300, 350, rng, mask_fn=lambda k: np.arange(8) < 2)
    assert all(o.n_used == 2 and o.nis_dof == 4 for o in two)
    assert all(not o.glsdc.converged and "too few beacons" in o.glsdc.reason for o in two)
    none = _feed(est, run, 350, 450, rng, mask_fn=lambda k: np.zeros(8, bool))
    assert all(o.health == "coasting" for o in none)
    assert none[-1].time_since_update == pytest.approx(1.0, abs=0.011)
    tr = [np.trace(o.estimate.P[:6, :6]) for o in none]
    assert np.all(np.diff(tr) > 0)
    back = _feed(est, run, 450, 500, rng)
    assert back[0].health == "ok" and back[-1].time_since_update == 0.0
    err = _err(back[-1], run, 499)
    assert float(err @ np.linalg.solve(back[-1].estimate.P[:6, :6], err)) < 25.0


def test_rejections_leave_the_estimator_unchanged(run) -> None:
    cfg = EstimatorConfig(mode="ekf_imu", **IMU_CFG)
    a, b = Estimator(cfg), Estimator(cfg)
    rng_a, rng_b = np.random.default_rng(4), np.random.default_rng(4)
    _feed(a, run, 0, 50, rng_a)
    _feed(b, run, 0, 50, rng_b)
    t = run.truth.t[49]
    good = measure(np.random.default_rng(9), run.truth.p[50], run.truth.R[50])
    cases = [
        (_los(t + 0.005, good, np.r_[BEACON_IDS[:7], 99]), "unknown_beacon", r"\[99\]"),
        (_los(t + 0.005, good, np.r_[BEACON_IDS[:7], 1]), "duplicate_beacon", "repeats"),
        (_los(t, good), "stale_stamp", "not later than"),
        (_los(t + 0.005, good)._replace(stamp=1.5), "malformed", "not an integer of ns"),
        (_los(t + 0.005, np.where(np.eye(8, 3) > 0, np.nan, good)), "non_finite", "NaN"),
        (_los(t + 0.005, good * 1.1), "bad_value", "non-unit"),
    ]
    for los, reason, pattern in cases:
        with pytest.raises(RejectedMeasurement, match=pattern) as info:
            b.on_los(los)
        assert info.value.reason == reason
    for args, reason in (
        ((ns(t), [0.0, np.nan, 0.0], [0.0, 0.0, 0.0]), "non_finite"),
        ((ns(t) - 300_000_000, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]), "stale_stamp"),
        ((ns(t + 1.0), [0.0, 0.0], [0.0, 0.0, 0.0]), "bad_shape"),
        ((float(ns(t + 0.001)), [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]), "malformed"),
    ):
        with pytest.raises(RejectedMeasurement) as info:
            b.on_imu(*args)
        assert info.value.reason == reason
    outs_a = _feed(a, run, 50, 60, rng_a)
    outs_b = _feed(b, run, 50, 60, rng_b)
    for oa, ob in zip(outs_a, outs_b, strict=True):
        np.testing.assert_array_equal(oa.estimate.position, ob.estimate.position)
        np.testing.assert_array_equal(oa.estimate.P, ob.estimate.P)


def test_deterministic_and_reset(run) -> None:
    cfg = EstimatorConfig(mode="ekf", **IMU_CFG)
    est = Estimator(cfg)
    first = _feed(est, run, 0, 40, np.random.default_rng(5))
    est.reset()
    assert est.filter is None
    again = _feed(est, run, 0, 40, np.random.default_rng(5))
    for x, y in zip(first, again, strict=True):
        np.testing.assert_array_equal(x.estimate.position, y.estimate.position)
        np.testing.assert_array_equal(x.estimate.P, y.estimate.P)
        assert (x.nis, x.glsdc.iterations) == (y.nis, y.glsdc.iterations)


def test_divergence_is_detected_and_the_filter_reinitialized(run) -> None:
    cfg = EstimatorConfig(mode="ekf", divergence_epochs=5, **IMU_CFG)
    est = Estimator(cfg)
    rng = np.random.default_rng(6)
    _feed(est, run, 0, 100, rng)
    # Corrupt the filter: 0.5 m off with a tiny covariance (as after a bad update).
    f = est.filter
    x = f.x
    x[0] += 0.5
    f.set_state(f.t, x, np.diag([1e-8] * 6 + [1e-6] * 6))
    outs = _feed(est, run, 100, 120, rng)
    healths = [o.health for o in outs]
    assert healths[:4] == ["degraded"] * 4
    assert healths[4] == "reinitialized" and "consecutive epochs" in outs[4].message
    assert healths[-1] == "ok"
    err = _err(outs[-1], run, 119)
    assert float(err @ np.linalg.solve(outs[-1].estimate.P[:6, :6], err)) < 25.0


def test_long_outage_reinitializes_from_glsdc(run) -> None:
    est = Estimator(EstimatorConfig(mode="ekf", max_coast_time=0.5, **IMU_CFG))
    rng = np.random.default_rng(7)
    _feed(est, run, 0, 100, rng)
    _feed(est, run, 100, 170, rng, mask_fn=lambda k: np.zeros(8, bool))
    back = _feed(est, run, 170, 172, rng)
    assert back[0].health == "reinitialized" and "max_coast_time" in back[0].message
    assert back[1].health == "ok"


def test_time_multiplexed_epochs(run) -> None:
    est = Estimator(EstimatorConfig(mode="ekf", **IMU_CFG))
    rng = np.random.default_rng(8)
    off = np.arange(8) * 1e-3
    v0, a0, w0 = np.array([0.8, -0.3, -0.2]), np.array([-0.02, 0.01, 0.015]), (0.02, -0.03, 0.01)

    def pose(tt):
        return run.truth.p[0] + v0 * tt + 0.5 * a0 * tt**2, run.truth.R[0] * Rotation.from_rotvec(
            np.multiply(w0, tt)
        )

    for k in range(0, 200):
        t = run.truth.t[k]
        # Each beacon seen from the pose of its own sample time.
        b = np.stack([measure(rng, *pose(t + off[i]))[i] for i in range(8)])
        out = est.on_los(_los(t, b, offsets=off))
    assert out.stamp == ns(run.truth.t[199])  # the set's own stamp, exactly
    assert abs(out.estimate.stamp - (out.stamp + 7_000_000)) <= 1
    assert abs(out.glsdc_stamp - (out.stamp + 3_500_000)) <= 1
    p_true, _ = pose(run.truth.t[199] + 0.007)
    std = np.sqrt(np.diag(out.estimate.P)[:3])
    assert np.all(np.abs(out.estimate.position - p_true) < 4 * std)


def test_run_time_control() -> None:
    est = Estimator(EstimatorConfig(mode="ekf"))
    est.set_mode("ekf_imu")
    assert est.mode == "ekf_imu" and est.config.mode == "ekf_imu"
    est.set_gate(0.99)
    assert est.config.outlier_gate == 0.99
    with pytest.raises(ConfigError, match="'kalman'"):
        est.set_mode("kalman")
    with pytest.raises(ConfigError, match=r"outlier_gate 0\.0"):
        est.set_gate(0.0)


def test_outage_reinit_keeps_the_imu_biases(run) -> None:
    est = Estimator(EstimatorConfig(mode="ekf_imu", max_coast_time=0.5, **IMU_CFG))
    rng = np.random.default_rng(10)
    _feed(est, run, 0, 300, rng)
    bias_before, P_before = est.filter.biases()
    _feed(est, run, 300, 370, rng, mask_fn=lambda k: np.zeros(8, bool))
    back = _feed(est, run, 370, 371, rng)[0]
    assert back.health == "reinitialized"
    bias_after, P_after = est.filter.biases()
    np.testing.assert_allclose(bias_after, bias_before, atol=1e-3)
    assert np.trace(P_after) < 2 * np.trace(P_before) + 1e-9


def test_a_failing_filter_is_restarted(run, monkeypatch) -> None:
    est = Estimator(EstimatorConfig(mode="ekf", **IMU_CFG))
    rng = np.random.default_rng(11)
    _feed(est, run, 0, 20, rng)
    broken = est.filter

    def fail(*args, **kwargs):
        raise EstimatorError("innovation covariance at t = 0.2 is singular")

    monkeypatch.setattr(broken, "step_epoch", fail)
    out = _feed(est, run, 20, 21, rng)[0]
    assert out.health == "reinitialized" and "singular" in out.message
    assert est.filter is not broken and out.estimate is not None
    assert _feed(est, run, 21, 22, rng)[0].health == "ok"


@pytest.mark.parametrize("mode", ["glsdc", "ekf", "ekf_imu"])
def test_on_estimate_gets_the_running_filters_estimate_before_glsdc(run, mode) -> None:
    est = Estimator(EstimatorConfig(mode=mode, **IMU_CFG))
    rng = np.random.default_rng(12)
    events: list[object] = []
    solve_glsdc = est._solve_glsdc

    def traced(*args):
        events.append("glsdc")
        return solve_glsdc(*args)

    est._solve_glsdc = traced  # type: ignore[method-assign]
    for k in range(40):
        t = run.truth.t[k]
        est.on_imu(ns(t), run.accel[k], run.gyro[k])
        b = measure(rng, run.truth.p[k], run.truth.R[k])
        events.clear()
        out = est.on_los(_los(t, b, BEACON_IDS), on_estimate=events.append)
        if mode == "glsdc" or out.health == "initializing":
            assert events == ["glsdc"]  # no running filter: GLSDC first, no call
        else:
            assert events == [out.estimate, "glsdc"]  # the output's own estimate, then GLSDC
    # The same outputs with and without the callback.
    a = Estimator(EstimatorConfig(mode=mode, **IMU_CFG))
    c = Estimator(EstimatorConfig(mode=mode, **IMU_CFG))
    for k in range(40):
        t = run.truth.t[k]
        for e in (a, c):
            e.on_imu(ns(t), run.accel[k], run.gyro[k])
        b = measure(rng, run.truth.p[k], run.truth.R[k])
        oa = a.on_los(_los(t, b, BEACON_IDS), on_estimate=lambda _e: None)
        oc = c.on_los(_los(t, b, BEACON_IDS))
        assert oa.health == oc.health and oa.glsdc.iterations == oc.glsdc.iterations
        if oc.estimate is not None:
            np.testing.assert_array_equal(oa.estimate.P, oc.estimate.P)
            np.testing.assert_array_equal(oa.estimate.position, oc.estimate.position)
