"""``estimator_node``: the live VisNav estimator, a thin rclpy adapter over the Estimator object.

Subscribes ``los`` (sensor_msgs/PointCloud2, SPEC §3) and ``imu`` (sensor_msgs/Imu) as
serialized bytes, decodes them (:func:`visnav_estimator.los_decode.decode_los`, which
gives what ``visnav-estimate``'s codecs give, and :func:`visnav_msgs_py.cdr.imu_from_cdr`),
feeds one :class:`visnav_estimator.estimator.Estimator` in time order
(:class:`visnav_estimator.sequencer.MeasurementSequencer`) and publishes the bytes that
:func:`visnav_estimator.outputs.render_epoch` makes: ``pose``, ``twist``, ``odom``,
``pose_cov``, ``glsdc/pose``. ``beacons`` (MarkerArray) is latched and repeated every 5 s;
``/diagnostics`` summarizes the last second.

Time order is the bag's: header stamps in integer nanoseconds, IMU before LOS at equal
stamps. DDS does not order one topic against the other, so in ``ekf_imu`` mode an epoch
waits for the IMU sample at or after its stamp, and an IMU sample for the epochs before
it, until the other stream has been silent for the ``sync_wait`` parameter (50 ms; a
dropout never stalls the line of sight). A bag replayed into the node thus gives
``visnav-estimate``'s output, as long as neither stream pauses longer than ``sync_wait``
(on a loaded machine at ``--rate 0``, raise it).

Parameters are those of :class:`visnav_estimator.config.EstimatorConfig` (SPEC §4). An
invalid value is refused with its reason; at start-up the node exits with status 2 and
one line. ``mode`` and ``outlier_gate`` change at run time without losing the state; a
change of a filter or GLSDC setting rebuilds the estimator (it re-initializes from the
next GLSDC pose); topics, QoS, frames and ``record_path`` are fixed at start.

Bad input (malformed cloud, NaN, unknown beacon, a stamp older than the last processed,
an implausible IMU sample, a set above ``max_los_points``) is dropped with a bounded,
throttled warning (one line per reason and second, with the count of lines it held
back; at most 400 characters as rcutils writes it) and counted by reason in
``/diagnostics`` (``rejected_<reason>``, the words of
:mod:`visnav_estimator.reasons`). Time jumps and IMU faults are logged once each and
counted (``events_<reason>``): a jump back of the input stamps or, under
``use_sim_time``, of ``/clock`` resets the estimator; a stamp far ahead of the recent ones
or of the node's clock never captures it. Every output of an epoch carries the epoch's
``header.stamp`` exactly, and the filter's pose, twist and odometry are its estimate at
that stamp (brought back from the epoch's latest beacon sample time by the filter's
model); ``glsdc/pose`` refers to stamp + mean ``t_offset``. The service ``~/reset``
(std_srvs/Trigger) re-initializes the estimator.

The ``estimator_node`` process gives back the memory of a burst of huge messages
(:func:`visnav_estimator.process_memory.bound_process_memory`: Fast DDS readers that free
each sample's buffer, glibc's mmap threshold fixed), unless the user configures Fast DDS.

How the process waits for messages is the ``spin`` parameter (SPIN_MODES): by default
(``predict``) it blocks, but shortly before each epoch of a regular stream is due it
runs its pose path on the previous epoch in a private estimator and polls
(:mod:`visnav_estimator.prewarm`), so the epoch's pose path runs hot.

Nothing slow runs between epochs: the 5 s ``beacons`` markers are restamped bytes made
once, the 1 Hz ``/diagnostics`` summary uses the CDR fast path (at 1 kHz a callback of
milliseconds queues that many epochs behind it). With ``VISNAV_NODE_PROFILE=<file>`` in
its environment the node times its callbacks and the garbage collector and appends a
summary to the file at shutdown (:mod:`visnav_estimator.node_profile`).
"""

from __future__ import annotations

import math
import os
import struct
import sys
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, Twist
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.clock import ClockChange, JumpThreshold, TimeJump
from rclpy.duration import Duration
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.executors import Executor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu, PointCloud2
from std_srvs.srv import Trigger
from visnav_msgs_py.bag import BagWriter
from visnav_msgs_py.cdr import imu_from_cdr, serialize
from visnav_msgs_py.errors import VisnavMsgsError
from visnav_msgs_py.node_cli import ParamDoc, usage_text, wants_help
from visnav_msgs_py.ros import (
    MIN_OUTPUT_DEPTH,
    OUTPUT_DEPTH,
    StopSignals,
    measurement_qos,
    output_qos,
    run_node,
)
from visualization_msgs.msg import MarkerArray

from visnav_estimator.config import EstimatorConfig
from visnav_estimator.ekf_kernels import all_finite
from visnav_estimator.errors import ConfigError
from visnav_estimator.estimator import (
    Estimator,
    EstimatorOutput,
    RejectedMeasurement,
    StateEstimate,
    warm_up,
)
from visnav_estimator.los_decode import decode_los
from visnav_estimator.node_profile import from_environment as stage_profile
from visnav_estimator.outputs import render_epoch
from visnav_estimator.prewarm import ArrivalPredictor, Rehearsal
from visnav_estimator.process_memory import bound_process_memory
from visnav_estimator.reasons import Reason, classify_decode_error
from visnav_estimator.sequencer import Kind, MeasurementSequencer
from visnav_msgs_py import builders

NODE_NAME = "estimator_node"



def _attribute_docs(cls: type) -> dict[str, str]:
    """Parameter descriptions from the ``Attributes:`` section of a class docstring."""
    docs: dict[str, str] = {}
    lines = (cls.__doc__ or "").splitlines()
    inside, name = False, ""
    for line in lines:
        stripped = line.strip()
        if stripped == "Attributes:":
            inside = True
            continue
        if not inside or not stripped:
            continue
        head, sep, rest = stripped.partition(": ")
        indent = len(line) - len(line.lstrip())
        if sep and head.isidentifier() and indent == 8:
            name = head
            docs[name] = rest
        elif name:
            docs[name] += " " + stripped
    return {k: v.replace("``", "").rstrip(".") for k, v in docs.items()}


#: Parameter documentation (descriptors and the ``--help`` text).
PARAM_DOCS: dict[str, str] = _attribute_docs(EstimatorConfig)

#: Parameters fixed for the node's lifetime.
FIXED_AT_START = (
    "target_frame", "sensor_frame", "imu_topic", "los_topic", "measurement_qos", "record_path",
)

#: Period of the per-epoch estimator status on /diagnostics (the status visnav-estimate
#: writes every epoch; live it is thinned to 10 Hz), in measurement time, ns.
EPOCH_STATUS_PERIOD_NS = 100_000_000

#: Longest log line of a rejected input or event, as rcutils writes it with its default
#: format (the message is cut, saying so).
MAX_LOG_CHARS = 400

#: Characters of rcutils' default line format around the message and the logger name:
#: ``[WARN] [1766000000.123456789] [`` and ``]: ``, with margin.
_LOG_PREFIX_CHARS = 40

#: Rejections of one reason are logged at most once per this long (wall clock), s.
LOG_THROTTLE = 1.0


def bounded_log_message(head: str, text: str, tail: str, logger_name: str) -> str:
    """``head + text + tail``, ``text`` cut (saying so) so that the line rcutils writes
    for logger ``logger_name`` with its default format (``[LEVEL] [time] [name]:
    message``) has at most MAX_LOG_CHARS characters."""
    room = MAX_LOG_CHARS - _LOG_PREFIX_CHARS - len(logger_name) - len(head) - len(tail)
    if len(text) > room:
        cut = f"... ({len(text)} characters)"
        text = text[:max(room - len(cut), 0)] + cut
    return f"{head}{text}{tail}"


def los_point_count(data: bytes | memoryview) -> int | None:
    """``height * width`` of a PointCloud2 from its CDR header, before any decoding
    (``None`` when the header does not parse: the decoder says why)."""
    if len(data) < 16 or data[0] != 0 or data[1] not in (0, 1):
        return None
    order = "little" if data[1] == 1 else "big"
    n_frame = int.from_bytes(data[12:16], order)
    at = 16 + n_frame
    at += -(at - 4) % 4
    if at + 8 > len(data):
        return None
    return int.from_bytes(data[at:at + 4], order) * int.from_bytes(data[at + 4:at + 8], order)

#: In ekf_imu mode an epoch waits for the IMU to catch up, and an IMU sample for the
#: epoch it precedes, until the other stream has been silent this long (wall clock), s:
#: a dropout of either stream must not stall the other.
IMU_SYNC_WAIT = 0.05

#: Longest anything is held while the other stream still flows (wall clock), s: a stream
#: whose stamps lag the other's this much is taken as it comes (at least 20 sync_wait).
MAX_SYNC_HOLD = 1.0

#: The node parameter that sets IMU_SYNC_WAIT (not an estimator setting: it only says how
#: long the live node waits for DDS to deliver the other stream).
SYNC_WAIT_PARAM = "sync_wait"
SYNC_WAIT_DOC = (
    "ekf_imu: how long (wall clock, s) an epoch waits for the IMU stream, and an IMU sample "
    "for the los stream, before the other is taken as silent; read-only"
)

#: The node parameter that chooses how the process waits for its next message.
SPIN_PARAM = "spin"
#: The same code runs 3-5 times slower for its first pass after the process has idled
#: (caches and predictors refilled by whatever ran meanwhile), which is what a 100 Hz
#: stream makes it do between epochs.
#: ``predict`` (the default): the executor blocks between epochs, but once the los
#: stream is regular (period 3-500 ms) the node wakes PREWARM_LEAD (or more) before the next
#: epoch is due, runs the pose path on the previous epoch in a private estimator
#: (:mod:`visnav_estimator.prewarm`) and polls until the epoch comes, at most
#: PREWARM_LATE after it was due: the pose path then runs hot, for about 10 % of a core
#: at 100 Hz; at 1 kHz and on irregular streams it is ``wait``.
#: ``wait``: the executor always blocks until a message arrives (the least CPU).
#: ``busy``: it polls without blocking, so the core never idles: hot on any stream, even
#: an irregular one, for the price of one core kept at 100 % (a core given to the
#: estimator).
SPIN_MODES: tuple[str, ...] = ("predict", "wait", "busy")
SPIN_DOC = (
    "how the node waits for its next message: predict (the default: block, but warm up "
    "and poll shortly before each epoch of a regular 2-333 Hz stream, about 10 % of a "
    "core at 100 Hz), wait (always block: the least CPU, the pose path runs cold at low "
    "epoch rates) or busy (poll: one core kept at 100 %); read-only"
)
#: ``predict``: wake at least this long before an epoch is due, s; longer when the
#: rehearsals take longer: their recent duration (an envelope that decays slowly) plus
#: PREWARM_MARGIN, at most PREWARM_MAX_LEAD. A rehearsal takes 0.3-0.9 ms cold on this
#: machine, the wake-up itself up to a few tenths.
PREWARM_LEAD = 0.001
PREWARM_MARGIN = 0.0005
PREWARM_MAX_LEAD = 0.003
#: ``predict``: poll until this long after the epoch was due, then block again, s.
PREWARM_LATE = 0.001

#: The node parameter that sets the history depth of the output publishers.
OUTPUT_DEPTH_PARAM = "output_depth"
OUTPUT_DEPTH_DOC = (
    f"history depth of the output publishers (reliable, keep last; at least "
    f"{MIN_OUTPUT_DEPTH}): how many epochs a lagging subscriber may fall behind before it "
    f"loses the oldest; read-only"
)

_MSG_CLASSES: dict[str, Any] = {
    "geometry_msgs/msg/PoseStamped": PoseStamped,
    "geometry_msgs/msg/Twist": Twist,
    "nav_msgs/msg/Odometry": Odometry,
    "geometry_msgs/msg/PoseWithCovarianceStamped": PoseWithCovarianceStamped,
    "diagnostic_msgs/msg/DiagnosticArray": DiagnosticArray,
}


class RestampedMessage:
    """The CDR bytes of a message that only its header stamps change, made once.

    ``make(stamp)`` serializes the message at ``stamp`` (ns). The bytes are made at two
    probe stamps whose 8 stamp bytes all differ; the places where the first probe's
    ``(sec, nanosec)`` sits in its bytes and the second's in its, and nothing else
    differs, are the stamps. :meth:`at` then writes a stamp into a copy of the template
    (microseconds, where rosbags' generic serializer takes about a millisecond and, on
    a loaded machine, tens of them). When the probes do not show such places (a
    message whose other bytes depend on the stamp), every call serializes anew.
    """

    _PROBES = (0x01020304 * 10**9 + 0x05060708, 0x11121314 * 10**9 + 0x15161718)
    _STAMP = struct.Struct("<iI")

    def __init__(self, make: Callable[[int], bytes]) -> None:
        self._make = make
        self._template = b""
        self._offsets: list[int] | None = None
        (a, b) = (make(s) for s in self._PROBES)
        pa, pb = (self._STAMP.pack(*divmod(s, 10**9)) for s in self._PROBES)
        if len(a) != len(b):
            return
        offsets, at = [], a.find(pa)
        while at >= 0:
            offsets.append(at)
            at = a.find(pa, at + len(pa))
        patched = bytearray(a)
        for at in offsets:
            patched[at:at + len(pb)] = pb
        if offsets and bytes(patched) == b:
            self._template, self._offsets = a, offsets

    def at(self, stamp: int) -> bytes:
        """The message's bytes at ``stamp`` (ns)."""
        if self._offsets is None or not 0 <= stamp < 2**31 * 10**9:
            return self._make(stamp)
        data = bytearray(self._template)
        head = self._STAMP.pack(*divmod(stamp, 10**9))
        for at in self._offsets:
            data[at:at + 8] = head
        return bytes(data)


def _descriptor(name: str, read_only: bool = False) -> ParameterDescriptor:
    return ParameterDescriptor(
        description=PARAM_DOCS.get(name, name.replace("_", " ")), read_only=read_only
    )


class EstimatorNode(Node):
    """The live estimator node (module docstring).

    Raises:
        ConfigError: the parameters given at start-up are invalid.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **{"namespace": "/visnav", **kwargs})  # SPEC §2, __ns wins
        defaults = EstimatorConfig().to_parameter_dict()
        params = {
            name: self._declare(name, value, _descriptor(name)) for name, value in defaults.items()
        }
        self._config = EstimatorConfig.from_parameter_dict(params)
        self._sync_wait = float(self._declare(SYNC_WAIT_PARAM, IMU_SYNC_WAIT, ParameterDescriptor(
            description=SYNC_WAIT_DOC, read_only=True
        )))
        if not (math.isfinite(self._sync_wait) and self._sync_wait > 0.0):
            raise ConfigError(f"{SYNC_WAIT_PARAM} {self._sync_wait!r} must be finite and > 0")
        self._max_hold = max(MAX_SYNC_HOLD, 20.0 * self._sync_wait)
        self.spin_mode = str(self._declare(SPIN_PARAM, SPIN_MODES[0], ParameterDescriptor(
            description=SPIN_DOC, read_only=True
        )))
        if self.spin_mode not in SPIN_MODES:
            raise ConfigError(f"{SPIN_PARAM} {self.spin_mode!r} must be one of {SPIN_MODES!r}")
        depth = self._declare(OUTPUT_DEPTH_PARAM, OUTPUT_DEPTH, ParameterDescriptor(
            description=OUTPUT_DEPTH_DOC, read_only=True
        ))
        if depth < MIN_OUTPUT_DEPTH:
            raise ConfigError(
                f"{OUTPUT_DEPTH_PARAM} {depth!r} must be an integer >= {MIN_OUTPUT_DEPTH}"
            )
        out_qos = output_qos(depth)
        warm_up()  # compiled kernels ready before the first epoch arrives
        self._estimator = Estimator(self._config)
        self._sequencer: MeasurementSequencer[Any] = MeasurementSequencer(
            order_imu=self._config.mode == "ekf_imu", max_wait=self._sync_wait
        )
        # Both streams are ordered by their header stamps in integer nanoseconds, as a bag
        # orders them by log time: the float stamps of the two codecs may differ by one
        # rounding (1.61 s of an IMU is 1.6099999999999999 s of an epoch).
        # IMU samples newer than every epoch received so far: (stamp ns, wall s, sample).
        # The sequencer holds an epoch until the IMU catches up; this holds an IMU sample
        # until the epochs catch up, so a sample never overtakes an earlier epoch that DDS
        # delivers late on the other topic.
        self._imu_ahead: deque[tuple[int, float, Any]] = deque()
        self._los_seen: float = -math.inf
        self._last_arrival = {Kind.LOS: -math.inf, Kind.IMU: -math.inf}  # monotonic s
        self._rejected: dict[str, int] = {}
        self._events: dict[str, int] = {}
        self._log_last: dict[str, float] = {}  # reason -> wall time of its last log line
        self._log_held: dict[str, int] = {}  # reason -> lines held back since
        self._epoch_stamp = 0  # the stamp (ns) of the epoch being processed
        self._use_sim_time = bool(self.get_parameter("use_sim_time").value)
        self._estimator.on_event = self._on_event
        self._counts = {"los": 0, "imu": 0, "poses": 0, "glsdc_poses": 0}
        self._last: EstimatorOutput | None = None
        self._early_pose: StateEstimate | None = None  # the estimate whose pose is out
        self._last_good_wall = -math.inf
        self._last_status_stamp: int | None = None
        # spin:=predict: when the next epoch comes, and the pose path rehearsed before it.
        self._generation = 0  # counts resets of the live estimator
        self.predictor: ArrivalPredictor | None = None
        self._rehearsal: Rehearsal | None = None
        if self.spin_mode == "predict":
            self.predictor = ArrivalPredictor()
            self._rehearsal = Rehearsal(self._pose_bytes)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        qos_in = measurement_qos(self._config.measurement_qos)
        self._pubs = {
            rel: self.create_publisher(_MSG_CLASSES[msgtype], rel, out_qos)
            for rel, msgtype in (
                ("pose", "geometry_msgs/msg/PoseStamped"),
                ("twist", "geometry_msgs/msg/Twist"),
                ("odom", "nav_msgs/msg/Odometry"),
                ("pose_cov", "geometry_msgs/msg/PoseWithCovarianceStamped"),
                ("glsdc/pose", "geometry_msgs/msg/PoseWithCovarianceStamped"),
            )
        }
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", out_qos)
        latched = QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self._beacon_pub = self.create_publisher(MarkerArray, "beacons", latched)
        self._beacons: tuple[tuple[Any, ...], RestampedMessage] | None = None
        self._writer: BagWriter | None = None
        if self._config.record_path:
            self._open_recording(self._config.record_path)
        self._profile = stage_profile()  # $VISNAV_NODE_PROFILE: stage timing, off by default
        self.profile = self._profile
        if self._profile is not None:
            self._instrument(self._profile)
        self.create_subscription(
            PointCloud2, self._config.los_topic, self._on_los_raw, qos_in, raw=True
        )
        self.create_subscription(Imu, self._config.imu_topic, self._on_imu_raw, qos_in, raw=True)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.create_timer(1.0, self._publish_diagnostics)
        self.create_timer(5.0, self._publish_beacons)
        self.create_timer(self._sync_wait / 2, self._flush_sequencer)
        if self._use_sim_time:
            self._jump_handle = self.get_clock().create_jump_callback(
                JumpThreshold(min_forward=None,
                              min_backward=Duration(nanoseconds=-round(
                                  self._config.time_jump_back * 1e9)),
                              on_clock_change=False),
                post_callback=self._on_clock_jump,
            )
        self._publish_beacons()
        self.get_logger().info(
            f"estimating in mode {self._config.mode!r} with {len(self._config.beacon_ids)} "
            f"beacons; los {self.resolve_topic_name(self._config.los_topic)!r}, imu "
            f"{self.resolve_topic_name(self._config.imu_topic)!r}"
        )

    def _instrument(self, profile: Any) -> None:
        """Time the callbacks and stages (:mod:`visnav_estimator.node_profile`)."""
        for name, attr in (("los", "_on_los_raw"), ("imu", "_on_imu_raw"),
                           ("flush", "_flush_sequencer"), ("diagnostics", "_publish_diagnostics"),
                           ("beacons", "_publish_beacons"), ("after_pose", "_publish"),
                           ("rehearse", "rehearse")):
            setattr(self, attr, profile.wrap(name, getattr(self, attr)))
        publish_pose = self._publish_pose

        def timed_publish_pose(e: StateEstimate) -> None:
            publish_pose(e)
            profile.mark_pose()

        self._publish_pose = timed_publish_pose  # type: ignore[method-assign]

    # ------------------------------------------------------------------ parameters
    def _declare(self, name: str, default: Any, descriptor: ParameterDescriptor) -> Any:
        """Declare one parameter and return its value; a value of another type than the
        default's is refused (ConfigError) instead of raising rclpy's exception."""
        try:
            return self.declare_parameter(name, default, descriptor).value
        except InvalidParameterTypeException as err:
            raise ConfigError(str(err).rsplit(": ", 1)[0]) from err

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        known = set(self._config.to_parameter_dict())
        changes = {p.name: p.value for p in params if p.name in known}
        fixed = sorted(set(changes) & set(FIXED_AT_START))
        fixed = [n for n in fixed if changes[n] != getattr(self._config, n)]
        if fixed:
            return SetParametersResult(
                successful=False, reason=f"{fixed!r} are fixed at start; restart the node"
            )
        try:
            current = self._config.to_parameter_dict()
            current.update(changes)
            config = EstimatorConfig.from_parameter_dict(current)
        except ConfigError as err:
            return SetParametersResult(successful=False, reason=str(err))
        live = {"mode", "outlier_gate"}
        rebuild = any(
            getattr(config, n) != getattr(self._config, n) for n in changes if n not in live
        )
        if rebuild:
            self._estimator = Estimator(config)
            self._estimator.on_event = self._on_event
            self.get_logger().info(f"parameters {sorted(changes)!r} changed: estimator rebuilt")
        else:
            if config.mode != self._config.mode:
                self._estimator.set_mode(config.mode)
                self.get_logger().info(f"mode changed to {config.mode!r}")
            if config.outlier_gate != self._config.outlier_gate:
                self._estimator.set_gate(config.outlier_gate)
        self._sequencer.order_imu = config.mode == "ekf_imu"
        self._config = config
        if not self._sequencer.order_imu:
            self._release_imu_ahead(math.inf)
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ inputs
    def _reject(self, reason: Reason, text: str) -> None:
        """Count a rejected input and log it: one bounded line per reason and second."""
        self._rejected[reason.value] = self._rejected.get(reason.value, 0) + 1
        now = time.monotonic()
        if now - self._log_last.get(reason.value, -math.inf) < LOG_THROTTLE:
            self._log_held[reason.value] = self._log_held.get(reason.value, 0) + 1
            return
        self._log_last[reason.value] = now
        held = self._log_held.pop(reason.value, 0)
        more = f" (+{held} more since the last line)" if held else ""
        self.get_logger().warning(self._bounded(f"rejected input ({reason.value}): ", text, more))

    def _bounded(self, head: str, text: str, tail: str = "") -> str:
        return bounded_log_message(head, text, tail, self.get_logger().name)

    def _on_event(self, reason: Reason, text: str) -> None:
        """A time jump or IMU fault of the estimator: counted, logged once."""
        self._events[reason.value] = self._events.get(reason.value, 0) + 1
        self.get_logger().warning(self._bounded(f"{reason.value}: ", text))
        if reason in (Reason.TIME_JUMP_BACK, Reason.TIME_JUMP_FORWARD):
            self._reset_ordering()

    def _reset_ordering(self) -> None:
        """Forget the stamps the two streams were ordered by (a new time base)."""
        held = self._sequencer.flush(math.inf, force=True)
        self._sequencer = MeasurementSequencer(
            order_imu=self._config.mode == "ekf_imu", max_wait=self._sync_wait
        )
        self._los_seen = -math.inf
        self._last_status_stamp = None
        for item in held:  # epochs of the old time base
            self._reject(Reason.STALE_STAMP, f"los stamp {item.stamp} ns is from before the "
                         f"time jump")

    def _on_clock_jump(self, jump: TimeJump) -> None:
        """``/clock`` jumped back under use_sim_time: a new run (robot_localization's way)."""
        if jump.clock_change != ClockChange.ROS_TIME_NO_CHANGE:
            return
        self._imu_ahead.clear()
        self._last = None
        self._on_event(Reason.TIME_JUMP_BACK, f"/clock jumped back "
                       f"{-jump.delta.nanoseconds / 1e9:.9g} s: estimator reset")
        self._estimator.reset()
        self._generation += 1

    def _ahead_of_clock(self, stamp: int) -> bool:
        """Whether ``stamp`` (ns) is too far ahead of the sim clock (use_sim_time only)."""
        limit = self._config.max_clock_ahead
        if not self._use_sim_time or limit <= 0.0:
            return False
        now = self.get_clock().now().nanoseconds
        return now > 0 and stamp - now > round(limit * 1e9)

    def _on_los_raw(self, data: bytes) -> None:
        if self.predictor is not None:
            self.predictor.observe(time.monotonic())
        self._counts["los"] += 1
        points = los_point_count(data)
        limit = self._config.max_los_points
        if (points is not None and points > limit) or len(data) > 4096 + 68 * limit:
            self._reject(Reason.TOO_MANY_POINTS, f"los set of {points!r} points "
                         f"({len(data)} bytes); max_los_points is {limit}")
            return
        try:
            los = decode_los(data, default_sigma=self._config.default_sigma)
        except VisnavMsgsError as err:
            self._reject(classify_decode_error(str(err)), str(err))
            return
        except Exception as err:  # a decoder fault is still one bad message, never a crash
            self._reject(Reason.MALFORMED, f"los message does not decode: {err!r}")
            return
        if self._ahead_of_clock(los.stamp):
            self._reject(Reason.FUTURE_STAMP, f"los stamp {los.stamp} ns is more than "
                         f"max_clock_ahead {self._config.max_clock_ahead!r} s ahead of the clock")
            return
        if self._rehearsal is not None:
            self._rehearsal.last_los = data
        now = time.monotonic()
        self._last_arrival[Kind.LOS] = now
        key = los.stamp
        self._release_imu_ahead(key)
        self._los_seen = max(self._los_seen, key)
        for item in self._sequencer.push_los(key, los, now):
            self._process(item.kind, item.payload)
        if self._imu_ahead:
            # The IMU stream is past this epoch already: nothing it waits for is missing.
            for item in self._sequencer.flush(now, force=True):
                self._process(item.kind, item.payload)

    def _on_imu_raw(self, data: bytes) -> None:
        self._counts["imu"] += 1
        try:
            imu = imu_from_cdr(data)
            sample = (imu.t_ns, imu.linear_acceleration, imu.angular_velocity)
            key = imu.t_ns
        except Exception as err:  # any decoding failure is a bad message, never a crash
            self._reject(Reason.MALFORMED, f"imu message does not decode: {err}")
            return
        if self._ahead_of_clock(key):
            self._reject(Reason.FUTURE_STAMP, f"imu stamp {key} ns is more than "
                         f"max_clock_ahead {self._config.max_clock_ahead!r} s ahead of the clock")
            return
        if self._rehearsal is not None:
            self._rehearsal.last_imu = data
        now = time.monotonic()
        self._last_arrival[Kind.IMU] = now
        if self._sequencer.order_imu and key > self._los_seen:
            self._imu_ahead.append((key, now, sample))
            return
        self._release_imu_ahead(math.inf)
        self._push_imu(key, sample)

    def _push_imu(self, key: int, sample: tuple[int, Any, Any]) -> None:
        for item in self._sequencer.push_imu(key, sample):
            self._process(item.kind, item.payload)

    def _release_imu_ahead(self, stamp: float, wall_before: float = -math.inf) -> None:
        """Feed held IMU samples stamped at or before ``stamp`` (ns) or held since before
        ``wall_before`` (monotonic s), in order."""
        while self._imu_ahead and (
            self._imu_ahead[0][0] <= stamp or self._imu_ahead[0][1] <= wall_before
        ):
            key, _, sample = self._imu_ahead.popleft()
            self._push_imu(key, sample)

    def _flush_sequencer(self) -> None:
        """Stop waiting for a stream that has gone silent (or lags beyond MAX_SYNC_HOLD)."""
        now = time.monotonic()
        wait, hold = self._sync_wait, self._max_hold
        los_silent = now - self._last_arrival[Kind.LOS] >= wait
        imu_silent = now - self._last_arrival[Kind.IMU] >= wait
        self._release_imu_ahead(-math.inf, wall_before=now - (wait if los_silent else hold))
        # The sequencer releases epochs held max_wait (= sync_wait) before its "now".
        horizon = now if imu_silent else now - (hold - wait)
        for item in self._sequencer.flush(horizon):
            self._process(item.kind, item.payload)

    def _process(self, kind: Kind, payload: Any) -> None:
        """Feed one released measurement to the estimator and publish its outputs."""
        if self._rehearsal is not None and self.predictor is not None:
            # The same input for the rehearsal, one epoch late; nothing while no epoch is
            # predicted (a fast or irregular stream: the private estimator starts afresh).
            if self.predictor.period() is None:
                self._rehearsal.drop()
            else:
                self._rehearsal.follow(self._estimator, self._generation)
                self._rehearsal.record(kind is Kind.LOS, payload)
        try:
            if kind is Kind.IMU:
                self._estimator.on_imu(*payload)
                return
            self._early_pose = None
            self._epoch_stamp = payload.stamp
            out = self._estimator.on_los(payload, self._publish_pose)
        except RejectedMeasurement as err:
            self._reject(err.reason, str(err))
            return
        self._publish(out)

    def _publish_pose(self, e: StateEstimate) -> None:
        """Publish a running filter's pose as soon as it exists (before GLSDC runs).

        :meth:`_publish` publishes it otherwise, and says why if it cannot.
        """
        pose = self._pose_bytes(self._epoch_stamp, e)
        if pose is None:
            return
        self._pubs["pose"].publish(pose)
        self._early_pose = e

    def _pose_bytes(self, stamp: int, e: StateEstimate) -> bytes | None:
        """The ``pose`` bytes of a running filter's estimate, ``None`` when it is not
        finite or does not serialize (:meth:`_publish` then says why)."""
        if not _finite(e):
            return None
        try:
            return builders.pose_stamped_cdr(stamp, self._config.target_frame, e.position,
                                             e.sigma)
        except VisnavMsgsError:
            return None

    @property
    def los_arrivals(self) -> int:
        """``los`` messages received so far."""
        return self._counts["los"]

    def rehearse(self) -> None:
        """``spin:=predict``: run the pose path on the previous epoch (privately)."""
        if self._rehearsal is not None:
            if self._rehearsal.last_los is not None:
                los_point_count(self._rehearsal.last_los)  # the callback's first check
            self._rehearsal.run()

    # ------------------------------------------------------------------ outputs
    def _publish(self, out: EstimatorOutput) -> None:
        e = out.estimate
        if e is not None and e is not self._early_pose and not _finite(e):
            key = Reason.NON_FINITE_ESTIMATE.value
            self._rejected[key] = self._rejected.get(key, 0) + 1
            self.get_logger().error("the estimate became non-finite; re-initializing")
            self._estimator.reset()
            self._generation += 1
            return
        try:
            # The pose first: it is what a docking controller closes its loop on. A running
            # filter's pose is out already (_publish_pose, before GLSDC ran); the pose of an
            # epoch that started or re-initialized the filter goes now.
            if e is not None and e is not self._early_pose:
                self._pubs["pose"].publish(
                    builders.pose_stamped_cdr(
                        out.stamp, self._config.target_frame, e.position, e.sigma
                    )
                )
            last = self._last_status_stamp
            epoch_status = last is None or not 0 <= out.stamp - last < EPOCH_STATUS_PERIOD_NS
            messages = render_epoch(
                out, self._config, sum(self._rejected.values()), diagnostics=epoch_status
            )
        except VisnavMsgsError as err:
            key = Reason.UNPUBLISHABLE.value
            self._rejected[key] = self._rejected.get(key, 0) + 1
            self.get_logger().error(self._bounded("output not published: ", str(err)),
                                    throttle_duration_sec=1.0)
            return
        if epoch_status:
            self._last_status_stamp = out.stamp
        for msg in messages:
            if msg.topic != "pose":  # published above (the same bytes, tested)
                pub = self._diag_pub if msg.topic == "/diagnostics" else self._pubs[msg.topic]
                pub.publish(msg.data)
            if self._writer is not None:
                self._writer.write(
                    self.resolve_topic_name(msg.topic), out.stamp, msg.data
                )
        self._last = out
        if e is not None:
            self._counts["poses"] += 1
        if out.glsdc.converged:
            self._counts["glsdc_poses"] += 1
        if out.health == "ok":
            self._last_good_wall = time.monotonic()

    def _publish_beacons(self) -> None:
        """The beacon markers at the node's time, restamped from bytes made once: the 5 s
        timer runs between epochs, so it must not take the milliseconds a fresh
        MarkerArray serialization takes."""
        c = self._config
        key = (c.target_frame, c.beacon_ids, c.beacon_positions)
        if self._beacons is None or self._beacons[0] != key:
            self._beacons = (key, RestampedMessage(lambda stamp: serialize(
                builders.beacon_markers(stamp, c.target_frame, c.beacon_ids, c.beacons),
                "visualization_msgs/msg/MarkerArray",
            )))
        self._beacon_pub.publish(self._beacons[1].at(self.get_clock().now().nanoseconds))

    def _publish_diagnostics(self) -> None:
        out = self._last
        values: dict[str, str | int | float | bool] = {
            "mode": self._config.mode,
            "los_received": self._counts["los"],
            "imu_received": self._counts["imu"],
            "poses_published": self._counts["poses"],
            "glsdc_poses_published": self._counts["glsdc_poses"],
            "rejected_total": sum(self._rejected.values()),
            "epochs_waiting_for_imu": self._sequencer.held,
        }
        for reason, count in sorted(self._rejected.items()):
            values[Reason(reason).counter] = count
        for reason, count in sorted(self._events.items()):
            values[Reason(reason).counter] = count
        values["imu_fault"] = self._estimator.imu_fault
        level, message = builders.DiagLevel.WARN, "no line-of-sight epoch yet"
        if out is not None:
            g = out.glsdc
            values.update({
                "health": out.health,
                "beacons_seen": out.n_beacons,
                "beacons_used": out.n_used,
                "glsdc_converged": g.converged,
                "glsdc_iterations": g.iterations,
                "glsdc_condition_number": _text_if_inf(g.condition_number),
                "nis": _text_if_inf(out.nis),
                "nis_dof": out.nis_dof,
                "time_since_update": _text_if_inf(out.time_since_update),
                "wall_time_since_good_update": _text_if_inf(
                    time.monotonic() - self._last_good_wall
                ),
            })
            level = builders.DiagLevel.OK if out.health in ("ok", "initializing") else (
                builders.DiagLevel.ERROR if out.health == "no_pose" else builders.DiagLevel.WARN
            )
            message = out.health if not out.message else f"{out.health}: {out.message}"
        status = builders.DiagStatus(
            name=f"{self.get_fully_qualified_name()}", level=int(level), message=message,
            hardware_id="visnav", values=values,
        )
        # The CDR fast path (the bytes of diagnostic_array serialized, a tenth of the time).
        self._diag_pub.publish(
            builders.diagnostic_array_cdr(self.get_clock().now().nanoseconds, [status])
        )

    def _on_reset(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self._estimator.reset()
        self._generation += 1
        self._last = None
        response.success = True
        response.message = "estimator reset; it re-initializes from the next GLSDC solution"
        self.get_logger().info(response.message)
        return response

    # ------------------------------------------------------------------ recording
    def _open_recording(self, path: str) -> None:
        writer = BagWriter(path)
        writer.open()
        for rel, msgtype in (
            ("pose", "geometry_msgs/msg/PoseStamped"),
            ("twist", "geometry_msgs/msg/Twist"),
            ("odom", "nav_msgs/msg/Odometry"),
            ("pose_cov", "geometry_msgs/msg/PoseWithCovarianceStamped"),
            ("glsdc/pose", "geometry_msgs/msg/PoseWithCovarianceStamped"),
            ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray"),
        ):
            writer.add_topic(self.resolve_topic_name(rel), msgtype)
        self._writer = writer

    def close(self) -> None:
        """Close the recording, if any (idempotent)."""
        if self._writer is not None and self._writer.is_open:
            self._writer.close()
        if self._profile is not None:
            self._profile.write(f"mode {self._config.mode}, spin {self.spin_mode}")
        counts = dict(self._counts)
        if self._rehearsal is not None:
            counts["rehearsals"] = self._rehearsal.runs
        summary = ", ".join(f"{k}: {v}" for k, v in counts.items())
        rejected = ", ".join(f"{k}: {v}" for k, v in sorted(self._rejected.items())) or "none"
        self.get_logger().info(f"processed {summary}; rejected {rejected}")


def _finite(e: StateEstimate) -> bool:
    """Whether every number of the estimate that goes on the wire is finite."""
    return all(
        all_finite(np.ravel(a)) for a in (e.position, e.sigma, e.velocity, e.omega, e.P)
    )


def _text_if_inf(value: float) -> float | str:
    return float(value) if math.isfinite(value) else repr(float(value))


#: Longest time the events executor runs without returning to Python (signals), s.
SPIN_SLICE = 0.1


def _executor() -> Executor:
    """The executor of the node process: rclpy's events executor.

    It dispatches each callback from C++ as its event arrives; the default
    ``SingleThreadedExecutor`` rebuilds a wait set in Python for every callback, which
    costs a few hundred microseconds per epoch (two callbacks, los and imu) and is what
    bounds the epoch rate. The callbacks themselves are the same either way.
    """
    return EventsExecutor()


def _spin(node: EstimatorNode, stop: StopSignals) -> None:
    executor = _executor()
    executor.add_node(node)
    # Back in Python at least every SPIN_SLICE so that SIGINT/SIGTERM end the run; a busy
    # node polls (SPIN_MODES).
    if node.predictor is not None:
        _spin_predict(node, node.predictor, executor, stop)
        return
    timeout = 0.0 if node.spin_mode == "busy" else SPIN_SLICE
    while stop.running:
        executor.spin_once(timeout_sec=timeout)


def _spin_predict(node: EstimatorNode, predictor: ArrivalPredictor, executor: Executor,
                  stop: StopSignals) -> None:
    """``spin:=predict`` (SPIN_MODES): block, but rehearse and poll around each epoch."""
    clock = time.monotonic
    profile = node.profile
    lead = PREWARM_LEAD
    took = 0.0  # envelope of the rehearsals' durations, s
    while stop.running:
        now = clock()
        due = predictor.next_arrival(now, PREWARM_LATE)
        if due is None:  # not a regular stream (yet): as spin:=wait
            executor.spin_once(timeout_sec=SPIN_SLICE)
            continue
        wake = due - lead
        if now < wake:
            before = node.los_arrivals
            executor.spin_once(timeout_sec=min(wake - now, SPIN_SLICE))
            if profile is not None and node.los_arrivals != before:
                profile.count_poll("early")
            continue
        if now > wake + lead / 2:
            # Busy until well into the lead (an epoch that came late, a slow callback):
            # no time to rehearse, and a node falling behind must not take more work.
            if profile is not None:
                profile.count_poll("skipped")
            executor.spin_once(timeout_sec=max(0.0, min(due + PREWARM_LATE - now, SPIN_SLICE)))
            continue
        arrived = node.los_arrivals
        node.rehearse()
        end = due + PREWARM_LATE
        took = max(clock() - now, 0.95 * took)
        lead = min(max(PREWARM_LEAD, took + PREWARM_MARGIN), PREWARM_MAX_LEAD)
        t0 = time.perf_counter_ns()
        # Polling, not blocking: waiting blocked after the rehearsal gave back much of its
        # gain at 100 Hz (ekf_imu p50 +0.42 ms over the floor against +0.21 polling).
        while stop.running and node.los_arrivals == arrived and clock() < end:
            executor.spin_once(timeout_sec=0.0)
        if profile is not None:
            t1 = time.perf_counter_ns()
            profile.record("poll", t0, t1)
            if node.los_arrivals != arrived and predictor.last_arrival is not None:
                profile.record("wake_to_arrival", 0,
                               round((predictor.last_arrival - wake) * 1e9))
            profile.count_poll("caught" if node.los_arrivals != arrived else "missed")


def main(argv: Sequence[str] | None = None) -> int:
    """Run the node; exit 2 with one line on invalid parameters."""
    args = list(sys.argv if argv is None else argv)
    if wants_help(args):
        defaults = EstimatorConfig().to_parameter_dict()
        docs = {name: ParamDoc(defaults[name], PARAM_DOCS.get(name, "")) for name in defaults}
        docs[SYNC_WAIT_PARAM] = ParamDoc(IMU_SYNC_WAIT, SYNC_WAIT_DOC)
        docs[SPIN_PARAM] = ParamDoc(SPIN_MODES[0], SPIN_DOC)
        docs[OUTPUT_DEPTH_PARAM] = ParamDoc(OUTPUT_DEPTH, OUTPUT_DEPTH_DOC)
        print(usage_text(NODE_NAME, __doc__.splitlines()[0].split(": ", 1)[1], docs))
        return 0
    refused = {ConfigError: "invalid parameter: ", VisnavMsgsError: ""}
    bound_process_memory()  # before rclpy.init: huge los sets leave no memory behind
    return run_node(args, NODE_NAME, EstimatorNode, _spin, refused, close=EstimatorNode.close)


if __name__ == "__main__":
    sys.exit(main())
