"""``visnav-calibrate``: calibration data set in, calibration file out (seed Chapter III).

Fits the chosen model (two-step by default) to the calibration set, compares it on the
validation set with the traditional model and the global Chebyshev map, prints the
table (coefficients, validation RMS in image metres and in parts of the field of view),
runs the global order sweep (the seed's Figures 18–19), fits ``σ(r)`` (eq. 3.27) and
writes the calibration file (docs/calibration.md). ``--plots DIR`` adds PNGs of the
residual surfaces (Figures 20–21, 25–26), of ``σ(r)`` (Figure 27) and of the sweep.
``--check FILE`` reads a calibration file and reports it (optionally on validation
data), refusing a malformed or mismatched one.

Definitions used in the table:

* validation RMS: ``sqrt(mean(Δȳ² + Δz̄²) / 2)`` over the validation points, m;
* parts of the field of view: ``1 in (2 f tan θ_fov) / RMS`` (the seed's "one part in
  1000");
* noise floor: the RMS image-plane noise of *one* measurement,
  ``sqrt(mean(‖J σ_V‖²) / 2)`` over the calibration points, ``J`` the fitted map's
  Jacobian and ``σ_V`` each point's sample sigma — what a perfect calibration leaves on
  single-sample validation points.

``σ(r)`` is fitted to the operational error of each validation point: its residual,
plus ``(1 − 1/n) ‖J σ_V‖²`` when the point is a mean of ``n`` samples with a known
sample sigma, so the driver's per-LOS sigma describes one measurement.

Exit codes (SPEC §5): 0 success; 2 bad input (usage, unreadable or malformed data set
or calibration file, a fit that cannot be made); 1 the output cannot be written.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from visnav_driver import __version__
from visnav_driver.calibration import (
    Calibration,
    CalibrationError,
    ChebyshevCalibration,
    RadialSigma,
    RangeDependentCalibration,
    fit_chebyshev,
    fit_linear,
    fit_local,
    fit_radial_sigma,
    fit_traditional,
    fit_two_step,
    load_calibration,
    order_sweep,
    radial_profile,
    save_calibration,
)
from visnav_driver.calibration.base import FloatArray
from visnav_driver.calibration.chebyshev import n_terms
from visnav_driver.calibration.dataset import LabDataset, read_dataset

MODELS = ("two_step", "chebyshev", "traditional", "local", "linear")
EXIT_OK, EXIT_IO, EXIT_INPUT = 0, 1, 2


class Metrics(NamedTuple):
    """Validation statistics of one calibration.

    Attributes:
        rms_y, rms_z: per-axis RMS of the validation residuals, m.
        rms: ``sqrt((rms_y² + rms_z²) / 2)``, m.
        parts: field-of-view span over ``rms`` (the "1 in N" figure).
        residuals: ``(M, 2)`` residuals ``(ȳ̂ − ȳ, z̄̂ − z̄)``, m.
    """

    rms_y: float
    rms_z: float
    rms: float
    parts: float
    residuals: FloatArray


def fov_span(focal_length: float, fov_deg: float) -> float:
    """Image-plane extent of the full field of view, ``2 f tan θ``, m."""
    return 2.0 * focal_length * math.tan(math.radians(fov_deg))


def evaluate(cal: Calibration, val: LabDataset, span: float) -> Metrics:
    """Validation residuals and their RMS (see the module docstring)."""
    if isinstance(cal, RangeDependentCalibration) and np.all(np.isfinite(val.range_m)):
        res = cal.apply(val.v, val.range_m) - val.yz
    else:
        res = cal.apply(val.v) - val.yz
    ry, rz = np.sqrt(np.mean(res * res, axis=0))
    rms = math.sqrt(0.5 * (ry * ry + rz * rz))
    return Metrics(float(ry), float(rz), rms, span / rms if rms > 0 else math.inf, res)


def single_sample_noise(jac: FloatArray, sigma_v: FloatArray) -> FloatArray:
    """``(N,)`` squared image noise ``‖J σ_V‖²`` of one sample, m², from ``(N,2,2)``, ``(N,2)``."""
    out: FloatArray = np.einsum("nij,nj->n", jac * jac, sigma_v * sigma_v)
    return out


def noise_floor(ref: ChebyshevCalibration, cal: LabDataset) -> float | None:
    """RMS one-measurement image noise over the calibration points, m (None if unknown)."""
    if not cal.has_sigma:
        return None
    return math.sqrt(0.5 * float(np.mean(single_sample_noise(ref.jacobian(cal.v), cal.sigma_v))))


def operational_sigma(
    ref: ChebyshevCalibration, val: LabDataset, residuals: FloatArray, order: int = 2
) -> RadialSigma:
    """Fit ``σ(r)`` (eq. 3.27) to the one-measurement error of the validation points."""
    e2 = np.sum(residuals * residuals, axis=1)
    known = np.all(np.isfinite(val.sigma_v), axis=1) & (val.n_samples > 1)
    if np.any(known):
        extra = single_sample_noise(ref.jacobian(val.v[known]), val.sigma_v[known])
        e2 = e2.copy()
        e2[known] += (1.0 - 1.0 / val.n_samples[known]) * extra
    equiv = np.column_stack((np.sqrt(0.5 * e2), np.sqrt(0.5 * e2)))
    return fit_radial_sigma(val.radius, equiv, order=order, n_bins=min(16, len(val) // 10 + 1))


def fit_model(
    name: str, data: LabDataset, order: int, grid: tuple[int, int], local_order: int
) -> Calibration:
    """Fit model ``name`` (one of :data:`MODELS`) to a calibration set."""
    f, w = data.focal_length, data.weights()
    if name == "two_step":
        return fit_two_step(data.v, data.yz, f, w, order, grid, local_order)
    if name == "chebyshev":
        return fit_chebyshev(data.v, data.yz, order, f, w)
    if name == "traditional":
        return fit_traditional(data.v, data.yz, f, w)
    if name == "local":
        return fit_local(data.v, data.yz, f, w, grid, local_order)
    return fit_linear(data.v, data.yz, f, w)


def with_sigma(cal: Calibration, sigma: RadialSigma, provenance: dict[str, str]) -> Calibration:
    """The same map carrying ``sigma`` and ``provenance`` (rebuilt from its parameters)."""
    return type(cal).from_params(cal.params(), cal.focal_length, sigma, provenance)


def _grid(text: str) -> tuple[int, int]:
    parts = text.lower().replace("x", " ").replace(",", " ").split()
    try:
        gy, gz = (int(p) for p in (parts * 2 if len(parts) == 1 else parts))
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"grid must be N or NxM, got {text!r}") from err
    return gy, gz


def _orders(text: str) -> list[int]:
    try:
        lo, _, hi = text.partition(":")
        a, b = int(lo), int(hi or lo)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"sweep must be LO:HI, got {text!r}") from err
    if not 0 <= a <= b <= 40:
        raise argparse.ArgumentTypeError(f"sweep orders must satisfy 0 <= LO <= HI <= 40: {text!r}")
    return list(range(a, b + 1))


def build_parser() -> argparse.ArgumentParser:
    """The ``visnav-calibrate`` argument parser."""
    p = argparse.ArgumentParser(
        prog="visnav-calibrate",
        description=(
            "Fit a VisNav calibration (normalized PSD voltages -> ideal image coordinates) "
            "from a lab data set and write a calibration file; or --check a calibration file."
        ),
        epilog="Exit codes: 0 ok, 2 bad input, 1 output not writable. Formats: docs/calibration.md",
    )
    p.add_argument("--data", action="append", metavar="PATH",
                   help="calibration set: CSV file or data-set bag; repeat for sets at several "
                        "ranges (range-dependent calibration, seed 3.5)")
    p.add_argument("--validation", action="append", metavar="PATH",
                   help="validation set(s), one per --data; default: the 'validation' set of a "
                        "data-set bag, or validation.csv next to calibration.csv")
    p.add_argument("--out", metavar="FILE", help="calibration file to write (JSON)")
    p.add_argument("--model", choices=MODELS, default="two_step", help="model to write")
    p.add_argument("--order", type=int, default=25, help="global Chebyshev order (default 25)")
    p.add_argument("--grid", type=_grid, default=(12, 12), help="local cells, N or NxM (12x12)")
    p.add_argument("--local-order", type=int, default=3, help="local surface degree (3)")
    p.add_argument("--sweep", type=_orders, default=_orders("5:30"),
                   help="global orders to sweep, LO:HI (default 5:30)")
    p.add_argument("--no-sweep", action="store_true", help="skip the order sweep")
    p.add_argument("--sigma-order", type=int, default=2, help="degree of sigma(r) (eq. 3.27)")
    p.add_argument("--focal-length", type=float, help="m; overrides the data set's header")
    p.add_argument("--fov", type=float, default=45.0, help="field-of-view half-angle, deg (45)")
    p.add_argument("--plots", metavar="DIR", help="write PNG figures into DIR")
    p.add_argument("--check", metavar="FILE", help="read and report a calibration file")
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    return p


def _validation_path(data: str) -> str:
    p = Path(data)
    if p.is_dir() or p.suffix == ".mcap":
        return data
    sibling = p.with_name(p.name.replace("calibration", "validation"))
    if sibling == p or not sibling.exists():
        raise CalibrationError(f"no validation set given for {data!r} (use --validation)")
    return str(sibling)


def _read_pairs(args: argparse.Namespace) -> list[tuple[LabDataset, LabDataset]]:
    data = list(args.data)
    vals = list(args.validation) if args.validation else [_validation_path(d) for d in data]
    if len(vals) != len(data):
        raise CalibrationError(f"give one --validation per --data ({len(data)}), got {len(vals)}")
    pairs = []
    for d, v in zip(data, vals, strict=True):
        cal = read_dataset(d, "calibration", args.focal_length)
        val = read_dataset(v, "validation", args.focal_length)
        if not math.isclose(cal.focal_length, val.focal_length, rel_tol=1e-9):
            raise CalibrationError(
                f"focal lengths of {d!r} ({cal.focal_length!r} m) and {v!r} "
                f"({val.focal_length!r} m) differ"
            )
        pairs.append((cal, val))
    f0 = pairs[0][0].focal_length
    if any(not math.isclose(c.focal_length, f0, rel_tol=1e-9) for c, _ in pairs):
        raise CalibrationError("the calibration sets disagree on the focal length")
    return pairs


def _fmt_row(name: str, ncoef: int, m: Metrics) -> str:
    return (
        f"{name:<22} {ncoef:>7d} {m.rms_y:>11.3e} {m.rms_z:>11.3e} {m.rms:>11.3e} "
        f"   1 in {m.parts:>6.0f}"
    )


def _check(args: argparse.Namespace) -> int:
    cal = load_calibration(args.check, args.focal_length)
    print(f"{args.check}: {cal.model_name} calibration, f = {cal.focal_length!r} m, "
          f"{cal.n_coefficients} coefficients, sigma(r) = {cal.sigma.coefficients!r}")
    for key, value in cal.provenance.items():
        print(f"  {key}: {value}")
    if args.validation:
        val = read_dataset(args.validation[0], "validation", cal.focal_length)
        m = evaluate(cal, val, fov_span(cal.focal_length, args.fov))
        print(_fmt_row(cal.model_name, cal.n_coefficients, m))
    return EXIT_OK


def run(args: argparse.Namespace) -> int:
    """Run the tool on parsed arguments; raises CalibrationError on bad input."""
    if args.check:
        return _check(args)
    if not args.data or not args.out:
        raise CalibrationError("--data and --out are required (or use --check FILE)")
    if args.order < 0 or args.local_order < 0:
        raise CalibrationError(f"orders must be >= 0, got {args.order!r}, {args.local_order!r}")
    pairs = _read_pairs(args)
    span = fov_span(pairs[0][0].focal_length, args.fov)
    members: list[Calibration] = []
    ranges: list[float] = []
    for cal_set, val_set in pairs:
        print(f"calibration set: {len(cal_set)} points; validation set: {len(val_set)} points"
              + (f"; range {np.nanmedian(cal_set.range_m):.3g} m"
                 if np.any(np.isfinite(cal_set.range_m)) else ""))
        ref = fit_chebyshev(cal_set.v, cal_set.yz, args.order, cal_set.focal_length,
                            cal_set.weights())
        rows: list[tuple[str, Calibration]] = [
            ("linear", fit_model("linear", cal_set, args.order, args.grid, args.local_order)),
            ("traditional", fit_traditional(cal_set.v, cal_set.yz, cal_set.focal_length,
                                            cal_set.weights())),
            (f"chebyshev {args.order}", ref),
        ]
        chosen = (ref if args.model == "chebyshev" else
                  rows[1][1] if args.model == "traditional" else
                  rows[0][1] if args.model == "linear" else
                  fit_model(args.model, cal_set, args.order, args.grid, args.local_order))
        if args.model in ("two_step", "local"):
            label = f"{args.model} {args.order}+{args.grid[0]}x{args.grid[1]}/{args.local_order}"
            rows.append((label if args.model == "two_step" else
                         f"local {args.grid[0]}x{args.grid[1]}/{args.local_order}", chosen))
        print(f"{'model':<22} {'coeffs':>7} {'rms y (m)':>11} {'rms z (m)':>11} "
              f"{'rms (m)':>11}   field of view")
        metrics = {}
        for name, cal in rows:
            metrics[name] = evaluate(cal, val_set, span)
            print(_fmt_row(name, cal.n_coefficients, metrics[name]))
        floor = noise_floor(ref, cal_set)
        if floor is not None:
            print(f"{'noise floor (1 sample)':<22} {'':>7} {'':>11} {'':>11} {floor:>11.3e}"
                  f"   1 in {span / floor:>6.0f}")
        chosen_m = evaluate(chosen, val_set, span)
        sigma = operational_sigma(ref, val_set, chosen_m.residuals, args.sigma_order)
        print("sigma(r) = " + " + ".join(
            f"{c:.3e} r^{k}" for k, c in enumerate(sigma.coefficients)) + "  (m, r in m)")
        sweep = None
        if not args.no_sweep:
            sweep = order_sweep(cal_set.v, cal_set.yz, args.sweep, val_set.v, val_set.yz,
                                cal_set.weights())
            comb = np.sqrt(0.5 * np.sum(sweep * sweep, axis=1))
            print(f"order sweep (validation RMS, m): {'order':>5} {'coeffs':>7} "
                  f"{'rms y':>10} {'rms z':>10} {'rms':>10}")
            for o, (ry, rz), c in zip(args.sweep, sweep, comb, strict=True):
                print(f"{'':33}{o:>5d} {2 * n_terms(o):>7d} {ry:>10.3e} {rz:>10.3e} {c:>10.3e}")
            best = int(np.argmin(comb))
            print(f"sweep minimum at order {args.sweep[best]} ({comb[best]:.3e} m"
                  + (f", {comb[best] / floor:.2f} x noise floor)" if floor else ")"))
        if args.plots:
            suffix = f"_{np.nanmedian(cal_set.range_m):g}m" if len(pairs) > 1 else ""
            _plots(Path(args.plots), rows, metrics, val_set, sigma, args.sweep, sweep, floor,
                   suffix)
        members.append(with_sigma(chosen, sigma, {}))
        ranges.append(float(np.nanmedian(cal_set.range_m)))
    prov = {
        "tool": f"visnav-calibrate {__version__}",
        "created": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "data": ";".join(str(d) for d in args.data),
        "model": args.model,
        "order": str(args.order),
        "grid": f"{args.grid[0]}x{args.grid[1]}",
        "local_order": str(args.local_order),
        "calibration_points": str(sum(len(c) for c, _ in pairs)),
    }
    if len(members) == 1:
        final = with_sigma(members[0], sigma, prov)
    else:
        if not all(math.isfinite(r) for r in ranges):
            raise CalibrationError("range-dependent calibration needs range_m in every set")
        order = np.argsort(ranges)
        final = RangeDependentCalibration(
            [ranges[i] for i in order], [members[i] for i in order], None, sigma, prov
        )
    try:
        save_calibration(final, args.out)
    except CalibrationError as err:
        print(f"visnav-calibrate: {err}", file=sys.stderr)
        return EXIT_IO
    print(f"wrote {final.model_name} calibration ({final.n_coefficients} coefficients) "
          f"to {args.out}")
    return EXIT_OK


def _plots(
    out: Path,
    rows: list[tuple[str, Calibration]],
    metrics: dict[str, Metrics],
    val: LabDataset,
    sigma: RadialSigma,
    orders: list[int],
    sweep: FloatArray | None,
    floor: float | None,
    suffix: str,
) -> None:
    """Residual surfaces, sigma(r) and the order sweep as PNGs in ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise CalibrationError(f"cannot create plot directory {str(out)!r}: {err}") from err
    y_mm, z_mm = val.yz[:, 0] * 1e3, val.yz[:, 1] * 1e3
    for name, _ in rows[1:]:
        res = metrics[name].residuals
        fig, axes = plt.subplots(1, 2, figsize=(11, 4.6), constrained_layout=True)
        for ax, k, lab in zip(axes, (0, 1), ("y", "z"), strict=True):
            lim = float(np.percentile(np.abs(res[:, k]), 99)) * 1e6 or 1.0
            sc = ax.tripcolor(y_mm, z_mm, res[:, k] * 1e6, shading="gouraud", cmap="RdBu_r",
                              vmin=-lim, vmax=lim)
            ax.set_aspect("equal")
            ax.set_xlabel("ideal y (mm)")
            ax.set_ylabel("ideal z (mm)")
            ax.set_title(f"{name}: {lab} calibration error (µm)")
            fig.colorbar(sc, ax=ax)
        fig.savefig(out / f"residuals_{name.split()[0]}{suffix}.png", dpi=90)
        plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 4.2), constrained_layout=True)
    r = val.radius
    for name, _ in rows[2:]:
        prof = radial_profile(r, metrics[name].residuals, 16)
        ax.plot(prof.r * 1e3, prof.rms * 1e6, "o-", label=f"{name} (validation residuals)")
    rr = np.linspace(0.0, float(r.max()), 100)
    ax.plot(rr * 1e3, sigma(rr) * 1e6, "k--", label="sigma(r) fit, one measurement (eq. 3.27)")
    if floor:
        ax.axhline(floor * 1e6, color="grey", lw=0.8, label="noise floor (RMS)")
    ax.set_xlabel("radial distance of the image (mm)")
    ax.set_ylabel("standard deviation (µm)")
    ax.legend(fontsize=8)
    fig.savefig(out / f"sigma_r{suffix}.png", dpi=90)
    plt.close(fig)
    if sweep is not None:
        fig, ax = plt.subplots(figsize=(6, 4.2), constrained_layout=True)
        ax.semilogy(orders, sweep[:, 0] * 1e6, "o-", label="y")
        ax.semilogy(orders, sweep[:, 1] * 1e6, "s-", label="z")
        if floor:
            ax.axhline(floor * 1e6, color="grey", lw=0.8, label="noise floor")
        ax.set_xlabel("order of the Chebyshev basis")
        ax.set_ylabel("validation RMS (µm)")
        ax.legend()
        fig.savefig(out / f"order_sweep{suffix}.png", dpi=90)
        plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code (0 ok, 2 bad input, 1 output not writable)."""
    args = build_parser().parse_args(argv)
    try:
        return run(args)
    except CalibrationError as err:
        print(f"visnav-calibrate: {err}", file=sys.stderr)
        return EXIT_INPUT


__all__ = [
    "Metrics",
    "build_parser",
    "evaluate",
    "fit_model",
    "fov_span",
    "main",
    "noise_floor",
    "operational_sigma",
    "run",
    "with_sigma",
]



if __name__ == "__main__":
    raise SystemExit(main())
