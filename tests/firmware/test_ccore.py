"""The C core (firmware/core) through its host library: the protocol's test vectors byte for byte, its
pressure conversion against the twin's, its decoder against study.experiment.rig.protocol.Decoder, and the Python board
logic (study.experiment.rig.twin.Board) in lockstep with it on the same inputs, millisecond by millisecond."""

import random

import numpy as np
import pytest

from study.experiment.rig import protocol as proto
from study.experiment.rig.ccore import CCore, conversion_q32
from study.experiment.rig.sensors import counts_to_volts, mpx_pressure, pressure_counts_at_or_above
from study.experiment.rig.twin import Board
from study.settings.experiment import load_twin

T = proto.FrameType
pytestmark = pytest.mark.usefixtures("ccore_lib")


def _hex(s: str) -> bytes:
    return bytes.fromhex(s.replace("|", " "))


# docs/protocol.md, "Worked examples"
START = _hex("a5 5a | 10 | 10 | 00 00 | 00 00 00 00 | 21 00 34 12 c8 00 64 00 a0 86 01 00 d0 fb 01 00 | 1f 80")
START_ACK = _hex("a5 5a 10 04 00 00 00 00 00 00 21 00 34 12 c8 00 64 00 a0 86 01 00 d0 fb 01 00 64 34")
START_ACK_V2 = _hex("a5 5a 10 04 00 00 00 00 00 00 02 01 34 12 c8 00 64 00 a0 86 01 00 d0 fb 01 00 c1 34")
BOOT = _hex("a5 5a 07 02 00 00 00 00 00 00 00 00 01 21 00 00 00 3d 2b")
STATUS = _hex("a5 5a 05 05 01 00 20 a1 07 00 00 00 00 21 01 5e e4")


def test_crc_check_value(ccore_lib):
    assert ccore_lib.fw_crc16(b"123456789", 9, 0xFFFF) == 0x29B1
    rng = random.Random(1)
    for n in range(0, 60, 7):
        data = bytes(rng.randrange(256) for _ in range(n))
        assert ccore_lib.fw_crc16(data, n, 0xFFFF) == proto.crc16(data)


def test_worked_examples_byte_for_byte():
    core = CCore()
    assert core.tx() == BOOT  # power-up
    for _ in range(499):
        core.tick(0, 0)
    assert core.tx() == b""
    core.tick(0, 0)
    assert core.tx() == STATUS  # IDLE: SEQ 1 at 0.5 s since power-up, session 0, v2.1, VENTED
    core.rx(START)
    out = core.tx()
    assert out[:len(START_ACK)] == START_ACK
    # v2.1: then EVENT LIMITS (SEQ 1, T_US 0): p_abort 130 kPa trips at reading 1134, p_max 100 kPa is 911
    assert out[len(START_ACK):] == proto.encode(T.EVENT, 1, 0, 0x1234, proto.Event.LIMITS, 1134 | 911 << 16)
    v2 = START[:10] + b"\x02" + START[11:-2]
    core.rx(proto.SOF + v2[2:] + proto.crc16(v2[2:]).to_bytes(2, "little"))
    # a v2.1 board answers a v2 START with VERSION and its own version (the doc's example is the mirror image:
    # a v2 board answering this host); a refusal is SEQ 0 at T_US 0
    ack = proto.Decoder().feed(core.tx())[0]
    assert ack.fields()[:2] == (0x21, proto.AckStatus.VERSION) and ack.payload[2:] == START_ACK_V2[12:-2]
    assert (ack.seq, ack.t_us) == (0, 0)
    assert core.info()["state"] == proto.BoardState.IDLE


def test_sensor_example_and_first_period():
    core = CCore()
    core.tx()
    core.rx(START)
    core.tx()
    core.rx(proto.encode(T.VALVES, 6, 0, proto.INFLATE))
    for _ in range(5):
        core.tick(1500, 250)
    # the doc's SENSOR (T_US 5000, flex 1500, pressure 250, valves inflate, flags 0, ack_seq 6) but SEQ 2: the
    # doc's example is SEQ 1, which v2.1's EVENT LIMITS now takes
    doc = _hex("a5 5a | 0a | 01 | 01 00 | 88 13 00 00 | 34 12 dc 05 fa 00 01 00 06 00 | 2b 99")
    assert core.tx() == proto.encode(T.SENSOR, 2, 5000, *proto.Decoder().feed(doc)[0].fields())


def test_conversion_constants_match_the_twin():
    """fw_board_config.h's constants are the twin's sensor chain (twin.toml), and the thresholds the core
    derives are the exact count boundaries of study.experiment.rig.sensors.mpx_pressure."""
    cfg = load_twin()
    a, b = conversion_q32(cfg)
    core = CCore()
    assert (a, b) == (core._conv_ref()._obj.pa_per_count_q32, core._conv_ref()._obj.offset_pa_q32)
    p = [mpx_pressure(counts_to_volts(c, cfg.adc), cfg.pressure_sensor) for c in range(4096)]
    assert a / 2**32 == pytest.approx(p[1] - p[0], rel=1e-12)
    for pa in (-30_000, -22_222, 0, 1, 20_000, 99_999, 100_000, 130_000, 200_000, 350_000):
        above = core.counts_at_or_above(pa)
        below = core.counts_at_or_below(pa)
        # on the 0..4095 grid (outside it the core's comparisons have the same outcome)
        want_above = next((c for c in range(4096) if p[c] >= pa), 4096)
        want_below = max((c for c in range(4096) if p[c] <= pa), default=-1)
        assert min(max(above, 0), 4096) == want_above, pa
        assert min(below, 4095) == want_below, pa
    for c in (0, 165, 1000, 1134, 4095):
        assert core.pa_floor(c) == int(np.floor(p[c])) or c < 166  # below 166 counts p < 0 (clipped on the wire)


def _frames(data: bytes, dec: proto.Decoder):
    return dec.feed(data)


def _lockstep(seed: int, ms: int = 6000):
    """Drive the C core and the Python Board with the same host frames and ADC readings for ``ms``."""
    cfg = load_twin()
    rng = random.Random(seed)
    board = Board(cfg, seed)
    core = CCore(conversion_q32(cfg))
    dec = proto.Decoder()
    core.tx()
    host_seq = 0
    session = 0
    pc = 300
    checked = {"sensor": 0, "events": 0, "latches": 0, "trips": 0, "loop_switches": 0}
    want_events: list[tuple[int, int, int]] = []  # (session, code, value)
    got_events: list[tuple[int, int, int]] = []
    last_valves = None

    def send(ftype, *values):
        nonlocal host_seq
        frame = proto.encode(ftype, host_seq, 0, *values)
        host_seq = (host_seq + 1) & 0xFFFF
        core.rx(frame)
        return host_seq - 1

    def start():
        nonlocal session, host_seq
        session = rng.randrange(1, 0xFFFF)
        host_seq = 0
        p_max = rng.randrange(40_000, 120_000)
        p_abort = p_max + rng.randrange(0, 40_000)
        send(T.START, proto.PROTOCOL_VERSION, 0, session, 200, 100, p_max, p_abort)
        board.start(100, p_max, p_abort)
        board.events.clear()
        # v2.1: EVENT LIMITS names the first readings at or above p_abort and p_max by the twin's conversion
        adc, ps = cfg.adc, cfg.pressure_sensor
        limits = pressure_counts_at_or_above(p_abort, adc, ps) | pressure_counts_at_or_above(p_max, adc, ps) << 16
        want_events.append((session, int(proto.Event.LIMITS), limits))
        return p_max, p_abort

    p_max, p_abort = start()
    for k in range(ms):
        r = rng.random()
        if r < 0.04:
            bits = rng.randrange(4)
            send(T.VALVES, bits)
            board.set_valves(bits)
        elif r < 0.06:
            sp, band = rng.randrange(0, 160_000), rng.randrange(0, 5000)
            send(T.PRESSURE, sp, band)
            board.set_pressure(sp, band)
        elif r < 0.062:
            send(T.VENT)
            board.host_alive()
            board.vent(proto.VentCause.HOST_VENT)
        elif r < 0.063 or (board.state != proto.BoardState.RUN and r < 0.07):
            send(T.STOP)
            board.stop()  # v2.1: the core sends the queued EVENTs and VENTED(2) with the STATUS that acks STOP
            want_events += [(session, int(c), int(v)) for c, v in board.events]
            board.events.clear()
            p_max, p_abort = start()
        elif r < 0.3 and not (k // 1000) % 3 == 2:  # every third second the host falls silent: the watchdog
            send(T.HEARTBEAT)
            board.host_alive()
        # one millisecond: the pressure reading walks across the thresholds and now and then reaches p_abort
        pc = min(max(pc + rng.randrange(-25, 26) + (60 if rng.random() < 0.002 else 0), 0), 4095)
        fc = rng.randrange(4096)
        board.twin.substep()
        board.twin.substep()
        board.pressure_counts_fault = pc
        before = board.state
        board._check()
        estop = rng.random() < 0.0005
        if estop and board.state == proto.BoardState.RUN:
            board.vent(proto.VentCause.INTERNAL)
        valves = core.tick(fc, pc, estop=estop)
        info = core.info()
        assert valves == board.bits, (k, valves, board.bits)
        assert info["state"] == board.state and info["flags"] == board.flags(), (k, info, board.flags())
        checked["latches"] += before == proto.BoardState.RUN and board.state == proto.BoardState.LATCHED
        checked["trips"] += board.cause == proto.VentCause.OVERPRESSURE and before == proto.BoardState.RUN
        if board.setpoint is not None and valves != last_valves:
            checked["loop_switches"] += 1
        last_valves = valves
        for f in _frames(core.tx(), dec):
            if f.type == T.SENSOR:  # the emulator sends the board's queued events just before a SENSOR
                want_events += [(session, int(c), int(v)) for c, v in board.events]
                board.events.clear()
                want = (session, fc, pc, board.bits, board.flags(), (host_seq - 1) & 0xFFFF)
                assert f.fields() == want, (k, f.fields(), want)
                assert f.t_us == board.t_us
                checked["sensor"] += 1
            elif f.type == T.EVENT:
                got_events.append(f.fields())
    assert got_events == want_events
    checked["events"] = len(got_events)
    assert dec.dropped == 0 and dec.seq_gaps == 0
    return checked


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_board_and_c_core_in_lockstep(seed):
    checked = _lockstep(seed)
    # the scenario reached what it is meant to compare
    assert checked["sensor"] > 1000 and checked["latches"] >= 3 and checked["trips"] >= 1
    assert checked["loop_switches"] >= 10 and checked["events"] >= 6


def test_decoder_matches_the_python_decoder():
    """Valid host frames between garbage, flipped bits and cut frames: the same frames survive in both."""
    rng = random.Random(7)
    stream = bytearray()
    last_ok = None
    for seq in range(400):
        frame = bytearray(proto.encode(T.VALVES if seq % 3 else T.PRESSURE, seq, seq * 5000,
                                       *((seq & 3,) if seq % 3 else (seq * 10, 100))))
        r = rng.random()
        if r < 0.1:
            frame[rng.randrange(2, len(frame))] ^= 1 << rng.randrange(8)
        elif r < 0.15:
            frame = frame[: rng.randrange(1, len(frame))]
        elif r < 0.2:
            frame = bytearray(rng.randrange(256) for _ in range(rng.randrange(1, 30))) + frame
        stream += frame
    py = proto.Decoder()
    frames = py.feed(bytes(stream))
    last_ok = frames[-1].seq
    core = CCore()
    pos = 0
    while pos < len(stream):  # arbitrary splits
        n = rng.randrange(1, 50)
        core.rx(bytes(stream[pos:pos + n]))
        pos += n
    info = core.info()
    assert info["rx_frames"] == py.frames == len(frames) > 300
    assert (info["rx_crc_errors"], info["rx_bad_header"]) == (py.crc_errors, py.bad_header)
    assert info["ack_seq"] == last_ok
