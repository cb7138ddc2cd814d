"""rosbag2 bags with MCAP storage: a writer and a reader that survives truncation (SPEC §6).

A bag is a directory holding ``metadata.yaml`` and one or more ``*.mcap`` files; messages
are CDR bytes and each topic's schema is the ``ros2msg`` text of its type, so
``ros2 bag info/play``, Foxglove, :mod:`rosbags` and :mod:`mcap` read it.

:class:`BagWriter` packs the MCAP records itself, in the layout of rosbags' MCAP
storage plugin (rosbag2 format version 8) and with the same ``metadata.yaml``, at a
cost of a few microseconds per message. :class:`BagReader` reads a whole file through
its summary section: chunk by chunk when the chunks are in time order (the common
case), through the :mod:`mcap` reader's merge otherwise. A file that ends early (a
recorder killed, a disk filled: no summary, no footer, a record cut short) is read
record by record with the :mod:`mcap` record readers, yielding every whole message
before the cut and emitting one :class:`BagTruncatedWarning` per file. A missing or
garbled ``metadata.yaml`` is replaced by the channels and schemas of the MCAP files
themselves, and a file whose summary lacks Channel or Schema records (or has no summary
at all) is read record by record, with the schemas and channels found in its chunks.

Whatever the input, the reader raises :class:`BagError` (never another exception) for a
file it cannot read. Times are ROS times, signed 64-bit nanoseconds (as rosbag2 keeps
them): a message logged at ``2**63`` ns or later is refused by the writer and, in a file
written elsewhere, by the reader, each with a :class:`BagError` naming the time.
"""

from __future__ import annotations

import contextlib
import heapq
import io
import mmap
import struct
import warnings
import zlib
from collections.abc import Iterable, Iterator
from functools import cache
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO, NamedTuple

import numpy as np
import numpy.typing as npt
import yaml
from mcap.data_stream import ReadDataStream
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import breakup_chunk, get_chunk_data_stream
from ruamel.yaml import YAML

from visnav_msgs_py.cdr import serialize
from visnav_msgs_py.errors import BagError, BagTruncatedWarning
from visnav_msgs_py.types import TYPESTORE

__all__ = [
    "MESSAGE_HEAD_SIZE",
    "BagError",
    "BagMessage",
    "BagReader",
    "BagTruncatedWarning",
    "BagWriter",
]

#: rosbag2 metadata format version written (ROS 2 Jazzy's: QoS policies as names).
ROSBAG2_VERSION = 9

#: The keys of one offered QoS profile, in rosbag2's order (``rosbag2_storage/qos.cpp``).
QOS_KEYS = (
    "history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
    "liveliness_lease_duration", "avoid_ros_namespace_conventions",
)
#: The accepted names of each policy (rmw's ``*_to_str``, as version 9 writes them).
QOS_POLICY_NAMES: dict[str, tuple[str, ...]] = {
    "history": ("system_default", "keep_last", "keep_all", "unknown"),
    "reliability": ("system_default", "reliable", "best_effort", "unknown", "best_available"),
    "durability": ("system_default", "transient_local", "volatile", "unknown", "best_available"),
    "liveliness": (
        "system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown",
        "best_available",
    ),
}
_QOS_DURATIONS = ("deadline", "lifespan", "liveliness_lease_duration")

_MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER = 0x01
_OP_FOOTER = 0x02
_OP_SCHEMA = 0x03
_OP_CHANNEL = 0x04
_OP_MESSAGE = 0x05
_OP_CHUNK = 0x06
_OP_DATA_END = 0x0F
_RECORD_PREFIX = struct.Struct("<BQ")  # opcode, record length
_CHUNK_FIXED = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, len(compression)
_FOOTER_SIZE = 1 + 8 + 20

#: The writing library named in the MCAP header record.
_LIBRARY = "visnav_msgs_py"


class BagMessage(NamedTuple):
    """One message of a bag.

    Attributes:
        topic: full topic name, e.g. ``"/visnav/los"``.
        msgtype: ROS 2 message type, e.g. ``"sensor_msgs/msg/PointCloud2"``.
        t_ns: log time, integer nanoseconds of ROS time.
        data: little-endian CDR bytes of the message.
    """

    topic: str
    msgtype: str
    t_ns: int
    data: bytes


# ----------------------------------------------------------------------------- writer
#
# The MCAP records a bag is made of, as rosbags' storage plugin lays them out (MCAP
# specification, https://mcap.dev/spec): the file magic, a Header (profile "ros2"),
# then Chunks of at most about 1 MiB holding the Schema and Channel records of the
# topics added so far and the Message records, each Chunk followed by one MessageIndex
# per channel it holds. Closing adds a Metadata record "rosbag2" (the bag's metadata,
# as rosbag2 stores it), DataEnd, and the summary: Schemas, Channels, ChunkIndexes, a
# MetadataIndex, Statistics, SummaryOffsets and the Footer. Every record is
# ``opcode u8, length u64, body``; integers little-endian; a string is ``u32 length,
# UTF-8 bytes``; a map is ``u32 byte length, entries``.

_OP_MESSAGE_INDEX = 0x07
_OP_CHUNK_INDEX = 0x08
_OP_STATISTICS = 0x0B
_OP_METADATA = 0x0C
_OP_METADATA_INDEX = 0x0D
_OP_SUMMARY_OFFSET = 0x0E

#: A chunk is closed once its records exceed this many bytes (rosbags' threshold).
CHUNK_SIZE = 2**20

#: Message record prefix: opcode, record length, channel id, sequence, log and publish time.
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
_pack_message_head = _MESSAGE_HEAD.pack
_MESSAGE_FIXED = 2 + 4 + 8 + 8  # body bytes before the payload
#: Bytes of a message record before the message's data (opcode, record length, channel
#: id, sequence, log and publish time): the room :meth:`BagWriter.write_block` fills.
MESSAGE_HEAD_SIZE = _MESSAGE_HEAD.size
#: The same head as a numpy record, for a block of messages.
_HEAD_DTYPE = np.dtype(
    [("op", "u1"), ("length", "<u8"), ("channel", "<u2"), ("sequence", "<u4"),
     ("log_time", "<u8"), ("publish_time", "<u8")]
)
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_NO_MESSAGE_TIME = 2**63 - 1  # start time of a bag or chunk without messages (as rosbags)
#: First time beyond ROS time (``builtin_interfaces/Time`` as rosbag2's int64 nanoseconds).
TIME_LIMIT = 2**63


def _time_error(t_ns: int, where: str) -> BagError:
    return BagError(
        f"{where}: log time {t_ns} ns is beyond ROS time (signed 64-bit nanoseconds, at most "
        f"2**63 - 1 = {TIME_LIMIT - 1})"
    )


def check_qos_profiles(profiles: Any) -> list[dict[str, Any]]:
    """Validate offered QoS profiles and return them as rosbag2 (version 9) writes them.

    Args:
        profiles: a sequence of mappings with the keys :data:`QOS_KEYS`: ``history``,
            ``reliability``, ``durability`` and ``liveliness`` a name of
            :data:`QOS_POLICY_NAMES`; ``depth`` a non-negative integer; ``deadline``,
            ``lifespan`` and ``liveliness_lease_duration`` mappings ``{sec, nsec}`` of
            non-negative integers; ``avoid_ros_namespace_conventions`` a bool.

    Returns:
        New dicts with the keys in rosbag2's order.

    Raises:
        BagError: a profile lacks a key, or a value is not of its kind.
    """
    if isinstance(profiles, str | bytes | dict) or not hasattr(profiles, "__iter__"):
        raise BagError(f"offered QoS profiles must be a list of mappings, got {profiles!r}")
    out = []
    for profile in profiles:
        if not hasattr(profile, "keys"):
            raise BagError(f"an offered QoS profile must be a mapping, got {profile!r}")
        missing = [k for k in QOS_KEYS if k not in profile]
        if missing:
            raise BagError(f"offered QoS profile lacks {missing!r}: {dict(profile)!r}")
        clean: dict[str, Any] = {}
        for key in QOS_KEYS:
            value = profile[key]
            if key in QOS_POLICY_NAMES:
                if value not in QOS_POLICY_NAMES[key]:
                    raise BagError(
                        f"QoS {key} must be one of {list(QOS_POLICY_NAMES[key])!r}, got {value!r}"
                    )
            elif key in _QOS_DURATIONS:
                parts = (value.get("sec"), value.get("nsec")) if hasattr(value, "get") else ()
                if len(parts) != 2 or not all(
                    isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in parts
                ):
                    raise BagError(f"QoS {key} must be {{sec, nsec}} integers, got {value!r}")
                value = {"sec": parts[0], "nsec": parts[1]}
            elif key == "depth":
                if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                    raise BagError(f"QoS depth must be a non-negative integer, got {value!r}")
            elif not isinstance(value, bool):
                raise BagError(f"QoS {key} must be a bool, got {value!r}")
            clean[key] = value
        out.append(clean)
    return out


def _string(text: str) -> bytes:
    raw = text.encode()
    return _U32.pack(len(raw)) + raw


def _record(opcode: int, body: bytes) -> bytes:
    return _RECORD_PREFIX.pack(opcode, len(body)) + body


def _string_map(entries: dict[str, str]) -> bytes:
    body = b"".join(_string(key) + _string(value) for key, value in entries.items())
    return _U32.pack(len(body)) + body


@cache
def _type_info(msgtype: str) -> tuple[str, str]:
    """``(ros2msg schema text, RIHS01 type hash)`` of a message type, as rosbag2 records them."""
    text, _ = TYPESTORE.generate_msgdef(msgtype, ros_version=2)
    return str(text), str(TYPESTORE.hash_rihs01(msgtype))


def _yaml(data: Any) -> str:
    """YAML text as rosbags writes ``metadata.yaml`` (ruamel, block style, keys sorted)."""
    dumper = YAML(typ="safe")
    dumper.default_flow_style = False
    stream = io.StringIO()
    dumper.dump(data, stream)
    return stream.getvalue()


class _Topic:
    """One channel of the bag being written: its id and this chunk's message index."""

    __slots__ = ("channel_id", "count", "index", "msgtype", "qos", "topic")

    def __init__(
        self, channel_id: int, topic: str, msgtype: str, qos: list[dict[str, Any]]
    ) -> None:
        self.channel_id = channel_id
        self.topic = topic
        self.msgtype = msgtype
        self.qos = qos
        self.count = 0  # messages in chunks already written
        self.index: list[int] = []  # this chunk: log time, offset, log time, offset, ...


class BagWriter:
    """Write a rosbag2 bag directory with MCAP storage, CDR messages and ros2msg schemas.

    Use as a context manager (``with BagWriter(path) as bag: ...``) or call
    :meth:`open` and :meth:`close`. Closing writes the MCAP summary and
    ``metadata.yaml`` (per-topic message counts); an exception inside the ``with``
    block still closes the bag, keeping what was written.

    The MCAP file has the layout rosbags' writer gives it (rosbag2 format version 8,
    profile ``ros2``, uncompressed chunks of about 1 MiB with message indexes, a chunk
    index, statistics and summary offsets, the ``rosbag2`` metadata record) and the
    same ``metadata.yaml``; the records are packed here with :mod:`struct` instead
    (a message costs one ``pack`` and two list appends), and carry CRC-32s of each chunk,
    of the data section and of the summary. A chunk is written to the file when it is
    full, so a process that dies leaves every closed chunk readable
    (:class:`BagReader` reads such a truncated file as far as it is whole).

    Args:
        path: the bag directory to create; it must not exist yet.

    Raises:
        BagError: ``path`` exists already.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"bag {str(self.path)!r} exists already, not overwriting")
        self._file: BinaryIO | None = None
        self._closed = False
        self._topics: dict[str, _Topic] = {}
        self._order: list[_Topic] = []
        self._held: list[_Topic] = []  # topics with messages in the pending chunk
        self._schemas: dict[str, int] = {}  # msgtype -> schema id
        self._schema_records: list[bytes] = []
        self._channel_records: list[bytes] = []
        self._chunk = bytearray()
        self._chunk_indexes: list[bytes] = []
        self._offset = 0  # bytes written to the file so far
        self._crc = 0  # CRC-32 of the bytes written so far (the data section's)
        self._start = _NO_MESSAGE_TIME
        self._end = 0

    @property
    def is_open(self) -> bool:
        """Whether the bag is open for writing."""
        return self._file is not None

    @property
    def topics(self) -> dict[str, str]:
        """Topics added so far, ``{topic: msgtype}``."""
        return {t.topic: t.msgtype for t in self._order}

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages written so far per topic, ``{topic: count}``."""
        return {t.topic: t.count + len(t.index) // 2 for t in self._order}

    def open(self) -> BagWriter:
        """Create the bag directory and its MCAP file.

        Returns:
            ``self``.

        Raises:
            BagError: the bag was opened before, or the directory cannot be created.
        """
        if self._file is not None or self._closed:
            raise BagError(f"bag {str(self.path)!r} was opened already")
        try:
            self.path.mkdir(mode=0o755, parents=True)
            stream = (self.path / f"{self.path.name}.mcap").open("xb")
        except OSError as err:
            raise BagError(f"cannot create bag {str(self.path)!r}: {err}") from err
        self._file = stream
        self._emit(_MAGIC + _record(_OP_HEADER, _string("ros2") + _string(_LIBRARY)))
        return self

    def _emit(self, data: bytes | bytearray) -> None:
        """Append ``data`` to the file, keeping its offset and running CRC."""
        assert self._file is not None
        try:
            self._file.write(data)
        except OSError as err:
            raise BagError(f"cannot write bag {str(self.path)!r}: {err}") from err
        self._offset += len(data)
        self._crc = zlib.crc32(data, self._crc)

    def close(self) -> None:
        """Write the MCAP summary and ``metadata.yaml`` and close; a no-op when closed."""
        stream = self._file
        if stream is None:
            return
        self._closed = True
        try:
            if self._chunk:
                self._close_chunk()
            self._finish(self._metadata())
        finally:
            self._file = None
            stream.close()

    def __enter__(self) -> BagWriter:
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def add_topic(
        self, topic: str, msgtype: str, offered_qos_profiles: Iterable[Any] = ()
    ) -> None:
        """Register a topic and its message type.

        Args:
            topic: full topic name, e.g. ``"/visnav/imu"``.
            msgtype: a ROS 2 Jazzy message type known to
                :data:`visnav_msgs_py.types.TYPESTORE`, e.g. ``"sensor_msgs/msg/Imu"``.
            offered_qos_profiles: the QoS profiles the topic's publishers offered (see
                :func:`check_qos_profiles`), kept in the MCAP channel and in
                ``metadata.yaml`` as rosbag2 keeps them, so ``ros2 bag play`` offers the
                same (e.g. transient-local) QoS.

        Raises:
            BagError: the bag is not open, the topic was added before, the type is
                unknown, or a QoS profile is malformed.
        """
        if self._file is None:
            raise BagError(f"bag {str(self.path)!r} is not open")
        if not isinstance(topic, str) or not topic:
            raise BagError(f"topic name must not be empty, got {topic!r}")
        known = self._topics.get(topic)
        if known is not None:
            raise BagError(f"topic {topic!r} was added already as {known.msgtype!r}")
        if msgtype not in TYPESTORE.types:
            raise BagError(f"unknown message type {msgtype!r} for topic {topic!r}")
        qos = check_qos_profiles(offered_qos_profiles)
        schema_id = self._schemas.get(msgtype)
        if schema_id is None:
            schema_id = len(self._schemas) + 1
            text, _ = _type_info(msgtype)
            record = _record(
                _OP_SCHEMA,
                _U16.pack(schema_id) + _string(msgtype) + _string("ros2msg") + _string(text),
            )
            self._schemas[msgtype] = schema_id
            self._schema_records.append(record)
            self._chunk += record
        entry = _Topic(len(self._order) + 1, topic, msgtype, qos)
        record = _record(
            _OP_CHANNEL,
            _U16.pack(entry.channel_id)
            + _U16.pack(schema_id)
            + _string(topic)
            + _string("cdr")
            + _string_map({"offered_qos_profiles": _yaml(qos).strip()}),
        )
        self._channel_records.append(record)
        self._chunk += record
        self._topics[topic] = entry
        self._order.append(entry)

    def write(self, topic: str, t_ns: int, data: bytes | bytearray | memoryview) -> None:
        """Write one CDR-serialized message.

        Args:
            topic: a topic added with :meth:`add_topic`.
            t_ns: log time, non-negative integer nanoseconds of ROS time, below ``2**63``
                (also the publish time of the record).
            data: the message's little-endian CDR bytes.

        Raises:
            BagError: the bag is not open, the topic is unknown, ``t_ns`` is invalid, or
                the file cannot be written.
        """
        entry = self._topics.get(topic)
        if entry is None or self._file is None:
            if self._file is None:
                raise BagError(f"bag {str(self.path)!r} is not open")
            raise BagError(f"topic {topic!r} was not added to bag {str(self.path)!r}")
        if (
            t_ns.__class__ is not int and (isinstance(t_ns, bool) or not isinstance(t_ns, int))
        ) or not 0 <= t_ns < TIME_LIMIT:
            if isinstance(t_ns, int) and not isinstance(t_ns, bool) and t_ns >= TIME_LIMIT:
                raise _time_error(t_ns, f"topic {topic!r}")
            raise BagError(f"t_ns must be a non-negative integer of nanoseconds, got {t_ns!r}")
        if data.__class__ is not bytes:
            try:
                data = bytes(data)
            except (TypeError, ValueError, BufferError) as err:
                raise BagError(f"data for topic {topic!r} is not bytes-like: {err}") from err
        chunk = self._chunk
        index = entry.index
        if not index:
            self._held.append(entry)
        index += (t_ns, len(chunk))
        chunk += _pack_message_head(
            _OP_MESSAGE, _MESSAGE_FIXED + len(data), entry.channel_id, 0, t_ns, t_ns
        )
        chunk += data
        if len(chunk) > CHUNK_SIZE:
            self._close_chunk()

    def write_block(
        self,
        topics: list[str],
        which: npt.ArrayLike,
        t_ns: npt.ArrayLike,
        buffer: bytearray,
        ends: npt.ArrayLike,
    ) -> None:
        """Write M messages laid out in one buffer: the same file as M :meth:`write` calls.

        Message ``i``'s record is ``buffer[ends[i - 1]:ends[i]]`` (from 0 for the first):
        :data:`MESSAGE_HEAD_SIZE` bytes of room for the record's head, which this method
        writes into ``buffer``, then the message's CDR data. A renderer that lays out a
        block of messages this way hands them over in one call instead of one per message.

        Args:
            topics: the topics the block writes to, each added with :meth:`add_topic`.
            which: (M,) index into ``topics`` of each message's topic.
            t_ns: (M,) log time of each message, integer nanoseconds in ``[0, 2**63)``.
            buffer: the records, ``ends[-1]`` bytes (the heads are written in place).
            ends: (M,) end offset of each record in ``buffer``, increasing by at least
                :data:`MESSAGE_HEAD_SIZE` from one record to the next.

        Raises:
            BagError: the bag is not open, a topic is unknown, or the arrays do not
                describe the buffer as above; nothing of the block is written then.
        """
        if self._file is None:
            raise BagError(f"bag {str(self.path)!r} is not open")
        if len(set(topics)) != len(topics):
            raise BagError(f"write_block needs distinct topics, got {topics!r}")
        entries = []
        for topic in topics:
            entry = self._topics.get(topic)
            if entry is None:
                raise BagError(f"topic {topic!r} was not added to bag {str(self.path)!r}")
            entries.append(entry)
        idx, times, stops = np.asarray(which), np.asarray(t_ns), np.asarray(ends)
        m = stops.shape[0] if stops.ndim == 1 else -1
        if m < 0 or idx.shape != (m,) or times.shape != (m,):
            raise BagError(
                f"write_block needs (M,) which, t_ns and ends, got shapes {idx.shape!r}, "
                f"{times.shape!r}, {stops.shape!r}"
            )
        if not isinstance(buffer, bytearray):
            raise BagError(f"write_block needs a bytearray buffer, got {type(buffer).__name__}")
        if m == 0:
            if buffer:
                raise BagError(f"no messages, but a buffer of {len(buffer)} bytes")
            return
        if any(a.dtype.kind not in "iu" for a in (idx, times, stops)):
            raise BagError(
                f"which, t_ns and ends must be integer arrays, got {idx.dtype}, {times.dtype}, "
                f"{stops.dtype}"
            )
        if int(idx.min()) < 0 or int(idx.max()) >= len(entries):
            raise BagError(f"topic indexes must be within 0..{len(entries) - 1}")
        if times.dtype.kind == "i" and int(times.min()) < 0:
            raise BagError(f"t_ns must be non-negative, got {int(times.min())}")
        if int(times.max()) >= TIME_LIMIT:
            raise _time_error(int(times.max()), f"write_block on {topics!r}")
        stops = stops.astype(np.int64)
        starts = np.zeros(m, dtype=np.int64)
        starts[1:] = stops[:-1]
        sizes = stops - starts
        if int(sizes.min()) < MESSAGE_HEAD_SIZE or int(stops[-1]) != len(buffer):
            raise BagError(
                f"record ends must grow by at least {MESSAGE_HEAD_SIZE} bytes and end at the "
                f"buffer's {len(buffer)} bytes"
            )
        times = times.astype(np.uint64)
        channels = np.array([entry.channel_id for entry in entries], dtype=np.uint16)
        heads = np.zeros(m, dtype=_HEAD_DTYPE)
        heads["op"] = _OP_MESSAGE
        heads["length"] = sizes - _RECORD_PREFIX.size
        heads["channel"] = channels[idx]
        heads["log_time"] = times
        heads["publish_time"] = times
        view = np.frombuffer(buffer, dtype=np.uint8)
        view[starts[:, None] + np.arange(MESSAGE_HEAD_SIZE)] = heads.view(np.uint8).reshape(
            m, MESSAGE_HEAD_SIZE
        )
        data = memoryview(buffer)
        pos = 0
        while pos < m:
            # The records pos..stop-1 go into this chunk: up to the first whose end takes
            # the chunk past CHUNK_SIZE, after which write() would close it.
            base = int(starts[pos])
            c0 = len(self._chunk)
            j = int(np.searchsorted(stops, CHUNK_SIZE - c0 + base, side="right"))
            stop = min(j + 1, m)
            sel = idx[pos:stop]
            offsets = (starts[pos:stop] - base + c0).astype(np.uint64)
            kinds, first = np.unique(sel, return_index=True)
            for k in kinds[np.argsort(first)].tolist():
                entry = entries[k]
                if not entry.index:
                    self._held.append(entry)
                mask = sel == k
                pairs = np.empty((int(np.count_nonzero(mask)), 2), dtype=np.uint64)
                pairs[:, 0] = times[pos:stop][mask]
                pairs[:, 1] = offsets[mask]
                entry.index += pairs.ravel().tolist()
            self._chunk += data[base : int(stops[stop - 1])]
            if len(self._chunk) > CHUNK_SIZE:
                self._close_chunk()
            pos = stop

    def write_msg(self, topic: str, t_ns: int, msg: Any) -> None:
        """Serialize a typestore message of the topic's type and write it.

        Args:
            topic: a topic added with :meth:`add_topic`.
            t_ns: log time, non-negative integer nanoseconds of ROS time.
            msg: a :data:`~visnav_msgs_py.types.TYPESTORE` dataclass of the topic's type.

        Raises:
            BagError: as :meth:`write`, or the message does not serialize as that type.
        """
        entry = self._topics.get(topic)
        if entry is None:
            raise BagError(f"topic {topic!r} was not added to bag {str(self.path)!r}")
        try:
            data = serialize(msg, entry.msgtype)
        except Exception as err:  # rosbags raises assorted errors on a mismatched message
            raise BagError(
                f"message {type(msg).__name__!r} does not serialize as {entry.msgtype!r}: {err}"
            ) from err
        self.write(topic, t_ns, data)

    def _close_chunk(self) -> None:
        """Write the pending chunk, its message indexes, and remember its chunk index."""
        records = self._chunk
        self._chunk = bytearray()
        times: list[int] = []
        held, self._held = self._held, []  # in the order of their first message in the chunk
        for entry in held:
            times += entry.index[::2]
        start, end = (min(times), max(times)) if times else (_NO_MESSAGE_TIME, 0)
        self._start = min(self._start, start)
        self._end = max(self._end, end)
        fixed = _CHUNK_FIXED.pack(start, end, len(records), zlib.crc32(records), 0)
        body_head = fixed + _U64.pack(len(records))  # no compression: "" then the size
        chunk_start = self._offset
        self._emit(_RECORD_PREFIX.pack(_OP_CHUNK, len(body_head) + len(records)) + body_head)
        self._emit(records)
        chunk_end = self._offset
        offsets = []
        for entry in held:
            offsets.append(_U16.pack(entry.channel_id) + _U64.pack(self._offset))
            pairs = entry.index
            body = (
                _U16.pack(entry.channel_id)
                + _U32.pack(8 * len(pairs))
                + struct.pack(f"<{len(pairs)}Q", *pairs)
            )
            self._emit(_record(_OP_MESSAGE_INDEX, body))
            entry.count += len(pairs) // 2
            entry.index = []
        offset_map = b"".join(offsets)
        self._chunk_indexes.append(
            _record(
                _OP_CHUNK_INDEX,
                _U64.pack(start)
                + _U64.pack(end)
                + _U64.pack(chunk_start)
                + _U64.pack(chunk_end - chunk_start)
                + _U32.pack(len(offset_map))
                + offset_map
                + _U64.pack(self._offset - chunk_end)
                + _string("")
                + _U64.pack(len(records))
                + _U64.pack(len(records)),
            )
        )

    def _metadata(self) -> dict[str, Any]:
        """The ``rosbag2_bagfile_information`` of the bag, as rosbags' writer makes it."""
        count = sum(t.count for t in self._order)
        start = self._start
        duration = max(0, self._end - start)
        name = f"{self.path.name}.mcap"
        return {
            "version": ROSBAG2_VERSION,
            "storage_identifier": "mcap",
            "relative_file_paths": [name],
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": t.topic,
                        "type": t.msgtype,
                        "serialization_format": "cdr",
                        "offered_qos_profiles": t.qos,
                        "type_description_hash": _type_info(t.msgtype)[1],
                    },
                    "message_count": t.count,
                }
                for t in self._order
            ],
            "compression_format": "",
            "compression_mode": "",
            "files": [
                {
                    "path": name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": count,
                }
            ],
            "custom_data": None,
            "ros_distro": "rosbags",
        }

    def _finish(self, info: dict[str, Any]) -> None:
        """Write the metadata record, data end, summary and footer, then ``metadata.yaml``."""
        metadata_start = self._offset
        self._emit(
            _record(
                _OP_METADATA,
                _string("rosbag2")
                + _string_map({"serialized_metadata": _yaml(info).strip()}),
            )
        )
        metadata_end = self._offset
        data_crc = self._crc
        self._emit(_RECORD_PREFIX.pack(_OP_DATA_END, 4) + _U32.pack(data_crc))
        summary_start = self._offset
        summary_crc = 0
        groups: list[tuple[int, int, int]] = []
        for opcode, records in (
            (_OP_SCHEMA, self._schema_records),
            (_OP_CHANNEL, self._channel_records),
            (_OP_CHUNK_INDEX, self._chunk_indexes),
            (
                _OP_METADATA_INDEX,
                [
                    _record(
                        _OP_METADATA_INDEX,
                        _U64.pack(metadata_start)
                        + _U64.pack(metadata_end - metadata_start)
                        + _string("rosbag2"),
                    )
                ],
            ),
            (_OP_STATISTICS, [self._statistics()]),
        ):
            begin = self._offset
            for record in records:
                summary_crc = zlib.crc32(record, summary_crc)
                self._emit(record)
            if records:
                groups.append((opcode, begin, self._offset - begin))
        summary_offset_start = self._offset
        for opcode, begin, length in groups:
            record = _record(
                _OP_SUMMARY_OFFSET, bytes((opcode,)) + _U64.pack(begin) + _U64.pack(length)
            )
            summary_crc = zlib.crc32(record, summary_crc)
            self._emit(record)
        footer = _RECORD_PREFIX.pack(_OP_FOOTER, 20) + _U64.pack(summary_start) + _U64.pack(
            summary_offset_start
        )
        self._emit(footer + _U32.pack(zlib.crc32(footer, summary_crc)) + _MAGIC)
        text = _yaml({"rosbag2_bagfile_information": info})
        meta = self.path / "metadata.yaml"
        tmp = meta.with_suffix(".yaml.tmp")
        try:
            tmp.write_text(text, "utf8")
            tmp.replace(meta)
        except OSError as err:
            raise BagError(f"cannot write {str(meta)!r}: {err}") from err

    def _statistics(self) -> bytes:
        counts = b"".join(_U16.pack(t.channel_id) + _U64.pack(t.count) for t in self._order)
        return _record(
            _OP_STATISTICS,
            _U64.pack(sum(t.count for t in self._order))
            + _U16.pack(len(self._schema_records))
            + _U32.pack(len(self._channel_records))
            + _U32.pack(0)  # attachments
            + _U32.pack(1)  # metadata records
            + _U32.pack(len(self._chunk_indexes))
            + _U64.pack(self._start)
            + _U64.pack(self._end)
            + _U32.pack(len(counts))
            + counts,
        )


# ----------------------------------------------------------------------------- reader


class _Scan(NamedTuple):
    """What a record-by-record walk of one MCAP file found."""

    topics: dict[str, str]
    messages: list[BagMessage]
    data_end: bool  # the data section is complete (only the summary is missing or cut)
    where: str


def _parse(record: bytes | memoryview, reader: Any, *args: Any) -> Any:
    """Parse the body of one whole record with an :mod:`mcap` record reader."""
    return reader(ReadDataStream(io.BytesIO(record)), *args)


class _Walker:
    """Record-by-record reader of one MCAP file that stops cleanly where the file ends."""

    def __init__(self, buf: memoryview, topics: Iterable[str] | None) -> None:
        self.buf = buf
        self.wanted = None if topics is None else frozenset(topics)
        self.schemas: dict[int, str] = {}
        self.channels: dict[int, tuple[str, str]] = {}
        self.messages: list[BagMessage] = []

    def _record(self, opcode: int, body: memoryview) -> None:
        if opcode == _OP_SCHEMA:
            schema: Schema = _parse(body, Schema.read)
            self.schemas[schema.id] = schema.name
        elif opcode == _OP_CHANNEL:
            channel: Channel = _parse(body, Channel.read)
            self.channels[channel.id] = (
                channel.topic,
                self.schemas.get(channel.schema_id, ""),
            )
        elif opcode == _OP_MESSAGE:
            self._message(_parse(body, Message.read, len(body)))
        elif opcode == _OP_CHUNK:
            chunk: Chunk = _parse(body, Chunk.read)
            for inner in breakup_chunk(chunk):
                if isinstance(inner, Schema):
                    self.schemas[inner.id] = inner.name
                elif isinstance(inner, Channel):
                    self.channels[inner.id] = (inner.topic, self.schemas.get(inner.schema_id, ""))
                elif isinstance(inner, Message):
                    self._message(inner)

    def _message(self, message: Message) -> None:
        topic, msgtype = self.channels.get(message.channel_id, ("", ""))
        if not topic:
            raise BagError(f"message on undeclared MCAP channel {message.channel_id!r}")
        if message.log_time >= TIME_LIMIT:
            raise _time_error(message.log_time, f"topic {topic!r}")
        if self.wanted is None or topic in self.wanted:
            self.messages.append(BagMessage(topic, msgtype, message.log_time, message.data))

    def _records(self, start: int, stop: int, in_chunk: bool) -> tuple[int | None, bool]:
        """Read the whole records of ``buf[start:stop]``.

        Returns:
            ``(cut, data_end)``: the offset of a record that extends beyond ``stop``
            (``None`` when the walk ended on a record boundary), and whether a data-end or
            footer record closed the data section.
        """
        buf = self.buf
        pos = start
        while pos < stop:
            if pos + _RECORD_PREFIX.size > stop:
                return pos, False
            opcode, length = _RECORD_PREFIX.unpack_from(buf, pos)
            body_start = pos + _RECORD_PREFIX.size
            end = body_start + length
            if end > stop:
                if opcode == _OP_CHUNK and not in_chunk:
                    self._partial_chunk(body_start, stop)
                return pos, False
            if opcode in (_OP_DATA_END, _OP_FOOTER) and not in_chunk:
                return None, True
            self._record(opcode, buf[body_start:end])
            pos = end
        return None, False

    def _partial_chunk(self, body_start: int, stop: int) -> None:
        """Read the whole records of an uncompressed chunk that the file cuts short."""
        fixed_end = body_start + _CHUNK_FIXED.size
        if fixed_end > stop:
            return
        *_, compression_length = _CHUNK_FIXED.unpack_from(self.buf, body_start)
        records_start = fixed_end + compression_length + 8
        if records_start > stop:
            return
        compression = bytes(self.buf[fixed_end : fixed_end + compression_length])
        if compression:
            return  # a compressed chunk cannot be decoded in part
        (records_length,) = struct.unpack_from("<Q", self.buf, records_start - 8)
        self._records(records_start, min(stop, records_start + records_length), True)

    def scan(self) -> _Scan:
        """Walk the whole file."""
        size = len(self.buf)
        if size < len(_MAGIC):
            if bytes(self.buf) != _MAGIC[:size]:
                raise BagError("not an MCAP file (bad magic)")
            return _Scan({}, [], False, f"it is {size} bytes, shorter than its magic")
        if bytes(self.buf[: len(_MAGIC)]) != _MAGIC:
            raise BagError("not an MCAP file (bad magic)")
        cut, data_end = self._records(len(_MAGIC), size, False)
        topics = dict(self.channels.values())
        if cut is not None:
            where = f"it ends at byte {size} inside a record starting at byte {cut}"
        elif data_end:
            where = f"its data section is whole but its summary ends at byte {size}"
        else:
            where = f"it ends at byte {size} before its data-end record"
        return _Scan(topics, self.messages, data_end, where)


def _has_footer(buf: memoryview) -> bool:
    """Whether ``buf`` ends with an MCAP footer record and the closing magic."""
    size = len(buf)
    if size < 2 * len(_MAGIC) + _FOOTER_SIZE:
        return False
    if bytes(buf[size - len(_MAGIC) :]) != _MAGIC:
        return False
    opcode, length = _RECORD_PREFIX.unpack_from(buf, size - len(_MAGIC) - _FOOTER_SIZE)
    return bool(opcode == _OP_FOOTER and length == 20)


# ----------------------------------------------------------------------------- chunk reader
#
# The common bag (one writer, messages appended in time order) has its chunks in
# log-time order: each chunk's messages end no later than the next chunk's begin. Such a
# file is read chunk by chunk straight from the memory map, each chunk through its
# message indexes: the (log time, offset) pairs of the wanted channels, sorted, give the
# order the heap merge over (log time, chunk offset, record offset) of a general reader
# gives, and the records of other channels are never touched. Any other file
# (overlapping chunks, messages outside chunks or without an index, no statistics) is
# left to the general reader.

_INDEXED_MESSAGE = struct.Struct("<BQHIQ")  # opcode, length, channel id, sequence, log time
_INDEX_PAIR = struct.Struct("<QQ")  # message index entry: log time, offset in the chunk


class _ChunkPlan(NamedTuple):
    """The chunks of a file to read in order, and the channels wanted."""

    # (file offset of the chunk record, offsets of its wanted channels' message indexes),
    # in file (= time) order
    chunks: list[tuple[int, list[int]]]
    channels: dict[int, tuple[str, str] | None]  # channel id -> (topic, msgtype), None: skip


def _index_count(buf: memoryview, offset: int) -> int:
    """Messages listed by the message index record at ``offset``."""
    opcode, _length = _RECORD_PREFIX.unpack_from(buf, offset)
    if opcode != _OP_MESSAGE_INDEX:
        raise BagError(f"no message index record at byte {offset}")
    size: int = _U32.unpack_from(buf, offset + _RECORD_PREFIX.size + 2)[0]
    return size // 16


def _chunk_plan(
    buf: memoryview, summary: Any, wanted: frozenset[str] | None
) -> _ChunkPlan | None:
    """The in-order chunk plan of a file, or ``None`` when the file needs the general reader."""
    stats = summary.statistics
    if stats is None:
        return None
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    listed = 0
    last_end = -1
    for chunk in chunks:
        if not chunk.message_index_offsets:
            continue  # a chunk of schema and channel records only
        if not summary.channels.keys() >= chunk.message_index_offsets.keys():
            return None  # messages on a channel the summary does not declare
        if chunk.message_start_time < last_end:
            return None
        last_end = chunk.message_end_time
        listed += sum(_index_count(buf, at) for at in chunk.message_index_offsets.values())
    if listed != stats.message_count:
        return None  # some messages are outside chunks, or the indexes are partial
    schemas = summary.schemas
    channels: dict[int, tuple[str, str] | None] = {
        cid: (ch.topic, schemas[ch.schema_id].name if ch.schema_id in schemas else "")
        if wanted is None or ch.topic in wanted
        else None
        for cid, ch in summary.channels.items()
    }
    read = {cid for cid, channel in channels.items() if channel is not None}
    planned = []
    for c in chunks:
        indexes = [at for cid, at in c.message_index_offsets.items() if cid in read]
        if indexes:
            planned.append((c.chunk_start_offset, indexes))
    return _ChunkPlan(planned, channels)


def _chunk_records(buf: memoryview, offset: int) -> memoryview | bytes:
    """The uncompressed records of the chunk record at ``offset`` (CRC checked when set)."""
    opcode, length = _RECORD_PREFIX.unpack_from(buf, offset)
    if opcode != _OP_CHUNK:
        raise BagError(f"no chunk record at byte {offset}")
    body = offset + _RECORD_PREFIX.size
    _start, _end, size, crc, compression_length = _CHUNK_FIXED.unpack_from(buf, body)
    at = body + _CHUNK_FIXED.size
    compression = bytes(buf[at : at + compression_length])
    at += compression_length
    (stored,) = _U64.unpack_from(buf, at)
    at += 8
    if at + stored > body + length:
        raise BagError(f"chunk at byte {offset} holds more bytes than its record")
    if compression:
        chunk: Chunk = _parse(buf[body : body + length], Chunk.read)
        stream, stream_length = get_chunk_data_stream(chunk, validate_crc=True)
        return bytes(stream.read(stream_length))
    records = buf[at : at + stored]
    if stored != size:
        raise BagError(f"chunk at byte {offset}: {stored} bytes stored, {size} declared")
    if crc and zlib.crc32(records) != crc:
        raise BagError(f"chunk at byte {offset} fails its CRC check")
    return records


def _plan_messages(buf: memoryview, plan: _ChunkPlan) -> Iterator[BagMessage]:
    """The messages of the planned chunks, in log-time order.

    A chunk's wanted messages are found through its message indexes: the ``(log time,
    offset)`` pairs of the wanted channels, sorted, are the log-time order with ties in
    file order; each record is checked against its pair (opcode, channel, log time).
    """
    channels = plan.channels
    unpack_head = _INDEXED_MESSAGE.unpack_from
    pairs_of = _INDEX_PAIR.iter_unpack
    new = tuple.__new__
    for offset, indexes in plan.chunks:
        records = _chunk_records(buf, offset)
        end = len(records)
        pairs: list[tuple[int, int]] = []
        for at in indexes:
            opcode, length = _RECORD_PREFIX.unpack_from(buf, at)
            size = _U32.unpack_from(buf, at + _RECORD_PREFIX.size + 2)[0]
            start = at + _RECORD_PREFIX.size + 6
            if opcode != _OP_MESSAGE_INDEX or size % 16 or 6 + size > length:
                raise BagError(f"garbled message index at byte {at}")
            pairs += pairs_of(buf[start : start + size])
        pairs.sort()
        found: list[BagMessage] = []
        if pairs and pairs[-1][0] >= TIME_LIMIT:
            raise _time_error(pairs[-1][0], f"chunk at byte {offset}")
        for t_ns, at in pairs:
            opcode, length, cid, _sequence, log_time = unpack_head(records, at)
            stop = at + 9 + length
            channel = channels.get(cid)
            if (
                opcode != _OP_MESSAGE
                or length < _MESSAGE_FIXED
                or stop > end
                or log_time != t_ns
                or channel is None
            ):
                raise BagError(f"chunk at byte {offset}: no indexed message at offset {at}")
            found.append(
                new(BagMessage, (channel[0], channel[1], t_ns, bytes(records[at + 31 : stop])))
            )
        yield from found


class BagReader:
    """Read a rosbag2 MCAP bag directory (or a single ``.mcap`` file).

    Use as a context manager (``with BagReader(path) as bag: ...``) or call
    :meth:`open` and :meth:`close`.

    Args:
        path: the bag directory, or one ``.mcap`` file.

    Raises:
        BagError: the path does not exist, holds no MCAP file, or a file listed in
            ``metadata.yaml`` is missing.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"bag {str(self.path)!r} does not exist")
        self._metadata_topics: dict[str, str] | None = None
        self._metadata_qos: dict[str, list[dict[str, Any]]] = {}
        if self.path.is_file():
            if self.path.suffix != ".mcap":
                raise BagError(f"bag {str(self.path)!r} is neither a directory nor a .mcap file")
            self.files = [self.path]
        else:
            self.files = self._files_from_metadata() or sorted(self.path.glob("*.mcap"))
            if not self.files:
                raise BagError(f"bag {str(self.path)!r} holds no .mcap file")
        self._handles: list[tuple[Any, mmap.mmap | None]] = []
        self._topics: dict[str, str] | None = None
        self._is_open = False

    def _files_from_metadata(self) -> list[Path]:
        """Files and topics from ``metadata.yaml``; empty when it is missing or garbled."""
        try:
            text = (self.path / "metadata.yaml").read_text(encoding="utf-8")
            info = yaml.safe_load(text)["rosbag2_bagfile_information"]
            names = [str(name) for name in info["relative_file_paths"]]
            topics = {
                str(entry["topic_metadata"]["name"]): str(entry["topic_metadata"]["type"])
                for entry in info.get("topics_with_message_count") or []
            }
        except Exception:  # missing or garbled in any way: the MCAP files say the same
            return []
        files = [self.path / name for name in names]
        compressed = [str(f) for f in files if f.suffix != ".mcap"]
        if compressed:
            raise BagError(f"bag {str(self.path)!r}: cannot read storage files {compressed!r}")
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise BagError(f"bag {str(self.path)!r}: storage files {missing!r} are missing")
        self._metadata_topics = topics
        for entry in info.get("topics_with_message_count") or []:
            meta = entry["topic_metadata"]
            self._metadata_qos[str(meta["name"])] = _qos_entry(meta.get("offered_qos_profiles"))
        return files

    @property
    def is_open(self) -> bool:
        """Whether the bag's files are open."""
        return self._is_open

    def open(self) -> BagReader:
        """Open (memory-map) the bag's MCAP files.

        Returns:
            ``self``.

        Raises:
            BagError: a file cannot be opened, or the bag is open already.
        """
        if self._is_open:
            raise BagError(f"bag {str(self.path)!r} is open already")
        try:
            for file in self.files:
                handle = file.open("rb")
                size = file.stat().st_size
                mapped = mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ) if size else None
                self._handles.append((handle, mapped))
        except OSError as err:
            self.close()
            raise BagError(f"cannot open bag {str(self.path)!r}: {err}") from err
        self._is_open = True
        return self

    def close(self) -> None:
        """Close the bag's files; a no-op when closed."""
        for handle, mapped in self._handles:
            if mapped is not None:
                # A message's data still held (by the caller, or by the traceback of an
                # exception out of the loop that read it) keeps the map open until it
                # goes; closing the reader must not replace that exception with this one.
                with contextlib.suppress(BufferError):
                    mapped.close()
            handle.close()
        self._handles = []
        self._is_open = False

    def __enter__(self) -> BagReader:
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _buffers(self) -> list[tuple[Path, memoryview]]:
        if not self._is_open:
            raise BagError(f"bag {str(self.path)!r} is not open")
        return [
            (file, memoryview(mapped) if mapped is not None else memoryview(b""))
            for file, (_handle, mapped) in zip(self.files, self._handles, strict=True)
        ]

    @property
    def offered_qos(self) -> dict[str, list[dict[str, Any]]]:
        """The QoS profiles each topic's publishers offered when it was recorded.

        From ``metadata.yaml`` (rosbag2 version 9 lists or version 8 YAML text), as
        :func:`check_qos_profiles` returns them; a topic without (valid) profiles maps to
        ``[]``, and so does every topic of a bag without a readable ``metadata.yaml``.

        Raises:
            BagError: as :attr:`topics`.
        """
        return {topic: list(self._metadata_qos.get(topic, [])) for topic in self.topics}

    @property
    def topics(self) -> dict[str, str]:
        """All topics of the bag, ``{topic: msgtype}``.

        From ``metadata.yaml`` when it is readable, else from the MCAP channels.

        Raises:
            BagError: the bag is not open, or a file is not MCAP.
        """
        if self._metadata_topics is not None:
            return dict(self._metadata_topics)
        if self._topics is None:
            topics: dict[str, str] = {}
            for file, buf in self._buffers():
                topics.update(self._file_topics(file, buf))
            self._topics = topics
        return dict(self._topics)

    def _file_topics(self, file: Path, buf: memoryview) -> dict[str, str]:
        try:
            summary = self._summary(file, buf)
            if summary is not None:
                return {
                    ch.topic: summary.schemas[ch.schema_id].name if ch.schema_id else ""
                    for ch in summary.channels.values()
                }
            return self._walk(file, buf, ()).topics
        except BagError:
            raise
        except Exception as err:  # a garbled file: whatever the decoders raise
            raise _read_error(file, err) from err

    def _summary(self, file: Path, buf: memoryview) -> Any:
        """The file's MCAP summary when it lists every channel and schema; else ``None``.

        ``None`` (no footer, no summary, or one without the Channel or Schema records of
        some channel) sends the file to the record-by-record walk.
        """
        if not _has_footer(buf):
            return None
        with file.open("rb") as stream:
            summary = SeekingReader(stream).get_summary()
        if summary is None or not _summary_complete(summary):
            return None
        return summary

    def _walk(self, file: Path, buf: memoryview, topics: Iterable[str] | None) -> _Scan:
        try:
            return _Walker(buf, topics).scan()
        except BagError as err:
            raise BagError(f"cannot read {str(file)!r}: {err}") from err
        except Exception as err:  # a garbled file: whatever the decoders raise
            raise _read_error(file, err) from err

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """Iterate over the bag's messages in log-time order.

        Args:
            topics: topic names to read; ``None`` reads every topic. Names the bag does not
                hold simply match nothing.

        Yields:
            :class:`BagMessage` records, ordered by ``t_ns`` (ties keep file order).

        Warns:
            BagTruncatedWarning: once per MCAP file that ends early, saying how many
                whole messages were read and where the file ends.

        Raises:
            BagError: the bag is not open, or a file is not MCAP or is garbled.
        """
        wanted = None if topics is None else frozenset(topics)
        streams = [self._file_messages(file, buf, wanted) for file, buf in self._buffers()]
        if len(streams) == 1:
            yield from streams[0]
        else:
            yield from heapq.merge(*streams, key=lambda m: m.t_ns)

    def _file_messages(
        self, file: Path, buf: memoryview, wanted: frozenset[str] | None
    ) -> Iterator[BagMessage]:
        try:
            yield from self._file_messages_unchecked(file, buf, wanted)
        except (BagError, Warning):
            raise  # a BagTruncatedWarning under -W error stays what it is
        except Exception as err:  # a garbled file: whatever the decoders raise
            raise _read_error(file, err) from err

    def _file_messages_unchecked(
        self, file: Path, buf: memoryview, wanted: frozenset[str] | None
    ) -> Iterator[BagMessage]:
        summary = self._summary(file, buf)
        if summary is not None:
            plan = _chunk_plan(buf, summary, wanted)
            if plan is not None:
                try:
                    yield from _plan_messages(buf, plan)
                except BagError as err:
                    raise BagError(f"cannot read {str(file)!r}: {err}") from err
                return
            with file.open("rb") as stream:
                reader = SeekingReader(stream)
                for schema, channel, message in reader.iter_messages(
                    topics=None if wanted is None else sorted(wanted), log_time_order=True
                ):
                    if message.log_time >= TIME_LIMIT:
                        raise _time_error(message.log_time, f"{str(file)!r}, {channel.topic!r}")
                    yield BagMessage(
                        channel.topic,
                        schema.name if schema is not None else "",
                        message.log_time,
                        message.data,
                    )
            return
        scan = self._walk(file, buf, wanted)
        if _has_footer(buf) and scan.data_end:
            # a whole file whose summary does not describe it: read record by record
            yield from sorted(scan.messages, key=lambda m: m.t_ns)
            return
        latest = max((m.t_ns for m in scan.messages), default=None)
        reached = "" if latest is None else f", the latest at t_ns={latest}"
        warnings.warn(
            f"bag {str(self.path)!r}: {file.name!r} is truncated ({scan.where}); "
            f"read {len(scan.messages)} whole message(s) before the cut{reached}",
            BagTruncatedWarning,
            stacklevel=4,
        )
        yield from sorted(scan.messages, key=lambda m: m.t_ns)


def _qos_entry(value: Any) -> list[dict[str, Any]]:
    """``offered_qos_profiles`` of a metadata entry (a list, or YAML text); ``[]`` if unusable."""
    try:
        if isinstance(value, str):
            value = yaml.safe_load(value) if value.strip() else []
            if isinstance(value, list):  # version 8 numbers the policies (rmw's enums)
                value = [_qos_from_numbers(p) for p in value]
        return check_qos_profiles(value or [])
    except Exception:  # garbled: the profiles are a hint for a player, not the data
        return []


def _qos_from_numbers(profile: Any) -> Any:
    """A version-8 profile (policies as rmw enum numbers) with the policies named."""
    if not isinstance(profile, dict):
        return profile
    named = dict(profile)
    for key, names in QOS_POLICY_NAMES.items():
        value = named.get(key)
        if isinstance(value, int) and not isinstance(value, bool) and 0 <= value < len(names):
            named[key] = names[value]
    return named


def _read_error(file: Path, err: Exception) -> BagError:
    """The :class:`BagError` for an exception a decoder raised on a garbled file."""
    text = str(err)
    if len(text) > 200:
        text = text[:200] + "..."
    return BagError(f"cannot read {str(file)!r}: {type(err).__name__}: {text}")


def _summary_complete(summary: Any) -> bool:
    """Whether the summary declares every channel the file's indexes and statistics name,
    and the schema of each of them."""
    channels = summary.channels
    for chunk in summary.chunk_indexes:
        if not channels.keys() >= chunk.message_index_offsets.keys():
            return False
    stats = summary.statistics
    if stats is not None:
        if not channels.keys() >= stats.channel_message_counts.keys():
            return False
        if stats.channel_count > len(channels) or stats.schema_count > len(summary.schemas):
            return False
        if stats.message_count and not channels:
            return False
    elif not channels:
        return False
    return all(ch.schema_id == 0 or ch.schema_id in summary.schemas for ch in channels.values())
