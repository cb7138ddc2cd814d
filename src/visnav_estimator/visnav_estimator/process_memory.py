"""Process memory that is given back after a burst of huge messages.

100 ``los`` sets of 100 000 points (6.8 MB each), sent in one burst, kept an
``estimator_node`` process 632 MB larger for good (372 MB before, 1004 MB after), for
two reasons, each enough on its own:

* Without an XML profile, ``rmw_fastrtps`` gives every reader the history memory policy
  ``PREALLOCATED_WITH_REALLOC``: a sample's buffer grows to the largest message it ever
  held and stays in the reader's pool, and a KEEP_ALL reader (the measurement QoS, which
  loses nothing on a healthy link) grows its pool to as many samples as arrived before
  the callback took them (the readers ``DYNAMIC`` alone: 359 MB kept).
* glibc raises its mmap threshold to the size of the largest block freed (up to 32 MB):
  after the first 6.8 MB buffer, the next ones come from the heap arenas, which do not
  shrink while anything above them lives (the threshold fixed alone: 446 MB kept).

With both, the same burst left the process 0.7 MB larger (and it took 7.7 s instead of
13.2 s). :func:`bound_process_memory` does both, before ``rclpy.init``.

:func:`use_dynamic_reader_memory` writes a Fast DDS profile that is rmw_fastrtps' own
defaults (builtin discovery histories and writers ``PREALLOCATED_WITH_REALLOC``, data
sharing off, the writers' publication mode of ``RMW_FASTRTPS_PUBLICATION_MODE``) except
for the readers (``DYNAMIC``, Fast DDS' ``DYNAMIC_RESERVE``: a buffer per sample, freed
when the sample is taken), and points Fast DDS at it with
``RMW_FASTRTPS_USE_QOS_FROM_XML=1``. It does nothing when the process runs another RMW or
the user configures Fast DDS already (any of :data:`USER_SETTINGS` set, or a
:data:`CWD_PROFILE` in the working directory): then their profile decides. It must run
before ``rclpy.init`` (the participant reads the profile when it is created).

:func:`mmap_large_allocations` fixes glibc's mmap threshold at :data:`MMAP_THRESHOLD`
(128 KiB, glibc's initial value), so every larger block is mapped on its own and
returned to the system when freed; a user's ``MALLOC_MMAP_THRESHOLD_`` is left alone.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import os
import tempfile
from collections.abc import MutableMapping
from pathlib import Path

__all__ = [
    "CWD_PROFILE",
    "MMAP_THRESHOLD",
    "USER_SETTINGS",
    "bound_process_memory",
    "mmap_large_allocations",
    "profile_xml",
    "use_dynamic_reader_memory",
]

#: glibc's ``mallopt`` parameter number of the mmap threshold.
_M_MMAP_THRESHOLD = -3

#: Blocks at least this large are mapped on their own (and unmapped when freed), bytes.
MMAP_THRESHOLD = 128 * 1024

#: Environment variables by which a user configures Fast DDS; any of them set, the
#: process is left to that configuration.
USER_SETTINGS: tuple[str, ...] = (
    "RMW_FASTRTPS_USE_QOS_FROM_XML",
    "FASTRTPS_DEFAULT_PROFILES_FILE",
    "FASTDDS_DEFAULT_PROFILES_FILE",
)

#: The profile file Fast DDS also reads from the working directory (a user's, too).
CWD_PROFILE = "DEFAULT_FASTRTPS_PROFILES.xml"

#: ``RMW_FASTRTPS_PUBLICATION_MODE`` values and the XML publish mode each stands for
#: (``AUTO``: Fast DDS decides, no element). rmw_fastrtps takes an unset, empty or
#: unknown value as ``SYNCHRONOUS``.
_PUBLISH_MODES: dict[str, str | None] = {
    "SYNCHRONOUS": "SYNCHRONOUS",
    "ASYNCHRONOUS": "ASYNCHRONOUS",
    "AUTO": None,
}


def profile_xml(publication_mode: str | None = None) -> str:
    """The Fast DDS profile: rmw_fastrtps' defaults, readers ``DYNAMIC`` (module docstring).

    Args:
        publication_mode: the value of ``RMW_FASTRTPS_PUBLICATION_MODE`` (None: unset).
    """
    mode = _PUBLISH_MODES.get(publication_mode or "SYNCHRONOUS", "SYNCHRONOUS")
    publish = f"\n        <publishMode><kind>{mode}</kind></publishMode>" if mode else ""
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="visnav_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <readerHistoryMemoryPolicy>PREALLOCATED_WITH_REALLOC</readerHistoryMemoryPolicy>
          <writerHistoryMemoryPolicy>PREALLOCATED_WITH_REALLOC</writerHistoryMemoryPolicy>
        </builtin>
      </rtps>
    </participant>
    <data_writer profile_name="visnav_writer" is_default_profile="true">
      <qos>{publish}
        <data_sharing><kind>OFF</kind></data_sharing>
      </qos>
      <historyMemoryPolicy>PREALLOCATED_WITH_REALLOC</historyMemoryPolicy>
    </data_writer>
    <data_reader profile_name="visnav_reader" is_default_profile="true">
      <qos>
        <data_sharing><kind>OFF</kind></data_sharing>
      </qos>
      <historyMemoryPolicy>DYNAMIC</historyMemoryPolicy>
    </data_reader>
  </profiles>
</dds>
"""


def _remove(path: Path) -> None:
    with contextlib.suppress(OSError):
        path.unlink()


def use_dynamic_reader_memory(
    environ: MutableMapping[str, str] | None = None, directory: str | None = None
) -> Path | None:
    """Make the process's Fast DDS readers free their sample buffers (module docstring).

    Args:
        environ: the environment to set (``os.environ`` by default).
        directory: where to write the profile (the system's temporary directory by
            default); the file is removed when the process exits.

    Returns:
        The profile's path, or None when the process is left as it is (another RMW, or
        Fast DDS configured by the user).
    """
    env = os.environ if environ is None else environ
    rmw = env.get("RMW_IMPLEMENTATION", "")
    if rmw and not rmw.startswith("rmw_fastrtps"):
        return None
    if any(name in env for name in USER_SETTINGS) or Path(CWD_PROFILE).exists():
        return None
    fd, name = tempfile.mkstemp(prefix="visnav_fastdds_", suffix=".xml", dir=directory)
    path = Path(name)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(profile_xml(env.get("RMW_FASTRTPS_PUBLICATION_MODE")))
    atexit.register(_remove, path)
    env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(path)
    env["RMW_FASTRTPS_USE_QOS_FROM_XML"] = "1"
    return path


def mmap_large_allocations(environ: MutableMapping[str, str] | None = None) -> bool:
    """Fix glibc's mmap threshold at :data:`MMAP_THRESHOLD` (module docstring).

    Returns:
        Whether it was set (not on another C library, nor when the user sets
        ``MALLOC_MMAP_THRESHOLD_``).
    """
    env = os.environ if environ is None else environ
    if "MALLOC_MMAP_THRESHOLD_" in env:
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD))


def bound_process_memory(environ: MutableMapping[str, str] | None = None) -> None:
    """Both of the module's settings, for a node process before ``rclpy.init``."""
    mmap_large_allocations(environ)
    use_dynamic_reader_memory(environ)
