"""The runs of the simulation study: every scheme of Table 1 and the ablations at the reference step, and the
step-refinement runs (A7), on one pool of threads, written as one parquet table per scheme plus
``runs/refinement.parquet``. Each table's metadata embeds the resolved configuration, so that every output
after this (:mod:`study.simulation.outputs`) is computed from the folder alone.
"""

from __future__ import annotations

import time
from pathlib import Path

import pandas as pd

import softsmc
from softsmc import metrics
from study.common import budget, parallel
from study.common.io import write_parquet
from study.simulation import config as config_mod

#: derived columns added to every run table (the true tracking errors of Figs. 6-8)
DERIVED = ("err_q", "err_qdot")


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


def peak_kind(scheme: str) -> str:
    """Which per-dt peak the singularity indicator (A7) follows: the negative-power term if the law has one."""
    return "max_abs_u" if "singular_term" in softsmc.get_scheme(scheme).absent else "max_singular_term"


def simulate_scheme(cfg: config_mod.StudyConfig, scheme: str, dt: float | None = None):
    """One run of ``scheme``: at the study's step, its (table, metadata); at a refinement step ``dt``, over the
    refinement horizon (A7), its statistics as a row."""
    ref = cfg.settings.refinement
    n = None if dt is None else max(1, int(round(ref.T / dt)))
    res = softsmc.simulate(scheme, **cfg.simulate_kwargs(scheme, **({} if dt is None else
                                                                   {"T": ref.T, "dt": dt, "decimation": n})))
    st = res.stats
    if dt is None:
        meta = {"kind": "run", "scheme": scheme, "study_config": cfg.data, "config_source": cfg.source,
                "run_config": res.config, "stats": st, "du_hist": res.du_hist.tolist()}
        return run_table(res), meta
    kind = peak_kind(scheme)
    return {
        "scheme": scheme, "dt": dt, "T": ref.T, "steps": int(st["steps"]),
        "diverged": bool(st["diverged"]), "t_diverged": st["t_diverged"],
        "jump": metrics.jump_quantile(res.du_hist, ref.jump_quantile), "max_du": st["max_du"],
        "max_abs_u": st["max_abs_u"], "max_singular_term": st["max_singular_term"],
        "zero_base_events": st["zero_base_events"],
        "min_neg_power_base": st["min_neg_power_base"], "peak_kind": kind, "peak": st[kind],
        "du_hist": res.du_hist.tolist(),
    }  # fmt: skip


def simulate_all(cfg: config_mod.StudyConfig, progress: bool = True, schemes: tuple[str, ...] | None = None, *,
                 folder: Path | None = None, first: tuple[str, ...] = (), on_first=None):
    """Every scheme (default: the study's) at the reference step, then its refinement runs.

    One pool of threads runs them, the longest runs first (the pool ends together; the results do not depend on
    the order). With ``folder``, the thread that ran a scheme writes its table to ``folder/runs/<scheme>.parquet``
    (beside the runs still going). The schemes of ``first`` run before all the others, and ``on_first(runs)``
    gets their (table, metadata) as soon as they are done (Figures 3-8 start drawing from them). Returns (runs,
    refinement): scheme -> (table, metadata), and the refinement rows of every scheme.
    """
    schemes = cfg.schemes if schemes is None else tuple(schemes)
    sim, ref = cfg.settings.simulation, cfg.settings.refinement
    jobs = [(s, None) for s in schemes] + [(s, dt) for s in schemes for dt in ref.dts]
    T, dt0, T_ref = sim.T, sim.dt, ref.T
    steps = {job: (T / dt0 if job[1] is None else T_ref / job[1]) for job in jobs}

    def one(job):
        out = simulate_scheme(cfg, *job)
        if folder is not None and job[1] is None:
            write_parquet(out[0], folder / "runs" / f"{job[0]}.parquet", out[1])
        return out

    ahead = [(s, None) for s in schemes if s in first]
    rest = sorted((j for j in jobs if j not in ahead), key=lambda j: -steps[j])
    results: dict = {}
    for batch in (ahead, rest):
        done = parallel.pmap(one, batch, backend="threads", workers=cfg.settings.execution.workers,
                             desc="simulate", unit="run", quiet=not progress)  # the compiled loop releases the GIL
        results.update(zip(batch, done, strict=True))
        if batch is ahead and ahead and on_first is not None:
            on_first({s: results[(s, None)] for s, _ in ahead})
    runs = {s: results[(s, None)] for s in schemes}
    ref_rows = [results[j] for j in jobs if j[1] is not None]
    return runs, pd.DataFrame(ref_rows)


def check_size(cfg: config_mod.StudyConfig, what: str, repeats: int = 1, quiet: bool = False, out=None):
    """Refuse, before any work, a study whose runs record too few samples or cannot fit in memory (or, with
    ``out``, on the disk there)."""
    sim, ref = cfg.settings.simulation, cfg.settings.refinement
    est = budget.study(sim.T, sim.dt, sim.decimation, len(cfg.schemes), ref.T, ref.dts, cfg.settings.execution.workers,
                       repeats)
    return budget.check(est, what, quiet=quiet, out=out)


def write_runs(cfg: config_mod.StudyConfig, folder: Path, say=print, on_paper=None) -> dict:
    """Run the study's schemes and their ablations (and the refinement runs of each) into ``folder/runs``.

    ``on_paper(runs)``, if given, gets the study's own schemes' (table, metadata) as soon as they are done,
    before the ablations and the refinement runs (:func:`simulate_all`). Returns ``{"seconds": ...,
    "ablations": (...), "diverged": {scheme: t_diverged}, "runs": {scheme: (table, metadata)}, "refinement":
    the refinement rows, "cfg": cfg}``: what :func:`study.simulation.outputs.read_runs` would read back from the
    folder."""
    t0 = time.perf_counter()
    extra = cfg.ablations
    say(f"simulating {len(cfg.schemes) + len(extra)} runs ({len(cfg.schemes)} schemes, {len(extra)} ablations) "
        f"and their refinement runs")
    schemes = cfg.schemes + extra
    all_runs, refinement = simulate_all(cfg, schemes=schemes, folder=folder, first=cfg.schemes, on_first=on_paper)
    write_parquet(refinement, folder / "runs" / "refinement.parquet",
                  {"kind": "refinement", "study_config": cfg.data, "config_source": cfg.source,
                   "ablations": [s for s in schemes if s not in cfg.schemes]})
    diverged = {s: float(m["stats"]["t_diverged"]) for s, (_, m) in all_runs.items() if m["stats"]["diverged"]}
    return {"seconds": time.perf_counter() - t0, "ablations": extra, "diverged": diverged, "runs": all_runs,
            "refinement": refinement, "cfg": cfg}
