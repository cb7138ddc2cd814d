"""Tests of the zero-acceleration EKF (visnav_estimator.ekf)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from scipy.spatial.transform import Rotation
from scipy.stats import chi2
from visnav_estimator.ekf import (
    EkfSettings,
    ZeroAccelEkf,
    chi2_gate_2dof,
    dcm,
    mrp_B,
    mrp_exp_step,
    mrp_rate_jacobian,
    pose_covariance_second_order,
    shadow_jacobian,
    tangent_frames,
    transition_and_noise,
)
from visnav_estimator.errors import EstimatorError, MeasurementError
from visnav_estimator.glsdc import GlsdcSettings, solve
from visnav_estimator.model import los_prediction

sys.path.insert(0, str(Path(__file__).resolve().parent))
from estimator_synthetic import (
    BEACONS,
    NOISE,
    look_at,
    measure,
    random_walk_truth,
    step_matches_update,
)


def _fd_jacobian(f, x, eps=1e-6):
    cols = []
    for k in range(x.size):
        d = np.zeros_like(x)
        d[k] = eps
        cols.append((f(x + d) - f(x - d)) / (2 * eps))
    return np.column_stack(cols)


def _started_filter(truth, settings=None, k=0, P0=None):
    ekf = ZeroAccelEkf(settings or EkfSettings())
    ekf.initialize(truth.t[k], truth.p[k], truth.sigma[k], truth.v[k], truth.w[k], P0)
    return ekf


def test_mrp_exp_step_matches_scipy_rotation() -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        R0 = Rotation.from_rotvec(rng.normal(size=3))
        w = rng.normal(size=3) * 2.0
        dt = float(rng.uniform(-0.5, 0.5))
        got = mrp_exp_step(R0.as_mrp(), w, dt)
        want = (R0 * Rotation.from_rotvec(w * dt)).as_mrp()
        if got @ got > 1.0:
            got = -got / (got @ got)
        np.testing.assert_allclose(got, want, atol=1e-12)


def test_tangent_frames_are_orthonormal_and_normal() -> None:
    rng = np.random.default_rng(11)
    b = rng.normal(size=(500, 3))
    b[:3] = [[0, 0, 1.0], [0, 0, -1.0], [1.0, 0, 0]]
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    T = tangent_frames(b)
    eye = np.broadcast_to(np.eye(2), (500, 2, 2))
    np.testing.assert_allclose(T @ T.transpose(0, 2, 1), eye, atol=1e-14)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", T, b), 0.0, atol=1e-15)


def test_mrp_exp_step_small_angle_branch_is_continuous() -> None:
    s = np.array([0.1, -0.2, 0.05])
    w = np.array([1e-3, 2e-3, -1e-3])
    a = mrp_exp_step(s, w, 0.0407)  # angle just below the series threshold
    want = (Rotation.from_mrp(s) * Rotation.from_rotvec(w * 0.0407)).as_mrp()
    np.testing.assert_allclose(a, want, atol=1e-15)


def test_mrp_rate_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(2)
    s, w = rng.normal(size=3) * 0.4, rng.normal(size=3)
    num = _fd_jacobian(lambda x: 0.25 * mrp_B(x) @ w, s)
    np.testing.assert_allclose(mrp_rate_jacobian(s, w), num, atol=1e-9)


def test_shadow_jacobian_matches_finite_differences() -> None:
    s = np.array([0.8, -0.7, 0.3])
    num = _fd_jacobian(lambda x: -x / (x @ x), s)
    np.testing.assert_allclose(shadow_jacobian(s), num, rtol=1e-7, atol=1e-9)
    with pytest.raises(EstimatorError, match="no shadow set"):
        shadow_jacobian(np.zeros(3))


def test_shadow_switch_keeps_attitude_and_transforms_covariance() -> None:
    ekf = ZeroAccelEkf()
    s = np.array([0.9, -0.5, 0.4])  # |σ| > 1
    rng = np.random.default_rng(3)
    L = rng.normal(size=(12, 12)) * 0.1
    P = L @ L.T + 1e-3 * np.eye(12)
    x = np.concatenate([[1.0, 2.0, 3.0], s, np.zeros(6)])
    ekf.set_state(0.0, x, P)
    got_s = ekf.x[3:6]
    assert got_s @ got_s <= 1.0
    np.testing.assert_allclose(
        Rotation.from_mrp(got_s).as_matrix(), Rotation.from_mrp(s).as_matrix(), atol=1e-12
    )
    J = shadow_jacobian(s)
    np.testing.assert_allclose(ekf.P[3:6, 3:6], J @ P[3:6, 3:6] @ J.T, rtol=1e-12)
    np.testing.assert_allclose(ekf.P[3:6, 0:3], J @ P[3:6, 0:3], rtol=1e-12)


def test_transition_and_noise_match_van_loan_block_exponential() -> None:
    rng = np.random.default_rng(12)
    for n, scale, dt in ((12, 1.0, 0.01), (15, 1.0, 0.003), (12, 3.0, 2.0), (15, 0.5, 40.0)):
        F = rng.normal(size=(n, n)) * scale
        F[rng.random((n, n)) < 0.6] = 0.0  # sparse, as the filters' F
        L = rng.normal(size=(n, n))
        Qc = L @ L.T * 1e-3
        M = np.zeros((2 * n, 2 * n))
        M[:n, :n] = -F * dt
        M[:n, n:] = Qc * dt
        M[n:, n:] = F.T * dt
        E = scipy.linalg.expm(M)
        Phi_want = E[n:, n:].T
        Qd_want = Phi_want @ E[:n, n:]
        Phi, Qd = transition_and_noise(F, Qc, dt)
        np.testing.assert_allclose(Phi, Phi_want, rtol=1e-10, atol=1e-12 * np.abs(Phi_want).max())
        np.testing.assert_allclose(Qd, Qd_want, rtol=1e-9, atol=1e-11 * np.abs(Qd_want).max())
        np.testing.assert_array_equal(Qd, Qd.T)


def test_chi2_gate_matches_scipy() -> None:
    assert chi2_gate_2dof(0.99) == pytest.approx(chi2.ppf(0.99, 2), rel=1e-12)
    assert chi2_gate_2dof(1.0) == np.inf
    with pytest.raises(EstimatorError, match=r"1\.5"):
        chi2_gate_2dof(1.5)


def test_transition_matrix_matches_finite_differences_of_exact_flow() -> None:
    ekf = ZeroAccelEkf()
    x = np.array([1.0, -2.0, 3.0, 0.2, -0.1, 0.3, 0.5, 0.2, -0.1, 0.3, -0.2, 0.4])
    dt = 0.01
    _, Phi, Qd = ekf._transition(x, dt)
    num = _fd_jacobian(lambda z: ekf._transition(z, dt)[0], x)
    np.testing.assert_allclose(Phi, num, atol=1e-7)
    # Exact constant-velocity noise on position (absent from I + F dt with Q dt).
    assert Qd[0, 0] == pytest.approx(1e-5 * dt**3 / 3, rel=1e-12)
    assert Qd[0, 6] == pytest.approx(1e-5 * dt**2 / 2, rel=1e-12)
    assert Qd[3, 3] > 0.0
    np.testing.assert_allclose(Qd, Qd.T, atol=0)
    assert np.all(np.linalg.eigvalsh(Qd) > -1e-20)


def test_update_internals_joseph_form_and_symmetry() -> None:
    rng = np.random.default_rng(4)
    truth = random_walk_truth(rng, 3)
    ekf = _started_filter(truth)
    # Small enough for the first-order update (no second-order terms).
    ekf.set_state(0.0, ekf.x + 0.01, np.diag(np.full(12, 1e-6)))
    b = measure(rng, truth.p[1], truth.R[1])
    up = ekf.update_epoch(truth.t[1], b, np.full(8, NOISE), BEACONS).groups[0]
    # Gain is P H^T S^-1, S = H P H^T + R.
    R = np.full(16, NOISE**2)
    np.testing.assert_allclose(up.S, up.H @ up.prior_P @ up.H.T + np.diag(R), rtol=1e-10)
    np.testing.assert_allclose(
        up.K, up.prior_P @ up.H.T @ np.linalg.inv(up.S), rtol=1e-6, atol=1e-12
    )
    IKH = np.eye(12) - up.K @ up.H
    joseph = IKH @ up.prior_P @ IKH.T + up.K @ np.diag(R) @ up.K.T
    np.testing.assert_allclose(ekf.P, joseph, rtol=1e-9, atol=1e-16)
    # With the optimal gain Joseph equals (I - KH) P.
    np.testing.assert_allclose(ekf.P, IKH @ up.prior_P, rtol=1e-6, atol=1e-14)
    np.testing.assert_array_equal(ekf.P, ekf.P.T)
    assert np.all(np.linalg.eigvalsh(ekf.P) > 0)
    assert up.nis == pytest.approx(up.innovation @ np.linalg.solve(up.S, up.innovation))
    assert up.dof == 16
    np.testing.assert_allclose(ekf.x, up.prior_x + up.K @ up.innovation)


def test_filter_tracks_truth_within_its_sigma_and_nees_is_consistent() -> None:
    runs, steps = 12, 250
    nees = []
    for seed in range(runs):
        rng = np.random.default_rng(100 + seed)
        truth = random_walk_truth(rng, steps)
        ekf = ZeroAccelEkf()
        # Start off truth by 80 % of the true values (seed §6.2), with P0 = 1e3 I.
        ekf.initialize(0.0, 0.8 * truth.p[0], 0.8 * truth.sigma[0])
        for k in range(steps):
            b = measure(rng, truth.p[k], truth.R[k])
            ekf.update_epoch(truth.t[k], b, np.full(8, NOISE), BEACONS)
            assert np.all(np.linalg.eigvalsh(ekf.P) > 0)
        err = np.concatenate([ekf.x[0:3] - truth.p[-1], ekf.x[3:6] - truth.sigma[-1]])
        P6 = ekf.P[:6, :6]
        nees.append(float(err @ np.linalg.solve(P6, err)))
        std = np.sqrt(np.diag(ekf.P))
        assert np.all(np.abs(ekf.x[6:9] - truth.v[-1]) < 5 * std[6:9])
        assert np.all(np.abs(ekf.x[9:12] - truth.w[-1]) < 5 * std[9:12])
    total = sum(nees)
    lo, hi = chi2.ppf([0.005, 0.995], 6 * runs)
    assert lo < total < hi, (total, lo, hi)


def test_filter_beats_single_epoch_geometry() -> None:
    # Position sigma after 2.5 s of 100 Hz updates is well below one epoch's.
    rng = np.random.default_rng(7)
    truth = random_walk_truth(rng, 250)
    ekf = _started_filter(truth)
    first = None
    for k in range(250):
        b = measure(rng, truth.p[k], truth.R[k])
        ekf.update_epoch(truth.t[k], b, np.full(8, NOISE), BEACONS)
        if first is None:
            first = np.sqrt(np.trace(ekf.P[:3, :3]))
    assert np.sqrt(np.trace(ekf.P[:3, :3])) < 0.3 * first


def test_outlier_is_gated_out() -> None:
    rng = np.random.default_rng(5)
    truth = random_walk_truth(rng, 120)
    ekf = _started_filter(truth)
    for k in range(100):
        b = measure(rng, truth.p[k], truth.R[k])
        ekf.update_epoch(truth.t[k], b, np.full(8, NOISE), BEACONS)
    b = measure(rng, truth.p[100], truth.R[100])
    bad = Rotation.from_rotvec([0.0, 0.05, 0.0]).apply(b[3])
    b[3] = bad
    before = ekf.x
    up = ekf.update_epoch(truth.t[100], b, np.full(8, NOISE), BEACONS)
    assert up.n_accepted == 7
    assert not up.groups[0].accepted[3]
    assert up.groups[0].beacon_nis[3] > ekf.gate
    assert up.dof == 14
    err = np.linalg.norm(ekf.x[:3] - truth.p[100])
    assert err < 5 * np.sqrt(np.trace(ekf.P[:3, :3]))
    assert np.linalg.norm(ekf.x - before) < 1.0
    # With the gate disabled the outlier is used.
    ekf.set_gate(1.0)
    up2 = ekf.update_epoch(truth.t[101], b, np.full(8, NOISE), BEACONS)
    assert up2.n_accepted == 8


def test_time_multiplexed_epoch_sequential_and_batch_agree() -> None:
    rng = np.random.default_rng(6)
    truth = random_walk_truth(rng, 3)
    b = measure(rng, truth.p[1], truth.R[1])
    sig = np.full(8, NOISE)
    offsets = np.array([0.0, 0.0, 0.001, 0.001, 0.002, 0.003, 0.004, 0.005])
    # A settled filter (the regime of a running estimator).
    P0 = np.diag([1e-4] * 3 + [1e-6] * 3 + [1e-4] * 3 + [1e-5] * 3)
    a = _started_filter(truth, P0=P0)
    up = a.update_epoch(0.01, b, sig, BEACONS, offsets, sequential=True)
    assert [round(g.t, 6) for g in up.groups] == [0.01, 0.011, 0.012, 0.013, 0.014, 0.015]
    assert a.t == pytest.approx(0.015)
    s = _started_filter(truth, P0=P0)
    for t_off in np.unique(offsets):
        m = offsets == t_off
        s.propagate_to(0.01 + t_off)
        s.update_los(0.01 + t_off, b[m], sig[m], BEACONS[m])
    np.testing.assert_allclose(a.x, s.x, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(a.P, s.P, rtol=1e-12, atol=1e-18)
    # Batch form: one propagation to 0.015 s, every beacon predicted at its own time.
    batch = _started_filter(truth, P0=P0)
    upb = batch.update_epoch(0.01, b, sig, BEACONS, offsets)
    assert len(upb.groups) == 1 and upb.dof == 16 and batch.t == pytest.approx(0.015)
    std = np.sqrt(np.diag(a.P))
    assert np.all(np.abs(batch.x - a.x) < 3e-3 * std)
    scale = np.sqrt(np.outer(np.diag(a.P), np.diag(a.P)))
    assert np.max(np.abs(batch.P - a.P) / scale) < 3e-3


def test_negative_offset_uses_the_transition_back_to_the_sample_time() -> None:
    rng = np.random.default_rng(8)
    truth = random_walk_truth(rng, 3)
    b = measure(rng, truth.p[1], truth.R[1])
    sig = np.full(8, NOISE)
    settings = EkfSettings(q_velocity=0.0, q_rate=0.0, initial_covariance=1e-2)
    late = _started_filter(truth, settings)
    late.propagate_to(0.02)
    late.update_los(0.015, b, sig, BEACONS)  # sample 5 ms before the filter time
    assert late.t == 0.02
    ref = _started_filter(truth, settings)
    ref.propagate_to(0.015)
    ref.update_los(0.015, b, sig, BEACONS)
    ref.propagate_to(0.02)
    std = np.sqrt(np.diag(ref.P))
    assert np.all(np.abs(late.x - ref.x) < 1e-3 * std)
    scale = np.sqrt(np.outer(np.diag(ref.P), np.diag(ref.P)))
    assert np.max(np.abs(late.P - ref.P) / scale) < 1e-3


def test_coasting_grows_covariance() -> None:
    rng = np.random.default_rng(9)
    truth = random_walk_truth(rng, 50)
    ekf = _started_filter(truth)
    for k in range(50):
        b = measure(rng, truth.p[k], truth.R[k])
        ekf.update_epoch(truth.t[k], b, np.full(8, NOISE), BEACONS)
    P_before = ekf.P
    up = ekf.update_epoch(1.5, np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)))
    assert up.n_offered == 0 and ekf.t == 1.5
    assert np.all(np.diag(ekf.P) > np.diag(P_before))


def test_output_rotates_velocity_into_sensor_frame() -> None:
    ekf = ZeroAccelEkf()
    R = look_at(np.array([-5.0, 2.0, 1.0]), BEACONS.mean(axis=0))
    v = np.array([1.0, -0.5, 0.2])
    ekf.initialize(0.0, [-5.0, 2.0, 1.0], R.as_mrp(), v, [0.1, 0.0, 0.0], np.eye(12) * 1e-4)
    out, P = ekf.output()
    np.testing.assert_allclose(out[6:9], R.inv().apply(v), atol=1e-12)
    num = _fd_jacobian(lambda z: Rotation.from_mrp(z[:3]).inv().apply(z[3:]), np.r_[R.as_mrp(), v])
    _, J = ekf.sensor_velocity()
    np.testing.assert_allclose(J, num, atol=1e-8)
    np.testing.assert_allclose(P[6:9, 6:9], J @ ekf.P[3:9, 3:9] @ J.T, rtol=1e-12)


def test_errors_name_the_bad_value() -> None:
    ekf = ZeroAccelEkf()
    with pytest.raises(EstimatorError, match="before initialize"):
        _ = ekf.x
    with pytest.raises(EstimatorError, match="positive definite"):
        ekf.set_state(0.0, np.zeros(12), -np.eye(12))
    with pytest.raises(EstimatorError, match=r"\(11,\)"):
        ekf.set_state(0.0, np.zeros(11), np.eye(12))
    with pytest.raises(EstimatorError, match=r"-1\.0"):
        EkfSettings(q_rate=-1.0)
    ekf.initialize(0.0, [-5.0, 0, 0], [0, 0, 0])
    with pytest.raises(MeasurementError, match="disagree"):
        ekf.update_epoch(0.0, np.zeros((2, 3)), np.zeros(3), BEACONS[:2])


def _residual_hessians(x6: np.ndarray, b: np.ndarray, step: float = 1e-4) -> np.ndarray:
    """Hessians (2N, 6, 6) of ``T h(p, σ)`` by second differences of the model itself."""
    T = tangent_frames(b)

    def th(z: np.ndarray) -> np.ndarray:
        return np.einsum("nij,nj->ni", T, los_prediction(z[:3], z[3:], BEACONS).h).reshape(-1)

    E = np.eye(6) * step
    G = np.empty((2 * b.shape[0], 6, 6))
    for i in range(6):
        for j in range(6):
            G[:, i, j] = (
                th(x6 + E[i] + E[j]) - th(x6 + E[i] - E[j]) - th(x6 - E[i] + E[j])
                + th(x6 - E[i] - E[j])
            ) / (4.0 * step * step)
    return G


def test_second_order_terms_at_long_range_enter_innovation_and_covariance() -> None:
    rng = np.random.default_rng(12)
    ekf = ZeroAccelEkf(EkfSettings(outlier_gate=1.0))
    p, s = np.array([-45.0, 25.0, 30.0]), np.array([0.05, -0.2, 0.15])
    R_true = Rotation.from_mrp(s)
    P0 = np.diag([4.0, 4.0, 4.0, 1e-4, 1e-4, 1e-4, 1.0, 1.0, 1.0, 1e-4, 1e-4, 1e-4])
    ekf.initialize(0.0, p, s, P0=P0)
    b = measure(rng, p, R_true)
    up = ekf.update_epoch(0.0, b, np.full(8, NOISE), BEACONS).groups[0]
    G = _residual_hessians(np.r_[p, s], b)
    P6 = P0[:6, :6]
    GP = G @ P6
    dS = 0.5 * np.einsum("kij,lji->kl", GP, GP)
    dh = 0.5 * np.trace(GP, axis1=1, axis2=2)
    R = np.full(16, NOISE**2)
    first = up.H @ P0 @ up.H.T + np.diag(R)
    # The second-order covariance is a sizeable part of S at 60 m with 2 m of position sigma.
    assert np.max(np.diag(dS) / R) > 0.1
    np.testing.assert_allclose(up.S, first + dS, rtol=1e-4, atol=1e-3 * NOISE**2)
    T = tangent_frames(b)
    e1 = np.einsum("nij,nj->ni", T, b - los_prediction(p, s, BEACONS).h).reshape(-1)
    np.testing.assert_allclose(up.innovation, e1 - dh, rtol=1e-4, atol=1e-4 * NOISE)
    # Joseph form with the effective measurement covariance R + dS: P - K S K^T.
    np.testing.assert_allclose(ekf.P, up.prior_P - up.K @ up.S @ up.K.T, rtol=1e-6, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(ekf.P) > 0)


def test_second_order_terms_are_left_out_for_small_uncertainty() -> None:
    rng = np.random.default_rng(13)
    ekf = ZeroAccelEkf(EkfSettings(outlier_gate=1.0))
    p, s = np.array([-45.0, 25.0, 30.0]), np.array([0.05, -0.2, 0.15])
    P0 = np.diag([1e-4] * 3 + [1e-8] * 3 + [1e-2] * 6)
    ekf.initialize(0.0, p, s, P0=P0)
    b = measure(rng, p, Rotation.from_mrp(s))
    up = ekf.update_epoch(0.0, b, np.full(8, NOISE), BEACONS)
    g = up.groups[0]
    np.testing.assert_allclose(
        g.S, g.H @ P0 @ g.H.T + np.diag(np.full(16, NOISE**2)), rtol=1e-12, atol=1e-9 * NOISE**2
    )


def test_second_order_pose_covariance_is_consistent_at_long_range() -> None:
    # GLSDC at 67 m: its first-order covariance is far too narrow in the directions the
    # bearing curvature couples to the metre-sized lateral/rotation ambiguity.
    rng = np.random.default_rng(21)
    p, s = np.array([-50.0, 30.0, 30.0]), np.array([0.02, 0.12, -0.15])
    A = Rotation.from_mrp(s)
    sig = np.full(8, NOISE)
    first, second = [], []
    for _ in range(150):
        b = measure(rng, p, A)
        r = solve(b, sig, BEACONS, (p, s), GlsdcSettings())
        assert r.converged
        e = np.r_[r.p - p, r.sigma - s]
        first.append(float(e @ np.linalg.solve(r.P, e)))
        P2 = pose_covariance_second_order(r.p, r.sigma, r.P, b, sig, BEACONS)
        second.append(float(e @ np.linalg.solve(P2, e)))
    assert np.mean(first) > 20.0
    assert 4.0 < np.mean(second) < 8.5  # chi-square(6): mean 6, std of the mean 0.3


def test_second_order_pose_covariance_keeps_short_range_and_checks_shapes() -> None:
    rng = np.random.default_rng(22)
    p, s = np.array([-0.5, 0.1, 0.1]), np.array([0.0, 0.0, 0.05])
    b = measure(rng, p, Rotation.from_mrp(s))
    r = solve(b, np.full(8, NOISE), BEACONS, (p, s), GlsdcSettings())
    P2 = pose_covariance_second_order(r.p, r.sigma, r.P, b, np.full(8, NOISE), BEACONS)
    np.testing.assert_array_equal(P2, r.P)  # terms negligible: GLSDC's own covariance
    with pytest.raises(EstimatorError, match=r"\(5, 5\)"):
        pose_covariance_second_order(r.p, r.sigma, np.eye(5), b, np.full(8, NOISE), BEACONS)


def test_step_epoch_is_update_epoch_then_output() -> None:
    # The estimator's one-call path gives exactly the state and outputs of the two calls,
    # for a multiplexed epoch, one with a single sample time and one without beacons.
    rng = np.random.default_rng(12)
    truth = random_walk_truth(rng, 40)
    P0 = np.diag([1e-4] * 3 + [1e-6] * 3 + [1e-4] * 3 + [1e-5] * 3)
    a, s = _started_filter(truth, P0=P0), _started_filter(truth, P0=P0)
    offsets = np.linspace(0.0, 0.007, 8)
    for k in range(1, 40):
        b = measure(rng, truth.p[k], truth.R[k])
        sig = np.full(8, NOISE)
        off = offsets if k % 3 else np.full(8, 0.002)
        keep = slice(0, 0) if k == 25 else slice(None)
        step_matches_update(a, s, truth.t[k], b[keep], sig[keep], BEACONS[keep], off[keep])
    with pytest.raises(MeasurementError, match="disagree"):
        s.step_epoch(1.0, np.zeros((2, 3)), np.zeros(2), BEACONS[:2], np.zeros(3))


def test_output_at_an_earlier_time_moves_the_state_by_the_model() -> None:
    # The published state at t − Δ (the epoch stamp before the latest sample time): known
    # values of the zero-acceleration model, the filter itself unchanged.
    rng = np.random.default_rng(21)
    ekf = ZeroAccelEkf()
    x = np.concatenate([[-8.0, 3.0, 2.0], [0.1, -0.2, 0.05], [0.8, -0.3, -0.2],
                        [0.02, -0.03, 0.01]])
    L = rng.normal(size=(12, 12)) * 1e-3
    P = L @ L.T + 1e-8 * np.eye(12)
    ekf.set_state(5.0, x, P)
    dt = -0.007
    out, P_out = ekf.output(5.0 + dt)
    np.testing.assert_allclose(out[0:3], x[0:3] + dt * x[6:9], rtol=0, atol=1e-15)
    sigma = mrp_exp_step(x[3:6], x[9:12], dt)
    np.testing.assert_allclose(out[3:6], sigma, rtol=0, atol=1e-15)
    want_R = Rotation.from_mrp(x[3:6]) * Rotation.from_rotvec(x[9:12] * dt)
    assert (Rotation.from_mrp(out[3:6]).inv() * want_R).magnitude() < 1e-14
    np.testing.assert_allclose(out[6:9], dcm(sigma) @ x[6:9], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(out[9:12], x[9:12])
    # Φ of the position rows is [I, Δt I] on [p, v]: the position covariance is exact.
    Ppp = P[0:3, 0:3] + dt * (P[0:3, 6:9] + P[6:9, 0:3]) + dt * dt * P[6:9, 6:9]
    np.testing.assert_allclose(P_out[0:3, 0:3], Ppp, rtol=1e-12, atol=0)
    np.testing.assert_allclose(P_out[9:12, 9:12], P[9:12, 9:12], rtol=1e-12, atol=0)
    np.testing.assert_array_equal(P_out, P_out.T)
    assert np.all(np.linalg.eigvalsh(P_out) > 0.0)
    # The filter did not move; its own time gives output() exactly.
    assert ekf.t == 5.0
    np.testing.assert_array_equal(ekf.x, x)
    for a, b in zip(ekf.output(5.0), ekf.output(), strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(MeasurementError, match="not finite"):
        ekf.output(float("nan"))
