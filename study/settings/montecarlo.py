"""The schema of the Monte Carlo study's settings (``data/configs/montecarlo.toml``).

``[simulation]`` is :class:`softsmc.SimConfig` without the initial states (q(0) is drawn,
the others are those of A4) and with output decimation 100; ``[limits]`` is
:class:`~softsmc.Limits` without saturation (A4). ``[gains]``, ``[trajectory]``,
``[schemes]``, ``[metrics]`` and the readings of ``[variants]`` are the simulation
schema's (:mod:`study.settings.simulation`); the sweep runs the gain set as it is and
one reading per erratum for every scheme, so the per-scheme tables of that schema
are not part of this one. ``[draw.*]`` (the randomized quantities) and ``[run]`` are
the study's own and are stated here once.

:func:`validate` checks a document against the schema, then the bounds the library's
dataclasses check on construction, then that every run records at least
:data:`study.common.budget.MIN_SAMPLES` samples. Every error is one line naming where the
value came from (the file, or the ``--set`` that gave it), the key, the bound and the unit.
"""

from __future__ import annotations

import math
import typing
from collections.abc import Callable, Iterable
from typing import Literal

import annotated_types as at
from pydantic import Field, ValidationInfo, create_model, field_validator

from softsmc import ERRATA, Limits, SimConfig
from study.common.budget import MIN_SAMPLES
from study.common.io import StudyError
from study.settings.engine import MAGNITUDE, Section, check, library_error, section_from, set_origin, setting
from study.settings.simulation import (
    SIM_RANGES,
    SIM_UNITS,
    ErrataBase,
    Metrics,
    Schemes,
    TrajectorySection,
    _GainSet,
    check_divergence_keys,
)


def _subset(model: type[Section], name: str, keys: Iterable[str], doc: str) -> type[Section]:
    """A section holding only ``keys`` of ``model`` (same types, defaults, docs and bounds)."""
    fields = {k: (model.model_fields[k].annotation, model.model_fields[k]) for k in keys}
    return create_model(name, __base__=Section, __doc__=doc, **fields)


# ---------------------------------------------------------------- sections from the library and the simulation schema
Simulation = section_from(SimConfig, "MonteCarloSimulation", skip=("q0", "qdot0", "qh0", "xi0"),
                          defaults={"decimation": 100}, ranges=SIM_RANGES, units=SIM_UNITS)
Simulation.__doc__ = ("A4: explicit Euler, fixed step (softsmc.SimConfig); q(0) is drawn ([draw.initial]), "
                      "q'(0), the observer and the STC integral start at 0")

Saturation = section_from(Limits, "MonteCarloLimits", skip=("p_min", "p_max"),
                          ranges={"qdot_bound": (None, 1.0e9)})
Saturation.__doc__ = "A4: divergence bounds (softsmc.Limits); no input saturation"

GainSet = _subset(_GainSet, "GainSet", ["set"],
                  "The Appendix B gain set, run as it is; the controller's model is its nominal plant (36) on every "
                  "draw")
Readings = _subset(ErrataBase, "Readings", list(ERRATA),
                   "erratum readings (E1..E11, N1), the same for every scheme (softsmc.Variants)")


# ---------------------------------------------------------------- the randomized quantities
#: a uniform range ``[low, high]`` of finite numbers, low <= high (each within +-MAGNITUDE)
Span = typing.Annotated[list[typing.Annotated[float, Field(ge=-MAGNITUDE, le=MAGNITUDE)]], at.Len(2, 2)]
#: a range of non-negative numbers
NonNegativeSpan = typing.Annotated[list[typing.Annotated[float, Field(ge=0, le=MAGNITUDE)]], at.Len(2, 2)]


class _Draws(Section):
    """A ``[draw.*]`` table: every list is a uniform range ``[low, high]`` with low <= high."""

    @field_validator("*")
    @classmethod
    def _ordered(cls, v, info: ValidationInfo):
        if isinstance(v, list) and not v[0] <= v[1]:
            extra = cls.model_fields[info.field_name].json_schema_extra or {}
            unit = f", in {extra['unit']}" if extra.get("unit") else ""
            raise ValueError(f"= {v} must be a range [low, high] with low <= high{unit} ({extra.get('doc', '')})")
        return v


class Disturbance(_Draws):
    """d(t) = A sin(w t + phase) + bias + step 1[t >= step_time] in the A1 acceleration channel (rad/s^2)."""

    amplitude: Span = setting([0.5, 2.0], unit="rad/s^2", doc="range of the amplitude A (nominal 1)")
    frequency: Span = setting([0.2, 3.0], unit="rad/s",
                              doc="range of the frequency w (nominal 1); A w <= 6 stays below the HOSM gain k31 = 20")
    phase: Span = setting([0.0, 2 * math.pi], unit="rad", doc="range of the phase")
    bias: Span = setting([-0.5, 0.5], unit="rad/s^2", doc="range of the constant bias")
    step_probability: float = setting(0.5, ge=0, le=1, doc="probability that a draw has a step at all (Bernoulli)")
    step: Span = setting([-1.0, 1.0], unit="rad/s^2", doc="range of the step height, when there is a step")
    step_time: Span = setting([5.0, 45.0], unit="s", doc="range of the time of the step")


class Mismatch(_Draws):
    """Plant parameter = nominal (1 + U(-x, x)); the controller keeps the nominal model of the gain set."""

    m: float = setting(0.2, ge=0, lt=1, doc="relative half-width x of the mass mismatch (a fraction of m)")
    L: float = setting(0.2, ge=0, lt=1, doc="relative half-width x of the length mismatch (a fraction of L, A2)")
    kp: float = setting(0.2, ge=0, lt=1, doc="relative half-width x of the torque-per-pressure mismatch (a fraction "
                        "of k_p)")


class Noise(_Draws):
    """White Gaussian noise added to the measured angle at every step."""

    sigma: NonNegativeSpan = setting([0.0, 1.0e-3], unit="rad", doc="range of the noise standard deviation")


class Initial(_Draws):
    """The initial state of the plant."""

    q0: Span = setting([-0.1, 0.3], unit="rad", doc="range of the initial bending angle q(0) (q_d(0) = 0.1 rad)")


class Draw(Section):
    """The randomized quantities of each draw; every range is [low, high] of a uniform distribution."""

    disturbance: Disturbance = Field(default_factory=Disturbance, description=Disturbance.__doc__)
    mismatch: Mismatch = Field(default_factory=Mismatch, description=Mismatch.__doc__)
    noise: Noise = Field(default_factory=Noise, description=Noise.__doc__)
    initial: Initial = Field(default_factory=Initial, description=Initial.__doc__)


class Run(Section):
    """How the draws are sent to the workers (results do not depend on it)."""

    chunk: int = setting(0, ge=0, le=10**6, unit="draws",
                         doc="draws per task; 0 = automatic (about 4 tasks per worker, at most 64 draws each)")


class MonteCarloSettings(Section):
    """``data/configs/montecarlo.toml``: the Monte Carlo robustness study."""

    schema_version: Literal[1] = setting(1, doc="layout version of the file")
    simulation: Simulation = Field(default_factory=Simulation, description=Simulation.__doc__)
    gains: GainSet = Field(default_factory=GainSet, description=GainSet.__doc__)
    trajectory: TrajectorySection = Field(default_factory=TrajectorySection, description=TrajectorySection.__doc__)
    schemes: Schemes = Field(default_factory=Schemes, description=Schemes.__doc__)
    variants: Readings = Field(default_factory=Readings, description=Readings.__doc__)
    metrics: Metrics = Field(default_factory=Metrics, description=Metrics.__doc__)
    limits: Saturation = Field(default_factory=Saturation, description=Saturation.__doc__)
    draw: Draw = Field(default_factory=Draw, description=Draw.__doc__)
    run: Run = Field(default_factory=Run, description=Run.__doc__)


# ---------------------------------------------------------------- validation
def _library(section: str, build: Callable, where: str, sets: tuple[str, ...]):
    """``build()``; a ``ValueError`` of the library dataclass names its key (and the ``--set`` that gave it)."""
    try:
        return build()
    except ValueError as exc:
        model = MonteCarloSettings.model_fields[section].annotation
        key, msg = library_error(exc, model)
        loc = (section, key) if key else (section,)
        origin = set_origin(loc, sets, where) if sets else where
        if key is None:
            raise StudyError(f"{origin}: [{section}]{msg}") from None
        doc = model.model_fields[key].description
        raise StudyError(f"{origin}: {section}.{key} {msg}{f' ({doc})' if doc else ''}") from None


def validate(doc: dict, where: str, sets: Iterable[str] = ()) -> MonteCarloSettings:
    """``doc`` (the file with ``sets`` applied) checked against the schema, the library's bounds and
    the recorded-samples rule; ``where`` names the file."""
    sets = tuple(sets)
    settings = check(MonteCarloSettings, doc, where, sets=sets)
    sim = _library("simulation", lambda: SimConfig(**settings.simulation.model_dump()), where, sets)
    if sim.n_rows < MIN_SAMPLES:
        # a bound across keys: name the file and every --set (set_origin of no key)
        s = settings.simulation
        raise StudyError(f"{set_origin((), sets, where)}: [simulation] T = {s.T:g} s, dt = {s.dt:g} s, decimation = "
                         f"{s.decimation} record {sim.n_rows} sample(s) per run ({sim.n_steps} step(s)); at least "
                         f"{MIN_SAMPLES} are needed for RMSE and reaching time to mean anything: raise T or lower dt "
                         "or decimation")
    _library("limits", lambda: Limits(**settings.limits.model_dump()), where, sets)
    check_divergence_keys(settings.metrics.divergence, doc, where, sets)
    return settings
