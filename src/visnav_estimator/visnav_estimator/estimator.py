"""The VisNav estimation pipeline as one object, shared by the live node and offline tools.

:class:`Estimator` turns line-of-sight sets (:class:`visnav_msgs_py.los.LosSet`) and IMU
samples into state estimates, in the order they arrive:

1. **Validate** each input; a bad one raises :class:`RejectedMeasurement` with a
   :class:`~visnav_estimator.reasons.Reason` (unknown or duplicate beacon id, a stamp
   not later than the last one processed, non-finite values, an implausible IMU sample)
   and leaves the estimate unchanged, so a node can count and log it.

   **Time** is integer nanoseconds (``header.stamp``): an output carries its set's stamp
   exactly, and a filter's published state refers to that stamp: the filter stands at
   the epoch's latest beacon sample time (``stamp + max t_offset``, up to ~7 ms later
   for time-multiplexed beacons) and its state and covariance are brought back to the
   stamp with its own motion model (:meth:`visnav_estimator.ekf.LosEkf.output`; the
   filter itself stays where it is). GLSDC's pose (``glsdc/pose``, and the estimate of
   the ``glsdc`` mode) refers to ``stamp + mean t_offset`` (``glsdc_stamp``): GLSDC has
   no motion model to move it by, and its message carries the set's stamp all the same.
   The filters compute in float seconds after the run's time reference (its
   first input), so their arithmetic is the same at 1.8e9 s as at 0. A stamp back by
   more than ``time_jump_back`` starts a new run (reset, an event); a stamp more than
   ``max_stamp_jump`` ahead is a ``future_stamp``, dropped, and becomes the new time base
   only when ``future_confirm`` consistent inputs confirm it.

   **IMU samples** beyond ``accel_range``/``gyro_range``, or a spike beyond
   ``accel_max_step``/``gyro_max_step`` from the last good sample (not confirmed by the
   next), are dropped: the filter bridges them with the held sample. ``imu_fault_run``
   rejected samples in a row are an IMU fault: ``ekf_imu`` publishes GLSDC poses
   (health ``degraded``) until the IMU has been good for ``imu_recover_time``.
2. **GLSDC** every epoch (seed §4.4): warm-started from the previous converged solution
   (or the filter's pose), cold-started from the Table 5 guess otherwise. Its result is
   reported with every output (``/visnav/glsdc/pose``, diagnostics).
3. **Filter** by ``mode``:

   * ``"glsdc"``: the GLSDC pose is the estimate (velocity and rate unknown: zero with
     variance :data:`UNKNOWN_VARIANCE`).
   * ``"ekf"``: the zero-acceleration EKF (:class:`visnav_estimator.ekf.ZeroAccelEkf`).
   * ``"ekf_imu"``: the VisNav/IMU EKF (:class:`visnav_estimator.ekf_imu.ImuEkf`), fed by
     :meth:`Estimator.on_imu`; it starts once an IMU sample is held.

   A filter is initialized from the first converged GLSDC pose: ``[p, σ]`` from GLSDC
   and their covariance ``(AᵀWA)⁻¹`` with the bearing model's second-order terms
   (:func:`visnav_estimator.ekf.pose_covariance_second_order`; that epoch's lines of sight
   are then not used again), velocity and rate zero with variance ``initial_covariance``
   (eq. 6.1 / 6.3), biases zero with the ``initial_*_bias_std`` priors.
4. **Health**. An epoch is *bad* when the filter gated out every beacon offered or its NIS
   exceeds the ``outlier_gate`` chi-square quantile for its degrees of freedom. The
   filter is declared diverged, and re-initialized from GLSDC, after
   ``divergence_epochs`` consecutive bad epochs, when its position 1-sigma exceeds
   ``max_position_std``, or when beacons return after more than ``max_coast_time``
   without an accepted update. Coasting (no beacons) is not divergence: the filter
   propagates and its covariance grows.

Everything is deterministic: the same inputs give the same outputs, bit for bit.

Inputs come one at a time (:meth:`Estimator.on_imu`, :meth:`Estimator.on_los`: the live
node) or a block at a time (:meth:`Estimator.process_block`: the offline tool), with the
same results and state either way. A block's epochs of a normally running filter are
done by one compiled call (:mod:`visnav_estimator.block_kernels`) that releases the GIL;
the others (rejections, the filter's start and restarts, GLSDC fallbacks) by ``on_imu``
and ``on_los`` themselves.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import lru_cache
from typing import Literal, NamedTuple, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import chdtri
from visnav_msgs_py.errors import VisnavMsgsError
from visnav_msgs_py.los import LosSet

from visnav_estimator import block_kernels as bk
from visnav_estimator import ekf_kernels as k
from visnav_estimator.config import MODES, EstimatorConfig
from visnav_estimator.ekf import (
    GATE_WARMUP_UPDATES,
    SECOND_ORDER_MAX_RELATIVE,
    SECOND_ORDER_STEP,
    SECOND_ORDER_THRESHOLD,
    TIME_GROUP_TOLERANCE,
    EkfSettings,
    EpochStep,
    LosEkf,
    ZeroAccelEkf,
    pose_covariance_second_order,
)
from visnav_estimator.ekf_imu import ImuEkf, ImuEkfSettings
from visnav_estimator.errors import ConfigError, EstimatorError, MeasurementError
from visnav_estimator.glsdc import (
    GlsdcResult,
    GlsdcSettings,
    pose_result,
    solve,
    too_few_result,
)
from visnav_estimator.reasons import Reason

__all__ = [
    "COASTING_MESSAGE",
    "DONE_TAKEN",
    "NS_PER_S",
    "UNKNOWN_VARIANCE",
    "BlockRecords",
    "Estimator",
    "EstimatorOutput",
    "Health",
    "InputBlock",
    "RejectedMeasurement",
    "StateEstimate",
    "degraded_message",
    "shown",
    "warm_up",
]

FloatArray = NDArray[np.float64]

#: Variance reported for states a mode does not estimate (GLSDC velocity and rate).
UNKNOWN_VARIANCE = 1.0e6

#: Largest ``| |b| − 1 |`` of an accepted line-of-sight vector.
_UNIT_TOLERANCE = 1e-6

#: Distinct beacon-id lists whose positions are kept.
_BEACON_CACHE_SIZE = 256

Health = Literal["ok", "initializing", "coasting", "degraded", "reinitialized", "no_pose"]


class RejectedMeasurement(MeasurementError):  # noqa: N818 (the name the node API uses)
    """An input the estimator refuses; the estimator state is unchanged.

    Attributes:
        reason: the :class:`~visnav_estimator.reasons.Reason` (a ``str``: its value is
            the word logs and counters use, e.g. ``"stale_stamp"``).
    """

    def __init__(self, reason: Reason, message: str) -> None:
        """Create the exception with its ``reason`` and a human ``message``."""
        super().__init__(message)
        self.reason = Reason(reason)


#: Nanoseconds per second.
NS_PER_S = 1_000_000_000

#: Longest text of a value in an error message (a set of 100 000 points must not make a
#: log line of a megabyte).
_MAX_SHOWN = 6


def shown(values: ArrayLike) -> str:
    """A bounded text of an array for a message: its count and its first few values."""
    flat = np.ravel(np.asarray(values))
    if flat.size <= _MAX_SHOWN:
        return repr(flat.tolist())
    head = ", ".join(repr(v) for v in flat[:_MAX_SHOWN].tolist())
    return f"[{head}, ... ({flat.size} values)]"


class StateEstimate(NamedTuple):
    """One state estimate.

    Attributes:
        stamp: time the estimate refers to, integer ns. For an epoch's estimate it is the
            epoch's own stamp (:attr:`EstimatorOutput.stamp`, which its messages carry):
            the filter stands at the epoch's latest beacon sample time (up to the
            multiplexing span, ~7 ms, later) and its state is brought back to the stamp
            with the filter's own motion model (``LosEkf.output``). :meth:`Estimator.estimate`
            gives the state at the filter's own time. In the ``glsdc`` mode it is the
            GLSDC pose's time (:attr:`EstimatorOutput.glsdc_stamp`).
        position: (3,) sensor position, target frame, m.
        sigma: (3,) MRPs of ``A`` (target -> sensor), ``|σ| <= 1``.
        velocity: (3,) sensor velocity, **sensor** frame, m/s.
        omega: (3,) angular rate, sensor frame, rad/s.
        P: (12, 12) covariance of ``[p (m), σ (additive MRP), v (m/s), ω (rad/s)]``.
        accel_bias: (3,) accelerometer bias, sensor frame, m/s² (``ekf_imu`` only).
        gyro_bias: (3,) gyro bias, sensor frame, rad/s (``ekf_imu`` only).
        P_bias: (6, 6) covariance of ``[b_a, b_g]`` (``ekf_imu`` only).
    """

    stamp: int
    position: FloatArray
    sigma: FloatArray
    velocity: FloatArray
    omega: FloatArray
    P: FloatArray
    accel_bias: FloatArray | None = None
    gyro_bias: FloatArray | None = None
    P_bias: FloatArray | None = None


class EstimatorOutput(NamedTuple):
    """Everything one line-of-sight epoch produced.

    Attributes:
        stamp: the epoch's ``header.stamp``, integer ns, exactly as it came in; every
            message published from the epoch carries it.
        mode: the estimator mode (``glsdc`` | ``ekf`` | ``ekf_imu``).
        estimate: the state estimate; ``None`` while there is none yet (no converged
            GLSDC pose so far, or ``ekf_imu`` waiting for its first IMU sample).
        glsdc: this epoch's GLSDC result (converged or not, with its reason).
        glsdc_stamp: time the GLSDC pose refers to (epoch stamp + mean ``t_offset``),
            integer ns. Its ``glsdc/pose`` message carries the epoch's :attr:`stamp`
            (SPEC §2) while the pose is this much later: GLSDC has no motion model to
            bring it back (the filter's estimate is brought back; ``glsdc/pose`` is left
            as the geometric solution of the set).
        n_beacons: beacons in the epoch.
        n_used: beacons the filter used (passed the gate); GLSDC's count in ``glsdc`` mode.
        nis: the filter's NIS of this epoch (0 when no update).
        nis_dof: its degrees of freedom (2 per used beacon).
        time_since_update: time since the last accepted measurement update, s.
        health: ``ok`` | ``initializing`` | ``coasting`` | ``degraded`` |
            ``reinitialized`` | ``no_pose``.
        message: human-readable detail of the health.
    """

    stamp: int
    mode: str
    estimate: StateEstimate | None
    glsdc: GlsdcResult
    glsdc_stamp: int
    n_beacons: int
    n_used: int
    nis: float
    nis_dof: int
    time_since_update: float
    health: Health
    message: str


class InputBlock(NamedTuple):
    """A block of inputs in arrival order, decoded, for :meth:`Estimator.process_block`.

    Build it with :meth:`from_inputs`.

    Attributes:
        kind: (M,) per input: ``0`` an IMU sample, ``1`` a line-of-sight set, ``2`` none
            (an input that could not be decoded; the estimator skips it), ``3`` an input
            the estimator takes on its own (arrays or stamp it rejects, saying why).
        stamps: (M,) stamps, integer ns (``header.stamp``).
        imu: (M, 6) specific force (m/s²) and rate (rad/s) of the IMU samples.
        start, sizes: (M,) each set's rows in the concatenated ``ids``, ``vectors``,
            ``sigma``, ``t_offset``.
        ids, vectors, sigma, t_offset: the sets' beacon ids (K,), unit vectors (K, 3),
            1-sigma (K,) and offsets (K,), concatenated.
        inputs: (M,) the inputs themselves, as given to :meth:`from_inputs`.
    """

    kind: NDArray[np.int64]
    stamps: NDArray[np.int64]
    imu: FloatArray
    start: NDArray[np.int64]
    sizes: NDArray[np.int64]
    ids: NDArray[np.int64]
    vectors: FloatArray
    sigma: FloatArray
    t_offset: FloatArray
    inputs: list[LosSet | tuple[int, ArrayLike, ArrayLike] | None]

    @classmethod
    def from_inputs(
        cls, inputs: list[LosSet | tuple[int, ArrayLike, ArrayLike] | None]
    ) -> InputBlock:
        """The block of ``inputs``: line-of-sight sets, IMU samples ``(t_ns, accel,
        gyro)`` (stamp in integer ns), or ``None`` for an input to skip.

        An input whose arrays do not fit (shapes) is marked so that the estimator takes
        it on its own, and rejects it with its reason.
        """
        fast = cls._from_decoded(inputs)
        if fast is not None:
            return fast
        return cls._from_any(inputs)

    @classmethod
    def _from_decoded(
        cls, inputs: list[LosSet | tuple[int, ArrayLike, ArrayLike] | None]
    ) -> InputBlock | None:
        """:meth:`from_inputs` of the decoders' inputs, a few array operations per block:
        sets and samples whose arrays have the shapes the estimator takes. ``None`` when
        one does not (:meth:`_from_any` takes the block then)."""
        m = len(inputs)
        kind = np.full(m, bk.KIND_SKIP, dtype=np.int64)
        stamps = np.zeros(m, dtype=np.int64)
        imu = np.zeros((m, 6))
        count = np.zeros(m, dtype=np.int64)
        los_rows = [i for i, item in enumerate(inputs) if item.__class__ is LosSet]
        imu_rows = [i for i, item in enumerate(inputs) if item.__class__ is tuple]
        if len(los_rows) + len(imu_rows) + inputs.count(None) != m:
            return None
        sets = cast(list[LosSet], [inputs[i] for i in los_rows])
        samples = cast(list[tuple[int, ArrayLike, ArrayLike]], [inputs[i] for i in imu_rows])
        try:
            if samples:
                imu_stamps = [s[0] for s in samples]
                if not all(map(_valid_ns, imu_stamps)):
                    return None
                stamps[imu_rows] = imu_stamps
                accel = np.array([s[1] for s in samples], dtype=np.float64)
                gyro = np.array([s[2] for s in samples], dtype=np.float64)
                if accel.shape != (len(samples), 3) or gyro.shape != accel.shape:
                    return None
                imu[imu_rows, 0:3] = accel
                imu[imu_rows, 3:6] = gyro
            if sets:
                sizes = [len(s.beacon_ids) for s in sets]
                columns = (
                    [s.beacon_ids for s in sets], [s.vectors for s in sets],
                    [s.sigma for s in sets], [s.t_offset for s in sets],
                )
                if any(list(map(len, part)) != sizes for part in columns[1:]):
                    return None
                ids = np.concatenate(columns[0]).astype(np.int64, copy=False)
                vectors = np.concatenate(columns[1]).astype(np.float64, copy=False)
                sigma = np.concatenate(columns[2]).astype(np.float64, copy=False)
                t_offset = np.concatenate(columns[3]).astype(np.float64, copy=False)
                los_stamps = [s.stamp for s in sets]
                if not all(map(_valid_ns, los_stamps)):
                    return None
                stamps[los_rows] = los_stamps
                count[los_rows] = sizes
            else:
                ids, vectors = np.zeros(0, dtype=np.int64), np.zeros((0, 3))
                sigma, t_offset = np.zeros(0), np.zeros(0)
        except (TypeError, ValueError, IndexError, OverflowError):
            return None
        n = ids.shape[0]
        if ids.shape != (n,) or vectors.shape != (n, 3) or sigma.shape != (n,) or (
            t_offset.shape != (n,)
        ) or any(np.ndim(s.vectors) != 2 or np.ndim(s.beacon_ids) != 1 for s in sets):
            return None
        kind[los_rows] = bk.KIND_LOS
        kind[imu_rows] = bk.KIND_IMU
        start = np.zeros(m, dtype=np.int64)
        if m > 1:
            np.cumsum(count[:-1], out=start[1:])
        return cls(kind, stamps, imu, start, count, ids, vectors, sigma, t_offset, list(inputs))

    @classmethod
    def _from_any(
        cls, inputs: list[LosSet | tuple[int, ArrayLike, ArrayLike] | None]
    ) -> InputBlock:
        """:meth:`from_inputs`, input by input (any input)."""
        m = len(inputs)
        kind = np.full(m, bk.KIND_SKIP, dtype=np.int64)
        stamps = np.zeros(m, dtype=np.int64)
        imu = np.zeros((m, 6))
        count = np.zeros(m, dtype=np.int64)
        parts: tuple[list[NDArray[np.int64]], list[FloatArray], list[FloatArray],
                     list[FloatArray]] = ([], [], [], [])
        for i, item in enumerate(inputs):
            if item is None:
                continue
            if isinstance(item, LosSet):
                kind[i] = bk.KIND_LOS
                if not _valid_ns(item.stamp):
                    kind[i] = bk.KIND_TAKE  # the estimator says why
                    continue
                stamps[i] = item.stamp
                arrays = (
                    np.asarray(item.beacon_ids, dtype=np.int64),
                    np.asarray(item.vectors, dtype=np.float64),
                    np.asarray(item.sigma, dtype=np.float64),
                    np.asarray(item.t_offset, dtype=np.float64),
                )
                n = arrays[0].shape[0]
                if arrays[0].shape != (n,) or arrays[1].shape != (n, 3) or (
                    arrays[2].shape != (n,) or arrays[3].shape != (n,)
                ):
                    kind[i] = bk.KIND_TAKE  # the estimator says why
                    continue
                count[i] = n
                for part, array in zip(parts, arrays, strict=True):
                    part.append(array)  # type: ignore[attr-defined]
                continue
            stamp, accel, gyro = item
            kind[i] = bk.KIND_IMU
            if not _valid_ns(stamp):
                kind[i] = bk.KIND_TAKE  # the estimator says why
                continue
            stamps[i] = stamp
            try:
                imu[i, 0:3] = accel
                imu[i, 3:6] = gyro
            except (TypeError, ValueError):
                kind[i] = bk.KIND_TAKE  # the estimator says why
        start = np.zeros(m, dtype=np.int64)
        if m > 1:
            np.cumsum(count[:-1], out=start[1:])
        if parts[0]:
            ids = np.concatenate(parts[0])
            vectors = np.concatenate(parts[1])
            sigma = np.concatenate(parts[2])
            t_offset = np.concatenate(parts[3])
        else:
            ids, vectors = np.zeros(0, dtype=np.int64), np.zeros((0, 3))
            sigma, t_offset = np.zeros(0), np.zeros(0)
        return cls(kind, stamps, imu, start, count, ids, vectors, sigma, t_offset, list(inputs))


#: One past the largest stamp of ``builtin_interfaces/Time`` (int32 seconds), ns.
_MAX_NS = 2**31 * NS_PER_S


def _valid_ns(stamp: object) -> bool:
    """Whether ``stamp`` is an integer ns stamp ``builtin_interfaces/Time`` can hold."""
    return (
        isinstance(stamp, int | np.integer) and not isinstance(stamp, bool | np.bool_)
        and 0 <= int(stamp) < _MAX_NS
    )


def _max_step(new: list[float], old: FloatArray) -> float:
    """``max |new − old|`` over the three axes (the block kernel's comparison)."""
    o = old.tolist()
    return float(max(abs(new[0] - o[0]), abs(new[1] - o[1]), abs(new[2] - o[2])))


#: ``done`` of an input the estimator took through :meth:`Estimator.on_imu` /
#: :meth:`Estimator.on_los` (its result is in :attr:`BlockRecords.taken`).
DONE_TAKEN = bk.DONE_TAKEN


class BlockRecords(NamedTuple):
    """What :meth:`Estimator.process_block_records` makes of a block of M inputs.

    Attributes:
        mode: the estimator mode the block ran in.
        done: (M,) what became of each input: ``block_kernels.DONE_LOS`` (an epoch of the
            compiled call, with a record), ``DONE_IMU`` (an IMU sample it took),
            ``DONE_SKIPPED`` (an input marked to skip) or :data:`DONE_TAKEN`.
        rec_f, rec_i: the records of the ``DONE_LOS`` inputs, in input order
            (``block_kernels.R_*`` and ``RI_*`` layouts).
        stamps: (K,) each record's epoch stamp, integer ns (the stamp of its messages).
        taken: the result of each :data:`DONE_TAKEN` input, by its index (as
            :meth:`Estimator.process_block` gives it).
    """

    mode: str
    done: NDArray[np.int64]
    rec_f: FloatArray
    rec_i: NDArray[np.int64]
    stamps: NDArray[np.int64]
    taken: dict[int, EstimatorOutput | RejectedMeasurement | VisnavMsgsError | None]


#: The health message of an epoch without beacons (``coasting``).
COASTING_MESSAGE = "no beacons: propagating"


def degraded_message(n: int, used: int, nis: float, dof: int) -> str:
    """The health message of a ``degraded`` epoch: ``n - used`` of ``n`` beacons gated, the
    update's NIS and its degrees of freedom."""
    return f"{n - used} of {n} beacons gated; NIS {nis:.1f} for {dof} dof"


class _BlockState(NamedTuple):
    """The estimator's state and constants as :func:`block_kernels.run_block` takes them."""

    st: FloatArray
    x: FloatArray
    P: FloatArray
    u: FloatArray
    held: FloatArray
    last_glsdc: FloatArray
    cfg: FloatArray
    nis_threshold: FloatArray


#: Each mode's code in :func:`block_kernels.run_block`.
_BLOCK_MODES = {"ekf": bk.MODE_EKF, "ekf_imu": bk.MODE_EKF_IMU, "glsdc": bk.MODE_GLSDC}


@lru_cache(maxsize=256)
def _nis_threshold(dof: int, probability: float) -> float:
    """Chi-square quantile of ``dof`` degrees of freedom (``inf`` for probability 1)."""
    if probability >= 1.0:
        return math.inf
    return float(chdtri(dof, 1.0 - probability))  # chi2.ppf without loading scipy.stats


def warm_up() -> None:
    """Compile, or load from the on-disk cache, every numerical kernel of the pipeline.

    (The filters', GLSDC's, the output rendering's and the line-of-sight decoder's
    kernels.) A kernel is otherwise
    compiled at its first call, which would make the first epoch of
    a live node late by the compilation time (seconds on a cold cache, about half a
    second to load a warm one); the node calls this before it subscribes.
    """
    from visnav_estimator import ekf_kernels, glsdc_kernels, los_decode, outputs

    bk.warm_up()
    ekf_kernels.warm_up()
    glsdc_kernels.warm_up()
    outputs.warm_up()
    los_decode.warm_up()


class Estimator:
    """The whole estimation pipeline (module docstring).

    Args:
        config: validated parameters.
    """

    def __init__(self, config: EstimatorConfig) -> None:
        """Create an estimator in the configured mode, with no state."""
        config.validate()
        self._config = config
        ids = np.asarray(config.beacon_ids, dtype=np.int64)
        order = np.argsort(ids)
        self._sorted_ids = ids[order]
        self._sorted_beacons = config.beacons[order]
        self._beacon_cache: dict[bytes, FloatArray] = {}
        #: Time jumps and IMU faults so far (by reason value), across resets.
        self.events: dict[str, int] = {}
        #: Called with each time jump or IMU fault as it happens (a node logs it once).
        self.on_event: Callable[[Reason, str], None] | None = None
        self._glsdc_settings = GlsdcSettings(
            max_iterations=config.max_iterations,
            tolerance=config.tolerance,
            max_condition=config.max_condition_number,
        )
        self.reset()

    # ------------------------------------------------------------------ control
    @property
    def config(self) -> EstimatorConfig:
        """The current parameters (mode and gate reflect :meth:`set_mode`/:meth:`set_gate`)."""
        return self._config

    @property
    def mode(self) -> str:
        """The current filter mode."""
        return self._config.mode

    @property
    def filter(self) -> LosEkf | None:
        """The running filter (``None`` in ``glsdc`` mode or before initialization)."""
        return self._filter

    def reset(self) -> None:
        """Forget every state: filter, GLSDC warm start, stamps, time base, IMU checks.

        The event counters (:attr:`events`) are kept.
        """
        self._filter: LosEkf | None = None
        self._last_glsdc: GlsdcResult | None = None
        # Relative float seconds of the last accepted stamps (the kernels' time).
        self._last_los_stamp = -math.inf
        self._last_imu_stamp = -math.inf
        # The same stamps in integer ns (None: none yet in this run).
        self._last_los_ns: int | None = None
        self._last_imu_ns: int | None = None
        self._t0: int | None = None  # the run's time reference, ns
        # The epoch whose outputs are being made: (stamp ns, the same in relative s).
        self._ref: tuple[int, float] = (0, 0.0)
        self._candidate: tuple[int, int] | None = None  # future time base: (last ns, count)
        self._imu_held: tuple[float, FloatArray, FloatArray] | None = None
        self._imu_suspect: tuple[FloatArray, FloatArray] | None = None
        self._imu_bad_run = 0
        self._imu_fault = False
        self._imu_good_since: int | None = None  # ns of the first good sample of a fault
        self._last_good_update = -math.inf
        self._bad_epochs = 0
        self._just_reinitialized = False

    @property
    def time_reference(self) -> int | None:
        """The run's time reference (ns; ``None`` before the first input of a run).

        The filters compute in float seconds relative to it, so their precision does not
        depend on how large the stamps are (wall-clock stamps are ~1.8e18 ns).
        """
        return self._t0

    @property
    def imu_fault(self) -> bool:
        """Whether ``ekf_imu`` has fallen back to GLSDC after a run of bad IMU samples."""
        return self._imu_fault

    def _event(self, reason: Reason, message: str) -> None:
        self.events[reason.value] = self.events.get(reason.value, 0) + 1
        if self.on_event is not None:
            self.on_event(reason, message)

    def _rel(self, t_ns: int) -> float:
        """``t_ns`` in float seconds after the run's time reference."""
        assert self._t0 is not None
        return (t_ns - self._t0) / NS_PER_S

    def _ns(self, t_rel: float) -> int:
        """Relative time ``t_rel`` (s) in ns on the current epoch's time base: the epoch's
        own stamp exactly at the epoch's time, offsets rounded to the ns."""
        ref_ns, ref_rel = self._ref
        if t_rel == ref_rel:
            return ref_ns
        return ref_ns + round((t_rel - ref_rel) * NS_PER_S)

    def _admit(self, t_ns: object, last_ns: int | None, what: str) -> int:
        """Check an input stamp against the run's time (the ROS way, module docstring).

        Returns the stamp (int ns) once it is accepted, after resetting the estimator
        when it starts a new time base (a jump back beyond ``time_jump_back``, or a far
        jump ahead that ``future_confirm`` inputs confirmed).

        Raises:
            RejectedMeasurement: not an integer ns stamp, a stale stamp, a future stamp.
        """
        if not _valid_ns(t_ns):
            raise RejectedMeasurement(
                Reason.MALFORMED, f"{what} stamp {t_ns!r} is not an integer of ns within "
                f"builtin_interfaces/Time",
            )
        t: int = int(cast(int, t_ns))
        cfg = self._config
        if self._t0 is None:
            self._t0 = t
            return t
        if last_ns is not None and t <= last_ns:
            back = last_ns - t
            if back > round(cfg.time_jump_back * NS_PER_S):
                self._new_time_base(t, Reason.TIME_JUMP_BACK, f"{what} stamps jumped back "
                                    f"{back / NS_PER_S:.9g} s: estimator reset")
                return t
            raise RejectedMeasurement(
                Reason.STALE_STAMP,
                f"{what} stamp {t} ns is not later than the last one {last_ns} ns",
            )
        latest = max(v for v in (self._last_los_ns, self._last_imu_ns, self._t0)
                     if v is not None)
        jump = round(cfg.max_stamp_jump * NS_PER_S)
        if t - latest > jump:
            cand = self._candidate
            if cand is not None and cand[0] <= t <= cand[0] + jump:
                cand = (t, cand[1] + 1)
            else:
                cand = (t, 1)
            self._candidate = cand
            if cand[1] >= cfg.future_confirm:
                self._new_time_base(t, Reason.TIME_JUMP_FORWARD, f"{what} stamps jumped ahead "
                                    f"{(t - latest) / NS_PER_S:.9g} s and {cand[1]} inputs "
                                    f"confirmed it: estimator reset")
                return t
            raise RejectedMeasurement(
                Reason.FUTURE_STAMP,
                f"{what} stamp {t} ns is {(t - latest) / NS_PER_S:.9g} s ahead of the recent "
                f"inputs (max_stamp_jump {cfg.max_stamp_jump!r} s)",
            )
        return t

    def _new_time_base(self, t_ns: int, reason: Reason, message: str) -> None:
        """Reset for a new run starting at ``t_ns`` and report the time jump."""
        self.reset()
        self._t0 = t_ns
        self._event(reason, message)

    def _imu_plausible(self, a: FloatArray, g: FloatArray, t_ns: object) -> None:
        """Reject a sample beyond the IMU's range or a spike from the last good sample
        (one that the next sample confirms is a real step and is taken).

        Raises:
            RejectedMeasurement: ``imu_out_of_range`` or ``imu_spike``.
        """
        cfg = self._config
        af, gf = a.tolist(), g.tolist()  # three floats each: cheaper than numpy calls
        a_max = max(abs(af[0]), abs(af[1]), abs(af[2]))
        g_max = max(abs(gf[0]), abs(gf[1]), abs(gf[2]))
        if a_max > cfg.accel_range or g_max > cfg.gyro_range:
            self._imu_rejected()
            raise RejectedMeasurement(
                Reason.IMU_OUT_OF_RANGE,
                f"IMU sample at {t_ns!r} ns beyond the IMU's range: |f| {a_max:.6g} m/s² "
                f"(accel_range {cfg.accel_range!r}), |ω| {g_max:.6g} rad/s (gyro_range "
                f"{cfg.gyro_range!r})",
            )
        held = self._imu_held
        if held is None:
            return
        da = _max_step(af, held[1])
        dg = _max_step(gf, held[2])
        if da <= cfg.accel_max_step and dg <= cfg.gyro_max_step:
            return
        suspect = self._imu_suspect
        if suspect is not None and (
            _max_step(af, suspect[0]) <= cfg.accel_max_step
            and _max_step(gf, suspect[1]) <= cfg.gyro_max_step
        ):
            return  # two samples agree on the new level: a real step
        self._imu_suspect = (a, g)
        self._imu_rejected()
        raise RejectedMeasurement(
            Reason.IMU_SPIKE,
            f"IMU sample at {t_ns!r} ns jumps from the last good one by {da:.6g} m/s² "
            f"(accel_max_step {cfg.accel_max_step!r}), {dg:.6g} rad/s (gyro_max_step "
            f"{cfg.gyro_max_step!r})",
        )

    def _imu_rejected(self) -> None:
        """Count a rejected IMU sample; a run of them is an IMU fault (``ekf_imu``: GLSDC
        poses until the IMU recovers)."""
        self._imu_bad_run += 1
        self._imu_good_since = None
        if (
            self._imu_bad_run >= self._config.imu_fault_run and not self._imu_fault
            and self._config.mode == "ekf_imu"
        ):
            self._imu_fault = True
            self._filter = None
            self._bad_epochs = 0
            self._event(Reason.IMU_FAULT, f"{self._imu_bad_run} IMU samples in a row "
                        f"rejected: GLSDC poses until the IMU recovers")

    def _imu_good(self, t_ns: int) -> None:
        """Book keeping of an accepted IMU sample."""
        self._imu_bad_run = 0
        self._imu_suspect = None
        if self._imu_fault and self._imu_good_since is None:
            self._imu_good_since = t_ns

    def set_mode(self, mode: str) -> None:
        """Switch mode at run time; a new filter starts from the next converged GLSDC pose.

        Raises:
            ConfigError: unknown mode.
        """
        if mode not in MODES:
            raise ConfigError(f"mode {mode!r} is not one of {MODES}")
        if mode == self._config.mode:
            return
        self._config = self._config.with_updates(mode=mode)
        self._filter = None
        self._bad_epochs = 0
        self._imu_fault = False

    def set_gate(self, probability: float) -> None:
        """Change the outlier-gate chi-square probability at run time.

        Raises:
            ConfigError: probability outside (0, 1].
        """
        self._config = self._config.with_updates(outlier_gate=float(probability))
        if self._filter is not None:
            self._filter.set_gate(float(probability))

    # ------------------------------------------------------------------ inputs
    def on_imu(self, t_ns: int, accel: ArrayLike, gyro: ArrayLike) -> None:
        """Take one IMU sample (specific force and rate, sensor frame).

        In ``ekf_imu`` mode the filter propagates to the sample's time with the previous
        sample and holds this one; in the other modes the sample is only remembered. A
        rejected sample leaves the held one in place, so the filter bridges it.

        Args:
            t_ns: ``header.stamp`` of the sample, integer ns.
            accel: (3,) specific force, m/s².
            gyro: (3,) angular rate, rad/s.

        Raises:
            RejectedMeasurement: wrong shape, non-finite values, beyond the IMU's range or
                a spike (:mod:`visnav_estimator.reasons`), a stamp not later than the
                previous IMU sample's or far ahead of the recent inputs.
        """
        a = np.array(accel, dtype=np.float64)
        g = np.array(gyro, dtype=np.float64)
        if a.shape != (3,) or g.shape != (3,):
            raise RejectedMeasurement(
                Reason.BAD_SHAPE, f"IMU sample shapes {a.shape!r}, {g.shape!r}; (3,) expected"
            )
        if not (k.all_finite(a) and k.all_finite(g)):
            self._imu_rejected()
            raise RejectedMeasurement(
                Reason.NON_FINITE,
                f"IMU sample at {t_ns!r} ns is not finite: {a.tolist()!r}, {g.tolist()!r}",
            )
        self._imu_plausible(a, g, t_ns)
        t = self._admit(t_ns, self._last_imu_ns, "IMU")
        stamp = self._rel(t)
        self._last_imu_ns = t
        self._last_imu_stamp = stamp
        self._imu_held = (stamp, a, g)
        self._imu_good(t)
        if isinstance(self._filter, ImuEkf):
            self._filter.take_imu(stamp, a, g)

    def _lookup(self, los: LosSet) -> FloatArray:
        """Beacon positions (N, 3) of the epoch's ids; rejects unknown or repeated ids.

        The positions of an id list seen before come from a cache (an epoch's ids change
        only when a beacon enters or leaves the view).
        """
        ids = np.asarray(los.beacon_ids, dtype=np.int64)
        key = ids.tobytes()
        cached = self._beacon_cache.get(key)
        if cached is not None:
            return cached
        if np.unique(ids).size != ids.size:
            raise RejectedMeasurement(
                Reason.DUPLICATE_BEACON,
                f"epoch at {los.stamp!r} ns repeats a beacon id: {shown(ids)}",
            )
        pos = np.searchsorted(self._sorted_ids, ids)
        pos = np.minimum(pos, self._sorted_ids.size - 1)
        unknown = self._sorted_ids[pos] != ids
        if np.any(unknown):
            raise RejectedMeasurement(
                Reason.UNKNOWN_BEACON,
                f"epoch at {los.stamp!r} ns has beacon id(s) {shown(ids[unknown])} not in "
                f"beacon_ids",
            )
        result: FloatArray = np.ascontiguousarray(self._sorted_beacons[pos])
        if len(self._beacon_cache) >= _BEACON_CACHE_SIZE:
            self._beacon_cache.clear()
        self._beacon_cache[key] = result
        return result

    def _validate(self, los: LosSet) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        stamp = los.stamp
        b = np.ascontiguousarray(los.vectors, dtype=np.float64)
        n = b.shape[0] if b.ndim == 2 else -1
        sig = np.ascontiguousarray(los.sigma, dtype=np.float64)
        off = np.ascontiguousarray(los.t_offset, dtype=np.float64)
        if b.shape != (n, 3) or sig.shape != (n,) or off.shape != (n,):
            raise RejectedMeasurement(
                Reason.BAD_SHAPE,
                f"LOS arrays disagree: vectors {b.shape!r}, sigma {sig.shape!r}, "
                f"t_offset {off.shape!r}",
            )
        code = k.check_epoch(b, sig, off, _UNIT_TOLERANCE)
        if code == k.EPOCH_NON_FINITE:
            raise RejectedMeasurement(
                Reason.NON_FINITE, f"LOS epoch at {stamp!r} ns has NaN/inf values"
            )
        if code == k.EPOCH_BAD_SIGMA:
            reason = Reason.NON_FINITE if not k.all_finite(sig) else Reason.BAD_VALUE
            raise RejectedMeasurement(
                reason, f"LOS epoch at {stamp!r} ns has sigma {shown(sig)}; finite > 0 required"
            )
        if code == k.EPOCH_NON_UNIT:
            norms = np.sqrt(np.einsum("ij,ij->i", b, b))
            raise RejectedMeasurement(
                Reason.BAD_VALUE,
                f"LOS epoch at {stamp!r} ns has non-unit vectors (norms {shown(norms)})",
            )
        beacons = self._lookup(los)
        return b, sig, off, beacons

    def on_los(
        self, los: LosSet, on_estimate: Callable[[StateEstimate], None] | None = None
    ) -> EstimatorOutput:
        """Process one line-of-sight epoch.

        Args:
            los: the epoch's lines of sight (sensor frame), with ``sigma`` (rad) and
                ``t_offset`` (s) per beacon.
            on_estimate: called with the filter's estimate as soon as it exists, before
                this epoch's GLSDC solution (which a running filter does not need) is
                computed: the live node publishes the pose from it. Not called when the
                epoch starts or re-initializes the filter, nor in ``glsdc`` mode; the
                estimate is the one the returned output carries. It must not raise: an
                exception from it ends the epoch there, the filter having taken it
                (:class:`visnav_estimator.prewarm.Rehearsal` does that on purpose, on an
                estimator of its own).

        Returns:
            The epoch's :class:`EstimatorOutput`.

        Raises:
            RejectedMeasurement: invalid input (the estimator is left unchanged).
        """
        b, sig, off, beacons = self._validate(los)
        t = self._admit(los.stamp, self._last_los_ns, "LOS")
        stamp = self._rel(t)
        self._last_los_ns = t
        self._last_los_stamp = stamp
        self._ref = (t, stamp)
        return self._epoch(stamp, b, sig, off, beacons, on_estimate)

    def _epoch(
        self, stamp: float, b: FloatArray, sig: FloatArray, off: FloatArray,
        beacons: FloatArray, on_estimate: Callable[[StateEstimate], None] | None,
    ) -> EstimatorOutput:
        """:meth:`on_los` of a checked epoch at relative time ``stamp`` (s), the epoch
        :attr:`_ref` names (its outputs carry that stamp in ns)."""
        n = b.shape[0]
        glsdc_stamp = stamp + bk.mean_offset(off)
        start = self._glsdc_start()  # before the filter update, which may move the filter
        if self._config.mode == "ekf_imu" and self._imu_fault:
            since = self._imu_good_since
            last = self._last_imu_ns
            if since is not None and last is not None and (
                last - since >= round(self._config.imu_recover_time * NS_PER_S)
            ):
                self._imu_fault = False  # the filter starts again from GLSDC below
            else:
                result = self._solve_glsdc(b, sig, beacons, start)
                if result.converged:
                    self._last_good_update = glsdc_stamp
                return self._glsdc_output(
                    stamp, result, glsdc_stamp, n, "degraded",
                    "IMU fault: GLSDC poses until the IMU recovers",
                )
        if self._config.mode == "glsdc":
            result = self._solve_glsdc(b, sig, beacons, start)
            if result.converged:
                self._last_good_update = glsdc_stamp
            return self._glsdc_output(stamp, result, glsdc_stamp, n)
        health: Health = "ok"
        message = ""
        reinitialized = self._just_reinitialized
        self._just_reinitialized = False
        glsdc: GlsdcResult | None = None
        epoch = (b, sig, beacons)
        if self._filter is None:
            glsdc = self._solve_glsdc(b, sig, beacons, start)
            started = self._start_filter(glsdc, glsdc_stamp, epoch)
            if not started:
                reason = glsdc.reason if not glsdc.converged else "waiting for the first IMU sample"
                return self._empty_output(stamp, glsdc, glsdc_stamp, n, reason)
            return self._filter_output(
                stamp,
                glsdc,
                glsdc_stamp,
                n,
                None,
                "initializing",
                "filter initialized from GLSDC",
            )
        filt = self._filter
        if n > 0 and stamp - self._last_good_update > self._config.max_coast_time:
            glsdc = self._solve_glsdc(b, sig, beacons, start)
            if glsdc.converged:
                # Too long without an update: restart from this epoch's GLSDC pose,
                # keeping what the IMU filter knows about the biases.
                self._filter = None
                self._start_filter(glsdc, glsdc_stamp, epoch, carry=filt)
                return self._filter_output(
                    stamp,
                    glsdc,
                    glsdc_stamp,
                    n,
                    None,
                    "reinitialized",
                    f"no accepted update for more than max_coast_time "
                    f"{self._config.max_coast_time!r} s",
                )
        try:
            update = filt.step_epoch(stamp, b, sig, beacons, off)
        except EstimatorError as err:
            # A numerically broken filter (e.g. a singular innovation covariance).
            if glsdc is None:
                glsdc = self._solve_glsdc(b, sig, beacons, start)
            return self._reinitialize(
                stamp, glsdc, glsdc_stamp, n, epoch, f"filter failed: {err}"
            )
        if update.n_accepted > 0:
            self._last_good_update = filt.t
        bad = update.n_offered > 0 and (
            update.n_accepted == 0
            or update.nis > _nis_threshold(update.dof, self._config.outlier_gate)
        )
        self._bad_epochs = self._bad_epochs + 1 if bad else 0
        P = filt.covariance_view()
        pos_std = math.sqrt(max(P[0, 0], P[1, 1], P[2, 2]))
        if self._bad_epochs >= self._config.divergence_epochs or (
            pos_std > self._config.max_position_std
        ):
            why = (
                f"position sigma {pos_std:.3g} m > max_position_std"
                if pos_std > self._config.max_position_std
                else f"{self._bad_epochs} consecutive epochs beyond the NIS gate"
            )
            if glsdc is None:
                glsdc = self._solve_glsdc(b, sig, beacons, start)
            return self._reinitialize(stamp, glsdc, glsdc_stamp, n, epoch, f"diverged: {why}")
        est = self._estimate_from(filt, update.out, update.P_out, stamp)
        if on_estimate is not None:
            on_estimate(est)
        if glsdc is None:
            glsdc = self._solve_glsdc(b, sig, beacons, start)
        if n == 0:
            health, message = "coasting", COASTING_MESSAGE
        elif bad:
            health = "degraded"
            message = degraded_message(update.n_offered, update.n_accepted, update.nis,
                                       update.dof)
        elif reinitialized:
            health = "reinitialized"
        return self._filter_output(stamp, glsdc, glsdc_stamp, n, update, health, message, est)

    def process_block(
        self, block: InputBlock
    ) -> list[EstimatorOutput | RejectedMeasurement | VisnavMsgsError | None]:
        """Process a block of inputs in order: :meth:`on_imu` and :meth:`on_los` of each.

        The same results, bit for bit, and the same state afterwards as those calls one
        input at a time. The epochs of a filter running normally (in the ``glsdc`` mode:
        the warm-started GLSDC epochs) are processed by one compiled call that releases
        the GIL (:mod:`visnav_estimator.block_kernels`); every other input (a rejected
        one, the filter's start or restart, a cold start or fallback of GLSDC) goes
        through :meth:`on_imu`/:meth:`on_los` as it comes.

        Args:
            block: the inputs (:meth:`InputBlock.from_inputs`).

        Returns:
            For each input: its :class:`EstimatorOutput` (a line-of-sight set), ``None``
            (an IMU sample taken, or an input marked to skip), or the exception that
            rejected it (:class:`RejectedMeasurement`, or
            :class:`visnav_msgs_py.errors.VisnavMsgsError` from a set's own checks).
        """
        records = self.process_block_records(block)
        results = [records.taken.get(i) for i in range(block.kind.shape[0])]
        outs = self.record_outputs(records.mode, records.rec_f, records.rec_i, records.stamps)
        for i, out in zip(np.flatnonzero(records.done == bk.DONE_LOS).tolist(), outs,
                          strict=True):
            results[i] = out
        return results

    def process_block_records(self, block: InputBlock) -> BlockRecords:
        """:meth:`process_block`, with the compiled epochs' outputs left as records.

        The same processing and state afterwards; an output of the compiled call is a
        row of :attr:`BlockRecords.rec_f` and :attr:`BlockRecords.rec_i` instead of an
        :class:`EstimatorOutput` (:meth:`process_block` makes those of them), for a
        caller that renders the records as they are
        (:func:`visnav_estimator.outputs.render_records`).
        """
        m = block.kind.shape[0]
        done = np.empty(m, dtype=np.int64)
        n_los = int(np.count_nonzero(block.kind == bk.KIND_LOS))
        rec_f = np.empty((n_los, bk.R_SIZE))
        rec_i = np.empty((n_los, bk.RI_SIZE), dtype=np.int64)
        taken: dict[int, EstimatorOutput | RejectedMeasurement | VisnavMsgsError | None] = {}
        rec_ns = np.empty(n_los, dtype=np.int64)
        first = 0
        used = 0
        rel: FloatArray | None = None
        rel_t0: int | None = None
        while first < m:
            if self._t0 is None:
                # A new run starts with this input: its time reference comes from it.
                if block.kind[first] == bk.KIND_SKIP:
                    done[first] = bk.DONE_SKIPPED
                else:
                    done[first] = DONE_TAKEN
                    taken[first] = self._take(block, first)
                first += 1
                continue
            if rel is None or rel_t0 != self._t0:
                rel = (block.stamps - self._t0) / NS_PER_S  # as _rel, correctly rounded
                rel_t0 = self._t0
            state = self._block_state()
            nxt, n_rec = bk.run_block(
                block.kind, rel, block.imu, block.start, block.sizes, block.ids,
                block.vectors, block.sigma, block.t_offset, first, state.st, state.x, state.P,
                state.u, state.held, state.last_glsdc, state.cfg, state.nis_threshold,
                self._sorted_ids, self._sorted_beacons, done, rec_f[used:], rec_i[used:],
            )
            self._adopt_block_state(state, self._last_converged(rec_f[used:used + n_rec],
                                                                rec_i[used:used + n_rec]))
            if nxt > first:
                span = done[first:nxt]
                stamps = block.stamps[first:nxt]
                los = stamps[span == bk.DONE_LOS]
                rec_ns[used:used + n_rec] = los
                if los.size:
                    self._last_los_ns = int(los[-1])
                    self._ref = (self._last_los_ns, self._last_los_stamp)
                imus = stamps[span == bk.DONE_IMU]
                if imus.size:
                    self._last_imu_ns = int(imus[-1])
                    self._imu_good(int(imus[0]))
            used += n_rec
            if nxt < m:
                done[nxt] = DONE_TAKEN
                taken[nxt] = self._take(block, nxt)
            first = nxt + 1
        return BlockRecords(
            self._config.mode, done, rec_f[:used], rec_i[:used], rec_ns[:used], taken
        )

    @staticmethod
    def _last_converged(rec_f: FloatArray, rec_i: NDArray[np.int64]) -> GlsdcResult | None:
        """The GLSDC result of the last record whose GLSDC converged (None: none did)."""
        hits = np.flatnonzero(rec_i[:, bk.RI_GLSDC] == bk.GLSDC_CONVERGED)
        if hits.size == 0:
            return None
        r = int(hits[-1])
        n, _, _, _, _, iterations, halvings = rec_i[r].tolist()
        return pose_result(
            iterations, float(rec_f[r, bk.R_COND]), float(rec_f[r, bk.R_J]), n, "warm",
            halvings, rec_f[r, bk.R_POSE:bk.R_POSE + 42].copy(),
        )

    def _take(
        self, block: InputBlock, i: int
    ) -> EstimatorOutput | RejectedMeasurement | VisnavMsgsError | None:
        """Input ``i`` of ``block`` through :meth:`on_imu`/:meth:`on_los`."""
        item = block.inputs[i]
        if item is None:
            return None
        try:
            if isinstance(item, LosSet):
                return self.on_los(item)
            self.on_imu(*item)
        except (RejectedMeasurement, VisnavMsgsError) as err:
            return err
        return None

    def _block_state(self) -> _BlockState:
        """The state arrays and constants of :func:`block_kernels.run_block` (a copy)."""
        cfg_ = self._config
        st = np.zeros(bk.ST_SIZE)
        st[bk.ST_LAST_LOS] = self._last_los_stamp
        st[bk.ST_LAST_IMU] = self._last_imu_stamp
        st[bk.ST_LAST_GOOD] = self._last_good_update
        st[bk.ST_BAD] = self._bad_epochs
        st[bk.ST_JUST_REINIT] = self._just_reinitialized
        st[bk.ST_IMU_DT] = math.nan
        held = np.zeros(7)
        if self._imu_held is not None:
            st[bk.ST_HAS_HELD] = 1.0
            held[0] = self._imu_held[0]
            held[1:4] = self._imu_held[1]
            held[4:7] = self._imu_held[2]
        last = np.zeros(6)
        if self._last_glsdc is not None and self._last_glsdc.converged:
            st[bk.ST_HAS_GLSDC] = 1.0
            last[0:3] = self._last_glsdc.p
            last[3:6] = self._last_glsdc.sigma
        c = np.zeros(bk.CFG_SIZE)
        c[bk.CFG_MODE] = _BLOCK_MODES[cfg_.mode]
        c[bk.CFG_MAX_COAST] = cfg_.max_coast_time
        c[bk.CFG_DIVERGENCE_EPOCHS] = cfg_.divergence_epochs
        c[bk.CFG_MAX_POSITION_STD] = cfg_.max_position_std
        c[bk.CFG_UNIT_TOLERANCE] = _UNIT_TOLERANCE
        gs = self._glsdc_settings
        c[bk.CFG_MAX_ITERATIONS] = gs.max_iterations
        c[bk.CFG_MAX_HALVINGS] = gs.max_halvings
        c[bk.CFG_TOLERANCE] = gs.tolerance
        c[bk.CFG_MAX_CONDITION] = gs.max_condition
        c[bk.CFG_MIN_BEACONS] = gs.min_beacons
        c[bk.CFG_SO_THRESHOLD] = SECOND_ORDER_THRESHOLD
        c[bk.CFG_SO_MAX_RELATIVE] = SECOND_ORDER_MAX_RELATIVE
        c[bk.CFG_SO_STEP] = SECOND_ORDER_STEP
        c[bk.CFG_GROUP_TOLERANCE] = TIME_GROUP_TOLERANCE
        c[bk.CFG_GATE_WARMUP] = GATE_WARMUP_UPDATES
        # The kernel leaves far jumps to _admit (conservatively: rounding never decides).
        c[bk.CFG_MAX_JUMP] = 0.999 * cfg_.max_stamp_jump
        c[bk.CFG_ACCEL_RANGE] = cfg_.accel_range
        c[bk.CFG_GYRO_RANGE] = cfg_.gyro_range
        c[bk.CFG_ACCEL_STEP] = cfg_.accel_max_step
        c[bk.CFG_GYRO_STEP] = cfg_.gyro_max_step
        filt = self._filter
        if filt is None:
            x, P, u = np.zeros(15), np.zeros((15, 15)), np.zeros(k.IMU_MODEL_SIZE)
        else:
            st[bk.ST_HAS_FILTER] = 1.0
            st[bk.ST_T], st[bk.ST_UPDATES], x, P = filt.kernel_state()
            c[bk.CFG_GATE] = filt.gate
            if isinstance(filt, ImuEkf):
                u, st[bk.ST_IMU_DT], c[bk.CFG_NG2], held_stamp = filt.held_model()
                if not math.isnan(held_stamp):
                    st[bk.ST_FILTER_IMU] = 1.0
                    st[bk.ST_FILTER_IMU_STAMP] = held_stamp
            else:
                assert isinstance(filt, ZeroAccelEkf)
                u = np.zeros(k.IMU_MODEL_SIZE)
                c[bk.CFG_Q_VELOCITY], c[bk.CFG_Q_RATE] = filt.process_noise
        n_ids = len(cfg_.beacon_ids)
        gate = cfg_.outlier_gate
        thresholds = np.array([_nis_threshold(d, gate) if d else 0.0
                               for d in range(2 * n_ids + 1)])
        return _BlockState(st, x, P, u, held, last, c, thresholds)

    def _adopt_block_state(
        self, state: _BlockState, last_glsdc: GlsdcResult | None
    ) -> None:
        """Take back the state :func:`block_kernels.run_block` left in ``state``."""
        st, held = state.st, state.held
        self._last_los_stamp = float(st[bk.ST_LAST_LOS])
        self._last_imu_stamp = float(st[bk.ST_LAST_IMU])
        self._last_good_update = float(st[bk.ST_LAST_GOOD])
        self._bad_epochs = int(st[bk.ST_BAD])
        if st[bk.ST_HAS_HELD] and (self._imu_held is None or self._imu_held[0] != held[0]):
            self._imu_held = (float(held[0]), held[1:4].copy(), held[4:7].copy())
        if last_glsdc is not None:
            self._last_glsdc = last_glsdc
        filt = self._filter
        if filt is None:
            return
        filt.adopt_kernel_state(float(st[bk.ST_T]), int(st[bk.ST_UPDATES]), state.x, state.P)
        if isinstance(filt, ImuEkf):
            filt.adopt_held_model(
                float(st[bk.ST_IMU_DT]),
                float(st[bk.ST_FILTER_IMU_STAMP]) if st[bk.ST_FILTER_IMU] else math.nan,
            )

    @property
    def glsdc_settings(self) -> GlsdcSettings:
        """The GLSDC settings the estimator solves with (from its configuration)."""
        return self._glsdc_settings

    def record_outputs(
        self, mode: str, rec_f: FloatArray, rec_i: NDArray[np.int64],
        stamps: NDArray[np.int64],
    ) -> list[EstimatorOutput]:
        """The :class:`EstimatorOutput` of each record of :meth:`process_block_records`
        made in ``mode``, with its epoch stamp (ns) from ``stamps`` (the estimator's state
        is not read: the records hold it all)."""
        saved = self._ref
        try:
            return self._record_outputs(mode, rec_f, rec_i, stamps.tolist())
        finally:
            self._ref = saved

    def _record_outputs(
        self, mode: str, rec_f: FloatArray, rec_i: NDArray[np.int64], stamps: list[int]
    ) -> list[EstimatorOutput]:
        imu_mode = mode == "ekf_imu"
        settings = self._glsdc_settings
        results: list[EstimatorOutput] = []
        ints = rec_i.tolist()
        heads = rec_f[:, : bk.R_OUT].tolist()
        for r in range(rec_f.shape[0]):
            rf = rec_f[r]
            n, used, dof, health_code, outcome, iterations, halvings = ints[r]
            stamp, glsdc_stamp, _, nis, since, cond, cost = heads[r]
            self._ref = (stamps[r], stamp)
            if mode == "glsdc":
                if outcome == bk.GLSDC_CONVERGED:
                    glsdc = pose_result(
                        iterations, cond, cost, n, "warm", halvings,
                        rf[bk.R_POSE:bk.R_POSE + 42],
                    )
                    results.append(self._glsdc_output(stamp, glsdc, glsdc_stamp, n))
                else:
                    glsdc = too_few_result(n, settings, "warm")
                    results.append(EstimatorOutput(
                        stamps[r], mode, None, glsdc, self._ns(glsdc_stamp), n, 0, 0.0, 0,
                        since if math.isfinite(since) else math.inf, "no_pose", glsdc.reason,
                    ))
                continue
            out = rf[bk.R_OUT:bk.R_OUT + 12]
            P_out = rf[bk.R_P_OUT:bk.R_P_OUT + 144].reshape(12, 12)
            if imu_mode:
                bias = rf[bk.R_BIAS:bk.R_BIAS + 6]
                est = StateEstimate(
                    stamps[r], out[0:3], out[3:6], out[6:9], out[9:12], P_out, bias[0:3],
                    bias[3:6], rf[bk.R_P_BIAS:bk.R_P_BIAS + 36].reshape(6, 6),
                )
            else:
                est = StateEstimate(
                    stamps[r], out[0:3], out[3:6], out[6:9], out[9:12], P_out
                )
            if outcome == bk.GLSDC_CONVERGED:
                glsdc = pose_result(
                    iterations, cond, cost, n, "warm", halvings,
                    rf[bk.R_POSE:bk.R_POSE + 42],
                )
            else:
                glsdc = too_few_result(n, settings, "warm")
            health: Health
            if health_code == bk.HEALTH_OK:
                health, message = "ok", ""
            elif health_code == bk.HEALTH_COASTING:
                health, message = "coasting", COASTING_MESSAGE
            else:
                health, message = "degraded", degraded_message(n, used, nis, dof)
            results.append(EstimatorOutput(
                stamps[r], mode, est, glsdc, self._ns(glsdc_stamp), n, used, nis, dof, since,
                health,
                message,
            ))
        return results

    # ------------------------------------------------------------------ internals
    def _reinitialize(
        self,
        stamp: float,
        glsdc: GlsdcResult,
        glsdc_stamp: float,
        n: int,
        epoch: tuple[FloatArray, FloatArray, FloatArray],
        why: str,
    ) -> EstimatorOutput:
        """Drop the filter and restart it from this epoch's GLSDC pose, if it has one."""
        self._filter = None
        self._bad_epochs = 0
        if self._start_filter(glsdc, glsdc_stamp, epoch):
            return self._filter_output(stamp, glsdc, glsdc_stamp, n, None, "reinitialized", why)
        self._just_reinitialized = True
        return self._empty_output(stamp, glsdc, glsdc_stamp, n, why)

    def _glsdc_start(self) -> tuple[FloatArray, FloatArray] | None:
        """GLSDC's warm start: the last converged solution, else the filter's pose (a
        copy), else none (a cold start)."""
        if self._last_glsdc is not None and self._last_glsdc.converged:
            return (self._last_glsdc.p, self._last_glsdc.sigma)
        if self._filter is not None:
            x = self._filter.x
            return (x[0:3], x[3:6])
        return None

    def _solve_glsdc(
        self, b: FloatArray, sig: FloatArray, beacons: FloatArray,
        x0: tuple[FloatArray, FloatArray] | None,
    ) -> GlsdcResult:
        result = solve(b, sig, beacons, x0, self._glsdc_settings)
        if result.converged:
            self._last_glsdc = result
        elif b.shape[0] >= self._glsdc_settings.min_beacons:
            self._last_glsdc = None  # a failed warm start: next epoch starts afresh
        return result

    def _start_filter(
        self,
        glsdc: GlsdcResult,
        t: float,
        los: tuple[FloatArray, FloatArray, FloatArray],
        carry: LosEkf | None = None,
    ) -> bool:
        """Initialize the mode's filter from a converged GLSDC pose; False if impossible.

        The pose covariance is GLSDC's with the second-order terms of the bearing model
        (:func:`visnav_estimator.ekf.pose_covariance_second_order`) for the epoch's
        lines of sight ``los = (b (N, 3), sigma (N,), beacons (N, 3))``.
        ``carry``: a previous IMU filter whose bias estimates and covariance to keep.
        """
        if not glsdc.converged:
            return False
        cfg = self._config
        c = cfg.initial_covariance
        P_pose = pose_covariance_second_order(glsdc.p, glsdc.sigma, glsdc.P, *los)
        filt: LosEkf
        if cfg.mode == "ekf":
            ekf = ZeroAccelEkf(
                EkfSettings(
                    initial_covariance=c,
                    q_velocity=cfg.q_velocity,
                    q_rate=cfg.q_rate,
                    outlier_gate=cfg.outlier_gate,
                )
            )
            P0 = c * np.eye(12)
            P0[:6, :6] = P_pose
            ekf.initialize(t, glsdc.p, glsdc.sigma, P0=P0)
            filt = ekf
        else:
            if self._imu_held is None:
                return False
            imu = ImuEkf(
                ImuEkfSettings(
                    initial_covariance=c,
                    accel_noise=cfg.accel_noise,
                    gyro_noise=cfg.gyro_noise,
                    q_accel_bias=cfg.q_accel_bias,
                    q_gyro_bias=cfg.q_gyro_bias,
                    gravity=cfg.gravity,
                    outlier_gate=cfg.outlier_gate,
                )
            )
            stamp, a, g = self._imu_held
            imu.on_imu(stamp, a, g)
            P0 = c * np.eye(15)
            P0[:6, :6] = P_pose
            P0[9:12, 9:12] = cfg.initial_accel_bias_std**2 * np.eye(3)
            P0[12:15, 12:15] = cfg.initial_gyro_bias_std**2 * np.eye(3)
            bias = np.zeros(6)
            if isinstance(carry, ImuEkf):
                bias, P0[9:15, 9:15] = carry.biases()
            imu.initialize(
                max(t, stamp),
                glsdc.p,
                glsdc.sigma,
                accel_bias=bias[:3],
                gyro_bias=bias[3:],
                P0=P0,
            )
            filt = imu
        self._filter = filt
        self._last_good_update = filt.t
        self._bad_epochs = 0
        return True

    def _glsdc_output(
        self, stamp: float, glsdc: GlsdcResult, glsdc_stamp: float, n: int,
        health: Health = "ok", message: str = "",
    ) -> EstimatorOutput:
        if not glsdc.converged:
            return self._empty_output(stamp, glsdc, glsdc_stamp, n,
                                      f"{message}; {glsdc.reason}" if message else glsdc.reason)
        P = np.zeros((12, 12))
        P[:6, :6] = glsdc.P
        P[6:, 6:] = UNKNOWN_VARIANCE * np.eye(6)
        est = StateEstimate(
            stamp=self._ns(glsdc_stamp),
            position=glsdc.p.copy(),
            sigma=glsdc.sigma.copy(),
            velocity=np.zeros(3),
            omega=np.zeros(3),
            P=P,
        )
        return EstimatorOutput(
            stamp=self._ns(stamp),
            mode=self._config.mode if health != "ok" else "glsdc",
            estimate=est,
            glsdc=glsdc,
            glsdc_stamp=self._ns(glsdc_stamp),
            n_beacons=n,
            n_used=glsdc.n_beacons,
            nis=0.0,
            nis_dof=0,
            time_since_update=0.0,
            health=health,
            message=message,
        )

    def _empty_output(
        self, stamp: float, glsdc: GlsdcResult, glsdc_stamp: float, n: int, message: str
    ) -> EstimatorOutput:
        since = stamp - self._last_good_update
        return EstimatorOutput(
            stamp=self._ns(stamp),
            mode=self._config.mode,
            estimate=None,
            glsdc=glsdc,
            glsdc_stamp=self._ns(glsdc_stamp),
            n_beacons=n,
            n_used=0,
            nis=0.0,
            nis_dof=0,
            time_since_update=since if math.isfinite(since) else math.inf,
            health="no_pose",
            message=message,
        )

    def _filter_output(
        self,
        stamp: float,
        glsdc: GlsdcResult,
        glsdc_stamp: float,
        n: int,
        update: EpochStep | None,
        health: Health,
        message: str,
        est: StateEstimate | None = None,
    ) -> EstimatorOutput:
        filt = self._filter
        assert filt is not None  # every caller has just started or updated it
        if est is None:
            out, P = filt.output(stamp)
            est = self._estimate_from(filt, out, P, stamp)
        return EstimatorOutput(
            stamp=self._ns(stamp),
            mode=self._config.mode,
            estimate=est,
            glsdc=glsdc,
            glsdc_stamp=self._ns(glsdc_stamp),
            n_beacons=n,
            n_used=update.n_accepted if update is not None else 0,
            nis=update.nis if update is not None else 0.0,
            nis_dof=update.dof if update is not None else 0,
            time_since_update=max(0.0, filt.t - self._last_good_update),
            health=health,
            message=message,
        )

    def estimate(self) -> StateEstimate | None:
        """The running filter's current estimate at the filter's own time (after an epoch:
        its latest beacon sample time, which ``stamp`` says), ``None`` without a filter.
        An epoch's :attr:`EstimatorOutput.estimate` is this brought back to the epoch's
        stamp."""
        filt = self._filter
        if filt is None:
            return None
        out, P = filt.output()
        return self._estimate_from(filt, out, P, filt.t)

    def _estimate_from(
        self, filt: LosEkf, out: FloatArray, P: FloatArray, t: float
    ) -> StateEstimate:
        """The estimate of ``filt``'s published state ``out`` (12,), ``P`` (12, 12) at the
        run-relative time ``t`` (s) it was brought to."""
        if isinstance(filt, ImuEkf):
            bias, Pb = filt.biases()
            return StateEstimate(
                stamp=self._ns(t),
                position=out[0:3],
                sigma=out[3:6],
                velocity=out[6:9],
                omega=out[9:12],
                P=P,
                accel_bias=bias[0:3],
                gyro_bias=bias[3:6],
                P_bias=Pb,
            )
        assert isinstance(filt, ZeroAccelEkf)
        return StateEstimate(
            stamp=self._ns(t),
            position=out[0:3],
            sigma=out[3:6],
            velocity=out[6:9],
            omega=out[9:12],
            P=P,
        )
