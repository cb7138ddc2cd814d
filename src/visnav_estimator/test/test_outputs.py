"""Tests of the estimator's output rendering: stacked epochs, one epoch, the builders."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from visnav_estimator.estimator import Estimator, EstimatorOutput
from visnav_estimator.outputs import (
    OUTPUT_TOPICS,
    diagnostic_status,
    render_epoch,
    render_epochs,
)
from visnav_msgs_py.attitude import ros_orientation_jacobian
from visnav_msgs_py.cdr import deserialize, serialize
from visnav_msgs_py.errors import MessageBuildError
from visnav_msgs_py.los import LosSet

from visnav_estimator.config import EstimatorConfig
from visnav_msgs_py import builders

sys.path.insert(0, str(Path(__file__).resolve().parent))
from estimator_synthetic import BEACON_IDS, NOISE, imu_truth, measure, ns

PARAMS = Path(__file__).resolve().parents[1] / "config" / "approach.yaml"


def _outputs(mode: str, n: int = 80) -> tuple[EstimatorConfig, list[EstimatorOutput]]:
    config = EstimatorConfig.from_ros_yaml(PARAMS).with_updates(mode=mode)
    est = Estimator(config)
    run = imu_truth(np.random.default_rng(5), n, accel_noise=1e-3, gyro_noise=1.4e-4)
    rng = np.random.default_rng(6)
    off = np.arange(8) * 1e-3
    nan = np.full(8, np.nan)
    outs = []
    for k in range(n):
        t = float(run.truth.t[k]) + 50.0
        est.on_imu(ns(t), run.accel[k], run.gyro[k])
        b = measure(rng, run.truth.p[k], run.truth.R[k])
        if k % 17 == 5:
            b = b[:2]  # too few beacons: no GLSDC pose this epoch
            ids = BEACON_IDS[:2]
        else:
            ids = BEACON_IDS
        m = ids.shape[0]
        los = LosSet(ns(t), ids, b, np.full(m, NOISE), nan[:m], nan[:m], nan[:m], off[:m])
        outs.append(est.on_los(los))
    return config, outs


@pytest.mark.parametrize("mode", ["glsdc", "ekf", "ekf_imu"])
def test_stacked_epochs_render_as_each_epoch_alone(mode: str) -> None:
    config, outs = _outputs(mode)
    rejected = [k // 10 for k in range(len(outs))]
    stacked = render_epochs(outs, config, rejected)
    single = [render_epoch(out, config, r) for out, r in zip(outs, rejected, strict=True)]
    assert stacked == single
    assert any(not out.glsdc.converged for out in outs)
    assert any(out.estimate is None for out in outs) == (mode == "glsdc")
    for a, b in zip(render_epochs(outs[:7], config, rejected[:7], diagnostics=False),
                    single[:7], strict=True):
        assert a == [m for m in b if m.topic != "/diagnostics"]


def _fields(msg: object, prefix: str = "") -> dict[str, object]:
    """A deserialized message flattened to ``{path: value}`` (arrays as float64 arrays)."""
    if isinstance(msg, np.ndarray):
        return {prefix: msg.astype(np.float64)}
    if not hasattr(msg, "__dataclass_fields__"):
        return {prefix: msg}
    out: dict[str, object] = {}
    for name in msg.__dataclass_fields__:
        out.update(_fields(getattr(msg, name), f"{prefix}.{name}"))
    return out


def assert_same_message(
    data: bytes, want: bytes, msgtype: str, bounds: dict[str, np.ndarray] | None = None
) -> None:
    """Same layout, strings and integers; floats equal to rounding (module docstring of
    :mod:`visnav_estimator.render_kernels`: three-term sums against BLAS).

    A covariance entry may differ by ``8 eps`` of ``bounds[key]`` (the sum of the absolute
    terms that make it, ``|T| |C| |T|ᵀ``), else by ``1e-14 sqrt(C_ii C_jj)``.
    """
    assert len(data) == len(want)
    got, ref = _fields(deserialize(data, msgtype)), _fields(deserialize(want, msgtype))
    assert got.keys() == ref.keys()
    for key, value in ref.items():
        if isinstance(value, np.ndarray) and value.size == 36:
            diff = np.abs(np.asarray(got[key]) - value).reshape(6, 6)
            if bounds is not None and key in bounds:
                limit = 8.0 * np.finfo(float).eps * bounds[key].reshape(6, 6) + 1e-300
            else:
                d = np.sqrt(np.abs(np.diagonal(value.reshape(6, 6))))
                limit = 1e-14 * np.outer(d, d) + 1e-300
            assert np.all(diff <= limit), (key, float((diff / limit).max()))
        elif isinstance(value, float | np.ndarray):
            np.testing.assert_allclose(got[key], value, rtol=1e-15, atol=1e-300, err_msg=key)
        else:
            assert got[key] == value, key


@pytest.mark.parametrize("mode", ["glsdc", "ekf_imu"])
def test_rendered_messages_are_the_serialized_builders(mode: str) -> None:
    config, outs = _outputs(mode, n=30)
    target, sensor = config.target_frame, config.sensor_frame
    for k, out in enumerate(outs):
        msgs = {m.topic: m for m in render_epoch(out, config, k)}
        assert all(m.msgtype == OUTPUT_TOPICS[m.topic] for m in msgs.values())
        e = out.estimate
        if e is None:
            assert not {"pose", "twist", "odom", "pose_cov"} & msgs.keys()
        else:
            # Pose and twist: the same operations as the builders, so the same bytes.
            assert msgs["pose"].data == serialize(
                builders.pose_stamped(out.stamp, target, e.position, e.sigma),
                OUTPUT_TOPICS["pose"])
            assert msgs["pose"].data == builders.pose_stamped_cdr(
                out.stamp, target, e.position, e.sigma)
            assert msgs["twist"].data == serialize(
                builders.twist(e.velocity, e.omega), OUTPUT_TOPICS["twist"])
            assert_same_message(msgs["odom"].data, serialize(
                builders.odometry(out.stamp, target, sensor, e.position, e.sigma, e.velocity,
                                  e.omega, e.P), OUTPUT_TOPICS["odom"]), OUTPUT_TOPICS["odom"])
            assert_same_message(msgs["pose_cov"].data, serialize(
                builders.pose_with_covariance(out.stamp, target, e.position, e.sigma,
                                              e.P[:6, :6]), OUTPUT_TOPICS["pose_cov"]),
                OUTPUT_TOPICS["pose_cov"])
        g = out.glsdc
        if g.converged:
            assert_same_message(msgs["glsdc/pose"].data, serialize(
                builders.pose_with_covariance(out.stamp, target, g.p, g.sigma, g.P),
                OUTPUT_TOPICS["glsdc/pose"]), OUTPUT_TOPICS["glsdc/pose"])
        else:
            assert "glsdc/pose" not in msgs
        assert msgs["/diagnostics"].data == serialize(
            builders.diagnostic_array(out.stamp, [diagnostic_status(out, k)]),
            OUTPUT_TOPICS["/diagnostics"])


def test_message_values_agree_with_the_builders_over_random_states() -> None:
    # Shadow-set MRPs (|σ| > 1), tiny and large variances, correlated covariances.
    from visnav_estimator import render_kernels

    rng = np.random.default_rng(31)
    for k in range(300):
        p, v, w = rng.normal(size=(3, 3)) * 10.0 ** rng.integers(-3, 3)
        s = rng.normal(size=3) * (0.3 if k % 2 else 1.5)
        L = rng.normal(size=(12, 12)) * 10.0 ** rng.uniform(-7, 1, 12)
        P = L @ L.T
        values = np.empty(builders.FILTER_VALUES)
        assert render_kernels.filter_values(p, s, v, w, P, values)
        got = builders.filter_messages_from_values(1_500_000_000, "t", "s", values.tobytes())
        want = builders.filter_messages_cdr(1_500_000_000, "t", "s", p, s, v, w, P)
        assert got.pose == want.pose and got.twist == want.twist
        T = np.eye(12)
        T[3:6, 3:6] = ros_orientation_jacobian(s)
        terms = np.abs(T) @ np.abs(P) @ np.abs(T).T
        odom = {".pose.covariance": terms[:6, :6].ravel(),
                ".twist.covariance": terms[6:, 6:].ravel()}
        assert_same_message(got.odom, want.odom, OUTPUT_TOPICS["odom"], odom)
        pose_bound = {".pose.covariance": terms[:6, :6].ravel()}
        assert_same_message(got.pose_cov, want.pose_cov, OUTPUT_TOPICS["pose_cov"], pose_bound)
        pose = np.empty(builders.POSE_VALUES)
        assert render_kernels.pose_values(p, s, P[:6, :6].copy(), pose)
        assert_same_message(
            builders.pose_values_cdr(2_000_000_000, "t", pose.tobytes()),
            builders.pose_with_covariance_cdr(2_000_000_000, "t", p, s, P[:6, :6]),
            OUTPUT_TOPICS["pose_cov"], pose_bound,
        )
    bad = np.eye(12)
    bad[4, 4] = -1e-3
    assert not render_kernels.filter_values(p, s, v, w, bad, np.empty(121))
    bad[4, 4], bad[0, 1] = 1.0, np.nan
    assert not render_kernels.filter_values(p, s, v, w, bad, np.empty(121))
    assert not render_kernels.pose_values(p, np.array([np.inf, 0, 0]), np.eye(6), np.empty(43))
    with pytest.raises(MessageBuildError, match="968 expected"):
        builders.filter_messages_from_values(1_000_000_000, "t", "s", b"")
    with pytest.raises(MessageBuildError, match="frame ids"):
        builders.pose_values_cdr(1_000_000_000, "", pose.tobytes())
    with pytest.raises(MessageBuildError, match=r"within 0\.\."):
        builders.pose_values_cdr(-1, "t", pose.tobytes())


def test_an_unpublishable_epoch_raises_for_the_block() -> None:
    config, outs = _outputs("ekf", n=6)
    e = outs[3].estimate
    assert e is not None
    e.P[0, 1] = np.nan  # a corrupted estimate (the estimator never hands out one)
    with pytest.raises(MessageBuildError, match="contains NaN or inf"):
        render_epochs(outs, config, [0] * 6)
    assert len(render_epoch(outs[2], config)) == 6
    with pytest.raises(ValueError, match="5 rejected counts for 6 epochs"):
        render_epochs(outs, config, [0] * 5)


def test_float_reprs_are_pythons_repr() -> None:
    from visnav_estimator.reprs import float_reprs

    rng = np.random.default_rng(23)
    values = np.concatenate(
        (
            rng.integers(0, 2**64 - 1, 20000, dtype=np.uint64).view(np.float64),  # any double
            rng.normal(size=5000) * 10.0 ** rng.integers(-30, 30, 5000),
            [0.0, -0.0, 1.0, 0.1, 1e16, 1e15, 9999999999999998.0, 1e-4, 1e-5, 1e22, 5e-324,
             2.2250738585072014e-308, 1.7976931348623157e308, np.inf, -np.inf, np.nan,
             2.0**63, 2.0**64, 100.0, 123456789012345678.0],
        )
    )
    assert float_reprs(values) == [repr(v) for v in values.tolist()]
    assert float_reprs([]) == []
    assert float_reprs(np.array([[1.5, 2.0], [3.0, -4.25]])) == ["1.5", "2.0", "3.0", "-4.25"]


def test_non_finite_bias_is_refused_as_by_the_builders() -> None:
    config, outs = _outputs("ekf_imu", n=4)
    e = outs[2].estimate
    assert e is not None and e.gyro_bias is not None
    e.gyro_bias[1] = np.inf
    with pytest.raises(MessageBuildError, match=r"diagnostic value 'gyro_bias_y' .* is inf"):
        render_epochs(outs, config, [0] * 4)
    with pytest.raises(MessageBuildError, match=r"diagnostic value 'gyro_bias_y' .* is inf"):
        builders.diagnostic_array(0, [diagnostic_status(outs[2])])


def test_key_value_lists_are_the_builders_bytes() -> None:
    from visnav_estimator import diagnostics_cdr as dc

    rng = np.random.default_rng(31)
    words = ["", "ok", "converged", "héllo wörld", "x" * 70, "日本"]
    for trial in range(200):
        n = int(rng.integers(1, 20))
        kinds = tuple(int(k) for k in rng.integers(0, 3, n))
        keys = tuple(f"key{j}" + "é" * (trial % 3) + "k" * int(rng.integers(0, 5))
                     for j in range(n))
        count = int(rng.integers(1, 6))
        n_f, n_i, n_s = (kinds.count(k) for k in (dc.FLOAT, dc.INT, dc.STRING))
        floats = rng.normal(size=(count, n_f)) * 10.0 ** rng.integers(-20, 20, (count, n_f))
        if floats.size:
            floats.flat[0] = np.inf
        ints = rng.integers(-10**12, 10**12, (count, n_i))
        if ints.size:
            ints.flat[-1] = 0
        ids = rng.integers(0, len(words), (count, n_s))
        blocks = dc.kv_blocks(dc.kv_layout(keys, kinds), floats, ints, ids,
                              [w.encode() for w in words])
        for e in range(count):
            cols = {dc.FLOAT: iter(floats[e].tolist()), dc.INT: iter(ints[e].tolist()),
                    dc.STRING: iter(words[i] for i in ids[e])}
            values = {k: next(cols[kind]) for k, kind in zip(keys, kinds, strict=True)}
            ref = builders.diagnostic_array_cdr(0, [builders.DiagStatus("n", 0, "", "",
                {k: repr(v) if isinstance(v, float) else v for k, v in values.items()})])
            empty = builders.diagnostic_array_cdr(0, [builders.DiagStatus("n", 0, "")])
            assert ref == empty[:-4] + n.to_bytes(4, "little") + blocks[e]


def test_key_value_layout_errors() -> None:
    from visnav_estimator import diagnostics_cdr as dc

    with pytest.raises(ValueError, match="2 keys for 1 kinds"):
        dc.kv_layout(("a", "b"), (dc.FLOAT,))
    with pytest.raises(ValueError, match="non-empty string"):
        dc.kv_layout(("",), (dc.FLOAT,))
    with pytest.raises(ValueError, match="unknown value kind 7"):
        dc.kv_layout(("a",), (7,))
    layout = dc.kv_layout(("a", "b"), (dc.FLOAT, dc.STRING))
    with pytest.raises(ValueError, match=r"floats must have shape \(1, 1\)"):
        dc.kv_blocks(layout, np.zeros((1, 2)), np.zeros((1, 0), np.int64),
                     np.zeros((1, 1), np.int64), [b"x"])
    with pytest.raises(ValueError, match=r"string ids must be within 0\.\.0"):
        dc.kv_blocks(layout, np.zeros((1, 1)), np.zeros((1, 0), np.int64),
                     np.ones((1, 1), np.int64), [b"x"])


def test_bias_rows_are_the_numbers_of_each_epoch() -> None:
    from visnav_estimator import outputs

    _, outs = _outputs("ekf_imu", n=5)
    e = outs[4].estimate
    assert e is not None and e.P_bias is not None
    e.P_bias[0, 0], e.P_bias[1, 1], e.P_bias[2, 2] = -0.0, -1e-9, 0.0
    rows = outputs._float_rows(outs[1:], True)
    for k, out in enumerate(outs[1:]):
        head, bias = outputs._numbers(out)
        assert rows[k].tobytes() == np.array(head + bias).tobytes()
