"""Is a reading a physical setup? The physics of a run, judged against the rig and the plant (issue 21).

A reading can reproduce a printed number for a reason no experiment could share: a pressure the
valves and the supply cannot deliver, an angle at which the inertia M(q) of (36) is negative (the
model's own singularity, |q| > sqrt(504/20) = 5.02 rad), a bend no finger makes. Each run of the
batched evaluator reports its physics (:data:`study.explain.search.PHYSICS`); a run is *physically
plausible* when, throughout,

- its peak pressure |p| stays within the rig's ``p_max`` (``[physics] p_max_Pa`` of the space file;
  default the experiment's 100 kPa, ``data/configs/experiment.toml``),
- M(q) stays positive (no time with M(q) < 0, and the smallest M(q) above 0),
- |q| stays within the actuator's range (``[physics] max_abs_q_rad``; default pi rad: a PneuNet
  finger bends less than half a turn),
- and it did not diverge.

:func:`mechanism` names, per scheme, what makes its printed number appear under a reading.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

#: the physics table of a space file, with its defaults
DEFAULT_P_MAX_PA = 1.0e5
DEFAULT_MAX_ABS_Q_RAD = math.pi


@dataclass(frozen=True)
class Bounds:
    """The limits of a physical setup.

    Attributes
    ----------
    p_max_Pa : the largest pressure the rig delivers (Pa gauge).
    max_abs_q_rad : the largest bend of the actuator (rad).
    source : where the numbers come from.
    """

    p_max_Pa: float = DEFAULT_P_MAX_PA
    max_abs_q_rad: float = DEFAULT_MAX_ABS_Q_RAD
    source: str = "defaults: the experiment's p_max (100 kPa) and half a turn"

    def __post_init__(self) -> None:
        for name in ("p_max_Pa", "max_abs_q_rad"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
                raise ValueError(f"[physics] {name} = {v!r} must be a finite number > 0")


def _get(row: Mapping, key: str) -> float:
    try:
        v = row[key]
    except (KeyError, IndexError):
        return math.nan
    return math.nan if v is None else float(v)


def violations(row: Mapping, bounds: Bounds) -> list[str]:
    """What makes one run (a row of :func:`softsmc.batch.evaluate`) unphysical; empty if nothing does.
    A quantity this version of the library does not compute is not judged."""
    out = []
    if bool(_get(row, "diverged") == 1.0):
        out.append("diverged")
    p = _get(row, "peak_pressure_kPa")
    if math.isfinite(p) and p * 1e3 > bounds.p_max_Pa:
        out.append(f"peak pressure {p:.4g} kPa > p_max {bounds.p_max_Pa / 1e3:g} kPa")
    neg = _get(row, "negative_inertia_s")
    m_min = _get(row, "min_inertia_kgm2")
    if (math.isfinite(neg) and neg > 0) or (math.isfinite(m_min) and m_min <= 0):
        out.append(f"M(q) < 0 for {neg:.3g} s" if math.isfinite(neg) and neg > 0 else "M(q) reaches 0")
    q = _get(row, "max_abs_q_rad")
    if math.isfinite(q) and q > bounds.max_abs_q_rad:
        out.append(f"|q| up to {q:.3g} rad > {bounds.max_abs_q_rad:.3g} rad")
    return out


def plausible(row: Mapping, bounds: Bounds) -> bool:
    """Whether one run is physically plausible (:func:`violations` finds nothing)."""
    return not violations(row, bounds)


def attrs_row(attrs: Mapping[str, object], scheme: str, columns) -> dict:
    """One scheme's physics from a trial's user attributes (``<column>:<scheme>``)."""
    row = {c: attrs.get(f"{c}:{scheme}") for c in columns}
    row["diverged"] = 1.0 if attrs.get(f"diverged:{scheme}") else 0.0
    return row


#: a run's error is a start-up transient when this share of its squared angle error falls in the first
#: STARTUP_S seconds
STARTUP_SHARE = 0.5
STARTUP_S = 2.0
#: an angle RMSE above this (deg) that is not a start-up transient is a run that does not follow q_d
#: (q_d swings 0.8 rad = 46 deg about its mean)
PERSISTENT_DEG = 5.0


def mechanism(run, row: Mapping, bounds: Bounds, noise_sigma: float = 0.0, measured: bool = False) -> str:
    """What makes a run's Table 2 numbers what they are, in a few words.

    ``run`` is the run table (:func:`study.simulation.runs.run_table`: ``t``, ``err_q``), ``row`` its metrics
    (:func:`softsmc.batch.evaluate`), ``noise_sigma`` the measurement noise (rad) and ``measured`` whether
    the angle RMSE is read on the measured angle (A9), where the noise sets a floor.
    """
    if bool(_get(row, "diverged") == 1.0):
        return f"diverged at t = {_get(row, 't_diverged'):.3g} s"
    t = run["t"].to_numpy()
    e2 = run["err_q"].to_numpy() ** 2
    total = float(e2.sum())
    early = float(e2[t < STARTUP_S].sum())
    parts = []
    startup = total > 0 and early / total >= STARTUP_SHARE
    if startup:
        parts.append(f"a start-up transient: {100 * early / total:.0f} % of the squared angle error in the first "
                     f"{STARTUP_S:g} s")
    rmse_deg = _get(row, "rmse_angle_deg")
    if not startup and math.isfinite(rmse_deg) and rmse_deg > PERSISTENT_DEG:
        parts.append("no tracking: the error persists over the run")
    bad = violations(row, bounds)
    if bad:
        parts.append("unphysical: " + ", ".join(bad))
    if measured and noise_sigma > 0 and math.isfinite(rmse_deg) and math.radians(rmse_deg) < 1.5 * noise_sigma:
        parts.append(f"the measurement noise (sigma = {math.degrees(noise_sigma):.3g} deg) sets the angle RMSE")
    return "; ".join(parts) if parts else "tracking: the error is spread over the run, the physics plausible"
