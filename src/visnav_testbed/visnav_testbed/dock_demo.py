"""``make demo DOCK=1``: the docking closed loop live over localhost DDS, then its plots.

::

    sim_node (closed loop) ──los, imu, truth/odom, /clock──▶ estimator_node ──odom, /diagnostics──▶
        docking_controller ──cmd_accel──▶ sim_node ──dock/contact──▶ (everyone)
    recorder_node records all of it

Each node runs as its own process, as ``ros2 run`` starts it
(:class:`visnav_testbed.live.LiveStack`). The demo starts the docking through the
controller's ``dock/start`` service, waits for the contact, stops every node, prints the
contact conditions against the capture envelope and the controller's transitions, and
writes the plots (trajectory top and side views with the corridor, estimation errors with
3σ bounds, commands, controller states) next to the bag. Exit 0 only on a captured
contact.
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

__all__ = ["controller_command", "controller_params", "corridor_of", "main"]

#: The docking demo's default play rate (× real time).
DOCK_RATE = 1.0


def controller_params() -> Path:
    """The reference controller's parameter file for the ``dock`` scenario (found, not
    imported: the controller is an example package above this one)."""
    import importlib.util

    spec = importlib.util.find_spec("visnav_docking_controller")
    if spec is not None and spec.origin is not None:
        here = Path(spec.origin).resolve().parent
        for candidate in (here.parent / "config" / "dock.yaml", here / "config" / "dock.yaml"):
            if candidate.exists():
                return candidate
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory("visnav_docking_controller")) / "config" / "dock.yaml"


def corridor_of(params: Path) -> tuple[Callable[[float], float], float]:
    """The docking corridor ``r(d)`` and the staging distance of a controller parameter
    file (the keys of the reference controller)."""
    import yaml

    data = yaml.safe_load(params.read_text(encoding="utf-8")) or {}
    values: dict[str, float] = {}
    for section in data.values():
        if isinstance(section, dict):
            values.update(section.get("ros__parameters", {}) or {})
    r_min = float(values.get("corridor_min_radius", 0.03))
    tan = math.tan(math.radians(float(values.get("corridor_half_angle_deg", 10.0))))
    return (lambda d: r_min + max(d, 0.0) * tan), float(values.get("staging_distance", 5.0))


def controller_command(namespace: str = "/visnav", params: Path | None = None) -> list[str]:
    """The command line of the reference controller node (sim time, the namespace)."""
    return [
        sys.executable, "-m", "visnav_docking_controller.controller_node", "--ros-args",
        "-r", f"__ns:={namespace}", "--params-file", str(params or controller_params()),
        "-p", "use_sim_time:=true",
    ]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="visnav-dock-demo",
                                     description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--rate", type=float, default=DOCK_RATE,
                        help=f"× real time (default {DOCK_RATE:g})")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--scenario", default="dock")
    parser.add_argument("--out", type=Path, default=Path("bags/demo_dock"),
                        help="output directory (replaced): bag, logs, PNGs")
    parser.add_argument("--timeout", type=float, default=300.0,
                        help="wall seconds to wait for the contact")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not args.rate > 0:
        print(f"visnav-dock-demo: --rate must be > 0, got {args.rate!r}", file=sys.stderr)
        return 2
    import numpy as np

    from visnav_testbed.dock_plots import plot_dock, read_dock_bag
    from visnav_testbed.live import LiveStack, LiveStackError
    from visnav_testbed.loop import dock_geometry, envelope_text

    out: Path = args.out
    if out.exists():
        shutil.rmtree(out)
    stack = LiveStack(out, scenario=args.scenario, seed=args.seed, rate_factor=args.rate,
                      record=True)
    print(f"visnav dock demo: ROS_DOMAIN_ID={stack.domain_id} (localhost only), "
          f"scenario {args.scenario!r}, seed {args.seed}, rate {args.rate:g}x", flush=True)
    status = 1
    geometry = dock_geometry(args.scenario)
    params = controller_params()
    try:
        stack.start(controller_command(params=params))
        print(f"dock/start: {stack.start_answer}; waiting for the contact ...", flush=True)
        contact = stack.wait_for_contact(args.timeout)
        print(f"\ncontact at run time {contact.time_s:.2f} s: "
              f"{'CAPTURED' if contact.captured else 'NOT CAPTURED'}")
        print(f"  closing speed {contact.closing_speed_m_s * 100:.2f} cm/s, lateral miss "
              f"{contact.lateral_miss_m * 100:.2f} cm, misalignment "
              f"{contact.misalignment_deg:.3f} deg")
        print(f"  ({envelope_text(geometry.envelope)})")
        lat = stack.latencies_s()
        if lat.size:
            p50, p90 = (1e3 * float(v) for v in np.percentile(lat, [50, 90]))
            print(f"  LOS -> command latency (seen by an observer node, wall clock): "
                  f"p50 {p50:.2f} ms, p90 {p90:.2f} ms over {lat.size} commands")
        status = 0 if contact.captured else 1
    except LiveStackError as err:
        print(f"visnav dock demo: FAILED: {err}", file=sys.stderr)
    finally:
        stack.stop()
    if stack.bag is not None and stack.bag.exists():
        corridor, staging = corridor_of(params)
        trace = read_dock_bag(stack.bag)
        transitions = list(zip(trace.t_state, trace.states, strict=True))
        shown = [f"{t:.1f} s {s}" for i, (t, s) in enumerate(transitions)
                 if i == 0 or s != transitions[i - 1][1]]
        print("controller states: " + " -> ".join(shown))
        paths = plot_dock(trace, out, geometry.port_position, geometry.port_axis, corridor,
                          staging)
        print(f"\nrecorded bag:   {stack.bag}")
        print("plots (PNG):    " + ", ".join(str(p) for p in paths))
        print(f"node logs:      {stack.logs}")
    print("visnav dock demo: OK" if status == 0 else "visnav dock demo: FAILED")
    return status


if __name__ == "__main__":
    sys.exit(main())
