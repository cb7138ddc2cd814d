"""The serial port (pyserial) as a context manager, and the reconnect back-off.

:class:`SerialLink` wraps :class:`serial.Serial`: it knows whether it is open, turns every
pyserial/OS failure into :class:`~visnav_driver.errors.SerialLinkError` naming the port,
and reads with a short timeout so the reader thread can notice a stop request. The port
path is resolved at each :meth:`SerialLink.open`, so a stable symlink (``/tmp/visnav_sensor``
→ ``/dev/pts/N``, or a udev ``/dev/serial/by-id/...`` link) that reappears on another
device after an unplug is followed.

:class:`Backoff` gives the delays between reconnection attempts: ``initial``, then ×
``factor`` each failure, capped at ``maximum``.
"""

from __future__ import annotations

import contextlib
import os
import termios
from types import TracebackType

import serial

from visnav_driver.errors import DriverParameterError, SerialLinkError, SerialWriteTimeoutError

#: Baud rates the driver accepts (termios-standard rates from 9600 up).
STANDARD_BAUDS: tuple[int, ...] = (
    9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600,
    1000000, 1152000, 1500000, 2000000, 2500000, 3000000, 3500000, 4000000,
)  # fmt: skip
DEFAULT_BAUD = 460800


class SerialLink:
    """One serial port.

    Args:
        port: Device path (or a symlink to it).
        baud: Baud rate, one of :data:`STANDARD_BAUDS`.
        timeout: Read timeout, s (> 0): the longest :meth:`read` blocks.

    Raises:
        DriverParameterError: Empty port, unsupported baud or non-positive timeout.
    """

    def __init__(self, port: str, baud: int = DEFAULT_BAUD, timeout: float = 0.02) -> None:
        if not port:
            raise DriverParameterError(f"serial port path must not be empty, got {port!r}")
        if baud not in STANDARD_BAUDS:
            raise DriverParameterError(f"baud must be one of {STANDARD_BAUDS}, got {baud!r}")
        if not timeout > 0.0:
            raise DriverParameterError(f"read timeout must be > 0 s, got {timeout!r}")
        self.port = port
        self.baud = baud
        self.timeout = timeout
        self._serial: serial.Serial | None = None

    @property
    def is_open(self) -> bool:
        """True while the port is open."""
        return self._serial is not None

    @property
    def device(self) -> str:
        """The device the port path resolves to now (the path itself if it does not)."""
        return os.path.realpath(self.port)

    def open(self) -> None:
        """Open the port (8N1, no flow control), discarding stale input.

        Raises:
            SerialLinkError: The device does not exist or cannot be opened.
        """
        if self._serial is not None:
            return
        try:
            ser = serial.Serial(
                port=self.device, baudrate=self.baud, timeout=self.timeout, write_timeout=0.5,
                exclusive=True,
            )  # fmt: skip
        except (serial.SerialException, OSError, ValueError) as err:
            raise SerialLinkError(f"cannot open serial port {self.port!r}: {err}") from err
        # What the port holds from before it was opened is of unknown age: host stamps
        # would date it to now, and the power loop would answer levels long gone.
        try:
            ser.reset_input_buffer()
        except (serial.SerialException, OSError, termios.error) as err:
            with contextlib.suppress(serial.SerialException, OSError):
                ser.close()
            raise SerialLinkError(f"cannot flush serial port {self.port!r}: {err}") from err
        self._serial = ser

    def close(self) -> None:
        """Close the port (no-op when closed)."""
        ser, self._serial = self._serial, None
        if ser is not None:
            # The device may already be gone; the port is closed either way.
            with contextlib.suppress(serial.SerialException, OSError):
                ser.close()

    def _require(self) -> serial.Serial:
        if self._serial is None:
            raise SerialLinkError(f"serial port {self.port!r} is not open")
        return self._serial

    def read(self, max_bytes: int = 4096) -> bytes:
        """Read what is available (up to ``max_bytes``), waiting at most ``timeout``.

        Returns:
            The bytes read (empty when nothing arrived in time).

        Raises:
            SerialLinkError: The port is closed or the device disappeared; the port is
                closed before raising.
        """
        ser = self._require()
        try:
            data = bytes(ser.read(1))  # blocks up to the timeout
            waiting = int(ser.in_waiting) if data else 0
            if waiting and max_bytes > 1:
                data += bytes(ser.read(min(waiting, max_bytes - 1)))
            return data
        except (serial.SerialException, OSError, TypeError) as err:
            # TypeError: pyserial reading from a port closed under it by another thread.
            self.close()
            raise SerialLinkError(f"serial port {self.port!r} lost: {err}") from err

    def write(self, data: bytes) -> None:
        """Write all of ``data``.

        Raises:
            SerialWriteTimeoutError: The write timed out (the port stays open).
            SerialLinkError: The port is closed or the device disappeared; the port is
                closed before raising.
        """
        ser = self._require()
        try:
            ser.write(data)
        except serial.SerialTimeoutException as err:
            raise SerialWriteTimeoutError(
                f"serial port {self.port!r}: write of {len(data)} bytes timed out"
            ) from err
        except (serial.SerialException, OSError, TypeError) as err:
            self.close()
            raise SerialLinkError(f"serial port {self.port!r} write failed: {err}") from err

    def __enter__(self) -> SerialLink:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "open" if self.is_open else "closed"
        return f"SerialLink({self.port!r}, baud={self.baud}, {state})"


class Backoff:
    """Reconnection delays: ``initial · factor^k``, capped at ``maximum`` (s).

    Args:
        initial: First delay, s (> 0).
        maximum: Largest delay, s (>= initial).
        factor: Growth per failed attempt (>= 1).

    Raises:
        DriverParameterError: Inconsistent values.
    """

    def __init__(self, initial: float = 0.05, maximum: float = 0.5, factor: float = 2.0) -> None:
        if not (initial > 0.0 and maximum >= initial and factor >= 1.0):
            raise DriverParameterError(
                f"back-off needs 0 < initial <= maximum and factor >= 1, got "
                f"initial={initial!r}, maximum={maximum!r}, factor={factor!r}"
            )
        self.initial = initial
        self.maximum = maximum
        self.factor = factor
        self._next = initial

    def next_delay(self) -> float:
        """The delay before the next attempt, s; grows the following one."""
        delay = self._next
        self._next = min(self._next * self.factor, self.maximum)
        return delay

    def reset(self) -> None:
        """Start again from ``initial`` (after a successful connection)."""
        self._next = self.initial
