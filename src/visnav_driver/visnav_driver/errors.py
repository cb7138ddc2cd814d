"""Narrow exceptions of the serial driver package.

Every message names the offending value (``{value!r}``); causes are chained with
``raise ... from err``. Calibration errors are
:class:`visnav_driver.calibration.CalibrationError`.
"""

from __future__ import annotations


class DriverError(Exception):
    """Base class of the errors raised by :mod:`visnav_driver` outside the calibration."""


class DriverParameterError(DriverError, ValueError):
    """A driver parameter has an invalid value (the node refuses it with this reason)."""


class SerialLinkError(DriverError, OSError):
    """The serial port cannot be opened, read or written (absent, unplugged, busy)."""


class SerialWriteTimeoutError(SerialLinkError):
    """A write did not complete in time (the device does not drain); the port stays open."""


class OrchestratorError(DriverError, ValueError):
    """The beacon orchestrator got inconsistent beacon ids, levels or settings."""


class AssemblyError(DriverError, ValueError):
    """A cycle cannot be turned into a line-of-sight set (bad shapes or settings)."""
