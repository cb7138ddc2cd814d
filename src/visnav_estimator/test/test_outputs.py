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
