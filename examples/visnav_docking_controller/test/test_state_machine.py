"""The docking state machine on a rigid-body plant with perfect navigation.

The plant here is the simplest honest one (a free rigid body that obeys the commanded
body-frame accelerations exactly); the closed loop with the simulator and the estimator
is tested by ``test_docking.py`` through the pytest plugin.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from visnav_docking_controller.state_machine import (
    Command,
    DockError,
    DockingConfig,
    DockingController,
    DockState,
    NavHealth,
    NavState,
    quat_to_matrix,
)

DT_NS = 10_000_000  # 100 Hz
PORT = np.array([1.5, 0.0, 0.0])
AXIS = np.array([-1.0, 0.0, 0.0])


def _quat(R: np.ndarray) -> np.ndarray:
    """x, y, z, w of a rotation matrix (Shepperd)."""
    w = math.sqrt(max(0.0, 1.0 + np.trace(R))) / 2.0
    if w > 1e-6:
        return np.array([(R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w),
                         (R[1, 0] - R[0, 1]) / (4 * w), w])
    i = int(np.argmax(np.diag(R)))
    j, k = (i + 1) % 3, (i + 2) % 3
    q = np.zeros(4)
    q[i] = math.sqrt(max(0.0, 1.0 + R[i, i] - R[j, j] - R[k, k])) / 2.0
    q[j] = (R[j, i] + R[i, j]) / (4 * q[i])
    q[k] = (R[k, i] + R[i, k]) / (4 * q[i])
    q[3] = (R[k, j] - R[j, k]) / (4 * q[i])
    return q


def _expm(w: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(w))
    if angle < 1e-12:
        return np.eye(3)
    k = w / angle
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def _look_at(p: np.ndarray, point: np.ndarray) -> np.ndarray:
    x = (point - p) / np.linalg.norm(point - p)
    y = np.cross([0.0, 0.0, 1.0], x)
    y /= np.linalg.norm(y)
    return np.column_stack((x, y, np.cross(x, y)))


class Plant:
    """A free rigid body: body-frame accelerations, exact integration at 100 Hz."""

    def __init__(self, p0: tuple[float, float, float] = (-50.0, 30.0, 30.0)) -> None:
        self.p = np.array(p0, dtype=float)
        self.v = np.zeros(3)
        self.R = _look_at(self.p, PORT)
        self.w = np.zeros(3)
        self.t_ns = 0

    def step(self, cmd: Command | None) -> None:
        dt = DT_NS * 1e-9
        a = np.zeros(3) if cmd is None else self.R @ cmd.linear
        alpha = np.zeros(3) if cmd is None else cmd.angular
        self.p = self.p + self.v * dt + 0.5 * a * dt * dt
        self.v = self.v + a * dt
        self.R = self.R @ _expm(self.w * dt + 0.5 * alpha * dt * dt)
        self.w = self.w + alpha * dt
        self.t_ns += DT_NS

    def nav(self, sigma_p: float = 1e-3, sigma_v: float = 1e-3) -> NavState:
        P = np.diag([sigma_p**2] * 3 + [1e-8] * 3)
        Q = np.diag([sigma_v**2] * 3 + [1e-8] * 3)
        return NavState(self.t_ns, self.p.copy(), _quat(self.R), self.R.T @ self.v,
                        self.w.copy(), P, Q)

    def axial(self) -> float:
        return float(AXIS @ (self.p - PORT))


OK = NavHealth(0, 0, "ok")
COASTING = NavHealth(0, 1, "coasting", "coasting: no beacons: propagating")


def _config(**kw: object) -> DockingConfig:
    base = {"port_position": tuple(PORT), "port_axis": tuple(AXIS)}
    base.update(kw)
    return DockingConfig(**base)  # type: ignore[arg-type]


def _run(ctrl: DockingController, plant: Plant, seconds: float, health=lambda t: OK,
         nav=None, until_contact: bool = True) -> dict[str, float] | None:
    """Run the loop; at the port plane report the contact and return its conditions."""
    for _ in range(int(seconds * 100)):
        ctrl.on_odometry(plant.nav() if nav is None else nav(plant))
        ctrl.on_health(health(plant.t_ns * 1e-9)._replace(stamp_ns=plant.t_ns))
        cmd = ctrl.update(plant.t_ns)
        plant.step(cmd)
        if until_contact and plant.axial() <= 0.0:
            lateral = plant.p - PORT - (AXIS @ (plant.p - PORT)) * AXIS
            mis = math.degrees(math.acos(np.clip(-(AXIS @ plant.R[:, 0]), -1, 1)))
            ctrl.on_contact(True, plant.t_ns)
            ctrl.update(plant.t_ns)
            return {"t": plant.t_ns * 1e-9, "speed": float(-(AXIS @ plant.v)),
                    "lateral": float(np.linalg.norm(lateral)), "misalignment": mis}
        if ctrl.state in (DockState.ABORTED, DockState.DOCKED):
            return None
    return None


def test_quat_to_matrix_matches_a_known_rotation() -> None:
    # 90 deg about z: x -> y
    q = np.array([0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)])
    np.testing.assert_allclose(quat_to_matrix(q) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)
    with pytest.raises(ValueError, match="no rotation"):
        quat_to_matrix(np.zeros(4))


def test_docks_within_the_envelope_with_perfect_navigation() -> None:
    ctrl = DockingController(_config())
    plant = Plant()
    assert ctrl.start() == (True, "docking started")
    contact = _run(ctrl, plant, 150.0)
    assert contact is not None, ctrl.transitions
    assert contact["t"] < 120.0
    assert 0.0 < contact["speed"] <= 0.03
    assert contact["lateral"] <= 0.01
    assert contact["misalignment"] <= 0.5
    states = [tr.target for tr in ctrl.transitions]
    assert states == [DockState.APPROACH, DockState.ALIGN, DockState.FINAL_APPROACH,
                      DockState.CONTACT, DockState.DOCKED]
    assert ctrl.error is DockError.NONE and ctrl.retries == 0
    level, message, values = ctrl.status()
    assert level == 0 and message.startswith("DOCKED") and values["state"] == "DOCKED"


def test_a_second_start_is_refused_while_docking() -> None:
    ctrl = DockingController(_config())
    plant = Plant()
    ctrl.start()
    _run(ctrl, plant, 1.0)
    accepted, message = ctrl.start()
    assert not accepted and "APPROACH" in message


def test_lock_lost_in_the_final_approach_retreats_and_docks_on_the_retry() -> None:
    ctrl = DockingController(_config())
    plant = Plant()
    ctrl.start()
    blackout: list[float] = []

    def health(t: float) -> NavHealth:
        if not blackout and plant.axial() < 4.0 and ctrl.state is DockState.FINAL_APPROACH:
            blackout.append(t)
        if blackout and t < blackout[0] + 3.0:
            return COASTING
        return OK

    contact = _run(ctrl, plant, 200.0, health=health)
    assert contact is not None, ctrl.transitions
    assert contact["speed"] <= 0.03 and contact["lateral"] <= 0.01
    states = [tr.target for tr in ctrl.transitions]
    i = states.index(DockState.HOLD)
    assert states[i - 1] is DockState.FINAL_APPROACH
    assert states[i + 1] is DockState.RETREAT
    assert "lock lost" in ctrl.transitions[i + 1].reason
    hold_t = ctrl.transitions[i].t_ns * 1e-9
    assert ctrl.transitions[i + 1].t_ns * 1e-9 - hold_t == pytest.approx(1.0, abs=0.02)
    assert states[i + 2:] == [DockState.ALIGN, DockState.FINAL_APPROACH, DockState.CONTACT,
                              DockState.DOCKED]
    assert ctrl.retries == 1


def test_retries_spent_abort_with_failed_to_control() -> None:
    ctrl = DockingController(_config(max_retries=1))
    plant = Plant()
    ctrl.start()
    outages: list[float] = []

    def health(t: float) -> NavHealth:
        if ctrl.state is DockState.FINAL_APPROACH and plant.axial() < 4.0 and (
            not outages or t > outages[-1] + 3.0
        ):
            outages.append(t)
        return COASTING if outages and t < outages[-1] + 3.0 else OK

    assert _run(ctrl, plant, 300.0, health=health) is None
    assert ctrl.state is DockState.ABORTED
    assert ctrl.error is DockError.FAILED_TO_CONTROL
    assert "retries spent" in ctrl.error_message
    assert ctrl.retries == 2
    assert ctrl.status()[0] == 2


def test_a_wide_lateral_sigma_holds_outside_the_corridor() -> None:
    ctrl = DockingController(_config())
    plant = Plant()
    ctrl.start()
    wide = [False]

    def nav(pl: Plant) -> NavState:
        if ctrl.state is DockState.FINAL_APPROACH and pl.axial() < 3.0:
            wide[0] = True
        return pl.nav(sigma_p=0.5 if wide[0] else 1e-3)

    _run(ctrl, plant, 120.0, nav=nav)
    assert ctrl.state is DockState.ABORTED
    holds = [tr for tr in ctrl.transitions if tr.target is DockState.HOLD]
    assert holds and "outside the corridor" in holds[-1].reason
    assert ctrl.error is DockError.FAILED_TO_CONTROL  # held longer than hold_timeout
    assert "held more than" in ctrl.error_message


def test_an_unknown_velocity_holds_with_a_zero_command_then_resumes() -> None:
    ctrl = DockingController(_config())
    plant = Plant()
    ctrl.start()
    cmds: list[Command | None] = []
    for k in range(300):
        sigma_v = 30.0 if 100 <= k < 150 else 1e-3
        ctrl.on_odometry(plant.nav(sigma_v=sigma_v))
        ctrl.on_health(OK._replace(stamp_ns=plant.t_ns))
        cmd = ctrl.update(plant.t_ns)
        cmds.append(cmd)
        plant.step(cmd)
    states = [tr.target for tr in ctrl.transitions]
    assert states[:3] == [DockState.APPROACH, DockState.HOLD, DockState.APPROACH]
    assert "velocity sigma" in ctrl.transitions[1].reason
    assert ctrl.transitions[1].t_ns == 100 * DT_NS
    # 0.5 s of trust (resume_dwell) after the velocity converged at epoch 150
    assert ctrl.transitions[2].t_ns == 200 * DT_NS
    held = [c for c in cmds[100:150]]
    assert all(c is not None and not c.linear.any() and not c.angular.any() for c in held)


def test_stale_odometry_holds() -> None:
    ctrl = DockingController(_config(odom_timeout=0.2))
    plant = Plant()
    ctrl.start()
    ctrl.on_odometry(plant.nav())
    ctrl.on_health(OK)
    assert ctrl.update(0) is not None and ctrl.state is DockState.APPROACH
    cmd = ctrl.update(300_000_000)
    assert ctrl.state is DockState.HOLD and "no fresh odometry" in ctrl.transitions[-1].reason
    assert cmd is not None and not cmd.angular.any()


def test_a_hold_without_odometry_brakes_by_dead_reckoning() -> None:
    ctrl = DockingController(_config())
    plant = Plant()
    ctrl.start()
    _run(ctrl, plant, 20.0)  # cruising toward the staging point
    speed = float(np.linalg.norm(plant.v))
    assert ctrl.state is DockState.APPROACH and speed > 1.0
    for _ in range(1600):  # 16 s without odometry: the estimator went silent
        ctrl.on_health(OK._replace(stamp_ns=plant.t_ns))
        plant.step(ctrl.update(plant.t_ns))
    assert ctrl.state is DockState.HOLD
    # braked on the last velocity and its own commands since: nearly at rest
    assert float(np.linalg.norm(plant.v)) < 0.05 * speed


def test_docking_timeout_aborts() -> None:
    ctrl = DockingController(_config(dock_timeout=10.0))
    plant = Plant()
    ctrl.start()
    assert _run(ctrl, plant, 20.0) is None
    assert ctrl.error is DockError.TIMEOUT and int(ctrl.error) == 907


def test_contact_outside_the_envelope_aborts() -> None:
    ctrl = DockingController(_config())
    plant = Plant()
    ctrl.start()
    _run(ctrl, plant, 1.0)
    ctrl.on_contact(False, plant.t_ns)
    assert ctrl.update(plant.t_ns) is None
    assert ctrl.error is DockError.CONTACT_NOT_CAPTURED


def test_velocity_commands_track_the_same_guidance() -> None:
    ctrl = DockingController(_config(command_kind="vel"))
    plant = Plant()
    ctrl.start()
    ctrl.on_odometry(plant.nav())
    ctrl.on_health(OK)
    cmd = ctrl.update(0)
    assert cmd is not None and cmd.kind == "vel" and cmd.frame_id == "visnav_sensor"
    # at rest 66 m out: the desired velocity points at the staging point, body frame
    staging = PORT + 5.0 * AXIS
    v_target = plant.R @ cmd.linear
    np.testing.assert_allclose(v_target / np.linalg.norm(v_target),
                               (staging - plant.p) / np.linalg.norm(staging - plant.p),
                               atol=1e-9)
    assert np.linalg.norm(v_target) == pytest.approx(2.0)


@pytest.mark.parametrize(("change", "match"), [
    ({"port_axis": (0.0, 0.0, 0.0)}, "port_axis must be a non-zero direction"),
    ({"probe_offset": (0.0, float("nan"), 0.0)}, "probe_offset must be 3 finite numbers"),
    ({"command_kind": "force"}, "command_kind must be 'accel' or 'vel'"),
    ({"max_accel": -1.0}, "max_accel must be a finite number > 0"),
    ({"max_retries": -1}, "max_retries must be an int >= 0"),
    ({"contact_speed": 0.5}, "contact_speed 0.5 must not exceed final_speed"),
    ({"corridor_half_angle_deg": 90.0}, "corridor_half_angle_deg must be in"),
])
def test_bad_parameters_are_refused_with_their_name(change: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        DockingController(_config(**change))
