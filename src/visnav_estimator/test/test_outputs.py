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
from visnav_msgs_py.cdr import serialize
from visnav_msgs_py.errors import MessageBuildError
from visnav_msgs_py.los import LosSet

from visnav_estimator.config import EstimatorConfig
from visnav_msgs_py import builders

sys.path.insert(0, str(Path(__file__).resolve().parent))
from estimator_synthetic import BEACON_IDS, NOISE, imu_truth, measure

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
        est.on_imu(t, run.accel[k], run.gyro[k])
        b = measure(rng, run.truth.p[k], run.truth.R[k])
        if k % 17 == 5:
            b = b[:2]  # too few beacons: no GLSDC pose this epoch
            ids = BEACON_IDS[:2]
        else:
            ids = BEACON_IDS
        m = ids.shape[0]
        los = LosSet(t, ids, b, np.full(m, NOISE), nan[:m], nan[:m], nan[:m], off[:m])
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


@pytest.mark.parametrize("mode", ["glsdc", "ekf_imu"])
def test_rendered_bytes_are_the_serialized_builders(mode: str) -> None:
    config, outs = _outputs(mode, n=30)
    target, sensor = config.target_frame, config.sensor_frame
    for k, out in enumerate(outs):
        msgs = {m.topic: m for m in render_epoch(out, config, k)}
        assert all(m.msgtype == OUTPUT_TOPICS[m.topic] for m in msgs.values())
        e = out.estimate
        if e is None:
            assert not {"pose", "twist", "odom", "pose_cov"} & msgs.keys()
        else:
            assert msgs["odom"].data == serialize(
                builders.odometry(e.stamp, target, sensor, e.position, e.sigma, e.velocity,
                                  e.omega, e.P), OUTPUT_TOPICS["odom"])
            assert msgs["pose_cov"].data == serialize(
                builders.pose_with_covariance(e.stamp, target, e.position, e.sigma,
                                              e.P[:6, :6]), OUTPUT_TOPICS["pose_cov"])
        g = out.glsdc
        if g.converged:
            assert msgs["glsdc/pose"].data == serialize(
                builders.pose_with_covariance(out.glsdc_stamp, target, g.p, g.sigma, g.P),
                OUTPUT_TOPICS["glsdc/pose"])
        else:
            assert "glsdc/pose" not in msgs
        assert msgs["/diagnostics"].data == serialize(
            builders.diagnostic_array(out.stamp, [diagnostic_status(out, k)]),
            OUTPUT_TOPICS["/diagnostics"])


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
        builders.diagnostic_array(0.0, [diagnostic_status(outs[2])])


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
            ref = builders.diagnostic_array_cdr(0.0, [builders.DiagStatus("n", 0, "", "",
                {k: repr(v) if isinstance(v, float) else v for k, v in values.items()})])
            empty = builders.diagnostic_array_cdr(0.0, [builders.DiagStatus("n", 0, "")])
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
