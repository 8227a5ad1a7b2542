"""Table 2 regenerated from the run tables, with the paper's values beside ours.

Every number is computed from files: RMSE (37) and reaching time (A6) from
``runs/<scheme>.parquet``, continuity and singularity-free (A7) from the
step-refinement statistics in ``runs/refinement.parquet``. The paper's values come
from ``data/paper/table2.csv``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

import softsmc
from softsmc import metrics
from softsmc.params import data_dir
from study.common.io import StudyError, read_parquet, require_columns, write_parquet

PAPER_TABLE2 = data_dir() / "paper" / "table2.csv"
NUMERIC = ("reaching_time_s", "rmse_angle_deg", "rmse_velocity_deg_s")
FLAGS = ("continuity", "singularity_free")
#: column order of table2.csv
COLUMNS = (
    ["scheme", "label", "diverged", "t_diverged_s"]
    + [c for f in FLAGS for c in (f, f"{f}_paper", f"{f}_agrees")]
    + ["continuity_slope", "singularity_slope", "zero_base_events", "min_neg_power_base"]
    + [c for m in NUMERIC for c in (m, f"{m}_paper", f"{m}_diff")]
)


#: what a cell shows where the paper has no value (a scheme the paper does not report: an ablation, an extension)
NA = "n/a"


def has_paper(scheme: str, paper: pd.DataFrame | None = None) -> bool:
    """Whether the paper reports ``scheme``: its registry row says so (``SchemeSpec.paper``) and
    data/paper/table2.csv has its row."""
    paper = read_paper() if paper is None else paper
    return softsmc.get_scheme(scheme).paper and scheme in paper.index


def yes_no(flag: bool) -> str:
    return "YES" if flag else "NO"


def run_metrics(df: pd.DataFrame, study_config: dict) -> dict:
    """RMSE of angle and velocity (37), reaching time (A6) of one run table, under the readings of
    ``[metrics]``: the angle RMSE over q or q_meas (A9), the velocity RMSE over q' or qh2 (A10), the
    reaching time as a band or the first zero crossing of s (A6), as :func:`softsmc.batch.metrics_of`."""
    from softsmc.batch import ANGLE_SIGNAL, VELOCITY_SIGNAL

    m = study_config["metrics"]
    rmse_q = math.degrees(metrics.rmse(df["qd"].to_numpy(), df[ANGLE_SIGNAL[m["angle_rmse"]]].to_numpy()))
    rmse_v = math.degrees(metrics.rmse(df["qd_dot"].to_numpy(), df[VELOCITY_SIGNAL[m["velocity_rmse"]]].to_numpy()))
    tr = metrics.reaching_time(df["t"].to_numpy(), df["s"].to_numpy(), m["reaching_tol"], mode=m["reaching"])
    return {"reaching_time_s": tr, "rmse_angle_deg": rmse_q, "rmse_velocity_deg_s": rmse_v}


def refinement_flags(rows: pd.DataFrame, study_config: dict) -> dict:
    """Continuity and singularity-free (A7) of one scheme from its refinement rows."""
    ref = study_config["refinement"]
    rows = rows.sort_values("dt")
    dts = rows["dt"].to_numpy()
    cont, c_slope = metrics.continuity(dts, rows["jump"].to_numpy(), threshold=ref["continuity_slope"])
    zb = float(rows["zero_base_events"].sum())
    min_base = float(rows["min_neg_power_base"].min())
    sing, s_slope = metrics.singularity(dts, rows["peak"].to_numpy(), zb, min_base,
                                        threshold=ref["singularity_slope"], base_threshold=ref["singular_base"])
    return {
        "continuity": yes_no(cont),
        "singularity_free": yes_no(not sing),
        "continuity_slope": c_slope,
        "singularity_slope": s_slope,
        "zero_base_events": zb,
        "min_neg_power_base": min_base,
    }


def read_paper(path: str | Path = PAPER_TABLE2) -> pd.DataFrame:
    path = Path(path)
    if not path.is_file():
        raise StudyError(f"paper table not found: {path}")
    return pd.read_csv(path).set_index("scheme")


def run_row(scheme: str, df: pd.DataFrame, study_config: dict, stats: dict | None = None) -> dict:
    """The columns of a Table 2 row that come from the run alone: scheme, label, reaching time and RMSEs
    (:func:`run_metrics`), divergence (from the run's statistics ``stats``, exact; without them a run that
    stops short of the horizon is diverged)."""
    row: dict = {"scheme": scheme, "label": softsmc.get_scheme(scheme).label}
    row.update(run_metrics(df, study_config))
    if stats is not None:
        row["diverged"] = bool(stats["diverged"])
        row["t_diverged_s"] = float(stats["t_diverged"]) if row["diverged"] else math.nan
    else:
        row["diverged"], row["t_diverged_s"] = _divergence(df, study_config)
    return row


def run_rows(runs: dict[str, pd.DataFrame], study_config: dict, stats: dict[str, dict] | None = None) -> pd.DataFrame:
    """:func:`run_row` of every run (scheme -> run table): what Figures 3-8 mark, before the refinement runs
    that complete Table 2 are done."""
    return pd.DataFrame([run_row(s, df, study_config, (stats or {}).get(s)) for s, df in runs.items()])


def table2(
    runs: dict[str, pd.DataFrame], refinement: pd.DataFrame, study_config: dict, stats: dict[str, dict] | None = None
) -> pd.DataFrame:
    """Table 2 of the given runs (scheme -> run table) and refinement rows.

    ``stats`` (scheme -> the run's full-resolution statistics) gives the exact
    divergence time; without it a run that stops short of the horizon is diverged.
    """
    paper = read_paper()
    rows = []
    for scheme, df in runs.items():
        row = run_row(scheme, df, study_config, (stats or {}).get(scheme))
        row.update(refinement_flags(refinement[refinement["scheme"] == scheme], study_config))
        p = paper.loc[scheme] if has_paper(scheme, paper) else None
        for f in FLAGS:  # no paper value: "n/a", and no agreement either way (None)
            row[f"{f}_paper"] = p[f] if p is not None else NA
            row[f"{f}_agrees"] = bool(p[f] == row[f]) if p is not None else None
        for m in NUMERIC:
            row[f"{m}_paper"] = float(p[m]) if p is not None else math.nan
            row[f"{m}_diff"] = row[m] - row[f"{m}_paper"]
        rows.append(row)
    return pd.DataFrame(rows, columns=list(COLUMNS))


def _divergence(df: pd.DataFrame, study_config: dict) -> tuple[bool, float]:
    """A run diverged if its table stops before the horizon; the time is its last sample."""
    sim = study_config["simulation"]
    n_expected = int(round(sim["T"] / sim["dt"]))
    last_t = float(df["t"].iloc[-1]) if len(df) else 0.0
    expected_rows = -(-n_expected // sim["decimation"])
    if len(df) >= expected_rows:
        return False, math.nan
    return True, last_t


def table2_from_dir(out: str | Path) -> pd.DataFrame:
    """Recompute Table 2 from ``<out>/runs`` alone."""
    runs, refinement, cfg, stats = load_runs(out)
    return table2(runs, refinement, cfg, stats)


def load_runs(out: str | Path) -> tuple[dict[str, pd.DataFrame], pd.DataFrame, dict, dict[str, dict]]:
    """(run tables, refinement rows, study configuration, per-scheme run statistics) of a finished study.

    A missing, corrupt or foreign table raises :class:`study.common.io.StudyError` naming the file.
    """
    runs_dir = Path(out) / "runs"
    if not runs_dir.is_dir():
        raise StudyError(f"{out} is not a finished study (no runs/ folder)")
    refinement, meta = read_parquet(runs_dir / "refinement.parquet", "run table")
    if meta.get("kind") != "refinement" or "study_config" not in meta:
        raise StudyError(f"{runs_dir / 'refinement.parquet'}: not a refinement table of this package")
    cfg = meta["study_config"]
    old = cfg.get("metrics") or {}
    if "reaching_relative" in old:  # a study written before the metric readings (issue 21): the reference ones
        m = {k: v for k, v in old.items() if k != "reaching_relative"}
        m["reaching"] = "relative" if old["reaching_relative"] else "absolute"
        cfg = {**cfg, "metrics": {"angle_rmse": "true", "velocity_rmse": "true", "divergence": "bound", **m}}
    runs, stats = {}, {}
    for s in cfg["schemes"]["run"]:
        path = runs_dir / f"{s}.parquet"
        runs[s], m = read_parquet(path, "run table")
        if m.get("kind") != "run" or "stats" not in m:
            raise StudyError(f"{path}: not a run table of this package (no run metadata)")
        require_columns(runs[s], ("t", "q", "qd", "p"), path)
        stats[s] = m["stats"]
    return runs, refinement, cfg, stats


def fmt(x: float) -> str:
    """Numbers in tables: 3 significant digits below 1000, plain above."""
    if x is None or not np.isfinite(x):
        return "n/a"
    if abs(x) >= 100:
        return f"{x:.1f}"
    return f"{x:.3g}"


def to_markdown(t2: pd.DataFrame) -> str:
    """Table 2 as markdown: ours / paper (difference)."""
    head = (
        "| Scheme | Continuity (ours / paper) | Singularity-free (ours / paper) | Reaching time s (ours / paper, diff) "
        "| RMSE angle deg (ours / paper, diff) | RMSE velocity deg/s (ours / paper, diff) |"
    )
    lines = [head, "|" + "---|" * 6]
    for _, r in t2.iterrows():
        name = r["label"] + (f" (diverged at t = {r['t_diverged_s']:.4g} s)" if r["diverged"] else "")
        cells = [name]
        paper = r["continuity_paper"] != NA
        for f in FLAGS:
            mark = " ✗" if disagrees(r[f"{f}_agrees"]) else ""
            cells.append(f"{r[f]} / {r[f + '_paper']}{mark}")
        for m in NUMERIC:
            d = r[f"{m}_diff"]
            sign = "+" if np.isfinite(d) and d >= 0 else ""
            cells.append(f"{fmt(r[m])} / {fmt(r[m + '_paper'])} ({sign}{fmt(d)})" if paper else f"{fmt(r[m])} / {NA}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def disagrees(agrees) -> bool:
    """A verdict that differs from the paper's: False, not None (no paper value) nor NaN (read back from CSV)."""
    return agrees is False or agrees is np.False_ or (isinstance(agrees, str) and agrees == "False")


def footnote(t2: pd.DataFrame) -> str:
    """What the marks of :func:`to_markdown` mean, and how many this table has."""
    n = int(sum(sum(disagrees(a) for a in t2[f"{f}_agrees"]) for f in FLAGS))
    na = f"; {NA} where the paper reports no such scheme" if "continuity_paper" in t2 and \
        (t2["continuity_paper"] == NA).any() else ""
    marks = (f"{n} verdict(s) differ from the paper's in this table" if n
             else "no continuity/singularity verdict differs from the paper's in this table")
    return ("Yes/No columns: ours / paper; ✗ marks a verdict that differs from the paper's (" + marks + "). "
            "Numeric columns: ours / paper, with ours minus paper in parentheses (no mark; see report.md for "
            f"which numbers reproduce{na}). Reaching time (A6) and the continuity/singularity columns (A7) follow "
            "the definitions in docs/reproduction.md.\n")


def write(t2: pd.DataFrame, out: str | Path) -> None:
    out = Path(out)
    t2.to_csv(out / "table2.csv", index=False)
    md = (
        "# Table 2 (simulation), regenerated\n\n"
        + to_markdown(t2)
        + "\n" + footnote(t2)
    )
    (out / "table2.md").write_text(md)


# --------------------------------------------------------------------------------------
# the errata-effects table: computed by study.simulation.effects in the pipeline, read by the report
# --------------------------------------------------------------------------------------
EFFECTS_CSV = "errata_effects.csv"
EFFECTS_PARQUET = "errata_effects.parquet"


def write_effects(table: pd.DataFrame, out: str | Path, study_config: dict, source: str = "") -> list[str]:
    """Write the errata-effects table into the study folder ``out``; return the names written."""
    out = Path(out)
    table.to_csv(out / EFFECTS_CSV, index=False)
    write_parquet(table, out / EFFECTS_PARQUET, {"kind": "errata_effects", "study_config": study_config,
                                                 "config_source": source})  # fmt: skip
    return [EFFECTS_CSV, EFFECTS_PARQUET]


def read_effects(out: str | Path) -> pd.DataFrame | None:
    """The errata-effects table of a finished study, or None if the study did not compute it."""
    path = Path(out) / EFFECTS_PARQUET
    if not path.exists():
        return None
    table, meta = read_parquet(path, "errata-effects table")
    if meta.get("kind") != "errata_effects":
        raise StudyError(f"{path}: not an errata-effects table of this package")
    return table
