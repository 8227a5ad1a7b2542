"""The host plausibility checks (study.experiment.rig.safety) on hand-built SensorSample streams.

Each faulty stream trips its check at the tick derived by hand in the test (200 Hz,
the shipped experiment.toml and twin.toml); the healthy versions never trip. A
3 s twin run of every scheme in every valve mode completes with the monitor on.
"""

import dataclasses
import math

import pytest

import softsmc
from softsmc.runtime import DiscreteController
from study.experiment.rig import protocol as proto
from study.experiment.rig.interface import PressureCommand, SensorSample, ValveCommand
from study.experiment.rig.loop import STOP_REASONS, run_loop
from study.experiment.rig.safety import SafetyLimits, SafetyMonitor
from study.experiment.rig.sensors import LinearCalibration, mpx_volts
from study.experiment.rig.twin import SimRig, Twin
from study.experiment.rig.valves import make_policy
from tests.tolerances import HAND_REL

PERIOD_US = 5000
HOLD, INFLATE, EXHAUST = 0, proto.INFLATE, proto.EXHAUST
FLAT_V = 1.21324  # the flex divider's flat reading


@pytest.fixture
def mon(exp_cfg, twin_cfg):
    m = SafetyMonitor.from_configs(exp_cfg, twin_cfg)
    m.begin(session=0)
    return m


def sample(k, twin_cfg, *, p=0.0, flex_v=None, valves=HOLD, flags=0, t_us=None, t_host=math.nan, seq=None,
           frames=1, anomalies=(), session=0):
    """Sample k of a 200 Hz stream, with the pressure channel's volts for gauge pressure p.

    The default flex reading is live: the flat reading +- 1 LSB of ADC noise.
    """
    flex_v = FLAT_V + (k % 2) * 3.3 / 4095 if flex_v is None else flex_v
    pv = mpx_volts(p, twin_cfg.pressure_sensor)
    return SensorSample(t_us=k * PERIOD_US if t_us is None else t_us, angle_rad=1.58483 * (flex_v - FLAT_V),
                        pressure_pa=p, flex_v=flex_v, pressure_v=pv, flags=flags, valves=valves,
                        seq=(k + 1 if seq is None else seq) & 0xFFFF, t_host=t_host, frames=frames,
                        anomalies=tuple(anomalies), session=session,
                        payload=f"{k}:{flex_v}:{p}:{flags}:{valves}".encode())


def run(mon, samples, commands=None):
    """Feed the stream as the loop does; (tick, Stop) of the first stop, or (None, None).

    ``commands[k]`` is sent after sample k; by default the valves the next sample echoes.
    """
    if commands is None:
        commands = [nxt.valves for nxt in samples[1:]] + [samples[-1].valves]
    for k, s in enumerate(samples):
        if mon.duplicate(s):
            continue
        stop = mon.check(s)
        if stop is not None:
            assert stop.reason in STOP_REASONS, stop.reason
            return k, stop
        bits = commands[k]
        mon.commanded(bits if isinstance(bits, PressureCommand) else ValveCommand(bool(bits & INFLATE),
                                                                                  bool(bits & EXHAUST)), s.t_us)
    return None, None


# ---------------------------------------------------------------- derived bounds
def test_limits_are_derived_from_the_twin_model(exp_cfg, twin_cfg):
    lim = SafetyLimits.from_configs(exp_cfg, twin_cfg)
    tw = Twin(twin_cfg)
    for p in (0.0, 20e3, 100e3):
        assert lim.inflate_rate(p) == pytest.approx(tw.pressure_rate(p, proto.INFLATE), rel=HAND_REL)
        assert lim.exhaust_rate(p) == pytest.approx(-tw.pressure_rate(p, proto.EXHAUST), rel=HAND_REL)
    assert lim.inflate_rate(100e3) == pytest.approx(175.5e3, rel=1e-3)  # the docstring's numbers
    assert lim.exhaust_rate(10e3) == pytest.approx(54.6e3, rel=1e-3)
    assert lim.dead_time == pytest.approx(0.015 + 0.005 + 0.005)
    assert lim.noise_pa == pytest.approx(3 * 134.2, rel=1e-3)  # 3 LSB of the pressure channel
    assert lim.p_floor == -12500.0 and lim.clock_step_us == 25000.0 and lim.echo_window == pytest.approx(0.065)


# ---------------------------------------------------------------- pressure range
def test_zero_volt_rail_trips_the_floor_at_once(mon, twin_cfg):
    # 0 V at the ADC: (0/5 - 0.04)/0.0018 kPa = -22.2 kPa, below 0 kPa - 12.5 kPa
    ss = [sample(k, twin_cfg) for k in range(10)]
    rail = dataclasses.replace(ss[0], t_us=10 * PERIOD_US, seq=11, pressure_v=0.0, pressure_pa=-22222.2)
    k, stop = run(mon, [*ss, rail])
    assert (k, stop.reason) == (10, "pressure_below_floor") and "-22.2 kPa" in stop.detail


def test_slightly_negative_reading_is_within_the_sensor_accuracy(mon, twin_cfg):
    assert run(mon, [sample(k, twin_cfg, p=-12e3) for k in range(100)]) == (None, None)


def test_abort_limit_is_immediate(mon, twin_cfg):
    ss = [sample(k, twin_cfg, p=131e3 if k >= 5 else 0.0) for k in range(10)]
    k, stop = run(mon, ss)
    assert (k, stop.reason) == (5, "pressure_abort")


def test_reading_above_p_max_beyond_the_grace(mon, twin_cfg):
    # 120 kPa from tick 10: above 105 kPa since t = 50 ms; held > 50 ms first at tick 21 (55 ms)
    ss = [sample(k, twin_cfg, p=120e3 if k >= 10 else 90e3) for k in range(40)]
    k, stop = run(mon, ss)
    assert (k, stop.reason) == (21, "overpressure") and "120.0 kPa" in stop.detail


def test_overshoot_inside_margin_or_grace_never_trips(mon, twin_cfg):
    # 104 kPa (inside the 5 kPa margin) for 1 s, then 10 ticks (45 ms held) at 110 kPa, then back
    ss = [sample(k, twin_cfg, p=104e3 if k < 200 or k >= 210 else 110e3) for k in range(300)]
    assert run(mon, ss) == (None, None)


# ---------------------------------------------------------------- pressure response
def _ramp(k0, rate):
    return lambda k: max(0.0, (k - k0) * PERIOD_US * 1e-6 * rate)


@pytest.mark.parametrize("valve", ["inflate", "exhaust"])
def test_frozen_pressure_with_an_open_valve_trips(mon, twin_cfg, exp_cfg, valve):
    # open from sample 0: after sample k the valve was open k x 5 ms; the dead time is 15 + 5 + 5 ms
    # and response_time 50 ms, so the first check is at k = 15 (75 ms); required then:
    # r(p)/4 x 50 ms - 0.4 kPa = 2.6 kPa (inflate at 20 kPa) or 1.2 kPa (exhaust at 50 kPa): both > 0 = moved
    bits, p = (INFLATE, 20e3) if valve == "inflate" else (EXHAUST, 50e3)
    k, stop = run(mon, [sample(k, twin_cfg, p=p, valves=bits) for k in range(40)])
    assert (k, stop.reason) == (15, "pressure_unresponsive")
    assert f"the {valve} valve was open for 75 ms" in stop.detail


def test_healthy_filling_and_exhaust_never_trip(mon, twin_cfg):
    lim = mon.limits
    # at 1/3 of the model's slowest rate (the check allows down to 1/4): fill 0 -> 100 kPa, then exhaust
    fill = lim.inflate_rate(100e3) / 3
    ss, p = [], 0.0
    for k in range(400):
        bits = INFLATE if p < 100e3 and k < 200 else EXHAUST
        ss.append(sample(k, twin_cfg, p=p, valves=bits))
        p = p + fill * 0.005 if bits == INFLATE else max(0.0, p - lim.exhaust_rate(max(p, 1e3)) / 3 * 0.005)
    assert run(mon, ss) == (None, None)


def test_exhaust_below_the_check_threshold_is_not_checked(mon, twin_cfg):
    # the exhaust flow vanishes at 0 kPa: a reading held at 8 kPa (< 10 kPa) with the exhaust open is plausible
    assert run(mon, [sample(k, twin_cfg, p=8e3, valves=EXHAUST) for k in range(200)]) == (None, None)


def test_pwm_train_accumulates_open_time(mon, twin_cfg):
    # inflate open in samples k % 8 in (0, 1): intervals after k = 0, 1, 8, 9, ...; 75 ms = 15 intervals,
    # the 15th is after k = 56, so the check first runs, and trips, at sample 57
    ss = [sample(k, twin_cfg, p=30e3, valves=INFLATE if k % 8 in (0, 1) else HOLD) for k in range(100)]
    k, stop = run(mon, ss)
    assert (k, stop.reason) == (57, "pressure_unresponsive")


def test_board_mode_uses_the_valve_echo(mon, twin_cfg):
    # PRESSURE commands: the board decides the valves; the echo says inflate, the reading stays at 20 kPa
    cmds = [PressureCommand(60e3, 1e3)] * 40
    ss = [sample(k, twin_cfg, p=20e3, valves=INFLATE, flags=proto.FLAG_PRESSURE_LOOP) for k in range(40)]
    k, stop = run(mon, ss, cmds)
    assert (k, stop.reason) == (15, "pressure_unresponsive")


# ---------------------------------------------------------------- flex
def test_frozen_flex_while_pressure_moves(mon, twin_cfg):
    # flex bit-identical from tick 10 while p ramps 0.5 kPa/tick: held 5(k-10) ms > 100 ms from k = 31,
    # pressure moved 0.5(k-10) kPa > 1.5 kPa from k = 14: trips at 31
    ss = [sample(k, twin_cfg, p=500.0 * k, flex_v=FLAT_V + (0.001 * k if k < 10 else 0.010)) for k in range(60)]
    k, stop = run(mon, ss)
    assert (k, stop.reason) == (31, "flex_frozen")


def test_live_flex_at_constant_pressure_is_fine(mon, twin_cfg):
    assert run(mon, [sample(k, twin_cfg, p=3e3) for k in range(400)]) == (None, None)


def test_frozen_flex_at_noisy_constant_pressure(mon, twin_cfg):
    # the pressure reading only wobbles by 2 LSB (0.27 kPa < 1.5 kPa): the time-only bound trips,
    # held 5(k - 10) ms > 1 s first at k = 211
    lsb = 134.2
    ss = [sample(k, twin_cfg, p=3e3 + lsb * (k % 3), flex_v=FLAT_V + (0.0 if k >= 10 else 0.001 * k))
          for k in range(300)]
    k, stop = run(mon, ss)
    assert (k, stop.reason) == (211, "flex_frozen") and "> 1000 ms" in stop.detail


# ---------------------------------------------------------------- clock
def test_clock_backstep(mon, twin_cfg):
    ss = [sample(k, twin_cfg, t_us=k * PERIOD_US - (1_000_000 if k >= 250 else 0)) for k in range(300)]
    k, stop = run(mon, ss)
    assert (k, stop.reason) == (250, "clock_backwards")


def test_equal_timestamp_is_not_increasing(mon, twin_cfg):
    ss = [sample(k, twin_cfg, t_us=min(k, 5) * PERIOD_US) for k in range(10)]
    k, stop = run(mon, ss)
    assert (k, stop.reason) == (6, "clock_backwards")


@pytest.mark.parametrize(("extra_periods", "trips"), [(4, False), (6, True)])
def test_clock_step_without_host_clock(mon, twin_cfg, extra_periods, trips):
    # without t_host (sim, replay): a step of more than 5 periods is a jump
    ss = [sample(k, twin_cfg, t_us=(k + (extra_periods - 1 if k >= 10 else 0)) * PERIOD_US) for k in range(30)]
    k, stop = run(mon, ss)
    assert (k, stop and stop.reason) == ((10, "clock_jump") if trips else (None, None))


def test_clock_jump_against_host_time(mon, twin_cfg):
    # host receipt every 5 ms; the board clock steps 35 ms at tick 10: it gained 30 ms > 25 ms on the host
    ss = [sample(k, twin_cfg, t_us=k * PERIOD_US + (30_000 if k >= 10 else 0), t_host=k * 0.005) for k in range(20)]
    k, stop = run(mon, ss)
    assert (k, stop.reason) == (10, "clock_jump") and "gained 30.0 ms" in stop.detail


def test_host_stall_and_late_reads_are_not_clock_jumps(mon, twin_cfg):
    # a 40 ms host stall (8 frames piled up, board and host both step 40 ms), and a read 20 ms late
    ss, t = [], 0
    for k in range(150):
        step = 8 if k == 50 else 1
        t += step * PERIOD_US
        late = 0.020 if k == 80 else 0.0
        ss.append(sample(k, twin_cfg, t_us=t, t_host=t * 1e-6 + late + 0.002, frames=step))
    assert run(mon, ss) == (None, None)


def test_controller_dt_is_clamped(mon):
    assert mon.controller_dt(0.005) == 0.005
    assert mon.controller_dt(2210.0) == mon.limits.max_dt == 0.025
    assert mon.controller_dt(0.0) == 0.005 and mon.controller_dt(-1.0) == 0.005
    assert mon.counters()["dt_clamped"] == 1


# ---------------------------------------------------------------- stream rate
def test_ten_times_the_rate(mon, twin_cfg):
    # 10 frames per 5 ms of host time = 2000 Hz: the window fills on its 100 frames (0.5 s x 200 Hz) at
    # sample 10, 50 ms after sample 0 (a stream-paced loop would otherwise finish its ticks early)
    ss = [sample(k, twin_cfg, t_us=k * PERIOD_US, t_host=k * 0.005, frames=10) for k in range(150)]
    k, stop = run(mon, ss)
    assert (k, stop.reason) == (10, "stream_rate") and "2000 Hz" in stop.detail


def test_a_fifth_of_the_rate(mon, twin_cfg):
    # one frame per 25 ms: 40 Hz; 0.5 s of host time at sample 20
    ss = [sample(k, twin_cfg, t_us=k * 25_000, t_host=k * 0.025) for k in range(40)]
    k, stop = run(mon, ss)
    assert (k, stop.reason) == (20, "stream_rate")


def test_board_clock_slower_than_the_host(mon, twin_cfg):
    # right frame rate, but the board clock advances 3.5 ms per 5 ms of host time: ratio 0.7 at sample 100
    ss = [sample(k, twin_cfg, t_us=k * 3500, t_host=k * 0.005) for k in range(150)]
    k, stop = run(mon, ss)
    assert (k, stop.reason) == (100, "clock_drift")


def test_healthy_rate_with_jitter(mon, twin_cfg):
    jit = [0.0, 0.0015, -0.001, 0.0005]
    ss = [sample(k, twin_cfg, t_us=k * PERIOD_US, t_host=0.01 + k * 0.005 + jit[k % 4] + 0.001) for k in range(400)]
    assert run(mon, ss) == (None, None)


# ---------------------------------------------------------------- board flags and echo
@pytest.mark.parametrize(("flags", "reason"), [
    (proto.FLAG_VENTED, "board_vented"),
    (proto.FLAG_VENTED | proto.FLAG_WATCHDOG, "board_watchdog"),
    (proto.FLAG_VENTED | proto.FLAG_OVERPRESSURE, "board_overpressure"),
    (proto.FLAG_ADC_FAULT, "board_adc_fault"),
])
def test_board_flags(mon, twin_cfg, flags, reason):
    ss = [sample(k, twin_cfg, flags=flags if k >= 5 else 0) for k in range(10)]
    k, stop = run(mon, ss)
    assert (k, stop.reason) == (5, reason)


def test_vented_flag_after_the_host_vented_is_expected(mon, twin_cfg):
    mon.vented()
    assert run(mon, [sample(k, twin_cfg, flags=proto.FLAG_VENTED, valves=EXHAUST) for k in range(10)]) == (None, None)


def test_valve_echo_contradicting_the_commands(mon, twin_cfg):
    # the host commands hold throughout; the board drives the inflate valve from tick 10
    ss = [sample(k, twin_cfg, valves=INFLATE if k >= 10 else HOLD) for k in range(20)]
    k, stop = run(mon, ss, commands=[HOLD] * 20)
    assert (k, stop.reason) == (10, "board_mismatch") and "inflate valve open" in stop.detail


def test_valve_echo_lagging_by_the_valve_delay_is_fine(mon, twin_cfg):
    # inflate commanded at ticks 10-19, echoed 3 ticks (15 ms) later; the reading rises as it should
    cmds = [INFLATE if 10 <= k < 20 else HOLD for k in range(60)]
    ss = [sample(k, twin_cfg, valves=cmds[k - 3] if k >= 3 else HOLD, p=max(0, min(k - 13, 10)) * 1e3)
          for k in range(60)]
    assert run(mon, ss, cmds) == (None, None)


def test_pressure_loop_flag_must_follow_the_mode(mon, twin_cfg):
    cmds = [PressureCommand(10e3, 1e3)] * 30
    ss = [sample(k, twin_cfg, p=10e3, flags=proto.FLAG_PRESSURE_LOOP if k < 20 else 0) for k in range(30)]
    k, stop = run(mon, ss, cmds)
    assert (k, stop.reason) == (20, "board_mismatch") and "pressure loop is off" in stop.detail


# ---------------------------------------------------------------- SEQ and session
def test_repeated_seq_with_new_data(mon, twin_cfg):
    ss = [sample(k, twin_cfg, p=1e3 * k) for k in range(10)]
    ss[6] = dataclasses.replace(ss[6], seq=ss[5].seq)  # SEQ of tick 5 again, with tick 6's data
    k, stop = run(mon, ss)
    assert (k, stop.reason) == (6, "seq_conflict")


def test_backend_anomalies(mon, twin_cfg):
    a = proto.Anomaly("seq_changed", 7, 0, "SEQ 7 received again with different data")
    assert run(mon, [sample(0, twin_cfg), sample(1, twin_cfg, anomalies=[a])])[1].reason == "seq_conflict"
    mon.begin()
    b = proto.Anomaly("seq_backward", 3, 0, "SEQ went back from 4 to 3")
    assert run(mon, [sample(0, twin_cfg), sample(1, twin_cfg, anomalies=[b])])[1].reason == "seq_reorder"
    mon.begin()
    gap = proto.Anomaly("seq_gap", 9, 0, "2 frame(s) missing before SEQ 9")
    assert run(mon, [sample(0, twin_cfg), sample(1, twin_cfg, anomalies=[gap])]) == (None, None)
    assert mon.counters()["seq_gaps"] == 2


def test_exact_duplicate_is_dropped_not_stepped(mon, twin_cfg):
    ss = [sample(k, twin_cfg) for k in range(5)]
    ss.insert(3, ss[2])
    assert run(mon, ss) == (None, None)
    assert mon.counters()["duplicates"] == 1


def test_sample_of_another_session_is_refused(mon, twin_cfg):
    mon.begin(session=5)
    k, stop = run(mon, [sample(0, twin_cfg, session=5), sample(1, twin_cfg, session=6)])
    assert (k, stop.reason) == (1, "foreign_session")


# ---------------------------------------------------------------- the healthy twin
def _controller(exp, twin, scheme):
    gs = softsmc.load_gain_set("experiment")
    m = twin.mechanics  # the "twin" controller model: it actually moves the pressure on the twin
    plant = softsmc.PlantParams(m=m.m, L=m.L, kp=m.kp, g=m.g, stiffness=m.stiffness, damping=m.damping,
                                full_gravity=m.full_gravity)
    return DiscreteController(scheme, gs[scheme], plant, trajectory=softsmc.get_trajectory("experiment"),
                              limits=softsmc.Limits(p_min=0.0, p_max=exp.p_max), z0=exp.z0)


@pytest.mark.parametrize("mode", ["hysteresis", "pwm", "board"])
@pytest.mark.parametrize("scheme", softsmc.SCHEME_NAMES)
def test_healthy_twin_never_trips(exp_cfg, twin_cfg, scheme, mode):
    exp = dataclasses.replace(exp_cfg, valve_mode=mode)
    rig = SimRig(twin_cfg, LinearCalibration(exp.cal_v0, exp.cal_slope), seed=0, p_max_pa=exp.p_max,
                 p_abort_pa=exp.pressure_abort)
    summ = run_loop(rig, _controller(exp, twin_cfg, scheme), make_policy(exp), exp, scheme=scheme, duration=3.0,
                    realtime=False, twin=twin_cfg)
    assert summ.stop_reason == "completed", summ.stop_detail
    # the pressure-response check ran and kept a wide margin (observed change / required change)
    margins = [m for m in (summ.response_margin_inflate, summ.response_margin_exhaust) if math.isfinite(m)]
    assert all(m > 2.0 for m in margins), margins


class Square:
    """A controller stand-in: pressure steps between lo and hi every ``half`` seconds (exercises both valves)."""

    def __init__(self, lo, hi, half):
        self.lo, self.hi, self.half = lo, hi, half
        self.state = [0.0] * 6

    def step(self, t, q, dt):
        from softsmc.runtime import ControlOutput

        p = self.hi if int(t / self.half) % 2 == 0 else self.lo
        return ControlOutput(p=p, u=0.0, tau=0.0, diag=dict.fromkeys(("qd", "qd_dot", "qd_ddot", "e1", "e2hat", "s"),
                                                                    0.0))


@pytest.mark.parametrize("mode", ["hysteresis", "pwm", "board"])
@pytest.mark.parametrize(("lo", "hi", "half"), [(0.0, 100e3, 0.5), (20e3, 100e3, 0.2), (0.0, 30e3, 0.3)])
def test_healthy_twin_pressure_steps_keep_a_wide_margin(exp_cfg, twin_cfg, mode, lo, hi, half):
    """Full-range steps: both valves open long enough for the response check; it keeps > 3x margin."""
    exp = dataclasses.replace(exp_cfg, valve_mode=mode)
    rig = SimRig(twin_cfg, LinearCalibration(exp.cal_v0, exp.cal_slope), seed=0, p_max_pa=exp.p_max,
                 p_abort_pa=exp.pressure_abort)
    summ = run_loop(rig, Square(lo, hi, half), make_policy(exp), exp, scheme="square", duration=2.0,
                    realtime=False, twin=twin_cfg)
    assert summ.stop_reason == "completed", summ.stop_detail
    assert summ.response_margin_inflate > 3.0 and summ.response_margin_exhaust > 3.0


# ---------------------------------------------------------------- settings: bounds and unknown keys
def _edited(tmp_path, name, old, new):
    from study.settings.experiment import configs_dir

    text = (configs_dir() / name).read_text()
    assert old in text, old
    path = tmp_path / name
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize(("old", "new", "message"), [
    ("max_dt = 0.025", "max_dt = 0.001", "[safety].max_dt = 0.001 must be in [1/rate_hz = 0.005, 1] s"),
    ("rate_tolerance = 0.2", "rate_tolerance = 1.5", "[safety].rate_tolerance = 1.5 must be in (0, 1)"),
    ("p_max_grace = 0.05", "p_max_grace = -1.0", "[safety].p_max_grace = -1.0 must be >= 0 s"),
    ("p_max_margin = 5000.0", "p_max_margin = 40000.0", "[safety].p_max_margin = 40000.0 must be in [0, "
                                                         "pressure_abort - p_max = 30000) Pa"),
    ("watchdog_ms = 100", "watchdog_ms = 0", "[safety].watchdog_ms = 0 must be in [1, 65535] ms"),
    ("flex_frozen_time_max = 1.0", "flex_frozen_time_max = 0.05", "[safety].flex_frozen_time_max = 0.05 must be"),
    ("p_max = 100000.0", 'p_max = "100 kPa"', "[pressure].p_max must be a number, got '100 kPa'"),
    ("crc_error_limit = 20", "crc_error_limit = 2.5", "[safety].crc_error_limit must be an integer, got 2.5"),
    ("echo_grace = 0.05", "echo_grace = 0.05\nresponse_tim = 0.05", "[safety]: unknown key 'response_tim'"),
    ("[logging]", "[loging]", "unknown table 'loging'"),
    ("max_dt = 0.025", "", "[safety]: missing key 'max_dt'"),
])
def test_experiment_settings_are_validated(tmp_path, old, new, message):
    from study.common.io import StudyError
    from study.settings.experiment import load_experiment

    path = _edited(tmp_path, "experiment.toml", old, new)
    with pytest.raises(StudyError) as exc:
        load_experiment(path)
    text = str(exc.value)
    assert message in text and str(path) in text and "\n" not in text


@pytest.mark.parametrize(("old", "new", "message"), [
    ("volume = 2.0e-5", "volume = 2.0e-5\nvolumes = 1.0", "[chamber]: unknown key 'volumes'"),
    ("seed = 12345", "seed = 12345\nsubsteps = 2", "[integration]: unknown key 'substeps'"),
    ("[adc]", "[adc2]", "unknown table 'adc2'"),
    ("bits = 12", "bits = 12.5", "[adc].bits must be an integer, got 12.5"),
    ("full_gravity = true", "full_gravity = 1", "[mechanics].full_gravity must be true or false"),
])
def test_twin_settings_refuse_unknown_keys(tmp_path, old, new, message):
    from study.common.io import StudyError
    from study.settings.experiment import load_twin

    path = _edited(tmp_path, "twin.toml", old, new)
    with pytest.raises(StudyError) as exc:
        load_twin(path)
    assert message in str(exc.value) and str(path) in str(exc.value)


def test_shipped_settings_load(exp_cfg, twin_cfg):
    assert exp_cfg.max_dt == 0.025 and exp_cfg.flex_frozen_dp == 1500.0 and exp_cfg.rate_window == 0.5
    assert twin_cfg.chamber.p_supply == 150000.0


def test_commands_not_reaching_the_board(mon, twin_cfg):
    # command k is host SEQ k, sent after sample k (t = 5k ms); the board's ack_seq sticks at 5. The ack
    # window is max(65 ms echo window, 100 ms watchdog) = 20 ticks: at sample j the command in force since
    # then is j - 20, first > 5 at j = 26
    for j in range(40):
        s = dataclasses.replace(sample(j, twin_cfg), ack_seq=min(j, 5))
        stop = mon.check(s)
        if stop is not None:
            break
        mon.commanded(ValveCommand(False, False), s.t_us, seq=j)
    assert (j, stop.reason) == (26, "board_mismatch") and "acknowledges host SEQ 5 only" in stop.detail


def _acked_stream(mon, twin_cfg, cmds, lag, echo_of=None):
    """Commands ``cmds[k]`` (bits) sent as SEQ k + 1 after sample k (SEQ 0 is START); sample j acks command
    j - lag and echoes ``echo_of(acked)`` (default: its bits; the vented valves before the first); the reading
    rises while the echo inflates."""
    mon.begin(numbered=True)
    p = 0.0
    for j in range(len(cmds)):
        acked = j - lag
        bits = (cmds[acked] if acked >= 0 else EXHAUST) if echo_of is None else echo_of(acked)
        s = dataclasses.replace(sample(j, twin_cfg, p=p, valves=bits), ack_seq=acked + 1 if acked >= 0 else 0)
        stop = mon.check(s)
        if stop is not None:
            return j, stop
        p += 1000.0 if bits == INFLATE else 0.0
        mon.commanded(ValveCommand(bool(cmds[j] & INFLATE), bool(cmds[j] & EXHAUST)), s.t_us, seq=j + 1)
    return None, None


def test_echo_must_be_the_acknowledged_command(mon, twin_cfg):
    # the board acks command j - 1 (inflate from command 10 = SEQ 11 on) but drives hold: contradiction at 11
    cmds = [INFLATE if k >= 10 else HOLD for k in range(30)]
    k, stop = _acked_stream(mon, twin_cfg, cmds, lag=1, echo_of=lambda acked: HOLD if acked >= 0 else EXHAUST)
    assert (k, stop.reason) == (11, "board_mismatch") and "host SEQ 11, which the board acknowledges" in stop.detail


def test_late_but_consistent_board_is_not_a_mismatch(mon, twin_cfg):
    # commands reach the board 16 ticks (80 ms) late, inside the 100 ms ack window: its echo matches what it
    # acknowledges; a pure time window (65 ms) would have called the inflate echo of samples 33-35 wrong
    cmds = [INFLATE if k < 20 else HOLD for k in range(60)]
    assert _acked_stream(mon, twin_cfg, cmds, lag=16) == (None, None)


def test_replay_echo_is_not_checked_against_this_runs_commands(mon, twin_cfg):
    # a replay's echo answers the recorded run: commands computed now (another calibration) may differ
    mon.begin(commands_reach_board=False)
    ss = [sample(k, twin_cfg, valves=INFLATE if k >= 10 else HOLD, p=2e3 * max(0, k - 10)) for k in range(30)]
    assert run(mon, ss, commands=[HOLD] * 30) == (None, None)


def test_every_stop_reason_is_listed_and_documented():
    """Each reason the monitor or a backend can stop with has a one-line meaning, and each check of the
    monitor is described in the module's "Host safety checks" section."""
    import inspect
    import re

    from study.experiment.rig import interface, safety

    src = inspect.getsource(safety)
    reasons = set(re.findall(r'Stop\("([a-z_]+)"', src))
    assert len(reasons) == 18
    doc = safety.__doc__
    for r in reasons:
        assert r in STOP_REASONS and STOP_REASONS[r], r
        assert f"``{r}``" in doc, r
    for cls in (interface.RigError, *interface.RigError.__subclasses__(), interface.StartError,
                *interface.StartError.__subclasses__()):
        assert cls.reason in STOP_REASONS, cls


def test_supply_below_p_max_is_refused(exp_cfg, twin_cfg):
    from study.common.io import StudyError

    low = dataclasses.replace(twin_cfg, chamber=dataclasses.replace(twin_cfg.chamber, p_supply=90e3))
    with pytest.raises(StudyError, match=r"\[chamber\].p_supply = 90000 Pa must exceed .*\[pressure\].p_max"):
        SafetyLimits.from_configs(exp_cfg, low)
