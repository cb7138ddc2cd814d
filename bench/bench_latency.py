"""Live latency of the estimator: ``los`` published → ``pose`` received, over DDS.

The estimator node runs as its own process (``python -m visnav_estimator.estimator_node
--ros-args -r __ns:=/visnav --params-file src/visnav_estimator/config/approach.yaml -p
mode:=M``) and so does the pass-through node ``bench/latency_passthrough.py`` (namespace
``/visnav_floor``, the estimator node's executor), whose latency is the floor of rclpy +
DDS on this machine. This process publishes line-of-sight sets (and in ``ekf_imu`` mode
IMU samples, to the pass-through node too, which takes and drops them) that
``visnav_sim``'s World makes for the ``approach`` scenario (8 beacons) and receives the
poses; a pose is matched to its epoch by header stamp (SPEC §2: the epoch's stamp
exactly; the table counts the poses whose stamp is exact), and its latency is receive
time minus publish time, both on this process's monotonic clock. Stamps are integer ns
near the wall clock (~1.8e9 s), and in ``ekf_imu`` mode each epoch's IMU sample is
stamped at the epoch's own stamp.

Blocks alternate: for each estimator mode, at 100 Hz and at 1 kHz, a pass-through
block then an estimator block, repeated ``--rounds`` times. 1 kHz epochs reuse the
100 Hz geometry with stamps 1 ms apart (``t_offset`` scaled by the same factor so
every beacon sample stays inside its epoch, the IMU's angular rate by 10 and specific
force by 100 so that it agrees with the time-compressed motion); each node sees
strictly increasing stamps over the whole run. After a block the bench waits while
poses keep arriving; an epoch is dropped when its pose has not come once none has
arrived for ``DRAIN`` seconds. A node slower than the epoch rate queues (reliable,
keep-all QoS), so its latency grows through the block; the table then shows it as a
large p50 rather than as drops.

All of that runs with the estimator's default ``spin:=predict`` (it blocks between
epochs, but shortly before each expected epoch of a regular stream it rehearses its pose
path and polls: :mod:`visnav_estimator.prewarm`) beside the pass-through node blocking
between messages; then the 100 Hz blocks run again with both blocking (``spin:=wait``)
and with both polling (``estimator_node`` ``spin:=busy``, the pass-through ``--busy``,
a core kept busy each).

Targets (benchmark, not a test): no dropped epoch, every pose stamp equal to its los
stamp, a p50 within 0.5 ms and a p90 within 1 ms of the floor, at 100 Hz and 1 kHz.
The script also prints the per-epoch cost of the node's stages, measured in this
process on the same epochs, back to back, after 10 ms of idle (what a 100 Hz stream
leaves between epochs: this machine runs the same code several times slower just after
idling) and after ``spin:=predict``'s rehearsal (an A/B of the three, alternating epoch
by epoch), and checks the CDR fast paths of
``visnav_msgs_py`` byte for byte against rosbags' serializer. Exits 0 when the run
completes and the fast paths agree, 1 otherwise.
"""

from __future__ import annotations

import argparse
import bisect
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_STATIC_PEERS", None)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
from _results import fmt, record

REPO = Path(__file__).resolve().parents[1]
PARAMS = REPO / "src" / "visnav_estimator" / "config" / "approach.yaml"
PASSTHROUGH = Path(__file__).resolve().parent / "latency_passthrough.py"

#: An epoch is dropped when no pose has arrived for this long after its block, s.
DRAIN = 0.5
#: Seconds to wait for a child's topics to be matched.
DISCOVERY_TIMEOUT = 120.0  # s: a node process loads its kernels first (slow on a loaded machine)
#: Epoch period of the scenario's geometry, s.
BASE_PERIOD = 0.01


@dataclass
class Block:
    """One measured block: who, at what rate, and the latency of every epoch."""

    node: str          # "floor" or "estimator"
    mode: str          # estimator mode the block belongs to
    spin: str          # the estimator's spin mode: "predict", "wait" or "busy" (SPIN_MODES)
    rate: int          # Hz
    latencies: list[float]  # s, matched epochs
    published: int
    dropped: int
    exact: int = 0     # poses whose stamp equals their los stamp
    cpu: float = float("nan")  # the node process's CPU time over the block's wall time


class Scenario:
    """Pre-encoded epochs of the approach scenario, restamped per block."""

    def __init__(self, n_epochs: int, seed: int = 0) -> None:
        from visnav_sim.scenario import load_scenario
        from visnav_sim.world import World

        self.scenario = load_scenario("approach")
        world = World(self.scenario, seed=seed)
        n = min(n_epochs, world.n_epochs - 1)
        self.los = [world.epoch(k).los for k in range(1, n + 1)]
        self.imu = [world.imu_samples(k)[-1] for k in range(1, n + 1)]
        self.next = 0

    def take(self, count: int, start: int, period: float, with_imu: bool
             ) -> tuple[list[bytes], list[bytes], list[int]]:
        """Encode the next ``count`` epochs stamped ``start + i * period`` (``start`` ns,
        wall-clock like; the IMU sample of an epoch at the epoch's own stamp).

        Returns:
            (los CDR bytes, IMU CDR bytes (empty unless ``with_imu``), stamps in ns).
        """
        from visnav_msgs_py.cdr import serialize
        from visnav_msgs_py.los import los_to_cdr

        from visnav_msgs_py import builders

        if self.next + count > len(self.los):
            self.next = 0  # wrap: the filter sees a jump, still every epoch is measured
        scale = period / BASE_PERIOD
        los_bytes: list[bytes] = []
        imu_bytes: list[bytes] = []
        stamps: list[int] = []
        a_var = self.scenario.imu.accel.white_sigma**2
        g_var = self.scenario.imu.gyro.white_sigma**2
        for i in range(count):
            k = self.next + i
            stamp = start + i * round(period * 1e9)
            los = self.los[k]._replace(stamp=stamp, t_offset=self.los[k].t_offset * scale)
            los_bytes.append(los_to_cdr(los))
            stamps.append(stamp)
            if with_imu:
                # Time compressed by `scale`: rates grow by 1/scale, accelerations by 1/scale².
                s = self.imu[k]
                msg = builders.imu(stamp, self.scenario.sensor_frame, s.accel / scale**2,
                                   s.gyro / scale, a_var, g_var)
                imu_bytes.append(serialize(msg, "sensor_msgs/msg/Imu"))
        self.next += count
        return los_bytes, imu_bytes, stamps


class Child:
    """A node process with its log in a temporary file; stopped with SIGINT."""

    def __init__(self, name: str, argv: list[str]) -> None:
        self.name = name
        # The log lives as long as the child; stop() closes it.
        self.log = tempfile.NamedTemporaryFile(  # noqa: SIM115
            prefix=f"bench_latency_{name}_", suffix=".log"
        )
        self.proc = subprocess.Popen(
            argv, cwd=REPO, env=dict(os.environ), stdout=self.log, stderr=subprocess.STDOUT
        )

    def alive(self) -> bool:
        return self.proc.poll() is None

    def cpu_seconds(self) -> float:
        """User + system CPU time of the process so far, s (NaN once it is gone)."""
        try:
            fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            return float("nan")
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def tail(self, lines: int = 15) -> str:
        self.log.flush()
        text = Path(self.log.name).read_text(errors="replace").splitlines()
        return "\n".join(text[-lines:])

    def stop(self) -> int:
        """SIGINT, then SIGTERM/SIGKILL if it does not exit; returns the exit status."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                self.proc.terminate()
                try:
                    self.proc.wait(timeout=5.0)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait()
        rc = int(self.proc.returncode)
        self.log.close()
        return rc


class Harness:
    """Publishers and receivers of this process, spun by an executor thread."""

    def __init__(self) -> None:
        import rclpy
        from geometry_msgs.msg import PoseStamped
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import Imu, PointCloud2
        from visnav_msgs_py.ros import measurement_qos, output_qos

        rclpy.init()
        self.rclpy = rclpy
        self.node = rclpy.create_node("bench_latency")
        qos = measurement_qos("reliable")
        self.los_pub = {
            "floor": self.node.create_publisher(PointCloud2, "/visnav_floor/los", qos),
            "estimator": self.node.create_publisher(PointCloud2, "/visnav/los", qos),
        }
        self.imu_pub = {
            "floor": self.node.create_publisher(Imu, "/visnav_floor/imu", qos),
            "estimator": self.node.create_publisher(Imu, "/visnav/imu", qos),
        }
        self.received: dict[str, list[tuple[int, bytes]]] = {"floor": [], "estimator": []}
        self.exact: dict[str, int] = {"floor": 0, "estimator": 0}
        self.pose_sub = {
            who: self.node.create_subscription(
                PoseStamped, topic, self._receiver(who), output_qos(), raw=True
            )
            for who, topic in (("floor", "/visnav_floor/pose"), ("estimator", "/visnav/pose"))
        }
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _receiver(self, who: str):  # type: ignore[no-untyped-def]
        sink = self.received[who]
        clock = time.perf_counter_ns

        def on_pose(data: bytes) -> None:
            sink.append((clock(), data[4:12]))

        return on_pose

    def wait_matched(self, who: str, child: Child, with_imu: bool) -> None:
        """Block until ``who``'s los (and imu) subscription and pose publisher are seen."""
        deadline = time.monotonic() + DISCOVERY_TIMEOUT
        while time.monotonic() < deadline:
            if not child.alive():
                raise RuntimeError(f"{child.name} exited:\n{child.tail()}")
            ok = (
                self.los_pub[who].get_subscription_count() > 0
                and self.pose_sub[who].get_publisher_count() > 0
                and (not with_imu or self.imu_pub[who].get_subscription_count() > 0)
            )
            if ok:
                return
            time.sleep(0.05)
        raise RuntimeError(f"{child.name} not discovered in {DISCOVERY_TIMEOUT} s")

    def run_block(self, who: str, los: list[bytes], imu: list[bytes], stamps: list[int],
                  period: float) -> tuple[list[float], int]:
        """Publish one block at ``1/period`` Hz; return (latencies s, dropped epochs)."""
        sink = self.received[who]
        sink.clear()
        pub = self.los_pub[who]
        imu_pub = self.imu_pub[who]
        sent = [0] * len(los)
        clock = time.perf_counter_ns
        t0 = time.perf_counter() + 0.01
        for i, data in enumerate(los):
            delay = t0 + i * period - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            if imu:
                imu_pub.publish(imu[i])
            sent[i] = clock()
            pub.publish(data)
        # Drain: a node that fell behind keeps delivering; stop when all poses are in, or
        # when none has arrived for DRAIN seconds (then the missing ones are dropped).
        seen, quiet_since = -1, time.perf_counter()
        while len(sink) < len(los) and time.perf_counter() - quiet_since < DRAIN:
            if len(sink) != seen:
                seen, quiet_since = len(sink), time.perf_counter()
            time.sleep(0.01)
        first: dict[int, int] = {}
        exact = 0
        for t_recv, raw in list(sink):
            sec = int.from_bytes(raw[:4], "little", signed=True)
            ns = sec * 1_000_000_000 + int.from_bytes(raw[4:], "little")
            k = bisect.bisect_right(stamps, ns) - 1
            if 0 <= k < len(stamps) and (k + 1 == len(stamps) or ns < stamps[k + 1]):
                first.setdefault(k, t_recv)
                exact += ns == stamps[k]
        self.exact[who] = exact
        latencies = [(t - sent[k]) * 1e-9 for k, t in sorted(first.items())]
        return latencies, len(los) - len(first)

    def publish_cost(self, messages: list[tuple[str, str, bytes]], repeat: int = 500) -> float:
        """Median cost of publishing one epoch's output bytes to matched readers, s.

        Args:
            messages: (topic, msgtype, CDR bytes) of one epoch, as the node publishes them.
            repeat: epochs timed.
        """
        from visnav_msgs_py.ros import output_qos, rclpy_class

        pubs = []
        for i, (_topic, msgtype, data) in enumerate(messages):
            name = f"/visnav_bench_sink/m{i}"
            cls = rclpy_class(msgtype)
            pubs.append((self.node.create_publisher(cls, name, output_qos()), data))
            self.node.create_subscription(cls, name, lambda _m: None, output_qos(), raw=True)
        deadline = time.monotonic() + DISCOVERY_TIMEOUT
        while any(p.get_subscription_count() == 0 for p, _ in pubs):
            if time.monotonic() > deadline:
                raise RuntimeError("publish-cost readers not matched")
            time.sleep(0.02)
        cost = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            for pub, data in pubs:
                pub.publish(data)
            cost.append(time.perf_counter() - t0)
            time.sleep(0.002)
        return float(np.median(cost))

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown()


#: IMU plausibility limits for the time-compressed 1 kHz blocks: their specific force is
#: the scenario's times 100 (its 0.3 m/s² bias becomes 30 m/s²) and their rate times 10,
#: beyond the defaults sized for a real IMU; the limits scale alike.
_COMPRESSED_IMU = ("accel_range:=4000.0", "accel_max_step:=2000.0", "gyro_range:=35.0",
                   "gyro_max_step:=17.5")


def _estimator_argv(mode: str, spin: str) -> list[str]:
    imu = [arg for p in _COMPRESSED_IMU for arg in ("-p", p)]
    return [
        sys.executable, "-m", "visnav_estimator.estimator_node", "--ros-args",
        "-r", "__ns:=/visnav", "--params-file", str(PARAMS), "-p", f"mode:={mode}",
        "-p", f"spin:={spin}", *imu, "--log-level", "warn",
    ]


def _floor_argv(spin: str) -> list[str]:
    busy = ["--busy"] if spin == "busy" else []
    return [sys.executable, str(PASSTHROUGH), *busy, "--ros-args",
            "-r", "__ns:=/visnav_floor", "--log-level", "warn"]  # fmt: skip


#: The estimator's spin modes measured, and at which rates (the default first).
SPIN_BLOCKS: tuple[tuple[str, tuple[int, ...]], ...] = (
    ("predict", (100, 1000)), ("wait", (100,)), ("busy", (100,)),
)
SPINS = tuple(spin for spin, _ in SPIN_BLOCKS)


def measure(harness: Harness, rounds: int, seconds_100: float, seconds_1k: float,
            warmup: float, spins: tuple[str, ...] = SPINS) -> list[Block]:
    """Run every block; return them in run order.

    First with the estimator's default ``spin:=predict`` beside the blocking pass-through,
    at 100 Hz and 1 kHz; then, at 100 Hz, with both blocking (``spin:=wait``) and with
    both polling (``spin:=busy`` and the pass-through's ``--busy``).
    """
    per_mode = int(warmup * 100) + rounds * (int(seconds_100 * 100) + int(seconds_1k * 1000))
    scen = Scenario(per_mode)
    blocks: list[Block] = []
    wall = time.time_ns() // 10**6 * 10**6 + 123_457  # wall-clock stamps, ns
    clock = {"floor": wall, "estimator": wall}  # next stamp per node process, ns
    for spin, rates in (block for block in SPIN_BLOCKS if block[0] in spins):
        floor = Child(f"floor_{spin}", _floor_argv(spin))
        try:
            harness.wait_matched("floor", floor, with_imu=True)
            for mode in ("ekf", "ekf_imu"):
                blocks += _mode_blocks(harness, scen, clock, mode, spin, rates, rounds,
                                       seconds_100, seconds_1k, warmup)  # fmt: skip
        finally:
            floor.stop()
    return blocks


def _mode_blocks(harness: Harness, scen: Scenario, clock: dict[str, int], mode: str,
                 spin: str, rates: tuple[int, ...], rounds: int, seconds_100: float,
                 seconds_1k: float, warmup: float) -> list[Block]:
    """One estimator process's blocks, each beside a floor block of the same epochs."""
    with_imu = mode == "ekf_imu"
    blocks: list[Block] = []
    est = Child(f"estimator_{mode}_{spin}", _estimator_argv(mode, spin))
    try:
        harness.wait_matched("estimator", est, with_imu)
        scen.next = 0
        clock["estimator"] = time.time_ns() // 10**6 * 10**6 + 123_457
        for who in ("floor", "estimator"):  # warm-up: filter initialization
            n = int(warmup * 100)
            los, imu, stamps = scen.take(n, clock[who], 0.01, with_imu)
            harness.run_block(who, los, imu, stamps, 0.01)
            clock[who] += n * 10_000_000
            if who == "floor":
                scen.next = 0
        for _ in range(rounds):
            for rate in rates:
                period = 1.0 / rate
                n = int((seconds_100 if rate == 100 else seconds_1k) * rate)
                start_geo = scen.next
                for who in ("floor", "estimator"):
                    scen.next = start_geo
                    los, imu, stamps = scen.take(n, clock[who], period, with_imu)
                    cpu0, wall0 = est.cpu_seconds(), time.perf_counter()
                    lat, dropped = harness.run_block(who, los, imu, stamps, period)
                    cpu = (est.cpu_seconds() - cpu0) / (time.perf_counter() - wall0)
                    exact = harness.exact[who]
                    clock[who] += n * round(period * 1e9) + 10_000_000
                    blocks.append(Block(who, mode, spin, rate, lat, n, dropped, exact,
                                        cpu if who == "estimator" else float("nan")))
    finally:
        rc = est.stop()
        if rc not in (0, -signal.SIGINT):
            print(f"estimator_node ({mode}, spin {spin}) exited {rc}", flush=True)
    return blocks


def _cells(blocks: list[Block]) -> Iterator[tuple[str, str, int, list[Block], list[Block]]]:
    """Each measured (spin, mode, rate) cell: ``(spin, mode, rate, estimator blocks, floor
    blocks)``, in table order; cells without both kinds of block are left out."""
    for spin in SPINS:
        for mode in ("ekf", "ekf_imu"):
            for rate in (100, 1000):
                cell = [b for b in blocks if b.mode == mode and b.rate == rate
                        and b.spin == spin]
                est = [b for b in cell if b.node == "estimator"]
                flo = [b for b in cell if b.node == "floor"]
                if est and flo:
                    yield spin, mode, rate, est, flo


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) * 1e3 if values else float("nan")


def print_table(blocks: list[Block]) -> None:
    """Estimator figures beside the floor measured in the alternate blocks."""
    print("\nLOS published -> pose received (ms), floor = pass-through node, same run, "
          "alternating blocks")
    head = (f"{'rate':>6} {'mode':>8} {'spin':>7} | {'epochs':>6} {'drop':>5} {'exact':>6} "
            f"{'p50':>7} {'p90':>7} {'p99':>7} | {'floor p50':>9} {'p90':>7} {'drop':>5} | "
            f"{'p50-floor':>9} {'p90-floor':>9} {'target':>7} | {'cpu':>5}")
    print(head)
    print("-" * len(head))
    for spin, mode, rate, est, flo in _cells(blocks):
        e_lat = [x for b in est for x in b.latencies]
        f_lat = [x for b in flo for x in b.latencies]
        e_drop = sum(b.dropped for b in est)
        f_drop = sum(b.dropped for b in flo)
        n = sum(b.published for b in est)
        exact = sum(b.exact for b in est)
        delta = _pct(e_lat, 50) - _pct(f_lat, 50)
        delta90 = _pct(e_lat, 90) - _pct(f_lat, 90)
        ok = "met" if e_drop == 0 and delta <= 0.5 and delta90 <= 1.0 and exact == n - e_drop \
            else "missed"
        cpu = float(np.mean([b.cpu for b in est])) * 100
        print(f"{rate:>4}Hz {mode:>8} {spin:>7} | {n:>6} {e_drop:>5} {exact:>6} "
              f"{_pct(e_lat, 50):>7.3f} {_pct(e_lat, 90):>7.3f} {_pct(e_lat, 99):>7.3f} | "
              f"{_pct(f_lat, 50):>9.3f} {_pct(f_lat, 90):>7.3f} {f_drop:>5} | {delta:>9.3f} "
              f"{delta90:>9.3f} {ok:>7} | {cpu:>4.0f}%")
    print("target: 0 dropped, every pose stamp == its los stamp (exact), p50 within 0.5 ms and "
          "p90 within 1 ms of the floor; p99 for information; cpu: the estimator process's CPU "
          "time over the block's wall time (100 % = one core)")
    print("spin: predict = the estimator's default (it blocks, but rehearses its pose path "
          "and polls shortly before each expected epoch), the pass-through blocks; wait = both "
          "block between messages; busy = both poll (estimator spin:=busy), one core each kept "
          "at 100 %")


#: In-process conditions of the stage costs: back to back; 10 ms idle before each epoch;
#: 9 ms idle, then the rehearsal of ``spin:=predict`` and polling to 10 ms.
CONDITIONS = ("hot", "idle", "rehearsed")


def stage_costs(n_epochs: int = 600) -> tuple[dict[str, np.ndarray], list[tuple[str, str, bytes]]]:
    """Per-epoch cost of the node's stages, in this process, on the approach epochs (µs).

    Three estimators take the same epochs, one condition each (CONDITIONS), alternating
    epoch by epoch so that a load change hits all alike: back to back (hot); with the
    process idle for 10 ms before each epoch, as a 100 Hz stream leaves it; and idle for
    9 ms, then :class:`visnav_estimator.prewarm.Rehearsal` of the previous epoch (what
    ``spin:=predict`` runs ``PREWARM_LEAD`` before an epoch is due) and polling until
    10 ms. ``to pose`` runs from the start of ``on_los`` to the estimate the node
    publishes as ``pose`` and its bytes (``on_estimate``), ``after`` from there to the end of
    ``on_los`` (the epoch's GLSDC solution, the output record).
    """
    from visnav_estimator.estimator import Estimator
    from visnav_estimator.estimator_node import PREWARM_LEAD
    from visnav_estimator.los_decode import decode_los
    from visnav_estimator.outputs import render_epoch
    from visnav_estimator.prewarm import Rehearsal
    from visnav_msgs_py.builders import pose_stamped_cdr
    from visnav_msgs_py.cdr import imu_from_cdr

    from visnav_estimator.config import EstimatorConfig

    scen = Scenario(n_epochs)
    print(f"\nper-epoch stage cost in-process (median of {n_epochs - 100} epochs after 100 "
          "warm-up, µs); 'idle': the process sleeps 10 ms before each epoch; 'rehearsed': 9 ms, "
          "then spin:=predict's rehearsal of the previous epoch and polling to 10 ms; the "
          "three alternate epoch by epoch")
    print(f"{'mode':>18} | {'decode los':>10} {'decode imu':>10} {'imu':>6} {'to pose':>8} "
          f"{'after':>6} {'render':>7} {'total':>7} | {'rehearsal':>9}")
    medians: dict[str, np.ndarray] = {}
    rendered: list = []
    clock = time.perf_counter
    for mode in ("ekf", "ekf_imu"):
        config = EstimatorConfig.from_ros_yaml(PARAMS).with_updates(mode=mode)
        los_b, imu_b, _ = scen.take(n_epochs, 1_800_000_000_123_456_789, 0.01, with_imu=True)
        scen.next = 0
        estimators = {c: Estimator(config) for c in CONDITIONS}
        frame = config.target_frame
        rehearsal = Rehearsal(lambda stamp, e, frame=frame: pose_stamped_cdr(
            stamp, frame, e.position, e.sigma))
        cost = {c: np.zeros((n_epochs, 7)) for c in CONDITIONS}
        marks: list[float] = []
        mark = marks.append  # called with the estimate: its time is the pose's
        for k in range(n_epochs):
            for cond in CONDITIONS:
                estimator = estimators[cond]
                r0 = r1 = 0.0
                if cond == "idle":
                    time.sleep(0.01)
                elif cond == "rehearsed":
                    due = clock() + 0.01
                    time.sleep(0.01 - PREWARM_LEAD)
                    r0 = clock()
                    rehearsal.run()
                    r1 = clock()
                    while clock() < due:
                        pass
                marks.clear()
                t0 = clock()
                los = decode_los(los_b[k], default_sigma=config.default_sigma)  # as the node
                t1 = clock()
                if mode == "ekf_imu":
                    imu = imu_from_cdr(imu_b[k])  # as estimator_node decodes it
                t2 = clock()
                if mode == "ekf_imu":
                    estimator.on_imu(imu.t_ns, imu.linear_acceleration, imu.angular_velocity)
                t3 = clock()
                out = estimator.on_los(los, lambda e, mark=mark, at=los.stamp, frame=frame: (
                    pose_stamped_cdr(at, frame, e.position, e.sigma), mark(clock())))
                t5 = clock()
                t4 = marks[0] if marks else t5
                rendered = render_epoch(out, config, diagnostics=False)
                t6 = clock()
                cost[cond][k] = (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5, r1 - r0)
                if cond == "rehearsed":  # what the node records for the next rehearsal
                    rehearsal.follow(estimator, 0)
                    rehearsal.last_los = los_b[k]
                    if mode == "ekf_imu":
                        rehearsal.last_imu = imu_b[k]
                        rehearsal.record(False, (imu.t_ns, imu.linear_acceleration,
                                                 imu.angular_velocity))
                    rehearsal.record(True, los)
        for cond in CONDITIONS:
            med = np.median(cost[cond][100:], axis=0) * 1e6
            name = mode if cond == "hot" else f"{mode} {cond}"
            print(f"{name:>18} | {med[0]:>10.1f} {med[1]:>10.1f} {med[2]:>6.1f} {med[3]:>8.1f} "
                  f"{med[4]:>6.1f} {med[5]:>7.1f} {med[:6].sum():>7.1f} | "
                  + (f"{med[6]:>9.1f}" if cond == "rehearsed" else f"{'':>9}"))
            medians[name] = med[:6]
    return medians, [(m.topic, m.msgtype, m.data) for m in rendered]


def budget(blocks: list[Block], medians: dict[str, np.ndarray], publish: float,
           n_messages: int) -> None:
    """The 100 Hz latency above the floor beside the in-process cost of the pose path (µs).

    The pose path is decoding (los and imu), the IMU sample, the filter up to the estimate
    and its bytes, and one publish; its cost is given hot, after 10 ms idle (which a node
    fed at 100 Hz blocking between epochs runs at: the executor and DDS wake the process
    before the callback) and rehearsed (what ``spin:=predict`` runs at).
    """
    print("\nbudget at 100 Hz, µs: p50 above the floor per spin mode beside the pose path "
          "(decode los + imu, IMU sample, filter to the estimate and its bytes, one publish) "
          "measured in-process hot, after 10 ms idle and rehearsed")
    print(f"{'mode':>8} | {'p50-floor predict':>17} {'wait':>6} {'busy':>6} | "
          f"{'pose path hot':>13} {'after idle':>10} {'rehearsed':>9}")
    one = publish * 1e6 / n_messages  # the pose alone

    def delta(mode: str, spin: str) -> str:
        est, flo = ([x for b in blocks if b.node == who and b.mode == mode and b.rate == 100
                     and b.spin == spin for x in b.latencies] for who in ("estimator", "floor"))
        return f"{(_pct(est, 50) - _pct(flo, 50)) * 1e3:.0f}" if est and flo else "-"

    for mode in ("ekf", "ekf_imu"):
        costs = [medians.get(name) for name in (mode, f"{mode} idle", f"{mode} rehearsed")]
        path = [f"{c[:4].sum() + one:.0f}" if c is not None else "-" for c in costs]
        print(f"{mode:>8} | {delta(mode, 'predict'):>17} {delta(mode, 'wait'):>6} "
              f"{delta(mode, 'busy'):>6} | {path[0]:>13} {path[1]:>10} {path[2]:>9}")


def codec_check(cases: int = 1000, seed: int = 7) -> bool:
    """The CDR fast paths against rosbags' generic (de)serializer; True when identical."""
    from visnav_msgs_py.cdr import deserialize, serialize
    from visnav_msgs_py.errors import LosFormatError

    from visnav_msgs_py import builders as b
    from visnav_msgs_py import los as los_codec

    rng = np.random.default_rng(seed)
    bad = 0
    for i in range(cases):
        frame, child = "t" * int(rng.integers(1, 12)), "s" * int(rng.integers(1, 12))
        stamp = int(rng.integers(0, 2 * 10**18)) if i % 2 else int(rng.integers(0, 10**6)) * 10**7
        p = rng.normal(size=3) * 10 ** rng.uniform(-3, 3)
        sig = rng.normal(size=3) * rng.uniform(0.0, 1.5)
        v, w = rng.normal(size=3), rng.normal(size=3)
        m = rng.normal(size=(12, 12)) * 10 ** rng.uniform(-6, 2)
        P = m @ m.T
        fast = b.filter_messages_cdr(stamp, frame, child, p, sig, v, w, P)
        ref = (
            serialize(b.pose_stamped(stamp, frame, p, sig), "geometry_msgs/msg/PoseStamped"),
            serialize(b.twist(v, w), "geometry_msgs/msg/Twist"),
            serialize(b.odometry(stamp, frame, child, p, sig, v, w, P), "nav_msgs/msg/Odometry"),
            serialize(b.pose_with_covariance(stamp, frame, p, sig, P[:6, :6]),
                      "geometry_msgs/msg/PoseWithCovarianceStamped"),
        )
        glsdc = b.pose_with_covariance_cdr(stamp, frame, p, sig, P[6:, 6:])
        glsdc_ref = serialize(b.pose_with_covariance(stamp, frame, p, sig, P[6:, 6:]),
                              "geometry_msgs/msg/PoseWithCovarianceStamped")
        bad += tuple(fast) != ref or glsdc != glsdc_ref

    def generic(data: bytes) -> object:
        try:
            msg = deserialize(data, los_codec.POINTCLOUD2)
        except Exception as err:
            raise LosFormatError(
                f"CDR bytes ({len(data)!r} bytes) are not a PointCloud2: {err}"
            ) from err
        return los_codec.los_from_pointcloud(msg, 0.002)

    def outcome(decode: object, data: bytes) -> tuple[object, ...]:
        try:
            r = decode(data)  # type: ignore[operator]
        except Exception as err:  # both paths must fail alike, whatever the error
            return (type(err).__name__, str(err))
        return tuple(x.tobytes() if isinstance(x, np.ndarray) else x for x in r)

    scen = Scenario(200)
    los_bad = los_cases = 0
    for k in range(0, 200, 4):
        data = los_codec.los_to_cdr(scen.los[k])
        variants = [data, data + b"\0\0\0", data + b"\0\0\0\0", data[:-1]]
        for _ in range(10):
            raw = bytearray(data)
            raw[int(rng.integers(0, len(raw)))] = int(rng.integers(0, 256))
            variants.append(bytes(raw))
        for data_v in variants:
            los_cases += 1
            los_bad += outcome(generic, data_v) != outcome(
                lambda d: los_codec.los_from_cdr(d, 0.002), data_v
            )
    print(f"\ncodec fast paths vs rosbags: output messages {cases - bad}/{cases} byte-identical; "
          f"los decode {los_cases - los_bad}/{los_cases} identical outcomes (valid, padded, "
          "truncated and corrupted bytes)")
    return bad == 0 and los_bad == 0


def record_latency(blocks: list[Block]) -> None:
    """Record each cell's p50 and p90 above the floor, its drops and exact stamps for
    docs/performance.md."""
    for spin, mode, rate, est, flo in _cells(blocks):
        e_lat = [x for b in est for x in b.latencies]
        f_lat = [x for b in flo for x in b.latencies]
        d50 = _pct(e_lat, 50) - _pct(f_lat, 50)
        d90 = _pct(e_lat, 90) - _pct(f_lat, 90)
        drop = sum(b.dropped for b in est)
        received = sum(b.published for b in est) - drop
        exact = sum(b.exact for b in est)
        ok = drop == 0 and d50 <= 0.5 and d90 <= 1.0 and exact == received
        record("Live latency: `los` published -> `pose` received over localhost DDS",
               f"{rate} Hz, {mode}, spin:={spin}: p50 / p90 above the pass-through floor, "
               "dropped, exact stamps, the node's CPU (reference: the floor's p50 / p90)",
               f"{fmt(d50, 'ms')} / {fmt(d90, 'ms')}, {drop} dropped, {exact}/{received} exact, "
               f"{np.mean([b.cpu for b in est]) * 100:.0f} % CPU",
               f"{fmt(_pct(f_lat, 50), 'ms')} / {fmt(_pct(f_lat, 90), 'ms')}",
               "p50 <= 0.5 ms, p90 <= 1 ms, 0 dropped, all exact", ok)


def main() -> int:
    """Parse options, run the blocks, print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=2, help="alternations per rate and mode")
    parser.add_argument("--seconds-100", type=float, default=3.0, help="100 Hz block, s")
    parser.add_argument("--seconds-1k", type=float, default=2.0, help="1 kHz block, s")
    parser.add_argument("--warmup", type=float, default=1.0, help="100 Hz warm-up, s")
    parser.add_argument("--spins", default=",".join(SPINS),
                        help=f"estimator spin modes measured, comma-separated ({','.join(SPINS)})")
    parser.add_argument("--domain-id", type=int, default=None,
                        help="ROS_DOMAIN_ID of this run (default: inherited, else from the pid)")
    args = parser.parse_args()
    if args.domain_id is not None:
        os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)
    os.environ.setdefault("ROS_DOMAIN_ID", str(os.getpid() % 100 + 1))
    print(f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}, discovery LOCALHOST; "
          f"{args.rounds} rounds of {args.seconds_100} s at 100 Hz and {args.seconds_1k} s "
          "at 1 kHz per mode", flush=True)
    start = time.perf_counter()
    harness = Harness()
    try:
        spins = tuple(args.spins.split(","))
        if not set(spins) <= set(SPINS):
            parser.error(f"--spins {args.spins!r}: each one of {SPINS}")
        blocks = measure(harness, args.rounds, args.seconds_100, args.seconds_1k, args.warmup,
                         spins)
        print_table(blocks)
        record_latency(blocks)
        medians, messages = stage_costs()
        publish = harness.publish_cost(messages)
        budget(blocks, medians, publish, len(messages))
    finally:
        harness.close()
    identical = codec_check()
    print(f"\nbench_latency: {time.perf_counter() - start:.1f} s")
    return 0 if identical else 1


if __name__ == "__main__":
    sys.exit(main())
