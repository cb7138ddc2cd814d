"""Tests of the rosbag2 MCAP bag writer and reader, including truncated files."""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from mcap_ros2.reader import read_ros2_messages
from visnav_msgs_py.bag import MESSAGE_HEAD_SIZE, BagMessage, BagReader, BagWriter
from visnav_msgs_py.cdr import deserialize, serialize
from visnav_msgs_py.errors import BagError, BagTruncatedWarning
from visnav_msgs_py.los import LosSet, los_from_cdr, los_to_cdr
from visnav_msgs_py.types import CLOCK, IMU, POINTCLOUD2, POSE_STAMPED, msg_class

Time = msg_class("builtin_interfaces/msg/Time")
Header = msg_class("std_msgs/msg/Header")


def _pose(i: int) -> Any:
    return msg_class(POSE_STAMPED)(
        header=Header(stamp=Time(sec=i, nanosec=7), frame_id="visnav_target"),
        pose=msg_class("geometry_msgs/msg/Pose")(
            position=msg_class("geometry_msgs/msg/Point")(x=0.5 * i, y=-1.25, z=3.0),
            orientation=msg_class("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=0.6, w=0.8),
        ),
    )


def _imu(i: int) -> Any:
    vec = msg_class("geometry_msgs/msg/Vector3")
    return msg_class(IMU)(
        header=Header(stamp=Time(sec=i, nanosec=0), frame_id="visnav_sensor"),
        orientation=msg_class("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=np.array([-1.0] + [0.0] * 8),
        angular_velocity=vec(x=0.01 * i, y=0.02, z=-0.03),
        angular_velocity_covariance=np.eye(3).ravel() * 1e-6,
        linear_acceleration=vec(x=0.1, y=0.2 * i, z=9.8),
        linear_acceleration_covariance=np.eye(3).ravel() * 1e-4,
    )


def _los(rng: np.random.Generator, i: int, n: int = 8) -> LosSet:
    vectors = rng.normal(size=(n, 3))
    vectors /= np.linalg.norm(vectors, axis=1, keepdims=True)
    return LosSet(
        stamp=i * 10_000_000,
        beacon_ids=np.arange(1, n + 1, dtype=np.uint32),
        vectors=vectors,
        sigma=np.full(n, 2e-3),
        v_y=rng.uniform(-1, 1, n),
        v_z=rng.uniform(-1, 1, n),
        intensity=rng.uniform(0, 1, n),
        t_offset=np.linspace(0.0, 0.007, n),
    )


TOPICS = {
    "/visnav/pose": POSE_STAMPED,
    "/visnav/imu": IMU,
    "/visnav/los": POINTCLOUD2,
    "/clock": CLOCK,
}


def _write_sample(path: Path, count: int = 20) -> list[BagMessage]:
    """Write four topics with interleaved, partly out-of-order times; return what was written."""
    rng = np.random.default_rng(7)
    written: list[BagMessage] = []
    with BagWriter(path) as bag:
        for topic, msgtype in TOPICS.items():
            bag.add_topic(topic, msgtype)
        for i in range(count):
            t_ns = 1_000_000_000 + 10_000_000 * i
            bag.write_msg("/visnav/pose", t_ns + 5, _pose(i))
            bag.write_msg("/visnav/imu", t_ns, _imu(i))
            data = los_to_cdr(_los(rng, i))
            bag.write("/visnav/los", t_ns + 1, data)
            clock = msg_class(CLOCK)(clock=Time(sec=1, nanosec=10_000_000 * i))
            bag.write_msg("/clock", t_ns + 2, clock)
            written += [
                BagMessage(
                    "/visnav/pose", POSE_STAMPED, t_ns + 5, serialize(_pose(i), POSE_STAMPED)
                ),
                BagMessage("/visnav/imu", IMU, t_ns, serialize(_imu(i), IMU)),
                BagMessage("/visnav/los", POINTCLOUD2, t_ns + 1, data),
                BagMessage("/clock", CLOCK, t_ns + 2, serialize(clock, CLOCK)),
            ]
        assert bag.message_counts == dict.fromkeys(TOPICS, count)
    return written


def test_round_trip_several_topics_in_log_time_order(tmp_path: Path) -> None:
    written = _write_sample(tmp_path / "bag")
    with BagReader(tmp_path / "bag") as bag:
        assert bag.topics == TOPICS
        read = list(bag.messages())
    assert read == sorted(written, key=lambda m: m.t_ns)
    assert [m.t_ns for m in read] == sorted(m.t_ns for m in written)
    los = los_from_cdr(next(m.data for m in read if m.topic == "/visnav/los"))
    assert los.vectors.shape == (8, 3)


def test_topic_filter(tmp_path: Path) -> None:
    written = _write_sample(tmp_path / "bag")
    with BagReader(tmp_path / "bag") as bag:
        read = list(bag.messages(topics=["/visnav/imu", "/visnav/los", "/not/there"]))
    assert read == sorted(
        (m for m in written if m.topic in {"/visnav/imu", "/visnav/los"}), key=lambda m: m.t_ns
    )


def test_layout_and_metadata_counts(tmp_path: Path) -> None:
    _write_sample(tmp_path / "bag", count=13)
    assert sorted(p.name for p in (tmp_path / "bag").iterdir()) == ["bag.mcap", "metadata.yaml"]
    info = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())[
        "rosbag2_bagfile_information"
    ]
    assert info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["bag.mcap"]
    assert info["message_count"] == 52
    counts = {
        e["topic_metadata"]["name"]: (e["topic_metadata"]["type"], e["message_count"])
        for e in info["topics_with_message_count"]
    }
    assert counts == {topic: (msgtype, 13) for topic, msgtype in TOPICS.items()}
    entries = info["topics_with_message_count"]
    formats = {e["topic_metadata"]["serialization_format"] for e in entries}
    assert formats == {"cdr"}


def test_independent_mcap_ros2_decoder_reads_identical_values(tmp_path: Path) -> None:
    written = _write_sample(tmp_path / "bag", count=5)
    decoded = list(read_ros2_messages(str(tmp_path / "bag" / "bag.mcap")))
    assert len(decoded) == len(written)
    assert {d.schema.encoding for d in decoded} == {"ros2msg"}
    assert {d.channel.message_encoding for d in decoded} == {"cdr"}
    by_key = {(m.topic, m.t_ns): m for m in written}
    for d in decoded:
        mine = by_key[(d.channel.topic, d.log_time_ns)]
        assert d.schema.name == mine.msgtype
        ours = deserialize(mine.data, mine.msgtype)
        ros = d.ros_msg
        if mine.msgtype == POSE_STAMPED:
            assert ros.header.stamp.sec == ours.header.stamp.sec
            assert ros.header.stamp.nanosec == 7
            assert ros.header.frame_id == "visnav_target"
            assert (ros.pose.position.x, ros.pose.position.y, ros.pose.position.z) == (
                ours.pose.position.x, -1.25, 3.0)
            assert (ros.pose.orientation.z, ros.pose.orientation.w) == (0.6, 0.8)
        elif mine.msgtype == IMU:
            assert ros.linear_acceleration.y == ours.linear_acceleration.y
            assert ros.angular_velocity.x == ours.angular_velocity.x
            assert list(ros.angular_velocity_covariance) == list(ours.angular_velocity_covariance)
            assert ros.orientation_covariance[0] == -1.0
        elif mine.msgtype == POINTCLOUD2:
            assert (ros.width, ros.point_step, ros.row_step) == (8, 68, 544)
            assert [f.name for f in ros.fields] == [f.name for f in ours.fields]
            assert bytes(ros.data) == ours.data.tobytes()
        else:
            assert (ros.clock.sec, ros.clock.nanosec) == (ours.clock.sec, ours.clock.nanosec)


def test_rosbags_reader_reads_the_bag(tmp_path: Path) -> None:
    from rosbags.rosbag2 import Reader

    written = _write_sample(tmp_path / "bag", count=3)
    with Reader(tmp_path / "bag") as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == TOPICS
        rows = [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]
    assert sorted(rows) == sorted((m.topic, m.t_ns, m.data) for m in written)


# -------------------------------------------------------------------------- truncation


def _long_bag(path: Path) -> tuple[list[BagMessage], bytes]:
    """A bag of more than one MCAP chunk (> 1 MiB) of unique los payloads."""
    rng = np.random.default_rng(11)
    written: list[BagMessage] = []
    with BagWriter(path) as bag:
        bag.add_topic("/visnav/los", POINTCLOUD2)
        bag.add_topic("/visnav/pose", POSE_STAMPED)
        for i in range(1700):
            data = los_to_cdr(_los(rng, i))
            bag.write("/visnav/los", 10 * i, data)
            written.append(BagMessage("/visnav/los", POINTCLOUD2, 10 * i, data))
            if i % 10 == 0:
                pose = serialize(_pose(i), POSE_STAMPED)
                bag.write("/visnav/pose", 10 * i + 1, pose)
                written.append(BagMessage("/visnav/pose", POSE_STAMPED, 10 * i + 1, pose))
    return written, (path / f"{path.name}.mcap").read_bytes()


def test_truncated_mcap_is_read_up_to_the_cut(tmp_path: Path) -> None:
    written, full = _long_bag(tmp_path / "bag")
    assert len(full) > 2**20 + 100_000  # at least two chunks
    # Where each payload ends in the file: found by content, independent of the reader.
    ends = []
    for m in written:
        at = full.find(m.data)
        assert at > 0 and full.find(m.data, at + 1) == -1
        ends.append(at + len(m.data))
    ends_array = np.array(ends)
    last_end = int(ends_array.max())
    cuts = [9, 60, 700, 5_000, int(ends_array[100]), int(ends_array[100]) - 1,
            2**20 - 3, 2**20 + 20_000, last_end - 1, last_end, last_end + 500, len(full) - 1]
    for cut in cuts:
        bag = tmp_path / f"cut{cut}"
        bag.mkdir()
        (bag / "bag.mcap").write_bytes(full[:cut])
        with (
            pytest.warns(BagTruncatedWarning, match=rf"truncated .*byte {cut}\b.*read \d+ whole")
            as record,
            BagReader(bag) as reader,
        ):
            read = list(reader.messages())
            if cut > 500:  # the header and the chunk's schema and channel records
                assert set(reader.topics) <= {"/visnav/los", "/visnav/pose"}
        assert len(record) == 1, cut
        expected = [m for m, end in zip(written, ends, strict=True) if end <= cut]
        assert read == sorted(expected, key=lambda m: m.t_ns), cut
        assert f"read {len(expected)} whole message(s)" in str(record[0].message)


def test_truncated_bag_topics_come_from_the_mcap(tmp_path: Path) -> None:
    written = _write_sample(tmp_path / "bag", count=4)
    full = (tmp_path / "bag" / "bag.mcap").read_bytes()
    (tmp_path / "cut").mkdir()
    (tmp_path / "cut" / "bag.mcap").write_bytes(full[: len(full) // 2])
    with BagReader(tmp_path / "cut") as bag:
        assert bag.topics == TOPICS  # channels are declared at the start of the chunk
        with pytest.warns(BagTruncatedWarning, match="inside a record"):
            read = list(bag.messages())
    assert 0 < len(read) < len(written)


def test_missing_or_garbled_metadata_falls_back_to_the_mcap(tmp_path: Path) -> None:
    written = _write_sample(tmp_path / "bag", count=6)
    expected = sorted(written, key=lambda m: m.t_ns)
    meta = tmp_path / "bag" / "metadata.yaml"
    for text in (None, "rosbag2_bagfile_information: [unclosed", "just: a mapping\n", "\x00\xff"):
        if text is None:
            meta.unlink()
        else:
            meta.write_text(text)
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # a whole file reads without a warning
            with BagReader(tmp_path / "bag") as bag:
                assert bag.topics == TOPICS
                assert list(bag.messages()) == expected


def test_reader_accepts_a_single_mcap_file(tmp_path: Path) -> None:
    written = _write_sample(tmp_path / "bag", count=2)
    with BagReader(tmp_path / "bag" / "bag.mcap") as bag:
        assert len(list(bag.messages())) == len(written)


# ------------------------------------------------------------------------- errors, state


def test_writer_state_and_errors(tmp_path: Path) -> None:
    writer = BagWriter(tmp_path / "bag")
    assert not writer.is_open
    with pytest.raises(BagError, match="is not open"):
        writer.add_topic("/a", IMU)
    with writer:
        assert writer.is_open
        writer.add_topic("/a", IMU)
        assert writer.topics == {"/a": IMU}
        with pytest.raises(
            BagError, match="topic '/a' was added already as 'sensor_msgs/msg/Imu'"
        ):
            writer.add_topic("/a", IMU)
        with pytest.raises(BagError, match="unknown message type 'my_pkg/msg/Nope'"):
            writer.add_topic("/b", "my_pkg/msg/Nope")
        with pytest.raises(BagError, match="topic name must not be empty"):
            writer.add_topic("", IMU)
        with pytest.raises(BagError, match="topic '/c' was not added"):
            writer.write("/c", 0, b"")
        with pytest.raises(BagError, match="topic '/c' was not added"):
            writer.write_msg("/c", 0, _imu(0))
        with pytest.raises(BagError, match=r"t_ns must be a non-negative integer .* got -1"):
            writer.write("/a", -1, serialize(_imu(0), IMU))
        with pytest.raises(BagError, match=r"got 1\.5"):
            writer.write("/a", 1.5, serialize(_imu(0), IMU))  # type: ignore[arg-type]
        with pytest.raises(
            BagError, match="'geometry_msgs__msg__PoseStamped' does not serialize"
        ):
            writer.write_msg("/a", 0, _pose(0))
        writer.write_msg("/a", 3, _imu(0))
    assert not writer.is_open
    with pytest.raises(BagError, match="is not open"):
        writer.write("/a", 4, serialize(_imu(0), IMU))
    with pytest.raises(BagError, match="was opened already"):
        writer.open()
    writer.close()  # closing twice is harmless
    with BagReader(tmp_path / "bag") as bag:
        assert [m.t_ns for m in bag.messages()] == [3]


def test_writer_refuses_an_existing_output(tmp_path: Path) -> None:
    (tmp_path / "exists").mkdir()
    with pytest.raises(BagError, match=r"'.*exists' exists already, not overwriting"):
        BagWriter(tmp_path / "exists")


def test_writer_closes_on_exception_and_keeps_what_was_written(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError, match="boom"), BagWriter(tmp_path / "bag") as bag:
        bag.add_topic("/a", IMU)
        bag.write_msg("/a", 1, _imu(1))
        raise RuntimeError("boom")
    assert (tmp_path / "bag" / "metadata.yaml").is_file()
    with BagReader(tmp_path / "bag") as reader:
        assert [m.t_ns for m in reader.messages()] == [1]


def test_reader_closes_while_a_message_is_still_held(tmp_path: Path) -> None:
    _write_sample(tmp_path / "bag", count=3)
    with pytest.raises(KeyboardInterrupt), BagReader(tmp_path / "bag") as bag:
        reading = bag.messages()  # a loop interrupted half way holds its generator
        held = next(reading)
        before = bytes(held.data)
        raise KeyboardInterrupt  # a Ctrl-C in the reading loop stays what it is
    assert not bag.is_open
    assert bytes(held.data) == before  # the held bytes stay valid


def test_reader_bad_paths(tmp_path: Path) -> None:
    with pytest.raises(BagError, match=r"bag '.*nowhere' does not exist"):
        BagReader(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match=r"'.*empty' holds no \.mcap file"):
        BagReader(tmp_path / "empty")
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(BagError, match=r"neither a directory nor a \.mcap file"):
        BagReader(tmp_path / "notes.txt")
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "junk.mcap").write_bytes(b"PK\x03\x04 this is a zip file, not MCAP")
    with BagReader(tmp_path / "junk") as bag, pytest.raises(BagError, match="not an MCAP file"):
        list(bag.messages())
    _write_sample(tmp_path / "bag", count=1)
    shutil.move(tmp_path / "bag" / "bag.mcap", tmp_path / "bag.mcap")
    with pytest.raises(BagError, match=r"storage files \['.*bag.mcap'\] are missing"):
        BagReader(tmp_path / "bag")


def test_reader_state(tmp_path: Path) -> None:
    _write_sample(tmp_path / "bag", count=1)
    reader = BagReader(tmp_path / "bag")
    assert not reader.is_open
    with pytest.raises(BagError, match="is not open"):
        list(reader.messages())
    with reader:
        assert reader.is_open
        with pytest.raises(BagError, match="is open already"):
            reader.open()
    assert not reader.is_open


# ------------------------------------------------------------------- writer's own layout


def _chunked_bag(path: Path) -> list[BagMessage]:
    """Three chunks and more: los at 100 Hz with imu, in time order, written in one go."""
    rng = np.random.default_rng(5)
    written: list[BagMessage] = []
    with BagWriter(path) as bag:
        bag.add_topic("/visnav/los", POINTCLOUD2)
        bag.add_topic("/visnav/imu", IMU)
        bag.add_topic("/clock", CLOCK)  # added, never written: a channel without messages
        for i in range(2500):
            t_ns = 10_000_000 * i
            imu = serialize(_imu(i), IMU)
            los = los_to_cdr(_los(rng, i))
            bag.write("/visnav/imu", t_ns, imu)
            bag.write("/visnav/los", t_ns, los)
            written += [
                BagMessage("/visnav/imu", IMU, t_ns, imu),
                BagMessage("/visnav/los", POINTCLOUD2, t_ns, los),
            ]
    return written


def test_writer_layout_is_read_alike_by_every_reader(tmp_path: Path) -> None:
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader

    written = _chunked_bag(tmp_path / "bag")
    mcap_file = tmp_path / "bag" / "bag.mcap"
    with mcap_file.open("rb") as stream:
        reader = make_reader(stream, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert len(summary.chunk_indexes) >= 3  # chunks of about 1 MiB
        assert summary.statistics.message_count == len(written)
        assert summary.statistics.channel_message_counts == {1: 2500, 2: 2500, 3: 0}
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        # no profile given: an empty list, as rosbag2 version 9 writes it
        qos = {c.metadata["offered_qos_profiles"] for c in summary.channels.values()}
        assert qos == {"[]"}
        assert reader.get_header().profile == "ros2"
        rows = [(c.topic, m.log_time, m.data) for _s, c, m in reader.iter_messages()]
    expected = [(m.topic, m.t_ns, m.data) for m in written]
    assert rows == expected
    # mcap's CRC-checking stream reader: chunk, data section and summary CRCs all hold.
    from mcap.stream_reader import StreamReader

    with mcap_file.open("rb") as stream:
        records = list(StreamReader(stream, validate_crcs=True).records)
    assert type(records[-1]).__name__ == "Footer" and records[-1].summary_crc != 0
    with Reader(tmp_path / "bag") as bag:
        assert {c.topic: c.msgtype for c in bag.connections} == {
            "/visnav/los": POINTCLOUD2, "/visnav/imu": IMU, "/clock": CLOCK}
        assert [(c.topic, t, bytes(d)) for c, t, d in bag.messages()] == expected
    decoded = list(read_ros2_messages(str(mcap_file), topics=["/visnav/imu"]))
    imu_only = [m for m in written if m.topic == "/visnav/imu"]
    assert [d.log_time_ns for d in decoded] == [m.t_ns for m in imu_only]
    assert decoded[7].ros_msg.linear_acceleration.y == pytest.approx(0.2 * 7)
    with BagReader(tmp_path / "bag") as bag:
        assert list(bag.messages()) == written
        assert list(bag.messages(["/visnav/imu"])) == imu_only
    info = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())[
        "rosbag2_bagfile_information"
    ]
    assert info["message_count"] == 5000
    assert info["duration"]["nanoseconds"] == 2499 * 10_000_000
    assert {e["topic_metadata"]["name"]: e["message_count"]
            for e in info["topics_with_message_count"]} == {
        "/visnav/los": 2500, "/visnav/imu": 2500, "/clock": 0}
    assert {e["topic_metadata"]["type_description_hash"][:7]
            for e in info["topics_with_message_count"]} == {"RIHS01_"}


def test_writer_matches_the_rosbags_layout_record_for_record(tmp_path: Path) -> None:
    """Same records as rosbags' MCAP writer: only the library name and the CRCs differ."""
    from mcap.stream_reader import StreamReader
    from rosbags.rosbag2 import StoragePlugin, Writer
    from visnav_msgs_py.types import TYPESTORE

    written = _write_sample(tmp_path / "bag", count=300)
    ref = Writer(tmp_path / "ref", version=9, storage_plugin=StoragePlugin.MCAP)
    ref.open()
    connections = {t: ref.add_connection(t, ty, typestore=TYPESTORE) for t, ty in TOPICS.items()}
    for m in written:
        ref.write(connections[m.topic], m.t_ns, m.data)
    ref.close()

    def records(path: Path, name: str) -> list[dict[str, Any]]:
        out = []
        with path.open("rb") as stream:
            for record in StreamReader(stream).records:
                fields = dict(vars(record))
                for crc_or_name in ("library", "uncompressed_crc", "data_section_crc",
                                    "summary_crc"):
                    fields.pop(crc_or_name, None)
                if "metadata" in fields and "serialized_metadata" in fields["metadata"]:
                    fields["metadata"] = fields["metadata"]["serialized_metadata"].replace(
                        f"{name}.mcap", "NAME")
                out.append({"type": type(record).__name__, **fields})
        return out

    assert records(tmp_path / "bag" / "bag.mcap", "bag") == records(
        tmp_path / "ref" / "ref.mcap", "ref"
    )
    assert (tmp_path / "bag" / "metadata.yaml").read_text().replace("bag.mcap", "X") == (
        tmp_path / "ref" / "metadata.yaml"
    ).read_text().replace("ref.mcap", "X")


def test_chunk_reader_sorts_a_chunk_and_falls_back_for_overlapping_chunks(
    tmp_path: Path,
) -> None:
    # Out of order inside a chunk: read through the chunk reader, sorted, ties in file order.
    with BagWriter(tmp_path / "a") as bag:
        bag.add_topic("/x", CLOCK)
        for t_ns, sec in ((5, 1), (3, 2), (5, 3), (4, 4)):
            bag.write_msg("/x", t_ns, msg_class(CLOCK)(clock=Time(sec=sec, nanosec=0)))
    with BagReader(tmp_path / "a") as bag:
        read = [(m.t_ns, deserialize(m.data, CLOCK).clock.sec) for m in bag.messages()]
    assert read == [(3, 2), (4, 4), (5, 1), (5, 3)]
    # Chunks overlapping in time (a big message at a late time, then earlier ones): the
    # general reader's merge gives the same order.
    big = b"\x00\x01\x00\x00" + bytes(2**20)
    with BagWriter(tmp_path / "b") as bag:
        bag.add_topic("/x", "std_msgs/msg/ByteMultiArray")
        bag.write("/x", 100, big)
        bag.write("/x", 50, big[:64])
        bag.write("/x", 10, big[:32])
    with BagReader(tmp_path / "b") as bag:
        assert [(m.t_ns, len(m.data)) for m in bag.messages()] == [
            (10, 32), (50, 64), (100, len(big))]


def test_writer_rejects_bad_data_and_times(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "bag") as bag:
        bag.add_topic("/a", IMU)
        with pytest.raises(BagError, match="not bytes-like"):
            bag.write("/a", 1, "text")  # type: ignore[arg-type]
        with pytest.raises(BagError, match="got True"):
            bag.write("/a", True, b"")
        for t in (2**63, 2**64):  # beyond ROS time (int64 ns, as rosbag2 keeps it)
            with pytest.raises(BagError, match=rf"log time {t} ns is beyond ROS time"):
                bag.write("/a", t, b"")
        with pytest.raises(BagError, match=r"got -1"):
            bag.write("/a", -1, b"")
        bag.write("/a", 2, bytearray(serialize(_imu(2), IMU)))
        bag.write("/a", 3, memoryview(serialize(_imu(3), IMU)))
        assert bag.message_counts == {"/a": 2}
    with BagReader(tmp_path / "bag") as reader:
        assert [deserialize(m.data, IMU).header.stamp.sec for m in reader.messages()] == [2, 3]


def _framed(datas: list[bytes]) -> tuple[bytearray, np.ndarray]:
    """``datas`` laid out as :meth:`BagWriter.write_block` takes them (room for each head
    filled with junk, which the writer must overwrite)."""
    gap = b"\xa5" * MESSAGE_HEAD_SIZE
    buffer = bytearray(gap.join([b"", *datas]))
    ends = np.cumsum([len(d) + MESSAGE_HEAD_SIZE for d in datas], dtype=np.int64)
    return buffer, ends


@pytest.mark.parametrize("block", [1, 7, 300, 5000])
def test_write_block_writes_the_file_write_does(tmp_path: Path, block: int) -> None:
    """Blocks of any size, crossing chunk boundaries (a chunk closes inside a block, or a
    block starts a fresh chunk), give the same file byte for byte as write() per message."""
    messages = _chunked_bag(tmp_path / "ref" / "bag")  # the same name: it is in the file
    topics = ["/visnav/los", "/visnav/imu"]
    with BagWriter(tmp_path / "blocks" / "bag") as bag:
        bag.add_topic("/visnav/los", POINTCLOUD2)
        bag.add_topic("/visnav/imu", IMU)
        bag.add_topic("/clock", CLOCK)
        for i in range(0, len(messages), block):
            part = messages[i : i + block]
            buffer, ends = _framed([m.data for m in part])
            which = np.array([topics.index(m.topic) for m in part])
            bag.write_block(topics, which, np.array([m.t_ns for m in part]), buffer, ends)
    ref = (tmp_path / "ref" / "bag" / "bag.mcap").read_bytes()
    assert (tmp_path / "blocks" / "bag" / "bag.mcap").read_bytes() == ref
    assert (tmp_path / "blocks" / "bag" / "metadata.yaml").read_text() == (
        (tmp_path / "ref" / "bag" / "metadata.yaml").read_text()
    )


def test_write_block_mixes_with_write_and_takes_large_times(tmp_path: Path) -> None:
    datas = [serialize(_imu(i), IMU) for i in range(6)]
    times = [0, 5, 2**63 - 1, 7, 7, 2**62]
    for name in ("ref", "mixed"):
        with BagWriter(tmp_path / name / "bag") as bag:
            bag.add_topic("/a", IMU)
            bag.add_topic("/b", IMU)
            if name == "ref":
                for i, (t, d) in enumerate(zip(times, datas, strict=True)):
                    bag.write("/b" if i % 3 == 1 else "/a", t, d)
                continue
            bag.write("/a", times[0], datas[0])
            buffer, ends = _framed(datas[1:5])
            bag.write_block(["/b", "/a"], np.array([0, 1, 1, 0]),
                            np.array(times[1:5], dtype=np.uint64), buffer, ends)
            bag.write("/a", times[5], datas[5])
            assert bag.message_counts == {"/a": 4, "/b": 2}
    assert (tmp_path / "mixed" / "bag" / "bag.mcap").read_bytes() == (
        (tmp_path / "ref" / "bag" / "bag.mcap").read_bytes()
    )


def test_write_block_refuses_bad_blocks_and_writes_nothing(tmp_path: Path) -> None:
    data = serialize(_imu(1), IMU)
    with BagWriter(tmp_path / "bag") as bag:
        bag.add_topic("/a", IMU)
        buffer, ends = _framed([data, data])
        cases: list[tuple[Any, str]] = [
            ((["/x"], [0, 0], [1, 2], buffer, ends), "was not added"),
            ((["/a", "/a"], [0, 1], [1, 2], buffer, ends), "distinct topics"),
            ((["/a"], [0, 1], [1, 2], buffer, ends), "within 0..0"),
            ((["/a"], [0], [1, 2], buffer, ends), "shapes"),
            ((["/a"], [0, 0], [1, -2], buffer, ends), "non-negative"),
            ((["/a"], [0, 0], [1.0, 2.0], buffer, ends), "integer arrays"),
            ((["/a"], [0, 0], np.array([1, 2**63], dtype=np.uint64), buffer, ends),
             "log time 9223372036854775808 ns is beyond ROS time"),
            ((["/a"], [0, 0], [1, 2], bytes(buffer), ends), "bytearray"),
            ((["/a"], [0, 0], [1, 2], buffer, ends - 1), "end at the buffer"),
            ((["/a"], [0, 0], [1, 2], buffer, np.array([10, ends[1]])), "at least 31"),
            ((["/a"], [], [], bytearray(b"x"), np.zeros(0, dtype=np.int64)), "no messages"),
        ]
        for args, match in cases:
            with pytest.raises(BagError, match=match):
                bag.write_block(*args)
        assert bag.message_counts == {"/a": 0}
        bag.write_block(["/a"], np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64),
                        bytearray(), np.zeros(0, dtype=np.int64))
        bag.write_block(["/a"], [0, 0], [1, 2], buffer, ends)
    with BagReader(tmp_path / "bag") as reader:
        assert [m.t_ns for m in reader.messages()] == [1, 2]
    closed = BagWriter(tmp_path / "other")
    with pytest.raises(BagError, match="not open"):
        closed.write_block(["/a"], [0], [1], *_framed([data]))
