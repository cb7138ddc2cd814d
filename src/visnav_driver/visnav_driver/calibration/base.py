"""Calibration interface: normalized PSD voltages → ideal pin-hole image coordinates.

The seed's calibration (Chapter III) maps the measured normalized voltages
``(V_y, V_z)`` (eq. 2.11, dimensionless, roughly ±0.7 over the ±45° field) into the
ideal image coordinates ``(ȳ, z̄)`` (m, displacements from the optical centre in the
image plane, sensor frame) that obey the co-linearity equations 2.5–2.6. The line of
sight then follows from eq. 2.7::

    b = (f, -ȳ, -z̄) / sqrt(f² + ȳ² + z̄²)

Every model is a :class:`Calibration`. The ideal, distortion-free sensor is the linear
map of eq. 3.5–3.6, :class:`LinearCalibration`::

    ȳ' = f_y (V_y - V_yo),    z̄' = f_z (V_z - V_zo)

Each calibration also carries the radius-dependent image-plane noise ``σ(r)`` of
eq. 3.27 (:class:`RadialSigma`, metres as a polynomial of the image radius ``r`` in
metres). :meth:`Calibration.sigma_los` converts it into the 1-sigma angular noise of
the unit line-of-sight vector (rad) that the driver attaches to each LOS: an image
displacement ``δ`` at radius ``r`` turns ``b`` by at most ``δ / sqrt(f² + r²)`` (the
tangential direction; the radial one is smaller by ``f / sqrt(f² + r²)``), and the
conservative, tangential value is used.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

#: Image-plane 1-sigma (m) used when nothing better is known: the seed's ≈ 2e-5 m at the
#: edge of the field (one part in 1000 of the field of view, §3.5).
DEFAULT_SIGMA_IMAGE = 2.0e-5

_REGISTRY: dict[str, type[Calibration]] = {}


class CalibrationError(ValueError):
    """A calibration cannot be built, fitted, applied, read or written.

    Messages name the offending value (``{value!r}``); causes are chained.
    """


def as_voltages(v: ArrayLike, name: str = "v") -> FloatArray:
    """Validate an ``(N, 2)`` array of finite values and return it as float64.

    Args:
        v: Array-like ``(N, 2)``; a single ``(2,)`` pair is accepted as ``(1, 2)``.
        name: Name used in the error message.

    Returns:
        ``(N, 2)`` float64 array (a copy only when a conversion is needed).

    Raises:
        CalibrationError: Wrong shape or non-finite entries.
    """
    try:
        arr = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise CalibrationError(f"{name} must be a numeric (N, 2) array, got {v!r}") from err
    if arr.ndim == 1 and arr.shape == (2,):
        arr = arr.reshape(1, 2)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise CalibrationError(f"{name} must have shape (N, 2), got shape {arr.shape!r}")
    if not np.all(np.isfinite(arr)):
        bad = arr[~np.all(np.isfinite(arr), axis=1)][0]
        raise CalibrationError(f"{name} must be finite, got row {bad!r}")
    return arr


def _as_radius(r: ArrayLike) -> FloatArray:
    try:
        arr = np.asarray(r, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise CalibrationError(f"image radius r must be numeric, got {r!r}") from err
    if arr.ndim > 1:
        raise CalibrationError(f"image radius r must have shape (N,), got {arr.shape!r}")
    arr = np.atleast_1d(arr)
    if not np.all(np.isfinite(arr)) or np.any(arr < 0.0):
        bad = arr[~(np.isfinite(arr) & (arr >= 0.0))][0]
        raise CalibrationError(f"image radius r must be finite and >= 0 m, got {bad!r}")
    return arr


def check_positive(value: float, name: str) -> float:
    """Return ``value`` as a float if it is finite and > 0.

    Raises:
        CalibrationError: ``value`` is not a finite positive number.
    """
    try:
        x = float(value)
    except (TypeError, ValueError) as err:
        raise CalibrationError(f"{name} must be a positive number, got {value!r}") from err
    if not math.isfinite(x) or x <= 0.0:
        raise CalibrationError(f"{name} must be finite and > 0, got {value!r}")
    return x


@dataclass(frozen=True)
class RadialSigma:
    """Image-plane 1-sigma as a polynomial of the image radius (eq. 3.27).

    ``σ(r) = c₀ + c₁ r + c₂ r² + …`` with ``σ`` in metres and ``r = sqrt(ȳ² + z̄²)`` in
    metres. The seed's fit is ``(3.0e-6, 8.8e-3, 8.0e-2)``. Values are floored at
    ``floor`` so that a fitted polynomial never yields a non-positive sigma.

    Attributes:
        coefficients: ``(c₀, c₁, …)``, units m, 1, 1/m, …
        floor: Smallest sigma returned, m (> 0).
    """

    coefficients: tuple[float, ...]
    floor: float = 1.0e-9

    def __post_init__(self) -> None:
        coeffs = tuple(float(c) for c in self.coefficients)
        if not coeffs or not all(math.isfinite(c) for c in coeffs):
            raise CalibrationError(
                f"sigma(r) coefficients must be a non-empty finite sequence, "
                f"got {self.coefficients!r}"
            )
        object.__setattr__(self, "coefficients", coeffs)
        object.__setattr__(self, "floor", check_positive(self.floor, "sigma(r) floor"))

    @classmethod
    def constant(cls, sigma_image: float) -> RadialSigma:
        """A constant image-plane sigma ``sigma_image`` (m, > 0)."""
        return cls((check_positive(sigma_image, "sigma_image"),))

    def __call__(self, r: ArrayLike) -> FloatArray:
        """Image-plane sigma ``(N,)`` in metres at image radii ``r`` ``(N,)`` in metres."""
        rr = _as_radius(r)
        out = np.zeros_like(rr)
        for c in reversed(self.coefficients):  # Horner over the few coefficients
            out = out * rr + c
        return np.maximum(out, self.floor)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form: ``{"coefficients": [...], "floor": ...}``."""
        return {"coefficients": list(self.coefficients), "floor": self.floor}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RadialSigma:
        """Inverse of :meth:`to_dict`.

        Raises:
            CalibrationError: Missing or malformed entries.
        """
        if not isinstance(data, Mapping) or "coefficients" not in data:
            raise CalibrationError(f"sigma entry must hold 'coefficients', got {data!r}")
        coeffs = data["coefficients"]
        if not isinstance(coeffs, list) or not all(
            isinstance(c, int | float) and not isinstance(c, bool) for c in coeffs
        ):
            raise CalibrationError(f"sigma coefficients must be a list of numbers, got {coeffs!r}")
        floor = data.get("floor", 1.0e-9)
        if not isinstance(floor, int | float) or isinstance(floor, bool):
            raise CalibrationError(f"sigma floor must be a number, got {floor!r}")
        return cls(tuple(float(c) for c in coeffs), float(floor))


class Calibration(ABC):
    """A fitted map from normalized voltages to ideal image coordinates.

    Subclasses set the class attribute ``model`` (the name written in calibration files)
    and implement :meth:`apply`, :meth:`params` and :meth:`from_params`.

    Args:
        focal_length: Effective focal length ``f``, m (> 0).
        sigma: Image-plane noise model ``σ(r)`` (eq. 3.27).
        provenance: Free-form string metadata (data set, date, tool version), written
            to the calibration file.
    """

    model: ClassVar[str] = ""

    def __init__(
        self,
        focal_length: float,
        sigma: RadialSigma | None = None,
        provenance: Mapping[str, str] | None = None,
    ) -> None:
        self._focal_length = check_positive(focal_length, "focal_length")
        self._sigma = sigma if sigma is not None else RadialSigma.constant(DEFAULT_SIGMA_IMAGE)
        if not isinstance(self._sigma, RadialSigma):
            raise CalibrationError(f"sigma must be a RadialSigma, got {sigma!r}")
        self._provenance = {str(k): str(v) for k, v in (provenance or {}).items()}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if cls.model:
            _REGISTRY[cls.model] = cls

    @property
    def focal_length(self) -> float:
        """Effective focal length ``f``, m."""
        return self._focal_length

    @property
    def model_name(self) -> str:
        """The model's name as written in calibration files (e.g. ``"chebyshev"``)."""
        return self.model

    @property
    def sigma(self) -> RadialSigma:
        """Image-plane noise model ``σ(r)`` (m of m)."""
        return self._sigma

    @property
    def provenance(self) -> dict[str, str]:
        """Copy of the provenance metadata."""
        return dict(self._provenance)

    @property
    def n_coefficients(self) -> int:
        """Number of fitted coefficients of the map (both axes)."""
        return 0

    @abstractmethod
    def apply(self, v: ArrayLike) -> FloatArray:
        """Map normalized voltages to ideal image coordinates.

        Args:
            v: ``(N, 2)`` normalized voltages ``(V_y, V_z)`` (eq. 2.11), dimensionless.

        Returns:
            ``(N, 2)`` ideal image coordinates ``(ȳ, z̄)``, m, image plane (sensor frame).

        Raises:
            CalibrationError: ``v`` is not a finite ``(N, 2)`` array.
        """

    @abstractmethod
    def params(self) -> dict[str, Any]:
        """The model-specific body of the calibration file (JSON-ready)."""

    @classmethod
    @abstractmethod
    def from_params(
        cls,
        params: Mapping[str, Any],
        focal_length: float,
        sigma: RadialSigma,
        provenance: Mapping[str, str],
    ) -> Calibration:
        """Rebuild the model from :meth:`params` output.

        Raises:
            CalibrationError: The body is malformed or inconsistent.
        """

    def in_domain(self, v: ArrayLike) -> NDArray[np.bool_]:
        """``(N,)`` True where ``v`` lies inside the voltage domain the model was fitted on.

        The default (linear map) is valid everywhere.
        """
        return np.ones(as_voltages(v).shape[0], dtype=bool)

    def sigma_image(self, r: ArrayLike) -> FloatArray:
        """Image-plane 1-sigma ``(N,)`` in m at image radii ``r`` ``(N,)`` in m (eq. 3.27)."""
        return self._sigma(r)

    def sigma_los(self, r: ArrayLike) -> FloatArray:
        """Angular 1-sigma of the unit LOS ``(N,)`` in rad at image radii ``r`` ``(N,)`` in m.

        ``σ_los = σ(r) / sqrt(f² + r²)`` (tangential, conservative; see module docstring).
        """
        rr = _as_radius(r)
        return self._sigma(rr) / np.sqrt(self._focal_length**2 + rr**2)

    def line_of_sight(self, v: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Calibrated unit LOS vectors and their angular sigma.

        Args:
            v: ``(N, 2)`` normalized voltages.

        Returns:
            ``(b, sigma)``: ``b`` ``(N, 3)`` unit vectors in the sensor frame (eq. 2.7),
            ``sigma`` ``(N,)`` rad.
        """
        yz = self.apply(v)
        f = self._focal_length
        b = np.column_stack((np.full(yz.shape[0], f), -yz[:, 0], -yz[:, 1]))
        norm = np.sqrt(f * f + np.sum(yz * yz, axis=1))
        return b / norm[:, None], self.sigma_los(np.hypot(yz[:, 0], yz[:, 1]))

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(model={self.model!r}, f={self._focal_length!r}, "
            f"coefficients={self.n_coefficients})"
        )


def model_class(name: str) -> type[Calibration]:
    """The :class:`Calibration` subclass registered under ``name``.

    Raises:
        CalibrationError: No model of that name is known.
    """
    try:
        return _REGISTRY[name]
    except KeyError as err:
        raise CalibrationError(
            f"unknown calibration model {name!r}; known: {sorted(_REGISTRY)!r}"
        ) from err


def known_models() -> tuple[str, ...]:
    """Names of every registered calibration model, sorted."""
    return tuple(sorted(_REGISTRY))


def _pair(value: float | tuple[float, float] | ArrayLike, name: str) -> tuple[float, float]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.array([arr, arr])
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise CalibrationError(f"{name} must be a finite number or pair, got {value!r}")
    return float(arr[0]), float(arr[1])


def get_number(params: Mapping[str, Any], key: str) -> float:
    """``params[key]`` as a finite float.

    Raises:
        CalibrationError: Missing key or not a finite number.
    """
    if key not in params:
        raise CalibrationError(f"calibration parameters lack {key!r}")
    value = params[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise CalibrationError(f"calibration parameter {key!r} must be a number, got {value!r}")
    return float(value)


def get_integer(params: Mapping[str, Any], key: str) -> int:
    """``params[key]`` as an integer (an integral float such as ``25.0`` is accepted).

    Raises:
        CalibrationError: Missing key, not a number, or not integral.
    """
    value = get_number(params, key)
    if value != int(value):
        raise CalibrationError(f"{key!r} must be an integer, got {value!r}")
    return int(value)


def get_array(params: Mapping[str, Any], key: str, shape: tuple[int, ...]) -> FloatArray:
    """``params[key]`` (nested lists) as a finite float64 array of exactly ``shape``.

    Raises:
        CalibrationError: Missing key, wrong shape or non-finite values.
    """
    if key not in params:
        raise CalibrationError(f"calibration parameters lack {key!r}")
    try:
        arr = np.asarray(params[key], dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise CalibrationError(f"calibration parameter {key!r} is not numeric") from err
    if arr.shape != shape:
        raise CalibrationError(
            f"calibration parameter {key!r} must have shape {shape!r}, got {arr.shape!r}"
        )
    if not np.all(np.isfinite(arr)):
        raise CalibrationError(f"calibration parameter {key!r} holds non-finite values")
    return arr


class LinearCalibration(Calibration):
    """The ideal, distortion-free map of eq. 3.5–3.6.

    ``ȳ = f_y (V_y − V_yo)``, ``z̄ = f_z (V_z − V_zo)``.

    Args:
        focal_length: Effective focal length ``f``, m.
        scale: ``f_y, f_z`` in m per unit normalized voltage (a single float for both).
        offset: Optical centre in voltage space ``(V_yo, V_zo)``, dimensionless.
        sigma: Image-plane noise; constant :data:`DEFAULT_SIGMA_IMAGE` by default.
        provenance: Metadata.
    """

    model: ClassVar[str] = "linear"

    def __init__(
        self,
        focal_length: float,
        scale: float | tuple[float, float],
        offset: tuple[float, float] = (0.0, 0.0),
        sigma: RadialSigma | None = None,
        provenance: Mapping[str, str] | None = None,
    ) -> None:
        super().__init__(focal_length, sigma, provenance)
        fy, fz = _pair(scale, "scale")
        if fy == 0.0 or fz == 0.0:
            raise CalibrationError(f"scale must be non-zero, got {scale!r}")
        self.scale: tuple[float, float] = (fy, fz)
        self.offset: tuple[float, float] = _pair(offset, "offset")
        self._scale = np.array(self.scale)
        self._offset = np.array(self.offset)

    @property
    def n_coefficients(self) -> int:
        """Four: ``f_y, f_z, V_yo, V_zo``."""
        return 4

    def apply(self, v: ArrayLike) -> FloatArray:
        """``(N, 2)`` image coordinates (m) from ``(N, 2)`` normalized voltages."""
        out: FloatArray = (as_voltages(v) - self._offset) * self._scale
        return out

    def inverse(self, yz: ArrayLike) -> FloatArray:
        """``(N, 2)`` normalized voltages of ideal image coordinates ``(N, 2)`` (m)."""
        out: FloatArray = as_voltages(yz, "yz") / self._scale + self._offset
        return out

    def params(self) -> dict[str, Any]:
        """``{"scale": [f_y, f_z], "offset": [V_yo, V_zo]}``."""
        return {"scale": list(self.scale), "offset": list(self.offset)}

    @classmethod
    def from_params(
        cls,
        params: Mapping[str, Any],
        focal_length: float,
        sigma: RadialSigma,
        provenance: Mapping[str, str],
    ) -> LinearCalibration:
        """Rebuild from :meth:`params`."""
        scale = get_array(params, "scale", (2,))
        offset = get_array(params, "offset", (2,))
        return cls(
            focal_length,
            (float(scale[0]), float(scale[1])),
            (float(offset[0]), float(offset[1])),
            sigma,
            provenance,
        )


@dataclass(frozen=True)
class VoltageDomain:
    """Axis-aligned box of normalized voltages, mapped affinely onto ``[-1, 1]²``.

    ``u = (V - centre) / half_width`` per axis, the Chebyshev input scaling of §3.2.2.

    Attributes:
        lo: ``(V_y, V_z)`` lower corner, dimensionless.
        hi: ``(V_y, V_z)`` upper corner, dimensionless (> ``lo`` on both axes).
    """

    lo: tuple[float, float]
    hi: tuple[float, float]

    def __post_init__(self) -> None:
        lo, hi = _pair(self.lo, "domain lo"), _pair(self.hi, "domain hi")
        if not (hi[0] > lo[0] and hi[1] > lo[1]):
            raise CalibrationError(f"domain hi {hi!r} must exceed lo {lo!r} on both axes")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)

    @classmethod
    def of(cls, v: ArrayLike, margin: float = 1.0e-6) -> VoltageDomain:
        """The bounding box of voltages ``v`` ``(N, 2)``, widened by ``margin`` per side."""
        arr = as_voltages(v)
        if arr.shape[0] < 2:
            raise CalibrationError(f"a domain needs at least 2 points, got {arr.shape[0]!r}")
        lo = arr.min(axis=0) - margin
        hi = arr.max(axis=0) + margin
        return cls((float(lo[0]), float(lo[1])), (float(hi[0]), float(hi[1])))

    def to_unit(self, v: FloatArray) -> FloatArray:
        """``(N, 2)`` scaled inputs ``u`` (``[-1, 1]`` inside the box) of ``(N, 2)`` voltages."""
        lo = np.asarray(self.lo)
        hi = np.asarray(self.hi)
        out: FloatArray = (2.0 * v - (lo + hi)) / (hi - lo)
        return out

    def contains(self, v: FloatArray) -> NDArray[np.bool_]:
        """``(N,)`` True where ``v`` ``(N, 2)`` lies inside the box (borders included)."""
        lo = np.asarray(self.lo)
        hi = np.asarray(self.hi)
        out: NDArray[np.bool_] = np.all((v >= lo) & (v <= hi), axis=1)
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready ``{"lo": [..], "hi": [..]}``."""
        return {"lo": list(self.lo), "hi": list(self.hi)}

    @classmethod
    def from_dict(cls, data: Any) -> VoltageDomain:
        """Inverse of :meth:`to_dict`.

        Raises:
            CalibrationError: Missing or malformed entries.
        """
        if not isinstance(data, Mapping):
            raise CalibrationError(f"'domain' must be an object, got {data!r}")
        lo = get_array(data, "lo", (2,))
        hi = get_array(data, "hi", (2,))
        return cls((float(lo[0]), float(lo[1])), (float(hi[0]), float(hi[1])))


def weighted_lstsq(
    H: ArrayLike, g: ArrayLike, w: ArrayLike | None = None, rcond: float = 1.0e-12
) -> FloatArray:
    """Weighted least squares through the SVD of ``W^½ H`` (eq. 3.20–3.21).

    Minimises ``½ (g − H x)ᵀ W (g − H x)`` with ``W = diag(w)`` without forming the
    normal equations: ``H̄ = W^½ H = U S Vᵀ``, ``x = V S⁻¹ Uᵀ W^½ g``. Singular values
    below ``rcond · s_max`` are dropped (minimum-norm solution).

    Args:
        H: ``(m, p)`` least-squares matrix (eq. 3.15).
        g: ``(m,)`` or ``(m, k)`` observations (k right-hand sides sharing ``W``).
        w: ``(m,)`` positive weights (``1/σ²``); ``None`` for unit weights.
        rcond: Relative singular-value cut-off.

    Returns:
        ``(p,)`` or ``(p, k)`` coefficients, matching ``g``.

    Raises:
        CalibrationError: Shapes disagree, fewer rows than columns, bad weights.
    """
    Hm = np.asarray(H, dtype=np.float64)
    gm = np.asarray(g, dtype=np.float64)
    if Hm.ndim != 2 or gm.ndim not in (1, 2) or gm.shape[0] != Hm.shape[0]:
        raise CalibrationError(
            f"least squares needs H (m, p) and g (m,) or (m, k), got {Hm.shape!r} and {gm.shape!r}"
        )
    if Hm.shape[0] < Hm.shape[1]:
        raise CalibrationError(
            f"least squares needs at least as many points as coefficients, "
            f"got {Hm.shape[0]!r} points for {Hm.shape[1]!r} coefficients"
        )
    if w is None:
        sw = np.ones(Hm.shape[0])
    else:
        wm = np.asarray(w, dtype=np.float64)
        if wm.shape != (Hm.shape[0],) or not np.all(np.isfinite(wm)) or np.any(wm <= 0.0):
            raise CalibrationError(f"weights must be ({Hm.shape[0]},) finite and > 0")
        sw = np.sqrt(wm)
    Hbar = Hm * sw[:, None]
    gbar = gm * (sw if gm.ndim == 1 else sw[:, None])
    U, sv, Vt = np.linalg.svd(Hbar, full_matrices=False)
    keep = sv > rcond * sv[0]
    inv = np.where(keep, 1.0 / np.where(keep, sv, 1.0), 0.0)
    proj = U.T @ gbar
    proj = proj * (inv if gm.ndim == 1 else inv[:, None])
    out: FloatArray = Vt.T @ proj
    return out
