"""Many closed-loop runs evaluated for their metrics only (Monte Carlo, ``study explain``).

A :class:`Run` is one call of :func:`softsmc.simulate` (its keyword arguments) plus a
measurement-noise stream and the reaching tolerance; :func:`evaluate` returns, per run,
the metrics of Table 2 and the full-rate statistics the Monte Carlo study reports,
without keeping the recorded signals.

:func:`evaluate_scalar` is the definition: it runs :func:`softsmc.simulate` and applies
:mod:`softsmc.metrics` to the recorded output. :func:`evaluate` must return the same
numbers (to 1e-9, tested for every scheme) and is free to compute them faster.

The noise stream of a run is ``default_rng(noise_seed).standard_normal(n_steps) *
noise_sigma`` (rad, added to the measured angle at every step); none when sigma = 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from softsmc import metrics as mt

#: the columns of :func:`evaluate`, in order: (name, unit, meaning)
METRICS: tuple[tuple[str, str, str], ...] = (
    ("rmse_angle_deg", "deg", "RMSE (37) of q against q_d over the recorded samples"),
    ("rmse_velocity_deg_s", "deg/s", "RMSE (37) of q' against q_d' over the recorded samples"),
    ("reaching_time_s", "s", "reaching time (A6) over the recorded samples; NaN if |s| ends outside the tolerance"),
    ("chattering_Nm_s", "N m/s", "total variation of u per second over every step (softsmc.metrics.run_chattering)"),
    ("peak_pressure_kPa", "kPa", "largest |p| over every step"),
    ("max_du_Nm", "N m", "largest step-to-step jump of u over every step"),
    ("diverged", "", "1 if the run diverged (then every metric above is NaN), else 0"),
    ("t_diverged", "s", "time of divergence (NaN if none)"),
    ("steps", "", "Euler steps taken"),
)
METRIC_NAMES: tuple[str, ...] = tuple(m[0] for m in METRICS)


@dataclass(frozen=True)
class Run:
    """One run to evaluate.

    Attributes
    ----------
    scheme : a name of :data:`softsmc.SCHEMES`.
    kwargs : keyword arguments of :func:`softsmc.simulate` other than ``scheme`` and ``noise``
        (gains, variants, config, trajectory, disturbance, plant, model, limits).
    noise_sigma : standard deviation of the measurement noise on q (rad); 0 = none.
    noise_seed : seed of the noise stream (``numpy.random.default_rng``).
    reaching_tol, reaching_relative : the tolerance of the reaching time (A6, :func:`softsmc.metrics.reaching_time`).
    """

    scheme: str
    kwargs: Mapping = field(default_factory=dict)
    noise_sigma: float = 0.0
    noise_seed: int = 0
    reaching_tol: float = 0.05
    reaching_relative: bool = True


def noise_stream(sigma: float, seed: int, n_steps: int) -> np.ndarray | None:
    """The measurement noise of a run (rad, one value per step), or None for sigma = 0."""
    if not sigma > 0.0:
        return None
    return np.random.default_rng(seed).standard_normal(n_steps) * sigma


def metrics_of(res, run: Run) -> dict[str, float]:
    """The :data:`METRICS` of a :class:`softsmc.simulation.Result` (NaN metrics if it diverged)."""
    st = res.stats
    dt = float(res.config["sim"]["dt"])
    out = dict.fromkeys(METRIC_NAMES, math.nan)
    out.update(diverged=float(res.diverged), t_diverged=res.t_diverged, steps=float(st["steps"]))
    if res.diverged:
        return out
    out.update(
        rmse_angle_deg=math.degrees(mt.rmse(res["qd"], res["q"])),
        rmse_velocity_deg_s=math.degrees(mt.rmse(res["qd_dot"], res["qdot"])),
        reaching_time_s=mt.reaching_time(res["t"], res["s"], run.reaching_tol, relative=run.reaching_relative),
        chattering_Nm_s=mt.run_chattering(st, dt),
        peak_pressure_kPa=st["max_abs_p"] / 1e3,
        max_du_Nm=st["max_du"],
    )
    return out


def evaluate_scalar(run: Run) -> dict[str, float]:
    """The metrics of one run by the scalar loop (:func:`softsmc.simulate`): the definition."""
    from softsmc.simulation import SimConfig, simulate

    cfg = run.kwargs.get("config") or SimConfig()
    noise = noise_stream(run.noise_sigma, run.noise_seed, cfg.n_steps)
    res = simulate(run.scheme, **{**run.kwargs, "config": cfg}, noise=noise)
    return metrics_of(res, run)


#: lanes (slots) advanced together by one call of the compiled kernel (see docs/performance.md)
DEFAULT_LANES = 64
#: fewest runs of one structure key that get the kernel specialised for it (a specialisation takes
#: about 15 s to compile the first time, then comes from the cache); fewer share the generic kernel
SPECIALISE_MIN = 8
#: steps per block: a lane's noise is drawn block by block; progress and Ctrl-C are served between blocks
DEFAULT_BLOCK = 8192

#: the keyword arguments of softsmc.simulate a Run may carry (all but scheme and noise)
_SIMULATE_KEYS = ("gains", "variants", "config", "trajectory", "disturbance", "plant", "model", "limits",
                  "strict_condition")  # fmt: skip


@dataclass(frozen=True)
class Prepared:
    """A :class:`Run` resolved exactly as :func:`softsmc.simulate` resolves it.

    Attributes
    ----------
    run : the run.  params : its :class:`softsmc.core.CoreParams`.  config : its :class:`~softsmc.SimConfig`.
    y0 : float64[2], initial q (rad), q' (rad/s).  xc0 : float64[N_STATE], initial controller state.
    """

    run: Run
    params: tuple
    config: object
    y0: np.ndarray
    xc0: np.ndarray

    @property
    def codes(self) -> tuple[int, int, int]:
        """(observer, surface, law) part codes: runs with equal codes share a batch."""
        return (self.params.observer, self.params.surface, self.params.law)


def prepare(run: Run) -> Prepared:
    """Resolve a run's arguments and build its :class:`~softsmc.core.CoreParams` as
    :func:`softsmc.simulate` does (same defaults, the same :func:`softsmc.schemes.build` call)."""
    from softsmc.disturbances import Disturbance
    from softsmc.errata import Variants
    from softsmc.gainsets import load_gain_set
    from softsmc.schemes import Limits, build, get_scheme
    from softsmc.signals import initial_state
    from softsmc.simulation import SimConfig, _resolve_gains
    from softsmc.trajectories import get_trajectory

    get_scheme(run.scheme)
    kw = dict(run.kwargs)
    unknown = sorted(set(kw) - set(_SIMULATE_KEYS))
    if unknown:
        raise TypeError(f"Run.kwargs: {unknown} are not arguments of softsmc.simulate() other than scheme "
                        "and noise (noise comes from noise_sigma and noise_seed)")
    if not run.reaching_tol > 0:
        raise ValueError(f"Run.reaching_tol = {run.reaching_tol} must be > 0")
    if not (math.isfinite(run.noise_sigma) and run.noise_sigma >= 0.0):
        raise ValueError(f"Run.noise_sigma = {run.noise_sigma} must be >= 0 rad")
    cfg = kw.get("config") or SimConfig()
    sg, gs_plant = _resolve_gains(kw.get("gains", "simulation"), run.scheme)
    plant = kw.get("plant")
    if plant is None:
        plant = gs_plant if gs_plant is not None else load_gain_set("simulation").plant
    trajectory = kw.get("trajectory", "simulation")
    traj = get_trajectory(trajectory) if isinstance(trajectory, str) else trajectory
    dist = kw.get("disturbance")
    P = build(run.scheme, sg, plant, model=kw.get("model"), variants=kw.get("variants") or Variants(),
              trajectory=traj, disturbance=Disturbance() if dist is None else dist,
              limits=kw.get("limits") or Limits(), strict_condition=kw.get("strict_condition", False))  # fmt: skip
    y0 = np.array([cfg.q0, cfg.qdot0])
    xc0 = initial_state(qh0=cfg.qh0, z0=cfg.z0, xi0=cfg.xi0)
    return Prepared(run, P, cfg, y0, xc0)


def lane_metrics(acc: np.ndarray, j: int, steps: int, dt: float, decimation: int) -> dict[str, float]:
    """The :data:`METRICS` of lane ``j`` from its accumulators (:mod:`softsmc.lanes`), by the
    definitions of :func:`metrics_of`."""
    from softsmc import lanes as ln

    out = dict.fromkeys(METRIC_NAMES, math.nan)
    diverged = bool(acc[ln.A_DIV, j])
    out.update(diverged=float(diverged), t_diverged=float(acc[ln.A_TDIV, j]), steps=float(steps))
    if diverged:
        return out
    rows = float(acc[ln.A_ROWS, j])
    last_out, last_rec = int(acc[ln.A_LOUT, j]), int(acc[ln.A_LREC, j])
    if rows == 0 or last_out == last_rec:  # empty, or |s| ends outside the tolerance (A6)
        reach = math.nan
    elif last_out < 0:  # never outside: the first sample, t = 0
        reach = 0.0
    else:  # the sample after the last one outside, at t = k dt as the loop computes it
        reach = float(last_out + decimation) * dt
    out.update(
        rmse_angle_deg=math.degrees(math.sqrt(acc[ln.A_SQ, j] / rows)) if rows else math.nan,
        rmse_velocity_deg_s=math.degrees(math.sqrt(acc[ln.A_SQD, j] / rows)) if rows else math.nan,
        reaching_time_s=reach,
        chattering_Nm_s=mt.run_chattering({"steps": steps, "tv_u": float(acc[ln.A_TV, j])}, dt),
        peak_pressure_kPa=float(acc[ln.A_MP, j]) / 1e3,
        max_du_Nm=float(acc[ln.A_MDU, j]),
    )
    return out


def _run_group(items: list[tuple[int, Prepared]], key: int, lanes: int, block: int, rows: list,
               progress: Callable[[int], None] | None) -> None:
    """Evaluate runs of one structure key (0: generic, runs of one scheme) on a pool of ``lanes``
    slots: each slot holds one run; when it finishes (or diverges) its metrics go to ``rows[i]`` and
    the slot takes the next run."""
    from softsmc import lanes as ln
    from softsmc.signals import N_STATE

    n = min(lanes, len(items))
    F = np.zeros((ln.N_ROWS, n))  # the lane matrix: one column of CoreParams fields per lane
    S = ln.new_state(n)  # the lane state, and views of its rows
    y, xc, acc = S[ln.S_Q:ln.S_QDOT + 1], S[ln.S_X:ln.S_X + N_STATE], S[ln.S_ACC:ln.S_ACC + ln.N_ACC]
    k, dt, n_steps, dec = S[ln.S_K], S[ln.S_DT], S[ln.S_N], S[ln.S_DEC]
    noisy = any(p.run.noise_sigma > 0.0 for _, p in items)
    noise = np.zeros((block if noisy else 0, n))
    slot: list[tuple[int, Prepared] | None] = [None] * n
    gens: list[np.random.Generator | None] = [None] * n
    queue = iter(items)

    def load(j: int) -> None:
        item = slot[j] = next(queue, None)
        gens[j] = None
        if noisy:
            noise[:, j] = 0.0
        if item is None:
            acc[ln.A_DONE, j] = 1.0
            n_steps[j] = 0
            return
        pr = item[1]
        cfg = pr.config
        F[:, j] = ln.lane_matrix_column(pr.params)
        dt[j], n_steps[j], dec[j], k[j] = cfg.dt, cfg.n_steps, cfg.decimation, 0
        y[:, j] = pr.y0
        xc[:, j] = pr.xc0
        ln.reset_acc(acc, j, pr.run.reaching_tol, pr.run.reaching_relative)
        if pr.run.noise_sigma > 0.0:  # the stream of noise_stream, drawn block by block
            gens[j] = np.random.default_rng(pr.run.noise_seed)

    for j in range(n):
        load(j)
    while any(s is not None for s in slot):
        for j in range(n):
            g = gens[j]
            if g is not None and acc[ln.A_DONE, j] == 0.0:
                m = int(min(block, n_steps[j] - k[j]))
                noise[:m, j] = g.standard_normal(m) * slot[j][1].run.noise_sigma
        ln.run(key, F, S, noise, block)
        finished = 0
        for j in range(n):
            item = slot[j]
            if item is not None and acc[ln.A_DONE, j] != 0.0:
                rows[item[0]] = lane_metrics(acc, j, int(k[j]), float(dt[j]), int(dec[j]))
                finished += 1
                load(j)
        if progress is not None and finished:
            progress(finished)


def evaluate(
    runs: Sequence[Run],
    *,
    progress: Callable[[int], None] | None = None,
    lanes: int = DEFAULT_LANES,
    block: int = DEFAULT_BLOCK,
    specialise: bool = True,
) -> pd.DataFrame:
    """The :data:`METRICS` of every run, one row per run in the order given.

    Runs are grouped by structure key (:func:`softsmc.lanes.structure_key`; a key shared by fewer
    than :data:`SPECIALISE_MIN` runs, and key 0, go to the generic kernel, grouped by scheme); each
    group runs on ``lanes`` slots advanced in
    lockstep by the compiled kernel :func:`softsmc.lanes.advance`, ``block`` steps per call, a
    finished slot taking the group's next run. Runs may differ in everything (dt, horizon,
    decimation, noise, gains, errata readings). ``progress``, if given, is called with the number
    of runs just finished. ``specialise=False`` runs every group on the generic kernel (for callers
    whose structure keys change from call to call, where a 15 s compilation per new key would
    cost more than it saves). The numbers equal :func:`evaluate_scalar`'s (tested to 1e-9 relative,
    NaN where it is NaN); the trajectories are the scalar loop's to the last bit.
    """
    if isinstance(lanes, bool) or not isinstance(lanes, int) or lanes < 1:
        raise ValueError(f"evaluate: lanes = {lanes!r} must be an integer >= 1")
    if isinstance(block, bool) or not isinstance(block, int) or block < 1:
        raise ValueError(f"evaluate: block = {block!r} must be an integer >= 1")
    prepared = [prepare(r) for r in runs]
    from softsmc.lanes import structure_key

    by_key: dict[int, list[tuple[int, Prepared]]] = {}
    for i, p in enumerate(prepared):
        by_key.setdefault(structure_key(p.params), []).append((i, p))
    groups: dict[tuple[int, ...], list[tuple[int, Prepared]]] = {}
    for key, members in by_key.items():  # one structure key per group; the generic kernel by part codes
        for i, p in members:
            generic = key == 0 or len(members) < SPECIALISE_MIN or not specialise
            groups.setdefault((0, *p.codes) if generic else (key,), []).append((i, p))
    rows: list[dict | None] = [None] * len(prepared)
    for gkey, items in groups.items():
        items.sort(key=lambda it: -it[1].config.n_steps)  # longest first: the short ones fill the tail
        _run_group(items, gkey[0], lanes, block, rows, progress)
    return pd.DataFrame(rows, columns=list(METRIC_NAMES))
