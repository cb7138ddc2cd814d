"""rosbag2 bags with MCAP storage: a writer and a reader that survives truncation (SPEC §6).

A bag is a directory holding ``metadata.yaml`` and one or more ``*.mcap`` files; messages
are CDR bytes and each topic's schema is the ``ros2msg`` text of its type, so
``ros2 bag info/play``, Foxglove, :mod:`rosbags` and :mod:`mcap` read it.

:class:`BagWriter` wraps :class:`rosbags.rosbag2.Writer` (MCAP storage, rosbag2 format
version 8). :class:`BagReader` reads a whole file through its summary section, and a
file that ends early (a recorder killed, a disk filled: no summary, no footer, a record
cut short) record by record with the :mod:`mcap` record readers, yielding every whole
message before the cut and emitting one :class:`BagTruncatedWarning` per file. A
missing or garbled ``metadata.yaml`` is replaced by the channels and schemas of the
MCAP files themselves.
"""

from __future__ import annotations

import heapq
import io
import mmap
import struct
import warnings
from collections.abc import Iterable, Iterator
from pathlib import Path
from types import TracebackType
from typing import Any, NamedTuple

import yaml
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import breakup_chunk
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError

from visnav_msgs_py.cdr import serialize
from visnav_msgs_py.errors import BagError, BagTruncatedWarning
from visnav_msgs_py.types import TYPESTORE

__all__ = ["BagError", "BagMessage", "BagReader", "BagTruncatedWarning", "BagWriter"]

#: rosbag2 metadata format version written (read by ROS 2 Jazzy and later).
ROSBAG2_VERSION = 8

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


class BagWriter:
    """Write a rosbag2 bag directory with MCAP storage, CDR messages and ros2msg schemas.

    Use as a context manager (``with BagWriter(path) as bag: ...``) or call
    :meth:`open` and :meth:`close`. Closing writes the MCAP summary and
    ``metadata.yaml`` (per-topic message counts); an exception inside the ``with``
    block still closes the bag, keeping what was written.

    Args:
        path: the bag directory to create; it must not exist yet.

    Raises:
        BagError: ``path`` exists already.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"bag output {str(self.path)!r} exists already, not overwriting")
        self._writer: Writer | None = None
        self._closed = False
        self._connections: dict[str, Any] = {}
        self._types: dict[str, str] = {}
        self._counts: dict[str, int] = {}

    @property
    def is_open(self) -> bool:
        """Whether the bag is open for writing."""
        return self._writer is not None

    @property
    def topics(self) -> dict[str, str]:
        """Topics added so far, ``{topic: msgtype}``."""
        return dict(self._types)

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages written so far per topic, ``{topic: count}``."""
        return dict(self._counts)

    def open(self) -> BagWriter:
        """Create the bag directory and its MCAP file.

        Returns:
            ``self``.

        Raises:
            BagError: the bag was opened before, or the directory cannot be created.
        """
        if self._writer is not None or self._closed:
            raise BagError(f"bag {str(self.path)!r} was opened already")
        writer = Writer(self.path, version=ROSBAG2_VERSION, storage_plugin=StoragePlugin.MCAP)
        try:
            writer.open()
        except (WriterError, OSError) as err:
            raise BagError(f"cannot create bag {str(self.path)!r}: {err}") from err
        self._writer = writer
        return self

    def close(self) -> None:
        """Write the MCAP summary and ``metadata.yaml`` and close; a no-op when closed."""
        writer = self._writer
        if writer is None:
            return
        self._writer = None
        self._closed = True
        try:
            writer.close()
        except (WriterError, OSError) as err:
            raise BagError(f"cannot close bag {str(self.path)!r}: {err}") from err

    def __enter__(self) -> BagWriter:
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _require_open(self) -> Writer:
        if self._writer is None:
            raise BagError(f"bag {str(self.path)!r} is not open")
        return self._writer

    def add_topic(self, topic: str, msgtype: str) -> None:
        """Register a topic and its message type.

        Args:
            topic: full topic name, e.g. ``"/visnav/imu"``.
            msgtype: a ROS 2 Jazzy message type known to
                :data:`visnav_msgs_py.types.TYPESTORE`, e.g. ``"sensor_msgs/msg/Imu"``.

        Raises:
            BagError: the bag is not open, the topic was added before, or the type is unknown.
        """
        writer = self._require_open()
        if not topic:
            raise BagError(f"topic name must not be empty, got {topic!r}")
        if topic in self._connections:
            raise BagError(f"topic {topic!r} was added already as {self._types[topic]!r}")
        if msgtype not in TYPESTORE.types:
            raise BagError(f"unknown message type {msgtype!r} for topic {topic!r}")
        try:
            connection = writer.add_connection(topic, msgtype, typestore=TYPESTORE)
        except WriterError as err:
            raise BagError(f"cannot add topic {topic!r} ({msgtype!r}): {err}") from err
        self._connections[topic] = connection
        self._types[topic] = msgtype
        self._counts[topic] = 0

    def write(self, topic: str, t_ns: int, data: bytes | bytearray | memoryview) -> None:
        """Write one CDR-serialized message.

        Args:
            topic: a topic added with :meth:`add_topic`.
            t_ns: log time, non-negative integer nanoseconds of ROS time.
            data: the message's little-endian CDR bytes.

        Raises:
            BagError: the bag is not open, the topic is unknown, or ``t_ns`` is invalid.
        """
        writer = self._require_open()
        connection = self._connections.get(topic)
        if connection is None:
            raise BagError(f"topic {topic!r} was not added to bag {str(self.path)!r}")
        if isinstance(t_ns, bool) or not isinstance(t_ns, int) or t_ns < 0:
            raise BagError(f"t_ns must be a non-negative integer of nanoseconds, got {t_ns!r}")
        try:
            writer.write(connection, t_ns, bytes(data))
        except (WriterError, OSError) as err:
            raise BagError(f"cannot write to topic {topic!r}: {err}") from err
        self._counts[topic] += 1

    def write_msg(self, topic: str, t_ns: int, msg: Any) -> None:
        """Serialize a typestore message of the topic's type and write it.

        Args:
            topic: a topic added with :meth:`add_topic`.
            t_ns: log time, non-negative integer nanoseconds of ROS time.
            msg: a :data:`~visnav_msgs_py.types.TYPESTORE` dataclass of the topic's type.

        Raises:
            BagError: as :meth:`write`, or the message does not serialize as that type.
        """
        msgtype = self._types.get(topic)
        if msgtype is None:
            raise BagError(f"topic {topic!r} was not added to bag {str(self.path)!r}")
        try:
            data = serialize(msg, msgtype)
        except Exception as err:  # rosbags raises assorted errors on a mismatched message
            raise BagError(
                f"message {type(msg).__name__!r} does not serialize as {msgtype!r}: {err}"
            ) from err
        self.write(topic, t_ns, data)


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
        except (OSError, UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError):
            return []
        files = [self.path / name for name in names]
        compressed = [str(f) for f in files if f.suffix != ".mcap"]
        if compressed:
            raise BagError(f"bag {str(self.path)!r}: cannot read storage files {compressed!r}")
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise BagError(f"bag {str(self.path)!r}: storage files {missing!r} are missing")
        self._metadata_topics = topics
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
        if _has_footer(buf):
            try:
                with file.open("rb") as stream:
                    summary = SeekingReader(stream).get_summary()
            except (McapError, struct.error, ValueError) as err:
                raise BagError(f"cannot read MCAP summary of {str(file)!r}: {err}") from err
            if summary is not None:
                return {
                    ch.topic: summary.schemas[ch.schema_id].name
                    if ch.schema_id in summary.schemas
                    else ""
                    for ch in summary.channels.values()
                }
        return self._walk(file, buf, ()).topics

    def _walk(self, file: Path, buf: memoryview, topics: Iterable[str] | None) -> _Scan:
        try:
            return _Walker(buf, topics).scan()
        except BagError as err:
            raise BagError(f"cannot read {str(file)!r}: {err}") from err
        except (McapError, struct.error, ValueError, UnicodeDecodeError) as err:
            raise BagError(f"cannot read {str(file)!r}: {err}") from err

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
        if _has_footer(buf):
            try:
                with file.open("rb") as stream:
                    reader = SeekingReader(stream)
                    for schema, channel, message in reader.iter_messages(
                        topics=None if wanted is None else sorted(wanted), log_time_order=True
                    ):
                        yield BagMessage(
                            channel.topic,
                            schema.name if schema is not None else "",
                            message.log_time,
                            message.data,
                        )
            except (OSError, McapError, struct.error, ValueError, UnicodeDecodeError) as err:
                raise BagError(f"cannot read {str(file)!r}: {err}") from err
            return
        scan = self._walk(file, buf, wanted)
        latest = max((m.t_ns for m in scan.messages), default=None)
        reached = "" if latest is None else f", the latest at t_ns={latest}"
        warnings.warn(
            f"bag {str(self.path)!r}: {file.name!r} is truncated ({scan.where}); "
            f"read {len(scan.messages)} whole message(s) before the cut{reached}",
            BagTruncatedWarning,
            stacklevel=3,
        )
        yield from sorted(scan.messages, key=lambda m: m.t_ns)
