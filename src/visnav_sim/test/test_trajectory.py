"""Tests of the analytic trajectories, attitude profiles and rates (eq. 4.2, 4.14-4.16)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from visnav_msgs_py.attitude import mrp_B, mrp_canonical, mrp_to_dcm, skew
from visnav_sim.errors import TrajectoryError
from visnav_sim.scenario import DropoutSpec, LookAtBase, load_scenario
from visnav_sim.trajectory import dropout_windows, euler321, truth_at

SCENARIOS = ("approach", "hold", "flyaround", "waypoints")


def test_min_jerk_positions_by_hand() -> None:
    sc = load_scenario("approach")
    p0 = np.array([-50.0, 30.0, 30.0])
    d = -p0
    # s(τ) = 10τ³ − 15τ⁴ + 6τ⁵: s(0)=0, s(1/4)=0.103515625, s(1/2)=1/2, s(3/4)=0.896484375, s(1)=1
    s = np.array([0.0, 0.103515625, 0.5, 0.896484375, 1.0])
    tr = truth_at(sc, [0.0, 15.0, 30.0, 45.0, 60.0])
    np.testing.assert_allclose(tr.p, p0 + s[:, None] * d, rtol=0, atol=1e-12)
    # ds/dt = 30 τ² (1 − τ)² / T: at τ = 1/2 this is 1.875 / 60 = 0.03125 1/s.
    np.testing.assert_allclose(tr.v[2], 0.03125 * d, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tr.v[[0, 4]], 0.0, atol=1e-15)
    # d²s/dt² = 60 τ (1 − τ)(1 − 2τ) / T²: at τ = 1/4, 60·0.25·0.75·0.5/3600 = 5.625/3600.
    np.testing.assert_allclose(tr.a[1], 5.625 / 3600.0 * d, rtol=0, atol=1e-12)
    after = truth_at(sc, 61.0)
    np.testing.assert_array_equal(after.p[0], [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(after.v[0], [0.0, 0.0, 0.0])


def test_min_jerk_velocity_is_the_analytic_derivative() -> None:
    sc = load_scenario("approach")
    t = np.linspace(0.0, 60.0, 241)
    tau = t / 60.0
    ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / 60.0
    dds = (60 * tau - 180 * tau**2 + 120 * tau**3) / 3600.0
    d = np.array([50.0, -30.0, -30.0])
    tr = truth_at(sc, t)
    np.testing.assert_allclose(tr.v, ds[:, None] * d, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tr.a, dds[:, None] * d, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", SCENARIOS)
def test_velocity_and_acceleration_match_central_differences(name: str) -> None:
    sc = load_scenario(name)
    t = np.linspace(0.3, sc.duration - 0.3, 37)
    h = 1e-4
    tr = truth_at(sc, t)
    plus, minus = truth_at(sc, t + h), truth_at(sc, t - h)
    np.testing.assert_allclose(tr.v, (plus.p - minus.p) / (2 * h), rtol=0, atol=1e-7)
    np.testing.assert_allclose(tr.a, (plus.v - minus.v) / (2 * h), rtol=0, atol=1e-7)


@pytest.mark.parametrize("name", SCENARIOS)
def test_attitude_is_a_rotation_and_sigma_its_mrp(name: str) -> None:
    sc = load_scenario(name)
    tr = truth_at(sc, np.linspace(0.0, sc.duration, 101))
    eye = np.broadcast_to(np.eye(3), tr.A.shape)
    np.testing.assert_allclose(tr.A @ np.swapaxes(tr.A, 1, 2), eye, atol=1e-13)
    np.testing.assert_allclose(np.linalg.det(tr.A), 1.0, atol=1e-13)
    assert np.all(np.linalg.norm(tr.sigma, axis=1) <= 1.0 + 1e-15)
    np.testing.assert_allclose(mrp_to_dcm(tr.sigma), tr.A, atol=1e-13)


@pytest.mark.parametrize("name", SCENARIOS)
def test_rates_match_differentiated_attitude(name: str) -> None:
    """Ȧ = −[ω×] A and α = dω/dt, checked by central differences."""
    sc = load_scenario(name)
    t = np.linspace(0.5, sc.duration - 0.5, 29)
    h = 1e-4
    tr, plus, minus = truth_at(sc, t), truth_at(sc, t + h), truth_at(sc, t - h)
    dA = (plus.A - minus.A) / (2 * h)
    np.testing.assert_allclose(dA, -skew(tr.omega) @ tr.A, rtol=0, atol=1e-8)
    np.testing.assert_allclose(tr.alpha, (plus.omega - minus.omega) / (2 * h), rtol=0, atol=1e-7)


@pytest.mark.parametrize("name", ["approach", "flyaround", "waypoints"])
def test_integrating_eq_4_15_reproduces_the_attitude(name: str) -> None:
    """σ̇ = ¼ B(σ) ω (eq. 4.15-4.16) integrated over the whole run gives σ to 1e-6."""
    sc = load_scenario(name)

    def rhs(t: float, s: np.ndarray) -> np.ndarray:
        omega = truth_at(sc, t).omega[0]
        return np.asarray(0.25 * mrp_B(s) @ omega)

    start = truth_at(sc, 0.0).sigma[0]
    grid = np.linspace(0.0, sc.duration, 61)
    sol = solve_ivp(rhs, (0.0, sc.duration), start, t_eval=grid, rtol=1e-11, atol=1e-12,
                    method="DOP853")
    assert sol.success
    integrated = mrp_canonical(sol.y.T)
    np.testing.assert_allclose(integrated, truth_at(sc, grid).sigma, rtol=0, atol=1e-6)


def test_look_at_attitude_at_start_of_approach() -> None:
    sc = load_scenario("approach")
    tr = truth_at(sc, 0.0)  # the perturbation is sin(0) = 0 at the start
    los = sc.beacon_centroid - np.array([-50.0, 30.0, 30.0])
    np.testing.assert_allclose(tr.A[0, 0], los / np.linalg.norm(los), atol=1e-15)
    assert abs(tr.A[0, 1, 2]) < 1e-15  # sensor y axis horizontal
    y = np.cross([0.0, 0.0, 1.0], tr.A[0, 0])
    np.testing.assert_allclose(tr.A[0, 1], y / np.linalg.norm(y), atol=1e-15)


def test_approach_perturbation_is_the_spec_euler_sequence() -> None:
    sc = load_scenario("approach")
    t = 20.0
    k = math.sin(math.pi * t / 60.0)
    base = dataclasses.replace(
        sc, attitude=dataclasses.replace(sc.attitude, perturbation=dataclasses.replace(
            sc.attitude.perturbation, roll=0.0, pitch=0.0, yaw=0.0))
    )
    L = truth_at(base, t).A[0]
    P = euler321(math.radians(5.0) * k, math.radians(10.0) * k, math.radians(20.0) * k)
    np.testing.assert_allclose(truth_at(sc, t).A[0], P @ L, atol=1e-14)


def test_euler321_is_eq_4_2() -> None:
    psi, th, ph = 0.3, -0.7, 1.1
    c, s = math.cos, math.sin
    expected = np.array([
        [c(th) * c(psi), c(th) * s(psi), -s(th)],
        [s(ph) * s(th) * c(psi) - c(ph) * s(psi), s(ph) * s(th) * s(psi) + c(ph) * c(psi),
         s(ph) * c(th)],
        [c(ph) * s(th) * c(psi) + s(ph) * s(psi), c(ph) * s(th) * s(psi) - s(ph) * c(psi),
         c(ph) * c(th)],
    ])
    np.testing.assert_allclose(euler321(psi, th, ph), expected, atol=1e-15)


def test_flyaround_is_a_10_m_arc_at_10_deg_per_s() -> None:
    sc = load_scenario("flyaround")
    tr = truth_at(sc, np.linspace(0.0, sc.duration, 19))
    np.testing.assert_allclose(np.linalg.norm(tr.p - sc.beacon_centroid, axis=1), 10.0,
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(tr.omega, axis=1), math.radians(10.0), atol=1e-12)
    start_dir = (tr.p[0] - sc.beacon_centroid) / 10.0
    end_dir = (tr.p[-1] - sc.beacon_centroid) / 10.0
    assert math.degrees(math.acos(float(start_dir @ end_dir))) == pytest.approx(90.0)


def test_waypoints_are_hit_and_the_run_starts_and_ends_at_rest() -> None:
    sc = load_scenario("waypoints")
    traj = sc.trajectory
    tr = truth_at(sc, traj.times)  # type: ignore[union-attr]
    np.testing.assert_allclose(tr.p, traj.positions, atol=1e-12)  # type: ignore[union-attr]
    np.testing.assert_allclose(tr.v[[0, -1]], 0.0, atol=1e-12)
    np.testing.assert_allclose(tr.omega[[0, -1]], 0.0, atol=1e-12)
    yaw, pitch, roll = np.radians([15.4, 7.6, 8.0])
    np.testing.assert_allclose(tr.A[1], euler321(yaw, pitch, roll), atol=1e-12)


def test_hold_stays_near_5_m() -> None:
    sc = load_scenario("hold")
    tr = truth_at(sc, np.linspace(0.0, sc.duration, 121))
    rng = np.linalg.norm(tr.p - sc.beacon_centroid, axis=1)
    assert np.all(np.abs(rng - 5.0) < 0.2)
    assert np.all(np.linalg.norm(tr.v, axis=1) < 0.02)


def test_dropout_windows_are_centred_on_their_ranges() -> None:
    sc = load_scenario("approach")
    w37, w18 = dropout_windows(sc)
    for w, rng, visible in ((w37, 37.0, (1, 3)), (w18, 18.0, ())):
        assert w.t_end - w.t_start == pytest.approx(1.0)
        centre = truth_at(sc, 0.5 * (w.t_start + w.t_end)).p[0]
        assert np.linalg.norm(centre - sc.beacon_centroid) == pytest.approx(rng, abs=1e-9)
        assert w.visible_ids == visible
    # A shortened run keeps the windows of the full trajectory.
    assert dropout_windows(sc.with_duration(5.0)) == (w37, w18)


def test_errors() -> None:
    sc = load_scenario("approach")
    with pytest.raises(TrajectoryError, match=r"finite scalars or a 1-D array, got nan"):
        truth_at(sc, float("nan"))
    at_point = dataclasses.replace(
        sc, attitude=dataclasses.replace(sc.attitude, base=LookAtBase(
            np.array([-50.0, 30.0, 30.0]), np.array([0.0, 0.0, 1.0])))
    )
    with pytest.raises(TrajectoryError, match=r"look-at direction degenerates"):
        truth_at(at_point, 0.0)
    far = dataclasses.replace(sc, dropouts=(DropoutSpec((), 1.0, None, 500.0),))
    with pytest.raises(TrajectoryError, match=r"dropout range 500\.0 m is never reached"):
        dropout_windows(far)
