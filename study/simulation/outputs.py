"""Every output of the simulation study, computed from its folder alone: Table 2 and the ablation table, Figures
3-8, the errata effects (each erratum's other readings, rerun), the report and the Rerun recording.

:func:`write_outputs` reads ``runs/*.parquet`` (:mod:`study.simulation.runs` wrote them) and the configuration they
embed, never the command line: what the study shows is a function of its runs, whoever ran them.
"""

from __future__ import annotations

import time
from pathlib import Path

import pandas as pd

from study.common.io import StudyError, read_parquet
from study.simulation import config as config_mod


def read_runs(folder: Path) -> tuple[config_mod.StudyConfig, dict[str, tuple[pd.DataFrame, dict]], pd.DataFrame,
                                     tuple[str, ...]]:
    """(configuration, scheme -> (run table, metadata) for every run, refinement rows, ablations) of ``folder``."""
    runs_dir = Path(folder) / "runs"
    refinement, meta = read_parquet(runs_dir / "refinement.parquet", "run table")
    if meta.get("kind") != "refinement" or "study_config" not in meta:
        raise StudyError(f"{runs_dir / 'refinement.parquet'}: not a refinement table of this package")
    cfg = config_mod.from_resolved(meta["study_config"], meta.get("config_source", ""))
    extra = tuple(meta.get("ablations", ()))
    runs = {s: read_parquet(runs_dir / f"{s}.parquet", "run table") for s in cfg.schemes + extra}
    return cfg, runs, refinement, extra


def write_outputs(folder: Path, say=print) -> tuple[list[str], dict[str, float]]:
    """Write every output into the study folder ``folder``; return (the names written, seconds per phase).

    ``say(text)`` announces each phase (:func:`study.common.cli.phase_lines`)."""
    from study.simulation import ablations, effects, figures, recording, report, tables

    timings: dict[str, float] = {}
    written: list[str] = []
    t0 = time.perf_counter()
    say("Table 2 and the ablation table")
    cfg, all_runs, refinement, extra = read_runs(folder)
    frames = {s: all_runs[s][0] for s in cfg.schemes}
    stats = {s: all_runs[s][1]["stats"] for s in cfg.schemes}
    t2 = tables.table2(frames, refinement, cfg.data, stats)
    tables.write(t2, folder)
    written += ["table2.csv", "table2.md"]
    if extra:
        written += ablations.write(ablations.table(all_runs, refinement, cfg.data, extra), folder)
    timings["tables"] = time.perf_counter() - t0

    say("Figures 3-8")
    t0 = time.perf_counter()
    figures.draw_all(frames, folder / "figures", cfg.data, t2)
    written.append("figures/")
    timings["figures"] = time.perf_counter() - t0

    if cfg["output"]["errata_effects"]:
        say("the errata effects (each erratum's other readings, rerun)")
        t0 = time.perf_counter()
        written += tables.write_effects(effects.errata_effects(cfg, t2), folder, cfg.data, cfg.source)
        timings["errata_effects"] = time.perf_counter() - t0
    say("the report")
    t0 = time.perf_counter()
    report.write(folder, t2, cfg)
    written.append("report.md")
    timings["report"] = time.perf_counter() - t0

    if cfg["output"]["recording"]:  # after the report: its Verdict tab shows the claims, errata and effects
        say("the recording (recordings/simulation.rrd)")
        t0 = time.perf_counter()
        md = folder / ablations.MD
        recording.write(folder / "recordings" / "simulation.rrd", frames, t2, cfg,
                        ablation_runs={s: all_runs[s][0] for s in extra}, effects=tables.read_effects(folder),
                        ablation_md=md.read_text() if md.is_file() else None)
        written.append("recordings/simulation.rrd")
        timings["recording"] = time.perf_counter() - t0
    return written, timings
