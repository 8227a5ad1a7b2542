"""Binary serial protocol between the host and the rig's board (docs/protocol.md).

Frame (little-endian)::

    offset  size  field
    0       2     SOF = 0xA5 0x5A
    2       1     LEN   payload length in bytes (0..MAX_PAYLOAD)
    3       1     TYPE  frame type (FrameType)
    4       2     SEQ   sequence number, uint16, +1 per frame sent by that side, wraps
    6       4     T_US  sender's clock in microseconds, uint32, wraps after 71.6 min
    10      LEN   PAYLOAD
    10+LEN  2     CRC   CRC-16/CCITT-FALSE over bytes 2 .. 9+LEN (LEN..PAYLOAD)

The decoder is a streaming state machine: it resynchronises on the next SOF after
garbage, and drops (and counts) every frame whose CRC, length or payload size is
wrong. A dropped frame is never parsed as data.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass

SOF = b"\xa5\x5a"
HEADER = struct.Struct("<2sBBHI")  # SOF, LEN, TYPE, SEQ, T_US
HEADER_SIZE = HEADER.size  # 10
CRC_SIZE = 2
MAX_PAYLOAD = 32


class FrameType(enum.IntEnum):
    """Frame types. 0x0_ board -> host, 0x1_ host -> board, HEARTBEAT both ways."""

    SENSOR = 0x01
    EVENT = 0x02
    HEARTBEAT = 0x03
    START = 0x10
    STOP = 0x11
    VALVES = 0x12
    PRESSURE = 0x13
    VENT = 0x14


#: payload layout of each type (struct format, little-endian)
PAYLOADS: dict[FrameType, struct.Struct] = {
    FrameType.SENSOR: struct.Struct("<HHBBH"),   # flex_adc, pressure_adc, valves, flags, ack_seq
    FrameType.EVENT: struct.Struct("<BI"),       # code, value
    FrameType.HEARTBEAT: struct.Struct("<"),
    FrameType.START: struct.Struct("<HH"),       # rate_hz, watchdog_ms
    FrameType.STOP: struct.Struct("<"),
    FrameType.VALVES: struct.Struct("<B"),       # valve bits
    FrameType.PRESSURE: struct.Struct("<IH"),    # setpoint_pa, band_pa
    FrameType.VENT: struct.Struct("<"),
}

# valve bits (VALVES payload, SENSOR.valves)
INFLATE = 0x01
EXHAUST = 0x02

# SENSOR.flags bits
FLAG_VENTED = 0x01        # board is venting (VENT/STOP command or watchdog)
FLAG_WATCHDOG = 0x02      # the watchdog fired since the last START
FLAG_ADC_FAULT = 0x04     # an ADC conversion failed or overran
FLAG_PRESSURE_LOOP = 0x08  # the board runs its own pressure loop (PRESSURE frames)


class Event(enum.IntEnum):
    """EVENT codes (board -> host)."""

    BOOT = 1
    WATCHDOG = 2        # value: ms since the last valid host frame
    BAD_FRAMES = 3      # value: host frames dropped by the board so far


# ---------------------------------------------------------------- CRC
def _crc_table() -> list[int]:
    table = []
    for byte in range(256):
        c = byte << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021) if c & 0x8000 else (c << 1)
        table.append(c & 0xFFFF)
    return table


_TABLE = _crc_table()


def crc16(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor.

    Check value: ``crc16(b"123456789") == 0x29B1``.
    """
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ _TABLE[((crc >> 8) ^ b) & 0xFF]
    return crc


# ---------------------------------------------------------------- frames
@dataclass(frozen=True)
class Frame:
    """One decoded, CRC-checked frame."""

    type: FrameType
    seq: int
    t_us: int
    payload: bytes

    def fields(self) -> tuple:
        """The payload unpacked with the type's layout (see :data:`PAYLOADS`)."""
        return PAYLOADS[self.type].unpack(self.payload)


def encode(ftype: FrameType, seq: int, t_us: int, *values) -> bytes:
    """Encode one frame; ``values`` are packed with the layout of ``ftype``."""
    ftype = FrameType(ftype)
    payload = PAYLOADS[ftype].pack(*values)
    head = HEADER.pack(SOF, len(payload), int(ftype), seq & 0xFFFF, t_us & 0xFFFFFFFF)
    body = head[2:] + payload
    return SOF + body + struct.pack("<H", crc16(body))


class Decoder:
    """Streaming decoder: ``feed(bytes)`` returns the complete valid frames found so far.

    Counters: ``frames`` (accepted), ``crc_errors``, ``bad_header`` (length out of range,
    unknown type or payload size that does not match the type), ``discarded`` (bytes
    thrown away while resynchronising), ``seq_gaps`` (frames missing between accepted
    sequence numbers), ``seq_repeats`` (repeated or out-of-order numbers).
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.frames = 0
        self.crc_errors = 0
        self.bad_header = 0
        self.discarded = 0
        self.seq_gaps = 0
        self.seq_repeats = 0
        self._last_seq: int | None = None

    @property
    def dropped(self) -> int:
        """Frames dropped as corrupted or malformed."""
        return self.crc_errors + self.bad_header

    def pending(self) -> int:
        return len(self._buf)

    def _skip(self, n: int) -> None:
        del self._buf[:n]
        self.discarded += n

    def feed(self, data: bytes) -> list[Frame]:
        self._buf += data
        out: list[Frame] = []
        buf = self._buf
        while True:
            i = buf.find(SOF)
            if i < 0:
                # keep a trailing 0xA5: it may be the first half of a SOF
                keep = 1 if buf and buf[-1] == SOF[0] else 0
                self._skip(len(buf) - keep)
                return out
            if i:
                self._skip(i)
            if len(buf) < HEADER_SIZE:
                return out
            length, ftype = buf[2], buf[3]
            layout = PAYLOADS.get(ftype) if ftype in FrameType._value2member_map_ else None
            if length > MAX_PAYLOAD or layout is None or layout.size != length:
                self.bad_header += 1
                self._skip(1)
                continue
            total = HEADER_SIZE + length + CRC_SIZE
            if len(buf) < total:
                return out
            body = bytes(buf[2:HEADER_SIZE + length])
            (crc,) = struct.unpack_from("<H", buf, HEADER_SIZE + length)
            if crc != crc16(body):
                self.crc_errors += 1
                self._skip(1)
                continue
            _, _, _, seq, t_us = HEADER.unpack_from(buf, 0)
            frame = Frame(FrameType(ftype), seq, t_us, bytes(buf[HEADER_SIZE:HEADER_SIZE + length]))
            del buf[:total]
            self.frames += 1
            if self._last_seq is not None:
                gap = (seq - self._last_seq - 1) & 0xFFFF
                if gap < 0x8000:
                    self.seq_gaps += gap
                else:  # repeated or out-of-order sequence number
                    self.seq_repeats += 1
            self._last_seq = seq
            out.append(frame)

    def counters(self) -> dict[str, int]:
        return {"frames": self.frames, "crc_errors": self.crc_errors, "bad_header": self.bad_header,
                "discarded_bytes": self.discarded, "seq_gaps": self.seq_gaps, "seq_repeats": self.seq_repeats}


class Unwrapper:
    """Unwrap the uint32 microsecond clock into a monotonic int."""

    def __init__(self) -> None:
        self._last: int | None = None
        self._offset = 0

    def __call__(self, t_us: int) -> int:
        if self._last is not None and t_us < self._last and self._last - t_us > (1 << 31):
            self._offset += 1 << 32
        self._last = t_us
        return t_us + self._offset
