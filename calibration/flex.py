"""The flex-sensor law, stated once: a bend-dependent resistor as the lower leg of a divider.

    R(theta) = r_flat (1 + k1 x + k2 x^2),  x = theta / 90 deg      (Ohm, at least 1 Ohm)
    V(theta) = v_supply R / (R + r_fixed)                            (V)

The digital twin (:mod:`study.experiment.rig.sensors`, numbers in ``data/configs/twin.toml``) uses
it linear between the datasheet's flat and 90-degree resistances (``k2 = 0``, a reverse
bend extrapolated); the synthetic calibration sessions (:mod:`calibration.synth`) use
a quadratic one that reads every reverse bend as flat (``bend_min_deg = 0``), seen
through a play operator. Both are this one class with their own numbers.
It imports only NumPy, so the rig takes it without the rest of the calibration package
(the rig already depends on calibration for its voltage-to-angle maps; calibration
imports nothing of the rig).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: the smallest resistance the law returns (Ohm): a linear extrapolation far into a reverse bend
#: would otherwise go through zero and the divider voltage with it
R_MIN_OHM = 1.0


@dataclass(frozen=True)
class FlexLaw:
    """A flex sensor in a voltage divider.

    Attributes
    ----------
    r_flat : resistance flat, theta = 0 (Ohm).
    k1, k2 : linear and quadratic resistance coefficients in x = theta / 90 deg (dimensionless).
    r_fixed : the divider's fixed resistor, on the supply side (Ohm).
    v_supply : divider supply (V).
    bend_min_deg : bends below it read as this bend (deg); -inf: the law extends to reverse bends.
    """

    r_flat: float
    k1: float
    k2: float
    r_fixed: float
    v_supply: float
    bend_min_deg: float = -math.inf

    def __post_init__(self) -> None:
        for name in ("r_flat", "r_fixed", "v_supply"):
            if not getattr(self, name) > 0:
                raise ValueError(f"FlexLaw: {name} = {getattr(self, name)} must be > 0")
        if self.k1 == 0 and self.k2 == 0:
            raise ValueError("FlexLaw: k1 and k2 are both 0 (the sensor would not respond to bending)")

    @classmethod
    def linear(cls, r_flat: float, r_90: float, r_fixed: float, v_supply: float) -> FlexLaw:
        """The law linear in angle between the flat and the 90-degree resistances (Ohm)."""
        return cls(r_flat=r_flat, k1=(r_90 - r_flat) / r_flat, k2=0.0, r_fixed=r_fixed, v_supply=v_supply)

    def resistance(self, theta_deg):
        """R (Ohm) at bend ``theta_deg`` (deg; a float or an array)."""
        x = np.clip(np.asarray(theta_deg, dtype=float), self.bend_min_deg, None) / 90.0
        return np.maximum(self.r_flat * (1.0 + self.k1 * x + self.k2 * x * x), R_MIN_OHM)

    def volts(self, theta_deg):
        """Noise-free divider voltage (V) at bend ``theta_deg`` (deg)."""
        r = self.resistance(theta_deg)
        return self.v_supply * r / (r + self.r_fixed)

    def inverse(self, volts):
        """The bend (deg) whose noise-free voltage is ``volts`` (V): the inverse of :meth:`volts`."""
        v = np.asarray(volts, dtype=float)
        r = self.r_fixed * v / (self.v_supply - v)
        c = r / self.r_flat - 1.0
        if np.isfinite(self.bend_min_deg):
            xm = self.bend_min_deg / 90.0
            c = np.clip(c, self.k1 * xm + self.k2 * xm * xm, None)
        if self.k2 == 0:
            x = c / self.k1
        else:
            x = (-self.k1 + np.sqrt(self.k1**2 + 4 * self.k2 * c)) / (2 * self.k2)
        return 90.0 * x
