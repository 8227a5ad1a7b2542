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

import heapq
import math
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from softsmc import metrics as mt

if TYPE_CHECKING:
    from softsmc.disturbances import Disturbance
    from softsmc.errata import Variants
    from softsmc.gainsets import GainSet
    from softsmc.params import PlantParams
    from softsmc.schemes import Limits, SchemeGains
    from softsmc.simulation import SimConfig
    from softsmc.trajectories import Trajectory

#: the columns of :func:`evaluate`, in order: (name, unit, meaning)
#: The first nine are NaN (but diverged, t_diverged, steps and peak_pressure_kPa) when the run diverged; the
#: physics columns after "steps" describe the run up to its end, diverged or not (issue 21).
METRICS: tuple[tuple[str, str, str], ...] = (
    ("rmse_angle_deg", "deg", "RMSE (37) of q (A9 measured: q_meas) against q_d over the recorded samples"),
    ("rmse_velocity_deg_s", "deg/s", "RMSE (37) of q' (A10 observer: qh2) against q_d' over the recorded samples"),
    ("reaching_time_s", "s", "reaching time (A6: a band, NaN if |s| ends outside it; or the first zero crossing of "
                             "s, NaN if none) over the recorded samples"),
    ("chattering_Nm_s", "N m/s", "total variation of u per second over every step (softsmc.metrics.run_chattering)"),
    ("peak_pressure_kPa", "kPa", "largest |p| over every step (also when the run diverged)"),
    ("max_du_Nm", "N m", "largest step-to-step jump of u over every step"),
    ("diverged", "", "1 if the run diverged (then every metric above but the peak pressure is NaN), else 0"),
    ("t_diverged", "s", "time of divergence (NaN if none)"),
    ("steps", "", "Euler steps taken"),
    ("min_inertia_kgm2", "kg m^2", "smallest M(q) of (36) over every state the run reached"),
    ("max_abs_q_rad", "rad", "largest |q| over every state the run reached"),
    ("negative_inertia_s", "s", "time spent with M(q) < 0: steps taken from such a state x dt"),
    ("max_control_rate_Nm_s", "N m/s", "largest |u_k - u_(k-1)| / dt over every step"),
)
METRIC_NAMES: tuple[str, ...] = tuple(m[0] for m in METRICS)
#: the column after the metrics: how the run ended, "completed", "non_finite" or "out_of_bounds"
#: (:data:`softsmc.signals.STATUS_NAMES`, explained by :data:`softsmc.signals.STATUS_TEXT`)
STATUS = "status"
COLUMNS: tuple[str, ...] = (*METRIC_NAMES, STATUS)


@dataclass(frozen=True)
class Arguments:
    """The arguments of :func:`softsmc.simulate` a :class:`Run` carries: all but ``scheme`` and ``noise`` (the
    noise stream comes from the run's ``noise_sigma`` and ``noise_seed``), typed, with simulate's defaults.

    Attributes
    ----------
    gains : gain-set name, GainSet or one scheme's SchemeGains.  variants : errata readings (None: reference).
    config : SimConfig (None: SimConfig()).  trajectory : name or Trajectory.  disturbance : None: sin(t) (A1).
    plant : the true plant (None: the gain set's).  model : the controller's model (None: the plant).
    limits : saturation and divergence bounds (None: Limits()).  strict_condition : see softsmc.simulate.
    """

    gains: str | GainSet | SchemeGains = "simulation"
    variants: Variants | None = None
    config: SimConfig | None = None
    trajectory: str | Trajectory = "simulation"
    disturbance: Disturbance | None = None
    plant: PlantParams | None = None
    model: PlantParams | None = None
    limits: Limits | None = None
    strict_condition: bool = False

    @classmethod
    def of(cls, kwargs: Mapping) -> Arguments:
        """The arguments of a mapping of simulate's keyword arguments; a key simulate does not take (or takes
        from elsewhere: noise) is a TypeError naming it."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(kwargs) - names)
        if unknown:
            raise TypeError(f"Run.kwargs: {unknown} are not arguments of softsmc.simulate() other than scheme "
                            "and noise (noise comes from noise_sigma and noise_seed)")
        return cls(**kwargs)

    def as_kwargs(self) -> dict:
        """The keyword arguments of :func:`softsmc.simulate` (every one, defaults included)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class Run:
    """One run to evaluate.

    Attributes
    ----------
    scheme : a name of :data:`softsmc.SCHEMES`.
    arguments : the :class:`Arguments` of :func:`softsmc.simulate` (gains, variants, config, trajectory,
        disturbance, plant, model, limits); a mapping of them is accepted and typed (:meth:`Arguments.of`).
    noise_sigma : standard deviation of the measurement noise on q (rad); 0 = none.
    noise_seed : seed of the noise stream (``numpy.random.default_rng``).
    reaching_tol : the tolerance of the reaching-time bands (A6, :func:`softsmc.metrics.reaching_time`).
    reaching : the reaching-time reading (A6): "relative", "absolute" or "zero-crossing".
    angle_rmse : the angle RMSE's reading (A9): "true" (q_d - q) or "measured" (q_d - q_meas).
    velocity_rmse : the velocity RMSE's reading (A10): "true" (q_d' - q') or "observer" (q_d' - qh2).

    The divergence reading (A11) is the ``limits`` of ``arguments``
    (:func:`softsmc.readings.divergence_limits`). The readings are :data:`softsmc.readings.READINGS`.
    """

    scheme: str
    arguments: Arguments = field(default_factory=Arguments)
    noise_sigma: float = 0.0
    noise_seed: int = 0
    reaching_tol: float = 0.05
    reaching: str = "relative"
    angle_rmse: str = "true"
    velocity_rmse: str = "true"

    def __post_init__(self) -> None:
        if not isinstance(self.arguments, Arguments):
            object.__setattr__(self, "arguments", Arguments.of(self.arguments))

    @property
    def kwargs(self) -> dict:
        """The arguments as :func:`softsmc.simulate`'s keyword arguments (:meth:`Arguments.as_kwargs`)."""
        return self.arguments.as_kwargs()


def noise_stream(sigma: float, seed: int, n_steps: int) -> np.ndarray | None:
    """The measurement noise of a run (rad, one value per step), or None for sigma = 0."""
    if not sigma > 0.0:
        return None
    return np.random.default_rng(seed).standard_normal(n_steps) * sigma


#: the recorded signal each RMSE reading compares with its reference (A9, A10)
ANGLE_SIGNAL = {"true": "q", "measured": "q_meas"}
VELOCITY_SIGNAL = {"true": "qdot", "observer": "qh2"}


def _physics(dt: float, max_du: float, max_abs_p: float, min_inertia: float, max_abs_q: float,
             negative_steps: float) -> dict[str, float]:
    """The columns of :data:`METRICS` that describe a run up to its end, diverged or not."""
    return {"peak_pressure_kPa": max_abs_p / 1e3, "min_inertia_kgm2": min_inertia, "max_abs_q_rad": max_abs_q,
            "negative_inertia_s": negative_steps * dt, "max_control_rate_Nm_s": max_du / dt}


def metrics_of(res, run: Run) -> dict[str, float]:
    """The :data:`METRICS` of a :class:`softsmc.simulation.Result` under the run's readings (A6, A9, A10):
    NaN tracking metrics if it diverged; the physics columns in any case."""
    st = res.stats
    dt = float(res.config["sim"]["dt"])
    out = dict.fromkeys(METRIC_NAMES, math.nan)
    out.update(diverged=float(res.diverged), t_diverged=res.t_diverged, steps=float(st["steps"]), status=res.status)
    out.update(_physics(dt, st["max_du"], st["max_abs_p"], st["min_inertia"], st["max_abs_q"],
                        st["negative_inertia_steps"]))
    if res.diverged:
        return out
    out.update(
        rmse_angle_deg=math.degrees(mt.rmse(res["qd"], res[ANGLE_SIGNAL[run.angle_rmse]])),
        rmse_velocity_deg_s=math.degrees(mt.rmse(res["qd_dot"], res[VELOCITY_SIGNAL[run.velocity_rmse]])),
        reaching_time_s=mt.reaching_time(res["t"], res["s"], run.reaching_tol, mode=run.reaching),
        chattering_Nm_s=mt.run_chattering(st, dt),
        peak_pressure_kPa=st["max_abs_p"] / 1e3,
        max_du_Nm=st["max_du"],
    )
    return out


def evaluate_scalar(run: Run) -> dict[str, float]:
    """The metrics of one run by the scalar loop (:func:`softsmc.simulate`): the definition."""
    from softsmc.simulation import SimConfig, simulate

    cfg = run.arguments.config or SimConfig()
    noise = noise_stream(run.noise_sigma, run.noise_seed, cfg.n_steps)
    res = simulate(run.scheme, **{**run.arguments.as_kwargs(), "config": cfg}, noise=noise)
    return metrics_of(res, run)


#: lanes (slots) advanced together by one call of the compiled kernel (see docs/performance.md)
DEFAULT_LANES = 64
#: fewest runs of one structure key that get a kernel specialised for it, the narrow one
#: (softsmc.lanes.NARROW lanes, computed used or not); fewer share the generic kernel. Measured (Dec 24,
#: 200 000 steps, per scheme): the narrow kernel's step costs about as much for 1 lane as for 16 (400-1300 ns),
#: the generic kernel's about 190-290 ns per running lane, so they break even at 4-5 runs. A specialisation
#: takes about 5 s to compile the first time on a machine, then comes from the on-disk cache.
SPECIALISE_MIN = 5
#: fewest runs of one structure key that get the wide specialised kernel (softsmc.lanes.WIDTH lanes);
#: fewer cycle through the narrow kernel's slots, which is faster than leaving wide lanes unused
WIDE_MIN = 48
#: a specialised group whose running lanes fall below this share of its kernel's width, with no
#: run left to load, goes on on the generic kernel (below it the generic one is faster per run: 4 of the
#: narrow kernel's 16 lanes, the break-even above). study explain's least-squares chains evaluate six damped
#: steps at a time: 8 runs and 40 % had put them on the generic kernel, which took 62 % of the kernels' time
#: in its first 48 evaluator calls; with 5 and 30 % those calls, replayed by a one-off script, took 19 % less CPU
#: (212 -> 172 s), to the same bits
TAIL_SHARE = 0.3
#: fewest running lanes a group's tail keeps on the tail kernel (softsmc.lanes.TAIL lanes); a lone run goes
#: generic, which computes no dead lanes (a choice, not measured: one run is one dependent chain on either)
TAIL_MIN = 2
#: steps per block: a lane's noise is drawn block by block; progress and Ctrl-C are served between blocks
DEFAULT_BLOCK = 8192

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
    a = run.arguments
    if not run.reaching_tol > 0:
        raise ValueError(f"Run.reaching_tol = {run.reaching_tol} must be > 0")
    from softsmc.readings import check_reading

    for key in ("reaching", "angle_rmse", "velocity_rmse"):
        check_reading(key, getattr(run, key), "Run.")
    if not (math.isfinite(run.noise_sigma) and run.noise_sigma >= 0.0):
        raise ValueError(f"Run.noise_sigma = {run.noise_sigma} must be >= 0 rad")
    cfg = a.config or SimConfig()
    sg, gs_plant = _resolve_gains(a.gains, run.scheme)
    plant = a.plant
    if plant is None:
        plant = gs_plant if gs_plant is not None else load_gain_set("simulation").plant
    traj = get_trajectory(a.trajectory) if isinstance(a.trajectory, str) else a.trajectory
    P = build(run.scheme, sg, plant, model=a.model, variants=a.variants or Variants(), trajectory=traj,
              disturbance=Disturbance() if a.disturbance is None else a.disturbance, limits=a.limits or Limits(),
              strict_condition=a.strict_condition)  # fmt: skip
    y0 = np.array([cfg.q0, cfg.qdot0])
    xc0 = initial_state(qh0=cfg.qh0, z0=cfg.z0, xi0=cfg.xi0)
    return Prepared(run, P, cfg, y0, xc0)


def lane_metrics(acc: np.ndarray, j: int, steps: int, dt: float, decimation: int,
                 prepared: Prepared) -> dict[str, float]:
    """The :data:`METRICS` of lane ``j`` from its accumulators (:mod:`softsmc.lanes`), by the
    definitions of :func:`metrics_of`, under the readings of the run ``prepared`` resolves. The smallest
    M(q) is M(q) of (36) at the largest |q| (M falls with |q|: the same number as a running minimum)."""
    from softsmc import lanes as ln
    from softsmc.plant import inertia

    run, P = prepared.run, prepared.params
    max_q = float(acc[ln.A_MAXQ, j])
    from softsmc.signals import status_name

    out = dict.fromkeys(METRIC_NAMES, math.nan)
    diverged = bool(acc[ln.A_DIV, j])
    out.update(diverged=float(diverged), t_diverged=float(acc[ln.A_TDIV, j]) if diverged else math.nan,
               steps=float(steps),
               status=status_name(acc[ln.A_DIV, j]))
    out.update(_physics(dt, float(acc[ln.A_MDU, j]), float(acc[ln.A_MP, j]), float(inertia(max_q, P.m, P.L)),
                        max_q, float(acc[ln.A_NEGM, j])))
    if diverged:
        return out
    rows = float(acc[ln.A_ROWS, j])
    last_out, last_rec = int(acc[ln.A_LOUT, j]), int(acc[ln.A_LREC, j])
    cross = int(acc[ln.A_CROSS, j])
    if run.reaching == "zero-crossing":  # the first sample at 0 or past it (A6); NaN if none
        reach = float(cross) * dt if rows and cross >= 0 else math.nan
    elif rows == 0 or last_out == last_rec:  # empty, or |s| ends outside the tolerance (A6)
        reach = math.nan
    elif last_out < 0:  # never outside: the first sample, t = 0
        reach = 0.0
    else:  # the sample after the last one outside, at t = k dt as the loop computes it
        reach = float(last_out + decimation) * dt
    sq = acc[ln.A_SQM if run.angle_rmse == "measured" else ln.A_SQ, j]
    sqd = acc[ln.A_SQO if run.velocity_rmse == "observer" else ln.A_SQD, j]
    out.update(
        rmse_angle_deg=math.degrees(math.sqrt(sq / rows)) if rows else math.nan,
        rmse_velocity_deg_s=math.degrees(math.sqrt(sqd / rows)) if rows else math.nan,
        reaching_time_s=reach,
        chattering_Nm_s=mt.run_chattering({"steps": steps, "tv_u": float(acc[ln.A_TV, j])}, dt),
        max_du_Nm=float(acc[ln.A_MDU, j]),
    )
    return out


class _NoiseSource:
    """The noise streams of :func:`noise_stream`, drawn block by block and shared by runs with one seed.

    The schemes of one Monte Carlo draw (or one ``study explain`` trial) measure through the same
    noise stream; the groups of :func:`evaluate` advance in lockstep, within a round of each
    other, so the lanes of different schemes ask for the same block of the same seed at about the
    same time, and it is drawn once instead of once per scheme (a normal draw costs about half a
    lane-step here). Each stream keeps its last :attr:`KEEP` blocks; a stream no lane asked for in
    the last :meth:`forget` period is dropped. Safe to share between threads.
    """

    #: blocks kept per stream: groups are at most a round apart, so the block a lane asks for is one of these
    KEEP = 3

    @dataclass
    class _Stream:
        gen: np.random.Generator  # default_rng(seed), drawn up to ``pos``
        pos: int = 0
        blocks: list = field(default_factory=list)  # the last KEEP blocks drawn: (start, standard normals)
        used: bool = True  # asked for since the last forget()

    def __init__(self) -> None:
        self._streams: dict[int, _NoiseSource._Stream] = {}
        self._lock = threading.Lock()

    def normals(self, seed: int, start: int, m: int) -> np.ndarray:
        """Standard normals ``start .. start + m`` of stream ``seed`` (``default_rng(seed)``); read only."""
        with self._lock:
            st = self._streams.get(seed)
            if st is not None:
                st.used = True
                for s0, blk in st.blocks:
                    if s0 == start and len(blk) >= m:
                        return blk[:m]
            if st is None or start < st.pos:  # a new stream, or a block no longer kept: start it again
                st = self._streams[seed] = self._Stream(np.random.default_rng(seed))
            if start > st.pos:
                st.gen.standard_normal(start - st.pos)  # skipped (same stream: blocks concatenate to the whole)
            blk = st.gen.standard_normal(m)
            blk.flags.writeable = False
            st.pos = start + m
            st.blocks = [*st.blocks[-(self.KEEP - 1):], (start, blk)]
            return blk

    def forget(self) -> None:
        """Drop the streams nobody asked for since the last call."""
        with self._lock:
            for seed in [s for s, st in self._streams.items() if not st.used]:
                del self._streams[seed]
            for st in self._streams.values():
                st.used = False


class _Group:
    """Runs of one structure key (0: generic, runs of one scheme) on a pool of slots advanced by one
    kernel: each slot holds one run; when it finishes (or diverges) its metrics go to ``rows[i]`` and
    the slot takes the next run. :meth:`advance` runs one block of steps.

    A specialised kernel computes all of its lanes, finished or not. When no run is left to load
    and fewer than :data:`TAIL_SHARE` of its lanes still run (runs of unequal lengths end one by
    one), the group moves them, only the running columns copied, to the tail kernel of the same key
    (:data:`softsmc.lanes.TAIL` lanes, one vector) if :data:`TAIL_MIN` to TAIL of them run, else to
    the generic kernel, which skips finished lanes: same state layout, same steps to the bit.

    Why the tail kernel: in ``study explain`` a trial's dt runs from 1e-3 to 1e-5 s, so a group's
    last runs are the longest by far, and they took most of the evaluator's time on the generic
    kernel (py-spy, 2000 joint trials: 134 of its 181 thread-seconds), which is scalar (about 130-150
    ns a lane-step) where one vector of 4 lanes costs about what one scalar step does. A/B, 400 joint
    trials, two alternated pairs (Dec 24): CPU 121.8 and 120.9 s against 138.9 and 129.1 s, wall 74.6
    and 75.6 against 84.3 and 78.5 s, the same trials. The cost: one more kernel per key, compiled the
    first time on a machine: the first 2000-trial joint run after the change compiled ten and took 310 s,
    the next, with them cached, 270 s (benchmarks/run.py --only explain, Dec 24)."""

    def __init__(self, items: list[tuple[int, Prepared]], key: int, lanes: int, block: int, rows: list) -> None:
        from softsmc import lanes as ln

        self.ln, self.key, self.block, self.rows = ln, key, block, rows
        self.rounds = 0  # blocks advanced
        self.cost = sum(p.config.n_steps for _, p in items)  # Euler steps of its runs, to order the groups
        n = min(lanes, len(items))
        width = n
        if key != 0:  # a specialised kernel is WIDTH or NARROW lanes wide: that many slots at most, the rest finished
            width = ln.WIDTH if len(items) >= WIDE_MIN else ln.NARROW
            n = min(n, width)
        self.n = n
        self.F = np.zeros((ln.N_ROWS, width))  # the lane matrix: one column of CoreParams fields per lane
        self._bind(ln.new_state(width))
        self.noisy = any(p.run.noise_sigma > 0.0 for _, p in items)
        self.noise = np.zeros((width, block if self.noisy else 0))  # lane by lane: a row is drawn in one piece
        self.slot: list[tuple[int, Prepared] | None] = [None] * n
        self.queue = iter(items)
        self.left = len(items)  # runs not loaded yet
        for j in range(n):
            self._load(j)
        self.F[:, n:] = self.F[:, :1]  # unused columns: finished lanes with a real run's parameters

    def _bind(self, S: np.ndarray) -> None:
        """``S`` as the lane state, and views of its rows."""
        from softsmc.signals import N_STATE

        ln = self.ln
        self.S = S
        self.y, self.xc = S[ln.S_Q:ln.S_QDOT + 1], S[ln.S_X:ln.S_X + N_STATE]
        self.acc = S[ln.S_ACC:ln.S_ACC + ln.N_ACC]
        self.k, self.dt, self.n_steps, self.dec = S[ln.S_K], S[ln.S_DT], S[ln.S_N], S[ln.S_DEC]

    @property
    def active(self) -> bool:
        return any(s is not None for s in self.slot)

    def _load(self, j: int) -> None:
        ln, acc = self.ln, self.acc
        item = self.slot[j] = next(self.queue, None)
        self.left -= item is not None
        if self.noisy:
            self.noise[j] = 0.0
        if item is None:
            acc[ln.A_DONE, j] = 1.0
            self.n_steps[j] = 0
            return
        pr = item[1]
        cfg = pr.config
        self.F[:, j] = ln.lane_matrix_column(pr.params)
        self.dt[j], self.n_steps[j], self.dec[j], self.k[j] = cfg.dt, cfg.n_steps, cfg.decimation, 0
        self.y[:, j] = pr.y0
        self.xc[:, j] = pr.xc0
        ln.reset_acc(acc, j, pr.run.reaching_tol, pr.run.reaching == "relative", float(pr.y0[0]))

    def advance(self, source: _NoiseSource) -> int:
        """One block of steps of every slot; returns how many runs finished."""
        ln, acc, k = self.ln, self.acc, self.k
        for j in range(self.n):
            item = self.slot[j]
            if self.noisy and item is not None and acc[ln.A_DONE, j] == 0.0 and item[1].run.noise_sigma > 0.0:
                m = int(min(self.block, self.n_steps[j] - k[j]))  # the stream of noise_stream, block by block
                self.noise[j, :m] = source.normals(item[1].run.noise_seed, int(k[j]), m) * item[1].run.noise_sigma
        ln.run(self.key, self.F, self.S, self.noise, self.block)
        self.rounds += 1
        finished = 0
        for j in range(self.n):
            item = self.slot[j]
            if item is not None and acc[ln.A_DONE, j] != 0.0:
                self.rows[item[0]] = lane_metrics(acc, j, int(k[j]), float(self.dt[j]), int(self.dec[j]), item[1])
                finished += 1
                self._load(j)
        running = [j for j in range(self.n) if self.slot[j] is not None]
        if self.key != 0 and self.left == 0 and 0 < len(running) < TAIL_SHARE * self.F.shape[1]:
            if TAIL_MIN <= len(running) <= self.ln.TAIL < self.F.shape[1]:
                self._to_tail(running)
            else:
                self._to_generic(running)
        return finished

    def _to_tail(self, running: list[int]) -> None:
        """Continue the runs in slots ``running`` (at most :data:`softsmc.lanes.TAIL`) on the tail kernel of
        the same key: their columns, then finished lanes with the first one's parameters."""
        ln, w, m = self.ln, self.ln.TAIL, len(running)
        F = np.empty((ln.N_ROWS, w))
        F[:, :m] = self.F[:, running]
        F[:, m:] = F[:, :1]
        S = ln.new_state(w)
        S[:, :m] = self.S[:, running]
        noise = np.zeros((w, self.noise.shape[1]))
        noise[:m] = self.noise[running]
        self.F, self.noise = F, noise
        self._bind(S)
        self.slot = [self.slot[j] for j in running] + [None] * (w - m)
        self.n = w

    def _to_generic(self, running: list[int]) -> None:
        """Continue the runs in slots ``running`` on the generic kernel, their columns only."""
        self.key = 0
        self.F = np.ascontiguousarray(self.F[:, running])
        self._bind(np.ascontiguousarray(self.S[:, running]))
        self.noise = np.ascontiguousarray(self.noise[running])
        self.slot = [self.slot[j] for j in running]
        self.n = len(running)


def evaluate(
    runs: Sequence[Run],
    *,
    progress: Callable[[int], None] | None = None,
    lanes: int = DEFAULT_LANES,
    block: int = DEFAULT_BLOCK,
    specialise: bool = True,
    workers: int = 1,
) -> pd.DataFrame:
    """The :data:`METRICS` of every run, one row per run in the order given, and its :data:`STATUS`.

    Runs are grouped by structure key (:func:`softsmc.lanes.structure_key`; a key shared by fewer
    than :data:`SPECIALISE_MIN` runs, and key 0, go to the generic kernel, grouped by scheme); each
    group runs on ``lanes`` slots advanced in lockstep by the compiled kernel
    (:func:`softsmc.lanes.run`), ``block`` steps per call, a finished slot taking the group's next
    run. A specialised group has at most :data:`softsmc.lanes.NARROW` slots, or
    :data:`softsmc.lanes.WIDTH` from :data:`WIDE_MIN` runs. The groups take turns a block at a
    time (the one fewest blocks along goes next), so that runs with the same noise seed (the
    schemes of one Monte Carlo draw) share its draws (:class:`_NoiseSource`); ``workers`` threads
    take those turns (the kernels release the GIL), with the same results for any number. Runs
    may differ in everything (dt, horizon, decimation, noise, gains, errata readings).
    ``progress``, if given, is called with the number of runs just finished (from one thread at a
    time). ``specialise=False`` runs every group on the generic kernel (for callers whose
    structure keys change from call to call, where a 5 s compilation per new key would cost more
    than it saves). The numbers equal :func:`evaluate_scalar`'s (tested to 1e-9 relative, NaN
    where it is NaN); the trajectories are the scalar loop's to the last bit.
    """
    if isinstance(lanes, bool) or not isinstance(lanes, int) or lanes < 1:
        raise ValueError(f"evaluate: lanes = {lanes!r} must be an integer >= 1")
    if isinstance(block, bool) or not isinstance(block, int) or block < 1:
        raise ValueError(f"evaluate: block = {block!r} must be an integer >= 1")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"evaluate: workers = {workers!r} must be an integer >= 1")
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
    pools = []
    for gkey, items in groups.items():
        items.sort(key=lambda it: -it[1].config.n_steps)  # longest first: the short ones fill the tail
        pools.append(_Group(items, gkey[0], lanes, block, rows))
    pools.sort(key=lambda g: -g.cost)  # the most work first: it then never waits for a free thread
    _advance_all([p for p in pools if p.active], workers, progress)
    return pd.DataFrame(rows, columns=list(COLUMNS))


def _advance_all(pools: list[_Group], workers: int, progress: Callable[[int], None] | None) -> None:
    """Advance the groups a block at a time until every run is done, on ``workers`` threads (this one
    among them): a free thread takes the waiting group fewest blocks along (the earliest given on a
    tie), so that the groups stay within a round of each other and share their noise draws. An error
    or Ctrl-C in any thread stops the others after their current block and is raised here."""
    source = _NoiseSource()
    lock = threading.Lock()
    waiting = [(0, i, g) for i, g in enumerate(pools)]  # a heap: (blocks advanced, order given, group)
    errors: list[BaseException] = []
    stop = threading.Event()
    turns = 0

    def work() -> None:
        nonlocal turns
        group, i = None, -1
        while True:
            with lock:
                if group is not None and group.active:
                    heapq.heappush(waiting, (group.rounds, i, group))
                if stop.is_set() or not waiting:
                    return  # the groups still running are in other threads' hands, which go on with them
                _, i, group = heapq.heappop(waiting)
                turns += 1
                if turns % (2 * len(pools)) == 0:  # about every second round
                    source.forget()
            finished = group.advance(source)
            if progress is not None and finished:
                with lock:
                    progress(finished)

    def helper() -> None:
        try:
            work()
        except BaseException as exc:  # handed to the calling thread, which raises it
            errors.append(exc)
            stop.set()

    threads = [threading.Thread(target=helper, daemon=True, name=f"softsmc-batch-{i}")
               for i in range(min(workers, len(pools)) - 1)]  # fmt: skip
    for t in threads:
        t.start()
    try:
        work()
    except BaseException:
        stop.set()
        raise
    finally:
        for t in threads:
            t.join()
    if errors:
        raise errors[0]
