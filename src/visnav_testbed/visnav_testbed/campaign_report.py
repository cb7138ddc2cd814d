r"""The campaign report: Table 7 with confidence intervals, NEES tests, worst seeds, docking.

Read from a campaign directory's rows (:mod:`visnav_testbed.store`), one part file at a
time, grouped by (scenario, setting, mode):

* **Table 7 per band** (SPEC §7: 60, 30, 10, 5 m ±10 %, dock = the last 2 s; estimates
  after ``t_min``): each seed's per-axis RMS error, then over the seeds their mean with a
  two-sided 95 % Student-t interval, ``x̄ ± t_{0.975, n−1} s / √n``; beside it the pooled
  RMS of the predicted 1-sigma.
* **NEES** (position+attitude, 6 dof): the run-averaged NEES ``ε̄(t)`` over the ``N``
  seeds at each epoch every seed estimated, its time average, and the two-sided 95 %
  interval ``χ²_{6N}`` / N (:func:`visnav_testbed.accuracy.nees_interval`), with the
  fraction of epochs whose ``ε̄(t)`` lies inside.
* **Worst seeds**: the five largest per-seed position RMS (after ``t_min``).
* 3-sigma containment (overall and through the dropouts), the worst bias error at
  ``bias_time`` over the Table 6 amplitudes, GLSDC solves within 10 iterations.
* **Docking** (closed-loop rows): success rate with its Wilson 95 % interval, the outcomes,
  contact time range, miss spread, worst corridor error and retries per group, histograms
  of the contact conditions, and the lateral miss scatter with its 95 % ellipse
  (``χ²₂(0.95)`` scaled covariance).
* Failed cases: how many, and their first errors.

Outputs: ``report.md`` (the tables) and PNGs, in ``DIR/report`` unless told otherwise.
"""

from __future__ import annotations

import heapq
import math
import re
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pyarrow.parquet as pq
from numpy.typing import NDArray
from scipy.stats import chi2, norm
from scipy.stats import t as student_t

from visnav_testbed.accuracy import BAND_NAMES, nees_interval
from visnav_testbed.errors import CampaignError

__all__ = [
    "AccuracyView",
    "BandStat",
    "CampaignSummary",
    "DockingSummary",
    "GroupSummary",
    "NeesResult",
    "accuracy_view",
    "format_view",
    "mean_interval",
    "summarize_campaign",
    "summarize_rows",
    "wilson_interval",
    "write_report",
]

FloatArray = NDArray[np.float64]

#: Filter modes whose NEES is tested (GLSDC's covariance is a first-order one per epoch).
FILTER_MODES = ("ekf", "ekf_imu")

#: Number of worst seeds listed per group.
WORST = 5


class BandStat(NamedTuple):
    """One band of one group: ``seeds`` per-seed RMS values, their ``mean`` with the
    95 % interval ``[lo, hi]`` (NaN bounds for one seed), the ``pooled`` RMS over all
    estimates, and the pooled RMS ``sigma`` of the predicted 1-sigma (units of the
    column: m or deg)."""

    seeds: int
    mean: float
    lo: float
    hi: float
    pooled: float
    sigma: float


class NeesResult(NamedTuple):
    """Run-averaged NEES of one group.

    Attributes:
        mode: filter mode; runs: seeds pooled; dof: 6; epochs: epochs every run estimated.
        value: time average of the run-averaged NEES after ``t_min``.
        interval: two-sided 95 % interval of the run-averaged NEES.
        fraction_inside: fraction of those epochs whose run average lies inside.
        inside: ``value`` lies inside ``interval``.
    """

    mode: str
    runs: int
    dof: int
    epochs: int
    value: float
    interval: tuple[float, float]
    fraction_inside: float
    inside: bool


class DockingSummary(NamedTuple):
    """Closed-loop outcome of one group: ``captured`` of ``runs`` with the Wilson 95 %
    interval of the success rate, and each contact condition's values over the runs
    that made contact (m/s, m, deg, s)."""

    runs: int
    captured: int
    rate: float
    interval: tuple[float, float]
    closing_speed_m_s: FloatArray
    lateral_miss_m: FloatArray
    miss_yz_m: FloatArray
    misalignment_deg: FloatArray
    time_s: FloatArray
    outcomes: Mapping[str, int] = {}
    worst_corridor_error_m: FloatArray = np.zeros(0)
    retries: int = 0


def mean_interval(values: Sequence[float], probability: float = 0.95) -> tuple[float, float, float]:
    """``(mean, lo, hi)``: the mean of ``values`` and its two-sided Student-t interval
    (NaN bounds for fewer than 2 values).

    Raises:
        CampaignError: no values.
    """
    x = np.asarray(values, dtype=np.float64)
    if x.size == 0:
        raise CampaignError("mean_interval needs at least one value")
    m = float(np.mean(x))
    if x.size < 2:
        return m, math.nan, math.nan
    half = (
        float(student_t.ppf(0.5 + 0.5 * probability, x.size - 1))
        * float(np.std(x, ddof=1))
        / math.sqrt(x.size)
    )
    return m, m - half, m + half


def wilson_interval(successes: int, n: int, probability: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a success rate ``successes / n``.

    Raises:
        CampaignError: ``n`` < 1 or ``successes`` outside ``[0, n]``.
    """
    if n < 1 or not 0 <= successes <= n:
        raise CampaignError(
            f"wilson_interval needs 0 <= successes <= n, n >= 1: {successes!r}, {n!r}"
        )
    z = float(norm.ppf(0.5 + 0.5 * probability))
    p = successes / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass
class _BandAcc:
    pos: list[float] = field(default_factory=list)
    att: list[float] = field(default_factory=list)
    n: int = 0
    pos_ss: float = 0.0
    att_ss: float = 0.0
    pos_sig_ss: float = 0.0
    att_sig_ss: float = 0.0

    def add(self, row: Mapping[str, Any], b: str) -> None:
        n = row.get(f"b{b}_n") or 0
        if n <= 0 or row.get(f"b{b}_pos_rms") is None:
            return
        pos, att = float(row[f"b{b}_pos_rms"]), float(row[f"b{b}_att_rms_deg"])
        self.pos.append(pos)
        self.att.append(att)
        self.n += n
        self.pos_ss += n * pos * pos
        self.att_ss += n * att * att
        self.pos_sig_ss += n * float(row[f"b{b}_pos_sigma"]) ** 2
        self.att_sig_ss += n * float(row[f"b{b}_att_sigma_deg"]) ** 2

    def stats(self) -> tuple[BandStat, BandStat] | None:
        if not self.pos:
            return None
        out = []
        for vals, ss, sig in (
            (self.pos, self.pos_ss, self.pos_sig_ss),
            (self.att, self.att_ss, self.att_sig_ss),
        ):
            m, lo, hi = mean_interval(vals)
            out.append(
                BandStat(len(vals), m, lo, hi, math.sqrt(ss / self.n), math.sqrt(sig / self.n))
            )
        return out[0], out[1]


@dataclass
class GroupSummary:
    """Everything the report says about one (scenario, setting, mode)."""

    scenario: str
    setting: str
    mode: str
    kind: str
    runs: int = 0
    failed: int = 0
    bands: dict[str, tuple[BandStat, BandStat]] = field(default_factory=dict)
    nees: NeesResult | None = None
    within_3sigma: float | None = None
    dropout_within_3sigma: float | None = None
    bias_error_at: FloatArray | None = None
    glsdc_iterations_le10: float | None = None
    worst: list[tuple[int, float, float, float]] = field(default_factory=list)
    errors: list[tuple[int, str, str]] = field(default_factory=list)
    case_s: float = math.nan
    docking: DockingSummary | None = None
    nees_series: tuple[FloatArray, FloatArray] | None = None


@dataclass
class _GroupAcc:
    summary: GroupSummary
    bands: dict[str, _BandAcc] = field(default_factory=lambda: {b: _BandAcc() for b in BAND_NAMES})
    nees_sum: FloatArray = field(default_factory=lambda: np.zeros(0))
    nees_count: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    within: list[int] = field(default_factory=lambda: [0, 0])
    drop: list[int] = field(default_factory=lambda: [0, 0])
    bias: FloatArray | None = None
    bias_runs: int = 0
    glsdc: list[int] = field(default_factory=lambda: [0, 0])
    worst: list[tuple[float, int, float, float]] = field(default_factory=list)
    wall: list[float] = field(default_factory=list)
    dock: list[Mapping[str, Any]] = field(default_factory=list)

    def add(self, row: Mapping[str, Any]) -> None:
        s = self.summary
        if not row.get("ok"):
            s.failed += 1
            if len(s.errors) < 10:
                s.errors.append(
                    (int(row["seed"]), str(row.get("error_type")), str(row.get("error_message")))
                )
            return
        s.runs += 1
        if row.get("wall_s") is not None:
            self.wall.append(float(row["wall_s"]))
        if s.kind == "closed_loop":
            self.dock.append(
                {
                    k: row.get(k)
                    for k in (
                        "captured",
                        "contact",
                        "closing_speed_m_s",
                        "lateral_miss_m",
                        "miss_y_m",
                        "miss_z_m",
                        "misalignment_deg",
                        "time_s",
                        "outcome",
                        "worst_corridor_error_m",
                        "retries",
                    )
                }
            )
            return
        for b in BAND_NAMES:
            self.bands[b].add(row, b)
        ep, ne = row.get("nees_epoch"), row.get("nees")
        if ep is not None and len(ep):
            ep_a = np.asarray(ep, dtype=np.int64)
            top = int(ep_a.max()) + 1
            if top > self.nees_sum.size:
                self.nees_sum = np.r_[self.nees_sum, np.zeros(top - self.nees_sum.size)]
                self.nees_count = np.r_[
                    self.nees_count, np.zeros(top - self.nees_count.size, dtype=np.int64)
                ]
            np.add.at(self.nees_sum, ep_a, np.asarray(ne, dtype=np.float64))
            np.add.at(self.nees_count, ep_a, 1)
        for acc, n, tot in (
            (self.within, "within3_n", "within3_total"),
            (self.drop, "dropout_within3_n", "dropout_within3_total"),
            (self.glsdc, "glsdc_le10", "glsdc_solves"),
        ):
            acc[0] += int(row.get(n) or 0)
            acc[1] += int(row.get(tot) or 0)
        if row.get("bias_err_at") is not None:
            be = np.asarray(row["bias_err_at"], dtype=np.float64)
            self.bias = be if self.bias is None else np.fmax(self.bias, be)
            self.bias_runs += 1
        nm = row.get("nees_mean")
        if row.get("pos_rms") is not None:
            item = (
                float(row["pos_rms"]),
                int(row["seed"]),
                float(row.get("att_rms_deg") or math.nan),
                float(nm) if nm is not None else math.nan,
            )
            if len(self.worst) < WORST:
                heapq.heappush(self.worst, item)
            else:
                heapq.heappushpop(self.worst, item)

    def finish(self, epoch_rate: float | None) -> GroupSummary:
        s = self.summary
        if self.wall:
            s.case_s = float(np.mean(self.wall))
        if s.kind == "closed_loop":
            s.docking = _docking(self.dock) if self.dock else None
            return s
        for b, acc in self.bands.items():
            st = acc.stats()
            if st is not None:
                s.bands[b] = st
        if s.runs and self.nees_count.size:
            common = self.nees_count == s.runs
            if np.any(common):
                avg = self.nees_sum[common] / s.runs
                lo, hi = nees_interval(6, s.runs)
                value = float(np.mean(avg))
                s.nees = NeesResult(
                    s.mode,
                    s.runs,
                    6,
                    int(avg.size),
                    value,
                    (lo, hi),
                    float(np.mean((avg >= lo) & (avg <= hi))),
                    lo <= value <= hi,
                )
                k = np.flatnonzero(common).astype(np.float64)
                s.nees_series = (k / epoch_rate if epoch_rate else k, avg)
        s.within_3sigma = self.within[0] / self.within[1] if self.within[1] else None
        s.dropout_within_3sigma = self.drop[0] / self.drop[1] if self.drop[1] else None
        s.glsdc_iterations_le10 = self.glsdc[0] / self.glsdc[1] if self.glsdc[1] else None
        # the worst bias only when every run lasted until bias_time
        s.bias_error_at = self.bias if self.bias_runs == s.runs else None
        s.worst = [(seed, pos, att, ne) for pos, seed, att, ne in sorted(self.worst, reverse=True)]
        return s


def _docking(rows: Sequence[Mapping[str, Any]]) -> DockingSummary:
    n = len(rows)
    cap = sum(1 for r in rows if r.get("captured"))
    contact = [r for r in rows if r.get("contact") or r.get("closing_speed_m_s") is not None]

    def col(name: str) -> FloatArray:
        return np.array([float(r[name]) for r in contact if r.get(name) is not None])

    yz = np.array(
        [
            [float(r["miss_y_m"]), float(r["miss_z_m"])]
            for r in contact
            if r.get("miss_y_m") is not None and r.get("miss_z_m") is not None
        ]
    ).reshape(-1, 2)
    return DockingSummary(
        n,
        cap,
        cap / n,
        wilson_interval(cap, n),
        col("closing_speed_m_s"),
        col("lateral_miss_m"),
        yz,
        col("misalignment_deg"),
        col("time_s"),
        dict(Counter(str(r["outcome"]) for r in rows if r.get("outcome") is not None)),
        np.array([float(r["worst_corridor_error_m"]) for r in rows
                  if r.get("worst_corridor_error_m") is not None]),
        sum(int(r.get("retries") or 0) for r in rows),
    )


class CampaignSummary(NamedTuple):
    """The report's content: the campaign's name and kind, cases expected / stored /
    rows of other campaigns ignored, the groups in campaign order."""

    name: str
    kind: str
    expected: int
    stored: int
    ignored: int
    groups: list[GroupSummary]


def _epoch_rate(scenario: str) -> float | None:
    try:
        from visnav_sim.scenario import load_scenario

        return float(load_scenario(scenario).sensor.epoch_rate)
    except Exception:
        return None


def summarize_rows(
    rows: Iterable[Mapping[str, Any]], kind: str = "open_loop"
) -> list[GroupSummary]:
    """Group and reduce rows (dicts of the store's columns), in first-seen order."""
    accs: dict[tuple[str, str, str], _GroupAcc] = {}
    for row in rows:
        key = (str(row["scenario"]), str(row.get("setting") or ""), str(row["mode"]))
        if key not in accs:
            accs[key] = _GroupAcc(GroupSummary(*key, kind=kind))
        accs[key].add(row)
    rates: dict[str, float | None] = {}
    out = []
    for (sc, _, _), acc in accs.items():
        if sc not in rates:
            rates[sc] = _epoch_rate(sc)
        out.append(acc.finish(rates[sc]))
    return out


def _iter_case_rows(directory: Path, keys: set[str] | None) -> Iterable[dict[str, Any]]:
    seen: set[str] = set()
    for part in sorted((directory / "results").glob("part-*.parquet")):
        table = pq.read_table(part)
        cols = table.column_names
        arrays = {c: table.column(c) for c in cols}
        for i in range(table.num_rows):
            key = arrays["case_key"][i].as_py()
            if key in seen or (keys is not None and key not in keys):
                continue
            seen.add(key)
            row: dict[str, Any] = {}
            for c in cols:
                v = arrays[c][i]
                if c in ("nees", "nees_epoch"):
                    row[c] = None if not v.is_valid else v.values.to_numpy(zero_copy_only=False)
                else:
                    row[c] = v.as_py()
            yield row


def summarize_campaign(directory: str | Path) -> CampaignSummary:
    """Reduce a campaign directory's rows: those of the campaign last run into it
    (``DIR/cases.parquet``), or every row when that list is missing.

    Raises:
        CampaignError: ``directory`` holds no results.
    """
    d = Path(directory)
    if not (d / "results").is_dir():
        raise CampaignError(f"{str(d)!r} is not a campaign directory (no results/)")
    name, kind, keys = d.name, "open_loop", None
    expected = 0
    order: dict[tuple[str, str, str], int] = {}
    if (d / "cases.parquet").is_file():
        cases = pq.read_table(d / "cases.parquet")
        keys = set(cases.column("case_key").to_pylist())
        for sc, st, m in zip(
            cases.column("scenario").to_pylist(),
            cases.column("setting").to_pylist(),
            cases.column("mode").to_pylist(),
            strict=True,
        ):
            order.setdefault((sc, st, m), len(order))
        expected = len(keys)
        meta = cases.schema.metadata or {}
        name = meta.get(b"name", name.encode()).decode()
        kind = meta.get(b"kind", kind.encode()).decode()
    total_rows = 0
    for part in sorted((d / "results").glob("part-*.parquet")):
        total_rows += pq.read_metadata(part).num_rows
    counted: list[int] = [0]

    def counting(rows: Iterable[dict[str, Any]]) -> Iterable[dict[str, Any]]:
        for r in rows:
            counted[0] += 1
            yield r

    groups = summarize_rows(counting(_iter_case_rows(d, keys)), kind)
    if order:
        groups.sort(key=lambda g: order.get((g.scenario, g.setting, g.mode), len(order)))
    stored = counted[0]
    return CampaignSummary(name, kind, expected or stored, stored, total_rows - stored, groups)


# --------------------------------------------------------------------------- views


class AccuracyView(NamedTuple):
    """One scenario and setting of an open-loop campaign, by source (mode): pooled band
    RMS and predicted 1-sigma ``source -> band -> (position m, attitude deg)``, 3-sigma
    containment, the filters' dropout containment, bias errors and NEES."""

    scenario: str
    setting: str
    runs: int
    band_rms: dict[str, dict[str, tuple[float, float]]]
    band_sigma: dict[str, dict[str, tuple[float, float]]]
    band_ci: dict[str, dict[str, tuple[BandStat, BandStat]]]
    within_3sigma: dict[str, float]
    dropout_within_3sigma: dict[str, float]
    bias_error_at: dict[str, FloatArray]
    nees: dict[str, NeesResult]
    glsdc_iterations_le10: float | None


def accuracy_view(summary: CampaignSummary, scenario: str, setting: str = "") -> AccuracyView:
    """The groups of ``scenario`` / ``setting`` as one :class:`AccuracyView`.

    Raises:
        CampaignError: no such group.
    """
    gs = [g for g in summary.groups if g.scenario == scenario and g.setting == setting]
    if not gs:
        raise CampaignError(f"no results for scenario {scenario!r} setting {setting!r}")
    view = AccuracyView(
        scenario, setting, min(g.runs for g in gs), {}, {}, {}, {}, {}, {}, {}, None
    )
    gl = None
    for g in gs:
        view.band_rms[g.mode] = {b: (p.pooled, a.pooled) for b, (p, a) in g.bands.items()}
        view.band_sigma[g.mode] = {b: (p.sigma, a.sigma) for b, (p, a) in g.bands.items()}
        view.band_ci[g.mode] = dict(g.bands)
        if g.within_3sigma is not None:
            view.within_3sigma[g.mode] = g.within_3sigma
        if g.mode in FILTER_MODES and g.dropout_within_3sigma is not None:
            view.dropout_within_3sigma[g.mode] = g.dropout_within_3sigma
        if g.mode == "ekf_imu" and g.bias_error_at is not None:
            view.bias_error_at[g.mode] = g.bias_error_at
        if g.mode in FILTER_MODES and g.nees is not None:
            view.nees[g.mode] = g.nees
        if g.mode == "glsdc":
            gl = g.glsdc_iterations_le10
    return view._replace(glsdc_iterations_le10=gl)


def _f(x: float, digits: int = 4) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.{digits}g}"


def _mean(x: FloatArray) -> str:
    return _f(float(np.mean(x))) if x.size else "—"


def _cell(st: BandStat) -> str:
    ci = f" [{_f(st.lo)}, {_f(st.hi)}]" if math.isfinite(st.lo) else ""
    return f"{_f(st.mean)}{ci} ({_f(st.sigma)})"


def format_view(view: AccuracyView) -> str:
    """Table 7 of one scenario and setting (Markdown): per band and mode, the mean of the
    per-seed RMS with its 95 % interval and (the pooled predicted 1-sigma); then NEES,
    3-sigma containment, biases."""
    modes = list(view.band_ci)
    label = view.setting or "parameter file as shipped"
    lines = [
        f"### {view.scenario} — {label} ({view.runs} seeds)",
        "",
        "Per-axis RMS error, mean over seeds [95 % interval] (predicted 1-sigma), "
        "estimates after t_min:",
        "",
        "| band | "
        + " | ".join(f"{m} position [m]" for m in modes)
        + " | "
        + " | ".join(f"{m} attitude [deg]" for m in modes)
        + " |",
        "|---" * (1 + 2 * len(modes)) + "|",
    ]
    for b in BAND_NAMES:
        if not any(b in view.band_ci[m] for m in modes):
            continue
        pos = [(_cell(view.band_ci[m][b][0]) if b in view.band_ci[m] else "—") for m in modes]
        att = [(_cell(view.band_ci[m][b][1]) if b in view.band_ci[m] else "—") for m in modes]
        lines.append(f"| {b} | " + " | ".join(pos) + " | " + " | ".join(att) + " |")
    lines.append("")
    for m, r in view.nees.items():
        lines.append(
            f"- NEES {m} (pos+att, 6 dof, {r.runs} runs, {r.epochs} epochs): {r.value:.3f}, "
            f"95 % interval [{r.interval[0]:.3f}, {r.interval[1]:.3f}]: "
            f"**{'inside' if r.inside else 'OUTSIDE'}** "
            f"({100 * r.fraction_inside:.1f} % of epochs inside)"
        )
    if view.within_3sigma:
        lines.append(
            "- within 3 sigma: "
            + ", ".join(f"{m} {100 * f:.2f} %" for m, f in view.within_3sigma.items())
        )
    if view.dropout_within_3sigma:
        lines.append(
            "- within 3 sigma through the dropouts (+1 s): "
            + ", ".join(f"{m} {100 * f:.2f} %" for m, f in view.dropout_within_3sigma.items())
        )
    for m, w in view.bias_error_at.items():
        lines.append(
            f"- {m} worst bias error / Table 6 amplitude: accel "
            + ", ".join(f"{100 * v:.1f} %" for v in w[:3])
            + "; gyro "
            + ", ".join(f"{100 * v:.1f} %" for v in w[3:])
        )
    if view.glsdc_iterations_le10 is not None:
        lines.append(
            f"- GLSDC solves with <= 10 iterations: {100 * view.glsdc_iterations_le10:.2f} %"
        )
    return "\n".join(lines)


# --------------------------------------------------------------------------- files


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.=_-]+", "_", text).strip("_") or "shipped"


def _plot_bands(view: AccuracyView, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    bands = [b for b in BAND_NAMES if any(b in view.band_ci[m] for m in view.band_ci)]
    x = np.arange(len(bands))
    for j, (ax, unit) in enumerate(
        zip(axes, ("position RMS [m]", "attitude RMS [deg]"), strict=True)
    ):
        for i, m in enumerate(view.band_ci):
            stats = [view.band_ci[m].get(b) for b in bands]
            xs = x + (i - 1) * 0.2
            mean = np.array([s[j].mean if s else np.nan for s in stats])
            lo = np.array([s[j].lo if s else np.nan for s in stats])
            hi = np.array([s[j].hi if s else np.nan for s in stats])
            err = np.vstack([np.nan_to_num(mean - lo), np.nan_to_num(hi - mean)])
            ax.errorbar(xs, mean, yerr=err, fmt="o", capsize=3, label=f"{m} (95 % CI)")
            sig = np.array([s[j].sigma if s else np.nan for s in stats])
            ax.plot(xs, sig, "_", markersize=14, color="k")
        ax.set_xticks(x, bands)
        ax.set_yscale("log")
        ax.set_xlabel("range band [m]")
        ax.set_ylabel(unit)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{view.scenario} {view.setting} — RMS over {view.runs} seeds (— predicted 1σ)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _plot_nees(groups: Sequence[GroupSummary], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4))
    for g in groups:
        if g.nees is None or g.nees_series is None:
            continue
        t, avg = g.nees_series
        (line,) = ax.plot(t, avg, lw=0.8, label=f"{g.mode}: {g.nees.value:.2f}")
        ax.axhspan(*g.nees.interval, color=line.get_color(), alpha=0.12)
    ax.axhline(6.0, color="k", lw=0.5)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("run-averaged NEES (6 dof)")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _plot_docking(g: GroupSummary, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = g.docking
    assert d is not None
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.8))
    for ax, vals, label in (
        (axes[0], d.closing_speed_m_s, "closing speed [m/s]"),
        (axes[1], d.lateral_miss_m, "lateral miss [m]"),
        (axes[2], d.misalignment_deg, "misalignment [deg]"),
    ):
        ax.hist(vals, bins=max(5, min(40, int(math.sqrt(max(vals.size, 1))) * 2)))
        ax.set_xlabel(label)
        ax.set_ylabel("runs")
    ax = axes[3]
    yz = d.miss_yz_m
    ax.scatter(yz[:, 0], yz[:, 1], s=6)
    if yz.shape[0] >= 3:
        ex, ey = _ellipse(yz, 0.95)
        ax.plot(ex, ey, "r", label="95 % ellipse")
        ax.legend(fontsize=8)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("miss y [m]")
    ax.set_ylabel("miss z [m]")
    fig.suptitle(
        f"{g.scenario} {g.setting or 'shipped'} {g.mode}: captured {d.captured}/{d.runs} "
        f"[{100 * d.interval[0]:.1f}, {100 * d.interval[1]:.1f}] %"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _ellipse(points: FloatArray, probability: float) -> tuple[FloatArray, FloatArray]:
    """Outline of the ``probability`` ellipse of a 2-D Gaussian fitted to ``points``."""
    mu = points.mean(axis=0)
    cov = np.cov(points.T)
    w, v = np.linalg.eigh(cov)
    r = math.sqrt(float(chi2.ppf(probability, 2)))
    a = np.linspace(0, 2 * math.pi, 100)
    circle = np.stack([np.cos(a), np.sin(a)])
    pts = (v @ (np.sqrt(np.maximum(w, 0.0))[:, None] * circle)) * r + mu[:, None]
    return pts[0], pts[1]


def _settings_table(summary: CampaignSummary, scenario: str) -> list[str]:
    """Per setting and filter mode: RMS over GLSDC's per band (position/attitude), NEES."""
    settings = list(dict.fromkeys(g.setting for g in summary.groups if g.scenario == scenario))
    if len(settings) < 2:
        return []
    lines = [
        f"### {scenario}: the settings side by side (filter RMS / GLSDC RMS per band, NEES)",
        "",
    ]
    for st in settings:
        view = accuracy_view(summary, scenario, st)
        if "glsdc" not in view.band_rms:
            continue
        for m, r in view.nees.items():
            cells = []
            for b, (p, a) in view.band_rms[m].items():
                if b in view.band_rms["glsdc"]:
                    gp, ga = view.band_rms["glsdc"][b]
                    cells.append(f"{b} {p / gp:.2f}/{a / ga:.2f}")
            lines.append(
                f"- `{st or 'shipped'}` {m}: "
                + ", ".join(cells)
                + f"; NEES {r.value:.2f} [{r.interval[0]:.2f}, {r.interval[1]:.2f}]"
                + ("" if r.inside else " OUTSIDE")
            )
    lines.append("")
    return lines


def format_summary(summary: CampaignSummary) -> str:
    """The whole report as Markdown."""
    lines = [
        f"# Campaign {summary.name!r} ({summary.kind})",
        "",
        f"{summary.stored} of {summary.expected} cases stored"
        + (
            f" ({summary.expected - summary.stored} missing)"
            if summary.stored < summary.expected
            else ""
        )
        + (f"; {summary.ignored} rows of other campaigns ignored" if summary.ignored else "")
        + ".",
        "",
    ]
    failed = [g for g in summary.groups if g.failed]
    scenarios = list(dict.fromkeys(g.scenario for g in summary.groups))
    if summary.kind == "closed_loop":
        lines += [
            "| scenario | setting | mode | runs | captured | success rate [95 % Wilson] | "
            "closing speed mean [m/s] | lateral miss mean [m] | misalignment mean [deg] |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for g in summary.groups:
            d = g.docking
            if d is None:
                continue
            lines.append(
                f"| {g.scenario} | {g.setting or 'shipped'} | {g.mode} | {d.runs} | {d.captured} | "
                f"{100 * d.rate:.1f} % [{100 * d.interval[0]:.1f}, {100 * d.interval[1]:.1f}] | "
                f"{_mean(d.closing_speed_m_s)} | {_mean(d.lateral_miss_m)} | "
                f"{_mean(d.misalignment_deg)} |"
            )
        lines.append("")
        for g in summary.groups:
            d = g.docking
            if d is None:
                continue
            parts = []
            if d.outcomes:
                counts = ", ".join(f"{k} {v}" for k, v in sorted(d.outcomes.items()))
                parts.append(f"outcomes {counts}")
            if d.time_s.size:
                t0, t1 = float(d.time_s.min()), float(d.time_s.max())
                parts.append(f"contact time {_f(t0)}–{_f(t1)} s")
            if d.lateral_miss_m.size:
                parts.append(f"lateral miss max {_f(float(d.lateral_miss_m.max()))} m")
            if d.miss_yz_m.shape[0] >= 2:
                sd = d.miss_yz_m.std(axis=0, ddof=1)
                parts.append(f"miss σy {_f(float(sd[0]))} m, σz {_f(float(sd[1]))} m")
            if d.worst_corridor_error_m.size:
                parts.append(
                    f"worst corridor error max {_f(float(d.worst_corridor_error_m.max()))} m"
                )
            parts.append(f"retries {d.retries}")
            lines.append(f"- {g.scenario} `{g.setting or 'shipped'}` {g.mode}: " + "; ".join(parts))
        lines.append("")
    else:
        lines.append("## Table 7 by scenario, setting and mode")
        lines.append("")
        for sc in scenarios:
            for st in dict.fromkeys(g.setting for g in summary.groups if g.scenario == sc):
                lines.append(format_view(accuracy_view(summary, sc, st)))
                lines.append("")
            lines += _settings_table(summary, sc)
        lines.append("## Worst seeds (largest position RMS after t_min)")
        lines.append("")
        for g in summary.groups:
            if g.worst:
                lines.append(
                    f"- {g.scenario} `{g.setting or 'shipped'}` {g.mode}: "
                    + "; ".join(
                        f"seed {s}: {p:.4g} m, {a:.4g} deg, NEES {n:.3g}" for s, p, a, n in g.worst
                    )
                )
        lines.append("")
    lines.append("## Cases")
    lines.append("")
    for g in summary.groups:
        lines.append(
            f"- {g.scenario} `{g.setting or 'shipped'}` {g.mode}: {g.runs} ok, {g.failed} failed, "
            f"{_f(g.case_s, 3)} s per case"
        )
    if failed:
        lines += ["", "## Failed cases (first of each group)", ""]
        for g in failed:
            for seed, typ, msg in g.errors:
                lines.append(
                    f"- {g.scenario} `{g.setting or 'shipped'}` {g.mode} seed {seed}: {typ}: {msg}"
                )
    return "\n".join(lines) + "\n"


def write_report(
    directory: str | Path, out: str | Path | None = None
) -> tuple[CampaignSummary, list[Path]]:
    """Write ``report.md`` and the PNGs of a campaign directory into ``out`` (default
    ``DIR/report``); returns the summary and the files written.

    Raises:
        CampaignError: not a campaign directory, or no stored rows.
    """
    summary = summarize_campaign(directory)
    if not summary.groups:
        raise CampaignError(f"campaign directory {str(directory)!r} holds no rows of its campaign")
    dest = Path(out) if out is not None else Path(directory) / "report"
    dest.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    text = format_summary(summary)
    (dest / "report.md").write_text(text, encoding="utf-8")
    files.append(dest / "report.md")
    if summary.kind == "closed_loop":
        for g in summary.groups:
            if g.docking is not None and g.docking.runs:
                p = dest / f"docking_{_slug(Path(g.scenario).stem)}_{_slug(g.setting)}_{g.mode}.png"
                _plot_docking(g, p)
                files.append(p)
        return summary, files
    for sc in dict.fromkeys(g.scenario for g in summary.groups):
        for st in dict.fromkeys(g.setting for g in summary.groups if g.scenario == sc):
            view = accuracy_view(summary, sc, st)
            stem = f"{_slug(Path(sc).stem)}_{_slug(st)}"
            p = dest / f"bands_{stem}.png"
            _plot_bands(view, p)
            files.append(p)
            groups = [g for g in summary.groups if g.scenario == sc and g.setting == st]
            if any(g.nees is not None and g.mode in FILTER_MODES for g in groups):
                p = dest / f"nees_{stem}.png"
                _plot_nees([g for g in groups if g.mode in FILTER_MODES], p)
                files.append(p)
    return summary, files
