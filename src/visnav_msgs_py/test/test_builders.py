"""Tests of visnav_msgs_py.builders: field values, covariance mapping, CDR round trips."""

from __future__ import annotations

import struct
from fractions import Fraction
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
import visnav_msgs_py.builders as bld
from scipy.spatial.transform import Rotation
from visnav_msgs_py.attitude import mrp_B, mrp_to_dcm
from visnav_msgs_py.cdr import deserialize, serialize
from visnav_msgs_py.errors import MessageBuildError

from visnav_msgs_py import types

FloatArray = npt.NDArray[np.float64]
S45 = np.sqrt(0.5)
YAW90 = np.array([0.0, 0.0, np.tan(np.pi / 8.0)])  # sensor yawed +90° about target z
TARGET = "visnav_target"
SENSOR = "visnav_sensor"
BEACONS = np.array(
    [
        [2, 1, 1],
        [2, -1, 1],
        [2, -1, -1],
        [2, 1, -1],
        [3, 0.5, 0],
        [3, -0.5, 0],
        [3, 0, 0.6],
        [3, 0, -0.6],
    ],
    dtype=np.float64,
)


def _round_trip(msg: Any, msgtype: str) -> Any:
    """Serialize, deserialize and serialize again; the bytes must be identical."""
    data = serialize(msg, msgtype)
    back = deserialize(data, msgtype)
    assert serialize(back, msgtype) == data
    return back


def _spd(rng: np.random.Generator, n: int, scale: float) -> FloatArray:
    m = rng.normal(size=(n, n))
    return np.asarray(m @ m.T * scale + np.eye(n) * scale * 1e-3, dtype=np.float64)


def _numerical_state_map(sigma: FloatArray, size: int, h: float = 1e-6) -> FloatArray:
    """∂[p, dθ, v, ω]/∂[p, σ, v, ω] by central differences; dθ = rotvec(R_true R_estᵀ), R = Aᵀ."""
    a_est = mrp_to_dcm(sigma)

    def f(dx: FloatArray) -> FloatArray:
        out = dx.copy()
        r = mrp_to_dcm(sigma + dx[3:6]).T @ a_est
        out[3:6] = Rotation.from_matrix(r).as_rotvec()
        return out

    cols = []
    for j in range(size):
        step = np.zeros(size)
        step[j] = h
        cols.append((f(step) - f(-step)) / (2 * h))
    return np.stack(cols, axis=1)


# --------------------------------------------------------------------------- stamps


@pytest.mark.parametrize(
    ("stamp", "sec", "nanosec"),
    [
        (0.0, 0, 0),
        (1.5, 1, 500_000_000),
        (0.1, 0, 100_000_000),  # binary 0.1000000000000000055...
        (12.000000001, 12, 1),
        (1.9999999996, 2, 0),  # rounds up into the next second
        (1_700_000_000.25, 1_700_000_000, 250_000_000),
        (2**31 - 1 + 0.5, 2**31 - 1, 500_000_000),
    ],
)
def test_stamp_to_ns_hand_values(stamp: float, sec: int, nanosec: int) -> None:
    t = bld.ns_to_time(bld.stamp_to_ns(stamp))
    assert (t.sec, t.nanosec) == (sec, nanosec)
    assert t.__msgtype__ == "builtin_interfaces/msg/Time"


def test_stamp_rounding_is_exact_and_round_trips() -> None:
    rng = np.random.default_rng(29)
    stamps = np.concatenate((rng.uniform(0, 100, 3000), rng.uniform(2.0**23, 2.0e9, 3000)))
    for s in stamps:
        s = float(s)
        t_ns = bld.stamp_to_ns(s)
        assert abs(Fraction(s) * 10**9 - t_ns) <= Fraction(1, 2)
        back = bld.time_to_stamp(bld.ns_to_time(t_ns))
        if s >= 2.0**23:
            assert back == s  # float spacing > 1 ns: exact
        else:
            assert abs(back - s) <= 0.5e-9 + 1e-15
    assert bld.time_to_ns(bld.ns_to_time(1_700_000_000_123_456_789)) == 1_700_000_000_123_456_789
    t = bld.ns_to_time(1_700_000_000_123_456_789)
    assert (t.sec, t.nanosec) == (1_700_000_000, 123_456_789)
    assert bld.time_to_stamp(bld.ns_to_time(1_000_000_001)) == 1.000000001


@pytest.mark.parametrize(
    ("stamp", "match"),
    [
        (-1e-9, "non-negative, got -1e-09"),
        (float("nan"), "non-negative, got nan"),
        (float("inf"), "got inf"),
        (2.0**31, "does not fit builtin_interfaces/Time, got 2147483648.0"),
        (True, "real number of seconds, got True"),
        ("1.0", "real number of seconds, got '1.0'"),
    ],
)
def test_bad_float_stamps_raise(stamp: Any, match: str) -> None:
    with pytest.raises(MessageBuildError, match=match):
        bld.stamp_to_ns(stamp)


@pytest.mark.parametrize(
    ("stamp", "match"),
    [
        (1.5, r"integer of nanoseconds \(sec \* 10\*\*9 \+ nanosec\), got 1\.5"),
        (1_700_000_000.0, "integer of nanoseconds"),
        (np.float64(3.0), "integer of nanoseconds"),
        (True, "integer of nanoseconds.*got True"),
        (np.bool_(False), "integer of nanoseconds"),
        ("1", "integer of nanoseconds.*got '1'"),
        (None, "integer of nanoseconds.*got None"),
        (-1, r"within 0\.\.2147483647999999999 ns .*got -1"),
        (2**31 * 10**9, "within 0..2147483647999999999 ns"),
    ],
)
def test_builders_take_integer_nanoseconds_only(stamp: Any, match: str) -> None:
    with pytest.raises(MessageBuildError, match=match):
        bld.check_stamp(stamp)
    with pytest.raises(MessageBuildError, match=match):
        bld.header(stamp, TARGET)
    with pytest.raises(MessageBuildError, match=match):
        bld.pose_stamped_cdr(stamp, TARGET, np.zeros(3), np.zeros(3))
    with pytest.raises(MessageBuildError, match=match):
        bld.diagnostic_array_cdr(stamp, [])
    with pytest.raises(MessageBuildError, match=match):
        bld.clock(stamp)


def test_integer_stamps_are_exact() -> None:
    t_ns = 1_799_999_999_999_999_999  # no float has this value
    assert bld.check_stamp(np.int64(t_ns)) == t_ns
    assert bld.check_stamp(np.uint64(t_ns)).__class__ is int
    h = bld.header(np.int64(t_ns), TARGET)
    assert (h.stamp.sec, h.stamp.nanosec) == (1_799_999_999, 999_999_999)
    raw = bld.pose_stamped_cdr(t_ns, TARGET, np.zeros(3), np.zeros(3))
    assert raw == serialize(bld.pose_stamped(t_ns, TARGET, np.zeros(3), np.zeros(3)),
                            types.POSE_STAMPED)
    assert struct.unpack_from("<iI", raw, 4) == (1_799_999_999, 999_999_999)


def test_bad_times_raise() -> None:
    with pytest.raises(MessageBuildError, match="t_ns must be within"):
        bld.ns_to_time(-1)
    with pytest.raises(MessageBuildError, match=r"integer number of nanoseconds, got 1\.5"):
        bld.ns_to_time(1.5)  # type: ignore[arg-type]
    time_cls = types.msg_class("builtin_interfaces/msg/Time")
    with pytest.raises(MessageBuildError, match="nanosec=1000000000"):
        bld.time_to_stamp(time_cls(sec=0, nanosec=1_000_000_000))
    with pytest.raises(MessageBuildError, match="not a builtin_interfaces/Time"):
        bld.time_to_ns(object())


def test_header_and_frame_checks() -> None:
    h = bld.header(3_250_000_000, TARGET)
    assert (h.stamp.sec, h.stamp.nanosec, h.frame_id) == (3, 250_000_000, TARGET)
    with pytest.raises(MessageBuildError, match="frame_id must be a non-empty string, got ''"):
        bld.header(0, "")
    with pytest.raises(MessageBuildError, match="got 5"):
        bld.header(0, 5)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- poses


def test_pose_stamped_fields_and_quaternion_convention() -> None:
    msg = bld.pose_stamped(10_500_000_000, TARGET, [1.0, -2.0, 3.5], YAW90)
    assert msg.__msgtype__ == types.POSE_STAMPED
    back = _round_trip(msg, types.POSE_STAMPED)
    for m in (msg, back):
        assert (m.header.stamp.sec, m.header.stamp.nanosec) == (10, 500_000_000)
        assert m.header.frame_id == TARGET
        p, q = m.pose.position, m.pose.orientation
        assert (p.x, p.y, p.z) == (1.0, -2.0, 3.5)
        np.testing.assert_allclose([q.x, q.y, q.z, q.w], [0.0, 0.0, S45, S45], rtol=0, atol=1e-15)


def test_pose_stamped_errors() -> None:
    with pytest.raises(
        MessageBuildError, match=r"position must have shape \(3,\), got shape \(2,\)"
    ):
        bld.pose_stamped(0, TARGET, [1.0, 2.0], YAW90)
    with pytest.raises(MessageBuildError, match=r"sigma must have shape \(3,\), got shape \(4,\)"):
        bld.pose_stamped(0, TARGET, [1.0, 2.0, 3.0], [0.0, 0.0, 0.0, 1.0])
    with pytest.raises(MessageBuildError, match="position contains NaN or inf"):
        bld.pose_stamped(0, TARGET, [np.nan, 2.0, 3.0], YAW90)
    with pytest.raises(MessageBuildError, match="sigma contains NaN or inf"):
        bld.pose_stamped(0, TARGET, [1.0, 2.0, 3.0], [0.0, np.inf, 0.0])


def test_pose_with_covariance_hand_values_at_identity() -> None:
    p6 = np.diag([1.0, 2.0, 3.0, 1e-6, 2e-6, 3e-6])
    msg = bld.pose_with_covariance(1_000_000_000, TARGET, [0.0, 0.0, 0.0], np.zeros(3), p6)
    cov = np.asarray(msg.pose.covariance).reshape(6, 6)
    # θ ≈ 4σ at identity (eq. 4.13): rotation variances are 16 × the MRP variances
    np.testing.assert_allclose(cov, np.diag([1.0, 2.0, 3.0, 16e-6, 32e-6, 48e-6]), rtol=1e-15)
    assert msg.pose.pose.orientation.w == 1.0


def test_pose_with_covariance_yaw90_rotates_into_target_axes() -> None:
    # A rotation error of variance v about the sensor x axis (φ, sensor frame) is the
    # MRP error δσ = ¼ B(σ) φ (eq. 4.15). At +90° yaw the sensor x axis is target +y, so
    # the published covariance is v about target y only.
    v = 4e-6
    b = mrp_B(YAW90)
    p6 = np.zeros((6, 6))
    p6[:3, :3] = 1e-2 * np.eye(3)
    p6[3:, 3:] = (0.25 * b) @ np.diag([v, 0.0, 0.0]) @ (0.25 * b).T
    cov = np.asarray(
        bld.pose_with_covariance(0, TARGET, np.zeros(3), YAW90, p6).pose.covariance
    ).reshape(6, 6)
    expected = np.diag([1e-2, 1e-2, 1e-2, 1e-12, v, 1e-12])  # zero variances floored
    np.testing.assert_allclose(cov, expected, rtol=1e-12, atol=1e-18)


def test_pose_with_covariance_matches_numerical_jacobian() -> None:
    rng = np.random.default_rng(31)
    for _ in range(20):
        sigma = Rotation.from_quat(rng.normal(size=4)).as_mrp()
        p6 = _spd(rng, 6, 1e-4)
        msg = bld.pose_with_covariance(5_000_000_000, TARGET, rng.normal(size=3), sigma, p6)
        cov = np.asarray(msg.pose.covariance).reshape(6, 6)
        t = _numerical_state_map(sigma, 6)
        np.testing.assert_allclose(cov, t @ p6 @ t.T, rtol=1e-7, atol=1e-14)
        np.testing.assert_array_equal(cov, cov.T)
        assert np.all(np.linalg.eigvalsh(cov) > 0.0)
        back = _round_trip(msg, types.POSE_COV_STAMPED)
        np.testing.assert_array_equal(np.asarray(back.pose.covariance), cov.reshape(36))
        q = back.pose.pose.orientation
        np.testing.assert_allclose(
            [q.x, q.y, q.z, q.w], Rotation.from_mrp(sigma).as_quat(canonical=True), atol=1e-14
        )


def test_zero_covariance_is_floored() -> None:
    msg = bld.pose_with_covariance(0, TARGET, np.zeros(3), YAW90, np.zeros((6, 6)))
    cov = np.asarray(msg.pose.covariance).reshape(6, 6)
    np.testing.assert_array_equal(cov, bld.COVARIANCE_FLOOR * np.eye(6))
    assert bld.COVARIANCE_FLOOR == 1e-12
    # a variance above the floor is kept exactly, one below it is raised to it
    p6 = np.diag([1.0, 0.0, 1e-15, 0.0, 0.0, 0.0])
    cov = np.asarray(
        bld.pose_with_covariance(0, TARGET, np.zeros(3), np.zeros(3), p6).pose.covariance
    ).reshape(6, 6)
    np.testing.assert_array_equal(np.diag(cov), [1.0, 1e-12, 1e-12, 1e-12, 1e-12, 1e-12])


@pytest.mark.parametrize(
    ("p6", "match"),
    [
        (np.zeros((5, 5)), r"P6 must be \(6, 6\) or \(12, 12\), got shape \(5, 5\)"),
        (np.zeros((6, 5)), r"P6 must be \(6, 6\) or \(12, 12\), got shape \(6, 5\)"),
        (np.full((6, 6), np.nan), "P6 contains NaN or inf"),
        (-np.eye(6), "P6 has a negative variance"),
        (3.0, r"P6 must be \(6, 6\) or \(12, 12\), got shape \(\)"),
    ],
)
def test_pose_with_covariance_errors(p6: Any, match: str) -> None:
    with pytest.raises(MessageBuildError, match=match):
        bld.pose_with_covariance(0, TARGET, np.zeros(3), np.zeros(3), p6)


# --------------------------------------------------------------------------- twist, odometry


def test_twist_fields_and_errors() -> None:
    msg = bld.twist([0.5, -0.25, 0.125], [0.01, 0.02, -0.03])
    back = _round_trip(msg, types.TWIST)
    for m in (msg, back):
        assert (m.linear.x, m.linear.y, m.linear.z) == (0.5, -0.25, 0.125)
        assert (m.angular.x, m.angular.y, m.angular.z) == (0.01, 0.02, -0.03)
    with pytest.raises(
        MessageBuildError, match=r"omega must have shape \(3,\), got shape \(3, 1\)"
    ):
        bld.twist(np.zeros(3), np.zeros((3, 1)))
    with pytest.raises(MessageBuildError, match="velocity contains NaN or inf"):
        bld.twist([np.inf, 0.0, 0.0], np.zeros(3))


def test_odometry_fields_blocks_and_round_trip() -> None:
    rng = np.random.default_rng(37)
    sigma = np.array([0.1, -0.2, 0.3])
    p12 = _spd(rng, 12, 1e-3)
    pos, vel, om = np.array([-50.0, 30.0, 30.0]), np.array([0.8, 0.0, -0.1]), np.zeros(3)
    msg = bld.odometry(60_000_000_000, TARGET, SENSOR, pos, sigma, vel, om, p12)
    back = _round_trip(msg, types.ODOMETRY)
    for m in (msg, back):
        assert (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id) == (60, 0, TARGET)
        assert m.child_frame_id == SENSOR
        p = m.pose.pose.position
        assert (p.x, p.y, p.z) == (-50.0, 30.0, 30.0)
        lin = m.twist.twist.linear
        assert (lin.x, lin.y, lin.z) == (0.8, 0.0, -0.1)
    pose_cov = np.asarray(back.pose.covariance).reshape(6, 6)
    twist_cov = np.asarray(back.twist.covariance).reshape(6, 6)
    t = _numerical_state_map(sigma, 12)
    full = t @ p12 @ t.T
    np.testing.assert_allclose(pose_cov, full[:6, :6], rtol=1e-7, atol=1e-14)
    np.testing.assert_allclose(twist_cov, 0.5 * (p12[6:, 6:] + p12[6:, 6:].T), rtol=1e-15)
    # same pose block as pose_with_covariance of the [p, σ] marginal
    pwc = bld.pose_with_covariance(60_000_000_000, TARGET, pos, sigma, p12[:6, :6])
    np.testing.assert_allclose(pose_cov.reshape(36), pwc.pose.covariance, rtol=1e-15, atol=0)


def test_state_cov_to_ros_maps_cross_terms_consistently() -> None:
    rng = np.random.default_rng(41)
    for _ in range(10):
        sigma = Rotation.from_quat(rng.normal(size=4)).as_mrp()
        p12 = _spd(rng, 12, 1e-3)
        t = _numerical_state_map(sigma, 12)
        got = bld.state_cov_to_ros(sigma, p12)
        np.testing.assert_allclose(got, t @ p12 @ t.T, rtol=1e-7, atol=1e-13)
        # cross terms: rows of dθ against v, ω are J P_σ,vω
        np.testing.assert_allclose(got[3:6, 6:], t[3:6, 3:6] @ p12[3:6, 6:], rtol=1e-7, atol=1e-13)
        np.testing.assert_array_equal(got[6:, 6:], 0.5 * (p12[6:, 6:] + p12[6:, 6:].T))
    with pytest.raises(
        MessageBuildError, match=r"P must be \(6, 6\) or \(12, 12\), got shape \(9, 9\)"
    ):
        bld.state_cov_to_ros(np.zeros(3), np.eye(9))
    with pytest.raises(MessageBuildError, match="P is not a numeric array"):
        bld.state_cov_to_ros(np.zeros(3), [[1.0, 2.0], [3.0]])
    with pytest.raises(MessageBuildError, match=r"sigma must have shape \(3,\), got shape \(2,\)"):
        bld.state_cov_to_ros(np.zeros(2), np.eye(6))


def test_odometry_errors_and_floor() -> None:
    with pytest.raises(
        MessageBuildError, match=r"P12 must have shape \(12, 12\), got shape \(6, 6\)"
    ):
        bld.odometry(
            0, TARGET, SENSOR, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.eye(6)
        )
    with pytest.raises(MessageBuildError, match="child_frame_id must be a non-empty string"):
        bld.odometry(
            0, TARGET, "", np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.eye(12)
        )
    msg = bld.odometry(
        0, TARGET, SENSOR, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros((12, 12))
    )
    np.testing.assert_array_equal(np.asarray(msg.twist.covariance).reshape(6, 6), 1e-12 * np.eye(6))
    np.testing.assert_array_equal(np.asarray(msg.pose.covariance).reshape(6, 6), 1e-12 * np.eye(6))


# --------------------------------------------------------------------------- imu


def test_imu_fields_and_round_trip() -> None:
    msg = bld.imu(
        10_000_000, SENSOR, [0.1, 0.2, -9.8], [0.001, -0.002, 0.003], 1e-6, [2e-8, 3e-10, 3e-10]
    )
    back = _round_trip(msg, types.IMU)
    for m in (msg, back):
        assert (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id) == (
            0,
            10_000_000,
            SENSOR,
        )
        a, g = m.linear_acceleration, m.angular_velocity
        assert (a.x, a.y, a.z) == (0.1, 0.2, -9.8)
        assert (g.x, g.y, g.z) == (0.001, -0.002, 0.003)
        np.testing.assert_array_equal(
            np.asarray(m.linear_acceleration_covariance), np.diag([1e-6] * 3).reshape(9)
        )
        np.testing.assert_array_equal(
            np.asarray(m.angular_velocity_covariance), np.diag([2e-8, 3e-10, 3e-10]).reshape(9)
        )
        oc = np.asarray(m.orientation_covariance)
        assert oc[0] == -1.0 and np.all(oc[1:] == 0.0)
        o = m.orientation
        assert (o.x, o.y, o.z, o.w) == (0.0, 0.0, 0.0, 1.0)


def test_imu_full_covariance_and_floor() -> None:
    full = np.array([[1e-6, 1e-7, 0.0], [1e-7, 2e-6, 0.0], [0.0, 0.0, 3e-6]])
    msg = bld.imu(1_000_000_000, SENSOR, np.zeros(3), np.zeros(3), full, 0.0)
    np.testing.assert_array_equal(np.asarray(msg.linear_acceleration_covariance), full.reshape(9))
    np.testing.assert_array_equal(
        np.asarray(msg.angular_velocity_covariance), (1e-12 * np.eye(3)).reshape(9)
    )


@pytest.mark.parametrize(
    ("accel_var", "gyro_var", "match"),
    [
        (-1.0, 1.0, "accel_var has a negative variance"),
        (1.0, [1.0, 2.0], r"gyro_var must be a scalar, \(3,\) or \(3, 3\), got shape \(2,\)"),
        (np.nan, 1.0, "accel_var contains NaN or inf"),
        (1.0, [[np.inf] * 3] * 3, "gyro_var contains NaN or inf"),
        ("x", 1.0, "accel_var is not a numeric array"),
    ],
)
def test_imu_errors(accel_var: Any, gyro_var: Any, match: str) -> None:
    with pytest.raises(MessageBuildError, match=match):
        bld.imu(0, SENSOR, np.zeros(3), np.zeros(3), accel_var, gyro_var)


# --------------------------------------------------------------------------- diagnostics


def test_diagnostic_array_fields_and_round_trip() -> None:
    statuses = [
        bld.DiagStatus(
            "visnav_estimator: glsdc",
            bld.DiagLevel.OK,
            "converged",
            "",
            {
                "beacons_seen": 8,
                "iterations": 3,
                "condition_number": 12.345678901234567,
                "converged": True,
                "mode": "glsdc",
            },
        ),
        bld.DiagStatus("visnav_driver: serial", 2, "link lost", "/dev/ttyUSB0"),
    ]
    msg = bld.diagnostic_array(4_500_000_000, statuses)
    back = _round_trip(msg, types.DIAGNOSTIC_ARRAY)
    for m in (msg, back):
        assert (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id) == (
            4,
            500_000_000,
            "",
        )
        assert [s.name for s in m.status] == ["visnav_estimator: glsdc", "visnav_driver: serial"]
        assert [s.level for s in m.status] == [0, 2]
        assert m.status[1].hardware_id == "/dev/ttyUSB0"
        assert m.status[1].message == "link lost"
        assert m.status[1].values == []
        kv = [(v.key, v.value) for v in m.status[0].values]
        assert kv == [
            ("beacons_seen", "8"),
            ("iterations", "3"),
            ("condition_number", "12.345678901234567"),
            ("converged", "True"),
            ("mode", "glsdc"),
        ]
    assert float(back.status[0].values[2].value) == 12.345678901234567
    assert bld.diagnostics is bld.diagnostic_array


@pytest.mark.parametrize(
    ("status", "match"),
    [
        (bld.DiagStatus("x", 4, "m"), "level of 'x' must be 0..3, got 4"),
        (bld.DiagStatus("", 0, "m"), "name must be a non-empty string: ''"),
        (bld.DiagStatus("x", 0, "m", "", {"nis": float("nan")}), "value 'nis' of 'x' is nan"),
        (
            bld.DiagStatus("x", 0, "m", "", {"k": [1, 2]}),
            r"must be str, int, float or bool: \[1, 2\]",
        ),
        (bld.DiagStatus("x", 0, "m", "", {3: 1}), "key of 'x' must be a non-empty str: 3"),  # type: ignore[dict-item]
        (bld.DiagStatus("x", 0, None), "message of 'x' is not a str: None"),  # type: ignore[arg-type]
        (("x", 0, "m"), r"expected a DiagStatus, got \('x', 0, 'm'\)"),
    ],
)
def test_diagnostic_errors(status: Any, match: str) -> None:
    with pytest.raises(MessageBuildError, match=match):
        bld.diagnostic_array(0, [status])


# --------------------------------------------------------------------------- clock, markers


def test_clock_fields_and_round_trip() -> None:
    msg = bld.clock(123_000_000_456)
    back = _round_trip(msg, types.CLOCK)
    assert (back.clock.sec, back.clock.nanosec) == (123, 456)
    with pytest.raises(MessageBuildError, match=r"within 0\.\."):
        bld.clock(-500_000_000)


def test_beacon_markers_fields_and_round_trip() -> None:
    ids = np.arange(1, 9, dtype=np.uint32)
    msg = bld.beacon_markers(2_000_000_000, TARGET, ids, BEACONS, diameter=0.2)
    back = _round_trip(msg, types.MARKER_ARRAY)
    marker = types.msg_class("visualization_msgs/msg/Marker")
    for m in (msg, back):
        assert len(m.markers) == 16
        spheres, labels = m.markers[:8], m.markers[8:]
        assert [k.id for k in spheres] == list(range(1, 9))
        assert [k.id for k in labels] == list(range(1, 9))
        assert {k.type for k in spheres} == {marker.SPHERE}
        assert {k.type for k in labels} == {marker.TEXT_VIEW_FACING}
        assert {k.ns for k in spheres} == {"visnav_beacons"}
        assert {k.ns for k in labels} == {"visnav_beacons/ids"}
        assert [k.text for k in labels] == [str(i) for i in range(1, 9)]
        assert {k.header.frame_id for k in m.markers} == {TARGET}
        assert {k.action for k in m.markers} == {marker.ADD}
        pos = np.array([[k.pose.position.x, k.pose.position.y, k.pose.position.z] for k in spheres])
        np.testing.assert_array_equal(pos, BEACONS)
        lab = np.array([[k.pose.position.x, k.pose.position.y, k.pose.position.z] for k in labels])
        np.testing.assert_allclose(lab, BEACONS + np.array([0.0, 0.0, 0.2]), rtol=0, atol=1e-15)
        assert (spheres[0].scale.x, spheres[0].scale.y, spheres[0].scale.z) == (0.2, 0.2, 0.2)
        assert labels[0].scale.z == 0.2
        assert (spheres[0].color.r, spheres[0].color.a) == (1.0, 1.0)
        assert spheres[0].pose.orientation.w == 1.0
    empty = bld.beacon_markers(0, TARGET, np.zeros(0, dtype=int), np.zeros((0, 3)))
    assert _round_trip(empty, types.MARKER_ARRAY).markers == []


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"beacon_ids": [1, 1]}, r"beacon_ids must be unique: \[1, 1\]"),
        ({"beacon_ids": [-1, 2]}, "beacon_ids must be within 0..2147483647"),
        ({"beacon_ids": [1.5, 2.0]}, "1-D integer array"),
        (
            {"positions": np.zeros((3, 3))},
            r"positions must have shape \(2, 3\), got shape \(3, 3\)",
        ),
        ({"positions": [[0.0, 0.0, np.nan], [1.0, 1.0, 1.0]]}, "positions contains NaN or inf"),
        ({"diameter": 0.0}, "diameter must be finite and > 0 m, got 0.0"),
        ({"color": (1.0, 2.0, 0.0, 1.0)}, "color components must be within 0..1"),
        ({"ns": ""}, "ns must be a non-empty string"),
    ],
)
def test_beacon_marker_errors(kwargs: dict[str, Any], match: str) -> None:
    args: dict[str, Any] = {"beacon_ids": [1, 2], "positions": np.ones((2, 3))}
    args.update(kwargs)
    with pytest.raises(MessageBuildError, match=match):
        bld.beacon_markers(0, TARGET, **args)
