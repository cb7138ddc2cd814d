"""Integer-ns time in the estimator: shift invariance, time jumps, IMU plausibility, reasons."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from visnav_estimator.errors import ConfigError
from visnav_estimator.estimator import (
    Estimator,
    EstimatorOutput,
    InputBlock,
    RejectedMeasurement,
    shown,
)
from visnav_estimator.outputs import render_epoch
from visnav_estimator.reasons import Reason, classify_decode_error, reason_table
from visnav_msgs_py.los import LosSet

from visnav_estimator.config import EstimatorConfig

sys.path.insert(0, str(Path(__file__).resolve().parent))
from estimator_synthetic import BEACON_IDS, IMU_CFG, NOISE, imu_truth, measure

DT_NS = 10_000_000
WALL = 1_800_000_000_123_456_789  # a wall-clock stamp no float holds exactly
N = 250


def _inputs(base: int, n: int = N) -> list[LosSet | tuple[int, Any, Any]]:
    """IMU sample then set, per epoch, stamped ``base + k * 10 ms`` (multiplexed sets)."""
    run = imu_truth(np.random.default_rng(81), n)
    rng = np.random.default_rng(82)
    nan = np.full(8, np.nan)
    off = np.arange(8) * 1e-3
    out: list[LosSet | tuple[int, Any, Any]] = []
    for k in range(n):
        t = base + k * DT_NS
        out.append((t, run.accel[k], run.gyro[k]))
        b = measure(rng, run.truth.p[k], run.truth.R[k])
        out.append(LosSet(t, BEACON_IDS, b, np.full(8, NOISE), nan, nan, nan, off))
    return out


def _config(mode: str) -> EstimatorConfig:
    return EstimatorConfig(mode=mode, **IMU_CFG)


def _run(mode: str, base: int, block: bool) -> list[Any]:
    est = Estimator(_config(mode))
    inputs = _inputs(base)
    if block:
        got: list[Any] = []
        for s in range(0, len(inputs), 64):
            got += est.process_block(InputBlock.from_inputs(inputs[s:s + 64]))
        return [o for o in got if o is not None]
    outs = []
    for item in inputs:
        if isinstance(item, LosSet):
            outs.append(est.on_los(item))
        else:
            est.on_imu(*item)
    return outs


def _same_but_stamps(a: EstimatorOutput, b: EstimatorOutput, shift: int) -> None:
    assert b.stamp - a.stamp == shift and b.glsdc_stamp - a.glsdc_stamp == shift
    assert (a.health, a.message, a.n_used, a.nis, a.nis_dof, a.time_since_update) == (
        b.health, b.message, b.n_used, b.nis, b.nis_dof, b.time_since_update)
    assert (a.estimate is None) == (b.estimate is None)
    if a.estimate is not None and b.estimate is not None:
        assert b.estimate.stamp - a.estimate.stamp == shift
        for name in ("position", "sigma", "velocity", "omega", "P"):
            np.testing.assert_array_equal(getattr(a.estimate, name), getattr(b.estimate, name))
    np.testing.assert_array_equal(a.glsdc.p, b.glsdc.p)
    np.testing.assert_array_equal(a.glsdc.P, b.glsdc.P)


@pytest.mark.parametrize("mode", ["glsdc", "ekf", "ekf_imu"])
@pytest.mark.parametrize("block", [False, True])
def test_stamps_near_zero_and_near_wall_clock_give_the_same_outputs(mode: str, block: bool
                                                                   ) -> None:
    """The filters compute relative to the run's first stamp: shifting every stamp by
    1.8e9 s shifts the output stamps exactly and leaves every other bit alone."""
    near_zero = _run(mode, 0, block)
    wall = _run(mode, WALL, block)
    assert len(near_zero) == len(wall) == N
    assert sum(o.estimate is not None for o in wall) > N - 5
    for a, b in zip(near_zero, wall, strict=True):
        _same_but_stamps(a, b, WALL)
    # The messages are the same bytes but for header.stamp, which is the set's own.
    cfg = _config(mode)
    for a, b in zip(near_zero[-20:], wall[-20:], strict=True):
        for ma, mb in zip(render_epoch(a, cfg), render_epoch(b, cfg), strict=True):
            if ma.topic == "twist":
                assert ma.data == mb.data
                continue
            sec, nsec = divmod(b.stamp, 10**9)
            assert mb.data[4:12] == sec.to_bytes(4, "little") + nsec.to_bytes(4, "little")
            assert ma.data[12:] == mb.data[12:] or ma.topic == "/diagnostics"


def test_output_stamp_is_the_sets_stamp_to_the_nanosecond() -> None:
    outs = _run("ekf_imu", WALL + 1, block=False)
    assert [o.stamp for o in outs] == [WALL + 1 + k * DT_NS for k in range(N)]
    assert all(isinstance(o.stamp, int) for o in outs)
    est = outs[-1].estimate
    assert est is not None and est.stamp - outs[-1].stamp == 7_000_000  # last beacon's sample


# --------------------------------------------------------------------------- time jumps
def _events(est: Estimator) -> list[tuple[Reason, str]]:
    seen: list[tuple[Reason, str]] = []
    est.on_event = lambda r, m: seen.append((r, m))
    return seen


@pytest.mark.parametrize("mode", ["ekf", "ekf_imu"])
def test_a_single_future_stamp_never_captures_the_filter(mode: str) -> None:
    est = Estimator(_config(mode))
    seen = _events(est)
    inputs = _inputs(WALL)
    for item in inputs[:200]:
        _take(est, item)
    far = inputs[201]._replace(stamp=inputs[201].stamp + 10**6 * 10**9)
    with pytest.raises(RejectedMeasurement, match="ahead of the recent inputs") as info:
        est.on_los(far)
    assert info.value.reason is Reason.FUTURE_STAMP
    with pytest.raises(RejectedMeasurement) as info:
        est.on_imu(far.stamp + 1, [0.0] * 3, [0.0] * 3)
    assert info.value.reason is Reason.FUTURE_STAMP
    outs = [_take(est, item) for item in inputs[200:]]
    assert all(o.estimate is not None and o.health == "ok" for o in outs if o is not None)
    assert seen == []


@pytest.mark.parametrize("mode", ["ekf", "ekf_imu"])
def test_a_confirmed_forward_jump_and_a_jump_back_start_a_new_run(mode: str) -> None:
    cfg = _config(mode)
    est = Estimator(cfg)
    seen = _events(est)
    first = _inputs(WALL, 100)
    for item in first:
        _take(est, item)
    ahead = _inputs(WALL + 3600 * 10**9, 100)
    rejected = 0
    outs = []
    for item in ahead:
        try:
            outs.append(_take(est, item))
        except RejectedMeasurement as err:
            assert err.reason is Reason.FUTURE_STAMP
            rejected += 1
    assert rejected == cfg.future_confirm - 1
    assert [r for r, _ in seen] == [Reason.TIME_JUMP_FORWARD]
    assert est.time_reference is not None and est.time_reference >= WALL + 3600 * 10**9
    posed = [o for o in outs if o is not None and o.estimate is not None]
    assert posed and posed[0].stamp - ahead[0][0] <= 100_000_000  # within 0.1 s
    # A jump back (a bag replayed in a loop): reset at once, poses again.
    back = [_take(est, item) for item in _inputs(WALL, 60)]
    assert [r for r, _ in seen] == [Reason.TIME_JUMP_FORWARD, Reason.TIME_JUMP_BACK]
    assert est.events == {"time_jump_forward": 1, "time_jump_back": 1}
    assert any(o is not None and o.estimate is not None for o in back[:20])
    # The same run from a fresh estimator: the reset left nothing behind.
    fresh = Estimator(cfg)
    again = [_take(fresh, item) for item in _inputs(WALL, 60)]
    for a, b in zip(back, again, strict=True):
        if a is not None:
            _same_but_stamps(a, b, 0)


def test_a_small_step_back_is_a_stale_stamp_not_a_jump() -> None:
    est = Estimator(_config("ekf"))
    seen = _events(est)
    inputs = _inputs(WALL, 30)
    for item in inputs:
        _take(est, item)
    old = inputs[-1]
    assert isinstance(old, LosSet)
    with pytest.raises(RejectedMeasurement, match="not later than") as info:
        est.on_los(old._replace(stamp=old.stamp - 500_000_000))
    assert info.value.reason is Reason.STALE_STAMP and seen == []


def _take(est: Estimator, item: Any) -> EstimatorOutput | None:
    if isinstance(item, LosSet):
        return est.on_los(item)
    est.on_imu(*item)
    return None


# --------------------------------------------------------------------------- IMU checks
def test_implausible_imu_samples_are_bridged_by_the_held_one() -> None:
    cfg = _config("ekf_imu")
    inputs = _inputs(WALL)
    clean, faulty = Estimator(cfg), Estimator(cfg)
    reasons = []
    for i, item in enumerate(inputs):
        out_c = _take(clean, item)
        if not isinstance(item, LosSet) and i in (300, 302):
            # A sample beyond the range, then a spike within it: both dropped.
            bad = [1e6, 0.0, 0.0] if i == 300 else np.asarray(item[1]) + 30.0
            with pytest.raises(RejectedMeasurement) as info:
                faulty.on_imu(item[0], bad, item[2])
            reasons.append(info.value.reason)
            continue
        out_f = _take(faulty, item)
        if out_f is not None and out_c is not None and i > 310:
            e_c, e_f = out_c.estimate, out_f.estimate
            assert e_c is not None and e_f is not None
            d = np.abs(e_f.position - e_c.position)
            assert np.all(d <= 3.0 * np.sqrt(np.diag(e_f.P)[:3]))
    assert reasons == [Reason.IMU_OUT_OF_RANGE, Reason.IMU_SPIKE]
    assert not faulty.imu_fault


def test_a_step_that_the_next_sample_confirms_is_taken() -> None:
    est = Estimator(_config("ekf"))
    est.on_imu(WALL, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    with pytest.raises(RejectedMeasurement, match="jumps from the last good one"):
        est.on_imu(WALL + DT_NS, [25.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    est.on_imu(WALL + 2 * DT_NS, [25.5, 0.0, 0.0], [0.0, 0.0, 0.0])  # a real step
    est.on_imu(WALL + 3 * DT_NS, [25.4, 0.0, 0.0], [0.0, 0.0, 0.0])


def test_a_run_of_bad_imu_samples_falls_back_to_glsdc_and_recovers() -> None:
    cfg = _config("ekf_imu")
    est = Estimator(cfg)
    seen = _events(est)
    outs = []
    for i, item in enumerate(_inputs(WALL)):
        if not isinstance(item, LosSet) and 200 <= i < 260:  # 30 epochs of a broken IMU
            with pytest.raises(RejectedMeasurement):
                est.on_imu(item[0], [500.0, 0.0, 0.0], item[2])
            continue
        outs.append(_take(est, item))
    outs = [o for o in outs if o is not None]
    assert [r for r, _ in seen] == [Reason.IMU_FAULT]
    fallback = [o for o in outs if o.message.startswith("IMU fault")]
    assert len(fallback) >= 30
    assert all(o.health == "degraded" and o.estimate is not None for o in fallback)
    assert outs[-1].health == "ok" and not est.imu_fault  # the filter runs again


# --------------------------------------------------------------------------- vocabulary
def test_one_vocabulary_of_reasons() -> None:
    table = reason_table()
    assert len({row[0] for row in table}) == len(table) == len(Reason)
    assert Reason.STALE_STAMP.counter == "rejected_stale_stamp"
    assert Reason.TIME_JUMP_BACK.counter == "events_time_jump_back"
    assert all(row[1] and row[2] for row in table)
    assert classify_decode_error("line-of-sight vector of beacon 3 is not finite: [nan]") \
        is Reason.NON_FINITE
    assert classify_decode_error("sigma of beacon 2 must be non-negative, got nan") \
        is Reason.NON_FINITE
    assert classify_decode_error("sigma of beacon 2 must be non-negative, got -1.0") \
        is Reason.BAD_VALUE
    assert classify_decode_error("PointCloud2 lacks required field(s) ['x']") is Reason.MALFORMED
    assert classify_decode_error("duplicate beacon_id 4") is Reason.DUPLICATE_BEACON


def test_messages_stay_short_for_huge_sets() -> None:
    assert shown(np.arange(100_000)) == "[0, 1, 2, 3, 4, 5, ... (100000 values)]"
    est = Estimator(_config("ekf"))
    n = 100_000
    b = np.tile([1.0, 0.0, 0.0], (n, 1))
    huge = LosSet(WALL, np.arange(n, dtype=np.uint32) + 100, b, np.full(n, NOISE),
                  np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan), np.zeros(n))
    with pytest.raises(RejectedMeasurement) as info:
        est.on_los(huge)
    assert info.value.reason is Reason.UNKNOWN_BEACON and len(str(info.value)) < 200


@pytest.mark.parametrize(("name", "value"), [
    ("time_jump_back", 0.0), ("max_stamp_jump", -1.0), ("future_confirm", 0),
    ("accel_range", float("inf")), ("gyro_max_step", 0.0), ("imu_fault_run", 0),
    ("max_los_points", 0), ("max_clock_ahead", -0.5),
])
def test_time_and_imu_parameters_are_validated(name: str, value: Any) -> None:
    with pytest.raises(ConfigError, match=name):
        EstimatorConfig(**{name: value})
