"""Tests of the closed-form (P3P + absolute orientation) initializer."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from visnav_estimator.errors import InitializerError, MeasurementError
from visnav_estimator.glsdc import GlsdcSettings, solve
from visnav_estimator.initializer import dcm_to_mrp, initial_pose, p3p
from visnav_estimator.model import attitude_matrix, los_prediction, tangent_basis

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
NOISE = 2e-3


def _angle(A_est: np.ndarray, A_true: np.ndarray) -> float:
    R = A_true @ A_est.T
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def _pose_looking_at(p: np.ndarray, roll_deg: float) -> np.ndarray:
    """Attitude with the boresight (+x) at the beacon centroid, rolled about it."""
    x = BEACONS.mean(axis=0) - p
    x /= np.linalg.norm(x)
    helper = np.array([0.0, 0.0, 1.0]) if abs(x[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    y = np.cross(helper, x)
    y /= np.linalg.norm(y)
    A_look = np.array([x, y, np.cross(x, y)])
    c, s = np.cos(np.radians(roll_deg)), np.sin(np.radians(roll_deg))
    roll = np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])
    return roll @ A_look


def _measure(p: np.ndarray, A: np.ndarray, rng: np.random.Generator, noise: float,
             beacons: np.ndarray = BEACONS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    h = los_prediction(p, dcm_to_mrp(A), beacons).h
    vis = h[:, 0] >= np.cos(np.radians(45.0))
    h = h[vis]
    w = rng.normal(size=(h.shape[0], 2)) * noise
    b = h + np.einsum("nk,nkj->nj", w, tangent_basis(h))
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    return b, np.full(h.shape[0], NOISE), beacons[vis]


def test_dcm_to_mrp_inverts_eq_4_14_on_every_branch() -> None:
    rng = np.random.default_rng(0)
    rots = Rotation.random(200, random_state=1)
    # Include near-180° rotations about each axis (the non-trace branches of Shepperd).
    extra = Rotation.from_rotvec(np.radians(179.0) * np.eye(3))
    for R in [*rots, *extra]:
        A = R.as_matrix().T
        sigma = dcm_to_mrp(A)
        assert np.linalg.norm(sigma) <= 1.0 + 1e-12
        np.testing.assert_allclose(attitude_matrix(sigma), A, atol=1e-12)
    sig = rng.uniform(-0.5, 0.5, size=3)
    np.testing.assert_allclose(dcm_to_mrp(attitude_matrix(sig)), sig, atol=1e-13)
    with pytest.raises(MeasurementError, match=r"A must be a finite \(3, 3\) matrix"):
        dcm_to_mrp(np.eye(2))


def test_p3p_candidates_contain_the_true_pose() -> None:
    p = np.array([-7.0, 1.5, -0.8])
    A = _pose_looking_at(p, 30.0)
    idx = [0, 2, 4]
    h = los_prediction(p, dcm_to_mrp(A), BEACONS[idx]).h
    candidates = p3p(h, BEACONS[idx])
    assert 1 <= len(candidates) <= 4
    best = min(candidates, key=lambda c: float(np.linalg.norm(c[0] - p)))
    np.testing.assert_allclose(best[0], p, atol=1e-9)
    assert _angle(best[1], A) < 1e-9
    for cp, cA in candidates:  # every candidate reproduces the three measurements
        d = BEACONS[idx] - cp
        np.testing.assert_allclose((d / np.linalg.norm(d, axis=1)[:, None]) @ cA.T, h,
                                   atol=1e-8)


@pytest.mark.parametrize(
    ("p", "roll"),
    [
        ((-50.0, 30.0, 30.0), 0.0),
        ((-20.0, -5.0, 8.0), 45.0),
        ((-4.0, 0.3, -0.2), 150.0),
        ((0.0, 0.0, 0.0), -170.0),
    ],
)
def test_initial_pose_is_exact_on_noise_free_data(p: tuple[float, ...], roll: float) -> None:
    pv = np.array(p)
    A = _pose_looking_at(pv, roll)
    b, _, X = _measure(pv, A, np.random.default_rng(0), 0.0)
    p0, s0 = initial_pose(b, X)
    tol = 1e-7 * max(1.0, float(np.linalg.norm(pv))) ** 2
    np.testing.assert_allclose(p0, pv, atol=tol)
    assert _angle(attitude_matrix(s0), A) < 1e-7


def test_initial_pose_with_coplanar_beacons_only() -> None:
    # Beacons 1-4 lie in the plane x = 2 m.
    pv = np.array([-6.0, 0.7, 0.4])
    A = _pose_looking_at(pv, 100.0)
    b, _, X = _measure(pv, A, np.random.default_rng(0), 0.0, beacons=BEACONS[:4])
    assert X.shape == (4, 3)
    p0, s0 = initial_pose(b, X)
    np.testing.assert_allclose(p0, pv, atol=1e-8)
    assert _angle(attitude_matrix(s0), A) < 1e-9


@pytest.mark.parametrize(
    ("p", "roll"),
    [
        ((-4.0, 0.5, 0.2), 180.0),  # upside down: rotated 180° about the boresight
        ((-4.0, 0.5, 0.2), -165.0),
        ((-10.0, 2.0, 1.0), 180.0),
        ((-20.0, 10.0, 5.0), -180.0),
    ],
)
def test_closed_form_converges_where_table5_start_fails(
    p: tuple[float, ...], roll: float
) -> None:
    pv = np.array(p)
    A = _pose_looking_at(pv, roll)
    rng = np.random.default_rng(42)
    b, sig, X = _measure(pv, A, rng, NOISE)
    assert X.shape[0] >= 4
    table5 = solve(b, sig, X, settings=GlsdcSettings(fallback=False))
    wrong = (not table5.converged) or np.linalg.norm(table5.p - pv) > 0.5
    assert wrong, "the Table 5 start was expected to fail from this attitude"
    closed = solve(b, sig, X, settings=GlsdcSettings(cold_start="closed_form"))
    assert closed.converged, closed.reason
    assert closed.start == "closed_form"
    assert closed.iterations <= 6
    sd = np.sqrt(np.diag(closed.P))
    assert np.all(np.abs(closed.p - pv) < 5.0 * sd[:3])
    assert _angle(attitude_matrix(closed.sigma), A) < 20.0 * sd[3:].max()
    # With the default fallback, a failed Table 5 start is retried from the closed form.
    fallback = solve(b, sig, X)
    assert fallback.converged and fallback.start == "closed_form"
    np.testing.assert_allclose(fallback.p, closed.p, atol=1e-6)


def test_initial_pose_on_noisy_data_is_close_enough_for_glsdc() -> None:
    rng = np.random.default_rng(5)
    for p in ([-30.0, 10.0, 12.0], [-10.0, -2.0, 3.0], [-1.0, 0.2, 0.1]):
        pv = np.array(p)
        A = _pose_looking_at(pv, float(rng.uniform(-180.0, 180.0)))
        b, sig, X = _measure(pv, A, rng, NOISE)
        p0, s0 = initial_pose(b, X)
        rng_to_target = float(np.linalg.norm(pv - BEACONS.mean(axis=0)))
        assert np.linalg.norm(p0 - pv) < 0.2 * rng_to_target
        assert _angle(attitude_matrix(s0), A) < np.radians(20.0)
        res = solve(b, sig, X, x0=(p0, s0))
        assert res.converged, res.reason


def test_initializer_errors() -> None:
    b = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    with pytest.raises(InitializerError, match="needs at least 3 beacons, got 2"):
        initial_pose(b, BEACONS[:2])
    line = np.array([[2.0, y, 0.0] for y in (-1.0, 0.0, 1.0, 2.0)])
    h = los_prediction(np.array([-5.0, 0.0, 0.3]), np.zeros(3), line).h
    with pytest.raises(InitializerError, match="all beacon triples are collinear"):
        initial_pose(h, line)
    with pytest.raises(InitializerError, match="max_triples must be >= 1, got 0"):
        initial_pose(h, line, max_triples=0)
    with pytest.raises(MeasurementError, match=r"beacons must be finite with shape \(4, 3\)"):
        initial_pose(h, line[:3])
    with pytest.raises(MeasurementError, match="unit length"):
        initial_pose(2.0 * h, line)
