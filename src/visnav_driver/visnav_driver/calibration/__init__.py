"""Calibration of the VisNav PSD sensor (the seed's Chapter III).

Maps measured normalized voltages ``(V_y, V_z)`` into ideal pin-hole image coordinates
``(ȳ, z̄)`` in metres. Every model is a :class:`Calibration`; calibration files are read
with :func:`load_calibration` and written with :func:`save_calibration`.
"""

from __future__ import annotations

from visnav_driver.calibration.base import (
    DEFAULT_SIGMA_IMAGE,
    Calibration,
    CalibrationError,
    LinearCalibration,
    RadialSigma,
    known_models,
)
from visnav_driver.calibration.io import load_calibration, save_calibration

__all__ = [
    "DEFAULT_SIGMA_IMAGE",
    "Calibration",
    "CalibrationError",
    "LinearCalibration",
    "RadialSigma",
    "known_models",
    "load_calibration",
    "save_calibration",
]
