"""Tests of the calibration data-set reader (CSV and bag, docs/calibration.md)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from visnav_driver.calibration import CalibrationError
from visnav_driver.calibration.dataset import read_bag, read_csv, read_dataset

USER_CSV = """# format: visnav-lab-dataset
# version: 1
# focal_length_m: 0.0125
# operator: lab bench 2
v_z,v_y,z_m,y_m,sigma_v_y,sigma_v_z,n_samples
0.05,0.10,0.0001,-0.002,0.001,0.002,100
-0.20,0.30,0.004,-0.006,0.001,0.001,100
0.00,0.00,0.0,0.0,0.0005,0.0005,50
"""


def test_user_csv_columns_by_name(tmp_path: Path) -> None:
    path = tmp_path / "mine.csv"
    path.write_text(USER_CSV)
    ds = read_csv(path)
    assert ds.name == "mine" and ds.focal_length == 0.0125 and len(ds) == 3
    np.testing.assert_array_equal(ds.v[1], [0.30, -0.20])
    np.testing.assert_array_equal(ds.yz[1], [-0.006, 0.004])
    assert ds.metadata["operator"] == "lab bench 2"
    assert np.all(np.isnan(ds.range_m)) and np.all(np.isnan(ds.angles_deg))
    w = ds.weights()
    assert w is not None
    np.testing.assert_allclose(w[0], [100 / 0.001**2, 100 / 0.002**2])
    np.testing.assert_allclose(ds.radius[1], np.hypot(0.006, 0.004))
    assert read_csv(path, focal_length=0.02).focal_length == 0.02


def test_minimal_csv_has_equal_weights(tmp_path: Path) -> None:
    path = tmp_path / "min.csv"
    path.write_text("y_m,z_m,v_y,v_z\n0.001,0.002,0.1,0.2\n0.0,0.0,0.0,0.05\n")
    ds = read_csv(path, focal_length=0.01)
    assert ds.weights() is None and not ds.has_sigma
    np.testing.assert_array_equal(ds.n_samples, [1.0, 1.0])


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("# format: other\ny_m,z_m,v_y,v_z\n1,2,3,4\n", "format must be 'visnav-lab-dataset'"),
        ("# focal_length_m: 0.01\ny_m,z_m,v_y\n1,2,3\n", r"lacks column\(s\) \['v_z'\]"),
        ("# focal_length_m: 0.01\ny_m,z_m,v_y,v_z\n1,2,x,4\n", "non-numeric value"),
        ("# focal_length_m: 0.01\ny_m,z_m,v_y,v_z\n1,2,3,4\n1,2,3\n", "data row 2 does not have 4"),
        ("y_m,z_m,v_y,v_z\n1,2,3,4\n", "no focal length"),
        ("# focal_length_m: 0.01\ny_m,z_m,v_y,v_z,sigma_v_y\n1,2,3,4,-1\n", "must be > 0 or NaN"),
        ("# focal_length_m: 0.01\ny_m,z_m,v_y,v_z,n_samples\n1,2,3,4,0\n", "n_samples of test"),
        ("# focal_length_m: 0.01\ny_m,z_m,v_y,v_z\n1,2,nan,4\n", "v_y/v_z of test point 0"),
        ("# focal_length_m: 0.01\ny_m,y_m,v_y,v_z\n1,2,3,4\n", "duplicate column names"),
        ("# focal_length_m: 0.01\n", "no column-name line"),
        ("# focal_length_m: 0.01\ny_m,z_m,v_y,v_z\n", "no data rows"),
    ],
)
def test_malformed_csv_is_refused(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(CalibrationError, match=match):
        read_csv(path)


def test_lab_bag_and_csv_agree(tmp_path: Path) -> None:
    from visnav_sim.lab import main as lab_main

    out = tmp_path / "lab"
    assert lab_main(["--out", str(out), "--step", "4", "--seed", "9"]) == 0
    for name in ("calibration", "validation"):
        from_csv = read_dataset(out / f"{name}.csv")
        from_bag = read_dataset(out / "lab_bag", name)
        assert from_bag.focal_length == from_csv.focal_length == 0.01
        for key in ("yz", "v", "sigma_v", "n_samples", "range_m", "angles_deg"):
            np.testing.assert_array_equal(getattr(from_bag, key), getattr(from_csv, key))
    with pytest.raises(CalibrationError, match="no topic '/visnav/lab/other'"):
        read_bag(out / "lab_bag", "other")
    with pytest.raises(CalibrationError, match="cannot read data-set bag"):
        read_bag(tmp_path / "missing_bag")
    with pytest.raises(CalibrationError, match="cannot read data set"):
        read_csv(tmp_path / "missing.csv")
