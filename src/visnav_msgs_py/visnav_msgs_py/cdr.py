"""CDR (de)serialization of typestore messages, the byte form used in bags and on the wire."""

from __future__ import annotations

from typing import Any

from visnav_msgs_py.types import TYPESTORE


def serialize(msg: Any, msgtype: str) -> bytes:
    """Serialize a typestore message to little-endian CDR bytes (rosbag2's format)."""
    return bytes(TYPESTORE.serialize_cdr(msg, msgtype))


def deserialize(data: bytes | bytearray | memoryview, msgtype: str) -> Any:
    """Deserialize CDR bytes to a typestore message of ``msgtype``."""
    return TYPESTORE.deserialize_cdr(bytes(data), msgtype)
