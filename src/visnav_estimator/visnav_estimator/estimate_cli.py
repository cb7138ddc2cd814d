"""``visnav-estimate``: run the estimator over a bag, write its topics to a new bag (SPEC §5).

Usage::

    visnav-estimate --bag IN --out OUT --params FILE [--mode glsdc|ekf|ekf_imu]
                    [--node-name estimator_node] [--namespace /visnav]

Reads ``<ns>/los`` (``sensor_msgs/PointCloud2``, SPEC §3) and ``<ns>/imu``
(``sensor_msgs/Imu``) from ``IN`` in log-time order and feeds them to one
:class:`visnav_estimator.estimator.Estimator` (the object the live node wraps), a block
at a time (:meth:`~visnav_estimator.estimator.Estimator.process_block`, the same results
as input by input). The estimator runs in a thread of its own, one block ahead of the
main thread, which reads, decodes, renders and writes; its compiled part releases the
GIL, so on two cores the two overlap. In the filter modes the compiled epochs come as
records (:meth:`~visnav_estimator.estimator.Estimator.process_block_records`), rendered
a run at a time in one compiled call (:func:`visnav_estimator.outputs.render_records`)
and written in one :meth:`~visnav_msgs_py.bag.BagWriter.write_block`: the same bytes as
through their outputs. For every
line-of-sight epoch it writes to ``OUT`` (a new rosbag2 MCAP bag), with the log time of
the input message:

* ``<ns>/pose`` (PoseStamped), ``<ns>/twist`` (Twist), ``<ns>/odom`` (Odometry),
  ``<ns>/pose_cov`` (PoseWithCovarianceStamped): the filter estimate, when there is one;
* ``<ns>/glsdc/pose`` (PoseWithCovarianceStamped): the epoch's GLSDC pose, when it
  converged;
* ``/diagnostics`` (DiagnosticArray): one status per epoch
  (:func:`visnav_estimator.outputs.diagnostic_status`),
  whether or not there is a pose.

Rejected inputs (unknown beacon, stale stamp, malformed cloud) are counted and skipped.
The run is deterministic. Exit status 0 on success; 2 with a one-line reason on bad input.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections import deque
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from itertools import islice
from pathlib import Path
from typing import Any

# Small dense matrices: a multi-threaded BLAS only adds contention (set before numpy loads).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import numpy.typing as npt
from visnav_msgs_py.bag import MESSAGE_HEAD_SIZE, BagMessage, BagReader, BagWriter
from visnav_msgs_py.cdr import imu_from_cdr
from visnav_msgs_py.errors import VisnavMsgsError
from visnav_msgs_py.los import LosSet, los_from_cdr_many

from visnav_estimator import block_kernels as bk
from visnav_estimator.config import MODES, EstimatorConfig
from visnav_estimator.errors import EstimatorError
from visnav_estimator.estimator import (
    DONE_TAKEN,
    BlockRecords,
    Estimator,
    EstimatorOutput,
    InputBlock,
    RejectedMeasurement,
)
from visnav_estimator.estimator import warm_up as warm_up_estimator
from visnav_estimator.outputs import (
    OUTPUT_TOPICS,
    diagnostic_status,
    render_epoch,
    render_epochs,
    render_records,
)
from visnav_estimator.outputs import warm_up as warm_up_outputs
from visnav_estimator.reasons import Reason, classify_decode_error

__all__ = [
    "OUTPUT_TOPICS",
    "READ_BLOCK",
    "RENDER_BLOCK",
    "RunSummary",
    "diagnostic_status",
    "main",
    "run",
]

#: Epochs rendered together (:func:`visnav_estimator.outputs.render_epochs`): the output
#: bytes do not depend on it; larger blocks share the numpy overhead among more epochs.
RENDER_BLOCK = 64

#: Input messages read ahead, whose line-of-sight sets are decoded together
#: (:func:`visnav_msgs_py.los.los_from_cdr_many`) and estimated together
#: (:meth:`visnav_estimator.estimator.Estimator.process_block`); the results do not
#: depend on it. 512 rather than 256 shares each block's fixed costs (the compiled calls'
#: dispatch, the writer's and decoder's array operations) among twice the epochs: 0.574
#: against 0.642 s over the approach bag (medians of 10 interleaved runs; 1024: 0.582).
READ_BLOCK = 512

#: Blocks the estimating thread may be ahead of the thread that writes the outputs.
BLOCKS_AHEAD = 1

#: Modes whose compiled epochs are rendered from their records
#: (:meth:`Estimator.process_block_records`, :func:`render_records`); the bytes are the
#: same as through their outputs.
RECORD_MODES = ("ekf", "ekf_imu")


class RunSummary(dict[str, Any]):
    """Counts of one run: epochs, imu, outputs, rejected (by reason), wall time, ratio."""


def _topic(namespace: str, rel: str) -> str:
    return rel if rel.startswith("/") else f"{namespace.rstrip('/')}/{rel}"


class _Outputs:
    """Writes the epochs' messages to the output bag, rendered a block at a time."""

    def __init__(self, writer: BagWriter, config: EstimatorConfig, names: dict[str, str]) -> None:
        self.writer = writer
        self.config = config
        self.names = names
        self.topic_list = [names[rel] for rel in OUTPUT_TOPICS]
        self.log_times: list[int] = []
        self.outs: list[EstimatorOutput] = []
        self.rejected: list[int] = []

    def add_records(
        self,
        est: Estimator,
        mode: str,
        log_times: list[int],
        rec_f: npt.NDArray[np.float64],
        rec_i: npt.NDArray[np.int64],
        rec_ns: npt.NDArray[np.int64],
        rejected: int,
    ) -> None:
        """Write consecutive epochs given as the compiled block's records (log times of
        their inputs, rejected inputs so far), after the epochs queued before them.

        They are rendered in one compiled call (:func:`render_records`) and written in one
        :meth:`BagWriter.write_block`; records that cannot be rendered so are made into
        outputs (:meth:`Estimator.record_outputs`) and queued as any other epoch.
        """
        self.flush()
        got = render_records((rec_f, rec_i, rec_ns), mode, self.config, est.glsdc_settings,
                             np.full(len(log_times), rejected, dtype=np.int64),
                             MESSAGE_HEAD_SIZE)
        if got is None:
            for t_ns, out in zip(log_times, est.record_outputs(mode, rec_f, rec_i, rec_ns),
                                 strict=True):
                self.add(t_ns, out, rejected)
            return
        buffer, which, ends = got
        per_epoch = 5 + (rec_i[:, bk.RI_GLSDC] == bk.GLSDC_CONVERGED)
        times = np.repeat(np.array(log_times, dtype=np.uint64), per_epoch)
        self.writer.write_block(self.topic_list, which, times, buffer, ends)

    def add(self, t_ns: int, out: EstimatorOutput, rejected: int) -> None:
        """Queue one epoch (log time of its input, output, rejected inputs so far)."""
        self.log_times.append(t_ns)
        self.outs.append(out)
        self.rejected.append(rejected)
        if len(self.outs) >= RENDER_BLOCK:
            self.flush()

    def flush(self) -> None:
        """Render and write the queued epochs, in order.

        If an epoch of the block cannot be rendered, the block is written epoch by
        epoch instead, so every epoch before the bad one is in the bag and the error is
        the bad epoch's, as when each epoch is rendered on its own.
        """
        log_times, outs, rejected = self.log_times, self.outs, self.rejected
        self.log_times, self.outs, self.rejected = [], [], []
        if not outs:
            return
        write, names = self.writer.write, self.names
        try:
            blocks = render_epochs(outs, self.config, rejected)
        except VisnavMsgsError:
            # render_epoch raises for the bad epoch, after the ones before it are written
            for t_ns, out, count in zip(log_times, outs, rejected, strict=True):
                for msg in render_epoch(out, self.config, count):
                    write(names[msg.topic], t_ns, msg.data)
            return
        for t_ns, msgs in zip(log_times, blocks, strict=True):
            for msg in msgs:
                write(names[msg.topic], t_ns, msg.data)


_Input = LosSet | tuple[int, Any, Any] | None
_Results = list[EstimatorOutput | RejectedMeasurement | VisnavMsgsError | None]


def _decode(
    block: list[BagMessage], imu_topic: str, default_sigma: float | None
) -> tuple[list[_Input], dict[int, Reason]]:
    """Each message's input: a line-of-sight set, an IMU sample ``(t_ns, accel, gyro)``,
    or ``None`` when it cannot be decoded; and the reason of each that cannot, by index
    (the words of :mod:`visnav_estimator.reasons`, as the node logs them)."""
    los = iter(los_from_cdr_many([m.data for m in block if m.topic != imu_topic], default_sigma))
    inputs: list[_Input] = []
    reasons: dict[int, Reason] = {}
    for i, msg in enumerate(block):
        if msg.topic == imu_topic:
            try:
                imu = imu_from_cdr(msg.data)
            except VisnavMsgsError:
                inputs.append(None)
                reasons[i] = Reason.MALFORMED
                continue
            inputs.append((imu.t_ns, imu.linear_acceleration, imu.angular_velocity))
            continue
        item = next(los)
        if isinstance(item, LosSet):
            inputs.append(item)
        else:
            inputs.append(None)
            reasons[i] = classify_decode_error(str(item))
    return inputs, reasons


def _estimate(est: Estimator, inputs: list[_Input]) -> _Results | BlockRecords:
    """The estimator's results of a block of inputs (in the estimating thread): in the
    filter modes its records (rendered as they are), else its outputs."""
    block = InputBlock.from_inputs(inputs)
    if est.mode in RECORD_MODES:
        return est.process_block_records(block)
    return est.process_block(block)


class _Counts:
    """The run's counts, and the epochs' outputs handed on in order."""

    def __init__(self) -> None:
        self.los = self.imu = self.poses = self.glsdc = self.n_rejected = 0
        self.rejected: dict[str, int] = {}
        self._reasons: dict[int, Reason] = {}

    def _reject(self, reason: Reason) -> None:
        self.rejected[reason.value] = self.rejected.get(reason.value, 0) + 1
        self.n_rejected += 1

    def take(
        self,
        block: list[BagMessage],
        decoded: tuple[list[_Input], dict[int, Reason]],
        imu_topic: str,
        results: _Results | BlockRecords,
        outputs: _Outputs,
        est: Estimator,
    ) -> None:
        """Count a block's results and queue its epochs' outputs."""
        inputs, self._reasons = decoded
        n_imu = sum(msg.topic == imu_topic for msg in block)
        self.imu += n_imu
        self.los += len(block) - n_imu
        if not isinstance(results, BlockRecords):
            for i, (msg, item, res) in enumerate(zip(block, inputs, results, strict=True)):
                self._count(i, msg, item, res, outputs)
            return
        # Runs of compiled epochs between the inputs the estimator took itself (or skipped)
        done = results.done
        records_to = np.cumsum(done == bk.DONE_LOS)  # records of inputs 0..i
        r = start = 0
        for i in [*np.flatnonzero(done >= bk.DONE_SKIPPED).tolist(), len(block)]:
            r_end = int(records_to[i - 1]) if i > 0 else 0
            if r_end > r:
                rows = np.flatnonzero(done[start:i] == bk.DONE_LOS) + start
                rec_f, rec_i = results.rec_f[r:r_end], results.rec_i[r:r_end]
                outputs.add_records(est, results.mode, [block[j].t_ns for j in rows.tolist()],
                                    rec_f, rec_i, results.stamps[r:r_end], self.n_rejected)
                self.poses += r_end - r  # a filter mode's record always holds an estimate
                self.glsdc += int(np.count_nonzero(rec_i[:, bk.RI_GLSDC] == bk.GLSDC_CONVERGED))
                r = r_end
            if i < len(block):
                assert done[i] in (bk.DONE_SKIPPED, DONE_TAKEN)
                self._count(i, block[i], inputs[i], results.taken.get(i), outputs)
            start = i + 1

    def _count(
        self,
        index: int,
        msg: BagMessage,
        item: _Input,
        res: EstimatorOutput | RejectedMeasurement | VisnavMsgsError | None,
        outputs: _Outputs,
    ) -> None:
        """Count one input's result and queue its epoch's output."""
        if isinstance(res, EstimatorOutput):
            outputs.add(msg.t_ns, res, self.n_rejected)
            self.poses += res.estimate is not None
            self.glsdc += res.glsdc.converged
        elif isinstance(res, RejectedMeasurement):
            self._reject(res.reason)
        elif item is None:
            self._reject(self._reasons.get(index, Reason.MALFORMED))  # undecodable
        elif res is not None:
            self._reject(classify_decode_error(str(res)))  # refused by the set's checks


def run(
    bag_in: Path,
    bag_out: Path,
    config: EstimatorConfig,
    namespace: str = "/visnav",
) -> RunSummary:
    """Estimate over ``bag_in`` and write the outputs to the new bag ``bag_out``.

    The messages are read :data:`READ_BLOCK` at a time and decoded (the block's
    line-of-sight sets together, :func:`visnav_msgs_py.los.los_from_cdr_many`; each IMU
    sample by :func:`visnav_msgs_py.cdr.imu_from_cdr`); the estimating thread takes the
    block (:meth:`Estimator.process_block`) while the main thread reads the next; the
    epochs' outputs are rendered :data:`RENDER_BLOCK` at a time and written with the log
    time of their input message, in order. An error or Ctrl-C stops the estimating
    thread after its current block; the epochs handed on before it are written.

    Args:
        bag_in: input rosbag2 directory with the ``los`` (and ``imu``) topics.
        bag_out: output bag directory (must not exist).
        config: estimator parameters.
        namespace: topic namespace of inputs and outputs.

    The compiled kernels are loaded before the clock of ``wall_s`` starts; the time
    runs from opening the input bag to closing the output bag.

    Returns:
        Counts of the run.

    Raises:
        EstimatorError: the input bag has no line-of-sight topic.
        VisnavMsgsError: unreadable input bag, or the output exists already.
    """
    los_topic = _topic(namespace, config.los_topic)
    imu_topic = _topic(namespace, config.imu_topic)
    est = Estimator(config)
    warm_up_estimator()  # kernels loaded (or compiled) before the clock starts
    warm_up_outputs()
    default_sigma = config.default_sigma
    counts = _Counts()
    first_ns = last_ns = None
    start = time.perf_counter()
    with BagReader(bag_in) as reader:
        if los_topic not in reader.topics:
            raise EstimatorError(
                f"input bag {str(bag_in)!r} has no {los_topic!r} topic "
                f"(topics: {sorted(reader.topics)!r})"
            )
        with BagWriter(bag_out) as writer:
            names = {rel: _topic(namespace, rel) for rel in OUTPUT_TOPICS}
            for rel, msgtype in OUTPUT_TOPICS.items():
                writer.add_topic(names[rel], msgtype)
            outputs = _Outputs(writer, config, names)
            messages = reader.messages([los_topic, imu_topic])
            pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="visnav-estimate")
            pending: deque[tuple[
                list[BagMessage], tuple[list[_Input], dict[int, Reason]],
                Future[_Results | BlockRecords],
            ]] = deque()
            try:
                while block := list(islice(messages, READ_BLOCK)):
                    if first_ns is None:
                        first_ns = block[0].t_ns
                    last_ns = block[-1].t_ns
                    decoded = _decode(block, imu_topic, default_sigma)
                    pending.append((block, decoded, pool.submit(_estimate, est, decoded[0])))
                    while len(pending) > BLOCKS_AHEAD:
                        done, done_inputs, future = pending.popleft()
                        counts.take(done, done_inputs, imu_topic, future.result(), outputs, est)
                while pending:
                    done, done_inputs, future = pending.popleft()
                    counts.take(done, done_inputs, imu_topic, future.result(), outputs, est)
            finally:
                pool.shutdown(wait=True, cancel_futures=True)
                outputs.flush()
    wall = time.perf_counter() - start
    span = (last_ns - first_ns) * 1e-9 if first_ns is not None and last_ns is not None else 0.0
    summary = RunSummary(
        los=counts.los,
        imu=counts.imu,
        poses=counts.poses,
        glsdc_poses=counts.glsdc,
        rejected=dict(sorted(counts.rejected.items())),
        events=dict(sorted(est.events.items())),
        wall_s=wall,
        bag_s=span,
        realtime_ratio=span / wall if wall > 0 else math.inf,
    )
    return summary


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="visnav-estimate",
        description=(
            "Run the VisNav estimator (GLSDC, zero-acceleration EKF or VisNav/IMU EKF) over "
            "the los and imu topics of a rosbag2 bag and write pose, twist, odom, pose_cov, "
            "glsdc/pose and /diagnostics to a new MCAP bag."
        ),
    )
    p.add_argument("--bag", required=True, type=Path, help="input rosbag2 directory")
    p.add_argument("--out", required=True, type=Path, help="output bag directory (must not exist)")
    p.add_argument("--params", required=True, type=Path, help="ROS 2 parameter YAML file")
    p.add_argument("--mode", choices=MODES, help="override the mode parameter")
    p.add_argument(
        "--node-name", default="estimator_node", help="node section of the parameter file"
    )
    p.add_argument("--namespace", default="/visnav", help="topic namespace (default /visnav)")
    p.add_argument("--quiet", action="store_true", help="do not print the run summary")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``visnav-estimate``; returns the exit status."""
    args = _parser().parse_args(argv)
    try:
        if not args.bag.is_dir():
            raise EstimatorError(f"input bag {str(args.bag)!r} is not a directory")
        if args.out.exists():
            raise EstimatorError(f"output {str(args.out)!r} exists already, not overwriting")
        config = EstimatorConfig.from_ros_yaml(args.params, node_name=args.node_name)
        if args.mode:
            config = config.with_updates(mode=args.mode)
        summary = run(args.bag, args.out, config, namespace=args.namespace)
    except (EstimatorError, VisnavMsgsError, OSError) as err:
        print(f"visnav-estimate: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        # The output bag is closed on the way out: it holds every epoch before the stop.
        print(f"visnav-estimate: interrupted; {args.out} holds the epochs estimated before it",
              file=sys.stderr)
        return 130
    if not args.quiet:
        print(
            f"visnav-estimate: {summary['los']} epochs, {summary['imu']} IMU samples, "
            f"{summary['poses']} poses, {summary['glsdc_poses']} GLSDC poses, rejected "
            f"{summary['rejected'] or 0}, time/IMU events {summary['events'] or 0}; "
            f"{summary['wall_s']:.2f} s for "
            f"{summary['bag_s']:.1f} s of data ({summary['realtime_ratio']:.1f}x real time) "
            f"-> {args.out}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
