"""Radius-dependent calibration accuracy ``σ(r)`` (seed §3.5, eq. 3.27, Figure 27).

The validation residuals of a calibration grow with the distance ``r`` of the
calibrated image from the optical centre. They are binned by ``r``; each bin's
per-axis RMS ``σ_b = sqrt(mean((Δȳ² + Δz̄²) / 2))`` is one sample of ``σ(r_b)``, and a
polynomial (second order in the seed)::

    σ(r) = c₀ + c₁ r + c₂ r²                              (3.27)

is fitted through the bins by weighted least squares (SVD of ``W^½ H``), each bin
weighted by its point count over ``σ_b²`` (its relative precision). The driver turns it
into an angular sigma per LOS with
:meth:`~visnav_driver.calibration.base.Calibration.sigma_los`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from visnav_driver.calibration.base import (
    CalibrationError,
    FloatArray,
    RadialSigma,
    as_voltages,
    weighted_lstsq,
)


class RadialProfile(NamedTuple):
    """Binned residual statistics against image radius.

    Attributes:
        r: ``(B,)`` mean radius of each bin, m.
        rms: ``(B,)`` per-axis RMS residual of each bin, m.
        n_points: ``(B,)`` points per bin.
    """

    r: FloatArray
    rms: FloatArray
    n_points: FloatArray


def radial_profile(r: ArrayLike, residuals: ArrayLike, n_bins: int = 12) -> RadialProfile:
    """Bin residuals by image radius into ``n_bins`` equal-count bins.

    Args:
        r: ``(N,)`` image radius of each point, m.
        residuals: ``(N, 2)`` calibration errors ``(Δȳ, Δz̄)``, m.
        n_bins: Number of bins (>= 1, <= N).

    Raises:
        CalibrationError: Shapes disagree or too few points.
    """
    rr = np.asarray(r, dtype=np.float64)
    res = as_voltages(residuals, "residuals")
    if rr.shape != (res.shape[0],) or not np.all(np.isfinite(rr)):
        raise CalibrationError(
            f"r must be finite with shape ({res.shape[0]},), got shape {rr.shape!r}"
        )
    if isinstance(n_bins, bool) or not 1 <= int(n_bins) <= rr.size:
        raise CalibrationError(f"n_bins must be in 1..{rr.size}, got {n_bins!r}")
    order = np.argsort(rr, kind="stable")
    groups = np.array_split(order, int(n_bins))
    e2 = 0.5 * np.sum(res * res, axis=1)
    return RadialProfile(
        np.array([rr[g].mean() for g in groups]),
        np.array([np.sqrt(e2[g].mean()) for g in groups]),
        np.array([float(g.size) for g in groups]),
    )


def fit_radial_sigma(
    r: ArrayLike, residuals: ArrayLike, order: int = 2, n_bins: int = 12
) -> RadialSigma:
    """Fit ``σ(r)`` (eq. 3.27) to binned validation residuals.

    Args:
        r: ``(N,)`` image radius of each validation point, m.
        residuals: ``(N, 2)`` calibration errors, m.
        order: Polynomial degree (2 in the seed).
        n_bins: Number of equal-count radius bins (> order).

    Returns:
        The fitted :class:`~visnav_driver.calibration.base.RadialSigma`.

    Raises:
        CalibrationError: Fewer bins than coefficients, bad shapes.
    """
    if isinstance(order, bool) or not 0 <= int(order) <= 6:
        raise CalibrationError(f"sigma(r) order must be in 0..6, got {order!r}")
    if int(n_bins) <= int(order):
        raise CalibrationError(f"n_bins must exceed the order {order!r}, got {n_bins!r}")
    prof = radial_profile(r, residuals, n_bins)
    H = np.vander(prof.r, int(order) + 1, increasing=True)
    w = prof.n_points / np.maximum(prof.rms, 1e-300) ** 2
    coeffs = weighted_lstsq(H, prof.rms, w)
    return RadialSigma(tuple(float(c) for c in coeffs), floor=float(0.1 * prof.rms.min()) or 1e-9)
