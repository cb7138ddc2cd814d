"""Tests of the LOS measurement model, its Jacobian and its weights."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from visnav_estimator.errors import MeasurementError
from visnav_estimator.model import (
    attitude_matrix,
    check_los,
    los_prediction,
    los_weights,
    mrp_sensitivity,
    tangent_basis,
)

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


def test_attitude_matrix_hand_values() -> None:
    # 90 deg about z: sigma = z tan(90/4). Passive: target x axis seen along sensor -y.
    A = attitude_matrix([0.0, 0.0, np.tan(np.pi / 8.0)])
    expected = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(A, expected, atol=1e-15)
    np.testing.assert_array_equal(attitude_matrix(np.zeros(3)), np.eye(3))


def test_attitude_matrix_matches_scipy_and_is_orthogonal() -> None:
    rng = np.random.default_rng(1)
    sigma = rng.uniform(-1.0, 1.0, size=(50, 3)) * 0.6
    A = attitude_matrix(sigma)
    np.testing.assert_allclose(
        np.swapaxes(A, -1, -2), Rotation.from_mrp(sigma).as_matrix(), atol=1e-12
    )
    np.testing.assert_allclose(A @ np.swapaxes(A, -1, -2), np.broadcast_to(np.eye(3), A.shape),
                               atol=1e-13)
    np.testing.assert_allclose(np.linalg.det(A), 1.0, atol=1e-13)


def test_prediction_hand_values() -> None:
    # Sensor at the origin, identity attitude, beacons 2 m down +x and 2 m down +y.
    pred = los_prediction(np.zeros(3), np.zeros(3), [[2.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    np.testing.assert_allclose(pred.h, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], atol=1e-15)
    np.testing.assert_allclose(pred.ranges, [2.0, 2.0])
    np.testing.assert_allclose(pred.r, pred.h)
    # dh/dp = -(I - r r^T)/rho (eq. 4.22 with A = I)
    np.testing.assert_allclose(pred.H[0, :, :3], np.diag([0.0, -0.5, -0.5]), atol=1e-15)
    np.testing.assert_allclose(pred.H[1, :, :3], np.diag([-0.5, 0.0, -0.5]), atol=1e-15)
    # dh/dsigma = 4 [h x] at sigma = 0 (eq. 4.29)
    hx = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    np.testing.assert_allclose(pred.H[0, :, 3:], 4.0 * hx, atol=1e-15)


def test_prediction_rotated_hand_value() -> None:
    # 90 deg about z: a beacon on the target +y axis is seen on the boresight (+x).
    pred = los_prediction(np.zeros(3), [0.0, 0.0, np.tan(np.pi / 8.0)], [[0.0, 5.0, 0.0]])
    np.testing.assert_allclose(pred.h, [[1.0, 0.0, 0.0]], atol=1e-15)
    np.testing.assert_allclose(pred.ranges, [5.0])


def _numeric_jacobian(x: np.ndarray, beacons: np.ndarray, step: float) -> np.ndarray:
    out = np.empty((beacons.shape[0], 3, 6))
    for k in range(6):
        dx = np.zeros(6)
        dx[k] = step
        hp = los_prediction((x + dx)[:3], (x + dx)[3:], beacons).h
        hm = los_prediction((x - dx)[:3], (x - dx)[3:], beacons).h
        out[:, :, k] = (hp - hm) / (2.0 * step)
    return out


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_jacobian_matches_central_differences(seed: int) -> None:
    rng = np.random.default_rng(seed)
    p = rng.uniform(-20.0, 0.0, size=3)
    sigma = rng.uniform(-0.5, 0.5, size=3)
    x = np.concatenate([p, sigma])
    pred = los_prediction(p, sigma, BEACONS)
    numeric = _numeric_jacobian(x, BEACONS, 1e-5)
    # Relative to each block's scale (position block ~1/range, MRP block ~4).
    for cols in (slice(0, 3), slice(3, 6)):
        scale = np.abs(pred.H[:, :, cols]).max()
        err = np.abs(numeric[:, :, cols] - pred.H[:, :, cols]).max() / scale
        assert err < 1e-7, err


def test_jacobian_columns_are_normal_to_prediction() -> None:
    pred = los_prediction([-10.0, 3.0, 2.0], [0.1, -0.05, 0.2], BEACONS)
    np.testing.assert_allclose(np.einsum("ni,nij->nj", pred.h, pred.H), 0.0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(pred.h, axis=1), 1.0, atol=1e-15)


def test_mrp_sensitivity_is_inverse_of_b() -> None:
    sigma = np.array([0.3, -0.2, 0.4])
    ss = sigma @ sigma
    sx = np.array([[0.0, -sigma[2], sigma[1]], [sigma[2], 0.0, -sigma[0]],
                   [-sigma[1], sigma[0], 0.0]])
    B = (1.0 - ss) * np.eye(3) + 2.0 * sx + 2.0 * np.outer(sigma, sigma)  # eq. 4.16
    np.testing.assert_allclose(mrp_sensitivity(sigma) @ B, 4.0 * np.eye(3), atol=1e-14)


def test_weights_are_pseudo_inverse_of_quest_covariance() -> None:
    rng = np.random.default_rng(7)
    b = rng.normal(size=(6, 3))
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    sig = rng.uniform(1e-3, 3e-3, size=6)
    W = los_weights(b, sig)
    R = sig[:, None, None] ** 2 * (np.eye(3) - b[:, :, None] * b[:, None, :])
    np.testing.assert_allclose(W, np.linalg.pinv(R, hermitian=True), rtol=1e-9, atol=1e-3)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", W, b), 0.0, atol=1e-9)
    assert np.all(np.linalg.matrix_rank(W) == 2)


def test_tangent_basis_orthonormal_and_reduced_form_equals_full() -> None:
    rng = np.random.default_rng(3)
    b = rng.normal(size=(40, 3))
    b[0] = [1.0, 0.0, 0.0]
    b[1] = [0.0, 0.0, -1.0]
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    T = tangent_basis(b)
    np.testing.assert_allclose(T @ np.swapaxes(T, 1, 2), np.broadcast_to(np.eye(2), (40, 2, 2)),
                               atol=1e-15)
    np.testing.assert_allclose(np.einsum("nki,ni->nk", T, b), 0.0, atol=1e-15)
    np.testing.assert_allclose(np.swapaxes(T, 1, 2) @ T,
                               np.eye(3) - b[:, :, None] * b[:, None, :], atol=1e-15)
    # Normal matrices of the 2N reduced form and of the 3N QUEST form coincide.
    pred = los_prediction([-8.0, 2.0, 1.0], [0.05, 0.1, -0.02], BEACONS)
    sig = np.full(8, 2e-3)
    W = los_weights(pred.h, sig)
    full = np.einsum("nki,nkl,nlj->ij", pred.H, W, pred.H)
    Tb = tangent_basis(pred.h)
    Hr = Tb @ pred.H
    reduced = np.einsum("nki,nkj->ij", Hr, Hr / sig[:, None, None] ** 2)
    np.testing.assert_allclose(reduced, full, rtol=1e-12)


def test_errors_name_the_bad_value() -> None:
    with pytest.raises(MeasurementError, match=r"p must have shape \(3,\), got shape \(2,\)"):
        los_prediction([1.0, 2.0], np.zeros(3), BEACONS)
    with pytest.raises(MeasurementError, match="beacons must be finite"):
        los_prediction(np.zeros(3), np.zeros(3), [[np.nan, 0.0, 0.0]])
    with pytest.raises(MeasurementError, match="coincides with beacon"):
        los_prediction([2.0, 1.0, 1.0], np.zeros(3), BEACONS)
    with pytest.raises(MeasurementError, match=r"sigma must have shape \(\.\.\., 3\)"):
        attitude_matrix([1.0, 2.0])
    with pytest.raises(MeasurementError, match="unit length, got norms"):
        los_weights([[2.0, 0.0, 0.0]], [1e-3])
    with pytest.raises(MeasurementError, match=r"finite and > 0 rad, got array\(\[-0.001\]\)"):
        check_los([[1.0, 0.0, 0.0]], [-1e-3])
    with pytest.raises(MeasurementError, match=r"sigma must have shape \(1,\)"):
        check_los([[1.0, 0.0, 0.0]], [1e-3, 1e-3])
    with pytest.raises(MeasurementError, match="unit length"):
        tangent_basis([[0.0, 0.0, 0.0]])
