"""``driver_node`` parameters: defaults, documentation and validation (pure).

Every parameter is declared by the node from :data:`PARAMETERS` with this default and
description; :func:`check_parameter` gives the reason a value is refused (the node's
``SetParametersResult.reason``), and :func:`settings_from_values` builds the validated,
frozen :class:`DriverSettings` at ``configure``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from visnav_msgs_py.node_cli import ParamDoc

from visnav_driver.errors import DriverParameterError
from visnav_driver.serial_link import DEFAULT_BAUD, STANDARD_BAUDS

MEASUREMENT_QOS_NAMES = ("reliable", "sensor_data")

#: Seed §3.1: normalized voltages span about ±0.7 over the ±45° field, so the ideal
#: linear map (eq. 3.5–3.6) scales by ``f · tan 45° / 0.7`` m per unit voltage.
DEFAULT_FOCAL_LENGTH = 0.01
DEFAULT_VOLTAGE_SCALE = DEFAULT_FOCAL_LENGTH * math.tan(math.radians(45.0)) / 0.7

PARAMETERS: dict[str, ParamDoc] = {
    "port": ParamDoc("/tmp/visnav_sensor", "serial device path (symlink followed at each connect)"),
    "baud": ParamDoc(DEFAULT_BAUD, f"baud rate, one of {list(STANDARD_BAUDS)}"),
    "calibration_file": ParamDoc("", "calibration file; empty: the linear map of eq. 3.5-3.6"),
    "focal_length": ParamDoc(DEFAULT_FOCAL_LENGTH, "focal length f, m (a calibration must match)"),
    "voltage_scale": ParamDoc(DEFAULT_VOLTAGE_SCALE, "linear map f_y = f_z, m per unit voltage"),
    "voltage_offset": ParamDoc([0.0, 0.0], "linear map optical centre (V_yo, V_zo)"),
    "beacon_ids": ParamDoc([1, 2, 3, 4, 5, 6, 7, 8], "beacons to accept and control (0..65535)"),
    "power_control": ParamDoc(True, "command beacon powers to hold the level at set_point"),
    "set_point": ParamDoc(0.75, "target peak received level, fraction of saturation (seed §2.4)"),
    "power_step": ParamDoc(0.01, "relative beacon power step per measurement (seed: 1 %)"),
    "power_deadband": ParamDoc(0.01, "relative dead band around set_point with no command"),
    "initial_power": ParamDoc(0.0, "power commanded at activation, fraction; 0: keep the sensor's"),
    "stamp_source": ParamDoc("host", "los stamps: host (ROS time) | sensor (the sensor clock)"),
    "sensor_frame": ParamDoc("visnav_sensor", "frame_id of the los messages"),
    "target_frame": ParamDoc("visnav_target", "target frame id (common parameter)"),
    "los_topic": ParamDoc("los", "topic of the calibrated line-of-sight sets"),
    "measurement_qos": ParamDoc("reliable", "los publisher QoS: reliable | sensor_data"),
    "diagnostics_period": ParamDoc(1.0, "seconds between /diagnostics messages"),
    "reconnect_max_delay": ParamDoc(0.5, "longest wait between reconnection attempts, s"),
    "autostart": ParamDoc(True, "executable only: configure (retrying) and activate at start"),
    "wait_for_subscribers": ParamDoc(
        0, "autostart: activate only once los has this many matched subscriptions"
    ),
}


def _finite_positive(value: Any) -> bool:
    if isinstance(value, bool) or not isinstance(value, float | int):
        return False
    return math.isfinite(value) and value > 0


def _check_ids(value: Any) -> str | None:
    ids = list(value)
    if not ids:
        return "beacon_ids must list at least one beacon id, got []"
    bad = [i for i in ids if not 0 <= int(i) <= 0xFFFF]
    if bad:
        return f"beacon_ids must be 0..65535, got {bad!r}"
    if len(set(ids)) != len(ids):
        return f"beacon_ids must be distinct, got {ids!r}"
    return None


def _check_frame(name: str) -> Callable[[Any], str | None]:
    def check(value: Any) -> str | None:
        if not isinstance(value, str) or not value or any(c.isspace() for c in value):
            return f"{name} must be a non-empty frame id without spaces, got {value!r}"
        return None

    return check


def _range(name: str, lo: float, hi: float, lo_open: bool = True) -> Callable[[Any], str | None]:
    def check(value: Any) -> str | None:
        ok = isinstance(value, float | int) and math.isfinite(value)
        ok = ok and (lo < value if lo_open else lo <= value) and value < hi
        if not ok:
            left = "(" if lo_open else "["
            return f"{name} must be in {left}{lo}, {hi}), got {value!r}"
        return None

    return check


def _positive(name: str) -> Callable[[Any], str | None]:
    def check(value: Any) -> str | None:
        if _finite_positive(value):
            return None
        return f"{name} must be a finite number > 0, got {value!r}"

    return check


def _check_port(value: Any) -> str | None:
    if not isinstance(value, str) or not value.strip():
        return f"port must be a non-empty device path, got {value!r}"
    return None


def _check_baud(value: Any) -> str | None:
    if value not in STANDARD_BAUDS:
        return f"baud must be one of {list(STANDARD_BAUDS)}, got {value!r}"
    return None


def _check_calibration_file(value: Any) -> str | None:
    if not isinstance(value, str):
        return f"calibration_file must be a path string, got {value!r}"
    if value and not os.path.isfile(value):
        return f"calibration_file {value!r} does not exist"
    return None


def _check_offset(value: Any) -> str | None:
    v = list(value)
    if len(v) != 2 or not all(math.isfinite(float(x)) for x in v):
        return f"voltage_offset must be two finite numbers, got {v!r}"
    return None


def _check_qos(value: Any) -> str | None:
    if value not in MEASUREMENT_QOS_NAMES:
        return f"measurement_qos must be one of {list(MEASUREMENT_QOS_NAMES)}, got {value!r}"
    return None


def _check_stamp_source(value: Any) -> str | None:
    if value not in ("host", "sensor"):
        return f"stamp_source must be 'host' or 'sensor', got {value!r}"
    return None


def _check_topic(value: Any) -> str | None:
    if not isinstance(value, str) or not value or any(c.isspace() for c in value):
        return f"los_topic must be a non-empty topic name, got {value!r}"
    return None


def _check_count(name: str) -> Callable[[Any], str | None]:
    def check(value: Any) -> str | None:
        ok = isinstance(value, int) and not isinstance(value, bool) and 0 <= value <= 1000
        return None if ok else f"{name} must be an integer in [0, 1000], got {value!r}"

    return check


def _check_bool(name: str) -> Callable[[Any], str | None]:
    def check(value: Any) -> str | None:
        return None if isinstance(value, bool) else f"{name} must be a bool, got {value!r}"

    return check


_CHECKS: dict[str, Callable[[Any], str | None]] = {
    "port": _check_port,
    "baud": _check_baud,
    "calibration_file": _check_calibration_file,
    "focal_length": _positive("focal_length"),
    "voltage_scale": _positive("voltage_scale"),
    "voltage_offset": _check_offset,
    "beacon_ids": _check_ids,
    "power_control": _check_bool("power_control"),
    "set_point": _range("set_point", 0.0, 1.0),
    "power_step": _range("power_step", 0.0, 0.5),
    "power_deadband": _range("power_deadband", 0.0, 0.5, lo_open=False),
    "initial_power": _range("initial_power", 0.0, 1.0 + 1e-12, lo_open=False),
    "stamp_source": _check_stamp_source,
    "sensor_frame": _check_frame("sensor_frame"),
    "target_frame": _check_frame("target_frame"),
    "los_topic": _check_topic,
    "measurement_qos": _check_qos,
    "diagnostics_period": _positive("diagnostics_period"),
    "reconnect_max_delay": _range("reconnect_max_delay", 0.0, 60.0),
    "autostart": _check_bool("autostart"),
    "wait_for_subscribers": _check_count("wait_for_subscribers"),
}


def check_parameter(name: str, value: Any) -> str | None:
    """Why ``value`` is not acceptable for parameter ``name``; ``None`` when it is.

    Names the driver does not own are accepted (``use_sim_time`` and the like).
    """
    check = _CHECKS.get(name)
    if check is None:
        return None
    try:
        return check(value)
    except (TypeError, ValueError) as err:
        return f"{name}: invalid value {value!r} ({err})"


@dataclass(frozen=True)
class DriverSettings:
    """The validated parameter set (see :data:`PARAMETERS` for meanings and units)."""

    port: str
    baud: int
    calibration_file: str
    focal_length: float
    voltage_scale: float
    voltage_offset: tuple[float, float]
    beacon_ids: tuple[int, ...]
    power_control: bool
    set_point: float
    power_step: float
    power_deadband: float
    initial_power: float
    stamp_source: str
    sensor_frame: str
    target_frame: str
    los_topic: str
    measurement_qos: str
    diagnostics_period: float
    reconnect_max_delay: float
    autostart: bool
    wait_for_subscribers: int


def settings_from_values(values: Mapping[str, Any]) -> DriverSettings:
    """Validate every driver parameter and build the settings.

    Args:
        values: Parameter name → value (missing names take their defaults).

    Raises:
        DriverParameterError: The first invalid value, with the reason.
    """
    merged = {name: values.get(name, doc.default) for name, doc in PARAMETERS.items()}
    for name, value in merged.items():
        reason = check_parameter(name, value)
        if reason is not None:
            raise DriverParameterError(reason)
    off = [float(x) for x in merged["voltage_offset"]]
    return DriverSettings(
        port=str(merged["port"]),
        baud=int(merged["baud"]),
        calibration_file=str(merged["calibration_file"]),
        focal_length=float(merged["focal_length"]),
        voltage_scale=float(merged["voltage_scale"]),
        voltage_offset=(off[0], off[1]),
        beacon_ids=tuple(int(i) for i in merged["beacon_ids"]),
        power_control=bool(merged["power_control"]),
        set_point=float(merged["set_point"]),
        power_step=float(merged["power_step"]),
        power_deadband=float(merged["power_deadband"]),
        initial_power=float(merged["initial_power"]),
        stamp_source=str(merged["stamp_source"]),
        sensor_frame=str(merged["sensor_frame"]),
        target_frame=str(merged["target_frame"]),
        los_topic=str(merged["los_topic"]),
        measurement_qos=str(merged["measurement_qos"]),
        diagnostics_period=float(merged["diagnostics_period"]),
        reconnect_max_delay=float(merged["reconnect_max_delay"]),
        autostart=bool(merged["autostart"]),
        wait_for_subscribers=int(merged["wait_for_subscribers"]),
    )
