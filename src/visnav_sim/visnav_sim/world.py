"""The simulated world: epochs of noisy LOS sets, IMU samples and truth, in time order.

Public API::

    World(scenario, seed=0, start_time_ns=0)
        .n_epochs, .epoch_times (K,) s, .epoch_t_ns (K,) int64 ns, .period_ns,
        .start_time_ns, .imu_batch (ImuBatch), .windows (dropouts)
        .epoch(k) -> Epoch                     # beacons at the ideal (target-level) power
        .run_epoch(k, power (N,)) -> Epoch     # beacons at externally commanded powers
        .epochs() -> Iterator[Epoch]           # every epoch in time order
        .batch                                 # WorldBatch: the per-epoch arrays
    Epoch(t_ns, los, imu, truth, power, level, saturated, measured)   # .t: s since start

Time. Stamps are integer nanoseconds of ROS time: epoch k is stamped
``t_ns = start_time_ns + k · period_ns`` (``period_ns = 10⁹ / epoch_rate``, a whole number
of ns or the scenario is refused), IMU sample j ``start_time_ns + j · imu_period_ns``;
no float is accumulated, so stamps near 1.8e9 s are as exact as near 0. The physics runs
on float seconds since the start of the run, ``t_k = (k · period_ns) / 10⁹`` (the
correctly rounded ``k / epoch_rate``), identical for every start time: only the stamps
shift. Beacon i (scenario order) is lit in slot i of the epoch and sampled at
``t_k + i · slot`` (``LosSet.t_offset``, s), seeing the pose of that instant. An
epoch's IMU samples are those stamped ``t_ns(k−1) < t_j ≤ t_ns(k)`` (compared in int
ns, so the sample at an epoch's instant carries exactly the epoch's stamp).

A beacon is measured when it is in the field of view, allowed by any dropout window
covering ``t_k``, received above the detection threshold, and not saturated. Its
``sigma`` is the noise model's ``σ_img(r) / f`` times the energy layer's SNR factor (1 at
or above the target level), its vector gets that tangent-plane noise (see
:mod:`visnav_sim.sensor`), its ``v_y, v_z`` are the true PSD voltages plus voltage noise
(:mod:`visnav_sim.psd`), and its ``intensity`` the received level
(:mod:`visnav_sim.energy`). The calibrated vector and the raw voltages have independent
noise draws: the vector stands for an ideal calibration's output.

Determinism: every random stream is ``np.random.default_rng(SeedSequence(seed,
spawn_key=(stream,)))`` with a fixed stream number per layer, so adding a layer never
changes the draws of another. All draws are made up front for the whole run, so
``run_epoch`` with any commanded powers reuses the same noise.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from visnav_msgs_py.los import LosSet

from visnav_sim.energy import geometric_gain, snr_factor
from visnav_sim.errors import SensorModelError, WorldError
from visnav_sim.imu import ImuBatch, ImuSample, imu_times, period_ns, simulate_imu
from visnav_sim.psd import TrueDistortion
from visnav_sim.scenario import Scenario
from visnav_sim.sensor import add_los_noise, ideal_los_dcm, in_fov, multiplex_offsets
from visnav_sim.trajectory import DropoutWindow, TruthState, dropout_windows, truth_at

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

__all__ = ["STREAMS", "Epoch", "World", "WorldBatch", "check_start_time_ns", "stream_rng"]

#: Largest start time, int ns: builtin_interfaces/Time holds int32 seconds.
MAX_START_TIME_NS = (2**31 - 1) * 10**9

STREAMS: dict[str, int] = {"los": 0, "psd": 1, "imu_accel": 2, "imu_gyro": 3}
"""Fixed stream number of each random layer."""


def check_start_time_ns(start_time_ns: object) -> int:
    """``start_time_ns`` as an int, or a :class:`WorldError` saying why it is not valid."""
    if isinstance(start_time_ns, bool) or not isinstance(start_time_ns, int | np.integer):
        raise WorldError(f"start_time_ns must be an int of nanoseconds, got {start_time_ns!r}")
    value = int(start_time_ns)
    if not 0 <= value <= MAX_START_TIME_NS:
        raise WorldError(
            f"start_time_ns must be in [0, {MAX_START_TIME_NS}] ns, got {start_time_ns!r}"
        )
    return value


def stream_rng(seed: int, stream: str) -> np.random.Generator:
    """The generator of one named random stream (see :data:`STREAMS`)."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(STREAMS[stream],)))


class Epoch(NamedTuple):
    """One measurement epoch.

    Attributes:
        t_ns: epoch stamp, ROS time in int ns (``los.stamp`` is the same value).
        los: the measured LOS set (noisy calibrated vectors, sigma, v_y/v_z, intensity,
            t_offset) of the beacons measured in this epoch.
        imu: IMU samples since the previous epoch (stamps in ``(t_ns(k−1), t_ns(k)]``).
        truth: true state at the epoch (T = 1; ``truth.t`` in s since the start).
        power: (N,) emitted power fraction of every scenario beacon.
        level: (N,) received level, fraction of saturation (clipped to 1).
        saturated: (N,) amplifier saturated by that beacon.
        measured: (N,) beacon present in ``los``.
    """

    t_ns: int
    los: LosSet
    imu: list[ImuSample]
    truth: TruthState
    power: FloatArray
    level: FloatArray
    saturated: BoolArray
    measured: BoolArray

    @property
    def t(self) -> float:
        """Epoch time, s since the start of the run (the physics' clock)."""
        return float(self.truth.t[0])

    def shifted(self, offset_ns: int) -> Epoch:
        """The same epoch with every stamp (epoch, ``los``, IMU samples) ``offset_ns`` later."""
        if offset_ns == 0:
            return self
        return self._replace(
            t_ns=self.t_ns + offset_ns,
            los=self.los._replace(stamp=self.los.stamp + offset_ns),
            imu=[s._replace(t_ns=s.t_ns + offset_ns) for s in self.imu],
        )


class WorldBatch(NamedTuple):
    """Per-epoch arrays of a whole run (K epochs, N beacons), at the ideal powers.

    Attributes:
        t: (K,) epoch times, s.
        t_offset: (N,) multiplexing offsets, s.
        b_true: (K, N, 3) ideal unit LOS at each beacon's sample time, sensor frame.
        yz: (K, N, 2) ideal image coordinates (m; 0 where outside the field of view).
        visible: (K, N) in the field of view and allowed by the dropout windows.
        gain: (K, N) received signal per unit power.
        sigma0: (K, N) angular 1-sigma at nominal SNR, rad.
        v_true: (K, N, 2) noise-free PSD voltages.
        v_sigma0: (K, N) voltage 1-sigma at nominal SNR.
        n_los: (K, N, 2) standard normals of the LOS noise.
        n_psd: (K, N, 2) standard normals of the voltage noise.
        power: (K, N) ideal power fractions.
    """

    t: FloatArray
    t_offset: FloatArray
    b_true: FloatArray
    yz: FloatArray
    visible: BoolArray
    gain: FloatArray
    sigma0: FloatArray
    v_true: FloatArray
    v_sigma0: FloatArray
    n_los: FloatArray
    n_psd: FloatArray
    power: FloatArray


class World:
    """The scenario's world for one seed (all draws made at construction).

    Args:
        scenario: the scenario.
        seed: random seed (non-negative int).
        start_time_ns: ROS time of the first epoch, int ns (>= 0); shifts every stamp
            and changes nothing else.

    Raises:
        WorldError: negative seed or start time, or an epoch / IMU rate without a
            whole-nanosecond period.
    """

    def __init__(self, scenario: Scenario, seed: int = 0, start_time_ns: int = 0) -> None:
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise WorldError(f"seed must be a non-negative int, got {seed!r}")
        self.start_time_ns = check_start_time_ns(start_time_ns)
        self.scenario = scenario
        self.seed = int(seed)
        sc = scenario
        sen = sc.sensor
        N = sc.beacon_ids.size
        K = sc.n_epochs
        f = sen.focal_length
        try:
            self.period_ns = period_ns(sen.epoch_rate)
            imu_period = period_ns(sc.imu.rate)
        except SensorModelError as err:
            raise WorldError(str(err)) from err
        k_ns = np.arange(K, dtype=np.int64) * self.period_ns
        self.epoch_t_ns: IntArray = self.start_time_ns + k_ns
        t = k_ns / 1e9
        t_off = multiplex_offsets(N, sen.multiplex_slot)
        ts = (t[:, None] + t_off).ravel()
        tr = truth_at(sc, ts)
        p_s = tr.p.reshape(K, N, 3)
        A_s = tr.A.reshape(K, N, 3, 3)
        b = ideal_los_dcm(p_s, A_s, sc.beacon_positions, per_beacon=True)
        fov = in_fov(b, sen.fov_half_angle)
        bx = np.where(fov, b[..., 0], 1.0)
        yz = np.where(fov[..., None], -f * b[..., 1:] / bx[..., None], 0.0)

        self.windows: tuple[DropoutWindow, ...] = dropout_windows(sc)
        allowed = np.ones((K, N), dtype=np.bool_)
        for w in self.windows:
            inside = (t >= w.t_start) & (t < w.t_end)
            allowed[inside] &= np.isin(sc.beacon_ids, np.asarray(w.visible_ids, dtype=np.uint32))

        gain = geometric_gain(
            sc.beacon_positions, p_s, A_s, sc.energy, sc.beacon_axes, per_beacon=True
        )
        en = sc.energy
        power = np.where(
            gain > 0.0, en.target_level / np.where(gain > 0.0, gain, 1.0), 1.0
        ).clip(en.min_power, 1.0)
        r_img = np.linalg.norm(yz, axis=-1)
        sigma0 = sen.noise.sigma_image_at(r_img) / f
        dist = TrueDistortion.from_scenario(sc)
        v_true = dist.voltages(yz)
        v_sigma0 = dist.voltage_sigma(yz)
        n_los = stream_rng(self.seed, "los").standard_normal((K, N, 2))
        n_psd = stream_rng(self.seed, "psd").standard_normal((K, N, 2))
        self.batch = WorldBatch(
            t, t_off, b, yz, fov & allowed, gain, sigma0, v_true, v_sigma0, n_los, n_psd, power
        )
        self._truth = truth_at(sc, t)
        j_ns = np.arange(imu_times(sc.imu.rate, sc.duration).size, dtype=np.int64) * imu_period
        self.imu_batch: ImuBatch = simulate_imu(
            sc.imu, truth_at(sc, j_ns / 1e9), sc.gravity,
            stream_rng(self.seed, "imu_accel"), stream_rng(self.seed, "imu_gyro"),
            self.start_time_ns + j_ns,
        )
        # IMU samples of epoch k: [end[k-1], end[k]), stamps compared in int ns.
        self._imu_end = np.searchsorted(self.imu_batch.t_ns, self.epoch_t_ns, side="right")

    @property
    def n_epochs(self) -> int:
        """Number of epochs K."""
        return int(self.batch.t.size)

    @property
    def epoch_times(self) -> FloatArray:
        """Epoch stamps (K,), s since the start."""
        return self.batch.t

    def truth(self, k: int) -> TruthState:
        """True state at epoch k (T = 1)."""
        self._check(k)
        return TruthState(*(field[k : k + 1] for field in self._truth))

    @property
    def truth_all(self) -> TruthState:
        """True state at every epoch (T = K)."""
        return self._truth

    def _check(self, k: int) -> None:
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or not 0 <= k < self.n_epochs:
            raise WorldError(f"epoch index must be in [0, {self.n_epochs}), got {k!r}")

    def imu_samples(self, k: int) -> list[ImuSample]:
        """IMU samples of epoch k (stamps in ``(t_ns(k−1), t_ns(k)]``)."""
        self._check(k)
        start = 0 if k == 0 else int(self._imu_end[k - 1])
        return [self.imu_batch.sample(j) for j in range(start, int(self._imu_end[k]))]

    def epoch(self, k: int) -> Epoch:
        """Epoch k with every beacon at its ideal (target-level) power."""
        self._check(k)
        return self._build(k, self.batch.power[k])

    def run_epoch(self, k: int, power: npt.ArrayLike) -> Epoch:
        """Epoch k with externally commanded beacon powers.

        Args:
            k: epoch index.
            power: (N,) emitted power fractions in [0, 1], scenario beacon order.

        Raises:
            WorldError: bad index, shape, or power outside [0, 1].
        """
        self._check(k)
        pw = np.asarray(power, dtype=np.float64)
        N = self.scenario.beacon_ids.size
        if pw.shape != (N,) or not np.all((pw >= 0.0) & (pw <= 1.0)):
            raise WorldError(f"power must be {N} fractions in [0, 1], got {power!r}")
        return self._build(k, pw)

    def epochs(self) -> Iterator[Epoch]:
        """Every epoch in time order, beacons at their ideal powers."""
        for k in range(self.n_epochs):
            yield self._build(k, self.batch.power[k])

    def _build(self, k: int, power: FloatArray) -> Epoch:
        B = self.batch
        sc = self.scenario
        en = sc.energy
        signal = power * B.gain[k]
        total = signal + en.ambient
        saturated = total >= 1.0
        level = np.minimum(total, 1.0)
        measured = B.visible[k] & (signal >= en.detect_threshold) & ~saturated
        m = np.flatnonzero(measured)
        snr = snr_factor(signal[m], en)
        sigma = B.sigma0[k, m] * snr
        vectors = add_los_noise(B.b_true[k, m], sigma, B.n_los[k, m])
        v = B.v_true[k, m] + (B.v_sigma0[k, m] * snr)[:, None] * B.n_psd[k, m]
        v = np.clip(v, -1.0, 1.0)
        los = LosSet(
            stamp=int(self.epoch_t_ns[k]),
            beacon_ids=sc.beacon_ids[m],
            vectors=vectors,
            sigma=sigma,
            v_y=v[:, 0].copy(),
            v_z=v[:, 1].copy(),
            intensity=level[m],
            t_offset=B.t_offset[m],
            frame_id=sc.sensor_frame,
        )
        return Epoch(
            int(self.epoch_t_ns[k]), los, self.imu_samples(k), self.truth(k), power.copy(), level,
            saturated, measured,
        )
