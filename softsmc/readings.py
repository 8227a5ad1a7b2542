"""Metric readings: the definitions behind Table 2 that the paper leaves open, as switchable assumptions.

Each :class:`Reading` is one assumption id of docs/reproduction.md (A6, A9, A10, A11) with its
readings, the reference one first. This is the one registry of them: the study's ``[metrics]``
section (:mod:`study.settings.simulation`), ``simulate --variant A9=measured``, the sensitivity
alternatives and :class:`softsmc.batch.Run`'s checks all read it. The reference readings are the
definitions the package has always used, so choosing them changes no number.

- A6 ``reaching``: the reaching time of Table 2 (:func:`softsmc.metrics.reaching_time`).
- A9 ``angle_rmse``: the angle RMSE (37) over the true angle q or the measured one (noise added).
- A10 ``velocity_rmse``: the velocity RMSE (37) over the true q' or the observer's estimate q̂2.
- A11 ``divergence``: when a run ends as diverged. Carried by the divergence bounds of
  :class:`softsmc.Limits` (:func:`divergence_limits`), so the loops need no branch for it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from softsmc.params import Limits
from softsmc.plant import Q_SINGULAR

__all__ = ["Reading", "READINGS", "BY_KEY", "check_reading", "divergence_bounds", "divergence_limits"]


@dataclass(frozen=True)
class Reading:
    """One open definition: assumption id, the ``[metrics]`` key (and :class:`softsmc.batch.Run` field
    for the metric ones), a title, its readings (name -> meaning; the first is the reference) and
    whether a reading changes the runs themselves (``simulates``) or only the metrics read from them."""

    id: str
    key: str
    title: str
    choices: dict[str, str]
    simulates: bool = False

    @property
    def reference(self) -> str:
        return next(iter(self.choices))

    def doc(self) -> str:
        """One line: the title and every reading."""
        return f"{self.id} {self.title}: " + "; ".join(f"{k} = {v}" for k, v in self.choices.items())


READINGS: dict[str, Reading] = {
    r.id: r
    for r in (
        Reading("A6", "reaching", "reaching time",
                {"relative": "first time after which |s| stays within reaching_tol x |s(0)|",
                 "absolute": "first time after which |s| stays within reaching_tol (the unit of s)",
                 "zero-crossing": "first recorded sample at which s has changed sign from s(0) or is 0 "
                                  "(0 if s(0) = 0; NaN if never)"}),
        Reading("A9", "angle_rmse", "angle RMSE (37)",
                {"true": "q_d - q, the true angle",
                 "measured": "q_d - q_meas, the measured angle (measurement noise included)"}),
        Reading("A10", "velocity_rmse", "velocity RMSE (37)",
                {"true": "q_d' - q', the true velocity",
                 "observer": "q_d' - qh2, the observer's velocity estimate"}),
        Reading("A11", "divergence", "when a run counts as diverged",
                {"bound": "|q| > limits.q_bound (4.5 rad) or |q'| > limits.qdot_bound, or a non-finite value",
                 "inertia": f"only once M(q) of (36) is negative, |q| > {Q_SINGULAR:.4f} rad, or a non-finite value",
                 "never": "only a non-finite value ends the run"},
                simulates=True),
    )
}  # fmt: skip

#: the readings by their ``[metrics]`` key
BY_KEY: dict[str, Reading] = {r.key: r for r in READINGS.values()}


def check_reading(key: str, value: object, where: str = "") -> str:
    """``value`` if it is a reading of ``key``, else a one-line ValueError naming the key and the valid readings."""
    r = BY_KEY[key]
    if value not in r.choices:
        raise ValueError(f"{where}{key} = {value!r} is not a reading of {r.id} ({r.title}); "
                         f"valid: {list(r.choices)}")
    return str(value)


def divergence_bounds(reading: str) -> tuple[float, float] | None:
    """(q_bound rad, qdot_bound rad/s) of an A11 reading; None for "bound" (the limits' own bounds)."""
    check_reading("divergence", reading)
    if reading == "bound":
        return None
    return (Q_SINGULAR if reading == "inertia" else math.inf), math.inf


def divergence_limits(reading: str, limits: Limits | None = None) -> Limits:
    """``limits`` (default :class:`Limits`) with the divergence bounds of A11 reading ``reading``: unchanged for
    "bound"; q_bound = the zero of M(q) and no velocity bound for "inertia"; no bounds for "never"."""
    lim = limits or Limits()
    bounds = divergence_bounds(reading)
    return lim if bounds is None else replace(lim, q_bound=bounds[0], qdot_bound=bounds[1])
