"""Sessions with the firmware emulator over a real pty (os.openpty + pyserial on the slave)."""

import time

import pytest

import softsmc
from softsmc.runtime import DiscreteController
from study.experiment.rig import protocol as proto
from study.experiment.rig.emulator import Faults, PtyEmulator
from study.experiment.rig.interface import LinkLost, PressureCommand, ValveCommand
from study.experiment.rig.loop import run_loop
from study.experiment.rig.sensors import LinearCalibration
from study.experiment.rig.serial_backend import SerialRig
from study.experiment.rig.valves import make_policy

LIMITS = {"p_max_pa": 100e3, "p_abort_pa": 130e3}


@pytest.fixture
def cal(exp_cfg):
    return LinearCalibration(exp_cfg.cal_v0, exp_cfg.cal_slope)


def _controller(exp_cfg, scheme="proposed"):
    gs = softsmc.load_gain_set("experiment")
    return DiscreteController(scheme, gs[scheme], gs.plant, trajectory=softsmc.get_trajectory("experiment"),
                              limits=softsmc.Limits(p_min=0.0, p_max=exp_cfg.p_max))


def test_session_streams_commands_and_vents(twin_cfg, cal):
    with PtyEmulator(twin_cfg, seed=1) as emu:
        rig = SerialRig(emu.port, twin_cfg, cal, watchdog_ms=200, **LIMITS)
        rig.start(200)
        first = rig.read(0.5)
        samples = [first]
        while samples[-1].t_us < 600_000:  # 0.6 s of board time, inflating
            rig.command(ValveCommand(True, False))
            samples.append(rig.read(0.5))
        assert samples[-1].pressure_pa > 20e3
        assert samples[-1].valves & proto.INFLATE
        dts = [b.t_us - a.t_us for a, b in zip(samples, samples[1:], strict=False)]
        assert all(dt == 5000 * s.frames for dt, s in zip(dts, samples[1:], strict=True))  # 200 Hz board clock
        for _ in range(40):
            rig.command(PressureCommand(10e3, 1e3))  # the board's own pressure loop
            s = rig.read(0.5)
        assert s.flags & proto.FLAG_PRESSURE_LOOP
        rig.vent()
        time.sleep(0.05)
        assert emu.emulator.board.vented
        assert rig.counters()["dropped"] == 0
        rig.close()


def test_clock_wraps_around(twin_cfg, cal):
    with PtyEmulator(twin_cfg, Faults(t0_us=(1 << 32) - 100_000), seed=1) as emu:
        rig = SerialRig(emu.port, twin_cfg, cal, watchdog_ms=100, **LIMITS)
        rig.start(200)
        ts = []
        for _ in range(60):
            rig.command(ValveCommand(False, False))
            ts.append(rig.read(0.5).t_us)
        rig.close()
    assert ts[-1] > 1 << 32 and all(b > a for a, b in zip(ts, ts[1:], strict=False))


def test_corrupted_frames_are_dropped_never_parsed(twin_cfg, cal, exp_cfg):
    with PtyEmulator(twin_cfg, Faults(corrupt=0.1, truncate=0.05), seed=2) as emu:
        rig = SerialRig(emu.port, twin_cfg, cal, watchdog_ms=100, **LIMITS)
        rig.start(200)
        samples = []
        for _ in range(200):
            rig.command(ValveCommand(False, False))
            samples.append(rig.read(0.5))
        c = rig.counters()
        rig.close()
        injected = emu.emulator.corrupted + emu.emulator.truncated
    assert injected > 10
    assert c["dropped"] >= 0.8 * injected  # some damaged frames were never read (host skipped ahead)
    # no damaged frame came through as data: at rest the angle and pressure stay near zero
    assert all(abs(s.angle_rad) < 0.05 and abs(s.pressure_pa) < 2e3 for s in samples)
    assert all(s.valves == 0 for s in samples)


def test_loop_stops_on_crc_errors_and_vents(twin_cfg, cal, exp_cfg):
    import dataclasses

    exp = dataclasses.replace(exp_cfg, crc_error_limit=5)
    with PtyEmulator(twin_cfg, Faults(corrupt=0.3), seed=3) as emu:
        rig = SerialRig(emu.port, twin_cfg, cal, watchdog_ms=exp.watchdog_ms, **LIMITS)
        summ = run_loop(rig, _controller(exp), make_policy(exp), exp, scheme="proposed", duration=3.0,
                        realtime=True)
        time.sleep(0.05)
        vented = emu.emulator.board.vented
        rig.close()
    assert summ.stop_reason == "crc_errors"
    assert summ.counters["dropped"] > 5
    assert vented


def test_link_dropped_mid_run(twin_cfg, cal, exp_cfg):
    with PtyEmulator(twin_cfg, Faults(drop_at=0.6), seed=4) as emu:
        rig = SerialRig(emu.port, twin_cfg, cal, watchdog_ms=exp_cfg.watchdog_ms, **LIMITS)
        summ = run_loop(rig, _controller(exp_cfg), make_policy(exp_cfg), exp_cfg, scheme="proposed",
                        duration=3.0, realtime=True)
        time.sleep(0.3)
        board = emu.emulator.board
        rig.close()
    assert summ.stop_reason == "link_lost"
    assert 0.4 < summ.duration_s < 0.8
    # the host cannot reach the board any more: the board's own watchdog vented the actuator
    assert board.watchdog_fired and board.vented


def test_board_watchdog_when_commands_stop(twin_cfg, cal):
    with PtyEmulator(twin_cfg, seed=5) as emu:
        rig = SerialRig(emu.port, twin_cfg, cal, watchdog_ms=50, **LIMITS)
        rig.start(200)
        for _ in range(20):
            rig.command(ValveCommand(True, False))
            rig.read(0.5)
        t_end = time.monotonic() + 0.3
        flags = 0
        while time.monotonic() < t_end:  # host keeps reading but sends nothing
            flags |= rig.read(0.5).flags
        rig.close()
    assert flags & proto.FLAG_WATCHDOG and flags & proto.FLAG_VENTED
    assert any(code == proto.Event.WATCHDOG for code, _ in rig.events)


def test_link_lost_raised_on_silence(twin_cfg, cal):
    with PtyEmulator(twin_cfg, seed=6) as emu:
        rig = SerialRig(emu.port, twin_cfg, cal, watchdog_ms=100, **LIMITS)
        # no START: the board never streams
        with pytest.raises(LinkLost):
            rig.read(0.1)
        rig.close()


def test_fault_command_line_parsing():
    from study.experiment.rig.emulator import parse_fault

    assert parse_fault("pressure_rail_at=1.5") == ("pressure_rail_at", 1.5)
    assert parse_fault("clock_step_us=-1000000") == ("clock_step_us", -1_000_000)
    assert parse_fault("ignore_p_abort=true") == ("ignore_p_abort", True)
    assert parse_fault("drop_at=none") == ("drop_at", None)
    import argparse

    with pytest.raises(argparse.ArgumentTypeError, match="NAME one of"):
        parse_fault("no_such_fault=1")
    with pytest.raises(argparse.ArgumentTypeError, match="not a number"):
        parse_fault("latency=soon")
