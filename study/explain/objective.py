"""The objective of ``python -m study explain``: how far simulated Table 2 numbers are from the printed ones.

For scheme s and target column c (``rmse_angle_deg``, ``rmse_velocity_deg_s``, ``reaching_time_s``)
the log ratio is r = ln(simulated / printed); the distance of a configuration is the root mean
square of r over every (scheme, target) cell:

    D = sqrt( mean_{s, c} r_{s,c}^2 ),

so D = ln 2 means "on average within a factor of 2". A cell whose run diverged, or whose value is
NaN (a reaching time never reached) or not positive, counts as |r| = :data:`PENALTY` (a factor
e^10), and no finite cell counts more than that, so a diverged scheme is always the worst outcome
and D stays finite.

A printed cell may be **undefined** (empty or NaN in the table): a reaching time that never
happens. Such a cell is fitted as undefined: |r| = 0 when the simulated reaching time is undefined
too (and the run did not diverge), :data:`PENALTY` when it is a number. An undefined RMSE has no
such meaning (an RMSE always exists for a run that did not diverge): that cell is skipped, and the
report says so (:meth:`Paper.skipped`). The printed values are read from ``data/paper/table2.csv``
(:func:`study.simulation.tables.read_paper`) and only ever compared against; they never enter a result.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from study.common.io import StudyError
from study.simulation import tables

#: the |log ratio| of a diverged / undefined cell, and the cap of every cell
PENALTY = 10.0
#: the columns that can be fitted
TARGETS = ("rmse_angle_deg", "rmse_velocity_deg_s", "reaching_time_s")
#: the column whose printed cell may be undefined (a reaching time never reached) and is then fitted as such
UNDEFINED_OK = "reaching_time_s"


def parse_targets(text: str | Iterable[str] | None) -> tuple[str, ...]:
    """``--targets`` (comma-separated) as a tuple; an unknown column is a one-line error listing the valid ones."""
    if text is None:
        return TARGETS
    items = [t.strip() for t in (text.split(",") if isinstance(text, str) else text) if t.strip()]
    bad = [t for t in items if t not in TARGETS]
    if bad or not items:
        raise StudyError(f"--targets {text!r}: unknown column(s) {bad}; valid: {','.join(TARGETS)}")
    return tuple(dict.fromkeys(items))


@dataclass(frozen=True)
class Paper:
    """The printed values to fit: ``values[scheme][target]`` (the target's unit)."""

    values: Mapping[str, Mapping[str, float]]

    @classmethod
    def read(cls, path=tables.PAPER_TABLE2) -> Paper:
        df = tables.read_paper(path)
        return cls({s: {t: float(df.loc[s, t]) for t in TARGETS} for s in df.index})

    @classmethod
    def from_frame(cls, df: pd.DataFrame) -> Paper:
        """From a table with a ``scheme`` column (or index) and target columns (e.g. planted values)."""
        df = df.set_index("scheme") if "scheme" in df.columns else df
        return cls({s: {t: float(df.loc[s, t]) for t in TARGETS if t in df.columns} for s in df.index})

    def check(self, schemes: Sequence[str], targets: Sequence[str], where: str = "paper table") -> None:
        """Every (scheme, target) cell is a positive number, or undefined (NaN; see the module doc)."""
        for s in schemes:
            if s not in self.values:
                raise StudyError(f"{where}: no row for scheme {s!r}")
            for t in targets:
                if t not in self.values[s]:
                    raise StudyError(f"{where}: no column {t!r}")
                v = self.values[s][t]
                if not (math.isnan(v) or (math.isfinite(v) and v > 0)):
                    raise StudyError(f"{where}: printed value for {s} {t} must be a positive number or empty "
                                     f"(undefined), found {v!r}")
        if all(math.isnan(self.values[s][t]) and t != UNDEFINED_OK for s in schemes for t in targets):
            raise StudyError(f"{where}: every cell to fit is empty")

    def skipped(self, schemes: Sequence[str], targets: Sequence[str]) -> list[tuple[str, str]]:
        """The cells left out of D: undefined printed values of columns other than the reaching time."""
        return [(s, t) for s in schemes for t in targets if t != UNDEFINED_OK and math.isnan(self.values[s][t])]


def log_ratio(simulated: float, printed: float, diverged: bool = False) -> float:
    """ln(simulated / printed), capped at +-PENALTY; +PENALTY for a diverged, NaN or non-positive value.
    An undefined printed value (NaN) is matched by an undefined simulated one (0) and by nothing else."""
    if math.isnan(printed):
        return 0.0 if not diverged and math.isnan(simulated) else PENALTY
    if diverged or not (math.isfinite(simulated) and simulated > 0):
        return PENALTY
    return float(np.clip(math.log(simulated / printed), -PENALTY, PENALTY))


def cells(metrics: pd.DataFrame, paper: Paper, targets: Sequence[str]) -> pd.DataFrame:
    """One row per (scheme, target): ``scheme, target, paper, fitted, log_ratio``.

    ``metrics`` has one row per scheme: a ``scheme`` column and the columns of
    :func:`softsmc.batch.evaluate` (``diverged`` and the targets).
    """
    rows = []
    for _, m in metrics.iterrows():
        for t in targets:
            p = paper.values[m["scheme"]][t]
            if math.isnan(p) and t != UNDEFINED_OK:
                continue  # skipped (Paper.skipped)
            v = float(m[t])
            rows.append({"scheme": m["scheme"], "target": t, "paper": p, "fitted": v,
                         "log_ratio": log_ratio(v, p, bool(m["diverged"]))})
    return pd.DataFrame(rows, columns=["scheme", "target", "paper", "fitted", "log_ratio"])


def distance(metrics: pd.DataFrame, paper: Paper, targets: Sequence[str]) -> float:
    """D of the module doc: the RMS log ratio over every scheme of ``metrics`` and every target."""
    r = cells(metrics, paper, targets)["log_ratio"].to_numpy()
    return float(np.sqrt(np.mean(r**2)))
