"""The raw PSD layer: image point → normalized voltages through a *true* distortion.

Public API::

    ideal_voltages(yz, f, full_scale=0.7, fov_half_angle=π/4) -> v̄ (..., 2)   # eq. 3.5-3.6
    image_from_ideal_voltages(v, f, full_scale=0.7, fov_half_angle=π/4) -> yz (..., 2)
    TrueDistortion(psd, f, fov_half_angle)        # or TrueDistortion.from_scenario(sc)
        .voltages(yz) -> (N, 2) normalized voltages (v_y, v_z)
        .voltage_sigma(yz) -> (N,) voltage-noise 1-sigma
        .arrays() -> DistortionArrays                 # its numbers, for a compiled map
    terminal_voltages(v_y, v_z, level, full_scale_volts=10.0) -> (N, 4)
        V_left, V_right, V_up, V_down                  # consistent with eq. 2.11
    normalized_from_terminals(V) -> (v_y, v_z)         # eq. 2.11

The ideal linear map (eq. 3.5–3.6, ``ȳ' = f_y V̄_y``) uses ``f_y = f_z = f tan(θ_fov) /
full_scale``, so the field-of-view edge lands on ``|V̄| = full_scale`` (the seed's
voltage range is about ±0.7).

The true map (what the real sensor does, and what calibration has to undo), applied to
an ideal image point ``(ȳ, z̄)`` in m:

1. fisheye lens: radial image distance ``f tan θ`` becomes ``f ((1 − κ) tan θ + κ θ)``;
2. ideal linear map to voltage units ``u`` (eq. 3.5–3.6);
3. PSD non-linearity growing toward the edge: ``u ← u (1 + k1 ρ² + k2 ρ⁴)``,
   ``ρ = |u| / full_scale``;
4. axis gains and cross-coupling: ``V̄ = [[g_y, c_yz], [c_zy, g_z]] u``;
5. fine structure: ``V̄_axis += Σ a (E(u) sin(k·u + φ) − E(0) sin φ)``, each term either
   over the whole field (``E = 1``) or localized by a Gaussian envelope
   ``E(u) = exp(−|u − c|² / (2 w²))``. The shipped sensor has localized defects in the
   central region (seed §3.4: the two-step model corrects "the systematic distortion
   ... at the central region of the PSD" the global map cannot capture), narrow enough
   to escape a 25th-order global map, plus two intermediate-scale field-wide ripples
   that only orders of about 20 and above resolve (the sweep of Figures 18–19). Every
   term is zero at the centre, so the optical centre stays at the offset;
6. optical-centre offset: ``V = V̄ + (V_yo, V_zo)`` (seed: 0.0004, 0.0517).

Voltage noise: ``σ_V = σ_c (1 + (ratio − 1) ρ_i²)`` with ``ρ_i`` the ideal normalized
radius (0 at the centre, 1 at the field-of-view edge), so it grows ``ratio`` (≈3×) from
centre to edge (seed Figures 11, 15–16).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from visnav_sim.errors import SensorModelError
from visnav_sim.scenario import PsdSettings, Scenario

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "DistortionArrays",
    "TrueDistortion",
    "ideal_voltages",
    "image_from_ideal_voltages",
    "normalized_from_terminals",
    "terminal_voltages",
]


def _pairs(x: npt.ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != 2:
        raise SensorModelError(f"{name} must have a last axis of 2, got shape {arr.shape!r}")
    return arr


def _scale(f: float, full_scale: float, fov_half_angle: float) -> float:
    if f <= 0.0 or full_scale <= 0.0 or not 0.0 < fov_half_angle < math.pi / 2:
        raise SensorModelError(
            f"need f > 0, full_scale > 0, 0 < fov < pi/2; got {f!r}, {full_scale!r}, "
            f"{fov_half_angle!r}"
        )
    return f * math.tan(fov_half_angle) / full_scale


def ideal_voltages(
    yz: npt.ArrayLike, f: float, full_scale: float = 0.7, fov_half_angle: float = math.pi / 4
) -> FloatArray:
    """Ideal (distortion-free, offset-free) normalized voltages ``V̄ = ȳ / f_y`` (eq. 3.5–3.6).

    Args:
        yz: (..., 2) image coordinates relative to the optical centre, m.
        f: focal length, m.
        full_scale: ``|V̄|`` at the field-of-view edge.
        fov_half_angle: field-of-view half-angle, rad.
    """
    return _pairs(yz, "yz") / _scale(f, full_scale, fov_half_angle)


def image_from_ideal_voltages(
    v: npt.ArrayLike, f: float, full_scale: float = 0.7, fov_half_angle: float = math.pi / 4
) -> FloatArray:
    """Inverse of :func:`ideal_voltages`: ``ȳ' = f_y V̄_y`` (eq. 3.5–3.6), (..., 2) m."""
    return _pairs(v, "v") * _scale(f, full_scale, fov_half_angle)


class DistortionArrays(NamedTuple):
    """The numbers of a :class:`TrueDistortion` (:meth:`TrueDistortion.arrays`).

    Attributes:
        f: focal length, m. kappa: fisheye fraction. fy: image radius at voltage 1, m.
        fs2: full_scale². k1, k2: radial terms. mix_t: (2, 2) transposed gain and
        coupling. rip_k_t: (2, R) transposed wavenumbers. rip_phase, rip_amp: (R,).
        rip_centre: (R, 2). rip_w2x2: (R,) ``2 w²``. rip_at_zero: (R,) the ripples'
        value at the centre. rip_on_y, rip_on_z: (R,) 1.0 for a ripple on that axis.
        offset: (2,). sigma_center: voltage-noise 1-sigma at the centre.
        sigma_edge: ``sigma_edge_ratio − 1``.
    """

    f: float
    kappa: float
    fy: float
    fs2: float
    k1: float
    k2: float
    mix_t: FloatArray
    rip_k_t: FloatArray
    rip_phase: FloatArray
    rip_amp: FloatArray
    rip_centre: FloatArray
    rip_w2x2: FloatArray
    rip_at_zero: FloatArray
    rip_on_y: FloatArray
    rip_on_z: FloatArray
    offset: FloatArray
    sigma_center: float
    sigma_edge: float


class TrueDistortion:
    """The true image → voltage map of one sensor (see the module docstring).

    Args:
        psd: distortion parameters (from the scenario's ``psd`` section).
        f: focal length, m.
        fov_half_angle: field-of-view half-angle, rad.
    """

    def __init__(self, psd: PsdSettings, f: float, fov_half_angle: float) -> None:
        self.psd = psd
        self.f = float(f)
        self.fov_half_angle = float(fov_half_angle)
        self._fy = _scale(self.f, psd.full_scale, self.fov_half_angle)
        g_y, g_z = psd.gain
        c_yz, c_zy = psd.cross_coupling
        self._mix = np.array([[g_y, c_yz], [c_zy, g_z]])
        self._offset = np.asarray(psd.offset, dtype=np.float64)
        rip = psd.ripples
        self._rip_amp = np.array([r.amplitude for r in rip], dtype=np.float64)
        self._rip_k = np.array([r.wavenumber for r in rip], dtype=np.float64).reshape(-1, 2)
        self._rip_phase = np.array([r.phase for r in rip], dtype=np.float64)
        self._rip_axis = np.array([r.axis for r in rip], dtype=np.int64)
        self._rip_centre = np.array([r.centre for r in rip], dtype=np.float64).reshape(-1, 2)
        widths = [math.inf if r.width is None else r.width for r in rip]
        self._rip_width = np.array(widths, dtype=np.float64)
        if np.any(self._rip_width <= 0.0):
            raise SensorModelError(f"ripple widths must be > 0, got {widths!r}")
        self._rip_at_zero = self.envelope(np.zeros(2)) * np.sin(self._rip_phase)
        self._rip_on_axis = [self._rip_axis == ax for ax in (0, 1)]
        self._mix_t = self._mix.T
        self._rip_k_t = self._rip_k.T

    def arrays(self) -> DistortionArrays:
        """The map's numbers as :meth:`voltages` uses them, for a compiled evaluation
        (:mod:`visnav_sim.measure_kernels`)."""
        return DistortionArrays(
            self.f, float(self.psd.fisheye), self._fy, self.psd.full_scale**2,
            float(self.psd.radial[0]), float(self.psd.radial[1]), self._mix_t,
            self._rip_k_t, self._rip_phase, self._rip_amp,
            np.ascontiguousarray(self._rip_centre), 2.0 * self._rip_width**2,
            np.asarray(self._rip_at_zero, dtype=np.float64),
            self._rip_on_axis[0].astype(np.float64), self._rip_on_axis[1].astype(np.float64),
            self._offset, float(self.psd.sigma_center), self.psd.sigma_edge_ratio - 1.0,
        )

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> TrueDistortion:
        """The distortion of ``scenario`` (its ``psd`` section and sensor geometry)."""
        return cls(scenario.psd, scenario.sensor.focal_length, scenario.sensor.fov_half_angle)

    def lens(self, yz: npt.ArrayLike) -> FloatArray:
        """Fisheye lens (step 1): ideal image points (..., 2) m → lens image points (..., 2) m."""
        q = _pairs(yz, "yz")
        r = np.linalg.norm(q, axis=-1, keepdims=True)
        theta = np.arctan2(r, self.f)
        kappa = self.psd.fisheye
        with np.errstate(invalid="ignore", divide="ignore"):
            # r_lens / r = (1 - κ) + κ θ / tan θ, → 1 at the centre.
            ratio = np.where(r > 0.0, (1.0 - kappa) + kappa * theta * self.f / r, 1.0)
        return np.asarray(q * ratio, dtype=np.float64)

    def voltages(self, yz: npt.ArrayLike) -> FloatArray:
        """Noise-free normalized voltages (v_y, v_z), (..., 2), of ideal image points (..., 2) m."""
        u = self.lens(yz) / self._fy
        rho2 = np.sum(u * u, axis=-1, keepdims=True) / self.psd.full_scale**2
        k1, k2 = self.psd.radial
        u = u * (1.0 + k1 * rho2 + k2 * rho2 * rho2)
        v = u @ self._mix_t
        if self._rip_amp.size:
            phase = u @ self._rip_k_t + self._rip_phase  # (..., R)
            terms = self._rip_amp * (self.envelope(u) * np.sin(phase) - self._rip_at_zero)
            v = v + np.stack(
                [np.sum(terms * on_axis, axis=-1) for on_axis in self._rip_on_axis], axis=-1
            )
        return np.asarray(v + self._offset, dtype=np.float64)

    def envelope(self, u: npt.ArrayLike) -> FloatArray:
        """Envelopes ``E`` (..., R) of the R ripples at distorted voltages ``u`` (..., 2).

        1 for a field-wide ripple, ``exp(−|u − c|² / (2 w²))`` for a localized one.
        """
        uu = _pairs(u, "u")
        d2 = np.sum((uu[..., None, :] - self._rip_centre) ** 2, axis=-1)  # (..., R)
        return np.asarray(np.exp(-d2 / (2.0 * self._rip_width**2)), dtype=np.float64)

    def voltage_sigma(self, yz: npt.ArrayLike) -> FloatArray:
        """Voltage-noise 1-sigma (...,) of ideal image points (..., 2) m (same on both axes)."""
        u = _pairs(yz, "yz") / self._fy
        rho2 = np.sum(u * u, axis=-1) / self.psd.full_scale**2
        return np.asarray(
            self.psd.sigma_center * (1.0 + (self.psd.sigma_edge_ratio - 1.0) * rho2),
            dtype=np.float64,
        )


def terminal_voltages(
    v_y: npt.ArrayLike, v_z: npt.ArrayLike, level: npt.ArrayLike, full_scale_volts: float = 10.0
) -> FloatArray:
    """The four PSD terminal voltages of normalized voltages and a received level.

    Each terminal pair carries the whole signal: ``V_right + V_left = V_up + V_down =
    level · full_scale_volts``, split so that eq. 2.11 returns ``(v_y, v_z)``:
    ``V_right = S (1 + v_y) / 2``, ``V_left = S (1 − v_y) / 2`` (likewise up/down).

    Args:
        v_y, v_z: (N,) normalized voltages, in [−1, 1].
        level: (N,) received level, fraction of saturation, > 0.
        full_scale_volts: pair sum at saturation, V.

    Returns:
        (N, 4) ``V_left, V_right, V_up, V_down`` in V.

    Raises:
        SensorModelError: |v| > 1, level <= 0, or shapes disagree.
    """
    vy, vz, lv = np.broadcast_arrays(
        np.asarray(v_y, dtype=np.float64),
        np.asarray(v_z, dtype=np.float64),
        np.asarray(level, dtype=np.float64),
    )
    if np.any(np.abs(vy) > 1.0) or np.any(np.abs(vz) > 1.0):
        raise SensorModelError(
            f"normalized voltages must lie in [-1, 1], got max |v| "
            f"{float(max(np.abs(vy).max(initial=0), np.abs(vz).max(initial=0)))!r}"
        )
    if np.any(lv <= 0.0):
        raise SensorModelError(f"level must be > 0, got min {float(lv.min())!r}")
    S = lv * full_scale_volts
    return np.stack(
        [S * (1.0 - vy) / 2.0, S * (1.0 + vy) / 2.0, S * (1.0 + vz) / 2.0, S * (1.0 - vz) / 2.0],
        axis=-1,
    )


def normalized_from_terminals(V: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Eq. 2.11: ``v_y = (V_right − V_left)/(V_right + V_left)``, likewise v_z, from (N, 4).

    Raises:
        SensorModelError: wrong shape or a zero pair sum.
    """
    VV = np.asarray(V, dtype=np.float64)
    if VV.ndim == 0 or VV.shape[-1] != 4:
        raise SensorModelError(f"terminal voltages must have a last axis of 4, got {VV.shape!r}")
    L, R, U, D = VV[..., 0], VV[..., 1], VV[..., 2], VV[..., 3]
    if np.any(R + L <= 0.0) or np.any(U + D <= 0.0):
        raise SensorModelError("terminal pair sums must be > 0")
    return (R - L) / (R + L), (U - D) / (U + D)
