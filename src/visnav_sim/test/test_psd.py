"""Tests of the raw PSD layer: ideal map (eq. 3.5-3.6), true distortion, noise, eq. 2.11."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from numpy.polynomial import chebyshev
from visnav_sim.errors import SensorModelError
from visnav_sim.psd import (
    TrueDistortion,
    ideal_voltages,
    image_from_ideal_voltages,
    normalized_from_terminals,
    terminal_voltages,
)
from visnav_sim.scenario import PsdSettings, load_scenario

F = 0.01


def _field_grid(n: int = 70) -> np.ndarray:
    """Ideal image points on a grid inside the 45° field of view (radius f tan 45° = f)."""
    g = np.linspace(-0.99 * F, 0.99 * F, n)
    Y, Z = np.meshgrid(g, g)
    yz = np.stack([Y.ravel(), Z.ravel()], axis=1)
    return yz[np.hypot(yz[:, 0], yz[:, 1]) <= 0.99 * F]


def test_ideal_map_by_hand_and_inverse() -> None:
    # f_y = f tan 45° / 0.7: the field-of-view edge (ȳ = f) maps to V̄ = 0.7.
    v = ideal_voltages(np.array([[F, 0.0], [0.0, -F / 2], [0.0, 0.0]]), F)
    np.testing.assert_allclose(v, [[0.7, 0.0], [0.0, -0.35], [0.0, 0.0]], atol=1e-15)
    yz = np.random.default_rng(2).uniform(-F, F, (50, 2))
    np.testing.assert_allclose(image_from_ideal_voltages(ideal_voltages(yz, F), F), yz,
                               rtol=1e-15, atol=1e-19)
    with pytest.raises(SensorModelError, match=r"need f > 0.*got -1\.0"):
        ideal_voltages(yz, -1.0)


def test_optical_centre_maps_to_the_seed_offset() -> None:
    dist = TrueDistortion.from_scenario(load_scenario("approach"))
    np.testing.assert_allclose(dist.voltages(np.zeros((1, 2))), [[0.0004, 0.0517]], atol=1e-17)


def test_distortion_grows_toward_the_edge() -> None:
    sc = load_scenario("approach")
    dist = TrueDistortion.from_scenario(sc)
    r = np.array([0.05, 0.3, 0.6, 0.95]) * F
    yz = np.stack([r, np.zeros_like(r)], axis=1)
    dev = np.linalg.norm(dist.voltages(yz) - ideal_voltages(yz, F) - sc.psd.offset, axis=1)
    assert np.all(np.diff(dev) > 0.0)
    assert dev[-1] > 0.05  # several percent of the ±0.7 range at the edge (seed Figure 14)
    assert dev[0] < 5e-3


def test_fisheye_lens_compresses_the_edge() -> None:
    dist = TrueDistortion.from_scenario(load_scenario("approach"))
    kappa = dist.psd.fisheye
    theta = math.radians(40.0)
    yz = np.array([[F * math.tan(theta), 0.0]])
    expected = F * ((1.0 - kappa) * math.tan(theta) + kappa * theta)
    np.testing.assert_allclose(dist.lens(yz), [[expected, 0.0]], rtol=1e-14)
    np.testing.assert_allclose(dist.lens(np.zeros((1, 2))), [[0.0, 0.0]])


def test_cross_coupling_moves_v_z_on_a_pure_y_sweep() -> None:
    sc = load_scenario("approach")
    no_ripple = dataclasses.replace(sc.psd, ripples=())
    dist = TrueDistortion(no_ripple, F, sc.sensor.fov_half_angle)
    yz = np.array([[0.5 * F, 0.0], [-0.5 * F, 0.0]])
    v = dist.voltages(yz)
    c_zy = sc.psd.cross_coupling[1]
    u = v[:, 0] - sc.psd.offset[0]
    np.testing.assert_allclose(v[:, 1] - sc.psd.offset[1], c_zy / sc.psd.gain[0] * u, rtol=1e-12)


def _global_fit_residual(dist: TrueDistortion, degree: int) -> float:
    """RMS image residual (m) of a bivariate Chebyshev fit V → ȳ (eq. 3.7) of this degree."""
    yz = _field_grid()
    v = dist.voltages(yz) / 0.8
    basis = chebyshev.chebvander2d(v[:, 0], v[:, 1], [degree, degree])
    coef, *_ = np.linalg.lstsq(basis, yz[:, 0], rcond=None)
    return float(np.sqrt(np.mean((basis @ coef - yz[:, 0]) ** 2)))


def _split(sc_psd: PsdSettings) -> tuple[PsdSettings, PsdSettings]:
    """(localized terms only, field-wide terms only) of a PSD's fine structure."""
    local = tuple(r for r in sc_psd.ripples if r.width is not None)
    wide = tuple(r for r in sc_psd.ripples if r.width is None)
    return dataclasses.replace(sc_psd, ripples=local), dataclasses.replace(sc_psd, ripples=wide)


def test_localized_defects_sit_in_the_central_region() -> None:
    sc = load_scenario("approach")
    local = [r for r in sc.psd.ripples if r.width is not None]
    assert len(local) >= 2
    centres = np.array([r.centre for r in local])
    widths = np.array([r.width for r in local], dtype=np.float64)
    # Central region: well inside the ±0.57 voltage box of the lab grid, FWHM about one
    # 12 x 12 local cell (0.094 in normalized voltage).
    assert np.all(np.hypot(centres[:, 0], centres[:, 1]) < 0.25)
    assert np.all((2.3548 * widths > 0.08) & (2.3548 * widths < 0.25))
    dist = TrueDistortion(_split(sc.psd)[0], F, sc.sensor.fov_half_angle)
    # Envelope by hand: 1 at a defect centre, exp(−1/2) one width away from it.
    r = local[0]
    w = float(r.width)  # type: ignore[arg-type]
    u = np.array([r.centre, (r.centre[0] + w, r.centre[1])])
    np.testing.assert_allclose(dist.envelope(u)[:, 0], [1.0, math.exp(-0.5)], rtol=1e-14)
    smooth = TrueDistortion(dataclasses.replace(sc.psd, ripples=()), F, sc.sensor.fov_half_angle)
    np.testing.assert_allclose(dist.voltages(np.zeros((1, 2))), smooth.voltages(np.zeros((1, 2))),
                               atol=1e-17)
    # Far from the centre (the field edge) the defects are gone to a constant.
    edge = np.array([[0.95 * F, 0.0], [0.0, -0.95 * F]])
    diff = dist.voltages(edge) - smooth.voltages(edge)
    at_zero = dist.envelope(np.zeros(2)) * np.sin(np.array([q.phase for q in local]))
    const = [-sum(q.amplitude * z for q, z in zip(local, at_zero, strict=True) if q.axis == ax)
             for ax in (0, 1)]
    np.testing.assert_allclose(diff, [const, const], atol=1e-12)


def test_localized_defects_escape_a_25th_order_global_polynomial() -> None:
    sc = load_scenario("approach")
    local, wide = _split(sc.psd)
    fov = sc.sensor.fov_half_angle
    smooth = TrueDistortion(dataclasses.replace(sc.psd, ripples=()), F, fov)
    residual_smooth = _global_fit_residual(smooth, 25)
    residual_local = _global_fit_residual(TrueDistortion(local, F, fov), 25)
    residual_wide = _global_fit_residual(TrueDistortion(wide, F, fov), 25)
    residual_true = _global_fit_residual(TrueDistortion.from_scenario(sc), 25)
    # The smooth part is captured almost exactly; the central defects leave most of
    # what a global map of order 25 cannot remove (the field-wide intermediate ripples
    # the rest), the residual that puts it above the noise floor.
    assert residual_smooth < 1e-9
    assert residual_local > 1.4 * residual_wide
    assert residual_true > 1.5e-6
    assert residual_local > 0.75 * residual_true


def test_the_global_residual_of_the_defects_stays_in_the_central_region() -> None:
    sc = load_scenario("approach")
    local, _ = _split(sc.psd)
    dist = TrueDistortion(local, F, sc.sensor.fov_half_angle)
    yz = _field_grid(110)
    v = dist.voltages(yz) / 0.8
    basis = chebyshev.chebvander2d(v[:, 0], v[:, 1], [25, 25])
    coef, *_ = np.linalg.lstsq(basis, yz[:, 0], rcond=None)
    res = yz[:, 0] - basis @ coef
    rho = np.hypot(yz[:, 0], yz[:, 1]) / F
    central, outer = rho < 0.45, rho > 0.6
    rms_central = float(np.sqrt(np.mean(res[central] ** 2)))
    rms_outer = float(np.sqrt(np.mean(res[outer] ** 2)))
    # What the global map leaves is confined to a few local cells around the defects:
    # a local model of the central region has it to itself.
    assert rms_central > 2.0e-6
    assert rms_central > 3.5 * rms_outer


def test_voltage_sigma_grows_three_times_centre_to_edge() -> None:
    sc = load_scenario("approach")
    dist = TrueDistortion.from_scenario(sc)
    s = dist.voltage_sigma(np.array([[0.0, 0.0], [F, 0.0], [0.0, -F], [0.5 * F, 0.0]]))
    np.testing.assert_allclose(s[:3], [5.3e-4, 3 * 5.3e-4, 3 * 5.3e-4], rtol=1e-14)
    assert s[0] < s[3] < s[1]
    # 5.3e-4 at the centre puts the one-sample floor at 1 part in 1000 of the field, the
    # seed's calibrated accuracy; the field RMS is then 1.09e-3 (seed §3.1 measured
    # 1.39e-3 for V_y and 1.48e-3 for V_z on its prototype).
    rms = float(np.sqrt(np.mean(dist.voltage_sigma(_field_grid()) ** 2)))
    assert rms == pytest.approx(1.09e-3, rel=0.05)


def test_terminal_voltages_invert_by_eq_2_11() -> None:
    rng = np.random.default_rng(5)
    vy, vz = rng.uniform(-0.7, 0.7, 20), rng.uniform(-0.7, 0.7, 20)
    level = rng.uniform(0.1, 1.0, 20)
    V = terminal_voltages(vy, vz, level, 10.0)
    assert V.shape == (20, 4)
    np.testing.assert_allclose(V[:, 0] + V[:, 1], 10.0 * level, rtol=1e-15)
    np.testing.assert_allclose(V[:, 2] + V[:, 3], 10.0 * level, rtol=1e-15)
    back_y, back_z = normalized_from_terminals(V)
    np.testing.assert_allclose(back_y, vy, atol=1e-15)
    np.testing.assert_allclose(back_z, vz, atol=1e-15)
    # By hand: v_y = 0.5, v_z = -0.2 at 70 % of a 10 V pair sum.
    np.testing.assert_allclose(terminal_voltages(0.5, -0.2, 0.7), [1.75, 5.25, 2.8, 4.2])


def test_terminal_errors() -> None:
    with pytest.raises(SensorModelError, match=r"must lie in \[-1, 1\], got max \|v\| 1\.5"):
        terminal_voltages(1.5, 0.0, 0.5)
    with pytest.raises(SensorModelError, match=r"level must be > 0, got min 0\.0"):
        terminal_voltages(0.1, 0.0, 0.0)
    with pytest.raises(SensorModelError, match=r"last axis of 4"):
        normalized_from_terminals(np.zeros((2, 3)))
    with pytest.raises(SensorModelError, match=r"pair sums must be > 0"):
        normalized_from_terminals(np.zeros((1, 4)))
