"""The calibration file: versioned, self-describing JSON (documented in docs/calibration.md).

Layout (every key required unless marked optional)::

    {
      "format": "visnav-calibration",
      "version": 1,
      "model": "linear" | "traditional" | "chebyshev" | "local" | "two_step"
               | "range_dependent",
      "focal_length": 0.01,                      # m
      "sigma": {"coefficients": [c0, c1, c2],    # eq. 3.27, sigma(r) in m, r in m
                "floor": 1e-9},                  # optional
      "params": {...},                           # the model's own body
      "provenance": {"key": "value", ...}        # optional, strings
    }

A file of another format, an unknown version or model, a missing or malformed entry,
or (when the caller gives one) a focal length other than the expected one is refused
with a :class:`~visnav_driver.calibration.base.CalibrationError` naming the problem.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from typing import Any

from visnav_driver.calibration.base import (
    Calibration,
    CalibrationError,
    RadialSigma,
    get_number,
    model_class,
)

FORMAT = "visnav-calibration"
VERSION = 1


def calibration_to_dict(cal: Calibration) -> dict[str, Any]:
    """The JSON-ready document of ``cal`` (see module docstring)."""
    if not isinstance(cal, Calibration):
        raise CalibrationError(f"expected a Calibration, got {cal!r}")
    return {
        "format": FORMAT,
        "version": VERSION,
        "model": cal.model_name,
        "focal_length": cal.focal_length,
        "sigma": cal.sigma.to_dict(),
        "params": cal.params(),
        "provenance": cal.provenance,
    }


def calibration_from_dict(
    doc: Any, focal_length: float | None = None, source: str = "calibration"
) -> Calibration:
    """Rebuild a calibration from its document, checking every entry.

    Args:
        doc: Parsed JSON document.
        focal_length: When given (m), the file's focal length must match it to 1e-9
            relative, else the file is refused as mismatched.
        source: Name used in error messages (usually the path).

    Raises:
        CalibrationError: Malformed, unknown or mismatched document.
    """
    if not isinstance(doc, Mapping):
        raise CalibrationError(f"{source}: expected a JSON object, got {type(doc).__name__}")
    fmt = doc.get("format")
    if fmt != FORMAT:
        raise CalibrationError(f"{source}: 'format' must be {FORMAT!r}, got {fmt!r}")
    version = doc.get("version")
    if version != VERSION or isinstance(version, bool):
        raise CalibrationError(
            f"{source}: unsupported calibration file version {version!r} (supported: {VERSION})"
        )
    name = doc.get("model")
    if not isinstance(name, str):
        raise CalibrationError(f"{source}: 'model' must be a string, got {name!r}")
    try:
        cls = model_class(name)
        f = get_number(doc, "focal_length")
        if f <= 0.0:
            raise CalibrationError(f"'focal_length' must be > 0 m, got {f!r}")
        if focal_length is not None and not math.isclose(f, focal_length, rel_tol=1e-9):
            raise CalibrationError(
                f"focal_length {f!r} m in the file does not match the expected "
                f"{focal_length!r} m"
            )
        if "sigma" not in doc:
            raise CalibrationError("missing 'sigma'")
        sigma = RadialSigma.from_dict(doc["sigma"])
        params = doc.get("params")
        if not isinstance(params, Mapping):
            raise CalibrationError(f"'params' must be an object, got {params!r}")
        prov = doc.get("provenance", {})
        if not isinstance(prov, Mapping):
            raise CalibrationError(f"'provenance' must be an object, got {prov!r}")
        return cls.from_params(params, f, sigma, {str(k): str(v) for k, v in prov.items()})
    except CalibrationError as err:
        raise CalibrationError(f"{source}: {err}") from err


def save_calibration(cal: Calibration, path: str | os.PathLike[str]) -> None:
    """Write ``cal`` to ``path`` as a calibration file (JSON, UTF-8).

    The file is written to a temporary name and renamed, so a reader never sees half a
    file.

    Raises:
        CalibrationError: ``path`` cannot be written.
    """
    doc = calibration_to_dict(cal)
    text = json.dumps(doc, indent=1, allow_nan=False)
    tmp = f"{os.fspath(path)}.tmp"
    try:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.write("\n")
        os.replace(tmp, path)
    except OSError as err:
        raise CalibrationError(f"cannot write calibration file {os.fspath(path)!r}: {err}") from err


def load_calibration(
    path: str | os.PathLike[str], focal_length: float | None = None
) -> Calibration:
    """Read a calibration file.

    Args:
        path: File written by :func:`save_calibration` or ``visnav-calibrate``.
        focal_length: Optional expected focal length, m; a file made for another focal
            length is refused.

    Returns:
        The calibration, ready for :meth:`Calibration.apply`.

    Raises:
        CalibrationError: Unreadable, malformed or mismatched file; the message names
            the path and the offending entry.
    """
    source = os.fspath(path)
    try:
        with open(source, encoding="utf-8") as fh:
            doc = json.load(fh)
    except OSError as err:
        raise CalibrationError(f"cannot read calibration file {source!r}: {err}") from err
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CalibrationError(f"{source}: not a JSON calibration file ({err})") from err
    return calibration_from_dict(doc, focal_length, source)
