"""Closed-loop (docking) scenarios as data: YAML → frozen settings (SPEC §8).

A docking scenario takes the beacons, sensor, PSD, energy and IMU models of an
open-loop scenario (``base``; its trajectory, attitude and dropouts are not used) and
adds what a commanded chaser needs: the rigid body and its actuators, the sensor's
mounting on it and the docking probe, the target's port and spin, the capture envelope,
the initial state, range-triggered dropouts and faults, and the run's time limits.

Public API::

    load_dock_scenario(name_or_path) -> DockScenario   # "dock" or a YAML path
    dock_scenario_from_dict(data, name) -> DockScenario
    SHIPPED_DOCK_SCENARIOS                             # ("dock",)

YAML layout (lengths m, times s, angles deg where the key says ``_deg``)::

    name: dock
    base: approach                  # open-loop scenario (name or path) for the sensor models
    duration: 180.0                 # longest run, s (ends without contact)
    start_time_ns: 0                # ROS time of the first epoch, int ns
    inner_step: 0.001               # integration step, s (divides the epoch, IMU, slot)
    chaser:
      mass: 100.0                   # kg
      inertia: [20.0, 20.0, 20.0]   # kg m², principal, body axes
      accel_limit: [0.2, 0.2, 0.2]  # |a| per body axis, m/s²
      angular_accel_limit_deg: [10, 10, 10]   # per body axis, deg/s²
      actuator_delay: 0.05          # s from receipt to effect
      force_noise: [0.01, 0.01, 0.01]         # N, 1-sigma per inner step
      torque_noise: [0.001, 0.001, 0.001]     # N m, 1-sigma per inner step
      velocity_time_constant: 1.0   # s, the cmd_vel inner loop
      command_timeout: 0.5          # s after a command's effect starts, then zero
      sensor_offset:                # optional: the sensor's pose in visnav_chaser
        position: [0, 0, 0]
        yaw_pitch_roll_deg: [0, 0, 0]
      probe: {position: [2.0, 0, 0], axis: [1, 0, 0]}   # body frame
    target:
      spin_rate_deg: [0, 0, 0]      # deg/s, target frame (constant)
      spin_center: centroid         # or [x, y, z], target frame
      port: {position: [2.0, 0, 0], axis: [-1, 0, 0]}   # axis: outward, approach side
    envelope: {lateral_miss: 0.05, closing_speed: 0.05, misalignment_deg: 3.0}
    initial:
      position: [-50, 30, 30]       # sensor, target frame
      velocity: [0, 0, 0]           # m/s, target frame
      attitude: {type: look_at, point: centroid, up: [0, 0, 1]}
                | {yaw_pitch_roll_deg: [...]}        # 3-2-1 Euler of A (target → sensor)
      rate_deg: [0, 0, 0]           # sensor rate w.r.t. the target, sensor frame
    dropouts:                       # centred on the range crossing (speed at the trigger)
      - {range: 37.0, duration: 1.0, visible: [1, 3]}
    faults:                         # start at the range crossing
      - {kind: blackout, range: 4.0, duration: 3.0}

The default port is the centre of the beacon pattern's front face (the plane of
beacons 1–4, x = 2 m) with its axis toward the approach side (−x); the default probe
sticks 2 m out along the sensor's boresight, so the probe touches the port when the
sensor is at the open-loop approach's end point (0, 0, 0), 2.5 m from the beacon
centroid, with every beacon inside the field of view (the outer four at 35°).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from visnav_sim.errors import ScenarioError
from visnav_sim.scenario import (
    SHIPPED_SCENARIOS,
    Scenario,
    _Section,
    _unit,
    _vector,
    load_scenario,
    read_scenario_yaml,
    scenario_from_dict,
)
from visnav_sim.trajectory import euler321

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "SHIPPED_DOCK_SCENARIOS",
    "CaptureEnvelope",
    "ChaserSettings",
    "DockScenario",
    "InitialState",
    "RangeWindow",
    "TargetSettings",
    "dock_scenario_from_dict",
    "load_dock_scenario",
]

SHIPPED_DOCK_SCENARIOS: tuple[str, ...] = ("dock",)

#: Largest start time, int ns (builtin_interfaces/Time holds int32 seconds).
MAX_START_TIME_NS = (2**31 - 1) * 10**9


@dataclass(frozen=True, eq=False)
class ChaserSettings:
    """The commanded rigid body (SI units, body frame).

    Attributes:
        mass: kg.
        inertia: (3,) principal moments, kg m².
        accel_limit: (3,) per-axis limit of the commanded linear acceleration, m/s².
        angular_accel_limit: (3,) per-axis limit of the commanded angular accel, rad/s².
        actuator_delay: s from a command's receipt to its effect.
        force_noise: (3,) actuator force noise, N, 1-sigma per inner step (held over it).
        torque_noise: (3,) actuator torque noise, N m, 1-sigma per inner step.
        velocity_time_constant: τ of the ``cmd_vel`` inner loop ``a = (v_ref − v) / τ``, s.
        command_timeout: s from a command's effect to zero command without a new one.
        sensor_position: (3,) sensor origin in the body frame, m.
        sensor_attitude: (3, 3) A_SB, body → sensor.
        mounted: a mounting offset is configured (body frame ``visnav_chaser``).
        probe_position: (3,) probe tip in the body frame, m.
        probe_axis: (3,) unit probe axis in the body frame (toward the port).
    """

    mass: float
    inertia: FloatArray
    accel_limit: FloatArray
    angular_accel_limit: FloatArray
    actuator_delay: float
    force_noise: FloatArray
    torque_noise: FloatArray
    velocity_time_constant: float
    command_timeout: float
    sensor_position: FloatArray
    sensor_attitude: FloatArray
    mounted: bool
    probe_position: FloatArray
    probe_axis: FloatArray


@dataclass(frozen=True, eq=False)
class TargetSettings:
    """Target spin (constant rate about a fixed point) and docking port, target frame.

    Attributes:
        spin_rate: (3,) rad/s (the target frame turns at this rate w.r.t. inertial).
        spin_center: (3,) m, the fixed point of the spin.
        port_position: (3,) m.
        port_axis: (3,) unit outward normal of the port plane (toward the approach side).
    """

    spin_rate: FloatArray
    spin_center: FloatArray
    port_position: FloatArray
    port_axis: FloatArray


@dataclass(frozen=True, eq=False)
class CaptureEnvelope:
    """Largest lateral miss (m), closing speed (m/s) and misalignment (deg) that capture."""

    lateral_miss: float
    closing_speed: float
    misalignment_deg: float


@dataclass(frozen=True, eq=False)
class InitialState:
    """The sensor's state at the start: target-frame position (m), velocity (m/s),
    attitude A (target → sensor) and rate w.r.t. the target (sensor frame, rad/s)."""

    position: FloatArray
    velocity: FloatArray
    attitude: FloatArray
    rate: FloatArray


@dataclass(frozen=True, eq=False)
class RangeWindow:
    """A window triggered by the range to the beacon centroid.

    ``centred``: the window is centred on the crossing of ``range`` (it opens when the
    range is within half a window of travel at the current closing speed); otherwise it
    opens at the crossing. A window opens once, and only on a crossing from above (a run
    that starts inside the range never opens it). Only ``visible_ids`` may be measured
    while it is open.
    """

    range: float
    duration: float
    visible_ids: tuple[int, ...]
    centred: bool


@dataclass(frozen=True, eq=False)
class DockScenario:
    """A closed-loop docking scenario (see the module docstring for the YAML layout).

    Attributes:
        name: scenario name.
        base: the open-loop scenario giving beacons, sensor, IMU, PSD, energy, gravity
            and frame names.
        duration: longest run, s.
        start_time_ns: ROS time of the first epoch, int ns.
        inner_step_ns: integration step, ns.
        chaser, target, envelope, initial: see their classes.
        dropouts: range-triggered windows, centred on the crossing (SPEC §7).
        faults: range-triggered windows opening at the crossing (blackouts).
        body_frame: the frame the chaser's state is published in: ``chaser_frame``
            when a mounting offset is configured, else the sensor frame (SPEC §8).
        chaser_frame: the chaser body's frame id (``visnav_chaser``); commands in it
            are body-frame commands with or without a mounting offset.
    """

    name: str
    base: Scenario
    duration: float
    start_time_ns: int
    inner_step_ns: int
    chaser: ChaserSettings
    target: TargetSettings
    envelope: CaptureEnvelope
    initial: InitialState
    dropouts: tuple[RangeWindow, ...]
    faults: tuple[RangeWindow, ...]
    body_frame: str
    chaser_frame: str

    @property
    def sensor_frame(self) -> str:
        """Sensor frame id."""
        return self.base.sensor_frame

    @property
    def target_frame(self) -> str:
        """Target frame id."""
        return self.base.target_frame


def _positive_vector(sec: _Section, key: str, default: Any = ..., scale: float = 1.0) -> FloatArray:
    v = sec.vector(key, 3, default) * scale
    if np.any(v <= 0.0):
        raise ScenarioError(f"{sec.where}.{key}: must be > 0 per axis, got {v.tolist()!r}")
    return v


def _nonneg_vector(sec: _Section, key: str, default: Any = ...) -> FloatArray:
    v = sec.vector(key, 3, default)
    if np.any(v < 0.0):
        raise ScenarioError(f"{sec.where}.{key}: must be >= 0 per axis, got {v.tolist()!r}")
    return v


def _parse_chaser(sec: _Section) -> ChaserSettings:
    mass = sec.number("mass", 100.0, positive=True)
    inertia = _positive_vector(sec, "inertia", [20.0, 20.0, 20.0])
    accel_limit = _positive_vector(sec, "accel_limit", [0.2, 0.2, 0.2])
    ang_limit = _positive_vector(
        sec, "angular_accel_limit_deg", [10.0, 10.0, 10.0], math.pi / 180.0
    )
    delay = sec.number("actuator_delay", 0.05)
    if delay < 0.0:
        raise ScenarioError(f"{sec.where}.actuator_delay: must be >= 0 s, got {delay!r}")
    force_noise = _nonneg_vector(sec, "force_noise", [0.01, 0.01, 0.01])
    torque_noise = _nonneg_vector(sec, "torque_noise", [0.001, 0.001, 0.001])
    tau = sec.number("velocity_time_constant", 1.0, positive=True)
    timeout = sec.number("command_timeout", 0.5, positive=True)
    off = sec.take("sensor_offset", None)
    mounted = off is not None
    s_pos = np.zeros(3)
    s_att = np.eye(3)
    if off is not None:
        osec = _Section(off, f"{sec.where}.sensor_offset")
        s_pos = osec.vector("position", 3, [0.0, 0.0, 0.0])
        ypr = np.radians(osec.vector("yaw_pitch_roll_deg", 3, [0.0, 0.0, 0.0]))
        s_att = euler321(ypr[0], ypr[1], ypr[2])
        osec.done()
    psec = sec.section("probe", {})
    probe = psec.vector("position", 3, [2.0, 0.0, 0.0])
    probe_axis = _unit(psec.vector("axis", 3, [1.0, 0.0, 0.0]), f"{psec.where}.axis")
    psec.done()
    sec.done()
    return ChaserSettings(
        mass, inertia, accel_limit, ang_limit, delay, force_noise, torque_noise, tau, timeout,
        s_pos, s_att, mounted, probe, probe_axis,
    )


def _point(value: Any, centroid: FloatArray, where: str) -> FloatArray:
    if value == "centroid":
        return centroid.copy()
    return _vector(value, 3, where)


def _parse_target(sec: _Section, centroid: FloatArray) -> TargetSettings:
    spin = np.radians(sec.vector("spin_rate_deg", 3, [0.0, 0.0, 0.0]))
    center = _point(sec.take("spin_center", "centroid"), centroid, f"{sec.where}.spin_center")
    psec = sec.section("port", {})
    port = psec.vector("position", 3, [2.0, 0.0, 0.0])
    axis = _unit(psec.vector("axis", 3, [-1.0, 0.0, 0.0]), f"{psec.where}.axis")
    psec.done()
    sec.done()
    return TargetSettings(spin, center, port, axis)


def _parse_envelope(sec: _Section) -> CaptureEnvelope:
    env = CaptureEnvelope(
        sec.number("lateral_miss", 0.05, positive=True),
        sec.number("closing_speed", 0.05, positive=True),
        sec.number("misalignment_deg", 3.0, positive=True),
    )
    sec.done()
    return env


def look_at_attitude(p: FloatArray, point: FloatArray, up: FloatArray) -> FloatArray:
    """SPEC §7's look-at attitude (rows x = boresight to ``point``, y = up × x, z = x × y).

    Raises:
        ScenarioError: the boresight is degenerate or parallel to ``up``.
    """
    x = point - p
    nx = float(np.linalg.norm(x))
    y = np.cross(up, x)
    ny = float(np.linalg.norm(y))
    if nx < 1e-9 or ny < 1e-9 * nx:
        raise ScenarioError(f"look-at from {p.tolist()!r} to {point.tolist()!r} is degenerate")
    x = x / nx
    y = y / ny
    return np.stack([x, y, np.cross(x, y)])


def _parse_initial(sec: _Section, centroid: FloatArray) -> InitialState:
    p = sec.vector("position", 3, [-50.0, 30.0, 30.0])
    v = sec.vector("velocity", 3, [0.0, 0.0, 0.0])
    asec = sec.section("attitude", {"type": "look_at"})
    if "yaw_pitch_roll_deg" in asec.data:
        ypr = np.radians(asec.vector("yaw_pitch_roll_deg", 3))
        A = euler321(ypr[0], ypr[1], ypr[2])
    else:
        kind = asec.take("type", "look_at")
        if kind != "look_at":
            raise ScenarioError(
                f"{asec.where}.type: expected look_at (or give yaw_pitch_roll_deg), got {kind!r}"
            )
        point = _point(asec.take("point", "centroid"), centroid, f"{asec.where}.point")
        up = _unit(asec.vector("up", 3, [0.0, 0.0, 1.0]), f"{asec.where}.up")
        A = look_at_attitude(p, point, up)
    asec.done()
    w = np.radians(sec.vector("rate_deg", 3, [0.0, 0.0, 0.0]))
    sec.done()
    return InitialState(p, v, A, w)


def _parse_window(item: Any, where: str, ids: set[int], centred: bool) -> RangeWindow:
    sec = _Section(item, where)
    if not centred:
        kind = sec.take("kind")
        if kind != "blackout":
            raise ScenarioError(f"{where}.kind: expected 'blackout', got {kind!r}")
        visible: list[int] = []
    else:
        visible = sec.take("visible")
        if not isinstance(visible, list) or not all(
            isinstance(v, int) and not isinstance(v, bool) for v in visible
        ):
            raise ScenarioError(f"{where}.visible: expected a list of ids, got {visible!r}")
        unknown = sorted(set(visible) - ids)
        if unknown:
            raise ScenarioError(f"{where}.visible: unknown beacon id(s) {unknown!r}")
    rng = sec.number("range", positive=True)
    duration = sec.number("duration", positive=True)
    sec.done()
    return RangeWindow(rng, duration, tuple(int(v) for v in visible), centred)


def _windows(value: Any, key: str, ids: set[int], centred: bool) -> tuple[RangeWindow, ...]:
    if not isinstance(value, list):
        raise ScenarioError(f"{key}: expected a list, got {value!r}")
    return tuple(_parse_window(v, f"{key}[{k}]", ids, centred) for k, v in enumerate(value))


def _step_ns(step: float, where: str) -> int:
    ns = round(step * 1e9)
    if ns < 1 or abs(ns - step * 1e9) > 1e-3:
        raise ScenarioError(f"{where}: must be a whole number of ns > 0, got {step!r}")
    return int(ns)


def _check_divides(inner: int, period: int, what: str) -> None:
    if period % inner:
        raise ScenarioError(
            f"inner_step: {inner} ns does not divide the {what} of {period} ns"
        )


def dock_scenario_from_dict(data: Any, name: str = "dock") -> DockScenario:
    """Validate parsed YAML ``data`` and build a :class:`DockScenario`.

    Raises:
        ScenarioError: a key is missing, unknown, or holds an invalid value.
    """
    top = _Section(data, "dock scenario")
    sname = str(top.take("name", name))
    base_raw = top.take("base", "approach")
    if isinstance(base_raw, dict):
        base = scenario_from_dict(base_raw, sname)
    elif isinstance(base_raw, str) and base_raw:
        base = load_scenario(base_raw)
    else:
        raise ScenarioError(
            f"dock scenario.base: expected one of {list(SHIPPED_SCENARIOS)!r}, a path or a "
            f"mapping, got {base_raw!r}"
        )
    duration = top.number("duration", 180.0, positive=True)
    start = top.take("start_time_ns", 0)
    if isinstance(start, bool) or not isinstance(start, int) or not (
        0 <= start <= MAX_START_TIME_NS
    ):
        raise ScenarioError(
            f"dock scenario.start_time_ns: expected an int in [0, {MAX_START_TIME_NS}], "
            f"got {start!r}"
        )
    inner = _step_ns(top.number("inner_step", 0.001, positive=True), "dock scenario.inner_step")
    epoch_ns = round(1e9 / base.sensor.epoch_rate)
    imu_ns = round(1e9 / base.imu.rate)
    slot_ns = round(base.sensor.multiplex_slot * 1e9)
    for period, what in ((epoch_ns, "epoch period"), (imu_ns, "IMU period"),
                         (slot_ns, "multiplex slot")):
        _check_divides(inner, period, what)
    centroid = base.beacon_centroid
    chaser = _parse_chaser(top.section("chaser", {}))
    target = _parse_target(top.section("target", {}), centroid)
    envelope = _parse_envelope(top.section("envelope", {}))
    initial = _parse_initial(top.section("initial", {}), centroid)
    ids = {int(i) for i in base.beacon_ids}
    dropouts = _windows(top.take("dropouts", []), "dropouts", ids, True)
    faults = _windows(top.take("faults", []), "faults", ids, False)
    body = top.take("body_frame", "visnav_chaser")
    if not isinstance(body, str) or not body:
        raise ScenarioError(f"dock scenario.body_frame: expected a frame id, got {body!r}")
    top.done()
    return DockScenario(
        name=sname,
        base=base,
        duration=duration,
        start_time_ns=int(start),
        inner_step_ns=inner,
        chaser=chaser,
        target=target,
        envelope=envelope,
        initial=initial,
        dropouts=dropouts,
        faults=faults,
        body_frame=body if chaser.mounted else base.sensor_frame,
        chaser_frame=body,
    )


def load_dock_scenario(name_or_path: str | Path) -> DockScenario:
    """Load a shipped docking scenario by name or a docking YAML file by path.

    Raises:
        ScenarioError: unknown name, unreadable file, bad YAML or invalid content.
    """
    data, name = read_scenario_yaml(name_or_path, SHIPPED_DOCK_SCENARIOS, "dock scenario")
    return dock_scenario_from_dict(data, name)

