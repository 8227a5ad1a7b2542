"""Safety stops of the control loop on the twin: every one vents, and p never exceeds p_max."""

import dataclasses
import math

import numpy as np
import pytest

import softsmc
from softsmc.runtime import ControlOutput, DiscreteController
from study.rig.interface import PressureCommand, ValveCommand
from study.rig.loop import run_loop
from study.rig.sensors import LinearCalibration
from study.rig.twin import SimRig
from study.rig.valves import PWM, Hysteresis, limit_pressure, make_policy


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
    assert summ.stop_reason == "pressure_abort" and "abort limit 15.0 kPa" in summ.stop_detail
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
    assert summ.interval_mean_us == pytest.approx(5000, rel=0.05)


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
    assert isinstance(make_policy(__import__("study.rig.config", fromlist=["x"]).load_experiment(), "board")(1.0, 0.0),
                      PressureCommand)
