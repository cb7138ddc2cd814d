"""Narrow exceptions of the simulator package.

Every message names the offending value (``{value!r}``); causes are chained with
``raise ... from err``.
"""

from __future__ import annotations


class SimError(Exception):
    """Base class of every error raised by :mod:`visnav_sim`."""


class ScenarioError(SimError, ValueError):
    """A scenario file or name is missing, malformed, or holds an invalid value."""


class TrajectoryError(SimError, ValueError):
    """A trajectory or attitude profile cannot be evaluated (degenerate geometry, bad time)."""


class SensorModelError(SimError, ValueError):
    """A sensor, PSD, energy or IMU model got arrays of the wrong shape or invalid values."""


class WorldError(SimError, ValueError):
    """The world was asked for an epoch it does not have or given invalid beacon commands."""
