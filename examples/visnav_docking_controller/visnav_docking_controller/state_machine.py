"""The reference docking controller: a state machine and its guidance laws, pure numpy.

It knows nothing of ROS or of VisNav's Python packages: it takes what a node receives
(the estimator's ``nav_msgs/Odometry`` as :class:`NavState`, the estimator's status on
``/diagnostics`` as :class:`NavHealth`, the simulator's or the mechanism's contact as
:meth:`DockingController.on_contact`) and returns what a node publishes (a
:class:`Command` for ``cmd_accel`` or ``cmd_vel``, and :meth:`DockingController.status`
for ``/diagnostics``). The node (:mod:`visnav_docking_controller.controller_node`) and
an offline closed loop call the same object.

States (:class:`DockState`), modelled on Nav2's docking server (``opennav_docking``:
staging pose, detection, a control loop, retries with error codes)::

    IDLE ──start──▶ APPROACH ──at staging──▶ ALIGN ──aligned, in corridor──▶ FINAL_APPROACH
                                               ▲                                  │
                          RETREAT ──at staging─┘◀── lock lost / off corridor ──────┤
                                                                                  ▼
                                           DOCKED ◀──captured contact── CONTACT ◀─┘
    any active state ──estimate not trusted──▶ HOLD ──trusted again──▶ the state it left
    any active state ──time-out, retries spent, hold too long, contact not captured──▶ ABORTED

Every transition is recorded with a reason (:attr:`DockingController.transitions`); an
abort carries one of the error codes of :class:`DockError`.

Geometry (target frame ``visnav_target``, treated as inertial; body frame = the frame of
the odometry's child, the sensor frame): the docking port is a point ``P`` with a unit
axis ``n`` pointing out of the port, toward an approaching chaser; the probe is a point
``r`` of the body frame with a unit axis ``u`` (body frame) that must point into the port
(along ``-n``) at contact. With the estimated body pose ``(p, R)`` (``R`` body → target):

    c = p + R r                      probe position
    d = n · (c − P)                  axial distance to the port plane (> 0 outside)
    e = (c − P) − d n                lateral offset from the docking axis
    corridor(d) = r_min + d tan(half_angle)

Guidance, all accelerations in the target frame, then rotated into the body frame with
the estimated attitude (the thrusters are body-fixed):

* APPROACH / ALIGN / RETREAT: to the staging point ``S = P + d_s n`` with the desired
  velocity ``v* = ŝ min(v_max, sqrt(2 a_brake |s|), k_p |s|)`` (``s = S − c``) tracked by
  ``a = k_v (v* − ċ)``;
* FINAL_APPROACH / CONTACT: the closing-speed profile ``v_c(d) = min(v_final,
  sqrt(v_contact² + 2 a_final max(d − d_creep, 0)))`` along ``-n`` with its deceleration
  ``a_final n`` fed forward, and a lateral law ``v*_lat = −k_lat e``;
* attitude: the probe axis toward the port in APPROACH, along ``-n`` from ALIGN on, by a
  rate command ``ω* = k_att θ ê`` (``ê θ`` the rotation from ``u`` to the desired axis,
  body frame, roll about ``u`` not commanded) tracked by ``α = k_ω (ω* − ω)``.

Accelerations are clipped to ``max_accel`` / ``max_angular_accel`` (norm), rates to
``max_rate``. With ``command_kind = "vel"`` the desired velocity and rate are the command
(the simulator's inner loop tracks them).

Trust in the estimate (HOLD): the odometry is fresh (``odom_timeout``), the estimator's
last status is level OK, the velocity 1-sigma is below ``max_velocity_std +
velocity_std_per_m · |c − P|`` and, from ALIGN on, ``corridor_sigma`` times the probe's
lateral 1-sigma is inside the corridor.
HOLD brakes to zero velocity while the velocity estimate is usable; without a fresh one
it brakes on the last trusted velocity and the accelerations it commanded since (dead
reckoning, up to ``hold_timeout``; ``vel`` commands zero velocity); with an untrusted
velocity it commands zero; it returns to the state it left once the estimate has been trusted for
``resume_dwell``. A hold that began in FINAL_APPROACH or CONTACT and finds the estimator
without a measurement update for ``lock_lost_time`` retreats to the staging point
(a retry); more than ``max_retries`` retries abort with ``FAILED_TO_CONTROL``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from enum import IntEnum
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "HEALTH_LEVEL_OK",
    "Command",
    "DockError",
    "DockState",
    "DockingConfig",
    "DockingController",
    "Guidance",
    "NavHealth",
    "NavState",
    "Transition",
    "quat_to_matrix",
]

#: ``diagnostic_msgs/DiagnosticStatus`` levels.
HEALTH_LEVEL_OK, HEALTH_LEVEL_WARN, HEALTH_LEVEL_ERROR, HEALTH_LEVEL_STALE = 0, 1, 2, 3


class DockState(IntEnum):
    """States of the docking state machine (their names are published on /diagnostics)."""

    IDLE = 0
    APPROACH = 1
    ALIGN = 2
    FINAL_APPROACH = 3
    CONTACT = 4
    DOCKED = 5
    HOLD = 6
    RETREAT = 7
    ABORTED = 8


#: States in which the controller commands the chaser.
ACTIVE_STATES = frozenset((
    DockState.APPROACH, DockState.ALIGN, DockState.FINAL_APPROACH, DockState.CONTACT,
    DockState.HOLD, DockState.RETREAT,
))


class DockError(IntEnum):
    """Why a docking ended without capture; the numbers follow Nav2's ``DockRobot`` result
    codes where the meaning is the same (901-906, 999), the others are this controller's.
    """

    NONE = 0
    #: The configuration makes no docking geometry (refused before start).
    DOCK_NOT_VALID = 902
    #: The staging point was not reached and aligned within ``staging_timeout``.
    FAILED_TO_STAGE = 903
    #: No trustworthy estimate for ``hold_timeout`` before the final approach.
    FAILED_TO_DETECT_DOCK = 904
    #: The final approach failed ``max_retries + 1`` times, or held for ``hold_timeout``.
    FAILED_TO_CONTROL = 905
    #: The whole docking took longer than ``dock_timeout``.
    TIMEOUT = 907
    #: Contact happened outside the capture envelope (the mechanism did not capture).
    CONTACT_NOT_CAPTURED = 908
    #: Stopped by the user (``stop``).
    CANCELED = 909
    UNKNOWN = 999


class NavState(NamedTuple):
    """The estimator's odometry (``nav_msgs/Odometry``, SPEC §1/§2).

    Attributes:
        stamp_ns: ``header.stamp``, integer ns.
        position: (3,) body (sensor) origin in the target frame, m.
        orientation: (4,) quaternion ``x, y, z, w`` of the body in the target frame.
        velocity: (3,) linear velocity, body frame, m/s.
        angular_velocity: (3,) angular rate, body frame, rad/s.
        pose_covariance: (6, 6) of ``[position (target frame), rotation about the target
            axes]``, m², rad².
        twist_covariance: (6, 6) of ``[velocity, rate]`` (body frame).
    """

    stamp_ns: int
    position: FloatArray
    orientation: FloatArray
    velocity: FloatArray
    angular_velocity: FloatArray
    pose_covariance: FloatArray
    twist_covariance: FloatArray


class NavHealth(NamedTuple):
    """The estimator's status on ``/diagnostics``.

    Attributes:
        stamp_ns: the array's ``header.stamp``, integer ns.
        level: the status level (0 OK, 1 WARN, 2 ERROR, 3 STALE).
        health: the value of its ``health`` key (``ok``, ``initializing``, ``coasting``,
            ``degraded``, ``reinitialized``, ``no_pose``).
        message: the status message.
    """

    stamp_ns: int
    level: int
    health: str
    message: str = ""


class Command(NamedTuple):
    """One command: ``kind`` ``"accel"`` (``cmd_accel``: m/s², rad/s²) or ``"vel"``
    (``cmd_vel``: m/s, rad/s), vectors (3,) in the frame ``frame_id``."""

    kind: str
    frame_id: str
    linear: FloatArray
    angular: FloatArray


class Transition(NamedTuple):
    """One state change: time (ns), from, to, and why."""

    t_ns: int
    source: DockState
    target: DockState
    reason: str


class Guidance(NamedTuple):
    """The geometry of the last estimate the controller used (target frame).

    Attributes:
        axial: ``d``, m. lateral: ``|e|``, m. lateral_sigma: the probe's lateral
        1-sigma, m. corridor: ``corridor(d)``, m. closing_speed: ``−n · ċ``, m/s.
        misalignment_deg: angle between the probe axis and ``-n``, deg.
    """

    axial: float
    lateral: float
    lateral_sigma: float
    corridor: float
    closing_speed: float
    misalignment_deg: float


def _vector(value: Any, name: str, unit: bool = False) -> FloatArray:
    v = np.asarray(value, dtype=np.float64).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}")
    if unit:
        norm = _norm(v)
        if norm < 1e-9:
            raise ValueError(f"{name} must be a non-zero direction, got {value!r}")
        v = v / norm
    return v


@dataclass(frozen=True)
class DockingConfig:
    """Parameters of the controller (every one a ROS parameter of the node).

    Attributes:
        port_position: port point ``P``, target frame, m.
        port_axis: unit axis ``n`` out of the port, target frame.
        probe_offset: probe point ``r``, body frame, m.
        probe_axis: unit probe axis ``u``, body frame.
        command_kind: ``accel`` (cmd_accel) or ``vel`` (cmd_vel).
        body_frame: frame_id of the commands (the odometry's child frame).
        staging_distance: ``d_s``, m, of the staging point on the docking axis.
        approach_speed: ``v_max`` toward the staging point, m/s.
        brake_accel: ``a_brake`` of the approach's speed profile, m/s².
        position_gain: ``k_p``, 1/s (the profile's linear part near the goal).
        velocity_gain: ``k_v``, 1/s.
        max_accel: command limit (norm), m/s².
        final_speed: largest closing speed of the final approach, m/s.
        final_decel: ``a_final`` of the closing-speed profile, m/s².
        contact_speed: closing speed at the port plane, m/s.
        creep_distance: the last this many m are flown at ``contact_speed``, m (a late or
            missing estimate there leaves the chaser at the contact speed).
        lateral_gain: ``k_lat``, 1/s.
        attitude_gain: ``k_att``, 1/s.
        rate_gain: ``k_ω``, 1/s.
        max_rate: rate command limit, rad/s.
        max_angular_accel: command limit (norm), rad/s².
        corridor_half_angle_deg: half-angle of the docking corridor, deg.
        corridor_min_radius: ``r_min``, m: the corridor's radius at the port plane.
        corridor_sigma: k of the trust test ``k σ_lat <= corridor(d)``.
        max_velocity_std: largest trusted velocity 1-sigma at the port, m/s.
        velocity_std_per_m: and its growth with the probe's distance to the port, m/s per m
            (far out the estimate is coarser and a coarse velocity still steers).
        odom_timeout: odometry older than this is stale, s.
        align_position_tolerance: staging reached within this, m.
        align_speed_tolerance: and slower than this, m/s.
        align_angle_tolerance_deg: and aligned within this, deg.
        align_dwell: for this long, s.
        contact_zone: CONTACT below this axial distance, m.
        resume_dwell: trusted this long before leaving HOLD, s.
        lock_lost_time: no estimator update this long in a final-approach hold: retreat, s.
        hold_timeout: a hold longer than this aborts, s.
        max_retries: final-approach retries before FAILED_TO_CONTROL.
        staging_timeout: APPROACH + ALIGN (from the start or a retreat) longer aborts, s.
        dock_timeout: the whole docking longer aborts, s.
    """

    port_position: tuple[float, float, float] = (1.5, 0.0, 0.0)
    port_axis: tuple[float, float, float] = (-1.0, 0.0, 0.0)
    probe_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    probe_axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    command_kind: str = "accel"
    body_frame: str = "visnav_sensor"
    staging_distance: float = 5.0
    approach_speed: float = 2.0
    brake_accel: float = 0.08
    position_gain: float = 0.4
    velocity_gain: float = 1.0
    max_accel: float = 0.3
    final_speed: float = 0.3
    final_decel: float = 0.01
    contact_speed: float = 0.02
    creep_distance: float = 0.1
    lateral_gain: float = 0.4
    attitude_gain: float = 0.8
    rate_gain: float = 3.0
    max_rate: float = 0.15
    max_angular_accel: float = 0.5
    corridor_half_angle_deg: float = 10.0
    corridor_min_radius: float = 0.03
    corridor_sigma: float = 3.0
    max_velocity_std: float = 0.05
    velocity_std_per_m: float = 0.005
    odom_timeout: float = 0.5
    align_position_tolerance: float = 0.1
    align_speed_tolerance: float = 0.02
    align_angle_tolerance_deg: float = 0.5
    align_dwell: float = 1.0
    contact_zone: float = 0.05
    resume_dwell: float = 0.5
    lock_lost_time: float = 1.0
    hold_timeout: float = 20.0
    max_retries: int = 3
    staging_timeout: float = 150.0
    dock_timeout: float = 300.0

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad value."""
        _vector(self.port_position, "port_position")
        _vector(self.port_axis, "port_axis", unit=True)
        _vector(self.probe_offset, "probe_offset")
        _vector(self.probe_axis, "probe_axis", unit=True)
        if self.command_kind not in ("accel", "vel"):
            raise ValueError(f"command_kind must be 'accel' or 'vel', got {self.command_kind!r}")
        if not self.body_frame:
            raise ValueError("body_frame must not be empty")
        if not isinstance(self.max_retries, int) or self.max_retries < 0:
            raise ValueError(f"max_retries must be an int >= 0, got {self.max_retries!r}")
        if not 0.0 < self.corridor_half_angle_deg < 60.0:
            raise ValueError(
                f"corridor_half_angle_deg must be in (0, 60), got {self.corridor_half_angle_deg!r}"
            )
        skip = {"port_position", "port_axis", "probe_offset", "probe_axis", "command_kind",
                "body_frame", "max_retries", "corridor_half_angle_deg"}
        for f in fields(self):
            if f.name in skip:
                continue
            value = getattr(self, f.name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"{f.name} must be a finite number > 0, got {value!r}")
        if self.contact_speed > self.final_speed:
            raise ValueError(
                f"contact_speed {self.contact_speed!r} must not exceed final_speed "
                f"{self.final_speed!r}"
            )
        if self.contact_zone >= self.staging_distance:
            raise ValueError(
                f"contact_zone {self.contact_zone!r} must be below staging_distance "
                f"{self.staging_distance!r}"
            )

    def corridor(self, axial: float) -> float:
        """Corridor radius at axial distance ``axial`` (m; clipped at the port plane)."""
        return self.corridor_min_radius + max(axial, 0.0) * math.tan(
            math.radians(self.corridor_half_angle_deg)
        )


def quat_to_matrix(q: FloatArray) -> FloatArray:
    """Rotation matrix (3, 3) of a unit quaternion ``x, y, z, w`` (body → parent)."""
    x, y, z, w = (float(c) for c in q)
    n = x * x + y * y + z * z + w * w
    if not n > 0.0:
        raise ValueError(f"quaternion {q!r} has no rotation")
    s = 2.0 / n
    return np.array([
        [1.0 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
        [s * (x * y + z * w), 1.0 - s * (x * x + z * z), s * (y * z - x * w)],
        [s * (x * z - y * w), s * (y * z + x * w), 1.0 - s * (x * x + y * y)],
    ])


def _norm(v: FloatArray) -> float:
    return math.sqrt(float(v @ v))


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """``a × b`` of two 3-vectors (np.cross costs ten times more for one pair)."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def _clip_norm(v: FloatArray, limit: float) -> FloatArray:
    norm = _norm(v)
    return v * (limit / norm) if norm > limit else v


def _perpendicular_basis(n: FloatArray) -> FloatArray:
    """(2, 3): two unit vectors perpendicular to the unit ``n`` and to each other."""
    helper = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    t1 = _cross(n, helper)
    t1 /= _norm(t1)
    return np.vstack((t1, _cross(n, t1)))


@dataclass
class _Probe:
    """The probe's state from one estimate, target frame."""

    R: FloatArray
    c: FloatArray
    c_dot: FloatArray
    axis: FloatArray
    omega: FloatArray
    sigma_lat: float
    velocity_std: float
    t_ns: int
    guidance: Guidance | None = None


@dataclass
class _Run:
    """Mutable bookkeeping of one docking attempt."""

    start_ns: int | None = None
    staging_start_ns: int | None = None
    hold_since_ns: int = 0
    held_from: DockState = DockState.IDLE
    trusted_since_ns: int | None = None
    aligned_since_ns: int | None = None
    last_update_ns: int | None = None
    hold_reason: str = ""


class DockingController:
    """The docking state machine (module docstring).

    Args:
        config: the parameters (validated here).

    Raises:
        ValueError: a bad parameter (its name and value in the message).
    """

    def __init__(self, config: DockingConfig | None = None) -> None:
        self.config = config or DockingConfig()
        self.config.validate()
        c = self.config
        self._P = _vector(c.port_position, "port_position")
        self._n = _vector(c.port_axis, "port_axis", unit=True)
        self._r = _vector(c.probe_offset, "probe_offset")
        self._u = _vector(c.probe_axis, "probe_axis", unit=True)
        self._lateral_axes = _perpendicular_basis(self._n)
        self.state = DockState.IDLE
        self.error = DockError.NONE
        self.error_message = ""
        self.retries = 0
        self.transitions: list[Transition] = []
        self.odom: NavState | None = None
        self.health: NavHealth | None = None
        self.guidance: Guidance | None = None
        self.contact: tuple[bool, int] | None = None
        self._run = _Run()
        self._start_requested = False
        #: (time ns, the probe of the last trusted estimate, the acceleration commanded
        #: then, the velocity change commanded since): the dead reckoning of a hold.
        self._braking: tuple[int, _Probe, FloatArray, FloatArray] | None = None

    # ------------------------------------------------------------------ inputs
    def start(self) -> tuple[bool, str]:
        """Ask for a docking (``dock/start``); it begins at the next :meth:`update`.

        Returns:
            ``(accepted, message)``: refused while a docking is under way.
        """
        if self.state in ACTIVE_STATES or self._start_requested:
            return False, f"docking already under way (state {self.state.name})"
        self._start_requested = True
        return True, "docking started"

    def stop(self, t_ns: int) -> None:
        """Cancel a docking under way (ABORTED, ``CANCELED``)."""
        self._start_requested = False
        if self.state in ACTIVE_STATES:
            self._abort(t_ns, DockError.CANCELED, "stopped by request")

    def on_odometry(self, nav: NavState) -> None:
        """Take the estimator's latest odometry."""
        self.odom = nav

    def on_health(self, health: NavHealth) -> None:
        """Take the estimator's latest status."""
        self.health = health

    def on_contact(self, captured: bool, t_ns: int) -> None:
        """Take the contact event (``dock/contact``)."""
        self.contact = (bool(captured), int(t_ns))

    def __call__(self, inputs: Any) -> Command | None:
        """The offline closed loop's controller interface.

        ``inputs`` has ``t_ns`` (now, ns), ``odom`` (a :class:`NavState` or ``None``),
        ``health`` (a :class:`NavHealth` or ``None``) and ``contact`` (an object with
        ``captured`` and ``t_ns``, or ``None``). The first call starts the docking.
        """
        if self.state is DockState.IDLE and not self._start_requested and not self.transitions:
            self.start()
        if inputs.odom is not None:
            self.on_odometry(inputs.odom)
        if inputs.health is not None:
            self.on_health(inputs.health)
        if inputs.contact is not None and self.contact is None:
            self.on_contact(inputs.contact.captured, inputs.contact.t_ns)
        return self.update(int(inputs.t_ns))

    # ------------------------------------------------------------------ the machine
    def update(self, t_ns: int) -> Command | None:
        """Advance the state machine to time ``t_ns`` and return the command (``None``
        when the controller commands nothing: IDLE, DOCKED, ABORTED)."""
        run = self._run
        if self._start_requested:
            self._start_requested = False
            self._run = run = _Run(start_ns=t_ns, staging_start_ns=t_ns)
            self.retries = 0
            self.error, self.error_message = DockError.NONE, ""
            self.contact = None
            self._go(t_ns, DockState.APPROACH, "start requested")
        if self.state not in ACTIVE_STATES:
            return None
        c = self.config
        if self.contact is not None:
            captured, _ = self.contact
            if captured:
                self._go(t_ns, DockState.DOCKED, "contact captured")
                return None
            self._abort(t_ns, DockError.CONTACT_NOT_CAPTURED, "contact outside the envelope")
            return None
        assert run.start_ns is not None and run.staging_start_ns is not None
        elapsed = (t_ns - run.start_ns) * 1e-9
        if elapsed > c.dock_timeout:
            self._abort(t_ns, DockError.TIMEOUT, f"docking took more than {c.dock_timeout:g} s")
            return None
        staging_states = (DockState.APPROACH, DockState.ALIGN, DockState.RETREAT)
        in_staging = self.state in staging_states or (
            self.state is DockState.HOLD and run.held_from in staging_states
        )
        if in_staging and (t_ns - run.staging_start_ns) * 1e-9 > c.staging_timeout:
            self._abort(t_ns, DockError.FAILED_TO_STAGE,
                        f"staging point not reached within {c.staging_timeout:g} s")
            return None

        probe = self._probe(t_ns)
        distrust = self._distrust(t_ns, probe)
        if self.health is not None and self.health.level == HEALTH_LEVEL_OK and (
            self.odom is not None
        ):
            run.last_update_ns = self.odom.stamp_ns
        if self.state is DockState.HOLD:
            return self._hold(t_ns, probe, distrust)
        if distrust and self.state is not DockState.RETREAT:
            run.held_from = self.state
            run.hold_since_ns = t_ns
            run.trusted_since_ns = None
            run.hold_reason = distrust
            self._go(t_ns, DockState.HOLD, distrust)
            return self._hold(t_ns, probe, distrust)
        if probe is None or probe.velocity_std > self._velocity_limit(probe):
            return self._zero()  # RETREAT without a usable estimate
        return self._active(t_ns, probe)

    def _active(self, t_ns: int, probe: _Probe) -> Command | None:
        c, run = self.config, self._run
        g = self._geometry(probe)
        if self.state is DockState.APPROACH:
            if _norm(self._staging() - probe.c) < 3.0 * c.align_position_tolerance:
                self._go(t_ns, DockState.ALIGN, "near the staging point")
            return self._to_staging(probe, look_at_port=True)
        if self.state is DockState.RETREAT:
            if _norm(self._staging() - probe.c) < 3.0 * c.align_position_tolerance:
                run.aligned_since_ns = None
                self._go(t_ns, DockState.ALIGN, "back at the staging point")
            return self._to_staging(probe, look_at_port=False)
        if self.state is DockState.ALIGN:
            aligned = (
                _norm(self._staging() - probe.c) < c.align_position_tolerance
                and _norm(probe.c_dot) < c.align_speed_tolerance
                and g.misalignment_deg < c.align_angle_tolerance_deg
                and _norm(probe.omega) < 0.01
            )
            if not aligned:
                run.aligned_since_ns = None
            elif run.aligned_since_ns is None:
                run.aligned_since_ns = t_ns
            elif (t_ns - run.aligned_since_ns) * 1e-9 >= c.align_dwell:
                self._go(t_ns, DockState.FINAL_APPROACH,
                         f"aligned: lateral {g.lateral:.3f} m, {g.misalignment_deg:.2f} deg")
            return self._to_staging(probe, look_at_port=False)
        # FINAL_APPROACH, CONTACT
        if g.lateral > g.corridor:
            return self._retreat(t_ns, f"lateral error {g.lateral:.3f} m outside the corridor "
                                       f"{g.corridor:.3f} m")
        if self.state is DockState.FINAL_APPROACH and g.axial < c.contact_zone:
            self._go(t_ns, DockState.CONTACT, f"within {c.contact_zone:g} m of the port plane")
        return self._final(probe, g)

    def _hold(self, t_ns: int, probe: _Probe | None, distrust: str) -> Command | None:
        c, run = self.config, self._run
        if (t_ns - run.hold_since_ns) * 1e-9 > c.hold_timeout:
            code = (DockError.FAILED_TO_CONTROL
                    if run.held_from in (DockState.FINAL_APPROACH, DockState.CONTACT)
                    else DockError.FAILED_TO_DETECT_DOCK)
            self._abort(t_ns, code, f"held more than {c.hold_timeout:g} s: {run.hold_reason}")
            return None
        if distrust and run.held_from in (DockState.FINAL_APPROACH, DockState.CONTACT):
            since = run.last_update_ns if run.last_update_ns is not None else run.hold_since_ns
            lost = (t_ns - since) * 1e-9
            if lost >= c.lock_lost_time:
                return self._retreat(t_ns, f"lock lost for {lost:.1f} s in the final approach")
        if distrust:
            run.trusted_since_ns = None
            run.hold_reason = distrust
        elif run.trusted_since_ns is None:
            run.trusted_since_ns = t_ns
        elif (t_ns - run.trusted_since_ns) * 1e-9 >= c.resume_dwell:
            assert probe is not None  # trusted implies a fresh estimate
            self._go(t_ns, run.held_from, f"estimate trusted for {c.resume_dwell:g} s")
            return self._active(t_ns, probe)
        if probe is None:
            return self._dead_reckoned_brake(t_ns)
        if probe.velocity_std > self._velocity_limit(probe):
            return self._zero()
        # Brake to rest and stop rotating, with the estimate there is.
        a = _clip_norm(-c.velocity_gain * probe.c_dot, c.max_accel)
        self._braking = (t_ns, probe, a, np.zeros(3))
        return self._command(probe, a, None, np.zeros(3))

    def _dead_reckoned_brake(self, t_ns: int) -> Command:
        """Without a fresh estimate: brake on the last trusted velocity and the
        accelerations commanded since (``vel``: a zero velocity command brakes by itself).
        Beyond ``hold_timeout`` since that estimate, or without one: zero."""
        c = self.config
        last = self._braking
        if c.command_kind == "vel" or last is None or (
            (t_ns - last[0]) * 1e-9 > c.hold_timeout
        ):
            return self._zero()
        t_prev, probe, a_prev, dv = last
        dv = dv + a_prev * ((t_ns - t_prev) * 1e-9)
        v = probe.c_dot + dv
        a = _clip_norm(-c.velocity_gain * v, c.max_accel)
        self._braking = (t_ns, probe, a, dv)
        # no rate known: no angular command (the attitude of the last estimate is kept)
        return Command("accel", c.body_frame, probe.R.T @ a, np.zeros(3))

    def _retreat(self, t_ns: int, reason: str) -> Command | None:
        c = self.config
        self.retries += 1
        if self.retries > c.max_retries:
            self._abort(t_ns, DockError.FAILED_TO_CONTROL,
                        f"{reason}; {c.max_retries} retries spent")
            return None
        self._run.staging_start_ns = t_ns
        self._go(t_ns, DockState.RETREAT, f"{reason} (retry {self.retries})")
        probe = self._probe(t_ns)
        if probe is None or probe.velocity_std > self._velocity_limit(probe):
            return self._zero()
        return self._to_staging(probe, look_at_port=False)

    # ------------------------------------------------------------------ estimates
    def _probe(self, t_ns: int) -> _Probe | None:
        """The probe's state from the latest odometry (``None`` without a fresh one)."""
        nav = self.odom
        if nav is None or (t_ns - nav.stamp_ns) * 1e-9 > self.config.odom_timeout:
            return None
        R = quat_to_matrix(np.asarray(nav.orientation, dtype=np.float64))
        Rr = R @ self._r
        omega = np.asarray(nav.angular_velocity, dtype=np.float64)
        c = np.asarray(nav.position, dtype=np.float64) + Rr
        c_dot = R @ (np.asarray(nav.velocity, dtype=np.float64) + _cross(omega, self._r))
        # c_true - c_est = dp + dtheta x (R r) = [I, -[Rr x]] [dp; dtheta]
        r0, r1, r2 = Rr.tolist()
        J = np.array([  # [I, -[Rr x]] (the -0.0 of -[Rr x]'s diagonal kept)
            [1.0, 0.0, 0.0, -0.0, r2, -r1],
            [0.0, 1.0, 0.0, -r2, -0.0, r0],
            [0.0, 0.0, 1.0, r1, -r0, -0.0],
        ])
        P_c = J @ np.asarray(nav.pose_covariance, dtype=np.float64) @ J.T
        T = self._lateral_axes
        (a, b), (_, d) = (T @ P_c @ T.T).tolist()
        # largest eigenvalue of the lateral 2 x 2 covariance [[a, b], [b, d]]
        top = 0.5 * (a + d) + math.sqrt(0.25 * (a - d) ** 2 + b * b)
        sigma_lat = math.sqrt(max(top, 0.0))
        Pv = np.asarray(nav.twist_covariance, dtype=np.float64)[:3, :3]
        velocity_std = math.sqrt(max(float(np.max(np.diag(Pv))), 0.0))
        return _Probe(R, c, c_dot, R @ self._u, omega, sigma_lat, velocity_std, t_ns)

    def _velocity_limit(self, probe: _Probe) -> float:
        """The largest trusted velocity 1-sigma where the probe is, m/s."""
        c = self.config
        return c.max_velocity_std + c.velocity_std_per_m * _norm(probe.c - self._P)

    def _geometry(self, probe: _Probe) -> Guidance:
        if probe.guidance is not None:
            return probe.guidance
        rel = probe.c - self._P
        d = float(self._n @ rel)
        e = rel - d * self._n
        cosang = max(-1.0, min(1.0, -float(self._n @ probe.axis)))
        g = Guidance(
            axial=d, lateral=_norm(e), lateral_sigma=probe.sigma_lat,
            corridor=self.config.corridor(d), closing_speed=-float(self._n @ probe.c_dot),
            misalignment_deg=math.degrees(math.acos(cosang)),
        )
        probe.guidance = g
        self.guidance = g
        return g

    def _distrust(self, t_ns: int, probe: _Probe | None) -> str:
        """Why the estimate is not trusted now (empty: it is)."""
        c = self.config
        if probe is None:
            return "no fresh odometry"
        h = self.health
        if h is None:
            return "no estimator status yet"
        if h.level != HEALTH_LEVEL_OK:
            return f"estimator {h.health or 'not ok'}"
        if probe.velocity_std > self._velocity_limit(probe):
            return (f"velocity sigma {probe.velocity_std:.3g} m/s > "
                    f"{self._velocity_limit(probe):.3g}")
        corridor_states = (DockState.ALIGN, DockState.FINAL_APPROACH, DockState.CONTACT)
        state = self._run.held_from if self.state is DockState.HOLD else self.state
        if state in corridor_states:
            g = self._geometry(probe)
            if c.corridor_sigma * g.lateral_sigma > g.corridor:
                k_sigma = c.corridor_sigma * g.lateral_sigma
                return (f"lateral {c.corridor_sigma:g} sigma {k_sigma:.3f} m outside the "
                        f"corridor {g.corridor:.3f} m")
        else:
            self._geometry(probe)
        return ""

    # ------------------------------------------------------------------ guidance
    def _staging(self) -> FloatArray:
        result: FloatArray = self._P + self.config.staging_distance * self._n
        return result

    def _to_staging(self, probe: _Probe, look_at_port: bool) -> Command:
        c = self.config
        s = self._staging() - probe.c
        dist = _norm(s)
        speed = min(c.approach_speed, math.sqrt(2.0 * c.brake_accel * dist),
                    c.position_gain * dist)
        v_des = s / dist * speed if dist > 1e-9 else np.zeros(3)
        a = _clip_norm(c.velocity_gain * (v_des - probe.c_dot), c.max_accel)
        if look_at_port:
            to_port = self._P - probe.c
            direction = to_port / max(_norm(to_port), 1e-9)
        else:
            direction = -self._n
        return self._command(probe, a, direction, v_des)

    def _final(self, probe: _Probe, g: Guidance) -> Command:
        c = self.config
        n = self._n
        d = max(g.axial, 0.0)
        ramp = max(d - c.creep_distance, 0.0)
        profile = math.sqrt(c.contact_speed**2 + 2.0 * c.final_decel * ramp)
        closing = min(c.final_speed, profile)
        feed_forward = c.final_decel * n if profile < c.final_speed and ramp > 0.0 else 0.0 * n
        rel = probe.c - self._P
        e = rel - float(n @ rel) * n
        v_des = -closing * n - c.lateral_gain * e
        a = _clip_norm(c.velocity_gain * (v_des - probe.c_dot) + feed_forward, c.max_accel)
        return self._command(probe, a, -n, v_des)

    def _command(
        self, probe: _Probe, accel: FloatArray, direction: FloatArray | None,
        v_des: FloatArray,
    ) -> Command:
        """The body-frame command of a target-frame acceleration ``accel`` (``vel``: of the
        desired velocity ``v_des``), with the rate that points the probe axis along
        ``direction`` (target frame; ``None``: no rotation)."""
        c = self.config
        Rt = probe.R.T
        w_des = np.zeros(3)
        if direction is not None:
            d_b = Rt @ direction
            axis = _cross(self._u, d_b)
            s = _norm(axis)
            angle = math.atan2(s, float(self._u @ d_b))
            if s > 1e-12:
                w_des = _clip_norm(axis / s * (c.attitude_gain * angle), c.max_rate)
        if probe.velocity_std <= self._velocity_limit(probe) and (
            self._braking is None or self._braking[1] is not probe
        ):
            self._braking = (probe.t_ns, probe, accel, np.zeros(3))
        if c.command_kind == "vel":
            linear = Rt @ v_des - _cross(w_des, self._r)
            return Command("vel", c.body_frame, linear, w_des)
        alpha = _clip_norm(c.rate_gain * (w_des - probe.omega), c.max_angular_accel)
        return Command("accel", c.body_frame, Rt @ accel, alpha)

    def _zero(self) -> Command:
        return Command(self.config.command_kind, self.config.body_frame, np.zeros(3),
                       np.zeros(3))

    # ------------------------------------------------------------------ bookkeeping
    def _go(self, t_ns: int, target: DockState, reason: str) -> None:
        self.transitions.append(Transition(int(t_ns), self.state, target, reason))
        self.state = target

    def _abort(self, t_ns: int, code: DockError, message: str) -> None:
        self.error, self.error_message = code, message
        self._go(t_ns, DockState.ABORTED, f"{code.name}: {message}")

    def status(self) -> tuple[int, str, dict[str, str]]:
        """``(level, message, values)`` of the controller's ``/diagnostics`` status.

        Level OK while docking or docked, WARN in HOLD and RETREAT, ERROR when aborted.
        Keys: ``state``, ``error_code``, ``error_name``, ``retries``, ``reason`` (of the
        last transition) and, with an estimate, ``axial_distance_m``, ``lateral_error_m``,
        ``lateral_sigma_m``, ``corridor_m``, ``closing_speed_m_s``, ``misalignment_deg``.
        """
        level = HEALTH_LEVEL_OK
        if self.state in (DockState.HOLD, DockState.RETREAT):
            level = HEALTH_LEVEL_WARN
        elif self.state is DockState.ABORTED:
            level = HEALTH_LEVEL_ERROR
        reason = self.transitions[-1].reason if self.transitions else ""
        values = {
            "state": self.state.name,
            "error_code": str(int(self.error)),
            "error_name": self.error.name,
            "retries": str(self.retries),
            "reason": reason,
        }
        g = self.guidance
        if g is not None:
            values.update({
                "axial_distance_m": f"{g.axial:.4f}",
                "lateral_error_m": f"{g.lateral:.4f}",
                "lateral_sigma_m": f"{g.lateral_sigma:.4f}",
                "corridor_m": f"{g.corridor:.4f}",
                "closing_speed_m_s": f"{g.closing_speed:.4f}",
                "misalignment_deg": f"{g.misalignment_deg:.3f}",
            })
        message = self.state.name if not reason else f"{self.state.name}: {reason}"
        return level, message, values
