"""BagReader on MCAP files it did not write: summaries without channels or schemas, no
summary, compressed chunks, times beyond ROS time, garbage, truncation and fuzzed bytes.

The files are made with the :mod:`mcap` library's own writer, in each of the layouts its
options give; whatever the bytes, the reader raises :class:`BagError` or reads the
messages as written (a truncated file: a prefix of them, with a warning).
"""

from __future__ import annotations

import io
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.writer import CompressionType, IndexType, Writer
from visnav_msgs_py.bag import BagMessage, BagReader, BagWriter
from visnav_msgs_py.cdr import serialize
from visnav_msgs_py.errors import BagError, BagTruncatedWarning
from visnav_msgs_py.types import IMU, TYPESTORE, msg_class

Time = msg_class("builtin_interfaces/msg/Time")
Header = msg_class("std_msgs/msg/Header")
WALL = 1_800_000_000 * 10**9  # a wall-clock ROS time, ns


def _imu(i: int) -> bytes:
    vec = msg_class("geometry_msgs/msg/Vector3")
    sec, nanosec = divmod(WALL + 10_000_000 * i, 10**9)
    msg = msg_class(IMU)(
        header=Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id="visnav_sensor"),
        orientation=msg_class("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=np.array([-1.0] + [0.0] * 8),
        angular_velocity=vec(x=0.01 * i, y=0.02, z=-0.03),
        angular_velocity_covariance=np.eye(3).ravel() * 1e-6,
        linear_acceleration=vec(x=0.1, y=0.2 * i, z=9.8),
        linear_acceleration_covariance=np.eye(3).ravel() * 1e-4,
    )
    return serialize(msg, IMU)


#: The mcap writer options of each layout (the library writes everything by default).
LAYOUTS: dict[str, dict[str, Any]] = {
    "full": {},
    "summary_without_channels_and_schemas": {"repeat_channels": False, "repeat_schemas": False},
    "schemas_only_in_chunks": {"repeat_schemas": False},
    "no_summary": {
        "repeat_channels": False, "repeat_schemas": False, "use_statistics": False,
        "use_summary_offsets": False, "index_types": IndexType.NONE,
    },
    "no_chunk_index": {"index_types": IndexType.NONE},
    "unchunked": {"use_chunking": False},
}


def _mcap(
    count: int = 40,
    times: list[int] | None = None,
    compression: CompressionType = CompressionType.NONE,
    chunk_size: int = 4096,
    **options: Any,
) -> tuple[bytes, list[BagMessage]]:
    """An MCAP file of two IMU topics made by the mcap library's writer, and its messages."""
    stream = io.BytesIO()
    writer = Writer(stream, chunk_size=chunk_size, compression=compression, **options)
    writer.start(profile="ros2", library="test")
    text, _ = TYPESTORE.generate_msgdef(IMU, ros_version=2)
    schema = writer.register_schema(name=IMU, encoding="ros2msg", data=str(text).encode())
    channels = {
        t: writer.register_channel(topic=t, message_encoding="cdr", schema_id=schema)
        for t in ("/visnav/imu", "/other/imu")
    }
    stamps = times if times is not None else [WALL + 5_000_000 * i for i in range(count)]
    written = []
    for i, t_ns in enumerate(stamps):
        topic = "/visnav/imu" if i % 3 else "/other/imu"
        data = _imu(i)
        writer.add_message(channels[topic], log_time=t_ns, data=data, publish_time=t_ns,
                           sequence=i)  # fmt: skip
        written.append(BagMessage(topic, IMU, t_ns, data))
    writer.finish()
    return stream.getvalue(), written


def _read(path: Path, topics: list[str] | None = None) -> tuple[dict[str, str], list[BagMessage]]:
    with BagReader(path) as reader:
        return reader.topics, list(reader.messages(topics))


@pytest.mark.parametrize("compression", [CompressionType.NONE, CompressionType.ZSTD,
                                         CompressionType.LZ4])  # fmt: skip
@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_every_mcap_writer_layout_reads_back(
    tmp_path: Path, layout: str, compression: CompressionType
) -> None:
    data, written = _mcap(compression=compression, **LAYOUTS[layout])
    path = tmp_path / "x.mcap"
    path.write_bytes(data)
    with warnings.catch_warnings():
        warnings.simplefilter("error", BagTruncatedWarning)  # a whole file: no warning
        topics, messages = _read(path)
        assert topics == {"/visnav/imu": IMU, "/other/imu": IMU}
        # the schema name comes from inside the chunks where the summary lacks it
        assert messages == written
        assert _read(path, ["/other/imu"])[1] == [m for m in written if m.topic == "/other/imu"]


def test_out_of_order_file_without_channels_in_its_summary(tmp_path: Path) -> None:
    times = [WALL + t for t in (30, 10, 20, 0, 50, 40)] * 10
    data, written = _mcap(times=times, chunk_size=200, **LAYOUTS[
        "summary_without_channels_and_schemas"])  # fmt: skip
    path = tmp_path / "x.mcap"
    path.write_bytes(data)
    got = _read(path)[1]
    assert got == sorted(written, key=lambda m: m.t_ns)  # log-time order, ties in file order


@pytest.mark.parametrize("layout", ["full", "no_summary", "schemas_only_in_chunks", "unchunked"])
@pytest.mark.parametrize("late", [2**63, 2**64 - 1])
def test_times_beyond_ros_time_are_refused(tmp_path: Path, layout: str, late: int) -> None:
    data, _ = _mcap(times=[WALL, WALL + 1, late], **LAYOUTS[layout])
    path = tmp_path / "x.mcap"
    path.write_bytes(data)
    with BagReader(path) as reader, pytest.raises(BagError, match=f"log time {late} ns is beyond"):
        list(reader.messages())
    # 2**63 - 1 is still a time
    data, written = _mcap(times=[WALL, 2**63 - 1], **LAYOUTS[layout])
    path.write_bytes(data)
    assert _read(path)[1] == written


JUNK = [b"", b"\x89MCAP", b"not an mcap file at all" * 10, bytes(range(256)) * 4,
        b"\x89MCAP0\r\n" + b"\xff" * 64]


@pytest.mark.parametrize("junk", JUNK)
def test_garbage_is_a_bag_error_or_an_empty_truncated_read(tmp_path: Path, junk: bytes) -> None:
    path = tmp_path / "x.mcap"
    path.write_bytes(junk)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BagTruncatedWarning)
        try:
            topics, messages = _read(path)
        except BagError as err:
            assert "cannot" in str(err) or "not an MCAP file" in str(err)
        else:  # a prefix of a file: nothing in it yet
            assert (topics, messages) == ({}, [])


def _own_bag(tmp_path: Path) -> tuple[bytes, list[BagMessage]]:
    written = [BagMessage("/visnav/imu", IMU, WALL + 10_000_000 * i, _imu(i)) for i in range(60)]
    with BagWriter(tmp_path / "own") as bag:
        bag.add_topic("/visnav/imu", IMU)
        for m in written:
            bag.write(m.topic, m.t_ns, m.data)
    return (tmp_path / "own" / "own.mcap").read_bytes(), written


@pytest.mark.parametrize("source", ["own", "mcap_uncompressed", "mcap_zstd"])
def test_truncated_at_every_97th_byte_reads_a_growing_prefix(tmp_path: Path, source: str) -> None:
    if source == "own":
        data, written = _own_bag(tmp_path)
    else:
        compression = CompressionType.ZSTD if source == "mcap_zstd" else CompressionType.NONE
        data, written = _mcap(count=60, compression=compression, chunk_size=1024)
    path = tmp_path / "cut.mcap"
    read_before = 0
    for cut in range(0, len(data), 97):
        path.write_bytes(data[:cut])
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            messages = _read(path)[1]
        assert [w.category for w in caught] == [BagTruncatedWarning], cut
        assert messages == written[: len(messages)], cut  # whole messages, as written
        assert len(messages) >= read_before, cut  # never less from a longer prefix
        read_before = len(messages)
    path.write_bytes(data)
    assert _read(path)[1] == written


def _check_any_bytes(data: bytes) -> None:
    """Reading ``data`` as an MCAP file gives messages or a BagError, nothing else."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.mcap"
        path.write_bytes(data)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", BagTruncatedWarning)
            try:
                with BagReader(path) as reader:
                    _ = reader.topics
                    for message in reader.messages():
                        assert isinstance(message.t_ns, int) and 0 <= message.t_ns < 2**63
                        assert isinstance(message.data, bytes)
            except BagError:
                pass


_SEEDS: dict[str, bytes] = {}


def _seed(name: str) -> bytes:
    """Small valid files to mutate: this package's writer, and mcap's (zstd, no summary)."""
    if not _SEEDS:
        with tempfile.TemporaryDirectory() as tmp:
            _SEEDS["own"] = _own_bag(Path(tmp))[0]
        _SEEDS["zstd"] = _mcap(count=12, compression=CompressionType.ZSTD, chunk_size=512)[0]
        _SEEDS["no_summary"] = _mcap(count=12, **LAYOUTS["no_summary"])[0]
        _SEEDS["unchunked"] = _mcap(count=12, **LAYOUTS["unchunked"])[0]
    return _SEEDS[name]


@st.composite
def _mutated(draw: st.DrawFn) -> bytes:
    data = bytearray(_seed(draw(st.sampled_from(["own", "zstd", "no_summary", "unchunked"]))))
    for _ in range(draw(st.integers(1, 6))):
        kind = draw(st.sampled_from(["set", "flip", "cut", "insert", "u64"]))
        at = draw(st.integers(0, max(len(data) - 1, 0)))
        if kind == "set" and data:
            data[at] = draw(st.integers(0, 255))
        elif kind == "flip" and data:
            data[at] ^= 1 << draw(st.integers(0, 7))
        elif kind == "cut":
            del data[at : at + draw(st.integers(1, 64))]
        elif kind == "insert":
            data[at:at] = draw(st.binary(min_size=1, max_size=16))
        elif kind == "u64":  # a length, an offset or a time replaced by a large number
            value = draw(st.sampled_from([2**63, 2**64 - 1, 2**32, 2**31 - 1, 0]))
            data[at : at + 8] = value.to_bytes(8, "little")
    return bytes(data)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_mutated())
def test_mutated_files_never_leak_another_exception(data: bytes) -> None:
    _check_any_bytes(data)


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=400))
def test_random_bytes_never_leak_another_exception(data: bytes) -> None:
    _check_any_bytes(b"\x89MCAP0\r\n" + data)


@pytest.mark.parametrize("version", [8, 9])
def test_offered_qos_read_from_rosbag2_metadata_of_either_version(
    tmp_path: Path, version: int
) -> None:
    """rosbags writes version 8 (policies numbered, YAML text) and 9 (named, a list)."""
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )  # fmt: skip
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Rosbag2Writer

    forever = QosTime(9223372036, 854775807)
    qos = Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
              forever, forever, QosLiveliness.AUTOMATIC, forever, False)  # fmt: skip
    writer = Rosbag2Writer(tmp_path / "bag", version=version, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    conn = writer.add_connection("/imu", IMU, typestore=TYPESTORE, offered_qos_profiles=[qos])
    writer.add_connection("/plain", IMU, typestore=TYPESTORE)
    writer.write(conn, WALL, _imu(0))
    writer.close()
    with BagReader(tmp_path / "bag") as reader:
        offered = reader.offered_qos
    infinite = {"sec": 9223372036, "nsec": 854775807}
    assert offered == {
        "/imu": [{
            "history": "keep_last", "depth": 1, "reliability": "reliable",
            "durability": "transient_local", "deadline": infinite, "lifespan": infinite,
            "liveliness": "automatic", "liveliness_lease_duration": infinite,
            "avoid_ros_namespace_conventions": False,
        }],
        "/plain": [],
    }  # fmt: skip


def test_offered_qos_of_own_bags_and_bad_profiles(tmp_path: Path) -> None:
    good = {
        "history": "keep_all", "depth": 0, "reliability": "best_effort",
        "durability": "volatile", "deadline": {"sec": 1, "nsec": 5},
        "lifespan": {"sec": 0, "nsec": 0}, "liveliness": "manual_by_topic",
        "liveliness_lease_duration": {"sec": 2, "nsec": 0},
        "avoid_ros_namespace_conventions": True,
    }  # fmt: skip
    with BagWriter(tmp_path / "own") as bag:
        bag.add_topic("/a", IMU, [good, good])
        bag.add_topic("/b", IMU)
        bad: list[tuple[Any, str]] = [
            ("text", "list of mappings"),
            ([{**good, "durability": "sticky"}], "durability must be one of"),
            ([{k: v for k, v in good.items() if k != "depth"}], r"lacks \['depth'\]"),
            ([{**good, "depth": -1}], "depth must be a non-negative integer"),
            ([{**good, "deadline": {"sec": 1}}], "deadline must be"),
            ([{**good, "avoid_ros_namespace_conventions": "no"}], "must be a bool"),
            ([3], "must be a mapping"),
        ]
        for i, (profiles, match) in enumerate(bad):
            with pytest.raises(BagError, match=match):
                bag.add_topic(f"/bad{i}", IMU, profiles)
        assert bag.topics == {"/a": IMU, "/b": IMU}  # nothing of a refused topic is kept
    with BagReader(tmp_path / "own") as reader:
        assert reader.offered_qos == {"/a": [good, good], "/b": []}
