"""Tests of visnav-calibrate on a small simulated lab data set."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from visnav_driver.calibrate_cli import main, noise_floor, operational_sigma
from visnav_driver.calibration import (
    TwoStepCalibration,
    fit_chebyshev,
    fit_linear,
    load_calibration,
)
from visnav_driver.calibration.dataset import LabDataset, read_dataset


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from visnav_sim.lab import main as lab_main

    out = tmp_path_factory.mktemp("lab")
    assert lab_main(["--out", str(out / "d"), "--step", "2.5", "--seed", "5"]) == 0
    return out / "d"


def test_fit_writes_a_loadable_calibration_and_plots(
    lab: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "cal.json"
    args = ["--data", str(lab / "calibration.csv"), "--out", str(out), "--order", "10",
            "--grid", "4x4", "--sweep", "5:8", "--plots", str(tmp_path / "png")]
    assert main(args) == 0
    text = capsys.readouterr().out
    for word in ("traditional", "chebyshev 10", "two_step 10+4x4/3", "noise floor",
                 "order sweep", "sweep minimum at order", "sigma(r) =", "1 in"):
        assert word in text
    cal = load_calibration(out, focal_length=0.01)
    assert isinstance(cal, TwoStepCalibration)
    assert cal.global_map.order == 10 and cal.local_map.grid == (4, 4)
    doc = json.loads(out.read_text())
    assert doc["provenance"]["tool"].startswith("visnav-calibrate")
    assert doc["provenance"]["data"] == str(lab / "calibration.csv")
    val = read_dataset(lab / "validation.csv")
    err = cal.apply(val.v) - val.yz
    assert np.sqrt(np.mean(err**2)) < 1e-4  # well below the 6e-4 m of the raw linear map
    assert cal.sigma(np.array([0.0]))[0] > 0 and cal.sigma(np.array([0.009]))[0] > 1e-6
    pngs = sorted(p.name for p in (tmp_path / "png").iterdir())
    assert pngs == ["order_sweep.png", "residuals_chebyshev.png", "residuals_traditional.png",
                    "residuals_two_step.png", "sigma_r.png"]
    assert all((tmp_path / "png" / p).stat().st_size > 1000 for p in pngs)


def test_bag_input_and_check(lab: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cheb.json"
    args = ["--data", str(lab / "lab_bag"), "--out", str(out), "--model", "chebyshev",
            "--order", "8", "--no-sweep"]
    assert main(args) == 0
    capsys.readouterr()
    assert main(["--check", str(out), "--validation", str(lab / "validation.csv")]) == 0
    report = capsys.readouterr().out
    assert "chebyshev calibration, f = 0.01 m, 90 coefficients" in report
    assert main(["--check", str(out), "--focal-length", "0.02"]) == 2
    assert "does not match the expected 0.02 m" in capsys.readouterr().err


def test_range_dependent_from_two_sets(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from visnav_sim.lab import main as lab_main

    for r in ("2", "20"):
        assert lab_main(["--out", str(tmp_path / r), "--step", "3", "--range", r,
                         "--pupil-offset", "0.01", "--no-bag"]) == 0
    out = tmp_path / "rd.json"
    args = ["--data", str(tmp_path / "20" / "calibration.csv"),
            "--data", str(tmp_path / "2" / "calibration.csv"),
            "--out", str(out), "--model", "chebyshev", "--order", "8", "--no-sweep"]
    assert main(args) == 0
    cal = load_calibration(out)
    assert cal.model_name == "range_dependent"
    assert list(cal.ranges) == [2.0, 20.0]  # type: ignore[attr-defined]
    for member in cal.members:  # type: ignore[attr-defined]
        assert member.sigma.coefficients != (2.0e-5,)  # each set carries its own sigma(r)
    capsys.readouterr()


def test_refusals_and_exit_codes(
    lab: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "visnav-calibration", "version": 7}')
    assert main(["--check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("visnav-calibrate: ") and "unsupported calibration file version 7" in err
    assert err.count("\n") == 1
    assert main(["--data", str(lab / "calibration.csv")]) == 2
    assert "--data and --out are required" in capsys.readouterr().err
    assert main(["--data", str(tmp_path / "none.csv"), "--out", str(tmp_path / "o.json")]) == 2
    assert "no validation set given" in capsys.readouterr().err
    args = ["--data", str(lab / "calibration.csv"), "--out", str(tmp_path / "no" / "c.json"),
            "--model", "traditional", "--no-sweep"]
    assert main(args) == 1
    assert "cannot write calibration file" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    assert "visnav-calibrate" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exc:
        main(["--grid", "ax"])
    assert exc.value.code == 2


def _dataset(v: np.ndarray, yz: np.ndarray, sigma: float, n: float) -> LabDataset:
    m = v.shape[0]
    return LabDataset(
        "t", 0.01, yz, v, np.full((m, 2), sigma), np.full(m, n), np.full(m, np.nan),
        np.full((m, 2), np.nan),
    )


def test_noise_floor_and_operational_sigma_by_hand() -> None:
    rng = np.random.default_rng(8)
    v = rng.uniform(-0.7, 0.7, (400, 2))
    scale, offset = np.array([0.014, 0.012]), np.array([0.0004, 0.0517])
    yz = (v - offset) * scale
    lin = fit_linear(v, yz, 0.01)
    np.testing.assert_allclose(lin.scale, scale, rtol=1e-12)
    np.testing.assert_allclose(lin.offset, offset, atol=1e-12)
    ref = fit_chebyshev(v, yz, 1, 0.01)
    cal = _dataset(v, yz, 1e-3, 200.0)
    # floor = sqrt(mean(‖J σ‖²)/2) with J = diag(scale), σ = 1e-3 on both axes
    expected = 1e-3 * np.sqrt(0.5 * np.sum(scale**2))
    assert np.isclose(noise_floor(ref, cal), expected, rtol=1e-9)
    assert noise_floor(ref, _dataset(v, yz, np.nan, 1.0)) is None
    # one-sample validation: sigma(r) is the residual size, here a constant 3e-6 m
    res = np.full((400, 2), 3e-6)
    sig = operational_sigma(ref, _dataset(v, yz, np.nan, 1.0), res, order=0)
    np.testing.assert_allclose(sig.coefficients, [3e-6], rtol=1e-9)
    # means of 4 samples with known sigma: add (1 − 1/4) ‖J σ‖² per point
    sig4 = operational_sigma(ref, _dataset(v, yz, 1e-3, 4.0), res, order=0)
    extra = 0.75 * 1e-6 * np.sum(scale**2)
    np.testing.assert_allclose(sig4.coefficients, [np.sqrt(0.5 * (2 * 9e-12 + extra))], rtol=1e-9)
