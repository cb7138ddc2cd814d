"""Calibration of the VisNav PSD sensor (the seed's Chapter III).

Maps measured normalized voltages ``(V_y, V_z)`` into ideal pin-hole image coordinates
``(ȳ, z̄)`` in metres. Every model is a :class:`Calibration`; calibration files are read
with :func:`load_calibration` and written with :func:`save_calibration`.

Models: :class:`LinearCalibration` (eq. 3.5–3.6), :class:`TraditionalCalibration`
(eq. 3.1–3.6), :class:`ChebyshevCalibration` (eq. 3.7–3.21), :class:`LocalCalibration`
(§3.3), :class:`TwoStepCalibration` (§3.4) and :class:`RangeDependentCalibration` (§3.5);
``σ(r)`` (eq. 3.27) is a :class:`RadialSigma`, fitted by :func:`fit_radial_sigma`.
"""

from __future__ import annotations

from visnav_driver.calibration.base import (
    DEFAULT_SIGMA_IMAGE,
    Calibration,
    CalibrationError,
    LinearCalibration,
    RadialSigma,
    VoltageDomain,
    known_models,
    weighted_lstsq,
)
from visnav_driver.calibration.chebyshev import ChebyshevCalibration, fit_chebyshev, order_sweep
from visnav_driver.calibration.io import load_calibration, save_calibration
from visnav_driver.calibration.local import LocalCalibration, fit_local
from visnav_driver.calibration.range_dependent import RangeDependentCalibration
from visnav_driver.calibration.sigma_model import fit_radial_sigma, radial_profile
from visnav_driver.calibration.traditional import (
    TraditionalCalibration,
    fit_linear,
    fit_traditional,
)
from visnav_driver.calibration.two_step import TwoStepCalibration, fit_two_step

__all__ = [
    "DEFAULT_SIGMA_IMAGE",
    "Calibration",
    "CalibrationError",
    "ChebyshevCalibration",
    "LinearCalibration",
    "LocalCalibration",
    "RadialSigma",
    "RangeDependentCalibration",
    "TraditionalCalibration",
    "TwoStepCalibration",
    "VoltageDomain",
    "fit_chebyshev",
    "fit_linear",
    "fit_local",
    "fit_radial_sigma",
    "fit_traditional",
    "fit_two_step",
    "known_models",
    "load_calibration",
    "order_sweep",
    "radial_profile",
    "save_calibration",
    "weighted_lstsq",
]
