"""Tests of the VisNav/IMU EKF (visnav_estimator.ekf_imu)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation
from scipy.stats import chi2
from visnav_estimator.ekf import mrp_B, skew
from visnav_estimator.ekf_imu import ImuEkf, ImuEkfSettings, rotation_integrals
from visnav_estimator.errors import EstimatorError, MeasurementError
from visnav_estimator.model import attitude_matrix

sys.path.insert(0, str(Path(__file__).resolve().parent))
from estimator_synthetic import BEACONS, NOISE, imu_truth, measure, step_matches_update

DT = 0.01


def _settings(**kw):
    base = dict(
        accel_noise=(1e-3 * np.sqrt(DT),) * 3,
        gyro_noise=(1e-4 * np.sqrt(DT),) * 3,
        q_accel_bias=1e-8,
        q_gyro_bias=1e-10,
    )
    base.update(kw)
    return ImuEkfSettings(**base)


def _fd_jacobian(f, x, eps=1e-6):
    cols = []
    for k in range(x.size):
        d = np.zeros_like(x)
        d[k] = eps
        cols.append((f(x + d) - f(x - d)) / (2 * eps))
    return np.column_stack(cols)


def _run(run, ekf, k0, k1, beacons_fn=None, check=None, seed=0):
    sig = np.full(8, NOISE)
    rng = np.random.default_rng([seed, k0])
    for k in range(k0, k1):
        ekf.on_imu(run.truth.t[k], run.accel[k], run.gyro[k])
        mask = np.ones(8, bool) if beacons_fn is None else beacons_fn(k)
        b = measure(rng, run.truth.p[k], run.truth.R[k])[mask]
        up = ekf.update_epoch(run.truth.t[k], b, sig[mask], BEACONS[mask])
        if check is not None:
            check(k, up)


def test_rotation_integrals_match_quadrature() -> None:
    w = np.array([0.7, -1.2, 0.4])
    for dt in (1e-3, 0.01, 0.5, 2.0):
        s = np.linspace(0.0, dt, 4001)
        E = np.stack([scipy.linalg.expm(skew(w * u)) for u in s])
        G1 = np.trapezoid(E, s, axis=0)
        inner = np.concatenate(
            [np.zeros((1, 3, 3)), np.cumsum(0.5 * (E[1:] + E[:-1]) * np.diff(s)[:, None, None], 0)]
        )
        G2 = np.trapezoid(inner, s, axis=0)
        g1, g2 = rotation_integrals(w, dt)
        np.testing.assert_allclose(g1, G1, atol=1e-7 * max(dt, 1) ** 2)
        np.testing.assert_allclose(g2, G2, atol=1e-7 * max(dt, 1) ** 3)


def test_state_propagation_matches_ode_integration() -> None:
    ekf = ImuEkf(_settings(gravity=(0.0, 0.0, -9.80665)))
    s0 = np.array([0.2, -0.1, 0.3])
    x0 = np.r_[[1.0, 2.0, 3.0], s0, [0.5, -0.2, 0.1], [0.01, 0.02, -0.01], [0.001, -0.002, 0.003]]
    ekf.set_state(0.0, x0, np.eye(15) * 1e-6)
    accel, gyro = np.array([0.3, -0.2, 9.9]), np.array([0.4, -0.3, 0.5])
    ekf.on_imu(0.0, accel, gyro)
    ekf.on_imu(0.8, accel, gyro)  # one 0.8 s step with the held sample

    def rhs(_t, y):
        s = y[3:6]
        f = accel - x0[9:12]
        w = gyro - x0[12:15]
        return np.r_[y[6:9], 0.25 * mrp_B(s) @ w, attitude_matrix(s).T @ f + [0, 0, -9.80665]]

    sol = solve_ivp(rhs, (0.0, 0.8), x0[:9], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ekf.x[:9], sol.y[:, -1], atol=1e-9)


def test_transition_matrix_matches_finite_differences() -> None:
    ekf = ImuEkf(_settings())
    x = np.r_[[1.0, 2, 3], [0.2, -0.1, 0.3], [0.5, -0.2, 0.1], [0.01, 0.02, -0.01], [1e-3, 0, 0.0]]
    ekf.set_state(0.0, x, np.eye(15))
    ekf.on_imu(0.0, [0.3, -0.2, 0.5], [0.4, -0.3, 0.5])
    _, Phi, Qd = ekf._transition(x, DT)
    num = _fd_jacobian(lambda z: ekf._transition(z, DT)[0], x)
    np.testing.assert_allclose(Phi, num, atol=2e-7)
    np.testing.assert_allclose(Qd, Qd.T, atol=0)
    assert np.all(np.linalg.eigvalsh(Qd) > -1e-22)


def test_filter_estimates_biases_and_is_consistent() -> None:
    runs, steps = 8, 300
    total = 0.0
    for seed in range(runs):
        run = imu_truth(np.random.default_rng(200 + seed), steps)
        ekf = ImuEkf(_settings())
        ekf.initialize(0.0, 0.8 * run.truth.p[0], 0.8 * run.truth.sigma[0], 0.8 * run.truth.v[0])
        _run(run, ekf, 0, steps, seed=seed,
             check=lambda k, up: up.n_accepted == 8 or pytest.fail(str(k)))
        k = steps - 1
        err = np.r_[ekf.x[0:3] - run.truth.p[k], ekf.x[3:6] - run.truth.sigma[k]]
        total += float(err @ np.linalg.solve(ekf.P[:6, :6], err))
        std = np.sqrt(np.diag(ekf.P))
        assert np.all(np.abs(ekf.x[6:9] - run.truth.v[k]) < 4.5 * std[6:9])
        assert np.all(np.abs(ekf.x[9:12] - run.accel_bias[k]) < 4.5 * std[9:12])
        assert np.all(np.abs(ekf.x[12:15] - run.gyro_bias[k]) < 4.5 * std[12:15])
        # Biases are observed: their sigma fell far below P0 = 1e3.
        assert np.all(std[9:15] < 0.02)
        out, P12 = ekf.output()
        np.testing.assert_allclose(out[9:12], run.gyro[k] - ekf.x[12:15])
        assert np.all(np.linalg.eigvalsh(P12) > 0)
    lo, hi = chi2.ppf([0.005, 0.995], 6 * runs)
    assert lo < total < hi, (total, lo, hi)


def _settled(steps=300):
    run = imu_truth(np.random.default_rng(5), steps + 200)
    ekf = ImuEkf(_settings())
    ekf.initialize(0.0, run.truth.p[0], run.truth.sigma[0], run.truth.v[0])
    _run(run, ekf, 0, steps)
    return run, ekf


def test_two_beacons_still_update() -> None:
    run, ekf = _settled()
    dofs = []
    _run(run, ekf, 300, 400, beacons_fn=lambda k: np.arange(8) < 2,
         check=lambda k, up: dofs.append(up.dof))
    assert set(dofs) == {4}
    with_two = np.trace(ekf.P[:6, :6])
    run2, coast = _settled()
    _run(run2, coast, 300, 400, beacons_fn=lambda k: np.zeros(8, bool))
    assert with_two < 0.5 * np.trace(coast.P[:6, :6])
    err = np.r_[ekf.x[0:3] - run.truth.p[399], ekf.x[3:6] - run.truth.sigma[399]]
    assert float(err @ np.linalg.solve(ekf.P[:6, :6], err)) < chi2.ppf(0.999, 6)


def test_coasting_without_beacons_grows_covariance_honestly() -> None:
    run, ekf = _settled()
    traces = []
    _run(run, ekf, 300, 400, beacons_fn=lambda k: np.zeros(8, bool),
         check=lambda k, up: traces.append(np.diag(ekf.P).copy()))
    diag = np.array(traces)
    # Position and attitude variances grow at every step; so does the whole trace.
    assert np.all(np.diff(diag[:, :6], axis=0) > 0)
    assert np.all(np.diff(diag.sum(axis=1)) > 0)
    err = np.r_[ekf.x[0:3] - run.truth.p[399], ekf.x[3:6] - run.truth.sigma[399]]
    std = np.sqrt(np.diag(ekf.P))[:6]
    assert np.all(np.abs(err) < 4 * std)


def test_gravity_parameter_for_a_ground_robot() -> None:
    g = (0.0, 0.0, -9.80665)
    run = imu_truth(np.random.default_rng(9), 200, v0=(0, 0, 0), a0=(0, 0, 0), w0=(0, 0, 0),
                    accel_bias=(0, 0, 0), gyro_bias=(0, 0, 0), gravity=g)
    # A level-ish sensor at rest reads +9.80665 m/s^2 "up" in its own frame.
    up_body = run.truth.R[0].inv().apply([0, 0, 1.0])
    np.testing.assert_allclose(run.accel[0], 9.80665 * up_body, atol=5e-3)
    for gravity, expect_still in ((g, True), ((0.0, 0.0, 0.0), False)):
        ekf = ImuEkf(_settings(gravity=gravity))
        P0 = np.diag([1e-6] * 6 + [1e-8] * 3 + [1e-8] * 6)
        ekf.initialize(0.0, run.truth.p[0], run.truth.sigma[0], P0=P0)
        for k in range(100):
            ekf.on_imu(run.truth.t[k], run.accel[k], run.gyro[k])
        speed = np.linalg.norm(ekf.x[6:9])
        assert (speed < 0.01) == expect_still, speed


def test_misuse_is_refused() -> None:
    ekf = ImuEkf(_settings())
    ekf.initialize(0.0, [-5.0, 0, 0], [0, 0, 0])
    with pytest.raises(EstimatorError, match="before its first IMU sample"):
        ekf.propagate_to(0.1)
    with pytest.raises(MeasurementError, match=r"\(2,\)"):
        ekf.on_imu(0.0, [0.0, 0.0], [0.0, 0.0, 0.0])
    with pytest.raises(MeasurementError, match="nan"):
        ekf.on_imu(0.0, [np.nan, 0.0, 0.0], [0.0, 0.0, 0.0])
    with pytest.raises(EstimatorError, match=r"gyro_noise \(0\.0"):
        ImuEkfSettings(gyro_noise=(0.0, 1.0, 1.0))
    assert Rotation is not None


def test_step_epoch_is_update_epoch_then_output() -> None:
    # The estimator's one-call path gives exactly the state and outputs of the two calls.
    run = imu_truth(np.random.default_rng(14), 60)
    sig = np.full(8, NOISE)
    offsets = np.linspace(0.0, 0.007, 8)
    filters = []
    for _ in range(2):
        ekf = ImuEkf(_settings())
        ekf.on_imu(run.truth.t[0], run.accel[0], run.gyro[0])
        ekf.initialize(run.truth.t[0], run.truth.p[0], run.truth.sigma[0], run.truth.v[0])
        filters.append(ekf)
    a, s = filters
    rng = np.random.default_rng(13)
    for k in range(1, 60):
        for f in filters:
            f.on_imu(run.truth.t[k], run.accel[k], run.gyro[k])
        b = measure(rng, run.truth.p[k], run.truth.R[k])
        keep = slice(0, 2) if 20 <= k < 25 else slice(0, 0) if k == 30 else slice(None)
        step_matches_update(a, s, run.truth.t[k], b[keep], sig[keep], BEACONS[keep], offsets[keep])


def test_output_at_an_earlier_time_uses_the_held_sample() -> None:
    # Brought back Δt with the held sample: the bias-corrected gyro turns the attitude,
    # the bias-corrected specific force (here: none) and the velocity move the position.
    ekf = ImuEkf(_settings())
    bg = np.array([0.01, -0.02, 0.015])
    ba = np.array([0.05, -0.03, 0.04])
    w = np.array([0.02, -0.03, 0.01])
    ekf.on_imu(1.0, ba, w + bg)  # specific force zero once b_a is taken off
    x = np.concatenate([[-8.0, 3.0, 2.0], [0.1, -0.2, 0.05], [0.8, -0.3, -0.2], ba, bg])
    P = np.diag([1e-6] * 3 + [1e-7] * 3 + [1e-5] * 3 + [1e-6] * 3 + [1e-8] * 3)
    ekf.set_state(1.0, x, P)
    dt = -0.007
    out, P_out = ekf.output(1.0 + dt)
    np.testing.assert_allclose(out[0:3], x[0:3] + dt * x[6:9], rtol=0, atol=1e-15)
    want_R = Rotation.from_mrp(x[3:6]) * Rotation.from_rotvec(w * dt)
    assert (Rotation.from_mrp(out[3:6]).inv() * want_R).magnitude() < 1e-14
    np.testing.assert_allclose(out[9:12], w, rtol=0, atol=1e-15)
    # Position variance: Φ = [I, Δt I, ...] on [p, v] with a diagonal P (f = 0, so the
    # attitude does not enter the position rows beyond second order in Δt).
    np.testing.assert_allclose(
        np.diag(P_out)[0:3], 1e-6 + dt * dt * 1e-5, rtol=1e-9, atol=0
    )
    assert ekf.t == 1.0
    np.testing.assert_array_equal(ekf.x, x)
    for a, b in zip(ekf.output(1.0), ekf.output(), strict=True):
        np.testing.assert_array_equal(a, b)
