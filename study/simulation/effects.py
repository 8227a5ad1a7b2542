"""The errata effects of the study: each erratum's other readings rerun, one at a time.

A pipeline step of ``python -m study simulate`` (not of the report): every scheme an
erratum concerns (:func:`softsmc.schemes.concerned`) is rerun over the full
horizon with each reading of :data:`softsmc.ERRATA` other than the one in use, and the
Table 2 metrics and their change against the study's run are tabled. The pipeline
writes the table as ``errata_effects.csv`` and ``errata_effects.parquet`` (with the
study configuration as metadata, :func:`study.simulation.tables.write_effects`); the report
reads it from there (:func:`study.simulation.tables.read_effects`).
"""

from __future__ import annotations

import math

import pandas as pd

import softsmc
from softsmc import ERRATA
from softsmc.schemes import concerned
from study.common import parallel
from study.simulation import config as config_mod

#: columns of the table, in order (each Table 2 metric is followed by its change)
from study.simulation import tables

COLUMNS = (["erratum", "scheme", "reading", "alternative", "diverged", "t_diverged_s", "max_abs_u"]
           + [c for m in tables.NUMERIC for c in (m, f"{m}_change")])  # fmt: skip


def other_readings(eid: str, current: str) -> tuple[str, ...]:
    """The readings of erratum ``eid`` other than ``current``, reference first, then in registry order."""
    e = ERRATA[eid]
    order = [e.reference] + [k for k in e.choices if k != e.reference]
    return tuple(k for k in order if k != current)


def jobs(cfg: config_mod.StudyConfig) -> list[tuple[str, str, str, str]]:
    """(erratum, scheme, reading in use, alternative) of every rerun, in ERRATA then scheme order."""
    out = []
    for eid in ERRATA:
        for s in cfg.schemes:
            if s in concerned(eid):
                current = getattr(cfg.variants(s), eid)
                out += [(eid, s, current, alt) for alt in other_readings(eid, current)]
    return out


def errata_effects(cfg: config_mod.StudyConfig, t2: pd.DataFrame, progress: bool = True) -> pd.DataFrame:
    """Rerun every (erratum, scheme, other reading); the metrics and their change against ``t2``."""
    ref = t2.set_index("scheme")

    def one(job):
        eid, scheme, current, alt = job
        kw = cfg.simulate_kwargs(scheme)
        kw["variants"] = kw["variants"].with_(**{eid: alt})
        res = softsmc.simulate(scheme, **kw)
        row = {"erratum": eid, "scheme": scheme, "reading": current, "alternative": alt,
               "diverged": bool(res.diverged), "t_diverged_s": res.t_diverged if res.diverged else math.nan,
               "max_abs_u": res.stats["max_abs_u"]}  # fmt: skip
        for k, v in tables.run_metrics(res.to_pandas(), cfg.data).items():
            row[k] = v
            row[f"{k}_change"] = v - ref.loc[scheme, k]
        return row

    rows = parallel.pmap(one, jobs(cfg), backend="threads", workers=cfg.settings.execution.workers,
                         desc="errata effects", unit="run", quiet=not progress)  # fmt: skip
    return pd.DataFrame(rows, columns=list(COLUMNS))
