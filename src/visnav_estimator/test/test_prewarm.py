"""Tests of ``spin:=predict``'s parts: the arrival predictor and the pose-path rehearsal."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from visnav_estimator.estimator import Estimator, StateEstimate
from visnav_estimator.prewarm import MAX_MISSED, MIN_INTERVALS, ArrivalPredictor, Rehearsal
from visnav_msgs_py.cdr import serialize
from visnav_msgs_py.los import los_to_cdr
from visnav_sim.scenario import load_scenario
from visnav_sim.world import World

from visnav_estimator.config import EstimatorConfig
from visnav_msgs_py import builders

PARAMS = Path(__file__).resolve().parents[1] / "config" / "approach.yaml"


def _fed(predictor: ArrivalPredictor, times: list[float]) -> ArrivalPredictor:
    for t in times:
        predictor.observe(t)
    return predictor


def test_regular_stream_predicts_the_next_arrival() -> None:
    p = _fed(ArrivalPredictor(), [5.0 + 0.01 * k for k in range(20)])
    assert p.period() == pytest.approx(0.01)
    assert p.next_arrival(5.1905) == pytest.approx(5.20)
    # Not yet due more than `late` ago: still that epoch; later: the one after it.
    assert p.next_arrival(5.2009, late=0.001) == pytest.approx(5.20)
    assert p.next_arrival(5.2011, late=0.001) == pytest.approx(5.21)


def test_late_takes_do_not_shift_the_phase() -> None:
    """Epochs taken late (a slow wake-up) arrived no later than the stream's phase."""
    times = [1.0 + 0.01 * k + (0.0006 if k % 3 == 0 else 0.0) for k in range(17)]
    p = _fed(ArrivalPredictor(), times)
    due = p.next_arrival(times[-1])
    assert due == pytest.approx(1.17, abs=1e-9)


def test_no_prediction_without_a_regular_stream_in_range() -> None:
    assert _fed(ArrivalPredictor(), [0.01 * k for k in range(MIN_INTERVALS)]).period() is None
    fast = _fed(ArrivalPredictor(), [0.001 * k for k in range(20)])  # 1 kHz: hot anyway
    assert fast.period() is None and fast.next_arrival(0.0195) is None
    rng = np.random.default_rng(1)
    irregular = np.cumsum(rng.uniform(0.002, 0.03, size=20)).tolist()
    assert _fed(ArrivalPredictor(), irregular).next_arrival(irregular[-1]) is None


def test_no_prediction_while_the_rate_changes() -> None:
    """From 100 Hz to 1 kHz: the first fast interval stops the prediction at once (the
    median would still say 10 ms for eight more epochs)."""
    times = [0.01 * k for k in range(20)]
    p = _fed(ArrivalPredictor(), times)
    assert p.period() == pytest.approx(0.01)
    p.observe(times[-1] + 0.001)
    assert p.period() is None and p.next_arrival(times[-1] + 0.0015) is None
    gap = _fed(ArrivalPredictor(), [*times, 0.22, 0.23])  # a 30 ms pause, then 10 ms again
    assert gap.period() is None
    gap.observe(0.24)
    assert gap.period() == pytest.approx(0.01)


def test_no_prediction_after_a_dropout() -> None:
    p = _fed(ArrivalPredictor(), [0.01 * k for k in range(20)])
    assert p.next_arrival(0.19 + (MAX_MISSED - 0.5) * 0.01) is not None
    assert p.next_arrival(0.19 + MAX_MISSED * 0.01 + 0.0001) is None
    p.clear()
    assert p.period() is None


@pytest.fixture(scope="module")
def approach() -> list[tuple[Any, bytes, tuple[int, Any, Any], bytes]]:
    """40 approach epochs: (LosSet, its bytes, IMU sample, its bytes)."""
    scenario = load_scenario("approach")
    world = World(scenario, seed=2)
    out = []
    for k in range(1, 41):
        los = world.epoch(k).los
        s = world.imu_samples(k)[-1]
        imu = (int(los.stamp), s.accel, s.gyro)
        data = serialize(builders.imu(los.stamp, scenario.sensor_frame, s.accel, s.gyro,
                                      1e-4, 1e-6), "sensor_msgs/msg/Imu")
        out.append((los, los_to_cdr(los), imu, data))
    return out


@pytest.mark.parametrize("mode", ["ekf", "ekf_imu"])
def test_rehearsal_reaches_the_pose_and_leaves_the_live_estimator_alone(
    approach: list[tuple[Any, bytes, tuple[int, Any, Any], bytes]], mode: str
) -> None:
    config = EstimatorConfig.from_ros_yaml(PARAMS).with_updates(mode=mode)
    poses: list[tuple[int, StateEstimate]] = []
    live, alone = Estimator(config), Estimator(config)
    rehearsal = Rehearsal(lambda stamp, e: poses.append((stamp, e)))
    for los, los_bytes, imu, imu_bytes in approach:
        rehearsal.run()  # before the epoch, as spin:=predict
        rehearsal.follow(live, 0)
        rehearsal.last_los, rehearsal.last_imu = los_bytes, imu_bytes
        for is_los, payload in ((False, imu), (True, los)):
            rehearsal.record(is_los, payload)
            if is_los:
                got, want = live.on_los(payload), alone.on_los(payload)
                assert got.estimate is not None and want.estimate is not None
                np.testing.assert_array_equal(got.estimate.P, want.estimate.P)
                assert got.estimate.position.tolist() == want.estimate.position.tolist()
            else:
                live.on_imu(*payload)
                alone.on_imu(*payload)
    # Every rehearsal of a running filter stopped at its pose, the epoch before the live one.
    assert rehearsal.runs == len(approach) - 1
    stamps = [s for s, _ in poses]
    assert len(stamps) >= len(approach) - 5
    assert stamps == sorted(stamps) and set(stamps) <= {los.stamp for los, *_ in approach}
    final = live.estimate()
    assert final is not None and poses[-1][1].position.tolist() != final.position.tolist()


def test_rehearsal_follows_resets_and_survives_its_own_faults(
    approach: list[tuple[Any, bytes, tuple[int, Any, Any], bytes]]
) -> None:
    config = EstimatorConfig.from_ros_yaml(PARAMS).with_updates(mode="ekf")
    poses: list[int] = []
    rehearsal = Rehearsal(lambda stamp, _e: poses.append(stamp), max_pending=4)
    live = Estimator(config)
    rehearsal.follow(live, 0)
    rehearsal.record(True, "not a LosSet")  # a fault of the private copy: swallowed
    rehearsal.run()
    assert rehearsal.runs == 1
    for los, *_ in approach[:10]:
        rehearsal.record(True, los)  # beyond max_pending: the oldest are dropped
    rehearsal.run()
    assert rehearsal.runs == 2
    rehearsal.follow(live, 1)  # a reset of the live estimator: nothing pending is kept
    rehearsal.run()
    assert rehearsal.runs == 2
    rehearsal.record(True, approach[10][0])
    rehearsal.run()
    assert rehearsal.runs == 3
    rehearsal.record(True, approach[11][0])
    rehearsal.drop()  # not recording for a while: nothing pending, a fresh estimator next
    rehearsal.run()
    assert rehearsal.runs == 3
    rehearsal.record(True, approach[12][0])
    rehearsal.run()
    assert rehearsal.runs == 4
