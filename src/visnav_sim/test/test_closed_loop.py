"""Tests of the closed-loop world: plant motion, limits, delay, inner loop, spin, contact."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest
from visnav_sim.closed_loop import (
    ClosedLoopWorld,
    Command,
    StepResult,
    load_dock_scenario,
)
from visnav_sim.dock_scenario import (
    DockScenario,
    InitialState,
    RangeWindow,
    dock_scenario_from_dict,
)
from visnav_sim.errors import ScenarioError, WorldError
from visnav_sim.sensor import ideal_los_dcm
from visnav_sim.trajectory import euler321

WALL = 1_800_000_000_000_000_000
ZERO = np.zeros(3)


def _quiet_imu(sc: DockScenario) -> DockScenario:
    imu = sc.base.imu
    z = np.zeros(3)
    quiet = {f: z for f in ("white_sigma", "bias_amplitude", "bias_walk_sigma")}
    base = dataclasses.replace(sc.base, imu=dataclasses.replace(
        imu, accel=dataclasses.replace(imu.accel, **quiet),
        gyro=dataclasses.replace(imu.gyro, **quiet)))
    return dataclasses.replace(sc, base=base)


def _quiet(**chaser: Any) -> DockScenario:
    """The dock scenario without actuator noise (chaser fields overridden)."""
    sc = load_dock_scenario("dock")
    ch = dataclasses.replace(sc.chaser, force_noise=ZERO, torque_noise=ZERO, **chaser)
    return dataclasses.replace(sc, chaser=ch)


def _at(sc: DockScenario, p: list[float], v: list[float], ypr_deg: list[float]) -> DockScenario:
    A = euler321(*np.radians(ypr_deg))
    return dataclasses.replace(
        sc, initial=InitialState(np.array(p, float), np.array(v, float), A, np.zeros(3))
    )


def _run(world: ClosedLoopWorld, n: int, cmd: Command | None = None) -> list[StepResult]:
    out = []
    for _ in range(n):
        if cmd is not None:
            world.command(cmd, world.t_ns)
        out.append(world.step())
    return out


def test_dock_scenario_defaults_and_geometry() -> None:
    sc = load_dock_scenario("dock")
    assert sc.body_frame == "visnav_sensor" and sc.chaser_frame == "visnav_chaser"
    np.testing.assert_array_equal(sc.target.port_position, [2.0, 0.0, 0.0])
    np.testing.assert_array_equal(sc.target.port_axis, [-1.0, 0.0, 0.0])
    assert float(np.linalg.norm(sc.initial.position - sc.base.beacon_centroid)) == pytest.approx(
        67.5, abs=1e-12)  # 66 m from the origin, 67.5 m from the centroid
    # Probe on the port exactly when the sensor is at the approach end (0, 0, 0).
    end = sc.chaser.probe_position @ np.eye(3)
    np.testing.assert_array_equal(end, sc.target.port_position)
    env = sc.envelope
    assert (env.lateral_miss, env.closing_speed, env.misalignment_deg) == (0.05, 0.05, 3.0)
    # The envelope is at least as lenient as issue 18's acceptance numbers.
    assert env.lateral_miss >= 0.01 and env.closing_speed >= 0.03 and env.misalignment_deg >= 0.5
    assert [(w.range, w.visible_ids) for w in sc.dropouts] == [(37.0, (1, 3)), (18.0, ())]


def test_dock_scenario_errors() -> None:
    with pytest.raises(ScenarioError, match=r"unknown key\(s\) \['masss'\]"):
        dock_scenario_from_dict({"chaser": {"masss": 3}})
    with pytest.raises(ScenarioError, match=r"chaser.accel_limit: must be > 0 per axis"):
        dock_scenario_from_dict({"chaser": {"accel_limit": [0.1, 0.0, 0.1]}})
    with pytest.raises(ScenarioError, match=r"inner_step: 3000000 ns does not divide"):
        dock_scenario_from_dict({"inner_step": 0.003})
    with pytest.raises(ScenarioError, match=r"faults\[0\].kind: expected 'blackout'"):
        dock_scenario_from_dict({"faults": [{"kind": "fog", "range": 3, "duration": 1}]})
    with pytest.raises(ScenarioError, match=r"start_time_ns: expected an int"):
        dock_scenario_from_dict({"start_time_ns": 1.5})
    with pytest.raises(ScenarioError, match=r"unknown dock scenario 'nowhere'"):
        load_dock_scenario("nowhere")


def test_constant_target_frame_accel_gives_the_analytic_motion() -> None:
    sc = _quiet()
    world = ClosedLoopWorld(sc, 0, start_time_ns=WALL)
    a = np.array([0.05, -0.03, -0.03])
    out = _run(world, 101, Command("accel", "visnav_target", a, ZERO))
    delay = sc.chaser.actuator_delay
    for res in out[::10]:
        t = res.truth.t[0]
        assert res.t_ns == WALL + round(t * 1e9)
        dt = max(0.0, t - delay)
        np.testing.assert_allclose(res.truth.p[0], sc.initial.position + 0.5 * a * dt**2,
                                   atol=1e-12)
        np.testing.assert_allclose(res.truth.v[0], a * dt, atol=1e-12)
        np.testing.assert_allclose(res.truth.A[0], sc.initial.attitude, atol=1e-14)
    assert world.t_ns == WALL + 101 * 10_000_000


def test_limits_clip_per_body_axis() -> None:
    sc = _quiet_imu(_quiet())
    world = ClosedLoopWorld(sc, 0)
    out = _run(world, 30, Command("accel", "visnav_sensor", np.array([1.0, -1.0, 0.05]),
                                  np.array([0.0, 0.0, 1.0])))
    last = out[-1]
    # IMU at the epoch: the clipped specific force, the clipped angular acceleration.
    np.testing.assert_allclose(last.imu[-1].accel, [0.2, -0.2, 0.05], atol=1e-12)
    lim = math.radians(10.0)
    w_expected = lim * (last.truth.t[0] - sc.chaser.actuator_delay)
    np.testing.assert_allclose(last.imu[-1].gyro, [0.0, 0.0, w_expected], atol=1e-12)
    np.testing.assert_allclose(last.truth.alpha[0], [0.0, 0.0, lim], atol=1e-12)


def test_delay_shifts_the_response_by_exactly_the_delay() -> None:
    cmd = Command("accel", "visnav_sensor", np.array([0.1, 0.02, 0.0]), np.array([0.0, 0.01, 0]))
    a = _run(ClosedLoopWorld(_quiet(actuator_delay=0.05), 0), 60, cmd)
    b = _run(ClosedLoopWorld(_quiet(actuator_delay=0.08), 0), 60, cmd)
    for k in range(60 - 3):
        np.testing.assert_allclose(b[k + 3].truth.p, a[k].truth.p, atol=1e-12, rtol=0)
        np.testing.assert_allclose(b[k + 3].truth.sigma, a[k].truth.sigma, atol=1e-14, rtol=0)
    assert not np.allclose(a[10].truth.p, b[10].truth.p, atol=1e-9, rtol=0)


def test_velocity_loop_converges_with_its_time_constant() -> None:
    sc = _quiet(velocity_time_constant=0.5)
    world = ClosedLoopWorld(sc, 0)
    v_ref = np.array([0.05, 0.0, -0.02])
    out = _run(world, 250, Command("vel", "visnav_target", v_ref, ZERO))
    for res in out[10::20]:
        t = res.truth.t[0] - sc.chaser.actuator_delay
        expected = v_ref * (1.0 - math.exp(-t / 0.5))
        np.testing.assert_allclose(res.truth.v[0], expected, atol=1e-9)
    np.testing.assert_allclose(out[-1].truth.v[0], v_ref, atol=v_ref.max() * 0.01)


def test_command_timeout_goes_to_zero_once_and_is_counted() -> None:
    sc = _quiet()
    world = ClosedLoopWorld(sc, 0)
    world.command(Command("accel", "visnav_sensor", np.array([0.1, 0, 0]), ZERO), world.t_ns)
    out = _run(world, 80)
    flagged = [k for k, r in enumerate(out) if r.command_timed_out]
    # Effect from 0.05 s, zero from 0.55 s: the step integrating [0.55, 0.56) flags it.
    assert flagged == [55] and world.timeouts == 1
    v_end = 0.1 * 0.5
    for res in out[57:]:
        np.testing.assert_allclose(np.linalg.norm(res.truth.v[0]), v_end, atol=1e-12)


def test_spinning_target_moves_the_beacons_and_the_port() -> None:
    sc = _quiet_imu(_quiet())
    spin = np.radians([0.0, 0.0, 2.0])
    sc = dataclasses.replace(sc, target=dataclasses.replace(sc.target, spin_rate=spin))
    world = ClosedLoopWorld(sc, 0)
    out = _run(world, 100)
    c = sc.target.spin_center
    p0, A0 = sc.initial.position, sc.initial.attitude
    v_inertial = np.cross(spin, p0 - c)  # starts at rest relative to the target
    for res in out[::33]:
        t = res.truth.t[0]
        ang = spin[2] * t
        R = np.array([[math.cos(ang), -math.sin(ang), 0], [math.sin(ang), math.cos(ang), 0],
                      [0, 0, 1]])  # target -> inertial
        # Uncommanded, the chaser coasts inertially: straight line, constant rate.
        np.testing.assert_allclose(res.truth.p[0], c + R.T @ (p0 - c + v_inertial * t),
                                   atol=1e-9)
        np.testing.assert_allclose(res.truth.A[0], A0, atol=1e-9)  # turns with the target
        np.testing.assert_allclose(res.truth.omega[0], ZERO, atol=1e-12)
        np.testing.assert_allclose(res.imu[-1].gyro, A0 @ spin, atol=1e-12)  # inertial
        np.testing.assert_allclose(res.imu[-1].accel, ZERO, atol=1e-12)
        assert res.los is not None
        ideal = ideal_los_dcm(res.truth.p[0], res.truth.A[0], sc.base.beacon_positions)
        idx = np.searchsorted(sc.base.beacon_ids, res.los.beacon_ids)
        err = np.arccos(np.clip(np.sum(ideal[idx] * res.los.vectors, axis=1), -1, 1))
        assert float(err.max()) < 0.01  # 2e-3 rad noise, the beacons' motion followed


def _contact_case(yaw_deg: float, lateral: float, speed: float) -> tuple[DockScenario, float]:
    psi = math.radians(yaw_deg)
    probe_dir = np.array([math.cos(psi), math.sin(psi), 0.0])
    sensor = np.array([-0.1, lateral - 2.0 * probe_dir[1], 0.003])
    sc = _at(_quiet(), sensor.tolist(), [speed, 0.0, 0.0], [yaw_deg, 0.0, 0.0])
    t_c = (2.0 - (sensor[0] + 2.0 * probe_dir[0])) / speed
    return sc, t_c


def test_contact_geometry_known_crossing() -> None:
    sc, t_c = _contact_case(0.3, 0.006, 0.025)
    world = ClosedLoopWorld(sc, 0, start_time_ns=WALL)
    out = []
    while not world.done:
        out.append(world.step())
    contact = out[-1].contact
    assert contact is not None and out[-1].los is None
    assert all(r.contact is None for r in out[:-1])
    assert contact.time_s == pytest.approx(t_c, abs=1e-9)
    assert contact.t_ns == WALL + round(t_c * 1e9)
    assert world.t_ns == contact.t_ns
    assert contact.closing_speed_m_s == pytest.approx(0.025, abs=1e-12)
    assert contact.lateral_miss_m == pytest.approx(math.hypot(0.006, 0.003), abs=1e-9)
    assert contact.misalignment_deg == pytest.approx(0.3, abs=1e-9)
    # Inside the default envelope and inside issue 18's acceptance numbers.
    assert contact.captured
    assert contact.closing_speed_m_s <= 0.03 and contact.lateral_miss_m <= 0.01
    assert contact.misalignment_deg <= 0.5
    with pytest.raises(WorldError, match=r"the run is over"):
        world.step()


@pytest.mark.parametrize(("yaw", "lateral", "speed"), [(4.0, 0.0, 0.02), (0.0, 0.08, 0.02),
                                                       (0.0, 0.0, 0.07)])
def test_contact_outside_the_envelope_is_not_captured(yaw: float, lateral: float,
                                                      speed: float) -> None:
    sc, t_c = _contact_case(yaw, lateral, speed)
    world = ClosedLoopWorld(sc, 0)
    while not world.done:
        res = world.step()
    assert res.contact is not None and not res.contact.captured
    assert res.contact.time_s == pytest.approx(t_c, abs=1e-9)


def test_same_seed_and_commands_give_identical_outputs() -> None:
    sc = load_dock_scenario("dock")
    cmds = [Command("accel", "visnav_target", np.array([0.1, -0.05, -0.05]) * (k % 3),
                    np.array([0.0, 0.001, 0.0])) for k in range(40)]

    def run(seed: int) -> list[StepResult]:
        world = ClosedLoopWorld(sc, seed)
        out = []
        for cmd in cmds:
            world.command(cmd, world.t_ns + 3_000_000)
            out.append(world.step())
        return out

    a, b, c = run(4), run(4), run(5)
    for x, y in zip(a, b, strict=True):
        assert x.los is not None and y.los is not None
        np.testing.assert_array_equal(x.los.vectors, y.los.vectors)
        np.testing.assert_array_equal(x.truth.p, y.truth.p)
        assert [s.accel.tolist() for s in x.imu] == [s.accel.tolist() for s in y.imu]
    assert not np.array_equal(a[-1].truth.p, c[-1].truth.p)  # actuator noise differs
    assert a[-1].los is not None and c[-1].los is not None
    assert not np.array_equal(a[-1].los.vectors, c[-1].los.vectors)


def test_blackout_fault_opens_on_the_range_crossing() -> None:
    sc, _ = _contact_case(0.0, 0.0, 0.025)
    # Sensor starts 2.6 m from the centroid and closes: a blackout at 2.59 m for 0.2 s.
    sc = dataclasses.replace(sc, faults=(RangeWindow(2.59, 0.2, (), False),),
                             dropouts=(RangeWindow(37.0, 1.0, (), True),))
    world = ClosedLoopWorld(sc, 0)
    out = _run(world, 120)
    counts = [0 if r.los is None else r.los.beacon_ids.size for r in out]
    rng = [float(np.linalg.norm(r.truth.p[0] - sc.base.beacon_centroid)) for r in out]
    first = next(k for k, r in enumerate(rng) if r <= 2.59)
    assert counts[first:first + 20] == [0] * 20
    assert counts[:first] == [8] * first and counts[first + 20] == 8  # 37 m never crossed


def test_command_errors() -> None:
    world = ClosedLoopWorld(load_dock_scenario("dock"), 0)
    with pytest.raises(WorldError, match=r"command kind must be one of"):
        world.command(Command("jerk", "visnav_sensor", ZERO, ZERO), 0)
    with pytest.raises(WorldError, match=r"command frame_id must be"):
        world.command(Command("accel", "map", ZERO, ZERO), 0)
    with pytest.raises(WorldError, match=r"finite \(3,\) vectors"):
        world.command(Command("accel", "visnav_chaser", np.array([np.nan, 0, 0]), ZERO), 0)
    with pytest.raises(WorldError, match=r"received_t_ns must be an int"):
        world.command(Command("accel", "visnav_chaser", ZERO, ZERO), 0.5)  # type: ignore[arg-type]
    with pytest.raises(WorldError, match=r"seed must be a non-negative int"):
        ClosedLoopWorld(load_dock_scenario("dock"), -1)


def _assert_same(a: list[StepResult], b: list[StepResult]) -> None:
    """Bit for bit: every field of every epoch."""
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert (x.t_ns, x.command_timed_out, x.contact) == (y.t_ns, y.command_timed_out, y.contact)
        for fx, fy in zip(x.truth, y.truth, strict=True):
            np.testing.assert_array_equal(fx, fy, strict=True)
        assert [(s.t_ns, s.accel.tobytes(), s.gyro.tobytes()) for s in x.imu] == [
            (s.t_ns, s.accel.tobytes(), s.gyro.tobytes()) for s in y.imu]
        assert (x.los is None) == (y.los is None)
        if x.los is not None and y.los is not None:
            assert (x.los.stamp, x.los.frame_id) == (y.los.stamp, y.los.frame_id)
            for fx, fy in zip(x.los[1:8], y.los[1:8], strict=True):
                np.testing.assert_array_equal(fx, fy, strict=True)


def _docking_case() -> DockScenario:
    """Noisy (actuator, IMU, LOS), 0.1 m from contact, a blackout opening on the way."""
    sc, _ = _contact_case(0.2, 0.004, 0.03)
    noisy = load_dock_scenario("dock")
    sc = dataclasses.replace(sc, chaser=dataclasses.replace(
        sc.chaser, force_noise=noisy.chaser.force_noise, torque_noise=noisy.chaser.torque_noise))
    return dataclasses.replace(sc, faults=(RangeWindow(2.595, 0.15, (), False),))


def _drive(world: ClosedLoopWorld, blocks: list[int]) -> list[StepResult]:
    """A controller call before every block: a command received 23 ms after the call
    (its effect 73 ms later, inside the block); every third call sends nothing (a
    timeout falls inside the long blocks)."""
    out: list[StepResult] = []
    for i, n in enumerate(blocks):
        if world.done:
            break
        if i % 3 != 2:
            cmd = Command("accel", "visnav_target", np.array([0.002, -0.001, 0.0005]) * (i % 4),
                          np.array([0.0, 0.0, 1e-4]))
            world.command(cmd, world.t_ns + 23_000_000)
        out.extend(world.step_block(n))
    return out


def test_step_block_gives_the_bits_of_single_steps_through_timeout_window_and_contact() -> None:
    sc = _docking_case()
    blocks = [7, 1, 13, 60, 10, 55, 3, 120, 40, 200]
    by_block = ClosedLoopWorld(sc, 11, start_time_ns=WALL)
    a = _drive(by_block, blocks)
    # The same controller calls, each followed by single steps over its block.
    single = ClosedLoopWorld(sc, 11, start_time_ns=WALL)
    b: list[StepResult] = []
    for i, n in enumerate(blocks):
        if single.done:
            break
        if i % 3 != 2:
            cmd = Command("accel", "visnav_target", np.array([0.002, -0.001, 0.0005]) * (i % 4),
                          np.array([0.0, 0.0, 1e-4]))
            single.command(cmd, single.t_ns + 23_000_000)
        for _ in range(n):
            if single.done:
                break
            b.append(single.step())
    _assert_same(a, b)
    # What the case has to exercise: a timeout inside a block, the blackout opening
    # inside a block, and the contact ending one.
    assert by_block.done and a[-1].contact is not None and a[-1].los is None
    assert by_block.timeouts == single.timeouts >= 1
    assert sum(r.command_timed_out for r in a) == by_block.timeouts
    counts = [0 if r.los is None else r.los.beacon_ids.size for r in a[:-1]]
    assert 0 in counts and counts[0] == 8
    assert by_block.t_ns == single.t_ns == a[-1].contact.t_ns
    np.testing.assert_array_equal(by_block.state().p, single.state().p)


def test_step_block_honours_an_activation_inside_the_block() -> None:
    sc = _quiet_imu(_quiet())
    world = ClosedLoopWorld(sc, 0)
    a = np.array([0.1, 0.0, 0.0])
    world.command(Command("accel", "visnav_sensor", a, ZERO), world.t_ns + 120_000_000)
    out = world.step_block(40)
    assert len(out) == 40 and world.epoch == 40 and world.t_ns == 40 * 10_000_000
    # Effect from 0.17 s: the sample at 0.17 s (the acceleration just before) still reads
    # 0, the one at 0.18 s the force.
    accel = [r.imu[-1].accel[0] for r in out[1:]]  # samples at 0.01, 0.02, ... s
    assert accel[:17] == [0.0] * 17 and accel[17] == pytest.approx(0.1, abs=1e-12)
    t = out[-1].truth.t[0]
    np.testing.assert_allclose(np.linalg.norm(out[-1].truth.v[0]), 0.1 * (t - 0.17),
                               atol=1e-12)


def test_step_block_errors_and_the_time_limit() -> None:
    sc = dataclasses.replace(_quiet(), duration=0.25)
    world = ClosedLoopWorld(sc, 0)
    for bad in (0, -3, 2.5, True):
        with pytest.raises(WorldError, match=r"step_block needs a positive int of epochs"):
            world.step_block(bad)  # type: ignore[arg-type]
    out = world.step_block(1000)
    assert len(out) == 25 and world.done and out[-1].contact is None
    with pytest.raises(WorldError, match=r"the run is over"):
        world.step_block(1)
