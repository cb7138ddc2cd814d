"""Tests of the accuracy report, its CLI and the Monte Carlo study."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2
from visnav_estimator.errors import EstimatorError
from visnav_estimator.monte_carlo import (
    format_monte_carlo,
    nees_interval,
    pool_runs,
    prepare_seed,
    run_monte_carlo,
    run_seed,
)
from visnav_estimator.report import (
    SEED_TABLE7,
    Track,
    accuracy_rows,
    band_masks,
    demo_report,
    evaluate,
    format_table,
    plot_report,
    read_estimate_bag,
    track_errors,
    within_3sigma,
)
from visnav_msgs_py.bag import BagWriter
from visnav_msgs_py.cdr import serialize
from visnav_msgs_py.los import LosSet, los_to_cdr

from visnav_estimator import estimate_cli, report_cli
from visnav_estimator.config import EstimatorConfig
from visnav_msgs_py import builders

sys.path.insert(0, str(Path(__file__).resolve().parent))
from estimator_synthetic import BEACON_IDS, BEACONS, NOISE, imu_truth, measure

PARAMS = Path(__file__).resolve().parents[1] / "config" / "approach.yaml"
CENTROID = BEACONS.mean(axis=0)
N = 300


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A 3 s sim-like bag (los, imu, truth/odom) at ~9.8 m, and estimate bags of both filters."""
    root = tmp_path_factory.mktemp("report")
    run = imu_truth(
        np.random.default_rng(51),
        N,
        p0=(-8.0, 2.5, 1.5),
        v0=(0.5, -0.1, -0.05),
        accel_noise=1e-3,
        gyro_noise=1.4e-4,
    )
    rng = np.random.default_rng(52)
    nan = np.full(8, np.nan)
    src = root / "sim"
    with BagWriter(src) as bag:
        bag.add_topic("/visnav/los", "sensor_msgs/msg/PointCloud2")
        bag.add_topic("/visnav/imu", "sensor_msgs/msg/Imu")
        bag.add_topic("/visnav/truth/odom", "nav_msgs/msg/Odometry")
        for k in range(N):
            t = float(run.truth.t[k])
            t_ns = builders.stamp_to_ns(t)
            imu = builders.imu(t_ns, "visnav_sensor", run.accel[k], run.gyro[k], 1e-6, 2e-8)
            bag.write("/visnav/imu", t_ns, serialize(imu, "sensor_msgs/msg/Imu"))
            b = measure(rng, run.truth.p[k], run.truth.R[k])
            los = LosSet(t_ns, BEACON_IDS, b, np.full(8, NOISE), nan, nan, nan, np.zeros(8))
            bag.write("/visnav/los", t_ns, los_to_cdr(los))
            R = run.truth.R[k]
            odom = builders.odometry(
                t_ns,
                "visnav_target",
                "visnav_sensor",
                run.truth.p[k],
                R.as_mrp(),
                R.inv().apply(run.truth.v[k]),
                run.truth.w[k],
                np.eye(12) * 1e-12,
            )
            bag.write("/visnav/truth/odom", t_ns, serialize(odom, "nav_msgs/msg/Odometry"))
    out = {"sim": src}
    for mode in ("ekf", "ekf_imu"):
        out[mode] = root / mode
        argv = ["--bag", str(src), "--out", str(out[mode]), "--params", str(PARAMS)]
        assert estimate_cli.main([*argv, "--mode", mode, "--quiet"]) == 0
    return out


def _track(t, p, quat, sd):
    cov = np.zeros((t.size, 6, 6))
    cov[:, np.arange(6), np.arange(6)] = sd**2
    return Track(t, p, quat, cov)


def test_track_errors_recover_known_offsets() -> None:
    t = np.linspace(0.0, 10.0, 101)
    p = np.column_stack([-10.0 + t, np.zeros_like(t), np.zeros_like(t)])
    R = Rotation.from_rotvec(np.outer(t, [0.0, 0.0, 0.05]))
    truth = Track(
        t,
        p,
        R.as_quat(),
        np.zeros((101, 6, 6)),
        np.zeros((101, 3)),
        np.zeros((101, 3)),
        np.zeros((101, 6, 6)),
    )
    dth = np.array([1e-3, -2e-3, 5e-4])
    te = t[:-1] + 0.05  # between truth samples
    off = np.array([0.1, 0.0, -0.2])
    pe = np.column_stack([-10.0 + te, np.zeros_like(te), np.zeros_like(te)]) + off
    Re = Rotation.from_rotvec(-dth) * Rotation.from_rotvec(np.outer(te, [0.0, 0.0, 0.05]))
    est = _track(te, pe, Re.as_quat(), np.full(6, 0.05))
    e = track_errors(est, truth, np.zeros(3))
    np.testing.assert_allclose(e.dp, np.tile([0.1, 0.0, -0.2], (100, 1)), atol=1e-12)
    # R_true = exp([dθ×]) R_est, about the target axes.
    np.testing.assert_allclose(e.dth, np.tile(dth, (100, 1)), atol=1e-12)
    np.testing.assert_allclose(e.range, np.abs(pe[:, 0] - 0.1))
    assert within_3sigma(e) == pytest.approx(5 / 6)  # only |δz| = 0.2 > 3 x 0.05
    rows = accuracy_rows({"ekf": e}, t_end=10.0)
    assert [r.band for r in rows] == ["60", "30", "10", "5", "dock"]
    ten = rows[2]
    m = band_masks(e.t, e.range, 10.0)["10"]
    assert ten.samples["ekf"] == int(m.sum()) > 0
    assert ten.position["ekf"] == pytest.approx(math.sqrt((0.1**2 + 0.2**2) / 3))
    assert ten.attitude_deg["ekf"] == pytest.approx(math.degrees(math.sqrt(dth @ dth / 3)))
    assert math.isnan(rows[0].position["ekf"])
    text = format_table(rows)
    assert "(seed 0.15" in text and "0.1291" in text and str(SEED_TABLE7["dock"][0][2]) in text


def test_within_3sigma_counts_components() -> None:
    t = np.arange(10.0)
    z = np.zeros((10, 3))
    e = track_errors(
        _track(t, z, np.tile([0, 0, 0, 1.0], (10, 1)), np.full(6, 1.0)),
        Track(
            t,
            z + np.array([0.0, 0.0, 4.0]),
            np.tile([0, 0, 0, 1.0], (10, 1)),
            np.zeros((10, 6, 6)),
            z,
            z,
            np.zeros((10, 6, 6)),
        ),
        np.zeros(3),
    )
    assert within_3sigma(e) == pytest.approx(5 / 6)
    assert within_3sigma(e, t_min=20.0) != within_3sigma(e, t_min=20.0)  # NaN: no samples


def test_evaluate_and_plots(bags: dict[str, Path], tmp_path: Path) -> None:
    rep = evaluate([bags["ekf"], bags["ekf_imu"]], bags["sim"], CENTROID, t_min=1.0)
    assert set(rep.errors) == {"glsdc", "ekf", "ekf_imu"}
    ten = next(r for r in rep.rows if r.band == "10")
    assert all(ten.samples[s] > 100 for s in rep.errors)
    # Filters beat single-epoch geometry; GLSDC errors match its predicted sigma.
    assert ten.position["ekf"] < 0.5 * ten.position["glsdc"]
    assert ten.position["ekf_imu"] < 0.5 * ten.position["glsdc"]
    g = rep.errors["glsdc"]
    ratio = math.sqrt(np.mean(g.dp**2)) / math.sqrt(np.mean(g.sp**2))
    assert 0.85 < ratio < 1.15
    assert rep.within_3sigma["glsdc"] > 0.98 and rep.within_3sigma["ekf"] > 0.95
    assert "Navigation accuracy" in rep.text
    bag_objs = [read_estimate_bag(bags[m]) for m in ("ekf", "ekf_imu")]
    assert bag_objs[1].diagnostics.bias is not None and bag_objs[0].diagnostics.bias is None
    assert np.all(bag_objs[0].diagnostics.glsdc_converged)
    files = plot_report(rep, bag_objs, tmp_path / "png")
    names = {f.name for f in files}
    assert {
        "glsdc_position.png",
        "ekf_velocity.png",
        "ekf_imu_biases.png",
        "glsdc_iterations_condition.png",
    } <= names
    for f in files:
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(EstimatorError, match="two estimate bags of mode 'ekf'"):
        evaluate([bags["ekf"], bags["ekf"]], bags["sim"], CENTROID)
    with pytest.raises(EstimatorError, match="no visnav_estimator diagnostics"):
        read_estimate_bag(bags["sim"])
    with pytest.raises(EstimatorError, match="fewer than 2"):
        evaluate([bags["ekf"]], bags["ekf"], CENTROID)


def test_report_cli(bags: dict[str, Path], tmp_path: Path, capsys) -> None:
    out = tmp_path / "rep"
    argv = [
        "--estimate",
        str(bags["ekf"]),
        "--estimate",
        str(bags["ekf_imu"]),
        "--truth",
        str(bags["sim"]),
        "--out",
        str(out),
        "--params",
        str(PARAMS),
    ]
    assert report_cli.main(argv) == 0
    text = (out / "report.txt").read_text()
    assert "seed Table 7" in text and "3-sigma check" in text
    assert (out / "ekf_imu_position.png").is_file()
    capsys.readouterr()
    assert (
        report_cli.main(
            ["--estimate", str(tmp_path / "none"), "--truth", str(bags["sim"]), "--out", str(out)]
        )
        == 2
    )
    assert "is not a directory" in capsys.readouterr().err
    assert report_cli.main(["--truth", str(bags["sim"])]) == 2
    assert "required" in capsys.readouterr().err
    assert report_cli.main(["--monte-carlo", "0"]) == 2
    assert "must be >= 1" in capsys.readouterr().err


def test_demo_report(bags: dict[str, Path], tmp_path: Path) -> None:
    res = demo_report(bags["ekf_imu"], tmp_path / "demo", truth_bag=bags["sim"], t_min=1.0)
    assert res.ok and res.reason == "" and "3-sigma check: PASS" in res.text
    assert res.report is not None and set(res.report.errors) == {"glsdc", "ekf_imu"}
    assert (tmp_path / "demo" / "report.txt").read_text().startswith("Navigation accuracy")
    assert any(f.name == "ekf_imu_biases.png" for f in res.files)
    strict = demo_report(
        bags["ekf_imu"], tmp_path / "d2", truth_bag=bags["sim"], t_min=1.0, min_within=1.0 + 1e-9
    )
    assert not strict.ok and "outside 3 sigma too often" in strict.reason
    missing = demo_report(bags["ekf_imu"], tmp_path / "d3")  # no truth in that bag
    assert not missing.ok and "fewer than 2" in missing.reason and missing.report is None


def test_nees_interval_matches_chi_square() -> None:
    lo, hi = nees_interval(6, 20)
    assert lo == pytest.approx(chi2.ppf(0.025, 120) / 20)
    assert hi == pytest.approx(chi2.ppf(0.975, 120) / 20)
    assert lo < 6 < hi


def test_monte_carlo_on_the_flyaround() -> None:
    cfg = EstimatorConfig.from_ros_yaml(PARAMS)
    res = run_monte_carlo("flyaround", [0, 1], cfg)
    assert set(res.nees) == {"ekf", "ekf_imu"}
    for r in res.nees.values():
        assert r.runs == 2 and r.dof == 6 and r.inside, r
        assert r.interval == pytest.approx(nees_interval(6, 2))
    ten = {s: res.band_rms[s]["10"] for s in ("glsdc", "ekf", "ekf_imu")}
    assert ten["ekf"][0] < 0.5 * ten["glsdc"][0] and ten["ekf_imu"][1] < 0.5 * ten["glsdc"][1]
    # GLSDC errors sit on its predicted sigma.
    assert res.band_rms["glsdc"]["10"][0] == pytest.approx(
        res.band_sigma["glsdc"]["10"][0], rel=0.15
    )
    assert res.bias_error_at == {}  # the 9 s run ends before t = 40 s
    assert res.glsdc_iterations_le10 > 0.99
    text = format_monte_carlo(res)
    assert "95 % interval" in text and "flyaround" in text


def test_a_prepared_seed_runs_again_with_the_same_results() -> None:
    """A sweep simulates a seed once and runs it through many settings: a run must leave
    the simulated world as it was, and pooling gives the Monte Carlo's own result."""
    cfg = EstimatorConfig.from_ros_yaml(PARAMS)
    prepared = prepare_seed("flyaround", 0)
    first, _ = run_seed(prepared, cfg, ("ekf",))
    looser, _ = run_seed(prepared, cfg.with_updates(q_velocity=1.0), ("ekf",))
    again, _ = run_seed(prepared, cfg, ("ekf",))
    assert set(first) == {"ekf", "glsdc"}
    for source in first:
        for a, b in zip(first[source], again[source], strict=True):
            assert (a is None and b is None) or np.array_equal(a, b)
    assert not np.array_equal(first["ekf"].dp, looser["ekf"].dp)
    pooled = pool_runs("flyaround", [0], [first], prepared.world, ("ekf",), {"ekf": 0.0})
    direct = run_monte_carlo("flyaround", [0], cfg, modes=("ekf",))
    assert pooled.nees == direct.nees
    np.testing.assert_equal(pooled.band_rms, direct.band_rms)  # NaN for the empty bands
    assert pooled.within_3sigma == direct.within_3sigma
