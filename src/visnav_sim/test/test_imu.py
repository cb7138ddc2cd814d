"""Tests of the IMU model (eq. 5.20, Table 6): specific force, rates, biases, noise."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from visnav_sim.errors import SensorModelError
from visnav_sim.imu import imu_times, simulate_imu
from visnav_sim.scenario import load_scenario
from visnav_sim.trajectory import truth_at

G = np.array([0.0, 0.0, -9.80665])


def _quiet(model):  # type: ignore[no-untyped-def]
    zero = np.zeros(3)
    return dataclasses.replace(
        model, white_sigma=zero, bias_amplitude=zero, bias_walk_sigma=zero
    )


def test_imu_times() -> None:
    np.testing.assert_allclose(imu_times(100.0, 0.05), [0.0, 0.01, 0.02, 0.03, 0.04, 0.05])
    assert imu_times(1000.0, 60.0).size == 60001
    with pytest.raises(SensorModelError, match=r"need rate > 0 and duration >= 0, got 0\.0"):
        imu_times(0.0, 1.0)


def test_noise_free_imu_is_c_times_a_minus_g_and_omega() -> None:
    sc = load_scenario("approach")
    imu = dataclasses.replace(sc.imu, accel=_quiet(sc.imu.accel), gyro=_quiet(sc.imu.gyro))
    tr = truth_at(sc, imu_times(100.0, 60.0)[::50])
    rng = np.random.default_rng(0)
    out = simulate_imu(imu, tr, G, rng, rng)
    expected = np.einsum("mij,mj->mi", tr.A, tr.a - G)
    np.testing.assert_allclose(out.accel, expected, atol=1e-15)
    np.testing.assert_allclose(out.gyro, tr.omega, atol=1e-15)


def test_resting_accelerometer_reads_plus_g_up() -> None:
    sc = load_scenario("hold")
    still = dataclasses.replace(
        sc.trajectory, velocity=np.zeros(3), amplitude=np.zeros(3)
    )
    level = dataclasses.replace(
        sc, trajectory=still,
        attitude=dataclasses.replace(sc.attitude, perturbation=dataclasses.replace(
            sc.attitude.perturbation, roll=0.0, pitch=0.0, yaw=0.0)),
    )
    imu = dataclasses.replace(sc.imu, accel=_quiet(sc.imu.accel), gyro=_quiet(sc.imu.gyro))
    tr = truth_at(level, [0.0, 10.0])
    out = simulate_imu(imu, tr, G, np.random.default_rng(1), np.random.default_rng(2))
    # Look-at from (−2.5, 0, 0) toward (2.5, 0, 0): A = I, z up, so f = (0, 0, +g).
    np.testing.assert_allclose(out.accel, [[0.0, 0.0, 9.80665]] * 2, atol=1e-12)
    np.testing.assert_allclose(out.gyro, 0.0, atol=1e-15)


def test_long_run_noise_and_bias_statistics_within_5_percent() -> None:
    """1 kHz for 200 s (2e5 samples per axis): white noise and bias shapes of Table 6."""
    sc = load_scenario("approach")
    t = imu_times(1000.0, 200.0)
    tr = truth_at(sc, t)
    out = simulate_imu(sc.imu, tr, sc.gravity, np.random.default_rng(21),
                       np.random.default_rng(22))
    acc_err = out.accel - np.einsum("mij,mj->mi", tr.A, tr.a - sc.gravity)
    gyr_err = out.gyro - tr.omega
    # White noise: residual after the true biases; relative s.e. of a std is 1/sqrt(2M).
    np.testing.assert_allclose(np.std(acc_err - out.accel_bias, axis=0),
                               sc.imu.accel.white_sigma, rtol=0.05)
    np.testing.assert_allclose(np.std(gyr_err - out.gyro_bias, axis=0),
                               sc.imu.gyro.white_sigma, rtol=0.05)
    # Bias shapes: least-squares amplitude and phase of sin/cos at each axis' frequency.
    for err, model in ((acc_err, sc.imu.accel), (gyr_err, sc.imu.gyro)):
        for axis in range(3):
            w = model.bias_frequency[axis]
            basis = np.stack([np.sin(w * t), np.cos(w * t)], axis=1)
            (cs, cc), *_ = np.linalg.lstsq(basis, err[:, axis], rcond=None)
            assert math.hypot(cs, cc) == pytest.approx(model.bias_amplitude[axis], rel=0.05)
            assert math.atan2(cc, cs) == pytest.approx(model.bias_phase[axis], abs=0.05)
    # Bias random walk: 1e-8 units/sqrt(s) stays below 1e-6 after 200 s.
    walk = out.accel_bias - sc.imu.accel.bias_shape(t)
    assert np.all(np.abs(walk) < 1e-6) and np.any(walk != 0.0)


def test_bias_random_walk_increments_have_the_configured_density() -> None:
    sc = load_scenario("approach")
    big = dataclasses.replace(
        sc.imu.accel, bias_walk_sigma=np.array([0.01, 0.02, 0.03]), bias_amplitude=np.zeros(3)
    )
    imu = dataclasses.replace(sc.imu, accel=big)
    t = imu_times(100.0, 400.0)
    out = simulate_imu(imu, truth_at(sc, t), sc.gravity,
                       np.random.default_rng(4), np.random.default_rng(5))
    steps = np.diff(out.accel_bias, axis=0) / math.sqrt(0.01)
    np.testing.assert_allclose(np.std(steps, axis=0), [0.01, 0.02, 0.03], rtol=0.05)


def test_gravity_must_be_a_vector() -> None:
    sc = load_scenario("approach")
    tr = truth_at(sc, [0.0])
    rng = np.random.default_rng(0)
    with pytest.raises(SensorModelError, match=r"gravity must be a finite \(3,\) vector"):
        simulate_imu(sc.imu, tr, [0.0, 9.8], rng, rng)
