"""``explain --experiment``: which twin parameters bring the paper's experiment RMSEs within reach (issue 12).

The paper's section 5.3 prints one angle RMSE per scheme (read from
``data/paper/experiment_rmse.csv``, never typed here); the digital twin with the paper's
model (36) and gains stays near the error of not moving at all (docs/experiment.md). Two
searches, each evaluation being the ``--rig sim`` experiment with the analysis' RMSE
(:mod:`study.explain.experiment_eval`, 40 s, A8):

1. **Stiffness sweep** (the paper's controller and gains, every other twin setting at its
   twin.toml value): the RMSE of each scheme against the elastomer stiffness k_e (A3)
   over a log grid, for the paper's model and for a model that knows the elastomer,
   set against the beam-theory stiffness of an Ecoflex 00-30 PneuNet of the paper's
   size (:mod:`study.explain.experiment_ecoflex`).
2. **Joint search** (Optuna TPE, seeded) over stiffness, damping, valve delay, needle
   valve conductance, ADC noise, hysteresis band, the controller's model and the
   calibration, minimising the RMS log ratio to the printed RMSEs
   (:func:`study.explain.experiment_eval.distance`). Trials are asked in fixed batches
   of :data:`BATCH` and their runs spread over the workers, so the result does not
   depend on the number of workers. The study is journaled in ``experiment_optuna.journal``.

:func:`run` writes ``experiment_sweep.csv``, ``experiment_fit.csv``,
``experiment_trials.parquet``, ``experiment_plausibility.csv``, ``experiment_stiffness.png``
into an existing folder and returns the markdown section of the report. Standalone:
``python -m study.explain.experiment --out DIR [--trials N] [--seed S] [--workers W]``.

A fit is evidence of consistency, not proof: other settings may give the same numbers.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from study.explain import experiment_ecoflex as ecoflex
from study.explain.experiment_eval import (
    DURATION,
    PERIOD,
    STOPPED_LOG_RATIO,
    TwinParams,
    distance,
    evaluate_many,
    log_ratios,
    standstill_rmse,
)

COMMAND = "python -m study.explain.experiment"
#: trials asked from the sampler at a time (fixed: the result must not depend on the worker count)
BATCH = 8
#: the sweep's stiffness grid (N m/rad): it spans the Ecoflex beam band and the twin's effective 0.013
STIFFNESS_GRID = tuple(float(x) for x in np.geomspace(1e-5, 3e-2, 14))

#: the joint search space: name -> (kind, low, high, log, unit, where the range comes from)
SPACE = {
    "stiffness": ("float", 1e-5, 3e-2, True, "N m/rad",
                  "below the Ecoflex beam band (2e-5) to above the twin's effective 0.013"),
    "damping": ("float", 1e-5, 3e-3, True, "N m s/rad", "damping ratio ~0.01-3 over the stiffness range"),
    "valve_delay": ("float", 0.002, 0.030, False, "s", "fast solenoid valves to slow ones (VT307: 10-20 ms assumed)"),
    "conductance": ("float", 0.005, 0.1, True, "dm^3/(s bar)",
                    "needle valve in series (twin: 0.02): 4x slower to 5x faster filling"),
    "noise_lsb": ("float", 0.0, 4.0, False, "LSB rms", "none to twice the STM32's +-2 LSB TUE"),
    "band": ("float", 100.0, 3000.0, True, "Pa", "hysteresis band (1 kPa default): ~1 pressure LSB to 3 kPa"),
    "model": ("cat", ("paper", "twin"), None, None, "", "(36) alone (A3) or with the twin's elastomer"),
    "calibration": ("cat", ("linear", "exact"), None, None, "",
                    "experiment.toml's linear map or a perfect one (the paper calibrated with a camera)"),
}


@dataclass(frozen=True)
class Plan:
    """What :func:`run` computes; the defaults are the study's, tests shrink them."""

    stiffness: tuple[float, ...] = STIFFNESS_GRID  #: N m/rad, the sweep grid
    models: tuple[str, ...] = ("paper", "twin")  #: controller models swept
    duration: float = DURATION  #: s per run (A8)
    schemes: tuple[str, ...] | None = None  #: default experiment.toml [run].schemes


@dataclass(frozen=True)
class Outcome:
    """The results of :func:`run` (also written as files)."""

    sweep: pd.DataFrame  #: stiffness, model, scheme, rmse_deg, paper_deg, ...
    thresholds: pd.DataFrame  #: model, scheme, paper_deg, k_reached (largest swept k_e with rmse <= paper)
    trials: pd.DataFrame  #: one row per trial of every search: search, parameters, value, RMSE per scheme
    fit: pd.DataFrame  #: scheme, paper, fitted, reference, log_ratio (joint search), then the paper-model search's
    best: dict  #: search name -> its best TwinParams
    plausibility: pd.DataFrame  #: search, setting, value, unit, plausible range, verdict
    ecoflex: ecoflex.EcoflexStiffness

    def to_pandas(self) -> pd.DataFrame:
        return self.fit


def paper_rmse() -> dict[str, float]:
    from study.experiment.analysis import paper_rmse as read

    return read()


def _schemes(plan: Plan) -> tuple[str, ...]:
    if plan.schemes is not None:
        return plan.schemes
    from study.settings.experiment import load_experiment

    return load_experiment().schemes


# ---------------------------------------------------------------- 1. the stiffness sweep
def sweep(plan: Plan = Plan(), *, workers: int = 1, progress: bool = False) -> pd.DataFrame:
    """RMSE of each scheme against k_e, per controller model; every other setting as in twin.toml."""
    schemes, paper = _schemes(plan), paper_rmse()
    items = [(TwinParams(stiffness=k, model=m), s) for m in plan.models for k in plan.stiffness for s in schemes]
    rows = evaluate_many(items, duration=plan.duration, workers=workers, progress=progress, desc="stiffness sweep")
    out = pd.DataFrame(rows)
    out.insert(0, "model", [p.model for p, _ in items])
    out.insert(0, "stiffness", [p.stiffness for p, _ in items])
    out.insert(out.columns.get_loc("rmse_deg") + 1, "paper_deg", out["scheme"].map(paper))
    return out


#: a run whose RMSE is within this fraction of the standstill RMSE counts as never having left q = 0
STANDSTILL_TOL = 0.02


def thresholds(sw: pd.DataFrame, duration: float = DURATION) -> pd.DataFrame:
    """Per model and scheme: the largest swept stiffness at which a completed run reaches the printed RMSE
    (rmse <= paper), NaN if none does; the smallest RMSE of the sweep; whether the actuator ever moved
    (some run's RMSE differs from the standstill RMSE by more than :data:`STANDSTILL_TOL` of it)."""
    still = standstill_rmse(duration)
    rows = []
    for (model, scheme), g in sw.groupby(["model", "scheme"], sort=False):
        ok = g[(g["rmse_deg"] <= g["paper_deg"]) & (g["stop_reason"] == "completed")]
        best = g.loc[g["rmse_deg"].idxmin()]
        rows.append({"model": model, "scheme": scheme, "paper_deg": float(g["paper_deg"].iloc[0]),
                     "k_reached": float(ok["stiffness"].max()) if len(ok) else math.nan,
                     "min_rmse_deg": float(best["rmse_deg"]), "k_at_min": float(best["stiffness"]),
                     "moves": bool(((g["rmse_deg"] - still).abs() > STANDSTILL_TOL * still).any())})
    return pd.DataFrame(rows)


# ---------------------------------------------------------------- 2. the joint search
def _suggest(trial, fixed: dict) -> TwinParams:
    kw = dict(fixed)
    for name, (kind, lo, hi, log, *_rest) in SPACE.items():
        if name in fixed:
            continue
        kw[name] = trial.suggest_categorical(name, lo) if kind == "cat" else trial.suggest_float(name, lo, hi, log=log)
    return TwinParams(**kw)


#: the two searches of :func:`run`: name -> settings held fixed
SEARCHES = {"joint": {}, "paper-model": {"model": "paper"}}


def search(trials: int, *, seed: int, workers: int = 1, progress: bool = False, plan: Plan = Plan(),
           journal: Path | None = None, fixed: dict | None = None, name: str = "joint") -> pd.DataFrame:
    """Optuna TPE over :data:`SPACE` (less the ``fixed`` settings), ``trials`` trials in batches of
    :data:`BATCH`; one row per trial."""
    fixed = dict(fixed or {})
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = None
    if journal is not None:
        from optuna.storages import JournalStorage
        from optuna.storages.journal import JournalFileBackend

        storage = JournalStorage(JournalFileBackend(str(journal)))
    sampler = optuna.samplers.TPESampler(seed=seed, n_startup_trials=min(2 * BATCH, max(1, trials // 3)),
                                         constant_liar=True)
    study = optuna.create_study(direction="minimize", sampler=sampler, storage=storage,
                                study_name=f"experiment-{name}", load_if_exists=False)
    schemes, paper = _schemes(plan), paper_rmse()
    records = []
    from study.common.cli import progress as bar_of

    with bar_of(total=trials, desc=f"experiment search ({name})", unit="trial", quiet=not progress) as bar:
        done = 0
        while done < trials:
            batch = [study.ask() for _ in range(min(BATCH, trials - done))]
            params = [_suggest(t, fixed) for t in batch]
            rows = evaluate_many([(p, s) for p in params for s in schemes], duration=plan.duration, workers=workers)
            for i, (t, p) in enumerate(zip(batch, params, strict=True)):
                got = pd.DataFrame(rows[i * len(schemes):(i + 1) * len(schemes)])
                value = distance(got, paper)
                study.tell(t, value)
                rec = {"search": name, "trial": t.number, **p.as_dict(), "value": value,
                       "stopped": int((got["stop_reason"] != "completed").sum())}
                rec.update({f"rmse_{r['scheme']}": r["rmse_deg"] for _, r in got.iterrows()})
                records.append(rec)
            done += len(batch)
            bar.update(len(batch))
            bar.set_postfix(best=f"{study.best_value:.3f}")
    return pd.DataFrame(records)


def best_params(trials: pd.DataFrame) -> TwinParams:
    """The lowest-distance trial's settings (the first of equals)."""
    r = trials.loc[trials["value"].idxmin()]
    return TwinParams(**{k: (r[k] if SPACE[k][0] == "cat" else float(r[k])) for k in SPACE})


# ---------------------------------------------------------------- plausibility of a reading
def plausibility(p: TwinParams, band: ecoflex.EcoflexStiffness) -> pd.DataFrame:
    """Each setting of ``p`` against what a real rig of the paper's kind could have (argued ranges)."""
    from study.experiment.rig import protocol as proto
    from study.experiment.rig.twin import Twin

    p = p.resolved()
    _, twin = p.configs()
    tw = Twin(twin)
    wn, zeta = tw.small_signal()
    fill = tw.pressure_rate(0.0, proto.INFLATE) / 1e3
    rows = [
        ("stiffness", p.stiffness, "N m/rad", f"Ecoflex 00-30 beam band {band.low:.2g}-{band.high:.2g}; the twin's "
         "effective (pressure-curve) value 0.013", band.low <= p.stiffness <= band.high),
        ("damping", p.damping, "N m s/rad", "any value that gives a plausible damping ratio (next row)", True),
        ("damping ratio", zeta, "", "0.05-2 for a silicone actuator (linearised at q = 0)", 0.05 <= zeta <= 2.0),
        ("natural frequency", wn, "rad/s", "sqrt((k_e + m g L/12)/M(0)), for information", True),
        ("valve_delay", p.valve_delay * 1e3, "ms", "5-30 ms for a small direct-operated solenoid valve (VT307 "
         "response time not published; twin assumes 15)", 0.005 <= p.valve_delay <= 0.030),
        ("conductance", p.conductance, "dm^3/(s bar)", "needle valve in series: any setting of an adjustable "
         "valve (an assumption of the twin)", True),
        ("fill rate", fill, "kPa/s", "choked filling at 0 kPa through valve + needle valve, for information", True),
        ("noise_lsb", p.noise_lsb, "LSB rms", "<= 2 (STM32F103 +-2 LSB total unadjusted error)", p.noise_lsb <= 2.0),
        ("band", p.band, "Pa", ">= 130 Pa (one pressure LSB); the paper gives no valve logic", p.band >= 130.0),
        ("model", p.model, "", "'paper' is (36) as printed; 'twin' is a model the paper does not state",
         p.model == "paper"),
        ("calibration", p.calibration, "", "the paper calibrated the flex sensor with a camera: 'exact' is its "
         "ideal, 'linear' our default", True),
    ]
    return pd.DataFrame(rows, columns=["setting", "value", "unit", "plausible", "plausible_ok"])


# ---------------------------------------------------------------- figure
def figure(sw: pd.DataFrame, band: ecoflex.EcoflexStiffness, path: Path) -> Path:
    """RMSE vs stiffness per scheme (log x), one panel per controller model, printed RMSEs as dashes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    import softsmc

    models = list(dict.fromkeys(sw["model"]))
    fig, axes = plt.subplots(1, len(models), figsize=(6.2 * len(models), 4.6), sharey=True, squeeze=False)
    titles = {"paper": "controller model (36) as printed (A3)", "twin": "controller model knows the elastomer"}
    for ax, model in zip(axes[0], models, strict=True):
        g = sw[sw["model"] == model]
        ax.axvspan(band.low, band.high, color="0.85", zorder=0, label="Ecoflex 00-30 beam stiffness band")
        ax.axvline(band.central, color="0.55", lw=1.0, ls=":", zorder=0, label="Ecoflex central estimate")
        ax.axvline(0.013, color="0.3", lw=1.0, ls="-.", zorder=0, label="twin default (effective) 0.013")
        for i, (scheme, gs) in enumerate(g.groupby("scheme", sort=False)):
            spec = softsmc.get_scheme(scheme)
            done = gs["stop_reason"] == "completed"
            ax.plot(gs["stiffness"], gs["rmse_deg"], "-", marker="osD^v"[i % 5], mfc="none", ms=4 + 1.5 * (3 - i % 4),
                    color=spec.color, lw=1.3, label=spec.label)  # open markers of falling size: overlaps stay visible
            if (~done).any():
                ax.plot(gs["stiffness"][~done], gs["rmse_deg"][~done], "x", color=spec.color, ms=8)
            ax.axhline(float(gs["paper_deg"].iloc[0]), color=spec.color, ls="--", lw=1.0, alpha=0.8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.yaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
        ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_yticks([2, 3, 5, 10, 20, 30, 50])
        ax.set_xlabel("elastomer stiffness $k_e$ (N m/rad)")
        ax.set_title(titles.get(model, model), fontsize=10)
        ax.grid(alpha=0.3, which="both")
    axes[0, 0].set_ylabel("angle RMSE, measured angle (deg)")
    axes[0, 0].legend(fontsize=7, loc="lower left")
    fig.suptitle("Experiment on the twin: RMSE vs elastomer stiffness (dashes: the paper's printed RMSEs; "
                 "x: stopped by a safety check)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# ---------------------------------------------------------------- markdown
def _g(x: float, digits: int = 3) -> str:
    return "none" if not math.isfinite(x) else f"{x:.{digits}g}"


def _labels(schemes) -> dict[str, str]:
    import softsmc

    return {s: softsmc.get_scheme(s).label for s in schemes}


def markdown(o: Outcome, plan: Plan, trials: dict[str, int], seed: int) -> str:
    """The report section: the argument, the tables, the conclusion."""
    e = o.ecoflex
    label = _labels(o.fit["scheme"])
    two = o.sweep.dropna(subset=["rmse_2periods_deg"])
    rel = (two["rmse_2periods_deg"] / two["rmse_deg"] - 1.0).abs()
    L = ["## The experiment: what it takes to reach the printed RMSEs", "",
         f"Each evaluation is the `--rig sim` experiment (twin, experiment gains A5, trajectory A8, valve "
         f"policy, safety checks) for {plan.duration:g} s per scheme, with the RMSE of the experiment analysis "
         f"(measured angle against q_d, deg). An actuator that never leaves 0 scores "
         f"{standstill_rmse(plan.duration):.2f} deg."]
    if len(rel):
        L[-1] += (f" Horizon: the experiment's 40 s (A8); over the first two periods of q_d ({2 * PERIOD:.1f} s) "
                  f"the RMSE differs from the 40 s one by up to {100 * rel.max():.0f} % (median "
                  f"{100 * rel.median():.0f} %) over the sweep, so a shorter horizon would be another quantity.")
    L += ["", "### Stiffness sweep", "",
          "The paper's controller and gains; every other twin setting at its twin.toml value. k reached: the "
          "largest swept stiffness at which the run reaches the printed RMSE; moves: the actuator left 0 at some "
          "stiffness.", "",
          "| model | scheme | paper (deg) | k reached (N m/rad) | smallest RMSE (deg) | at k (N m/rad) | moves |",
          "|---|---|---|---|---|---|---|"]
    for _, r in o.thresholds.iterrows():
        L.append(f"| {r['model']} | {label.get(r['scheme'], r['scheme'])} | {r['paper_deg']:g} | "
                 f"{_g(r['k_reached'])} | {r['min_rmse_deg']:.2f} | {r['k_at_min']:.3g} | "
                 f"{'yes' if r['moves'] else 'no'} |")
    L += ["", "**Ecoflex 00-30 PneuNet of this size** (beam theory k_e = E I / L, "
          "`study/explain/experiment_ecoflex.py`): "
          f"central {e.central:.2g} N m/rad, band {e.low:.2g}-{e.high:.2g} N m/rad, from E = "
          f"{e.e_low_pa / 1e3:.0f}-{e.e_high_pa / 1e3:.0f} kPa (100 % modulus {e.modulus_100_pa / 1e3:.0f} kPa, "
          f"neo-Hookean E = 3 mu = {e.e_neo_hookean_pa / 1e3:.0f} kPa), width {1e3 * e.width_m:.0f} mm, "
          f"continuous layer {1e3 * e.layer_m:.0f} mm (H3 - H1, our reading of Appendix B), total height "
          f"{1e3 * e.height_m:.0f} mm, L = {e.length_m:g}-{e.length_long_m:g} m. Sources: "
          + "; ".join(ecoflex.SOURCES) + ". The twin's 0.013 N m/rad is an effective stiffness (the pressure "
          "that bends a PneuNet to 90 deg also inflates its walls, which tau = k_p p leaves out), above this "
          "band.", "", "![RMSE vs stiffness](experiment_stiffness.png)", ""]
    L += [f"### Searches (Optuna TPE, seed {seed}): joint ({trials['joint']} trials) and paper model only "
          f"({trials['paper-model']} trials)", "",
          "Objective: RMS over the schemes of ln(ours/paper); a run stopped by a safety check counts as "
          f"|ln| = {STOPPED_LOG_RATIO:g}. The second search holds the controller's model at the paper's (36). "
          "Space:", "", "| setting | range | unit | why |", "|---|---|---|---|"]
    for name, (kind, lo, hi, log, unit, why) in SPACE.items():
        rng = " / ".join(lo) if kind == "cat" else f"{lo:g}-{hi:g}{' (log)' if log else ''}"
        L.append(f"| {name} | {rng} | {unit} | {why} |")
    vals = o.trials.groupby("search")["value"].min()
    L += ["", f"Best distance: joint {vals['joint']:.3f} (a factor of {math.exp(vals['joint']):.2f} on average), "
          f"paper model {vals['paper-model']:.3f} (a factor of {math.exp(vals['paper-model']):.2f}); reference = "
          "the default twin with the paper's model.", "",
          "| scheme | paper (deg) | fitted, joint (deg) | ln(fit/paper) | fitted, paper model (deg) | ln(fit/paper) "
          "| reference (deg) |", "|---|---|---|---|---|---|---|"]
    for _, r in o.fit.iterrows():
        L.append(f"| {label[r['scheme']]} | {r['paper']:g} | {r['fitted']:.2f} | {r['log_ratio']:+.2f} | "
                 f"{r['fitted_paper_model']:.2f} | {r['log_ratio_paper_model']:+.2f} | {r['reference']:.2f} |")
    L += ["", "Are the best readings physically plausible?", "",
          "| setting | joint best | paper-model best | unit | plausible |", "|---|---|---|---|---|"]
    pj = o.plausibility[o.plausibility["search"] == "joint"].set_index("setting")
    pp = o.plausibility[o.plausibility["search"] == "paper-model"].set_index("setting")

    def cell(row) -> str:
        v = row["value"] if isinstance(row["value"], str) else f"{row['value']:.3g}"
        return v if row["plausible_ok"] else f"**{v}** (no)"

    for setting, r in pj.iterrows():
        L.append(f"| {setting} | {cell(r)} | {cell(pp.loc[setting])} | {r['unit']} | {r['plausible']} |")
    top = o.trials[o.trials["search"] == "joint"].nsmallest(min(10, len(o.trials)), "value")

    def counts(col: str) -> str:
        return ", ".join(f"{k} {int(v)}" for k, v in top[col].value_counts().items())

    L += ["", f"Spread of the {len(top)} best joint trials: model {counts('model')}; calibration "
          f"{counts('calibration')}; stiffness {top['stiffness'].min():.2g}-{top['stiffness'].max():.2g} N m/rad; "
          f"valve delay {1e3 * top['valve_delay'].min():.0f}-{1e3 * top['valve_delay'].max():.0f} ms; band "
          f"{top['band'].min():.0f}-{top['band'].max():.0f} Pa; noise {top['noise_lsb'].min():.2f}-"
          f"{top['noise_lsb'].max():.2f} LSB.", ""]
    L += ["### Conclusion", "", conclusion(o, plan), ""]
    return "\n".join(L)


def conclusion(o: Outcome, plan: Plan = Plan()) -> str:
    """One paragraph, worded from the numbers."""
    th, e = o.thresholds, o.ecoflex
    label = _labels(th["scheme"].unique())
    parts = []
    for model, words in (("paper", "the paper's model (36)"), ("twin", "a model that knows the elastomer")):
        g = th[th["model"] == model]
        if g.empty:
            continue
        hit = g[g["k_reached"].notna()]
        still = g[~g["moves"]]
        t = f"With {words}, "
        if len(hit):
            t += ", ".join(f"{label[r['scheme']]} reaches its printed RMSE at k_e <= {r['k_reached']:.2g} N m/rad"
                           for _, r in hit.iterrows())
        else:
            t += (f"no scheme reaches its printed RMSE at any k_e from {o.sweep['stiffness'].min():.1g} to "
                  f"{o.sweep['stiffness'].max():.1g} N m/rad (smallest RMSE {g['min_rmse_deg'].min():.1f} deg)")
        if len(still):
            t += ("; " + " and ".join(label[x] for x in still["scheme"])
                  + (" never leave" if len(still) > 1 else " never leaves")
                  + " 0 (the command stays inside the valves' hysteresis band)")
        parts.append(t + ".")
    s1 = " ".join(parts) + f" The Ecoflex beam band is {e.low:.2g}-{e.high:.2g} N m/rad."
    ok = o.plausibility.set_index(["search", "setting"])["plausible_ok"]
    s2 = []
    for name, b in o.best.items():
        bad = [k for (srch, k), v in ok.items() if srch == name and not v]
        val = float(o.trials[o.trials["search"] == name]["value"].min())
        s2.append(f"the {name} search's best (distance {val:.2f}: '{b.model}' model, '{b.calibration}' calibration, "
                  f"k_e = {b.stiffness:.2g} N m/rad, {1e3 * b.valve_delay:.0f} ms valve delay, {b.band:.0f} Pa band, "
                  f"{b.noise_lsb:.1f} LSB noise) is "
                  + ("plausible in every setting" if not bad else "outside its plausible range in " + ", ".join(bad)))
    return (s1 + " In the searches, " + "; ".join(s2) + ". A fit is evidence of consistency, not proof: it shows "
            "settings under which the printed numbers appear on this twin, not that the paper's rig had them.")


# ---------------------------------------------------------------- everything
def best_trials(trials: pd.DataFrame, n: int = 10) -> pd.DataFrame:
    """The ``n`` best trials of each search (lowest distance first), the columns of the trials table."""
    return (trials.sort_values(["search", "value", "trial"], kind="stable")
            .groupby("search", sort=False).head(n).reset_index(drop=True))


def run(out_dir: Path, *, trials: int, seed: int, workers: int, progress: bool, plan: Plan = Plan()) -> str:
    """Sweep, both searches, tables and figure into ``out_dir`` (an existing folder); returns the markdown section.

    The joint search runs ``trials`` trials, the paper-model search ``max(1, trials // 2)``.
    """
    from study.common.io import write_parquet

    out_dir = Path(out_dir)
    if trials < 1:
        from study.common.errors import StudyError

        raise StudyError(f"--trials = {trials} must be >= 1")
    band = ecoflex.estimate()
    paper = paper_rmse()
    schemes = _schemes(plan)
    sw = sweep(plan, workers=workers, progress=progress)
    th = thresholds(sw, plan.duration)
    n = {"joint": trials, "paper-model": max(1, trials // 2)}
    tr = pd.concat([search(n[name], seed=seed, workers=workers, progress=progress, plan=plan, fixed=fixed, name=name,
                           journal=out_dir / "experiment_optuna.journal") for name, fixed in SEARCHES.items()],
                   ignore_index=True)
    best = {name: best_params(tr[tr["search"] == name]) for name in SEARCHES}
    runs = [(best["joint"], s) for s in schemes] + [(best["paper-model"], s) for s in schemes] + \
        [(TwinParams(), s) for s in schemes]
    rows = pd.DataFrame(evaluate_many(runs, duration=plan.duration, workers=workers))
    k = len(schemes)
    fj, fp, ref = rows.iloc[:k], rows.iloc[k:2 * k], rows.iloc[2 * k:]
    fit = pd.DataFrame({"scheme": list(schemes), "paper": [paper[s] for s in schemes],
                        "fitted": fj["rmse_deg"].to_numpy(), "reference": ref["rmse_deg"].to_numpy(),
                        "log_ratio": log_ratios(fj, paper).to_numpy(),
                        "fitted_paper_model": fp["rmse_deg"].to_numpy(),
                        "log_ratio_paper_model": log_ratios(fp, paper).to_numpy()})
    pl = pd.concat([plausibility(b, band).assign(search=name) for name, b in best.items()], ignore_index=True)
    pl = pl[["search", *[c for c in pl.columns if c != "search"]]]
    o = Outcome(sweep=sw, thresholds=th, trials=tr, fit=fit, best=best, plausibility=pl, ecoflex=band)
    sw.to_csv(out_dir / "experiment_sweep.csv", index=False, float_format="%.6g")
    th.to_csv(out_dir / "experiment_thresholds.csv", index=False, float_format="%.6g")
    fit.to_csv(out_dir / "experiment_fit.csv", index=False, float_format="%.6g")
    pl.to_csv(out_dir / "experiment_plausibility.csv", index=False, float_format="%.6g")
    band.to_pandas().to_csv(out_dir / "experiment_ecoflex.csv", index=False, float_format="%.6g")
    best_trials(tr).to_csv(out_dir / "experiment_best_trials.csv", index=False, float_format="%.6g")
    write_parquet(tr, out_dir / "experiment_trials.parquet",
                  {"what": "explain --experiment trials", "seed": seed, "trials": n, "batch": BATCH,
                   "duration_s": plan.duration, "best": {k2: b.as_dict() for k2, b in best.items()}})
    figure(sw, band, out_dir / "experiment_stiffness.png")
    return markdown(o, plan, n, seed)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="output folder (created; replaced only if this package wrote it)")
    p.add_argument("--trials", type=int, default=120,
                   help="joint-search trials (the paper-model search runs half as many; ~4 s of CPU per trial)")
    p.add_argument("--seed", type=int, default=0, help="sampler seed")
    p.add_argument("--workers", type=int, default=1, help="worker processes (1: in-process)")


def main(argv: list[str] | None = None) -> int:
    from study.common.cli import HelpFormatter, run_main
    from study.common.errors import StudyError
    from study.common.io import atomic_dir

    ap = argparse.ArgumentParser(prog=COMMAND, description=__doc__.splitlines()[0], formatter_class=HelpFormatter)
    add_arguments(ap)
    args = ap.parse_args(argv)

    def go() -> int:
        if args.workers < 1:
            raise StudyError(f"--workers = {args.workers} must be >= 1")
        if args.trials < 1:
            raise StudyError(f"--trials = {args.trials} must be >= 1")
        with atomic_dir(args.out, command=COMMAND) as tmp:
            text = run(tmp, trials=args.trials, seed=args.seed, workers=args.workers, progress=True)
            (tmp / "report.md").write_text("# explain --experiment\n\n" + text)
        print(f"wrote {Path(args.out).resolve()}: report.md, experiment_*")
        return 0

    return run_main(go, (StudyError,), exiting=argv is None)


if __name__ == "__main__":
    sys.exit(main())
