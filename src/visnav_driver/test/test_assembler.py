"""Tests of cycle assembly and the voltage → line-of-sight computation (eq. 2.11, 2.7)."""

from __future__ import annotations

import numpy as np
import pytest
from visnav_driver.assembler import (
    CycleAssembler,
    SensorClock,
    cycle_to_los,
    normalized_voltages,
)
from visnav_driver.calibration import LinearCalibration
from visnav_driver.errors import AssemblyError
from visnav_msgs_py.serial_protocol import Measurement, MeasurementFlags, MeasurementNormalized

EOC = int(MeasurementFlags.END_OF_CYCLE)
SAT = int(MeasurementFlags.SATURATED)


def _m(
    t: int,
    bid: int,
    cycle: int,
    slot: int,
    flags: int = 0,
    v: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0),
    e: float = 0.75,
) -> Measurement:
    return Measurement(t, bid, cycle, slot, flags, *v, e)


def test_normalized_voltages_by_hand() -> None:
    v = normalized_voltages([[1.0, 3.0, 2.0, 2.0], [3.0, 1.0, 1.0, 3.0], [0.0, 0.0, 1.0, 0.0]])
    # (3-1)/(3+1) = 0.5, (2-2)/4 = 0 ; (1-3)/4 = -0.5, (1-3)/4 = -0.5 ; 0/0 -> NaN, (1-0)/1 = 1
    np.testing.assert_allclose(v[:2], [[0.5, 0.0], [-0.5, -0.5]], atol=0, rtol=0)
    assert np.isnan(v[2, 0]) and v[2, 1] == 1.0
    with pytest.raises(AssemblyError, match=r"\(N, 4\).*\(3,\)"):
        normalized_voltages([1.0, 2.0, 3.0])


def test_cycles_close_on_end_flag_and_on_counter_change() -> None:
    asm = CycleAssembler()
    out = []
    for k in range(3):
        out += asm.push(_m(1000 + 1000 * k, k + 1, 5, k, EOC if k == 2 else 0))
    assert len(out) == 1 and out[0].complete and out[0].cycle == 5
    np.testing.assert_array_equal(out[0].beacon_ids, [1, 2, 3])
    # cycle 6 loses its end frame: closed by the first sample of cycle 7
    assert asm.push(_m(11000, 1, 6, 0)) == []
    assert asm.push(_m(12000, 2, 6, 1)) == []
    closed = asm.push(_m(21000, 1, 7, 0))
    assert len(closed) == 1 and not closed[0].complete and closed[0].cycle == 6
    assert (asm.cycles_complete, asm.cycles_incomplete) == (1, 1)
    last = asm.flush()
    assert last is not None and last.cycle == 7 and asm.flush() is None


def test_timestamps_unwrap_across_u32() -> None:
    asm = CycleAssembler()
    asm.push(_m(2**32 - 500, 1, 0, 0))
    (cyc,) = asm.push(_m(500, 2, 0, 1, EOC))
    np.testing.assert_array_equal(cyc.t_us, [2**32 - 500, 2**32 + 500])


def test_cycle_to_los_matches_colinearity_by_hand() -> None:
    f = 0.01
    cal = LinearCalibration(f, scale=0.02)  # ȳ = 0.02 m · V_y
    asm = CycleAssembler()
    asm.push(_m(1_000_000, 1, 0, 0, 0, (1.0, 3.0, 2.0, 2.0), 0.7))  # V = (0.5, 0)
    asm.push(_m(1_001_000, 2, 0, 1, SAT, (1.0, 1.0, 1.0, 1.0), 1.0))  # saturated
    asm.push(_m(1_002_000, 99, 0, 2, 0))  # not a configured beacon
    asm.push(_m(1_003_000, 3, 0, 3, 0, (0.0, 0.0, 1.0, 1.0)))  # zero pair sum
    (cyc,) = asm.push(MeasurementNormalized(1_004_000, 4, 0, 4, EOC, -0.25, 0.5, 0.8))
    res = cycle_to_los(cyc, cal, stamp=12_500_000_000, frame_id="s", beacon_ids=[1, 2, 3, 4])
    assert (res.saturated, res.unknown_beacon, res.invalid, res.out_of_domain) == (1, 1, 1, 0)
    los = res.los
    np.testing.assert_array_equal(los.beacon_ids, [1, 4])
    # beacon 1: ȳ = 0.01, z̄ = 0 -> b = (f, -ȳ, -z̄)/|.| = (1, -1, 0)/sqrt(2)
    # beacon 4: ȳ = -0.005, z̄ = 0.01 -> (0.01, 0.005, -0.01)/0.015
    np.testing.assert_allclose(
        los.vectors, [[2**-0.5, -(2**-0.5), 0.0], [2 / 3, 1 / 3, -2 / 3]], rtol=0, atol=1e-15
    )
    np.testing.assert_allclose(los.v_y, [0.5, -0.25])
    np.testing.assert_allclose(los.v_z, [0.0, 0.5])
    np.testing.assert_allclose(los.t_offset, [0.0, 0.004], atol=1e-15)
    np.testing.assert_allclose(los.intensity, [0.7, 0.8], rtol=1e-6)
    r = np.array([0.01, np.hypot(0.005, 0.01)])
    np.testing.assert_allclose(los.sigma, cal.sigma_los(r))
    assert los.stamp == 12_500_000_000 and los.frame_id == "s"


def test_all_saturated_cycle_gives_empty_set() -> None:
    asm = CycleAssembler()
    (cyc,) = asm.push(_m(0, 1, 0, 0, SAT | EOC, e=1.0))
    res = cycle_to_los(cyc, LinearCalibration(0.01, scale=0.014), 0)
    assert res.saturated == 1 and res.los.beacon_ids.shape == (0,)
    assert res.los.vectors.shape == (0, 3)


@pytest.mark.parametrize("base", [0, 1_800_000_000 * 10**9])
def test_sensor_clock_tracks_least_delay_and_drift(base: int) -> None:
    # The same arrivals near 0 and near 1.8e9 s (wall clock) map to the same host times,
    # shifted by exactly the base: integer nanoseconds, no float rounding.
    clock = SensorClock(drift=1e-4)
    with pytest.raises(AssemblyError, match="1234"):
        clock.to_host(1234)
    clock.observe(1_000_000, base + 101_010_000_000)  # 10 ms latency
    clock.observe(2_000_000, base + 102_002_000_000)  # 2 ms latency: the offset drops to it
    assert clock.offset == base + 100_002_000_000
    clock.observe(3_000_000, base + 103_050_000_000)  # a late frame: the offset grows by the drift
    assert clock.offset == base + 100_002_000_000 + 100_000
    assert clock.to_host(4_000_000) == base + 104_002_100_000
    assert isinstance(clock.to_host(4_000_000), int)
    with pytest.raises(AssemblyError, match="integer of nanoseconds"):
        clock.observe(5_000_000, 105.0)
    clock.reset()
    assert clock.offset is None
    with pytest.raises(AssemblyError, match="-1"):
        SensorClock(drift=-1.0)
