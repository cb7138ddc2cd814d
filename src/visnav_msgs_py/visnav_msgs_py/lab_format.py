"""The calibration lab data-set format (docs/calibration.md), shared by writer and reader.

``visnav_sim.lab`` writes it and ``visnav_driver.calibration.dataset`` reads it; the two
packages must not import each other, so the format lives here.
"""

from __future__ import annotations

#: ``format`` value in the CSV header and the bag metadata.
FORMAT = "visnav-lab-dataset"
#: Format version written.
VERSION = 1
#: CSV / PointCloud2 columns, in order.
COLUMNS: tuple[str, ...] = (
    "azimuth_deg",
    "elevation_deg",
    "y_m",
    "z_m",
    "v_y",
    "v_z",
    "sigma_v_y",
    "sigma_v_z",
    "n_samples",
    "range_m",
)
#: Columns a reader cannot do without.
REQUIRED: tuple[str, ...] = ("y_m", "z_m", "v_y", "v_z")
#: Bag topics are this prefix plus the set name (``calibration``, ``validation``).
TOPIC_PREFIX = "/visnav/lab/"
