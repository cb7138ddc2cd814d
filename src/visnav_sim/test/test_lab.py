"""Tests of the simulated calibration lab (seed §3.1) and visnav-sim-lab."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from visnav_msgs_py.bag import BagReader
from visnav_msgs_py.cdr import deserialize
from visnav_sim.errors import SensorModelError
from visnav_sim.lab import (
    COLUMNS,
    LabSettings,
    apparent_image_points,
    image_points,
    main,
    run_lab,
    table_grid,
)
from visnav_sim.psd import TrueDistortion
from visnav_sim.scenario import load_scenario


@pytest.fixture(scope="module")
def distortion() -> TrueDistortion:
    return TrueDistortion.from_scenario(load_scenario("approach"))


def test_grid_covers_the_field_with_about_6635_points() -> None:
    grid = table_grid(math.pi / 4, 0.99)
    assert 6500 <= grid.shape[0] <= 6800
    off = np.degrees(np.arccos(np.cos(np.radians(grid[:, 0])) * np.cos(np.radians(grid[:, 1]))))
    assert off.max() <= 45.0 + 1e-9 and off.max() > 44.0
    shifted = table_grid(math.pi / 4, 0.99, shift=0.5)
    # the validation grid shares no point with the calibration grid
    d = np.abs(shifted[:, None, 0] - grid[None, :200, 0]) + np.abs(
        shifted[:, None, 1] - grid[None, :200, 1]
    )
    assert d.min() > 0.4


def test_image_points_follow_the_colinearity_equations() -> None:
    f = 0.01
    yz = image_points(np.array([[0.0, 0.0], [45.0, 0.0], [0.0, -30.0]]), f)
    # b = (cos el cos az, cos el sin az, sin el); ȳ = −f b_y/b_x, z̄ = −f b_z/b_x
    np.testing.assert_allclose(yz, [[0, 0], [-f, 0], [0, f * math.tan(math.radians(30))]],
                               atol=1e-16)
    # an offset pupil sees the far field unchanged and a near beacon moved by ~d sinθ/ρ
    az_el = np.array([[30.0, 0.0]])
    far = apparent_image_points(az_el, f, 1e9, 0.01)
    near = apparent_image_points(az_el, f, 2.0, 0.01)
    np.testing.assert_allclose(far, image_points(az_el, f), atol=1e-15)
    assert abs(near[0, 0] - far[0, 0]) > 1e-5


def test_statistics_of_the_averaged_samples(distortion: TrueDistortion) -> None:
    settings = LabSettings(step_deg=2.0, samples=200)
    cal, val = run_lab(distortion, settings, seed=3)
    yz = np.column_stack((cal.y, cal.z))
    v_true = distortion.voltages(yz)
    sig = distortion.voltage_sigma(yz)
    # mean error ~ N(0, σ/√200): normalized RMS ≈ 1
    z = (np.column_stack((cal.v_y, cal.v_z)) - v_true) / (sig / math.sqrt(200))[:, None]
    assert abs(np.sqrt(np.mean(z * z)) - 1.0) < 0.05
    # sample sigma: E[s²] = σ² and its spread is that of chi(199)
    ratio = np.column_stack((cal.sigma_v_y, cal.sigma_v_z)) / sig[:, None]
    assert abs(np.mean(ratio**2) - 1.0) < 0.01
    assert abs(np.std(ratio) - 1.0 / math.sqrt(2 * 199)) < 0.01
    # sigma grows ~3x from centre to edge (seed Figure 11)
    r = np.hypot(cal.y, cal.z)
    assert 2.5 < sig[np.argmax(r)] / sig[np.argmin(r)] < 3.5
    # validation: one sample each, unknown sample sigma, independent points
    assert np.all(val.n_samples == 1) and np.all(np.isnan(val.sigma_v_y))
    assert len(val) > 0.9 * len(cal)


def test_same_seed_same_data_other_seed_other_noise(distortion: TrueDistortion) -> None:
    s = LabSettings(step_deg=3.0)
    a, _ = run_lab(distortion, s, seed=1)
    b, _ = run_lab(distortion, s, seed=1)
    c, _ = run_lab(distortion, s, seed=2)
    np.testing.assert_array_equal(a.table(), b.table())
    assert not np.array_equal(a.v_y, c.v_y)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"step_deg": 0.0}, "step_deg must be in"),
        ({"samples": 1}, "need samples >= 2"),
        ({"range_m": -1.0}, "range_m must be > 0 m"),
        ({"pupil_offset": 20.0, "range_m": 10.0}, "pupil_offset must be in"),
    ],
)
def test_bad_settings_are_refused(kwargs: dict[str, float], match: str) -> None:
    with pytest.raises(SensorModelError, match=match):
        LabSettings(**kwargs)  # type: ignore[arg-type]


def test_cli_writes_csv_and_bag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "lab"
    assert main(["--out", str(out), "--seed", "4", "--step", "3", "--range", "7.5"]) == 0
    text = (out / "calibration.csv").read_text().splitlines()
    assert text[0] == "# format: visnav-lab-dataset" and "# focal_length_m: 0.01" in text
    header = next(line for line in text if not line.startswith("#"))
    assert tuple(header.split(",")) == COLUMNS
    table = np.loadtxt(out / "calibration.csv", delimiter=",", skiprows=text.index(header) + 1)
    assert table.shape[1] == len(COLUMNS)
    np.testing.assert_array_equal(table[:, COLUMNS.index("n_samples")], 200.0)
    np.testing.assert_array_equal(table[:, COLUMNS.index("range_m")], 7.5)
    with BagReader(out / "lab_bag") as bag:
        assert set(bag.topics) == {"/visnav/lab/calibration", "/visnav/lab/validation"}
        msgs = {m.topic: m for m in bag.messages()}
    cloud = deserialize(msgs["/visnav/lab/calibration"].data, "sensor_msgs/msg/PointCloud2")
    assert [fl.name for fl in cloud.fields] == list(COLUMNS)
    rows = np.frombuffer(bytes(cloud.data), dtype="<f8").reshape(-1, len(COLUMNS))
    np.testing.assert_array_equal(rows, table)
    assert cloud.header.frame_id == "calibration;f=0.01"
    assert "calibration points" in capsys.readouterr().out
    # refuses to overwrite, and bad input exits 2 with a one-line reason
    assert main(["--out", str(out)]) == 2
    assert "exists already" in capsys.readouterr().err
    assert main(["--out", str(tmp_path / "x"), "--samples", "1"]) == 2
    assert "need samples >= 2" in capsys.readouterr().err
    assert main(["--out", str(tmp_path / "y"), "--scenario", "nowhere"]) == 2
