"""Tests of the World: determinism, multiplexing, noise statistics, dropouts, commanded powers."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from visnav_sim.errors import WorldError
from visnav_sim.psd import TrueDistortion
from visnav_sim.scenario import Scenario, load_scenario
from visnav_sim.sensor import ideal_los_dcm, tangent_basis
from visnav_sim.trajectory import truth_at
from visnav_sim.world import World


@pytest.fixture(scope="module")
def approach() -> World:
    return World(load_scenario("approach"), seed=1)


def _short(name: str, duration: float) -> Scenario:
    return load_scenario(name).with_duration(duration)


def test_same_seed_same_data_other_seed_other_data() -> None:
    sc = _short("approach", 1.0)
    a, b, c = World(sc, 5), World(sc, 5), World(sc, 6)
    for k in (0, 37, 100):
        ea, eb, ec = a.epoch(k), b.epoch(k), c.epoch(k)
        for field in ("vectors", "sigma", "v_y", "v_z", "intensity", "t_offset", "beacon_ids"):
            np.testing.assert_array_equal(getattr(ea.los, field), getattr(eb.los, field))
        assert [s.gyro.tolist() for s in ea.imu] == [s.gyro.tolist() for s in eb.imu]
        assert not np.array_equal(ea.los.vectors, ec.los.vectors)


def test_streams_are_independent_of_other_layers() -> None:
    sc = _short("approach", 1.0)
    faster_imu = dataclasses.replace(sc, imu=dataclasses.replace(sc.imu, rate=400.0))
    a, b = World(sc, 3), World(faster_imu, 3)
    np.testing.assert_array_equal(a.epoch(50).los.vectors, b.epoch(50).los.vectors)
    np.testing.assert_array_equal(a.epoch(50).los.v_y, b.epoch(50).los.v_y)
    noisier = dataclasses.replace(sc, sensor=dataclasses.replace(
        sc.sensor, noise=dataclasses.replace(sc.sensor.noise, sigma_image=4e-5)))
    c = World(noisier, 3)
    np.testing.assert_array_equal(a.imu_batch.gyro, c.imu_batch.gyro)
    np.testing.assert_array_equal(a.epoch(10).los.v_z, c.epoch(10).los.v_z)


def test_time_multiplexing_gives_each_beacon_its_own_pose(approach: World) -> None:
    sc = approach.scenario
    k = 2345
    ep = approach.epoch(k)
    assert ep.t == pytest.approx(23.45, abs=1e-12)
    assert ep.t_ns == ep.los.stamp == 23_450_000_000
    idx = np.searchsorted(sc.beacon_ids, ep.los.beacon_ids)
    np.testing.assert_allclose(ep.los.t_offset, idx * 1e-3, atol=1e-15)
    tr = truth_at(sc, ep.t + ep.los.t_offset)
    expected = ideal_los_dcm(tr.p, tr.A, sc.beacon_positions[idx], per_beacon=True)
    np.testing.assert_allclose(approach.batch.b_true[k, idx], expected, atol=1e-14)
    # The last beacon's pose differs measurably from the epoch's pose (moving sensor).
    at_stamp = ideal_los_dcm(ep.truth.p[0], ep.truth.A[0], sc.beacon_positions)
    assert np.max(np.abs(at_stamp[-1] - expected[-1])) > 1e-6
    err = np.linalg.norm(ep.los.vectors - expected, axis=1)
    assert np.all(err < 6 * math.sqrt(2) * ep.los.sigma)


def test_los_angular_noise_matches_sigma_within_5_percent() -> None:
    """48k points (60 s hold, 8 beacons): per-axis angular residual RMS / sigma = 1 ± 5 %."""
    world = World(load_scenario("hold"), seed=9)
    B = world.batch
    vec, true, sig = [], [], []
    for ep in world.epochs():
        idx = np.searchsorted(world.scenario.beacon_ids, ep.los.beacon_ids)
        vec.append(ep.los.vectors)
        true.append(B.b_true[round(ep.t * 100), idx])
        sig.append(ep.los.sigma)
    v, b, s = np.concatenate(vec), np.concatenate(true), np.concatenate(sig)
    assert v.shape[0] == 8 * world.n_epochs
    e1, e2 = tangent_basis(b)
    d = v - b
    per_axis = np.concatenate([np.sum(d * e1, axis=1), np.sum(d * e2, axis=1)])
    np.testing.assert_allclose(s, 2.0e-3, rtol=1e-12)
    rms = float(np.sqrt(np.mean(per_axis**2)))
    # Relative standard error 1/sqrt(2·96k) ≈ 0.23 %: ±5 % is a very safe bound.
    assert rms == pytest.approx(2.0e-3, rel=0.05)
    assert rms == pytest.approx(2.0e-3, rel=0.012)


def test_dropout_windows_show_exactly_the_beacons_they_should(approach: World) -> None:
    w37, w18 = approach.windows
    t = approach.epoch_times
    counts = {}
    for k in range(approach.n_epochs):
        ids = approach.epoch(k).los.beacon_ids.tolist()
        if w37.t_start <= t[k] < w37.t_end:
            assert ids == [1, 3]
            counts["37"] = counts.get("37", 0) + 1
        elif w18.t_start <= t[k] < w18.t_end:
            assert ids == []
            counts["18"] = counts.get("18", 0) + 1
        else:
            assert ids == [1, 2, 3, 4, 5, 6, 7, 8]
    assert counts == {"37": 100, "18": 100}


def test_field_of_view_cut_off_in_the_world() -> None:
    sc = _short("hold", 2.0)
    narrow = dataclasses.replace(
        sc, sensor=dataclasses.replace(sc.sensor, fov_half_angle=math.radians(12.0))
    )
    world = World(narrow, 0)
    for k in (0, 100, 200):
        ep = world.epoch(k)
        tr = truth_at(narrow, ep.t + world.batch.t_offset)
        b = ideal_los_dcm(tr.p, tr.A, narrow.beacon_positions, per_beacon=True)
        off_axis = np.degrees(np.arccos(b[:, 0]))
        assert ep.measured.tolist() == (off_axis <= 12.0).tolist()
        assert 0 < ep.measured.sum() < 8


def test_commanded_powers_drive_detection_saturation_and_noise(approach: World) -> None:
    k = approach.n_epochs - 1  # 2.5 m from the centroid
    ideal = approach.epoch(k)
    assert ideal.measured.all() and not ideal.saturated.any()
    np.testing.assert_allclose(ideal.los.intensity, 0.72, rtol=1e-12)
    full = approach.run_epoch(k, np.ones(8))
    assert full.saturated.all() and full.los.beacon_ids.size == 0
    np.testing.assert_array_equal(full.level, 1.0)
    weak = approach.run_epoch(k, ideal.power * 1e-3)
    assert weak.los.beacon_ids.size == 0 and not weak.measured.any()
    quarter = approach.run_epoch(k, ideal.power * 0.25)
    np.testing.assert_allclose(quarter.los.sigma, 2 * ideal.los.sigma, rtol=1e-12)
    np.testing.assert_allclose(quarter.los.intensity, 0.25 * 0.7 + 0.02, rtol=1e-12)
    # Same noise draws: b̃ ∝ b + σ (n₁ e₁ + n₂ e₂), so (b̃·eᵢ)/(b̃·b) = σ nᵢ doubles exactly.
    b = approach.batch.b_true[k]
    e1, e2 = tangent_basis(b)

    def tangent(v: np.ndarray) -> np.ndarray:
        along = np.sum(v * b, axis=1)
        return np.stack([np.sum(v * e1, axis=1) / along, np.sum(v * e2, axis=1) / along], 1)

    np.testing.assert_allclose(tangent(quarter.los.vectors), 2 * tangent(ideal.los.vectors),
                               rtol=1e-9, atol=1e-15)
    with pytest.raises(WorldError, match=r"power must be 8 fractions in \[0, 1\]"):
        approach.run_epoch(k, np.full(8, 1.5))
    with pytest.raises(WorldError, match=r"power must be 8 fractions"):
        approach.run_epoch(k, np.ones(3))
    with pytest.raises(WorldError, match=r"epoch index must be in \[0, 6001\), got 6001"):
        approach.epoch(6001)


def test_voltages_and_intensity_come_from_the_psd_and_energy_layers(approach: World) -> None:
    dist = TrueDistortion.from_scenario(approach.scenario)
    k = 4000
    ep = approach.epoch(k)
    yz = approach.batch.yz[k]
    v_true = dist.voltages(yz)
    sig_v = dist.voltage_sigma(yz)
    assert np.all(np.abs(ep.los.v_y - v_true[:, 0]) < 6 * sig_v)
    assert np.all(np.abs(ep.los.v_z - v_true[:, 1]) < 6 * sig_v)
    assert not np.array_equal(ep.los.v_y, v_true[:, 0])
    np.testing.assert_allclose(ep.los.intensity, ep.level[ep.measured])


def test_imu_samples_partition_the_run() -> None:
    sc = _short("approach", 1.0)
    fast = dataclasses.replace(sc, imu=dataclasses.replace(sc.imu, rate=1000.0))
    world = World(fast, 0)
    stamps: list[int] = []
    prev = -math.inf
    for ep in world.epochs():
        assert all(prev < s.t_ns <= ep.t_ns for s in ep.imu)
        stamps += [s.t_ns for s in ep.imu]
        prev = ep.t_ns
    assert stamps == [1_000_000 * j for j in range(world.imu_batch.t.size)]
    # The sample at an epoch's instant carries exactly the epoch's stamp.
    assert all(ep.imu[-1].t_ns == ep.t_ns for ep in world.epochs())
    assert len(world.epoch(0).imu) == 1 and len(world.epoch(1).imu) == 10


def test_bad_seed() -> None:
    with pytest.raises(WorldError, match=r"seed must be a non-negative int, got -1"):
        World(_short("approach", 0.1), -1)


def test_voltage_noise_matches_its_sigma_within_5_percent() -> None:
    """48k points of the hold run: (v − v_true) / σ_V has unit RMS on both axes."""
    world = World(load_scenario("hold"), seed=12)
    B = world.batch
    z_y, z_z = [], []
    for k, ep in enumerate(world.epochs()):
        idx = np.searchsorted(world.scenario.beacon_ids, ep.los.beacon_ids)
        sig = B.v_sigma0[k, idx]
        z_y.append((ep.los.v_y - B.v_true[k, idx, 0]) / sig)
        z_z.append((ep.los.v_z - B.v_true[k, idx, 1]) / sig)
    for z in (np.concatenate(z_y), np.concatenate(z_z)):
        assert z.size == 8 * world.n_epochs
        assert float(np.sqrt(np.mean(z**2))) == pytest.approx(1.0, rel=0.05)
        assert abs(float(np.mean(z))) < 5.0 / math.sqrt(z.size)


WALL = 1_800_000_000_000_000_000  # 1.8e9 s in ns: wall-clock-like stamps


def test_start_time_shifts_the_stamps_and_nothing_else() -> None:
    sc = _short("approach", 2.0)
    a, b = World(sc, 7), World(sc, 7, start_time_ns=WALL)
    assert b.period_ns == 10_000_000 and b.start_time_ns == WALL
    np.testing.assert_array_equal(b.epoch_t_ns - a.epoch_t_ns, WALL)
    for k in (0, 1, 99, 200):
        ea, eb = a.epoch(k), b.epoch(k)
        # Exact: start + k * period in int ns, no float anywhere.
        assert eb.t_ns == eb.los.stamp == WALL + k * 10_000_000
        assert [s.t_ns for s in eb.imu] == [s.t_ns + WALL for s in ea.imu]
        assert eb.t == ea.t == k / 100.0
        for field in ("vectors", "sigma", "v_y", "v_z", "intensity", "t_offset", "beacon_ids"):
            np.testing.assert_array_equal(getattr(ea.los, field), getattr(eb.los, field))
        for s, t in zip(ea.imu, eb.imu, strict=True):
            np.testing.assert_array_equal(s.accel, t.accel)
            np.testing.assert_array_equal(s.gyro, t.gyro)
        np.testing.assert_array_equal(ea.truth.p, eb.truth.p)
    moved = a.epoch(5).shifted(WALL)
    assert moved.t_ns == moved.los.stamp == b.epoch(5).t_ns
    assert [s.t_ns for s in moved.imu] == [s.t_ns for s in b.epoch(5).imu]


def test_bad_start_time_and_rates_are_refused() -> None:
    sc = _short("approach", 0.1)
    with pytest.raises(WorldError, match=r"start_time_ns must be an int of nanoseconds, got 1\.5"):
        World(sc, 0, start_time_ns=1.5)  # type: ignore[arg-type]
    with pytest.raises(WorldError, match=r"start_time_ns must be in \[0, "):
        World(sc, 0, start_time_ns=-1)
    odd = dataclasses.replace(sc, imu=dataclasses.replace(sc.imu, rate=300.0))
    with pytest.raises(WorldError, match=r"rate 300\.0 Hz has no whole-nanosecond period"):
        World(odd, 0)
