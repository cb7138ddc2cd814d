"""Estimator configuration: every SPEC §4 parameter of ``estimator_node``, validated.

One frozen :class:`EstimatorConfig` serves the live node (which declares its parameters
from :meth:`EstimatorConfig.to_parameter_dict`) and the offline tools (which read the same
ROS 2 parameter file with :meth:`EstimatorConfig.from_ros_yaml`).

Units and frames:

* ``beacon_positions``: metres, target frame, flattened ``x, y, z`` per beacon.
* ``gravity``: m/s², target frame. ``(0, 0, 0)`` in space; ``(0, 0, -9.80665)`` for a ground
  robot whose IMU reports specific force.
* ``default_sigma``: rad, 1-sigma angular noise of a line of sight without ``sigma`` field.
* ``initial_covariance``: the filter's ``P0 = c I`` (seed eq. 6.1 / 6.3 use ``c = 1e3``) for
  the states GLSDC does not give (velocity (m/s)², rate (rad/s)²); position and attitude start
  with GLSDC's covariance plus the bearing model's second-order terms
  (:func:`visnav_estimator.ekf.pose_covariance_second_order`).
* ``initial_accel_bias_std`` (m/s²) and ``initial_gyro_bias_std`` (rad/s): the bias prior of
  the IMU filter. The seed's ``1e3`` (31 rad/s for a gyro bias) is far outside the
  linear range of the attitude kinematics and leaves the filter overconfident for its
  first 10 s; the defaults 0.5 m/s² and 0.05 rad/s bound the Table 4 / Table 6 biases
  (0.3 m/s², 2 deg/s) with margin.
* ``q_velocity`` (m²/s³) and ``q_rate`` (rad²/s³): white acceleration and angular
  acceleration power spectral densities of the zero-acceleration model (seed eq. 6.2).
* ``accel_noise`` (m/s^1.5 = m/s²/√Hz) and ``gyro_noise`` (rad/s^0.5 = rad/s/√Hz): IMU
  white-noise densities per sensor axis (seed eq. 5.20). A per-sample standard deviation
  ``s`` at sample interval ``dt`` corresponds to the density ``s * sqrt(dt)``.
* ``q_accel_bias`` (m²/s⁵) and ``q_gyro_bias`` (rad²/s³): random-walk densities of the
  accelerometer and gyro biases (seed eq. 5.23, ``v_a`` and ``v_omega``).
* ``outlier_gate``: chi-square probability of the per-beacon innovation gate (2 degrees
  of freedom); ``1.0`` disables the gate.

Filter-start and process-noise defaults (tuned on the reference approach for a consistent
NEES of position+attitude, 6 dof, over 200 seeds: ekf 6.08 ± 0.03, ekf_imu 6.08 ± 0.06; the
seed's values are kept in mind but do not fit):

* ``initial_covariance = 10`` ((m/s)², (rad/s)²: 3.2 m/s and 3.2 rad/s 1-sigma, above any
  docking approach) instead of eq. 6.1's ``1e3``. At 67 m GLSDC can start the filter
  metres off along the weakly observable lateral-translation/rotation direction (seed
  181: 24 m and 19°, 4 sigma); with a 31 m/s velocity prior the first updates turn that
  offset into a velocity and the zero-acceleration filter runs away along the
  direction, 50 m off with a 0.7 m sigma for seconds (NEES 1e5). With ``10`` it stays
  within 2 m of the truth from 0.5 s on (NEES 6.3 over t > 5 s, against 145).
* ``q_velocity = 5.5e-3`` m²/s³, ``q_rate = 1e-5`` rad²/s³ instead of eq. 6.2's ``1e-5``
  and ``1e-3``. The reference approach accelerates at up to 0.1 m/s² (a minimum-jerk
  profile over 60 s); a white-acceleration density of ``1e-5`` lets the velocity wander
  only 3 mm/s per √s, so the zero-acceleration filter lags by metres at 30–60 m and its
  NEES is about 450 instead of 6 (approach, seed 1). ``5.5e-3`` covers the acceleration
  (``1e-2`` leaves the filter conservative, NEES 5.0 over 100 seeds). The body rates
  change slowly (≤ 1e-3 rad/s²), so ``q_rate = 1e-5`` suffices (``1e-4``: the attitude
  errors fill only 75 % of their predicted variance).
* ``q_accel_bias = 2e-5`` m²/s⁵ and ``q_gyro_bias = 3.5e-7`` rad²/s³ (eq. 6.4: ``1e-4``):
  the Table 6 biases are sinusoids, drifting up to 3e-3 m/s³ and 3.5e-4 rad/s², far faster
  than their 1e-8 random walk; a bias random walk must cover that drift over the filter's
  memory (q ≈ drift² × 10 s). With 1e-6 / 1e-9 the IMU filter's NEES is about 2400, with
  1e-4 / 1e-6 it is conservative (5.1 over 100 seeds).

Time and input checks (defaults and why):

* ``time_jump_back = 1.0`` s: DDS reordering or a late sample steps back by
  milliseconds (a stale stamp, dropped); a bag replayed in a loop or a restarted clock
  jumps back by its length, seconds or more (robot_localization resets on any jump back
  of ROS time); 1 s separates the two with margin either way.
* ``max_stamp_jump = 5.0`` s: a stamp further ahead of the recent inputs is garbage or a
  new time base; 5 s is ``max_coast_time``, a gap the filter could not coast across
  anyway, so a real dropout that long loses nothing by the reset that follows.
* ``future_confirm = 3``: an IMU sample and a set of one epoch share a stamp, so three
  consistent inputs mean at least two epochs' worth (20 ms at 100 Hz): a real jump is
  taken within a few epochs, a single bad stamp never.
* ``max_clock_ahead = 1.0`` s (``use_sim_time`` only): a stamp ahead of /clock by more
  than the simulator's publish period with margin is from the future.
* ``accel_range = 39.2266`` m/s² (4 g) and ``gyro_range = 3.4907`` rad/s (200 °/s): twice
  the full scale of the seed's IMU class (Table 4, Crossbow IMU-300CB: ±2 g, ±100 °/s); a
  sensor reports nothing beyond its full scale (it saturates), so a value past twice it
  is not a measurement.
* ``accel_max_step = 19.6133`` m/s² (2 g) and ``gyro_max_step = 1.7453`` rad/s (100 °/s):
  one full scale between two samples; a single sample that far from its neighbours is a
  spike (bridged by the held sample), a level the next sample confirms is a real step.
* ``imu_fault_run = 5`` samples (50 ms at 100 Hz) and ``imu_recover_time = 0.1`` s: one or
  two bad samples are bridged; longer, the held sample is too old to integrate and
  ``ekf_imu`` publishes GLSDC poses (honest covariance) until the IMU has been good for
  ten samples.
* ``max_los_points = 1024``: far above any beacon constellation (8 here, a few dozen
  for a large target), far below a set that would cost megabytes to decode.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml

from visnav_estimator.errors import ConfigError

__all__ = ["MODES", "QOS_PROFILES", "EstimatorConfig"]

#: Filter modes of the estimator (SPEC §4).
MODES: tuple[str, ...] = ("glsdc", "ekf", "ekf_imu")

#: Measurement QoS profiles (SPEC §2).
QOS_PROFILES: tuple[str, ...] = ("reliable", "sensor_data")

#: Parameter-file keys that belong to ROS itself, not to the estimator; ignored on read.
_ROS_KEYS: tuple[str, ...] = ("use_sim_time", "qos_overrides", "start_type_description_service")


class _RosYamlLoader(yaml.SafeLoader):  # type: ignore[misc]
    """YAML 1.2-style floats (``1.0e10``, ``1e-5``) as ROS parameter files write them.

    PyYAML follows YAML 1.1, which reads ``1.0e10`` (no exponent sign) as a string; the
    ROS 2 parameter parser reads it as a double, so this loader does too.
    """


_RosYamlLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)

# SPEC §7 reference beacons (id: x, y, z in m, target frame).
_SPEC_BEACON_IDS: tuple[int, ...] = (1, 2, 3, 4, 5, 6, 7, 8)
_SPEC_BEACON_POSITIONS: tuple[float, ...] = (
    2.0, 1.0, 1.0,
    2.0, -1.0, 1.0,
    2.0, -1.0, -1.0,
    2.0, 1.0, -1.0,
    3.0, 0.5, 0.0,
    3.0, -0.5, 0.0,
    3.0, 0.0, 0.6,
    3.0, 0.0, -0.6,
)  # fmt: skip


@dataclass(frozen=True)
class EstimatorConfig:
    """All estimator parameters with their defaults (SPEC §4).

    Attributes:
        mode: ``"glsdc"`` | ``"ekf"`` (zero-acceleration) | ``"ekf_imu"``.
        target_frame: frame id of the target (OSC) frame, parent of published poses.
        sensor_frame: frame id of the sensor (ISC) frame, child of published poses.
        beacon_ids: beacon identifiers, shape (N,).
        beacon_positions: beacon positions, target frame, m, flattened (3N,).
        focal_length: sensor focal length, m (informational for LOS inputs).
        default_sigma: line-of-sight noise used when a message lacks ``sigma``, rad.
        gravity: gravity in the target frame, m/s², (3,).
        max_iterations: GLSDC iteration limit (seed Figure 28).
        tolerance: GLSDC stopping tolerance ``epsilon`` of eq. 4.40: iterations stop when
            the relative change of J is below epsilon / ||W|| (2.5 with sigma = 2e-3 rad:
            1e-5; J is resolved no finer in double precision, and smaller values only
            add iterations: 93.8 % of Table 5 cold starts need <= 10 at 1e-10, 100 % at 2.5,
            with the same accuracy, bench_glsdc).
        max_condition_number: GLSDC degenerate-geometry threshold on cond(P).
        initial_covariance: ``c`` of ``P0 = c I`` (eq. 6.1, 6.3) for velocity and rate.
        initial_accel_bias_std: 1-sigma of the accelerometer-bias prior, m/s².
        initial_gyro_bias_std: 1-sigma of the gyro-bias prior, rad/s.
        q_velocity: zero-acceleration model velocity noise density, m²/s³ (eq. 6.2).
        q_rate: zero-acceleration model angular-rate noise density, rad²/s³ (eq. 6.2).
        accel_noise: accelerometer white-noise density per axis, m/s²/√Hz, (3,).
        gyro_noise: gyro white-noise density per axis, rad/s/√Hz, (3,).
        q_accel_bias: accelerometer bias random-walk density, m²/s⁵.
        q_gyro_bias: gyro bias random-walk density, rad²/s³.
        outlier_gate: per-beacon chi-square gate probability (2 dof), in (0, 1].
        divergence_epochs: consecutive epochs whose mean per-beacon NIS exceeds the gate
            (or whose beacons are all gated out) before the filter is declared diverged.
        max_position_std: position 1-sigma beyond which the filter is declared diverged, m.
        max_coast_time: longest time without an accepted update before the filter is
            re-initialized from GLSDC when beacons return, s.
        time_jump_back: an input stamp older than its stream's last one by more than
            this (s) is a jump back in time (a bag replayed in a loop, a clock reset): the
            estimator resets and starts a new run; a smaller step back is a stale stamp.
        max_stamp_jump: an input stamp more than this (s) ahead of the recent inputs is
            a future stamp: dropped, and held as a candidate time base.
        future_confirm: consistent inputs that confirm a candidate time base before the
            estimator resets onto it (a single far-future stamp never captures it).
        max_clock_ahead: ``estimator_node`` under use_sim_time drops an input stamped more
            than this (s) ahead of its clock (future_stamp); 0 disables the check.
        accel_range: accelerometer full scale with margin, m/s², per axis; a sample
            beyond it is not physical for the IMU and is dropped.
        gyro_range: gyro full scale with margin, rad/s, per axis.
        accel_max_step: largest change of the specific force from the last good sample,
            m/s², per axis; a larger one is a spike unless the next sample confirms it.
        gyro_max_step: largest change of the rate from the last good sample, rad/s.
        imu_fault_run: consecutive rejected IMU samples that make an IMU fault
            (ekf_imu falls back to GLSDC poses).
        imu_recover_time: good IMU samples for this long (s) end an IMU fault.
        max_los_points: estimator_node drops a los set with more points than this before
            decoding it (too_many_points).
        imu_topic: IMU input topic (SPEC §2).
        los_topic: line-of-sight input topic (SPEC §2).
        measurement_qos: ``"reliable"`` | ``"sensor_data"`` for the measurement inputs.
        record_path: rosbag2 directory to record into; empty for no recording.
    """

    mode: str = "ekf"
    target_frame: str = "visnav_target"
    sensor_frame: str = "visnav_sensor"
    beacon_ids: tuple[int, ...] = _SPEC_BEACON_IDS
    beacon_positions: tuple[float, ...] = _SPEC_BEACON_POSITIONS
    focal_length: float = 0.01
    default_sigma: float = 2.0e-3
    gravity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    max_iterations: int = 20
    tolerance: float = 2.5
    max_condition_number: float = 1.0e10
    initial_covariance: float = 10.0
    initial_accel_bias_std: float = 0.5
    initial_gyro_bias_std: float = 0.05
    q_velocity: float = 5.5e-3
    q_rate: float = 1.0e-5
    accel_noise: tuple[float, float, float] = (1.0e-4, 1.0e-4, 1.0e-4)
    gyro_noise: tuple[float, float, float] = (1.3963e-5, 1.7453e-6, 1.7453e-6)
    q_accel_bias: float = 2.0e-5
    q_gyro_bias: float = 3.5e-7
    outlier_gate: float = 0.99999
    divergence_epochs: int = 50
    max_position_std: float = 1.0e3
    max_coast_time: float = 5.0
    time_jump_back: float = 1.0
    max_stamp_jump: float = 5.0
    future_confirm: int = 3
    max_clock_ahead: float = 1.0
    accel_range: float = 39.2266
    gyro_range: float = 3.4907
    accel_max_step: float = 19.6133
    gyro_max_step: float = 1.7453
    imu_fault_run: int = 5
    imu_recover_time: float = 0.1
    max_los_points: int = 1024
    imu_topic: str = "imu"
    los_topic: str = "los"
    measurement_qos: str = "reliable"
    record_path: str = ""

    def __post_init__(self) -> None:
        """Normalize sequences to tuples of the declared element type, then validate."""
        try:
            object.__setattr__(self, "beacon_ids", tuple(int(v) for v in self.beacon_ids))
            object.__setattr__(
                self, "beacon_positions", tuple(float(v) for v in self.beacon_positions)
            )
            for name in ("gravity", "accel_noise", "gyro_noise"):
                value = getattr(self, name)
                if isinstance(value, int | float):
                    value = (float(value),) * 3
                object.__setattr__(self, name, tuple(float(v) for v in value))
        except (TypeError, ValueError) as err:
            raise ConfigError(f"parameter array has a non-numeric element: {err}") from err
        self.validate()

    # ------------------------------------------------------------------ validation
    def validate(self) -> None:
        """Check every value; raise :class:`ConfigError` naming the bad value and why.

        Raises:
            ConfigError: on the first invalid parameter.
        """
        if self.mode not in MODES:
            raise ConfigError(f"mode {self.mode!r} is not one of {MODES}")
        if self.measurement_qos not in QOS_PROFILES:
            raise ConfigError(
                f"measurement_qos {self.measurement_qos!r} is not one of {QOS_PROFILES}"
            )
        for name in ("target_frame", "sensor_frame", "imu_topic", "los_topic"):
            if not getattr(self, name):
                raise ConfigError(f"{name} {getattr(self, name)!r} must not be empty")
        if self.target_frame == self.sensor_frame:
            raise ConfigError(
                f"sensor_frame {self.sensor_frame!r} must differ from target_frame"
            )
        n = len(self.beacon_ids)
        if n < 1:
            raise ConfigError("beacon_ids () must name at least one beacon")
        if len(set(self.beacon_ids)) != n:
            raise ConfigError(f"beacon_ids {self.beacon_ids!r} contain duplicates")
        if any(i < 0 or i > 0xFFFFFFFF for i in self.beacon_ids):
            raise ConfigError(f"beacon_ids {self.beacon_ids!r} must fit in uint32")
        if len(self.beacon_positions) != 3 * n:
            raise ConfigError(
                f"beacon_positions has {len(self.beacon_positions)} values; "
                f"3 per beacon id ({3 * n}) expected"
            )
        if not all(math.isfinite(v) for v in self.beacon_positions):
            raise ConfigError(f"beacon_positions {self.beacon_positions!r} must be finite")
        positive = (
            "focal_length",
            "default_sigma",
            "tolerance",
            "max_condition_number",
            "initial_covariance",
            "initial_accel_bias_std",
            "initial_gyro_bias_std",
            "max_position_std",
            "max_coast_time",
            "time_jump_back",
            "max_stamp_jump",
            "accel_range",
            "gyro_range",
            "accel_max_step",
            "gyro_max_step",
        )
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"{name} {value!r} must be finite and > 0")
        non_negative = (
            "q_velocity", "q_rate", "q_accel_bias", "q_gyro_bias", "max_clock_ahead",
            "imu_recover_time",
        )
        for name in non_negative:
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ConfigError(f"{name} {value!r} must be finite and >= 0")
        for name in ("gravity", "accel_noise", "gyro_noise"):
            value = getattr(self, name)
            if len(value) != 3 or not all(math.isfinite(v) for v in value):
                raise ConfigError(f"{name} {value!r} must be 3 finite values")
        for name in ("accel_noise", "gyro_noise"):
            value = getattr(self, name)
            if any(v <= 0.0 for v in value):
                raise ConfigError(f"{name} {value!r} must be > 0 on every axis")
        if self.max_iterations < 1:
            raise ConfigError(f"max_iterations {self.max_iterations!r} must be >= 1")
        for name in ("future_confirm", "imu_fault_run", "max_los_points"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} {getattr(self, name)!r} must be >= 1")
        if self.divergence_epochs < 1:
            raise ConfigError(f"divergence_epochs {self.divergence_epochs!r} must be >= 1")
        if not (0.0 < self.outlier_gate <= 1.0):
            raise ConfigError(f"outlier_gate {self.outlier_gate!r} must be in (0, 1]")

    # ------------------------------------------------------------------ derived views
    @property
    def beacons(self) -> npt.NDArray[np.float64]:
        """Beacon positions as an (N, 3) array, target frame, m."""
        return np.asarray(self.beacon_positions, dtype=np.float64).reshape(-1, 3)

    @property
    def beacon_id_array(self) -> npt.NDArray[np.uint32]:
        """Beacon identifiers as an (N,) uint32 array, in the order of :attr:`beacons`."""
        return np.asarray(self.beacon_ids, dtype=np.uint32)

    def with_updates(self, **changes: Any) -> EstimatorConfig:
        """Return a validated copy with ``changes`` applied.

        Raises:
            ConfigError: if a key is not a parameter or a value is invalid.
        """
        unknown = sorted(set(changes) - {f.name for f in fields(self)})
        if unknown:
            raise ConfigError(f"unknown estimator parameter(s) {unknown!r}")
        return replace(self, **changes)

    # ------------------------------------------------------------------ ROS parameters
    def to_parameter_dict(self) -> dict[str, Any]:
        """Parameters as ROS-typed values (str, int, float, list[int], list[float]).

        Tuples become lists so ``rclpy`` infers array types; ``gravity``, ``accel_noise`` and
        ``gyro_noise`` are ``double[3]``.
        """
        out: dict[str, Any] = {}
        for key, value in asdict(self).items():
            out[key] = list(value) if isinstance(value, tuple) else value
        return out

    @classmethod
    def from_parameter_dict(cls, params: Mapping[str, Any]) -> EstimatorConfig:
        """Build a config from ``name -> value`` (defaults for absent names).

        Integers are accepted for float parameters (YAML writes ``1000`` for ``1000.0``).

        Raises:
            ConfigError: on an unknown name, a wrongly typed value or an invalid value.
        """
        known = {f.name: f for f in fields(cls)}
        kwargs: dict[str, Any] = {}
        for key, value in params.items():
            if key.startswith(_ROS_KEYS):
                continue
            if key not in known:
                raise ConfigError(f"unknown estimator parameter {key!r}")
            kwargs[key] = _coerce(key, value, getattr(cls, key))
        return cls(**kwargs)

    @classmethod
    def from_ros_yaml(
        cls, path: str | Path, node_name: str = "estimator_node"
    ) -> EstimatorConfig:
        """Read a standard ROS 2 parameter file (``--params-file`` layout).

        Parameters come from ``/**: ros__parameters`` (the wildcard section, if any) and
        are overridden by the node's own section, found as ``node_name``, ``/node_name`` or
        any ``/namespace/node_name`` key. Keys of other nodes are ignored.

        Args:
            path: YAML file.
            node_name: the node whose section to read.

        Raises:
            ConfigError: unreadable file, malformed YAML or layout, unknown parameter of
                this node, or an invalid value.
        """
        file = Path(path)
        try:
            doc = yaml.load(file.read_text(encoding="utf-8"), Loader=_RosYamlLoader)
        except OSError as err:
            raise ConfigError(f"cannot read parameter file {str(file)!r}: {err}") from err
        except yaml.YAMLError as err:
            raise ConfigError(f"parameter file {str(file)!r} is not valid YAML: {err}") from err
        if not isinstance(doc, dict):
            raise ConfigError(
                f"parameter file {str(file)!r} must map node names to ros__parameters"
            )
        merged: dict[str, Any] = {}
        found = False
        sections = [k for k in doc if k == "/**"] + [
            k for k in doc if isinstance(k, str) and _is_node_key(k, node_name)
        ]
        for key in sections:
            section = doc[key]
            if not isinstance(section, dict) or not isinstance(
                section.get("ros__parameters"), dict
            ):
                raise ConfigError(
                    f"section {key!r} of {str(file)!r} lacks a ros__parameters mapping"
                )
            params = section["ros__parameters"]
            if key == "/**":
                known = {f.name for f in fields(cls)}
                params = {k: v for k, v in params.items() if k in known}
            merged.update(params)
            found = True
        if not found:
            raise ConfigError(
                f"parameter file {str(file)!r} has no section for node {node_name!r} or '/**'"
            )
        return cls.from_parameter_dict(merged)


def _is_node_key(key: str, node_name: str) -> bool:
    """True when a top-level YAML key addresses ``node_name`` (plain or namespaced)."""
    return key == node_name or key.rstrip("/").split("/")[-1] == node_name


def _coerce(name: str, value: Any, default: Any) -> Any:
    """Check a parameter value against the type of its default; convert ints to floats."""
    if isinstance(default, bool | str):
        if not isinstance(value, type(default)):
            raise ConfigError(f"{name} {value!r} must be a {type(default).__name__}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{name} {value!r} must be an integer")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{name} {value!r} must be a number")
        return float(value)
    # Arrays.
    if isinstance(value, int | float) and not isinstance(value, bool) and len(default) == 3:
        return value
    if not isinstance(value, Sequence) or isinstance(value, str):
        raise ConfigError(f"{name} {value!r} must be an array")
    want_int = bool(default) and isinstance(default[0], int)
    for v in value:
        if isinstance(v, bool) or not isinstance(v, int if want_int else int | float):
            kind = "integers" if want_int else "numbers"
            raise ConfigError(f"{name} {value!r} must contain only {kind}")
    return tuple(value)
