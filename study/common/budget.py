"""Size checks before work: how many steps, recorded samples and bytes a study needs.

A run that cannot fit in memory, or whose recorded series would be too short to mean
anything, is refused *before* anything is simulated, with the numbers; a long but
feasible study prints its estimate first. The estimate counts the recorded table
(``core.N_SIGNALS`` float64 columns per sample, plus the tidy copy pandas makes and
the parquet writer's buffer, together about 3x) of the reference runs; refinement
runs (A7) record a single sample.
"""

from __future__ import annotations

import math
import os
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

from study.common.io import StudyError

#: fewer recorded samples than this make a table that only looks like a result
MIN_SAMPLES = 100
#: share of the available memory a study may plan to use
MEMORY_SHARE = 0.5
#: copies of the recorded table alive at once (loop output, DataFrame, parquet buffer)
COPIES = 3
#: steps per second of one compiled loop on this class of machine (docs/performance.md: ~2.5 M steps in
#: well under 5 s); only used to print a rough time estimate, never to refuse
STEPS_PER_S = 1.0e6
#: print the estimate when the study needs more steps than this
LOUD_STEPS = 5.0e7
#: share of the free disk space a command may plan to fill
DISK_SHARE = 0.9
#: bytes one recorded sample of a simulation run leaves on disk: its parquet row (``core.N_SIGNALS`` float64
#: plus the error columns, before compression) and its recording row, together at most twice the table row
DISK_COPIES = 2
#: bytes one experiment tick leaves on disk per scheme: its log row (17 columns, parquet) and its recording row;
#: measured 516 B (a 20 s run at 200 Hz wrote 2.06 MB: 0.9 MB of parts, 1.17 MB of recording.rrd), rounded up
EXPERIMENT_DISK_PER_TICK = 600.0
#: bytes one experiment tick keeps in memory: the 8 float64 columns the Summary tab needs while the run lasts,
#: then the analysis of a completed run holding the 17 log columns about three times (read, concatenated, tables)
EXPERIMENT_MEMORY_PER_TICK = 8 * 8 + 17 * 8 * 3


@dataclass(frozen=True)
class Estimate:
    """What a set of runs will cost."""

    runs: int
    steps: float
    samples_per_run: float
    bytes: float
    seconds: float
    disk_bytes: float = 0.0  #: what the outputs take on disk (B)

    def describe(self) -> str:
        return (f"{self.runs} run(s), {self.steps:.3g} steps, {self.samples_per_run:.3g} recorded samples per run, "
                f"about {human_bytes(self.bytes)} of memory and {human_duration(self.seconds)} of compute")


def available_memory() -> float:
    """Bytes the kernel says are available (``MemAvailable``), or the physical memory if unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return math.inf


def estimate(T: float, dt: float, decimation: int, runs: int, refinement_steps: float = 0.0,
             workers: int = 1) -> Estimate:
    """The cost of ``runs`` reference runs of ``T/dt`` steps (plus ``refinement_steps`` in total).

    Memory counts the tables that may be alive at once: one per worker while running,
    all of them once finished (the study keeps every run's table for the figures).
    """
    from softsmc import core

    steps = math.ceil(T / dt - 1e-9)
    samples = math.ceil(steps / decimation)
    total_steps = steps * runs + refinement_steps
    per_run = samples * core.N_SIGNALS * 8.0
    return Estimate(runs=runs, steps=float(total_steps), samples_per_run=float(samples),
                    bytes=per_run * (runs + COPIES), seconds=total_steps / STEPS_PER_S / max(1, workers),
                    disk_bytes=per_run * runs * DISK_COPIES)


def study(T: float, dt: float, decimation: int, schemes: int, refinement_T: float, refinement_dts, workers: int = 0,
          repeats: int = 1) -> Estimate:
    """:func:`estimate` of a simulation study: ``schemes`` reference runs of ``T/dt`` steps and, for each, one
    refinement run (A7) of ``refinement_T`` at each step of ``refinement_dts``, ``repeats`` times; ``workers``
    0 = one per CPU."""
    ref_steps = schemes * sum(refinement_T / d for d in refinement_dts)
    return estimate(T, dt, decimation, runs=schemes * repeats, refinement_steps=ref_steps * repeats,
                    workers=workers or os.cpu_count() or 1)


def free_disk(path: str | Path) -> float:
    """Bytes free for an unprivileged user on the file system that holds ``path`` (its first existing
    ancestor); infinite if it cannot be asked."""
    probe = Path(path).expanduser().absolute()
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    try:
        return float(shutil.disk_usage(probe).free)
    except OSError:
        return math.inf


def check_disk(need: float, out: str | Path, what: str, hint: str) -> None:
    """Refuse a command whose outputs would not fit in :data:`DISK_SHARE` of the free disk space at ``out``."""
    free = free_disk(out)
    if need > DISK_SHARE * free:
        raise StudyError(f"{what}: the outputs need about {human_bytes(need)} on disk, more than {DISK_SHARE:.0%} "
                         f"of the {human_bytes(free)} free at {out}; {hint}")


def check(est: Estimate, what: str, *, where: str = "simulation", quiet: bool = False,
          out: str | Path | None = None) -> Estimate:
    """Refuse an estimate that cannot mean anything, cannot fit in memory or (with ``out``) on disk;
    announce a long one."""
    if est.samples_per_run < MIN_SAMPLES:
        raise StudyError(f"{what}: each run would record only {est.samples_per_run:.0f} sample(s) "
                         f"(fewer than {MIN_SAMPLES}); raise {where}.T or lower {where}.dt / {where}.decimation")
    avail = available_memory()
    if est.bytes > MEMORY_SHARE * avail:
        raise StudyError(f"{what}: needs {est.describe()}, more than {MEMORY_SHARE:.0%} of the "
                         f"{human_bytes(avail)} available; shorten {where}.T, raise {where}.dt or "
                         f"{where}.decimation")
    if out is not None:
        check_disk(est.disk_bytes, out, what, f"shorten {where}.T, raise {where}.dt or {where}.decimation, or "
                                              "choose an --out on a larger disk")
    if est.steps > LOUD_STEPS and not quiet:
        print(f"{what}: {est.describe()}", file=sys.stderr)
    return est


def check_experiment(duration: float, rate_hz: float, schemes: int, out: str | Path, *,
                     quiet: bool = False) -> float:
    """Refuse, before the rig opens, an experiment whose logs would record too few ticks per scheme, or
    would not fit in memory or on the disk at ``out``; announce a long one. Returns the bytes it writes."""
    ticks = math.ceil(duration * rate_hz - 1e-9)
    what = f"experiment: --duration {duration:g} s at {rate_hz:g} Hz"
    if ticks < MIN_SAMPLES:
        raise StudyError(f"{what} records only {ticks} tick(s) per scheme (fewer than {MIN_SAMPLES}); "
                         f"give --duration >= {MIN_SAMPLES / rate_hz:g} s")
    mem = ticks * EXPERIMENT_MEMORY_PER_TICK
    avail = available_memory()
    if mem > MEMORY_SHARE * avail:
        raise StudyError(f"{what} is {ticks:.3g} ticks per scheme; they need about {human_bytes(mem)} of memory, "
                         f"more than {MEMORY_SHARE:.0%} of the {human_bytes(avail)} available: shorten --duration")
    disk = ticks * schemes * EXPERIMENT_DISK_PER_TICK
    check_disk(disk, out, f"{what} is {ticks:.3g} ticks for each of {schemes} scheme(s)",
               "shorten --duration or choose an --out on a larger disk")
    if disk > 1e9 and not quiet:
        print(f"{what}: {ticks * schemes:.3g} ticks, about {human_bytes(disk)} of logs", file=sys.stderr)
    return disk


def human_bytes(n: float) -> str:
    """``1536`` -> ``'1.5 KiB'`` (binary units; ``'unknown'`` for a non-finite count)."""
    if not math.isfinite(n):
        return "unknown"
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} PiB"


def human_duration(s: float) -> str:
    """Seconds as the largest sensible unit: s, min, h or days."""
    if s < 120:
        return f"{s:.2g} s"
    if s < 7200:
        return f"{s / 60:.3g} min"
    if s < 172800:
        return f"{s / 3600:.3g} h"
    return f"{s / 86400:.3g} days"
