"""The CDR fast paths of the output builders against the generic serializer, byte for byte."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from visnav_msgs_py.cdr import serialize
from visnav_msgs_py.errors import MessageBuildError
from visnav_msgs_py.types import (
    DIAGNOSTIC_ARRAY,
    ODOMETRY,
    POSE_COV_STAMPED,
    POSE_STAMPED,
    TWIST,
)

from visnav_msgs_py import attitude
from visnav_msgs_py import builders as bld


def _case(rng: np.random.Generator, i: int) -> tuple[Any, ...]:
    stamp = int(rng.integers(0, 2 * 10**18)) if i % 2 else int(rng.integers(0, 10**6)) * 10_000_000
    p = rng.normal(size=3) * 10 ** rng.uniform(-3, 3)
    sigma = rng.normal(size=3) * rng.uniform(0.0, 1.5)  # some beyond |σ| = 1
    if i % 7 == 0:
        sigma = np.zeros(3)
    v, w = rng.normal(size=3), rng.normal(size=3)
    m = rng.normal(size=(12, 12)) * 10 ** rng.uniform(-6, 2)
    P = m @ m.T
    if i % 5 == 0:  # exact zeros off the diagonal blocks
        P[:6, 6:] = 0.0
        P[6:, :6] = 0.0
    return stamp, p, sigma, v, w, P


def _reference(stamp: int, frame: str, child: str, p: Any, s: Any, v: Any, w: Any,
               P: Any) -> tuple[bytes, ...]:
    return (
        serialize(bld.pose_stamped(stamp, frame, p, s), POSE_STAMPED),
        serialize(bld.twist(v, w), TWIST),
        serialize(bld.odometry(stamp, frame, child, p, s, v, w, P), ODOMETRY),
        serialize(bld.pose_with_covariance(stamp, frame, p, s, P[:6, :6]), POSE_COV_STAMPED),
    )


def test_quaternion_and_jacobian_are_the_attitude_functions_bit_for_bit() -> None:
    rng = np.random.default_rng(1)
    sigma = np.concatenate(
        (
            rng.normal(size=(500, 3)) * rng.uniform(0.0, 3.0, (500, 1)),
            np.zeros((1, 3)),
            [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [1e-300, 0.0, 0.0], [30.0, 1.0, 0.0]],
        )
    )
    q, j = bld._quat_jacobian(sigma)
    for k in range(sigma.shape[0]):
        assert q[k].tobytes() == attitude.mrp_to_quat(sigma[k]).tobytes()
        assert j[k].tobytes() == attitude.ros_orientation_jacobian(sigma[k]).tobytes()
        q1, j1 = bld._quat_jacobian(sigma[k : k + 1])
        assert q1.tobytes() == q[k].tobytes() and j1.tobytes() == j[k].tobytes()


def test_filter_messages_equal_the_serialized_builders() -> None:
    rng = np.random.default_rng(7)
    for i in range(300):
        frame, child = "t" * int(rng.integers(1, 12)), "s" * int(rng.integers(1, 12))
        stamp, p, s, v, w, P = _case(rng, i)
        fast = bld.filter_messages_cdr(stamp, frame, child, p, s, v, w, P)
        assert tuple(fast) == _reference(stamp, frame, child, p, s, v, w, P), i
        glsdc = bld.pose_with_covariance_cdr(stamp, frame, p, s, P[6:, 6:])
        assert glsdc == serialize(
            bld.pose_with_covariance(stamp, frame, p, s, P[6:, 6:]), POSE_COV_STAMPED
        )


def test_pose_stamped_cdr_equals_the_filter_pose_and_the_serialized_builder() -> None:
    rng = np.random.default_rng(11)
    edge = [np.zeros(3), np.array([1.0, 0.0, 0.0]), np.array([0.0, -1.0, 0.0]),
            np.array([30.0, 1.0, 0.0]), np.array([1e-300, 0.0, 0.0])]
    for i in range(400):
        stamp, p, s, v, w, P = _case(rng, i)
        if i < len(edge):
            s = edge[i]
        frame = "t" * int(rng.integers(1, 12))
        fast = bld.pose_stamped_cdr(stamp, frame, p, s)
        assert fast == serialize(bld.pose_stamped(stamp, frame, p, s), POSE_STAMPED), i
        assert fast == bld.filter_messages_cdr(stamp, frame, "c", p, s, v, w, P).pose, i
    with pytest.raises(MessageBuildError):
        bld.pose_stamped_cdr(10**9, "t", [math.nan, 0.0, 0.0], np.zeros(3))
    with pytest.raises(MessageBuildError, match="integer of nanoseconds"):
        bld.pose_stamped_cdr(1.0, "t", np.zeros(3), np.zeros(3))  # type: ignore[arg-type]
    with pytest.raises(MessageBuildError, match=r"within 0\.\."):
        bld.pose_stamped_cdr(-1, "t", np.zeros(3), np.zeros(3))


@pytest.mark.parametrize("count", [1, 2, 9, 64])
def test_stacked_epochs_give_each_epoch_its_own_bytes(count: int) -> None:
    rng = np.random.default_rng(count)
    cases = [_case(rng, i) for i in range(count)]
    stamps = [c[0] for c in cases]
    p, s, v, w, P = (np.array([c[k] for c in cases]) for k in range(1, 6))
    many = bld.filter_messages_cdr_many(stamps, "target", "sensor", p, s, v, w, P)
    assert many == [
        bld.filter_messages_cdr(stamps[i], "target", "sensor", p[i], s[i], v[i], w[i], P[i])
        for i in range(count)
    ]
    glsdc = bld.pose_with_covariance_cdr_many(stamps, "target", p, s, P[:, :6, :6])
    assert glsdc == [
        serialize(bld.pose_with_covariance(stamps[i], "target", p[i], s[i], P[i, :6, :6]),
                  POSE_COV_STAMPED)
        for i in range(count)
    ]
    assert bld.filter_messages_cdr_many([], "t", "s", [], [], [], [], []) == []


def test_stacks_with_an_unpublishable_epoch() -> None:
    rng = np.random.default_rng(3)
    cases = [_case(rng, i) for i in range(5)]
    stamps = [c[0] for c in cases]
    p, s, v, w, P = (np.array([c[k] for c in cases]) for k in range(1, 6))
    huge = P.copy()
    huge[2] *= 1e306  # finite, the sum of its values overflows
    assert bld.filter_messages_cdr_many(stamps, "t", "s", p, s, v, w, huge)[2] == (
        bld.FilterMessagesCdr(*_reference(stamps[2], "t", "s", p[2], s[2], v[2], w[2], huge[2]))
    )
    bad = P.copy()
    bad[3, 0, 7] = np.nan
    with pytest.raises(MessageBuildError, match="P12 contains NaN or inf"):
        bld.filter_messages_cdr_many(stamps, "t", "s", p, s, v, w, bad)
    with pytest.raises(MessageBuildError, match=r"within 0\.\."):
        bld.pose_with_covariance_cdr_many([*stamps[:4], -1], "t", p, s, P[:, :6, :6])
    with pytest.raises(MessageBuildError, match="integer of nanoseconds"):
        bld.filter_messages_cdr_many([*stamps[:4], 1.5], "t", "s", p, s, v, w, P)
    with pytest.raises(MessageBuildError, match=r"position must have shape \(3,\)"):
        bld.filter_messages_cdr_many(stamps, "t", "s", p[:, :2], s, v, w, P)
    with pytest.raises(MessageBuildError, match="frame_id must be a non-empty string"):
        bld.filter_messages_cdr(stamps[0], "", "s", p[0], s[0], v[0], w[0], P[0])


VALUES: list[Any] = [
    0, 1, -5, 10**20, True, False, 0.1, -2.5e-300, 1e300, 123456.789, 3.0, -0.0, 1e16, 1e-5,
    "", "ok", "héllo", "a%b", "x" * 300, "日本",
]


def test_diagnostic_array_equals_the_serialized_builder() -> None:
    rng = np.random.default_rng(11)
    for i in range(1500):
        n = int(rng.integers(0, 30))
        values = {
            f"k{j}{'%' if j % 7 == 0 else ''}{'é' if j % 11 == 3 else ''}":
                VALUES[int(rng.integers(len(VALUES)))]
            for j in range(n)
        }
        statuses = [
            bld.DiagStatus(
                name="visnav_estimator" + ("é" if i % 11 == 0 else ""),
                level=int(rng.integers(0, 4)),
                message="m" * int(rng.integers(0, 9)),
                hardware_id="h" * int(rng.integers(0, 3)),
                values=values,
            )
            for _ in range(int(rng.integers(0, 4)))
        ]
        stamp = int(rng.integers(0, 2 * 10**18))
        frame = "" if i % 3 else "f" * int(rng.integers(0, 5))
        ref = serialize(bld.diagnostic_array(stamp, statuses, frame), DIAGNOSTIC_ARRAY)
        assert bld.diagnostic_array_cdr(stamp, statuses, frame) == ref, i


def test_diagnostic_array_of_other_value_types_and_levels() -> None:
    status = bld.DiagStatus(
        "n", bld.DiagLevel.WARN, "m", "", {"f": np.float64(0.5), "i": np.int64(3), "b": np.True_}
    )
    assert bld.diagnostic_array_cdr(1_500_000_000, [status]) == serialize(
        bld.diagnostic_array(1_500_000_000, [status]), DIAGNOSTIC_ARRAY
    )


@pytest.mark.parametrize(
    ("status", "match"),
    [
        (bld.DiagStatus("n", 0, "m", "", {"x": math.inf}), "diagnostic value 'x' of 'n' is inf"),
        (bld.DiagStatus("n", 0, "m", "", {"x": -math.inf}), "is -inf"),
        (bld.DiagStatus("n", 0, "m", "", {"x": math.nan}), "is nan"),
        (bld.DiagStatus("n", 0, "m", "", {"": 1}), "must be a non-empty str"),
        (bld.DiagStatus("n", 0, "m", "", {"x": [1]}), "must be str, int, float or bool"),
        (bld.DiagStatus("", 0, "m", ""), "name must be a non-empty string"),
        (bld.DiagStatus("n", 4, "m", ""), "must be 0..3, got 4"),
    ],
)
def test_diagnostic_array_errors_are_the_builders(status: Any, match: str) -> None:
    with pytest.raises(MessageBuildError, match=match):
        bld.diagnostic_array_cdr(0, [status])
    with pytest.raises(MessageBuildError, match=r"within 0\.\."):
        bld.diagnostic_array_cdr(-1, [])


