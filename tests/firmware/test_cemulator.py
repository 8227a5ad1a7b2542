"""``python -m study.experiment.rig.emulator --core c``: the C core behind a real pty, driven by the real host
(SerialRig), and the build's error when no compiler is there."""

import subprocess
import sys
import time

import pytest

from study.experiment.rig import ccore
from study.experiment.rig import protocol as proto
from study.experiment.rig.interface import PressureCommand, ValveCommand
from study.experiment.rig.sensors import LinearCalibration
from study.experiment.rig.serial_backend import SerialRig

pytestmark = pytest.mark.usefixtures("ccore_lib")


def test_command_line_serves_the_c_core(twin_cfg, exp_cfg):
    proc = subprocess.Popen([sys.executable, "-m", "study.experiment.rig.emulator", "--core", "c", "--seed", "3"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        port = proc.stdout.readline().strip()
        assert port.startswith("/dev/"), proc.stderr.read()
        cal = LinearCalibration(exp_cfg.cal_v0, exp_cfg.cal_slope)
        rig = SerialRig(port, twin_cfg, cal, watchdog_ms=500, p_max_pa=100e3, p_abort_pa=130e3)
        try:
            rig.start(200)
            assert rig.ack == (0x21, 0, rig.session, 200, 500, 100_000, 130_000)
            samples = []
            while not samples or samples[-1].t_us < 400_000:
                rig.command(ValveCommand(True, False))
                samples.append(rig.read(0.5))
            assert samples[-1].valves == proto.INFLATE and samples[-1].pressure_pa > 10e3
            assert all(s.session == rig.session and not s.anomalies for s in samples)
            # the ack is SEQ 0, EVENT LIMITS SEQ 1 (v2.1), no event since: SENSOR SEQ n is period n - 1
            assert all(s.t_raw_us == 5000 * (s.seq - 1) for s in samples)
            assert rig.board_limits_counts == (1134, 911)  # p_abort 130 kPa, p_max 100 kPa on the core's grid
            for _ in range(20):
                rig.command(PressureCommand(250e3, 1000))  # above p_max: the core clamps it
                s = rig.read(0.5)
            assert s.flags & proto.FLAG_PRESSURE_LOOP and s.flags & proto.FLAG_CLAMPED
            assert rig.vent() is True
            assert (proto.Event.VENTED, proto.VentCause.HOST_VENT) in rig.events
            assert rig.counters()["dropped"] == 0
        finally:
            rig.close()
    finally:
        proc.terminate()
        proc.wait(5)
    assert "c core" in proc.stderr.read()


def test_c_core_refuses_a_fault_of_another_firmware():
    from study.experiment.rig.emulator import Faults, PtyEmulator

    with pytest.raises(ValueError, match="ignore_p_max=True: a defect of another firmware"):
        PtyEmulator(faults=Faults(ignore_p_max=True), core="c")


def test_missing_compiler_is_one_line(tmp_path, monkeypatch):
    monkeypatch.setattr(ccore, "BUILD_DIR", tmp_path / "build")
    monkeypatch.setenv("CC", "no-such-cc-softsmc")
    with pytest.raises(ccore.CCoreUnavailable, match="the C compiler 'no-such-cc-softsmc' is not installed") as e:
        ccore.build(force=True)
    assert "\n" not in str(e.value)
    assert not (tmp_path / "build").exists()


def test_library_is_built_outside_the_source_tree(ccore_lib):
    path = ccore.library_path()
    assert path.is_relative_to(ccore.ROOT / "build") and path.exists()
    assert not list(ccore.CORE_DIR.glob("*.so")) and not list(ccore.CORE_DIR.glob("*.o"))
    t0 = time.time()
    assert ccore.build() == path and path.stat().st_mtime < t0  # up to date: not rebuilt
