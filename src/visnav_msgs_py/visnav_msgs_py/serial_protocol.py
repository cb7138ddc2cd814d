"""The VisNav serial protocol: frame encoder and pure incremental parser.

This module is the executable form of ``docs/serial_protocol.md`` (the contract with the
sensor firmware). The sensor emulator (``visnav_sim.emulator``) and the serial driver
(``visnav_driver.driver_node``) both use it, so neither imports the other.

Frame layout (all multi-byte fields little-endian)::

    offset size field
    0      2    sync        0xA5 0x5A
    2      1    version     PROTOCOL_VERSION (1)
    3      1    type        FrameType
    4      2    length      payload length in bytes, <= MAX_PAYLOAD
    6      2    seq         sender's frame counter, +1 per frame, wraps at 65536
    8      n    payload     per FrameType, fixed length
    8+n    2    crc         CRC-16/CCITT-FALSE over bytes 2 .. 8+n-1 (version..payload)

The parser (:class:`FrameParser`) takes arbitrary byte chunks and returns the decoded
frames it completes. It never raises on any input: garbage is skipped and counted, a
candidate frame whose CRC fails is rejected and the scan restarts one byte after its
sync word (so a corrupted length field can never swallow the intact frames behind it),
and intact frames of an unknown type, a wrong length for their type or a foreign
version are skipped whole and counted. Sequence gaps (frames lost on the line) are
counted from the ``seq`` field.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from typing import NamedTuple

from visnav_msgs_py.errors import ProtocolError

SYNC = b"\xa5\x5a"
PROTOCOL_VERSION = 1
HEADER_SIZE = 8
CRC_SIZE = 2
FRAME_OVERHEAD = HEADER_SIZE + CRC_SIZE
MAX_PAYLOAD = 255
SEQ_MODULO = 1 << 16
TIMESTAMP_MODULO = 1 << 32

_HEADER = struct.Struct("<2sBBHH")
_CRC = struct.Struct("<H")


class FrameType(IntEnum):
    """Frame type byte (offset 3)."""

    MEASUREMENT = 0x01
    MEASUREMENT_NORMALIZED = 0x02
    SOLUTION = 0x03
    BEACON_COMMAND = 0x10
    STATUS = 0x20


class MeasurementFlags(IntFlag):
    """Bits of a measurement frame's ``flags`` byte."""

    NONE = 0
    SATURATED = 0x01
    AMBIENT_HIGH = 0x02
    END_OF_CYCLE = 0x04


class StatusFlags(IntFlag):
    """Bits of a status frame's ``flags`` byte."""

    NONE = 0
    AMBIENT_HIGH = 0x01
    ADC_FAULT = 0x02
    BEACON_LINK_FAULT = 0x04


class BeaconOp(IntEnum):
    """Operation of a beacon command frame."""

    SET_LEVEL = 0
    STEP_UP = 1
    STEP_DOWN = 2
    ON = 3
    OFF = 4


class Measurement(NamedTuple):
    """One beacon sample with the four PSD terminal voltages (type 0x01, 32-byte payload).

    Attributes:
        t_us: Sensor timestamp of the sample, µs, u32 (wraps every 2³² µs ≈ 71.6 min).
        beacon_id: Beacon identifier, u16.
        cycle: Beacon-cycle (epoch) counter, u32; all samples of one cycle share it.
        slot: Slot index of this beacon within its cycle, u8.
        flags: :class:`MeasurementFlags` bits.
        v_left: Left terminal voltage V_left, V (seed §2.4.1), float32.
        v_right: Right terminal voltage V_right, V, float32.
        v_up: Up terminal voltage V_up, V, float32.
        v_down: Down terminal voltage V_down, V, float32.
        energy: Peak received signal as a fraction of the amplifier saturation, float32.
    """

    t_us: int
    beacon_id: int
    cycle: int
    slot: int
    flags: int
    v_left: float
    v_right: float
    v_up: float
    v_down: float
    energy: float


class MeasurementNormalized(NamedTuple):
    """One beacon sample as the normalized voltage pair (type 0x02, 24-byte payload).

    Attributes:
        t_us: Sensor timestamp of the sample, µs, u32.
        beacon_id: Beacon identifier, u16.
        cycle: Beacon-cycle (epoch) counter, u32.
        slot: Slot index within the cycle, u8.
        flags: :class:`MeasurementFlags` bits.
        v_y: Normalized horizontal voltage V_y (eq. 2.11), dimensionless, float32.
        v_z: Normalized vertical voltage V_z (eq. 2.11), dimensionless, float32.
        energy: Peak received signal as a fraction of saturation, float32.
    """

    t_us: int
    beacon_id: int
    cycle: int
    slot: int
    flags: int
    v_y: float
    v_z: float
    energy: float


class Solution(NamedTuple):
    """The seed's Table 1 6-DOF solution frame (type 0x03, 24-byte payload).

    Attributes:
        x: Sensor position X in the target frame, m, float32.
        y: Sensor position Y in the target frame, m, float32.
        z: Sensor position Z in the target frame, m, float32.
        s1: First MRP component of the attitude A (target → sensor), float32.
        s2: Second MRP component, float32.
        s3: Third MRP component, float32.
    """

    x: float
    y: float
    z: float
    s1: float
    s2: float
    s3: float


class BeaconCommand(NamedTuple):
    """A beacon command from the driver to the sensor (type 0x10, 8-byte payload).

    Attributes:
        beacon_id: Beacon identifier, u16.
        op: :class:`BeaconOp`.
        value: ``SET_LEVEL``: absolute emitted power as a fraction of the beacon's maximum
            (0..1); ``STEP_UP`` / ``STEP_DOWN``: relative step (0.01 = multiply the power
            by 1.01 or 0.99); ``ON`` / ``OFF``: ignored (0). float32.
    """

    beacon_id: int
    op: int
    value: float


class Status(NamedTuple):
    """Sensor status (type 0x20, 16-byte payload), sent about once per second.

    Attributes:
        t_us: Sensor timestamp, µs, u32.
        epoch_rate_hz: Beacon-cycle rate, Hz, u16.
        n_active: Number of beacons currently switched on, u8.
        flags: :class:`StatusFlags` bits.
        ambient: Ambient (unmodulated) light level as a fraction of saturation, float32.
        cmd_errors: Command frames the sensor rejected so far (CRC, length, type), u32.
    """

    t_us: int
    epoch_rate_hz: int
    n_active: int
    flags: int
    ambient: float
    cmd_errors: int


Payload = Measurement | MeasurementNormalized | Solution | BeaconCommand | Status


class Frame(NamedTuple):
    """A decoded frame: its sequence number and payload record."""

    seq: int
    payload: Payload


_STRUCTS: dict[int, struct.Struct] = {
    FrameType.MEASUREMENT: struct.Struct("<IHIBBfffff"),
    FrameType.MEASUREMENT_NORMALIZED: struct.Struct("<IHIBBfff"),
    FrameType.SOLUTION: struct.Struct("<ffffff"),
    FrameType.BEACON_COMMAND: struct.Struct("<HBxf"),
    FrameType.STATUS: struct.Struct("<IHBBfI"),
}
_TYPE_OF: dict[type, FrameType] = {
    Measurement: FrameType.MEASUREMENT,
    MeasurementNormalized: FrameType.MEASUREMENT_NORMALIZED,
    Solution: FrameType.SOLUTION,
    BeaconCommand: FrameType.BEACON_COMMAND,
    Status: FrameType.STATUS,
}
_RECORD_OF: dict[int, type[Payload]] = {int(v): k for k, v in _TYPE_OF.items()}
#: Payload length in bytes of each frame type.
PAYLOAD_SIZE: dict[FrameType, int] = {FrameType(k): s.size for k, s in _STRUCTS.items()}
_DECODERS: dict[int, tuple[struct.Struct, type[Payload]]] = {
    k: (s, _RECORD_OF[k]) for k, s in _STRUCTS.items()
}


def crc16_ccitt_false(data: bytes | bytearray | memoryview, init: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final XOR.

    ``crc16_ccitt_false(b"123456789") == 0x29B1`` (the catalogue check value).

    Args:
        data: Bytes to checksum.
        init: Initial register value (0xFFFF for this CRC; another value continues a
            running CRC).

    Returns:
        The 16-bit CRC.
    """
    return binascii.crc_hqx(data, init)


def frame_size(frame_type: FrameType) -> int:
    """Total on-wire size of a frame of ``frame_type``, bytes (header + payload + CRC)."""
    return FRAME_OVERHEAD + PAYLOAD_SIZE[frame_type]


def encode_raw(frame_type: int, seq: int, payload: bytes, version: int = PROTOCOL_VERSION) -> bytes:
    """Frame an arbitrary payload (any type byte, any version).

    Used by the typed encoder, and by tests and tools that must produce frames of an
    unknown type or a foreign version.

    Args:
        frame_type: Type byte, 0..255.
        seq: Sequence number, 0..65535.
        payload: Payload bytes, at most :data:`MAX_PAYLOAD`.
        version: Version byte, 0..255.

    Returns:
        The complete frame.

    Raises:
        ProtocolError: A field is out of range.
    """
    if not 0 <= frame_type <= 0xFF:
        raise ProtocolError(f"frame type must be 0..255, got {frame_type!r}")
    if not 0 <= version <= 0xFF:
        raise ProtocolError(f"version must be 0..255, got {version!r}")
    if not 0 <= seq < SEQ_MODULO:
        raise ProtocolError(f"sequence number must be 0..65535, got {seq!r}")
    if len(payload) > MAX_PAYLOAD:
        raise ProtocolError(f"payload length must be <= {MAX_PAYLOAD}, got {len(payload)!r}")
    body = _HEADER.pack(SYNC, version, frame_type, len(payload), seq)[2:] + payload
    return SYNC + body + _CRC.pack(crc16_ccitt_false(body))


def encode_payload(payload: Payload) -> bytes:
    """Pack a payload record into its little-endian payload bytes.

    Raises:
        ProtocolError: ``payload`` is not a protocol record, or a field does not fit its
            wire type (an integer out of range, a float32 overflow, a non-number).
    """
    frame_type = _TYPE_OF.get(type(payload))
    if frame_type is None:
        raise ProtocolError(f"not a serial protocol payload record: {payload!r}")
    try:
        return _STRUCTS[frame_type].pack(*payload)
    except (struct.error, TypeError, OverflowError) as err:
        raise ProtocolError(f"field out of range in {payload!r}: {err}") from err


def encode(payload: Payload, seq: int) -> bytes:
    """Encode a payload record as one complete frame.

    Args:
        payload: A :class:`Measurement`, :class:`MeasurementNormalized`,
            :class:`Solution`, :class:`BeaconCommand` or :class:`Status`.
        seq: Sequence number, 0..65535 (use ``seq % 65536`` of a running counter).

    Returns:
        The frame bytes (``frame_size(type)`` long).

    Raises:
        ProtocolError: A field is out of range.
    """
    body = encode_payload(payload)
    return encode_raw(_TYPE_OF[type(payload)], seq, body)


@dataclass(frozen=True)
class ParserStats:
    """Counters of a :class:`FrameParser` (all since construction).

    Invariant: ``bytes_in == bytes_delivered + bytes_discarded + bytes_buffered``.

    Attributes:
        bytes_in: Bytes fed.
        bytes_delivered: Bytes of the frames returned.
        bytes_discarded: Bytes that belong to no returned frame (garbage, rejected
            candidates, skipped frames, flushed partial frames).
        bytes_buffered: Bytes held waiting for the rest of a frame.
        frames: Frames returned.
        crc_errors: Candidate frames whose CRC did not match.
        bad_lengths: Length fields above :data:`MAX_PAYLOAD`, or intact frames whose
            length is not that of their (known) type.
        unknown_types: Intact frames with an unknown type byte.
        bad_versions: Intact frames with a version other than :data:`PROTOCOL_VERSION`.
        sequence_gaps: Discontinuities in the sequence numbers of intact frames.
        frames_missed: Frames missing according to those gaps (sum of gap sizes).
    """

    bytes_in: int = 0
    bytes_delivered: int = 0
    bytes_discarded: int = 0
    bytes_buffered: int = 0
    frames: int = 0
    crc_errors: int = 0
    bad_lengths: int = 0
    unknown_types: int = 0
    bad_versions: int = 0
    sequence_gaps: int = 0
    frames_missed: int = 0


class FrameParser:
    """Pure incremental frame parser: ``feed(bytes) -> list[Frame]``; never raises.

    Between calls it buffers at most one incomplete candidate frame, so its memory is
    bounded by ``FRAME_OVERHEAD + MAX_PAYLOAD`` bytes whatever it is fed.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._last_seq: int | None = None
        self._bytes_in = 0
        self._bytes_delivered = 0
        self._bytes_discarded = 0
        self._frames = 0
        self._crc_errors = 0
        self._bad_lengths = 0
        self._unknown_types = 0
        self._bad_versions = 0
        self._sequence_gaps = 0
        self._frames_missed = 0

    @property
    def stats(self) -> ParserStats:
        """A snapshot of the counters."""
        return ParserStats(
            bytes_in=self._bytes_in,
            bytes_delivered=self._bytes_delivered,
            bytes_discarded=self._bytes_discarded,
            bytes_buffered=len(self._buf),
            frames=self._frames,
            crc_errors=self._crc_errors,
            bad_lengths=self._bad_lengths,
            unknown_types=self._unknown_types,
            bad_versions=self._bad_versions,
            sequence_gaps=self._sequence_gaps,
            frames_missed=self._frames_missed,
        )

    def flush(self) -> None:
        """Discard a buffered partial frame (e.g. when the link was lost); counted."""
        self._bytes_discarded += len(self._buf)
        self._buf.clear()

    def reset_sequence(self) -> None:
        """Forget the last sequence number, so the next frame opens no gap."""
        self._last_seq = None

    def _track_seq(self, seq: int) -> None:
        last = self._last_seq
        if last is not None:
            gap = (seq - last - 1) % SEQ_MODULO
            if gap:
                self._sequence_gaps += 1
                self._frames_missed += gap
        self._last_seq = seq

    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame]:
        """Append ``data`` and return every frame completed by it, in stream order.

        Args:
            data: Any bytes.

        Returns:
            The decoded frames (possibly empty).
        """
        buf = self._buf
        buf += data
        self._bytes_in += len(data)
        out: list[Frame] = []
        n = len(buf)
        pos = 0
        find = buf.find
        unpack_header = _HEADER.unpack_from
        unpack_crc = _CRC.unpack_from
        crc_hqx = binascii.crc_hqx
        decoders = _DECODERS
        while True:
            i = find(SYNC, pos)
            if i < 0:
                # Keep a trailing first sync byte: it may start the next frame.
                keep = n - 1 if n > pos and buf[n - 1] == SYNC[0] else n
                self._bytes_discarded += keep - pos
                pos = keep
                break
            if i > pos:
                self._bytes_discarded += i - pos
                pos = i
            if n - i < HEADER_SIZE:
                break
            _, version, ftype, length, seq = unpack_header(buf, i)
            if length > MAX_PAYLOAD:
                self._bad_lengths += 1
                self._bytes_discarded += 1
                pos = i + 1
                continue
            end = i + HEADER_SIZE + length + CRC_SIZE
            if end > n:
                break
            if crc_hqx(buf[i + 2 : end - CRC_SIZE], 0xFFFF) != unpack_crc(buf, end - CRC_SIZE)[0]:
                self._crc_errors += 1
                self._bytes_discarded += 1
                pos = i + 1
                continue
            pos = end
            self._track_seq(seq)
            if version != PROTOCOL_VERSION:
                self._bad_versions += 1
                self._bytes_discarded += end - i
                continue
            dec = decoders.get(ftype)
            if dec is None:
                self._unknown_types += 1
                self._bytes_discarded += end - i
                continue
            st, record = dec
            if length != st.size:
                self._bad_lengths += 1
                self._bytes_discarded += end - i
                continue
            out.append(Frame(seq, record(*st.unpack_from(buf, i + HEADER_SIZE))))
            self._bytes_delivered += end - i
        if pos:
            del buf[:pos]
        self._frames += len(out)
        return out


def unwrap_timestamp(t_us: int, previous: int | None) -> int:
    """Extend a u32 sensor timestamp to a monotonic 64-bit count.

    Args:
        t_us: Raw timestamp, µs, 0..2³²-1.
        previous: The previous unwrapped timestamp, µs, or ``None`` for the first one.

    Returns:
        The unwrapped timestamp, µs: ``previous`` plus the forward difference modulo 2³²
        when that difference is less than half the range, else (a step backwards)
        ``previous`` minus the backward difference.
    """
    if previous is None:
        return t_us
    delta = (t_us - previous) % TIMESTAMP_MODULO
    if delta >= TIMESTAMP_MODULO // 2:
        delta -= TIMESTAMP_MODULO
    return previous + delta
