"""One Monte Carlo draw: its randomized parameters (pure function of a generator) and its runs.

Draw ``d`` of seed ``S`` uses ``np.random.SeedSequence(S, spawn_key=(d,))``, which is
exactly ``SeedSequence(S).spawn(N)[d]`` for any ``N > d``: a draw can be generated
wherever it is run, from its id alone, and never depends on how many draws the sweep has.

A draw's runs (one per scheme) are :class:`softsmc.batch.Run` s; a chunk of draws is evaluated
by one call of the batched evaluator :func:`softsmc.batch.evaluate` (all draws x schemes, the
lanes of one scheme advanced in lockstep), whose metrics equal the scalar loop's
(:func:`softsmc.batch.evaluate_scalar`, tested to 1e-9).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace

import numpy as np

from softsmc import Disturbance, Limits, PlantParams, Variants, load_gain_set
from softsmc.batch import Run, evaluate
from study.montecarlo.config import MonteCarloConfig

#: metric columns of the per-draw table: (column, label, unit)
METRICS: tuple[tuple[str, str, str], ...] = (
    ("rmse_q_deg", "RMSE angle", "deg"),
    ("reaching_time_s", "reaching time", "s"),
    ("chattering_Nm_s", "chattering (TV of u per second)", "N m/s"),
    ("peak_pressure_kPa", "peak |p|", "kPa"),
)
EXTRA_METRICS = ("rmse_qdot_deg_s", "max_du_Nm")


@dataclass(frozen=True)
class DrawParams:
    """The randomized quantities of one draw (units as in :class:`MonteCarloConfig`).

    ``m_scale`` etc. multiply the nominal plant; ``noise_seed`` seeds the draw's
    measurement-noise stream; ``draw`` is the draw id (-1 when not yet assigned).
    """

    amplitude: float
    frequency: float
    phase: float
    bias: float
    has_step: bool
    step: float
    step_time: float
    m_scale: float
    L_scale: float
    kp_scale: float
    noise_sigma: float
    q0: float
    noise_seed: int
    draw: int = -1


def sample_draw(rng: np.random.Generator, cfg: MonteCarloConfig) -> DrawParams:
    """Draw the parameters of one Monte Carlo draw. Pure: depends only on ``rng`` and ``cfg``.

    The stream is always consumed in the same order and amount (the step height and
    time are drawn even when there is no step), so adding a step never shifts the others.
    """

    def u(r: tuple[float, float]) -> float:
        return float(rng.uniform(r[0], r[1]))

    amplitude, frequency, phase, bias = u(cfg.amplitude), u(cfg.frequency), u(cfg.phase), u(cfg.bias)
    has_step = bool(rng.random() < cfg.step_probability)
    step, step_time = u(cfg.step), u(cfg.step_time)
    m_s = 1.0 + u((-cfg.mismatch_m, cfg.mismatch_m))
    L_s = 1.0 + u((-cfg.mismatch_L, cfg.mismatch_L))
    kp_s = 1.0 + u((-cfg.mismatch_kp, cfg.mismatch_kp))
    sigma = u(cfg.noise_sigma)
    q0 = u(cfg.q0)
    noise_seed = int(rng.integers(0, 2**63 - 1))
    return DrawParams(amplitude, frequency, phase, bias, has_step, step if has_step else 0.0, step_time,
                      m_s, L_s, kp_s, sigma, q0, noise_seed)  # fmt: skip


def draw_stream(seed: int, draw: int) -> np.random.Generator:
    """The generator of draw ``draw`` of seed ``seed`` (``SeedSequence(seed).spawn(N)[draw]``)."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(draw,)))


def make_draws(seed: int, n: int, cfg: MonteCarloConfig, *, start: int = 0) -> list[DrawParams]:
    """Draws ``start .. start + n - 1`` of the sweep of ``seed`` (each from its own child stream)."""
    return [replace(sample_draw(draw_stream(seed, d), cfg), draw=d) for d in range(start, start + n)]


#: the per-draw table's metric columns and the :data:`softsmc.batch.METRICS` they come from
_COLUMNS = (("rmse_q_deg", "rmse_angle_deg"), ("rmse_qdot_deg_s", "rmse_velocity_deg_s"),
            ("reaching_time_s", "reaching_time_s"), ("chattering_Nm_s", "chattering_Nm_s"),
            ("peak_pressure_kPa", "peak_pressure_kPa"), ("max_du_Nm", "max_du_Nm"))  # fmt: skip


def draw_runs(draw: DrawParams, cfg: MonteCarloConfig) -> list[Run]:
    """The runs of one draw, one per scheme of ``cfg``: the draw's plant (mismatched against the
    controller's nominal model), disturbance, initial angle and measurement-noise stream."""
    gs = load_gain_set(cfg.gains)
    nominal = gs.plant
    plant = replace(nominal, m=nominal.m * draw.m_scale, L=nominal.L * draw.L_scale, kp=nominal.kp * draw.kp_scale)
    model = PlantParams(m=nominal.m, L=nominal.L, kp=nominal.kp, g=nominal.g)
    dist = Disturbance(amplitude=draw.amplitude, frequency=draw.frequency, phase=draw.phase, bias=draw.bias,
                       step=draw.step, step_time=draw.step_time)  # fmt: skip
    kwargs = {"gains": gs, "variants": Variants(**cfg.variants), "config": cfg.sim_config(q0=draw.q0),
              "trajectory": cfg.trajectory, "disturbance": dist, "plant": plant, "model": model,
              "limits": Limits(q_bound=cfg.q_bound, qdot_bound=cfg.qdot_bound)}  # fmt: skip
    return [Run(scheme, kwargs, noise_sigma=draw.noise_sigma, noise_seed=draw.noise_seed,
                reaching_tol=cfg.reaching_tol, reaching=cfg.reaching, angle_rmse=cfg.angle_rmse,
                velocity_rmse=cfg.velocity_rmse)
            for scheme in cfg.schemes]  # fmt: skip


def run_chunk(draws: list[DrawParams], cfg: MonteCarloConfig, *, lanes: int | None = None) -> list[dict]:
    """Run every scheme on a chunk of draws (the unit of work sent to a worker) by one call of
    :func:`softsmc.batch.evaluate`; one metric row per (draw, scheme), draw-major.

    Metrics (NaN if the run diverged, the peak pressure too): RMSE (37) of angle and velocity over the
    decimated samples (A9, A10); reaching time (A6); chattering = total variation of u per second, peak |p|
    and largest step jump of u, all over every step.
    """
    runs = [r for d in draws for r in draw_runs(d, cfg)]
    kw = {} if lanes is None else {"lanes": lanes}
    res = evaluate(runs, **kw)
    names = [c for c, _ in _COLUMNS]
    values = res[[m for _, m in _COLUMNS]].to_numpy(copy=True)
    div = res["diverged"].to_numpy()
    values[div != 0.0] = np.nan  # the evaluator keeps a diverged run's peak pressure; a draw's table does not
    tdiv = res["t_diverged"].to_numpy()
    rows = []
    for i, run in enumerate(runs):
        draw = draws[i // len(cfg.schemes)]
        row = {"draw": draw.draw, "scheme": run.scheme, "diverged": bool(div[i]), "t_diverged": float(tdiv[i])}
        row.update(zip(names, (float(v) for v in values[i]), strict=True))
        row.update(asdict(draw))
        rows.append(row)
    return rows


def run_draw(draw: DrawParams, cfg: MonteCarloConfig) -> list[dict]:
    """Run every scheme on one draw; one metric row per scheme (see :func:`run_chunk`)."""
    return run_chunk([draw], cfg)


def warm_cache(cfg: MonteCarloConfig, draws: int = 1) -> None:
    """Compile the batched loop that chunks of ``draws`` draws will run, once, before workers start
    (numba writes its on-disk cache, from which every worker loads it). From
    :data:`softsmc.batch.SPECIALISE_MIN` draws a chunk runs the kernels specialised per scheme (the
    narrow ones, the wide ones from :data:`softsmc.batch.WIDE_MIN`), which take about 5 s each to
    compile the first time on a machine."""
    from softsmc import batch

    tiny = replace(cfg, T=10 * cfg.dt, decimation=1)
    n = min(draws, batch.WIDE_MIN)  # as many as pick the same kernels
    run_chunk([DrawParams(1.0, 1.0, 0.0, 0.0, False, 0.0, 0.0, 1.0, 1.0, 1.0, 1e-6, 0.0, d, draw=d)
               for d in range(n)], tiny)  # fmt: skip


def calibrate(cfg: MonteCarloConfig, steps: int = 10_000, draws: int | None = None) -> float:
    """Batched-loop speed on this machine: steps per second of one worker evaluating a chunk of
    ``draws`` draws (default: a full kernel, :data:`softsmc.lanes.WIDTH`) x every scheme over
    ``steps`` steps (after :func:`warm_cache`); used only to print an estimate."""
    from softsmc import lanes

    draws = lanes.WIDTH if draws is None else draws
    short = replace(cfg, T=steps * cfg.dt, decimation=max(1, steps // 100))
    chunk = [DrawParams(1.0, 1.0, 0.0, 0.0, False, 0.0, 0.0, 1.0, 1.0, 1.0, 1e-6, 0.0, d, draw=d)
             for d in range(draws)]  # fmt: skip
    t0 = time.perf_counter()
    run_chunk(chunk, short)
    return steps * draws * len(cfg.schemes) / max(time.perf_counter() - t0, 1e-9)
