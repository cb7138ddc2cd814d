"""Tests of the calibration file: round trips of every model and refusal of bad files."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from visnav_driver.calibration import (
    Calibration,
    CalibrationError,
    LinearCalibration,
    RadialSigma,
    RangeDependentCalibration,
    fit_chebyshev,
    fit_local,
    fit_traditional,
    fit_two_step,
    known_models,
    load_calibration,
    save_calibration,
)

F = 0.01


def _models() -> list[Calibration]:
    rng = np.random.default_rng(21)
    v = rng.uniform(-0.7, 0.7, (3000, 2))
    yz = 0.0143 * v + 1e-4 * np.column_stack((np.sin(9 * v[:, 0]), np.cos(8 * v[:, 1])))
    sig = RadialSigma((3.0e-6, 8.8e-3, 8.0e-2))
    prov = {"data": "synthetic", "seed": "21"}
    cheb = fit_chebyshev(v, yz, 8, F, sigma=sig, provenance=prov)
    return [
        LinearCalibration(F, (0.0143, 0.0141), (0.0004, 0.0517), sig, prov),
        fit_traditional(v, yz, F, sigma=sig, provenance=prov),
        cheb,
        fit_local(v, yz, F, grid=(6, 5), sigma=sig, provenance=prov),
        fit_two_step(v, yz, F, order=8, grid=(4, 4), sigma=sig, provenance=prov),
        RangeDependentCalibration([2.0, 30.0], [cheb, cheb], 10.0, sig, prov),
    ]


@pytest.fixture(scope="module")
def models() -> list[Calibration]:
    return _models()


def test_every_model_round_trips_exactly(models: list[Calibration], tmp_path: Path) -> None:
    assert {m.model_name for m in models} == set(known_models())
    v = np.random.default_rng(1).uniform(-0.7, 0.7, (500, 2))
    for cal in models:
        path = tmp_path / f"{cal.model_name}.json"
        save_calibration(cal, path)
        back = load_calibration(path, focal_length=F)
        assert type(back) is type(cal)
        assert back.provenance == {"data": "synthetic", "seed": "21"}
        assert back.sigma == cal.sigma
        assert back.n_coefficients == cal.n_coefficients
        np.testing.assert_array_equal(back.apply(v), cal.apply(v))
        np.testing.assert_array_equal(back.in_domain(v), cal.in_domain(v))
        doc = json.loads(path.read_text())
        assert doc["format"] == "visnav-calibration" and doc["version"] == 1
        assert doc["model"] == cal.model_name and doc["focal_length"] == F


def _doc(models: list[Calibration], name: str, tmp_path: Path) -> dict[str, Any]:
    cal = next(m for m in models if m.model_name == name)
    path = tmp_path / "c.json"
    save_calibration(cal, path)
    doc: dict[str, Any] = json.loads(path.read_text())
    return doc


@pytest.mark.parametrize(
    ("model", "edit", "match"),
    [
        ("linear", lambda d: d.update(format="other"), "'format' must be 'visnav-calibration'"),
        ("linear", lambda d: d.update(version=2), "unsupported calibration file version 2"),
        ("linear", lambda d: d.update(model="spline"), "unknown calibration model 'spline'"),
        ("linear", lambda d: d.pop("sigma"), "missing 'sigma'"),
        ("linear", lambda d: d.update(focal_length=-1.0), "'focal_length' must be > 0 m"),
        ("linear", lambda d: d["params"].pop("scale"), "lack 'scale'"),
        ("chebyshev", lambda d: d["params"].update(order=9), r"'coefficients_y' must have shape"),
        ("chebyshev", lambda d: d["params"]["coefficients_z"].__setitem__(0, "x"), "not numeric"),
        ("chebyshev", lambda d: d["params"].update(order=2.5), "'order' must be an integer"),
        ("chebyshev", lambda d: d["params"]["domain"].update(hi=[-1, -1]), "must exceed lo"),
        ("local", lambda d: d["params"].update(grid=[7, 5]), "local coefficients must be|shape"),
        ("two_step", lambda d: d["params"].pop("local"), "need a 'local' object"),
        ("traditional", lambda d: d["params"]["names"].reverse(), "'names' must be"),
        ("range_dependent", lambda d: d["params"].update(ranges=[3.0]), "must have shape"),
    ],
)
def test_malformed_files_are_refused(
    models: list[Calibration], tmp_path: Path, model: str, edit: Any, match: str
) -> None:
    doc = _doc(models, model, tmp_path)
    edit(doc)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(CalibrationError, match=match):
        load_calibration(path)


def test_non_finite_coefficients_are_refused(models: list[Calibration], tmp_path: Path) -> None:
    doc = _doc(models, "chebyshev", tmp_path)
    text = json.dumps(doc).replace(str(doc["params"]["coefficients_y"][3]), "NaN", 1)
    path = tmp_path / "nan.json"
    path.write_text(text)
    with pytest.raises(CalibrationError, match="'coefficients_y' holds non-finite values"):
        load_calibration(path)


def test_mismatched_focal_length_is_refused(models: list[Calibration], tmp_path: Path) -> None:
    path = tmp_path / "c.json"
    save_calibration(models[0], path)
    with pytest.raises(CalibrationError, match=r"focal_length 0.01 m in the file does not match"):
        load_calibration(path, focal_length=0.012)


def test_unreadable_files_are_refused(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match="cannot read calibration file"):
        load_calibration(tmp_path / "missing.json")
    junk = tmp_path / "junk.json"
    junk.write_text("{not json")
    with pytest.raises(CalibrationError, match="not a JSON calibration file"):
        load_calibration(junk)
    junk.write_text("[1, 2]")
    with pytest.raises(CalibrationError, match="expected a JSON object, got list"):
        load_calibration(junk)
    with pytest.raises(CalibrationError, match="cannot write calibration file"):
        save_calibration(LinearCalibration(F, 1.0), tmp_path / "no" / "dir.json")
