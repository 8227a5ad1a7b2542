"""Protocol v2: CRC test vector, the worked examples of docs/protocol.md, encode/decode round trips, fuzzed
garbage, corruption and truncation, clock unwrapping (true wrap vs glitch) and per-session stream checks."""

import struct
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from study.experiment.rig import protocol as proto
from study.experiment.rig.protocol import Decoder, FrameType, crc16, encode


def test_crc16_ccitt_false_check_value():
    assert crc16(b"123456789") == 0x29B1
    assert crc16(b"") == 0xFFFF


T = FrameType
S = 0x1234  # the session of the examples
LIMITS = (200, 100, 100_000, 130_000)  # rate_hz, watchdog_ms, p_max_pa, p_abort_pa

#: (frame built by encode, the bytes printed in docs/protocol.md)
EXAMPLES = {
    "START": (encode(T.START, 0, 0, 0x21, 0, S, *LIMITS),
              "a5 5a 10 10 00 00 00 00 00 00 21 00 34 12 c8 00 64 00 a0 86 01 00 d0 fb 01 00 1f 80"),
    "START_ACK ok": (encode(T.START_ACK, 0, 0, 0x21, proto.AckStatus.OK, S, *LIMITS),
                     "a5 5a 10 04 00 00 00 00 00 00 21 00 34 12 c8 00 64 00 a0 86 01 00 d0 fb 01 00 64 34"),
    "START_ACK v2": (encode(T.START_ACK, 0, 0, 2, proto.AckStatus.VERSION, S, *LIMITS),
                     "a5 5a 10 04 00 00 00 00 00 00 02 01 34 12 c8 00 64 00 a0 86 01 00 d0 fb 01 00 c1 34"),
    "LIMITS": (encode(T.EVENT, 1, 0, S, proto.Event.LIMITS, 1134 | 911 << 16),
               "a5 5a 07 02 01 00 00 00 00 00 34 12 06 6e 04 8f 03 72 5d"),
    "SENSOR": (encode(T.SENSOR, 1, 5000, S, 1500, 250, proto.INFLATE, 0, 6),
               "a5 5a 0a 01 01 00 88 13 00 00 34 12 dc 05 fa 00 01 00 06 00 2b 99"),
    "BOOT": (encode(T.EVENT, 0, 0, 0, proto.Event.BOOT, 0x21),
             "a5 5a 07 02 00 00 00 00 00 00 00 00 01 21 00 00 00 3d 2b"),
    "WATCHDOG": (encode(T.EVENT, 57, 285_000, S, proto.Event.WATCHDOG, 103),
                 "a5 5a 07 02 39 00 48 59 04 00 34 12 02 67 00 00 00 b6 49"),
    "VENTED": (encode(T.EVENT, 58, 285_000, S, proto.Event.VENTED, proto.VentCause.WATCHDOG),
               "a5 5a 07 02 3a 00 48 59 04 00 34 12 05 03 00 00 00 e4 72"),
    "OVERPRESSURE": (encode(T.EVENT, 300, 1_500_000, S, proto.Event.OVERPRESSURE, 130_250),
                     "a5 5a 07 02 2c 01 60 e3 16 00 34 12 04 ca fc 01 00 cd e7"),
    "STATUS": (encode(T.STATUS, 1, 500_000, 0, proto.BoardState.IDLE, 0x21, proto.FLAG_VENTED),
               "a5 5a 05 05 01 00 20 a1 07 00 00 00 00 21 01 5e e4"),
    "STOP answer VENTED": (encode(T.EVENT, 120, 600_000, S, proto.Event.VENTED, proto.VentCause.HOST_STOP),
                           "a5 5a 07 02 78 00 c0 27 09 00 34 12 05 02 00 00 00 24 47"),
    "STOP answer STATUS": (encode(T.STATUS, 121, 2_500_000, S, proto.BoardState.IDLE, 0x21,
                                  proto.FLAG_VENTED | proto.FLAG_HOST_VENT),
                           "a5 5a 05 05 79 00 a0 25 26 00 34 12 00 21 41 68 5d"),
    "VALVES": (encode(T.VALVES, 42, 123_456, proto.INFLATE), "a5 5a 01 12 2a 00 40 e2 01 00 01 00 83"),
    "PRESSURE": (encode(T.PRESSURE, 43, 128_456, 60_000, 1000),
                 "a5 5a 06 13 2b 00 c8 f5 01 00 60 ea 00 00 e8 03 5a 78"),
    "VENT": (encode(T.VENT, 44, 133_456), "a5 5a 00 14 2c 00 50 09 02 00 a0 74"),
    "STOP": (encode(T.STOP, 45, 133_500), "a5 5a 00 11 2d 00 7c 09 02 00 db 30"),
    "HEARTBEAT": (encode(T.HEARTBEAT, 46, 140_000), "a5 5a 00 03 2e 00 e0 22 02 00 39 56"),
}


@pytest.mark.parametrize("name", list(EXAMPLES))
def test_worked_examples_of_docs(name):
    frame, printed = EXAMPLES[name]
    assert frame.hex(" ") == printed
    docs = (Path(__file__).resolve().parents[3] / "docs" / "protocol.md").read_text()
    flat = " ".join(docs.replace("|", " ").split())
    # the docs print the first examples with field separators: compare without them
    assert printed in flat, f"docs/protocol.md does not show the {name} example"
    (f,) = Decoder().feed(frame)
    assert encode(f.type, f.seq, f.t_us, *f.fields()) == frame


def test_payload_sizes_are_the_documented_lens():
    lens = {T.SENSOR: 10, T.EVENT: 7, T.HEARTBEAT: 0, T.START_ACK: 16, T.STATUS: 5, T.START: 16, T.STOP: 0,
            T.VALVES: 1, T.PRESSURE: 6, T.VENT: 0}
    assert {t: proto.PAYLOADS[t].size for t in T} == lens
    assert all(size <= proto.MAX_PAYLOAD for size in lens.values())


def test_session_of_board_frames():
    f = Decoder().feed(EXAMPLES["SENSOR"][0])[0]
    assert f.session == S and f.fields()[0] == S
    assert Decoder().feed(EXAMPLES["START_ACK ok"][0])[0].session == S
    assert Decoder().feed(EXAMPLES["BOOT"][0])[0].session == 0
    assert Decoder().feed(EXAMPLES["VALVES"][0])[0].session is None  # host frames carry none


def test_crc_is_binascii_crc_hqx():
    import binascii

    data = bytes(range(256)) * 3
    assert crc16(data) == binascii.crc_hqx(data, 0xFFFF)

    def bitwise(p):  # the C reference of docs/protocol.md
        c = 0xFFFF
        for b in p:
            c ^= b << 8
            for _ in range(8):
                c = ((c << 1) ^ 0x1021) & 0xFFFF if c & 0x8000 else (c << 1) & 0xFFFF
        return c

    assert crc16(data) == bitwise(data)


def _values(ftype, draw):
    layout = proto.PAYLOADS[ftype]
    out = []
    for ch in layout.format.lstrip("<"):
        bits = {"B": 8, "H": 16, "I": 32}[ch]
        out.append(draw(st.integers(0, (1 << bits) - 1)))
    return out


@st.composite
def frames(draw):
    ftype = draw(st.sampled_from(list(FrameType)))
    seq = draw(st.integers(0, 0xFFFF))
    t_us = draw(st.integers(0, 0xFFFFFFFF))
    vals = _values(ftype, draw)
    return ftype, seq, t_us, vals


@settings(max_examples=200, deadline=None)
@given(frames())
def test_round_trip(fr):
    ftype, seq, t_us, vals = fr
    data = encode(ftype, seq, t_us, *vals)
    d = Decoder()
    out = d.feed(data)
    assert len(out) == 1
    f = out[0]
    assert (f.type, f.seq, f.t_us, list(f.fields())) == (ftype, seq, t_us, vals)
    assert d.dropped == 0


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(frames(), st.binary(max_size=40)), min_size=1, max_size=8),
       st.integers(1, 17))
def test_frames_survive_garbage_between_them(items, chunk):
    """Garbage without SOF bytes between valid frames: exactly the valid frames come out, in any chunking."""
    stream = b""
    expected = []
    for (ftype, seq, t_us, vals), junk in items:
        stream += junk.replace(b"\xa5", b"\x00") + encode(ftype, seq, t_us, *vals)
        expected.append((ftype, seq, t_us, tuple(vals)))
    d = Decoder()
    got = []
    for i in range(0, len(stream), chunk):
        got += d.feed(stream[i:i + chunk])
    assert [(f.type, f.seq, f.t_us, f.fields()) for f in got] == expected


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600))
def test_random_garbage_never_crashes_and_only_yields_crc_valid_frames(data):
    d = Decoder()
    for f in d.feed(data):
        # whatever comes out must be a frame that really is in the input, CRC and all
        assert encode(f.type, f.seq, f.t_us, *f.fields()) in data


@settings(max_examples=150, deadline=None)
@given(frames(), frames(), st.data())
def test_bit_flip_is_dropped_and_counted(a, b, data):
    fa = bytearray(encode(a[0], a[1], a[2], *a[3]))
    fb = encode(b[0], b[1], b[2], *b[3])
    i = data.draw(st.integers(2, len(fa) - 1))  # anywhere after the SOF
    fa[i] ^= 1 << data.draw(st.integers(0, 7))
    d = Decoder()
    out = d.feed(bytes(fa) + fb + fb)
    # CRC-16 detects every single-bit error: the corrupted frame never comes out as data
    assert all(bytes(encode(f.type, f.seq, f.t_us, *f.fields())) == fb for f in out)
    assert len(out) == 2
    assert d.dropped >= 1


@settings(max_examples=150, deadline=None)
@given(frames(), frames(), st.data())
def test_truncated_frame_is_dropped_and_next_recovered(a, b, data):
    fa = encode(a[0], a[1], a[2], *a[3])
    fb = encode(b[0], b[1], b[2], *b[3])
    cut = data.draw(st.integers(3, len(fa) - 1))
    d = Decoder()
    out = d.feed(fa[:cut] + fb + fb)
    decoded = [bytes(encode(f.type, f.seq, f.t_us, *f.fields())) for f in out]
    # never wrong data: every frame that comes out is byte-identical to one that was sent
    assert all(x in (fa, fb) for x in decoded)
    assert decoded[-1] == fb and decoded.count(fb) >= 1
    if fa != fb and fa in decoded:
        # only possible when the bytes that replaced the lost tail are the lost bytes themselves
        assert fb.startswith(fa[cut:])
    else:
        assert decoded == [fb, fb]
        assert d.dropped >= 1 or fa == fb


def test_wrong_payload_size_is_malformed():
    good = encode(FrameType.VALVES, 1, 2, 3)
    body = bytes([9]) + good[3:10] + b"\x00" * 9  # LEN 9 does not match VALVES' 1 byte
    bad = proto.SOF + body + struct.pack("<H", crc16(body))
    d = Decoder()
    assert d.feed(bad + good)[0].fields() == (3,)
    assert d.bad_header >= 1


def test_sequence_gaps_counted():
    d = Decoder()
    d.feed(b"".join(encode(FrameType.HEARTBEAT, s, 0) for s in (0xFFFE, 0xFFFF, 2, 3)))
    assert d.seq_gaps == 2  # 0 and 1 missing across the wrap
    d.feed(encode(FrameType.HEARTBEAT, 3, 0))
    assert d.seq_repeats == 1


def test_unwrap_true_wrap_is_absorbed():
    u = proto.Unwrapper(max_step_us=20_000)
    got = [u(t) for t in (0xFFFFD8F0, 0xFFFFEC78, 0x0000_0000 + 3000, 0x20D8)]  # ... -10000, -5000, +3000, +8408
    assert got == [0xFFFFD8F0, 0xFFFFEC78, (1 << 32) + 3000, (1 << 32) + 0x20D8]
    assert u.wraps == 1 and u.kind == proto.CLOCK_OK and u.step_us == 0x20D8 - 3000


def test_unwrap_glitch_back_more_than_2_31_is_not_a_wrap():
    """The v1 unwrapper took this for a wrap and shifted the clock by 71.6 min for the rest of the run."""
    u = proto.Unwrapper(max_step_us=250_000)
    t0 = 3_000_000_000
    glitch = t0 + 5000 - (1 << 31) - 1_000_000  # one frame stepped back by 2**31 + 1 s
    seen = [(u(t), u.kind) for t in (t0, t0 + 5000 - 0, glitch, t0 + 10_000, t0 + 15_000)]
    assert seen[2] == (glitch, proto.CLOCK_BACKWARD)  # visible, not absorbed
    assert seen[3] == (t0 + 10_000, proto.CLOCK_JUMP)  # back to the right clock: a visible jump
    assert seen[4] == (t0 + 15_000, proto.CLOCK_OK)
    assert u.wraps == 0


def test_unwrap_backstep_and_forward_jump_pass_through():
    u = proto.Unwrapper(max_step_us=250_000)
    assert u(5_000_000) == 5_000_000
    assert (u(4_000_000), u.kind, u.step_us) == (4_000_000, proto.CLOCK_BACKWARD, -1_000_000)  # 1 s backstep
    assert (u(4_000_000), u.kind) == (4_000_000, proto.CLOCK_BACKWARD)  # equal: not strictly increasing
    assert (u(4_000_000 + 2_210_000_000), u.kind) == (2_214_000_000, proto.CLOCK_JUMP)  # +2210 s
    assert u.wraps == 0


def test_unwrap_wrap_only_when_the_step_is_a_few_periods():
    # the old value near the top, the new one near the bottom, but 300 ms apart: not a wrap
    u = proto.Unwrapper(max_step_us=250_000)
    u(0xFFFFFFFF - 100_000)
    assert (u(200_000), u.kind) == (200_000, proto.CLOCK_BACKWARD)
    # and a backward step from the middle of the range, whatever its size, is never a wrap
    u = proto.Unwrapper(max_step_us=250_000)
    u(0x8000_0000)
    assert (u(0x10), u.kind) == (0x10, proto.CLOCK_BACKWARD)


def _sensor(seq, t_us, flex=1500, session=S):
    return Decoder().feed(encode(T.SENSOR, seq, t_us, session, flex, 250, 0, 0, 0))[0]


def test_stream_tracker_reorder_repeat_and_gap():
    tr = proto.StreamTracker(max_step_us=250_000)
    kinds = []
    for seq, t, flex in [(1, 5000, 1500), (2, 10_000, 1500), (4, 20_000, 1500), (3, 15_000, 1500),
                         (5, 25_000, 1500), (5, 25_000, 1500), (5, 30_000, 1600), (6, 35_000, 1500)]:
        kinds.append([a.kind for a in tr.frame(_sensor(seq, t, flex))])
    assert kinds == [[], [], ["seq_gap"], ["seq_backward", "clock_backward"], ["seq_gap"],
                     ["seq_repeat", "clock_backward"], ["seq_changed"], []]
    assert tr.counts["seq_changed"] == 1 and tr.counts["seq_backward"] == 1
    assert tr.t_us == 35_000


def test_stream_tracker_checks_the_clock_on_sensor_frames_only():
    tr = proto.StreamTracker()
    ev = Decoder().feed(encode(T.EVENT, 2, 10_000, S, proto.Event.VENTED, 1))[0]
    assert tr.frame(_sensor(1, 5000)) == []
    assert tr.frame(ev) == []            # an EVENT carries the T_US of the SENSOR that follows it
    assert tr.frame(_sensor(3, 10_000)) == []


def test_encode_rejects_out_of_range_values():
    with pytest.raises(struct.error):
        encode(FrameType.VALVES, 0, 0, 256)
