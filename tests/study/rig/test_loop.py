"""Safety stops of the control loop on the twin: every one vents, and p never exceeds p_max."""

import dataclasses
import math
import os
import signal
import time

import numpy as np
import pytest

import softsmc
from softsmc.runtime import ControlOutput, DiscreteController
from study.common.cli import Interrupted, stop_signals
from study.experiment.rig.interface import PressureCommand, ValveCommand
from study.experiment.rig.loop import run_loop
from study.experiment.rig.sensors import LinearCalibration
from study.experiment.rig.twin import SimRig
from study.experiment.rig.valves import PWM, Hysteresis, limit_pressure, make_policy
from tests.tolerances import TIMING_REL


class Rows:
    def __init__(self):
        self.rows = []

    def append(self, r):
        self.rows.append(r)


def _ctl(exp, scheme="proposed"):
    gs = softsmc.load_gain_set("experiment")
    return DiscreteController(scheme, gs[scheme], gs.plant, trajectory=softsmc.get_trajectory("experiment"),
                              limits=softsmc.Limits(p_min=0.0, p_max=exp.p_max))


class Forced:
    """A controller stand-in commanding a fixed pressure, or NaN from a given tick on."""

    def __init__(self, p, nan_at=None):
        self.p, self.nan_at, self.k = p, nan_at, 0
        self.state = np.zeros(6)

    def step(self, t, q, dt):
        self.k += 1
        p = math.nan if self.nan_at is not None and self.k > self.nan_at else self.p
        diag = dict.fromkeys(("qd", "qd_dot", "qd_ddot", "e1", "e2hat", "s"), 0.0)
        return ControlOutput(p=p, u=0.0 if math.isfinite(p) else p, tau=0.0, diag=diag)


@pytest.fixture
def rig(twin_cfg, exp_cfg):
    return SimRig(twin_cfg, LinearCalibration(exp_cfg.cal_v0, exp_cfg.cal_slope), seed=0)


def test_completes_and_logs(rig, exp_cfg):
    rows = Rows()
    summ = run_loop(rig, _ctl(exp_cfg), make_policy(exp_cfg), exp_cfg, scheme="proposed", duration=1.0,
                    realtime=False, sinks=(rows,))
    assert summ.stop_reason == "completed" and summ.ticks == 200 == len(rows.rows)
    assert [r["t"] for r in rows.rows[:3]] == [0.0, 0.005, 0.01]
    assert rig.board.vented  # vented at the end of a run, too


def test_pressure_never_commanded_above_p_max(rig, exp_cfg):
    exp = dataclasses.replace(exp_cfg, p_max=20e3, pressure_abort=200e3)
    rows = Rows()
    summ = run_loop(rig, Forced(1e9), make_policy(exp, "board"), exp, scheme="proposed", duration=1.0,
                    realtime=False, sinks=(rows,))
    assert summ.stop_reason == "completed"
    assert max(r["p_ref"] for r in rows.rows) == 20e3
    assert max(r["setpoint"] for r in rows.rows) <= 20e3
    assert summ.saturated_ticks == 200
    assert max(r["p_true"] for r in rows.rows) < 20e3 + 5e3  # the board loop holds it near the limit


def test_real_controller_saturates_at_p_max(rig, exp_cfg):
    exp = dataclasses.replace(exp_cfg, p_max=300.0)  # far below what the controller asks for
    rows = Rows()
    run_loop(rig, _ctl(exp), make_policy(exp), exp, scheme="proposed", duration=2.0, realtime=False, sinks=(rows,))
    assert max(r["p_ref"] for r in rows.rows) <= 300.0
    assert max(r["p_ctrl"] for r in rows.rows) <= 300.0  # the library law saturates too (Limits)


def test_nonfinite_control_stops_and_vents(rig, exp_cfg):
    summ = run_loop(rig, Forced(5e3, nan_at=40), make_policy(exp_cfg), exp_cfg, scheme="proposed",
                    duration=2.0, realtime=False)
    assert summ.stop_reason == "nonfinite_control" and summ.ticks == 40
    assert rig.board.vented


def test_sensor_out_of_range_stops_and_vents(twin_cfg, exp_cfg):
    calls = {"n": 0}

    def broken(v):  # a sensor that fails after 0.25 s (e.g. a loose wire)
        calls["n"] += 1
        return 0.0 if calls["n"] <= 50 else 3.0

    rig = SimRig(twin_cfg, broken, seed=0)
    summ = run_loop(rig, _ctl(exp_cfg), make_policy(exp_cfg), exp_cfg, scheme="proposed", duration=2.0,
                    realtime=False)
    assert summ.stop_reason == "sensor_out_of_range" and summ.ticks == 50
    assert "angle" in summ.stop_detail and rig.board.vented


def test_overpressure_stops(rig, exp_cfg):
    exp = dataclasses.replace(exp_cfg, pressure_abort=15e3)
    summ = run_loop(rig, Forced(50e3), make_policy(exp), exp, scheme="proposed", duration=3.0, realtime=False)
    # v2.1: the host aborts its margin below p_abort (docs/protocol.md, Host side, "Abort margin")
    assert summ.stop_reason == "pressure_abort" and "(p_abort 15.0 kPa - margin 7.3 kPa)" in summ.stop_detail
    assert rig.board.vented


def test_ctrl_c_stops_and_vents(twin_cfg, exp_cfg):
    class Interrupting(SimRig):
        n = 0

        def read(self, timeout=0.0):
            self.n += 1
            if self.n > 30:
                raise KeyboardInterrupt
            return super().read(timeout)

    rig = Interrupting(twin_cfg, LinearCalibration(exp_cfg.cal_v0, exp_cfg.cal_slope))
    summ = run_loop(rig, _ctl(exp_cfg), make_policy(exp_cfg), exp_cfg, scheme="proposed", duration=2.0,
                    realtime=False)
    assert summ.stop_reason == "interrupted" and summ.ticks == 30 and rig.board.vented


def test_realtime_pacing_measures_jitter(rig, exp_cfg):
    summ = run_loop(rig, _ctl(exp_cfg), make_policy(exp_cfg), exp_cfg, scheme="proposed", duration=0.5,
                    realtime=True)
    assert summ.realtime and math.isfinite(summ.jitter_p99_us)
    assert summ.interval_mean_us == pytest.approx(5000, rel=TIMING_REL)


def test_valve_policies():
    h = Hysteresis(1e3)
    assert h(10e3, 8e3) == ValveCommand(True, False)
    assert h(10e3, 12e3) == ValveCommand(False, True)
    assert h(10e3, 10.5e3) == ValveCommand(False, False)
    pwm = PWM(8, 20e3)
    seq = [pwm(10e3, 0.0) for _ in range(8)]  # 50 % duty
    assert sum(c.inflate for c in seq) == 4 and not any(c.exhaust for c in seq)
    seq = [pwm(0.0, 40e3) for _ in range(8)]  # full exhaust
    assert all(c.exhaust for c in seq)
    assert limit_pressure(-5.0, 1e5) == 0.0 and limit_pressure(2e5, 1e5) == 1e5 and limit_pressure(math.nan, 1e5) == 0.0
    experiment = __import__("study.settings.experiment", fromlist=["x"]).load_experiment()
    assert isinstance(make_policy(experiment, "board")(1.0, 0.0), PressureCommand)


# ---------------------------------------------------------------- summary, dt bound, signals (issue 10)
def test_saturated_ticks_count_ticks_at_the_limits(rig, exp_cfg, twin_cfg):
    # the library law saturates itself (Limits), so p_ref == p_ctrl: ticks at 0 or p_max must still count
    exp = dataclasses.replace(exp_cfg, p_max=3000.0)
    gs = softsmc.load_gain_set("experiment")
    m = twin_cfg.mechanics
    plant = softsmc.PlantParams(m=m.m, L=m.L, kp=m.kp, g=m.g, stiffness=m.stiffness, damping=m.damping,
                                full_gravity=m.full_gravity)  # this model asks for far more than 3 kPa
    ctl = DiscreteController("proposed", gs["proposed"], plant, trajectory=softsmc.get_trajectory("experiment"),
                             limits=softsmc.Limits(p_min=0.0, p_max=exp.p_max))
    rows = Rows()
    summ = run_loop(rig, ctl, make_policy(exp), exp, scheme="proposed", duration=2.0, realtime=False,
                    sinks=(rows,))
    assert summ.stop_reason == "completed" and all(r["p_ref"] == r["p_ctrl"] for r in rows.rows)
    at_limit = sum(r["p_ref"] in (0.0, 3000.0) for r in rows.rows)
    assert at_limit > 100 and summ.saturated_ticks == at_limit


def test_forced_limit_counts_every_tick(rig, exp_cfg):
    summ = run_loop(rig, Forced(0.0), make_policy(exp_cfg), exp_cfg, scheme="proposed", duration=0.5,
                    realtime=False)
    assert summ.saturated_ticks == 100


def test_durations_vent_acknowledgement(rig, exp_cfg):
    summ = run_loop(rig, _ctl(exp_cfg), make_policy(exp_cfg), exp_cfg, scheme="proposed", duration=1.0,
                    realtime=False)
    assert summ.duration_s == summ.duration_board_s == pytest.approx(1.0)  # 200 ticks of the twin's clock
    assert 0 < summ.duration_host_s < 1.0  # unpaced: the host ran faster than real time
    assert summ.vent_acknowledged is True and rig.board.vented
    d = summ.as_dict()
    assert {"duration_board_s", "duration_host_s", "vent_acknowledged", "dt_clamped_ticks"} <= set(d)


class Recording:
    """Wraps a controller and records every dt it is stepped with."""

    def __init__(self, inner):
        self.inner, self.dts = inner, []

    @property
    def state(self):
        return self.inner.state

    def step(self, t, q, dt):
        self.dts.append(dt)
        return self.inner.step(t, q, dt)


class ClockJump(SimRig):
    """The twin with its clock shifted by ``jump_us`` from tick ``at`` on."""

    def __init__(self, *a, at=20, jump_us=2_210_000_000, **kw):
        super().__init__(*a, **kw)
        self.at, self.jump_us, self.n = at, jump_us, 0

    def read(self, timeout=0.0):
        s = super().read(timeout)
        self.n += 1
        return dataclasses.replace(s, t_us=s.t_us + self.jump_us) if self.n > self.at else s


def test_clock_jump_stops_before_the_controller_sees_it(twin_cfg, exp_cfg):
    rig = ClockJump(twin_cfg, LinearCalibration(exp_cfg.cal_v0, exp_cfg.cal_slope), seed=0)
    ctl = Recording(_ctl(exp_cfg))
    summ = run_loop(rig, ctl, make_policy(exp_cfg), exp_cfg, scheme="proposed", duration=1.0, realtime=False)
    assert summ.stop_reason == "clock_jump" and summ.ticks == 20 and rig.board.vented
    assert max(ctl.dts) == pytest.approx(0.005)  # the 2210 s step never reached the controller
    assert "t = 0.095 s (last good sample)" in summ.stop_detail


def test_controller_dt_is_clamped_when_a_step_passes(twin_cfg, exp_cfg):
    # checks loosened so a 0.3 s step passes them: the controller still never sees more than max_dt
    exp = dataclasses.replace(exp_cfg, clock_step_periods=1000.0, max_dt=0.01)
    rig = ClockJump(twin_cfg, LinearCalibration(exp.cal_v0, exp.cal_slope), seed=0, jump_us=300_000)
    ctl = Recording(_ctl(exp))
    summ = run_loop(rig, ctl, make_policy(exp), exp, scheme="proposed", duration=0.5, realtime=False)
    assert summ.stop_reason == "completed"
    assert max(ctl.dts) == 0.01 and summ.dt_clamped_ticks == 1
    assert summ.duration_board_s == pytest.approx(0.5 + 0.3)  # the board's clock says what happened


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT], ids=lambda s: s.name)
def test_stop_signal_stops_vents_and_names_the_signal(twin_cfg, exp_cfg, signum):
    """A real signal under study.common.cli.stop_signals: stop reason interrupted, the signal named, vented."""

    class Signalling(SimRig):
        n = 0

        def read(self, timeout=0.0):
            self.n += 1
            if self.n == 31:
                os.kill(os.getpid(), signum)
                time.sleep(0.05)  # the handler raises here
            return super().read(timeout)

    rig = Signalling(twin_cfg, LinearCalibration(exp_cfg.cal_v0, exp_cfg.cal_slope))
    with stop_signals():
        summ = run_loop(rig, _ctl(exp_cfg), make_policy(exp_cfg), exp_cfg, scheme="proposed", duration=2.0,
                        realtime=False)
    assert summ.stop_reason == "interrupted" and summ.stop_detail == f"signal {signum.name}"
    assert summ.ticks == 30 and rig.board.vented and summ.vent_acknowledged is True


def test_second_signal_during_the_vent_never_skips_it(twin_cfg, exp_cfg):
    """SIGINT stops the loop; a SIGTERM arriving while the rig vents is deferred until the vent and the
    summary are complete (study.common.cli.shielded), then recorded in the detail."""

    class SlowVent(SimRig):
        n = 0

        def read(self, timeout=0.0):
            self.n += 1
            if self.n == 31:
                raise Interrupted(signal.SIGINT)
            return super().read(timeout)

        def vent(self):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)  # the signal arrives mid-vent
            return super().vent()

    rig = SlowVent(twin_cfg, LinearCalibration(exp_cfg.cal_v0, exp_cfg.cal_slope))
    with stop_signals():
        summ = run_loop(rig, _ctl(exp_cfg), make_policy(exp_cfg), exp_cfg, scheme="proposed", duration=2.0,
                        realtime=False)
    assert summ.stop_reason == "interrupted"
    assert summ.stop_detail == "signal SIGINT; signal SIGTERM during the vent"
    assert rig.board.vented and summ.vent_acknowledged is True and summ.ticks == 30
    assert summ.duration_board_s == pytest.approx(0.15)  # the summary was completed after the deferred signal


def test_a_signal_never_splits_a_tick_between_sinks(rig, exp_cfg):
    """SIGTERM inside the first sink's append: the second sink still gets that row, and ticks == rows."""

    class Signalling(Rows):
        def append(self, r):
            super().append(r)
            if len(self.rows) == 50:
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(0.05)  # the handler runs here, mid-tick

    first, second = Signalling(), Rows()
    with stop_signals():
        summ = run_loop(rig, _ctl(exp_cfg), make_policy(exp_cfg), exp_cfg, scheme="proposed", duration=2.0,
                        realtime=False, sinks=(first, second))
    assert summ.stop_reason == "interrupted" and summ.stop_detail == "signal SIGTERM"
    assert len(first.rows) == len(second.rows) == summ.ticks == 50 and rig.board.vented


def test_frozen_flex_stop_keeps_the_adaptive_gain_from_climbing(twin_cfg, exp_cfg):
    """The flex channel freezes at 5 s. Without the monitor the proposed scheme's adaptive gain z ends 20 s
    later well above a healthy run's (the issue: 1.35 -> 5.35); with it the run stops within 0.25 s."""
    from study.experiment.rig.safety import SafetyMonitor

    class Frozen(SimRig):
        n, frozen = 0, None

        def read(self, timeout=0.0):
            s = super().read(timeout)
            self.n += 1
            if self.n > 1000:
                self.frozen = self.frozen or s
                s = dataclasses.replace(s, flex_v=self.frozen.flex_v, angle_rad=self.frozen.angle_rad)
            return s

    class Blind(SafetyMonitor):
        def check(self, s):
            super().check(s)
            return None

    gs = softsmc.load_gain_set("experiment")
    m = twin_cfg.mechanics
    plant = softsmc.PlantParams(m=m.m, L=m.L, kp=m.kp, g=m.g, stiffness=m.stiffness, damping=m.damping,
                                full_gravity=m.full_gravity)

    def run(cls, monitor):
        rows = Rows()
        ctl = DiscreteController("proposed", gs["proposed"], plant, trajectory=softsmc.get_trajectory("experiment"),
                                 limits=softsmc.Limits(p_min=0.0, p_max=exp_cfg.p_max), z0=exp_cfg.z0)
        rig = cls(twin_cfg, LinearCalibration(exp_cfg.cal_v0, exp_cfg.cal_slope), seed=0, p_max_pa=exp_cfg.p_max,
                  p_abort_pa=exp_cfg.pressure_abort)
        summ = run_loop(rig, ctl, make_policy(exp_cfg), exp_cfg, scheme="proposed", duration=25.0, realtime=False,
                        sinks=(rows,), monitor=monitor, twin=twin_cfg)
        return summ, rows.rows

    _, healthy = run(SimRig, None)
    _, blind = run(Frozen, Blind.from_configs(exp_cfg, twin_cfg))
    summ, stopped = run(Frozen, None)
    z5 = stopped[999]["z"]
    assert blind[-1]["z"] > healthy[-1]["z"] + 0.5  # the frozen angle drives the gain up
    assert summ.stop_reason == "flex_frozen" and stopped[-1]["t"] < 5.25
    assert stopped[-1]["z"] - z5 < 0.1
