"""The closed-loop world: a commanded chaser, the sensor layers on its integrated truth,
docking contact (SPEC §8, issue 18).

Public API::

    load_dock_scenario(name_or_path) -> DockScenario        # "dock" or a YAML path
    Command(kind, frame_id, linear (3,), angular (3,))      # "accel" | "vel"
    ContactResult(captured, closing_speed_m_s, lateral_miss_m, misalignment_deg,
                  time_s, t_ns)
    StepResult(los, imu, truth, contact, command_timed_out, t_ns)
    ClosedLoopWorld(scenario, seed=0, start_time_ns=None)
        .period_ns, .t_ns (current sim time), .done, .timeouts, .epoch (next index)
        .command(cmd, received_t_ns)     # effect from received + actuator delay; held;
                                         # zero after command_timeout
        .step() -> StepResult            # one sensor epoch
        .port_pose() -> (position (3,), axis (3,))   # target frame
        .probe_position_target() -> (3,)              # probe tip now, target frame
        .state() -> TruthState                        # true sensor state now (T = 1)

Time. Stamps are int ns of ROS time: epoch k is ``start_time_ns + k · period_ns``, the
IMU sample j ``start_time_ns + j · imu_period_ns``. The physics runs on float seconds
since the start, at a fixed inner step (``inner_step``, 1 ms by default, which divides
the epoch, the IMU period and the multiplexing slot). ``step()`` integrates the epoch's
measurement cycle ``[t_k, t_k+1)`` (beacon i sampled at ``t_k + i · slot``, as the
open-loop world) and returns epoch k: its ``los`` set stamped ``t_k``, the IMU samples
stamped in ``(t_k−1, t_k]`` (the sample at ``t_k`` carries exactly the epoch's stamp),
the truth at ``t_k``; after it ``t_ns`` is ``t_k+1``, the time a controller answering
that epoch receives it. A contact inside the cycle ends the run there: the step returns
the contact, ``los = None`` (the cycle was not completed) and ``t_ns`` is the contact's.

Commands (SPEC §8): :class:`Command` ``kind`` ``"accel"`` (m/s², rad/s², excluding
gravity) or ``"vel"`` (m/s, rad/s, through the first-order inner loop of time constant
``velocity_time_constant``, relative to the target), ``frame_id`` the body frame
(``visnav_sensor``, or ``visnav_chaser`` when a mounting offset is configured — sensor
axes are then rotated into the body) or the target frame. A command takes effect at the
first inner step at or after ``received_t_ns + actuator_delay`` (and not before the
current time), is held, and is replaced by zero ``command_timeout`` after its effect
began unless a newer one arrived. Each timeout counts once (``timeouts``) and is flagged
on the step that crosses it (``command_timed_out``).

Truth. The truth is the sensor's state relative to the (possibly spinning) target frame,
as the open-loop :class:`~visnav_sim.trajectory.TruthState`: p, v, a in the target frame,
A (target → sensor), ω, α of the sensor relative to the target in the sensor frame. The
IMU measures the inertial motion of the sensor: ``f̃ = A_SI (a_I − g) + b_a + η_a``
(a_I includes the actuators' accelerations and the lever arm of a mounting offset),
``ω̃ = ω_SI + b_ω + η_ω``, the Table 6 error model of the base scenario.

Dropouts and faults open on the range to the beacon centroid (time is not scripted):
a dropout is centred on its range crossing (it opens when the range is within half its
duration of travel at the current closing speed), a fault (blackout) opens at it; each
opens once, on a crossing from above (not when the run starts inside its range).

Contact: when the probe tip reaches the port plane (signed distance through zero inside
a step) the crossing time is found by re-integrating that step (secant on the step
fraction) and the contact conditions are taken there: closing speed ``−n · v_probe``
(relative to the target), lateral miss (distance from the port axis), misalignment
(angle between the probe axis and ``−n``). Captured when all three are within the
scenario's envelope.

Determinism: every random layer has its own stream (:data:`CLOSED_LOOP_STREAMS`), drawn
on a fixed schedule independent of the commands, so a seed and a command sequence give
identical outputs.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from visnav_msgs_py.los import LosSet

from visnav_sim import plant
from visnav_sim.dock_scenario import DockScenario, RangeWindow, load_dock_scenario
from visnav_sim.energy import geometric_gain, snr_factor
from visnav_sim.errors import WorldError
from visnav_sim.imu import ImuSample, period_ns
from visnav_sim.psd import TrueDistortion
from visnav_sim.sensor import add_los_noise, ideal_los_dcm, in_fov, multiplex_offsets
from visnav_sim.trajectory import TruthState
from visnav_sim.world import check_start_time_ns

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "CLOSED_LOOP_STREAMS",
    "ClosedLoopWorld",
    "Command",
    "ContactResult",
    "DockScenario",
    "StepResult",
    "load_dock_scenario",
]

CLOSED_LOOP_STREAMS: dict[str, int] = {
    "los": 0, "psd": 1, "imu_accel": 2, "imu_gyro": 3, "actuator": 4,
}
"""Fixed stream number of each random layer of the closed-loop world."""

KINDS = ("accel", "vel")


class Command(NamedTuple):
    """What a controller sends (``geometry_msgs/AccelStamped`` or ``Twist`` semantics).

    Attributes:
        kind: ``"accel"`` (linear m/s², angular rad/s²) or ``"vel"`` (m/s, rad/s).
        frame_id: the frame of the vectors: the sensor or body frame, or the target frame.
        linear: (3,).
        angular: (3,).
    """

    kind: str
    frame_id: str
    linear: FloatArray
    angular: FloatArray


class ContactResult(NamedTuple):
    """The true conditions at contact (SPEC §8 ``dock/contact``).

    Attributes:
        captured: all three inside the capture envelope.
        closing_speed_m_s: probe speed toward the port along its axis, m/s.
        lateral_miss_m: probe distance from the port axis at the plane, m.
        misalignment_deg: angle between the probe axis and the port's approach axis, deg.
        time_s: contact time, s since the start of the run.
        t_ns: contact time, ROS time, int ns.
    """

    captured: bool
    closing_speed_m_s: float
    lateral_miss_m: float
    misalignment_deg: float
    time_s: float
    t_ns: int


class StepResult(NamedTuple):
    """One epoch of the closed loop.

    Attributes:
        los: the epoch's measured set (stamped ``t_ns``), ``None`` when contact ended
            the run inside its cycle.
        imu: IMU samples stamped in ``(t_ns − period, t_ns]``.
        truth: true sensor state at the epoch (T = 1, ``truth.t`` in s since the start).
        contact: the contact, on the step that ends the run by contact, else ``None``.
        command_timed_out: a command timed out (went to zero) during this step.
        t_ns: the epoch's stamp, int ns.
    """

    los: LosSet | None
    imu: list[ImuSample]
    truth: TruthState
    contact: ContactResult | None
    command_timed_out: bool
    t_ns: int


def _rng(seed: int, stream: str) -> np.random.Generator:
    return np.random.default_rng(
        np.random.SeedSequence(seed, spawn_key=(CLOSED_LOOP_STREAMS[stream],))
    )


def _quat_of(A: FloatArray) -> FloatArray:
    """Scalar-last quaternion of the attitude matrix ``A`` (the convention of plant)."""
    tr = float(np.trace(A))
    q = np.empty(4)
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q[3] = 0.25 * s
        q[0] = (A[1, 2] - A[2, 1]) / s
        q[1] = (A[2, 0] - A[0, 2]) / s
        q[2] = (A[0, 1] - A[1, 0]) / s
    else:
        i = int(np.argmax(np.diag(A)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + A[i, i] - A[j, j] - A[k, k])
        q[i] = 0.25 * s
        q[3] = (A[j, k] - A[k, j]) / s
        q[j] = (A[i, j] + A[j, i]) / s
        q[k] = (A[i, k] + A[k, i]) / s
    return q / np.linalg.norm(q)


class _Kin(NamedTuple):
    """Sensor kinematics at one instant (inertial and relative to the target)."""

    p: FloatArray      # target frame
    v: FloatArray
    a: FloatArray
    A: FloatArray      # target → sensor
    omega: FloatArray  # relative, sensor frame
    alpha: FloatArray
    a_inertial: FloatArray   # sensor point, inertial frame
    A_si: FloatArray         # inertial → sensor
    w_si: FloatArray         # inertial rate, sensor frame


class ClosedLoopWorld:
    """The docking world for one seed, stepped one sensor epoch at a time.

    Args:
        scenario: the docking scenario.
        seed: random seed (non-negative int).
        start_time_ns: ROS time of the first epoch, int ns; ``None`` keeps the
            scenario's ``start_time_ns``.

    Raises:
        WorldError: negative seed, bad start time, or rates without whole-ns periods.
    """

    def __init__(
        self, scenario: DockScenario, seed: int = 0, start_time_ns: int | None = None
    ) -> None:
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise WorldError(f"seed must be a non-negative int, got {seed!r}")
        self.scenario = scenario
        self.seed = int(seed)
        self.start_time_ns = check_start_time_ns(
            scenario.start_time_ns if start_time_ns is None else start_time_ns
        )
        base = scenario.base
        sen = base.sensor
        self.period_ns: int = period_ns(sen.epoch_rate)
        self.imu_period_ns: int = period_ns(base.imu.rate)
        self.step_ns: int = scenario.inner_step_ns
        self._steps_per_epoch = self.period_ns // self.step_ns
        self._slot_steps = round(sen.multiplex_slot * 1e9) // self.step_ns
        self._imu_steps = self.imu_period_ns // self.step_ns
        self._h = self.step_ns / 1e9
        n_beacons = base.beacon_ids.size
        self._t_offset = multiplex_offsets(n_beacons, sen.multiplex_slot)
        self._dist = TrueDistortion.from_scenario(base)
        self.max_epochs = round(scenario.duration * sen.epoch_rate)

        ch = scenario.chaser
        tg = scenario.target
        par = np.zeros(plant.PAR)
        par[plant.P_ACC:plant.P_ACC + 3] = ch.accel_limit
        par[plant.P_ANG:plant.P_ANG + 3] = ch.angular_accel_limit
        par[plant.P_INERTIA:plant.P_INERTIA + 3] = ch.inertia
        par[plant.P_TAU] = ch.velocity_time_constant
        par[plant.P_SPIN:plant.P_SPIN + 3] = tg.spin_rate
        par[plant.P_CENTER:plant.P_CENTER + 3] = tg.spin_center
        par[plant.P_PROBE:plant.P_PROBE + 3] = ch.probe_position
        par[plant.P_PORT:plant.P_PORT + 3] = tg.port_position
        par[plant.P_AXIS:plant.P_AXIS + 3] = tg.port_axis
        par[plant.P_PROBE_AXIS:plant.P_PROBE_AXIS + 3] = ch.probe_axis
        self._par = par
        self._noise_scale = np.concatenate([ch.force_noise / ch.mass, ch.torque_noise / ch.inertia])

        # Initial state: the scenario gives the sensor's; the target frame is inertial at 0.
        ini = scenario.initial
        A_sb = ch.sensor_attitude
        A_bi = A_sb.T @ ini.attitude
        w_s = ini.rate + ini.attitude @ tg.spin_rate  # inertial rate, sensor frame
        w_b = A_sb.T @ w_s
        s_i = A_bi.T @ ch.sensor_position
        r = ini.position - s_i
        v_sensor = ini.velocity + np.cross(tg.spin_rate, ini.position - tg.spin_center)
        v = v_sensor - A_bi.T @ np.cross(w_b, ch.sensor_position)
        self._x = np.concatenate([r, v, _quat_of(A_bi), w_b])
        self._cmd = np.zeros(8)           # the active command
        self._zero = np.zeros(8)
        self._dx = plant.derivative(0.0, self._x, self._cmd, np.zeros(6), par)
        self._pending: list[tuple[int, np.ndarray]] = []   # (effect step index, cmd)
        self._active_until: int | None = None              # step index of its timeout
        self._timeout_steps = round(ch.command_timeout * 1e9) // self.step_ns
        self._delay_ns = round(ch.actuator_delay * 1e9)
        self._j = 0                                         # inner steps done
        self.epoch = 0
        self.done = False
        self.timeouts = 0
        self.contact: ContactResult | None = None
        self._contact_t_ns: int | None = None

        self._rng_los = _rng(self.seed, "los")
        self._rng_psd = _rng(self.seed, "psd")
        self._rng_acc = _rng(self.seed, "imu_accel")
        self._rng_gyro = _rng(self.seed, "imu_gyro")
        self._rng_act = _rng(self.seed, "actuator")
        self._walk_a = np.zeros(3)
        self._walk_g = np.zeros(3)
        self._imu_buf: list[ImuSample] = []
        # (window, armed: seen above its trigger range, epoch it opened or None)
        self._windows: list[tuple[RangeWindow, bool, int | None]] = [
            (w, False, None) for w in (*scenario.dropouts, *scenario.faults)
        ]
        # The IMU sample at t = 0 is due before the first epoch's return.
        self._imu_sample(self._x, self._dx, 0)

    # ------------------------------------------------------------------ public API

    @property
    def t_ns(self) -> int:
        """Current simulated time, ROS time in int ns."""
        if self._contact_t_ns is not None:
            return self._contact_t_ns
        return self.start_time_ns + self._j * self.step_ns

    @property
    def t(self) -> float:
        """Current simulated time, s since the start of the run."""
        return (self.t_ns - self.start_time_ns) / 1e9

    def command(self, cmd: Command, received_t_ns: int) -> None:
        """Queue ``cmd``, received at ``received_t_ns`` (int ns, ROS time).

        It takes effect at the first inner step at or after ``received_t_ns +
        actuator_delay`` (never before the current time) and is held until a newer
        command takes effect or ``command_timeout`` passes.

        Raises:
            WorldError: unknown kind or frame, vectors not finite (3,), a stamp that is
                not an int, or the run is over.
        """
        if self.done:
            raise WorldError("the run is over (contact or time limit); no more commands")
        if isinstance(received_t_ns, bool) or not isinstance(received_t_ns, int | np.integer):
            raise WorldError(f"received_t_ns must be an int of ns, got {received_t_ns!r}")
        if cmd.kind not in KINDS:
            raise WorldError(f"command kind must be one of {KINDS!r}, got {cmd.kind!r}")
        sc = self.scenario
        body_frames = {sc.sensor_frame, sc.body_frame, sc.chaser_frame}
        if cmd.frame_id not in (*body_frames, sc.target_frame):
            raise WorldError(
                f"command frame_id must be {sorted(body_frames)!r} or {sc.target_frame!r}, "
                f"got {cmd.frame_id!r}"
            )
        lin = np.asarray(cmd.linear, dtype=np.float64)
        ang = np.asarray(cmd.angular, dtype=np.float64)
        if lin.shape != (3,) or ang.shape != (3,) or not (
            np.all(np.isfinite(lin)) and np.all(np.isfinite(ang))
        ):
            raise WorldError(
                f"command linear and angular must be finite (3,) vectors, got "
                f"{cmd.linear!r}, {cmd.angular!r}"
            )
        frame = 1.0 if cmd.frame_id == sc.target_frame else 0.0
        if frame == 0.0 and cmd.frame_id == sc.sensor_frame and sc.chaser.mounted:
            A_sb = sc.chaser.sensor_attitude
            lin, ang = A_sb.T @ lin, A_sb.T @ ang
        vec = np.concatenate([[1.0 if cmd.kind == "vel" else 0.0, frame], lin, ang])
        effect_ns = int(received_t_ns) + self._delay_ns - self.start_time_ns
        step = max(-(-effect_ns // self.step_ns), self._j)
        self._pending.append((step, vec))
        self._pending.sort(key=lambda item: item[0])

    def port_pose(self) -> tuple[FloatArray, FloatArray]:
        """The docking port: position (3,) and outward axis (3,), target frame."""
        tg = self.scenario.target
        return tg.port_position.copy(), tg.port_axis.copy()

    def probe_position_target(self) -> FloatArray:
        """The probe tip now, target frame, m."""
        return self._probe(self.t, self._x)[0]

    def state(self) -> TruthState:
        """The true sensor state now (T = 1)."""
        return self._truth(self._kin(self.t, self._x, self._dx))

    def step(self) -> StepResult:
        """Advance one sensor epoch and return it (see the module docstring).

        Raises:
            WorldError: the run is over (``done``).
        """
        if self.done:
            raise WorldError("the run is over (contact or time limit); step() no more")
        k = self.epoch
        t_k_ns = self.start_time_ns + k * self.period_ns
        truth_kin = self._kin(self.t, self._x, self._dx)
        truth = self._truth(truth_kin)
        imu = self._imu_buf
        self._imu_buf = []
        self._update_windows(truth_kin, k)
        n_beacons = self.scenario.base.beacon_ids.size
        n_los = self._rng_los.standard_normal((n_beacons, 2))
        n_psd = self._rng_psd.standard_normal((n_beacons, 2))
        n = self._steps_per_epoch
        noise = self._rng_act.standard_normal((n, 6)) * self._noise_scale
        j0 = self._j
        XA = np.empty((n + 1, plant.STATE))
        DA = np.empty((n + 1, plant.STATE))
        XA[0], DA[0] = self._x, self._dx
        timed_out = False
        i = 0
        while i < n:
            j = j0 + i
            timed_out |= self._update_command(j)
            end = j0 + n
            if self._pending:
                end = min(end, self._pending[0][0])
            if self._active_until is not None:
                end = min(end, self._active_until)
            m = max(end - j, 1)
            X, D, n_done, dist = plant.run_segment(
                self._x, j * self._h, self._h, m, self._cmd, noise[i:i + m], self._par
            )
            XA[i + 1:i + n_done + 1] = X[1:n_done + 1]
            DA[i + 1:i + n_done + 1] = D[1:n_done + 1]
            self._x, self._dx = X[n_done], D[n_done]
            self._j = j + n_done
            for r in range(i + 1, i + n_done + 1):
                if (j0 + r) % self._imu_steps == 0:
                    self._imu_sample(XA[r], DA[r], (j0 + r) // self._imu_steps)
            if n_done < m:
                self._contact_at(
                    self._j * self._h, self._x, float(dist[n_done]), float(dist[n_done + 1]),
                    noise[i + n_done],
                )
                self.done = True
                return StepResult(None, imu, truth, self.contact, timed_out, t_k_ns)
            i += m
        poses_p = np.empty((n_beacons, 3))
        poses_A = np.empty((n_beacons, 3, 3))
        for b in range(n_beacons):
            r = b * self._slot_steps
            kin = self._kin((j0 + r) * self._h, XA[r], DA[r])
            poses_p[b], poses_A[b] = kin.p, kin.A
        los = self._measure(poses_p, poses_A, n_los, n_psd, t_k_ns)
        self.epoch += 1
        if self.epoch >= self.max_epochs:
            self.done = True
        return StepResult(los, imu, truth, None, timed_out, t_k_ns)

    # ------------------------------------------------------------------ internals

    def _update_command(self, j: int) -> bool:
        """Make the command due at inner step ``j`` active; True when one timed out."""
        while self._pending and self._pending[0][0] <= j:
            _, self._cmd = self._pending.pop(0)
            self._active_until = j + self._timeout_steps
        if self._active_until is not None and j >= self._active_until:
            self._cmd = self._zero
            self._active_until = None
            self.timeouts += 1
            return True
        return False

    def _contact_at(
        self, t0: float, x0: FloatArray, d0: float, d1: float, noise: FloatArray
    ) -> None:
        h = self._h
        lo, hi, f_lo, f_hi = 0.0, 1.0, d0, d1
        s = d0 / (d0 - d1)
        x = x0
        for _ in range(4):  # regula falsi on the step fraction
            x = plant.partial_step(x0, t0, s * h, self._cmd, noise, self._par)
            f = plant.probe_distance(t0 + s * h, x, self._par)
            if abs(f) < 1e-12:
                break
            if f > 0.0:
                lo, f_lo = s, f
            else:
                hi, f_hi = s, f
            s = lo + (hi - lo) * f_lo / (f_lo - f_hi)
        tc = t0 + s * h
        dx = plant.derivative(tc, x, self._cmd, noise, self._par)
        probe_t, vel_t, axis_t = self._probe(tc, x, dx)
        port, n = self.port_pose()
        rel = probe_t - port
        lateral = float(np.linalg.norm(rel - n * float(rel @ n)))
        closing = float(-(vel_t @ n))
        mis = math.degrees(math.acos(max(-1.0, min(1.0, float(-(axis_t @ n))))))
        env = self.scenario.envelope
        captured = (
            lateral <= env.lateral_miss and 0.0 <= closing <= env.closing_speed
            and mis <= env.misalignment_deg
        )
        t_ns = self.start_time_ns + self._j * self.step_ns + round(s * self.step_ns)
        self._x, self._dx = x, dx
        self._contact_t_ns = t_ns
        self.contact = ContactResult(bool(captured), closing, lateral, mis, tc, t_ns)

    def _probe(
        self, t: float, x: FloatArray, dx: FloatArray | None = None
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Probe tip (target frame), its velocity relative to the target and its axis."""
        ch, tg = self.scenario.chaser, self.scenario.target
        A = plant.attitude(x[6:10])
        R = plant.target_rotation(t, tg.spin_rate)
        c = tg.spin_center
        probe_i = x[0:3] + A.T @ ch.probe_position
        pos = c + R.T @ (probe_i - c)
        v_i = x[3:6] + A.T @ np.cross(x[10:13], ch.probe_position)
        vel = R.T @ (v_i - np.cross(tg.spin_rate, probe_i - c))
        axis = R.T @ (A.T @ ch.probe_axis)
        return pos, vel, axis

    def _kin(self, t: float, x: FloatArray, dx: FloatArray) -> _Kin:
        ch = self.scenario.chaser
        return _Kin(*plant.sensor_kinematics(
            t, x, dx, self._par, ch.sensor_position, ch.sensor_attitude
        ))

    def _truth(self, kin: _Kin) -> TruthState:
        return TruthState(
            np.array([self.t]), kin.p[None].copy(), kin.v[None].copy(), kin.a[None].copy(),
            plant.dcm_mrp(kin.A)[None],
            kin.omega[None].copy(), kin.alpha[None].copy(), kin.A[None].copy(),
        )

    def _imu_sample(self, x: FloatArray, dx: FloatArray, j: int) -> None:
        base = self.scenario.base
        imu = base.imu
        t = (j * self.imu_period_ns) / 1e9
        kin = self._kin(t, x, dx)
        h = 0.0 if j == 0 else self.imu_period_ns / 1e9
        white_a = self._rng_acc.standard_normal(3) * imu.accel.white_sigma
        self._walk_a = self._walk_a + (
            self._rng_acc.standard_normal(3) * imu.accel.bias_walk_sigma * math.sqrt(h)
        )
        white_g = self._rng_gyro.standard_normal(3) * imu.gyro.white_sigma
        self._walk_g = self._walk_g + (
            self._rng_gyro.standard_normal(3) * imu.gyro.bias_walk_sigma * math.sqrt(h)
        )
        b_a = imu.accel.bias_shape(np.array([t]))[0] + self._walk_a
        b_g = imu.gyro.bias_shape(np.array([t]))[0] + self._walk_g
        f = kin.A_si @ (kin.a_inertial - base.gravity) + b_a + white_a
        w = kin.w_si + b_g + white_g
        self._imu_buf.append(
            ImuSample(self.start_time_ns + j * self.imu_period_ns, f, w)
        )

    def _update_windows(self, kin: _Kin, k: int) -> None:
        centroid = self.scenario.base.beacon_centroid
        d = kin.p - centroid
        rng = float(np.linalg.norm(d))
        closing = max(0.0, -float(d @ kin.v) / rng) if rng > 0.0 else 0.0
        for i, (w, armed, opened) in enumerate(self._windows):
            if opened is not None:
                continue
            lead = 0.5 * w.duration * closing if w.centred else 0.0
            if rng > w.range + lead:
                self._windows[i] = (w, True, None)
            elif armed:
                self._windows[i] = (w, True, k)

    def _allowed(self, k: int) -> npt.NDArray[np.bool_]:
        base = self.scenario.base
        allowed = np.ones(base.beacon_ids.size, dtype=np.bool_)
        rate = base.sensor.epoch_rate
        for w, _, opened in self._windows:
            if opened is not None and k < opened + round(w.duration * rate):
                allowed &= np.isin(base.beacon_ids, np.asarray(w.visible_ids, dtype=np.uint32))
        return allowed

    def _measure(
        self, p_s: FloatArray, A_s: FloatArray, n_los: FloatArray, n_psd: FloatArray,
        t_ns: int,
    ) -> LosSet:
        base = self.scenario.base
        sen = base.sensor
        en = base.energy
        f = sen.focal_length
        b = ideal_los_dcm(p_s, A_s, base.beacon_positions, per_beacon=True)
        fov = in_fov(b, sen.fov_half_angle)
        bx = np.where(fov, b[:, 0], 1.0)
        yz = np.where(fov[:, None], -f * b[:, 1:] / bx[:, None], 0.0)
        visible = fov & self._allowed(self.epoch)
        gain = geometric_gain(
            base.beacon_positions, p_s, A_s, en, base.beacon_axes, per_beacon=True
        )
        power = np.where(
            gain > 0.0, en.target_level / np.where(gain > 0.0, gain, 1.0), 1.0
        ).clip(en.min_power, 1.0)
        signal = power * gain
        total = signal + en.ambient
        saturated = total >= 1.0
        level = np.minimum(total, 1.0)
        measured = visible & (signal >= en.detect_threshold) & ~saturated
        m = np.flatnonzero(measured)
        sigma0 = sen.noise.sigma_image_at(np.linalg.norm(yz, axis=-1)) / f
        snr = snr_factor(signal[m], en)
        sigma = sigma0[m] * snr
        vectors = add_los_noise(b[m], sigma, n_los[m])
        v = self._dist.voltages(yz[m]) + (
            self._dist.voltage_sigma(yz[m]) * snr
        )[:, None] * n_psd[m]
        v = np.clip(v, -1.0, 1.0)
        return LosSet(
            stamp=int(t_ns),
            beacon_ids=base.beacon_ids[m],
            vectors=vectors,
            sigma=sigma,
            v_y=v[:, 0].copy(),
            v_z=v[:, 1].copy(),
            intensity=level[m],
            t_offset=self._t_offset[m],
            frame_id=base.sensor_frame,
        )
