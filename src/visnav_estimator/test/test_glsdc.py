"""Tests of GLSDC: convergence, covariance, refusals, guards, settings and its kernels."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np
import pytest
from scipy import stats
from visnav_estimator.errors import ConfigError, GlsdcError, MeasurementError
from visnav_estimator.glsdc import TABLE5_POSITION, GlsdcResult, GlsdcSettings, solve
from visnav_estimator.initializer import dcm_to_mrp
from visnav_estimator.model import (
    attitude_matrix,
    los_prediction,
    los_weights,
    mrp_sensitivity,
    tangent_basis,
)

from visnav_estimator import glsdc_kernels as glk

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


# ------------------------------------------------------------------ compiled kernels
EPS = float(np.finfo(np.float64).eps)


class Reference(NamedTuple):
    """Outcome of :func:`reference_attempt`."""

    status: str
    iterations: int
    halvings: int
    J: float
    cond: float
    p: np.ndarray | None = None
    sigma: np.ndarray | None = None
    P: np.ndarray | None = None


def reference_attempt(
    b: np.ndarray, sig: np.ndarray, X: np.ndarray, x0: np.ndarray, cfg: GlsdcSettings
) -> Reference:
    """One GLSDC attempt written plainly with the model's numpy functions.

    Cost, Jacobian and weights from :mod:`visnav_estimator.model` in ``[p, σ]``
    coordinates, the step by ``np.linalg.solve``, the retraction by composing attitude
    matrices (``A' = A(αδθ/4) A``, MRPs back by Shepperd), eigenvalues and inverse by
    LAPACK; the stopping rule, halving and guards as the module docstring states them.
    """
    n = X.shape[0]
    W = los_weights(b, sig)
    w_norm = 1.0 / float(sig.min()) ** 2
    res_scale = 16.0 * EPS * np.sqrt(6.0 * n * w_norm)
    abs_floor = n * (64.0 * EPS) ** 2 * w_norm

    def evaluate(p: np.ndarray, s: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        pred = los_prediction(p, s, X)
        r = b - pred.h
        J = 0.5 * float(np.einsum("ni,nij,nj->", r, W, r))
        N = np.einsum("nki,nkl,nlj->ij", pred.H, W, pred.H)
        g = np.einsum("nki,nkl,nl->i", pred.H, W, r)
        return J, N, g, pred.h

    centre = X.mean(axis=0)
    p = x0[:3].copy()
    s = dcm_to_mrp(attitude_matrix(x0[3:]))
    J, N, g, h = evaluate(p, s)
    iterations = halvings = 0
    status = "max_iterations"
    while iterations < cfg.max_iterations:
        try:
            np.linalg.cholesky(N)
        except np.linalg.LinAlgError:
            status = "singular"
            break
        dx = np.linalg.solve(N, g)
        resolution = res_scale * np.sqrt(J) + abs_floor
        threshold = cfg.tolerance / w_norm * J + resolution
        if 0.5 * float(g @ dx) <= threshold:
            status = "converged"
            break
        A = attitude_matrix(s)
        dq = A @ dx[:3]
        dth = mrp_sensitivity(s) @ dx[3:]
        c = A @ (centre - p)
        alpha = 1.0
        for _ in range(cfg.max_halvings + 1):
            s_new = dcm_to_mrp(attitude_matrix(alpha * dth / 4.0) @ A)
            p_new = centre - attitude_matrix(s_new).T @ (c + np.cross(c, alpha * dth) - alpha * dq)
            J_new, N_new, g_new, h_new = evaluate(p_new, s_new)
            if J_new <= J + resolution:
                break
            alpha *= 0.5
            halvings += 1
        else:
            status = "diverged"
            break
        iterations += 1
        change = J - J_new
        p, s, J, N, g, h = p_new, s_new, J_new, N_new, g_new, h_new
        if abs(change) <= threshold:
            status = "converged"
            break
    lam = np.linalg.eigvalsh(N)
    cond = float(lam[-1] / lam[0]) if lam[0] > 0.0 else np.inf
    if status == "converged":
        if cond > cfg.max_condition:
            status = "degenerate"
        elif np.any(np.einsum("ij,ij->i", b, h) <= 0.0):
            status = "mirror"
        else:
            return Reference(status, iterations, halvings, J, cond, p, s, np.linalg.inv(N))
    return Reference(status, iterations, halvings, J, cond)


def assert_matches_reference(res: GlsdcResult, ref: Reference) -> None:
    """Same outcome, iteration and halving counts; values to rounding (LAPACK for cond).

    A failed attempt ends on an ill-conditioned or diverging iterate that rounding moves
    visibly, so its J is compared to 1e-6 only. An attempt that runs into a numerically
    singular normal matrix (condition number 1e19 and more) is compared by its outcome
    only: at which of those iterates a Cholesky pivot first rounds to <= 0 (the kernel's
    or LAPACK's, if either) is chance, and it differs between CPUs.
    """
    assert res.converged == (ref.status == "converged"), (res.reason, ref.status)
    if not res.converged and "not positive definite" in res.reason and ref.cond >= 1e19:
        # The mirror case: the kernel's Cholesky met the singular iterate, LAPACK's did not.
        return
    if not res.converged:
        expected = {
            "max_iterations": "not converged after max_iterations",
            "degenerate": "degenerate geometry",
            "singular": "degenerate geometry",
            "diverged": "J increased on every step",
            "mirror": "mirror solution",
        }[ref.status]
        assert expected in res.reason, (res.reason, ref.status)
        if ref.status == "singular":
            return
    assert (res.iterations, res.halvings) == (ref.iterations, ref.halvings)
    np.testing.assert_allclose(res.J, ref.J, rtol=1e-9 if res.converged else 1e-6, atol=1e-20)
    if res.converged:
        # eigvalsh resolves λ_min only to eps·λ_max: about 1e-7 relative at cond 1e9.
        np.testing.assert_allclose(res.condition_number, ref.cond,
                                   rtol=max(1e-9, 4 * EPS * ref.cond))
        assert ref.p is not None and ref.sigma is not None and ref.P is not None
        scale = max(1.0, float(np.linalg.norm(ref.p)))
        np.testing.assert_allclose(res.p, ref.p, rtol=0.0, atol=1e-9 * scale)
        np.testing.assert_allclose(res.sigma, ref.sigma, rtol=0.0, atol=1e-9)
        assert np.linalg.norm(res.P - ref.P) <= 1e-9 * np.linalg.norm(ref.P)


@pytest.fixture(scope="module")
def scenario_epochs() -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Every 50th epoch of the simulated approach (seed 0) with at least 4 beacons."""
    from visnav_sim.scenario import load_scenario
    from visnav_sim.world import World

    scenario = load_scenario("approach")
    pos = {int(i): scenario.beacon_positions[k] for k, i in enumerate(scenario.beacon_ids)}
    out = []
    for k, ep in enumerate(World(scenario, 0).epochs()):
        if k % 50 == 0 and ep.los.vectors.shape[0] >= 4:
            X = np.array([pos[int(i)] for i in ep.los.beacon_ids])
            out.append((np.array(ep.los.vectors), np.array(ep.los.sigma), X))
    return out


def test_kernel_matches_numpy_reference_on_scenario_epochs(
    scenario_epochs: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
) -> None:
    cfg = GlsdcSettings(fallback=False)
    loose = GlsdcSettings(fallback=False, tolerance=2.5)
    table5 = np.array([*TABLE5_POSITION, 0.0, 0.0, 0.0])
    prev: tuple[np.ndarray, np.ndarray] | None = None
    for b, sig, X in scenario_epochs:
        cold = solve(b, sig, X, settings=cfg)
        assert_matches_reference(cold, reference_attempt(b, sig, X, table5, cfg))
        if prev is not None:
            x0 = np.concatenate(prev)
            for settings in (cfg, loose):
                warm = solve(b, sig, X, x0=prev, settings=settings)
                assert_matches_reference(warm, reference_attempt(b, sig, X, x0, settings))
        prev = (cold.p, cold.sigma)
    assert len(scenario_epochs) > 100


def test_kernel_matches_numpy_reference_on_random_epochs() -> None:
    rng = np.random.default_rng(17)
    outcomes = set()
    for _ in range(150):
        p_true = BEACONS.mean(axis=0) - rng.uniform(3.0, 60.0) * np.array([1.0, 0.0, 0.0])
        p_true += rng.normal(size=3) * np.array([0.0, 2.0, 2.0])
        x = BEACONS.mean(axis=0) - p_true
        x /= np.linalg.norm(x)
        y = np.cross([0.0, 0.0, 1.0], x)
        y /= np.linalg.norm(y)
        A = _rot(0, rng.uniform(-np.pi, np.pi)) @ np.array([x, y, np.cross(x, y)])
        A = _rot(1, rng.normal(0.0, 0.1)) @ _rot(2, rng.normal(0.0, 0.1)) @ A
        b, sig, X = measure(p_true, A, rng, noise=rng.choice([0.0, NOISE, 5 * NOISE]))
        if b.shape[0] < 4:
            continue
        s_true = dcm_to_mrp(A)
        spread = rng.choice([0.01, 0.1, 0.5])
        x0 = np.concatenate([
            p_true + spread * np.linalg.norm(p_true) * rng.normal(size=3),
            s_true + spread * rng.normal(size=3),
        ])
        cfg = GlsdcSettings(
            fallback=False, max_halvings=int(rng.integers(0, 6)),
            max_iterations=int(rng.integers(3, 21)),
        )
        res = solve(b, sig, X, x0=(x0[:3], x0[3:]), settings=cfg)
        ref = reference_attempt(b, sig, X, x0, cfg)
        assert_matches_reference(res, ref)
        outcomes.add(ref.status)
    assert {"converged", "diverged", "max_iterations"} <= outcomes, outcomes


def test_kernel_attempt_statuses_for_each_failure_mode() -> None:
    p, A = approach_truth(45.0)
    b, sig, X = measure(p, A, np.random.default_rng(5))
    x_true = np.concatenate([p, dcm_to_mrp(A)])
    pose = np.empty(glk.POSE_SIZE)

    def run(
        b_: np.ndarray, s_: np.ndarray, X_: np.ndarray, x0: np.ndarray, **kw: float
    ) -> tuple[int, int, int, int, float, float]:
        args = {"max_iterations": 20, "max_halvings": 5, "tolerance": 1e-10,
                "max_condition": 1e10, "min_beacons": 4} | kw
        return glk.solve_attempt(
            b_, s_, X_, x0, int(args["max_iterations"]), int(args["max_halvings"]),
            float(args["tolerance"]), float(args["max_condition"]), int(args["min_beacons"]),
            pose,
        )

    status, row, _, _, cost, cond = run(b, sig, X, x_true)
    assert (status, row) == (glk.CONVERGED, -1)
    assert 1.0 < cond < 1e10 and cost > 0.0
    np.testing.assert_array_equal(pose[6:].reshape(6, 6), pose[6:].reshape(6, 6).T)
    # Too few beacons: nothing evaluated.
    assert run(b[:3], sig[:3], X[:3], x_true)[0] == glk.TOO_FEW_BEACONS
    # Divergence: no halving allowed from twice the range.
    far = x_true + np.array([-45.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    status, _, _, halvings, _, _ = run(b, sig, X, far, max_halvings=0)
    assert status == glk.DIVERGED and halvings == 1
    # Iteration limit.
    assert run(b, sig, X, far, max_iterations=1)[0:3] == (glk.MAX_ITERATIONS, -1, 1)
    # Degenerate geometry: a condition number above the limit.
    status, _, _, _, _, cond = run(b, sig, X, x_true, max_condition=10.0)
    assert status == glk.ILL_CONDITIONED and cond > 10.0
    # Mirror: every measured LOS reversed. W is even in b, so the iterates are the same.
    mirrored = run(-b, sig, X, x_true)
    assert mirrored[0] == glk.MIRROR
    assert mirrored[2:6] == run(b, sig, X, x_true)[2:6]
    # A start on a beacon: the cost is not finite there.
    on_beacon = np.concatenate([X[0], dcm_to_mrp(A)])
    assert run(b, sig, X, on_beacon)[0:5] == (glk.COST_NOT_FINITE, -1, 0, 0, np.inf)
    assert run(b, sig, X, np.full(6, np.nan))[0] == glk.START_NOT_FINITE
    # Input errors, with the first bad row.
    bad_b = b.copy()
    bad_b[2, 1] = np.nan
    assert run(bad_b, sig, X, x_true)[0:2] == (glk.LOS_NOT_FINITE, 2)
    bad_s = sig.copy()
    bad_s[3] = 0.0
    assert run(b, bad_s, X, x_true)[0:2] == (glk.SIGMA_INVALID, 3)
    assert run(1.01 * b, sig, X, x_true)[0:2] == (glk.LOS_NOT_UNIT, 0)
    bad_X = X.copy()
    bad_X[4, 0] = np.inf
    assert run(b, sig, bad_X, x_true)[0:2] == (glk.BEACONS_NOT_FINITE, 4)


def test_collinear_beacons_fail_in_the_kernel_like_the_reference() -> None:
    line = np.array([[2.0, y, 0.5 * y] for y in (-1.5, -0.5, 0.5, 1.0, 1.5)])
    p = np.array([-6.0, 0.5, 0.3])
    s = dcm_to_mrp(_rot(2, 0.1))
    h = los_prediction(p, s, line).h
    cfg = GlsdcSettings(fallback=False)
    x0 = np.concatenate([p + 0.1, s])
    res = solve(h, np.full(5, NOISE), line, x0=(x0[:3], x0[3:]), settings=cfg)
    ref = reference_attempt(h, np.full(5, NOISE), line, x0, cfg)
    assert not res.converged and ref.status in ("degenerate", "singular")
    assert "degenerate geometry" in res.reason


def test_mirror_solution_is_refused() -> None:
    p, A = approach_truth(50.0)
    b, sig, X = measure(p, A, np.random.default_rng(6))
    res = solve(-b, sig, X, x0=(p, dcm_to_mrp(A)), settings=GlsdcSettings(fallback=False))
    assert not res.converged
    assert res.reason == (
        "warm start: mirror solution: a predicted line of sight points opposite to its "
        "measurement"
    )
    with pytest.raises(GlsdcError, match="no position: warm start: mirror solution"):
        _ = res.p


def test_start_on_a_beacon_reports_a_non_finite_cost() -> None:
    p, A = approach_truth(50.0)
    b, sig, X = measure(p, A, np.random.default_rng(7))
    res = solve(b, sig, X, x0=(X[0], dcm_to_mrp(A)), settings=GlsdcSettings(fallback=False))
    assert not res.converged
    assert res.reason.startswith("warm start: cost not finite at the start p=array(")
    assert (res.J, res.condition_number, res.iterations) == (np.inf, np.inf, 0)
    rescued = solve(b, sig, X, x0=(X[0], dcm_to_mrp(A)))  # closed-form fallback
    assert rescued.converged and rescued.start == "closed_form"


def test_symmetric_eigenvalues_match_lapack_and_resolve_small_ones() -> None:
    rng = np.random.default_rng(9)
    w = np.empty(6)
    for n in (1, 2, 3, 6, 9):
        for _ in range(20):
            M = rng.normal(size=(n, n))
            S = M + M.T  # indefinite in general
            wn = np.empty(n)
            glk.symmetric_eigenvalues(S, wn)
            np.testing.assert_allclose(wn, np.linalg.eigvalsh(S), rtol=0.0,
                                       atol=1e-13 * np.abs(S).max())
    # Graded SPD matrix (scales 1 to 1e8, cond ~1e12): the small eigenvalue to ~1e-12
    # relative, checked through the largest eigenvalue of the inverse.
    for _ in range(20):
        Qm, _ = np.linalg.qr(rng.normal(size=(6, 6)))
        C = Qm @ np.diag(rng.uniform(0.5, 2.0, 6)) @ Qm.T
        d = np.logspace(0, 4, 6)
        S = d[:, None] * C * d[None, :]
        glk.symmetric_eigenvalues(S, w)
        L = np.linalg.cholesky(S)
        Li = np.linalg.inv(L)
        lam_min = 1.0 / np.linalg.eigvalsh(Li.T @ Li)[-1]
        assert w[0] == pytest.approx(lam_min, rel=1e-10)
        assert w[-1] == pytest.approx(np.linalg.eigvalsh(S)[-1], rel=1e-13)
    S = np.eye(6)
    S[2, 3] = S[3, 2] = np.nan
    glk.symmetric_eigenvalues(S, w)
    assert np.all(np.isnan(w))


def test_spd_inverse_is_exactly_symmetric_and_refuses_indefinite() -> None:
    rng = np.random.default_rng(10)
    P = np.empty((6, 6))
    for _ in range(20):
        M = rng.normal(size=(6, 6))
        S = M @ M.T + 0.1 * np.eye(6)
        assert glk.spd_inverse(S, P)
        np.testing.assert_array_equal(P, P.T)
        np.testing.assert_allclose(P @ S, np.eye(6), atol=1e-10 * np.linalg.cond(S))
    assert not glk.spd_inverse(np.diag([1.0, 2.0, -1.0, 1.0, 1.0, 1.0]), P)
    assert not glk.spd_inverse(np.zeros((6, 6)), P)


def test_kernel_model_pieces_match_the_model() -> None:
    rng = np.random.default_rng(12)
    p, A_true = approach_truth(35.0)
    b, sig, X = measure(p, A_true, rng)
    s = dcm_to_mrp(A_true) + 0.01 * rng.normal(size=3)
    A = np.empty((3, 3))
    glk.dcm(s[0], s[1], s[2], A)
    np.testing.assert_allclose(A, attitude_matrix(s), rtol=0.0, atol=1e-15)
    n = X.shape[0]
    Q = (np.eye(3) - b[:, :, None] * b[:, None, :]) / sig[:, None, None]
    h = np.empty((n, 3))
    inv_rho = np.empty(n)
    qh = np.empty((n, 3))
    q = p + rng.normal(size=3)
    cost = glk.cost(X, Q, q, A, h, inv_rho, qh)
    pred = los_prediction(q, s, X)
    W = los_weights(b, sig)
    r = b - pred.h
    np.testing.assert_allclose(cost, 0.5 * np.einsum("ni,nij,nj->", r, W, r), rtol=1e-12)
    np.testing.assert_allclose(h, pred.h, atol=1e-15)
    np.testing.assert_allclose(inv_rho, 1.0 / pred.ranges, rtol=1e-15)
    Np = np.empty((6, 6))
    gp = np.empty(6)
    glk.normal_equations(Q, h, inv_rho, qh, Np, gp, np.empty((3, 6)))
    D = np.zeros((6, 6))
    D[:3, :3] = attitude_matrix(s)
    D[3:, 3:] = mrp_sensitivity(s)
    N = np.einsum("nki,nkl,nlj->ij", pred.H, W, pred.H)
    np.testing.assert_allclose(D.T @ Np @ D, N, rtol=1e-10, atol=1e-10 * np.abs(N).max())
    g = np.einsum("nki,nkl,nl->i", pred.H, W, r)
    np.testing.assert_allclose(D.T @ gp, g, rtol=1e-9, atol=1e-9 * np.abs(g).max())
    np.testing.assert_array_equal(Np, Np.T)
    code = glk.check_epoch(b, sig, X)
    assert code == (0, -1)


def test_inputs_of_any_layout_give_the_same_result_without_recompiling() -> None:
    p, A = approach_truth(40.0)
    b, sig, X = measure(p, A, np.random.default_rng(13))
    reference = solve(b, sig, X)
    before = len(glk.solve_attempt.signatures)
    read_only = b.copy()
    read_only.flags.writeable = False
    variants = [
        (read_only, sig, np.asfortranarray(X)),
        (b.tolist(), list(sig), X.tolist()),
        (np.concatenate([b, b], axis=1)[:, :3], sig[::-1][::-1], X.astype(np.longdouble)),
    ]
    for bv, sv, Xv in variants:
        res = solve(bv, sv, Xv)
        np.testing.assert_array_equal(res.p, reference.p)
        np.testing.assert_array_equal(res.P, reference.P)
    warm = solve(b, sig, X, x0=(tuple(reference.p), reference.sigma.astype(np.float32)),
                 settings=GlsdcSettings(tolerance=1, max_condition=10**11))
    assert warm.converged
    assert len(glk.solve_attempt.signatures) == before


def test_settings_store_the_kernel_argument_types() -> None:
    cfg = GlsdcSettings(tolerance=1, max_condition=10**11, max_iterations=True)
    assert type(cfg.tolerance) is float and cfg.tolerance == 1.0
    assert type(cfg.max_condition) is float
    assert type(cfg.max_iterations) is int and cfg.max_iterations == 1


def test_converged_result_is_a_regular_result() -> None:
    p, A = approach_truth(20.0)
    b, sig, X = measure(p, A, np.random.default_rng(14))
    res = solve(b, sig, X)
    assert res.converged and res.reason == "converged"
    same = GlsdcResult(
        res.converged, res.reason, res.iterations, res.condition_number, res.J,
        res.n_beacons, res.start, res.halvings, res.p, res.sigma, res.P,
    )
    assert repr(same) == repr(res)
    assert res.p.shape == (3,) and res.sigma.shape == (3,) and res.P.shape == (6, 6)
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.J = 0.0  # type: ignore[misc]


def test_malformed_values_raise_before_a_malformed_start() -> None:
    b = np.tile([1.0, 0.0, 0.0], (4, 1))
    bad = b.copy()
    bad[1, 2] = np.nan
    with pytest.raises(MeasurementError, match="b must be finite"):
        solve(bad, np.ones(4), BEACONS[:4], x0=(np.zeros(2), np.zeros(3)))
    with pytest.raises(MeasurementError, match=r"b must have shape \(N, 3\)"):
        solve(np.ones(3), np.ones(1), BEACONS[:1])
    with pytest.raises(MeasurementError, match=r"unit length, got norms array\(\[1\.1\]\) at rows"):
        solve(np.vstack([b[:3], [1.1, 0.0, 0.0]]), np.ones(4), BEACONS[:4])
    with pytest.raises(MeasurementError, match="sigma must be finite and > 0 rad"):
        solve(b, np.array([1.0, np.nan, 1.0, 1.0]), BEACONS[:4],
              settings=GlsdcSettings(cold_start="closed_form"))


def test_warm_up_compiles_every_kernel() -> None:
    glk.warm_up()
    for name in ("check_epoch", "cost", "dcm", "normal_equations", "solve_attempt",
                 "spd_inverse", "symmetric_eigenvalues"):
        assert getattr(glk, name).signatures, name


def test_retraction_through_a_full_turn_gives_the_identity() -> None:
    # σ = 0.5 x̂ (106.3°) composed with δ = δθ/4 = 2 x̂ (253.7°): a rotation by 2π, where
    # eq. 4.24's denominator 1 + |σ|²|δ|² − 2σ·δ is zero.
    p = np.array([-5.0, 0.0, 0.0])
    s = np.array([0.5, 0.0, 0.0])
    A = np.empty((3, 3))
    glk.dcm(0.5, 0.0, 0.0, A)
    p_new, s_new, A_new = np.empty(3), np.empty(3), np.empty((3, 3))
    step = np.array([0.0, 0.0, 0.0, 8.0, 0.0, 0.0])
    glk._retract(p, s, A, step, 1.0, np.zeros(3), p_new, s_new, A_new)
    np.testing.assert_array_equal(s_new, np.zeros(3))
    np.testing.assert_array_equal(A_new, np.eye(3))
    # A turn about the line of sight to the centroid leaves the position: c × δθ = 0.
    np.testing.assert_allclose(p_new, p, rtol=0.0, atol=1e-14)
