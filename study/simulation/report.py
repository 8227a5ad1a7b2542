"""The reproduction report: paper and reproduction side by side, the paper's claims
checked against the runs, and the errata and assumptions used with their effect.

The report only reads results: Table 2 (computed from ``runs/``), the errata-effects
table that the pipeline wrote (``errata_effects.parquet``, :mod:`study.simulation.effects`) and the
ablation table (``ablations.csv``, :mod:`study.simulation.ablations`). It runs no simulation. The
paper's numbers come from ``data/paper/table2.csv``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

import softsmc
from softsmc import ERRATA
from softsmc.readings import READINGS
from softsmc.schemes import concerned
from study.simulation import ablations, tables


def assumptions(c: dict) -> list[tuple[str, str, str]]:
    """(id, what, value used) of the assumptions A1-A11, from the resolved configuration ``c``."""
    sim, dist, plant, ref = c["simulation"], c["disturbance"], c["plant"], c["refinement"]
    m = c["metrics"]
    tol = m["reaching_tol"]
    band = f"{tol:g} x \\|s(0)\\|" if m["reaching"] == "relative" else f"{tol:g} (surface units)"
    a6 = (f"first time after which \\|s\\| <= {band} until the end" if m["reaching"] != "zero-crossing"
          else "first recorded sample at which s is 0 or has changed sign from s(0)")
    return [
        ("A1", "disturbance channel",
         f"d = {dist['amplitude']:g} sin({dist['frequency']:g} t) in the {dist['channel']} channel"),
        ("A2", "actuator length (not given)", f"L = {plant['L']} m"),
        ("A3", "plant model", f"(36): stiffness {plant['stiffness']:g}, damping {plant['damping']:g}, "
                              f"full gravity {plant['full_gravity']}"),
        ("A4", "simulation settings",
         f"explicit Euler, T = {sim['T']:g} s, dt = {sim['dt']:g} s, output every {sim['decimation']} steps, "
         f"z(0) = {sim['z0']:g}, start from rest, input saturation {'on' if c['limits']['saturate'] else 'off'}"),
        ("A5", "observer gains reused across schemes", f"gain set '{c['gains']['set']}' of data/paper/gains.toml"),
        ("A6", "reaching time", a6),
        ("A7", "continuity / singularity columns",
         f"step refinement dt = {ref['dts']} over {ref['T']:g} s; jump quantile {ref['jump_quantile']}; "
         f"slope thresholds {ref['continuity_slope']} / {ref['singularity_slope']}; "
         f"a negative power at a base below {ref['singular_base']:g} counts as singular"),
        ("A8", "experiment trajectory", "not used by the simulation study"),
        *((r.id, r.title, f"{m.get(r.key, r.reference)}: {r.choices.get(m.get(r.key, r.reference), '')}")
          for r in READINGS.values() if r.id != "A6"),
    ]  # fmt: skip


def _rank(t2: pd.DataFrame, col: str) -> list[str]:
    """Scheme ids ordered by ``col`` (smallest first; NaN last)."""
    d = t2[["scheme", col]].copy()
    d[col] = d[col].fillna(np.inf)
    return list(d.sort_values(col, kind="stable")["scheme"])


def _labels(ids: list[str]) -> str:
    return " < ".join(softsmc.get_scheme(i).label for i in ids)


def claims(t2: pd.DataFrame) -> list[tuple[str, bool, str]]:
    """(claim, holds, evidence) for the paper's claims about Table 2.

    Every comparison is by scheme id; labels only word the claims. The paper's claims are about the schemes
    it reports (:func:`study.simulation.tables.has_paper`): an ordering is stated over those rows only, and
    a row the paper has no value for (an ablation, an extension) takes part in none of them.
    """
    out = []
    paper_rows = t2[t2["continuity_paper"] != tables.NA] if "continuity_paper" in t2 else t2
    t = paper_rows.set_index("scheme")
    if len(paper_rows) > 1:
        for col, what in (
            ("rmse_angle_deg", "angle RMSE"),
            ("rmse_velocity_deg_s", "velocity RMSE"),
            ("reaching_time_s", "reaching time"),
        ):
            ours, paper = _rank(paper_rows, col), _rank(paper_rows, f"{col}_paper")
            out.append(
                (
                    f"ordering of the schemes by {what} (smallest first) is {_labels(paper)}",
                    ours == paper,
                    f"ours: {_labels(ours)}",
                )
            )
    if "proposed" in t.index:
        for col, what in (
            ("rmse_angle_deg", "the smallest angle RMSE"),
            ("reaching_time_s", "the shortest reaching time"),
        ):
            best = _rank(paper_rows, col)[0]
            out.append(
                (
                    f"the proposed scheme has {what}",
                    best == "proposed",
                    f"ours: best is {softsmc.get_scheme(best).label} ({tables.fmt(t.loc[best, col])})",
                )
            )
    if "hosm-nftsm" in t.index:
        worst = [x for x in _rank(paper_rows, "reaching_time_s") if x != "hosm-ftsm"][-1]
        out.append(
            (
                f"HOSM+NFTSM reaches its surface last ({_num(t, 'hosm-nftsm', 'reaching_time_s_paper')} s)",
                worst == "hosm-nftsm",
                f"ours: {tables.fmt(t.loc['hosm-nftsm', 'reaching_time_s'])} s; last is "
                f"{softsmc.get_scheme(worst).label}",
            )
        )
    if "hosm-ftsm" in t.index:
        worst = _rank(paper_rows, "rmse_angle_deg")[-1]
        others = t["rmse_angle_deg"].drop("hosm-ftsm")
        out.append(
            (
                "HOSM+FTSM's singularity gives by far the largest RMSE "
                f"({_num(t, 'hosm-ftsm', 'rmse_angle_deg_paper')} deg, "
                f"{_num(t, 'hosm-ftsm', 'rmse_velocity_deg_s_paper')} deg/s)",
                worst == "hosm-ftsm" and (others.empty or t.loc["hosm-ftsm", "rmse_angle_deg"] > 5 * others.max()),
                f"ours: {_num(t, 'hosm-ftsm', 'rmse_angle_deg')} deg, "
                f"{_num(t, 'hosm-ftsm', 'rmse_velocity_deg_s')} deg/s",
            )
        )
    for f, what in (("continuity", "continuity"), ("singularity_free", "singularity-free")):
        bad_rows = paper_rows[[tables.disagrees(a) for a in paper_rows[f"{f}_agrees"]]]
        bad = ", ".join(f"{r.label} ({r[f]} vs {r[f + '_paper']})" for _, r in bad_rows.iterrows())
        out.append((f"the {what} column of Table 2", bad_rows.empty,
                    "all agree" if bad_rows.empty else f"differs: {bad}"))
    return out


def _num(t: pd.DataFrame, scheme: str, col: str) -> str:
    return tables.fmt(t.loc[scheme, col])


def write(out: str | Path, t2: pd.DataFrame, cfg) -> Path:
    """Write ``<out>/report.md`` from Table 2 ``t2`` and the tables the study wrote into ``out``."""
    out = Path(out)
    effects = tables.read_effects(out)
    abl = ablations.read(out)
    c = cfg.data
    lines = [
        "# Reproduction report: simulation study (section 5.2, Table 2)",
        "",
        f"softsmc {softsmc.__version__}; configuration `{cfg.source}`"
        f" (resolved copy embedded in every `runs/*.parquet` and the recording). Schemes: {', '.join(cfg.schemes)}.",
        "",
    ]
    div = t2[t2["diverged"]]
    if len(div):
        lines += [
            "**Diverged:** "
            + ", ".join(f"{r.label} at t = {r.t_diverged_s:.4g} s" for _, r in div.iterrows())
            + " (metrics over the samples before divergence).",
            "",
        ]
    lines += [
        "## Table 2: paper and reproduction",
        "",
        tables.to_markdown(t2),
        "Continuity and singularity-free are measured (A7), not copied: the slope of log(jump) and of "
        "log(peak) against log(dt) over the refinement runs is in `table2.csv` "
        "(`continuity_slope`, `singularity_slope`).",
        "",
        "## The paper's claims",
        "",
        *claims_table(t2),
        "",
        "## Errata used",
        "",
        "Each erratum's other readings were rerun one at a time on the schemes it concerns "
        "(full horizon; `errata_effects.csv`; `python -m study sensitivity` does the same with refinement "
        "and the assumptions).",
        "",
        *errata_table(cfg, effects),
        "",
        "E8 (s̄ gains not given: λ13 = λ11, λ14 = λ12 unless set in `[gains.proposed]`) and E12 "
        "(typos of Appendix B, fixed in data/paper/gains.toml) are values, not readings.",
        "",
    ]
    lines += _ablation_section(abl)
    lines += [
        "## Assumptions used",
        "",
        *assumptions_table(c),
        "",
        "## Notes",
        "",
        "- RMSE (37) is computed over every recorded sample (1 kHz by default) of the whole horizon.",
        "- Figures plot every `output.figure_stride`-th sample over the whole horizon and every sample "
        "in the insets; the recording and the tables use every sample.",
        "- A disagreement with the paper is a result, not something tuned away; "
        "docs/reproduction.md discusses the gaps.",
        "",
    ]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


def claims_table(t2: pd.DataFrame) -> list[str]:
    """The markdown lines of the claims table (:func:`claims`): report.md's and the recording's Verdict tab."""
    lines = ["| claim of the paper | holds? | evidence |", "|---|---|---|"]
    for claim, holds, ev in claims(t2):
        lines.append(f"| {claim} | {'yes' if holds else '**no**'} | {ev} |")
    return lines


def errata_table(cfg, effects: pd.DataFrame | None) -> list[str]:
    """The markdown lines of the errata table: each erratum, the reading used and its rerun effect."""
    lines = ["| id | what | reading used | compared with | effect (angle RMSE deg, reaching time s) |",
             "|---|---|---|---|---|"]
    for eid, e in ERRATA.items():
        used = sorted({getattr(cfg.variants(s), eid) for s in cfg.schemes if s in concerned(eid)}) or ["reference"]
        if effects is None:
            alt, eff = "", "not computed"
        else:
            rows = effects[effects["erratum"] == eid]
            alt = ", ".join(dict.fromkeys(rows["alternative"])) if len(rows) else ""
            eff = _effect_text(rows)
        lines.append(f"| {eid} | {e.title} | {', '.join(used)} | {alt} | {eff} |")
    return lines


def assumptions_table(c: dict) -> list[str]:
    """The markdown lines of the assumptions table (:func:`assumptions`)."""
    return ["| id | what | value |", "|---|---|---|"] + [f"| {a} | {w} | {v} |" for a, w, v in assumptions(c)]


def _effect_text(rows: pd.DataFrame) -> str:
    if rows.empty:
        return "no scheme of this study uses it"
    parts = []
    for _, r in rows.iterrows():
        label = softsmc.get_scheme(r["scheme"]).label
        if len(set(rows["alternative"])) > 1:
            label += f" ({r['alternative']})"
        if r["diverged"]:
            parts.append(f"{label}: diverges at t = {r['t_diverged_s']:.3g} s")
        else:
            parts.append(
                f"{label}: {tables.fmt(r['rmse_angle_deg'])} ({_signed(r['rmse_angle_deg_change'])}), "
                f"{tables.fmt(r['reaching_time_s'])} ({_signed(r['reaching_time_s_change'])})"
            )
    return "; ".join(parts)


def _ablation_section(abl: pd.DataFrame | None) -> list[str]:
    """The ablation table and its sentences, or one line saying it was not run."""
    head = ["## Ablations: what each part of the proposed scheme buys", ""]
    if abl is None or abl.empty:
        return head + ["Not run in this study (`[output] ablations = false`, or no parent scheme ran).", ""]
    lines = head + [
        "Each ablation is one registry row of `softsmc.schemes` that changes the named part(s) of its parent "
        "and takes every gain from the paper's sets (no tuning); Table 2 stays the paper's five. Cells: value "
        "(ablation minus parent); chattering and peak pressure over every integration step. Runs in `runs/`, "
        "the table in `ablations.csv`.",
        "",
        ablations.to_markdown(abl),
        "In numbers (parent -> ablation):",
        "",
    ]
    lines += ablations.paragraph(abl)
    lines.append("")
    for note in ablations.footnotes(abl):
        lines += [f"Note: {note}", ""]
    return lines


def _signed(x: float) -> str:
    if not np.isfinite(x):
        return "n/a"
    return ("+" if x >= 0 else "") + tables.fmt(x)
