"""Node processes for the tools that start a stack without ``ros2 launch``.

The demo (``visnav_estimator.demo``) and the live test stack (``visnav_testbed.live``)
start each node as its own process, as ``ros2 run`` would (:func:`ros_node`), with its
output written to a log file, and stop it the way a launch does (:class:`Proc`).
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import IO

__all__ = ["Proc", "ros_node"]


def ros_node(module: str, *ros_args: str) -> list[str]:
    """The command of a node module run as ``ros2 run`` would (``python -m module``)."""
    return [sys.executable, "-m", module, "--ros-args", *ros_args]


class Proc:
    """One process in a session of its own, its output written to ``<log_dir>/<name>.log``."""

    def __init__(self, name: str, argv: Sequence[str], env: dict[str, str], log_dir: Path) -> None:
        self.name = name
        self.argv = list(argv)
        self.log_path = log_dir / f"{name}.log"
        self._log: IO[str] = self.log_path.open("w", encoding="utf-8")
        self.popen = subprocess.Popen(
            self.argv, env=env, stdout=self._log, stderr=subprocess.STDOUT, text=True,
            start_new_session=True,
        )

    def running(self) -> bool:
        return self.popen.poll() is None

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT, wait ``timeout``; SIGTERM, wait; SIGKILL (the process group).

        Idempotent. Returns the exit status.
        """
        for sig in (signal.SIGINT, signal.SIGTERM):
            if self.popen.poll() is not None:
                break
            try:
                os.killpg(self.popen.pid, sig)
            except ProcessLookupError:
                break
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                continue
        if self.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.popen.pid, signal.SIGKILL)
            self.popen.wait()
        if not self._log.closed:
            self._log.close()
        return int(self.popen.returncode)

    def tail(self, lines: int = 20) -> str:
        """The log's last ``lines`` lines, each prefixed with the process's name."""
        if not self._log.closed:
            self._log.flush()
        text = self.log_path.read_text(encoding="utf-8", errors="replace").splitlines()
        return "\n".join(f"    [{self.name}] {line}" for line in text[-lines:])
