"""The report's figures: errors against range on log axes, the run summary, Table 7 bars.

Built from synthetic errors with known statistics (no bag needed): the moving RMS is
checked against known values, and every figure is written as a PNG whose axes are what
the report promises (range decreasing left to right on a log axis, log error axes).
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib.pyplot as plt  # the Agg backend: conftest sets MPLBACKEND
import numpy as np
import pytest
from visnav_estimator.report import (
    AccuracyReport,
    TrackErrors,
    accuracy_rows,
    moving_rms,
    plot_errors_vs_range,
    plot_report,
    plot_summary,
    plot_table7,
)

from visnav_estimator import report

PNG = b"\x89PNG\r\n\x1a\n"


def _errors(seed: int, twist: bool) -> TrackErrors:
    """A 60 s approach-like run: range 66 m -> 2.5 m, sigma shrinking with range."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 60.0, 0.04)
    tau = t / 60.0
    r = 66.0 - 63.5 * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)
    sp = np.column_stack([1e-3 * r**2] * 3)
    sth = np.column_stack([2e-5 * r] * 3)
    dv = sv = dw = sw = None
    if twist:
        sv, sw = 0.5 * sp, 0.5 * sth
        dv, dw = sv * rng.standard_normal(sv.shape), sw * rng.standard_normal(sw.shape)
    return TrackErrors(t, r, sp * rng.standard_normal(sp.shape), sp,
                       sth * rng.standard_normal(sth.shape), sth, dv, sv, dw, sw)


def test_moving_rms_known_values() -> None:
    t = np.arange(10, dtype=np.float64)
    x = np.column_stack([np.full(10, 2.0), np.arange(10, dtype=np.float64)])
    out = moving_rms(t, x, window=2.0)  # samples k-1, k, k+1
    assert out.shape == x.shape
    np.testing.assert_allclose(out[:, 0], 2.0)
    assert out[5, 1] == pytest.approx(math.sqrt((16 + 25 + 36) / 3))
    assert out[0, 1] == pytest.approx(math.sqrt(1 / 2))  # the window is cut at the ends
    y = np.array([1.0, np.nan, 3.0])
    assert moving_rms(np.arange(3.0), y, window=4.0)[1] == pytest.approx(math.sqrt(5.0))


def test_range_figure_has_decreasing_log_range_and_log_errors(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    e = _errors(1, twist=False)
    seen: list[object] = []
    real_savefig = plt.Figure.savefig

    def keep(fig: plt.Figure, *args: object, **kw: object) -> None:
        seen.append(fig)
        real_savefig(fig, *args, **kw)

    monkeypatch.setattr(plt.Figure, "savefig", keep)
    path = plot_errors_vs_range(tmp_path / "p.png", "t", e,
                                [("position", e.dp, e.sp, ("x", "y", "z"), "m", 1.0)])
    assert path.read_bytes()[:8] == PNG
    (fig,) = seen
    axes = fig.axes
    assert len(axes) == 3
    for ax in axes:
        assert ax.get_xscale() == "log" and ax.get_yscale() == "log"
        left, right = ax.get_xlim()
        assert left > 60.0 and right < 2.5 and left > right  # 66 m on the left, 2.5 on the right
        lo, hi = ax.get_ylim()
        # the limits follow the envelopes after the start: 3 sigma at 66 m fits, and the
        # smallest sigma (at 2.5 m, 6.25e-3) is well inside
        assert hi >= 3 * 1e-3 * 65.0**2 and lo < 6.25e-3


def test_summary_and_table7(tmp_path: Path) -> None:
    errors = {"glsdc": _errors(2, twist=False), "ekf_imu": _errors(3, twist=True)}
    path = plot_summary(tmp_path / "s.png", "summary", errors)
    assert path.read_bytes()[:8] == PNG
    rows = accuracy_rows(errors)
    assert [r.band for r in rows] == ["60", "30", "10", "5", "dock"]
    path = plot_table7(tmp_path / "t7.png", rows, "Table 7")
    assert path.read_bytes()[:8] == PNG


def test_plot_report_writes_the_new_figures(tmp_path: Path) -> None:
    errors = {"glsdc": _errors(4, twist=False), "ekf": _errors(5, twist=True),
              "ekf_imu": _errors(6, twist=True)}
    rows = accuracy_rows(errors)
    rep = AccuracyReport(rows, {s: 1.0 for s in errors}, True, "", errors)
    files = plot_report(rep, [], tmp_path)
    names = [f.name for f in files]
    assert names[0] == "table7.png"
    assert {"glsdc_pose_vs_range.png", "ekf_pose_vs_range.png", "ekf_twist_vs_range.png",
            "ekf_summary.png", "ekf_imu_summary.png", "ekf_imu_twist_vs_range.png",
            "glsdc_position.png", "ekf_imu_rate.png"} <= set(names)
    assert "glsdc_summary.png" not in names and "glsdc_twist_vs_range.png" not in names
    for f in files:
        assert f.read_bytes()[:8] == PNG
    assert set(report.SOURCE_COLOURS) == set(report.SOURCES)
