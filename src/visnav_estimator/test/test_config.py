"""Tests of the estimator configuration (visnav_estimator.config)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from visnav_estimator.errors import ConfigError

from visnav_estimator.config import EstimatorConfig

SHIPPED = Path(__file__).resolve().parents[1] / "config" / "approach.yaml"


def test_defaults_are_valid_and_the_tuned_ones() -> None:
    c = EstimatorConfig()
    assert c.mode == "ekf"
    assert c.initial_covariance == 10.0  # tuned from eq. 6.1 (module doc)
    assert (c.q_velocity, c.q_rate) == (5.5e-3, 1e-5)  # tuned from eq. 6.2 (module doc)
    assert (c.q_accel_bias, c.q_gyro_bias) == (2e-5, 3.5e-7)  # tuned from eq. 6.4
    assert c.beacons.shape == (8, 3)
    np.testing.assert_array_equal(c.beacons[4], [3.0, 0.5, 0.0])
    assert c.beacon_id_array.dtype == np.uint32


def test_shipped_approach_file() -> None:
    c = EstimatorConfig.from_ros_yaml(SHIPPED)
    assert c.mode == "ekf_imu"
    np.testing.assert_array_equal(c.beacon_ids, range(1, 9))
    np.testing.assert_array_equal(c.beacons, EstimatorConfig().beacons)
    assert c.max_condition_number == 1e10  # "1.0e10" is a double, as ROS reads it
    assert c.gravity == (0.0, 0.0, 0.0)


def test_shipped_hold_file_differs_only_in_process_noise() -> None:
    hold = EstimatorConfig.from_ros_yaml(SHIPPED.with_name("hold.yaml"))
    approach = EstimatorConfig.from_ros_yaml(SHIPPED)
    assert (hold.q_velocity, hold.q_rate) == (5e-6, 3e-8)
    assert (hold.q_accel_bias, hold.q_gyro_bias) == (1e-5, 1e-7)
    names = ("q_velocity", "q_rate", "q_accel_bias", "q_gyro_bias")
    assert hold.with_updates(**{n: getattr(approach, n) for n in names}) == approach


def test_shipped_flyaround_file_differs_only_in_velocity_noise() -> None:
    fly = EstimatorConfig.from_ros_yaml(SHIPPED.with_name("flyaround.yaml"))
    approach = EstimatorConfig.from_ros_yaml(SHIPPED)
    assert fly.q_velocity == 1.2e-2
    assert fly.with_updates(q_velocity=approach.q_velocity) == approach


def test_parameter_dict_round_trip() -> None:
    c = EstimatorConfig(mode="glsdc", gravity=(0.0, 0.0, -9.80665), accel_noise=2e-4)
    d = c.to_parameter_dict()
    assert d["gravity"] == [0.0, 0.0, -9.80665]
    assert d["accel_noise"] == [2e-4] * 3
    assert isinstance(d["beacon_ids"], list) and isinstance(d["beacon_ids"][0], int)
    assert EstimatorConfig.from_parameter_dict(d) == c


def test_wildcard_and_node_sections_merge(tmp_path: Path) -> None:
    f = tmp_path / "p.yaml"
    f.write_text(
        "/**:\n  ros__parameters:\n    target_frame: dock\n    use_sim_time: true\n"
        "    topics: [a]\n"
        "/visnav/estimator_node:\n  ros__parameters:\n    mode: glsdc\n    q_rate: 1\n"
        "sim_node:\n  ros__parameters:\n    mode: nonsense\n"
    )
    c = EstimatorConfig.from_ros_yaml(f)
    assert (c.target_frame, c.mode, c.q_rate) == ("dock", "glsdc", 1.0)
    only_wildcard = tmp_path / "w.yaml"
    only_wildcard.write_text("/**:\n  ros__parameters:\n    mode: ekf_imu\n")
    assert EstimatorConfig.from_ros_yaml(only_wildcard).mode == "ekf_imu"


@pytest.mark.parametrize(
    ("changes", "pattern"),
    [
        ({"mode": "kalman"}, r"mode 'kalman' is not one of"),
        ({"beacon_positions": (1.0, 2.0)}, r"beacon_positions has 2 values"),
        ({"beacon_ids": (1, 1), "beacon_positions": (0.0,) * 6}, r"duplicates"),
        ({"default_sigma": 0.0}, r"default_sigma 0\.0 must be finite and > 0"),
        ({"q_velocity": -1.0}, r"q_velocity -1\.0 must be finite and >= 0"),
        ({"outlier_gate": 1.5}, r"outlier_gate 1\.5 must be in \(0, 1\]"),
        ({"gravity": (0.0, 0.0)}, r"gravity \(0\.0, 0\.0\) must be 3 finite values"),
        ({"gyro_noise": (0.0, 1.0, 1.0)}, r"gyro_noise .* must be > 0"),
        ({"max_iterations": 0}, r"max_iterations 0 must be >= 1"),
        ({"sensor_frame": "visnav_target"}, r"must differ from target_frame"),
        ({"measurement_qos": "best"}, r"measurement_qos 'best'"),
        ({"los_topic": ""}, r"los_topic '' must not be empty"),
    ],
)
def test_invalid_values_are_refused_with_a_reason(changes: dict[str, object], pattern: str) -> None:
    with pytest.raises(ConfigError, match=pattern):
        EstimatorConfig().with_updates(**changes)


def test_type_errors_and_unknown_names() -> None:
    with pytest.raises(ConfigError, match=r"unknown estimator parameter 'modee'"):
        EstimatorConfig.from_parameter_dict({"modee": "ekf"})
    with pytest.raises(ConfigError, match=r"max_iterations 2\.5 must be an integer"):
        EstimatorConfig.from_parameter_dict({"max_iterations": 2.5})
    with pytest.raises(ConfigError, match=r"q_rate 'x' must be a number"):
        EstimatorConfig.from_parameter_dict({"q_rate": "x"})
    with pytest.raises(ConfigError, match=r"beacon_ids \[1\.5\] must contain only integers"):
        EstimatorConfig.from_parameter_dict({"beacon_ids": [1.5]})
    with pytest.raises(ConfigError, match=r"unknown estimator parameter\(s\) \['foo'\]"):
        EstimatorConfig().with_updates(foo=1)


def test_bad_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"cannot read parameter file '.*missing\.yaml'"):
        EstimatorConfig.from_ros_yaml(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("estimator_node: [unclosed\n")
    with pytest.raises(ConfigError, match="is not valid YAML"):
        EstimatorConfig.from_ros_yaml(bad)
    other = tmp_path / "other.yaml"
    other.write_text("sim_node:\n  ros__parameters:\n    seed: 1\n")
    with pytest.raises(ConfigError, match="no section for node 'estimator_node'"):
        EstimatorConfig.from_ros_yaml(other)
    flat = tmp_path / "flat.yaml"
    flat.write_text("estimator_node:\n  mode: ekf\n")
    with pytest.raises(ConfigError, match="lacks a ros__parameters mapping"):
        EstimatorConfig.from_ros_yaml(flat)
    scalar = tmp_path / "scalar.yaml"
    scalar.write_text("42\n")
    with pytest.raises(ConfigError, match="must map node names"):
        EstimatorConfig.from_ros_yaml(scalar)
