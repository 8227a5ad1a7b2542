"""``python -m study sensitivity``: how each erratum reading and assumption moves Table 2.

The study is rerun once per alternative, one at a time against the reference
configuration (same schemes, same refinement runs). Output (atomically into ``--out``):
``sensitivity.csv`` (one row per alternative and scheme: each Table 2 metric, its
reference value and the change), ``sensitivity.md``, ``sensitivity.png`` and each
alternative's own Table 2 under ``alternatives/``. A diverging alternative is a
result: its rows are marked diverged with the time.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

import softsmc  # noqa: E402
from softsmc.readings import READINGS  # noqa: E402
from study.common.io import StudyError, atomic_dir, check_out  # noqa: E402
from study.simulation import config as config_mod  # noqa: E402
from study.simulation import tables  # noqa: E402
from study.simulation.runs import check_size, simulate_all  # noqa: E402


@dataclass(frozen=True)
class Alternative:
    """One departure from the reference: a name, the erratum/assumption it concerns, its overrides."""

    name: str
    concerns: str
    what: str
    sets: tuple[str, ...]

    @property
    def metrics_only(self) -> bool:
        """True if only the metric definitions change (the reference runs can be reused): every override is a
        ``metrics.`` key other than a reading that changes the runs (A11 divergence)."""
        rerun = {f"metrics.{r.key}" for r in READINGS.values() if r.simulates}
        return all(s.startswith("metrics.") and s.split("=", 1)[0].strip() not in rerun for s in self.sets)


def erratum_alternatives() -> tuple[Alternative, ...]:
    """One alternative per reading of every erratum of :data:`softsmc.ERRATA` other than its reference.

    Generated from the registry, so a new erratum or reading is a new alternative by itself:
    ``<id>-<reading>`` (e.g. ``E7-literal``), described by the reading's own text.
    """
    return tuple(
        Alternative(f"{eid}-{reading}", eid, text, (f"variants.{eid}={reading}",))
        for eid, e in softsmc.ERRATA.items()
        for reading, text in e.choices.items()
        if reading != e.reference
    )


def reading_alternatives() -> tuple[Alternative, ...]:
    """One alternative per metric reading of :data:`softsmc.readings.READINGS` other than its reference
    (``A9-measured``, ...), generated from the registry like :func:`erratum_alternatives`. The readings
    that change the runs themselves (A11, when a run counts as diverged) are left out: no reference run
    leaves the divergence bounds, so they would rerun the whole study to the reference numbers."""
    return tuple(
        Alternative(f"{r.id}-{reading}", r.id, text, (f"metrics.{r.key}={reading}",))
        for r in READINGS.values() if not r.simulates
        for reading, text in r.choices.items()
        if reading != r.reference
    )


#: the alternatives of the other assumptions (A1-A8 are in no registry: declared here, once)
ASSUMPTION_ALTERNATIVES: tuple[Alternative, ...] = (
    Alternative("dt-1e-3", "A4", "step dt = 1e-3 s (output 1 kHz)", ("simulation.dt=1e-3", "simulation.decimation=1")),
    Alternative("dt-1e-5", "A4", "step dt = 1e-5 s (output 1 kHz)",
                ("simulation.dt=1e-5", "simulation.decimation=100")),
    Alternative("tol-0.01", "A6", "reaching tolerance 1 % of |s(0)|", ("metrics.reaching_tol=0.01",)),
    Alternative("tol-0.2", "A6", "reaching tolerance 20 % of |s(0)|", ("metrics.reaching_tol=0.2",)),
    Alternative("tol-abs-0.01", "A6", "absolute reaching tolerance 0.01 (surface units)",
                ("metrics.reaching=absolute", "metrics.reaching_tol=0.01")),
    Alternative("torque-channel", "A1", "d0 = sin t N m in the torque channel", ("disturbance.channel=torque",)),
    Alternative("z0-0.5", "A4", "z(0) = 0.5", ("simulation.z0=0.5",)),
    Alternative("z0-2", "A4", "z(0) = 2", ("simulation.z0=2.0",)),
)  # fmt: skip

#: every alternative of ``python -m study sensitivity``: the errata readings, the metric readings, the other assumptions
ALTERNATIVES: tuple[Alternative, ...] = erratum_alternatives() + reading_alternatives() + ASSUMPTION_ALTERNATIVES


def get_alternatives(names: list[str] | None) -> list[Alternative]:
    if not names:
        return list(ALTERNATIVES)
    by_name = {a.name: a for a in ALTERNATIVES}
    bad = [n for n in names if n not in by_name]
    if bad:
        raise StudyError(f"unknown alternative(s) {bad}; valid: {list(by_name)}")
    return [by_name[n] for n in names]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=None, help="reference config (default data/configs/simulation.toml)")
    p.add_argument("--out", default="results/sensitivity",
                   help="output folder (default results/sensitivity). Replaced atomically, only on success, if "
                        "empty or written by this package; a folder holding anything else is refused")
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a key of the reference config (applies to every alternative)",
    )
    p.add_argument("--only", action="append", default=None, metavar="NAME", help="run only these alternatives")
    p.add_argument("--list", action="store_true", help="list the alternatives and exit")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args) -> int:
    if args.list:
        for a in ALTERNATIVES:
            print(f"{a.name:16s} {a.concerns:4s} {a.what}   [{' '.join(a.sets)}]")
        return 0
    cfg = config_mod.load(args.config, args.sets)
    alts = get_alternatives(args.only)
    inputs = [args.config] if args.config else []
    out = check_out(args.out, inputs=inputs)
    for c in [cfg] + [cfg.with_(sets=a.sets) for a in alts if not a.metrics_only]:
        check_size(c, "sensitivity", quiet=True)
    t0 = time.perf_counter()
    with atomic_dir(out, command="python -m study sensitivity", inputs=inputs) as tmp:
        table = run_sensitivity(cfg, alts, tmp, progress=not args.quiet)
    print(
        f"{len(alts)} alternatives x {len(cfg.schemes)} schemes in {time.perf_counter() - t0:.1f} s; "
        f"{int(table['diverged'].sum())} runs diverged"
    )
    print(f"wrote {out}/: sensitivity.csv, sensitivity.md, sensitivity.png, alternatives/, reference_table2.csv")
    return 0


def _study_table(cfg: config_mod.StudyConfig, progress: bool, reuse=None):
    if reuse is not None:
        runs, refinement, stats = reuse
    else:
        sims, refinement = simulate_all(cfg, progress)
        runs = {s: df for s, (df, _) in sims.items()}
        stats = {s: m["stats"] for s, (_, m) in sims.items()}
    return tables.table2(runs, refinement, cfg.data, stats), (runs, refinement, stats)


def run_sensitivity(
    cfg: config_mod.StudyConfig, alts: list[Alternative], out: Path, progress: bool = True
) -> pd.DataFrame:
    """Run the reference and every alternative; write the outputs into ``out``; return the table."""
    out = Path(out)
    (out / "alternatives").mkdir(parents=True, exist_ok=True)
    if progress:
        print("reference", file=sys.stderr)
    ref_t2, ref_data = _study_table(cfg, progress)
    ref_t2.to_csv(out / "reference_table2.csv", index=False)
    rows = []
    for alt in alts:
        if progress:
            print(f"{alt.name}: {alt.what}", file=sys.stderr)
        alt_cfg = cfg.with_(sets=alt.sets)
        t2, _ = _study_table(alt_cfg, progress, reuse=ref_data if alt.metrics_only else None)
        t2.to_csv(out / "alternatives" / f"{alt.name}.csv", index=False)
        rows += compare(alt, ref_t2, t2)
    table = pd.DataFrame(rows)
    table.to_csv(out / "sensitivity.csv", index=False)
    (out / "sensitivity.md").write_text(to_markdown(table, cfg))
    figure(table, cfg).savefig(out / "sensitivity.png", dpi=cfg["output"]["figure_dpi"])
    (out / "config.json").write_text(
        json.dumps({"reference": cfg.data, "alternatives": [a.__dict__ for a in alts]}, indent=1, default=list)
    )
    return table


def compare(alt: Alternative, ref: pd.DataFrame, t2: pd.DataFrame) -> list[dict]:
    """One row per scheme: every Table 2 metric under ``alt``, its reference value and the change."""
    r = ref.set_index("scheme")
    rows = []
    for _, row in t2.iterrows():
        s = row["scheme"]
        d = {
            "alternative": alt.name,
            "concerns": alt.concerns,
            "what": alt.what,
            "scheme": s,
            "label": row["label"],
            "diverged": bool(row["diverged"]),
            "t_diverged_s": row["t_diverged_s"],
        }
        for m in tables.NUMERIC:
            d[m], d[f"{m}_reference"], d[f"{m}_change"] = row[m], r.loc[s, m], row[m] - r.loc[s, m]
        for f in tables.FLAGS:
            d[f], d[f"{f}_reference"], d[f"{f}_changed"] = row[f], r.loc[s, f], row[f] != r.loc[s, f]
        rows.append(d)
    return rows


def _cell(row, m: str) -> str:
    if row["diverged"]:
        return f"diverged at {row['t_diverged_s']:.3g} s"
    v, c = row[m], row[f"{m}_change"]
    if not np.isfinite(v):
        return "n/a"
    if np.isfinite(c) and abs(c) <= 1e-12 * max(1.0, abs(v)):
        return f"{tables.fmt(v)} (=)"
    return f"{tables.fmt(v)} ({'+' if c >= 0 else ''}{tables.fmt(c)})"


def to_markdown(table: pd.DataFrame, cfg: config_mod.StudyConfig) -> str:
    schemes = list(dict.fromkeys(table["scheme"]))
    labels = [softsmc.get_scheme(s).label for s in schemes]
    lines = [
        "# Sensitivity of Table 2 to the errata readings and assumptions",
        "",
        "Each alternative changes one thing against the reference configuration; cells are "
        "'value (change against the reference)', '=' when unchanged.",
        "",
    ]
    sections = [
        (m, t)
        for m, t in zip(
            tables.NUMERIC, ("Reaching time (s)", "RMSE of angle (deg)", "RMSE of velocity (deg/s)"), strict=True
        )
    ]
    for m, title in sections:
        lines += [f"## {title}", "", "| alternative | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
        for alt, grp in table.groupby("alternative", sort=False):
            g = grp.set_index("scheme")
            lines.append(f"| {alt} | " + " | ".join(_cell(g.loc[s], m) for s in schemes) + " |")
        lines.append("")
    lines += [
        "## Continuity / singularity-free (A7)",
        "",
        "| alternative | " + " | ".join(labels) + " |",
        "|---|" + "---|" * len(labels),
    ]
    for alt, grp in table.groupby("alternative", sort=False):
        g = grp.set_index("scheme")
        cells = []
        for s in schemes:
            r = g.loc[s]
            flip = " **changed**" if r["continuity_changed"] or r["singularity_free_changed"] else ""
            cells.append(f"{r['continuity']} / {r['singularity_free']}{flip}")
        lines.append(f"| {alt} | " + " | ".join(cells) + " |")
    lines.append("")
    return "\n".join(lines)


def figure(table: pd.DataFrame, cfg: config_mod.StudyConfig) -> Figure:
    """One panel per numeric metric: relative change per alternative (rows) and scheme (columns)."""
    o = cfg["output"]
    fig = Figure(
        figsize=(o["figure_width_px"] / o["figure_dpi"], o["figure_height_px"] / o["figure_dpi"]), dpi=o["figure_dpi"]
    )
    fig.subplots_adjust(left=0.1, right=0.97, top=0.9, bottom=0.08, wspace=0.08)
    fig.suptitle(
        "Sensitivity of Table 2: change against the reference (colour: log10 of value / reference; "
        "dark: diverged or undefined; * continuity or singularity flag changed)",
        fontsize=11,
    )
    alts = list(dict.fromkeys(table["alternative"]))
    schemes = list(dict.fromkeys(table["scheme"]))
    axes = fig.subplots(1, len(tables.NUMERIC), sharey=True)
    titles = ("reaching time", "RMSE angle", "RMSE velocity")
    for ax, m, title in zip(axes, tables.NUMERIC, titles, strict=True):
        mat = np.full((len(alts), len(schemes)), np.nan)
        for i, a in enumerate(alts):
            g = table[table["alternative"] == a].set_index("scheme")
            for j, s in enumerate(schemes):
                r = g.loc[s]
                with np.errstate(divide="ignore", invalid="ignore"):
                    ratio = r[m] / r[f"{m}_reference"]
                if not r["diverged"] and np.isfinite(ratio) and ratio > 0:
                    mat[i, j] = np.log10(ratio)
                text = "div" if r["diverged"] else ("n/a" if not np.isfinite(r[m]) else tables.fmt(r[m]))
                if r["continuity_changed"] or r["singularity_free_changed"]:
                    text += "*"
                ax.text(j, i, text, ha="center", va="center", fontsize=7, color="w" if r["diverged"] else "k")
        ax.imshow(np.ma.masked_invalid(mat), cmap="coolwarm", vmin=-1, vmax=1, aspect="auto")
        ax.set_facecolor("0.35")  # diverged and undefined cells
        ax.set_xticks(range(len(schemes)), [softsmc.get_scheme(s).label for s in schemes], rotation=30, fontsize=8)
        ax.set_title(title)
    axes[0].set_yticks(range(len(alts)), alts, fontsize=8)
    return fig
