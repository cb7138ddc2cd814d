"""The open-loop case: a seed through one mode, its errors against truth, its row."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2
from visnav_msgs_py.builders import state_cov_to_ros
from visnav_testbed.accuracy import (
    BAND_NAMES,
    errors_against_truth,
    nees_interval,
    prepare_seed,
    run_mode,
    summarize,
)
from visnav_testbed.errors import CaseError
from visnav_testbed.spec import shipped_params_file

from visnav_estimator.config import EstimatorConfig


@pytest.fixture(scope="module")
def flyaround():
    return prepare_seed("flyaround", 0)


@pytest.fixture(scope="module")
def config() -> EstimatorConfig:
    return EstimatorConfig.from_ros_yaml(shipped_params_file("approach"))


def test_nees_interval_matches_chi_square() -> None:
    lo, hi = nees_interval(6, 20)
    assert lo == pytest.approx(chi2.ppf(0.025, 120) / 20)
    assert hi == pytest.approx(chi2.ppf(0.975, 120) / 20)
    assert lo < 6 < hi
    with pytest.raises(CaseError, match="runs >= 1"):
        nees_interval(6, 0)


def test_errors_agree_with_the_builders_covariance_map() -> None:
    """The vectorized 1-sigma equals the per-estimate SPEC §1 map (state_cov_to_ros)."""
    rng = np.random.default_rng(3)
    K = 20
    s = rng.uniform(-0.5, 0.5, (K, 3))
    A = rng.standard_normal((K, 6, 6))
    P6 = A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(6)
    p = rng.standard_normal((K, 3))
    nees, dp, sp, _, sth = errors_against_truth(p, s, P6, p - 0.1, s * 0.99)
    ros = np.stack([state_cov_to_ros(si, Pi) for si, Pi in zip(s, P6, strict=True)])
    sd = np.sqrt(np.diagonal(ros, axis1=1, axis2=2))
    np.testing.assert_allclose(sp, sd[:, :3], rtol=1e-12)
    np.testing.assert_allclose(sth, sd[:, 3:], rtol=1e-12)
    np.testing.assert_allclose(dp, 0.1, rtol=1e-12)
    e = np.concatenate([dp, 0.01 * s], axis=1)
    expected = [x @ np.linalg.solve(P, x) for x, P in zip(e, P6, strict=True)]
    np.testing.assert_allclose(nees, expected)


def test_a_prepared_seed_runs_again_with_the_same_results(flyaround, config) -> None:
    """A run leaves the simulated world as it was; another setting changes the errors."""
    first = run_mode(flyaround, config, "ekf")
    looser = run_mode(flyaround, config.with_updates(q_velocity=1.0), "ekf")
    again = run_mode(flyaround, config, "ekf")
    for name, a, b in zip(first._fields, first, again, strict=True):
        if name != "estimator_s":
            assert (a is None and b is None) or np.array_equal(a, b), name
    assert not np.array_equal(first.dp, looser.dp)


def test_modes_on_the_flyaround_and_their_rows(flyaround, config) -> None:
    runs = {m: run_mode(flyaround, config, m) for m in ("glsdc", "ekf", "ekf_imu")}
    rows = {m: summarize(r, flyaround) for m, r in runs.items()}
    ten = {m: (rows[m]["b10_pos_rms"], rows[m]["b10_att_rms_deg"]) for m in rows}
    assert ten["ekf"][0] < 0.5 * ten["glsdc"][0] and ten["ekf_imu"][1] < 0.5 * ten["glsdc"][1]
    # GLSDC errors sit on its predicted sigma
    assert rows["glsdc"]["b10_pos_rms"] == pytest.approx(rows["glsdc"]["b10_pos_sigma"], rel=0.2)
    for m, r in runs.items():
        row = rows[m]
        after = r.t > 5.0
        assert row["settled"] == int(after.sum()) == row["nees"].size == row["nees_epoch"].size
        assert row["nees_mean"] == pytest.approx(float(np.mean(r.nees[after])), rel=1e-12)
        assert row["pos_rms"] == pytest.approx(math.sqrt(np.mean(r.dp[after] ** 2)), rel=1e-12)
        assert row["within3_total"] == 6 * row["settled"]
        assert 0.95 < row["within3_n"] / row["within3_total"] <= 1.0
        assert sum(row[f"b{b}_n"] for b in BAND_NAMES if b != "dock") <= row["settled"]
        assert row["bias_err_at"] is None  # the 9 s run ends before t = 40 s
    assert rows["glsdc"]["glsdc_le10"] / rows["glsdc"]["glsdc_solves"] > 0.99
    assert runs["ekf_imu"].bias_err is not None and runs["ekf"].bias_err is None


def test_duration_cuts_the_run_and_bad_durations_are_refused() -> None:
    short = prepare_seed("approach", 2, duration=2.0)
    assert short.world.n_epochs == 201 and len(short.epochs) == 201
    with pytest.raises(CaseError, match="must be > 0"):
        prepare_seed("approach", 2, duration=-1.0)
