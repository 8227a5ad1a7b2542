"""Monte Carlo robustness study: ``python -m study montecarlo``.

The paper claims "stronger robustness" for the proposed scheme from a single
disturbance. This command puts a number on that claim: every draw randomizes the
disturbance (amplitude, frequency, phase, bias, optional step), the plant against
the controller's fixed nominal model (m, L, k_p within +-20 %), white measurement
noise on q and the initial angle, and runs every scheme of Table 1 on it.

One role per module:

- :mod:`.config`: ``montecarlo.toml`` read and validated (:class:`MonteCarloConfig`),
  including the size check (too few recorded samples per run is refused);
- :mod:`.draws`: sampling one draw and running every scheme on it (pure, per draw);
- :mod:`.sweep`: the cost estimate and the sweep over :mod:`study.common.parallel`;
- :mod:`.summary`: distributions, the ranking against Table 2, box plots, the report;
- :mod:`.command`: the command line.

Determinism: draw ``d`` of a sweep with seed ``S`` draws everything from
``np.random.default_rng(np.random.SeedSequence(S).spawn(N)[d])`` (its noise from a
seed drawn from that stream), so its parameters and results depend only on (S, d),
never on the executor, the worker count or the chunking. Rows are sorted by draw.

Outputs in ``--out``: ``metrics.parquet`` (one row per draw and scheme),
``distributions.csv`` (per-scheme quantiles of each metric), ``boxplots.png``,
``summary.md`` and ``timings.json``.
"""

from study.montecarlo.command import add_arguments, run
from study.montecarlo.config import (
    MIN_SAMPLES,
    MonteCarloConfig,
    apply_overrides,
    config_from_dict,
    default_config_path,
    load_config,
)
from study.montecarlo.draws import (
    EXTRA_METRICS,
    METRICS,
    DrawParams,
    make_draws,
    run_chunk,
    run_draw,
    sample_draw,
    warm_cache,
)
from study.montecarlo.summary import boxplot, distributions, ranking, summary_markdown
from study.montecarlo.sweep import Estimate, estimate, run_sweep

__all__ = [
    "EXTRA_METRICS", "METRICS", "MIN_SAMPLES", "DrawParams", "Estimate", "MonteCarloConfig", "add_arguments",
    "apply_overrides", "boxplot", "config_from_dict", "default_config_path", "distributions", "estimate",
    "load_config", "make_draws", "ranking", "run", "run_chunk", "run_draw", "run_sweep", "sample_draw",
    "summary_markdown", "warm_cache",
]  # fmt: skip
