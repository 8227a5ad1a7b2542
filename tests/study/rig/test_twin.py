"""The twin matches its documented parameters: static curve, step response, chamber filling, sensors."""

import math

import numpy as np
import pytest

from study.experiment.rig import protocol as proto
from study.experiment.rig.sensors import (
    LinearCalibration,
    adc_counts,
    counts_to_volts,
    flex_angle_exact,
    flex_volts,
    mpx_pressure,
    mpx_volts,
)
from study.experiment.rig.twin import Board, Twin, sonic_flow
from tests.tolerances import FORMULA_REL


def _hold(twin, p, seconds):
    twin.p = p
    twin.p_sensed = p
    twin.advance(seconds)  # both valves closed: the chamber holds its pressure


def test_documented_stiffness_arithmetic(twin_cfg):
    tw = Twin(twin_cfg)
    p90 = tw.static_pressure(math.pi / 2)
    assert 30e3 <= p90 <= 50e3  # "a few tens of kPa bend it by about 90 deg"
    assert p90 == pytest.approx(39.86e3, rel=1e-3)  # the number derived in docs/experiment.md
    wn, zeta = tw.small_signal()
    assert wn == pytest.approx(28.5, abs=0.1) and zeta == pytest.approx(0.70, abs=0.01)


@pytest.mark.parametrize("p", [5e3, 20e3, 40e3, 60e3])
def test_static_pressure_angle_curve(twin_cfg, p):
    tw = Twin(twin_cfg)
    _hold(tw, p, 3.0)
    assert tw.q == pytest.approx(tw.static_angle(p), abs=2e-4)
    assert abs(tw.qdot) < 1e-3


def test_step_response_matches_damping_and_frequency(twin_cfg):
    tw = Twin(twin_cfg)
    p = 1000.0  # small step: the linearisation at q = 0 holds
    tw.p = tw.p_sensed = p
    qs = []
    for _ in range(int(1.0 / twin_cfg.dt)):
        tw.substep()
        qs.append(tw.q)
    qs = np.array(qs)
    wn, zeta = tw.small_signal()
    q_final = tw.static_angle(p)
    overshoot = (qs.max() - q_final) / q_final
    t_peak = (np.argmax(qs) + 1) * twin_cfg.dt
    assert overshoot == pytest.approx(math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)), abs=0.01)
    assert t_peak == pytest.approx(math.pi / (wn * math.sqrt(1 - zeta**2)), rel=0.05)


def test_chamber_fill_delay_and_choked_slope(twin_cfg):
    tw = Twin(twin_cfg)
    ch = twin_cfg.chamber
    tw.command_valves(proto.INFLATE)
    n_delay = int(round(ch.valve_delay_on / twin_cfg.dt))
    for _ in range(n_delay):
        tw.substep()
    assert tw.p == 0.0  # nothing before the switching delay
    tw.substep()  # the valve opens at step n_delay: one step of flow
    slope = tw.p / twin_cfg.dt
    choked = (ch.temperature / 293.15) * 1e5 * ch.conductance_si * (ch.p_supply + ch.p_atm) / ch.volume
    assert slope == pytest.approx(choked, rel=0.02)
    tw.advance(3.0)
    assert tw.p == pytest.approx(ch.p_supply, rel=1e-3)  # fills to the supply pressure
    tw.command_valves(proto.EXHAUST)
    tw.advance(3.0)
    assert abs(tw.p) < 50.0  # and exhausts to atmosphere


def test_sonic_flow_regimes():
    c, b = 1e-8, 0.3
    assert sonic_flow(3e5, 0.5e5, c, b) == pytest.approx(c * 3e5)  # choked
    assert sonic_flow(3e5, 3e5, c, b) == 0.0
    assert 0 < sonic_flow(3e5, 2e5, c, b) < c * 3e5
    assert sonic_flow(1e5, 2e5, c, b) == -sonic_flow(2e5, 1e5, c, b)


def test_sensor_models(twin_cfg):
    flex, ps, adc = twin_cfg.flex, twin_cfg.pressure_sensor, twin_cfg.adc
    assert flex_volts(0.0, flex) == pytest.approx(3.3 * 25 / 68)
    for q in (0.0, 0.5, 1.2):
        assert flex_angle_exact(flex_volts(q, flex), flex) == pytest.approx(q)
    # MPX5500DP: 0.2 V at 0 kPa and 4.7 V at 500 kPa before the divider
    assert mpx_volts(0.0, ps) / ps.divider_ratio == pytest.approx(0.2)
    assert mpx_volts(500e3, ps) / ps.divider_ratio == pytest.approx(4.7)
    assert mpx_pressure(mpx_volts(42e3, ps), ps) == pytest.approx(42e3)
    assert mpx_volts(500e3, ps) < adc.v_ref  # the divider keeps it inside the 3.3 V ADC
    assert adc_counts(5.0, adc) == 4095 and adc_counts(-1.0, adc) == 0
    assert counts_to_volts(adc_counts(1.0, adc), adc) == pytest.approx(1.0, abs=adc.v_ref / 4095)


def test_default_linear_calibration_error_is_as_documented(twin_cfg, exp_cfg):
    cal = LinearCalibration(exp_cfg.cal_v0, exp_cfg.cal_slope)
    q = np.linspace(0, 1.3, 200)
    err = np.degrees([cal(flex_volts(x, twin_cfg.flex)) - x for x in q])
    assert abs(err[0]) < 0.01  # exact at rest
    assert np.abs(err).max() < 7.5  # docs: at most 7.4 deg over 0-1.3 rad


def test_adc_noise_is_seeded(twin_cfg):
    a, b = Board(twin_cfg, seed=3), Board(twin_cfg, seed=3)
    assert [a.sample() for _ in range(50)] == [b.sample() for _ in range(50)]


def test_board_pressure_loop_and_watchdog(twin_cfg):
    b = Board(twin_cfg, seed=0)
    b.start(watchdog_ms=100)
    b.set_pressure(30e3, 1e3)
    for _ in range(200):  # 1 s with a host alive every 5 ms
        b.advance(0.005)
        b.host_alive()
    assert b.twin.p == pytest.approx(30e3, abs=6e3)
    b.advance(0.3)  # host silent for 300 ms
    assert b.vented and b.watchdog_fired
    assert b.flags() & proto.FLAG_WATCHDOG and b.flags() & proto.FLAG_VENTED
    b.advance(3.0)
    assert b.twin.p < 1e3  # vented: exhaust open


# ---------------------------------------------------------------- the firmware's state machine (protocol v2)
def test_board_powers_up_vented_and_ignores_commands_until_start(twin_cfg):
    b = Board(twin_cfg, seed=0)
    assert b.state == proto.BoardState.IDLE and b.vented and b.bits == proto.EXHAUST
    b.set_valves(proto.INFLATE)
    b.set_pressure(50e3, 1e3)
    assert b.bits == proto.EXHAUST and b.setpoint is None
    b.start(100, 100e3, 130e3)
    assert b.state == proto.BoardState.RUN and not b.vented
    assert b.bits == proto.EXHAUST and b.flags() == 0  # vented valves, no latch, until the first command
    b.set_valves(proto.INFLATE)
    assert b.bits == proto.INFLATE


def test_board_latches_at_p_abort_on_its_measurement(twin_cfg):
    b = Board(twin_cfg, seed=0)
    b.start(0, 50e3, 60e3)
    b.set_valves(proto.INFLATE)
    peak = 0.0
    for _ in range(400):  # 2 s, the host insisting every 5 ms
        b.advance(0.005)
        b.set_valves(proto.INFLATE)
        peak = max(peak, b.twin.p)
    assert b.state == proto.BoardState.LATCHED and b.bits == proto.EXHAUST
    assert b.flags() & proto.FLAG_OVERPRESSURE and b.flags() & proto.FLAG_VENTED
    assert 60e3 <= peak <= 60e3 + 5e3  # the documented margin
    codes = [c for c, _ in b.events]
    assert codes == [proto.Event.OVERPRESSURE, proto.Event.VENTED]
    assert b.events[0][1] >= 60e3 and b.events[1][1] == proto.VentCause.OVERPRESSURE
    assert b.twin.p < 30e3  # vented ever since


def test_board_without_p_abort_and_with_a_railed_sensor_is_blind(twin_cfg):
    """What the Safety section leaves to the host and the relief valve."""
    for setup in ("ignore", "rail"):
        b = Board(twin_cfg, seed=0)
        b.start(0, 50e3, 60e3)
        if setup == "ignore":
            b.enforce_p_abort = False
        else:
            b.pressure_counts_fault = 0  # 0 V: the board reads -22 kPa
            assert b.measured_pressure() == pytest.approx(-22.2e3, abs=0.1e3)
        b.set_valves(proto.INFLATE)
        b.advance(2.0)
        assert b.state == proto.BoardState.RUN and b.twin.p > 100e3, setup


def test_board_clamps_pressure_setpoints_to_p_max(twin_cfg):
    b = Board(twin_cfg, seed=0)
    b.start(0, 30e3, 60e3)
    b.set_pressure(1e9, 1e3)
    assert b.setpoint == (30e3, 1e3) and b.flags() & proto.FLAG_CLAMPED
    b.advance(1.5)
    assert b.twin.p == pytest.approx(30e3, abs=6e3)
    b.set_pressure(20e3, 1e3)
    assert not b.flags() & proto.FLAG_CLAMPED
    b.clamp_p_max = False
    b.set_pressure(1e9, 1e3)
    assert b.setpoint[0] == 1e9


def test_board_stop_and_watchdog_latch_with_their_causes(twin_cfg):
    b = Board(twin_cfg, seed=0)
    b.start(50, 100e3, 130e3)
    b.set_valves(proto.INFLATE)
    b.advance(0.2)
    assert b.state == proto.BoardState.LATCHED and b.flags() & proto.FLAG_WATCHDOG
    (code, silent_ms), (vcode, cause) = b.events
    assert code == proto.Event.WATCHDOG and 50 < silent_ms <= 52  # ms since the last host frame
    assert (vcode, cause) == (proto.Event.VENTED, proto.VentCause.WATCHDOG)
    b.set_valves(proto.INFLATE)
    assert b.bits == proto.EXHAUST  # latched: ignored
    b.start(50, 100e3, 130e3)
    b.stop()
    assert b.state == proto.BoardState.IDLE and b.vented and b.flags() & proto.FLAG_HOST_VENT


def test_simrig_samples_and_board_limits(twin_cfg, exp_cfg):
    from study.experiment.rig.interface import ValveCommand
    from study.experiment.rig.twin import SimRig

    rig = SimRig(twin_cfg, LinearCalibration(exp_cfg.cal_v0, exp_cfg.cal_slope), seed=0, p_max_pa=40e3,
                 p_abort_pa=45e3)
    rig.start(200)
    samples = []
    for _ in range(300):
        rig.command(ValveCommand(True, False))
        samples.append(rig.read())
    assert [s.seq for s in samples[:3]] == [0, 1, 2] and len({s.payload for s in samples}) > 1
    assert all(math.isnan(s.t_host) for s in samples)  # no host-time checks without a board
    assert samples[-1].flags & proto.FLAG_OVERPRESSURE  # the sim board latches like a v2 firmware
    assert max(s.truth["p_true"] for s in samples) <= 45e3 + 5e3
    assert rig.vent() is True and rig.vent_acknowledged


def test_flex_law_is_the_shared_one_with_the_twin_numbers(twin_cfg):
    # one law (calibration.flex) for the twin and the synthetic calibration sessions; the twin's numbers:
    # R linear between r_flat and r_90 in angle, extended to reverse bends, V = Vs R/(R + R_fixed)
    from calibration.flex import FlexLaw
    from calibration.synth import VoltageLaw
    from study.experiment.rig.sensors import flex_law

    flex = twin_cfg.flex
    assert type(flex_law(flex)) is FlexLaw and type(VoltageLaw().flex) is FlexLaw
    for q in (-0.5, 0.0, 0.3, np.pi / 2, 2.9):
        r = flex.r_flat + (flex.r_90 - flex.r_flat) * q / (np.pi / 2)
        assert flex_volts(q, flex) == pytest.approx(flex.v_supply * r / (r + flex.r_fixed), rel=FORMULA_REL)
    assert flex_volts(np.pi / 2, flex) == pytest.approx(3.3 * 70 / 113, rel=FORMULA_REL)  # 90 deg: r_90
