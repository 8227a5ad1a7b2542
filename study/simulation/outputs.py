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
from study.simulation.drawing import FigureChild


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


class Background:
    """``fn()`` in a daemon thread from construction on; :meth:`result` waits for (its value, its seconds) and
    re-raises its exception. On an error or a stop signal in the caller the thread is left to end with the
    process: it writes nothing (the caller writes its result)."""

    def __init__(self, fn) -> None:
        import threading

        self._out: tuple = ()
        self._thread = threading.Thread(target=self._run, args=(fn,), name="study.simulation.outputs-background",
                                        daemon=True)
        self._thread.start()

    def _run(self, fn) -> None:
        t0 = time.perf_counter()
        try:
            self._out = (True, fn(), time.perf_counter() - t0)
        except BaseException as exc:  # noqa: BLE001 - handed to the caller by result()
            self._out = (False, exc, 0.0)

    def result(self):
        self._thread.join()
        ok, value, seconds = self._out
        if not ok:
            raise value
        return value, seconds


def write_outputs(folder: Path, say=print, simulated: dict | None = None,
                  drawing: FigureChild | None = None) -> tuple[list[str], dict[str, float]]:
    """Write every output into the study folder ``folder``; return (the names written, seconds per phase).

    ``say(text)`` announces each phase (:func:`study.common.cli.phase_lines`). ``simulated`` is what
    :func:`study.simulation.runs.write_runs` returned when it wrote ``folder/runs`` in this process: the same
    tables and metadata as the folder holds, so they are not read back (a test holds the two ways equal);
    ``drawing`` the figure child it already sent the study's runs to. Without them the runs are read from the
    folder and the figures drawn from those."""
    from study.simulation import ablations, effects, recording, report, tables

    timings: dict[str, float] = {}
    written: list[str] = []
    t0 = time.perf_counter()
    say("Table 2 and the ablation table")
    if simulated is None:
        cfg, all_runs, refinement, extra = read_runs(folder)
    else:
        cfg, all_runs, refinement, extra = (simulated["cfg"], simulated["runs"], simulated["refinement"],
                                            tuple(simulated["ablations"]))
    frames = {s: all_runs[s][0] for s in cfg.schemes}
    stats = {s: all_runs[s][1]["stats"] for s in cfg.schemes}
    t2 = tables.table2(frames, refinement, cfg.data, stats)
    tables.write(t2, folder)
    written += ["table2.csv", "table2.md"]
    if extra:
        written += ablations.write(ablations.table(all_runs, refinement, cfg.data, extra), folder)
    timings["tables"] = time.perf_counter() - t0

    # Figures 3-8 are drawn in a forked child (study.common.forked) beside the errata effects, the report and the
    # recording, which need neither the figures nor the GIL much; joined before the folder is committed, killed
    # with it on any error or stop signal
    if drawing is None:
        say("Figures 3-8 (drawn beside the next steps)")
        drawing = FigureChild()
        drawing.send(folder, cfg.data, {s: all_runs[s] for s in cfg.schemes})
    with drawing:
        written.append("figures/")
        reruns = None
        if cfg.settings.output.errata_effects:
            # rerun on the pool's threads (the compiled loop releases the GIL) while this thread logs the recording
            say("the errata effects (each erratum's other readings, rerun beside the recording)")
            reruns = Background(lambda: effects.errata_effects(cfg, t2))

        def effects_and_report() -> pd.DataFrame | None:
            """The errata effects (waited for) and the report, written; the effects table as written."""
            if reruns is not None:
                table, timings["errata_effects"] = reruns.result()
                written.extend(tables.write_effects(table, folder, cfg.data, cfg.source))
            say("the report")
            t0 = time.perf_counter()
            report.write(folder, t2, cfg)
            written.append("report.md")
            timings["report"] = time.perf_counter() - t0
            return tables.read_effects(folder)

        if cfg.settings.output.recording:  # its Verdict tab, logged last, shows the claims, errata and effects
            say("the recording (recordings/simulation.rrd)")
            t0 = time.perf_counter()
            md = folder / ablations.MD
            recording.write(folder / "recordings" / "simulation.rrd", frames, t2, cfg,
                            ablation_runs={s: all_runs[s][0] for s in extra}, effects=effects_and_report,
                            ablation_md=md.read_text() if md.is_file() else None)
            written.append("recordings/simulation.rrd")
            timings["recording"] = time.perf_counter() - t0
        else:
            effects_and_report()
        drawing.job.join()
    timings["figures"] = drawing.job.elapsed  # the child's drawing time, beside the phases above
    return written, timings
