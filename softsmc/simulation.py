"""Fixed-step closed-loop simulation of one scheme, and its labelled result.

The module is ``softsmc.simulation``; its function :func:`simulate` is re-exported as
``softsmc.simulate`` (the module was once ``softsmc/simulate.py`` and clashed with it).

>>> from softsmc import SimConfig, simulate
>>> res = simulate("proposed", config=SimConfig(T=1.0))      # doctest: +SKIP
>>> df = res.to_pandas()                                     # doctest: +SKIP
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
import pandas as pd

from softsmc import core
from softsmc.disturbances import Disturbance
from softsmc.errata import Variants
from softsmc.gainsets import load_gain_set
from softsmc.params import GainSet, PlantParams, SchemeGains
from softsmc.schemes import Limits, build, get_scheme
from softsmc.signals import initial_state, status_name
from softsmc.trajectories import Trajectory, get_trajectory


@dataclass(frozen=True)
class SimConfig:
    """Simulation settings (A4 reference defaults).

    Attributes
    ----------
    T : horizon (s).
    dt : explicit-Euler step (s); the controller is evaluated every step.
    decimation : record every ``decimation``-th step (10 at dt = 1e-4 gives 1 kHz output).
    q0, qdot0 : initial angle (rad) and velocity (rad/s) of the plant.
    qh0 : initial observer state (qh1 rad, qh2 rad/s, qh3 rad/s^2).
    z0 : initial adaptive gain state (> 0).
    xi0 : initial STC integral state (rad/s^2).
    """

    T: float = 50.0
    dt: float = 1.0e-4
    decimation: int = 10
    q0: float = 0.0
    qdot0: float = 0.0
    qh0: tuple[float, float, float] = (0.0, 0.0, 0.0)
    z0: float = 1.0
    xi0: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.T) and self.T > 0):
            raise ValueError(f"SimConfig.T = {self.T} must be > 0 s")
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"SimConfig.dt = {self.dt} must be > 0 s")
        if not self.dt <= self.T:
            raise ValueError(f"SimConfig.dt = {self.dt} must be <= T = {self.T} s")
        if isinstance(self.decimation, bool) or not isinstance(self.decimation, int) or self.decimation < 1:
            raise ValueError(f"SimConfig.decimation = {self.decimation!r} must be an integer >= 1")
        if not (math.isfinite(self.z0) and self.z0 > 0):
            raise ValueError(f"SimConfig.z0 = {self.z0} must be > 0")
        if len(self.qh0) != 3:
            raise ValueError("SimConfig.qh0 must hold three values (qh1, qh2, qh3)")
        for name in ("q0", "qdot0", "xi0"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"SimConfig.{name} must be finite")

    @property
    def n_steps(self) -> int:
        return int(round(self.T / self.dt))

    @property
    def n_rows(self) -> int:
        return -(-self.n_steps // self.decimation)


@dataclass(frozen=True)
class Result:
    """A closed-loop run: recorded signals, full-resolution statistics, and its configuration.

    ``data`` has one row per recorded sample and the columns of :data:`softsmc.core.SIGNALS`.
    ``stats`` is computed at every step (not only at recorded samples): the largest
    step-to-step input jump, total variation of u, peaks, zero-base events, divergence.
    ``du_hist`` is the histogram of |u_k - u_{k-1}| (bins: see :mod:`softsmc.core`).
    """

    scheme: str
    data: np.ndarray
    stats: dict[str, float]
    du_hist: np.ndarray
    config: dict = field(default_factory=dict)

    @property
    def diverged(self) -> bool:
        return bool(self.stats["diverged"])

    @property
    def t_diverged(self) -> float:
        return float(self.stats["t_diverged"])

    @property
    def status(self) -> str:
        """How the run ended: "completed", "non_finite" or "out_of_bounds" (:data:`softsmc.signals.STATUS_NAMES`;
        :data:`softsmc.signals.STATUS_TEXT` says what each means)."""
        return status_name(self.stats["status"])

    def __getitem__(self, signal: str) -> np.ndarray:
        try:
            i = core.SIGNALS.index(signal)
        except ValueError:
            raise KeyError(f"unknown signal {signal!r}; valid: {list(core.SIGNALS)}") from None
        if signal in get_scheme(self.scheme).absent:
            return np.full(self.data.shape[0], np.nan)
        return self.data[:, i]

    def to_pandas(self) -> pd.DataFrame:
        """One row per recorded sample, one column per signal (absent signals are NaN).

        ``df.attrs`` holds the scheme, the statistics and the resolved configuration.
        """
        df = pd.DataFrame(self.data, columns=list(core.SIGNALS))
        for name in get_scheme(self.scheme).absent:
            df[name] = np.nan
        df.insert(0, "scheme", self.scheme)
        df.attrs.update(scheme=self.scheme, stats=dict(self.stats), config=self.config)
        return df


def _resolve_gains(gains: str | GainSet | SchemeGains, scheme: str) -> tuple[SchemeGains, PlantParams | None]:
    if isinstance(gains, str):
        gs = load_gain_set(gains)
        return gs[scheme], gs.plant
    if isinstance(gains, GainSet):
        return gains[scheme], gains.plant
    if isinstance(gains, SchemeGains):
        return gains, None
    raise TypeError(f"gains must be a gain-set name, GainSet or SchemeGains, got {type(gains).__name__}")


def simulate(
    scheme: str,
    *,
    gains: str | GainSet | SchemeGains = "simulation",
    variants: Variants | None = None,
    config: SimConfig | None = None,
    trajectory: str | Trajectory = "simulation",
    disturbance: Disturbance | None = None,
    plant: PlantParams | None = None,
    model: PlantParams | None = None,
    limits: Limits | None = None,
    noise: np.ndarray | None = None,
    strict_condition: bool = False,
) -> Result:
    """Simulate one registered scheme in closed loop with the PneuNet plant (36).

    Parameters
    ----------
    scheme : a name of :data:`softsmc.SCHEMES`: the paper's "sto-lsm", "hosm-lsm", "hosm-nftsm",
        "hosm-ftsm", "proposed", or an ablation (:func:`softsmc.ablation_names`).
    gains : gain-set name ("simulation", "experiment"), a GainSet, or one scheme's SchemeGains.
    variants : errata readings; reference by default.
    config : SimConfig (A4 defaults: T = 50 s, dt = 1e-4 s, 1 kHz output).
    trajectory : a trajectory name ("simulation", "experiment", ...) or a Trajectory.
    disturbance : default sin(t) rad/s^2 in the acceleration channel (A1).
    plant : true plant; default the gain set's (36) plant.
    model : the controller's model; default the plant without twin deviations.
    limits : pressure saturation and divergence bounds.
    noise : per-step measurement noise on q (rad), length ``config.n_steps``.

    Returns
    -------
    Result
    """
    get_scheme(scheme)
    cfg = config or SimConfig()
    sg, gs_plant = _resolve_gains(gains, scheme)
    if plant is None:
        plant = gs_plant if gs_plant is not None else load_gain_set("simulation").plant
    traj = get_trajectory(trajectory) if isinstance(trajectory, str) else trajectory
    dist = Disturbance() if disturbance is None else disturbance
    v = variants or Variants()
    lim = limits or Limits()
    P = build(scheme, sg, plant, model=model, variants=v, trajectory=traj, disturbance=dist,
              limits=lim, strict_condition=strict_condition)
    n = cfg.n_steps
    if noise is None:
        noise_arr = np.zeros(0)
    else:
        noise_arr = np.ascontiguousarray(noise, dtype=np.float64)
        if noise_arr.shape != (n,):
            raise ValueError(f"noise must have shape ({n},) = config.n_steps, got {noise_arr.shape}")
    y0 = np.array([cfg.q0, cfg.qdot0])
    xc0 = initial_state(qh0=cfg.qh0, z0=cfg.z0, xi0=cfg.xi0)
    out = np.empty((cfg.n_rows, core.N_SIGNALS))
    hist = np.zeros(core.HIST_BINS, dtype=np.int64)
    raw = core.closed_loop(P, y0, xc0, cfg.dt, n, cfg.decimation, noise_arr, out, hist)
    stats = dict(zip(core.STAT_NAMES, (float(x) for x in raw), strict=True))
    rows = int(stats["rows"])
    config_record = {
        "scheme": scheme,
        "sim": asdict(cfg),
        "variants": v.as_dict(),
        "gains": sg.as_dict(),
        "plant": asdict(plant),
        "trajectory": asdict(traj),
        "disturbance": asdict(dist),
        "limits": asdict(lim),
        "core": P._asdict(),
    }
    return Result(scheme, out[:rows], stats, hist, config_record)
