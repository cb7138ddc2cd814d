"""Tests of the pyserial port wrapper over a pseudo-terminal, and the back-off."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from visnav_driver.errors import DriverParameterError, SerialLinkError
from visnav_driver.serial_link import Backoff, SerialLink


def test_read_write_through_symlinked_pty(tmp_path: Path) -> None:
    master, slave = os.openpty()
    link = tmp_path / "sensor"
    link.symlink_to(os.ttyname(slave))
    try:
        with SerialLink(str(link), 460800, timeout=0.5) as port:
            assert port.is_open and port.device == os.ttyname(slave)
            os.write(master, b"\xa5\x5a hello")
            got = b""
            while len(got) < 8:
                got += port.read()
            assert got == b"\xa5\x5a hello"
            port.write(b"cmd")
            assert os.read(master, 16) == b"cmd"
            os.close(master)
            master = -1
            with pytest.raises(SerialLinkError, match="lost"):
                for _ in range(20):
                    port.read()
            assert not port.is_open
        with pytest.raises(SerialLinkError, match="not open"):
            port.read()
    finally:
        if master >= 0:
            os.close(master)
        os.close(slave)


def test_open_missing_device(tmp_path: Path) -> None:
    with pytest.raises(SerialLinkError, match="nothing-here"):
        SerialLink(str(tmp_path / "nothing-here")).open()


def test_parameters_validated() -> None:
    with pytest.raises(DriverParameterError, match="12345"):
        SerialLink("/dev/null", 12345)
    with pytest.raises(DriverParameterError, match="empty"):
        SerialLink("")
    with pytest.raises(DriverParameterError, match="initial=0"):
        Backoff(initial=0.0)


def test_backoff_sequence() -> None:
    b = Backoff(0.05, 0.3, 2.0)
    assert [b.next_delay() for _ in range(5)] == [0.05, 0.1, 0.2, 0.3, 0.3]
    b.reset()
    assert b.next_delay() == 0.05
