"""One docking of the reference controller, pinned bit for bit.

The offline loop's speed-ups (no rendering of the controller's odometry, the simulator's
per-block work) must not change a single number of a run: this test holds the result of
seed 3 on ``ekf_imu`` every float by its exact hex value. A deliberate change of the
estimator's or the simulator's numbers re-records it (here: the estimator's tuning for a
consistent NEES).
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path
from typing import Any

import numpy as np
from visnav_docking_controller.params import load_config
from visnav_docking_controller.state_machine import DockingController
from visnav_testbed.loop import LoopConfig, run_closed_loop

CONFIG = Path(__file__).resolve().parents[1] / "config" / "dock.yaml"

#: sha256 of the canonical text of the DockRunResult of seed 3 (wall time left out).
GOLDEN_SHA256 = "010bef78be8788bca560fb06d0dd82ac6b7c49ca7f09e5c8138582f8eb4ce894"


def canonical(x: Any) -> str:
    """Exact text of a result: floats by their hex value, arrays by their bytes."""
    if isinstance(x, float):
        return "nan" if math.isnan(x) else x.hex()
    if isinstance(x, bool | int | str) or x is None:
        return repr(x)
    if isinstance(x, np.ndarray):
        return "A" + x.tobytes().hex()
    if isinstance(x, np.generic):
        return canonical(x.item())
    if isinstance(x, tuple) and hasattr(x, "_fields"):
        fields = ",".join(f"{k}={canonical(getattr(x, k))}" for k in x._fields)
        return f"{type(x).__name__}({fields})"
    if isinstance(x, list | tuple):
        return "[" + ",".join(canonical(i) for i in x) + "]"
    return repr(x)


def test_seed_3_docks_with_the_recorded_numbers() -> None:
    r = run_closed_loop(DockingController(load_config(CONFIG)), LoopConfig(seed=3))
    assert r.docked
    # Readable first: the contact and the run time of the recording.
    assert r.contact.t_ns == 90_319_640_672
    assert r.contact.closing_speed_m_s.hex() == "0x1.517b1657a0df6p-6"
    assert r.contact.lateral_miss_m.hex() == "0x1.de27a490de8ecp-10"
    assert r.commands.sent == 1806
    # contact_offset_m came after the recording: its part across the port axis is the miss
    offset = r.contact_offset_m
    assert math.hypot(offset[1], offset[2]) == np.float64(r.contact.lateral_miss_m)
    text = canonical(r._replace(wall_time_s=0.0, real_time_factor=0.0, contact_offset_m=None))
    assert hashlib.sha256(text.encode()).hexdigest() == GOLDEN_SHA256, text
