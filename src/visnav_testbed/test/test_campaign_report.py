"""The campaign report's statistics, from rows with known values."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from scipy.stats import t as student_t
from visnav_testbed.accuracy import nees_interval
from visnav_testbed.campaign_report import (
    _ellipse,
    mean_interval,
    summarize_rows,
    wilson_interval,
    write_report,
)
from visnav_testbed.errors import CampaignError
from visnav_testbed.store import ResultStore, iter_rows, schema_for, stored_keys


def test_mean_interval_is_the_student_t_interval() -> None:
    m, lo, hi = mean_interval([1.0, 2.0, 3.0, 4.0])
    half = student_t.ppf(0.975, 3) * np.std([1, 2, 3, 4], ddof=1) / 2.0
    assert m == 2.5 and lo == pytest.approx(2.5 - half) and hi == pytest.approx(2.5 + half)
    one = mean_interval([7.0])
    assert one[0] == 7.0 and math.isnan(one[1]) and math.isnan(one[2])
    with pytest.raises(CampaignError, match="at least one value"):
        mean_interval([])


def test_wilson_interval_known_values() -> None:
    # 8 of 10: centre (0.8 + z²/20) / (1 + z²/10), the textbook [0.490, 0.943]
    lo, hi = wilson_interval(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-4) and hi == pytest.approx(0.9433, abs=1e-4)
    assert wilson_interval(0, 5)[0] == 0.0 and wilson_interval(5, 5)[1] == 1.0
    with pytest.raises(CampaignError, match="successes <= n"):
        wilson_interval(3, 2)


def _row(seed: int, pos: float, n: int, nees: list[float], mode: str = "ekf") -> dict:
    row = {
        "case_key": f"k{mode}{seed}",
        "kind": "open_loop",
        "scenario": "approach",
        "setting": "",
        "mode": mode,
        "seed": seed,
        "ok": True,
        "wall_s": 1.0,
        "pos_rms": pos,
        "att_rms_deg": pos / 10,
        "nees_mean": float(np.mean(nees)),
        "nees_epoch": np.arange(len(nees), dtype=np.int32) + 100,
        "nees": np.asarray(nees, dtype=np.float32),
        "within3_n": 5,
        "within3_total": 6,
        "b10_n": n,
        "b10_pos_rms": pos,
        "b10_att_rms_deg": pos / 10,
        "b10_pos_sigma": 1.0,
        "b10_att_sigma_deg": 0.1,
    }
    return row


def test_bands_pool_and_ci_over_seeds_and_nees_over_common_epochs() -> None:
    rows = [
        _row(0, 1.0, 100, [4.0, 6.0, 8.0]),
        _row(1, 2.0, 300, [6.0, 6.0]),  # estimated only the first two common epochs
        {**_row(2, 0.0, 0, [1.0]), "ok": False, "error_type": "E", "error_message": "boom"},
    ]
    (g,) = summarize_rows(rows)
    assert (g.runs, g.failed) == (2, 1) and g.errors == [(2, "E", "boom")]
    pos, att = g.bands["10"]
    assert pos.seeds == 2 and pos.mean == 1.5
    assert pos.pooled == pytest.approx(math.sqrt((100 * 1.0 + 300 * 4.0) / 400))
    assert pos.sigma == pytest.approx(1.0) and att.mean == pytest.approx(0.15)
    assert g.nees is not None and g.nees.epochs == 2  # epochs 100, 101: both runs
    assert g.nees.value == pytest.approx(((4 + 6) / 2 + (6 + 6) / 2) / 2)
    assert g.nees.interval == pytest.approx(nees_interval(6, 2))
    assert g.within_3sigma == pytest.approx(10 / 12)
    assert [w[0] for w in g.worst] == [1, 0]  # the larger position RMS first


def test_docking_rows_give_the_success_rate_and_dispersion(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    store = ResultStore(tmp_path, "closed_loop", batch_rows=7)
    for k in range(20):
        y, z = rng.normal(0, [0.02, 0.01])
        store.add(
            {
                "case_key": f"d{k}",
                "kind": "closed_loop",
                "scenario": "dock",
                "setting": "",
                "mode": "ekf_imu",
                "seed": k,
                "ok": True,
                "wall_s": 2.0,
                "captured": k % 4 != 0,
                "contact": True,
                "closing_speed_m_s": 0.05 + 0.001 * k,
                "lateral_miss_m": math.hypot(y, z),
                "miss_y_m": y,
                "miss_z_m": z,
                "misalignment_deg": 0.5,
                "time_s": 100.0 + k,
                "outcome": "captured" if k % 4 else "outside the envelope",
            }
        )
    assert not store.add({"case_key": "d3", "kind": "closed_loop"})  # stored once only
    store.flush()
    assert len(stored_keys(tmp_path)) == 20 and store.duplicates == 1
    pq.write_table(
        pa.table(
            {
                "case_key": [f"d{k}" for k in range(20)],
                "scenario": ["dock"] * 20,
                "setting": [""] * 20,
                "mode": ["ekf_imu"] * 20,
            }
        ).replace_schema_metadata(
            {"name": "dock-mc", "kind": "closed_loop"}
        ),
        tmp_path / "cases.parquet",
    )
    summary, files = write_report(tmp_path)
    (g,) = summary.groups
    d = g.docking
    assert d is not None and (d.runs, d.captured) == (20, 15)
    assert d.interval == pytest.approx(wilson_interval(15, 20))
    assert d.miss_yz_m.shape == (20, 2) and d.closing_speed_m_s.size == 20
    text = files[0].read_text()
    assert "75.0 % [" in text and "dock-mc" in text
    assert any(f.name.startswith("docking_dock") for f in files)


def test_the_miss_ellipse_holds_its_share_of_points() -> None:
    rng = np.random.default_rng(1)
    pts = rng.multivariate_normal([0.1, -0.2], [[4e-4, 1e-4], [1e-4, 1e-4]], 4000)
    ex, _ = _ellipse(pts, 0.95)
    cov = np.cov(pts.T)
    d = pts - pts.mean(axis=0)
    inside = np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d) <= -2 * math.log(0.05)
    assert inside.mean() == pytest.approx(0.95, abs=0.01)
    assert np.mean(ex) == pytest.approx(pts[:, 0].mean(), abs=1e-3)


def test_store_refuses_bad_rows_and_keeps_files_whole(tmp_path: Path) -> None:
    with pytest.raises(CampaignError, match="no result schema"):
        schema_for("bogus")
    with pytest.raises(CampaignError, match="batch_rows"):
        ResultStore(tmp_path, "open_loop", batch_rows=0)
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / ".tmp-part-1.parquet").write_bytes(b"half")
    store = ResultStore(tmp_path, "open_loop")
    assert not list((tmp_path / "results").glob(".tmp-*"))  # an unfinished part is removed
    store.add({"case_key": "a", "seed": "not an int"})
    with pytest.raises(CampaignError, match="does not fit the schema"):
        store.flush()
    assert list(iter_rows(tmp_path)) == []
    with pytest.raises(CampaignError, match="holds no rows"):
        write_report(tmp_path)
