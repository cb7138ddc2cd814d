"""The simulated calibration laboratory (the seed's §3.1) and ``visnav-sim-lab``.

A two-axis table turns the sensor so that a fixed beacon sweeps the ±45° field of view
on a regular azimuth/elevation grid (about 6635 test points at the default 0.99° step).
At each test point the sensor's true PSD map (:class:`visnav_sim.psd.TrueDistortion`)
gives the noise-free normalized voltages, and ``n`` noisy samples are averaged. The
samples are not drawn one by one: for Gaussian samples the mean is exactly
``N(v, σ²/n)`` and the sample standard deviation is exactly ``σ sqrt(χ²_{n−1}/(n−1))``,
independent of the mean, so both are drawn directly.

Geometry (sensor frame, SPEC §1): the beacon direction at table azimuth ``az`` and
elevation ``el`` is ``b = (cos el cos az, cos el sin az, sin el)``; the ideal image point
follows from eq. 2.1/2.7, ``ȳ = −f b_y / b_x``, ``z̄ = −f b_z / b_x``.

Near-field effect (optional, for range-dependent calibration, §3.5): when the lens
entrance pupil sits ``pupil_offset`` metres ahead of the table's rotation centre along
the boresight, a beacon at range ``ρ`` is seen from the pupil at
``b' ∝ ρ b − (pupil_offset, 0, 0)``, so the voltages depend on range, most strongly near
the sensor, and approach the far-field map as ``1/ρ``. The table records the
commanded (far-field) image point, which is what the calibration must reproduce.

Two sets are produced: the *calibration* set (default 200 samples per point) and an
independent *validation* set on the grid shifted by half a step, from another random
stream, by default with a single sample per point, as the sensor measures in operation
(its sample sigma is then unknown: NaN). The file formats, CSV and rosbag2, are those
of ``docs/calibration.md``; :mod:`visnav_driver.calibration.dataset` reads both.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
from visnav_msgs_py.bag import BagWriter
from visnav_msgs_py.errors import BagError
from visnav_msgs_py.lab_format import COLUMNS, FORMAT, TOPIC_PREFIX, VERSION
from visnav_msgs_py.types import POINTCLOUD2, msg_class

from visnav_sim.errors import ScenarioError, SensorModelError, SimError
from visnav_sim.psd import TrueDistortion
from visnav_sim.scenario import load_scenario

FloatArray = npt.NDArray[np.float64]

#: Bag topics of the two sets.
TOPICS = {name: TOPIC_PREFIX + name for name in ("calibration", "validation")}

#: Spawn keys of the calibration and validation streams (see :func:`run_lab`).
LAB_STREAMS = (100, 101)

DEFAULT_STEP_DEG = 0.99
DEFAULT_RANGE = 10.0


@dataclass(frozen=True)
class LabSet:
    """One set of lab test points; every array ``(N,)``.

    Attributes:
        name: ``"calibration"`` or ``"validation"``.
        azimuth_deg, elevation_deg: table angles of the beacon in the sensor frame, deg.
        y, z: ideal image coordinates (eq. 2.5–2.6), m.
        v_y, v_z: mean normalized voltages of the samples.
        sigma_v_y, sigma_v_z: sample standard deviation of one sample (NaN if n < 2).
        n_samples: samples averaged per point.
        range_m: beacon range, m.
    """

    name: str
    azimuth_deg: FloatArray
    elevation_deg: FloatArray
    y: FloatArray
    z: FloatArray
    v_y: FloatArray
    v_z: FloatArray
    sigma_v_y: FloatArray
    sigma_v_z: FloatArray
    n_samples: FloatArray
    range_m: FloatArray

    def table(self) -> FloatArray:
        """``(N, 10)`` columns in :data:`COLUMNS` order."""
        return np.column_stack(
            (
                self.azimuth_deg,
                self.elevation_deg,
                self.y,
                self.z,
                self.v_y,
                self.v_z,
                self.sigma_v_y,
                self.sigma_v_z,
                self.n_samples,
                self.range_m,
            )
        )

    def __len__(self) -> int:
        return int(self.y.shape[0])


@dataclass(frozen=True)
class LabSettings:
    """The lab procedure.

    Attributes:
        step_deg: table grid step, deg (> 0).
        samples: samples averaged per calibration point (>= 2).
        validation_samples: samples per validation point (>= 1).
        range_m: beacon range, m (> 0).
        pupil_offset: entrance-pupil offset ahead of the rotation centre, m (>= 0).
    """

    step_deg: float = DEFAULT_STEP_DEG
    samples: int = 200
    validation_samples: int = 1
    range_m: float = DEFAULT_RANGE
    pupil_offset: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.step_deg) and 0.05 <= self.step_deg <= 45.0):
            raise SensorModelError(f"step_deg must be in [0.05, 45] deg, got {self.step_deg!r}")
        if self.samples < 2 or self.validation_samples < 1:
            raise SensorModelError(
                f"need samples >= 2 and validation_samples >= 1, got {self.samples!r}, "
                f"{self.validation_samples!r}"
            )
        if not (math.isfinite(self.range_m) and self.range_m > 0.0):
            raise SensorModelError(f"range_m must be > 0 m, got {self.range_m!r}")
        if not (math.isfinite(self.pupil_offset) and 0.0 <= self.pupil_offset < self.range_m):
            raise SensorModelError(
                f"pupil_offset must be in [0, range), got {self.pupil_offset!r}"
            )


def table_grid(fov_half_angle: float, step_deg: float, shift: float = 0.0) -> FloatArray:
    """Azimuth/elevation grid (deg) inside the field-of-view cone.

    Args:
        fov_half_angle: cone half-angle about +x, rad.
        step_deg: grid step, deg.
        shift: grid offset in steps (0.5 for the validation set).

    Returns:
        ``(N, 2)`` ``(azimuth, elevation)`` in deg, off-axis angle ≤ the half-angle.
    """
    half = math.degrees(fov_half_angle)
    k = math.floor(half / step_deg) + 1
    ax = (np.arange(-k, k + 1) + shift) * step_deg
    az, el = np.meshgrid(ax, ax, indexing="ij")
    az, el = az.ravel(), el.ravel()
    off = np.cos(np.radians(az)) * np.cos(np.radians(el))
    keep = off >= math.cos(fov_half_angle) - 1e-12
    return np.column_stack((az[keep], el[keep]))


def image_points(az_el_deg: FloatArray, f: float) -> FloatArray:
    """Ideal image coordinates ``(N, 2)`` m of beacon directions ``(N, 2)`` deg (eq. 2.1)."""
    az, el = np.radians(az_el_deg[:, 0]), np.radians(az_el_deg[:, 1])
    bx = np.cos(el) * np.cos(az)
    return np.column_stack((-f * np.cos(el) * np.sin(az) / bx, -f * np.sin(el) / bx))


def apparent_image_points(
    az_el_deg: FloatArray, f: float, range_m: float, pupil_offset: float
) -> FloatArray:
    """Image points ``(N, 2)`` m of the rays seen from an offset pupil (near-field effect)."""
    az, el = np.radians(az_el_deg[:, 0]), np.radians(az_el_deg[:, 1])
    b = np.column_stack((np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)))
    ray = range_m * b - np.array([pupil_offset, 0.0, 0.0])
    return np.column_stack((-f * ray[:, 1] / ray[:, 0], -f * ray[:, 2] / ray[:, 0]))


def measure(
    name: str,
    az_el_deg: FloatArray,
    distortion: TrueDistortion,
    samples: int,
    settings: LabSettings,
    rng: np.random.Generator,
) -> LabSet:
    """Average ``samples`` noisy samples at each test point (see the module docstring)."""
    f = distortion.f
    yz = image_points(az_el_deg, f)
    seen = apparent_image_points(az_el_deg, f, settings.range_m, settings.pupil_offset)
    v = distortion.voltages(seen)
    sig = distortion.voltage_sigma(seen)
    n = az_el_deg.shape[0]
    mean = v + rng.standard_normal((n, 2)) * (sig / math.sqrt(samples))[:, None]
    if samples >= 2:
        chi = np.sqrt(rng.chisquare(samples - 1, size=(n, 2)) / (samples - 1))
        sample_sigma = sig[:, None] * chi
    else:
        sample_sigma = np.full((n, 2), np.nan)
    return LabSet(
        name=name,
        azimuth_deg=az_el_deg[:, 0].copy(),
        elevation_deg=az_el_deg[:, 1].copy(),
        y=yz[:, 0],
        z=yz[:, 1],
        v_y=mean[:, 0],
        v_z=mean[:, 1],
        sigma_v_y=sample_sigma[:, 0],
        sigma_v_z=sample_sigma[:, 1],
        n_samples=np.full(n, float(samples)),
        range_m=np.full(n, settings.range_m),
    )


def run_lab(
    distortion: TrueDistortion, settings: LabSettings | None = None, seed: int = 0
) -> tuple[LabSet, LabSet]:
    """The whole procedure: ``(calibration set, validation set)``.

    The two sets use independent random streams of ``seed``, spawn keys
    :data:`LAB_STREAMS` (``(100,)`` and ``(101,)``), disjoint from the world's streams
    (:func:`visnav_sim.world.stream_rng`, spawn keys ``(k,)`` for small ``k``), so a lab
    run and a flight with the same seed share no random draws.
    """
    s = settings if settings is not None else LabSettings()
    cal_rng, val_rng = (
        np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(key,)))
        for key in LAB_STREAMS
    )
    fov = distortion.fov_half_angle
    cal = measure(
        "calibration", table_grid(fov, s.step_deg), distortion, s.samples, s, cal_rng
    )
    val = measure(
        "validation",
        table_grid(fov, s.step_deg, shift=0.5),
        distortion,
        s.validation_samples,
        s,
        val_rng,
    )
    return cal, val


def header_lines(lab: LabSet, focal_length: float, provenance: dict[str, str]) -> list[str]:
    """The ``#`` header of a lab CSV (format, version, set, focal length, provenance)."""
    lines = [
        f"# format: {FORMAT}",
        f"# version: {VERSION}",
        f"# set: {lab.name}",
        f"# focal_length_m: {focal_length!r}",
    ]
    lines += [f"# {k}: {v}" for k, v in provenance.items()]
    return lines


def write_csv(
    lab: LabSet, path: str | os.PathLike[str], focal_length: float, provenance: dict[str, str]
) -> None:
    """Write one set as CSV (``#`` header lines, one column-name line, one row per point)."""
    header = "\n".join([*header_lines(lab, focal_length, provenance), ",".join(COLUMNS)])
    np.savetxt(path, lab.table(), delimiter=",", header=header, comments="", fmt="%.17g")


def to_pointcloud(lab: LabSet, focal_length: float) -> object:
    """One set as a ``sensor_msgs/PointCloud2``: one FLOAT64 field per column, one point per
    test point; ``header.frame_id`` is ``"<set>;f=<focal length m>"``."""
    table = np.ascontiguousarray(lab.table(), dtype="<f8")
    n = table.shape[0]
    point_field = msg_class("sensor_msgs/msg/PointField")
    step = 8 * len(COLUMNS)
    return msg_class(POINTCLOUD2)(
        header=msg_class("std_msgs/msg/Header")(
            stamp=msg_class("builtin_interfaces/msg/Time")(sec=0, nanosec=0),
            frame_id=f"{lab.name};f={focal_length!r}",
        ),
        height=1,
        width=n,
        fields=[
            point_field(name=name, offset=8 * i, datatype=8, count=1)
            for i, name in enumerate(COLUMNS)
        ],
        is_bigendian=False,
        point_step=step,
        row_step=step * n,
        data=table.view(np.uint8).reshape(-1),
        is_dense=True,
    )


def write_bag(sets: Sequence[LabSet], path: str | os.PathLike[str], focal_length: float) -> None:
    """Write the sets to a rosbag2 MCAP bag, one PointCloud2 per set on :data:`TOPICS`."""
    with BagWriter(Path(path)) as bag:
        for i, lab in enumerate(sets):
            topic = TOPICS[lab.name]
            bag.add_topic(topic, POINTCLOUD2)
            bag.write_msg(topic, i + 1, to_pointcloud(lab, focal_length))


def build_parser() -> argparse.ArgumentParser:
    """The ``visnav-sim-lab`` argument parser."""
    p = argparse.ArgumentParser(
        prog="visnav-sim-lab",
        description=(
            "Simulate the calibration lab (seed §3.1): sweep a beacon over the field of "
            "view on a two-axis table and write the calibration and validation sets as "
            "CSV (calibration.csv, validation.csv) and as a rosbag2 bag (lab_bag/)."
        ),
    )
    p.add_argument("--out", required=True, help="output directory (created; files must not exist)")
    p.add_argument("--scenario", default="approach", help="scenario name or YAML (true PSD map)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--range", type=float, default=DEFAULT_RANGE, dest="range_m",
                   help=f"beacon range, m (default {DEFAULT_RANGE})")
    p.add_argument("--step", type=float, default=DEFAULT_STEP_DEG,
                   help=f"table grid step, deg (default {DEFAULT_STEP_DEG})")
    p.add_argument("--samples", type=int, default=200, help="samples per calibration point")
    p.add_argument("--validation-samples", type=int, default=1,
                   help="samples per validation point (default 1, as in operation)")
    p.add_argument("--pupil-offset", type=float, default=0.0,
                   help="entrance-pupil offset from the rotation centre, m (near-field effect)")
    p.add_argument("--no-bag", action="store_true", help="write the CSV files only")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``visnav-sim-lab``; returns the exit code (0 ok, 2 bad input, 1 I/O)."""
    args = build_parser().parse_args(argv)
    try:
        scenario = load_scenario(args.scenario)
        distortion = TrueDistortion.from_scenario(scenario)
        settings = LabSettings(
            step_deg=args.step,
            samples=args.samples,
            validation_samples=args.validation_samples,
            range_m=args.range_m,
            pupil_offset=args.pupil_offset,
        )
    except (ScenarioError, SensorModelError) as err:
        print(f"visnav-sim-lab: {err}", file=sys.stderr)
        return 2
    out = Path(args.out)
    targets = [out / "calibration.csv", out / "validation.csv"]
    if not args.no_bag:
        targets.append(out / "lab_bag")
    existing = [str(t) for t in targets if t.exists()]
    if existing:
        print(f"visnav-sim-lab: output exists already: {existing[0]!r}", file=sys.stderr)
        return 2
    cal, val = run_lab(distortion, settings, args.seed)
    prov = {
        "source": "visnav-sim-lab",
        "scenario": str(args.scenario),
        "seed": str(args.seed),
        "step_deg": repr(settings.step_deg),
        "pupil_offset_m": repr(settings.pupil_offset),
    }
    f = distortion.f
    try:
        out.mkdir(parents=True, exist_ok=True)
        write_csv(cal, targets[0], f, prov)
        write_csv(val, targets[1], f, prov)
        if not args.no_bag:
            write_bag((cal, val), targets[2], f)
    except (OSError, BagError, SimError) as err:
        print(f"visnav-sim-lab: cannot write {str(out)!r}: {err}", file=sys.stderr)
        return 1
    print(
        f"visnav-sim-lab: {len(cal)} calibration points ({settings.samples} samples each), "
        f"{len(val)} validation points ({settings.validation_samples} each) -> {out}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
