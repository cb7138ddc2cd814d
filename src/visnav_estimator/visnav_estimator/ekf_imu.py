r"""VisNav/IMU extended Kalman filter: 15 states with sensor biases (seed §5.3).

State (15,) ``x = [p, σ, v, b_a, b_g]`` (eq. 5.22)
---------------------------------------------------
* ``p`` (3,) sensor position, target frame, m; ``σ`` (3,) MRPs of ``A(σ)`` (target →
  sensor, eq. 4.14), ``|σ| <= 1``; ``v`` (3,) velocity ``ṗ``, target frame, m/s.
* ``b_a`` (3,) accelerometer bias, sensor frame, m/s²; ``b_g`` (3,) gyro bias, sensor
  frame, rad/s. The IMU frame is the sensor frame.

IMU model (eq. 5.20) with specific force ``f`` (what an accelerometer reports)::

    ã = f + b_a + η_a,   ω̃ = ω + b_g + η_g,   f = A(σ)(p̈ − g)

``g`` is the gravity parameter in the target frame (SPEC §4: zero in space, ``(0, 0,
−9.80665)`` for a ground robot). Dynamics (eq. 5.23) with ``f̂ = ã − b_a``, ``ω̂ = ω̃ − b_g``::

    ṗ = v,   σ̇ = ¼ B(σ)(ω̂ − η_g),   v̇ = Aᵀ(σ)(f̂ − η_a) + g,   ḃ_a = ν_a,   ḃ_g = ν_g

Jacobian (eq. 5.24–5.25; ``M(σ) = 4Bᵀ(σ)/(1+σᵀσ)²`` as in eq. 4.29)::

    F = [[0, 0,              I, 0,   0    ],
         [0, ∂σ̇/∂σ,         0, 0,  −¼B(σ)],
         [0, −Aᵀ[f̂×] M(σ),  0, −Aᵀ, 0    ],
         [0, 0,              0, 0,   0    ],
         [0, 0,              0, 0,   0    ]]
    ∂σ̇/∂σ = ½(−ω̂σᵀ − [ω̂×] + (σᵀω̂) I + σω̂ᵀ)                     (5.25)

and noise ``w = [0, η_g, η_a, ν_a, ν_g]`` (eq. 5.26) enters through
``G = diag(0, −¼B, −Aᵀ, I, I)`` (eq. 5.27), ``Q_c = G diag(0, N_g², N_a², q_ba I, q_bg I) Gᵀ``
with the white-noise densities ``N_a`` (m/s²/√Hz), ``N_g`` (rad/s/√Hz) per axis (eq. 6.4
gives the seed's values; SPEC §7 / Table 6 those of the reference scenario).

Propagation runs at the IMU rate: each sample is held (zero-order hold) until the next
one, and a line-of-sight epoch between samples propagates with the held sample to its
sample time(s) and updates there (the update with its second-order terms at long
range, gate, Joseph form, shadow set and ``t_offset`` handling are those of
:class:`visnav_estimator.ekf.LosEkf`). The state is
integrated exactly for the held ``f̂`` and ``ω̂``: the attitude by the MRP exponential of
:func:`visnav_estimator.ekf.mrp_exp_step`, and with ``Aᵀ(t) = Aᵀ(σ₀) exp([ω̂×]t)``::

    v ← v + Aᵀ(σ₀) Γ₁ f̂ + g Δt,         Γ₁ = ∫₀^Δt exp([ω̂×]s) ds
    p ← p + v Δt + Aᵀ(σ₀) Γ₂ f̂ + g Δt²/2, Γ₂ = ∫₀^Δt ∫₀^s exp([ω̂×]u) du ds

The covariance uses Van Loan's matrix exponential of the mid-step linearization (``Φ``
and ``Q_d`` consistent, rather than eq. 5.10's ``I + FΔt`` and ``Q Δt``). With two
beacons the update still applies their four constraints; with none, the filter coasts on
the IMU and ``P`` grows by ``Q_d`` alone.

The output angular rate is ``ω = ω̃ − b_g`` of the latest gyro sample; its covariance adds
the gyro's per-sample white-noise variance ``N_g²/Δt_imu`` to that of ``b_g``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visnav_estimator import ekf_kernels as k
from visnav_estimator.ekf import (
    SECOND_ORDER_MAX_RELATIVE,
    SECOND_ORDER_STEP,
    SECOND_ORDER_THRESHOLD,
    TIME_GROUP_TOLERANCE,
    LosEkf,
    chi2_gate_2dof,
)
from visnav_estimator.errors import EstimatorError, MeasurementError

__all__ = ["ImuEkf", "ImuEkfSettings", "ImuSample", "rotation_integrals"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ImuEkfSettings:
    """Tuning of the VisNav/IMU filter.

    Attributes:
        initial_covariance: ``c`` of ``P0 = c I`` (eq. 6.3).
        accel_noise: accelerometer white-noise density per axis, m/s²/√Hz, (3,).
        gyro_noise: gyro white-noise density per axis, rad/s/√Hz, (3,).
        q_accel_bias: accelerometer bias random-walk density, m²/s⁵.
        q_gyro_bias: gyro bias random-walk density, rad²/s³.
        gravity: gravity in the target frame, m/s², (3,).
        outlier_gate: per-beacon chi-square gate probability (2 dof), in (0, 1].
    """

    initial_covariance: float = 1.0e3
    accel_noise: tuple[float, float, float] = (1.0e-4, 1.0e-4, 1.0e-4)
    gyro_noise: tuple[float, float, float] = (1.3963e-5, 1.7453e-6, 1.7453e-6)
    q_accel_bias: float = 1.0e-6
    q_gyro_bias: float = 1.0e-9
    gravity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    outlier_gate: float = 0.99999

    def __post_init__(self) -> None:
        """Validate.

        Raises:
            EstimatorError: non-positive covariance or noise, wrong lengths, bad gate.
        """
        if not (math.isfinite(self.initial_covariance) and self.initial_covariance > 0):
            raise EstimatorError(
                f"initial_covariance {self.initial_covariance!r} must be finite and > 0"
            )
        for name in ("accel_noise", "gyro_noise"):
            value = getattr(self, name)
            if len(value) != 3 or not all(math.isfinite(v) and v > 0 for v in value):
                raise EstimatorError(f"{name} {value!r} must be 3 finite values > 0")
        for name in ("q_accel_bias", "q_gyro_bias"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise EstimatorError(f"{name} {value!r} must be finite and >= 0")
        if len(self.gravity) != 3 or not all(math.isfinite(v) for v in self.gravity):
            raise EstimatorError(f"gravity {self.gravity!r} must be 3 finite values")
        chi2_gate_2dof(self.outlier_gate)


class ImuSample(NamedTuple):
    """One IMU sample.

    Attributes:
        stamp: sample time, s.
        accel: (3,) specific force, sensor frame, m/s².
        gyro: (3,) angular rate, sensor frame, rad/s.
    """

    stamp: float
    accel: FloatArray
    gyro: FloatArray


def rotation_integrals(omega: ArrayLike, dt: float) -> tuple[FloatArray, FloatArray]:
    """``Γ₁ = ∫₀^dt e^{[ω×]s} ds`` and ``Γ₂ = ∫₀^dt ∫₀^s e^{[ω×]u} du ds`` (3, 3).

    Closed forms (Rodrigues), with a Taylor series for small ``θ = |ω| dt`` (below 1e-2)::

        Γ₁ = dt I + (1 − cos θ)/|ω|² [ω×] + (θ − sin θ)/|ω|³ [ω×]²
        Γ₂ = dt²/2 I + (θ − sin θ)/|ω|³ [ω×] + (θ²/2 − 1 + cos θ)/|ω|⁴ [ω×]²

    Args:
        omega: (3,) angular rate, rad/s.
        dt: interval, s.
    """
    return k.rotation_integrals(np.ascontiguousarray(omega, dtype=np.float64).reshape(3), dt)


class ImuEkf(LosEkf):
    """The 15-state VisNav/IMU EKF (seed §5.3, eq. 5.20–5.27, Q eq. 6.4, P0 eq. 6.3).

    Feed IMU samples with :meth:`on_imu` and line-of-sight epochs with
    :meth:`update_epoch`, both in time order. The filter needs one IMU sample held before
    it can propagate.
    """

    n = 15

    def __init__(self, settings: ImuEkfSettings | None = None) -> None:
        """Create an uninitialized filter with ``settings`` (defaults: SPEC §7 IMU)."""
        self.settings = settings or ImuEkfSettings()
        super().__init__(self.settings.outlier_gate)
        self._imu: ImuSample | None = None
        self._imu_dt = math.nan
        # The held sample with the model's constants, as the IMU kernels take it.
        self._u = np.zeros(k.IMU_MODEL_SIZE)
        self._u[k.IMU_GRAVITY] = self.settings.gravity
        self._u[k.IMU_ACCEL_VAR] = np.asarray(self.settings.accel_noise, dtype=np.float64) ** 2
        self._u[k.IMU_GYRO_VAR] = np.asarray(self.settings.gyro_noise, dtype=np.float64) ** 2
        self._u[k.IMU_Q_ACCEL_BIAS] = self.settings.q_accel_bias
        self._u[k.IMU_Q_GYRO_BIAS] = self.settings.q_gyro_bias
        self._Ng2 = self._u[k.IMU_GYRO_VAR].copy()
        self._zero3 = np.zeros(3)

    @property
    def imu(self) -> ImuSample | None:
        """The held IMU sample (``None`` before the first)."""
        return self._imu

    def initialize(
        self,
        t: float,
        p: ArrayLike,
        sigma: ArrayLike,
        v: ArrayLike = (0.0, 0.0, 0.0),
        accel_bias: ArrayLike = (0.0, 0.0, 0.0),
        gyro_bias: ArrayLike = (0.0, 0.0, 0.0),
        P0: ArrayLike | None = None,
    ) -> None:
        """Start the filter at time ``t``.

        Args:
            t: time, s.
            p: (3,) position, target frame, m.
            sigma: (3,) MRPs of A.
            v: (3,) velocity, target frame, m/s.
            accel_bias: (3,) accelerometer bias, sensor frame, m/s².
            gyro_bias: (3,) gyro bias, sensor frame, rad/s.
            P0: (15, 15) covariance; default ``initial_covariance * I`` (eq. 6.3).
        """
        x = np.concatenate(
            [np.ravel(p), np.ravel(sigma), np.ravel(v), np.ravel(accel_bias), np.ravel(gyro_bias)]
        )
        P = self.settings.initial_covariance * np.eye(15) if P0 is None else P0
        self.set_state(t, x, P)

    def on_imu(self, stamp: float, accel: ArrayLike, gyro: ArrayLike) -> None:
        """Propagate to ``stamp`` with the held sample, then hold this one.

        Before :meth:`initialize` the sample is only held.

        Args:
            stamp: sample time, s.
            accel: (3,) specific force, sensor frame, m/s².
            gyro: (3,) angular rate, sensor frame, rad/s.

        Raises:
            MeasurementError: wrong shapes or non-finite values.
        """
        a = np.array(accel, dtype=np.float64)
        g = np.array(gyro, dtype=np.float64)
        if a.shape != (3,) or g.shape != (3,):
            raise MeasurementError(f"IMU sample shapes {a.shape!r}, {g.shape!r}; (3,) expected")
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(g)) and math.isfinite(stamp)):
            raise MeasurementError(f"IMU sample at {stamp!r} is not finite: {a!r}, {g!r}")
        self.take_imu(float(stamp), a, g)

    def take_imu(self, stamp: float, accel: FloatArray, gyro: FloatArray) -> None:
        """:meth:`on_imu` for a sample already checked: (3,) float64 arrays, finite."""
        if self._imu is not None and stamp > self._imu.stamp:
            self._imu_dt = stamp - self._imu.stamp
        if self._x is not None:
            self.propagate_to(stamp)
        self._imu = ImuSample(stamp, accel, gyro)
        self._u[k.IMU_ACCEL] = accel
        self._u[k.IMU_GYRO] = gyro

    def held_model(self) -> tuple[FloatArray, float, FloatArray, float]:
        """For a compiled block of epochs (:func:`visnav_estimator.block_kernels.run_block`):
        the IMU model vector (the filter's own array, into which the block writes each
        sample it takes), the sample interval, the gyro's white-noise variances ``N_g²``
        and the held sample's stamp (NaN when none)."""
        stamp = self._imu.stamp if self._imu is not None else math.nan
        return self._u, self._imu_dt, self._Ng2, stamp

    def adopt_held_model(self, imu_dt: float, stamp: float) -> None:
        """After a compiled block: its sample interval and the stamp of the sample it left
        in the model vector (NaN: none held)."""
        self._imu_dt = float(imu_dt)
        if not math.isnan(stamp) and (self._imu is None or self._imu.stamp != stamp):
            self._imu = ImuSample(
                float(stamp), self._u[k.IMU_ACCEL].copy(), self._u[k.IMU_GYRO].copy()
            )

    def _held(self) -> FloatArray:
        """The IMU model vector with the held sample (``ekf_kernels.IMU_*`` layout)."""
        if self._imu is None:
            raise EstimatorError("the IMU filter cannot propagate before its first IMU sample")
        return self._u

    def _transition(self, x: FloatArray, dt: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        # Exact state for the held sample; mid-step linearization, Van Loan series.
        return k.imu_transition(np.ascontiguousarray(x, dtype=np.float64), float(dt), self._held())

    def _propagate(self, x: FloatArray, P: FloatArray, dt: float) -> None:
        k.imu_propagate(x, P, dt, self._held())

    def _epoch(
        self,
        x: FloatArray,
        P: FloatArray,
        times: FloatArray,
        b: FloatArray,
        sigma: FloatArray,
        beacons: FloatArray,
        use_gate: bool,
    ) -> k.EpochResult:
        return k.imu_epoch(
            x, P, self._t, times, b, sigma, beacons, self._held(), self._gate, use_gate,
            SECOND_ORDER_THRESHOLD, SECOND_ORDER_MAX_RELATIVE, SECOND_ORDER_STEP,
        )

    def _step(
        self,
        x: FloatArray,
        P: FloatArray,
        stamp: float,
        off: FloatArray,
        b: FloatArray,
        sigma: FloatArray,
        beacons: FloatArray,
        use_gate: bool,
    ) -> k.StepResult:
        return k.imu_step(
            x, P, self._t, stamp, off, b, sigma, beacons, self._held(), self._gate, use_gate,
            SECOND_ORDER_THRESHOLD, SECOND_ORDER_MAX_RELATIVE, SECOND_ORDER_STEP,
            TIME_GROUP_TOLERANCE, self._rate_var(),
        )

    def _rate_var(self) -> FloatArray:
        """The gyro's per-sample white-noise variance ``N_g²/Δt_imu`` (zero before two
        samples), added to the published rate's variance."""
        if math.isfinite(self._imu_dt) and self._imu_dt > 0.0:
            return self._Ng2 / self._imu_dt
        return self._zero3

    def biases(self) -> tuple[FloatArray, FloatArray]:
        """Bias estimates ``[b_a, b_g]`` (6,) and their covariance (6, 6)."""
        x, P = self._state()
        return x[9:15].copy(), P[9:15, 9:15].copy()

    def output(self, t: float | None = None) -> tuple[FloatArray, FloatArray]:
        """Published state ``[p, σ, v_s, ω]`` (12,) and its covariance (12, 12) at ``t``
        (default: the filter's time), :func:`visnav_estimator.ekf_kernels.imu_output`.

        The state moves over ``Δt = t − t_filter`` with the held sample (its specific
        force less ``b_a`` and gravity, ``ω̃ − b_g``), ``Φ P Φᵀ``; ``v_s = A(σ) v``
        (sensor frame), ``ω = ω̃ − b_g`` of the held gyro sample (zero, and no move, when
        none is held); the rate variance adds the gyro's per-sample white noise
        ``N_g²/Δt_imu``.
        """
        x, P = self._state()
        return k.imu_output(
            x, P, self._output_dt(t), self._u, self._imu is not None, self._rate_var()
        )
