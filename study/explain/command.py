"""``python -m study explain``: which unreported settings make the paper's printed Table 2 numbers appear.

    python -m study explain [--targets COLS] [--trials N | --budget SECONDS] [--space FILE] [--per-scheme]
                            [--experiment] [--seed S] [--workers W] [--scheduler local|dask|tcp://HOST:PORT]
                            [--resume] [--sampler tpe|cmaes] [--out DIR]

The default ``--strategy staged`` (:mod:`study.explain.stages`) fits each scheme alone first, then one
configuration shared by the five schemes, its first trials the per-scheme bests and their
combinations; each study is followed by Levenberg-Marquardt chains on the RMSE cells
(:mod:`study.explain.lsq`), blocks, and cycles of polish and least squares. ``--strategy joint`` is one
Optuna study (:mod:`study.explain.search`) of the shared configuration; ``--per-scheme`` adds one
study per scheme. Both fit the printed values by :mod:`study.explain.objective`.
Outputs go atomically into DIR (:func:`study.common.io.atomic_dir`); ``--resume`` copies DIR's journal
into the new folder first and continues the same study, so the old DIR stays whole until the new
one is complete. ``--experiment`` appends the twin search of :mod:`study.explain.experiment`.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import shutil
import time
from pathlib import Path

import pandas as pd

from study.common import parallel
from study.common.cli import progress
from study.common.io import StudyError, atomic_dir, check_out
from study.explain import objective, report, search, stages
from study.explain import space as space_mod
from study.simulation import config as config_mod

DEFAULT_TRIALS = 100
STRATEGIES = ("staged", "joint")
DEFAULT_BATCH = 16
#: trials of the --experiment twin search: each costs about 4 CPU-seconds (a 40 s run of four schemes)
EXPERIMENT_TRIALS = 60


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--targets", default=",".join(objective.TARGETS), metavar="COLS",
                   help="comma-separated Table 2 columns to fit")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--trials", type=int, default=None, metavar="N",
                   help=f"trials to add to the shared study (and to each per-scheme one); 0 with --resume "
                        f"rewrites the outputs from the journal (default {DEFAULT_TRIALS} unless --budget is given)")
    g.add_argument("--budget", type=float, default=None, metavar="SECONDS",
                   help="instead of --trials: start batches until this much wall time has passed (with "
                        "--per-scheme, half of it for the shared study, the rest split over the schemes)")
    p.add_argument("--space", default=None, metavar="FILE",
                   help="search space file (default data/configs/explain.toml)")
    p.add_argument("--config", default=None, metavar="FILE",
                   help="base (reference) configuration (default data/configs/simulation.toml)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key of the base configuration (before the space's fixed overrides)")
    p.add_argument("--paper", default=None, metavar="FILE",
                   help="the printed values to fit, a CSV with a scheme column and the target columns "
                        "(default data/paper/table2.csv)")
    p.add_argument("--strategy", choices=STRATEGIES, default="staged",
                   help="staged (default): each scheme alone, then the shared configuration seeded with their bests "
                        "and combinations, each study followed by least squares, blocks and polish; joint: one "
                        "search of the shared configuration (with --per-scheme, one per scheme too)")
    p.add_argument("--per-scheme", action="store_true",
                   help="with --strategy joint: also fit each scheme alone (the staged strategy always does)")
    p.add_argument("--experiment", action="store_true",
                   help="also run the experiment twin search (study.explain.experiment) and append its section")
    p.add_argument("--experiment-trials", type=int, default=EXPERIMENT_TRIALS, metavar="N",
                   help="trials of the twin search of --experiment (about 4 CPU-seconds each, plus a "
                        f"stiffness sweep of about 110 runs; default {EXPERIMENT_TRIALS})")
    p.add_argument("--seed", type=int, default=0, help="seed of the sampler")
    p.add_argument("--sampler", choices=search.SAMPLERS, default="tpe", help="Optuna sampler")
    p.add_argument("--batch", type=int, default=DEFAULT_BATCH, metavar="K",
                   help="trials asked at once and evaluated in one call (results do not depend on --workers)")
    p.add_argument("--workers", type=int, default=0, metavar="W",
                   help="evaluation workers (0 = one per CPU; the results do not depend on it)")
    p.add_argument("--scheduler", default="local", metavar="local|dask|tcp://HOST:PORT",
                   help="where the workers run: local (threads of this process: the compiled loop releases "
                        "the GIL), dask (a local Dask cluster) or a Dask scheduler address")
    p.add_argument("--resume", action="store_true",
                   help="continue the study in --out (its optuna.journal) instead of starting a new one")
    p.add_argument("--out", default="results/explain",
                   help="output folder. Replaced atomically, only on success, if empty or written by this "
                        "package; a folder holding anything else is refused")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _steps(run) -> int:
    from softsmc import SimConfig

    return (run.kwargs.get("config") or SimConfig()).n_steps  # a Run without a config runs SimConfig()


def balanced_chunks(runs: list, n: int) -> list[list[int]]:
    """The indices of ``runs`` in at most ``n`` chunks of about equal cost (Euler steps), largest
    first to the least loaded chunk. Consecutive runs with one noise stream and horizon (the schemes
    of one trial) stay together, so that they share their noise draws (softsmc.batch); each chunk
    keeps the runs' order. Trials cost up to 250 times each other (T 10-50 s, dt 1e-3 to 1e-5 s),
    so equal counts of runs left one worker idle while the other finished."""
    units: list[list] = []
    for i, r in enumerate(runs):
        key = (r.noise_seed, r.noise_sigma, _steps(r))
        if units and key == units[-1][0]:
            units[-1][1].append(i)
        else:
            units.append([key, [i]])
    chunks: list[list[int]] = [[] for _ in range(max(1, min(n, len(units))))]
    load = [0] * len(chunks)
    for _, idx in sorted(units, key=lambda u: -sum(_steps(runs[i]) for i in u[1])):
        w = load.index(min(load))
        chunks[w] += idx
        load[w] += sum(_steps(runs[i]) for i in idx)
    return [sorted(c) for c in chunks if c]


def _evaluate_chunk(runs):
    from softsmc import batch

    return batch.evaluate(runs)


def make_evaluator(executor: parallel.Executor) -> search.Evaluator:
    """``runs -> metrics``: :func:`softsmc.batch.evaluate` in this process, on the executor's threads
    (``--scheduler local``), else split in chunks of about equal cost (:func:`balanced_chunks`) over
    the executor's workers, the rows put back in the runs' order.

    In one call the runs of a structure key (a scheme under given errata readings: about nine keys
    in a search, each compiled once, in about 5 s, then cached) fill a specialised kernel's lanes;
    split over workers they would be half as many per kernel, and a kernel's speed per lane falls
    below 16 lanes."""
    from softsmc import batch

    if executor.backend == "threads":
        return Remembered(lambda runs: batch.evaluate(list(runs), workers=executor.n_workers))

    def evaluate(runs):
        runs = list(runs)
        chunks = balanced_chunks(runs, executor.n_workers)
        parts = executor.map(_evaluate_chunk, [[runs[i] for i in c] for c in chunks], quiet=True)
        out = pd.concat(parts, ignore_index=True)
        out.index = [i for c in chunks for i in c]
        return out.sort_index().reset_index(drop=True)

    return Remembered(evaluate)


class Remembered:
    """An evaluator that runs each distinct run once and looks up its repeats.

    A run's metrics are a function of the run alone (:func:`softsmc.batch.evaluate` gives the same bits
    whichever kernel and whichever other runs share its call; tested), and the staged search asks for the
    same run again and again: a polish neighbour or a difference step that moves one scheme's own setting
    leaves the other schemes' runs as they were, a block study's first trial is the best point so far, and
    the point an own-settings fit composes was run piece by piece: 22 % of the least-squares runs of make
    explain's angle-only run repeat an earlier one (Dec 24, counted from its trials). Runs are told apart by
    their ``repr``
    (every field, each float to the bit; 0.0 and -0.0 differ). ``evaluated`` counts the runs actually run."""

    def __init__(self, evaluate) -> None:
        self._evaluate = evaluate
        self._frames: list[pd.DataFrame] = []
        self._where: dict[str, tuple[int, int]] = {}  # repr(run) -> (frame, row)
        self.evaluated = 0

    def __call__(self, runs) -> pd.DataFrame:
        runs = list(runs)
        keys = [repr(r) for r in runs]
        new: dict[str, int] = {}
        for i, k in enumerate(keys):
            if k not in self._where and k not in new:
                new[k] = i
        if new:
            df = self._evaluate([runs[i] for i in new.values()]).reset_index(drop=True)
            f = len(self._frames)
            self._frames.append(df)
            self._where.update({k: (f, j) for j, k in enumerate(new)})
            self.evaluated += len(new)
        where = [self._where[k] for k in keys]
        frames = sorted({f for f, _ in where})
        if len(frames) == 1:
            return self._frames[frames[0]].iloc[[j for _, j in where]].reset_index(drop=True)
        parts, order = [], []
        for f in frames:
            rows = [(i, j) for i, (g, j) in enumerate(where) if g == f]
            parts.append(self._frames[f].iloc[[j for _, j in rows]])
            order += [i for i, _ in rows]
        out = pd.concat(parts, ignore_index=True)
        out.index = order
        return out.sort_index().reset_index(drop=True)


def _experiment_module():
    """``study.explain.experiment`` or a one-line error if it is not there."""
    if importlib.util.find_spec("study.explain.experiment") is None:
        raise StudyError("--experiment: study.explain.experiment is not installed in this version; "
                         "run without --experiment")
    mod = importlib.import_module("study.explain.experiment")
    if not callable(getattr(mod, "run", None)):
        raise StudyError("--experiment: study.explain.experiment has no run(out_dir, ...) function")
    return mod


def run(args) -> int:
    targets = objective.parse_targets(args.targets)
    if args.experiment and args.experiment_trials < 1:
        raise StudyError(f"--experiment-trials {args.experiment_trials}: must be >= 1")
    if args.trials is not None and args.trials < (0 if args.resume else 1):
        raise StudyError(f"--trials {args.trials}: must be >= 1 (0 only with --resume: rewrite the outputs "
                         "from the journal)")
    if args.budget is not None and not args.budget > 0:
        raise StudyError(f"--budget {args.budget}: must be > 0 seconds")
    if args.batch < 1:
        raise StudyError(f"--batch {args.batch}: must be >= 1")
    trials = args.trials if args.trials is not None or args.budget is not None else DEFAULT_TRIALS
    backend = "threads" if args.scheduler == "local" else args.scheduler
    executor = parallel.Executor(backend, args.workers)
    experiment = _experiment_module() if args.experiment else None
    from study.common.cli import check_seed

    check_seed(args.seed)
    search.make_sampler(args.sampler, args.seed)  # a missing sampler package fails before any work

    paper_path = args.paper or str(objective.tables.PAPER_TABLE2)
    inputs = [p for p in (args.config, args.space, paper_path) if p]
    reference = config_mod.load(args.config, args.sets)
    space = space_mod.load(args.space, reference)
    base = space.base(reference)
    paper = objective.Paper.from_frame(_read_paper(paper_path))
    paper.check(base.schemes, targets, where=paper_path)
    out = check_out(args.out, inputs=inputs)
    if args.resume and not (out / search.JOURNAL).is_file():
        raise StudyError(f"--resume: {out} holds no {search.JOURNAL} (no study to continue); run without --resume")

    shared = search.Problem(search.SHARED, base.schemes, targets, paper, space, base)
    evaluate = make_evaluator(executor)
    t0 = time.perf_counter()
    with atomic_dir(out, command="python -m study explain", inputs=inputs) as tmp:
        if args.resume:
            shutil.copy2(out / search.JOURNAL, tmp / search.JOURNAL)
        store = search.storage(tmp / search.JOURNAL)
        if args.strategy == "staged":
            budget = stages.Budget.of(trials if trials is not None else 0)
            total = stages.total_trials(budget, shared) if trials is not None else None
            with progress(total=total, desc="explain", unit="trial", quiet=args.quiet) as bar:
                outcomes = stages.staged(store, shared, evaluate, budget, sampler=args.sampler, seed=args.seed,
                                         resume=args.resume, batch=args.batch, bar=bar, budget_s=args.budget)
        else:
            outcomes = _joint(store, shared, args, trials, evaluate)
        experiment_md = ""
        if experiment is not None:
            # its own study, journal experiment_optuna.journal, starts afresh on every run (--resume
            # continues the explain studies only); the worker count is resolved (0 = one per CPU)
            experiment_md = experiment.run(tmp, trials=args.experiment_trials, seed=args.seed,
                                           workers=executor.n_workers, progress=not args.quiet)
        files = write_outputs(tmp, outcomes, evaluate, space, reference, args.seed, experiment_md,
                              paper_path=paper_path)
        n = sum(len(o.trials) for o in outcomes)
        best = outcomes[0].best.value
    print(f"explain: {n} trials ({args.strategy}: {len(outcomes)} problems) in {time.perf_counter() - t0:.1f} s; "
          f"best shared D = {best:.4g}")
    print(f"wrote {out}/: " + ", ".join(files))
    return 0


def _read_paper(path: str) -> pd.DataFrame:
    """The --paper table: a CSV with a ``scheme`` column (one-line error if it is not one)."""
    try:
        df = objective.tables.read_paper(path)
    except (ValueError, UnicodeDecodeError, pd.errors.ParserError) as exc:
        raise StudyError(f"--paper {path}: not a readable CSV table ({str(exc).splitlines()[0]})") from None
    except KeyError:
        raise StudyError(f"--paper {path}: no 'scheme' column") from None
    return df


def _joint(store, shared, args, trials, evaluate) -> list:
    """``--strategy joint``: one TPE study of the shared configuration (and one per scheme with --per-scheme)."""
    problems = [shared]
    if args.per_scheme:
        problems += [search.Problem(f"{search.PER_SCHEME}{s}", (s,), shared.targets, shared.paper, shared.space,
                                    shared.base) for s in shared.schemes]
    budgets = _budgets(args.budget, len(problems))
    total = trials * len(problems) if trials is not None else None
    outcomes = []
    with progress(total=total, desc="explain", unit="trial", quiet=args.quiet) as bar:
        for problem, budget in zip(problems, budgets, strict=True):
            study = search.open_study(store, problem, args.sampler, args.seed, args.resume)
            search.run_study(study, problem, evaluate, trials=trials, budget_s=budget, batch=args.batch, bar=bar)
            outcomes.append(stages.Outcome(problem, [study]))
    return outcomes


def _budgets(budget: float | None, n: int) -> list[float | None]:
    if budget is None:
        return [None] * n
    if n == 1:
        return [budget]
    return [budget / 2] + [budget / 2 / (n - 1)] * (n - 1)


def write_outputs(tmp: Path, outcomes, evaluate, space, reference, seed: int, experiment_md: str = "",
                  paper_path: str = "") -> list[str]:
    """Every output of the finished stages into ``tmp`` (``outcomes``: the shared problem's first;
    ``experiment_md``: the ``--experiment`` section, whose files are already there); returns the files
    written (relative)."""
    from study.explain import analysis

    # each scheme's own best: found by its own stages, or by the shared configuration's trials (issue 21)
    fits = [report.make_fit(outcomes[0], evaluate)] + [
        report.make_fit(o, evaluate, report.own_best(o, outcomes[:1])) for o in outcomes[1:]]
    shared = fits[0]
    plausible = report.best_plausible(outcomes[0], evaluate)
    sets = space.fixed + space.sets(shared.point, shared.problem.base)
    report.write_best(tmp / "best.toml", shared, sets)
    shared.table.to_csv(tmp / "fit.csv", index=False)
    files = ["best.toml", "fit.csv"]
    if len(fits) > 1:
        per = pd.concat([f.table for f in fits[1:]], ignore_index=True)
        per.to_csv(tmp / "fit_per_scheme.csv", index=False)
        files.append("fit_per_scheme.csv")
    report.write_trials(tmp / "trials.parquet", fits)
    files.append("trials.parquet")
    imps = {f.problem.name: analysis.importances(f.outcome.main, space, seed) for f in fits}
    figs = tmp / "figures"
    figs.mkdir()
    cfg = shared.problem.base
    dpi = cfg["output"]["figure_dpi"]
    report.convergence_figure(fits, cfg).savefig(figs / "convergence.png", dpi=dpi)
    report.importance_figure(imps[shared.problem.name], cfg, shared.problem.name).savefig(
        figs / "importances.png", dpi=dpi)
    report.fig6_figure(shared.best, shared.problem.base, shared.problem.schemes).savefig(
        figs / "fig6_best_vs_reference.png", dpi=dpi)
    files += ["figures/convergence.png", "figures/importances.png", "figures/fig6_best_vs_reference.png"]
    if plausible is not None:
        psets = space.fixed + space.sets(plausible.point, plausible.problem.base)
        report.write_best(tmp / "best_plausible.toml", plausible, psets)
        plausible.table.to_csv(tmp / "fit_plausible.csv", index=False)
        files += ["best_plausible.toml", "fit_plausible.csv"]
    mech = report.mechanisms(fits)
    mech.to_csv(tmp / "mechanisms.csv", index=False)
    report.mechanism_figure(fits, cfg).savefig(figs / "mechanisms.png", dpi=dpi)
    files += ["mechanisms.csv", "figures/mechanisms.png"]
    files += ["report.md", "summary.md", search.JOURNAL]
    files += sorted(p.relative_to(tmp).as_posix() for p in tmp.glob("experiment_*") if p.is_file())
    skipped = shared.problem.paper.skipped(shared.problem.schemes, shared.problem.targets)
    report.write_report(tmp, fits, imps, space=space, sets=sets, files=files, experiment_md=experiment_md,
                        plausible=plausible, mech=mech, skipped=skipped)
    return files
