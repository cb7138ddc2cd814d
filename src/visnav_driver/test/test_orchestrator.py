"""Tests of the beacon power control (seed §2.4)."""

from __future__ import annotations

import numpy as np
import pytest
from visnav_driver.errors import OrchestratorError
from visnav_driver.orchestrator import BeaconOrchestrator, OrchestratorSettings
from visnav_msgs_py.serial_protocol import BeaconCommand, BeaconOp


def test_steps_by_hand() -> None:
    orch = BeaconOrchestrator([3, 1, 2], OrchestratorSettings(initial_power=0.5))
    start = orch.start()
    assert start[:3] == [BeaconCommand(i, BeaconOp.ON, 0.0) for i in (3, 1, 2)]
    assert start[3:] == [BeaconCommand(i, BeaconOp.SET_LEVEL, 0.5) for i in (3, 1, 2)]
    # beacon 1 too bright, 2 in band, 3 too dim, 7 unknown (ignored)
    cmds = orch.update([1, 2, 3, 7], [0.80, 0.75, 0.60, 0.1], [False, False, False, False])
    assert cmds == [
        BeaconCommand(1, BeaconOp.STEP_DOWN, 0.01),
        BeaconCommand(3, BeaconOp.STEP_UP, 0.01),
    ]
    np.testing.assert_allclose(orch.power, [0.505, 0.495, 0.5])  # order of beacon_ids: 3, 1, 2
    np.testing.assert_allclose(orch.level, [0.60, 0.80, 0.75])
    # a saturated sample always steps down, and is counted
    assert orch.update([2], [1.0], [True]) == [BeaconCommand(2, BeaconOp.STEP_DOWN, 0.01)]
    np.testing.assert_array_equal(orch.saturated_counts, [0, 0, 1])
    assert orch.stop() == [BeaconCommand(i, BeaconOp.OFF, 0.0) for i in (3, 1, 2)]


def test_power_limits_are_respected() -> None:
    orch = BeaconOrchestrator([1], OrchestratorSettings(initial_power=1.0))
    assert orch.update([1], [0.1], [False]) == []  # already at full power: no step up
    orch = BeaconOrchestrator([1], OrchestratorSettings(initial_power=1e-4, min_power=1e-4))
    assert orch.update([1], [0.9], [False]) == []  # already at minimum power


def test_closed_loop_inverse_square_approach() -> None:
    # Received level = power · (R_sat / r)², r from the 66 m → 2.5 m min-jerk approach.
    t = np.arange(0.0, 60.0, 0.01)
    tau = t / 60.0
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    r = 2.5 + (66.3 - 2.5) * (1.0 - s)
    r_sat = 80.0
    rng = np.random.default_rng(5)
    orch = BeaconOrchestrator([1, 2], OrchestratorSettings(initial_power=0.2))
    levels = np.empty((t.size, 2))
    for k in range(t.size):
        true = orch.power * (r_sat / r[k]) ** 2 * np.array([1.0, 0.6])
        seen = np.minimum(true * (1 + 0.003 * rng.standard_normal(2)), 1.0)
        levels[k] = seen
        orch.update([1, 2], seen, true >= 1.0)
    settled = levels[t > 5.0]
    assert np.all(np.abs(settled - 0.75) <= 0.05 * 0.75)
    assert (r[0] / r[-1]) ** 2 > 600


def test_settings_and_ids_validated() -> None:
    with pytest.raises(OrchestratorError, match=r"1\.5"):
        OrchestratorSettings(set_point=1.5)
    with pytest.raises(OrchestratorError, match=r"0\.7"):
        OrchestratorSettings(step=0.7)
    with pytest.raises(OrchestratorError, match="initial_power"):
        OrchestratorSettings(initial_power=2.0)
    with pytest.raises(OrchestratorError, match=r"\[1, 1\]"):
        BeaconOrchestrator([1, 1])
    with pytest.raises(OrchestratorError, match="70000"):
        BeaconOrchestrator([70000])
    with pytest.raises(OrchestratorError, match="non-empty"):
        BeaconOrchestrator([])
    with pytest.raises(OrchestratorError, match="differ in length"):
        BeaconOrchestrator([1]).update([1], [0.5, 0.6], [False])


def test_unknown_power_uses_relative_steps_only() -> None:
    orch = BeaconOrchestrator([4, 5])  # no initial power: the sensor's powers are kept
    assert orch.start() == [BeaconCommand(4, BeaconOp.ON, 0.0), BeaconCommand(5, BeaconOp.ON, 0.0)]
    assert np.all(np.isnan(orch.power))
    cmds = orch.update([4, 5], [0.2, 0.99], [False, False])
    assert cmds == [
        BeaconCommand(5, BeaconOp.STEP_DOWN, 0.01),
        BeaconCommand(4, BeaconOp.STEP_UP, 0.01),
    ]
    assert orch.resume() == orch.start()  # powers still unknown: nothing absolute to restore
    known = BeaconOrchestrator([4], OrchestratorSettings(initial_power=0.3))
    known.update([4], [0.2], [False])
    assert known.resume() == [
        BeaconCommand(4, BeaconOp.ON, 0.0),
        BeaconCommand(4, BeaconOp.SET_LEVEL, pytest.approx(0.303)),
    ]


def test_pending_steps_are_predicted_not_repeated() -> None:
    # Ten stale samples (taken before any step could act) arrive at once: without the
    # sample times every one triggers a step; with them, steps stop once the predicted
    # level 0.9 · 0.99ⁿ is back in the band.
    blind = BeaconOrchestrator([1])
    timed = BeaconOrchestrator([1])
    n_blind = n_timed = 0
    for k in range(30):
        n_blind += len(blind.update([1], [0.9], [False]))
        n_timed += len(timed.update([1], [0.9], [False], sample_time=[1.0 + 0.01 * k], now=2.0))
    assert n_blind == 30
    # 0.9 · 0.99¹⁷ = 0.7577 > 0.7575 = 0.75 · 1.01 ≥ 0.9 · 0.99¹⁸
    assert n_timed == 18
    # a sample taken after those steps were sent shows their effect: no pending left
    assert timed.update([1], [0.75], [False], sample_time=[2.5], now=2.6) == []
    with pytest.raises(OrchestratorError, match="sample_time"):
        timed.update([1, 2], [0.5, 0.5], [False, False], sample_time=[1.0], now=2.0)
