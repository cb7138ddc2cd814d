"""Pictures of a world: the trajectory with the beacons, and image-plane beacon tracks.

Public API::

    plot_world(world, out_dir) -> list[Path]      # trajectory.png, image_tracks.png

``trajectory.png`` (the seed's Figures 29–30): the sensor path in the target frame in 3-D,
the beacons, and the boresight every few seconds. ``image_tracks.png`` (Figure 31): each
beacon's ideal image coordinates ``(ȳ, z̄)`` over the run (eq. 2.5–2.6), in mm, with the
field-of-view circle. Uses matplotlib's non-interactive Agg backend.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np

from visnav_sim.errors import SimError
from visnav_sim.world import World

__all__ = ["plot_world"]


def plot_world(world: World, out_dir: str | Path) -> list[Path]:
    """Draw the trajectory and the image-plane tracks of ``world`` to PNG files.

    Args:
        world: the world to draw.
        out_dir: directory for the PNG files (created if missing).

    Returns:
        The paths written.

    Raises:
        SimError: ``out_dir`` cannot be created.
    """
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise SimError(f"cannot create plot directory {str(out)!r}: {err}") from err
    sc = world.scenario
    truth = world.truth_all
    B = world.batch
    paths: list[Path] = []

    fig = plt.figure(figsize=(8, 6))
    ax = fig.add_subplot(projection="3d")
    ax.plot(truth.p[:, 0], truth.p[:, 1], truth.p[:, 2], lw=1.5, label="sensor path")
    ax.scatter(*sc.beacon_positions.T, c="red", marker="o", s=20, label="beacons")
    step = max(1, world.n_epochs // 12)
    span = float(np.ptp(truth.p, axis=0).max()) or 1.0
    boresight = truth.A[::step, 0, :]  # first row of A: sensor +x in the target frame
    ax.quiver(
        *truth.p[::step].T, *boresight.T, length=0.08 * span, color="gray", label="boresight"
    )
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(f"{sc.name}: trajectory in the target frame")
    ax.legend(loc="upper left")
    path = out / "trajectory.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    paths.append(path)

    fig, ax2 = plt.subplots(figsize=(6.5, 6))
    r_fov = sc.sensor.focal_length * np.tan(sc.sensor.fov_half_angle) * 1e3
    th = np.linspace(0.0, 2.0 * np.pi, 200)
    ax2.plot(r_fov * np.cos(th), r_fov * np.sin(th), "k--", lw=0.8, label="field of view")
    for i, bid in enumerate(sc.beacon_ids):
        vis = B.visible[:, i]
        yz = np.where(vis[:, None], B.yz[:, i, :] * 1e3, np.nan)
        ax2.plot(yz[:, 0], yz[:, 1], lw=1.0, label=f"beacon {int(bid)}")
    ax2.set_aspect("equal")
    ax2.set_xlabel("image y (mm)")
    ax2.set_ylabel("image z (mm)")
    ax2.set_title(f"{sc.name}: image coordinates of the beacons over time")
    ax2.legend(fontsize=7, loc="upper right")
    path = out / "image_tracks.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    paths.append(path)
    return paths
