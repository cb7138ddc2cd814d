"""Tests of the geometric sensor layers: ideal LOS, co-linearity, FOV, multiplexing, noise."""

from __future__ import annotations

import math

import numpy as np
import pytest
from visnav_msgs_py.attitude import dcm_to_mrp
from visnav_sim.errors import SensorModelError
from visnav_sim.scenario import NoiseModel
from visnav_sim.sensor import (
    add_los_noise,
    ideal_los,
    ideal_los_dcm,
    image_coordinates,
    in_fov,
    los_from_image,
    los_sigma,
    multiplex_offsets,
    tangent_basis,
)
from visnav_sim.trajectory import euler321

F = 0.01
BEACONS = np.array([[2.0, 1.0, 1.0], [2.0, -1.0, 1.0], [3.0, 0.0, -0.6]])


def test_colinearity_identity_pose_by_hand() -> None:
    # Sensor at the origin, A = I: beacon (2, 1, 1) → ȳ = −f·1/2, z̄ = −f·1/2 (eq. 2.5-2.6).
    b = ideal_los(np.zeros(3), np.zeros(3), BEACONS)
    np.testing.assert_allclose(b[0], np.array([2.0, 1.0, 1.0]) / math.sqrt(6.0), atol=1e-15)
    yz = image_coordinates(b, F)
    np.testing.assert_allclose(
        yz, [[-0.005, -0.005], [0.005, -0.005], [0.0, 0.002]], rtol=0, atol=1e-17
    )


def test_colinearity_yawed_and_offset_pose_by_hand() -> None:
    # Yaw 90° (eq. 4.2, ψ = π/2): A = [[0, 1, 0], [−1, 0, 0], [0, 0, 1]]; the boresight is
    # the target +y axis. Sensor at (0, −4, 0): beacon (2, 1, 1) has R = (2, 5, 1), so
    # ȳ = −f (A21 R1 + A22 R2 + A23 R3)/(A11 R1 + A12 R2 + A13 R3) = −f (−2)/5 = 0.004,
    # z̄ = −f (1)/5 = −0.002.
    A = euler321(math.pi / 2, 0.0, 0.0)
    np.testing.assert_allclose(A, [[0, 1, 0], [-1, 0, 0], [0, 0, 1]], atol=1e-15)
    p = np.array([0.0, -4.0, 0.0])
    b = ideal_los_dcm(p, A, BEACONS[:1])
    np.testing.assert_allclose(image_coordinates(b, F), [[0.004, -0.002]], atol=1e-17)
    b_mrp = ideal_los(p, dcm_to_mrp(A), BEACONS[:1])
    np.testing.assert_allclose(b_mrp, b, atol=1e-15)


def test_colinearity_general_pose_against_eq_2_5_written_out() -> None:
    rng = np.random.default_rng(7)
    A = euler321(0.2, -0.15, 0.4)
    p = np.array([-6.0, 0.7, -0.4])
    beacons = rng.uniform(-1.0, 1.0, (5, 3)) + np.array([2.5, 0.0, 0.0])
    R = beacons - p
    den = R @ A[0]
    expected = np.stack([-F * (R @ A[1]) / den, -F * (R @ A[2]) / den], axis=1)
    yz = image_coordinates(ideal_los_dcm(p, A, beacons), F)
    np.testing.assert_allclose(yz, expected, rtol=1e-13, atol=0)
    # eq. 2.7 maps the image point back to the unit LOS.
    np.testing.assert_allclose(los_from_image(yz, F), ideal_los_dcm(p, A, beacons), atol=1e-15)


def test_per_beacon_poses_for_time_multiplexing() -> None:
    p = np.array([[0.0, 0.0, 0.0], [0.0, -4.0, 0.0]])
    A = np.stack([np.eye(3), euler321(math.pi / 2, 0.0, 0.0)])
    b = ideal_los_dcm(p, A, BEACONS[:2], per_beacon=True)
    np.testing.assert_allclose(b[0], ideal_los_dcm(p[0], A[0], BEACONS)[0], atol=1e-15)
    np.testing.assert_allclose(b[1], ideal_los_dcm(p[1], A[1], BEACONS)[1], atol=1e-15)
    with pytest.raises(SensorModelError, match=r"per-beacon poses need p \(\.\.\., N, 3\)"):
        ideal_los_dcm(p[:1], A[:1], BEACONS[:2], per_beacon=True)


def test_field_of_view_cut_off() -> None:
    fov = math.radians(45.0)
    angles = np.radians([0.0, 30.0, 44.99, 45.01, 60.0, 120.0])
    b = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], axis=1)
    assert in_fov(b, fov).tolist() == [True, True, True, False, False, False]
    # Off-axis in an oblique direction, and unnormalized vectors.
    c = np.array([[1.0, 0.7, 0.7], [1.0, 0.70, 0.72]]) * 3.0  # 44.71°, 45.12° off boresight
    assert in_fov(c, fov).tolist() == [True, False]


def test_multiplex_offsets() -> None:
    np.testing.assert_allclose(multiplex_offsets(8, 1e-3), np.arange(8) * 1e-3)
    with pytest.raises(SensorModelError, match=r"slot > 0, got n=3, slot=0\.0"):
        multiplex_offsets(3, 0.0)


def test_los_sigma_constant_and_radial() -> None:
    b = ideal_los(np.zeros(3), np.zeros(3), BEACONS)
    const = NoiseModel("constant", 2.0e-5, (0.0, 0.0, 0.0))
    np.testing.assert_allclose(los_sigma(b, F, const), 2.0e-3, rtol=1e-15)
    radial = NoiseModel("radial", 3e-6, (3.0e-6, 8.8e-3, 8.0e-2))
    r = np.linalg.norm(image_coordinates(b, F), axis=1)
    np.testing.assert_allclose(
        los_sigma(b, F, radial), (3.0e-6 + 8.8e-3 * r + 8.0e-2 * r**2) / F, rtol=1e-14
    )


def test_tangent_basis_is_orthonormal_and_right_handed() -> None:
    rng = np.random.default_rng(3)
    b = rng.normal(size=(200, 3))
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    b[0] = [0.0, 0.0, 1.0]
    e1, e2 = tangent_basis(b)
    for u, v in ((e1, e2), (e1, b), (e2, b)):
        np.testing.assert_allclose(np.sum(u * v, axis=1), 0.0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(e1, axis=1), 1.0, atol=1e-15)
    np.testing.assert_allclose(np.cross(b, e1), e2, atol=1e-15)


def test_los_noise_has_the_configured_angular_sigma() -> None:
    rng = np.random.default_rng(11)
    n = 40_000
    b = np.tile(ideal_los(np.zeros(3), np.zeros(3), BEACONS[:1]), (n, 1))
    sigma = np.full(n, 2.0e-3)
    noisy = add_los_noise(b, sigma, rng.standard_normal((n, 2)))
    np.testing.assert_allclose(np.linalg.norm(noisy, axis=1), 1.0, atol=1e-15)
    e1, e2 = tangent_basis(b)
    per_axis = np.concatenate([np.sum((noisy - b) * e1, axis=1), np.sum((noisy - b) * e2, axis=1)])
    # 2n samples: the relative standard error of the RMS is 1/sqrt(4n) = 0.25 %.
    assert np.sqrt(np.mean(per_axis**2)) == pytest.approx(2.0e-3, rel=0.015)
    assert abs(float(np.mean(per_axis))) < 5 * 2.0e-3 / math.sqrt(2 * n)
    with pytest.raises(SensorModelError, match=r"shapes disagree"):
        add_los_noise(b, sigma[:3], rng.standard_normal((n, 2)))


def test_shape_and_geometry_errors() -> None:
    with pytest.raises(SensorModelError, match=r"b must have a last axis of 3, got shape \(2,\)"):
        image_coordinates(np.zeros(2), F)
    with pytest.raises(SensorModelError, match=r"need b_x > 0, got min b_x -1\.0"):
        image_coordinates(np.array([[-1.0, 0.0, 0.0]]), F)
    with pytest.raises(SensorModelError, match=r"a beacon coincides with the sensor"):
        ideal_los(BEACONS[0], np.zeros(3), BEACONS)
    with pytest.raises(SensorModelError, match=r"A must have trailing shape \(3, 3\)"):
        ideal_los_dcm(np.zeros(3), np.eye(2), BEACONS)
