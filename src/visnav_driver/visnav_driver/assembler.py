"""Beacon cycles from measurement frames, and calibrated line-of-sight sets from cycles.

The sensor time-multiplexes the beacons (seed §2.3): within one beacon cycle (epoch) each
active beacon is lit in its own slot and sampled once. Every sample arrives as a
MEASUREMENT (four terminal voltages) or MEASUREMENT_NORMALIZED frame
(``docs/serial_protocol.md``) carrying the cycle counter; the last one of a cycle carries
END_OF_CYCLE.

:class:`CycleAssembler` groups samples into :class:`Cycle` records: a cycle closes on its
END_OF_CYCLE sample or, when that frame was lost, on the first sample of another cycle.

:func:`cycle_to_los` turns a cycle into the ``los`` set (SPEC §3), vectorized over the
beacons:

1. normalized voltages (eq. 2.11)::

       V_y = (V_right − V_left) / (V_right + V_left)
       V_z = (V_up − V_down) / (V_up + V_down)

2. ideal image coordinates ``(ȳ, z̄) = calibration.apply(V)`` (m; the ideal linear map of
   eq. 3.5–3.6 without a calibration file),
3. the unit line of sight (co-linearity, eq. 2.7)::

       b = (f, −ȳ, −z̄) / sqrt(f² + ȳ² + z̄²)

4. its 1-sigma angle ``calibration.sigma_los(r)``, ``r = sqrt(ȳ² + z̄²)`` (eq. 3.27),
5. ``t_offset`` = sample time − cycle stamp (s); the cycle stamp is the time of the
   cycle's first sample.

Saturated samples (and samples of unknown beacons, with a zero terminal-pair sum, with
non-finite values, or outside the calibration's domain) never reach the ``los`` set; each
kind is counted in :class:`CycleResult`.

:class:`SensorClock` maps the sensor's microsecond clock to host (ROS) time.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np
import numpy.typing as npt
from visnav_msgs_py.los import LosSet
from visnav_msgs_py.serial_protocol import (
    Measurement,
    MeasurementFlags,
    MeasurementNormalized,
    unwrap_timestamp,
)

from visnav_driver.errors import AssemblyError

FloatArray = npt.NDArray[np.float64]

_SATURATED = int(MeasurementFlags.SATURATED)
_AMBIENT_HIGH = int(MeasurementFlags.AMBIENT_HIGH)
_END_OF_CYCLE = int(MeasurementFlags.END_OF_CYCLE)


class LineOfSightModel(Protocol):
    """What :func:`cycle_to_los` needs of a calibration (``visnav_driver.calibration``)."""

    def line_of_sight(self, v: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """``(N, 2)`` normalized voltages → ``(N, 3)`` unit LOS and ``(N,)`` sigma, rad."""
        ...

    def in_domain(self, v: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """``(N,)`` True where the voltages are inside the fitted domain."""
        ...


@dataclass(frozen=True, eq=False)
class Cycle:
    """The samples of one beacon cycle, in arrival order.

    Attributes:
        cycle: The sensor's cycle counter.
        complete: True when closed by its END_OF_CYCLE sample (False: closed because a
            later cycle started or the link was lost, the end frame being missing).
        t_us: ``(N,)`` int64 unwrapped sensor sample times, µs.
        beacon_ids: ``(N,)`` uint32 beacon ids.
        slots: ``(N,)`` int64 slot indices.
        flags: ``(N,)`` int64 :class:`MeasurementFlags` bits.
        terminals: ``(N, 4)`` ``V_left, V_right, V_up, V_down`` (V); NaN rows for
            samples that arrived as the normalized pair.
        normalized: ``(N, 2)`` ``V_y, V_z`` of normalized samples; NaN rows for samples
            that arrived as four terminal voltages.
        energy: ``(N,)`` received peak signal, fraction of saturation.
    """

    cycle: int
    complete: bool
    t_us: npt.NDArray[np.int64]
    beacon_ids: npt.NDArray[np.uint32]
    slots: npt.NDArray[np.int64]
    flags: npt.NDArray[np.int64]
    terminals: FloatArray
    normalized: FloatArray
    energy: FloatArray

    @property
    def saturated(self) -> npt.NDArray[np.bool_]:
        """``(N,)`` True for samples flagged SATURATED."""
        out: npt.NDArray[np.bool_] = (self.flags & _SATURATED) != 0
        return out

    @property
    def ambient_high(self) -> npt.NDArray[np.bool_]:
        """``(N,)`` True for samples flagged AMBIENT_HIGH."""
        out: npt.NDArray[np.bool_] = (self.flags & _AMBIENT_HIGH) != 0
        return out


class CycleAssembler:
    """Group measurement samples into beacon cycles.

    Sample times are unwrapped from the u32 wire value into a monotonic µs count
    (:func:`visnav_msgs_py.serial_protocol.unwrap_timestamp`).
    """

    def __init__(self) -> None:
        self._cycle: int | None = None
        self._rows: list[
            tuple[int, int, int, int, float, float, float, float, float, float, float]
        ] = []
        self._last_t: int | None = None
        self.cycles_complete = 0
        self.cycles_incomplete = 0

    def push(self, sample: Measurement | MeasurementNormalized) -> list[Cycle]:
        """Add one sample; return the cycles it closes (zero, one or two).

        Args:
            sample: A decoded measurement frame payload.

        Returns:
            Closed cycles, oldest first.
        """
        out: list[Cycle] = []
        if self._cycle is not None and sample.cycle != self._cycle and self._rows:
            out.append(self._close(complete=False))
        self._cycle = sample.cycle
        t = unwrap_timestamp(sample.t_us, self._last_t)
        self._last_t = t
        nan = float("nan")
        if isinstance(sample, Measurement):
            row = (
                t,
                sample.beacon_id,
                sample.slot,
                sample.flags,
                sample.v_left,
                sample.v_right,
                sample.v_up,
                sample.v_down,
                nan,
                nan,
                sample.energy,
            )
        else:
            row = (
                t,
                sample.beacon_id,
                sample.slot,
                sample.flags,
                nan,
                nan,
                nan,
                nan,
                sample.v_y,
                sample.v_z,
                sample.energy,
            )
        self._rows.append(row)
        if sample.flags & _END_OF_CYCLE:
            out.append(self._close(complete=True))
        return out

    def flush(self) -> Cycle | None:
        """Close the open cycle (e.g. on link loss); ``None`` when there is none."""
        if not self._rows:
            return None
        return self._close(complete=False)

    def reset(self) -> None:
        """Drop the open cycle and the timestamp history (a new connection)."""
        self._rows.clear()
        self._cycle = None
        self._last_t = None

    def _close(self, complete: bool) -> Cycle:
        rows = np.array(self._rows, dtype=np.float64)  # integers < 2**53 stay exact
        ints = rows[:, :4].astype(np.int64)
        cycle = Cycle(
            cycle=int(self._cycle) if self._cycle is not None else -1,
            complete=complete,
            t_us=ints[:, 0],
            beacon_ids=ints[:, 1].astype(np.uint32),
            slots=ints[:, 2],
            flags=ints[:, 3],
            terminals=rows[:, 4:8],
            normalized=rows[:, 8:10],
            energy=rows[:, 10],
        )
        self._rows = []
        if complete:
            self.cycles_complete += 1
        else:
            self.cycles_incomplete += 1
        return cycle


def normalized_voltages(terminals: npt.ArrayLike) -> FloatArray:
    """Normalized voltages of eq. 2.11 from terminal voltages.

    Args:
        terminals: ``(N, 4)`` ``V_left, V_right, V_up, V_down``, V.

    Returns:
        ``(N, 2)`` ``V_y = (V_r − V_l)/(V_r + V_l)``, ``V_z = (V_u − V_d)/(V_u + V_d)``;
        NaN where a pair sums to zero.

    Raises:
        AssemblyError: ``terminals`` is not ``(N, 4)``.
    """
    v = np.asarray(terminals, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 4:
        raise AssemblyError(f"terminal voltages must have shape (N, 4), got {v.shape!r}")
    num = np.column_stack((v[:, 1] - v[:, 0], v[:, 2] - v[:, 3]))
    den = np.column_stack((v[:, 1] + v[:, 0], v[:, 2] + v[:, 3]))
    with np.errstate(divide="ignore", invalid="ignore"):
        out: FloatArray = np.where(den != 0.0, num / np.where(den != 0.0, den, 1.0), np.nan)
    return out


class CycleResult(NamedTuple):
    """A cycle's ``los`` set and what was dropped from it.

    Attributes:
        los: The calibrated set (possibly empty: ``len(los.beacon_ids) == 0``).
        saturated: Samples dropped because flagged SATURATED.
        unknown_beacon: Samples of beacons not in the configured ids.
        invalid: Samples with a zero terminal-pair sum or non-finite values.
        out_of_domain: Samples outside the calibration's voltage domain.
    """

    los: LosSet
    saturated: int
    unknown_beacon: int
    invalid: int
    out_of_domain: int


def cycle_to_los(
    cycle: Cycle,
    calibration: LineOfSightModel,
    stamp: int,
    frame_id: str = "visnav_sensor",
    beacon_ids: Sequence[int] | npt.NDArray[np.integer] | None = None,
) -> CycleResult:
    """Calibrated line-of-sight set of one cycle (SPEC §3), vectorized over beacons.

    Args:
        cycle: The closed cycle.
        calibration: Voltage → LOS model (:class:`visnav_driver.calibration.Calibration`).
        stamp: ROS time of the cycle's first sample, integer ns (``header.stamp``).
        frame_id: Sensor frame id.
        beacon_ids: Accepted beacon ids; ``None`` or empty accepts every id.

    Returns:
        The set and the counts of dropped samples. Points keep the arrival order;
        ``t_offset`` is each sample's time minus the cycle's first sample time, s;
        ``intensity`` is the received energy (fraction of saturation).
    """
    n = cycle.beacon_ids.shape[0]
    v = (
        np.where(np.isnan(cycle.normalized), normalized_voltages(cycle.terminals), cycle.normalized)
        if n
        else np.empty((0, 2))
    )
    t_offset_all = (cycle.t_us - cycle.t_us[0]).astype(np.float64) * 1e-6 if n else np.empty(0)
    sat = cycle.saturated
    if beacon_ids is not None and len(beacon_ids) > 0:
        known = np.isin(cycle.beacon_ids, np.asarray(beacon_ids, dtype=np.int64))
    else:
        known = np.ones(n, dtype=bool)
    finite = np.all(np.isfinite(v), axis=1) & np.isfinite(cycle.energy)
    keep = ~sat & known & finite
    domain = np.ones(n, dtype=bool)
    if np.any(keep):
        domain[keep] = calibration.in_domain(v[keep])
    use = keep & domain
    vu = v[use]
    if vu.shape[0]:
        vectors, sigma = calibration.line_of_sight(vu)
    else:
        vectors, sigma = np.empty((0, 3)), np.empty(0)
    los = LosSet(
        stamp=stamp,
        beacon_ids=cycle.beacon_ids[use].astype(np.uint32),
        vectors=np.asarray(vectors, dtype=np.float64),
        sigma=np.asarray(sigma, dtype=np.float64),
        v_y=vu[:, 0].copy(),
        v_z=vu[:, 1].copy(),
        intensity=cycle.energy[use].copy(),
        t_offset=t_offset_all[use],
        frame_id=frame_id,
    )
    return CycleResult(
        los=los,
        saturated=int(np.count_nonzero(sat)),
        unknown_beacon=int(np.count_nonzero(~sat & ~known)),
        invalid=int(np.count_nonzero(~sat & known & ~finite)),
        out_of_domain=int(np.count_nonzero(keep & ~domain)),
    )


class SensorClock:
    """Map the sensor clock (µs, unwrapped) to host time (integer ns).

    The offset ``host − sensor`` is tracked as the minimum over received frames (the
    least-delayed frame), allowed to rise by ``drift`` seconds per sensor second so a
    sensor clock slower than the host is followed:
    ``offset_k = min(offset_{k−1} + drift·Δt_k, host_k − sensor_k)``.

    Times are integers of nanoseconds throughout, so a host stamp of about 1.8e9 s (wall
    clock) is as exact as one near 0: only the drift allowance is rounded, to 1 ns.

    Args:
        drift: Allowed clock-rate difference, s/s (> 0; 1e-4 = 100 ppm).
    """

    def __init__(self, drift: float = 1e-4) -> None:
        if not drift > 0.0:
            raise AssemblyError(f"clock drift allowance must be > 0, got {drift!r}")
        self._drift = drift
        self._offset: int | None = None
        self._last_sensor: int | None = None

    @property
    def offset(self) -> int | None:
        """Current ``host − sensor`` offset, integer ns (``None`` before the first observation)."""
        return self._offset

    def observe(self, sensor_us: int, host_ns: int) -> None:
        """Record that a frame stamped ``sensor_us`` (µs) arrived at host time ``host_ns`` (ns)."""
        if isinstance(host_ns, bool) or not isinstance(host_ns, int | np.integer):
            raise AssemblyError(f"host time must be an integer of nanoseconds, got {host_ns!r}")
        sensor = int(sensor_us)
        candidate = int(host_ns) - sensor * 1000
        if self._offset is None or self._last_sensor is None:
            self._offset = candidate
        else:
            grown = self._offset + round(self._drift * 1000.0 * max(sensor - self._last_sensor, 0))
            self._offset = min(grown, candidate)
        self._last_sensor = sensor

    def to_host(self, sensor_us: int) -> int:
        """Host time of sensor time ``sensor_us`` (µs), integer ns.

        Raises:
            AssemblyError: No frame has been observed yet.
        """
        if self._offset is None:
            raise AssemblyError(f"no clock observation yet to map sensor time {sensor_us!r}")
        return int(sensor_us) * 1000 + self._offset

    def reset(self) -> None:
        """Forget the offset (a new connection, perhaps a rebooted sensor)."""
        self._offset = None
        self._last_sensor = None
