"""Protocol: CRC test vector, encode/decode round trips, fuzzed garbage, corruption and truncation."""

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from study.rig import protocol as proto
from study.rig.protocol import Decoder, FrameType, crc16, encode


def test_crc16_ccitt_false_check_value():
    assert crc16(b"123456789") == 0x29B1
    assert crc16(b"") == 0xFFFF


def test_worked_example_of_docs():
    # the SENSOR frame of docs/protocol.md
    f = encode(FrameType.SENSOR, 7, 5000, 1500, 250, 1, 0, 6)
    assert f.hex(" ") == "a5 5a 08 01 07 00 88 13 00 00 dc 05 fa 00 01 00 06 00 e2 ac"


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


def test_unwrap_clock():
    u = proto.Unwrapper()
    assert [u(t) for t in (0xFFFFFF00, 0xFFFFFFF0, 0x10, 0x20)] == [0xFFFFFF00, 0xFFFFFFF0, 0x100000010, 0x100000020]


def test_encode_rejects_out_of_range_values():
    with pytest.raises(struct.error):
        encode(FrameType.VALVES, 0, 0, 256)
