"""Narrow exceptions of the testbed package.

Every message names the offending value (``{value!r}``); causes are chained with
``raise ... from err``.
"""

from __future__ import annotations


class VisnavTestbedError(Exception):
    """Base class of every error raised by :mod:`visnav_testbed`."""
