"""``visnav-sim``: write a scenario to a rosbag2 MCAP bag, and/or draw its pictures.

Usage::

    visnav-sim --scenario approach --seed 1 --out bags/approach
    visnav-sim --scenario waypoints --duration 10 --plot plots/ --out bags/wp
    visnav-sim --scenario my_scenario.yaml --plot plots/

Topics (with ``--namespace``, default ``/visnav``): ``los``, ``imu``, ``truth/odom``.
Message stamps are integer nanoseconds of ROS time, ``--start-time-ns + k · period`` for
epoch k (default 0; e.g. ``--start-time-ns 1800000000000000000`` for wall-clock-like
stamps near 1.8e9 s). Same scenario and seed → identical message data, and another start
time shifts the stamps only.
Exits 0 on success, 2 with a one-line reason on bad input.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

from visnav_msgs_py.errors import VisnavMsgsError

from visnav_sim.bagwrite import write_bag
from visnav_sim.errors import SimError
from visnav_sim.scenario import SHIPPED_SCENARIOS, load_scenario
from visnav_sim.world import World

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``visnav-sim``."""
    p = argparse.ArgumentParser(
        prog="visnav-sim",
        description="Simulate a VisNav scenario (the seed's Chapter VI world) offline: write "
        "los, imu and truth/odom to a rosbag2 MCAP bag and/or draw the trajectory and the "
        "image-plane beacon tracks to PNG.",
    )
    p.add_argument(
        "--scenario",
        default="approach",
        help=f"shipped scenario name ({', '.join(SHIPPED_SCENARIOS)}) or a scenario YAML "
        "path (default: approach)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed, >= 0 (default: 0)")
    p.add_argument("--out", help="bag directory to create (must not exist)")
    p.add_argument("--plot", metavar="DIR", help="write trajectory.png and image_tracks.png here")
    p.add_argument("--duration", type=float, help="shorten (or lengthen) the run to this many s")
    p.add_argument("--namespace", default="/visnav", help="topic namespace (default: /visnav)")
    p.add_argument(
        "--start-time-ns", type=int, default=0,
        help="ROS time of the first epoch, integer ns (default: 0)",
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``visnav-sim``; returns the process exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.out is None and args.plot is None:
        parser.error("nothing to do: give --out DIR and/or --plot DIR")
    if args.seed < 0:
        parser.error(f"--seed must be >= 0, got {args.seed!r}")
    try:
        scenario = load_scenario(args.scenario)
        if args.duration is not None:
            scenario = scenario.with_duration(args.duration)
        start = time.perf_counter()
        world = World(scenario, args.seed, args.start_time_ns)
        if args.out is not None:
            summary = write_bag(world, args.out, args.namespace)
            counts = ", ".join(f"{k}: {v}" for k, v in summary.counts.items())
            print(
                f"visnav-sim: wrote {summary.path} ({counts}) in "
                f"{time.perf_counter() - start:.1f} s"
            )
        if args.plot is not None:
            from visnav_sim.plot import plot_world

            paths = plot_world(world, args.plot)
            print("visnav-sim: wrote " + ", ".join(str(p) for p in paths))
    except (SimError, VisnavMsgsError) as err:
        print(f"visnav-sim: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        where = f"; {args.out} holds the epochs written before it" if args.out else ""
        print(f"visnav-sim: interrupted{where}", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
