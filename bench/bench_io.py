"""The offline tool's time per epoch: the I/O path's parts and the estimator's share.

``visnav-sim`` writes the 60 s ``approach`` bag (seed 1: 6001 line-of-sight epochs and
6001 IMU samples at 100 Hz, plus the truth odometry). The estimator runs over it once in
``ekf_imu`` mode and its outputs are kept; then the tool's loop is timed with those
outputs standing in for the estimator calls, part by part, per line-of-sight epoch:

* read: :meth:`BagReader.messages` of ``los`` and ``imu`` (two messages an epoch; the
  truth topic is skipped inside the chunks);
* decode los: :func:`~visnav_msgs_py.los.los_from_cdr_many` over the line-of-sight
  messages of :data:`~visnav_estimator.estimate_cli.READ_BLOCK` read-ahead messages (the
  offline tool) and :func:`~visnav_estimator.los_decode.decode_los` one cloud at a time
  (the live node);
* decode imu: :func:`~visnav_msgs_py.cdr.imu_from_cdr`;
* render: the six output messages to CDR, :func:`~visnav_estimator.outputs.render_epochs`
  over blocks of :data:`~visnav_estimator.estimate_cli.RENDER_BLOCK` epochs (the offline
  tool) and :func:`~visnav_estimator.outputs.render_epoch` one epoch at a time, with and
  without ``/diagnostics`` (the live node adds it at 10 Hz);
* write: :meth:`BagWriter.write` of the rendered messages (35806 of them).

Then the estimator's own share, on the same epochs decoded beforehand: a pass of
:meth:`Estimator.on_imu` and :meth:`Estimator.on_los` over them (a new estimator each
pass), split into the two calls and into the compiled kernels they call (wall time
around each call), and :meth:`Estimator.process_block` over blocks of
:data:`~visnav_estimator.estimate_cli.READ_BLOCK` inputs (the offline tool's path, the
same results), with the real-time factor the estimator alone would allow if the I/O cost
nothing.

Beside each I/O part the generic path it replaces, on the same data in the same run: the
mcap reader's log-time merge, rosbags' deserializer (and the general ``los`` decoder of
a typestore message), the builders with rosbags' serializer, and rosbags' MCAP writer.
Each figure is the median over ``--repeats`` passes of the pass's mean CPU time per
epoch, µs.
Finally the real end-to-end run of ``visnav_estimator.estimate_cli.run`` (median of
``--repeats`` runs of the tool's own time, opening the input bag to closing the output
bag, and of its CPU time) with the per-epoch total and the real-time factor (target >=
100x), beside the I/O and estimator parts: the tool runs the estimator in a second
thread, so its wall time is less than their sum.

Usage: ``python bench/bench_io.py [--repeats N]``; exits 0.
"""

from __future__ import annotations

import argparse
import gc
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np
from _results import fmt, record
from mcap.reader import make_reader
from rosbags.rosbag2 import StoragePlugin, Writer
from visnav_estimator.block_kernels import GLSDC_CONVERGED, RI_GLSDC
from visnav_estimator.estimate_cli import READ_BLOCK, RENDER_BLOCK, run
from visnav_estimator.estimator import Estimator, EstimatorOutput, InputBlock, warm_up
from visnav_estimator.los_decode import decode_los
from visnav_estimator.outputs import (
    OUTPUT_TOPICS,
    diagnostic_status,
    render_epoch,
    render_epochs,
    render_records,
)
from visnav_msgs_py.bag import MESSAGE_HEAD_SIZE, BagMessage, BagReader, BagWriter
from visnav_msgs_py.cdr import deserialize, imu_from_cdr, serialize
from visnav_msgs_py.los import los_from_cdr_many, los_from_pointcloud
from visnav_msgs_py.types import IMU, POINTCLOUD2, TYPESTORE

from visnav_estimator import ekf_kernels, glsdc_kernels
from visnav_estimator.config import EstimatorConfig
from visnav_msgs_py import builders

ROOT = Path(__file__).resolve().parents[1]
PARAMS = ROOT / "src" / "visnav_estimator" / "config" / "approach.yaml"
BIN = Path(sys.executable).parent
LOS, IMU_TOPIC = "/visnav/los", "/visnav/imu"
#: The section of docs/performance.md the figures go to.
SECTION = "Offline tool per line-of-sight epoch (ekf_imu, approach seed 1, medians)"
#: Epochs the slow generic renderer and deserializers are timed on (a prefix of the bag).
GENERIC_EPOCHS = 1000


def _median_pass(repeats: int, per_pass: Callable[[], float]) -> float:
    """Median over ``repeats`` passes of ``per_pass()`` (seconds per epoch) in µs."""
    return float(np.median([per_pass() for _ in range(repeats)])) * 1e6


def _timed(fn: Callable[[], Any], epochs: int) -> Callable[[], float]:
    """A pass of ``fn`` in CPU seconds of this process per epoch (time the machine's
    other load takes from the process is not counted)."""

    def one() -> float:
        start = time.process_time()
        fn()
        return (time.process_time() - start) / epochs

    return one


def _sim_bag(tmp: Path) -> Path:
    bag = tmp / "approach"
    exe = BIN / "visnav-sim"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "visnav_sim.cli"]
    subprocess.run(
        [*cmd, "--scenario", "approach", "--seed", "1", "--out", str(bag)],
        check=True,
        capture_output=True,
    )
    return bag


def _estimate(bag: Path, config: EstimatorConfig) -> tuple[list[BagMessage], list[EstimatorOutput]]:
    """The input messages in log-time order and the estimator's output of each epoch."""
    with BagReader(bag) as reader:
        messages = list(reader.messages([LOS, IMU_TOPIC]))
    est = Estimator(config)
    outs: list[EstimatorOutput] = []
    for item in _decoded(messages, config):
        if len(item) == 3:
            est.on_imu(*item)
        else:
            outs.append(est.on_los(item[0]))
    return messages, outs


def _generic_render(
    out: EstimatorOutput, config: EstimatorConfig, diagnostics: bool = True
) -> list[bytes]:
    """The six messages (five without ``diagnostics``) through the builders and rosbags'
    serializer."""
    target, sensor = config.target_frame, config.sensor_frame
    e, g = out.estimate, out.glsdc
    data: list[bytes] = []
    if e is not None:
        data += [
            serialize(builders.pose_stamped(out.stamp, target, e.position, e.sigma),
                      OUTPUT_TOPICS["pose"]),
            serialize(builders.twist(e.velocity, e.omega), OUTPUT_TOPICS["twist"]),
            serialize(builders.odometry(out.stamp, target, sensor, e.position, e.sigma,
                                        e.velocity, e.omega, e.P), OUTPUT_TOPICS["odom"]),
            serialize(builders.pose_with_covariance(out.stamp, target, e.position, e.sigma,
                                                    e.P[:6, :6]), OUTPUT_TOPICS["pose_cov"]),
        ]
    if g.converged:
        data.append(serialize(builders.pose_with_covariance(out.stamp, target, g.p,
                                                            g.sigma, g.P),
                              OUTPUT_TOPICS["glsdc/pose"]))
    if diagnostics:
        data.append(serialize(builders.diagnostic_array(out.stamp, [diagnostic_status(out)]),
                              OUTPUT_TOPICS["/diagnostics"]))
    return data


def _decoded(messages: list[BagMessage], config: EstimatorConfig) -> list[tuple[Any, ...]]:
    """The inputs as the tool hands them to the estimator: IMU ``(t_ns, accel, gyro)``
    and line-of-sight sets, in log-time order."""
    los = iter(los_from_cdr_many([m.data for m in messages if m.topic == LOS],
                                 default_sigma=config.default_sigma))
    inputs: list[tuple[Any, ...]] = []
    for m in messages:
        if m.topic == IMU_TOPIC:
            imu = imu_from_cdr(m.data)
            inputs.append((imu.t_ns, imu.linear_acceleration, imu.angular_velocity))
        else:
            inputs.append((next(los),))
    return inputs


#: The compiled kernels an ekf_imu epoch calls, by the module the estimator calls them
#: through.
_KERNELS: dict[str, Any] = {
    "imu_step": ekf_kernels,
    "imu_propagate": ekf_kernels,
    "check_epoch": ekf_kernels,
    "solve_attempt": glsdc_kernels,
}


def estimator_share(
    messages: list[BagMessage], config: EstimatorConfig, repeats: int
) -> float:
    """Print the estimator's µs per epoch on decoded inputs; return the total."""
    inputs = _decoded(messages, config)
    n = sum(len(item) == 1 for item in inputs)

    def whole() -> None:  # the outputs are dropped as they come, as the tool's are
        est = Estimator(config)
        on_imu, on_los = est.on_imu, est.on_los
        for item in inputs:
            if len(item) == 3:
                on_imu(*item)
            else:
                on_los(item[0])

    def split() -> tuple[float, float]:
        est = Estimator(config)
        on_imu, on_los = est.on_imu, est.on_los
        clock = time.perf_counter
        t_imu = t_los = 0.0
        for item in inputs:
            start = clock()
            if len(item) == 3:
                on_imu(*item)
                t_imu += clock() - start
            else:
                on_los(item[0])
                t_los += clock() - start
        return t_imu / n * 1e6, t_los / n * 1e6

    def kernels() -> dict[str, float]:
        """A pass with the kernels the epoch calls timed (wall time around each call)."""
        spent = dict.fromkeys(_KERNELS, 0.0)
        saved = {name: getattr(module, name) for name, module in _KERNELS.items()}
        clock = time.perf_counter

        def timed(name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
            def call(*args: Any) -> Any:
                start = clock()
                try:
                    return fn(*args)
                finally:
                    spent[name] += clock() - start
            return call

        try:
            for name, module in _KERNELS.items():
                setattr(module, name, timed(name, saved[name]))
            whole()
        finally:
            for name, module in _KERNELS.items():
                setattr(module, name, saved[name])
        return {name: t / n * 1e6 for name, t in spent.items()}

    block_inputs = [item[0] if len(item) == 1 else item for item in inputs]

    def blocks() -> None:  # a block of READ_BLOCK inputs a call
        est = Estimator(config)
        for i in range(0, len(block_inputs), READ_BLOCK):
            est.process_block(InputBlock.from_inputs(block_inputs[i : i + READ_BLOCK]))

    def records() -> None:  # the offline tool's path in the filter modes
        est = Estimator(config)
        for i in range(0, len(block_inputs), READ_BLOCK):
            est.process_block_records(InputBlock.from_inputs(block_inputs[i : i + READ_BLOCK]))

    total = _median_pass(repeats, _timed(whole, n))
    block_us = _median_pass(repeats, _timed(blocks, n))
    records_us = _median_pass(repeats, _timed(records, n))
    per_kernel = [kernels() for _ in range(repeats)]
    splits = [split() for _ in range(repeats)]
    imu_us = float(np.median([a for a, _ in splits]))
    los_us = float(np.median([b for _, b in splits]))
    print(f"\nestimator on the same epochs decoded beforehand (ekf_imu, {n} epochs); median of "
          f"{repeats} passes, µs per epoch")
    print(f"{'on_imu':>32} | {imu_us:>9.1f}")
    print(f"{'on_los':>32} | {los_us:>9.1f}")
    print(f"{'estimator total (CPU)':>32} | {total:>9.1f}   alone, with free I/O: "
          f"{1e6 / total / 100.0:.0f}x real time (100 Hz epochs)")
    medians = {name: float(np.median([p[name] for p in per_kernel])) for name in _KERNELS}
    for name, us in medians.items():
        print(f"{'kernel ' + name:>32} | {us:>9.1f}")
    print(f"{'compiled kernels, all':>32} | {sum(medians.values()):>9.1f}   the rest of the "
          f"estimator's time is the interpreter's")
    print(f"{'process_block, blocks of ' + str(READ_BLOCK):>32} | {block_us:>9.1f}   the "
          f"same results, {total / block_us:.1f}x less time")
    print(f"{'process_block_records':>32} | {records_us:>9.1f}   the offline tool's path: the "
          f"same processing, outputs left as records; alone, with free I/O: "
          f"{1e6 / records_us / 100.0:.0f}x real time")
    record(SECTION, "estimator through process_block_records (reference: on_imu + on_los one "
           "by one)", fmt(records_us, "µs"), fmt(total, "µs"))
    return records_us


def parts(bag: Path, tmp: Path, repeats: int) -> tuple[float, float]:
    """Per-epoch µs of each part of the I/O path, fast beside generic, then the
    estimator's share, one run; returns their sum."""
    config = EstimatorConfig.from_ros_yaml(PARAMS).with_updates(mode="ekf_imu")
    messages, outs = _estimate(bag, config)
    n = len(outs)
    los_data = [m.data for m in messages if m.topic == LOS]
    imu_data = [m.data for m in messages if m.topic == IMU_TOPIC]
    rendered = [render_epoch(out, config) for out in outs]
    names = {rel: rel if rel.startswith("/") else f"/visnav/{rel}" for rel in OUTPUT_TOPICS}
    k = min(GENERIC_EPOCHS, n)
    # The benchmark's own data (every message, output and rendering of the bag) stays out
    # of the garbage collector's passes: the tool holds a block at a time, not the bag.
    gc.collect()
    gc.freeze()

    def read_fast() -> None:
        with BagReader(bag) as reader:
            for _ in reader.messages([LOS, IMU_TOPIC]):
                pass

    def read_generic() -> None:
        with (bag / "approach.mcap").open("rb") as stream:
            for _ in make_reader(stream).iter_messages(topics=[LOS, IMU_TOPIC],
                                                       log_time_order=True):
                pass

    per_block = READ_BLOCK // 2  # los and imu alternate

    def los_block() -> None:
        for i in range(0, n, per_block):
            los_from_cdr_many(los_data[i : i + per_block], default_sigma=config.default_sigma)

    def los_single() -> None:
        for data in los_data:
            decode_los(data, default_sigma=config.default_sigma)

    def los_generic() -> None:
        for data in los_data[:k]:
            los_from_pointcloud(deserialize(data, POINTCLOUD2), config.default_sigma)

    def imu_fast() -> None:
        for data in imu_data:
            imu_from_cdr(data)

    def imu_generic() -> None:
        for data in imu_data[:k]:
            deserialize(data, IMU)

    def render_block() -> None:
        for i in range(0, n, RENDER_BLOCK):
            render_epochs(outs[i : i + RENDER_BLOCK], config, [0] * len(outs[i : i + RENDER_BLOCK]))

    def render_single() -> None:
        for out in outs[:k]:
            render_epoch(out, config)

    def render_generic() -> None:
        for out in outs[:k]:
            _generic_render(out, config)

    def render_single_pose() -> None:
        for out in outs[:k]:
            render_epoch(out, config, diagnostics=False)

    def render_generic_pose() -> None:
        for out in outs[:k]:
            _generic_render(out, config, diagnostics=False)

    counter = iter(range(10**9))

    def write_fast() -> None:
        path = tmp / f"w{next(counter)}"
        with BagWriter(path) as writer:
            for rel, msgtype in OUTPUT_TOPICS.items():
                writer.add_topic(names[rel], msgtype)
            for t, msgs in zip(range(n), rendered, strict=True):
                for m in msgs:
                    writer.write(names[m.topic], t, m.data)
        shutil.rmtree(path)

    # The offline tool's path for the filter modes: the compiled block's records, rendered
    # and written a run at a time (the epochs the estimator takes itself, here the first,
    # go through render_epochs and write instead).
    est = Estimator(config)
    decoded = [item[0] if len(item) == 1 else item for item in _decoded(messages, config)]
    runs: list[tuple[Any, Any, Any, Any]] = []
    for i in range(0, len(decoded), READ_BLOCK):
        recs = est.process_block_records(InputBlock.from_inputs(decoded[i : i + READ_BLOCK]))
        per_epoch = 5 + (recs.rec_i[:, RI_GLSDC] == GLSDC_CONVERGED)
        # the simulator's bag logs each set at its stamp: the records' stamps are the times
        times = np.repeat(recs.stamps.astype(np.uint64), per_epoch)
        runs.append((recs.rec_f, recs.rec_i, recs.stamps, times))
    topic_list = [names[rel] for rel in OUTPUT_TOPICS]
    zeros = np.zeros(READ_BLOCK, dtype=np.int64)

    def render_records_only() -> None:
        for rec_f, rec_i, stamps, _ in runs:
            render_records((rec_f, rec_i, stamps), "ekf_imu", config, est.glsdc_settings,
                           zeros[: rec_f.shape[0]], MESSAGE_HEAD_SIZE)

    def records_written() -> None:
        path = tmp / f"w{next(counter)}"
        with BagWriter(path) as writer:
            for rel, msgtype in OUTPUT_TOPICS.items():
                writer.add_topic(names[rel], msgtype)
            for rec_f, rec_i, stamps, times in runs:
                got = render_records((rec_f, rec_i, stamps), "ekf_imu", config, est.glsdc_settings,
                                     zeros[: rec_f.shape[0]], MESSAGE_HEAD_SIZE)
                assert got is not None
                writer.write_block(topic_list, got[1], times, *got[::2])
        shutil.rmtree(path)

    def write_generic() -> None:
        path = tmp / f"w{next(counter)}"
        writer = Writer(path, version=8, storage_plugin=StoragePlugin.MCAP)
        writer.open()
        conns = {rel: writer.add_connection(names[rel], msgtype, typestore=TYPESTORE)
                 for rel, msgtype in OUTPUT_TOPICS.items()}
        for t, msgs in zip(range(n), rendered, strict=True):
            for m in msgs:
                writer.write(conns[m.topic], t, m.data)
        writer.close()
        shutil.rmtree(path)

    # (part, this path, generic path, whether the offline tool runs it: the live node's
    # variants are shown beside, not counted in its total)
    rows = [
        ("read (los + imu)", _timed(read_fast, n), _timed(read_generic, n), True),
        (f"decode los (blocks of {per_block})", _timed(los_block, n), _timed(los_generic, k),
         True),
        ("decode los (one cloud, live node)", _timed(los_single, n), _timed(los_generic, k),
         False),
        ("decode imu", _timed(imu_fast, n), _timed(imu_generic, k), True),
        ("render from records", _timed(render_records_only, n), _timed(render_generic, k),
         False),
        ("render + write from records", _timed(records_written, n),
         _timed(lambda: (render_generic(), write_generic()), k), True),
        (f"render outputs (blocks of {RENDER_BLOCK})", _timed(render_block, n),
         _timed(render_generic, k), False),
        ("render (one epoch, live node)", _timed(render_single, k), _timed(render_generic, k),
         False),
        ("  the same without /diagnostics", _timed(render_single_pose, k),
         _timed(render_generic_pose, k), False),
        ("write outputs (6 messages)", _timed(write_fast, n), _timed(write_generic, n),
         False),
    ]
    print(f"I/O path per line-of-sight epoch, ekf_imu outputs of approach seed 1 ({n} epochs, "
          f"{sum(len(r) for r in rendered)} output messages); median of {repeats} passes, µs")
    print(f"{'part':>32} | {'this path':>9} {'generic':>9} {'speed-up':>8}")
    total_fast = total_generic = 0.0
    for name, fast, generic, offline in rows:
        f = _median_pass(repeats, fast)
        g = _median_pass(max(1, repeats // 2), generic)
        if offline:
            total_fast += f
            total_generic += g
        print(f"{name:>32} | {f:>9.1f} {g:>9.1f} {g / f:>7.1f}x")
        record(SECTION, f"{name.strip()} (reference: the generic path)", fmt(f, "µs"),
               fmt(g, "µs"))
    print(f"{'I/O total (offline tool)':>32} | {total_fast:>9.1f} {total_generic:>9.1f} "
          f"{total_generic / total_fast:>7.1f}x   target <= ~30 us")
    record(SECTION, "I/O total of the offline tool (reference: the generic path)",
           fmt(total_fast, "µs"), fmt(total_generic, "µs"), "<= ~30 µs", total_fast <= 30.0)
    return total_fast, estimator_share(messages, config, repeats)


def end_to_end(bag: Path, tmp: Path, parts_us: tuple[float, float], repeats: int) -> None:
    """The real tool over the bag in ekf_imu mode (median of ``repeats`` runs): its own
    time and the real-time factor, beside the parts (``parts_us``: I/O and estimator µs
    per epoch)."""
    config = EstimatorConfig.from_ros_yaml(PARAMS).with_updates(mode="ekf_imu")
    warm_up()  # as run() does before its clock, here before the CPU clock too
    runs = []
    for i in range(repeats):
        cpu = time.process_time()
        summary = run(bag, tmp / f"est{i}", config)
        runs.append((summary["wall_s"], time.process_time() - cpu))
    wall = float(np.median([w for w, _ in runs]))
    cpu_us = float(np.median([c for _, c in runs])) / max(summary["los"], 1) * 1e6
    per_epoch = wall / max(summary["los"], 1) * 1e6
    record(SECTION, "end to end, in-process run() of visnav-estimate ekf_imu, wall time per "
           "epoch (reference: the I/O and estimator parts summed)", fmt(per_epoch, "µs"),
           fmt(sum(parts_us), "µs"))
    record(SECTION, "end to end, real-time factor", f"{summary['bag_s'] / wall:.0f} x", "",
           ">= 100 x", summary["bag_s"] / wall >= 100.0)
    print(f"\nend to end, visnav-estimate --mode ekf_imu (in-process run(), estimator "
          f"included), median of {repeats} runs: {wall:.2f} s for {summary['bag_s']:.1f} s of "
          f"data, {per_epoch:.1f} us per epoch ({cpu_us:.1f} us of CPU), "
          f"{summary['bag_s'] / wall:.0f}x real time (target >= 100x)")
    io_us, est_us = parts_us
    print(f"the parts above: I/O {io_us:.1f} us per epoch (main thread) and "
          f"process_block_records "
          f"{est_us:.1f} us (estimating thread), {io_us + est_us:.1f} us together; the run "
          f"takes {per_epoch:.1f} us of wall time, so {io_us + est_us - per_epoch:.1f} us of "
          f"the two overlap on the second core")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="timed passes per part")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_io_") as name:
        tmp = Path(name)
        bag = _sim_bag(tmp)
        parts_us = parts(bag, tmp, max(1, args.repeats))
        end_to_end(bag, tmp, parts_us, max(1, args.repeats))
    return 0


if __name__ == "__main__":
    sys.exit(main())
