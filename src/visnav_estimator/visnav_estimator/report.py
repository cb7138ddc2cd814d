r"""Accuracy report: estimate bags against a truth bag, in the seed's Table 7 layout.

Inputs are the bags of ``visnav-estimate`` (``<ns>/odom``, ``<ns>/glsdc/pose``,
``/diagnostics``) and the simulator's truth (``<ns>/truth/odom``), SPEC §1 conventions:

* position error ``δp = p̂ − p`` (target frame, m), 1-sigma from the pose covariance;
* attitude error ``δθ`` with ``R_true = exp([δθ×]) R̂`` (``R`` the rotation of the published
  quaternion, sensor → target; rotation vector about the **target** axes, rad), the
  convention of the published orientation covariance, so ``δθ_i`` is compared with
  ``sqrt(C_ii)`` directly;
* velocity and rate errors in the sensor frame, 1-sigma from the twist covariance.

Truth is interpolated to each estimate's stamp (linear in position and rates, spherical
linear in attitude).

Table 7 layout. Range bands are the distance from the sensor to the beacon centroid
within ±10 % of 60, 30, 10 and 5 m, plus "dock": the last 2 s of the run. In each band
the "1σ accuracy" of a source is the per-axis RMS error, ``sqrt(mean |δp|² / 3)`` (m) and
``sqrt(mean |δθ|² / 3)`` (deg), printed beside the seed's own Table 7 values.
:func:`evaluate` is the reusable entry point (the live demo calls it with one estimate bag
and one truth bag); :func:`plot_report` draws the seed's Figures 32–44.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp
from visnav_msgs_py.bag import BagReader
from visnav_msgs_py.builders import time_to_stamp
from visnav_msgs_py.cdr import deserialize
from visnav_msgs_py.errors import VisnavMsgsError

from visnav_estimator.config import EstimatorConfig
from visnav_estimator.errors import EstimatorError

__all__ = [
    "BANDS",
    "RANGE_TICKS",
    "RMS_WINDOW",
    "SEED_TABLE7",
    "SOURCES",
    "SOURCE_COLOURS",
    "AccuracyReport",
    "BandRow",
    "DemoResult",
    "Diagnostics",
    "EstimateBag",
    "Track",
    "TrackErrors",
    "accuracy_rows",
    "band_masks",
    "demo_report",
    "evaluate",
    "format_table",
    "moving_rms",
    "plot_errors_vs_range",
    "plot_report",
    "plot_summary",
    "plot_table7",
    "read_estimate_bag",
    "read_truth_bag",
    "track_errors",
    "within_3sigma",
]

FloatArray = NDArray[np.float64]

#: Range bands of the report, m (SPEC §7); each is ±10 % around its centre.
BANDS: tuple[float, ...] = (60.0, 30.0, 10.0, 5.0)

#: Length of the "dock" band at the end of a run, s.
DOCK_SECONDS = 2.0

#: Estimate sources, in Table 7 column order.
SOURCES: tuple[str, ...] = ("glsdc", "ekf", "ekf_imu")

#: The seed's Table 7: band -> (position m, attitude deg) for GLSDC, zero accel., VisNav/IMU.
SEED_TABLE7: Mapping[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "60": ((4.0, 0.3, 0.3), (4.0, 0.3, 0.3)),
    "30": ((1.0, 0.1, 0.06), (2.0, 0.2, 0.1)),
    "10": ((0.15, 0.02, 0.01), (0.8, 0.1, 0.06)),
    "5": ((0.01, 0.003, 0.002), (0.2, 0.05, 0.02)),
    "dock": ((0.003, 0.001, 0.0005), (0.1, 0.03, 0.01)),
}


class Track(NamedTuple):
    """A time series of poses (and optionally twists) with covariances (K samples).

    Attributes:
        t: (K,) stamps, s.
        p: (K, 3) position, target frame, m.
        quat: (K, 4) ROS quaternion (x, y, z, w) of the sensor in the target frame.
        pose_cov: (K, 6, 6) covariance of ``[p, δθ]`` (SPEC §1).
        v: (K, 3) velocity, sensor frame, m/s (``None`` for pose-only tracks).
        w: (K, 3) angular rate, sensor frame, rad/s (``None`` for pose-only tracks).
        twist_cov: (K, 6, 6) covariance of ``[v, ω]`` (``None`` for pose-only tracks).
    """

    t: FloatArray
    p: FloatArray
    quat: FloatArray
    pose_cov: FloatArray
    v: FloatArray | None = None
    w: FloatArray | None = None
    twist_cov: FloatArray | None = None


class Diagnostics(NamedTuple):
    """Per-epoch estimator diagnostics (K samples).

    Attributes:
        t: (K,) stamps, s.
        mode: estimator mode of the bag.
        glsdc_iterations: (K,) GLSDC corrections.
        glsdc_condition: (K,) condition number of ``AᵀWA`` (inf when not evaluated).
        glsdc_converged: (K,) bool.
        nis: (K,) filter NIS; nis_dof: (K,) its degrees of freedom.
        bias: (K, 6) ``[b_a (m/s²), b_g (rad/s)]`` estimates, or ``None``.
        bias_std: (K, 6) their 1-sigma, or ``None``.
    """

    t: FloatArray
    mode: str
    glsdc_iterations: FloatArray
    glsdc_condition: FloatArray
    glsdc_converged: NDArray[np.bool_]
    nis: FloatArray
    nis_dof: FloatArray
    bias: FloatArray | None
    bias_std: FloatArray | None


class EstimateBag(NamedTuple):
    """The content of one ``visnav-estimate`` bag.

    Attributes:
        path: the bag directory.
        mode: the estimator mode that wrote it.
        filter: the ``odom`` track (``None`` for a ``glsdc``-mode bag).
        glsdc: the ``glsdc/pose`` track.
        diagnostics: the per-epoch diagnostics.
    """

    path: Path
    mode: str
    filter: Track | None
    glsdc: Track
    diagnostics: Diagnostics


class TrackErrors(NamedTuple):
    """Errors of a track against truth (K samples), SPEC §1 conventions.

    Attributes:
        t: (K,) s; range: (K,) true distance to the beacon centroid, m.
        dp: (K, 3) position error, m; sp: (K, 3) its 1-sigma.
        dth: (K, 3) attitude error about the target axes, rad; sth: (K, 3) its 1-sigma.
        dv, sv: (K, 3) velocity error and 1-sigma, sensor frame (``None`` without twist).
        dw, sw: (K, 3) rate error and 1-sigma, sensor frame (``None`` without twist).
    """

    t: FloatArray
    range: FloatArray
    dp: FloatArray
    sp: FloatArray
    dth: FloatArray
    sth: FloatArray
    dv: FloatArray | None
    sv: FloatArray | None
    dw: FloatArray | None
    sw: FloatArray | None


class BandRow(NamedTuple):
    """One row of the accuracy table.

    Attributes:
        band: ``"60"``, ``"30"``, ``"10"``, ``"5"`` or ``"dock"``.
        samples: source -> samples in the band.
        position: source -> per-axis RMS position error, m (NaN when no sample).
        attitude_deg: source -> per-axis RMS attitude error, deg (NaN when no sample).
    """

    band: str
    samples: dict[str, int]
    position: dict[str, float]
    attitude_deg: dict[str, float]


class AccuracyReport(NamedTuple):
    """Result of :func:`evaluate`.

    Attributes:
        rows: the table rows, in :data:`BANDS` order then ``dock``.
        within_3sigma: source -> fraction of error components within their 3-sigma bound.
        consistent: every source's fraction is at least the required one.
        text: the printable table.
        errors: source -> its :class:`TrackErrors`.
    """

    rows: list[BandRow]
    within_3sigma: dict[str, float]
    consistent: bool
    text: str
    errors: dict[str, TrackErrors]


# ------------------------------------------------------------------------------ reading
def _cov6(values: Sequence[float]) -> FloatArray:
    return np.asarray(values, dtype=np.float64).reshape(6, 6)


def _pose_track(rows: list[tuple[float, Any]]) -> Track:
    """Track from (stamp, PoseWithCovariance) pairs."""
    if not rows:
        return Track(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 4)), np.zeros((0, 6, 6)))
    t = np.array([r[0] for r in rows])
    p = np.array([[r[1].pose.position.x, r[1].pose.position.y, r[1].pose.position.z] for r in rows])
    q = np.array(
        [
            [
                r[1].pose.orientation.x,
                r[1].pose.orientation.y,
                r[1].pose.orientation.z,
                r[1].pose.orientation.w,
            ]
            for r in rows
        ]
    )
    cov = np.stack([_cov6(r[1].covariance) for r in rows])
    return Track(t, p, q, cov)


def _odom_track(msgs: list[Any]) -> Track:
    base = _pose_track([(time_to_stamp(m.header.stamp), m.pose) for m in msgs])
    if not msgs:
        return base._replace(v=np.zeros((0, 3)), w=np.zeros((0, 3)), twist_cov=np.zeros((0, 6, 6)))
    lin = np.array(
        [[m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.linear.z] for m in msgs]
    )
    ang = np.array(
        [[m.twist.twist.angular.x, m.twist.twist.angular.y, m.twist.twist.angular.z] for m in msgs]
    )
    tc = np.stack([_cov6(m.twist.covariance) for m in msgs])
    return base._replace(v=lin, w=ang, twist_cov=tc)


def _ns(namespace: str, rel: str) -> str:
    return f"{namespace.rstrip('/')}/{rel}"


def read_estimate_bag(path: str | Path, namespace: str = "/visnav") -> EstimateBag:
    """Read a ``visnav-estimate`` output bag.

    Raises:
        EstimatorError: unreadable bag, or a bag without estimator diagnostics.
    """
    path = Path(path)
    odom: list[Any] = []
    glsdc: list[tuple[float, Any]] = []
    diag_rows: list[tuple[float, dict[str, str]]] = []
    t_odom, t_glsdc, t_diag = _ns(namespace, "odom"), _ns(namespace, "glsdc/pose"), "/diagnostics"
    try:
        with BagReader(path) as reader:
            for m in reader.messages([t_odom, t_glsdc, t_diag]):
                if m.topic == t_odom:
                    odom.append(deserialize(m.data, "nav_msgs/msg/Odometry"))
                elif m.topic == t_glsdc:
                    msg = deserialize(m.data, "geometry_msgs/msg/PoseWithCovarianceStamped")
                    glsdc.append((time_to_stamp(msg.header.stamp), msg.pose))
                else:
                    msg = deserialize(m.data, "diagnostic_msgs/msg/DiagnosticArray")
                    for st in msg.status:
                        if st.name == "visnav_estimator":
                            values = {kv.key: kv.value for kv in st.values}
                            diag_rows.append((time_to_stamp(msg.header.stamp), values))
    except (VisnavMsgsError, OSError) as err:
        raise EstimatorError(f"cannot read estimate bag {str(path)!r}: {err}") from err
    if not diag_rows:
        raise EstimatorError(f"estimate bag {str(path)!r} has no visnav_estimator diagnostics")
    mode = diag_rows[-1][1].get("mode", "")
    diag = _diagnostics(diag_rows, mode)
    filt = _odom_track(odom) if mode != "glsdc" else None
    return EstimateBag(path, mode, filt, _pose_track(glsdc), diag)


def _diagnostics(rows: list[tuple[float, dict[str, str]]], mode: str) -> Diagnostics:
    def col(key: str) -> FloatArray:
        return np.array([float(r[1].get(key, "nan")) for r in rows])

    keys_b = [f"accel_bias_{a}" for a in "xyz"] + [f"gyro_bias_{a}" for a in "xyz"]
    has_bias = any(keys_b[0] in r[1] for r in rows)
    bias = np.column_stack([col(k) for k in keys_b]) if has_bias else None
    bias_std = np.column_stack([col(k + "_std") for k in keys_b]) if has_bias else None
    return Diagnostics(
        t=np.array([r[0] for r in rows]),
        mode=mode,
        glsdc_iterations=col("glsdc_iterations"),
        glsdc_condition=col("glsdc_condition_number"),
        glsdc_converged=np.array([r[1].get("glsdc_converged") == "True" for r in rows]),
        nis=col("nis"),
        nis_dof=col("nis_dof"),
        bias=bias,
        bias_std=bias_std,
    )


def read_truth_bag(path: str | Path, namespace: str = "/visnav") -> Track:
    """Read ``<ns>/truth/odom`` of a simulator bag.

    Raises:
        EstimatorError: unreadable bag or no truth messages.
    """
    topic = _ns(namespace, "truth/odom")
    try:
        with BagReader(Path(path)) as reader:
            msgs = [deserialize(m.data, "nav_msgs/msg/Odometry") for m in reader.messages([topic])]
    except (VisnavMsgsError, OSError) as err:
        raise EstimatorError(f"cannot read truth bag {str(path)!r}: {err}") from err
    if len(msgs) < 2:
        raise EstimatorError(f"truth bag {str(path)!r} has fewer than 2 {topic!r} messages")
    return _odom_track(msgs)


# ------------------------------------------------------------------------------ errors
def track_errors(est: Track, truth: Track, centroid: FloatArray) -> TrackErrors:
    """Errors of ``est`` against ``truth`` interpolated to ``est.t`` (samples outside the
    truth's time span are dropped).

    Args:
        est: the estimate track.
        truth: the truth track (with twist).
        centroid: (3,) beacon centroid, target frame, m (for the range bands).
    """
    keep = (est.t >= truth.t[0]) & (est.t <= truth.t[-1])
    t = est.t[keep]

    def interp(a: FloatArray) -> FloatArray:
        return np.column_stack([np.interp(t, truth.t, a[:, i]) for i in range(a.shape[1])])

    p_true = interp(truth.p)
    R_true = Slerp(truth.t, Rotation.from_quat(truth.quat))(t)
    R_est = Rotation.from_quat(est.quat[keep])
    dth = np.asarray((R_true * R_est.inv()).as_rotvec(), dtype=np.float64)
    cov = est.pose_cov[keep]
    sd = np.sqrt(np.maximum(np.diagonal(cov, axis1=1, axis2=2), 0.0))
    dv = sv = dw = sw = None
    if est.v is not None and est.w is not None and est.twist_cov is not None:
        assert truth.v is not None and truth.w is not None
        dv = est.v[keep] - interp(truth.v)
        dw = est.w[keep] - interp(truth.w)
        st = np.sqrt(np.maximum(np.diagonal(est.twist_cov[keep], axis1=1, axis2=2), 0.0))
        sv, sw = st[:, :3], st[:, 3:]
    return TrackErrors(
        t=t,
        range=np.linalg.norm(p_true - centroid, axis=1),
        dp=est.p[keep] - p_true,
        sp=sd[:, :3],
        dth=dth,
        sth=sd[:, 3:],
        dv=dv,
        sv=sv,
        dw=dw,
        sw=sw,
    )


def band_masks(
    t: FloatArray, rng: FloatArray, t_end: float | None = None
) -> dict[str, NDArray[np.bool_]]:
    """Samples in each band: ``|range − c| <= 0.1 c`` for c in :data:`BANDS`, and the last
    :data:`DOCK_SECONDS` before ``t_end`` (default: the last sample) as ``"dock"``."""
    out = {f"{c:g}": np.abs(rng - c) <= 0.1 * c for c in BANDS}
    end = float(t[-1]) if t_end is None and t.size else (t_end if t_end is not None else 0.0)
    out["dock"] = t >= end - DOCK_SECONDS
    return out


def _rms(x: FloatArray) -> float:
    return math.sqrt(float(np.mean(np.sum(x * x, axis=1)) / 3.0)) if x.size else math.nan


def accuracy_rows(errors: Mapping[str, TrackErrors], t_end: float | None = None) -> list[BandRow]:
    """The Table 7 rows for each source's errors (per-axis RMS per band)."""
    names = [f"{c:g}" for c in BANDS] + ["dock"]
    masks = {s: band_masks(e.t, e.range, t_end) for s, e in errors.items()}
    rows = []
    for band in names:
        rows.append(
            BandRow(
                band=band,
                samples={s: int(np.count_nonzero(masks[s][band])) for s in errors},
                position={s: _rms(e.dp[masks[s][band]]) for s, e in errors.items()},
                attitude_deg={
                    s: math.degrees(_rms(e.dth[masks[s][band]])) for s, e in errors.items()
                },
            )
        )
    return rows


def _fmt(x: float) -> str:
    return "      -" if not math.isfinite(x) else f"{x:7.4f}" if x >= 1e-3 else f"{x:7.1e}"


def format_table(rows: Sequence[BandRow], title: str = "") -> str:
    """Table 7 layout: measured per-axis RMS beside the seed's values (in brackets)."""
    cols = SOURCES
    head1 = f"{'range':>6} | " + " | ".join(f"{'pos ' + s + ' [m]':>22}" for s in cols)
    head1 += " || " + " | ".join(f"{'att ' + s + ' [deg]':>22}" for s in cols)
    lines = [title] if title else []
    lines += [head1, "-" * len(head1)]
    for r in rows:
        seed = SEED_TABLE7[r.band]
        pos = " | ".join(
            f"{_fmt(r.position.get(s, math.nan))} (seed {seed[0][i]:<7g})"
            for i, s in enumerate(cols)
        )
        att = " | ".join(
            f"{_fmt(r.attitude_deg.get(s, math.nan))} (seed {seed[1][i]:<7g})"
            for i, s in enumerate(cols)
        )
        lines.append(f"{r.band:>6} | {pos} || {att}")
    return "\n".join(lines)


def within_3sigma(e: TrackErrors, t_min: float = 0.0) -> float:
    """Fraction of position and attitude error components within 3 of their 1-sigma, over
    the samples later than ``t_min`` seconds after the first."""
    after = e.t >= (e.t[0] if e.t.size else 0.0) + t_min
    ok = np.concatenate([np.abs(e.dp) <= 3 * e.sp, np.abs(e.dth) <= 3 * e.sth], axis=1)[after]
    return float(np.mean(ok)) if ok.size else math.nan


def evaluate(
    estimate_bags: Sequence[str | Path],
    truth_bag: str | Path,
    centroid: Sequence[float] | FloatArray,
    namespace: str = "/visnav",
    min_within: float = 0.99,
    t_min: float = 5.0,
) -> AccuracyReport:
    """Compare estimate bags with a truth bag: Table 7 rows and the 3-sigma check.

    The GLSDC column comes from the ``glsdc/pose`` topic of the first bag; each bag's
    ``odom`` fills the column of its mode (``ekf`` or ``ekf_imu``).

    Args:
        estimate_bags: one or more ``visnav-estimate`` output bags.
        truth_bag: a bag with ``<ns>/truth/odom``.
        centroid: (3,) beacon centroid, target frame, m.
        namespace: topic namespace.
        min_within: required fraction of error components within 3 sigma.
        t_min: the 3-sigma check skips the first ``t_min`` seconds (start-up transient).

    Returns:
        The :class:`AccuracyReport`.

    Raises:
        EstimatorError: unreadable bags, or two bags of the same filter mode.
    """
    truth = read_truth_bag(truth_bag, namespace)
    c = np.asarray(centroid, dtype=np.float64)
    errors: dict[str, TrackErrors] = {}
    for i, path in enumerate(estimate_bags):
        bag = read_estimate_bag(path, namespace)
        if i == 0 and bag.glsdc.t.size:
            errors["glsdc"] = track_errors(bag.glsdc, truth, c)
        if bag.filter is not None and bag.filter.t.size:
            if bag.mode in errors:
                raise EstimatorError(f"two estimate bags of mode {bag.mode!r}: {str(path)!r}")
            errors[bag.mode] = track_errors(bag.filter, truth, c)
    rows = accuracy_rows(errors, t_end=float(truth.t[-1]))
    frac = {s: within_3sigma(e, t_min) for s, e in errors.items()}
    lines = [format_table(rows, "Navigation accuracy (1 sigma = per-axis RMS), seed Table 7 in ()")]
    lines.append(
        f"within 3 sigma (position and attitude components, after {t_min:g} s): "
        + ", ".join(f"{s} {100 * f:.2f} %" for s, f in frac.items())
    )
    consistent = all(f >= min_within for f in frac.values())
    return AccuracyReport(rows, frac, consistent, "\n".join(lines), errors)


class DemoResult(NamedTuple):
    """Outcome of :func:`demo_report`.

    Attributes:
        ok: the run passed (errors within their 3-sigma bounds often enough).
        reason: why it did not pass (empty when it did).
        text: the printable table and verdict.
        report: the :class:`AccuracyReport` (``None`` when the bags could not be read).
        files: the PNGs written.
    """

    ok: bool
    reason: str
    text: str
    report: AccuracyReport | None
    files: list[Path]


def demo_report(
    estimate_bag: str | Path,
    out_dir: str | Path,
    truth_bag: str | Path | None = None,
    centroid: Sequence[float] | FloatArray | None = None,
    namespace: str = "/visnav",
    min_within: float = 0.99,
    t_min: float = 5.0,
) -> DemoResult:
    """Report on one estimate bag against truth, for the live demo: table, plots, verdict.

    Args:
        estimate_bag: bag with the estimator's outputs (a live recording may also hold the
            truth).
        out_dir: directory for ``report.txt`` and the PNGs.
        truth_bag: bag with ``<ns>/truth/odom``; default ``estimate_bag``.
        centroid: (3,) beacon centroid, target frame, m; default the SPEC §7 beacons'.
        namespace: topic namespace.
        min_within: required fraction of error components within 3 sigma.
        t_min: start-up time the 3-sigma check skips, s.

    Returns:
        The :class:`DemoResult`; unreadable or empty bags give ``ok=False`` with the reason.
    """
    c = EstimatorConfig().beacons.mean(axis=0) if centroid is None else centroid
    truth = estimate_bag if truth_bag is None else truth_bag
    try:
        rep = evaluate([estimate_bag], truth, c, namespace, min_within, t_min)
        files = plot_report(rep, [read_estimate_bag(estimate_bag, namespace)], out_dir)
    except EstimatorError as err:
        return DemoResult(False, str(err), f"no report: {err}", None, [])
    bad = {s: f for s, f in rep.within_3sigma.items() if not f >= min_within}
    reason = (
        ""
        if not bad
        else "errors outside 3 sigma too often: "
        + ", ".join(
            f"{s} {100 * f:.2f} % within (< {100 * min_within:g} %)" for s, f in bad.items()
        )
    )
    text = rep.text + ("\n3-sigma check: PASS" if not bad else f"\n3-sigma check: FAIL ({reason})")
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    (Path(out_dir) / "report.txt").write_text(text + "\n", encoding="utf-8")
    return DemoResult(not bad, reason, text, rep, files)


# ------------------------------------------------------------------------------ plots
def _plot_errors(
    path: Path,
    title: str,
    t: FloatArray,
    err: FloatArray,
    sd: FloatArray,
    labels: Sequence[str],
    unit: str,
    scale: float = 1.0,
) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for i, ax in enumerate(axes):
        ax.plot(t, scale * err[:, i], lw=0.6, label="error")
        ax.plot(t, 3 * scale * sd[:, i], "r--", lw=0.6, label="±3σ")
        ax.plot(t, -3 * scale * sd[:, i], "r--", lw=0.6)
        # Zoom on the converged part when the start-up transient dwarfs it.
        lim = 3 * scale * float(np.nanmedian(sd[:, i])) if sd.size else 1.0
        peak = float(np.nanmax(np.abs(scale * err[:, i]))) if err.size else 1.0
        if lim > 0 and peak > 30 * lim:
            ax.set_ylim(-10 * lim, 10 * lim)
        ax.set_ylabel(f"{labels[i]} [{unit}]")
        ax.grid(True, lw=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(title)
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


#: Ticks of the logarithmic range axis, m.
RANGE_TICKS: tuple[float, ...] = (2.5, 3.0, 4.0, 5.0, 7.0, 10.0, 15.0, 20.0, 30.0, 45.0, 60.0)

#: Window of the moving RMS drawn over the error samples, s.
RMS_WINDOW = 1.0

#: Colours of the sources (Table 7 columns) in the figures.
SOURCE_COLOURS: Mapping[str, str] = {"glsdc": "0.45", "ekf": "tab:blue", "ekf_imu": "tab:red"}


def moving_rms(t: FloatArray, x: FloatArray, window: float = RMS_WINDOW) -> FloatArray:
    """RMS of each column of ``x`` over the samples within ``window``/2 of each stamp.

    Args:
        t: (K,) increasing stamps, s.
        x: (K,) or (K, n) values.
        window: width of the centred window, s.

    Returns:
        An array shaped like ``x``; non-finite samples are left out of the windows.
    """
    values = np.asarray(x, dtype=np.float64)
    flat = values.reshape(values.shape[0], -1)
    ok = np.isfinite(flat)
    sq = np.concatenate([np.zeros((1, flat.shape[1])), np.cumsum(np.where(ok, flat, 0.0) ** 2,
                                                                 axis=0)])
    cnt = np.concatenate([np.zeros((1, flat.shape[1])), np.cumsum(ok, axis=0)])
    lo = np.searchsorted(t, t - window / 2.0, side="left")
    hi = np.searchsorted(t, t + window / 2.0, side="right")
    n = cnt[hi] - cnt[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.sqrt((sq[hi] - sq[lo]) / n)
    return np.asarray(out.reshape(values.shape), dtype=np.float64)


def _range_axis(ax: Any, rng: FloatArray) -> None:
    """Logarithmic range axis, decreasing left to right, with the report's bands shaded."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullLocator

    finite = rng[np.isfinite(rng)]
    r_min = float(np.min(finite)) if finite.size else 1.0
    r_max = float(np.max(finite)) if finite.size else 100.0
    ax.set_xscale("log")
    ax.set_xlim(r_max * 1.05, r_min * 0.95)
    ax.xaxis.set_major_locator(FixedLocator([v for v in RANGE_TICKS if r_min * 0.9 <= v]))
    ax.xaxis.set_minor_locator(NullLocator())
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
    for c in BANDS:
        if r_min * 0.9 <= c <= r_max * 1.1:
            ax.axvspan(0.9 * c, 1.1 * c, color="0.92", zorder=0, lw=0)
    ax.grid(True, which="major", lw=0.3)
    ax.grid(True, which="minor", axis="y", lw=0.15)


def _log_limits(ax: Any, *series: FloatArray) -> None:
    """y limits from the envelopes and RMS lines (not the error samples' dips to zero)."""
    vals = np.concatenate([np.ravel(a) for a in series]) if series else np.zeros(0)
    vals = vals[np.isfinite(vals) & (vals > 0)]
    if vals.size:
        ax.set_ylim(0.3 * float(np.percentile(vals, 0.5)), 3.0 * float(np.max(vals)))


def _after_start(e: TrackErrors, t_min: float) -> NDArray[np.bool_]:
    return e.t >= (e.t[0] if e.t.size else 0.0) + t_min


def plot_errors_vs_range(
    path: Path,
    title: str,
    e: TrackErrors,
    quantities: Sequence[tuple[str, FloatArray, FloatArray, Sequence[str], str, float]],
    t_min: float = 5.0,
) -> Path:
    """Per-axis |error| against range on logarithmic axes, with 1σ and 3σ envelopes.

    One column per quantity ``(name, err, sd, axis labels, unit, scale)``, one row per
    axis. Range decreases left to right, so the last metres take a fair share of the
    width; each panel shows the error samples, their moving RMS (:data:`RMS_WINDOW`), the
    predicted 1σ and the 3σ bound. The first ``t_min`` seconds (the filter's start) are
    left out of the y limits, not of the plot.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = len(quantities)
    fig, axes = plt.subplots(3, cols, figsize=(5.2 * cols, 8.0), sharex=True, squeeze=False)
    late = _after_start(e, t_min)
    dock = e.t >= (e.t[-1] if e.t.size else 0.0) - DOCK_SECONDS
    for j, (name, err, sd, labels, unit, scale) in enumerate(quantities):
        rms = moving_rms(e.t, err)
        for i in range(3):
            ax = axes[i, j]
            _range_axis(ax, e.range)
            ax.set_yscale("log")
            ax.plot(e.range[~dock], scale * np.abs(err[~dock, i]), ".", ms=1.2,
                    color="tab:blue", alpha=0.25, label="|error|", rasterized=True)
            ax.plot(e.range[dock], scale * np.abs(err[dock, i]), ".", ms=1.5, color="k",
                    alpha=0.5, label=f"|error|, dock (last {DOCK_SECONDS:g} s)",
                    rasterized=True)
            ax.plot(e.range, scale * rms[:, i], color="tab:blue", lw=1.1,
                    label=f"RMS ({RMS_WINDOW:g} s)")
            ax.plot(e.range, scale * sd[:, i], color="k", lw=0.8, ls=":", label="1σ predicted")
            ax.plot(e.range, 3 * scale * sd[:, i], color="tab:red", lw=1.1, ls="--", label="3σ")
            _log_limits(ax, scale * rms[late, i], 3 * scale * sd[late, i], scale * sd[late, i])
            ax.set_ylabel(f"|{labels[i]}| [{unit}]")
        axes[0, j].set_title(name)
        axes[-1, j].set_xlabel("range to the beacon centroid [m] (log)")
    handles, names = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=len(names), fontsize=8,
               markerscale=4)
    fig.suptitle(title + "  (shaded: the report's 60/30/10/5 m bands)")
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_summary(
    path: Path,
    title: str,
    errors: Mapping[str, TrackErrors],
    t_min: float = 5.0,
) -> Path:
    """One figure for a run: position, attitude, velocity and rate errors against range.

    Each panel has, per source, the moving per-axis RMS of the error (``sqrt(|δ|²/3)``,
    the Table 7 measure) as a solid line and the predicted per-axis 1σ
    (``sqrt(trace/3)``) dashed, on logarithmic axes with range decreasing left to right;
    the seed's Table 7 values are marked at the band centres (the dock band at the end).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (("position error", "m", 1.0, "dp", "sp", 0),
              ("attitude error", "deg", math.degrees(1.0), "dth", "sth", 1),
              ("velocity error", "m/s", 1.0, "dv", "sv", -1),
              ("angular-rate error", "deg/s", math.degrees(1.0), "dw", "sw", -1))
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5), sharex=True)
    any_range = np.concatenate([e.range for e in errors.values()]) if errors else np.ones(1)
    for ax, (name, unit, scale, ek, sk, seed_col) in zip(axes.ravel(), panels, strict=True):
        _range_axis(ax, any_range)
        ax.set_yscale("log")
        lines: list[FloatArray] = []
        for s, e in errors.items():
            err, sd = getattr(e, ek), getattr(e, sk)
            if err is None or sd is None or not e.t.size:
                continue
            late = _after_start(e, t_min)
            colour = SOURCE_COLOURS.get(s, "tab:green")
            rms = scale * moving_rms(e.t, np.sqrt(np.sum(err * err, axis=1) / 3.0))
            sig = scale * np.sqrt(np.sum(sd * sd, axis=1) / 3.0)
            ax.plot(e.range, rms, color=colour, lw=1.2, label=f"{s} RMS ({RMS_WINDOW:g} s)")
            ax.plot(e.range, sig, color=colour, lw=0.9, ls="--", label=f"{s} 1σ predicted")
            lines += [rms[late], sig[late]]
            if seed_col >= 0 and s in SOURCES:
                k = SOURCES.index(s)
                r_end = float(np.min(e.range)) if e.range.size else 1.0
                xs = [*BANDS, r_end]
                ys = [SEED_TABLE7[b][seed_col][k] for b in (*(f"{c:g}" for c in BANDS), "dock")]
                ax.plot(xs, ys, marker="*", ls="none", ms=8, color=colour, mec="k", mew=0.4,
                        label=f"{s} seed Table 7")
        _log_limits(ax, *lines)
        ax.set_title(name)
        ax.set_ylabel(f"per-axis [{unit}]")
    for ax in axes[-1]:
        ax.set_xlabel("range to the beacon centroid [m] (log)")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 6), fontsize=8)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_table7(path: Path, rows: Sequence[BandRow], title: str = "") -> Path:
    """The Table 7 comparison as bars: per band and source, measured beside the seed's."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
    bands = [r.band for r in rows]
    x = np.arange(len(bands), dtype=np.float64)
    # the sources this run measured (a live demo has GLSDC and one filter)
    shown = [s for s in SOURCES
             if any(math.isfinite(r.position.get(s, math.nan)) for r in rows)] or list(SOURCES)
    width = 0.8 / (2 * len(shown))
    for ax, (name, unit, col) in zip(axes, (("position", "m", 0), ("attitude", "deg", 1)),
                                     strict=True):
        for j, s in enumerate(shown):
            k = SOURCES.index(s)
            colour = SOURCE_COLOURS[s]
            measured = [(r.position if col == 0 else r.attitude_deg).get(s, math.nan)
                        for r in rows]
            seed = [SEED_TABLE7[b][col][k] for b in bands]
            off = (2 * j - len(shown) + 0.5) * width
            ax.bar(x + off, measured, width, color=colour, label=f"{s} measured")
            ax.bar(x + off + width, seed, width, color=colour, alpha=0.35, hatch="//",
                   edgecolor=colour, label=f"{s} seed")
            for xi, v in zip(x + off, measured, strict=True):
                if math.isfinite(v):
                    ax.text(xi, v * 1.1, f"{v:.2g}", ha="center", va="bottom", fontsize=7,
                            rotation=90)
        ax.set_yscale("log")
        ax.set_axisbelow(True)
        ax.set_xticks(x, [f"{b} m" if b != "dock" else "dock (last 2 s)" for b in bands])
        ax.set_ylabel(f"per-axis RMS {name} error [{unit}]")
        ax.set_title(f"{name}: measured (solid) beside the seed's Table 7 (hatched)")
        ax.grid(True, axis="y", which="both", lw=0.2)
        lo, hi = ax.get_ylim()
        ax.set_ylim(lo, hi * 3)
    axes[0].legend(fontsize=7, ncol=len(shown), loc="upper right")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_report(
    report: AccuracyReport, bags: Sequence[EstimateBag], out_dir: str | Path
) -> list[Path]:
    """PNGs of errors with 3-sigma bounds into ``out_dir``.

    ``table7.png``: the accuracy table as bars beside the seed's values. Per source,
    against range on logarithmic axes (:func:`plot_errors_vs_range`): ``<s>_pose_vs_range``
    and, per filter, ``<s>_twist_vs_range``; per filter ``<s>_summary`` (position,
    attitude, velocity and rate beside GLSDC, :func:`plot_summary`). Against time (the
    seed's Figures 32–44): per source position and attitude errors, per filter velocity
    and rate errors; for ``ekf_imu`` bias estimates with 3-sigma; for GLSDC iterations and
    condition number.

    Returns:
        The files written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    files.append(plot_table7(out / "table7.png", report.rows,
                             "Navigation accuracy by range band (1σ = per-axis RMS)"))
    for s, e in report.errors.items():
        if not e.t.size:
            continue
        deg = math.degrees(1.0)
        files.append(plot_errors_vs_range(
            out / f"{s}_pose_vs_range.png", f"{s}: pose errors against range", e,
            [("position, target frame", e.dp, e.sp, ("δx", "δy", "δz"), "m", 1.0),
             ("attitude, target axes", e.dth, e.sth, ("δθx", "δθy", "δθz"), "deg", deg)]))
        if e.dv is not None and e.sv is not None and e.dw is not None and e.sw is not None:
            files.append(plot_errors_vs_range(
                out / f"{s}_twist_vs_range.png", f"{s}: velocity and rate errors against range",
                e, [("velocity, sensor frame", e.dv, e.sv, ("δvx", "δvy", "δvz"), "m/s", 1.0),
                    ("angular rate, sensor frame", e.dw, e.sw, ("δωx", "δωy", "δωz"), "deg/s",
                     deg)]))
            shown = {k: v for k, v in report.errors.items() if k in ("glsdc", s)}
            files.append(plot_summary(out / f"{s}_summary.png",
                                      f"{s}: errors against range (GLSDC beside)", shown))
    for s, e in report.errors.items():
        t = e.t - (e.t[0] if e.t.size else 0.0)
        files.append(
            _plot_errors(
                out / f"{s}_position.png",
                f"{s}: position error, target frame",
                t,
                e.dp,
                e.sp,
                "xyz",
                "m",
            )
        )
        files.append(
            _plot_errors(
                out / f"{s}_attitude.png",
                f"{s}: attitude error, target axes",
                t,
                e.dth,
                e.sth,
                ("θx", "θy", "θz"),
                "deg",
                math.degrees(1.0),
            )
        )
        if e.dv is not None and e.sv is not None and e.dw is not None and e.sw is not None:
            files.append(
                _plot_errors(
                    out / f"{s}_velocity.png",
                    f"{s}: velocity error, sensor frame",
                    t,
                    e.dv,
                    e.sv,
                    ("vx", "vy", "vz"),
                    "m/s",
                )
            )
            files.append(
                _plot_errors(
                    out / f"{s}_rate.png",
                    f"{s}: angular-rate error, sensor frame",
                    t,
                    e.dw,
                    e.sw,
                    ("ωx", "ωy", "ωz"),
                    "deg/s",
                    math.degrees(1.0),
                )
            )
    for bag in bags:
        d = bag.diagnostics
        t = d.t - d.t[0]
        if d.bias is not None and d.bias_std is not None:
            fig, axes = plt.subplots(2, 3, figsize=(11, 6), sharex=True)
            for i in range(6):
                ax = axes[i // 3, i % 3]
                scale = 1.0 if i < 3 else math.degrees(1.0)
                ax.plot(t, scale * d.bias[:, i], lw=0.7)
                ax.fill_between(
                    t,
                    scale * (d.bias[:, i] - 3 * d.bias_std[:, i]),
                    scale * (d.bias[:, i] + 3 * d.bias_std[:, i]),
                    alpha=0.25,
                )
                ax.set_ylabel(
                    ("b_a" if i < 3 else "b_g")
                    + "xyz"[i % 3]
                    + (" [m/s²]" if i < 3 else " [deg/s]")
                )
                ax.set_ylim(-1.0 if i < 3 else -5.0, 1.0 if i < 3 else 5.0)
                ax.grid(True, lw=0.3)
            fig.suptitle(f"{bag.mode}: accelerometer and gyro bias estimates ±3σ")
            fig.tight_layout()
            files.append(out / f"{bag.mode}_biases.png")
            fig.savefig(files[-1], dpi=90)
            plt.close(fig)
    if bags:
        d = bags[0].diagnostics
        t = d.t - d.t[0]
        fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        axes[0].plot(t, d.glsdc_iterations, ".", ms=1.5)
        axes[0].set_ylabel("GLSDC iterations")
        cond = np.where(np.isfinite(d.glsdc_condition), d.glsdc_condition, np.nan)
        axes[1].semilogy(t, cond, ".", ms=1.5)
        axes[1].set_ylabel("condition number of AᵀWA")
        axes[1].set_xlabel("time [s]")
        for ax in axes:
            ax.grid(True, lw=0.3)
        axes[0].set_title("GLSDC iterations and condition number (warm-started per epoch)")
        fig.tight_layout()
        files.append(out / "glsdc_iterations_condition.png")
        fig.savefig(files[-1], dpi=90)
        plt.close(fig)
    return files
