"""``montecarlo.toml``: read, override (``--set``), validate; the sweep's frozen configuration.

Besides types and ranges, a horizon that records fewer than :data:`MIN_SAMPLES`
samples per run is refused with the numbers: RMSE and reaching time over a handful
of samples are not results (a 1-sample horizon gives the same numbers for every scheme).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import softsmc
from softsmc import Limits, SimConfig, Variants, get_scheme, load_gain_set
from study.budget import MIN_SAMPLES  # fewer recorded samples per run are refused (the same rule as simulate)
from study.io import StudyError, read_toml
from study.settings import apply_sets
from study.settings.simulation import Metrics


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

    T: float = SimConfig.T  # the library's defaults (A4), stated once in softsmc.SimConfig
    dt: float = SimConfig.dt
    decimation: int = 100
    z0: float = SimConfig.z0
    gains: str = "simulation"
    trajectory: str = "simulation"
    schemes: tuple[str, ...] = softsmc.SCHEME_NAMES
    variants: dict[str, str] = field(default_factory=dict)
    reaching_tol: float = Metrics.model_fields["reaching_tol"].default  # the study's A6 tolerance
    reaching_relative: bool = Metrics.model_fields["reaching_relative"].default
    q_bound: float = Limits.q_bound  # softsmc.Limits' divergence bounds
    qdot_bound: float = Limits.qdot_bound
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
    """``doc`` with ``--set section.key=value`` overrides: the one parser of :func:`study.settings.apply_sets`."""
    return apply_sets(doc, overrides)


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
                v = sec[key]
                if not (isinstance(v, list) and all(isinstance(x, str) for x in v)):
                    raise StudyError(f"{source}: [schemes] run = {v!r} must be a list of scheme names")
                kwargs[name] = tuple(v)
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
    for name in ("T", "dt", "z0", "q_bound", "qdot_bound"):
        v = getattr(cfg, name)
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise StudyError(f"{source}: {name} = {v!r} must be a number")
    try:
        sim = cfg.sim_config()
        Limits(q_bound=cfg.q_bound, qdot_bound=cfg.qdot_bound)
    except (TypeError, ValueError) as exc:
        raise StudyError(f"{source}: {exc}") from None
    if sim.n_rows < MIN_SAMPLES:
        raise StudyError(f"{source}: [simulation] T = {cfg.T:g} s, dt = {cfg.dt:g} s, decimation = {cfg.decimation} "
                         f"record {sim.n_rows} sample(s) per run ({sim.n_steps} step(s)); at least {MIN_SAMPLES} "
                         "are needed for RMSE and reaching time to mean anything: raise T or lower dt or decimation")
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

