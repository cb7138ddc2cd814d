"""VisNav estimator.

Measurement model, GLSDC, zero-acceleration and IMU EKFs; live node, offline
estimator and accuracy report.
"""

from __future__ import annotations

__version__ = "0.1.0"
