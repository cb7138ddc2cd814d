"""Range-dependent calibration (seed §3.5): reference sets interpolated by range.

The lens distortion varies with the range to the beacon (largest near the sensor,
tending to an asymptote far away). Calibrations fitted at reference ranges
``ρ_1 < … < ρ_K`` are blended for a beacon at range ``ρ`` linearly in *inverse* range,
the variable in which the near-field departure is smooth::

    t = (1/ρ − 1/ρ_k) / (1/ρ_{k+1} − 1/ρ_k),   ρ_k ≤ ρ ≤ ρ_{k+1}
    (ȳ, z̄) = (1 − t) · cal_k(V) + t · cal_{k+1}(V)

Ranges outside ``[ρ_1, ρ_K]`` use the nearest reference set (no extrapolation).
:meth:`RangeDependentCalibration.apply` without a range uses ``nominal_range`` (the
largest reference range unless given), so the driver can treat the model like any
other when it has no range estimate.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav_driver.calibration.base import (
    Calibration,
    CalibrationError,
    FloatArray,
    RadialSigma,
    as_voltages,
    get_array,
    get_number,
    model_class,
)


class RangeDependentCalibration(Calibration):
    """Reference calibrations at fixed ranges, blended in inverse range.

    Args:
        ranges: ``(K,)`` strictly increasing reference ranges, m (> 0).
        members: ``K`` calibrations, one per range, with one focal length.
        nominal_range: Range used when :meth:`apply` gets none, m; the largest
            reference range by default.
        sigma: Image-plane noise ``σ(r)``; the nominal member's by default.
        provenance: Metadata.
    """

    model: ClassVar[str] = "range_dependent"

    def __init__(
        self,
        ranges: ArrayLike,
        members: Sequence[Calibration],
        nominal_range: float | None = None,
        sigma: RadialSigma | None = None,
        provenance: Mapping[str, str] | None = None,
    ) -> None:
        rr = np.array(ranges, dtype=np.float64)
        mem = list(members)
        if rr.ndim != 1 or rr.size < 1 or rr.size != len(mem):
            raise CalibrationError(
                f"need one member per reference range, got {rr.shape!r} ranges and "
                f"{len(mem)} members"
            )
        if not np.all(np.isfinite(rr)) or np.any(rr <= 0.0) or np.any(np.diff(rr) <= 0.0):
            raise CalibrationError(f"ranges must be positive and increasing, got {rr.tolist()!r}")
        if not all(isinstance(m, Calibration) for m in mem):
            raise CalibrationError(f"members must be Calibrations, got {mem!r}")
        if any(isinstance(m, RangeDependentCalibration) for m in mem):
            raise CalibrationError("members must not themselves be range dependent")
        f = mem[0].focal_length
        if any(m.focal_length != f for m in mem):
            raise CalibrationError(
                f"members disagree on the focal length: {[m.focal_length for m in mem]!r}"
            )
        nominal = float(rr[-1]) if nominal_range is None else float(nominal_range)
        if not np.isfinite(nominal) or nominal <= 0.0:
            raise CalibrationError(f"nominal_range must be > 0 m, got {nominal_range!r}")
        k = int(np.argmin(np.abs(rr - nominal)))
        super().__init__(f, sigma if sigma is not None else mem[k].sigma, provenance)
        rr.setflags(write=False)
        self.ranges: FloatArray = rr
        self.members: tuple[Calibration, ...] = tuple(mem)
        self.nominal_range = nominal

    @property
    def n_coefficients(self) -> int:
        """Sum over the reference sets."""
        return sum(m.n_coefficients for m in self.members)

    def blend_weights(self, range_m: FloatArray) -> tuple[NDArray[np.intp], FloatArray]:
        """Lower reference index ``k`` ``(N,)`` and fraction ``t`` ``(N,)`` for ranges ``(N,)``."""
        if self.ranges.size == 1:
            return np.zeros(range_m.shape, dtype=np.intp), np.zeros(range_m.shape)
        inv = 1.0 / np.clip(range_m, self.ranges[0], self.ranges[-1])
        inv_ref = 1.0 / self.ranges  # decreasing
        k = np.clip(np.searchsorted(-inv_ref, -inv, side="right") - 1, 0, self.ranges.size - 2)
        t = (inv - inv_ref[k]) / (inv_ref[k + 1] - inv_ref[k])
        return k.astype(np.intp), np.clip(t, 0.0, 1.0)

    def apply(self, v: ArrayLike, range_m: ArrayLike | None = None) -> FloatArray:
        """``(N, 2)`` image coordinates (m) of ``(N, 2)`` voltages at ranges (m).

        Args:
            v: ``(N, 2)`` normalized voltages.
            range_m: Scalar or ``(N,)`` beacon range, m; ``nominal_range`` when None.

        Raises:
            CalibrationError: Bad shapes or non-positive ranges.
        """
        arr = as_voltages(v)
        rng = np.asarray(self.nominal_range if range_m is None else range_m, dtype=np.float64)
        rng = np.broadcast_to(rng, (arr.shape[0],)) if rng.ndim == 0 else rng
        if rng.shape != (arr.shape[0],) or not np.all(np.isfinite(rng)) or np.any(rng <= 0.0):
            raise CalibrationError(
                f"range_m must be positive, scalar or ({arr.shape[0]},), got {range_m!r}"
            )
        k, t = self.blend_weights(rng)
        out = np.zeros_like(arr)
        for idx, member in enumerate(self.members):  # K reference sets, a few at most
            wgt = np.where(k == idx, 1.0 - t, 0.0) + np.where(k + 1 == idx, t, 0.0)
            sel = wgt > 0.0
            if np.any(sel):
                out[sel] += wgt[sel, None] * member.apply(arr[sel])
        return out

    def in_domain(self, v: ArrayLike) -> NDArray[np.bool_]:
        """``(N,)`` True where every reference set is in its domain."""
        arr = as_voltages(v)
        ok = np.ones(arr.shape[0], dtype=bool)
        for member in self.members:
            ok &= member.in_domain(arr)
        return ok

    def params(self) -> dict[str, Any]:
        """``{"ranges", "nominal_range", "members": [{"model", "sigma", "params"}, ...]}``."""
        return {
            "ranges": self.ranges.tolist(),
            "nominal_range": self.nominal_range,
            "interpolation": "linear in 1/range, clamped",
            "members": [
                {"model": m.model_name, "sigma": m.sigma.to_dict(), "params": m.params()}
                for m in self.members
            ],
        }

    @classmethod
    def from_params(
        cls,
        params: Mapping[str, Any],
        focal_length: float,
        sigma: RadialSigma,
        provenance: Mapping[str, str],
    ) -> RangeDependentCalibration:
        """Rebuild from :meth:`params`; every member is checked like a whole file."""
        members_raw = params.get("members")
        if not isinstance(members_raw, list) or not members_raw:
            raise CalibrationError(f"'members' must be a non-empty list, got {members_raw!r}")
        ranges = get_array(params, "ranges", (len(members_raw),))
        members: list[Calibration] = []
        for i, body in enumerate(members_raw):
            if not isinstance(body, Mapping) or not isinstance(body.get("model"), str):
                raise CalibrationError(f"member {i} must be an object with a 'model' string")
            if body["model"] == cls.model:
                raise CalibrationError(f"member {i} must not itself be range dependent")
            inner = body.get("params")
            if not isinstance(inner, Mapping):
                raise CalibrationError(f"member {i} lacks a 'params' object")
            if "sigma" not in body:
                raise CalibrationError(f"member {i} lacks 'sigma'")
            m_sigma = RadialSigma.from_dict(body["sigma"])
            members.append(
                model_class(body["model"]).from_params(inner, focal_length, m_sigma, {})
            )
        nominal = get_number(params, "nominal_range")
        return cls(ranges, members, nominal, sigma, provenance)
