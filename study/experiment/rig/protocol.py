"""Binary serial protocol v2 between the host and the rig's board (docs/protocol.md).

Frame (little-endian)::

    offset  size  field
    0       2     SOF = 0xA5 0x5A
    2       1     LEN   payload length in bytes (0..MAX_PAYLOAD), must equal TYPE's payload size
    3       1     TYPE  frame type (FrameType)
    4       2     SEQ   sequence number, uint16, +1 per frame sent by that side, wraps; START resets both sides to 0
    6       4     T_US  sender's clock in microseconds, uint32, wraps after 71.6 min; START resets the board's to 0
    10      LEN   PAYLOAD
    10+LEN  2     CRC   CRC-16/CCITT-FALSE over bytes 2 .. 9+LEN (LEN..PAYLOAD)

Version 2 adds the session: START names the protocol version, a session id and
the limits (p_max, p_abort, watchdog, rate); the board answers START_ACK and every
board frame after it carries the session id as its first payload field.

Pure pieces, testable on their own:

- :func:`crc16`, :func:`encode`, :class:`Decoder` (framing, CRC, resynchronisation);
- :class:`Unwrapper` (the uint32 clock: only a true 2**32 wrap is absorbed);
- :class:`StreamTracker` (per-session SEQ and clock anomalies of the board's frames).
"""

from __future__ import annotations

import binascii
import enum
import struct
from dataclasses import dataclass
from typing import NamedTuple

#: the protocol version this host and the emulator speak (START / START_ACK byte 0): v2.1 is 0x21, major in
#: the high nibble, minor in the low one; v2 boards send 2 (v2.0, from before the minor existed)
PROTOCOL_VERSION = 0x21


def version_name(v: int) -> str:
    """``"2.1"`` for the version byte 0x21, ``"2"`` for a v2 board's 2 (docs/protocol.md, Version)."""
    v = int(v)
    return str(v) if v < 0x10 else f"{v >> 4}.{v & 0x0F}"

SOF = b"\xa5\x5a"
HEADER = struct.Struct("<2sBBHI")  # SOF, LEN, TYPE, SEQ, T_US
HEADER_SIZE = HEADER.size  # 10
CRC_SIZE = 2
MAX_PAYLOAD = 32
WRAP = 1 << 32


class FrameType(enum.IntEnum):
    """Frame types. 0x0_ board -> host, 0x1_ host -> board."""

    SENSOR = 0x01
    EVENT = 0x02
    HEARTBEAT = 0x03   # host -> board (v1: both ways; the board's periodic frame is now STATUS)
    START_ACK = 0x04
    STATUS = 0x05
    START = 0x10
    STOP = 0x11
    VALVES = 0x12
    PRESSURE = 0x13
    VENT = 0x14


#: payload layout of each type (struct format, little-endian). Every board -> host
#: payload starts with ``u16 session`` (0: no session, e.g. BOOT, STATUS in IDLE).
PAYLOADS: dict[FrameType, struct.Struct] = {
    FrameType.SENSOR: struct.Struct("<HHHBBH"),      # session, flex_adc, pressure_adc, valves, flags, ack_seq
    FrameType.EVENT: struct.Struct("<HBI"),          # session, code, value
    FrameType.HEARTBEAT: struct.Struct("<"),
    FrameType.START_ACK: struct.Struct("<BBHHHII"),  # version, status, session, rate, watchdog, p_max, p_abort
    FrameType.STATUS: struct.Struct("<HBBB"),        # session, state, version, flags
    FrameType.START: struct.Struct("<BBHHHII"),      # version, reserved (0), session, rate, watchdog, p_max, p_abort
    FrameType.STOP: struct.Struct("<"),
    FrameType.VALVES: struct.Struct("<B"),           # valve bits
    FrameType.PRESSURE: struct.Struct("<IH"),        # setpoint_pa, band_pa
    FrameType.VENT: struct.Struct("<"),
}

#: board frame types whose payload begins with the session id
SESSION_FRAMES = (FrameType.SENSOR, FrameType.EVENT, FrameType.STATUS)

# valve bits (VALVES payload, SENSOR.valves: the bits the board drives)
INFLATE = 0x01
EXHAUST = 0x02
VENTED_VALVES = EXHAUST   # the vent: exhaust open, inflate closed

# SENSOR.flags / STATUS.flags bits
FLAG_VENTED = 0x01         # the vent latch is set: exhaust open, inflate closed, commands ignored until START
FLAG_WATCHDOG = 0x02       # the latch was set by the watchdog
FLAG_ADC_FAULT = 0x04      # an ADC conversion failed or overran
FLAG_PRESSURE_LOOP = 0x08  # the board runs its own pressure loop (PRESSURE frames)
FLAG_OVERPRESSURE = 0x10   # the latch was set by the board's p_abort check on its measured pressure
FLAG_CLAMPED = 0x20        # the active PRESSURE set-point was clamped to p_max
FLAG_HOST_VENT = 0x40      # the latch was set by a host VENT (or STOP) frame
FLAG_NAMES = {FLAG_VENTED: "VENTED", FLAG_WATCHDOG: "WATCHDOG", FLAG_ADC_FAULT: "ADC_FAULT",
              FLAG_PRESSURE_LOOP: "PRESSURE_LOOP", FLAG_OVERPRESSURE: "OVERPRESSURE", FLAG_CLAMPED: "CLAMPED",
              FLAG_HOST_VENT: "HOST_VENT"}


def flag_names(flags: int) -> str:
    """``"VENTED|WATCHDOG"`` for a flags byte (``"-"`` when none is set)."""
    return "|".join(n for b, n in FLAG_NAMES.items() if flags & b) or "-"


class Event(enum.IntEnum):
    """EVENT codes (board -> host) and the meaning of ``value``."""

    BOOT = 1          # value: the protocol version the board speaks; sent once after power-up (session 0)
    WATCHDOG = 2      # value: ms since the last valid host frame when the watchdog fired (>= watchdog_ms)
    BAD_FRAMES = 3    # value: host frames dropped by the board so far (optional)
    OVERPRESSURE = 4  # value: the board's measured pressure (Pa, gauge, clipped at 0) that tripped p_abort
    VENTED = 5        # value: the cause of the latch (:class:`VentCause`); sent once per latch
    LIMITS = 6        # v2.1, right after an accepted START_ACK: value = c_abort | c_max << 16, the first 12-bit
                      # readings at or above p_abort and p_max by the board's conversion (what it enforces)


class VentCause(enum.IntEnum):
    """Why the board latched the vent (EVENT VENTED value)."""

    HOST_VENT = 1
    HOST_STOP = 2
    WATCHDOG = 3
    OVERPRESSURE = 4
    INTERNAL = 5      # the board's own decision (a firmware fault, an emergency-stop input, ...)


class AckStatus(enum.IntEnum):
    """START_ACK status."""

    OK = 0        # started: RUN, streaming
    VERSION = 1   # the board speaks another version (START_ACK.version is the board's); stays IDLE
    LIMITS = 2    # a limit is out of the board's range (echoed values are the board's bounds); stays IDLE


class BoardState(enum.IntEnum):
    """The board's state (STATUS.state; docs/protocol.md, state machine)."""

    IDLE = 0      # vented, not streaming (after power-up, STOP, or a refused START)
    RUN = 1       # streaming, commands applied, watchdog and p_abort armed
    LATCHED = 2   # streaming, vent latched, commands ignored until the next START


class StartAck(NamedTuple):
    """START_ACK fields (the board's version, the status, the session and the values it runs with)."""

    version: int
    status: int
    session: int
    rate_hz: int
    watchdog_ms: int
    p_max_pa: int
    p_abort_pa: int


# ---------------------------------------------------------------- CRC
def crc16(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor.

    ``binascii.crc_hqx`` is this CRC with a caller-chosen initial value.
    Check value: ``crc16(b"123456789") == 0x29B1``.
    """
    return binascii.crc_hqx(data, crc)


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

    @property
    def session(self) -> int | None:
        """The session id of a board frame (None for host frames and START_ACK, whose session is field 2)."""
        if self.type in SESSION_FRAMES:
            return struct.unpack_from("<H", self.payload)[0]
        if self.type == FrameType.START_ACK:
            return self.fields()[2]
        return None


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
    sequence numbers), ``seq_repeats`` (repeated or out-of-order numbers). The SEQ
    counters span every frame fed; :class:`StreamTracker` checks one session.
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


# ---------------------------------------------------------------- clock
CLOCK_FIRST = "first"        # the first timestamp of the session
CLOCK_OK = "ok"              # strictly increasing by at most max_step_us
CLOCK_WRAP = "wrap"          # a true 2**32 wrap, absorbed into the unwrapped clock
CLOCK_BACKWARD = "backward"  # not strictly increasing (equal or earlier), passed through
CLOCK_JUMP = "jump"          # forward by more than max_step_us, passed through

#: default largest step (us) between consecutive board timestamps that is still "ok",
#: and the largest modular step accepted as a wrap: 250 ms, 2.5 x the 100 ms link timeout
MAX_CLOCK_STEP_US = 250_000


class Unwrapper:
    """Unwrap the uint32 microsecond clock; only a true 2**32 wrap is absorbed.

    A backward raw step is a wrap only if the modular forward difference
    ``(new - old) mod 2**32`` is at most ``max_step_us`` (the old value in the top
    ``max_step_us`` of the range, the new one in the bottom, consistent with a few
    periods). Any other backward step, an equal value, or a forward step larger
    than ``max_step_us`` is passed through unchanged (the unwrapped clock shows it)
    and named in :attr:`kind`; the host's monitor decides what to do with it.
    Comparison is always against the previous raw value, so after a one-frame
    glitch the clock is right again (the glitch shows as a backward step and a jump).

    Attributes after each call: ``kind`` (one of the ``CLOCK_*`` names), ``step_us``
    (unwrapped difference from the previous value, 0 for the first), ``wraps``.
    """

    def __init__(self, max_step_us: int = MAX_CLOCK_STEP_US) -> None:
        self.max_step_us = int(max_step_us)
        self._last: int | None = None
        self._offset = 0
        self._prev_offset = 0
        self.kind = CLOCK_FIRST
        self.step_us = 0
        self.wraps = 0

    def __call__(self, t_us: int) -> int:
        t_us &= 0xFFFFFFFF
        last = self._last
        if last is None:
            self.kind = CLOCK_FIRST
            self.step_us = 0
        else:
            if t_us > last:
                self.kind = CLOCK_OK if t_us - last <= self.max_step_us else CLOCK_JUMP
            elif t_us < last and (t_us - last) % WRAP <= self.max_step_us:
                self._offset += WRAP
                self.wraps += 1
                self.kind = CLOCK_WRAP
            else:
                self.kind = CLOCK_BACKWARD
            self.step_us = t_us + self._offset - (last + self._prev_offset)
        self._prev_offset = self._offset
        self._last = t_us
        return t_us + self._offset


# ---------------------------------------------------------------- per-session stream checks
@dataclass(frozen=True)
class Anomaly:
    """Something wrong in the board's stream, found frame by frame (also among frames the host skipped).

    ``kind``: ``seq_gap`` (frames missing: lost or dropped), ``seq_backward`` (an older SEQ:
    reordered or replayed), ``seq_repeat`` (the same SEQ again with the same bytes: a
    duplicate), ``seq_changed`` (the same SEQ again with different bytes), ``clock_backward``,
    ``clock_jump`` (see :class:`Unwrapper`). ``seq``, ``t_us`` (raw) identify the frame.
    """

    kind: str
    seq: int
    t_us: int
    detail: str


class StreamTracker:
    """SEQ continuity and the SENSOR clock of one session's board frames.

    Feed every frame of the session in arrival order (:meth:`frame`); it returns the
    anomalies of that frame, and for SENSOR frames sets ``t_us`` (unwrapped) and
    ``clock`` (the :class:`Unwrapper` kind). SEQ is checked over all board frames
    (the board numbers EVENTs too); the clock over SENSOR frames only (an EVENT
    carries the T_US of the SENSOR that follows it). The last ``memory`` frames are
    remembered to tell a duplicate from a repeated SEQ with new data. ``counts`` has one
    entry per anomaly kind, ``clock_wraps`` and ``missing_frames`` (the sum of the gaps).
    """

    def __init__(self, max_step_us: int = MAX_CLOCK_STEP_US, memory: int = 256) -> None:
        self.unwrap = Unwrapper(max_step_us)
        self.memory = memory
        self._seen: dict[int, bytes] = {}
        self._order: list[int] = []
        self._last_seq: int | None = None
        self.t_us = 0
        self.clock = CLOCK_FIRST
        self.counts = {"seq_gap": 0, "seq_backward": 0, "seq_repeat": 0, "seq_changed": 0,
                       "clock_backward": 0, "clock_jump": 0, "clock_wraps": 0, "missing_frames": 0}

    def frame(self, f: Frame) -> list[Anomaly]:
        out: list[Anomaly] = []
        key = bytes([int(f.type)]) + f.t_us.to_bytes(4, "little") + f.payload
        seq = f.seq
        if self._last_seq is not None:
            step = (seq - self._last_seq) & 0xFFFF
            if seq in self._seen:
                same = self._seen[seq] == key
                kind = "seq_repeat" if same else "seq_changed"
                what = "the same bytes" if same else "different data"
                out.append(Anomaly(kind, seq, f.t_us, f"SEQ {seq} received again with {what}"))
            elif step >= 0x8000:
                out.append(Anomaly("seq_backward", seq, f.t_us, f"SEQ went back from {self._last_seq} to {seq}"))
            elif step > 1:
                out.append(Anomaly("seq_gap", seq, f.t_us, f"{step - 1} frame(s) missing before SEQ {seq}"))
                self.counts["missing_frames"] += step - 1
        if seq not in self._seen:
            self._order.append(seq)
            if len(self._order) > self.memory:
                self._seen.pop(self._order.pop(0), None)
        self._seen[seq] = key
        # the newest frame sets the reference, so a reordered pair shows as backward then gap
        self._last_seq = seq
        if f.type == FrameType.SENSOR:
            self.t_us = self.unwrap(f.t_us)
            self.clock = self.unwrap.kind
            if self.clock == CLOCK_WRAP:
                self.counts["clock_wraps"] += 1
            elif self.clock == CLOCK_BACKWARD:
                out.append(Anomaly("clock_backward", seq, f.t_us,
                                   f"board clock stepped by {self.unwrap.step_us} us at SEQ {seq}"))
            elif self.clock == CLOCK_JUMP:
                out.append(Anomaly("clock_jump", seq, f.t_us,
                                   f"board clock jumped by {self.unwrap.step_us} us at SEQ {seq}"))
        for a in out:
            self.counts[a.kind] += 1
        return out
