"""VisNav serial sensor driver.

PSD frames to calibrated line-of-sight sets; calibration models and tool; beacon orchestration.
"""

from __future__ import annotations

__version__ = "0.1.0"
