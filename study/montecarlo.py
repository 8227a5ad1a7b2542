"""Monte Carlo robustness study: ``python -m study montecarlo``.

The paper claims "stronger robustness" for the proposed scheme from a single
disturbance. This command puts a number on that claim: every draw randomizes the
disturbance (amplitude, frequency, phase, bias, optional step), the plant against
the controller's fixed nominal model (m, L, k_p within +-20 %), white measurement
noise on q and the initial angle, and runs every scheme of Table 1 on it.

Determinism: draw ``d`` of a sweep with seed ``S`` draws everything from
``np.random.default_rng(np.random.SeedSequence(S).spawn(N)[d])`` (its noise from a
seed drawn from that stream), so its parameters and results depend only on (S, d),
never on the executor, the worker count or the chunking. Rows are sorted by draw.

Cost: metrics come from ``Result.data`` arrays and the full-rate in-loop
statistics (no DataFrame per run); the output is decimated (100 Hz by default).
Workers load the compiled kernels from numba's on-disk cache, warmed in the parent.

Outputs in ``--out``: ``metrics.parquet`` (one row per draw and scheme),
``distributions.csv`` (per-scheme quantiles of each metric), ``boxplots.png``,
``summary.md`` and ``timings.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd

import softsmc
from softsmc import Disturbance, Limits, PlantParams, SimConfig, Variants, get_scheme, load_gain_set
from softsmc import metrics as mt
from study.io import StudyError, atomic_dir, check_writable, parse_value, read_toml, write_parquet

#: metric columns of the per-draw table: (column, label, unit)
METRICS: tuple[tuple[str, str, str], ...] = (
    ("rmse_q_deg", "RMSE angle", "deg"),
    ("reaching_time_s", "reaching time", "s"),
    ("chattering_Nm_s", "chattering (TV of u per second)", "N m/s"),
    ("peak_pressure_kPa", "peak |p|", "kPa"),
)
EXTRA_METRICS = ("rmse_qdot_deg_s", "max_du_Nm")


# --------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------
def _range(doc: dict, key: str, where: str, *, lo_bound: float | None = None) -> tuple[float, float]:
    v = doc.get(key)
    if not (isinstance(v, list | tuple) and len(v) == 2 and all(isinstance(x, int | float) for x in v)):
        raise StudyError(f"{where}.{key} must be a [low, high] pair of numbers, got {v!r}")
    lo, hi = float(v[0]), float(v[1])
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise StudyError(f"{where}.{key} = {v!r} must satisfy low <= high (finite)")
    if lo_bound is not None and lo < lo_bound:
        raise StudyError(f"{where}.{key} = {v!r}: low must be >= {lo_bound}")
    return lo, hi


@dataclass(frozen=True)
class MonteCarloConfig:
    """Everything a sweep needs, validated; picklable (it is sent to every worker).

    Attributes
    ----------
    T, dt, decimation, z0 : simulation horizon (s), Euler step (s), output decimation, z(0).
    gains, trajectory : gain-set and trajectory names.
    schemes : schemes run on every draw.
    variants : erratum readings (``Variants`` keyword arguments).
    reaching_tol, reaching_relative : the A6 reaching-time tolerance.
    q_bound, qdot_bound : divergence bounds (rad, rad/s).
    amplitude, frequency, phase, bias : disturbance ranges (rad/s^2, rad/s, rad, rad/s^2).
    step_probability, step, step_time : step presence probability, height (rad/s^2), time (s).
    mismatch_m, mismatch_L, mismatch_kp : relative half-widths of the plant mismatch.
    noise_sigma : range of the measurement-noise standard deviation (rad).
    q0 : range of the initial angle (rad).
    chunk : draws per task (0 = automatic).
    """

    T: float = 50.0
    dt: float = 1.0e-4
    decimation: int = 100
    z0: float = 1.0
    gains: str = "simulation"
    trajectory: str = "simulation"
    schemes: tuple[str, ...] = softsmc.SCHEME_NAMES
    variants: dict[str, str] = field(default_factory=dict)
    reaching_tol: float = 0.05
    reaching_relative: bool = True
    q_bound: float = 4.5
    qdot_bound: float = 1.0e4
    amplitude: tuple[float, float] = (0.5, 2.0)
    frequency: tuple[float, float] = (0.2, 3.0)
    phase: tuple[float, float] = (0.0, 2 * math.pi)
    bias: tuple[float, float] = (-0.5, 0.5)
    step_probability: float = 0.5
    step: tuple[float, float] = (-1.0, 1.0)
    step_time: tuple[float, float] = (5.0, 45.0)
    mismatch_m: float = 0.2
    mismatch_L: float = 0.2
    mismatch_kp: float = 0.2
    noise_sigma: tuple[float, float] = (0.0, 1.0e-3)
    q0: tuple[float, float] = (-0.1, 0.3)
    chunk: int = 0

    def sim_config(self, q0: float = 0.0) -> SimConfig:
        return SimConfig(T=self.T, dt=self.dt, decimation=self.decimation, q0=q0, z0=self.z0)

    def as_dict(self) -> dict:
        d = asdict(self)
        d["schemes"] = list(self.schemes)
        return d


#: TOML layout: section -> {key: config field}
_LAYOUT: dict[str, dict[str, str]] = {
    "simulation": {"T": "T", "dt": "dt", "decimation": "decimation", "z0": "z0"},
    "gains": {"set": "gains"},
    "trajectory": {"name": "trajectory"},
    "schemes": {"run": "schemes"},
    "metrics": {"reaching_tol": "reaching_tol", "reaching_relative": "reaching_relative"},
    "limits": {"q_bound": "q_bound", "qdot_bound": "qdot_bound"},
    "draw.disturbance": {"amplitude": "amplitude", "frequency": "frequency", "phase": "phase", "bias": "bias",
                         "step_probability": "step_probability", "step": "step", "step_time": "step_time"},
    "draw.mismatch": {"m": "mismatch_m", "L": "mismatch_L", "kp": "mismatch_kp"},
    "draw.noise": {"sigma": "noise_sigma"},
    "draw.initial": {"q0": "q0"},
    "run": {"chunk": "chunk"},
}  # fmt: skip
_RANGES = {"amplitude", "frequency", "phase", "bias", "step", "step_time", "noise_sigma", "q0"}


def default_config_path() -> Path:
    from softsmc.params import data_dir

    return data_dir() / "configs" / "montecarlo.toml"


def _section(doc: dict, dotted: str) -> dict:
    sec = doc
    for part in dotted.split("."):
        sec = sec.get(part, {})
        if not isinstance(sec, dict):
            raise StudyError(f"[{dotted}] must be a table")
    return sec


def apply_overrides(doc: dict, overrides: list[str]) -> dict:
    """Apply ``--set section.key=value`` overrides (values parsed as TOML, else as strings)."""
    for item in overrides:
        if "=" not in item:
            raise StudyError(f"--set {item!r}: expected KEY=VALUE")
        key, raw = item.split("=", 1)
        parts = key.strip().split(".")
        if len(parts) < 2:
            raise StudyError(f"--set {item!r}: KEY must be section.key, e.g. simulation.T")
        value = parse_value(raw)
        sec = doc
        for p in parts[:-1]:
            sec = sec.setdefault(p, {})
        sec[parts[-1]] = value
    return doc


def config_from_dict(doc: dict, source: str = "montecarlo.toml") -> MonteCarloConfig:
    """Validate the parsed TOML document; unknown keys are rejected with the valid ones."""
    kwargs: dict = {}
    known_top = {"schema_version", "simulation", "gains", "trajectory", "schemes", "metrics", "limits",
                 "draw", "run", "variants"}  # fmt: skip
    unknown = sorted(set(doc) - known_top)
    if unknown:
        raise StudyError(f"{source}: unknown sections {unknown}; valid: {sorted(known_top)}")
    draw = doc.get("draw", {})
    bad_draw = sorted(set(draw) - {"disturbance", "mismatch", "noise", "initial"})
    if bad_draw:
        raise StudyError(f"{source}: unknown sections [draw.{bad_draw[0]}]; "
                         "valid: disturbance, mismatch, noise, initial")
    for dotted, keys in _LAYOUT.items():
        sec = _section(doc, dotted)
        extra = sorted(set(sec) - set(keys))
        if extra:
            raise StudyError(f"{source}: unknown keys {extra} in [{dotted}]; valid: {sorted(keys)}")
        for key, name in keys.items():
            if key not in sec:
                continue
            if name in _RANGES:
                kwargs[name] = _range(sec, key, f"[{dotted}]", lo_bound=0.0 if name == "noise_sigma" else None)
            elif name == "schemes":
                kwargs[name] = tuple(sec[key])
            else:
                kwargs[name] = sec[key]
    variants = doc.get("variants", {})
    kwargs["variants"] = dict(variants)
    try:
        Variants(**kwargs["variants"])
    except (TypeError, ValueError) as exc:
        raise StudyError(f"{source} [variants]: {exc}") from None
    cfg = MonteCarloConfig(**kwargs)
    for name in cfg.schemes:
        try:
            get_scheme(name)
        except ValueError as exc:
            raise StudyError(f"{source} [schemes]: {exc}") from None
    if not cfg.schemes:
        raise StudyError(f"{source} [schemes].run is empty")
    try:
        cfg.sim_config()
        Limits(q_bound=cfg.q_bound, qdot_bound=cfg.qdot_bound)
    except ValueError as exc:
        raise StudyError(f"{source}: {exc}") from None
    for name in ("mismatch_m", "mismatch_L", "mismatch_kp"):
        v = getattr(cfg, name)
        if not (isinstance(v, int | float) and 0.0 <= v < 1.0):
            raise StudyError(f"{source}: [draw.mismatch] {name.split('_')[1]} = {v!r} must be in [0, 1)")
    if not (isinstance(cfg.step_probability, int | float) and 0.0 <= cfg.step_probability <= 1.0):
        raise StudyError(f"{source}: [draw.disturbance] step_probability = {cfg.step_probability!r} must be in [0, 1]")
    if not (isinstance(cfg.reaching_tol, int | float) and cfg.reaching_tol > 0):
        raise StudyError(f"{source}: [metrics] reaching_tol must be > 0")
    if isinstance(cfg.chunk, bool) or not isinstance(cfg.chunk, int) or cfg.chunk < 0:
        raise StudyError(f"{source}: [run] chunk = {cfg.chunk!r} must be an integer >= 0")
    try:
        load_gain_set(cfg.gains)
        softsmc.get_trajectory(cfg.trajectory)
    except (ValueError, FileNotFoundError) as exc:
        raise StudyError(f"{source}: {exc}") from None
    return cfg


def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> MonteCarloConfig:
    """Read ``montecarlo.toml`` (default: ``data/configs/montecarlo.toml``) and apply overrides."""
    path = Path(path) if path is not None else default_config_path()
    doc = read_toml(path)
    return config_from_dict(apply_overrides(doc, overrides or []), str(path))


# --------------------------------------------------------------------------------------
# sampling and one draw
# --------------------------------------------------------------------------------------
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


def make_draws(seed: int, n: int, cfg: MonteCarloConfig) -> list[DrawParams]:
    """The ``n`` draws of a sweep: one ``SeedSequence(seed).spawn(n)`` child stream per draw."""
    children = np.random.SeedSequence(seed).spawn(n)
    return [replace(sample_draw(np.random.default_rng(c), cfg), draw=d) for d, c in enumerate(children)]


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
            t_run = st["steps"] * cfg.dt
            row.update(
                rmse_q_deg=math.degrees(mt.rmse(res["qd"], res["q"])),
                rmse_qdot_deg_s=math.degrees(mt.rmse(res["qd_dot"], res["qdot"])),
                reaching_time_s=mt.reaching_time(res["t"], res["s"], cfg.reaching_tol, relative=cfg.reaching_relative),
                chattering_Nm_s=st["tv_u"] / t_run,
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


# --------------------------------------------------------------------------------------
# executors
# --------------------------------------------------------------------------------------
def _chunks(draws: list[DrawParams], size: int) -> list[list[DrawParams]]:
    return [draws[i : i + size] for i in range(0, len(draws), size)]


def _chunk_size(cfg: MonteCarloConfig, n: int, workers: int) -> int:
    if cfg.chunk > 0:
        return cfg.chunk
    return max(1, min(10, math.ceil(n / (10 * max(1, workers)))))


def _progress(total: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, unit="draw", desc="montecarlo", file=sys.stderr, disable=not enabled)


def _run_local(chunks, cfg, workers, bar) -> list[dict]:
    rows: list[dict] = []
    # spawn: a clean interpreter per worker (no inherited threads); kernels load from the numba cache
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        pending = {pool.submit(run_chunk, ch, cfg): len(ch) for ch in chunks}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                rows.extend(fut.result())
                bar.update(pending.pop(fut))
    return rows


def _run_dask(chunks, cfg, scheduler, workers, bar, processes: bool) -> list[dict]:
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError as exc:  # pragma: no cover - dask is a test/optional dependency
        raise StudyError("the dask scheduler needs dask[distributed] (pip install 'dask[distributed]')") from exc
    cluster = None
    try:
        if scheduler == "dask":
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=processes,
                                   dashboard_address=None)  # fmt: skip
            client = Client(cluster)
        else:
            try:
                client = Client(scheduler, timeout="10s")
            except OSError as exc:
                raise StudyError(f"cannot connect to the Dask scheduler at {scheduler}: {exc}") from None
        with client:
            futures = client.map(run_chunk, chunks, cfg=cfg, pure=False)
            sizes = {f.key: len(ch) for f, ch in zip(futures, chunks, strict=True)}
            rows: list[dict] = []
            for fut in as_completed(futures):
                rows.extend(fut.result())
                bar.update(sizes[fut.key])
        return rows
    finally:
        if cluster is not None:
            cluster.close()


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

    ``scheduler``: "local" (process pool), "dask" (a LocalCluster) or "tcp://HOST:PORT"
    (an existing Dask scheduler; its workers must have softsmc and study installed).
    ``dask_processes=False`` runs the LocalCluster's workers as threads (tests).
    """
    if n_draws < 1:
        raise StudyError(f"--draws must be >= 1, got {n_draws}")
    workers = workers or os.cpu_count() or 1
    if workers < 1:
        raise StudyError(f"--workers must be >= 1, got {workers}")
    if not (scheduler in ("local", "dask") or scheduler.startswith("tcp://")):
        raise StudyError(f"--scheduler {scheduler!r}: expected local, dask or tcp://HOST:PORT")
    draws = make_draws(seed, n_draws, cfg)
    chunks = _chunks(draws, _chunk_size(cfg, n_draws, workers))
    warm_cache(cfg)
    with _progress(n_draws, progress) as bar:
        if scheduler == "local":
            rows = _run_local(chunks, cfg, workers, bar)
        else:
            rows = _run_dask(chunks, cfg, scheduler, workers, bar, dask_processes)
    order = {s: i for i, s in enumerate(cfg.schemes)}
    rows.sort(key=lambda r: (r["draw"], order[r["scheme"]]))
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------------------
# summaries
# --------------------------------------------------------------------------------------
def distributions(df: pd.DataFrame, schemes: tuple[str, ...]) -> pd.DataFrame:
    """Per scheme and metric: diverged fraction and quantiles over the non-diverged draws."""
    out = []
    for scheme in schemes:
        sub = df[df["scheme"] == scheme]
        for col, _, unit in METRICS + tuple((c, c, "") for c in EXTRA_METRICS):
            v = sub[col].to_numpy(dtype=float)
            ok = v[np.isfinite(v)]
            q = np.quantile(ok, [0.05, 0.25, 0.5, 0.75, 0.95]) if ok.size else [math.nan] * 5
            out.append({
                "scheme": scheme, "metric": col, "unit": unit, "draws": len(sub),
                "diverged_fraction": float(sub["diverged"].mean()) if len(sub) else math.nan,
                "finite": int(ok.size), "mean": float(ok.mean()) if ok.size else math.nan,
                "p05": q[0], "p25": q[1], "median": q[2], "p75": q[3], "p95": q[4],
            })  # fmt: skip
    return pd.DataFrame(out)


def _paper_ranking() -> list[str]:
    from softsmc.params import data_dir

    t2 = pd.read_csv(data_dir() / "paper" / "table2.csv")
    return list(t2.sort_values("rmse_angle_deg")["scheme"])


def ranking(df: pd.DataFrame, schemes: tuple[str, ...]) -> dict:
    """Robustness ranking by angle RMSE: medians, per-draw wins, and the paper's order (Table 2)."""
    wide = df.pivot(index="draw", columns="scheme", values="rmse_q_deg")[list(schemes)]
    # a diverged run ranks last
    filled = wide.fillna(np.inf)
    winners = filled.idxmin(axis=1)
    wins = {s: float((winners == s).mean()) for s in schemes}
    # medians over all draws with diverged runs counted as worst (inf), so that a scheme is
    # not flattered by diverging exactly on the hard draws
    med = {s: float(np.median(filled[s].to_numpy())) for s in schemes}
    ours = sorted(schemes, key=lambda s: med[s])
    paper = [s for s in _paper_ranking() if s in schemes]
    beats = {}
    if "proposed" in schemes:
        for s in schemes:
            if s != "proposed":
                beats[s] = float((filled["proposed"] < filled[s]).mean())
    return {"median_rmse_q_deg": med, "order": ours, "paper_order": paper, "win_fraction": wins,
            "proposed_beats": beats, "holds_order": ours == paper,
            "proposed_best": bool(ours and ours[0] == "proposed")}  # fmt: skip


def boxplot(df: pd.DataFrame, schemes: tuple[str, ...], path: Path) -> Path:
    """Box plots of each metric per scheme (SchemeSpec colours), saved as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(12, 8), dpi=100)
    labels = [get_scheme(s).label for s in schemes]
    for ax, (col, label, unit) in zip(axes.ravel(), METRICS, strict=True):
        data = []
        for s in schemes:
            v = df.loc[df["scheme"] == s, col].to_numpy(dtype=float)
            data.append(v[np.isfinite(v)])
        nonempty = [d if d.size else np.array([np.nan]) for d in data]
        bp = ax.boxplot(nonempty, patch_artist=True, whis=(5, 95), showfliers=True,
                        flierprops={"markersize": 2, "alpha": 0.4})  # fmt: skip
        ax.set_xticks(range(1, len(labels) + 1), labels, rotation=15)
        for patch, s in zip(bp["boxes"], schemes, strict=True):
            patch.set_facecolor(get_scheme(s).color)
            patch.set_alpha(0.6)
        pos = np.concatenate([d[d > 0] for d in data]) if data else np.array([])
        if pos.size and pos.max() / max(pos.min(), 1e-300) > 100:
            ax.set_yscale("log")
        ax.set_title(f"{label} ({unit})")
        ax.grid(True, alpha=0.3)
    n = df["draw"].nunique()
    fig.suptitle(f"Monte Carlo robustness: {n} draws per scheme (whiskers 5-95 %, diverged runs excluded)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def summary_markdown(df: pd.DataFrame, dist: pd.DataFrame, rank: dict, cfg: MonteCarloConfig, meta: dict) -> str:
    schemes = cfg.schemes
    lab = {s: get_scheme(s).label for s in schemes}
    lines = [
        "# Monte Carlo robustness study",
        "",
        f"{meta['draws']} draws x {len(schemes)} schemes, seed {meta['seed']}, T = {cfg.T} s, dt = {cfg.dt} s "
        f"(output decimated by {cfg.decimation}), scheduler `{meta['scheduler']}`, {meta['workers']} worker(s), "
        f"wall time {meta['wall_s']:.1f} s.",
        "",
        "Each draw randomizes: disturbance amplitude "
        f"{list(cfg.amplitude)} rad/s^2, frequency {list(cfg.frequency)} rad/s, phase, bias {list(cfg.bias)} rad/s^2, "
        f"a step {list(cfg.step)} rad/s^2 with probability {cfg.step_probability}; plant m, L, k_p within "
        f"+-{cfg.mismatch_m:.0%}/{cfg.mismatch_L:.0%}/{cfg.mismatch_kp:.0%} of the controller's nominal model; "
        f"white noise on q with sigma in {list(cfg.noise_sigma)} rad; q(0) in {list(cfg.q0)} rad.",
        "",
        "## Medians (5-95 % range) over non-diverged runs",
        "",
        "| scheme | diverged | RMSE angle (deg) | reaching time (s) | chattering (N m/s) | peak pressure (kPa) |",
        "|---|---|---|---|---|---|",
    ]
    for s in schemes:
        sub = dist[dist["scheme"] == s].set_index("metric")
        cells = []
        for col, _, _ in METRICS:
            r = sub.loc[col]
            cells.append(f"{r['median']:.3g} ({r['p05']:.3g}-{r['p95']:.3g})" if r["finite"] else "n/a")
        div = sub["diverged_fraction"].iloc[0]
        lines.append(f"| {lab[s]} | {div:.1%} | " + " | ".join(cells) + " |")
    reach_nan = df[~df["diverged"]].groupby("scheme")["reaching_time_s"].apply(lambda x: float(x.isna().mean()))
    lines += [
        "",
        "Reaching time is NaN (not counted above) when |s| never stays within the tolerance: "
        + ", ".join(f"{lab[s]} {reach_nan.get(s, math.nan):.0%}" for s in schemes) + " of non-diverged runs.",
        "",
        "## Does the paper's robustness ranking hold?",
        "",
        "Paper (Table 2, angle RMSE, one disturbance): " + " < ".join(lab[s] for s in rank["paper_order"]) + ".",
        "",
        "Monte Carlo (median angle RMSE over all draws, diverged = worst): " + " < ".join(
            f"{lab[s]} ({rank['median_rmse_q_deg'][s]:.3g} deg)" for s in rank["order"]) + ".",
        "",
        "Per-draw lowest RMSE (diverged = worst): " + ", ".join(
            f"{lab[s]} {rank['win_fraction'][s]:.0%}" for s in schemes) + ".",
        "",
    ]
    if rank["proposed_beats"]:
        lines += ["Proposed has a lower RMSE than: " + ", ".join(
            f"{lab[s]} in {v:.0%} of draws" for s, v in rank["proposed_beats"].items()) + ".", ""]
    verdict = ("**Holds**: the median ranking equals the paper's." if rank["holds_order"] else
               "**Does not hold as a full order**: the median ranking differs from the paper's.")
    best = ("The proposed scheme has the lowest median RMSE." if rank["proposed_best"] else
            f"The proposed scheme does not have the lowest median RMSE ({lab[rank['order'][0]]} does).")
    lines += [verdict + " " + best, ""]
    return "\n".join(lines)


# --------------------------------------------------------------------------------------
# command
# --------------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--draws", type=int, default=100, help="number of draws (default 100)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sweep's SeedSequence (default 0)")
    parser.add_argument("--scheduler", default="local",
                        help="local (process pool, default), dask (a LocalCluster), or tcp://HOST:PORT")  # fmt: skip
    parser.add_argument("--workers", type=int, default=None, help="worker processes (default: all cores)")
    parser.add_argument("--config", default=None, help="config TOML (default data/configs/montecarlo.toml)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value, e.g. --set simulation.T=10 (repeatable)")  # fmt: skip
    parser.add_argument("--out", default="results/montecarlo", help="output folder (default results/montecarlo)")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def run(args: argparse.Namespace) -> int:
    t_start = time.perf_counter()
    out = check_writable(args.out)
    cfg = load_config(args.config, args.overrides)
    workers = args.workers or os.cpu_count() or 1
    t0 = time.perf_counter()
    df = run_sweep(cfg, args.draws, args.seed, scheduler=args.scheduler, workers=workers,
                   progress=not args.no_progress)  # fmt: skip
    t_sim = time.perf_counter() - t0
    meta = {"draws": args.draws, "seed": args.seed, "scheduler": args.scheduler, "workers": workers,
            "config": cfg.as_dict(), "wall_s": t_sim}  # fmt: skip
    t1 = time.perf_counter()
    dist = distributions(df, cfg.schemes)
    rank = ranking(df, cfg.schemes)
    with atomic_dir(out) as tmp:
        write_parquet(df, tmp / "metrics.parquet", meta)
        dist.to_csv(tmp / "distributions.csv", index=False)
        boxplot(df, cfg.schemes, tmp / "boxplots.png")
        (tmp / "summary.md").write_text(summary_markdown(df, dist, rank, cfg, meta))
        t_write = time.perf_counter() - t1
        timings = {"total_s": time.perf_counter() - t_start, "sweep_s": t_sim, "outputs_s": t_write,
                   "draws": args.draws, "runs": int(len(df)), "workers": workers, "scheduler": args.scheduler,
                   "T": cfg.T, "dt": cfg.dt, "steps": int(round(cfg.T / cfg.dt)) * len(df),
                   "diverged_fraction": {s: float(df.loc[df.scheme == s, "diverged"].mean()) for s in cfg.schemes},
                   "ranking": rank}  # fmt: skip
        (tmp / "timings.json").write_text(json.dumps(timings, indent=2))
    n_div = int(df["diverged"].sum())
    print(f"montecarlo: {args.draws} draws x {len(cfg.schemes)} schemes in {t_sim:.1f} s "
          f"({args.scheduler}, {workers} worker(s)); {n_div} diverged run(s)")  # fmt: skip
    for name in ("metrics.parquet", "distributions.csv", "boxplots.png", "summary.md", "timings.json"):
        print(f"wrote {out / name}")
    return 0

