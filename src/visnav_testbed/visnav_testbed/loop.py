"""The closed loop offline: the commanded world, the very ``Estimator`` the node runs, and a
controller callable, in one process, deterministic, many times faster than real time.

Public API::

    run_closed_loop(controller, config=LoopConfig()) -> DockRunResult
    nav_state_of(estimator_output, estimator_config) -> NavState | None
    LoopConfig(scenario, seed, estimator_params, mode, truth_navigation, latency_s,
               max_time_s, faults, bag, namespace, corridor_length_m)
    Fault(kind, at_distance_m=None, at_time_s=None, duration_s=0.0)
    ControllerInput(t_ns, odom, health, contact)       # what the controller is called with
    DockRunResult(...), CommandStats(...), HealthChange(t_s, health, level)

One step of the loop is one epoch of :class:`visnav_sim.closed_loop.ClosedLoopWorld`
(the world runs ahead of the controller: a command received at the next controller call
+ ``latency_s`` acts ``actuator_delay`` later, so the epochs up to there are stepped in
one block under the commands the world holds, and their inputs go to the estimator in
one block, which does not depend on the commands; the controller still sees each epoch
only at its call, exactly as if the world had been stepped call by call):

1. the world integrates the chaser under the commands it holds and returns the epoch's
   IMU samples, its line-of-sight set, the truth and, at the port plane, the contact;
2. the estimator takes the IMU samples and then the set (the order of a bag and of
   ``estimator_node``'s sequencer); the inputs of the epochs the world stepped in one
   block go in as one block (``Estimator.process_block``: the same results, bit for bit,
   as one ``on_imu``/``on_los`` call per input, which the node makes; an
   ``estimator_reset`` cuts it);
3. the controller is called with what a node subscribed to ``odom`` and ``/diagnostics``
   holds at that moment: the latest odometry, with the numbers of the bytes the node
   publishes (:func:`nav_state_of`: the values
   :func:`visnav_estimator.outputs.render_epoch` serializes, taken before they are
   serialized; the bytes are rendered only for a bag), and the estimator's latest status as
   the node publishes it (every :data:`EPOCH_STATUS_PERIOD_NS` of measurement time, as
   ``estimator_node`` thins it);
4. its command reaches the world at the epoch's stamp plus ``latency_s`` (the LOS stamp →
   command time of a live loop: the estimator's and the controller's computation and two
   DDS hops), and the world applies it from there plus its actuator delay.

With ``truth_navigation`` the controller gets the true state instead (stamp = the
epoch's, covariance at the truth's floor, health always ``ok``) with the same latency: the
difference of the two runs is the cost of navigation.

Faults (:class:`Fault`) start when the true probe comes within ``at_distance_m`` of the
port (or at ``at_time_s``): ``blackout`` removes every beacon from the sets for
``duration_s``; ``estimator_reset`` calls ``Estimator.reset()`` (the node's ``~/reset``);
``command_silence`` drops the controller's commands for ``duration_s`` (the world's
command time-out then zeroes the command).

With ``bag`` the loop writes the bag a live run records: ``los``, ``imu``,
``truth/odom``, the estimator's topics and its ``/diagnostics``, the commands, the
contact, and the controller's status (when the controller has a ``status()`` method
returning ``(level, message, values)``, as the reference controller does).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from visnav_testbed.errors import VisnavTestbedError
from visnav_testbed.navmsg import NavHealth, NavState, odometry_from_cdr, truth_nav_state

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "DEFAULT_LATENCY_S",
    "EPOCH_STATUS_PERIOD_NS",
    "FAULT_KINDS",
    "CommandStats",
    "ControllerInput",
    "DockGeometry",
    "DockRunResult",
    "Fault",
    "FaultEvent",
    "HealthChange",
    "LoopConfig",
    "LoopError",
    "contact_status",
    "dock_geometry",
    "envelope_text",
    "nav_state_of",
    "run_closed_loop",
]

#: estimator_node publishes its per-epoch status every 0.1 s of measurement time
#: (``estimator_node.EPOCH_STATUS_PERIOD_NS``; a test keeps the two equal).
EPOCH_STATUS_PERIOD_NS = 100_000_000

#: LOS stamp → command received by the simulator in the live loop on this machine
#: (bench/bench_closed_loop.py measures it: p50 about 2 ms), s.
DEFAULT_LATENCY_S = 0.002

FAULT_KINDS = ("blackout", "estimator_reset", "command_silence")

#: The name of the controller's status in the bag's /diagnostics.
CONTROLLER_STATUS_NAME = "docking_controller"


class LoopError(VisnavTestbedError):
    """A closed-loop run that cannot be set up (bad configuration, mismatched beacons)."""


class Fault(NamedTuple):
    """An injected fault.

    Attributes:
        kind: ``blackout`` | ``estimator_reset`` | ``command_silence``.
        at_distance_m: start when the true probe is first within this distance of the
            port, m.
        at_time_s: or start at this run time, s (one of the two).
        duration_s: how long a blackout or a silence lasts, s.
    """

    kind: str
    at_distance_m: float | None = None
    at_time_s: float | None = None
    duration_s: float = 0.0


class FaultEvent(NamedTuple):
    """A fault as it happened: its kind, start and end (run time, s), the true probe
    distance to the port at its start (m)."""

    kind: str
    start_s: float
    end_s: float
    distance_m: float


class ControllerInput(NamedTuple):
    """What a controller is called with at one epoch.

    Attributes:
        t_ns: now: the time the estimate became available (epoch stamp + latency), ns.
        odom: the latest odometry (``None`` before the first estimate).
        health: the estimator's latest status (``None`` before the first).
        contact: the contact result once there is one (``captured``, ``t_ns``, ...).
    """

    t_ns: int
    odom: NavState | None
    health: NavHealth | None
    contact: Any


class HealthChange(NamedTuple):
    """A change of the estimator's health: run time (s), the health, its level."""

    t_s: float
    health: str
    level: int


class CommandStats(NamedTuple):
    """The commands of a run.

    Attributes:
        sent: commands sent to the world.
        kind: their kind (``accel`` | ``vel``; empty without any).
        max_linear: largest linear magnitude (m/s² or m/s).
        max_angular: largest angular magnitude (rad/s² or rad/s).
        rms_linear: RMS of the linear magnitude.
        dropped: commands a ``command_silence`` fault dropped.
        timeouts: epochs at which the world reported the command timed out.
    """

    sent: int
    kind: str
    max_linear: float
    max_angular: float
    rms_linear: float
    dropped: int
    timeouts: int


class DockRunResult(NamedTuple):
    """The outcome of one closed-loop run.

    Attributes:
        docked: contact happened and was captured.
        contact: the world's contact result (``None`` without contact).
        time_s: run time at the end (contact, or ``max_time_s``), s.
        worst_lateral_error_m: largest true lateral offset of the probe from the docking
            axis while it was within ``corridor_length_m`` of the port plane (0 if never).
        health_timeline: the estimator's health changes.
        commands: command statistics.
        faults: the faults as they happened.
        transitions: the controller's transitions, if it records them (its
            ``transitions`` attribute), else empty.
        final_state: the controller's ``state`` name at the end ('' if none).
        error_code: the controller's ``error`` at the end (0 if none).
        retries: the controller's ``retries`` at the end (0 if none).
        position_error_at_contact_m: |estimated − true| sensor position of the last
            odometry before the end, m (NaN with ideal navigation or without estimate).
        bag: the bag written, if any.
        wall_time_s: wall-clock duration of the run, s.
        real_time_factor: run time / wall time.
        seed, truth_navigation: the run's.
        contact_offset_m: (3,) true probe tip − port point at contact, target frame, m
            (``None`` without contact): its components across ``port_axis`` are the miss
            vector in the port plane, its norm there ``contact.lateral_miss_m``.
    """

    docked: bool
    contact: Any
    time_s: float
    worst_lateral_error_m: float
    health_timeline: list[HealthChange]
    commands: CommandStats
    faults: list[FaultEvent]
    transitions: list[Any]
    final_state: str
    error_code: int
    retries: int
    position_error_at_contact_m: float
    bag: Path | None
    wall_time_s: float
    real_time_factor: float
    seed: int
    truth_navigation: bool
    contact_offset_m: FloatArray | None = None


@dataclass(frozen=True)
class LoopConfig:
    """Settings of one run.

    Attributes:
        scenario: a closed-loop scenario name or YAML path
            (:func:`visnav_sim.closed_loop.load_dock_scenario`).
        seed: the world's seed.
        estimator_params: a ROS parameter file for the estimator (default: the
            ``approach.yaml`` shipped with visnav_estimator), or an ``EstimatorConfig``.
        mode: override of the estimator mode (``None``: the file's).
        truth_navigation: feed the controller the truth instead of the estimate.
        latency_s: LOS stamp → command received by the world, s.
        max_time_s: end the run without contact after this much run time, s.
        faults: faults to inject.
        bag: write the run's bag to this directory (must not exist), or ``None``.
        namespace: topic namespace of the bag.
        corridor_length_m: axial length of the corridor the worst lateral error is
            measured over, m.
        control_every: the controller is called after every this many epochs (5: 20 Hz
            at the 100 Hz epoch rate), with the estimator's latest odometry, as a node
            that acts on every n-th ``odom`` message.
    """

    scenario: str | Path = "dock"
    seed: int = 0
    estimator_params: Any = None
    mode: str | None = None
    truth_navigation: bool = False
    latency_s: float = DEFAULT_LATENCY_S
    max_time_s: float = 180.0
    faults: tuple[Fault, ...] = field(default_factory=tuple)
    bag: str | Path | None = None
    namespace: str = "/visnav"
    corridor_length_m: float = 5.0
    control_every: int = 5

    def validate(self) -> None:
        """Raise :class:`LoopError` naming the first bad setting."""
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise LoopError(f"seed must be an int >= 0, got {self.seed!r}")
        if not (math.isfinite(self.latency_s) and self.latency_s >= 0.0):
            raise LoopError(f"latency_s must be finite and >= 0, got {self.latency_s!r}")
        if not (math.isfinite(self.max_time_s) and self.max_time_s > 0.0):
            raise LoopError(f"max_time_s must be finite and > 0, got {self.max_time_s!r}")
        if isinstance(self.control_every, bool) or not isinstance(self.control_every, int) or (
            self.control_every < 1
        ):
            raise LoopError(f"control_every must be an int >= 1, got {self.control_every!r}")
        if not self.corridor_length_m > 0.0:
            raise LoopError(f"corridor_length_m must be > 0, got {self.corridor_length_m!r}")
        for f in self.faults:
            if f.kind not in FAULT_KINDS:
                raise LoopError(f"fault kind {f.kind!r} is not one of {FAULT_KINDS!r}")
            if (f.at_distance_m is None) == (f.at_time_s is None):
                raise LoopError(f"fault {f!r} needs exactly one of at_distance_m, at_time_s")
            if not (math.isfinite(f.duration_s) and f.duration_s >= 0.0):
                raise LoopError(f"fault duration_s must be finite and >= 0, got {f.duration_s!r}")
        if self.bag is not None and Path(self.bag).exists():
            raise LoopError(f"bag {str(self.bag)!r} exists already")


def default_estimator_params() -> Path:
    """The ``approach.yaml`` parameter file of visnav_estimator (source tree or install)."""
    import visnav_estimator

    here = Path(visnav_estimator.__file__).resolve().parent
    for candidate in (here.parent / "config" / "approach.yaml", here / "config" / "approach.yaml"):
        if candidate.exists():
            return candidate
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("visnav_estimator")) / "config" / "approach.yaml"
    except ImportError as err:  # pragma: no cover - neither a source tree nor an install
        raise LoopError("visnav_estimator's approach.yaml not found") from err


class _Faults:
    """Fault state during a run (ticked epoch by epoch; :meth:`on` answers for any time
    up to the last tick, as the world runs ahead of the controller)."""

    def __init__(self, faults: tuple[Fault, ...]) -> None:
        self.pending = list(faults)
        self.active: list[tuple[Fault, int, int]] = []  # fault, start ns, end ns
        self.started: list[tuple[Fault, int, int]] = []  # every fault started so far
        self.events: list[FaultEvent] = []

    def tick(self, t_ns: int, distance: float) -> list[Fault]:
        """Start the faults whose trigger has come; return those that started."""
        started = []
        for f in list(self.pending):
            due = (f.at_time_s is not None and t_ns >= round(f.at_time_s * 1e9)) or (
                f.at_distance_m is not None and distance <= f.at_distance_m
            )
            if due:
                self.pending.remove(f)
                end = t_ns + round(f.duration_s * 1e9)
                self.active.append((f, t_ns, end))
                self.started.append((f, t_ns, end))
                self.events.append(FaultEvent(f.kind, t_ns * 1e-9, end * 1e-9, distance))
                started.append(f)
        self.active = [a for a in self.active if a[2] > t_ns or a[0].duration_s == 0.0]
        return started

    def on(self, kind: str, t_ns: int) -> bool:
        return any(f.kind == kind and start <= t_ns < end for f, start, end in self.started)


def _command_to_world(cmd: Any) -> Any:
    """The world's :class:`visnav_sim.closed_loop.Command` of a controller's command
    (any object with ``kind``, ``frame_id``, ``linear``, ``angular``)."""
    from visnav_sim.closed_loop import Command

    try:
        linear = np.asarray(cmd.linear, dtype=np.float64).reshape(3)
        angular = np.asarray(cmd.angular, dtype=np.float64).reshape(3)
        kind, frame = str(cmd.kind), str(cmd.frame_id)
    except (AttributeError, TypeError, ValueError) as err:
        raise LoopError(
            f"the controller returned {cmd!r}: a command needs kind, frame_id and 3-vectors "
            f"linear, angular"
        ) from err
    return Command(kind, frame, linear, angular)


def run_closed_loop(
    controller: Callable[[ControllerInput], Any], config: LoopConfig | None = None,
    **overrides: Any,
) -> DockRunResult:
    """Run one docking in the offline closed loop (module docstring).

    Args:
        controller: called once per epoch with a :class:`ControllerInput`; returns a
            command (``kind``, ``frame_id``, ``linear``, ``angular``) or ``None`` (no new
            command: the world holds the last one until its time-out).
        config: the settings; ``overrides`` replace single fields of it.

    Raises:
        LoopError: bad settings, or a controller that returns something else than a
            command.
    """
    cfg = replace(config or LoopConfig(), **overrides)
    cfg.validate()
    return _Run(controller, cfg).run()


class _Run:
    """One run's state (see :func:`run_closed_loop`)."""

    def __init__(self, controller: Callable[[ControllerInput], Any], cfg: LoopConfig) -> None:
        from visnav_estimator.estimator import Estimator, warm_up
        from visnav_sim.closed_loop import ClosedLoopWorld, load_dock_scenario
        from visnav_sim.closed_loop import warm_up as warm_up_world

        from visnav_estimator.config import EstimatorConfig

        self.cfg = cfg
        self.controller = controller
        self.scenario = load_dock_scenario(cfg.scenario)
        self.world = ClosedLoopWorld(self.scenario, seed=cfg.seed)
        params = cfg.estimator_params or default_estimator_params()
        est_cfg = (params if isinstance(params, EstimatorConfig)
                   else EstimatorConfig.from_ros_yaml(params))
        if cfg.mode is not None:
            est_cfg = est_cfg.with_updates(mode=cfg.mode)
        ids = [int(i) for i in self.scenario.base.beacon_ids]
        if sorted(est_cfg.beacon_ids) != sorted(ids):
            raise LoopError(
                f"the estimator's beacon_ids {list(est_cfg.beacon_ids)!r} are not the "
                f"scenario's {ids!r}"
            )
        self.est_config = est_cfg
        warm_up()
        warm_up_world(self.scenario)
        self.estimator = Estimator(est_cfg)
        self.latency_ns = round(cfg.latency_s * 1e9)
        self.faults = _Faults(tuple(cfg.faults))
        geometry = dock_geometry(self.scenario)
        self.port_p, self.port_n = geometry.port_position, geometry.port_axis
        self.probe_s = geometry.probe_offset

    # ------------------------------------------------------------------ run
    def run(self) -> DockRunResult:
        cfg, world = self.cfg, self.world
        self.writer = _BagOut(cfg, self.scenario) if cfg.bag is not None else None
        self.odom: NavState | None = None
        self.health: NavHealth | None = None
        self.last_status_ns = -(10**18)
        self.last_health = ""
        self.timeline: list[HealthChange] = []
        self.pos_error = math.nan
        self.pending: list[Any] = []            # estimator inputs not yet processed
        self.pending_los: list[_Epoch] = []     # the epochs of their sets, in order
        self.ahead: deque[_Epoch] = deque()     # epochs stepped, not yet given the controller
        self.worst_lateral = 0.0
        n_cmd = dropped = timeouts = 0
        max_lin = max_ang = sum_lin2 = 0.0
        kind = ""
        contact = None
        self.t0 = t0 = world.t_ns
        end_ns = t0 + round(cfg.max_time_s * 1e9)
        period = world.period_ns
        # The next command is received no earlier than the next controller call +
        # latency_s and acts actuator_delay later: the world can be stepped that far past
        # the next call under the commands it holds, with the same results.
        lead = (self.latency_ns + world.actuator_delay_ns) // period
        epoch = 0
        t_ns = epoch_ns = t0
        wall = time.perf_counter()
        try:
            while t_ns < end_ns and (self.ahead or not world.done):
                # The epochs up to the next controller call.
                left = -(-(end_ns - t_ns) // period)
                n = min(cfg.control_every - epoch % cfg.control_every, left)
                if len(self.ahead) < n and not world.done:
                    w_left = -(-(end_ns - world.t_ns) // period)
                    self._advance(world.step_block(min(n - len(self.ahead) + lead, w_left)))
                segment: list[_Epoch] = []
                for _ in range(min(n, len(self.ahead))):
                    ep = self.ahead.popleft()
                    epoch += 1
                    res = ep.res
                    if ep.reset_before:  # the estimator was reset before this epoch's inputs
                        self._view(segment)
                        segment = []
                    if res.command_timed_out:
                        timeouts += 1
                    if self.writer is not None:
                        self.writer.world_step(ep.los, res, res.t_ns)
                    if ep.los is not None:
                        segment.append(ep)
                    if res.contact is not None:
                        contact = res.contact
                    epoch_ns = res.t_ns
                self._view(segment)
                # The set is complete, and published, at the end of its cycle; the command
                # reaches the world latency_s later.
                t_ns = contact.t_ns if contact is not None else epoch_ns + period
                now = t_ns + self.latency_ns
                cmd = self.controller(ControllerInput(now, self.odom, self.health, contact))
                if self.writer is not None:
                    self.writer.controller_status(self.controller, now)
                if contact is not None:
                    if self.writer is not None:
                        self.writer.contact(contact, contact.t_ns)
                    break
                if cmd is None:
                    continue
                wcmd = _command_to_world(cmd)
                if self.faults.on("command_silence", epoch_ns - t0):
                    dropped += 1
                    continue
                if not (self.ahead and world.done):  # else the run ends before it acts
                    world.command(wcmd, now)
                if self.writer is not None:
                    self.writer.command(wcmd, now)
                n_cmd += 1
                kind = wcmd.kind
                lin = math.sqrt(float(wcmd.linear @ wcmd.linear))  # = np.linalg.norm
                max_lin = max(max_lin, lin)
                max_ang = max(max_ang, math.sqrt(float(wcmd.angular @ wcmd.angular)))
                sum_lin2 += lin * lin
        finally:
            if self.writer is not None:
                self.writer.close()
        wall_s = time.perf_counter() - wall
        run_s = (t_ns - t0) * 1e-9
        ctrl = self.controller
        transitions = list(getattr(ctrl, "transitions", []) or [])
        state = getattr(ctrl, "state", None)
        return DockRunResult(
            docked=bool(contact is not None and contact.captured),
            contact=contact,
            time_s=run_s,
            worst_lateral_error_m=self.worst_lateral,
            health_timeline=self.timeline,
            commands=CommandStats(n_cmd, kind, max_lin, max_ang,
                                  math.sqrt(sum_lin2 / n_cmd) if n_cmd else 0.0, dropped,
                                  timeouts),
            faults=self.faults.events,
            transitions=transitions,
            final_state=getattr(state, "name", str(state) if state is not None else ""),
            error_code=int(getattr(ctrl, "error", 0) or 0),
            retries=int(getattr(ctrl, "retries", 0) or 0),
            position_error_at_contact_m=self.pos_error,
            bag=Path(cfg.bag) if cfg.bag is not None else None,
            wall_time_s=wall_s,
            real_time_factor=run_s / wall_s if wall_s > 0 else math.inf,
            seed=cfg.seed,
            truth_navigation=cfg.truth_navigation,
            contact_offset_m=(world.probe_position_target() - self.port_p
                              if contact is not None else None),
        )

    def _advance(self, results: list[Any]) -> None:
        """Take the world's epochs: the corridor, the faults, the estimator's inputs (one
        block, processed here: the estimator does not depend on the commands); the epochs
        wait in ``ahead`` for the controller call they belong to."""
        t0 = self.t0
        corridor = self.cfg.corridor_length_m
        for res, axial, distance in zip(results, *self._probe_offsets(results), strict=True):
            if 0.0 <= axial <= corridor:
                lateral = math.sqrt(max(distance * distance - axial * axial, 0.0))
                self.worst_lateral = max(self.worst_lateral, lateral)
            epoch_ns = res.t_ns
            reset = False
            for f in (self.faults.tick(epoch_ns - t0, distance)
                      if self.faults.pending or self.faults.active else ()):
                if f.kind == "estimator_reset":
                    self._feed()
                    self.estimator.reset()  # the node's ~/reset
                    reset = True
            los = res.los
            if los is not None and self.faults.active and self.faults.on(
                "blackout", epoch_ns - t0
            ):
                los = _empty(los)
            ep = _Epoch(res, los, reset)
            self.pending.extend((int(s.t_ns), s.accel, s.gyro) for s in res.imu)
            if los is not None:
                self.pending.append(los)
                self.pending_los.append(ep)
            self.ahead.append(ep)
        self._feed()

    def _probe_offsets(self, results: list[Any]) -> tuple[list[float], list[float]]:
        """The true probe's axial distance from the port and its distance to the port
        point at each epoch (``rel = p + Aᵀ probe − port``, ``n · rel``, ``|rel|``, the
        products summed in axis order), elementwise over the epochs."""
        p = np.concatenate([r.truth.p for r in results])
        A = np.concatenate([r.truth.A for r in results])
        s0, s1, s2 = self.probe_s.tolist()
        c0, c1, c2 = self.port_p.tolist()
        n0, n1, n2 = self.port_n.tolist()
        r0 = p[:, 0] + ((A[:, 0, 0] * s0 + A[:, 1, 0] * s1) + A[:, 2, 0] * s2) - c0
        r1 = p[:, 1] + ((A[:, 0, 1] * s0 + A[:, 1, 1] * s1) + A[:, 2, 1] * s2) - c1
        r2 = p[:, 2] + ((A[:, 0, 2] * s0 + A[:, 1, 2] * s1) + A[:, 2, 2] * s2) - c2
        axial = (n0 * r0 + n1 * r1) + n2 * r2
        distance = np.sqrt((r0 * r0 + r1 * r1) + r2 * r2)
        return axial.tolist(), distance.tolist()

    def _feed(self) -> None:
        """Process the inputs taken so far (one block: the same results as input by
        input); each set's output goes to its epoch."""
        if not self.pending:
            return
        from visnav_estimator.estimator import InputBlock, RejectedMeasurement
        from visnav_msgs_py.errors import VisnavMsgsError

        inputs, self.pending = self.pending, []
        epochs, self.pending_los = self.pending_los, []
        results = self.estimator.process_block(InputBlock.from_inputs(inputs))
        outs = []
        for item, res in zip(inputs, results, strict=True):
            if isinstance(res, RejectedMeasurement | VisnavMsgsError):
                raise LoopError(f"the estimator rejected the world's input {item!r}: {res}")
            if res is not None:
                outs.append(res)
        for ep, out in zip(epochs, outs, strict=True):
            ep.out = out

    def _view(self, epochs: list[_Epoch]) -> None:
        """Record the estimator's outputs of ``epochs`` (those with a set) in the bag and
        the health timeline, and update the controller's view (odometry, status)."""
        if not epochs:
            return
        from visnav_estimator.outputs import diagnostic_status, render_epochs

        outs = [ep.out for ep in epochs]
        due = []
        for out in outs:
            stamp = int(out.stamp)
            d = not 0 <= stamp - self.last_status_ns < EPOCH_STATUS_PERIOD_NS
            if d:
                self.last_status_ns = stamp
            due.append(d)
            if out.health != self.last_health:
                self.last_health = out.health
                self.timeline.append(HealthChange((stamp - self.t0) * 1e-9, out.health,
                                                  int(diagnostic_status(out).level)))
        if self.writer is not None:
            for out, d, msgs in zip(outs, due, render_epochs(outs, self.est_config,
                                                              [0] * len(outs), True),
                                    strict=True):
                self.writer.estimator([m for m in msgs if d or m.topic != "/diagnostics"],
                                      int(out.stamp))
        last, truth = outs[-1], epochs[-1].res.truth
        stamp = int(last.stamp)
        if self.cfg.truth_navigation:
            self.odom = truth_nav_state(stamp, truth.p[0], truth.sigma[0], truth.v[0],
                                        truth.omega[0])
            self.health = NavHealth(stamp, 0, "ok", "ideal navigation")
            return
        odom = nav_state_of(last, self.est_config)
        if odom is not None:
            self.odom = odom
            d = odom.position - truth.p[0]
            self.pos_error = math.sqrt(float(d @ d))
        for out, d in zip(reversed(outs), reversed(due), strict=True):
            if d:
                st = diagnostic_status(out, 0)
                self.health = NavHealth(int(out.stamp), int(st.level), str(out.health),
                                        st.message)
                break


class _Epoch:
    """One epoch of the world in the loop: its result, its set as the estimator got it
    (a blackout empties it), the estimator's output of the set, and whether the
    estimator was reset before the epoch's inputs."""

    __slots__ = ("los", "out", "res", "reset_before")

    def __init__(self, res: Any, los: Any, reset_before: bool) -> None:
        self.res = res
        self.los = los
        self.out: Any = None
        self.reset_before = reset_before


def nav_state_of(out: Any, config: Any) -> NavState | None:
    """The :class:`NavState` a subscriber of ``odom`` decodes from the epoch's odometry
    (``None`` when the epoch has no estimate, so publishes none).

    The numbers are those the bytes carry: the odometry's 85 float64 values are the first
    85 of :func:`visnav_estimator.render_kernels.filter_values`, which
    :func:`visnav_estimator.outputs.render_epoch` serializes, so nothing is rendered or
    decoded here; an epoch the kernel refuses goes through the bytes (the builders'
    checks). A test keeps this equal, bit for bit, to
    ``odometry_from_cdr(render_epoch(out)["odom"])``.
    """
    e = out.estimate
    if e is None:
        return None
    from visnav_msgs_py.builders import FILTER_VALUES

    from visnav_estimator import render_kernels

    values = np.empty(FILTER_VALUES)
    if not render_kernels.filter_values(e.position, e.sigma, e.velocity, e.omega, e.P,
                                        values):
        from visnav_estimator.outputs import render_epoch

        for m in render_epoch(out, config, 0, diagnostics=False):
            if m.topic == "odom":
                return odometry_from_cdr(m.data)
        return None
    return NavState(
        int(out.stamp), values[0:3].copy(), values[3:7].copy(), values[43:46].copy(),
        values[46:49].copy(), values[7:43].reshape(6, 6).copy(),
        values[49:85].reshape(6, 6).copy(),
    )


# ---------------------------------------------------------------------- geometry, contact
class DockGeometry(NamedTuple):
    """The docking geometry of a scenario, in the frames a controller works in.

    Attributes:
        port_position: (3,) port point, target frame, m.
        port_axis: (3,) unit axis out of the port, target frame.
        probe_offset: (3,) probe tip in the sensor frame (the odometry's child), m.
        probe_axis: (3,) unit probe axis, sensor frame.
        envelope: the capture envelope (``lateral_miss`` m, ``closing_speed`` m/s,
            ``misalignment_deg``).
    """

    port_position: FloatArray
    port_axis: FloatArray
    probe_offset: FloatArray
    probe_axis: FloatArray
    envelope: Any


def dock_geometry(scenario: Any = "dock") -> DockGeometry:
    """The :class:`DockGeometry` of a closed-loop scenario (name, path or loaded)."""
    from visnav_sim.closed_loop import load_dock_scenario

    sc = load_dock_scenario(scenario) if isinstance(scenario, str | Path) else scenario
    ch, tg = sc.chaser, sc.target
    A_sb = np.asarray(ch.sensor_attitude, dtype=np.float64)
    return DockGeometry(
        np.array(tg.port_position, dtype=np.float64), np.array(tg.port_axis, dtype=np.float64),
        A_sb @ (np.asarray(ch.probe_position) - np.asarray(ch.sensor_position)),
        A_sb @ np.asarray(ch.probe_axis, dtype=np.float64), sc.envelope,
    )


def envelope_text(envelope: Any) -> str:
    """The capture envelope in one line."""
    return (f"envelope: closing speed <= {envelope.closing_speed * 100:g} cm/s, lateral miss "
            f"<= {envelope.lateral_miss * 100:g} cm, misalignment <= "
            f"{envelope.misalignment_deg:g} deg")


#: The type of ``dock/contact``.
CONTACT_TYPE = "diagnostic_msgs/msg/DiagnosticStatus"


def contact_status(contact: Any, scenario_name: str = "dock") -> Any:
    """The ``dock/contact`` status of a contact result, as ``sim_node`` publishes it
    (SPEC §8): level OK when captured, ERROR otherwise; keys ``captured``,
    ``closing_speed_m_s``, ``lateral_miss_m``, ``misalignment_deg``, ``time_s``."""
    from visnav_msgs_py import builders

    status = builders.DiagStatus(
        level=builders.DiagLevel.OK if contact.captured else builders.DiagLevel.ERROR,
        name="sim_node: dock contact",
        message="captured" if contact.captured else "contact outside the capture envelope",
        hardware_id=scenario_name,
        values={
            "captured": bool(contact.captured),
            "closing_speed_m_s": float(contact.closing_speed_m_s),
            "lateral_miss_m": float(contact.lateral_miss_m),
            "misalignment_deg": float(contact.misalignment_deg),
            "time_s": float(contact.time_s),
        },
    )
    return builders.diagnostic_array(int(contact.t_ns), [status]).status[0]


def _empty(los: Any) -> Any:
    """The set with no beacon (a blackout epoch)."""
    return los._replace(
        beacon_ids=los.beacon_ids[:0], vectors=los.vectors[:0], sigma=los.sigma[:0],
        v_y=los.v_y[:0], v_z=los.v_z[:0], intensity=los.intensity[:0],
        t_offset=los.t_offset[:0],
    )


# ---------------------------------------------------------------------- the bag
class _BagOut:
    """The bag of a run: the topics a live recording of the closed loop holds."""

    def __init__(self, cfg: LoopConfig, scenario: Any) -> None:
        from visnav_estimator.outputs import OUTPUT_TOPICS
        from visnav_msgs_py.bag import BagWriter

        ns = "/" + cfg.namespace.strip("/")
        self.ns = ns.rstrip("/")
        self.scenario = scenario
        self.writer = BagWriter(Path(cfg.bag))  # type: ignore[arg-type]
        self.writer.open()
        self.topics: set[str] = set()
        self.est_topics = OUTPUT_TOPICS
        self._last_status_ns = -(10**18)
        self._last_state = None

    def _full(self, rel: str) -> str:
        return rel if rel.startswith("/") else f"{self.ns}/{rel}"

    def _write(self, rel: str, msgtype: str, t_ns: int, data: bytes) -> None:
        topic = self._full(rel)
        if topic not in self.topics:
            self.writer.add_topic(topic, msgtype)
            self.topics.add(topic)
        self.writer.write(topic, int(t_ns), data)

    def world_step(self, los: Any, res: Any, t_ns: int) -> None:
        from visnav_sim.bagwrite import measurement_messages

        for m in measurement_messages(los, res.imu, res.truth, t_ns, self.scenario.base):
            self._write(m.topic, m.msgtype, m.t_ns, m.data)

    def estimator(self, msgs: list[Any], t_ns: int) -> None:
        for m in msgs:
            self._write(m.topic, m.msgtype, t_ns, m.data)

    def command(self, cmd: Any, t_ns: int) -> None:
        from visnav_msgs_py.builders import ns_to_time
        from visnav_msgs_py.cdr import serialize
        from visnav_msgs_py.types import msg_class

        V = msg_class("geometry_msgs/msg/Vector3")
        lin = V(*(float(x) for x in cmd.linear))
        ang = V(*(float(x) for x in cmd.angular))
        if cmd.kind == "vel":
            msg = msg_class("geometry_msgs/msg/Twist")(linear=lin, angular=ang)
            self._write("cmd_vel", "geometry_msgs/msg/Twist", t_ns,
                        serialize(msg, "geometry_msgs/msg/Twist"))
            return
        header = msg_class("std_msgs/msg/Header")(stamp=ns_to_time(t_ns), frame_id=cmd.frame_id)
        accel = msg_class("geometry_msgs/msg/Accel")(linear=lin, angular=ang)
        msg = msg_class("geometry_msgs/msg/AccelStamped")(header=header, accel=accel)
        self._write("cmd_accel", "geometry_msgs/msg/AccelStamped", t_ns,
                    serialize(msg, "geometry_msgs/msg/AccelStamped"))

    def contact(self, contact: Any, t_ns: int) -> None:
        from visnav_msgs_py.cdr import serialize

        status = contact_status(contact, self.scenario.name)
        self._write("dock/contact", CONTACT_TYPE, t_ns, serialize(status, CONTACT_TYPE))

    def controller_status(self, controller: Any, t_ns: int) -> None:
        status = getattr(controller, "status", None)
        if not callable(status):
            return
        state = getattr(controller, "state", None)
        if state == self._last_state and t_ns - self._last_status_ns < 1_000_000_000:
            return
        self._last_state = state
        self._last_status_ns = t_ns
        from visnav_msgs_py.cdr import serialize

        from visnav_msgs_py import builders

        level, message, values = status()
        st = builders.DiagStatus(name=CONTROLLER_STATUS_NAME, level=int(level),
                                 message=str(message), hardware_id="visnav", values=values)
        array = builders.diagnostic_array(_stamp_arg(t_ns), [st])
        self._write("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", t_ns,
                    serialize(array, "diagnostic_msgs/msg/DiagnosticArray"))

    def close(self) -> None:
        if self.writer.is_open:
            self.writer.close()


def _stamp_arg(t_ns: int) -> Any:
    """The stamp argument of the builders (integer ns)."""
    return int(t_ns)
