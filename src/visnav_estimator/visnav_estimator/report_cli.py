"""``visnav-report``: accuracy table (seed Table 7 layout) and error plots of estimate bags.

Usage::

    visnav-report --estimate BAG [--estimate BAG2 ...] --truth BAG --out DIR [--params FILE]

It compares ``visnav-estimate`` output bags (one per mode; the GLSDC column
comes from the first bag's ``glsdc/pose``) with the simulator's ``truth/odom``, prints the
table beside the seed's Table 7 and the fraction of errors within 3 sigma, and writes
``report.txt`` and the PNGs of :func:`visnav_estimator.report.plot_report` to ``DIR``.
The beacon centroid for the range bands comes from ``--params`` (default: SPEC §7).

Monte Carlo studies (many seeds, NEES with its chi-square interval, confidence intervals
over seeds) are campaigns: ``visnav-campaign`` of the ``visnav_testbed`` package.

Exit status 0 on success (whatever the accuracy), 2 with a one-line reason on bad input.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

from visnav_msgs_py.errors import VisnavMsgsError

from visnav_estimator.config import EstimatorConfig
from visnav_estimator.errors import EstimatorError
from visnav_estimator.report import evaluate, plot_report, read_estimate_bag

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="visnav-report",
        description=(
            "Accuracy of VisNav estimates against truth by range band (the seed's Table 7 "
            "layout) with PNG plots of errors and 3-sigma bounds (Monte Carlo studies: "
            "visnav-campaign)."
        ),
    )
    p.add_argument(
        "--estimate",
        action="append",
        type=Path,
        default=[],
        help="visnav-estimate output bag (repeat for several modes)",
    )
    p.add_argument("--truth", type=Path, help="bag with <ns>/truth/odom")
    p.add_argument("--out", type=Path, help="output directory for report.txt and PNGs")
    p.add_argument("--params", type=Path, help="ROS 2 parameter YAML (beacons, filter tuning)")
    p.add_argument("--namespace", default="/visnav", help="topic namespace (default /visnav)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``visnav-report``; returns the exit status."""
    args = _parser().parse_args(argv)
    try:
        config = EstimatorConfig.from_ros_yaml(args.params) if args.params else EstimatorConfig()
        if not args.estimate or args.truth is None or args.out is None:
            raise EstimatorError("--estimate, --truth and --out are required")
        for path in [*args.estimate, args.truth]:
            if not path.is_dir():
                raise EstimatorError(f"bag {str(path)!r} is not a directory")
        report = evaluate(
            args.estimate, args.truth, config.beacons.mean(axis=0), namespace=args.namespace
        )
        bags = [read_estimate_bag(p, args.namespace) for p in args.estimate]
        files = plot_report(report, bags, args.out)
        verdict = "PASS" if report.consistent else "FAIL"
        text = f"{report.text}\n3-sigma check (>= 99 % within): {verdict}\n"
        text += f"plots: {', '.join(f.name for f in files)}"
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "report.txt").write_text(text + "\n", encoding="utf-8")
    except (EstimatorError, VisnavMsgsError, OSError) as err:
        print(f"visnav-report: error: {err}", file=sys.stderr)
        return 2
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
