"""Tests of the calibration models on synthetic distortions defined here."""

from __future__ import annotations

import numpy as np
import pytest
from visnav_driver.calibration import (
    CalibrationError,
    ChebyshevCalibration,
    RangeDependentCalibration,
    VoltageDomain,
    fit_chebyshev,
    fit_local,
    fit_radial_sigma,
    fit_traditional,
    fit_two_step,
    order_sweep,
    radial_profile,
)
from visnav_driver.calibration.chebyshev import (
    basis_indices,
    chebyshev_rows,
    chebyshev_table,
    design_matrix,
    n_terms,
)
from visnav_driver.calibration.local import blend
from visnav_driver.calibration.traditional import _distort, distort

F = 0.01
SCALE = 0.01 / 0.7  # ideal m per unit voltage: the 45° edge at |V| = 0.7


def true_voltages(yz: np.ndarray, ripple: float = 4e-4) -> np.ndarray:
    """A sensor unlike any model: fisheye, PSD non-linearity, coupling, ripple, offset."""
    r = np.linalg.norm(yz, axis=1, keepdims=True)
    theta = np.arctan2(r, F)
    ratio = np.where(r > 0, 0.5 + 0.5 * theta * F / np.maximum(r, 1e-300), 1.0)
    u = yz * ratio / SCALE
    rho2 = np.sum(u * u, axis=1, keepdims=True) / 0.49
    u = u * (1.0 - 0.05 * rho2 - 0.02 * rho2**2)
    v = u @ np.array([[1.0, 0.03], [-0.02, 0.98]]).T
    v[:, 0] += ripple * np.sin(31.0 * u[:, 0] + 9.0 * u[:, 1] + 0.3)
    v[:, 1] += ripple * np.sin(-7.0 * u[:, 0] + 27.0 * u[:, 1] + 1.1)
    return v + np.array([0.0004, 0.0517])


def image_disc(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` image points uniform over the ±45° disc (radius f tan 45°)."""
    rad = F * np.sqrt(rng.uniform(0, 1, n))
    ang = rng.uniform(0, 2 * np.pi, n)
    return np.column_stack((rad * np.cos(ang), rad * np.sin(ang)))


@pytest.fixture(scope="module")
def lab() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(11)
    yz, yz_val = image_disc(5000, rng), image_disc(3000, rng)
    noise = 1e-4  # voltage noise of the mean
    return {
        "yz": yz,
        "v": true_voltages(yz) + noise * rng.standard_normal(yz.shape),
        "yz_val": yz_val,
        "v_val": true_voltages(yz_val),
    }


def rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(e * e)))


def test_basis_order_and_count() -> None:
    p, q = basis_indices(3)
    # a00, a10, a11, a20, a21, a22, a30, ... : T_{i-j}(u_y) T_j(u_z)
    assert list(zip(p.tolist(), q.tolist(), strict=True)) == [
        (0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2), (3, 0), (2, 1), (1, 2), (0, 3)
    ]
    assert n_terms(25) == 351  # (n+1)(n+2)/2
    u = np.array([[0.3, -0.6]])
    H = design_matrix(u, 3)
    # T2(x) = 2x² − 1, T3(x) = 4x³ − 3x
    x, y = 0.3, -0.6
    np.testing.assert_allclose(
        H[0, [3, 4, 6, 9]], [2 * x * x - 1, x * y, 4 * x**3 - 3 * x, 4 * y**3 - 3 * y]
    )


def test_chebyshev_reproduces_its_own_polynomial_and_jacobian() -> None:
    rng = np.random.default_rng(3)
    v = rng.uniform(-0.7, 0.7, (800, 2))
    truth = ChebyshevCalibration(F, 6, VoltageDomain.of(v), rng.standard_normal((28, 2)) * 1e-3)
    fit = fit_chebyshev(v, truth.apply(v), 6, F, domain=truth.domain)
    np.testing.assert_allclose(fit.coefficients, truth.coefficients, atol=1e-14)
    # analytic Jacobian against central differences
    x = rng.uniform(-0.6, 0.6, (5, 2))
    h = 1e-6
    num = np.stack(
        [(truth.apply(x + h * e) - truth.apply(x - h * e)) / (2 * h) for e in np.eye(2)], -1
    )
    np.testing.assert_allclose(truth.jacobian(x), num, rtol=1e-7, atol=1e-12)


def test_progression_on_synthetic_sensor(lab: dict[str, np.ndarray]) -> None:
    """Traditional ≫ global 25 ≈ two-step ≈ noise; the local step removes what a global
    map leaves (shown with a global order too low for the ripple)."""
    v, yz, vv, yv = lab["v"], lab["yz"], lab["v_val"], lab["yz_val"]
    trad = rms(fit_traditional(v, yz, F).apply(vv) - yv)
    glob = rms(fit_chebyshev(v, yz, 25, F).apply(vv) - yv)
    two = fit_two_step(v, yz, F)
    two_err = rms(two.apply(vv) - yv)
    assert trad > 20 * glob
    assert two_err < 2.0e-6  # noise of the means ≈ 1e-4 V · SCALE = 1.4e-6 m
    assert two_err < 1.1 * glob
    assert two.n_coefficients == two.global_map.n_coefficients + two.local_map.n_coefficients
    low = rms(fit_chebyshev(v, yz, 10, F).apply(vv) - yv)
    low_two = rms(fit_two_step(v, yz, F, order=10).apply(vv) - yv)
    assert low_two < low / 4


def test_traditional_recovers_its_parameters() -> None:
    rng = np.random.default_rng(5)
    v = rng.uniform(-0.7, 0.7, (2000, 2))
    theta = np.array([0.0143, 0.0140, 0.0004, 0.0517, -300.0, 2e5, 0.3, -0.2, 0.1, 0.05])
    fit = fit_traditional(v, distort(theta, v), F, weights=rng.uniform(1, 2, 2000))
    np.testing.assert_allclose(fit.parameters, theta, rtol=1e-9, atol=1e-12)
    # analytic Jacobian against central differences
    _, J = _distort(theta, v[:4], jacobian=True)
    assert J is not None
    for k in range(10):
        h = 1e-7 * max(abs(theta[k]), 1.0)
        d = np.zeros(10)
        d[k] = h
        num = (distort(theta + d, v[:4]) - distort(theta - d, v[:4])) / (2 * h)
        np.testing.assert_allclose(J[:, :, k], num, rtol=1e-6, atol=1e-12)


def test_weighted_averaging_is_c1_across_every_cell_edge() -> None:
    rng = np.random.default_rng(7)
    v = rng.uniform(-0.7, 0.7, (6000, 2))
    target = 1e-3 * np.column_stack(
        (np.sin(7 * v[:, 0]) * np.cos(5 * v[:, 1]), np.cos(9 * v[:, 0] * v[:, 1]))
    )
    cal = fit_local(v, target, F)
    gy, gz = cal.grid
    cmat, order = cal.coefficients, cal.order
    along = rng.uniform(0.0, gz, 300)
    for axis in (0, 1):
        edges = np.arange(1, (gy if axis == 0 else gz)).astype(float)
        c_edge = np.repeat(edges, along.size)
        c_free = np.tile(along, edges.size)
        i_free = np.clip(np.floor(c_free), 0, gz - 1).astype(np.intp)
        lo_i = (c_edge - 1).astype(np.intp)
        hi_i = c_edge.astype(np.intp)
        if axis == 0:
            a = blend(cmat, order, c_edge, c_free, lo_i, i_free, derivative=True)
            b = blend(cmat, order, c_edge, c_free, hi_i, i_free, derivative=True)
        else:
            a = blend(cmat, order, c_free, c_edge, i_free, lo_i, derivative=True)
            b = blend(cmat, order, c_free, c_edge, i_free, hi_i, derivative=True)
        assert a[1] is not None and b[1] is not None
        assert np.max(np.abs(a[0] - b[0])) < 1e-9 * 1e-3  # value jump (surface ~1e-3)
        assert np.max(np.abs(a[1] - b[1])) < 1e-9 * 1e-3  # both slopes
        assert np.max(np.abs(a[1])) > 1e-5  # the slopes are not trivially zero
    # and through the public evaluation: one-sided differences agree at an edge
    x = np.array([[cal.domain.lo[0] + (cal.domain.hi[0] - cal.domain.lo[0]) * 5 / gy, 0.1]])
    eps = 1e-7
    dx = np.array([eps, 0.0])
    left = cal.apply(x - dx) - cal.apply(x - 2 * dx)
    right = cal.apply(x + 2 * dx) - cal.apply(x + dx)
    np.testing.assert_allclose(left / eps, right / eps, atol=1e-7)
    jac = cal.jacobian(x)
    central = (cal.apply(x + dx) - cal.apply(x - dx)) / (2 * eps)
    np.testing.assert_allclose(jac[:, :, 0], central, atol=1e-8)


@pytest.mark.parametrize("order", [1, 2, 3])
def test_weighted_averaging_reproduces_polynomials_of_its_order(order: int) -> None:
    rng = np.random.default_rng(order)
    v = rng.uniform(-0.7, 0.7, (5000, 2))
    p, q = basis_indices(order)
    cy, cz = rng.standard_normal((2, p.size))

    def poly(x: np.ndarray) -> np.ndarray:
        mono = x[:, 0:1] ** p * x[:, 1:2] ** q
        return np.column_stack((mono @ cy, mono @ cz))

    cal = fit_local(v, poly(v), F, weights=rng.uniform(1, 3, (5000, 2)), order=order)
    assert cal.valid.all()
    t = rng.uniform(-0.69, 0.69, (2000, 2))
    np.testing.assert_allclose(cal.apply(t), poly(t), atol=1e-12)


@pytest.mark.parametrize("order", [0, 1, 3, 5])
def test_compiled_local_evaluation_is_blend_bit_for_bit(order: int) -> None:
    """``apply`` (compiled, point by point) gives exactly :func:`blend`'s values: inside
    cells, on every mesh line and corner, on the box's border and beyond it (clamped
    cells), on a grid that is not square."""
    rng = np.random.default_rng(40 + order)
    v = rng.uniform(-0.7, 0.7, (8000, 2))
    target = 1e-3 * np.column_stack((np.sin(7 * v[:, 0]) * v[:, 1], np.cos(5 * v[:, 0] * v[:, 1])))
    cal = fit_local(v, target, F, grid=(7, 5), order=order)
    lo, hi = np.array(cal.domain.lo), np.array(cal.domain.hi)
    lines = np.stack(
        np.meshgrid(np.linspace(lo[0], hi[0], 8), np.linspace(lo[1], hi[1], 6)), -1
    ).reshape(-1, 2)
    beyond = np.array([lo - 0.05, hi + 0.05, [lo[0] - 0.1, hi[1]], [hi[0], lo[1] - 0.1]])
    x = np.vstack([rng.uniform(-0.75, 0.75, (20000, 2)), lines, beyond])
    cy, cz, iy, iz = cal.cells(x)
    expected, _ = blend(cal.coefficients, cal.order, cy, cz, iy, iz)
    np.testing.assert_array_equal(cal.apply(x), expected)
    np.testing.assert_array_equal(cal.apply(x[:1]), expected[:1])
    assert cal.apply(np.zeros((0, 2))).shape == (0, 2)


@pytest.mark.parametrize("order", [0, 1, 2, 25])
def test_compiled_chebyshev_rows_are_the_array_recurrence_bit_for_bit(order: int) -> None:
    """The compiled rows of the global map's evaluation equal the array form of the
    recurrence (one numpy pass per degree) and the table, for a strided input too."""
    x = np.random.default_rng(order).uniform(-1.2, 1.2, (3001, 2))[:, 1]  # a strided view
    ref = np.empty((order + 1, x.size))
    ref[0] = 1.0
    if order >= 1:
        ref[1] = x
    for k in range(2, order + 1):
        ref[k] = 2.0 * x * ref[k - 1] - ref[k - 2]
    rows = chebyshev_rows(x, order)
    np.testing.assert_array_equal(rows, ref)
    np.testing.assert_array_equal(rows, chebyshev_table(x, order).T)
    assert chebyshev_rows(x[:0], order).shape == (order + 1, 0)


def test_local_marks_cells_without_data_out_of_domain() -> None:
    rng = np.random.default_rng(9)
    yz = image_disc(6000, rng)
    v = yz / SCALE  # a disc in voltage space inside the square box
    cal = fit_local(v, yz, F)
    assert not cal.valid.all() and cal.valid.any()
    inside = cal.in_domain(np.array([[0.0, 0.0], [0.69, 0.69]]))
    np.testing.assert_array_equal(inside, [True, False])


def test_local_errors() -> None:
    v = np.zeros((5, 2)) + np.arange(5)[:, None] * [0.1, 0.2]
    with pytest.raises(CalibrationError, match="no mesh point of the 12x12 grid has 30"):
        fit_local(v, v, F)
    with pytest.raises(CalibrationError, match="grid cell counts must be integers"):
        fit_local(v, v, F, grid=(0, 12))
    with pytest.raises(CalibrationError, match="min_points must be >= 10"):
        fit_local(v, v, F, min_points=3)


def test_order_sweep_decreases_to_the_noise(lab: dict[str, np.ndarray]) -> None:
    sweep = order_sweep(lab["v"], lab["yz"], [5, 10, 15, 20], lab["v_val"], lab["yz_val"])
    assert sweep.shape == (4, 2)
    assert np.all(np.diff(sweep.mean(axis=1)) < 0)
    single = rms(fit_chebyshev(lab["v"], lab["yz"], 15, F).apply(lab["v_val"]) - lab["yz_val"])
    assert np.isclose(np.sqrt(np.mean(sweep[2] ** 2)), single, rtol=1e-9)


def test_radial_sigma_fit_recovers_eq_3_27() -> None:
    rng = np.random.default_rng(13)
    r = F * np.sqrt(rng.uniform(0, 1, 40000))
    true = 3.0e-6 + 8.8e-3 * r + 8.0e-2 * r**2
    res = true[:, None] * rng.standard_normal((r.size, 2))
    sig = fit_radial_sigma(r, res, order=2, n_bins=16)
    grid = np.linspace(0.002, F, 5)
    np.testing.assert_allclose(sig(grid), 3.0e-6 + 8.8e-3 * grid + 8.0e-2 * grid**2, rtol=0.05)
    prof = radial_profile(r, res, 8)
    assert prof.n_points.sum() == r.size and np.all(np.diff(prof.r) > 0)
    with pytest.raises(CalibrationError, match="n_bins must exceed the order"):
        fit_radial_sigma(r, res, order=2, n_bins=2)


def test_range_dependent_interpolates_in_inverse_range() -> None:
    rng = np.random.default_rng(17)
    v = rng.uniform(-0.7, 0.7, (600, 2))
    near = fit_chebyshev(v, v * 0.0143 + 1e-4, 3, F)
    far = fit_chebyshev(v, v * 0.0143, 3, F)
    cal = RangeDependentCalibration([2.0, 20.0], [near, far])
    x = v[:4]
    np.testing.assert_allclose(cal.apply(x, 2.0), near.apply(x), atol=1e-15)
    np.testing.assert_allclose(cal.apply(x), far.apply(x), atol=1e-15)  # nominal = far
    np.testing.assert_allclose(cal.apply(x, 1.0), near.apply(x), atol=1e-15)  # clamped
    # 1/ρ halfway between 1/2 and 1/20 → ρ = 2·20·2/22
    mid = 80.0 / 22.0
    np.testing.assert_allclose(cal.apply(x, mid), 0.5 * (near.apply(x) + far.apply(x)), atol=1e-15)
    per_point = cal.apply(x, np.array([2.0, 20.0, mid, 50.0]))
    np.testing.assert_allclose(per_point[1], far.apply(x[1:2])[0], atol=1e-15)
    with pytest.raises(CalibrationError, match="ranges must be positive and increasing"):
        RangeDependentCalibration([20.0, 2.0], [near, far])
    with pytest.raises(CalibrationError, match="range_m must be positive"):
        cal.apply(x, -1.0)
