"""``visnav-campaign``: Monte Carlo campaigns on Dask and their reports.

Usage::

    visnav-campaign run FILE --out DIR [--scheduler tcp://host:8786] [--workers N]
                    [--seeds N [--first-seed S]] [--no-progress] [--batch-rows R] [--report]
    visnav-campaign report DIR [--out REPORT_DIR]
    visnav-campaign kinds

``run`` runs the campaign file's missing cases into DIR (a local cluster of one worker
process per core unless ``--scheduler`` names an existing one) with a progress bar on
stderr, then prints a one-line summary; run it again to finish an interrupted campaign.
``report`` writes ``report.md`` and PNGs (default ``DIR/report``) and prints the report.
``kinds`` lists the case kinds this installation provides.

Exit status: 0 on success (failed cases are recorded, not fatal), 2 with a one-line
reason on bad input, 130 when interrupted (the stored rows remain).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

from visnav_testbed.errors import VisnavTestbedError

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="visnav-campaign",
        description="Monte Carlo campaigns of the VisNav estimator on Dask, and their reports.",
    )
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a campaign file's missing cases into a directory")
    r.add_argument("file", type=Path, help="campaign YAML")
    r.add_argument("--out", type=Path, required=True, help="campaign directory")
    r.add_argument("--scheduler", help="address of an existing Dask scheduler (tcp://host:8786)")
    r.add_argument(
        "--workers",
        type=int,
        help="local cluster size (default: the cores); with --scheduler, wait for N workers",
    )
    r.add_argument(
        "--seeds", type=int, metavar="N", help="run seeds FIRST..FIRST+N-1 instead of the file's"
    )
    r.add_argument("--first-seed", type=int, default=0, help="first seed with --seeds (0)")
    r.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    r.add_argument("--batch-rows", type=int, default=64, help="rows per Parquet part file")
    r.add_argument(
        "--report", action="store_true", help="write the report when the campaign completes"
    )
    rep = sub.add_parser("report", help="write the report of a campaign directory")
    rep.add_argument("dir", type=Path, help="campaign directory")
    rep.add_argument("--out", type=Path, help="report directory (default DIR/report)")
    sub.add_parser("kinds", help="list the case kinds")
    return p


def _report(directory: Path, out: Path | None) -> None:
    from visnav_testbed.campaign_report import write_report

    _, files = write_report(directory, out)
    print(files[0].read_text(encoding="utf-8"))
    print("files: " + ", ".join(str(f) for f in files))


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``visnav-campaign``; returns the exit status."""
    args = _parser().parse_args(argv)
    try:
        if args.command == "kinds":
            from visnav_testbed.cases import _PLANNED, case_kinds

            for k in case_kinds():
                print(k)
            for k, why in _PLANNED.items():
                if k not in case_kinds():
                    print(f"{k} (not available: {why})")
            return 0
        if args.command == "report":
            _report(args.dir, args.out)
            return 0
        from visnav_testbed.runner import run_campaign
        from visnav_testbed.spec import load_campaign

        if args.workers is not None and args.workers < 1:
            raise VisnavTestbedError(f"--workers {args.workers!r} must be >= 1")
        campaign = load_campaign(args.file)
        if args.seeds is not None:
            if args.seeds < 1 or args.first_seed < 0:
                raise VisnavTestbedError(
                    f"--seeds {args.seeds!r} must be >= 1 and --first-seed "
                    f"{args.first_seed!r} >= 0"
                )
            campaign = campaign.with_seeds(range(args.first_seed, args.first_seed + args.seeds))
        summary = run_campaign(
            campaign,
            args.out,
            scheduler=args.scheduler,
            workers=args.workers,
            progress=None if args.no_progress else sys.stderr,
            batch_rows=args.batch_rows,
        )
        print(
            f"visnav-campaign: {campaign.name!r}: {summary.stored_before + summary.ran} of "
            f"{summary.total} cases stored ({summary.stored_before} before this run, "
            f"{summary.ran} now, {summary.failed} of them failed) on {summary.workers} "
            f"workers in {summary.wall_s:.1f} s"
            + (f", {summary.ran / summary.wall_s * 3600:.0f} cases/h" if summary.wall_s > 0 else "")
            + (f", {summary.duplicates} duplicates dropped" if summary.duplicates else "")
        )
        if summary.interrupted:
            print(
                "visnav-campaign: interrupted; run the same command again to finish",
                file=sys.stderr,
            )
            return 130
        if args.report:
            _report(args.out, None)
        return 0
    except KeyboardInterrupt:
        print("visnav-campaign: interrupted", file=sys.stderr)
        return 130
    except (VisnavTestbedError, OSError) as err:
        print(f"visnav-campaign: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
