"""``montecarlo.toml``: read, override (``--set``), validate; the sweep's frozen configuration.

The schema is :class:`study.settings.montecarlo.MonteCarloSettings` (types, bounds,
units, one-line docs, defaults from the library's dataclasses or stated there once);
an unknown key anywhere is rejected with the list of valid keys. Besides types and
ranges, a horizon that records fewer than :data:`MIN_SAMPLES` samples per run is
refused with the numbers: RMSE and reaching time over a handful of samples are not
results (a 1-sample horizon gives the same numbers for every scheme).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path

from softsmc import SimConfig
from softsmc.readings import divergence_bounds
from study.common.budget import MIN_SAMPLES  # fewer recorded samples per run are refused (the same rule as simulate)
from study.common.io import read_toml
from study.settings import apply_sets
from study.settings.montecarlo import MonteCarloSettings, validate

__all__ = ["MIN_SAMPLES", "MonteCarloConfig", "apply_overrides", "config_from_dict", "config_from_settings",
           "default_config_path", "load_config"]


@dataclass(frozen=True)
class MonteCarloConfig:
    """Everything a sweep needs, validated; picklable (it is sent to every worker).

    Built from the settings (:func:`config_from_settings`), which hold every default.

    Attributes
    ----------
    T, dt, decimation, z0 : simulation horizon (s), Euler step (s), output decimation, z(0).
    gains, trajectory : gain-set and trajectory names.
    schemes : schemes run on every draw.
    variants : erratum readings (``Variants`` keyword arguments), the same for every scheme.
    reaching_tol, reaching : the A6 reaching-time tolerance and reading.
    angle_rmse, velocity_rmse, divergence : the readings of A9, A10, A11 (:data:`softsmc.readings.READINGS`).
    q_bound, qdot_bound : divergence bounds (rad, rad/s): ``[limits]``'s, or those of the A11 reading.
    amplitude, frequency, phase, bias : disturbance ranges (rad/s^2, rad/s, rad, rad/s^2).
    step_probability, step, step_time : step presence probability, height (rad/s^2), time (s).
    mismatch_m, mismatch_L, mismatch_kp : relative half-widths of the plant mismatch.
    noise_sigma : range of the measurement-noise standard deviation (rad).
    q0 : range of the initial angle (rad).
    chunk : draws per task (0 = automatic).
    """

    T: float
    dt: float
    decimation: int
    z0: float
    gains: str
    trajectory: str
    schemes: tuple[str, ...]
    variants: dict[str, str]
    reaching_tol: float
    reaching: str
    angle_rmse: str
    velocity_rmse: str
    divergence: str
    q_bound: float
    qdot_bound: float
    amplitude: tuple[float, float]
    frequency: tuple[float, float]
    phase: tuple[float, float]
    bias: tuple[float, float]
    step_probability: float
    step: tuple[float, float]
    step_time: tuple[float, float]
    mismatch_m: float
    mismatch_L: float
    mismatch_kp: float
    noise_sigma: tuple[float, float]
    q0: tuple[float, float]
    chunk: int

    def sim_config(self, q0: float = 0.0) -> SimConfig:
        return SimConfig(T=self.T, dt=self.dt, decimation=self.decimation, q0=q0, z0=self.z0)

    def as_dict(self) -> dict:
        d = asdict(self)
        d["schemes"] = list(self.schemes)
        return d


def config_from_settings(s: MonteCarloSettings) -> MonteCarloConfig:
    """The sweep's configuration from validated settings (ranges as ``(low, high)`` tuples)."""
    dist, mis, m = s.draw.disturbance, s.draw.mismatch, s.metrics
    q_bound, qdot_bound = divergence_bounds(m.divergence) or (s.limits.q_bound, s.limits.qdot_bound)
    return MonteCarloConfig(
        T=s.simulation.T, dt=s.simulation.dt, decimation=s.simulation.decimation, z0=s.simulation.z0,
        gains=s.gains.set, trajectory=s.trajectory.name, schemes=tuple(s.schemes.run),
        variants=s.variants.model_dump(), reaching_tol=m.reaching_tol, reaching=m.reaching, angle_rmse=m.angle_rmse,
        velocity_rmse=m.velocity_rmse, divergence=m.divergence, q_bound=q_bound, qdot_bound=qdot_bound,
        amplitude=tuple(dist.amplitude), frequency=tuple(dist.frequency), phase=tuple(dist.phase),
        bias=tuple(dist.bias), step_probability=dist.step_probability, step=tuple(dist.step),
        step_time=tuple(dist.step_time), mismatch_m=mis.m, mismatch_L=mis.L, mismatch_kp=mis.kp,
        noise_sigma=tuple(s.draw.noise.sigma), q0=tuple(s.draw.initial.q0), chunk=s.run.chunk,
    )  # fmt: skip


def default_config_path() -> Path:
    from softsmc.params import data_dir

    return data_dir() / "configs" / "montecarlo.toml"


def apply_overrides(doc: dict, overrides: Iterable[str]) -> dict:
    """``doc`` with ``--set section.key=value`` overrides: the one parser of :func:`study.settings.apply_sets`."""
    return apply_sets(doc, overrides)


def config_from_dict(doc: dict, source: str = "montecarlo.toml", sets: Iterable[str] = ()) -> MonteCarloConfig:
    """Validate a parsed document (``sets`` already applied; they name the key in errors)."""
    return config_from_settings(validate(doc, source, sets))


def load_config(path: str | Path | None = None, overrides: Iterable[str] | None = None) -> MonteCarloConfig:
    """Read ``montecarlo.toml`` (default: ``data/configs/montecarlo.toml``) and apply ``--set`` overrides.

    The file is checked alone first (its errors name the file), then with the overrides
    (an error names the ``--set`` that gave the key).
    """
    path = Path(path) if path is not None else default_config_path()
    doc = read_toml(path)
    cfg = config_from_dict(doc, str(path))
    overrides = tuple(overrides or ())
    if overrides:
        cfg = config_from_dict(apply_overrides(doc, overrides), str(path), overrides)
    return cfg
