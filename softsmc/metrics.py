"""Metrics of Table 2: RMSE (37), reaching time (A6: two bands or the zero crossing), chattering (total variation
of u per second), and the continuity and singularity indicators computed from data by step refinement (A7).

None of these knows about schemes: they take arrays (or the statistics of a
:class:`~softsmc.simulation.Result`) and apply one definition to every scheme.
"""

from __future__ import annotations

import math

import numpy as np

from softsmc import core


def rmse(x_desired, x) -> float:
    """Root-mean-square error (37): sqrt(mean((x_d - x)^2)); NaN for an empty series."""
    xd = np.asarray(x_desired, dtype=float)
    xx = np.asarray(x, dtype=float)
    if xd.shape != xx.shape:
        raise ValueError(f"rmse: shapes differ, {xd.shape} vs {xx.shape}")
    if xd.size == 0:
        return math.nan
    return float(np.sqrt(np.mean((xd - xx) ** 2)))


def tracking_rmse(df) -> tuple[float, float]:
    """(RMSE of angle in deg, RMSE of velocity in deg/s) of a result table, by (37)."""
    return (
        math.degrees(rmse(df["qd"].to_numpy(), df["q"].to_numpy())),
        math.degrees(rmse(df["qd_dot"].to_numpy(), df["qdot"].to_numpy())),
    )


#: the readings of the reaching time (A6, :data:`softsmc.readings.READINGS`): two bands and the zero crossing
REACHING_MODES = ("relative", "absolute", "zero-crossing")


def reaching_time(t, s, tol: float, *, mode: str = "relative") -> float:
    """Reaching time (A6) in one of its readings.

    Parameters
    ----------
    t, s : sample times (s) and surface values.
    tol : the tolerance of the two bands (ignored by "zero-crossing", but checked).
    mode : "relative": the first time after which |s| stays at or below ``tol`` x |s(t_0)| (``tol``
        itself if s(t_0) = 0), so that surfaces of different units (s3 of (31) is an angle, the others
        rates) are judged alike; "absolute": the same with the bound ``tol`` in the surface's own unit;
        "zero-crossing": :func:`zero_crossing_time`.

    Returns
    -------
    For the bands, the time of the first sample of the final run of samples with |s| <= bound;
    NaN if the last sample is outside the bound (the surface is never reached for good) or the
    series is empty.
    """
    t = np.asarray(t, dtype=float)
    s = np.asarray(s, dtype=float)
    if t.shape != s.shape:
        raise ValueError(f"reaching_time: shapes differ, {t.shape} vs {s.shape}")
    if not tol > 0:
        raise ValueError(f"reaching_time: tol = {tol} must be > 0")
    if mode not in REACHING_MODES:
        raise ValueError(f"reaching_time: mode = {mode!r} must be one of {list(REACHING_MODES)}")
    if mode == "zero-crossing":
        return zero_crossing_time(t, s)
    s = np.abs(s)
    if s.size == 0:
        return math.nan
    relative = mode == "relative"
    bound = tol * s[0] if relative else tol
    if relative and s[0] == 0.0:
        bound = tol
    outside = ~(s <= bound)  # NaN counts as outside
    if outside[-1]:
        return math.nan
    idx = np.flatnonzero(outside)
    return float(t[0] if idx.size == 0 else t[idx[-1] + 1])


def zero_crossing_time(t, s) -> float:
    """Reaching time (A6) as the first zero crossing of s: the time of the first sample at which s is 0
    or has the sign opposite to s(t_0); t_0 if s(t_0) = 0; NaN if it never happens or the series is
    empty. A NaN sample is no crossing (and a NaN s(t_0) has no sign: only a sample at 0 then counts)."""
    t = np.asarray(t, dtype=float)
    s = np.asarray(s, dtype=float)
    if t.shape != s.shape:
        raise ValueError(f"zero_crossing_time: shapes differ, {t.shape} vs {s.shape}")
    if s.size == 0:
        return math.nan
    s0 = s[0]
    crossed = (s == 0.0) | ((s0 > 0.0) & (s < 0.0)) | ((s0 < 0.0) & (s > 0.0))
    idx = np.flatnonzero(crossed)
    return float(t[idx[0]]) if idx.size else math.nan


def total_variation(u) -> float:
    """Total variation of a sampled signal: sum_k |u_k - u_(k-1)| (the unit of u); 0 for fewer than two samples."""
    u = np.asarray(u, dtype=float)
    return float(np.sum(np.abs(np.diff(u)))) if u.size > 1 else 0.0


def chattering_index(t, u) -> float:
    """Chattering of the control input: its total variation per second (N m/s for u in N m).

        C = sum_{k=1}^{N-1} |u_k - u_(k-1)| / (t_(N-1) - t_0)

    the one definition of chattering of the project (the ablation table of the study
    report uses it). It measures what the samples show: on a decimated record it is a
    lower bound, blind to switching between samples (for the STO schemes the 1 kHz
    record shows about 1/70 of the variation of the 10 kHz input). A run's chattering is
    therefore taken over every integration step, from the sum the loop accumulates:
    :func:`run_chattering`.

    Parameters
    ----------
    t : sample times (s), increasing.  u : the input at those times (N m).

    Returns
    -------
    C (unit of u per second); NaN for fewer than two samples or a zero duration.
    """
    t = np.asarray(t, dtype=float)
    u = np.asarray(u, dtype=float)
    if t.shape != u.shape:
        raise ValueError(f"chattering_index: shapes differ, {t.shape} vs {u.shape}")
    if t.size < 2 or not t[-1] > t[0]:
        return math.nan
    return total_variation(u) / float(t[-1] - t[0])


def run_chattering(stats, dt: float) -> float:
    """:func:`chattering_index` of a run over every integration step, from its full-rate statistics.

    The loop adds |u_k - u_(k-1)| at every step k >= 1 into ``stats["tv_u"]``; over
    ``stats["steps"]`` steps of ``dt`` (s) the samples span (steps - 1) dt, so this equals
    ``chattering_index`` of the input recorded at every step (decimation 1).
    """
    steps = float(stats["steps"])
    if steps < 2 or not dt > 0:
        return math.nan
    return float(stats["tv_u"]) / ((steps - 1.0) * dt)


def jump_quantile(hist, q: float) -> float:
    """The q-quantile of the step-to-step input jump |u_k - u_{k-1}| from its histogram.

    Returns the upper edge of the histogram bin holding the quantile (N m), so the
    value is exact to one bin (at most 1/16 of an octave, 4.4 %; see :mod:`softsmc.core`).
    """
    h = np.asarray(hist, dtype=float)
    if not 0.0 <= q <= 1.0:
        raise ValueError(f"jump_quantile: q = {q} must be in [0, 1]")
    total = h.sum()
    if total == 0:
        return math.nan
    k = int(np.searchsorted(np.cumsum(h), q * total))
    k = min(k, h.size - 1)
    return core.hist_upper_edge(k)


def refinement_slope(dts, values) -> float:
    """Least-squares slope of log(value) against log(dt) (NaN if any value is <= 0 or NaN)."""
    x = np.log(np.asarray(dts, dtype=float))
    y = np.asarray(values, dtype=float)
    if y.size < 2 or not np.all(np.isfinite(y)) or np.any(y <= 0):
        return math.nan
    return float(np.polyfit(x, np.log(y), 1)[0])


#: default thresholds of the A7 indicators
CONTINUITY_SLOPE = 0.5
SINGULARITY_SLOPE = -0.1
SINGULAR_BASE = 1e-6


def continuity(dts, jumps, *, threshold: float = CONTINUITY_SLOPE) -> tuple[bool, float]:
    """Continuity indicator (A7): is the control law continuous?

    A continuous law's step-to-step input jump shrinks in proportion to dt (slope 1
    of log jump against log dt); a discontinuous one's does not (slope about 0).
    ``jumps`` are a high quantile of |u_k - u_{k-1}| at each step ``dts``.
    Returns ``(continuous, slope)``.
    """
    slope = refinement_slope(dts, jumps)
    return bool(slope >= threshold), slope


def singularity(dts, peaks, zero_base_events=0, min_base=None, *, threshold: float = SINGULARITY_SLOPE,
                base_threshold: float = SINGULAR_BASE) -> tuple[bool, float]:
    """Singularity indicator (A7): does the law have a singular term?

    A law is rated singular on any of three signs in the data:

    - its peaks (of |u| or of its negative-power term) grow as dt shrinks (slope of
      log peak against log dt below ``threshold``);
    - a negative power was evaluated at an exact zero base (``zero_base_events``);
    - a negative power was evaluated at a near-zero base: ``min_base`` (the smallest
      |base| seen at any dt, :data:`softsmc.core.STAT_NAMES` ``min_neg_power_base``)
      below ``base_threshold`` (rad or rad/s). A nonsingular law keeps its negative
      powers away from zero by construction (the proposed law: |e1| >= sigma).

    Returns ``(singular, slope)``.
    """
    slope = refinement_slope(dts, peaks)
    grows = bool(np.isfinite(slope) and slope < threshold)
    near_zero = min_base is not None and bool(np.nanmin(np.atleast_1d(np.asarray(min_base, float))) < base_threshold)
    return bool(grows or np.sum(zero_base_events) > 0 or near_zero), slope
