"""Tests of the serial frame encoder and the incremental parser (docs/serial_protocol.md)."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from visnav_msgs_py.errors import ProtocolError
from visnav_msgs_py.serial_protocol import (
    FRAME_OVERHEAD,
    MAX_PAYLOAD,
    PAYLOAD_SIZE,
    BeaconCommand,
    BeaconOp,
    Frame,
    FrameParser,
    FrameType,
    Measurement,
    MeasurementFlags,
    MeasurementNormalized,
    ParserStats,
    Payload,
    Solution,
    Status,
    crc16_ccitt_false,
    encode,
    encode_payload,
    encode_raw,
    frame_size,
    unwrap_timestamp,
)


def _crc_bitwise(data: bytes) -> int:
    """Independent bit-by-bit CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF)."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


# --------------------------------------------------------------------------- CRC


@pytest.mark.parametrize(
    ("data", "expected"),
    [
        (b"", 0xFFFF),
        (b"\x00", 0xE1F0),
        (b"123456789", 0x29B1),  # the catalogue check value of CRC-16/CCITT-FALSE
        (bytes(range(256)), 0x3FBD),
    ],
)
def test_crc_vectors(data: bytes, expected: int) -> None:
    assert crc16_ccitt_false(data) == expected
    assert _crc_bitwise(data) == expected


@given(st.binary(max_size=300))
def test_crc_matches_bitwise(data: bytes) -> None:
    assert crc16_ccitt_false(data) == _crc_bitwise(data)


# --------------------------------------------------------------------------- encoder


def test_measurement_bytes() -> None:
    frame = encode(
        Measurement(
            t_us=0x01020304,
            beacon_id=5,
            cycle=7,
            slot=4,
            flags=int(MeasurementFlags.END_OF_CYCLE),
            v_left=1.0,
            v_right=0.5,
            v_up=0.25,
            v_down=2.0,
            energy=0.75,
        ),
        seq=0x0102,
    )
    expected = bytes.fromhex(
        "a5 5a"  # sync
        "01"  # version 1
        "01"  # type MEASUREMENT
        "20 00"  # payload length 32
        "02 01"  # seq 0x0102
        "04 03 02 01"  # t_us 0x01020304
        "05 00"  # beacon_id 5
        "07 00 00 00"  # cycle 7
        "04"  # slot 4
        "04"  # flags END_OF_CYCLE
        "00 00 80 3f"  # V_left 1.0
        "00 00 00 3f"  # V_right 0.5
        "00 00 80 3e"  # V_up 0.25
        "00 00 00 40"  # V_down 2.0
        "00 00 40 3f"  # energy 0.75
        "09 e7"  # CRC 0xE709 over version..payload
    )
    assert frame == expected
    assert _crc_bitwise(frame[2:-2]) == 0xE709
    assert len(frame) == frame_size(FrameType.MEASUREMENT) == 42


def test_other_frame_bytes() -> None:
    assert encode(BeaconCommand(3, BeaconOp.STEP_DOWN, 0.01), 0x10) == bytes.fromhex(
        "a5 5a 01"
        "10"  # type BEACON_COMMAND
        "08 00"  # length 8
        "10 00"  # seq 16
        "03 00"  # beacon 3
        "02"  # op STEP_DOWN
        "00"  # reserved
        "0a d7 23 3c"  # 0.01 as float32
        "71 24"  # CRC
    )
    assert encode(Solution(1.0, -2.0, 0.5, 0.0, 0.25, -0.5), 0) == bytes.fromhex(
        "a5 5a 01"
        "03"  # type SOLUTION
        "18 00"  # length 24
        "00 00"  # seq 0
        "00 00 80 3f"  # X 1.0 m
        "00 00 00 c0"  # Y -2.0 m
        "00 00 00 3f"  # Z 0.5 m
        "00 00 00 00"  # s1 0
        "00 00 80 3e"  # s2 0.25
        "00 00 00 bf"  # s3 -0.5
        "17 b3"  # CRC
    )
    assert encode(Status(1_000_000, 100, 8, 0, 0.0, 0), 9) == bytes.fromhex(
        "a5 5a 01 20 10 00 09 00"  # header: STATUS, length 16, seq 9
        "40 42 0f 00"  # t_us 1e6
        "64 00"  # 100 Hz
        "08"  # 8 beacons on
        "00"  # flags
        "00 00 00 00"  # ambient 0.0
        "00 00 00 00"  # cmd_errors 0
        "30 11"  # CRC
    )
    assert encode(MeasurementNormalized(1000, 2, 3, 1, 1, 0.5, -0.25, 1.0), 65535) == bytes.fromhex(
        "a5 5a 01 02 18 00 ff ff"  # header: MEASUREMENT_NORMALIZED, length 24, seq 65535
        "e8 03 00 00"  # t_us 1000
        "02 00"  # beacon 2
        "03 00 00 00"  # cycle 3
        "01"  # slot 1
        "01"  # flags SATURATED
        "00 00 00 3f"  # V_y 0.5
        "00 00 80 be"  # V_z -0.25
        "00 00 80 3f"  # energy 1.0
        "9d db"  # CRC
    )


def test_payload_sizes() -> None:
    assert PAYLOAD_SIZE == {
        FrameType.MEASUREMENT: 32,
        FrameType.MEASUREMENT_NORMALIZED: 24,
        FrameType.SOLUTION: 24,
        FrameType.BEACON_COMMAND: 8,
        FrameType.STATUS: 16,
    }
    assert FRAME_OVERHEAD == 10


def test_encoder_errors() -> None:
    with pytest.raises(ProtocolError, match="70000"):
        encode(BeaconCommand(70000, BeaconOp.ON, 0.0), 0)
    with pytest.raises(ProtocolError, match="65536"):
        encode(BeaconCommand(1, BeaconOp.ON, 0.0), 65536)
    with pytest.raises(ProtocolError, match="not a serial protocol payload"):
        encode_payload((1, 2, 3))  # type: ignore[arg-type]
    with pytest.raises(ProtocolError, match="1e\\+40"):
        encode(Solution(1e40, 0.0, 0.0, 0.0, 0.0, 0.0), 0)
    with pytest.raises(ProtocolError, match="payload length"):
        encode_raw(0x01, 0, bytes(MAX_PAYLOAD + 1))
    with pytest.raises(ProtocolError, match="frame type"):
        encode_raw(256, 0, b"")
    with pytest.raises(ProtocolError, match="version"):
        encode_raw(1, 0, b"", version=-1)


# --------------------------------------------------------------------------- strategies

_u8 = st.integers(0, 0xFF)
_u16 = st.integers(0, 0xFFFF)
_u32 = st.integers(0, 0xFFFFFFFF)
_f32 = st.floats(width=32, allow_nan=False)

payloads = st.one_of(
    st.builds(Measurement, _u32, _u16, _u32, _u8, _u8, _f32, _f32, _f32, _f32, _f32),
    st.builds(MeasurementNormalized, _u32, _u16, _u32, _u8, _u8, _f32, _f32, _f32),
    st.builds(Solution, _f32, _f32, _f32, _f32, _f32, _f32),
    st.builds(BeaconCommand, _u16, st.sampled_from(list(BeaconOp)).map(int), _f32),
    st.builds(Status, _u32, _u16, _u8, _u8, _f32, _u32),
)
# Garbage that contains no sync byte, so nothing in it can look like a frame.
clean_garbage = st.binary(max_size=40).map(lambda b: b.replace(b"\xa5", b"\x00"))


def _feed_chunked(parser: FrameParser, data: bytes, cuts: list[int]) -> list[Frame]:
    out: list[Frame] = []
    prev = 0
    for cut in [*sorted({c % (len(data) + 1) for c in cuts}), len(data)]:
        out += parser.feed(data[prev:cut])
        prev = cut
    return out


def _check_invariant(s: ParserStats) -> None:
    assert s.bytes_in == s.bytes_delivered + s.bytes_discarded + s.bytes_buffered


# --------------------------------------------------------------------------- parser


@given(st.lists(payloads, max_size=30), st.lists(st.integers(0, 10_000), max_size=20))
def test_round_trip_any_chunking(records: list[Payload], cuts: list[int]) -> None:
    frames = [encode(r, i) for i, r in enumerate(records)]
    parser = FrameParser()
    got = _feed_chunked(parser, b"".join(frames), cuts)
    assert [f.seq for f in got] == list(range(len(records)))
    assert [f.payload for f in got] == records
    s = parser.stats
    assert s.frames == len(records)
    assert s.bytes_discarded == 0 and s.bytes_buffered == 0
    assert s.crc_errors == s.bad_lengths == s.sequence_gaps == 0
    _check_invariant(s)


@given(st.binary(max_size=2000), st.lists(st.integers(0, 3000), max_size=10))
def test_random_bytes_never_raise(data: bytes, cuts: list[int]) -> None:
    parser = FrameParser()
    _feed_chunked(parser, data, cuts)
    s = parser.stats
    _check_invariant(s)
    assert s.bytes_buffered <= FRAME_OVERHEAD + MAX_PAYLOAD


@given(st.binary(min_size=1, max_size=600))
def test_sync_heavy_bytes_never_raise(data: bytes) -> None:
    # Streams dense in sync words stress the candidate/reject path.
    parser = FrameParser()
    parser.feed(data.replace(b"\x00", b"\xa5\x5a"))
    _check_invariant(parser.stats)


@given(
    st.lists(st.tuples(payloads, st.binary(max_size=60)), min_size=1, max_size=25),
    st.lists(st.integers(0, 5000), max_size=10),
)
def test_intact_frames_recovered_through_any_garbage(
    items: list[tuple[Payload, bytes]], cuts: list[int]
) -> None:
    # Arbitrary garbage (sync bytes included) between frames: every intact frame survives.
    stream = b"".join(g + encode(r, i) for i, (r, g) in enumerate(items))
    parser = FrameParser()
    got = _feed_chunked(parser, stream, cuts)
    assert [(f.seq, f.payload) for f in got] == [(i, r) for i, (r, _) in enumerate(items)]
    s = parser.stats
    assert s.sequence_gaps == 0
    _check_invariant(s)


_DAMAGE = st.sampled_from(["ok", "crc", "truncate", "drop", "unknown", "length", "version"])
# Small field values whose encodings hold no 0xA5 byte; with sync-free garbage this makes
# every rejection count predictable (a damaged frame's bytes hold no second sync word).
_small_f = st.sampled_from([0.0, 0.25, -0.5, 1.0, 2.0, 0.75])
_small_i = st.integers(0, 100)
tame_payloads = st.one_of(
    st.builds(
        Measurement,
        _small_i,
        _small_i,
        _small_i,
        _small_i,
        st.integers(0, 7),
        _small_f,
        _small_f,
        _small_f,
        _small_f,
        _small_f,
    ),
    st.builds(Solution, _small_f, _small_f, _small_f, _small_f, _small_f, _small_f),
    st.builds(BeaconCommand, _small_i, st.integers(0, 4), _small_f),
)


@given(
    st.lists(
        st.tuples(tame_payloads, _DAMAGE, clean_garbage, st.integers(0, 1000)),
        min_size=1,
        max_size=25,
    ),
    st.lists(st.integers(0, 5000), max_size=10),
)
@settings(max_examples=200)
def test_damage_counted_exactly(
    items: list[tuple[Payload, str, bytes, int]], cuts: list[int]
) -> None:
    # An intact first frame: a loss is only visible after a known sequence number.
    first = Solution(1.0, 1.0, 1.0, 0.0, 0.0, 0.0)
    stream = bytearray(encode(first, 0))
    expected: list[tuple[int, object]] = [(0, first)]
    rejected = unknown = length = version = 0
    missing: list[bool] = [False]  # per sequence number: lost on the line
    for seq, (record, damage, garbage, where) in enumerate(items, start=1):
        frame = bytearray(encode(record, seq))
        ftype = frame[3]
        stream += garbage
        if damage == "ok":
            expected.append((seq, record))
        elif damage == "crc":  # one payload byte changed (never into a sync byte)
            k = 8 + where % (len(frame) - 10)
            frame[k] = (frame[k] + 1 + where % 200) % 256
            if frame[k] == 0xA5:
                frame[k] = 0xA6
            rejected += 1
        elif damage == "truncate":  # cut after the sync word, before the end
            frame = frame[: 2 + where % (len(frame) - 2)]
            rejected += 1
        elif damage == "drop":
            frame = bytearray()
        elif damage == "unknown":
            frame = bytearray(encode_raw(0x7F, seq, bytes(where % 50)))
            unknown += 1
        elif damage == "length":
            frame = bytearray(encode_raw(ftype, seq, encode_payload(record) + b"\x00"))
            length += 1
        elif damage == "version":
            frame = bytearray(encode_raw(ftype, seq, encode_payload(record), version=2))
            version += 1
        missing.append(damage in ("crc", "truncate", "drop"))
        assume(b"\xa5" not in frame[1:])
        stream += frame
    # Padding resolves a pending candidate; a last intact frame closes every gap.
    last = len(items) + 1
    stream += bytes(300) + encode(Solution(0.0, 0.0, 0.0, 0.0, 0.0, 0.0), last)
    expected.append((last, Solution(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)))
    missing.append(False)

    parser = FrameParser()
    got = _feed_chunked(parser, bytes(stream), cuts)
    assert [(f.seq, f.payload) for f in got] == expected
    s = parser.stats
    # Every damaged candidate is rejected exactly once: by its CRC, or (a truncated header
    # completed by the bytes behind it) by an impossible length.
    assert s.crc_errors + s.bad_lengths == rejected + length
    assert s.unknown_types == unknown
    assert s.bad_versions == version
    runs = sum(1 for k, m in enumerate(missing) if m and (k == 0 or not missing[k - 1]))
    assert s.sequence_gaps == runs
    assert s.frames_missed == sum(missing)
    assert s.bytes_buffered == 0
    _check_invariant(s)


def test_crc_error_then_resync_exact_counts() -> None:
    good = [encode(Solution(float(i), 0.0, 0.0, 0.0, 0.0, 0.0), i) for i in range(5)]
    bad = bytearray(good[2])
    bad[10] ^= 0xFF
    parser = FrameParser()
    got = parser.feed(b"junk" + good[0] + good[1] + bytes(bad) + good[3] + b"\x00\x01" + good[4])
    assert [f.seq for f in got] == [0, 1, 3, 4]
    s = parser.stats
    assert (s.crc_errors, s.bad_lengths, s.unknown_types, s.sequence_gaps, s.frames_missed) == (
        1,
        0,
        0,
        1,
        1,
    )
    assert s.bytes_discarded == 4 + len(bad) + 2
    _check_invariant(s)


def test_oversize_length_rejected_without_waiting() -> None:
    parser = FrameParser()
    header = b"\xa5\x5a\x01\x01" + struct.pack("<HH", MAX_PAYLOAD + 1, 0)
    good = encode(Status(1, 100, 8, 0, 0.0, 0), 1)
    got = parser.feed(header + good)
    assert [f.seq for f in got] == [1]
    assert parser.stats.bad_lengths == 1
    assert parser.stats.crc_errors == 0


def test_corrupted_length_does_not_swallow_next_frames() -> None:
    frames = [encode(Solution(float(i), 0.0, 0.0, 0.0, 0.0, 0.0), i) for i in range(10)]
    bad = bytearray(frames[0])
    bad[4] = 200  # claims a 200-byte payload: the candidate covers the next six frames
    parser = FrameParser()
    assert parser.feed(bytes(bad) + b"".join(frames[1:6])) == []  # still waiting for 210 B
    got = parser.feed(b"".join(frames[6:]))
    assert [f.seq for f in got] == list(range(1, 10))
    assert parser.stats.crc_errors == 1


def test_sequence_wrap_is_not_a_gap() -> None:
    parser = FrameParser()
    got = parser.feed(
        b"".join(encode(BeaconCommand(1, BeaconOp.ON, 0.0), s % 65536) for s in range(65534, 65539))
    )
    assert [f.seq for f in got] == [65534, 65535, 0, 1, 2]
    assert parser.stats.sequence_gaps == 0
    parser.feed(encode(BeaconCommand(1, BeaconOp.ON, 0.0), 10))
    assert (parser.stats.sequence_gaps, parser.stats.frames_missed) == (1, 7)
    parser.reset_sequence()
    parser.feed(encode(BeaconCommand(1, BeaconOp.ON, 0.0), 500))
    assert parser.stats.sequence_gaps == 1


def test_flush_counts_partial_frame() -> None:
    parser = FrameParser()
    frame = encode(Solution(1.0, 2.0, 3.0, 0.0, 0.0, 0.0), 0)
    assert parser.feed(frame[:20]) == []
    assert parser.stats.bytes_buffered == 20
    parser.flush()
    s = parser.stats
    assert (s.bytes_buffered, s.bytes_discarded) == (0, 20)
    _check_invariant(s)


def test_seeded_fuzz_mixed_corruption() -> None:
    # 20 000 frames, 1 % of bytes flipped; every untouched frame comes through.
    rng = np.random.default_rng(20261214)
    n = 20_000
    frames = [
        encode(
            Measurement(i * 1250, i % 8 + 1, i // 8, i % 8, 0, 1.0, 1.1, 0.9, 1.2, 0.7), i % 65536
        )
        for i in range(n)
    ]
    sizes = np.array([len(f) for f in frames])
    starts = np.concatenate(([0], np.cumsum(sizes)[:-1]))
    data = np.frombuffer(b"".join(frames), dtype=np.uint8).copy()
    flips = np.unique(rng.integers(0, data.size, size=data.size // 100))
    data[flips] ^= rng.integers(1, 256, size=flips.size).astype(np.uint8)
    damaged = np.zeros(n, dtype=bool)
    damaged[np.searchsorted(starts, flips, side="right") - 1] = True
    parser = FrameParser()
    # The first and last frames stay intact, so every loss between them is seen.
    damaged[[0, -1]] = False
    data[: sizes[0]] = np.frombuffer(frames[0], dtype=np.uint8)
    data[starts[-1] :] = np.frombuffer(frames[-1], dtype=np.uint8)
    raw = data.tobytes()
    got: list[Frame] = []
    for k in range(0, len(raw), 997):
        got += parser.feed(raw[k : k + 997])
    assert [f.seq for f in got] == [int(i) for i in np.flatnonzero(~damaged)]
    s = parser.stats
    assert s.frames_missed == int(damaged.sum())
    _check_invariant(s)


def test_unwrap_timestamp() -> None:
    assert unwrap_timestamp(5, None) == 5
    assert unwrap_timestamp(10, 4294967290) == 4294967306
    assert unwrap_timestamp(100, 200) == 100
    t = None
    values = []
    for raw in [4294967000, 4294967295, 0, 300, 1000]:
        t = unwrap_timestamp(raw, t)
        values.append(t)
    assert values == [4294967000, 4294967295, 4294967296, 4294967596, 4294968296]
