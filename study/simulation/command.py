"""``python -m study simulate``: the simulation study of section 5.2.

Runs every scheme of Table 1 and the ablations of the proposed scheme
(:mod:`study.simulation.ablations`) with the configuration of :mod:`study.simulation.config`, writes one
parquet table per scheme plus the step-refinement statistics (A7), then regenerates
Table 2, the ablation table, Figures 3-8 and the Rerun recording from those files,
reruns each erratum's other readings (:mod:`study.simulation.effects`) and writes the report,
which only reads these tables. Output goes to a temporary folder that replaces
``--out`` only on success.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import pandas as pd

import softsmc
from softsmc import metrics
from study.common import budget
from study.common.io import atomic_dir, check_out, write_parquet
from study.simulation import config as config_mod

#: derived columns added to every run table (the true tracking errors of Figs. 6-8)
DERIVED = ("err_q", "err_qdot")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=None, help="study config (default data/configs/simulation.toml)")
    p.add_argument("--out", default="results/simulation",
                   help="output folder (default results/simulation). It is replaced, atomically and only on "
                        "success, if it is empty or was written by this package; a folder holding anything else "
                        "is refused and left untouched")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key, e.g. simulation.dt=1e-5 or variants.hosm-ftsm.E9=literal")
    p.add_argument("--variant", dest="variants", action="append", default=[], metavar="NAME",
                   help="errata preset: reference, literal, or ID=READING: an erratum's (e.g. E7=literal) or a "
                        "metric reading's (A6=zero-crossing, A9=measured, A10=observer, A11=never)")
    p.add_argument("--scheme", dest="schemes", action="append", default=None, metavar="NAME",
                   help=f"run only these schemes (repeatable; valid: {', '.join(softsmc.SCHEME_NAMES)})")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args) -> int:
    cfg = config_mod.load(args.config, args.sets, args.variants, args.schemes)
    out = check_out(args.out, inputs=[args.config] if args.config else [])
    check_study_size(cfg, "simulate", quiet=args.quiet, out=out)
    summary = run_study(cfg, out, progress=not args.quiet, inputs=[args.config] if args.config else [])
    print_summary(summary)
    return 0


# --------------------------------------------------------------------------------------
# runs
# --------------------------------------------------------------------------------------
def run_table(res: softsmc.Result) -> pd.DataFrame:
    """The tidy table of one run: one row per recorded sample, every signal, plus the true errors."""
    df = res.to_pandas()
    df["err_q"] = df["q"] - df["qd"]
    df["err_qdot"] = df["qdot"] - df["qd_dot"]
    df.attrs = {}
    return df


def simulate_scheme(cfg: config_mod.StudyConfig, scheme: str) -> tuple[pd.DataFrame, dict]:
    """Run one scheme; return its table and the metadata stored with it."""
    res = softsmc.simulate(scheme, **cfg.simulate_kwargs(scheme))
    meta = {"kind": "run", "scheme": scheme, "study_config": cfg.data, "config_source": cfg.source,
            "run_config": res.config, "stats": res.stats, "du_hist": res.du_hist.tolist()}
    return run_table(res), meta


def peak_kind(scheme: str) -> str:
    """Which per-dt peak the singularity indicator (A7) follows: the negative-power term if the law has one."""
    return "max_abs_u" if "singular_term" in softsmc.get_scheme(scheme).absent else "max_singular_term"


def refine(cfg: config_mod.StudyConfig, scheme: str, dt: float) -> dict:
    """Rerun ``scheme`` at step ``dt`` over the refinement horizon (A7); its statistics as a row."""
    ref = cfg["refinement"]
    n = max(1, int(round(ref["T"] / dt)))
    res = softsmc.simulate(scheme, **cfg.simulate_kwargs(scheme, T=ref["T"], dt=dt, decimation=n))
    st = res.stats
    kind = peak_kind(scheme)
    return {
        "scheme": scheme, "dt": dt, "T": ref["T"], "steps": int(st["steps"]),
        "diverged": bool(st["diverged"]), "t_diverged": st["t_diverged"],
        "jump": metrics.jump_quantile(res.du_hist, ref["jump_quantile"]), "max_du": st["max_du"],
        "max_abs_u": st["max_abs_u"], "max_singular_term": st["max_singular_term"],
        "zero_base_events": st["zero_base_events"],
        "min_neg_power_base": st["min_neg_power_base"], "peak_kind": kind, "peak": st[kind],
        "du_hist": res.du_hist.tolist(),
    }  # fmt: skip


def parallel_map(fn, items: list, workers: int, desc: str, progress: bool = True) -> list:
    """``[fn(x) for x in items]`` on threads (the compiled loop releases the GIL), in order.

    Cancellable: one Ctrl-C or SIGTERM drops the queued runs at once (:mod:`study.common.parallel`).
    """
    from study.common import parallel

    return parallel.pmap(fn, items, backend="threads", workers=workers or 0, desc=desc, unit="run",
                         quiet=not progress)


def simulate_all(cfg: config_mod.StudyConfig, progress: bool = True, schemes: tuple[str, ...] | None = None):
    """Every scheme (default: the study's) at the reference step, then its refinement runs.

    One pool runs them all. Returns (runs, refinement): scheme -> (table, metadata), and the
    refinement rows of every scheme.
    """
    schemes = cfg.schemes if schemes is None else tuple(schemes)
    jobs = [(s, None) for s in schemes] + [(s, dt) for s in schemes for dt in cfg["refinement"]["dts"]]

    def one(job):
        scheme, dt = job
        return simulate_scheme(cfg, scheme) if dt is None else refine(cfg, scheme, dt)

    results = parallel_map(one, jobs, cfg["execution"]["workers"], "simulate", progress)
    runs = {s: r for (s, dt), r in zip(jobs, results, strict=True) if dt is None}
    ref_rows = [r for (_, dt), r in zip(jobs, results, strict=True) if dt is not None]
    return runs, pd.DataFrame(ref_rows)


# --------------------------------------------------------------------------------------
# the study
# --------------------------------------------------------------------------------------
def check_study_size(cfg: config_mod.StudyConfig, what: str, repeats: int = 1, quiet: bool = False, out=None):
    """Refuse, before any work, a study whose runs record too few samples or cannot fit in memory (or, with
    ``out``, on the disk there)."""
    sim, ref = cfg["simulation"], cfg["refinement"]
    n = len(cfg.schemes)
    ref_steps = n * sum(ref["T"] / dt for dt in ref["dts"])
    est = budget.estimate(sim["T"], sim["dt"], sim["decimation"], runs=n * repeats,
                          refinement_steps=ref_steps * repeats, workers=cfg["execution"]["workers"] or os.cpu_count())
    return budget.check(est, what, quiet=quiet, out=out)


def run_study(cfg: config_mod.StudyConfig, out: str | Path, progress: bool = True, inputs=()) -> dict:
    """Run the whole study into ``out`` (atomically). Returns a summary with the phase timings."""
    from study.simulation import ablations, effects, figures, recording, report, tables

    out = check_out(out, inputs=inputs)
    timings: dict[str, float] = {}
    t_all = time.perf_counter()
    written: list[str] = []
    extra = ablations.names(cfg)
    say = _phase_lines(progress)
    with atomic_dir(out, command="python -m study simulate", inputs=inputs) as tmp:
        say(f"simulating {len(cfg.schemes) + len(extra)} runs ({len(cfg.schemes)} schemes, {len(extra)} ablations) "
            f"and their refinement runs")
        t0 = time.perf_counter()
        all_runs, refinement = simulate_all(cfg, progress, cfg.schemes + extra)
        for scheme, (df, meta) in all_runs.items():
            write_parquet(df, tmp / "runs" / f"{scheme}.parquet", meta)
        write_parquet(refinement, tmp / "runs" / "refinement.parquet",
                      {"kind": "refinement", "study_config": cfg.data, "config_source": cfg.source})
        written.append("runs/")
        timings["simulation"] = time.perf_counter() - t0
        runs = {s: all_runs[s] for s in cfg.schemes}

        say("Table 2 and the ablation table")
        t0 = time.perf_counter()
        frames = {s: df for s, (df, _) in runs.items()}
        stats = {s: meta["stats"] for s, (_, meta) in runs.items()}
        t2 = tables.table2(frames, refinement, cfg.data, stats)
        tables.write(t2, tmp)
        written += ["table2.csv", "table2.md"]
        if extra:
            written += ablations.write(ablations.table(all_runs, refinement, cfg.data, extra), tmp)
        timings["tables"] = time.perf_counter() - t0

        say("Figures 3-8")
        t0 = time.perf_counter()
        figures.draw_all(frames, tmp / "figures", cfg.data, t2)
        written.append("figures/")
        timings["figures"] = time.perf_counter() - t0

        if cfg["output"]["errata_effects"]:
            say("the errata effects (each erratum's other readings, rerun)")
            t0 = time.perf_counter()
            written += tables.write_effects(effects.errata_effects(cfg, t2, progress), tmp, cfg.data, cfg.source)
            timings["errata_effects"] = time.perf_counter() - t0
        say("the report")
        t0 = time.perf_counter()
        report.write(tmp, t2, cfg)
        written.append("report.md")
        timings["report"] = time.perf_counter() - t0

        if cfg["output"]["recording"]:  # after the report: its Verdict tab shows the claims, errata and effects
            say("the recording (recordings/simulation.rrd)")
            t0 = time.perf_counter()
            md = tmp / ablations.MD
            recording.write(tmp / "recordings" / "simulation.rrd", frames, t2, cfg,
                            ablation_runs={s: all_runs[s][0] for s in extra}, effects=tables.read_effects(tmp),
                            ablation_md=md.read_text() if md.is_file() else None)
            written.append("recordings/simulation.rrd")
            timings["recording"] = time.perf_counter() - t0

        timings["total"] = time.perf_counter() - t_all
        summary = {"out": str(out), "written": written + ["timings.json"], "timings_s": timings,
                   "schemes": list(cfg.schemes), "ablations": list(extra), "softsmc_version": softsmc.__version__,
                   "diverged": {s: float(m["stats"]["t_diverged"]) for s, (_, m) in all_runs.items()
                                if m["stats"]["diverged"]}}  # fmt: skip
        (tmp / "timings.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _phase_lines(progress: bool):
    """``say(text)``: one line per phase on stderr when it is not a terminal (a log, ``make reproduce | tee``,
    CI), where no progress bar shows; a terminal gets the bars instead, ``--quiet`` neither."""
    from study.common.cli import _isatty

    t0 = time.perf_counter()
    loud = progress and not _isatty(sys.stderr)

    def say(text: str) -> None:
        if loud:
            print(f"simulate [{time.perf_counter() - t0:5.1f} s]: {text}", file=sys.stderr, flush=True)

    return say


def print_summary(summary: dict) -> None:
    t = summary["timings_s"]
    total = t["total"]
    parts = ", ".join(f"{k} {v:.2f} s ({100 * v / total:.0f} %)" for k, v in t.items() if k != "total")
    print(f"wall time {total:.2f} s: {parts}")
    for s, td in summary["diverged"].items():
        where = "Table 2, curves truncated" if s in summary["schemes"] else "the ablation table"
        print(f"note: {s} diverged at t = {td:.4g} s (row marked in {where})")
    print(f"wrote {summary['out']}/: " + ", ".join(summary["written"]))

