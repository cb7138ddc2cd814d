"""Exceptions of the VisNav estimator.

Every exception derives from :class:`EstimatorError`. Messages name the offending value
(``{value!r}``) and keep the cause (``raise ... from err``).

A GLSDC solve that does not produce a pose (too few beacons, degenerate geometry,
divergence) is *not* an exception: it is a :class:`visnav_estimator.glsdc.GlsdcResult`
with ``converged=False`` and a ``reason``. Exceptions here signal misuse: malformed
arrays, invalid settings or parameters, or reading a pose from a result that has none.
"""

from __future__ import annotations

__all__ = [
    "ConfigError",
    "EstimatorError",
    "GlsdcError",
    "InitializerError",
    "MeasurementError",
]


class EstimatorError(Exception):
    """Base class of every estimator exception."""


class ConfigError(EstimatorError, ValueError):
    """An estimator setting or ROS parameter has an invalid value."""


class MeasurementError(EstimatorError, ValueError):
    """A measurement or beacon array is malformed (shape, non-finite, not unit, sigma <= 0)."""


class GlsdcError(EstimatorError):
    """GLSDC misused, e.g. reading the pose of a result that did not converge."""


class InitializerError(EstimatorError):
    """The closed-form pose initializer found no pose consistent with the measurements."""
