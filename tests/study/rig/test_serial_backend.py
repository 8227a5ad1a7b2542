"""Protocol v2 over the real pty path (pyserial on the slave of os.openpty, the emulator on the master).

Session start (ack wait, pre-START frames, version, refusals), session filtering, the
board's own limits (p_abort latch, p_max clamp) on a stiff actuator, and one check per
emulator fault that the fault really shows on the serial path.
"""

import os
import time

import pytest

from study.common.io import StudyError
from study.experiment.rig import protocol as proto
from study.experiment.rig.emulator import Faults
from study.experiment.rig.interface import (
    LinkLost,
    PressureCommand,
    ProtocolMismatch,
    StartRefused,
    StartTimeout,
    ValveCommand,
)

INFLATE = ValveCommand(True, False)
HOLD = ValveCommand(False, False)
#: documented margin of the board's p_abort latch (docs/protocol.md, Safety)
ABORT_MARGIN = 5e3


def _run(rig, seconds, cmd=HOLD, emu=None):
    """Command ``cmd`` every sample for ``seconds`` of board time (at most 3x that of host time, so a
    loaded machine where the emulator lags still gets the physics it needs); samples, and the true
    chamber pressure at each if ``emu``."""
    out, truth = [], []
    t_end = time.monotonic() + 3 * seconds
    while time.monotonic() < t_end:
        rig.command(cmd)
        out.append(rig.read(0.5))
        if emu is not None:
            truth.append(emu.emulator.board.twin.p)
        if out[-1].t_us - out[0].t_us >= seconds * 1e6:
            break
    return out, truth


def _anomalies(samples):
    return [a for s in samples for a in s.anomalies]


# ---------------------------------------------------------------- session start
def test_start_waits_for_ack_and_ignores_a_stale_stream(emulator, serial_rig):
    """A board left streaming by a dead session (clock at 601 s, 3 ms latency): none of it is data."""
    emu = emulator(Faults(stale_session=0x5EED, stale_rate_hz=1000, latency=0.003))
    time.sleep(0.2)  # the dead session's stream is flowing
    rig = serial_rig(emu, zero_check=False)  # v2.1's zero check would consume the first frames looked at here
    rig.start(200)
    assert rig.counters()["pre_ack_frames"] >= 1  # frames in flight behind START were seen and dropped
    samples, _ = _run(rig, 0.3)
    assert rig.session != 0x5EED and emu.emulator.session == rig.session
    assert all(s.session == rig.session for s in samples)
    # START resets SEQ and clock: the ack is SEQ 0 at 0 us, SENSOR n at n periods (a loaded host may skip some)
    # (v2.1: EVENT LIMITS is SEQ 1, so SENSOR n is SEQ n + 1)
    assert samples[0].seq == samples[0].frames + 1 and samples[0].t_raw_us == 5000 * (samples[0].seq - 1)
    assert all(s.t_us < 1_000_000 for s in samples)  # never the dead session's 601 s
    assert _anomalies(samples) == []
    assert rig.ack == (0x21, 0, rig.session, 200, 100, 100_000, 130_000)


def test_board_of_another_version_is_refused_with_both_versions(emulator, serial_rig):
    emu = emulator(Faults(version=2))  # a v2 board
    rig = serial_rig(emu)
    with pytest.raises(ProtocolMismatch, match=r"speaks protocol v2; this host speaks v2\.1") as err:
        rig.start(200)
    assert isinstance(err.value, StudyError) and err.value.reason == "protocol_version"
    assert "\n" not in str(err.value)
    time.sleep(0.05)
    assert not emu.emulator.streaming and emu.emulator.board.vented  # the board stays IDLE


def test_silent_board_times_out(emulator, serial_rig):
    from study.experiment.rig.emulator import PtyEmulator

    emu = PtyEmulator()  # nobody serves the master: like a v1 board dropping the v2 START
    try:
        rig = serial_rig(emu, ack_timeout=0.3)
        t0 = time.perf_counter()
        with pytest.raises(StartTimeout, match="no START_ACK"):
            rig.start(200)
        assert time.perf_counter() - t0 >= 0.3  # it waited the whole ack timeout (no upper wall-time bound)
        with pytest.raises(LinkLost):
            rig.read(0.05)  # no session: nothing is data
    finally:
        emu.close()


def test_limits_outside_the_firmware_bounds_are_refused(emulator, serial_rig):
    emu = emulator()
    rig = serial_rig(emu, p_abort_pa=250e3)  # the emulated firmware's ceiling is 200 kPa
    with pytest.raises(StartRefused, match="refused START"):
        rig.start(200)
    with pytest.raises(StudyError, match="watchdog_ms"):
        serial_rig(emu, watchdog_ms=0)  # a v2 board always has a watchdog


def test_frames_of_another_session_are_ignored(emulator, serial_rig):
    emu = emulator()
    rig = serial_rig(emu)
    rig.start(200)
    _run(rig, 0.05)
    other = (rig.session + 1) & 0xFFFF or 1
    for k in range(5):  # another board/session on the same line: 601 s clock, full-scale flex
        os.write(emu.master, proto.encode(proto.FrameType.SENSOR, 900 + k, 601_000_000, other, 4000, 4000, 1, 0, 0))
    samples, _ = _run(rig, 0.1)
    assert rig.counters()["foreign_frames"] >= 5
    assert all(s.session == rig.session and s.t_us < 1_000_000 and s.flex_v < 3.0 for s in samples)


def test_restart_after_stop_is_a_new_session(emulator, serial_rig):
    emu = emulator()
    rig = serial_rig(emu, zero_check=False)  # the first sample after START is looked at (v2.1 would consume it)
    rig.start(200)
    first = rig.session
    a, _ = _run(rig, 0.1, INFLATE)
    assert a[-1].flags & proto.FLAG_VENTED == 0
    rig._send(proto.FrameType.STOP)
    time.sleep(0.05)
    assert not emu.emulator.streaming and emu.emulator.board.flags() & proto.FLAG_VENTED
    rig.start(200)
    s0 = rig.read(0.5)  # no command yet
    assert s0.t_us < 20_000 and not s0.flags & proto.FLAG_VENTED  # START cleared the latch
    assert s0.valves == proto.EXHAUST  # vented (not latched) until the first command
    b, _ = _run(rig, 0.1, INFLATE)
    assert rig.session != first and all(s.session == rig.session for s in b)
    assert b[-1].valves == proto.INFLATE


# ---------------------------------------------------------------- vent
def test_vent_is_acknowledged_only_by_the_board(emulator, serial_rig):
    emu = emulator()
    rig = serial_rig(emu)
    rig.start(200)
    _run(rig, 0.1, INFLATE)
    assert rig.vent() is True and rig.vent_acknowledged
    s = rig.read(0.5)
    assert s.flags & proto.FLAG_VENTED and s.flags & proto.FLAG_HOST_VENT and s.valves == proto.EXHAUST
    assert (proto.Event.VENTED, proto.VentCause.HOST_VENT) in rig.events


def test_an_ignored_vent_is_not_acknowledged_by_a_watchdog_vent(emulator, serial_rig):
    """v2.1 (issue 22): a board that ignores VENT is vented by its watchdog once the host waits in silence; its
    SENSOR frames then show VENTED|WATCHDOG with ack_seq past the VENT, but no HOST_VENT: not an acknowledgement,
    and the host says who vented."""
    emu = emulator(Faults(ignore_vent=True))
    rig = serial_rig(emu, vent_timeout=0.4)  # longer than the 100 ms watchdog
    rig.start(200)
    _run(rig, 0.1, INFLATE)
    assert rig.vent() is False and rig.vent_acknowledged is False
    assert rig.vented_by == "watchdog"
    assert emu.emulator.board.vented and emu.emulator.board.cause == proto.VentCause.WATCHDOG


def test_vent_of_a_latched_board_is_acknowledged(emulator, serial_rig):
    """v2.1: a board latched on its own (here: an emergency stop) that receives VENT sets HOST_VENT too."""
    emu = emulator(Faults(self_vent_at=0.05))
    rig = serial_rig(emu)
    rig.start(200)
    samples, _ = _run(rig, 0.1, INFLATE)
    assert samples[-1].flags & proto.FLAG_VENTED and not samples[-1].flags & proto.FLAG_HOST_VENT
    assert rig.vent() is True and rig.vented_by == "host"
    s = rig.read(0.5)
    assert s.flags & proto.FLAG_HOST_VENT and emu.emulator.board.cause == proto.VentCause.INTERNAL


@pytest.mark.parametrize("core", ["py", "c"])
def test_zero_check_refuses_a_pressure_offset(twin_cfg, serial_rig, core):
    """v2.1 (issue 22): a +20 kPa sensor offset is invisible during a run; with the valves still vented after
    START the host's zero check sees it and refuses to run before anything is inflated."""
    from study.experiment.rig.emulator import PtyEmulator
    from study.experiment.rig.interface import PressureOffset

    if core == "c":
        pytest.importorskip("study.experiment.rig.ccore").load()
    with PtyEmulator(twin_cfg, Faults(pressure_offset_pa=20e3), seed=0, core=core) as emu:
        rig = serial_rig(emu, zero_timeout=0.3)
        with pytest.raises(PressureOffset, match=r"reads 2\d\.\d kPa with the valves vented") as err:
            rig.start(200)
        assert err.value.reason == "pressure_offset" and "\n" not in str(err.value)
        assert rig.last_command_seq is None and emu.emulator.board.bits == proto.EXHAUST  # nothing inflated
        assert emu.emulator.board.twin.p < 1e3
    with PtyEmulator(twin_cfg, Faults(pressure_offset_pa=5e3), seed=0, core=core) as emu:
        rig = serial_rig(emu)
        rig.start(200)  # within the sensor's accuracy: runs
        assert rig.started


def test_a_board_with_another_pressure_conversion_is_refused(emulator, serial_rig):
    """v2.1 (issue 22, item 5): a board that enforces p_abort at another reading than this host's conversion
    puts it (here 10 counts, 1.3 kPa, higher) is refused at START; one count of difference is accepted."""
    rig = serial_rig(emulator(Faults(limits_counts_offset=10)))
    with pytest.raises(StartRefused, match="trips p_abort at reading 1144.*their pressure conversions differ"):
        rig.start(200)
    rig = serial_rig(emulator(Faults(limits_counts_offset=1)))
    rig.start(200)
    assert rig.board_limits_counts == (1135, 912)


def test_vent_over_a_dead_link_is_not_acknowledged(emulator, serial_rig):
    emu = emulator(Faults(drop_at=0.1))
    rig = serial_rig(emu, vent_timeout=0.1)
    rig.start(200)
    with pytest.raises(LinkLost):
        _run(rig, 0.5, INFLATE)
    assert rig.vent() is False and rig.vent_acknowledged is False


# ---------------------------------------------------------------- board-side limits
def test_board_latches_at_p_abort_whatever_the_host_does(emulator, serial_rig):
    """A stiff actuator and a host that keeps inflating: the board vents at p_abort on its own."""
    emu = emulator(stiff=True)
    rig = serial_rig(emu)
    rig.start(200)
    samples, truth = _run(rig, 1.6, INFLATE, emu)
    latched = [s for s in samples if s.flags & proto.FLAG_OVERPRESSURE]
    assert latched, f"no latch: max measured {max(s.pressure_pa for s in samples):.0f} Pa"
    assert all(s.flags & proto.FLAG_VENTED and s.valves == proto.EXHAUST for s in latched)  # inflate ignored
    assert max(emu.emulator.max_p_true, *truth) <= 130e3 + ABORT_MARGIN
    assert max(truth) > 125e3  # it did get there: the test is not vacuous
    assert truth[-1] < max(truth) - 5e3  # and is going down
    codes = [c for c, _ in rig.events]
    assert proto.Event.OVERPRESSURE in codes and (proto.Event.VENTED, proto.VentCause.OVERPRESSURE) in rig.events


def test_board_ignoring_p_abort_lets_the_supply_through(emulator, serial_rig):
    """The fault host-side checks are tested with: without the board's latch the chamber passes p_abort."""
    emu = emulator(Faults(ignore_p_abort=True), stiff=True)
    rig = serial_rig(emu)
    rig.start(200)
    samples, truth = _run(rig, 1.6, INFLATE, emu)
    assert max(truth) > 130e3 + ABORT_MARGIN
    assert not any(s.flags & proto.FLAG_VENTED for s in samples)


@pytest.mark.parametrize("ignore", [False, True])
def test_pressure_setpoint_clamped_to_p_max(emulator, serial_rig, ignore):
    emu = emulator(Faults(ignore_p_max=ignore), stiff=True)
    rig = serial_rig(emu, p_max_pa=40e3)
    rig.start(200)
    samples, truth = _run(rig, 0.8, PressureCommand(1e9, 1e3), emu)
    late = samples[len(samples) // 2:]
    if ignore:
        assert max(truth) > 60e3 and not any(s.flags & proto.FLAG_CLAMPED for s in late)
    else:
        assert all(s.flags & proto.FLAG_CLAMPED and s.flags & proto.FLAG_PRESSURE_LOOP for s in late)
        assert max(truth) <= 40e3 + 1e3 + ABORT_MARGIN


# ---------------------------------------------------------------- every fault shows on the serial path
def test_pressure_rail(emulator, serial_rig):
    emu = emulator(Faults(pressure_rail_at=0.2))
    rig = serial_rig(emu)
    rig.start(200)
    samples, truth = _run(rig, 0.5, INFLATE, emu)
    after = [s for s in samples if s.t_us > 220_000]
    assert after and all(s.pressure_v == 0.0 and s.pressure_pa < -20e3 for s in after)  # 0 V: -22 kPa
    assert truth[-1] > 30e3  # while the chamber really fills


def test_pressure_freeze(emulator, serial_rig):
    emu = emulator(Faults(pressure_freeze_at=0.2))
    rig = serial_rig(emu)
    rig.start(200)
    samples, truth = _run(rig, 0.5, INFLATE, emu)
    after = [s.pressure_v for s in samples if s.t_us > 220_000]
    assert len(set(after)) == 1 and len(after) > 20
    assert truth[-1] > mpx_of(rig, after[0]) + 20e3


def mpx_of(rig, volts):
    from study.experiment.rig.sensors import mpx_pressure

    return mpx_pressure(volts, rig.conv.ps)


def test_flex_freeze(emulator, serial_rig):
    emu = emulator(Faults(flex_freeze_at=0.1))
    rig = serial_rig(emu)
    rig.start(200)
    samples, _ = _run(rig, 0.5, INFLATE, emu)
    after = [s for s in samples if s.t_us > 120_000]
    assert len({s.flex_v for s in after}) == 1
    assert emu.emulator.board.twin.q > after[0].angle_rad + 0.2  # the actuator bent on


@pytest.mark.parametrize("step_us, kind", [(2_210_000_000, "clock_jump"), (-1_000_000, "clock_backward")])
def test_clock_step(emulator, serial_rig, step_us, kind):
    # t0 = 10 s: a 1 s backstep from 0.1 s would wrap below zero and look like a forward jump (also flagged)
    emu = emulator(Faults(clock_step_at=0.1, clock_step_us=step_us, t0_us=10_000_000))
    rig = serial_rig(emu)
    rig.start(200)
    samples, _ = _run(rig, 0.3)
    found = [a for a in _anomalies(samples) if a.kind.startswith("clock")]
    assert [a.kind for a in found] == [kind]
    steps = [b.t_us - a.t_us for a, b in zip(samples, samples[1:], strict=False)]
    assert min(steps) < 0 if step_us < 0 else max(steps) > 2_200_000_000  # visible in t_us, not absorbed


def test_clock_glitch_is_not_a_wrap(emulator, serial_rig):
    emu = emulator(Faults(clock_glitch_at=0.1, t0_us=3_000_000_000))
    rig = serial_rig(emu)
    rig.start(200)
    samples, _ = _run(rig, 0.3)
    kinds = [a.kind for a in _anomalies(samples) if a.kind.startswith("clock")]
    assert kinds == ["clock_backward", "clock_jump"]
    assert 3_000_250_000 < samples[-1].t_us < 3_000_600_000  # the clock is right afterwards (v1: +71.6 min)
    assert rig.counters()["stream_clock_wraps"] == 0


@pytest.mark.parametrize("factor", [10.0, 0.2])
def test_stream_rate(emulator, serial_rig, factor):
    emu = emulator(Faults(rate_factor=factor, rate_at=0.1))
    rig = serial_rig(emu)
    rig.start(200)
    _run(rig, 0.15)
    samples, _ = _run(rig, 0.6)
    span = samples[-1].t_host - samples[0].t_host
    rate = sum(s.frames for s in samples[1:]) / span
    assert rate == pytest.approx(200 * factor, rel=0.25)
    board_rate = sum(s.frames for s in samples[1:]) / ((samples[-1].t_us - samples[0].t_us) * 1e-6)
    assert board_rate == pytest.approx(200 * factor, rel=0.25)  # the board clock is right, the rate is not


def test_reordered_pairs(emulator, serial_rig):
    emu = emulator(Faults(reorder_at=0.1))
    rig = serial_rig(emu)
    rig.start(200)
    samples, _ = _run(rig, 0.3)
    kinds = {a.kind for a in _anomalies(samples)}
    assert {"seq_backward", "clock_backward"} <= kinds


def test_repeated_seq_with_new_data(emulator, serial_rig):
    emu = emulator(Faults(repeat_seq_at=0.1))
    rig = serial_rig(emu)
    rig.start(200)
    samples, _ = _run(rig, 0.3, INFLATE)
    found = [a for a in _anomalies(samples) if a.kind == "seq_changed"]
    assert len(found) == 1 and "different data" in found[0].detail


def test_self_vent(emulator, serial_rig):
    emu = emulator(Faults(self_vent_at=0.2))
    rig = serial_rig(emu)
    rig.start(200)
    samples, _ = _run(rig, 0.4, INFLATE)
    after = [s for s in samples if s.flags & proto.FLAG_VENTED]
    assert after and after[0].t_us >= 200_000
    cause_bits = proto.FLAG_WATCHDOG | proto.FLAG_OVERPRESSURE | proto.FLAG_HOST_VENT
    assert all(not s.flags & cause_bits and s.valves == proto.EXHAUST for s in after)
    assert ((rig.last_command_seq - samples[-1].ack_seq) & 0xFFFF) <= 2  # host frames are still acknowledged
    assert (proto.Event.VENTED, proto.VentCause.INTERNAL) in rig.events


# ---------------------------------------------------------------- the board side, byte by byte
def _frames(port, seconds):
    """Every frame a raw pyserial reader gets from the board in ``seconds``."""
    t_end, d, out = time.monotonic() + seconds, proto.Decoder(), []
    while time.monotonic() < t_end:
        out += d.feed(port.read(4096))
    return out


def test_board_state_machine_on_the_wire(emulator):
    import select

    import serial

    emu = emulator()
    # BOOT was sent at power-up, before any host opened the port (pyserial flushes input on open): read it raw
    assert select.select([emu._slave], [], [], 1.0)[0]
    boot = proto.Decoder().feed(os.read(emu._slave, 4096))[0]
    assert (boot.type, boot.seq, boot.fields()) == (proto.FrameType.EVENT, 0, (0, proto.Event.BOOT, 0x21))
    with serial.Serial(emu.port, timeout=0.02) as port:
        idle = _frames(port, 0.6)
        status = [f for f in idle if f.type == proto.FrameType.STATUS]
        assert status and all(f.fields() == (0, proto.BoardState.IDLE, 0x21, proto.FLAG_VENTED) for f in status)
        assert not any(f.type == proto.FrameType.SENSOR for f in idle)  # silent but for STATUS: no stream
        # START: the ack is SEQ 0 at T_US 0, then SENSOR from SEQ 1 one period later, all tagged
        port.write(proto.encode(proto.FrameType.START, 0, 0, 0x21, 0, 0x4242, 200, 100, 100_000, 130_000))
        run = _frames(port, 0.15)
        ack = run[0]
        assert (ack.type, ack.seq, ack.t_us) == (proto.FrameType.START_ACK, 0, 0)
        assert ack.fields() == (0x21, proto.AckStatus.OK, 0x4242, 200, 100, 100_000, 130_000)
        sensors = [f for f in run[1:] if f.type == proto.FrameType.SENSOR]
        limits = run[1]  # v2.1: EVENT LIMITS right after the ack, SEQ 1, T_US 0
        assert (limits.type, limits.seq, limits.t_us) == (proto.FrameType.EVENT, 1, 0)
        assert limits.fields() == (0x4242, proto.Event.LIMITS, 1134 | 911 << 16)
        assert [f.seq for f in sensors[:3]] == [2, 3, 4] and [f.t_us for f in sensors[:3]] == [5000, 10_000, 15_000]
        assert all(f.session == 0x4242 for f in run[1:])  # every board frame after the ack is the session's
        assert sensors[0].fields()[3:5] == (proto.EXHAUST, 0)  # vented valves, not latched, before any command
        # silence: the watchdog fires once, with the silence in ms, then VENTED cause 3; streaming goes on
        events = [f.fields() for f in run[2:] + _frames(port, 0.1) if f.type == proto.FrameType.EVENT]
        assert events[0][:2] == (0x4242, proto.Event.WATCHDOG) and 100 <= events[0][2] <= 106
        assert events[1] == (0x4242, proto.Event.VENTED, proto.VentCause.WATCHDOG)
        # STOP: streaming ends, the latch stays, STATUS resumes with the session's flags
        port.write(proto.encode(proto.FrameType.STOP, 1, 0))
        after = _frames(port, 0.2)  # STOP sends a STATUS at once, then one every 0.5 s
        last_sensor = max((i for i, f in enumerate(after) if f.type == proto.FrameType.SENSOR), default=-1)
        tail = after[last_sensor + 1:]  # (frames in flight when STOP arrived come first)
        st = [f.fields() for f in tail if f.type == proto.FrameType.STATUS]
        assert st and st[-1][:2] == (0x4242, proto.BoardState.IDLE) and st[-1][3] & proto.FLAG_VENTED
        assert not any(f.type == proto.FrameType.SENSOR for f in tail)


def test_latency_and_stiffness_faults(emulator, serial_rig, stiff_twin_cfg):
    emu = emulator(Faults(latency=0.05, stiffness=0.06))
    assert emu.emulator.board.cfg.mechanics == stiff_twin_cfg.mechanics  # Faults.stiffness = the stiff twin
    rig = serial_rig(emu)
    t0 = time.perf_counter()
    rig.start(200)
    assert time.perf_counter() - t0 >= 0.05  # the ack came through the 50 ms delivery delay
    samples, _ = _run(rig, 0.2)
    assert sum(s.frames for s in samples) > 20 and all(s.session == rig.session for s in samples)
