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
        .actuator_delay_ns               # receipt -> effect of a command, int ns
        .command(cmd, received_t_ns)     # effect from received + actuator delay; held;
                                         # zero after command_timeout
        .step() -> StepResult            # one sensor epoch (= step_block(1)[0])
        .step_block(n) -> list[StepResult]   # up to n epochs under the queued commands,
                                             # the bits of n step() calls; shorter at
                                             # contact (last result) or the time limit
        .port_pose() -> (position (3,), axis (3,))   # target frame
        .probe_position_target() -> (3,)              # probe tip now, target frame
        .state() -> TruthState                        # true sensor state now (T = 1)
    warm_up(scenario=None)   # compile (or load from the disk cache) the world's kernels

Time. Stamps are int ns of ROS time: epoch k is ``start_time_ns + k · period_ns``, the
IMU sample j ``start_time_ns + j · imu_period_ns``. The physics runs on float seconds
since the start, at a fixed inner step (``inner_step``, 1 ms by default, which divides
the epoch, the IMU period and the multiplexing slot); inner step j starts at
``(j · inner_step_ns) / 10⁹`` (from its integer index, so any cut into blocks gives the
same bits). ``step()`` integrates the epoch's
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
identical outputs: per epoch the LOS and PSD normals (N, 2) and the actuator noise of
its inner steps, per IMU sample its white noise then its bias-walk step, in that order,
whatever the blocks.

Blocks. :meth:`ClosedLoopWorld.step_block` integrates the plant compiled over the
block's inner steps under the schedule of the queued commands (each taking effect at its
own step, a timeout where it falls; commands queued during the block are not possible,
so a controller answering every n epochs queues its command, then steps n), evaluates
the kinematics compiled at every inner-step point, and the sensor, PSD, energy and IMU
layers (the open-loop world's functions) once over the block's epochs.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from visnav_msgs_py.los import LosSet

from visnav_sim import measure_kernels, plant
from visnav_sim.dock_scenario import DockScenario, RangeWindow, load_dock_scenario
from visnav_sim.errors import SensorModelError, WorldError
from visnav_sim.imu import ImuSample, period_ns
from visnav_sim.psd import TrueDistortion
from visnav_sim.sensor import multiplex_offsets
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
    "warm_up",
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


class _KinRows(NamedTuple):
    """Sensor kinematics at the inner-step points of a block (rows), and the MRPs."""

    t: FloatArray            # (P,) s since the start
    p: FloatArray            # (P, 3) target frame
    v: FloatArray
    a: FloatArray
    A: FloatArray            # (P, 3, 3) target → sensor
    omega: FloatArray
    alpha: FloatArray
    a_i: FloatArray          # sensor point, inertial frame
    A_si: FloatArray         # inertial → sensor
    w_si: FloatArray         # inertial rate, sensor frame
    sigma: FloatArray        # (P, 3) MRP of A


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
        en = base.energy
        mp = np.zeros(measure_kernels.MEASURE_PAR)
        mp[measure_kernels.M_F] = sen.focal_length
        mp[measure_kernels.M_COS_FOV] = np.cos(sen.fov_half_angle)
        mp[measure_kernels.M_EMISSION] = en.emission_exponent
        mp[measure_kernels.M_INCIDENCE] = en.incidence_exponent
        mp[measure_kernels.M_SAT_RANGE] = en.saturation_range
        mp[measure_kernels.M_TARGET] = en.target_level
        mp[measure_kernels.M_MIN_POWER] = en.min_power
        mp[measure_kernels.M_AMBIENT] = en.ambient
        mp[measure_kernels.M_THRESHOLD] = en.detect_threshold
        if sen.noise.model != "constant":
            mp[measure_kernels.M_NOISE_QUAD] = 1.0
            mp[measure_kernels.M_C0:measure_kernels.M_C2 + 1] = sen.noise.coefficients
        else:
            mp[measure_kernels.M_SIGMA_IMAGE] = sen.noise.sigma_image
        self._psd = self._dist.arrays()
        mp[measure_kernels.M_FY] = self._psd.fy
        mp[measure_kernels.M_FS2] = self._psd.fs2
        mp[measure_kernels.M_SIGMA_CENTER] = self._psd.sigma_center
        mp[measure_kernels.M_EDGE] = self._psd.sigma_edge
        self._measure_par = mp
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
        self._frames = frozenset(
            (scenario.sensor_frame, scenario.body_frame, scenario.chaser_frame,
             scenario.target_frame))
        self._active_until: int | None = None              # step index of its timeout
        self._timeout_steps = round(ch.command_timeout * 1e9) // self.step_ns
        #: A command's receipt → effect, int ns: the world may be stepped this far past
        #: the receipt time of the next command without changing anything.
        self.actuator_delay_ns: int = round(ch.actuator_delay * 1e9)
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
        self._centroid = scenario.base.beacon_centroid
        self._windows: list[tuple[RangeWindow, bool, int | None]] = [
            (w, False, None) for w in (*scenario.dropouts, *scenario.faults)
        ]
        self._scheduled: tuple[list[tuple[int, FloatArray]], FloatArray, int | None] = (
            self._pending, self._cmd, None)
        # The IMU sample at t = 0 is due before the first epoch's return.
        kin0 = self._kin_rows(0, self._x[None], self._dx[None])
        self._imu_buf = self._imu_block(np.zeros(1, dtype=np.int64), kin0,
                                        np.zeros(1, dtype=np.int64))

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
        if cmd.frame_id not in self._frames:
            body_frames = {sc.sensor_frame, sc.body_frame, sc.chaser_frame}
            raise WorldError(
                f"command frame_id must be {sorted(body_frames)!r} or {sc.target_frame!r}, "
                f"got {cmd.frame_id!r}"
            )
        lin = np.asarray(cmd.linear, dtype=np.float64)
        ang = np.asarray(cmd.angular, dtype=np.float64)
        if lin.shape != (3,) or ang.shape != (3,) or not (
            np.isfinite(lin).all() and np.isfinite(ang).all()
        ):
            raise WorldError(
                f"command linear and angular must be finite (3,) vectors, got "
                f"{cmd.linear!r}, {cmd.angular!r}"
            )
        frame = 1.0 if cmd.frame_id == sc.target_frame else 0.0
        if frame == 0.0 and cmd.frame_id == sc.sensor_frame and sc.chaser.mounted:
            A_sb = sc.chaser.sensor_attitude
            lin, ang = A_sb.T @ lin, A_sb.T @ ang
        vec = np.empty(8)
        vec[0] = 1.0 if cmd.kind == "vel" else 0.0
        vec[1] = frame
        vec[2:5] = lin
        vec[5:8] = ang
        effect_ns = int(received_t_ns) + self.actuator_delay_ns - self.start_time_ns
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

        The same as ``step_block(1)[0]``.

        Raises:
            WorldError: the run is over (``done``).
        """
        return self.step_block(1)[0]

    def step_block(self, n: int) -> list[StepResult]:
        """Advance up to ``n`` epochs under the commands queued now, and return them.

        The same results, bit for bit, as ``n`` calls of :meth:`step` with no command
        in between: queued commands take effect at their own inner step inside the
        block, a timeout falls where it falls, and the block ends early at contact (its
        last result carries the contact) or at the scenario's duration. The plant runs
        compiled over the whole block and the sensor, PSD, energy and IMU layers are
        evaluated once over the block's epochs.

        Raises:
            WorldError: ``n`` is not a positive int, or the run is over (``done``).
        """
        if self.done:
            raise WorldError("the run is over (contact or time limit); step() no more")
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise WorldError(f"step_block needs a positive int of epochs, got {n!r}")
        n_ep = min(int(n), self.max_epochs - self.epoch)
        spe = self._steps_per_epoch
        n_steps = n_ep * spe
        n_beacons = self.scenario.base.beacon_ids.size
        j0, k0 = self._j, self.epoch
        # The draws of every epoch of the block, in the order step() makes them.
        n_los = self._rng_los.standard_normal((n_ep, n_beacons, 2))
        n_psd = self._rng_psd.standard_normal((n_ep, n_beacons, 2))
        noise = self._rng_act.standard_normal((n_steps, 6)) * self._noise_scale
        seg_start, seg_cmd, timeout_at = self._schedule(j0, j0 + n_steps)
        X, D, c, dist = plant.run_block(
            self._x, self._dx, j0, self.step_ns, n_steps, seg_start, seg_cmd, noise,
            self._par,
        )
        contact = c < n_steps
        last = c if contact else n_steps          # rows 0..last were integrated
        kin = self._kin_rows(j0, X[:last + 1], D[:last + 1])
        n_full = c // spe if contact else n_ep     # epochs whose cycle completed
        n_truth = n_full + 1 if contact else n_ep
        if contact:
            timeout_at = timeout_at[timeout_at <= c]
        self.timeouts += int(timeout_at.size)
        timed_out = np.zeros(n_ep, dtype=np.bool_)
        timed_out[timeout_at // spe] = True

        rows_truth = np.arange(n_truth) * spe
        self._update_windows(kin.p[rows_truth], kin.v[rows_truth], k0)
        first = (j0 // self._imu_steps + 1) * self._imu_steps - j0   # next sample's row
        rows_imu = np.arange(first, last + 1, self._imu_steps, dtype=np.int64)
        imu_all = self._imu_block(j0 + rows_imu, kin, rows_imu)
        owner = -(-rows_imu // spe)               # epoch whose result returns the sample
        rows_b = (rows_truth[:n_full, None] + np.arange(n_beacons) * self._slot_steps)
        los_sets = self._measure_block(
            kin.p[rows_b], kin.A[rows_b], n_los[:n_full], n_psd[:n_full], k0
        )
        # Samples returned by epoch e >= 1: imu_all[cut[e - 2]:cut[e - 1]] (from 0 for
        # e = 1); from cut[n_ep - 2] on, by the next block's first epoch.
        cut = np.searchsorted(owner, np.arange(1, n_ep + 1), side="right").tolist()
        out: list[StepResult] = []
        imu = self._imu_buf
        for e in range(n_truth):
            if e > 0:
                imu = imu_all[cut[e - 2] if e > 1 else 0:cut[e - 1]]
            truth = self._truth_row(kin, int(rows_truth[e]))
            t_k_ns = self.start_time_ns + (k0 + e) * self.period_ns
            if e < n_full:
                out.append(StepResult(los_sets[e], imu, truth, None, bool(timed_out[e]), t_k_ns))
        self._commit_schedule()
        if contact:
            s = int(np.searchsorted(seg_start, c, side="right")) - 1
            self._cmd = seg_cmd[s]
            self._j = j0 + c
            self._contact_at(
                (self._j * self.step_ns) / 1e9, X[c], float(dist[c]), float(dist[c + 1]),
                noise[c],
            )
            self.done = True
            self.epoch = k0 + n_full
            self._imu_buf = []
            out.append(StepResult(None, imu, truth, self.contact, bool(timed_out[n_full]),
                                  t_k_ns))
            return out
        self._x, self._dx = X[n_steps].copy(), D[n_steps].copy()
        self._j = j0 + n_steps
        self._imu_buf = imu_all[cut[n_ep - 2] if n_ep > 1 else 0:]
        self.epoch = k0 + n_ep
        if self.epoch >= self.max_epochs:
            self.done = True
        return out

    # ------------------------------------------------------------------ internals

    def _schedule(
        self, j0: int, j_end: int
    ) -> tuple[npt.NDArray[np.int64], FloatArray, npt.NDArray[np.int64]]:
        """The commands of inner steps ``[j0, j_end)``: segment starts (local), their
        commands, and the local steps where a command timed out.

        The state after ``j_end`` (active command, its timeout, what is still pending)
        is kept for :meth:`_commit_schedule`; events at ``j_end`` are left for the next
        block, as :meth:`step` leaves them for the next epoch.
        """
        pending = list(self._pending)
        cmd, until = self._cmd, self._active_until
        starts: list[int] = []
        cmds: list[FloatArray] = []
        timeouts: list[int] = []
        j = j0
        while True:
            while pending and pending[0][0] <= j:
                _, cmd = pending.pop(0)
                until = j + self._timeout_steps
            if until is not None and j >= until:
                cmd, until = self._zero, None
                timeouts.append(j - j0)
            starts.append(j - j0)
            cmds.append(cmd)
            nxt = j_end
            if pending:
                nxt = min(nxt, pending[0][0])
            if until is not None:
                nxt = min(nxt, until)
            if nxt >= j_end:
                break
            j = max(nxt, j + 1)
        self._scheduled = (pending, cmd, until)
        return (np.array(starts, dtype=np.int64), np.array(cmds),
                np.array(timeouts, dtype=np.int64))

    def _commit_schedule(self) -> None:
        self._pending, self._cmd, self._active_until = self._scheduled

    def _kin_rows(self, j0: int, X: FloatArray, D: FloatArray) -> _KinRows:
        """Sensor kinematics at the inner-step points ``j0 + i`` of the rows of X, D."""
        ch = self.scenario.chaser
        t = (np.arange(j0, j0 + X.shape[0], dtype=np.int64) * self.step_ns) / 1e9
        return _KinRows(t, *plant.kinematics_batch(
            t, X, D, self._par, ch.sensor_position, ch.sensor_attitude
        ))

    def _truth_row(self, kin: _KinRows, r: int) -> TruthState:
        s = slice(r, r + 1)
        return TruthState(
            kin.t[s], kin.p[s], kin.v[s], kin.a[s], kin.sigma[s], kin.omega[s],
            kin.alpha[s], kin.A[s],
        )

    def _imu_block(
        self, j: npt.NDArray[np.int64], kin: _KinRows, rows: npt.NDArray[np.int64]
    ) -> list[ImuSample]:
        """IMU samples at the inner steps ``j`` (kinematics rows ``rows``), in order.

        Each sample draws its white noise then its bias-walk step from each stream
        (accelerometer, gyro), so a block draws what the samples drawn one by one do.
        """
        if j.size == 0:
            return []
        base = self.scenario.base
        imu = base.imu
        idx = j // self._imu_steps                 # IMU sample numbers
        t = kin.t[rows]
        h = np.where(idx == 0, 0.0, self.imu_period_ns / 1e9)
        d_a = self._rng_acc.standard_normal((j.size, 2, 3))
        d_g = self._rng_gyro.standard_normal((j.size, 2, 3))
        walk_a, walk_g = measure_kernels.imu_walks(
            h, d_a, d_g, self._walk_a, self._walk_g, imu.accel.bias_walk_sigma,
            imu.gyro.bias_walk_sigma,
        )
        self._walk_a, self._walk_g = walk_a[-1].copy(), walk_g[-1].copy()
        A_si = kin.A_si[rows]
        specific = np.einsum("mij,mj->mi", A_si, kin.a_i[rows] - base.gravity)
        f, w = measure_kernels.imu_measure(
            specific, kin.w_si[rows], imu.accel.bias_shape(t), imu.gyro.bias_shape(t),
            walk_a, walk_g, d_a, d_g, imu.accel.white_sigma, imu.gyro.white_sigma,
        )
        stamps = (self.start_time_ns + idx * self.imu_period_ns).tolist()
        return [ImuSample(int(stamps[i]), f[i], w[i]) for i in range(j.size)]

    def _update_windows(self, p: FloatArray, v: FloatArray, k0: int) -> None:
        """Open the range windows on epochs ``k0, k0+1, ...`` of truth ``p, v`` (E, 3)."""
        if all(opened is not None for _, _, opened in self._windows):
            return
        d = p - self._centroid
        rng = np.sqrt(np.einsum("ij,ij->i", d, d))
        dv = np.einsum("ij,ij->i", d, v)
        safe = np.where(rng > 0.0, rng, 1.0)
        closing = np.where(rng > 0.0, np.maximum(0.0, -dv / safe), 0.0)
        for i, (w, armed, opened) in enumerate(self._windows):
            if opened is not None:
                continue
            lead = 0.5 * w.duration * closing if w.centred else np.zeros_like(closing)
            above = rng > w.range + lead
            if armed and above.all():
                continue                                    # still above, armed
            seen = np.logical_or.accumulate(above)          # above at or before e
            armed_before = np.concatenate([[armed], armed | seen[:-1]])
            opens = np.flatnonzero(~above & armed_before)
            if opens.size:
                self._windows[i] = (w, True, k0 + int(opens[0]))
            else:
                self._windows[i] = (w, armed or bool(seen[-1]), None)

    def _allowed(self, k: npt.NDArray[np.int64]) -> npt.NDArray[np.bool_]:
        """(E, N) beacons allowed by the open windows at epochs ``k`` (E,)."""
        base = self.scenario.base
        allowed = np.ones((k.size, base.beacon_ids.size), dtype=np.bool_)
        rate = base.sensor.epoch_rate
        for w, _, opened in self._windows:
            if opened is None:
                continue
            inside = (k >= opened) & (k < opened + round(w.duration * rate))
            if np.any(inside):
                allowed[inside] &= np.isin(
                    base.beacon_ids, np.asarray(w.visible_ids, dtype=np.uint32)
                )
        return allowed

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

    def _measure_block(
        self, p_s: FloatArray, A_s: FloatArray, n_los: FloatArray, n_psd: FloatArray,
        k0: int,
    ) -> list[LosSet]:
        """The LOS sets of epochs ``k0, k0+1, ...``: beacon poses p_s (E, N, 3), A_s
        (E, N, 3, 3), normals (E, N, 2); the open-loop world's layers over all of them
        (:mod:`visnav_sim.measure_kernels`: the same operations, compiled)."""
        n_ep = p_s.shape[0]
        if n_ep == 0:
            return []
        base = self.scenario.base
        r, d, rng = measure_kernels.beacon_geometry(p_s, base.beacon_positions)
        if float(rng.min()) < 1e-9:
            raise SensorModelError(
                f"a beacon coincides with the sensor (range {float(rng.min())!r} m)"
            )
        b = np.einsum("...ij,...j->...i", A_s, r)
        Ad = np.einsum("...ij,...j->...i", A_s, d)
        (count, m_idx, vectors, sigma, lev, yz_m, rad, vsig,
         npsd) = measure_kernels.select_measured(
            b, Ad, rng, self._allowed(np.arange(k0, k0 + n_ep, dtype=np.int64)), d,
            base.beacon_axes, n_los, n_psd, self._measure_par,
        )
        m = self._psd
        u, x = measure_kernels.psd_distort(
            yz_m, rad, np.arctan2(rad, m.f), m.f, m.kappa, m.fy, m.fs2, m.k1, m.k2,
            m.rip_centre, m.rip_w2x2,
        )
        v_y, v_z = measure_kernels.finish_voltages(
            u @ m.mix_t, np.exp(x), np.sin(u @ m.rip_k_t + m.rip_phase), m.rip_amp,
            m.rip_at_zero, m.rip_on_y, m.rip_on_z, m.offset, vsig, npsd,
        )
        ids = base.beacon_ids[m_idx]
        t_off = self._t_offset[m_idx]
        bounds = [0, *np.cumsum(count).tolist()]
        out = []
        frame = base.sensor_frame
        stamp = self.start_time_ns + k0 * self.period_ns
        for e in range(n_ep):
            s = slice(bounds[e], bounds[e + 1])
            out.append(LosSet(
                stamp=stamp + e * self.period_ns,
                beacon_ids=ids[s],
                vectors=vectors[s],
                sigma=sigma[s],
                v_y=v_y[s],
                v_z=v_z[s],
                intensity=lev[s],
                t_offset=t_off[s],
                frame_id=frame,
            ))
        return out


def warm_up(scenario: DockScenario | None = None) -> None:
    """Compile, or load from the on-disk cache, the world's numba kernels (the plant's
    and :mod:`visnav_sim.measure_kernels`), so that a run does not compile at its first
    step: one epoch of ``scenario`` (default: ``dock``)."""
    ClosedLoopWorld(scenario if scenario is not None else load_dock_scenario("dock"), 0).step()
