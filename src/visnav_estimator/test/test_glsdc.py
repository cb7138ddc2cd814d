"""Tests of GLSDC: convergence, covariance, refusals, guards and settings."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats
from visnav_estimator.errors import ConfigError, GlsdcError, MeasurementError
from visnav_estimator.glsdc import TABLE5_POSITION, GlsdcResult, GlsdcSettings, solve
from visnav_estimator.initializer import dcm_to_mrp
from visnav_estimator.model import attitude_matrix, los_prediction, los_weights, tangent_basis

BEACONS = np.array(
    [
        [2.0, 1.0, 1.0],
        [2.0, -1.0, 1.0],
        [2.0, -1.0, -1.0],
        [2.0, 1.0, -1.0],
        [3.0, 0.5, 0.0],
        [3.0, -0.5, 0.0],
        [3.0, 0.0, 0.6],
        [3.0, 0.0, -0.6],
    ]
)
NOISE = 2e-3  # rad, SPEC §7


def _rot(axis: int, angle: float) -> np.ndarray:
    """Passive rotation matrix about a coordinate axis (frame rotation by ``angle``)."""
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i] = R[j, j] = c
    R[i, j], R[j, i] = s, -s
    return R


def approach_truth(t: float) -> tuple[np.ndarray, np.ndarray]:
    """SPEC §7 approach pose at ``t`` s: position (3,) m and attitude matrix A (3, 3)."""
    tau = t / 60.0
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    p0 = np.array([-50.0, 30.0, 30.0])
    p = p0 - p0 * s
    x = BEACONS.mean(axis=0) - p
    x /= np.linalg.norm(x)
    y = np.cross([0.0, 0.0, 1.0], x)
    y /= np.linalg.norm(y)
    A_look = np.array([x, y, np.cross(x, y)])
    k = np.sin(np.pi * tau)
    A = _rot(0, np.radians(20) * k) @ _rot(1, np.radians(10) * k) @ _rot(2, np.radians(5) * k)
    return p, A @ A_look


def measure(
    p: np.ndarray, A: np.ndarray, rng: np.random.Generator, noise: float = NOISE
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """LOS of the beacons inside the ±45° field of view with ``noise`` rad per axis.

    Returns (b, sigma, beacons); sigma is always the nominal NOISE (the weights).
    """
    h = los_prediction(p, dcm_to_mrp(A), BEACONS).h
    vis = h[:, 0] >= np.cos(np.radians(45.0))
    h = h[vis]
    T = tangent_basis(h)
    w = rng.normal(size=(h.shape[0], 2)) * noise
    b = h + np.einsum("nk,nkj->nj", w, T)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    return b, np.full(h.shape[0], NOISE), BEACONS[vis]


def attitude_error(sigma_est: np.ndarray, A_true: np.ndarray) -> float:
    """Angle of A_true A_estᵀ, rad."""
    R = A_true @ attitude_matrix(sigma_est).T
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


@pytest.mark.parametrize("t", [0.0, 15.0, 30.0, 45.0, 55.0, 59.9])
def test_noise_free_solution_is_exact_from_table5(t: float) -> None:
    p, A = approach_truth(t)
    b, sig, X = measure(p, A, np.random.default_rng(0), noise=0.0)
    res = solve(b, sig, X)
    assert res.converged, res.reason
    assert res.start == "table5"
    np.testing.assert_allclose(res.p, p, atol=1e-8 * max(1.0, float(np.linalg.norm(p))))
    assert attitude_error(res.sigma, A) < 1e-9
    assert res.J < 1e-15
    assert res.iterations <= 20
    assert res.n_beacons == 8


@pytest.mark.parametrize("t", [2.0, 20.0, 40.0, 50.0, 58.0])
def test_table5_converges_on_noisy_approach_poses(t: float) -> None:
    p, A = approach_truth(t)
    rng = np.random.default_rng(int(t * 10))
    b, sig, X = measure(p, A, rng)
    res = solve(b, sig, X, settings=GlsdcSettings(fallback=False))
    assert res.converged, res.reason
    assert res.start == "table5"
    assert res.reason == "converged"
    assert np.linalg.norm(res.sigma) <= 1.0
    # Error consistent with its own covariance, axis by axis (at long range P varies with
    # the estimate, so only the per-axis bound is meaningful for a single solve).
    err = np.concatenate([res.p - p, res.sigma - dcm_to_mrp(A)])
    assert np.all(np.abs(err) < 5.0 * np.sqrt(np.diag(res.P))), (err, np.diag(res.P))
    # J at the optimum is ½ chi-square with 2N − 6 degrees of freedom.
    assert 0.5 * stats.chi2.ppf(0.9999, 2 * res.n_beacons - 6) > res.J
    assert 1.0 < res.condition_number < 1e10


def test_covariance_is_eq_4_39_of_the_model() -> None:
    p, A = approach_truth(40.0)
    b, sig, X = measure(p, A, np.random.default_rng(3))
    res = solve(b, sig, X)
    pred = los_prediction(res.p, res.sigma, X)
    W = los_weights(b, sig)
    N = np.einsum("nki,nkl,nlj->ij", pred.H, W, pred.H)
    np.testing.assert_allclose(res.P, np.linalg.inv(N), rtol=1e-9)
    np.testing.assert_array_equal(res.P, res.P.T)
    assert np.all(np.linalg.eigvalsh(res.P) > 0.0)
    assert res.condition_number == pytest.approx(np.linalg.cond(N), rel=1e-6)
    # Stationarity: the weighted residual is orthogonal to the Jacobian.
    grad = np.einsum("nki,nkl,nl->i", pred.H, W, b - pred.h)
    assert np.all(np.abs(grad @ res.P @ grad) < 1e-9)


@pytest.mark.parametrize(("t", "check_nees"), [(5.0, False), (30.0, False), (50.0, True)])
def test_covariance_matches_monte_carlo_scatter(t: float, check_nees: bool) -> None:
    p, A = approach_truth(t)
    sigma_true = dcm_to_mrp(A)
    rng = np.random.default_rng(2026)
    n_runs = 2000
    errors = np.empty((n_runs, 6))
    variances = np.empty((n_runs, 6))
    nees = np.empty(n_runs)
    for k in range(n_runs):
        b, sig, X = measure(p, A, rng)
        res = solve(b, sig, X, x0=(p, sigma_true))
        assert res.converged, res.reason
        errors[k] = np.concatenate([res.p - p, res.sigma - sigma_true])
        variances[k] = np.diag(res.P)
        nees[k] = errors[k] @ np.linalg.solve(res.P, errors[k])
    # RMS error of every axis within 10 % of the 1-sigma its covariance predicts.
    ratio = np.sqrt(np.mean(errors**2, axis=0) / np.mean(variances, axis=0))
    assert np.all(np.abs(ratio - 1.0) < 0.10), ratio
    # The same against the Cramér–Rao bound (AᵀWA)⁻¹ evaluated at the true pose.
    _, sig0, X0 = measure(p, A, rng, noise=0.0)
    pred = los_prediction(p, sigma_true, X0)
    W = los_weights(pred.h, sig0)
    crb = np.linalg.inv(np.einsum("nki,nkl,nlj->ij", pred.H, W, pred.H))
    sample = np.cov(errors.T)
    assert np.all(np.abs(np.sqrt(np.diag(sample) / np.diag(crb)) - 1.0) < 0.10)
    # Unbiased: mean error within 4.5 standard errors.
    assert np.all(np.abs(errors.mean(axis=0)) < 4.5 * np.sqrt(np.diag(crb) / n_runs))
    if check_nees:
        # Full 6-D consistency: mean NEES inside its two-sided 95 % interval chi2(6n)/n.
        # (At long range the thin, rotating error ellipsoid of P at the estimate inflates
        # NEES although every axis is right, so it is checked where the problem is linear.)
        lo, hi = stats.chi2.ppf([0.025, 0.975], 6 * n_runs) / n_runs
        assert lo < nees.mean() < hi, (lo, nees.mean(), hi)


def test_warm_start_converges_in_fewer_iterations() -> None:
    p, A = approach_truth(50.0)
    rng = np.random.default_rng(8)
    b, sig, X = measure(p, A, rng)
    cold = solve(b, sig, X)
    p2, A2 = approach_truth(50.01)
    b2, sig2, X2 = measure(p2, A2, rng)
    warm = solve(b2, sig2, X2, x0=(cold.p, cold.sigma))
    assert warm.converged and warm.start == "warm"
    assert warm.iterations < cold.iterations
    assert warm.iterations <= 5
    np.testing.assert_allclose(warm.p, p2, atol=5.0 * np.sqrt(np.diag(warm.P)[:3]).max())


def test_too_few_beacons_is_refused_without_a_pose() -> None:
    p, A = approach_truth(45.0)
    b, sig, X = measure(p, A, np.random.default_rng(1))
    res = solve(b[:3], sig[:3], X[:3])
    assert not res.converged
    assert res.reason == "too few beacons: 3 measured, min_beacons=4"
    assert res.iterations == 0 and res.n_beacons == 3
    with pytest.raises(GlsdcError, match="no position: too few beacons: 3 measured"):
        _ = res.p
    with pytest.raises(GlsdcError, match="no attitude"):
        _ = res.sigma
    with pytest.raises(GlsdcError, match="no covariance"):
        _ = res.P
    empty = solve(np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)))
    assert not empty.converged and empty.reason.startswith("too few beacons: 0 measured")


def test_collinear_beacons_are_refused_as_degenerate() -> None:
    line = np.array([[2.0, y, 0.5 * y] for y in (-1.5, -0.5, 0.5, 1.0, 1.5)])
    p = np.array([-6.0, 0.5, 0.3])
    A = _rot(2, 0.1)
    h = los_prediction(p, dcm_to_mrp(A), line).h
    res = solve(h, np.full(5, NOISE), line, x0=(p + 0.1, dcm_to_mrp(A)))
    assert not res.converged
    assert "degenerate geometry" in res.reason
    assert "collinear" in res.reason  # the closed-form fallback says why it cannot help
    assert res.condition_number > 1e10
    with pytest.raises(GlsdcError, match="no position: warm start: degenerate geometry"):
        _ = res.p


def test_far_coincident_beacons_exceed_condition_threshold() -> None:
    # Beacons seen almost from one direction at 5 km: the pose is not observable.
    p, A = np.array([-5000.0, 0.0, 0.0]), np.eye(3)
    h = los_prediction(p, dcm_to_mrp(A), BEACONS).h
    res = solve(h, np.full(8, NOISE), BEACONS, x0=(p, np.zeros(3)),
                settings=GlsdcSettings(fallback=False))
    assert not res.converged
    assert res.reason.startswith("warm start: degenerate geometry")
    assert res.condition_number > 1e10


def test_step_halving_rescues_an_overshooting_step() -> None:
    p, A = approach_truth(30.0)
    b, sig, X = measure(p, A, np.random.default_rng(11))
    x0 = (p + np.array([-30.0, 0.0, 0.0]), dcm_to_mrp(A))  # twice the true range
    no_halving = solve(b, sig, X, x0=x0, settings=GlsdcSettings(max_halvings=0, fallback=False))
    assert not no_halving.converged
    assert no_halving.reason.startswith(
        "warm start: J increased on every step after max_halvings=0 halvings"
    )
    with pytest.raises(GlsdcError, match="J increased"):
        _ = no_halving.sigma
    halved = solve(b, sig, X, x0=x0, settings=GlsdcSettings(fallback=False))
    assert halved.converged, halved.reason
    assert halved.halvings >= 1
    reference = solve(b, sig, X, x0=(p, dcm_to_mrp(A)))
    # Both solves reach the same optimum to far below its 1-sigma (metres at this range).
    assert np.all(np.abs(halved.p - reference.p) < 1e-4 * np.sqrt(np.diag(reference.P)[:3]))


def test_iteration_limit_reports_failure() -> None:
    p, A = approach_truth(5.0)
    b, sig, X = measure(p, A, np.random.default_rng(2))
    res = solve(b, sig, X, settings=GlsdcSettings(max_iterations=2, fallback=False))
    assert not res.converged
    assert res.iterations == 2
    assert res.reason == f"table5 start: not converged after max_iterations=2 (J={res.J:.6g})"


def test_shadow_set_keeps_mrp_norm_at_most_one() -> None:
    # Attitude of 200° about an oblique axis: |σ| = tan(50°) > 1, so its shadow is used.
    axis = np.array([0.3, -0.4, 0.866])
    axis /= np.linalg.norm(axis)
    sigma_long = axis * np.tan(np.radians(200.0) / 4.0)
    A = attitude_matrix(sigma_long)
    p = np.array([2.5, 0.0, 0.0]) - 6.0 * A[0]  # boresight (first row of A) at the beacons
    b, sig, X = measure(p, A, np.random.default_rng(4))
    res = solve(b, sig, X, x0=(p + 0.05, sigma_long))
    assert res.converged, res.reason
    assert np.linalg.norm(res.sigma) <= 1.0
    # Attitude error angle ≈ 4 |δσ|: within 5 sigma of its covariance.
    assert attitude_error(res.sigma, A) < 20.0 * np.sqrt(np.linalg.eigvalsh(res.P[3:, 3:]).max())


def test_settings_are_validated() -> None:
    with pytest.raises(ConfigError, match="max_iterations must be an int >= 1, got 0"):
        GlsdcSettings(max_iterations=0)
    with pytest.raises(ConfigError, match=r"tolerance must be finite and > 0, got -1\.0"):
        GlsdcSettings(tolerance=-1.0)
    with pytest.raises(ConfigError, match=r"max_condition must be > 1, got 0\.5"):
        GlsdcSettings(max_condition=0.5)
    with pytest.raises(ConfigError, match="min_beacons must be an int >= 3, got 2"):
        GlsdcSettings(min_beacons=2)
    with pytest.raises(ConfigError, match="max_halvings must be an int >= 0, got -1"):
        GlsdcSettings(max_halvings=-1)
    with pytest.raises(ConfigError, match="cold_start must be 'table5' or 'closed_form', got 'x'"):
        GlsdcSettings(cold_start="x")  # type: ignore[arg-type]
    assert isinstance(ConfigError("x"), ValueError)


def test_malformed_inputs_raise() -> None:
    b = np.tile([1.0, 0.0, 0.0], (4, 1))
    with pytest.raises(MeasurementError, match=r"sigma must have shape \(4,\)"):
        solve(b, np.ones(3), BEACONS[:4])
    with pytest.raises(MeasurementError, match="unit length, got norms"):
        solve(2.0 * b, np.ones(4), BEACONS[:4])
    with pytest.raises(MeasurementError, match="finite and > 0 rad"):
        solve(b, np.zeros(4), BEACONS[:4])
    with pytest.raises(MeasurementError, match=r"beacons must have shape \(4, 3\)"):
        solve(b, np.ones(4), BEACONS[:3])
    with pytest.raises(MeasurementError, match="beacons must be finite"):
        solve(b, np.ones(4), np.full((4, 3), np.inf))
    with pytest.raises(GlsdcError, match=r"x0 must be \(\(3,\), \(3,\)\), got shapes \(2,\)"):
        solve(b, np.ones(4), BEACONS[:4], x0=(np.zeros(2), np.zeros(3)))
    with pytest.raises(GlsdcError, match="x0 must be a \\(position, mrp\\) pair"):
        solve(b, np.ones(4), BEACONS[:4], x0=np.zeros(3))  # type: ignore[arg-type]
    with pytest.raises(GlsdcError, match="x0 must be finite"):
        solve(b, np.ones(4), BEACONS[:4], x0=(np.full(3, np.nan), np.zeros(3)))


def test_result_refuses_inconsistent_construction() -> None:
    with pytest.raises(GlsdcError, match="if and only if it converged"):
        GlsdcResult(True, "converged", 1, 10.0, 1.0, 4, "warm")
    assert TABLE5_POSITION == (-1.0, 1.0, 1.0)
