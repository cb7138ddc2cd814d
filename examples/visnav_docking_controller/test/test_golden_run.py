"""One docking of the reference controller, pinned bit for bit.

The offline loop's speed-ups (no rendering of the controller's odometry, the simulator's
per-block work) must not change a single number of a run: this test holds the result of
seed 3 on ``ekf_imu`` every float by its exact hex value. A deliberate change of the
estimator's or the simulator's numbers re-records it (here: the estimates brought to
their epoch stamps).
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
GOLDEN_SHA256 = "dd6b7b0f6758332d64856ca769f5eb72a465c9bcab8c9f14629992cd95424753"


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
    assert r.contact.t_ns == 90_572_362_486
    assert r.contact.closing_speed_m_s.hex() == "0x1.510d196da1a74p-6"
    assert r.contact.lateral_miss_m.hex() == "0x1.1914b06a72495p-10"
    assert r.commands.sent == 1811
    # contact_offset_m came after the recording: its part across the port axis is the miss
    offset = r.contact_offset_m
    assert math.hypot(offset[1], offset[2]) == np.float64(r.contact.lateral_miss_m)
    text = canonical(r._replace(wall_time_s=0.0, real_time_factor=0.0, contact_offset_m=None))
    assert hashlib.sha256(text.encode()).hexdigest() == GOLDEN_SHA256, text
