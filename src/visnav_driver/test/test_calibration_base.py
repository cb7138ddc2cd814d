"""Tests of the calibration interface, the linear map, sigma(r) and the WLS solver."""

from __future__ import annotations

import numpy as np
import pytest
from visnav_driver.calibration import (
    CalibrationError,
    LinearCalibration,
    RadialSigma,
    VoltageDomain,
    weighted_lstsq,
)


def test_linear_map_by_hand() -> None:
    # ȳ = f_y (V_y − V_yo), z̄ = f_z (V_z − V_zo), eq. 3.5–3.6
    cal = LinearCalibration(0.01, (0.02, 0.03), (0.0004, 0.0517))
    yz = cal.apply([[0.1004, 0.0517], [0.0004, -0.9483]])
    np.testing.assert_allclose(yz, [[0.002, 0.0], [0.0, -0.03]], atol=1e-15)
    np.testing.assert_allclose(cal.inverse(yz), [[0.1004, 0.0517], [0.0004, -0.9483]], atol=1e-15)
    assert cal.model_name == "linear"
    assert cal.n_coefficients == 4


def test_line_of_sight_is_eq_2_7() -> None:
    cal = LinearCalibration(0.01, 0.01)
    b, sigma = cal.line_of_sight([[0.0, 0.0], [1.0, 0.0], [0.0, -1.0]])
    s = np.sqrt(0.5)
    # b = (f, −ȳ, −z̄)/|…|: ȳ = 0.01 → 45° toward −y
    np.testing.assert_allclose(b, [[1, 0, 0], [s, -s, 0], [s, 0, s]], atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(b, axis=1), 1.0, atol=1e-15)
    # constant 2e-5 m image sigma: 2e-3 rad on the axis, 2e-5/sqrt(2 f²) at 45°
    np.testing.assert_allclose(sigma, [2e-3, 2e-5 / np.sqrt(2e-4), 2e-5 / np.sqrt(2e-4)])


def test_radial_sigma_is_eq_3_27() -> None:
    sig = RadialSigma((3.0e-6, 8.8e-3, 8.0e-2))
    r = np.array([0.0, 0.001, 0.01])
    np.testing.assert_allclose(sig(r), 3.0e-6 + 8.8e-3 * r + 8.0e-2 * r**2)
    assert RadialSigma.from_dict(sig.to_dict()) == sig
    floored = RadialSigma((-1.0e-3, 0.0), floor=1e-7)
    np.testing.assert_allclose(floored([0.0, 1.0]), [1e-7, 1e-7])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"focal_length": 0.0, "scale": 1.0}, "focal_length must be finite and > 0"),
        ({"focal_length": 0.01, "scale": 0.0}, "scale must be non-zero"),
        ({"focal_length": 0.01, "scale": (1.0, np.nan)}, "scale must be a finite"),
        ({"focal_length": 0.01, "scale": 1.0, "offset": (1.0, 2.0, 3.0)}, "offset must be"),
    ],
)
def test_linear_rejects_bad_settings(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(CalibrationError, match=match):
        LinearCalibration(**kwargs)  # type: ignore[arg-type]


def test_apply_rejects_bad_voltages() -> None:
    cal = LinearCalibration(0.01, 0.01)
    with pytest.raises(CalibrationError, match=r"shape \(N, 2\), got shape \(3,\)"):
        cal.apply([1.0, 2.0, 3.0])
    with pytest.raises(CalibrationError, match="must be finite, got row"):
        cal.apply([[0.0, np.nan]])
    with pytest.raises(CalibrationError, match="image radius r must be finite and >= 0"):
        cal.sigma_los([-1.0])
    with pytest.raises(CalibrationError, match="sigma\\(r\\) coefficients"):
        RadialSigma(())


def test_weighted_lstsq_matches_scaled_lstsq() -> None:
    rng = np.random.default_rng(4)
    H = rng.standard_normal((200, 7))
    g = rng.standard_normal((200, 2))
    w = rng.uniform(0.5, 4.0, 200)
    x = weighted_lstsq(H, g, w)
    ref = np.linalg.lstsq(H * np.sqrt(w)[:, None], g * np.sqrt(w)[:, None], rcond=None)[0]
    np.testing.assert_allclose(x, ref, rtol=1e-11, atol=1e-13)
    # the weighted residual is orthogonal to the weighted columns
    np.testing.assert_allclose(H.T @ (w[:, None] * (g - H @ x)), 0.0, atol=1e-10)


def test_weighted_lstsq_errors() -> None:
    with pytest.raises(CalibrationError, match="at least as many points as coefficients"):
        weighted_lstsq(np.ones((2, 3)), np.ones(2))
    with pytest.raises(CalibrationError, match="weights must be"):
        weighted_lstsq(np.ones((3, 1)), np.ones(3), [1.0, -1.0, 1.0])
    with pytest.raises(CalibrationError, match="least squares needs H"):
        weighted_lstsq(np.ones((3, 1)), np.ones(4))


def test_voltage_domain_scaling() -> None:
    dom = VoltageDomain((-0.5, 0.0), (1.5, 2.0))
    u = dom.to_unit(np.array([[-0.5, 0.0], [1.5, 2.0], [0.5, 1.0]]))
    np.testing.assert_allclose(u, [[-1, -1], [1, 1], [0, 0]])
    np.testing.assert_array_equal(dom.contains(np.array([[0.0, 1.0], [2.0, 1.0]])), [True, False])
    assert VoltageDomain.from_dict(dom.to_dict()) == dom
    with pytest.raises(CalibrationError, match="must exceed lo"):
        VoltageDomain((0.0, 0.0), (1.0, 0.0))
