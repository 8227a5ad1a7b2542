"""Sensor chain of the rig: flex sensor in a voltage divider, MPX5500DP pressure sensor
behind a divider, 12-bit ADC. Forward models (for the twin) and the host-side
inverses (ADC counts -> volts -> physical units).

Parameters and their sources are in ``data/configs/twin.toml``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import numpy as np

from calibration.flex import FlexLaw
from study.settings.experiment import ADC, Flex, PressureSensor


# ---------------------------------------------------------------- flex sensor
@functools.lru_cache(maxsize=8)
def flex_law(flex: Flex) -> FlexLaw:
    """The twin's flex sensor as the shared law (:mod:`calibration.flex`): linear between the datasheet's
    flat and 90 deg resistances, extended to reverse bends."""
    return FlexLaw.linear(flex.r_flat, flex.r_90, flex.r_fixed, flex.v_supply)


def flex_volts(q: float, flex: Flex) -> float:
    """Divider output (V) with the flex sensor on the ground side: V = Vs R/(R + R_fixed)."""
    return float(flex_law(flex).volts(math.degrees(q)))


def flex_angle_exact(v: float, flex: Flex) -> float:
    """Exact inverse of :func:`flex_volts` (rad): the twin's true calibration (for tests and docs)."""
    return math.radians(float(flex_law(flex).inverse(v)))


# ---------------------------------------------------------------- pressure sensor
def mpx_volts(p_gauge: float, ps: PressureSensor) -> float:
    """MPX5500DP output (V) for a gauge pressure (Pa), clipped to its 0..Vs rails, seen through the divider."""
    v = ps.v_supply * (ps.sensitivity * (p_gauge / 1000.0) + ps.offset)
    return min(max(v, 0.0), ps.v_supply) * ps.divider_ratio


def mpx_pressure(v_adc: float, ps: PressureSensor) -> float:
    """Inverse of :func:`mpx_volts`: gauge pressure (Pa) from the ADC-side voltage (V)."""
    v = v_adc / ps.divider_ratio
    return (v / ps.v_supply - ps.offset) / ps.sensitivity * 1000.0


# ---------------------------------------------------------------- ADC
def adc_counts(v: float, adc: ADC, rng: np.random.Generator | None = None) -> int:
    """Quantise a voltage to ADC counts with optional Gaussian noise (noise_lsb rms), clipped to the range."""
    x = v / adc.v_ref * adc.full_scale
    if rng is not None and adc.noise_lsb > 0:
        x += adc.noise_lsb * rng.standard_normal()
    return int(min(max(round(x), 0), adc.full_scale))


def counts_to_volts(counts: int, adc: ADC) -> float:
    return counts * adc.v_ref / adc.full_scale


def pressure_counts_at_or_above(p_pa: float, adc: ADC, ps: PressureSensor) -> int:
    """The smallest ADC reading whose pressure (:func:`mpx_pressure` of its volts) is at or above ``p_pa``
    (``full_scale + 1`` if none): where a board with these constants trips a threshold (protocol v2.1)."""
    lo, hi = 0, adc.full_scale + 1
    while lo < hi:  # the conversion increases with the counts
        mid = (lo + hi) // 2
        if mpx_pressure(counts_to_volts(mid, adc), ps) >= p_pa:
            hi = mid
        else:
            lo = mid + 1
    return lo


# ---------------------------------------------------------------- calibration (volts -> rad)
AngleMap = Callable[[float], float]


class LinearCalibration:
    """The built-in default volts -> angle map: q = slope (v - v0) (rad)."""

    def __init__(self, v0: float, slope: float) -> None:
        self.v0 = float(v0)
        self.slope = float(slope)
        self.description = f"linear default: q = {self.slope:g} rad/V * (v - {self.v0:g} V)"

    def __call__(self, v: float) -> float:
        return self.slope * (v - self.v0)


class FileCalibration:
    """A ``calibration.json`` (``calibration.model.VoltageToAngle``, volts -> deg) wrapped as volts -> rad.

    Out-of-range warnings of the loader are counted rather than printed 200 times a second.
    """

    def __init__(self, path) -> None:
        import warnings

        from study.common.io import StudyError

        try:
            from calibration.model import VoltageToAngle
        except ImportError as exc:  # the calibration package is another area's
            raise StudyError(f"--calibration needs the calibration package ({exc})") from None
        try:
            self.model = VoltageToAngle.load(path)
        except Exception as exc:  # CalibrationError and friends
            raise StudyError(f"cannot load calibration {path}: {exc}") from None
        self._warnings = warnings
        self.out_of_range = 0
        lo, hi = self.model.valid_volts
        self.description = f"{path} (valid {lo:.3f}-{hi:.3f} V)"

    def __call__(self, v: float) -> float:
        with self._warnings.catch_warnings(record=True) as caught:
            self._warnings.simplefilter("always")
            deg = self.model(v)
        if caught:
            self.out_of_range += 1
        return math.radians(float(deg))
