"""A sweep: its cost estimated before any work, then its draws run on :mod:`study.common.parallel`.

The unit of work is a range of draw ids: a worker generates those draws from the
seed itself (:func:`study.montecarlo.draws.make_draws` with ``start``), so nothing
proportional to the sweep is built or sent before the results come back, and a
worker returns a compact table rather than a list of dictionaries. A worker evaluates its
whole range by one call of the batched evaluator (:func:`softsmc.batch.evaluate`), whose
memory is one block of noise per lane, whatever the horizon.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import pandas as pd

from study.common import parallel
from study.common.budget import MEMORY_SHARE, available_memory, human_bytes, human_duration
from study.common.io import StudyError
from study.montecarlo.config import MonteCarloConfig
from study.montecarlo.draws import make_draws, run_chunk, warm_cache

#: bytes of one (draw, scheme) row of the metrics table in memory (23 columns; 183 B measured on the
#: pandas frame, scheme names included)
ROW_BYTES = 200
#: copies of the metrics table alive at once (the chunks, their concatenation, the parquet buffer)
COPIES = 3
#: batched-loop steps per second per worker assumed before calibration (about 25 M measured with
#: two workers on this class of machine, docs/performance.md)
NOMINAL_STEPS_PER_S = 2.5e7


@dataclass(frozen=True)
class Estimate:
    """What a sweep will cost, before it starts.

    Attributes
    ----------
    draws, runs : draws and closed-loop runs (draws x schemes).
    steps : Euler steps in total.
    table_bytes : the metrics table in memory, all copies counted (B).
    worker_bytes : the batched evaluator's arrays (a noise block and the state of each lane), all workers (B).
    available_bytes : memory the kernel reports as available (B).
    seconds : wall time at ``steps_per_s`` per worker.
    steps_per_s, calibrated : the speed used, and whether it was measured here.
    workers : worker count.
    """

    draws: int
    runs: int
    steps: float
    table_bytes: float
    worker_bytes: float
    available_bytes: float
    seconds: float
    steps_per_s: float
    calibrated: bool
    workers: int

    @property
    def bytes(self) -> float:
        return self.table_bytes + self.worker_bytes

    @property
    def fits(self) -> bool:
        return self.bytes <= MEMORY_SHARE * self.available_bytes

    def describe(self) -> str:
        how = "calibrated" if self.calibrated else "assumed"
        return (f"{self.draws} draws x {self.runs // max(self.draws, 1)} schemes = {self.runs} runs, "
                f"{self.steps:.3g} steps; metrics table about {human_bytes(self.table_bytes)}, run arrays "
                f"{human_bytes(self.worker_bytes)} over {self.workers} worker(s); about {human_duration(self.seconds)} "
                f"at {self.steps_per_s:.3g} steps/s per worker ({how})")

    def with_speed(self, steps_per_s: float) -> Estimate:
        return Estimate(self.draws, self.runs, self.steps, self.table_bytes, self.worker_bytes,
                        self.available_bytes, self.steps / steps_per_s / self.workers, steps_per_s, True,
                        self.workers)


def estimate(cfg: MonteCarloConfig, n_draws: int, workers: int, steps_per_s: float | None = None) -> Estimate:
    """The cost of ``n_draws`` draws on ``workers`` workers; pure arithmetic on the config."""
    from softsmc import batch, lanes

    sim = cfg.sim_config()
    runs = n_draws * len(cfg.schemes)
    steps = float(runs) * sim.n_steps
    # per worker: the lanes' noise block and their parameters, state and accumulators (nothing per step)
    # (its noise block, lane state, column of the lane matrix and time terms), for every scheme at once
    per_lane = 8.0 * (min(batch.DEFAULT_BLOCK, sim.n_steps) + lanes.N_S + lanes.N_ROWS + 5 * lanes.SUB)
    worker = per_lane * max(batch.DEFAULT_LANES, lanes.WIDTH) * len(cfg.schemes) * min(workers, max(n_draws, 1))
    rate = steps_per_s or NOMINAL_STEPS_PER_S
    return Estimate(draws=n_draws, runs=runs, steps=steps, table_bytes=float(runs) * ROW_BYTES * COPIES,
                    worker_bytes=worker, available_bytes=available_memory(), seconds=steps / rate / workers,
                    steps_per_s=rate, calibrated=steps_per_s is not None, workers=workers)


def check_fits(est: Estimate) -> Estimate:
    """Refuse, with the numbers, a sweep that cannot fit in memory."""
    if not est.fits:
        raise StudyError(f"montecarlo: {est.describe()}; that needs about {human_bytes(est.bytes)} but "
                         f"{human_bytes(est.available_bytes)} is available "
                         f"(at most {MEMORY_SHARE:.0%} may be planned): "
                         "use fewer draws, or a shorter horizon, a larger dt or decimation")
    return est


def chunk_size(cfg: MonteCarloConfig, n: int, workers: int) -> int:
    """Draws per task: ``[run] chunk`` if set, else about 4 tasks per worker, at most
    ``batch.DEFAULT_LANES`` draws each (a task's draws run as lanes of the batched evaluator, one
    group per scheme: the more lanes, the less each of its loops costs per lane)."""
    from softsmc import batch

    if cfg.chunk > 0:
        return cfg.chunk
    return max(1, min(batch.DEFAULT_LANES, math.ceil(n / (4 * max(1, workers)))))


def run_range(bounds: tuple[int, int], cfg: MonteCarloConfig, seed: int) -> pd.DataFrame:
    """The task sent to a worker: draws ``start .. stop - 1`` of ``seed``, one row per (draw, scheme)."""
    start, stop = bounds
    return pd.DataFrame(run_chunk(make_draws(seed, stop - start, cfg, start=start), cfg))


def run_sweep(
    cfg: MonteCarloConfig,
    n_draws: int,
    seed: int = 0,
    *,
    scheduler: str = "local",
    workers: int | None = None,
    progress: bool = False,
    dask_processes: bool = True,
) -> pd.DataFrame:
    """Run ``n_draws`` draws of every scheme; one row per (draw, scheme), sorted by draw.

    ``scheduler``: "local" (worker processes), "threads", "dask" (a LocalCluster) or
    "tcp://HOST:PORT" (an existing Dask scheduler; its workers must have softsmc and
    study installed). ``dask_processes=False`` runs the LocalCluster's workers as threads.
    Cancellable like every :func:`study.common.parallel.pmap`: one Ctrl-C stops the sweep.
    """
    check_sweep_args(n_draws, seed, workers)
    ex = parallel.Executor(scheduler, workers or 0, dask_processes)
    size = chunk_size(cfg, n_draws, ex.n_workers)
    bounds = [(a, min(a + size, n_draws)) for a in range(0, n_draws, size)]
    warm_cache(cfg, size)
    task = functools.partial(run_range, cfg=cfg, seed=seed)
    parts = ex.map(task, bounds, desc="montecarlo", unit="draw", weights=[b - a for a, b in bounds],
                   quiet=not progress)
    return pd.concat(parts, ignore_index=True)


def check_sweep_args(n_draws, seed, workers) -> None:
    """One-line errors for a bad draw count, seed or worker count."""
    if isinstance(n_draws, bool) or not isinstance(n_draws, int) or n_draws < 1:
        raise StudyError(f"--draws {n_draws!r}: must be an integer >= 1")
    from study.common.cli import check_seed

    check_seed(seed)
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise StudyError(f"--workers {workers!r}: must be an integer >= 1")
