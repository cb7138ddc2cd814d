"""Tests of visnav_msgs_py.attitude against scipy's Rotation, hand values and finite differences."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pytest
import visnav_msgs_py.attitude as att
from scipy.spatial.transform import Rotation
from visnav_msgs_py.errors import AttitudeError

FloatArray = npt.NDArray[np.float64]
TOL = 1e-12
S45 = np.sqrt(0.5)


def _axes(rng: np.random.Generator, n: int) -> FloatArray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _mrps(seed: int = 20261214, n: int = 10_000) -> FloatArray:
    """10,000 MRPs: uniform attitudes, near identity, near 180° and near 360° (shadow side)."""
    rng = np.random.default_rng(seed)
    n_small, n_360, n_180 = n // 8, n // 8, n // 10
    n_uniform = n - n_small - n_360 - n_180
    q = rng.normal(size=(n_uniform, 4))
    uniform = Rotation.from_quat(q).as_mrp()
    # near identity: angles 1e-9 .. 1e-3 rad
    small = _axes(rng, n_small) * np.tan(10.0 ** rng.uniform(-9, -3, (n_small, 1)) / 4.0)
    # near 360°: angle 2π - δ expressed directly (|σ| = cot(δ/4), up to 4e9)
    delta = 10.0 ** rng.uniform(-9, -3, (n_360, 1))
    near_360 = _axes(rng, n_360) / np.tan(delta / 4.0)
    # near 180°: |σ| within 1e-6 .. 1e-3 of 1 on both sides of the shadow boundary
    d180 = 10.0 ** rng.uniform(-6, -3, (n_180, 1)) * rng.choice([-1.0, 1.0], (n_180, 1))
    near_180 = _axes(rng, n_180) * np.tan((np.pi + d180) / 4.0)
    return np.concatenate((uniform, small, near_360, near_180))


SIGMA = _mrps()


def _canonical_ref(sigma: FloatArray) -> FloatArray:
    return np.asarray(Rotation.from_mrp(sigma).as_mrp(), dtype=np.float64)


def test_sample_covers_the_hard_regions() -> None:
    norms = np.linalg.norm(SIGMA, axis=1)
    assert SIGMA.shape == (10_000, 3)
    assert np.sum(norms < 1e-3 / 4) >= 1000
    assert np.max(norms) > 1e8
    assert np.sum(np.abs(norms - 1.0) < 1e-3) >= 900


def test_mrp_to_dcm_matches_scipy_transpose() -> None:
    a = att.mrp_to_dcm(SIGMA)
    ref = np.swapaxes(Rotation.from_mrp(SIGMA).as_matrix(), -1, -2)
    assert a.shape == (10_000, 3, 3)
    np.testing.assert_allclose(a, ref, rtol=0, atol=TOL)


def test_mrp_to_dcm_is_proper_orthogonal() -> None:
    a = att.mrp_to_dcm(SIGMA)
    np.testing.assert_allclose(
        a @ np.swapaxes(a, -1, -2), np.broadcast_to(np.eye(3), a.shape), rtol=0, atol=TOL
    )
    np.testing.assert_allclose(np.linalg.det(a), 1.0, rtol=0, atol=TOL)


def test_mrp_to_quat_matches_scipy() -> None:
    q = att.mrp_to_quat(SIGMA)
    ref = Rotation.from_mrp(SIGMA).as_quat(canonical=True)
    assert np.all(q[:, 3] >= 0.0)
    np.testing.assert_allclose(q, ref, rtol=0, atol=TOL)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, rtol=0, atol=TOL)


def test_dcm_to_mrp_matches_scipy_and_is_canonical() -> None:
    a = att.mrp_to_dcm(SIGMA)
    s = att.dcm_to_mrp(a)
    ref = Rotation.from_matrix(np.swapaxes(a, -1, -2)).as_mrp()
    np.testing.assert_allclose(s, ref, rtol=0, atol=TOL)
    np.testing.assert_allclose(s, _canonical_ref(SIGMA), rtol=0, atol=TOL)
    assert np.all(np.linalg.norm(s, axis=1) <= 1.0 + 1e-15)


def test_dcm_to_quat_matches_scipy() -> None:
    a = att.mrp_to_dcm(SIGMA)
    q = att.dcm_to_quat(a)
    ref = Rotation.from_matrix(np.swapaxes(a, -1, -2)).as_quat(canonical=True)
    np.testing.assert_allclose(q, ref, rtol=0, atol=TOL)


def test_dcm_to_quat_exact_half_turns_use_shepperd_pivot() -> None:
    # 180° about x, y, z and about (1,1,0)/√2: trace = -1, the scalar pivot would be 0
    a = np.array(
        [
            np.diag([1.0, -1.0, -1.0]),
            np.diag([-1.0, 1.0, -1.0]),
            np.diag([-1.0, -1.0, 1.0]),
            [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]],
        ]
    )
    q = att.dcm_to_quat(a)
    expected = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [S45, S45, 0, 0]])
    np.testing.assert_allclose(np.abs(q), expected, rtol=0, atol=TOL)
    np.testing.assert_allclose(att.quat_to_dcm(q), a, rtol=0, atol=TOL)


def test_quat_to_mrp_and_quat_to_dcm_match_scipy() -> None:
    rng = np.random.default_rng(7)
    q = rng.normal(size=(10_000, 4)) * rng.uniform(0.5, 2.0, (10_000, 1))  # not unit, any sign
    rot = Rotation.from_quat(q)
    np.testing.assert_allclose(att.quat_to_mrp(q), rot.as_mrp(), rtol=0, atol=TOL)
    np.testing.assert_allclose(
        att.quat_to_dcm(q), np.swapaxes(rot.as_matrix(), -1, -2), rtol=0, atol=TOL
    )
    np.testing.assert_allclose(
        att.quat_to_mrp(att.mrp_to_quat(SIGMA)), _canonical_ref(SIGMA), rtol=0, atol=TOL
    )


def test_rotvec_conversions_match_scipy() -> None:
    rv = att.mrp_to_rotvec(SIGMA)
    np.testing.assert_allclose(rv, Rotation.from_mrp(SIGMA).as_rotvec(), rtol=0, atol=TOL)
    assert np.all(np.linalg.norm(rv, axis=1) <= np.pi + 1e-12)
    np.testing.assert_allclose(att.rotvec_to_mrp(rv), _canonical_ref(SIGMA), rtol=0, atol=TOL)


def test_rotvec_to_mrp_wraps_large_angles() -> None:
    rng = np.random.default_rng(11)
    axes = _axes(rng, 2000)
    angles = np.concatenate(
        (
            2.0 * np.pi - 10.0 ** rng.uniform(-9, -3, 500),  # just under a full turn
            2.0 * np.pi + 10.0 ** rng.uniform(-9, -3, 500),  # just over
            rng.uniform(0.0, 6.0 * np.pi, 1000),  # several turns
        )
    )[:, None]
    rv = axes * angles
    s = att.rotvec_to_mrp(rv)
    np.testing.assert_allclose(s, Rotation.from_rotvec(rv).as_mrp(), rtol=0, atol=TOL)
    assert np.all(np.linalg.norm(s, axis=1) <= 1.0)
    np.testing.assert_array_equal(att.rotvec_to_mrp(np.zeros(3)), np.zeros(3))
    np.testing.assert_allclose(
        att.rotvec_to_mrp([0.0, 0.0, 2.0 * np.pi]), np.zeros(3), rtol=0, atol=TOL
    )


def test_sensor_yawed_90_degrees_about_target_z() -> None:
    # Sensor axes in target coordinates: x_s = +y_t, y_s = -x_t, z_s = +z_t.
    # Rows of A are the sensor axes written in the target frame (b = A r).
    a_hand = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    sigma = np.array([0.0, 0.0, np.tan(np.pi / 8.0)])
    np.testing.assert_allclose(att.mrp_to_dcm(sigma), a_hand, rtol=0, atol=TOL)
    # a beacon straight ahead of the sensor lies along +y of the target frame
    np.testing.assert_allclose(
        att.mrp_to_dcm(sigma) @ [0.0, 1.0, 0.0], [1.0, 0.0, 0.0], rtol=0, atol=TOL
    )
    # the published ROS orientation (sensor in target) is +90° yaw
    np.testing.assert_allclose(att.mrp_to_quat(sigma), [0.0, 0.0, S45, S45], rtol=0, atol=TOL)
    np.testing.assert_allclose(att.dcm_to_quat(a_hand), [0.0, 0.0, S45, S45], rtol=0, atol=TOL)
    np.testing.assert_allclose(att.dcm_to_mrp(a_hand), sigma, rtol=0, atol=TOL)
    np.testing.assert_allclose(att.mrp_to_rotvec(sigma), [0.0, 0.0, np.pi / 2.0], rtol=0, atol=TOL)


def test_sensor_rolled_90_degrees_about_target_x() -> None:
    # x_s = x_t, y_s = +z_t, z_s = -y_t
    a_hand = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    q = att.dcm_to_quat(a_hand)
    np.testing.assert_allclose(q, [S45, 0.0, 0.0, S45], rtol=0, atol=TOL)
    np.testing.assert_allclose(att.quat_to_dcm(q), a_hand, rtol=0, atol=TOL)
    np.testing.assert_allclose(
        att.quat_to_mrp(q), [np.tan(np.pi / 8.0), 0.0, 0.0], rtol=0, atol=TOL
    )


def test_eq_4_14_hand_values() -> None:
    np.testing.assert_array_equal(att.mrp_to_dcm(np.zeros(3)), np.eye(3))
    # |σ| = 1 is a half turn: about x, A = diag(1, -1, -1)
    np.testing.assert_allclose(
        att.mrp_to_dcm([1.0, 0.0, 0.0]), np.diag([1.0, -1.0, -1.0]), rtol=0, atol=TOL
    )
    np.testing.assert_array_equal(att.mrp_B(np.zeros(3)), np.eye(3))
    # B((0,0,1)) = 0·I + 2[e3×] + 2 e3 e3ᵀ
    np.testing.assert_allclose(
        att.mrp_B([0.0, 0.0, 1.0]),
        [[0.0, -2.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, 2.0]],
        rtol=0,
        atol=TOL,
    )


def test_skew_is_the_cross_product() -> None:
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(2, 100, 3))
    k = att.skew(a)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", k, b), np.cross(a, b), rtol=0, atol=TOL)
    np.testing.assert_array_equal(k, -np.swapaxes(k, -1, -2))
    np.testing.assert_array_equal(
        att.skew([1.0, 2.0, 3.0]), [[0.0, -3.0, 2.0], [3.0, 0.0, -1.0], [-2.0, 1.0, 0.0]]
    )


def test_shadow_set_same_dcm_and_involution() -> None:
    nonzero = SIGMA[np.linalg.norm(SIGMA, axis=1) > 1e-6]
    sh = att.mrp_shadow(nonzero)
    np.testing.assert_allclose(att.mrp_to_dcm(sh), att.mrp_to_dcm(nonzero), rtol=0, atol=TOL)
    np.testing.assert_allclose(att.mrp_shadow(sh), nonzero, rtol=1e-12, atol=0)
    np.testing.assert_allclose(
        np.linalg.norm(sh, axis=1) * np.linalg.norm(nonzero, axis=1), 1.0, rtol=1e-12
    )


def test_mrp_canonical_switches_only_outside_unit_ball() -> None:
    c = att.mrp_canonical(SIGMA)
    inside = np.linalg.norm(SIGMA, axis=1) <= 1.0
    np.testing.assert_array_equal(c[inside], SIGMA[inside])
    np.testing.assert_allclose(c[~inside], att.mrp_shadow(SIGMA[~inside]), rtol=0, atol=0)
    assert np.all(np.linalg.norm(c, axis=1) <= 1.0)
    np.testing.assert_array_equal(att.mrp_canonical([1.0, 0.0, 0.0]), [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(att.mrp_canonical([2.0, 0.0, 0.0]), [-0.5, 0.0, 0.0])


def test_mrp_inverse_transposes() -> None:
    a = att.mrp_to_dcm(SIGMA)
    np.testing.assert_allclose(
        att.mrp_to_dcm(att.mrp_inverse(SIGMA)), np.swapaxes(a, -1, -2), rtol=0, atol=TOL
    )


def test_compose_matches_dcm_product() -> None:
    rng = np.random.default_rng(5)
    sigma_b = SIGMA[rng.permutation(SIGMA.shape[0])]
    out = att.mrp_compose(sigma_b, SIGMA)
    expected = att.mrp_to_dcm(sigma_b) @ att.mrp_to_dcm(SIGMA)
    np.testing.assert_allclose(att.mrp_to_dcm(out), expected, rtol=0, atol=1e-11)
    assert np.all(np.linalg.norm(out, axis=1) <= 1.0)
    ref = (Rotation.from_mrp(SIGMA) * Rotation.from_mrp(sigma_b)).as_mrp()  # (R_b^T R_a^T)^T
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-11)


def test_compose_near_full_turn_denominator() -> None:
    # σ_a = σ_b = e_x: two half turns, eq. 4.24's denominator is exactly 0
    np.testing.assert_allclose(
        att.mrp_compose([1.0, 0.0, 0.0], [1.0, 0.0, 0.0]), np.zeros(3), rtol=0, atol=TOL
    )
    rng = np.random.default_rng(9)
    axes = _axes(rng, 1000)
    eps = 10.0 ** rng.uniform(-9, -3, (1000, 1))
    a = axes * (1.0 - eps)
    b = axes * (1.0 + eps) ** -1
    out = att.mrp_compose(b, a)
    np.testing.assert_allclose(
        att.mrp_to_dcm(out), att.mrp_to_dcm(b) @ att.mrp_to_dcm(a), rtol=0, atol=TOL
    )
    np.testing.assert_allclose(
        att.mrp_compose(att.mrp_inverse(SIGMA), SIGMA), 0.0, rtol=0, atol=1e-12
    )


def test_compose_broadcasts_and_identity() -> None:
    sigma = SIGMA[:12].reshape(3, 4, 3)
    out = att.mrp_compose(np.zeros(3), sigma)
    assert out.shape == (3, 4, 3)
    np.testing.assert_allclose(out, att.mrp_canonical(sigma), rtol=0, atol=TOL)
    np.testing.assert_allclose(
        att.mrp_compose(sigma, np.zeros(3)), att.mrp_canonical(sigma), rtol=0, atol=TOL
    )


def test_kinematics_B_matches_finite_differences() -> None:
    # σ̇ = ¼ B ω must reproduce Ȧ = −[ω×] A (ω in the sensor frame).
    rng = np.random.default_rng(13)
    sigma = Rotation.from_quat(rng.normal(size=(500, 4))).as_mrp()
    omega = rng.normal(size=(500, 3))
    sigma_dot = 0.25 * np.einsum("nij,nj->ni", att.mrp_B(sigma), omega)
    h = 1e-6
    a_dot = (att.mrp_to_dcm(sigma + h * sigma_dot) - att.mrp_to_dcm(sigma - h * sigma_dot)) / (
        2 * h
    )
    expected = -att.skew(omega) @ att.mrp_to_dcm(sigma)
    np.testing.assert_allclose(a_dot, expected, rtol=0, atol=1e-8)


def test_B_transpose_B_is_scaled_identity() -> None:
    b = att.mrp_B(SIGMA[:2000])
    s2 = np.sum(SIGMA[:2000] ** 2, axis=1)
    expected = (1.0 + s2)[:, None, None] ** 2 * np.eye(3)
    np.testing.assert_allclose(np.swapaxes(b, -1, -2) @ b, expected, rtol=1e-12, atol=1e-12)


def _numerical_ros_jacobian(sigma: FloatArray, h: float = 1e-6) -> FloatArray:
    """∂dθ/∂δσ by central differences, dθ = rotvec(R_true R_estᵀ), R = Aᵀ (scipy independent)."""
    a_est = att.mrp_to_dcm(sigma)
    cols = []
    for j in range(3):
        step = np.zeros(3)
        step[j] = h
        plus = Rotation.from_matrix(att.mrp_to_dcm(sigma + step).T @ a_est).as_rotvec()
        minus = Rotation.from_matrix(att.mrp_to_dcm(sigma - step).T @ a_est).as_rotvec()
        cols.append((plus - minus) / (2 * h))
    return np.stack(cols, axis=1)


def test_ros_orientation_jacobian_matches_numerical() -> None:
    rng = np.random.default_rng(17)
    sigmas = np.concatenate(
        (
            Rotation.from_quat(rng.normal(size=(40, 4))).as_mrp(),
            [[0.0, 0.0, 0.0], [0.0, 0.0, 0.9], [1.5, -0.3, 0.2]],
        )
    )
    j = att.ros_orientation_jacobian(sigmas)
    for k, sigma in enumerate(sigmas):
        np.testing.assert_allclose(j[k], _numerical_ros_jacobian(sigma), rtol=0, atol=1e-8)
    np.testing.assert_allclose(
        att.ros_orientation_jacobian(np.zeros(3)), 4.0 * np.eye(3), rtol=0, atol=TOL
    )


def test_mrp_cov_to_ros_orientation_cov() -> None:
    rng = np.random.default_rng(19)
    sigma = Rotation.from_quat(rng.normal(size=4)).as_mrp()
    m = rng.normal(size=(3, 3))
    p = m @ m.T * 1e-4
    j_num = _numerical_ros_jacobian(sigma)
    out = att.mrp_cov_to_ros_orientation_cov(sigma, p)
    np.testing.assert_allclose(out, j_num @ p @ j_num.T, rtol=1e-7, atol=1e-14)
    np.testing.assert_array_equal(out, out.T)
    assert np.all(np.linalg.eigvalsh(out) > 0.0)
    # at identity with P = s² I, the rotation-vector covariance is 16 s² I (θ ≈ 4σ, eq. 4.13)
    np.testing.assert_allclose(
        att.mrp_cov_to_ros_orientation_cov(np.zeros(3), 1e-6 * np.eye(3)),
        16e-6 * np.eye(3),
        rtol=1e-14,
        atol=0,
    )
    batch = att.mrp_cov_to_ros_orientation_cov(np.stack([sigma, sigma]), p)
    assert batch.shape == (2, 3, 3)
    np.testing.assert_allclose(batch[1], out, rtol=1e-14, atol=0)


def test_attitude_error_angle() -> None:
    rng = np.random.default_rng(23)
    n = 3000
    r_est = Rotation.from_quat(rng.normal(size=(n, 4)))
    angles = np.concatenate(
        (10.0 ** rng.uniform(-9, -3, n // 3), rng.uniform(0.0, np.pi - 1e-3, n - n // 3))
    )
    err = _axes(rng, n) * angles[:, None]
    r_true = Rotation.from_rotvec(err) * r_est  # R_true = exp([e×]) R_est
    got = att.attitude_error_angle(r_est.as_mrp(), r_true.as_mrp())
    assert got.shape == (n,)
    np.testing.assert_allclose(got, angles, rtol=0, atol=TOL)
    # independent of the MRP set used for either attitude
    shadow_true = att.mrp_shadow(r_true.as_mrp())
    np.testing.assert_allclose(
        att.attitude_error_angle(r_est.as_mrp(), shadow_true), angles, rtol=0, atol=TOL
    )
    assert float(att.attitude_error_angle(np.zeros(3), np.zeros(3))) == 0.0
    np.testing.assert_allclose(
        att.attitude_error_angle(np.zeros(3), [1.0, 0.0, 0.0]), np.pi, rtol=0, atol=TOL
    )


def test_leading_axes_are_preserved() -> None:
    sigma = SIGMA[:60].reshape(3, 4, 5, 3)
    a = att.mrp_to_dcm(sigma)
    assert a.shape == (3, 4, 5, 3, 3)
    np.testing.assert_array_equal(a.reshape(60, 3, 3), att.mrp_to_dcm(SIGMA[:60]))
    assert att.dcm_to_quat(a).shape == (3, 4, 5, 4)
    assert att.dcm_to_mrp(a).shape == (3, 4, 5, 3)
    assert att.mrp_to_quat(sigma).shape == (3, 4, 5, 4)
    assert att.mrp_B(sigma).shape == (3, 4, 5, 3, 3)
    assert att.mrp_to_rotvec(sigma).shape == (3, 4, 5, 3)
    assert att.attitude_error_angle(sigma, sigma).shape == (3, 4, 5)
    np.testing.assert_allclose(att.dcm_to_mrp(a), att.mrp_canonical(sigma), rtol=0, atol=TOL)


@pytest.mark.parametrize(
    ("func", "value", "match"),
    [
        (att.mrp_to_dcm, np.zeros(4), r"sigma must have shape \(\.\.\., 3\), got shape \(4,\)"),
        (att.mrp_to_quat, np.zeros((2, 2)), r"got shape \(2, 2\)"),
        (att.mrp_B, 1.0, r"got shape \(\)"),
        (att.skew, np.zeros((3, 2)), r"v must have shape .*\(3, 2\)"),
        (att.quat_to_mrp, np.zeros(3), r"q must have shape \(\.\.\., 4\), got shape \(3,\)"),
        (att.quat_to_dcm, np.zeros((5, 3)), r"got shape \(5, 3\)"),
        (att.dcm_to_quat, np.zeros(3), r"A must have shape \(\.\.\., 3, 3\), got shape \(3,\)"),
        (att.dcm_to_mrp, np.zeros((2, 3, 4)), r"got shape \(2, 3, 4\)"),
        (att.mrp_to_rotvec, [np.nan, 0.0, 0.0], "NaN or inf"),
        (att.rotvec_to_mrp, [np.inf, 0.0, 0.0], "NaN or inf"),
        (att.mrp_canonical, "abc", "not a numeric array"),
        (att.mrp_shadow, [[0.1, 0.0, 0.0], [0.0, 0.0, 0.0]], "zero MRP"),
        (att.quat_to_mrp, [0.0, 0.0, 0.0, 0.0], "zero norm"),
        (att.dcm_to_quat, 2.0 * np.eye(3), "not orthogonal"),
        (att.dcm_to_mrp, np.diag([1.0, 1.0, -1.0]), "reflection"),
    ],
)
def test_invalid_inputs_raise(func: object, value: object, match: str) -> None:
    with pytest.raises(AttitudeError, match=match):
        func(value)  # type: ignore[operator]


def test_invalid_pairs_raise() -> None:
    with pytest.raises(AttitudeError, match=r"sigma_b shape \(2, 3\) and sigma_a shape \(5, 3\)"):
        att.mrp_compose(np.zeros((2, 3)), np.zeros((5, 3)))
    with pytest.raises(AttitudeError, match=r"P_sigma must have shape .*got shape \(3,\)"):
        att.mrp_cov_to_ros_orientation_cov(np.zeros(3), np.zeros(3))
    with pytest.raises(AttitudeError, match=r"P_sigma shape \(5, 3, 3\) do not broadcast"):
        att.mrp_cov_to_ros_orientation_cov(np.zeros((2, 3)), np.zeros((5, 3, 3)))
    with pytest.raises(AttitudeError, match=r"sigma_est must have shape .*got shape \(4,\)"):
        att.attitude_error_angle(np.zeros(4), np.zeros(3))
    # AttitudeError is also a ValueError, so generic callers can catch it as one
    with pytest.raises(ValueError, match=r"got shape \(2,\)"):
        att.mrp_to_dcm([0.0, 0.0])
