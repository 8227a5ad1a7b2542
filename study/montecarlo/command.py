"""``python -m study montecarlo``: arguments, checks before work, the sweep, the outputs.

Order: every argument and the config are validated (one-line errors, exit 2); the
output folder is checked against the ownership rule; the sweep's cost is printed and
a sweep that cannot fit in memory is refused, all before anything runs. Outputs are
written into a partial folder that replaces ``--out`` only on success
(:func:`study.common.io.atomic_dir`); one Ctrl-C or SIGTERM stops the sweep, its workers
included, and leaves the previous ``--out`` as it was.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from study.common import parallel
from study.common.budget import human_duration
from study.common.io import atomic_dir, check_out, write_parquet
from study.montecarlo import summary, sweep
from study.montecarlo.config import default_config_path, load_config
from study.montecarlo.draws import calibrate, warm_cache

COMMAND = "python -m study montecarlo"
OUTPUTS = ("metrics.parquet", "distributions.csv", "boxplots.png", "summary.md", "timings.json")
#: print the calibrated time estimate when the sweep should take longer than this (s)
LOUD_S = 10.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--draws", type=int, default=100, help="number of draws (default 100)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sweep's SeedSequence, >= 0 (default 0)")
    parser.add_argument("--scheduler", default="local",
                        help="local (worker processes, default), threads, dask (a LocalCluster of worker "
                             "processes) or tcp://HOST:PORT (an existing Dask scheduler)")  # fmt: skip
    parser.add_argument("--workers", type=int, default=None, help="workers (default: all cores)")
    parser.add_argument("--config", default=None, help="config TOML (default data/configs/montecarlo.toml)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value, e.g. --set simulation.T=10 (repeatable)")  # fmt: skip
    parser.add_argument("--out", default="results/montecarlo",
                        help="output folder (default results/montecarlo). Replaced atomically, only on success, if "
                             "empty or written by this package; a folder holding anything else is refused")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def run(args: argparse.Namespace) -> int:
    t_start = time.perf_counter()
    sweep.check_sweep_args(args.draws, args.seed, args.workers)
    ex = parallel.Executor(args.scheduler, args.workers or 0)
    config_path = Path(args.config) if args.config else default_config_path()
    cfg = load_config(config_path, args.overrides)
    inputs = [config_path]
    out = check_out(args.out, inputs=inputs)
    workers = ex.n_workers
    est = sweep.check_fits(sweep.estimate(cfg, args.draws, workers))
    print(f"montecarlo: {est.describe()}", file=sys.stderr, flush=True)
    with atomic_dir(out, command=COMMAND, inputs=inputs) as tmp:
        chunk = sweep.chunk_size(cfg, args.draws, workers)
        warm_cache(cfg, chunk)
        if est.seconds > LOUD_S:  # timed on the kernels the sweep's chunks run (warm_cache compiled them)
            est = est.with_speed(calibrate(cfg, draws=chunk))
            print(f"montecarlo: calibrated on this machine: about {human_duration(est.seconds)} "
                  f"({est.steps_per_s:.3g} steps/s per worker, {workers} worker(s))", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        df = sweep.run_sweep(cfg, args.draws, args.seed, scheduler=args.scheduler, workers=workers,
                             progress=not args.no_progress)  # fmt: skip
        t_sim = time.perf_counter() - t0
        meta = {"draws": args.draws, "seed": args.seed, "scheduler": args.scheduler, "workers": workers,
                "config": cfg.as_dict(), "config_source": str(config_path), "wall_s": t_sim}  # fmt: skip
        t1 = time.perf_counter()
        dist = summary.distributions(df, cfg.schemes)
        rank = summary.ranking(df, cfg.schemes)
        write_parquet(df, tmp / "metrics.parquet", meta)
        dist.to_csv(tmp / "distributions.csv", index=False)
        summary.boxplot(df, cfg.schemes, tmp / "boxplots.png")
        (tmp / "summary.md").write_text(summary.summary_markdown(df, dist, rank, cfg, meta))
        timings = {"total_s": time.perf_counter() - t_start, "sweep_s": t_sim,
                   "outputs_s": time.perf_counter() - t1, "draws": args.draws, "runs": int(len(df)),
                   "workers": workers, "scheduler": args.scheduler, "T": cfg.T, "dt": cfg.dt,
                   "steps": int(round(cfg.T / cfg.dt)) * len(df), "estimate": dataclasses.asdict(est),
                   "diverged_fraction": {s: float(df.loc[df.scheme == s, "diverged"].mean()) for s in cfg.schemes},
                   "ranking": rank}  # fmt: skip
        (tmp / "timings.json").write_text(json.dumps(timings, indent=2))
    n_div = int(df["diverged"].sum())
    print(f"montecarlo: {args.draws} draws x {len(cfg.schemes)} schemes in {t_sim:.1f} s "
          f"({args.scheduler}, {workers} worker(s)); {n_div} diverged run(s)")  # fmt: skip
    for name in OUTPUTS:
        print(f"wrote {out / name}")
    return 0
