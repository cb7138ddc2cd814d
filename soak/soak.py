"""Soak: simulator, estimator (``ekf_imu``) and recorder for a long run at wall-clock stamps.

``sim_node`` plays the ``hold`` scenario (station keeping 5 m from the beacons, 100 Hz
epochs and IMU) for ``--minutes`` of scenario time at ``--rate`` × real time, its stamps
starting at ``--start-time-ns`` (1.8e9 s: wall-clock-like); ``estimator_node`` runs
``ekf_imu`` on it (``use_sim_time``) and ``recorder_node`` records ``los``, ``imu``,
``truth/odom``, ``pose`` and ``odom``. The hold scenario is one long run (``duration``
overrides its 60 s), so the filter sees no jump of the trajectory a looped approach would
put in.

This process samples each node's RSS and CPU once a wall second (``/proc``) and
measures the LOS → pose latency of every epoch: a ``los`` set and the ``pose`` of the
same ``header.stamp`` (the estimator stamps a pose with its epoch's stamp) are both
received here, and the latency is the difference of the two receive times (negative
when this process took the set later than the estimator published its pose, as on a
loaded machine; the pair still counts as delivered). It writes
``soak.png`` (RSS, CPU and latency percentiles over scenario time) and ``soak.md``
(the table and the verdict) to ``--out``.

The soak holds when, for every node, RSS grows by less than 5 MB from the end of the
warm-up (the first 10 % of the run) to the end; no epoch is lost (every set the simulator
published reached the estimator, which published its pose, and the recorder); and the
latency p50 of the last ``--minutes``/6 (5 min of a 30 min run) is within 10 % of the
first's. Exit status 0 when it holds, 1 when not, 2 when the run itself failed.

Usage: ``make soak`` (30 min of scenario time), or ``.venv/bin/python soak/soak.py
--minutes 3`` for a short run.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import signal
import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
NS = "/visnav"
RECORDED = ["/visnav/los", "/visnav/imu", "/visnav/truth/odom", "/visnav/pose", "/visnav/odom"]
WALL_START_NS = 1_800_000_000 * 10**9
RSS_LIMIT_MB = 5.0
P50_TOLERANCE = 0.10
CLK_TCK = os.sysconf("SC_CLK_TCK")
PAGE = os.sysconf("SC_PAGE_SIZE")


@dataclass
class Node:
    """A node process of the soak, its log file and its resource samples."""

    name: str
    proc: subprocess.Popen[bytes]
    log: Path
    samples: list[tuple[float, float, float]] = field(default_factory=list)  # t, RSS MB, CPU %
    _last: tuple[float, float] | None = None

    def sample(self, scenario_s: float) -> None:
        """Append (scenario time, RSS in MB, CPU % since the last sample)."""
        try:
            stat = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
            statm = Path(f"/proc/{self.proc.pid}/statm").read_text().split()
        except OSError:
            return
        cpu_s = (int(stat[11]) + int(stat[12])) / CLK_TCK  # utime + stime
        now = time.monotonic()
        rss = int(statm[1]) * PAGE / 2**20
        if self._last is not None:
            cpu = 100.0 * (cpu_s - self._last[1]) / max(now - self._last[0], 1e-6)
            self.samples.append((scenario_s, rss, cpu))
        self._last = (now, cpu_s)

    def tail(self, lines: int = 20) -> str:
        text = self.log.read_text(encoding="utf-8", errors="replace").splitlines()
        return "\n".join(f"  {self.name}| {line}" for line in text[-lines:])

    def stop(self, timeout: float = 60.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return int(self.proc.returncode)


def _stamp(data: bytes) -> int:
    """``header.stamp`` of a CDR message that starts with a std_msgs/Header, ns."""
    sec, nanosec = struct.unpack_from("<iI", data, 4)
    return sec * 1_000_000_000 + nanosec


class Monitor:
    """Receives ``los`` and ``pose`` (and ``truth/odom``, for the simulator's start) and
    pairs them by stamp: the latency of each epoch, on this process's monotonic clock."""

    def __init__(self) -> None:
        import rclpy
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Odometry
        from rclpy.experimental import EventsExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import PointCloud2

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("soak_monitor", context=self.context)
        keep_all = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                              history=HistoryPolicy.KEEP_ALL)  # fmt: skip
        self.los_at: dict[int, int] = {}  # stamp -> receive time, until its pose comes
        self.pose_at: dict[int, int] = {}  # a pose that came before its set (this process late)
        self.los_count = 0
        self.first_stamp: int | None = None
        self.last_stamp = 0
        self.pairs: list[tuple[int, int]] = []  # (stamp, latency ns)
        self.last_pose_wall = time.monotonic()
        self.node.create_subscription(PointCloud2, f"{NS}/los", self._on_los, keep_all, raw=True)
        self.node.create_subscription(PoseStamped, f"{NS}/pose", self._on_pose, keep_all,
                                      raw=True)  # fmt: skip
        # sim_node's wait_for_subscribers counts subscriptions per topic: with these,
        # every topic has 3 (los: estimator, recorder, here; imu and /clock: estimator,
        # recorder, here; truth/odom: recorder and two here), so the simulator starts
        # only once the recorder, which subscribes after it sees the publishers, is in.
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import Imu

        def drop(_data: bytes) -> None:
            return None

        for msg_type, topic, copies in ((Imu, f"{NS}/imu", 1), (Odometry, f"{NS}/truth/odom", 2),
                                        (Clock, "/clock", 1)):  # fmt: skip
            for _ in range(copies):
                self.node.create_subscription(msg_type, topic, drop, keep_all, raw=True)
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._running = True
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while self._running:
            self.executor.spin_once(timeout_sec=0.1)

    def _on_los(self, data: bytes) -> None:
        now = time.monotonic_ns()
        stamp = _stamp(data)
        self.los_count += 1
        early = self.pose_at.pop(stamp, None)
        if early is None:
            self.los_at[stamp] = now
        else:  # the estimator was quicker than this process: a negative latency
            self.pairs.append((stamp, early - now))
        if self.first_stamp is None:
            self.first_stamp = stamp
        self.last_stamp = max(self.last_stamp, stamp)

    def _on_pose(self, data: bytes) -> None:
        now = time.monotonic_ns()
        self.last_pose_wall = time.monotonic()
        stamp = _stamp(data)
        sent = self.los_at.pop(stamp, None)
        if sent is None:
            self.pose_at[stamp] = now
        else:
            self.pairs.append((stamp, now - sent))

    def scenario_s(self) -> float:
        return 0.0 if self.first_stamp is None else (self.last_stamp - self.first_stamp) * 1e-9

    def subscribers(self, topic: str) -> int:
        return int(self.node.count_subscribers(topic))

    def close(self) -> None:
        self._running = False
        self._thread.join(timeout=5.0)
        self.executor.shutdown()
        self.node.destroy_node()
        import rclpy

        rclpy.try_shutdown(context=self.context)


def _start(name: str, module: str, args: list[str], logs: Path, env: dict[str, str]) -> Node:
    log = logs / f"{name}.log"
    stream = log.open("wb")
    proc = subprocess.Popen(
        [sys.executable, "-m", module, "--ros-args", *args], env=env, stdout=stream,
        stderr=subprocess.STDOUT,
    )  # fmt: skip
    return Node(name, proc, log)


def _wait(what: str, done: object, timeout: float, nodes: list[Node]) -> None:
    deadline = time.monotonic() + timeout
    while not done():  # type: ignore[operator]
        for n in nodes:
            if n.proc.poll() is not None:
                raise RuntimeError(f"{n.name} exited ({n.proc.returncode}) while waiting for "
                                   f"{what}:\n{n.tail()}")  # fmt: skip
        if time.monotonic() > deadline:
            raise RuntimeError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(0.1)


def _windows(pairs: np.ndarray, t0: int, width_s: float, end_s: float) -> list[tuple[float, ...]]:
    """Per window of scenario time: (start s, count, p50, p90, p99, max latency in ms)."""
    out = []
    t = (pairs[:, 0] - t0) * 1e-9
    lat = pairs[:, 1] * 1e-6
    start = 0.0
    while start < end_s - 1e-9:
        sel = lat[(t >= start) & (t < start + width_s)]
        if sel.size:
            p50, p90, p99 = np.percentile(sel, [50, 90, 99])
            out.append((start, float(sel.size), p50, p90, p99, float(sel.max())))
        start += width_s
    return out


def _median_rss(samples: list[tuple[float, float, float]], lo: float, hi: float) -> float:
    vals = [rss for t, rss, _ in samples if lo <= t <= hi]
    return float(np.median(vals)) if vals else float("nan")


def run(args: argparse.Namespace) -> int:
    out: Path = args.out
    if out.exists():
        shutil.rmtree(out)
    logs = out / "logs"
    logs.mkdir(parents=True)
    bag = out / "bag"
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["RCUTILS_LOGGING_BUFFERED_STREAM"] = "0"
    seconds = args.minutes * 60.0
    params = ROOT / "src" / "visnav_estimator" / "config" / "hold.yaml"
    # outputs come at rate × 100 Hz: 2 s of them may wait for a slow reader
    depth = max(100, int(200 * args.rate))
    nodes: list[Node] = []
    monitor = Monitor()
    status = 2
    try:
        nodes.append(_start("recorder_node", "visnav_msgs_py.recorder_node", [
            "-p", "topics:=[" + ",".join(RECORDED) + "]", "-p", f"output:={bag}",
            "-p", "use_sim_time:=true"], logs, env))  # fmt: skip
        nodes.append(_start("estimator_node", "visnav_estimator.estimator_node", [
            "-r", f"__ns:={NS}", "--params-file", str(params), "-p", "mode:=ekf_imu",
            "-p", "use_sim_time:=true", "-p", f"output_depth:={depth}"], logs, env))  # fmt: skip
        _wait("the estimator to subscribe", lambda: monitor.subscribers(f"{NS}/los") >= 2, 120.0,
              nodes)  # fmt: skip
        sim = _start("sim_node", "visnav_sim.sim_node", [
            "-r", f"__ns:={NS}", "-p", "scenario:=hold", "-p", f"seed:={args.seed}",
            "-p", f"rate_factor:={args.rate}", "-p", f"duration:={seconds}",
            "-p", f"start_time_ns:={args.start_time_ns}",
            "-p", "wait_for_subscribers:=3"], logs, env)  # fmt: skip
        nodes.append(sim)
        print(f"soak: {args.minutes:g} min of the hold scenario at {args.rate:g}x "
              f"(about {seconds / args.rate / 60:.1f} min of wall time), logs in {logs}",
              flush=True)  # fmt: skip
        wall0 = time.monotonic()
        next_report = wall0 + 30.0
        while sim.proc.poll() is None:
            for n in nodes:
                n.sample(monitor.scenario_s())
                if n is not sim and n.proc.poll() is not None:
                    raise RuntimeError(f"{n.name} exited ({n.proc.returncode}):\n{n.tail()}")
            if time.monotonic() > next_report:
                next_report += 30.0
                print(f"  scenario {monitor.scenario_s():7.1f} s, {monitor.los_count} sets, "
                      f"{len(monitor.pairs)} poses", flush=True)  # fmt: skip
            if time.monotonic() - wall0 > seconds / args.rate * 3 + 120:
                raise RuntimeError("the simulator did not finish in three times its wall time")
            time.sleep(1.0)
        if sim.proc.returncode != 0:
            raise RuntimeError(f"sim_node exited with {sim.proc.returncode}:\n{sim.tail()}")
        # the estimator may still be working through queued epochs
        while time.monotonic() - monitor.last_pose_wall < 3.0 and monitor.los_at:
            time.sleep(0.2)
        for n in nodes:
            n.sample(monitor.scenario_s())
        status = 0
    except RuntimeError as err:
        print(f"soak: FAILED: {err}", file=sys.stderr)
    finally:
        codes = {n.name: n.stop() for n in reversed(nodes)}
        monitor.close()
    if status:
        for n in nodes:
            print(n.tail(), file=sys.stderr)
        return status
    return report(args, out, nodes, monitor, codes)


def _published(log: Path) -> int | None:
    """The epoch count of the simulator's closing line."""
    found = re.findall(r"(\d+) epochs", log.read_text(encoding="utf-8", errors="replace"))
    return int(found[-1]) if found else None


def report(args: argparse.Namespace, out: Path, nodes: list[Node], monitor: Monitor,
           codes: dict[str, int]) -> int:  # fmt: skip
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import yaml

    seconds = args.minutes * 60.0
    warm = 0.1 * seconds
    width = seconds / 6.0  # 5 min of a 30 min run
    pairs = np.array(monitor.pairs, dtype=np.int64).reshape(-1, 2)
    t0 = monitor.first_stamp or 0
    info = yaml.safe_load((out / "bag" / "metadata.yaml").read_text())[
        "rosbag2_bagfile_information"]
    recorded = {e["topic_metadata"]["name"]: e["message_count"]
                for e in info["topics_with_message_count"]}  # fmt: skip
    published = _published(next(n for n in nodes if n.name == "sim_node").log)
    lost_estimator = len(monitor.los_at)
    counts = {
        "published by sim_node": published,
        "received here": monitor.los_count,
        "poses matched by stamp": int(pairs.shape[0]),
        "sets without a pose": lost_estimator,
        "poses without a set": len(monitor.pose_at),
        "poses before their set (negative latency)": int(np.count_nonzero(pairs[:, 1] < 0)),
        "los recorded": recorded.get("/visnav/los"),
        "pose recorded": recorded.get("/visnav/pose"),
    }
    no_loss = (
        published is not None
        and monitor.los_count == published
        and pairs.shape[0] == published
        and lost_estimator == 0
        and recorded.get("/visnav/los") == published
        and recorded.get("/visnav/pose") == published
    )
    growth = {n.name: _median_rss(n.samples, seconds - 0.02 * seconds, seconds + 1)
              - _median_rss(n.samples, warm - 0.02 * seconds, warm + 0.02 * seconds)
              for n in nodes}  # fmt: skip
    rss_ok = all(g < RSS_LIMIT_MB for g in growth.values())  # NaN (no samples): fails
    first = _windows(pairs, t0, width, width) if pairs.size else []
    last_start = t0 + int((seconds - width) * 1e9)
    last = _windows(pairs[pairs[:, 0] >= last_start], last_start, width, width) if pairs.size \
        else []  # fmt: skip
    p50_first = first[0][2] if first else float("nan")
    p50_last = last[0][2] if last else float("nan")
    latency_ok = abs(p50_last - p50_first) <= P50_TOLERANCE * p50_first  # either way
    holds = no_loss and rss_ok and latency_ok
    table = _windows(pairs, t0, seconds / 30.0, seconds) if pairs.size else []

    fig, axes = plt.subplots(3, 1, figsize=(10, 10), sharex=True)
    for n in nodes:
        t = np.array([s[0] for s in n.samples]) / 60.0
        axes[0].plot(t, [s[1] for s in n.samples], label=n.name)
        axes[1].plot(t, [s[2] for s in n.samples], label=n.name)
    axes[0].axvline(warm / 60.0, color="grey", linestyle=":", label="end of warm-up")
    after = [s[1] for n in nodes for s in n.samples if s[0] >= warm]
    if after:  # a start-up peak (the simulator building its scenario) would flatten the rest
        axes[0].set_ylim(0.0, 1.3 * max(after))
        peaks = [f"{n.name} {max(s[1] for s in n.samples):.0f} MB" for n in nodes if n.samples]
        axes[0].set_title("peak RSS: " + ", ".join(peaks), fontsize=9)
    axes[0].set_ylabel("RSS (MB)")
    axes[1].set_ylabel("CPU (% of a core)")
    if table:
        tw = np.array([(w[0] + seconds / 60.0) / 60.0 for w in table])  # window centres
        for col, label in ((2, "p50"), (3, "p90"), (4, "p99")):
            axes[2].plot(tw, np.maximum([w[col] for w in table], 1e-2), marker=".", label=label)
    axes[2].set_ylabel("LOS → pose latency (ms)")
    axes[2].set_yscale("log")
    axes[2].set_xlabel("scenario time (min)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    fig.suptitle(f"soak: hold scenario, ekf_imu, {args.minutes:g} min at {args.rate:g}x, "
                 f"stamps from {t0 * 1e-9:.3f} s")  # fmt: skip
    fig.tight_layout()
    fig.savefig(out / "soak.png", dpi=90)

    lines = [
        f"# Soak: {args.minutes:g} min of scenario time at {args.rate:g}x",
        "",
        f"Stamps from {t0} ns ({t0 * 1e-9:.3f} s); warm-up {warm:.0f} s; node exit codes "
        f"{codes}.",
        "",
        "| epochs | count |", "|---|---|",
        *[f"| {k} | {v} |" for k, v in counts.items()],
        "",
        "| node | RSS at warm-up end (MB) | RSS at end (MB) | growth (MB) | mean CPU (%) |",
        "|---|---|---|---|---|",
    ]
    for n in nodes:
        cpu = np.mean([s[2] for s in n.samples if s[0] >= warm]) if n.samples else float("nan")
        start = _median_rss(n.samples, warm - 0.02 * seconds, warm + 0.02 * seconds)
        lines.append(f"| {n.name} | {start:.1f} | {start + growth[n.name]:.1f} | "
                     f"{growth[n.name]:+.2f} | {cpu:.0f} |")  # fmt: skip
    lines += [
        "",
        "| scenario window (s) | epochs | p50 (ms) | p90 (ms) | p99 (ms) | max (ms) |",
        "|---|---|---|---|---|---|",
        *[f"| {w[0]:.0f}–{w[0] + seconds / 30:.0f} | {w[1]:.0f} | {w[2]:.3f} | {w[3]:.3f} | "
          f"{w[4]:.3f} | {w[5]:.2f} |" for w in table],
        "",
        f"- no epoch lost: {'yes' if no_loss else 'NO'}",
        f"- RSS growth after warm-up < {RSS_LIMIT_MB:g} MB: {'yes' if rss_ok else 'NO'} "
        f"({', '.join(f'{k} {v:+.2f}' for k, v in growth.items())})",
        f"- latency p50, first {width / 60:g} min {p50_first:.3f} ms, last {p50_last:.3f} ms "
        f"({(p50_last / p50_first - 1):+.1%}; within {P50_TOLERANCE:.0%}: "
        f"{'yes' if latency_ok else 'NO'})",
        f"- **the soak {'holds' if holds else 'does NOT hold'}**",
    ]
    (out / "soak.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))
    print(f"\nwritten: {out / 'soak.png'}, {out / 'soak.md'}")
    if not args.keep_bag:
        shutil.rmtree(out / "bag")
    return 0 if holds else 1


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=30.0, help="scenario time (min)")
    parser.add_argument("--rate", type=float, default=5.0, help="simulated s per wall s")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--start-time-ns", type=int, default=WALL_START_NS,
                        help="ROS time of the first epoch (ns; default 1.8e9 s)")  # fmt: skip
    parser.add_argument("--out", type=Path, default=ROOT / "soak" / "out")
    parser.add_argument("--keep-bag", action="store_true", help="keep the recorded bag")
    args = parser.parse_args()
    if args.minutes <= 0 or args.rate <= 0:
        parser.error("--minutes and --rate must be > 0")
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
