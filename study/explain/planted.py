"""``python -m study explain-planted``: can the search find an answer that exists? (issue 21)

A planted answer is a Table-2-shaped table computed by the evaluator (:func:`softsmc.batch.evaluate`, the
numbers :func:`softsmc.simulate` gives to 1e-9) from a configuration inside the search space, fed to the
same search as the printed table is (the staged search of :mod:`study.explain.stages`, the same space,
budget and seed). Its D says how close the search comes to an answer known to exist: the coverage behind
any claim that a printed number "cannot be reached". The plantings are ``data/configs/explain_planted.toml``
(``[plant.NAME]``: ``sets``, the config overrides, and ``doc``).

    python -m study explain-planted [--plant NAME ...] [--trials N] [--targets COLS] [--seed S] [--out DIR]

Writes ``planted.csv`` (one row per planting: D of the best shared reading, the worst cell), ``planted.md``,
and per planting its table (``<name>_table.csv``), its fit (``<name>_fit.csv``) and journal.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import pandas as pd

from softsmc.params import data_dir
from study.common import parallel
from study.common.cli import progress
from study.common.io import StudyError, atomic_dir, check_out, read_toml
from study.explain import objective, report, search, stages
from study.explain import space as space_mod
from study.simulation import config as config_mod

DEFAULT_PLANTS = data_dir() / "configs" / "explain_planted.toml"
DEFAULT_TRIALS = 100


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--plant", action="append", default=[], metavar="NAME",
                   help="plantings to run (repeatable; default: every one of --plants)")
    p.add_argument("--plants", default=None, metavar="FILE", help="plantings file (default "
                   "data/configs/explain_planted.toml)")
    p.add_argument("--trials", type=int, default=DEFAULT_TRIALS, metavar="N",
                   help=f"the staged search's --trials (default {DEFAULT_TRIALS}, make explain's)")
    p.add_argument("--targets", default=",".join(objective.TARGETS), metavar="COLS", help="columns to fit")
    p.add_argument("--space", default=None, metavar="FILE", help="search space (default data/configs/explain.toml)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sampler")
    p.add_argument("--batch", type=int, default=16, metavar="K", help="trials asked at once")
    p.add_argument("--workers", type=int, default=0, metavar="W", help="evaluation threads (0 = one per CPU)")
    p.add_argument("--out", default="results/explain-planted", help="output folder (replaced atomically, only "
                   "if empty or written by this package)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def load_plants(path) -> dict[str, dict]:
    """``name -> {"sets": [...], "doc": str}`` of a plantings file; one-line errors naming the table."""
    doc = read_toml(path, what="plantings")
    table = doc.get("plant")
    if not isinstance(table, dict) or not table:
        raise StudyError(f"{path}: no [plant.NAME] tables")
    out = {}
    for name, spec in table.items():
        if not isinstance(spec, dict) or set(spec) - {"sets", "doc"}:
            raise StudyError(f"{path}: plant.{name}: a table with 'sets' (a list of KEY=VALUE) and 'doc'")
        sets = spec.get("sets", [])
        if not isinstance(sets, list) or not all(isinstance(s, str) for s in sets):
            raise StudyError(f"{path}: plant.{name}.sets must be a list of KEY=VALUE strings")
        out[name] = {"sets": list(sets), "doc": str(spec.get("doc", ""))}
    return out


def planted_table(cfg, schemes) -> pd.DataFrame:
    """The Table-2-shaped table of ``cfg``: one row per scheme, the target columns (an undefined reaching
    time stays empty, as a paper table would leave it)."""
    from softsmc import batch

    m = batch.evaluate([cfg.batch_run(s) for s in schemes])
    m.insert(0, "scheme", list(schemes))
    return m[["scheme", *objective.TARGETS]]


def run(args) -> int:
    targets = objective.parse_targets(args.targets)
    if args.trials < 1:
        raise StudyError(f"--trials {args.trials}: must be >= 1")
    path = args.plants or DEFAULT_PLANTS
    plants = load_plants(path)
    unknown = [p for p in args.plant if p not in plants]
    if unknown:
        raise StudyError(f"--plant {unknown[0]!r}: not in {path}; valid: {', '.join(plants)}")
    names = args.plant or list(plants)
    reference = config_mod.load()
    space = space_mod.load(args.space, reference)
    base = space.base(reference)
    truths = {}
    for n in names:
        try:
            truths[n] = base.with_(sets=plants[n]["sets"])
        except StudyError as exc:
            raise StudyError(f"{path}: plant.{n}: {exc}") from None
    inputs = [str(path)] + ([args.space] if args.space else [])
    out = check_out(args.out, inputs=inputs)
    executor = parallel.Executor("threads", args.workers)
    from study.explain.command import make_evaluator

    evaluate = make_evaluator(executor)
    budget = stages.Budget.of(args.trials)
    rows, t0 = [], time.perf_counter()
    with atomic_dir(out, command="python -m study explain-planted", inputs=inputs) as tmp:
        for n in names:
            table = planted_table(truths[n], base.schemes)
            table.to_csv(tmp / f"{n}_table.csv", index=False)
            paper = objective.Paper.from_frame(table)
            shared = search.Problem(search.SHARED, base.schemes, targets, paper, space, base)
            store = search.storage(tmp / f"{n}_optuna.journal")
            with progress(total=stages.total_trials(budget, shared), desc=f"planted {n}", unit="trial",
                          quiet=args.quiet) as bar:
                outcomes = stages.staged(store, shared, evaluate, budget, sampler="tpe", seed=args.seed,
                                         resume=False, batch=args.batch, bar=bar)
            fit = report.make_fit(outcomes[0], evaluate)
            fit.table.to_csv(tmp / f"{n}_fit.csv", index=False)
            worst = fit.table.loc[fit.table["log_ratio"].abs().idxmax()]
            rows.append({"plant": n, "D": fit.distance, "reference_D": fit.reference_distance,
                         "trials": sum(len(o.trials) for o in outcomes),
                         "worst_cell": f"{worst['scheme']} {worst['target']}",
                         "worst_factor": math.exp(abs(float(worst["log_ratio"]))),
                         "sets": " ".join(plants[n]["sets"]), "doc": plants[n]["doc"]})
        df = pd.DataFrame(rows)
        df.to_csv(tmp / "planted.csv", index=False)
        md = ["# Planted answers: does the search find a reading that exists?", "",
              f"Staged search, `--trials {args.trials} --seed {args.seed}`, targets {', '.join(targets)}, space "
              f"`{Path(space.source).name}`; each planted table computed by the evaluator from the planting's "
              "overrides of the reference configuration.", "",
              "| planting | D found | D of the reference | trials | worst cell | its factor | overrides |",
              "|---|---|---|---|---|---|---|"]
        md += [f"| {r['plant']} | {r['D']:.3g} | {r['reference_D']:.3g} | {r['trials']} | {r['worst_cell']} | "
               f"{r['worst_factor']:.3g} | `{r['sets']}` |" for r in rows]
        (tmp / "planted.md").write_text("\n".join(md) + "\n")
    print(f"explain-planted: {len(rows)} plantings in {time.perf_counter() - t0:.0f} s: "
          + ", ".join(f"{r['plant']} D = {r['D']:.3g}" for r in rows))
    print(f"wrote {out}/: planted.csv, planted.md, " + ", ".join(f"{n}_table.csv, {n}_fit.csv" for n in names))
    return 0
