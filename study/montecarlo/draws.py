"""One Monte Carlo draw: its randomized parameters (pure function of a generator) and its runs.

Draw ``d`` of seed ``S`` uses ``np.random.SeedSequence(S, spawn_key=(d,))``, which is
exactly ``SeedSequence(S).spawn(N)[d]`` for any ``N > d``: a draw can be generated
wherever it is run, from its id alone, and never depends on how many draws the sweep has.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, replace

import numpy as np

import softsmc
from softsmc import Disturbance, Limits, PlantParams, Variants, load_gain_set
from softsmc import metrics as mt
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


def _nan_metrics() -> dict[str, float]:
    return {name: math.nan for name in [m[0] for m in METRICS] + list(EXTRA_METRICS)}


def run_draw(draw: DrawParams, cfg: MonteCarloConfig) -> list[dict]:
    """Run every scheme on one draw; one metric row per scheme (NaN metrics if diverged).

    Metrics: RMSE (37) of angle and velocity from the decimated output; reaching time
    (A6); chattering = total variation of u per second and peak |p| and largest step
    jump of u, all from the full-rate in-loop statistics.
    """
    gs = load_gain_set(cfg.gains)
    nominal = gs.plant
    plant = replace(nominal, m=nominal.m * draw.m_scale, L=nominal.L * draw.L_scale, kp=nominal.kp * draw.kp_scale)
    model = PlantParams(m=nominal.m, L=nominal.L, kp=nominal.kp, g=nominal.g)
    dist = Disturbance(amplitude=draw.amplitude, frequency=draw.frequency, phase=draw.phase, bias=draw.bias,
                       step=draw.step, step_time=draw.step_time)  # fmt: skip
    sim = cfg.sim_config(q0=draw.q0)
    noise = None
    if draw.noise_sigma > 0.0:
        noise = np.random.default_rng(draw.noise_seed).standard_normal(sim.n_steps) * draw.noise_sigma
    limits = Limits(q_bound=cfg.q_bound, qdot_bound=cfg.qdot_bound)
    variants = Variants(**cfg.variants)
    params = asdict(draw)
    rows = []
    for scheme in cfg.schemes:
        res = softsmc.simulate(scheme, gains=gs, variants=variants, config=sim, trajectory=cfg.trajectory,
                               disturbance=dist, plant=plant, model=model, limits=limits, noise=noise)  # fmt: skip
        st = res.stats
        row = {"draw": draw.draw, "scheme": scheme, "diverged": res.diverged, "t_diverged": res.t_diverged}
        if res.diverged:
            row.update(_nan_metrics())
        else:
            row.update(
                rmse_q_deg=math.degrees(mt.rmse(res["qd"], res["q"])),
                rmse_qdot_deg_s=math.degrees(mt.rmse(res["qd_dot"], res["qdot"])),
                reaching_time_s=mt.reaching_time(res["t"], res["s"], cfg.reaching_tol, relative=cfg.reaching_relative),
                chattering_Nm_s=mt.run_chattering(st, cfg.dt),  # the one definition (softsmc.metrics)
                peak_pressure_kPa=st["max_abs_p"] / 1e3,
                max_du_Nm=st["max_du"],
            )
        row.update(params)
        rows.append(row)
    return rows


def run_chunk(draws: list[DrawParams], cfg: MonteCarloConfig) -> list[dict]:
    """Run a chunk of draws (the unit of work sent to a worker)."""
    out: list[dict] = []
    for d in draws:
        out.extend(run_draw(d, cfg))
    return out


def warm_cache(cfg: MonteCarloConfig) -> None:
    """Compile every scheme's loop once (numba writes its on-disk cache) before workers start."""
    tiny = replace(cfg, T=10 * cfg.dt, decimation=1)
    draw = DrawParams(1.0, 1.0, 0.0, 0.0, False, 0.0, 0.0, 1.0, 1.0, 1.0, 1e-6, 0.0, 0)
    run_draw(draw, tiny)


def calibrate(cfg: MonteCarloConfig, steps: int = 50_000) -> float:
    """Compiled-loop speed on this machine: steps per second for one draw of every scheme (after
    :func:`warm_cache`). A short horizon of ``steps`` steps; used only to print an estimate."""
    short = replace(cfg, T=steps * cfg.dt, decimation=max(1, steps // 100))
    draw = DrawParams(1.0, 1.0, 0.0, 0.0, False, 0.0, 0.0, 1.0, 1.0, 1.0, 1e-6, 0.0, 0)
    t0 = time.perf_counter()
    run_draw(draw, short)
    return steps * len(cfg.schemes) / max(time.perf_counter() - t0, 1e-9)
