"""``python -m study simulate``: the simulation study of section 5.2.

The command line is read once, into a :class:`SimulateRun` (the resolved configuration, the checked output
folder, its inputs, whether to show progress). :func:`run_study` then writes, into a temporary folder that
replaces ``--out`` only on success, the runs of every scheme of Table 1 and of the ablations of the proposed
scheme (:mod:`study.simulation.runs`), and every output computed from those files alone
(:mod:`study.simulation.outputs`: Table 2, the ablation table, Figures 3-8, the errata effects, the report,
the Rerun recording).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass
from pathlib import Path

import softsmc
from study.common import budget
from study.common.cli import display, phase_lines
from study.common.io import atomic_dir, check_out
from study.simulation import config as config_mod
from study.simulation import outputs, runs
from study.simulation.drawing import FigureChild

COMMAND = "python -m study simulate"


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


@dataclass(frozen=True)
class SimulateRun:
    """One study to run: everything the command line decides, read and checked once, before any work."""

    #: the resolved configuration (file, then ``--variant``, ``--set``, ``--scheme``)
    cfg: config_mod.StudyConfig
    #: the output folder, checked by the ownership rule (:func:`study.common.io.check_out`)
    out: Path
    #: the files the study reads (never overwritten; ``out`` may not contain them)
    inputs: tuple[Path, ...] = ()
    #: progress bars on a terminal, one line per phase otherwise (:func:`study.common.cli.display`)
    progress: bool = True

    @classmethod
    def of(cls, cfg: config_mod.StudyConfig, out: str | Path, progress: bool = True,
           inputs: tuple[str | Path, ...] = ()) -> SimulateRun:
        """The run of ``cfg`` into ``out``, whose ownership is checked here."""
        inputs = tuple(Path(p) for p in inputs)
        return cls(cfg, check_out(out, inputs=inputs), inputs, progress)

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> SimulateRun:
        """Read the command line: load the configuration, check ``--out`` and the study's size."""
        cfg = config_mod.load(args.config, args.sets, args.variants, args.schemes)
        run = cls.of(cfg, args.out, not args.quiet, (args.config,) if args.config else ())
        sim, ref = cfg.settings.simulation, cfg.settings.refinement
        budget.check(budget.study(sim.T, sim.dt, sim.decimation, len(cfg.schemes), ref.T, ref.dts,
                                  cfg.settings.execution.workers), "simulate", quiet=args.quiet, out=run.out)
        return run


def run(args) -> int:
    # the figure child was forked at start-up (study.__main__, study.simulation.drawing.fork_early), or is forked
    # here, before any thread starts: it imports matplotlib while the configuration is read and the runs go, and
    # draws from the study's own runs as soon as they are done (killed on any error)
    with FigureChild.take() as drawing:
        run = SimulateRun.from_args(args)
        summary = run_study(run, drawing)
    print_summary(summary)
    return 0


def run_study(run: SimulateRun, drawing: FigureChild | None = None) -> dict:
    """Run the whole study into ``run.out`` (atomically). Returns a summary with the phase timings.

    ``drawing``: the figure child forked for it (:class:`study.simulation.drawing.FigureChild`); one is forked
    here if not given."""
    t_all = time.perf_counter()
    with display(run.progress), atomic_dir(run.out, command=COMMAND, inputs=run.inputs) as tmp, \
            (drawing or FigureChild()) as drawing:
        say = phase_lines("simulate")

        def draw(paper: dict) -> None:
            say("Figures 3-8 (drawn from the study's runs, beside the ablations, the refinement runs and the steps "
                "after them)")
            drawing.send(tmp, run.cfg.data, paper)

        simulated = runs.write_runs(run.cfg, tmp, say, on_paper=draw)
        written, timings = outputs.write_outputs(tmp, say, simulated, drawing)
        timings = {"simulation": simulated["seconds"], **timings, "total": time.perf_counter() - t_all}
        summary = {"out": str(run.out), "written": ["runs/", *written, "timings.json"], "timings_s": timings,
                   "schemes": list(run.cfg.schemes), "ablations": list(simulated["ablations"]),
                   "softsmc_version": softsmc.__version__, "diverged": simulated["diverged"]}
        (tmp / "timings.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def print_summary(summary: dict) -> None:
    t = summary["timings_s"]
    total = t["total"]
    parts = ", ".join(f"{k} {v:.2f} s ({100 * v / total:.0f} %)" for k, v in t.items() if k != "total")
    print(f"wall time {total:.2f} s: {parts}")
    for s, td in summary["diverged"].items():
        where = "Table 2, curves truncated" if s in summary["schemes"] else "the ablation table"
        print(f"note: {s} diverged at t = {td:.4g} s (row marked in {where})")
    print(f"wrote {summary['out']}/: " + ", ".join(summary["written"]))
