"""The reference controller in the closed loop, tested the way a user tests theirs: with
the fixtures of the ``visnav_testbed`` pytest plugin.

``visnav_dock_run`` runs the controller object in the offline closed loop (the simulator's
commanded world, the estimator the node runs, the controller); the acceptance figures of
issue 18 over 20 seeds come from ``bench/bench_closed_loop.py``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from visnav_docking_controller.params import load_config
from visnav_docking_controller.state_machine import DockingController, DockState
from visnav_testbed.loop import Fault, dock_geometry

CONFIG = Path(__file__).resolve().parents[1] / "config" / "dock.yaml"

#: Stricter than the dock scenario's capture envelope: the acceptance of issue 18.
MAX_CLOSING_SPEED = 0.03  # m/s
MAX_LATERAL_MISS = 0.01  # m
MAX_MISALIGNMENT = 0.5  # deg


def _controller() -> DockingController:
    return DockingController(load_config(CONFIG))


def _states(result: object) -> list[DockState]:
    return [t.target for t in result.transitions]  # type: ignore[attr-defined]


def _assert_docked(result: object) -> None:
    r = result
    assert r.docked, (r.final_state, r.transitions[-3:])  # type: ignore[attr-defined]
    c = r.contact  # type: ignore[attr-defined]
    assert 0.0 < c.closing_speed_m_s <= MAX_CLOSING_SPEED
    assert c.lateral_miss_m <= MAX_LATERAL_MISS
    assert c.misalignment_deg <= MAX_MISALIGNMENT
    assert r.final_state == "DOCKED" and r.error_code == 0  # type: ignore[attr-defined]


def test_parameter_file_matches_the_dock_scenario() -> None:
    cfg = load_config(CONFIG)
    geometry = dock_geometry("dock")
    np.testing.assert_allclose(cfg.port_position, geometry.port_position)
    np.testing.assert_allclose(cfg.port_axis, geometry.port_axis)
    np.testing.assert_allclose(cfg.probe_offset, geometry.probe_offset)
    np.testing.assert_allclose(cfg.probe_axis, geometry.probe_axis)
    assert cfg.contact_speed < geometry.envelope.closing_speed


def test_docks_on_ekf_imu_within_the_envelope_and_writes_the_bag(visnav_dock_run) -> None:
    result = visnav_dock_run(_controller(), seed=1, bag=True)
    _assert_docked(result)
    assert result.time_s < 120.0
    assert _states(result)[-3:] == [DockState.FINAL_APPROACH, DockState.CONTACT,
                                    DockState.DOCKED]
    assert result.retries == 0
    # The SPEC dropouts: coasting through the 18 m blackout, and back.
    healths = [h.health for h in result.health_timeline]
    assert "coasting" in healths and healths[-1] == "ok"
    assert result.commands.kind == "accel" and result.commands.timeouts == 0
    assert result.commands.max_linear <= 0.15 + 1e-9
    assert result.worst_lateral_error_m < 0.1
    from visnav_msgs_py.bag import BagReader

    with BagReader(result.bag) as bag:
        topics = set(bag.topics)
    assert {"/visnav/los", "/visnav/imu", "/visnav/truth/odom", "/visnav/odom",
            "/visnav/pose", "/diagnostics", "/visnav/cmd_accel",
            "/visnav/dock/contact"} <= topics


def test_docks_on_ideal_navigation(visnav_dock_run) -> None:
    result = visnav_dock_run(_controller(), seed=1, truth_navigation=True)
    _assert_docked(result)
    assert result.truth_navigation and result.time_s < 120.0


def test_blackout_in_the_final_approach_retreats_and_docks_on_a_retry(visnav_dock_run) -> None:
    blackout = Fault("blackout", at_distance_m=4.0, duration_s=3.0)
    result = visnav_dock_run(_controller(), seed=2, faults=[blackout])
    _assert_docked(result)
    assert [f.kind for f in result.faults] == ["blackout"]
    assert result.retries == 1
    states = _states(result)
    i = states.index(DockState.RETREAT)
    assert states[i - 2: i] == [DockState.FINAL_APPROACH, DockState.HOLD]
    assert "lock lost" in result.transitions[i].reason


def test_estimator_reset_at_20_m_holds_then_resumes(visnav_dock_run) -> None:
    reset = Fault("estimator_reset", at_distance_m=20.0)
    result = visnav_dock_run(_controller(), seed=3, faults=[reset])
    _assert_docked(result)
    t_reset = result.faults[0].start_s
    after = [t for t in result.transitions if t.t_ns * 1e-9 >= t_reset]
    assert after[0].target is DockState.HOLD and "velocity sigma" in after[0].reason
    assert after[1].target is DockState.APPROACH
    assert any(h.health == "initializing" and h.t_s >= t_reset for h in result.health_timeline)


def test_silent_command_topic_goes_to_zero_and_the_controller_recovers(visnav_dock_run) -> None:
    silence = Fault("command_silence", at_distance_m=10.0, duration_s=1.0)
    result = visnav_dock_run(_controller(), seed=4, faults=[silence])
    _assert_docked(result)
    assert result.commands.dropped == 20  # 1 s of commands at 20 Hz
    assert result.commands.timeouts == 1  # the world zeroed the command once


def test_the_run_is_deterministic(visnav_dock_run) -> None:
    a = visnav_dock_run(_controller(), seed=5, max_time_s=20.0)
    b = visnav_dock_run(_controller(), seed=5, max_time_s=20.0)
    assert a.transitions == b.transitions
    assert a.commands == b.commands
    assert a.worst_lateral_error_m == b.worst_lateral_error_m


@pytest.mark.parametrize(("settings", "match"), [
    ({"seed": -1}, "seed must be an int >= 0"),
    ({"control_every": 0}, "control_every must be an int >= 1"),
    ({"faults": [Fault("meteor", at_time_s=1.0)]}, "fault kind 'meteor'"),
    ({"faults": [Fault("blackout")]}, "exactly one of at_distance_m, at_time_s"),
])
def test_bad_settings_are_refused(visnav_dock_run, settings: dict[str, object],
                                  match: str) -> None:
    from visnav_testbed.loop import LoopError

    with pytest.raises(LoopError, match=match):
        visnav_dock_run(_controller(), **settings)
