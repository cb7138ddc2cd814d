"""Narrow exceptions of the wire package.

Every message names the offending value (``{value!r}``); causes are chained with
``raise ... from err``.
"""

from __future__ import annotations


class VisnavMsgsError(Exception):
    """Base class of every error raised by :mod:`visnav_msgs_py`."""


class AttitudeError(VisnavMsgsError, ValueError):
    """An attitude array has the wrong shape or is not a valid rotation."""


class LosFormatError(VisnavMsgsError, ValueError):
    """A ``los`` PointCloud2 (rclpy message or CDR bytes) is malformed."""


class MessageBuildError(VisnavMsgsError, ValueError):
    """An output message cannot be built from the values given (NaN, bad shape)."""


class BagError(VisnavMsgsError):
    """A bag cannot be opened, written or read."""


class BagTruncatedWarning(UserWarning):
    """A bag's storage file ends early; it was read as far as it is whole."""


class ProtocolError(VisnavMsgsError, ValueError):
    """A serial frame cannot be encoded (a field out of range)."""
