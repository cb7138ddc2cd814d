"""The calibration data set: lab test points as CSV or rosbag2 (docs/calibration.md).

A data set is a list of test points, each with the ideal image coordinates of a known
beacon direction and the sensor's measured mean normalized voltages. The CSV layout::

    # format: visnav-lab-dataset          (optional header lines start with '#';
    # version: 1                           'key: value' pairs are kept as metadata)
    # set: calibration
    # focal_length_m: 0.01
    azimuth_deg,elevation_deg,y_m,z_m,v_y,v_z,sigma_v_y,sigma_v_z,n_samples,range_m
    -44.55,-5.94,...

Columns are found by name, in any order. Required: ``y_m, z_m, v_y, v_z``. Optional:
``sigma_v_y, sigma_v_z`` (standard deviation of one sample; NaN or missing means
unknown: equal weights), ``n_samples`` (default 1), ``range_m`` (NaN if absent),
``azimuth_deg, elevation_deg`` (informational). The focal length comes from the
``focal_length_m`` header line or from the caller.

The bag layout: a rosbag2 directory whose ``sensor_msgs/PointCloud2`` messages hold one
point per test point with FLOAT64 fields named like the CSV columns; the set is named
by the topic's last component (``/visnav/lab/calibration``, ``/visnav/lab/validation``)
and ``header.frame_id`` is ``"<set>;f=<focal length in m>"``.

Weights of the fits (eq. 3.14) are ``w = n / σ²`` per axis: the inverse variance of
the mean voltage.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from visnav_msgs_py.bag import BagReader
from visnav_msgs_py.cdr import deserialize
from visnav_msgs_py.errors import VisnavMsgsError
from visnav_msgs_py.lab_format import FORMAT, REQUIRED, TOPIC_PREFIX

from visnav_driver.calibration.base import CalibrationError, FloatArray


@dataclass(frozen=True)
class LabDataset:
    """A set of calibration test points.

    Attributes:
        name: Set name (``"calibration"``, ``"validation"`` or a file stem).
        focal_length: Focal length of the ideal image coordinates, m.
        yz: ``(N, 2)`` ideal image coordinates ``(ȳ, z̄)``, m.
        v: ``(N, 2)`` measured mean normalized voltages ``(V_y, V_z)``.
        sigma_v: ``(N, 2)`` one-sample voltage standard deviation (NaN: unknown).
        n_samples: ``(N,)`` samples averaged per point (>= 1).
        range_m: ``(N,)`` beacon range, m (NaN: unknown).
        angles_deg: ``(N, 2)`` table azimuth/elevation, deg (NaN: unknown).
        metadata: Header ``key: value`` pairs.
    """

    name: str
    focal_length: float
    yz: FloatArray
    v: FloatArray
    sigma_v: FloatArray
    n_samples: FloatArray
    range_m: FloatArray
    angles_deg: FloatArray
    metadata: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.focal_length) and self.focal_length > 0.0):
            raise CalibrationError(f"focal length must be > 0 m, got {self.focal_length!r}")
        n = self.yz.shape[0]
        for key, arr, shape in (
            ("yz", self.yz, (n, 2)),
            ("v", self.v, (n, 2)),
            ("sigma_v", self.sigma_v, (n, 2)),
            ("n_samples", self.n_samples, (n,)),
            ("range_m", self.range_m, (n,)),
            ("angles_deg", self.angles_deg, (n, 2)),
        ):
            if arr.shape != shape:
                raise CalibrationError(f"{key} must have shape {shape!r}, got {arr.shape!r}")
        if n == 0:
            raise CalibrationError(f"data set {self.name!r} holds no test points")
        for key, arr in (("y_m/z_m", self.yz), ("v_y/v_z", self.v)):
            if not np.all(np.isfinite(arr)):
                row = int(np.argmax(~np.all(np.isfinite(arr), axis=1)))
                raise CalibrationError(f"{key} of test point {row} is not finite: {arr[row]!r}")
        bad_sigma = np.isfinite(self.sigma_v) & (self.sigma_v <= 0.0)
        if np.any(bad_sigma):
            row = int(np.argmax(np.any(bad_sigma, axis=1)))
            raise CalibrationError(
                f"sigma_v of test point {row} must be > 0 or NaN, got {self.sigma_v[row]!r}"
            )
        if not np.all(np.isfinite(self.n_samples)) or np.any(self.n_samples < 1):
            row = int(np.argmax(~(np.isfinite(self.n_samples) & (self.n_samples >= 1))))
            raise CalibrationError(
                f"n_samples of test point {row} must be >= 1, got {self.n_samples[row]!r}"
            )

    def __len__(self) -> int:
        return int(self.yz.shape[0])

    @property
    def has_sigma(self) -> bool:
        """True when every point has a sample sigma on both axes."""
        return bool(np.all(np.isfinite(self.sigma_v)))

    def weights(self) -> FloatArray | None:
        """``(N, 2)`` fit weights ``n / σ²`` of the mean voltages, or None when unknown."""
        if not self.has_sigma:
            return None
        out: FloatArray = self.n_samples[:, None] / self.sigma_v**2
        return out

    @property
    def radius(self) -> FloatArray:
        """``(N,)`` ideal image radius ``sqrt(ȳ² + z̄²)``, m."""
        out: FloatArray = np.hypot(self.yz[:, 0], self.yz[:, 1])
        return out

    def select(self, mask: NDArray[np.bool_]) -> LabDataset:
        """The subset of points where ``mask`` ``(N,)`` is True."""
        return LabDataset(
            self.name,
            self.focal_length,
            self.yz[mask],
            self.v[mask],
            self.sigma_v[mask],
            self.n_samples[mask],
            self.range_m[mask],
            self.angles_deg[mask],
            dict(self.metadata),
        )


def from_columns(
    columns: Mapping[str, FloatArray],
    name: str,
    focal_length: float | None,
    metadata: Mapping[str, str],
    source: str,
) -> LabDataset:
    """Build a data set from named ``(N,)`` columns (see the module docstring)."""
    missing = [c for c in REQUIRED if c not in columns]
    if missing:
        raise CalibrationError(f"{source}: data set lacks column(s) {missing!r}")
    f = focal_length
    if f is None:
        text = metadata.get("focal_length_m")
        if text is None:
            raise CalibrationError(
                f"{source}: no focal length (header 'focal_length_m' or --focal-length)"
            )
        try:
            f = float(text)
        except ValueError as err:
            raise CalibrationError(f"{source}: bad focal_length_m {text!r}") from err
    n = columns["y_m"].shape[0]
    nan = np.full(n, np.nan)

    def col(key: str, default: FloatArray) -> FloatArray:
        return np.asarray(columns.get(key, default), dtype=np.float64)

    try:
        return LabDataset(
            name=name,
            focal_length=float(f),
            yz=np.column_stack((col("y_m", nan), col("z_m", nan))),
            v=np.column_stack((col("v_y", nan), col("v_z", nan))),
            sigma_v=np.column_stack((col("sigma_v_y", nan), col("sigma_v_z", nan))),
            n_samples=col("n_samples", np.ones(n)),
            range_m=col("range_m", nan),
            angles_deg=np.column_stack((col("azimuth_deg", nan), col("elevation_deg", nan))),
            metadata=dict(metadata),
        )
    except CalibrationError as err:
        raise CalibrationError(f"{source}: {err}") from err


def read_csv(path: str | os.PathLike[str], focal_length: float | None = None) -> LabDataset:
    """Read a CSV data set.

    Args:
        path: CSV file (module docstring layout).
        focal_length: m; overrides / replaces the header's ``focal_length_m``.

    Raises:
        CalibrationError: Unreadable file, another format, missing columns, bad values.
    """
    source = os.fspath(path)
    try:
        with open(source, encoding="utf-8") as fh:
            lines = fh.read().splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise CalibrationError(f"cannot read data set {source!r}: {err}") from err
    meta: dict[str, str] = {}
    body_start = 0
    for i, line in enumerate(lines):
        if line.startswith("#"):
            key, sep, value = line[1:].partition(":")
            if sep:
                meta[key.strip()] = value.strip()
            continue
        body_start = i
        break
    else:
        raise CalibrationError(f"{source}: no column-name line")
    fmt = meta.get("format", FORMAT)
    if fmt != FORMAT:
        raise CalibrationError(f"{source}: format must be {FORMAT!r}, got {fmt!r}")
    names = [c.strip() for c in lines[body_start].split(",")]
    if len(set(names)) != len(names):
        raise CalibrationError(f"{source}: duplicate column names in {names!r}")
    rows = [ln.split(",") for ln in lines[body_start + 1 :] if ln.strip()]
    if not rows:
        raise CalibrationError(f"{source}: no data rows")
    for i, row in enumerate(rows):
        if len(row) != len(names):
            raise CalibrationError(
                f"{source}: data row {i + 1} does not have {len(names)} values: {row!r}"
            )
    try:
        table = np.array([[float(x) for x in row] for row in rows], dtype=np.float64)
    except ValueError as err:
        raise CalibrationError(f"{source}: non-numeric value ({err})") from err
    columns = {name: table[:, i] for i, name in enumerate(names)}
    return from_columns(columns, meta.get("set", Path(source).stem), focal_length, meta, source)


def _cloud_columns(msg: Any, source: str) -> dict[str, FloatArray]:
    """Named FLOAT64 columns of a PointCloud2 (fields found by name)."""
    if bool(msg.is_bigendian):
        raise CalibrationError(f"{source}: big-endian PointCloud2 is not supported")
    n = int(msg.width) * int(msg.height)
    step = int(msg.point_step)
    raw = np.asarray(msg.data, dtype=np.uint8)
    if raw.size != n * step:
        raise CalibrationError(f"{source}: PointCloud2 holds {raw.size} bytes, expected {n * step}")
    rows = raw.reshape(n, step)
    out: dict[str, FloatArray] = {}
    for fld in msg.fields:
        if int(fld.datatype) != 8 or int(fld.count) != 1:
            continue
        off = int(fld.offset)
        if off + 8 > step:
            raise CalibrationError(f"{source}: field {fld.name!r} lies beyond the point step")
        out[str(fld.name)] = np.ascontiguousarray(rows[:, off : off + 8]).view("<f8").ravel()
    return out


def read_bag(
    path: str | os.PathLike[str], name: str = "calibration", focal_length: float | None = None
) -> LabDataset:
    """Read one set (topic ``/visnav/lab/<name>``) from a rosbag2 data-set bag.

    Raises:
        CalibrationError: Unreadable bag, no such topic, malformed cloud.
    """
    source = os.fspath(path)
    topic = TOPIC_PREFIX + name
    try:
        with BagReader(Path(source)) as bag:
            if topic not in bag.topics:
                raise CalibrationError(
                    f"{source}: no topic {topic!r}; topics: {sorted(bag.topics)!r}"
                )
            msgs = [m for m in bag.messages([topic])]
    except VisnavMsgsError as err:
        raise CalibrationError(f"cannot read data-set bag {source!r}: {err}") from err
    if len(msgs) != 1 or msgs[0].msgtype != "sensor_msgs/msg/PointCloud2":
        raise CalibrationError(
            f"{source}: topic {topic!r} must hold exactly one PointCloud2, got {len(msgs)}"
        )
    try:
        cloud = deserialize(msgs[0].data, msgs[0].msgtype)
    except Exception as err:  # rosbags raises several types on corrupt CDR
        raise CalibrationError(f"{source}: corrupt PointCloud2 on {topic!r}: {err}") from err
    meta: dict[str, str] = {"set": name}
    frame = str(cloud.header.frame_id)
    for part in frame.split(";")[1:]:
        key, sep, value = part.partition("=")
        if sep and key == "f":
            meta["focal_length_m"] = value
    return from_columns(_cloud_columns(cloud, source), name, focal_length, meta, source)


def read_dataset(
    path: str | os.PathLike[str], name: str = "calibration", focal_length: float | None = None
) -> LabDataset:
    """Read a data set from a CSV file, or set ``name`` from a bag directory / ``.mcap``."""
    p = Path(path)
    if p.is_dir() or p.suffix == ".mcap":
        return read_bag(p, name, focal_length)
    return read_csv(p, focal_length)
