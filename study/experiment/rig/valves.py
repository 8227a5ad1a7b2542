"""From a pressure command to valve action.

The SMC output gives the pressure command p = u/k_p, limited to [0, p_max]. Two
host-side policies turn it into the on/off state of the inflate and exhaust valves
once per loop tick; a third hands the set-point to the board (PRESSURE frame):

- ``hysteresis``: bang-bang on the measured pressure: inflate below p_ref - band,
  exhaust above p_ref + band, both closed in between (hold);
- ``pwm``: duty d = clip((p_ref - p_meas)/full_scale, -1, 1) over a fixed period;
  d > 0 opens the inflate valve for d of the period, d < 0 the exhaust valve;
- ``board``: send ``PressureCommand(p_ref, band)``; the firmware runs the hysteresis
  loop at 1 kHz.
"""

from __future__ import annotations

import math

from study.experiment.rig.interface import PressureCommand, ValveCommand
from study.settings.experiment import ExperimentConfig

HOLD = ValveCommand(False, False)
INFLATE = ValveCommand(True, False)
EXHAUST = ValveCommand(False, True)


def limit_pressure(p: float, p_max: float) -> float:
    """Clamp a pressure command to [0, p_max]; a non-finite command becomes 0 (the loop stops on it)."""
    if not math.isfinite(p):
        return 0.0
    return min(max(p, 0.0), p_max)


class Hysteresis:
    def __init__(self, band: float) -> None:
        self.band = float(band)

    def __call__(self, p_ref: float, p_meas: float) -> ValveCommand:
        if p_meas < p_ref - self.band:
            return INFLATE
        if p_meas > p_ref + self.band:
            return EXHAUST
        return HOLD


class PWM:
    def __init__(self, period_ticks: int, full_scale: float) -> None:
        self.n = max(1, int(period_ticks))
        self.full_scale = float(full_scale)
        self.phase = 0
        self.duty = 0.0

    def __call__(self, p_ref: float, p_meas: float) -> ValveCommand:
        if self.phase == 0:  # the duty is latched once per period
            self.duty = min(max((p_ref - p_meas) / self.full_scale, -1.0), 1.0)
        on = self.phase < round(abs(self.duty) * self.n)
        self.phase = (self.phase + 1) % self.n
        if not on:
            return HOLD
        return INFLATE if self.duty > 0 else EXHAUST


class BoardLoop:
    def __init__(self, band: float) -> None:
        self.band = float(band)

    def __call__(self, p_ref: float, p_meas: float) -> PressureCommand:
        return PressureCommand(p_ref, self.band)


def make_policy(exp: ExperimentConfig, mode: str | None = None):
    """The valve policy named by ``mode`` (default: the config's ``valve_mode``)."""
    mode = mode or exp.valve_mode
    if mode == "hysteresis":
        return Hysteresis(exp.hysteresis_band)
    if mode == "pwm":
        return PWM(round(exp.pwm_period * exp.rate_hz), exp.pwm_full_scale)
    if mode == "board":
        return BoardLoop(exp.hysteresis_band)
    raise ValueError(f"unknown valve mode {mode!r}; valid: hysteresis, pwm, board")
