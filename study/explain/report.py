"""The outputs of ``python -m study explain``: best.toml, fit.csv, trials.parquet, report.md, summary.md, figures.

Every number is computed here from runs: the best reading and the reference reading are
re-evaluated (:func:`softsmc.batch.evaluate`, the same evaluator as the search), Figure 6 is drawn
from full recordings of both (:func:`softsmc.simulate`). The printed values of Table 2 are only
shown beside them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

import softsmc  # noqa: E402
from study.common.io import write_parquet  # noqa: E402
from study.explain import analysis, objective, physics, search, tomlfile  # noqa: E402
from study.explain.search import Evaluator, Problem  # noqa: E402
from study.explain.stages import Outcome, TrialView  # noqa: E402
from study.simulation import tables  # noqa: E402
from study.simulation.config import StudyConfig  # noqa: E402

FIT_COLUMNS = ["scheme", "target", "paper", "fitted", "reference", "log_ratio"]
_UNITS = {"rmse_angle_deg": "deg", "rmse_velocity_deg_s": "deg/s", "reaching_time_s": "s"}
_TITLES = {"rmse_angle_deg": "RMSE angle", "rmse_velocity_deg_s": "RMSE velocity", "reaching_time_s": "reaching time"}


@dataclass(frozen=True)
class Fit:
    """One finished problem: its stages' outcome, the best reading's point, configuration and numbers.

    ``table`` has the columns of :data:`FIT_COLUMNS` (``log_ratio`` of fitted against paper, capped
    as in :mod:`study.explain.objective`) and, per scheme, the physics of the best reading's run
    (:data:`study.explain.search.PHYSICS`, where the library computes them); ``distance`` and
    ``reference_distance`` are D of the best and of the reference reading. ``point`` is the best
    trial's whole point, ``trial`` the trial itself (:class:`study.explain.stages.TrialView`).
    """

    problem: Problem
    outcome: Outcome
    trial: TrialView
    best: StudyConfig
    table: pd.DataFrame
    distance: float
    reference_distance: float
    metrics: pd.DataFrame | None = None

    @property
    def point(self) -> dict:
        return dict(self.trial.params)

    def to_pandas(self) -> pd.DataFrame:
        return self.table.copy()


def metrics_of(cfg: StudyConfig, schemes: Sequence[str], evaluate: Evaluator) -> pd.DataFrame:
    df = evaluate([cfg.batch_run(s) for s in schemes])
    df.insert(0, "scheme", list(schemes))
    return df


def make_fit(outcome: Outcome, evaluate: Evaluator, trial: TrialView | None = None) -> Fit:
    """Re-evaluate the best trial of ``outcome`` (or ``trial``) and the reference reading of its problem."""
    problem = outcome.problem
    trial = trial if trial is not None else outcome.best
    best_cfg = problem.space.config(trial.params, problem.base)
    fitted = metrics_of(best_cfg, problem.schemes, evaluate)
    ref = metrics_of(problem.base, problem.schemes, evaluate)
    cells = objective.cells(fitted, problem.paper, problem.targets)
    ref_cells = objective.cells(ref, problem.paper, problem.targets)
    cells.insert(4, "reference", ref_cells["fitted"].to_numpy())
    phys = [c for c in search.PHYSICS if c in fitted.columns]
    table = cells[FIT_COLUMNS].merge(fitted[["scheme", "diverged", *phys]], on="scheme", how="left")
    table["diverged"] = table["diverged"].astype(bool)
    table["plausible"] = table["scheme"].map(
        {r["scheme"]: physics.plausible(r, problem.space.physics) for _, r in fitted.iterrows()})
    return Fit(problem, outcome, trial, best_cfg, table,
               objective.distance(fitted, problem.paper, problem.targets),
               objective.distance(ref, problem.paper, problem.targets), fitted)


def scheme_distance(t: TrialView, scheme: str, problem: Problem) -> float:
    """D of one scheme's cells at a trial that ran it (from the trial's recorded numbers)."""
    r = []
    for target in problem.targets:
        printed = problem.paper.values[scheme][target]
        if math.isnan(printed) and target != objective.UNDEFINED_OK:
            continue
        v = t.user_attrs.get(f"{target}:{scheme}")
        r.append(objective.log_ratio(math.nan if v is None else float(v), printed,
                                     bool(t.user_attrs.get(f"diverged:{scheme}", True))))
    return math.sqrt(float(np.mean(np.square(r)))) if r else math.nan


def own_best(per: Outcome, others: Sequence[Outcome]) -> TrialView:
    """The best reading for ``per``'s one scheme found anywhere in the search: its own stages' best, or a
    trial of another problem (the shared configuration's) that ran the scheme and fits it better. A trial
    is a whole point of the space, so it is a reading of the scheme alone as well."""
    scheme = per.problem.schemes[0]
    best = per.best
    for o in others:
        if scheme not in o.problem.schemes:
            continue
        for t in o.trials:
            d = scheme_distance(t, scheme, per.problem)
            if math.isfinite(d) and (best is None or d < best.value):
                best = TrialView(t.study, t.number, d, t.params, t.user_attrs)
    return best


def best_plausible(outcome: Outcome, evaluate: Evaluator) -> Fit | None:
    """The best trial of ``outcome`` whose every run is physically plausible (:mod:`study.explain.physics`,
    judged on the physics each trial recorded), re-evaluated; None if no trial is."""
    problem = outcome.problem
    cols = search.PHYSICS
    ok = [t for t in outcome.trials
          if all(physics.plausible(physics.attrs_row(t.user_attrs, s, cols), problem.space.physics)
                 for s in problem.schemes)]
    if not ok:
        return None
    return make_fit(outcome, evaluate, min(ok, key=lambda t: t.value))


def mechanisms(fits: Sequence[Fit]) -> pd.DataFrame:
    """For each scheme: what makes its printed numbers appear, under the shared best reading and under its
    own best reading alone (a per-scheme fit), from full recordings of those runs.

    Columns: ``scheme, reading, D, rmse_angle_deg, rmse_velocity_deg_s, reaching_time_s`` and the physics,
    then ``plausible`` and ``mechanism`` (:func:`study.explain.physics.mechanism`)."""
    shared = fits[0]
    own = {f.problem.schemes[0]: f for f in fits[1:]}
    rows = []
    for s in shared.problem.schemes:
        for label, fit in (("shared best", shared), ("own best", own.get(s))):
            if fit is None:
                continue
            m = fit.metrics.set_index("scheme").loc[s]
            run = _runs(fit.best, (s,))[s]
            sig = float(fit.best["noise"]["sigma"])
            d = fit.table[fit.table["scheme"] == s]["log_ratio"]
            row = {"scheme": s, "reading": label, "D": math.sqrt(float(np.mean(d**2))) if len(d) else math.nan}
            row.update({c: float(m[c]) for c in (*objective.TARGETS, *search.PHYSICS) if c in m.index})
            row["plausible"] = physics.plausible(m, fit.problem.space.physics)
            measured = fit.best["metrics"].get("angle_rmse", "true") == "measured"
            row["mechanism"] = physics.mechanism(run, m, fit.problem.space.physics, sig, measured)
            rows.append(row)
    return pd.DataFrame(rows)


def mechanism_figure(fits: Sequence[Fit], cfg: StudyConfig) -> Figure:
    """One row per scheme: its angle error (left) and |p| (right, log scale, the rig's p_max dashed)
    under the shared best reading and its own best reading: the runs behind each printed number."""
    shared = fits[0]
    own = {f.problem.schemes[0]: f for f in fits[1:]}
    schemes = shared.problem.schemes
    fig = _figure(cfg, 1.2, max(1.0, 0.45 * len(schemes)))
    axes = fig.subplots(len(schemes), 2, squeeze=False)
    p_max = shared.problem.space.physics.p_max_Pa
    for i, s in enumerate(schemes):
        spec = softsmc.get_scheme(s)
        for fit, style, label in ((shared, "-", "shared best"), (own.get(s), "--", "own best")):
            if fit is None:
                continue
            run = _runs(fit.best, (s,))[s]
            stride = max(1, len(run) // 4000)
            d = run.iloc[::stride]
            axes[i, 0].plot(d["t"], np.degrees(d["err_q"]), style, color=spec.color, lw=1.0, label=label)
            axes[i, 1].semilogy(d["t"], np.maximum(np.abs(d["p"]), 1.0), style, color=spec.color, lw=1.0,
                                label=label)
        axes[i, 1].axhline(p_max, color="k", ls=":", lw=1, label="rig p_max")
        axes[i, 0].set_ylabel(f"{spec.label}\nq - q_d (deg)", fontsize=8)
        axes[i, 1].set_ylabel("|p| (Pa)", fontsize=8)
        for ax in axes[i]:
            ax.grid(True, alpha=0.3)
    axes[0, 0].set_title("tracking error of the runs behind each printed number", fontsize=10)
    axes[0, 1].set_title("pressure they ask for (log scale)", fontsize=10)
    axes[0, 0].legend(loc="upper right", fontsize=7)
    axes[0, 1].legend(loc="upper right", fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.subplots_adjust(left=0.08, right=0.98, top=0.95, bottom=0.06, hspace=0.35, wspace=0.2)
    return fig


# ---------------------------------------------------------------- files
def write_best(path: Path, fit: Fit, sets: Sequence[str]) -> Path:
    t = fit.trial
    header = (f"A complete simulation configuration written by `python -m study explain`: the best reading of\n"
              f"{fit.problem.name!r} (study {t.study}, trial {t.number}, D = {t.value:.6g}, RMS log ratio over "
              f"{len(fit.problem.schemes)} schemes x {len(fit.problem.targets)} targets).\n"
              "It is a configuration, not a table: run it with\n"
              "    python -m study simulate --config best.toml --out results/best\n"
              "Its overrides of the reference configuration:\n" + "\n".join(f"    --set {s}" for s in sets))
    return tomlfile.write(path, {"schema_version": 1, **fit.best.data}, header)


def trials_table(outcome: Outcome) -> pd.DataFrame:
    """Every completed trial of every stage of ``outcome``: the problem, the study, number, value, one
    ``param:`` column per name of the whole point, the value each parameter took (``value:``, exact
    choices resolved) and the fitted numbers and physics (``attr:``)."""
    rows = []
    space = outcome.problem.space
    for t in outcome.trials:
        row = {"problem": outcome.problem.name, "study": t.study, "number": t.number, "value": t.value,
               "state": "COMPLETE"}
        row.update({f"param:{k}": v for k, v in t.params.items()})
        row.update({f"value:{k}": v for k, v in space.values(t.params).items()})
        row.update({f"attr:{k}": v for k, v in t.user_attrs.items()})
        rows.append(row)
    return pd.DataFrame(rows)


def write_trials(path: Path, fits: Sequence[Fit]) -> Path:
    df = pd.concat([trials_table(f.outcome) for f in fits], ignore_index=True)
    for c in df.columns:  # parquet needs one type per column: categorical choices may mix bools and strings
        if df[c].dtype == object and df[c].dropna().map(type).nunique() > 1:
            df[c] = df[c].map(lambda v: None if v is None else str(v))
    return write_parquet(df, path, {"kind": "explain-trials", "problems": [f.problem.name for f in fits],
                                    "studies": sorted({s.study_name for f in fits for s in f.outcome.studies})})


# ---------------------------------------------------------------- figures
def _figure(cfg: StudyConfig, w: float = 1.0, h: float = 1.0) -> Figure:
    o = cfg["output"]
    return Figure(figsize=(w * o["figure_width_px"] / o["figure_dpi"], h * o["figure_height_px"] / o["figure_dpi"]),
                  dpi=o["figure_dpi"])


def convergence_figure(fits: Sequence[Fit], cfg: StudyConfig) -> Figure:
    """Objective of every trial (dots) and the best so far (line), one panel per study."""
    fig = _figure(cfg, 1.0, max(1.0, 0.4 * len(fits)))
    axes = fig.subplots(len(fits), 1, squeeze=False, sharex=False)[:, 0]
    for ax, f in zip(axes, fits, strict=True):
        done = f.outcome.trials  # in the order the stages ran them
        n = np.arange(len(done))
        v = np.array([t.value for t in done])
        refine = np.array([t.study.startswith("refine:") for t in done], dtype=bool)
        ax.plot(n[~refine], v[~refine], ".", color="0.6", ms=4, label="trial (TPE)")
        if refine.any():
            ax.plot(n[refine], v[refine], ".", color="C0", ms=4, label="trial (CMA-ES refinement)")
        ax.plot(n, np.minimum.accumulate(v), "-", color="C3", lw=1.5, label="best so far")
        ax.axhline(f.reference_distance, color="k", ls="--", lw=1, label="reference reading")
        ax.set_yscale("log")
        ax.set_ylabel("D")
        ax.set_title(("explain: convergence (D = RMS log ratio to the printed values; lower is closer); "
                      if ax is axes[0] else "") + f"study {f.problem.name}", fontsize=10)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("trial (in the order run)")
    fig.subplots_adjust(left=0.06, right=0.98, top=1 - 0.05 / max(1.0, 0.4 * len(fits)), bottom=0.05, hspace=0.45)
    return fig


def importance_figure(imp: pd.Series, cfg: StudyConfig, name: str) -> Figure:
    fig = _figure(cfg, 0.8, 0.8)
    ax = fig.subplots()
    if imp.empty:
        ax.text(0.5, 0.5, "importances could not be computed (too few or identical trials)", ha="center")
    else:
        s = imp.iloc[::-1]
        ax.barh(range(len(s)), s.to_numpy(), color="C0")
        ax.set_yticks(range(len(s)), list(s.index), fontsize=8)
        ax.set_xlabel("PED-ANOVA importance for D")
    ax.set_title(f"explain: which settings matter ({name})")
    fig.subplots_adjust(left=0.18, right=0.97, top=0.93, bottom=0.08)
    return fig


_RUN_CACHE: dict[tuple[str, str], pd.DataFrame] = {}


def _runs(cfg: StudyConfig, schemes: Sequence[str]) -> dict[str, pd.DataFrame]:
    """The run tables of ``schemes`` under ``cfg`` (full recordings), each simulated once per process: the
    report draws the same runs in Figure 6, the mechanisms table and its figure."""
    import json

    from study.simulation.runs import run_table

    key = json.dumps(cfg.data, sort_keys=True, default=str)
    if len(_RUN_CACHE) > 64:
        _RUN_CACHE.clear()
    out = {}
    for s in schemes:
        if (key, s) not in _RUN_CACHE:
            _RUN_CACHE[key, s] = run_table(softsmc.simulate(s, **cfg.simulate_kwargs(s)))
        out[s] = _RUN_CACHE[key, s]
    return out


def fig6_figure(best: StudyConfig, reference: StudyConfig, schemes: Sequence[str]) -> Figure:
    """Figure 6 (position tracking (a) and error (b)) under the reference reading (left) and the best (right)."""
    fig = _figure(best, 1.2, 1.0)
    fig.suptitle("Fig. 6 under the reference reading (left) and the best explain reading (right)")
    axes = fig.subplots(2, 2, sharex="col")
    for j, (cfg, title) in enumerate(((reference, "reference"), (best, "best reading"))):
        runs = _runs(cfg, schemes)
        stride = cfg["output"]["figure_stride"]
        ref_df = max(runs.values(), key=len).iloc[::stride]
        axes[0, j].plot(ref_df["t"], ref_df["qd"], "k--", lw=1.2, label="desired")
        for s, df in runs.items():
            spec = softsmc.get_scheme(s)
            d = df.iloc[::stride]
            axes[0, j].plot(d["t"], d["q"], color=spec.color, lw=1.1, label=spec.label)
            axes[1, j].plot(d["t"], np.degrees(d["err_q"]), color=spec.color, lw=1.1)
        axes[0, j].set_title(f"(a) tracking, {title}")
        axes[1, j].set_title(f"(b) tracking error, {title}")
        axes[1, j].set_xlabel("t (s)")
        for ax in axes[:, j]:
            ax.grid(True, alpha=0.3)
    axes[0, 0].set_ylabel("bending angle q (rad)")
    axes[1, 0].set_ylabel("q - q_d (deg)")
    axes[0, 0].legend(loc="upper left", fontsize=8)
    fig.subplots_adjust(left=0.06, right=0.98, top=0.92, bottom=0.07, hspace=0.25, wspace=0.15)
    return fig


# ---------------------------------------------------------------- markdown
def _fmt(v) -> str:
    if isinstance(v, bool | str) or v is None:
        return str(v)
    v = float(v)
    if not math.isfinite(v):
        return "n/a"
    return tables.fmt(v)


def fit_table_md(fit: Fit) -> list[str]:
    lines = ["| scheme | target | printed | fitted | reference | fitted/printed |", "|---|---|---|---|---|---|"]
    for _, r in fit.table.iterrows():
        label = softsmc.get_scheme(r["scheme"]).label
        ratio = math.exp(r["log_ratio"]) if abs(r["log_ratio"]) < objective.PENALTY else math.nan
        cell = f"{ratio:.3g}" if math.isfinite(ratio) else "diverged / undefined"
        lines.append(f"| {label} | {_TITLES[r['target']]} ({_UNITS[r['target']]}) | {_fmt(r['paper'])} | "
                     f"{_fmt(r['fitted'])} | {_fmt(r['reference'])} | {cell} |")
    return lines


def _factor(fit: Fit) -> float:
    r = fit.table["log_ratio"].abs()
    return math.exp(float(r.max()))


def plausibility_paragraph(pl: pd.DataFrame, imp: pd.Series) -> str:
    important = set(imp.index[: max(1, min(8, len(imp)))]) if not imp.empty else set(pl["param"])
    outside = pl[~pl["inside"]]
    out_imp = outside[outside["param"].isin(important)]
    errata = pl[pl["param"].str.match(r"^(E\d+|N1)$") & (pl["best"] != "reference")]
    parts = []
    if outside.empty:
        parts.append("Every parameter of the best reading lies inside the range its source argues plausible.")
    else:
        names = ", ".join(f"{r.param} = {_fmt(r.best)} (plausible {r.plausible})" for r in outside.itertuples())
        parts.append(f"{len(outside)} of {len(pl)} parameters lie outside the range argued plausible: {names}.")
        if out_imp.empty:
            parts.append("None of them is among the most important settings, so the fit does not rest on them.")
        else:
            parts.append("Among the most important settings, " + ", ".join(out_imp["param"]) +
                         " lie outside it: the fit rests on readings the paper's setup makes unlikely, "
                         "so it is weak evidence for them.")
    if not errata.empty:
        parts.append("Erratum readings other than the reference: " +
                     ", ".join(f"{r.param} = {r.best}" for r in errata.itertuples()) +
                     " (a literal reading is what the paper printed; whether its authors ran it is not known).")
    return " ".join(parts)


def conclusion(fit: Fit, plausible: Fit | None = None) -> str:
    """The shared fit's conclusion, every number from the fits."""
    n = len(fit.table)
    factor = _factor(fit)
    within = int((fit.table["log_ratio"].abs() <= math.log(1.5)).sum())
    trials = len(fit.outcome.trials)
    head = (f"The best reading found for the shared configuration reaches D = {fit.distance:.3g} "
            f"(reference reading: D = {fit.reference_distance:.3g}); {within} of its {n} numbers lie within a "
            f"factor 1.5 of the printed ones and the worst within a factor {factor:.3g}. ")
    if within == n:
        middle = ("So settings of this space exist under which the simulator produces numbers like the printed "
                  "ones. ")
    else:
        middle = (f"{trials} trials of this search found no reading of this space that puts every printed number "
                  "within a factor 1.5 with one configuration; that is not proof that none exists (the planted "
                  "tests of docs/reproduction.md say what this search can find). ")
    phys = ""
    unphysical = fit.table.drop_duplicates("scheme")
    unphysical = unphysical[~unphysical["plausible"].astype(bool)] if "plausible" in unphysical else unphysical[:0]
    if not unphysical.empty:
        names = ", ".join(softsmc.get_scheme(x).label for x in unphysical["scheme"])
        phys = (f"The best reading is not a physical setup for {names} (see the physics table): its numbers there "
                "come from runs no rig could make. ")
        if plausible is not None:
            phys += (f"The best physically plausible reading reaches D = {plausible.distance:.3g}. ")
        else:
            phys += "No trial of the search was physically plausible for every scheme. "
    return (head + middle + phys + "A fit is evidence of consistency, not proof: it would show that such settings "
            "exist, not that the paper used them. Many settings act on the same few numbers, so other readings "
            "(see the spread and the distinct optima) fit about as well; only the paper's authors' own "
            "configuration could settle which was run.")


def physics_table_md(fit: Fit) -> list[str]:
    """The physics of the fit's runs, one row per scheme."""
    cols = [c for c in search.PHYSICS if c in fit.table.columns]
    if not cols:
        return []
    rows = fit.table.drop_duplicates("scheme")
    lines = ["| scheme | diverged | " + " | ".join(cols) + " | physically plausible |",
             "|---|---|" + "---|" * len(cols) + "---|"]
    for _, r in rows.iterrows():
        lines.append(f"| {softsmc.get_scheme(r['scheme']).label} | {'yes' if r['diverged'] else 'no'} | "
                     + " | ".join(_fmt(r[c]) for c in cols) + f" | {'yes' if r['plausible'] else '**no**'} |")
    return lines


def mechanisms_md(mech: pd.DataFrame) -> list[str]:
    if mech is None or mech.empty:
        return []
    lines = ["## What makes each printed number appear", "",
             "Each scheme's runs under the shared best reading and under its own best reading alone (full "
             "recordings; figure `figures/mechanisms.png`):", "",
             "| scheme | reading | D | angle RMSE (deg) | velocity RMSE (deg/s) | reaching time (s) | plausible | "
             "mechanism |", "|---|---|---|---|---|---|---|---|"]
    for _, r in mech.iterrows():
        lines.append(f"| {softsmc.get_scheme(r['scheme']).label} | {r['reading']} | {_fmt(r['D'])} | "
                     f"{_fmt(r['rmse_angle_deg'])} | {_fmt(r['rmse_velocity_deg_s'])} | {_fmt(r['reaching_time_s'])} | "
                     f"{'yes' if r['plausible'] else '**no**'} | {r['mechanism']} |")
    return lines + [""]


def write_report(out: Path, fits: Sequence[Fit], imps: dict[str, pd.Series], *, space, sets: Sequence[str],
                 files: Sequence[str], experiment_md: str = "", plausible: Fit | None = None,
                 mech: pd.DataFrame | None = None, skipped: Sequence[tuple[str, str]] = ()) -> tuple[Path, Path]:
    """Write report.md (everything) and summary.md (the shared fit, importances, conclusion)."""
    shared = fits[0]
    imp = imps[shared.problem.name]
    top = analysis.best_trials(shared.outcome)
    sp = analysis.spread(top, space)
    groups = analysis.optima(top, space, imp)
    pl = analysis.plausibility(shared.point, space, imp)
    n_trials = len(shared.outcome.trials)
    n_all = sum(len(f.outcome.trials) for f in fits)
    stages_txt = ", ".join(f"{st.study_name} {len(analysis.completed(st))}" for st in shared.outcome.studies)

    head = [
        "# What it takes to reproduce the printed numbers (`python -m study explain`)",
        "",
        f"Search space `{Path(space.source).name}`: {len(space.params)} parameters "
        f"({space.description or 'no description'}). Targets: "
        f"{', '.join(shared.problem.targets)}; schemes: {', '.join(shared.problem.schemes)}. "
        f"Objective D = RMS over (scheme, target) of ln(simulated / printed), a diverged or undefined "
        f"value counting {objective.PENALTY:g}. {n_trials} trials for the shared configuration ({stages_txt}), "
        f"{n_all} in all. The best reading is trial {shared.trial.number} of study `{shared.trial.study}`.",
        "",
        *([f"Printed cells left out of D (undefined): {', '.join(f'{a} {b}' for a, b in skipped)}.", ""]
          if skipped else []),
        "## Fitted, printed and reference numbers (one configuration shared by all schemes)",
        "",
        *fit_table_md(shared),
        "",
        f"D = {shared.distance:.4g} for the best reading, {shared.reference_distance:.4g} for the reference reading.",
        "",
        "Physics of the best reading's runs (a run is physically plausible with |p| <= "
        f"{space.physics.p_max_Pa / 1e3:g} kPa, M(q) > 0 throughout and |q| <= {space.physics.max_abs_q_rad:.3g} rad; "
        f"{space.physics.source}):",
        "",
        *physics_table_md(shared),
        "",
        "The best reading, as overrides of the reference configuration (`best.toml` holds it complete):",
        "",
        "```",
        *[f"--set {s}" for s in sets],
        "```",
        "",
    ]
    plaus_fit_md = ["## The best physically plausible reading", ""]
    if plausible is None:
        plaus_fit_md += ["No trial was physically plausible for every scheme.", ""]
    elif plausible.trial == shared.trial:
        plaus_fit_md += ["The best reading is itself physically plausible.", ""]
    else:
        plaus_fit_md += [f"Trial {plausible.trial.number} of `{plausible.trial.study}`, D = {plausible.distance:.4g} "
                         "(`best_plausible.toml`, `fit_plausible.csv`):", "", *fit_table_md(plausible), "",
                         *physics_table_md(plausible), ""]
    imp_md = ["## Which settings matter (PED-ANOVA importance for D, TPE study of the shared configuration)", "",
              "A mixture's choice between its exact values and its range is the parameter `NAME:exact`.", ""]
    if imp.empty:
        imp_md += ["Not computed: too few trials or all of them equal.", ""]
    else:
        imp_md += ["| parameter | importance |", "|---|---|"]
        imp_md += [f"| {k} | {v:.3f} |" for k, v in imp.items() if v >= 0.005]
        imp_md += ["", f"(parameters below 0.005 left out; they sum to {imp[imp < 0.005].sum():.3f})", ""]
    spread_md = [
        f"## How well the best trials determine each setting ({len(top)} best trials)",
        "",
        f"Span: the part of the range the best trials cover (categorical: the share not on the best "
        f"choice); 'yes' below {analysis.DETERMINED:g}.",
        "",
        "| parameter | best | min | max | span | determined |",
        "|---|---|---|---|---|---|",
    ]
    for r in sp.itertuples():
        lo = r.values if r.values else _fmt(r.low)
        spread_md.append(f"| {r.param} | {_fmt(r.best)} | {lo} | {_fmt(r.high) if not r.values else ''} | "
                         f"{r.span:.2f} | {'yes' if r.determined else 'no'} |")
    spread_md += ["", f"Distinct optima among them (leaders more than {analysis.DISTINCT:g} apart in "
                      f"importance-weighted unit positions): {len(groups)}.", ""]
    if len(groups) > 1:
        spread_md += ["| optimum | trials | best D | leader's most important settings |", "|---|---|---|---|"]
        keys = [k for k in (list(imp.index[:5]) if not imp.empty else list(space.names[:5])) if ":" not in k]
        for i, g in enumerate(groups, 1):
            vals = space.values(g[0].params)
            desc = ", ".join(f"{k} = {_fmt(vals.get(k))}" for k in keys)
            spread_md.append(f"| {i} | {len(g)} | {g[0].value:.4g} | {desc} |")
        spread_md.append("")
    plaus_md = ["## Are the best reading's settings plausible?", "", plausibility_paragraph(pl, imp), "",
                "| parameter | best | range | plausible | inside | why this range |", "|---|---|---|---|---|---|"]
    plaus_md += [f"| {r.param} | {_fmt(r.best)} | {r.range} | {r.plausible} | {'yes' if r.inside else '**no**'} | "
                 f"{r.source} |" for r in pl.itertuples()]
    plaus_md += ["", "Not searched (the simulator cannot express them, or they are not free):", ""]
    plaus_md += [f"- **{k}**: {v}" for k, v in space.not_searched.items()] + [""]
    per_md = []
    if len(fits) > 1:
        keys = [k for k in (list(imp.index[:8]) if not imp.empty else list(space.names[:8])) if ":" not in k][:6]
        per_md = ["## Each scheme alone (per-scheme fits)", "",
                  "What each scheme's printed numbers would need if it had been run with its own settings "
                  "(its best reading anywhere in the search, and the study that found it; on the most important "
                  "settings of the shared fit):", "",
                  "| scheme | D alone | found by | D shared | plausible alone | " + " | ".join(keys) + " |",
                  "|---|---|---|---|---|" + "---|" * len(keys)]
        for f in fits[1:]:
            s = f.problem.schemes[0]
            shared_d = math.sqrt(float(np.mean(shared.table[shared.table["scheme"] == s]["log_ratio"] ** 2)))
            vals = space.values(f.point)
            ok = bool(f.table["plausible"].iloc[0]) if "plausible" in f.table else True
            per_md.append(f"| {softsmc.get_scheme(s).label} | {f.distance:.3g} | `{f.trial.study}` | {shared_d:.3g} | "
                          f"{'yes' if ok else '**no**'} | " + " | ".join(_fmt(vals.get(k)) for k in keys) + " |")
        per_md.append("")
    concl = ["## Conclusion", "", conclusion(shared, plausible), ""]
    figs = ["## Figures", "", "![convergence](figures/convergence.png)", "",
            "![importances](figures/importances.png)", "", "![Figure 6](figures/fig6_best_vs_reference.png)", "",
            *(["![mechanisms](figures/mechanisms.png)", ""] if mech is not None and not mech.empty else [])]
    written = ["## Files", ""] + [f"- `{f}`" for f in files] + [""]
    body = head + plaus_fit_md + mechanisms_md(mech) + imp_md + spread_md + plaus_md + per_md + concl
    report = "\n".join(body + figs + ([experiment_md.strip(), ""] if experiment_md else []) + written)
    (out / "report.md").write_text(report)
    summary = "\n".join(head + plaus_fit_md + mechanisms_md(mech)
                        + imp_md[: 6 + sum(1 for v in imp if v >= 0.005)] + [""] + per_md + concl)
    (out / "summary.md").write_text(summary.replace("# What it takes", "# explain summary: what it takes", 1))
    return out / "report.md", out / "summary.md"
