"""The ablation table: what each part of the proposed scheme buys.

Each ablation of :func:`softsmc.ablation_names` is one registry row that changes one
part of its parent (:func:`softsmc.schemes.scheme_table`). ``python -m study simulate``
runs them beside the paper's five (``[output] ablations``), into ``runs/`` like the
others; this module reads those run tables and writes ``ablations.csv`` and
``ablations.md``: one row per ablation with its parent's values beside its own. The
report takes its paragraph, generated from the numbers, from :func:`paragraph`.

Metrics (one definition each, :mod:`softsmc.metrics`): RMSE (37) of angle and velocity
and reaching time (A6) from the run table; chattering (total variation of u per second)
and peak pressure over every integration step, from the run's full-rate statistics;
continuity and singularity-free (A7) from its refinement runs.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

import softsmc
from softsmc import metrics
from softsmc.schemes import scheme_table
from study.common.io import StudyError
from study.simulation import tables

CSV = "ablations.csv"
MD = "ablations.md"
#: the metrics of the table: column, display name, unit, smaller is better
METRICS = (
    ("rmse_angle_deg", "RMSE angle", "deg"),
    ("rmse_velocity_deg_s", "RMSE velocity", "deg/s"),
    ("reaching_time_s", "reaching time", "s"),
    ("chattering_Nm_s", "chattering", "N m/s"),
    ("peak_pressure_kPa", "peak pressure", "kPa"),
)
NUMERIC = tuple(m for m, _, _ in METRICS)
#: a relative change the summary sentence counts as a change (smaller ones are reported, not counted)
MATTERS = 0.01
PART_KINDS = ("observer", "surface", "law")


def names(cfg) -> tuple[str, ...]:
    """The ablations this study runs (:attr:`study.simulation.config.StudyConfig.ablations`: those whose parent
    is among its schemes, none if ``[output] ablations`` is off)."""
    return cfg.ablations


def run_row(df: pd.DataFrame, meta: dict, refinement: pd.DataFrame, study_config: dict) -> dict:
    """The table's metrics of one run (its table, its parquet metadata, the study's refinement rows)."""
    stats = meta["stats"]
    scheme = meta["scheme"]
    row = {"diverged": bool(stats["diverged"]),
           "t_diverged_s": float(stats["t_diverged"]) if stats["diverged"] else math.nan}  # fmt: skip
    row.update(tables.run_metrics(df, study_config))
    row["chattering_Nm_s"] = metrics.run_chattering(stats, meta["run_config"]["sim"]["dt"])
    row["peak_pressure_kPa"] = float(stats["max_abs_p"]) / 1e3
    flags = tables.refinement_flags(refinement[refinement["scheme"] == scheme], study_config)
    row["continuity"], row["singularity_free"] = flags["continuity"], flags["singularity_free"]
    return row


def changes(name: str) -> str:
    """The parts an ablation changes from its parent, from the registry: 'law: STC (15) -> STC (15), fixed gains'."""
    reg = scheme_table()
    spec = softsmc.get_scheme(name)
    mine, theirs = reg.loc[name], reg.loc[spec.parent]
    diff = [f"{k}: {theirs[k]} -> {mine[k]}" for k in PART_KINDS if mine[k] != theirs[k]]
    if mine["adaptive"] != theirs["adaptive"]:
        diff.append("adaptation: " + ("on -> off" if theirs["adaptive"] else "off -> on"))
    return "; ".join(diff) or "gains only"


def table(runs: dict[str, tuple[pd.DataFrame, dict]], refinement: pd.DataFrame, study_config: dict,
          ablations: tuple[str, ...]) -> pd.DataFrame:
    """One row per ablation: its parts, what it changes, its metrics and its parent's.

    ``runs`` maps every scheme run (parents and ablations) to its (table, metadata).
    """
    reg = scheme_table()
    cache: dict[str, dict] = {}

    def values(s: str) -> dict:
        if s not in cache:
            if s not in runs:
                raise StudyError(f"ablation table: no run of {s!r}")
            df, meta = runs[s]
            cache[s] = run_row(df, meta, refinement, study_config)
        return cache[s]

    rows = []
    for name in ablations:
        spec = softsmc.get_scheme(name)
        row = {"scheme": name, "label": spec.label, "parent": spec.parent,
               "parent_label": softsmc.get_scheme(spec.parent).label,
               **{k: reg.loc[name, k] for k in PART_KINDS}, "changes": changes(name), "what": spec.doc}  # fmt: skip
        mine, theirs = values(name), values(spec.parent)
        for k, v in mine.items():
            row[k] = v
        for k, v in theirs.items():
            row[f"{k}_parent"] = v
        rows.append(row)
    return pd.DataFrame(rows)


def read(out: str | Path) -> pd.DataFrame | None:
    """The ablation table of a finished study, or None if it ran no ablations."""
    path = Path(out) / CSV
    if not path.exists():
        return None
    try:
        return pd.read_csv(path, keep_default_na=True)
    except (OSError, ValueError) as exc:
        raise StudyError(f"cannot read {path}: {exc}") from None


# --------------------------------------------------------------------------------------
# text
# --------------------------------------------------------------------------------------
def _cell(v: float, ref: float | None = None) -> str:
    if ref is None or not (np.isfinite(v) and np.isfinite(ref)):
        return tables.fmt(v)
    d = v - ref
    if abs(d) <= 1e-12 * max(1.0, abs(v)):
        return f"{tables.fmt(v)} (=)"
    return f"{tables.fmt(v)} ({'+' if d >= 0 else ''}{tables.fmt(d)})"


def footnotes(t: pd.DataFrame) -> list[str]:
    """The assumptions behind the rows of ``t`` (read off their parts)."""
    notes = []
    for _, r in t.iterrows():
        spec = softsmc.get_scheme(r["scheme"])
        if spec.observer == "sto" and spec.surface != "lsm":
            notes.append(f"{r['label']} (`{r['scheme']}`) couples the STO (22) to a surface other than LSM (23): "
                         "its extra integral eta integrates (ds/de1) times the STO injection, the generalisation "
                         "of (25)'s lam1 (= ds/de1 on the LSM) stated in softsmc/schemes.py; this is an assumption "
                         "of the reproduction, not the paper's.")  # fmt: skip
    return notes


def to_markdown(t: pd.DataFrame) -> str:
    """Parents' rows and, under each, its ablations: 'value (change against the parent)'."""
    head = ["Scheme", "changes from the parent"] + [f"{n} ({u})" for _, n, u in METRICS] + [
        "continuous", "singularity-free"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for parent, grp in t.groupby("parent", sort=False):
        p = grp.iloc[0]
        pv = [tables.fmt(p[f"{m}_parent"]) for m in NUMERIC]
        lines.append(f"| **{p['parent_label']}** (`{parent}`) | (parent) | " + " | ".join(pv)
                     + f" | {p['continuity_parent']} | {p['singularity_free_parent']} |")
        for _, r in grp.iterrows():
            name = f"{r['label']} (`{r['scheme']}`)"
            if r["diverged"]:
                name += f", diverged at t = {r['t_diverged_s']:.4g} s"
            cells = [_cell(r[m], r[f"{m}_parent"]) for m in NUMERIC]
            lines.append(f"| {name} | {r['changes']} | " + " | ".join(cells)
                         + f" | {r['continuity']} | {r['singularity_free']} |")
    return "\n".join(lines) + "\n"


def _ratio(v: float, ref: float) -> str:
    if not (np.isfinite(v) and np.isfinite(ref)) or ref == 0:
        return ""
    return f" (x{v / ref:.3g})"


def paragraph(t: pd.DataFrame) -> list[str]:
    """Sentences computed from the table: what each ablation changes and how far each metric moves."""
    out = []
    for _, r in t.iterrows():
        if r["diverged"]:
            out.append(f"- {r['label']} ({r['changes']}) diverges at t = {r['t_diverged_s']:.4g} s.")
            continue
        moves = []
        for m, name, unit in METRICS:
            a, b = r[f"{m}_parent"], r[m]
            moves.append(f"{name} {tables.fmt(a)} -> {tables.fmt(b)} {unit}{_ratio(b, a)}")
        flags = ""
        if r["continuity"] != r["continuity_parent"] or r["singularity_free"] != r["singularity_free_parent"]:
            flags = (f"; continuity / singularity-free {r['continuity_parent']} / {r['singularity_free_parent']}"
                     f" -> {r['continuity']} / {r['singularity_free']}")
        out.append(f"- {r['label']} ({r['changes']}): " + ", ".join(moves) + flags + ".")
    ok = t[~t["diverged"].astype(bool)]
    if len(ok):
        counts = []
        for m, name, _ in METRICS:
            ratio = ok[m] / ok[f"{m}_parent"]
            counts.append(f"{name} {int((ratio > 1 + MATTERS).sum())} / {int((ratio < 1 - MATTERS).sum())}")
        out.append(f"- By more than {MATTERS:.0%} of the parent's value, the ablations raise / lower: "
                   + ", ".join(counts) + f" (of {len(ok)} that ran to the end).")
        top = ok.loc[(ok["rmse_angle_deg"] - ok["rmse_angle_deg_parent"]).idxmax()]
        out.append(f"- The largest angle-RMSE increase is {top['label']}'s "
                   f"({tables.fmt(top['rmse_angle_deg_parent'])} -> {tables.fmt(top['rmse_angle_deg'])} deg).")
    return out


def write(t: pd.DataFrame, out: str | Path) -> list[str]:
    """``ablations.csv`` and ``ablations.md`` into the study folder ``out``; return the names written."""
    out = Path(out)
    t.to_csv(out / CSV, index=False)
    notes = "".join(f"\n{n}\n" for n in footnotes(t))
    md = ("# Ablations of the proposed scheme: what each part buys\n\n" + to_markdown(t)
          + "\nEach ablation changes the part(s) named from its parent and takes every gain from the paper's "
            "sets (no tuning). Cells: value (ablation minus parent). Chattering is the total variation of u "
            "per second and peak pressure the largest |p|, both over every integration step "
            "(softsmc.metrics.run_chattering); RMSE (37), reaching time (A6) and the A7 columns as in Table 2.\n"
          + notes)  # fmt: skip
    (out / MD).write_text(md)
    return [CSV, MD]
