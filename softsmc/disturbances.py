"""Lumped disturbance d(t) = A sin(w t + phase) + bias + step * 1[t >= t_step].

A1: the paper's "d0 = sin(t)" is applied in the acceleration channel by default
(d1 = sin t rad/s^2, i.e. d0 = M(q) sin t), because with M ~ 2e-5 kg m^2 a torque
of 1 N m would be 5e4 rad/s^2. ``channel="torque"`` applies d as d0 in N m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from softsmc._jit import kernel
from softsmc.elementary import sin

CHANNELS = {"acceleration": 0, "torque": 1}


@dataclass(frozen=True)
class Disturbance:
    """Disturbance signal and the channel it enters.

    Attributes
    ----------
    amplitude : sine amplitude (rad/s^2 in the acceleration channel, N m in the torque channel).
    frequency : sine angular frequency (rad/s).
    phase : sine phase (rad).
    bias : constant offset (same unit as amplitude).
    step : step height (same unit as amplitude), applied from ``step_time`` on.
    step_time : time of the step (s).
    channel : "acceleration" (d1 of (5), A1 reference) or "torque" (d0 of (1)).
    """

    amplitude: float = 1.0
    frequency: float = 1.0
    phase: float = 0.0
    bias: float = 0.0
    step: float = 0.0
    step_time: float = 0.0
    channel: str = "acceleration"

    def __post_init__(self) -> None:
        if self.channel not in CHANNELS:
            raise ValueError(f"disturbance channel {self.channel!r} unknown; valid: {sorted(CHANNELS)}")
        for name in ("amplitude", "frequency", "phase", "bias", "step", "step_time"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"disturbance {name} must be finite")

    @classmethod
    def none(cls) -> Disturbance:
        return cls(amplitude=0.0)


@kernel
def disturbance(
    t: float, amplitude: float, frequency: float, phase: float, bias: float, step: float, step_time: float
) -> float:
    """Value of the disturbance signal at time t."""
    d = amplitude * sin(frequency * t + phase) + bias  # softsmc.elementary.sin (not libm: vectorises)
    if step != 0.0 and t >= step_time:
        d += step
    return d
