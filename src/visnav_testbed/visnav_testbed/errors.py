"""Narrow exceptions of the testbed package.

Every message names the offending value (``{value!r}``); causes are chained with
``raise ... from err``.
"""

from __future__ import annotations


class VisnavTestbedError(Exception):
    """Base class of every error raised by :mod:`visnav_testbed`."""


class CampaignError(VisnavTestbedError):
    """A campaign file, a campaign directory or a runner option is invalid."""


class CaseError(VisnavTestbedError):
    """A campaign case cannot run as specified (recorded in its result row)."""


class CaseKindUnavailable(CampaignError):  # noqa: N818 (a kind that is not there)
    """A campaign names a case kind this installation does not provide."""
