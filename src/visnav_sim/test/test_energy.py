"""Tests of the received-energy layer: inverse square, patterns, ambient, saturation, SNR."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from visnav_sim.energy import geometric_gain, ideal_power, received_level, snr_factor
from visnav_sim.errors import SensorModelError
from visnav_sim.scenario import EnergySettings, load_scenario
from visnav_sim.trajectory import euler321

ENERGY = EnergySettings(
    saturation_range=80.0, emission_exponent=1.0, incidence_exponent=1.0, ambient=0.02,
    target_level=0.7, detect_threshold=0.01, min_power=1e-4, terminal_full_scale=10.0,
)
BEACON = np.array([[0.0, 0.0, 0.0]])
AXIS = np.array([[-1.0, 0.0, 0.0]])
# Sensor on the −x axis looking along +x: A = I.
EYE = np.eye(3)


def test_inverse_square_on_both_axes() -> None:
    for rng in (80.0, 40.0, 160.0):
        g = geometric_gain(BEACON, [-rng, 0.0, 0.0], EYE, ENERGY, AXIS)
        assert g[0] == pytest.approx((80.0 / rng) ** 2, rel=1e-14)


def test_emission_and_lens_patterns_by_hand() -> None:
    # Sensor at 60° off the beacon's axis, 10 m away, boresight 20° off the beacon direction.
    d = 10.0 * np.array([-math.cos(math.radians(60)), math.sin(math.radians(60)), 0.0])
    to_beacon = -d / 10.0
    yaw = math.atan2(to_beacon[1], to_beacon[0]) + math.radians(20.0)
    A = euler321(yaw, 0.0, 0.0)
    g = geometric_gain(BEACON, d, A, ENERGY, AXIS)
    expected = math.cos(math.radians(60)) * math.cos(math.radians(20)) * (80.0 / 10.0) ** 2
    assert g[0] == pytest.approx(expected, rel=1e-12)
    squared = dataclasses.replace(ENERGY, emission_exponent=2.0, incidence_exponent=0.0)
    g2 = geometric_gain(BEACON, d, A, squared, AXIS)
    assert g2[0] == pytest.approx(0.25 * 64.0, rel=1e-12)
    # Behind the beacon (or behind the sensor) nothing arrives.
    assert geometric_gain(BEACON, [5.0, 0.0, 0.0], -EYE, ENERGY, AXIS)[0] == 0.0
    assert geometric_gain(BEACON, [-5.0, 0.0, 0.0], -EYE, ENERGY, AXIS)[0] == 0.0


def test_level_ambient_and_saturation() -> None:
    at_80 = received_level(BEACON, [-80.0, 0.0, 0.0], EYE, [0.5], ENERGY, AXIS)
    assert at_80.signal[0] == pytest.approx(0.5)
    assert at_80.level[0] == pytest.approx(0.52)
    assert not at_80.saturated[0]
    close = received_level(BEACON, [-8.0, 0.0, 0.0], EYE, [0.5], ENERGY, AXIS)
    assert close.signal[0] == pytest.approx(50.0)
    assert close.level[0] == 1.0 and close.saturated[0]
    # The amplifier saturates on signal + ambient reaching 1.
    edge = received_level(BEACON, [-80.0, 0.0, 0.0], EYE, [0.98], ENERGY, AXIS)
    assert edge.saturated[0]


def test_ideal_power_reaches_the_target_level() -> None:
    sc = load_scenario("approach")
    p = np.array([-30.0, 10.0, 5.0])
    A = euler321(-0.3, 0.1, 0.2)
    power = ideal_power(sc.beacon_positions, p, A, sc.energy, sc.beacon_axes)
    got = received_level(sc.beacon_positions, p, A, power, sc.energy, sc.beacon_axes)
    np.testing.assert_allclose(got.signal, sc.energy.target_level, rtol=1e-12)
    # Too far for full power: clipped at 1; hidden beacon: full power, no signal.
    far = ideal_power(BEACON, [-500.0, 0.0, 0.0], EYE, ENERGY, AXIS)
    hidden = ideal_power(BEACON, [5.0, 0.0, 0.0], -EYE, ENERGY, AXIS)
    assert far[0] == 1.0 and hidden[0] == 1.0
    near = ideal_power(BEACON, [-0.01, 0.0, 0.0], EYE, ENERGY, AXIS)
    assert near[0] == ENERGY.min_power


def test_snr_factor() -> None:
    f = snr_factor(np.array([0.7, 0.9, 0.175, 0.007]), ENERGY)
    np.testing.assert_allclose(f, [1.0, 1.0, 2.0, 10.0], rtol=1e-14)


def test_errors() -> None:
    with pytest.raises(SensorModelError, match=r"must lie in \[0, 1\], got \[1\.5\]"):
        received_level(BEACON, [-8.0, 0.0, 0.0], EYE, [1.5], ENERGY, AXIS)
    with pytest.raises(SensorModelError, match=r"beacons and axes must be \(N, 3\)"):
        geometric_gain(BEACON, [-8.0, 0.0, 0.0], EYE, ENERGY, np.zeros((2, 3)))
    with pytest.raises(SensorModelError, match=r"a beacon coincides with the sensor"):
        geometric_gain(BEACON, [0.0, 0.0, 0.0], EYE, ENERGY, AXIS)
