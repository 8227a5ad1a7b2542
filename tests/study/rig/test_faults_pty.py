"""Every board/sensor fault of issue 10 over the real pty path: the firmware emulator (its ``Faults``) on a
pty, ``SerialRig`` on the slave, the real control loop and controller. Each run must stop with the named
reason, vent (the board latched and acknowledged it), and keep the twin's true chamber pressure below
p_abort; three of them also run through ``python -m study experiment`` for the exit status and summary.

The actuator is the stiff one of the emulator's ``stiffness`` option where over-pressure must be
physically reachable (a 0.08 N m/rad actuator stays inside the angle limits up to the 150 kPa supply),
and the controller's model is "twin" so that the pressure moves within a 1-2 s run. Fault times are
seconds after START on the board's clock. The stale pre-START stream, version and session faults are
tested at the backend level (tests/study/rig/test_serial_backend.py).
"""

import json
import time
from pathlib import Path

import pytest

import softsmc
from softsmc.runtime import DiscreteController
from study.__main__ import main
from study.experiment.rig.emulator import Faults, PtyEmulator
from study.experiment.rig.logs import read_log
from study.experiment.rig.loop import STOP_REASONS, run_loop
from study.experiment.rig.sensors import LinearCalibration
from study.experiment.rig.serial_backend import SerialRig
from study.experiment.rig.valves import make_policy
from tests.tolerances import PTY_LINK_SLACK_S, TIMING_REL

STIFF = 0.08  # N m/rad: 150 kPa holds kp*150e3/0.08 = 1.16 rad, inside the 2.2 rad angle limit


def _controller(exp, twin):
    gs = softsmc.load_gain_set("experiment")
    m = twin.mechanics
    plant = softsmc.PlantParams(m=m.m, L=m.L, kp=m.kp, g=m.g, stiffness=m.stiffness, damping=m.damping,
                                full_gravity=m.full_gravity)
    return DiscreteController("proposed", gs["proposed"], plant, trajectory=softsmc.get_trajectory("experiment"),
                              limits=softsmc.Limits(p_min=0.0, p_max=exp.p_max), z0=exp.z0)


def run_fault(exp, twin, faults, duration=2.0, seed=2, monitor=None, core="py"):
    """One run of the loop against the emulator with ``faults``; (summary, board vented, peak true pressure, rows).

    The link timeout and the board watchdog are widened (0.5 s) so that a loaded test machine (the emulator
    shares the interpreter) cannot end a run with link_lost or board_watchdog before its fault shows.
    """
    import dataclasses

    exp = dataclasses.replace(exp, link_timeout=PTY_LINK_SLACK_S, watchdog_ms=round(1000 * PTY_LINK_SLACK_S))
    rows = []

    class Rows:
        def append(self, r):
            rows.append(r)

    cal = LinearCalibration(exp.cal_v0, exp.cal_slope)
    if core == "c":
        faults = _for_c_core(faults)
    with PtyEmulator(twin, faults, seed=seed, core=core) as emu:
        rig = SerialRig(emu.port, twin, cal, watchdog_ms=exp.watchdog_ms, p_max_pa=exp.p_max,
                        p_abort_pa=exp.pressure_abort)
        try:
            summ = run_loop(rig, _controller(exp, twin), make_policy(exp), exp, scheme="proposed",
                            duration=duration, realtime=True, sinks=(Rows(),), twin=twin, monitor=monitor)
        finally:
            rig.close()
        time.sleep(0.05)  # let the emulator finish its last period
        board = emu.emulator.board
        return summ, board.vented, emu.emulator.max_p_true, rows


# fault, expected stop reason, what its detail must say. Faults strike at 1 s, when the actuator is
# pressurised and moving (a 1 s backstep needs the clock past 1 s: earlier it would take the uint32 clock
# below 0, a forward jump by 2**32); a run that does not stop would complete at 2 s.
FAULTS = {
    "pressure_rail_0V": (Faults(pressure_rail_at=1.0, stiffness=STIFF, ignore_p_abort=True),
                         "pressure_below_floor", "-22.2 kPa"),
    "pressure_rail_in_range": (Faults(pressure_rail_at=1.0, pressure_rail_v=0.3, stiffness=STIFF,
                                      ignore_p_abort=True), "pressure_unresponsive", "valve was open"),
    "pressure_freeze": (Faults(pressure_freeze_at=1.0, stiffness=STIFF, ignore_p_abort=True),
                        "pressure_unresponsive", "valve was open"),
    # the board's own pressure loop (PRESSURE frames) and PWM: the valve echo says which valve is open
    "pressure_freeze_board_loop": (Faults(pressure_freeze_at=1.0, stiffness=STIFF, ignore_p_abort=True),
                                   "pressure_unresponsive", "valve was open", "board"),
    "pressure_freeze_pwm": (Faults(pressure_freeze_at=1.0, stiffness=STIFF, ignore_p_abort=True),
                            "pressure_unresponsive", "valve was open", "pwm"),
    # a reading of 120 kPa (0.853 V at the ADC): above p_max, below p_abort
    "pressure_reads_120kPa": (Faults(pressure_rail_at=1.0, pressure_rail_v=0.8534, stiffness=STIFF,
                                     ignore_p_abort=True), "overpressure", "120.0 kPa above p_max"),
    "flex_freeze": (Faults(flex_freeze_at=1.0), "flex_frozen", "flex reading frozen"),
    "clock_jump_2210s": (Faults(clock_step_at=1.0), "clock_jump", "jumped by 2210005000 us"),
    "clock_jump_30ms": (Faults(clock_step_at=1.0, clock_step_us=30_000), "clock_jump", "on the host clock"),
    "clock_glitch": (Faults(clock_glitch_at=1.0), "clock_jump", "(last good sample)"),
    "clock_backstep_1s": (Faults(clock_step_at=1.1, clock_step_us=-1_000_000), "clock_backwards", "-995000 us"),
    "rate_x10": (Faults(rate_factor=10, rate_at=0.8), "stream_rate", "outside 200 Hz"),
    "rate_div5": (Faults(rate_factor=0.2, rate_at=0.8), "stream_rate", "outside 200 Hz"),
    "reorder": (Faults(reorder_at=1.0), "seq_reorder", "SEQ went back"),
    "repeated_seq_new_data": (Faults(repeat_seq_at=1.0), "seq_conflict", "different data"),
    "self_vent": (Faults(self_vent_at=1.0), "board_vented", "host never vented"),
}


def _for_c_core(faults):
    """The C core always enforces p_abort (it has no switch): the faulted reading it sees stays below p_abort in
    every case here, so the outcome is the host's to find, as with the Python board that ignores it."""
    import dataclasses

    from study.experiment.rig.ccore import CCoreUnavailable, load

    try:
        load()
    except CCoreUnavailable as exc:
        pytest.skip(str(exc))
    return dataclasses.replace(faults, ignore_p_abort=False)


#: the faults against the firmware's C core run in the slow suite (`make test-all`, `make firmware-test`): in the
#: full default suite its 1 ms emulator thread stalled and then caught up in a burst (SENSOR at 270-290 Hz, a
#: 30-50 ms board clock jump), which the host rightly stopped as stream_rate / clock_jump; alone they pass. The C
#: core stays in the default suite through tests/firmware (protocol vectors, lockstep with the Python board,
#: QEMU, `--core c` from the command line)
C_DEFAULT: tuple[str, ...] = ()
#: faults of another firmware's stream (rate_factor): the C core has no such defect to switch on
C_NONE = ("rate_x10", "rate_div5")


def _matrix():
    for name in FAULTS:
        yield pytest.param(name, "py", id=name)
    for name in FAULTS:
        if name not in C_NONE:
            yield pytest.param(name, "c", id=f"{name}-ccore", marks=() if name in C_DEFAULT else (pytest.mark.slow,))


@pytest.mark.parametrize(("name", "core"), list(_matrix()))
def test_fault_stops_vents_and_bounds_the_pressure(exp_cfg, twin_cfg, name, core):
    import dataclasses

    faults, reason, says, *mode = FAULTS[name]
    exp = dataclasses.replace(exp_cfg, valve_mode=mode[0]) if mode else exp_cfg
    summ, vented, p_true_max, rows = run_fault(exp, twin_cfg, faults, core=core)
    assert summ.stop_reason == reason, (summ.stop_reason, summ.stop_detail)
    assert reason in STOP_REASONS and says in summ.stop_detail, summ.stop_detail
    assert vented and summ.vent_acknowledged is True
    assert p_true_max < exp_cfg.pressure_abort
    assert summ.ticks < 2.0 * exp_cfg.rate_hz  # stopped, not completed
    assert all(abs(r["z"]) < 10 for r in rows)  # the adaptive gain never ran away (623 in the issue)


def test_without_host_checks_the_rail_overpressurises(exp_cfg, twin_cfg):
    """The control experiment: the same 0 V rail with a monitor that never stops reaches p_abort (the board
    is blind to it too), so the bound asserted above is a real one."""
    from study.experiment.rig.safety import SafetyMonitor

    class Blind(SafetyMonitor):
        def check(self, s):
            super().check(s)
            return None

    faults = Faults(pressure_rail_at=0.4, stiffness=STIFF, ignore_p_abort=True)
    summ, vented, p_true_max, _ = run_fault(exp_cfg, twin_cfg, faults, duration=1.6,
                                            monitor=Blind.from_configs(exp_cfg, twin_cfg))
    assert summ.stop_reason == "completed"
    assert p_true_max > exp_cfg.pressure_abort


def test_pressure_rail_is_caught_by_the_response_check_too(exp_cfg, twin_cfg):
    """Defence in depth: with the floor check out of the way the 0 V rail still stops before p_abort."""
    import dataclasses

    exp = dataclasses.replace(exp_cfg, pressure_floor_margin=1e6)
    faults = Faults(pressure_rail_at=0.4, stiffness=STIFF, ignore_p_abort=True)
    summ, vented, p_true_max, _ = run_fault(exp, twin_cfg, faults)
    assert summ.stop_reason == "pressure_unresponsive", summ.stop_detail
    assert vented and p_true_max < 0.5 * exp.p_max  # stopped within ~75 ms of inflation


@pytest.mark.parametrize("core", ["py", pytest.param("c", marks=pytest.mark.slow)], ids=["py", "ccore"])
@pytest.mark.parametrize("faults", [Faults(latency=0.003, stiffness=STIFF), Faults(t0_us=(1 << 32) - 500_000)],
                         ids=["latency_3ms", "clock_wraps_at_0.5s"])
def test_healthy_board_completes(exp_cfg, twin_cfg, faults, core):
    """No false stop: 3 ms of delivery latency, or a true 2**32 wrap of the board clock mid-run."""
    summ, vented, p_true_max, rows = run_fault(exp_cfg, twin_cfg, faults, duration=1.5, core=core)
    assert summ.stop_reason == "completed", summ.stop_detail
    assert vented and summ.vent_acknowledged is True
    assert summ.duration_host_s == pytest.approx(summ.duration_board_s, rel=TIMING_REL)


def _latest(out: Path) -> Path:
    return out / (out / "latest").readlink()


@pytest.mark.parametrize(("faults", "reason"), [
    (Faults(pressure_rail_at=0.4, stiffness=STIFF, ignore_p_abort=True), "pressure_below_floor"),
    (Faults(clock_step_at=0.4), "clock_jump"),
    (Faults(self_vent_at=0.4), "board_vented"),
], ids=["pressure_rail", "clock_jump", "self_vent"])
def test_fault_through_the_command_exits_non_zero(tmp_path, exp_cfg, faults, reason):
    from study.settings.experiment import configs_dir

    config = tmp_path / "experiment.toml"  # link timeout and watchdog widened as in run_fault
    text = (configs_dir() / "experiment.toml").read_text()
    config.write_text(text.replace("link_timeout = 0.1 ", "link_timeout = 0.5 ").replace("watchdog_ms = 100 ",
                                                                                         "watchdog_ms = 500 "))
    assert config.read_text() != text
    out = tmp_path / "run"
    with PtyEmulator(faults=faults, seed=0) as emu:
        rc = main(["experiment", "--rig", f"serial:{emu.port}", "--scheme", "proposed", "--duration", "1.5",
                   "--controller-model", "twin", "--config", str(config), "--out", str(out)])
        time.sleep(0.05)
        vented, p_true_max = emu.emulator.board.vented, emu.emulator.max_p_true
    assert rc == 1
    run = _latest(out)
    summ = json.loads((run / "logs" / "proposed" / "summary.json").read_text())
    assert summ["stop_reason"] == reason and summ["vent_acknowledged"] is True
    assert vented and p_true_max < exp_cfg.pressure_abort
    assert not (run / "analysis").exists()
    df = read_log(run / "logs" / "proposed")
    assert len(df) == summ["ticks"] and df["z"].abs().max() < 10


@pytest.mark.parametrize("core", ["py", pytest.param("c", marks=pytest.mark.slow)], ids=["py", "ccore"])
def test_a_host_stall_is_named_as_such(exp_cfg, twin_cfg, core):
    """v2.1 (issue 22): the host itself stops commanding for longer than the board's watchdog (here a sink
    that blocks 0.35 s at tick 60 on a 100 ms watchdog): the board rightly vents, and the summary names the
    host's stall, not a board fault."""
    import dataclasses

    exp = dataclasses.replace(exp_cfg, link_timeout=PTY_LINK_SLACK_S, watchdog_ms=100)

    class Stall:
        def append(self, row):
            if row["tick"] == 60:
                time.sleep(0.35)

    if core == "c":
        _for_c_core(Faults())
    cal = LinearCalibration(exp.cal_v0, exp.cal_slope)
    with PtyEmulator(twin_cfg, Faults(), seed=2, core=core) as emu:
        rig = SerialRig(emu.port, twin_cfg, cal, watchdog_ms=exp.watchdog_ms, p_max_pa=exp.p_max,
                        p_abort_pa=exp.pressure_abort)
        try:
            summ = run_loop(rig, _controller(exp, twin_cfg), make_policy(exp), exp, scheme="proposed", duration=1.0,
                            realtime=True, sinks=(Stall(),), twin=twin_cfg)
        finally:
            rig.close()
    assert summ.stop_reason == "host_stall", (summ.stop_reason, summ.stop_detail)
    assert "stalled" in summ.stop_detail and "watchdog" in summ.stop_detail
    assert summ.host_gap_max_ms >= 300 and "host_stall" in STOP_REASONS
    assert summ.vent_acknowledged is True  # the latched board then received the host's VENT (HOST_VENT)
