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
import sys
from dataclasses import dataclass

from study.io import StudyError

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


@dataclass(frozen=True)
class Estimate:
    """What a set of runs will cost."""

    runs: int
    steps: float
    samples_per_run: float
    bytes: float
    seconds: float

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
                    bytes=per_run * (runs + COPIES), seconds=total_steps / STEPS_PER_S / max(1, workers))


def check(est: Estimate, what: str, *, where: str = "simulation", quiet: bool = False) -> Estimate:
    """Refuse an estimate that cannot mean anything or cannot fit; announce a long one."""
    if est.samples_per_run < MIN_SAMPLES:
        raise StudyError(f"{what}: each run would record only {est.samples_per_run:.0f} sample(s) "
                         f"(fewer than {MIN_SAMPLES}); raise {where}.T or lower {where}.dt / {where}.decimation")
    avail = available_memory()
    if est.bytes > MEMORY_SHARE * avail:
        raise StudyError(f"{what}: needs {est.describe()}, more than {MEMORY_SHARE:.0%} of the "
                         f"{human_bytes(avail)} available; shorten {where}.T, raise {where}.dt or "
                         f"{where}.decimation")
    if est.steps > LOUD_STEPS and not quiet:
        print(f"{what}: {est.describe()}", file=sys.stderr)
    return est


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
