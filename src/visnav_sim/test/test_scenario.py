"""Tests of scenario loading: shipped files, SPEC §7 values, validation errors."""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from visnav_sim.errors import ScenarioError
from visnav_sim.scenario import (
    SHIPPED_SCENARIOS,
    ArcTrajectory,
    DriftTrajectory,
    EulerSplinePerturbation,
    LookAtBase,
    MinJerkTrajectory,
    SineEulerPerturbation,
    SplineTrajectory,
    load_scenario,
    scenario_from_dict,
)

DATA = Path(__file__).resolve().parents[1] / "visnav_sim" / "data"


def _approach_dict() -> dict[str, Any]:
    data = yaml.safe_load((DATA / "approach.yaml").read_text())
    assert isinstance(data, dict)
    return data


@pytest.mark.parametrize("name", SHIPPED_SCENARIOS)
def test_every_shipped_scenario_loads(name: str) -> None:
    sc = load_scenario(name)
    assert sc.name == name
    assert sc.beacon_positions.shape == (sc.beacon_ids.size, 3)
    assert sc.beacon_ids.dtype == np.uint32
    np.testing.assert_allclose(np.linalg.norm(sc.beacon_axes, axis=1), 1.0)
    assert sc.n_epochs == round(sc.duration * sc.sensor.epoch_rate) + 1


def test_approach_is_spec_section_7() -> None:
    sc = load_scenario("approach")
    assert sc.beacon_ids.tolist() == [1, 2, 3, 4, 5, 6, 7, 8]
    expected = [
        [2, 1, 1], [2, -1, 1], [2, -1, -1], [2, 1, -1],
        [3, 0.5, 0], [3, -0.5, 0], [3, 0, 0.6], [3, 0, -0.6],
    ]
    np.testing.assert_array_equal(sc.beacon_positions, np.array(expected, dtype=float))
    assert sc.sensor.focal_length == 0.01
    assert sc.sensor.fov_half_angle == pytest.approx(math.radians(45.0), abs=1e-15)
    assert sc.sensor.epoch_rate == 100.0
    assert sc.sensor.multiplex_slot == 1e-3
    assert sc.sensor.noise.model == "constant"
    assert sc.sensor.noise.sigma_image == 2.0e-5
    assert sc.n_epochs == 6001
    traj = sc.trajectory
    assert isinstance(traj, MinJerkTrajectory)
    np.testing.assert_array_equal(traj.p0, [-50.0, 30.0, 30.0])
    np.testing.assert_array_equal(traj.pe, [0.0, 0.0, 0.0])
    assert traj.duration == 60.0
    assert isinstance(sc.attitude.base, LookAtBase)
    np.testing.assert_array_equal(sc.attitude.base.point, [2.5, 0.0, 0.0])
    pert = sc.attitude.perturbation
    assert isinstance(pert, SineEulerPerturbation)
    assert (math.degrees(pert.roll), math.degrees(pert.pitch), math.degrees(pert.yaw)) == (
        pytest.approx(20.0), pytest.approx(10.0), pytest.approx(5.0)
    )
    np.testing.assert_array_equal(sc.gravity, [0.0, 0.0, 0.0])
    assert sc.psd.offset == (0.0004, 0.0517)
    assert sc.imu.rate == 100.0


def test_approach_imu_is_table_6() -> None:
    imu = load_scenario("approach").imu
    t = np.array([0.0, 37.0, 250.0])
    expected_a = np.stack(
        [0.3 * np.cos(t / 100), 0.3 * np.cos(t / 200), 0.3 * np.sin(t / 100)], axis=1
    )
    np.testing.assert_allclose(imu.accel.bias_shape(t), expected_a, atol=1e-15)
    d = math.pi / 180.0
    expected_g = d * np.stack(
        [2 * np.sin(t / 100), 2 * np.sin(t / 200), 2 * np.cos(t / 100)], axis=1
    )
    np.testing.assert_allclose(imu.gyro.bias_shape(t), expected_g, atol=1e-15)
    np.testing.assert_allclose(imu.accel.white_sigma, [1e-3, 1e-3, 1e-3])
    np.testing.assert_allclose(imu.gyro.white_sigma, np.array([8e-3, 1e-3, 1e-3]) * d)
    np.testing.assert_allclose(imu.gyro.bias_walk_sigma, np.full(3, 1e-8 * d))


def test_other_scenarios_have_their_profiles() -> None:
    hold = load_scenario("hold")
    assert isinstance(hold.trajectory, DriftTrajectory)
    assert np.linalg.norm(hold.trajectory.center - hold.beacon_centroid) == pytest.approx(5.0)
    fly = load_scenario("flyaround")
    assert isinstance(fly.trajectory, ArcTrajectory)
    assert fly.trajectory.radius == 10.0
    assert math.degrees(fly.trajectory.rate) * fly.duration == pytest.approx(90.0)
    wp = load_scenario("waypoints")
    assert isinstance(wp.trajectory, SplineTrajectory)
    assert isinstance(wp.attitude.perturbation, EulerSplinePerturbation)


def test_load_by_path_and_with_duration(tmp_path: Path) -> None:
    path = tmp_path / "mine.yaml"
    data = _approach_dict()
    del data["name"]
    path.write_text(yaml.safe_dump(data))
    sc = load_scenario(path)
    assert sc.name == "mine"
    short = sc.with_duration(2.0)
    assert short.duration == 2.0 and short.n_epochs == 201
    assert sc.duration == 60.0
    with pytest.raises(ScenarioError, match=r"duration must be positive.*-1\.0"):
        sc.with_duration(-1.0)


def test_radial_noise_model_is_eq_3_27() -> None:
    data = _approach_dict()
    data["sensor"]["noise"] = {"model": "radial", "coefficients": [3.0e-6, 8.8e-3, 8.0e-2]}
    noise = scenario_from_dict(data).sensor.noise
    r = np.array([0.0, 0.002, 0.01])
    np.testing.assert_allclose(
        noise.sigma_image_at(r), 3.0e-6 + 8.8e-3 * r + 8.0e-2 * r**2, rtol=1e-15
    )


def _mutated(path: tuple[str, ...], value: Any) -> dict[str, Any]:
    data = copy.deepcopy(_approach_dict())
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return data


@pytest.mark.parametrize(
    ("path", "value", "pattern"),
    [
        (("duration",), -3.0, r"scenario\.duration: must be > 0, got -3\.0"),
        (("duration",), "long", r"expected a number, got 'long'"),
        (("sensor", "focal_length"), 0.0, r"focal_length: must be > 0"),
        (("sensor", "fov_half_angle_deg"), 95.0, r"must be < 90, got 95\.0"),
        (("sensor", "multiplex_slot"), 0.002, r"8 beacons x 0\.002 s do not fit"),
        (("sensor", "noise"), {"model": "fancy"}, r"expected 'constant' or 'radial', got 'fancy'"),
        (("beacons", "ids"), [1, 1, 2, 3, 4, 5, 6, 7], r"ids must be unique"),
        (("beacons", "positions"), [[0, 0, 0]], r"1 positions for 8 ids"),
        (("trajectory", "type"), "teleport", r"got 'teleport'"),
        (("trajectory", "p0"), [1, 2], r"trajectory\.p0: expected 3 finite numbers"),
        (("attitude", "perturbation"), {"type": "euler_spline", "times": 3.0,
                                        "yaw_pitch_roll_deg": [[0, 0, 0]]},
         r"perturbation\.times: expected a list of times, got 3\.0"),
        (("attitude", "perturbation"), {"type": "euler_spline", "times": [0.0, 2.0, 1.0],
                                        "yaw_pitch_roll_deg": [[0, 0, 0]] * 3},
         r"need >= 2 strictly increasing times"),
        (("imu", "rate"), 5000.0, r"at most 1000 Hz, got 5000\.0"),
        (("dropouts",), [{"range": 37.0, "duration": 1.0, "visible": [99]}],
         r"unknown beacon id\(s\) \[99\]"),
        (("dropouts",), [{"range": 37.0, "time": 3.0, "duration": 1.0, "visible": []}],
         r"exactly one of 'time' or 'range'"),
        (("psd", "fisheye"), 1.5, r"fisheye: must be in \[0, 1\], got 1\.5"),
        (("energy", "ambient"), 0.9, r"need 0 <= ambient < target_level < 1"),
        (("sensor", "colour"), "red", r"scenario\.sensor: unknown key\(s\) \['colour'\]"),
    ],
)
def test_invalid_values_are_refused(path: tuple[str, ...], value: Any, pattern: str) -> None:
    with pytest.raises(ScenarioError, match=pattern):
        scenario_from_dict(_mutated(path, value))


def test_missing_key_and_unknown_top_level_key() -> None:
    data = _approach_dict()
    del data["imu"]
    with pytest.raises(ScenarioError, match=r"scenario: missing key 'imu'"):
        scenario_from_dict(data)
    data = _approach_dict()
    data["wind"] = 3
    with pytest.raises(ScenarioError, match=r"unknown key\(s\) \['wind'\]"):
        scenario_from_dict(data)
    with pytest.raises(ScenarioError, match=r"expected a mapping, got \[1, 2\]"):
        scenario_from_dict([1, 2])


def test_unknown_name_and_bad_yaml(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=r"unknown scenario 'nowhere'"):
        load_scenario("nowhere")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(ScenarioError, match=r"scenario 'bad' is not valid YAML"):
        load_scenario(bad)
