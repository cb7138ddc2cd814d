"""``make demo``: the whole chain over localhost DDS, then the accuracy report.

Simulation path (default)::

    sim_node ──los, imu, truth/odom, /clock──▶ estimator_node ──pose, odom, …──▶ recorder_node

Hardware path (``--hardware 1``)::

    sensor_emulator ═serial (pty)═▶ driver_node ──los──▶ estimator_node ──▶ recorder_node

Each node runs as its own process, exactly as ``ros2 run`` would start it. The runner
waits on the ROS graph (subscriptions matched) rather than on fixed delays, lets the
scenario play at ``--rate`` × real time, stops every node with SIGINT, then reads the
recorded bag with :mod:`visnav_estimator.report` and prints the accuracy table beside the
seed's Table 7. It exits 0 only when poses were recorded, the recording holds every
filter message the demo's own subscriber saw published, and their errors stay within the
filter's 3σ bounds.
"""

from __future__ import annotations

import argparse
import math
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from visnav_msgs_py.processes import Proc, ros_node

NAMESPACE = "/visnav"
OUTPUT_TOPICS = (
    "/visnav/pose", "/visnav/twist", "/visnav/odom", "/visnav/pose_cov", "/visnav/glsdc/pose",
    "/visnav/beacons",
)
INPUT_TOPICS = ("/visnav/los", "/visnav/imu", "/visnav/truth/odom")
RECORDED_TOPICS = (*INPUT_TOPICS, *OUTPUT_TOPICS, "/diagnostics")
#: One message per filter estimate: the recording must hold every one the node published.
FILTER_TOPICS = ("/visnav/pose", "/visnav/twist", "/visnav/odom", "/visnav/pose_cov")
SCENARIO_SECONDS = 60.0


def _share_config(name: str) -> Path:
    """Path of a parameter file shipped in ``visnav_estimator/config``."""
    here = Path(__file__).resolve().parent
    for candidate in (here.parent / "config" / name, here / "config" / name):
        if candidate.exists():
            return candidate
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("visnav_estimator")) / "config" / name
    except ImportError:
        return here.parent / "config" / name


def _ros_env() -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randint(1, 101)))
    env.setdefault("MPLBACKEND", "Agg")
    env["PYTHONUNBUFFERED"] = "1"
    return env


class Watcher:
    """The demo's own view of the graph: subscription counts and poses received.

    Runs a node in a private context on a background thread, so the demo can wait on
    events (subscriptions matched, poses still arriving) instead of fixed delays.
    """

    def __init__(self) -> None:
        import threading

        import rclpy
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Odometry
        from rclpy.executors import SingleThreadedExecutor
        from visnav_msgs_py.ros import measurement_qos

        self._rclpy = rclpy
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("visnav_demo_watch", context=self.context)
        self.poses = 0
        self.last_pose = time.monotonic()
        self.node.create_subscription(
            PoseStamped, f"{NAMESPACE}/pose", self._on_pose, measurement_qos("reliable"),
            raw=True,
        )
        # A second subscriber on the simulator's truth topic: sim_node's
        # wait_for_subscribers counts every topic alike, and with the recorder and this one
        # on truth/odom it can wait for 2 everywhere, i.e. for the estimator too on los/imu.
        self.node.create_subscription(
            Odometry, f"{NAMESPACE}/truth/odom", lambda _data: None,
            measurement_qos("reliable"), raw=True,
        )
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while self.context.ok():
            try:
                self._executor.spin_once(timeout_sec=0.1)
            except Exception:  # the context went down under the executor: we are closing
                return

    def _on_pose(self, _data: bytes) -> None:
        self.poses += 1
        self.last_pose = time.monotonic()

    def wait_graph(self, timeout: float, checks: dict[str, int], procs: Sequence[Proc]) -> None:
        """Wait until each topic has at least the given number of subscriptions."""
        deadline = time.monotonic() + timeout
        while True:
            missing = {t: n for t, n in checks.items() if self.node.count_subscribers(t) < n}
            if not missing:
                return
            dead = [p.name for p in procs if not p.running()]
            if dead:
                raise RuntimeError(f"{dead!r} exited during start-up")
            if time.monotonic() > deadline:
                raise RuntimeError(f"subscriptions not matched within {timeout} s: {missing!r}")
            time.sleep(0.1)

    def wait_drained(self, quiet: float, timeout: float) -> None:
        """Wait until no pose has arrived for ``quiet`` seconds (at most ``timeout``)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() - self.last_pose < quiet and time.monotonic() < deadline:
            time.sleep(0.1)

    def close(self) -> None:
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)
        self._thread.join(timeout=2.0)


#: Default play rates (× real time). The hardware path runs the emulator, the driver
#: (Python per epoch, about 0.7 ms), the estimator and the recorder on the same cores;
#: at 4 × on a slow two-core machine the driver fell behind the emulator's 3.6k frames/s
#: (frames lost, beacons saturated by the delayed power loop, GLSDC outside 3σ).
SIM_RATE = 4.0
HARDWARE_RATE = 2.0


def play_rate(rate: float | None, hardware: bool) -> float:
    """``--rate``, or the default of the path (:data:`SIM_RATE`, :data:`HARDWARE_RATE`)."""
    if rate is not None:
        return rate
    return HARDWARE_RATE if hardware else SIM_RATE


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="visnav-demo", description=__doc__.splitlines()[0])
    parser.add_argument("--rate", type=float, default=None,
                        help=f"× real time (default {SIM_RATE:g}; {HARDWARE_RATE:g} on the "
                             "hardware path)")
    parser.add_argument("--hardware", type=int, choices=(0, 1), default=0,
                        help="1: serial emulator → driver_node instead of sim_node")
    parser.add_argument("--out", type=Path, default=Path("bags/demo"),
                        help="output directory (replaced): bag, logs, PNGs")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--params", type=Path, default=None,
                        help="estimator parameter file (default: shipped approach.yaml)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    args.rate = play_rate(args.rate, bool(args.hardware))
    if not args.rate > 0:
        print(f"visnav-demo: --rate must be > 0, got {args.rate!r}", file=sys.stderr)
        return 2
    out: Path = args.out
    if out.exists():
        shutil.rmtree(out)
    logs = out / "logs"
    logs.mkdir(parents=True)
    bag = out / "record"
    params = args.params or _share_config("approach.yaml")
    env = _ros_env()
    sim_time = "use_sim_time:=true"
    print(f"visnav demo: ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']} (localhost only), "
          f"rate {args.rate:g}x, {'hardware (serial) path' if args.hardware else 'simulator'}")
    from visnav_msgs_py.ros import OUTPUT_DEPTH  # rclpy too loads only when the demo runs

    from visnav_estimator.estimator import warm_up  # numba loads only when the demo runs

    started = time.monotonic()
    warm_up()  # the node processes then load the compiled kernels instead of compiling them
    print(f"estimator kernels ready ({time.monotonic() - started:.1f} s; compiled once, then "
          "cached)", flush=True)

    topics = "[" + ",".join(RECORDED_TOPICS) + "]"
    procs: list[Proc] = []
    status = 1
    truth_bag: Path | None = None
    calibration = Path()
    if args.hardware:
        try:
            calibration, truth_bag = _prepare_hardware(args, env, out)
        except RuntimeError as err:
            print(f"visnav demo: FAILED: {err}", file=sys.stderr)
            return 1
        sim_time = "use_sim_time:=false"
    watcher = Watcher()
    try:
        procs.append(Proc("recorder_node", ros_node(
            "visnav_msgs_py.recorder_node", "-p", f"topics:={topics}", "-p", f"output:={bag}",
            "-p", sim_time), env, logs))
        # Outputs come at args.rate x 100 Hz: the recorder may lag 1 s of them (ros.OUTPUT_DEPTH
        # is 1 s at 100 Hz; at 4x, 0.25 s lost epochs on a loaded machine).
        depth = max(OUTPUT_DEPTH, math.ceil(OUTPUT_DEPTH * args.rate))
        estimator_args = ["-r", f"__ns:={NAMESPACE}", "--params-file", str(params), "-p", sim_time,
                          "-p", f"output_depth:={depth}"]
        if args.hardware:
            estimator_args += ["-p", "mode:=ekf"]  # the serial sensor has no IMU
        procs.append(Proc("estimator_node", ros_node(
            "visnav_estimator.estimator_node", *estimator_args), env, logs))
        if args.hardware:
            watcher.wait_graph(60.0, {"/visnav/los": 1}, procs)
            source = _start_hardware_path(args, env, logs, procs, calibration)
        else:
            watcher.wait_graph(60.0, {"/visnav/los": 2, "/visnav/pose": 2}, procs)
            source = Proc("sim_node", ros_node(
                "visnav_sim.sim_node", "-r", f"__ns:={NAMESPACE}", "-p", "scenario:=approach",
                "-p", f"seed:={args.seed}", "-p", f"rate_factor:={args.rate}",
                # Every topic then has two subscribers matched before the first epoch:
                # los, imu and /clock the estimator and the recorder (which subscribes once
                # it has seen the publisher), truth/odom the recorder and the watcher.
                "-p", "wait_for_subscribers:=2"), env, logs)
            procs.append(source)
        started = time.monotonic()
        budget = SCENARIO_SECONDS / args.rate + 60.0
        print(f"running the {SCENARIO_SECONDS:.0f} s approach "
              f"(about {SCENARIO_SECONDS / args.rate:.0f} s of wall time) ...", flush=True)
        while source.running() and time.monotonic() - started < budget:
            if not all(p.running() for p in procs if p is not source):
                raise RuntimeError("a node exited while the scenario was running")
            time.sleep(0.2)
        if source.running():
            raise RuntimeError(f"{source.name} did not finish within {budget:.0f} s")
        # The estimator may still be working through queued epochs: wait for it.
        watcher.wait_drained(quiet=2.0, timeout=120.0)
        print(f"poses received by the demo's own subscriber: {watcher.poses}", flush=True)
        if watcher.poses == 0:
            raise RuntimeError("no pose was published")
        status = 0
    except RuntimeError as err:
        print(f"visnav demo: FAILED: {err}", file=sys.stderr)
        for p in procs:
            print(p.tail(), file=sys.stderr)
    finally:
        watcher.close()
        for p in reversed(procs):
            code = p.stop(timeout=15.0)
            if code not in (0, -signal.SIGINT, 130) and status == 0:
                print(f"visnav demo: {p.name} exited with status {code}", file=sys.stderr)
                print(p.tail(), file=sys.stderr)
                status = 1
    if status != 0:
        return status
    return _report(out, bag, truth_bag, watcher.poses)


def _run_step(name: str, argv: list[str], env: dict[str, str], log_dir: Path) -> None:
    """Run one preparation command to completion; raise with its log tail on failure."""
    log = log_dir / f"{name}.log"
    with log.open("w", encoding="utf-8") as fh:
        code = subprocess.call(argv, env=env, stdout=fh, stderr=subprocess.STDOUT)
    if code != 0:
        tail = log.read_text(encoding="utf-8", errors="replace").splitlines()[-10:]
        raise RuntimeError(f"{name} exited with status {code}:\n" + "\n".join(tail))


def _prepare_hardware(
    args: argparse.Namespace, env: dict[str, str], out: Path
) -> tuple[Path, Path]:
    """Calibrate the emulated sensor as a user calibrates theirs; write the truth bag.

    Returns the calibration file and the truth bag (the emulator speaks serial only, so
    the truth comes from the same scenario written offline; its stamps are scenario time,
    as are the driver's with ``stamp_source:=sensor``).
    """
    logs = out / "logs"
    py = sys.executable
    print("hardware path: simulated lab data set -> visnav-calibrate (two-step) ...", flush=True)
    _run_step("lab", [py, "-m", "visnav_sim.lab", "--out", str(out / "lab"),
                      "--scenario", "approach", "--seed", str(args.seed), "--no-bag"], env, logs)
    calibration = out / "calibration.json"
    _run_step("calibrate", [py, "-m", "visnav_driver.calibrate_cli",
                            "--data", str(out / "lab" / "calibration.csv"),
                            "--out", str(calibration), "--no-sweep",
                            # 30 x 30 local cells resolve this PSD's central defects; the
                            # seed's 12 x 12 leaves up to 13 % on GLSDC (bench_calibration_e2e)
                            "--grid", "30"], env, logs)
    truth = out / "truth"
    _run_step("truth", [py, "-m", "visnav_sim.cli", "--scenario", "approach",
                        "--seed", str(args.seed), "--out", str(truth)], env, logs)
    return calibration, truth


def _start_hardware_path(
    args: argparse.Namespace, env: dict[str, str], logs: Path, procs: list[Proc],
    calibration: Path,
) -> Proc:
    """Start the serial sensor emulator and the driver; return the emulator's process."""
    link = logs.parent / "visnav_sensor"
    emulator = Proc("sensor_emulator", [
        sys.executable, "-m", "visnav_sim.emulator", "--scenario", "approach",
        "--seed", str(args.seed), "--rate-factor", str(args.rate), "--link", str(link),
        "--wait-for-host",
    ], env, logs)
    procs.append(emulator)
    deadline = time.monotonic() + 30.0
    while not link.exists():
        if not emulator.running() or time.monotonic() > deadline:
            raise RuntimeError(f"the emulator did not create {link}")
        time.sleep(0.02)
    procs.append(Proc("driver_node", ros_node(
        "visnav_driver.driver_node", "-r", f"__ns:={NAMESPACE}", "-p", f"port:={link}",
        "-p", f"calibration_file:={calibration}", "-p", "stamp_source:=sensor",
        # activate once the estimator and the recorder are matched on los; the power
        # command sent on activation starts the emulator, so no epoch is lost
        "-p", "wait_for_subscribers:=2", "-p", "initial_power:=0.5"), env, logs))
    return emulator


def _check_bag(bag: Path, hardware: bool, poses: int) -> str:
    """Read the recorded bag with the independent mcap-ros2-support decoder.

    Returns an empty string when every expected topic decoded and the recording holds
    every filter message: as many ``pose`` as the demo's subscriber received (``poses``)
    and as many ``twist``, ``odom`` and ``pose_cov``; else the reason.
    """
    from collections import Counter

    from mcap_ros2.reader import read_ros2_messages

    files = sorted(bag.glob("*.mcap"))
    if not files:
        return f"no .mcap file in {bag}"
    counts: Counter[str] = Counter()
    for path in files:
        for msg in read_ros2_messages(str(path)):
            counts[msg.channel.topic] += 1
    expected = [t for t in RECORDED_TOPICS
                if not (hardware and t in ("/visnav/imu", "/visnav/truth/odom"))]
    print("recorded bag, decoded by mcap-ros2-support: " + ", ".join(
        f"{t} {counts[t]}" for t in expected))
    missing = [t for t in expected if counts[t] == 0]
    if missing:
        return f"topics missing from the bag: {missing!r}"
    short = {t: counts[t] for t in FILTER_TOPICS if counts[t] < poses}
    if short:
        return f"the recording lost filter messages: {short!r} of {poses} poses published"
    return ""


def _report(out: Path, bag: Path, truth_bag: Path | None, poses: int) -> int:
    """Run the accuracy report on the recorded bag; print the table; judge the run."""
    from visnav_estimator.report import demo_report

    problem = _check_bag(bag, hardware=truth_bag is not None, poses=poses)
    result = demo_report(bag, out, truth_bag)
    print(result.text)
    print(f"\nrecorded bag:   {bag}")
    print(f"plots (PNG):    {out}: {', '.join(f.name for f in result.files)}")
    print(f"node logs:      {out / 'logs'}")
    if not result.ok or problem:
        print(f"visnav demo: FAILED: {problem or result.reason}", file=sys.stderr)
        return 1
    print("visnav demo: OK")
    return 0


if __name__ == "__main__":
    sys.exit(main())
