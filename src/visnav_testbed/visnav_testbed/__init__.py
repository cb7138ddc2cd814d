"""VisNav testbed.

The floor above the simulator and the estimator: the offline closed loop (world, the
``Estimator`` and a controller callable), Monte Carlo campaigns and their reports, and the
pytest plugin for users' docking controllers. Nothing a robot runs depends on it.
"""

from __future__ import annotations

__version__ = "0.1.0"
