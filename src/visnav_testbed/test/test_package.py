"""The testbed package is importable and its errors form one hierarchy."""

from __future__ import annotations

from visnav_testbed.errors import VisnavTestbedError

import visnav_testbed


def test_version_and_errors() -> None:
    assert visnav_testbed.__version__ == "0.1.0"
    assert issubclass(VisnavTestbedError, Exception)
