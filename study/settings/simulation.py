"""The schema of the simulation study's settings (``data/configs/simulation.toml``).

Sections with a library dataclass take their names, types, defaults, docs and bounds
from it: ``[simulation]`` from :class:`softsmc.SimConfig`, ``[disturbance]`` from
:class:`~softsmc.Disturbance`, ``[plant]`` from :class:`~softsmc.PlantParams` (m, L, kp, g
default to the gain set's), ``[limits]`` from :class:`~softsmc.Limits`, ``[variants]``
from :class:`~softsmc.Variants` and ``ERRATA``, ``[gains.<scheme>]`` from the gain
classes the scheme registry names, the A7 thresholds of ``[refinement]`` from
:mod:`softsmc.metrics`, the readings of ``[metrics]`` (A6, A9, A10, A11: choices, reference,
docs) from :data:`softsmc.readings.READINGS`. The rest (reaching tolerance, refinement steps,
output, execution) are the study's own and are stated here once.
"""

from __future__ import annotations

import functools
import typing
from typing import Literal

from pydantic import Field, create_model, field_validator, model_validator

import softsmc
from softsmc import ERRATA, Disturbance, Limits, PlantParams, SimConfig, Variants, metrics
from softsmc.disturbances import CHANNELS
from softsmc.readings import BY_KEY, READINGS, divergence_bounds
from study.common.io import StudyError
from study.settings.engine import Section, attribute_docs, bounded, section_from, set_origin, setting


def _choices(*names: str):
    return Literal[tuple(names)]  # type: ignore[valid-type]


def _field_name(scheme: str) -> str:
    return scheme.replace("-", "_")


# ---------------------------------------------------------------- sections from the library
#: the ranges of SimConfig (the library states T > 0, dt > 0 and dt <= T, decimation >= 1, z0 > 0); the upper
#: ends only refuse what no study means (the size check of study.common.budget refuses what does not fit)
SIM_RANGES = {"T": (None, 1.0e7), "dt": (None, 1.0e7), "decimation": (None, 10**9), "q0": (-100.0, 100.0),
              "qdot0": (-1.0e4, 1.0e4), "qh0": (-1.0e4, 1.0e4), "z0": (None, 1.0e9), "xi0": (-1.0e9, 1.0e9)}
SIM_UNITS = {"T": "s", "dt": "s", "q0": "rad", "qdot0": "rad/s", "qh0": "rad, rad/s, rad/s^2"}
Simulation = section_from(SimConfig, "Simulation", ranges=SIM_RANGES, units=SIM_UNITS)

Disturbances = section_from(Disturbance, "Disturbances", types={"channel": _choices(*CHANNELS)},
                            ranges={"step_time": (0.0, 1.0e7)})

_GAIN_SET_PLANT = ("m", "L", "kp", "g")
Plant = section_from(PlantParams, "Plant", types={n: float | None for n in _GAIN_SET_PLANT},
                     defaults={n: None for n in _GAIN_SET_PLANT},
                     ranges={"m": (None, 1.0e3), "L": (None, 10.0), "kp": (None, 1.0), "g": (None, 100.0),
                             "stiffness": (None, 1.0e6), "damping": (None, 1.0e6)})
Plant.__doc__ = "The plant (36); m, L, kp, g omitted (None) are the gain set's [plant] values."

Saturation = section_from(
    Limits, "Saturation", skip=("p_min", "p_max"),
    extra={"saturate": (bool, setting(False, doc="apply p_min, p_max (A4: the simulation study has no saturation)")),
           "p_min": (float, setting(0.0, unit="Pa", doc="lower pressure limit, used only when saturate = true",
                                    ge=-1.0e7, le=1.0e7)),
           "p_max": (float, setting(3.0e5, unit="Pa", doc="upper pressure limit, used only when saturate = true",
                                    ge=-1.0e7, le=1.0e7))},
    ranges={"qdot_bound": (None, 1.0e9)},
)  # fmt: skip

_ERRATUM_TYPES = {eid: _choices(*e.choices) for eid, e in ERRATA.items()}


def _erratum_doc(eid: str) -> str:
    e = ERRATA[eid]
    return f"{e.title}: " + ", ".join(f"{k} = {v}" for k, v in e.choices.items())


def _erratum_fields(optional: bool) -> dict:
    return {eid: (t | None if optional else t, Field(None if optional else Variants.__dataclass_fields__[eid].default,
                                                      description=_erratum_doc(eid)))
            for eid, t in _ERRATUM_TYPES.items()}


#: one scheme's erratum readings (``[variants.<scheme>]``): only the given ones override ``[variants]``
SchemeVariants = create_model("SchemeVariants", __base__=Section, __doc__="readings of one scheme only",
                              **_erratum_fields(optional=True))

#: ``[variants]`` without per-scheme tables: one reading per erratum of :class:`softsmc.Variants` (its defaults)
ErrataBase = section_from(Variants, "Errata", types=_ERRATUM_TYPES)
for _eid in ERRATA:
    ErrataBase.model_fields[_eid].description = _erratum_doc(_eid)
ErrataBase.model_rebuild(force=True)


def _errata() -> type[Section]:
    """``[variants]``: one reading per erratum and one table per registered scheme (built from the registry)."""
    model = section_from(
        Variants, "Errata", types=_ERRATUM_TYPES,
        extra={_field_name(s): (SchemeVariants | None, Field(None, alias=s, description=f"readings of {s} only"))
               for s in softsmc.SCHEMES},
    )  # fmt: skip
    for eid in ERRATA:
        model.model_fields[eid].description = _erratum_doc(eid)
    model.model_rebuild(force=True)
    return model


def _gain_overrides(scheme: str) -> type[Section]:
    """``[gains.<scheme>]``: any field of the gain classes the registry row names (checked when built)."""
    fields: dict = {}
    for cls in softsmc.get_scheme(scheme).gain_classes:
        docs = attribute_docs(cls)
        for name in typing.get_type_hints(cls):
            fields.setdefault(name, (bounded(float | None), Field(None, description=docs.get(name,
                                                                                        f"{cls.__name__}.{name}"))))
    return create_model(f"Gains_{_field_name(scheme)}", __base__=Section,
                        __doc__=f"overrides of the {scheme} gains of the gain set", **fields)


class _GainSet(Section):
    """The Appendix B gain set (data/paper/gains.toml) and per-scheme overrides ``[gains.<scheme>]``."""

    set: _choices(*softsmc.GAIN_SETS) = setting("simulation", doc="gain set of data/paper/gains.toml (A5)")


def _gains() -> type[Section]:
    """``[gains]``: the gain set and one override table per registered scheme (built from the registry)."""
    return create_model(
        "Gains", __base__=_GainSet, __doc__=_GainSet.__doc__,
        **{_field_name(s): (_gain_overrides(s) | None, Field(None, alias=s, description=f"gains of {s} only"))
           for s in softsmc.SCHEMES},
    )  # fmt: skip


# ---------------------------------------------------------------- the study's own sections
class TrajectorySection(Section):
    """The reference trajectory."""

    name: _choices(*softsmc.TRAJECTORIES) = setting("simulation", doc="trajectory of softsmc.TRAJECTORIES")


def _reading(key: str):
    """A field of ``[metrics]`` for one reading of :data:`softsmc.readings.READINGS`: its choices, the reference
    reading as default, the registry's doc."""
    r = BY_KEY[key]
    return _choices(*r.choices), setting(r.reference, doc=r.doc())


class _Metrics(Section):
    """The definitions of Table 2 the paper leaves open (A6, A9, A10, A11 of docs/reproduction.md)."""

    reaching_tol: float = setting(0.05, gt=0, le=1.0e6, doc="tolerance of the reaching bands (A6): a fraction of "
                                  "|s(0)| (relative) or in the unit of s (absolute)")

    @model_validator(mode="before")
    @classmethod
    def _renamed(cls, data):
        if isinstance(data, dict) and "reaching_relative" in data:
            raise ValueError("has no key reaching_relative any more: use metrics.reaching = \"relative\", "
                             "\"absolute\" (was reaching_relative = false) or \"zero-crossing\" (A6)")
        return data


Metrics = create_model("Metrics", __base__=_Metrics, __doc__=_Metrics.__doc__,
                       **{r.key: _reading(r.key) for r in READINGS.values()})


def check_divergence_keys(reading: str, raw: dict, where: str,
                          sets: tuple[str, ...] = ()) -> tuple[float, float] | None:
    """The divergence bounds of A11 reading ``reading`` (None for "bound": those of ``[limits]``); a
    ``limits.q_bound`` or ``limits.qdot_bound`` the raw document ``raw`` gives (the file or a ``--set``)
    together with another reading is a one-line error naming both keys."""
    bounds = divergence_bounds(reading)
    given = [k for k in ("q_bound", "qdot_bound") if k in (raw.get("limits") or {})]
    if bounds is not None and given:
        origin = set_origin(("limits", given[0]), sets, where) if sets else where
        raise StudyError(f"{origin}: limits.{given[0]} is set, but metrics.divergence = {reading!r} (A11) replaces "
                         "the divergence bounds; remove it or use metrics.divergence = \"bound\"")
    return bounds


class Refinement(Section):
    """A7: continuity / singularity columns from step refinement."""

    dts: list[typing.Annotated[float, Field(gt=0, le=1.0)]] = setting(
        [1.0e-3, 1.0e-4, 1.0e-5], unit="s", doc="steps of the refinement runs (at least two)", min_length=2,
        max_length=20)
    T: float = setting(10.0, gt=0, le=1.0e5, unit="s", doc="horizon of the refinement runs")
    jump_quantile: float = setting(0.999, gt=0, le=1, doc="quantile of |u_k - u_(k-1)| compared across dt")
    continuity_slope: float = setting(metrics.CONTINUITY_SLOPE, ge=-10, le=10,
                                      doc="continuous if log(jump) grows with log(dt) at slope >= this")
    singularity_slope: float = setting(metrics.SINGULARITY_SLOPE, ge=-10, le=10,
                                       doc="singular if log(peak) falls with log(dt) at slope < this")
    singular_base: float = setting(metrics.SINGULAR_BASE, gt=0, le=1.0e3, unit="rad or rad/s",
                                   doc="a negative power evaluated at a |base| below this is singular")


class Schemes(Section):
    """The schemes of Table 1 that are run (their ablations run beside them)."""

    run: list[str] = setting(list(softsmc.SCHEME_NAMES), doc="scheme names of softsmc.SCHEMES")

    @field_validator("run")
    @classmethod
    def _known(cls, v: list[str]) -> list[str]:
        bad = [s for s in v if s not in softsmc.SCHEMES]
        if bad:
            raise ValueError(f"names unknown scheme(s) {bad}; valid: {list(softsmc.SCHEME_NAMES)}")
        if not v:
            raise ValueError("must name at least one scheme")
        if len(set(v)) != len(v):
            raise ValueError(f"must not repeat a scheme, got {v}")
        return v


class Output(Section):
    """Figures, recording and the optional reruns of the study."""

    # matplotlib's Agg canvas takes at most 2**16 px a side; 10000 px is a poster at 100 dpi and 400 MB of pixels
    figure_width_px: int = setting(1600, ge=16, le=10000, unit="px", doc="figure width")
    figure_height_px: int = setting(1000, ge=16, le=10000, unit="px", doc="figure height")
    figure_dpi: int = setting(100, ge=10, le=1000, unit="dpi", doc="figure resolution")
    figure_stride: int = setting(5, ge=1, le=10**9, doc="plot every n-th recorded sample")
    recording: bool = setting(True, doc="write recordings/simulation.rrd")
    errata_effects: bool = setting(True, doc="rerun each erratum's other readings (errata_effects.csv)")
    ablations: bool = setting(True, doc="run the ablations of the proposed scheme (ablations.csv/.md)")


class Noise(Section):
    """Measurement noise on q: ``default_rng(seed).standard_normal(n_steps) * sigma`` added to the
    measured angle at every step (:func:`softsmc.batch.noise_stream`); sigma = 0 is none (the reference)."""

    sigma: float = setting(0.0, ge=0, le=1.0, unit="rad", doc="standard deviation of the noise on q (0 = none)")
    seed: int = setting(0, ge=0, le=2**32 - 1, doc="seed of the noise stream (numpy.random.default_rng)")


class Execution(Section):
    """How the runs are executed (results do not depend on it)."""

    workers: int = setting(0, ge=0, le=1024, doc="simulation threads (0 = one per CPU)")


def _study_settings(gains: type[Section], errata: type[Section]) -> type[Section]:
    """``data/configs/simulation.toml``: the simulation study (section 5.2 of the paper)."""
    return create_model(
        "StudySettings", __base__=Section, __doc__="``data/configs/simulation.toml``: the simulation study "
                                                   "(section 5.2 of the paper).",
        schema_version=(Literal[1], setting(1, doc="layout version of the file")),
        simulation=(Simulation, Field(default_factory=Simulation, description=Simulation.__doc__)),
        gains=(gains, Field(default_factory=gains, description=gains.__doc__)),
        trajectory=(TrajectorySection, Field(default_factory=TrajectorySection,
                                             description=TrajectorySection.__doc__)),
        disturbance=(Disturbances, Field(default_factory=Disturbances, description="A1: the lumped disturbance")),
        plant=(Plant, Field(default_factory=Plant, description=Plant.__doc__)),
        limits=(Saturation, Field(default_factory=Saturation,
                                  description="A4: saturation and divergence bounds (the bounds apply under "
                                              "metrics.divergence = \"bound\", A11)")),
        variants=(errata, Field(default_factory=errata, description="erratum readings (E1..E11, N1) for every scheme")),
        metrics=(Metrics, Field(default_factory=Metrics, description=Metrics.__doc__)),
        noise=(Noise, Field(default_factory=Noise, description="measurement noise on q (none in the reference)")),
        refinement=(Refinement, Field(default_factory=Refinement, description=Refinement.__doc__)),
        schemes=(Schemes, Field(default_factory=Schemes, description=Schemes.__doc__)),
        output=(Output, Field(default_factory=Output, description=Output.__doc__)),
        execution=(Execution, Field(default_factory=Execution, description=Execution.__doc__)),
    )  # fmt: skip


def _registry_key() -> tuple:
    return tuple((name, spec.gain_classes) for name, spec in softsmc.SCHEMES.items())


@functools.lru_cache(maxsize=8)
def _models(key: tuple) -> dict[str, type[Section]]:
    gains, errata = _gains(), _errata()
    return {"Gains": gains, "Errata": errata, "StudySettings": _study_settings(gains, errata)}


def models() -> dict[str, type[Section]]:
    """The models with one table per registered scheme (``Gains``, ``Errata``, ``StudySettings``), built from the
    registry when first used and again whenever it changed, so that a scheme registered at run time (a
    ``--plugin``) has its ``[gains.<scheme>]`` and ``[variants.<scheme>]`` tables."""
    return _models(_registry_key())


def __getattr__(name: str):
    if name in ("Gains", "Errata", "StudySettings"):
        return models()[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


#: sections that may hold one sub-table per scheme
PER_SCHEME = ("gains", "variants")


def dump(settings) -> dict:
    """The resolved settings as a plain dict (TOML/JSON types); per-scheme tables hold only the keys given."""
    out = settings.model_dump(mode="json", by_alias=True)
    out.pop("schema_version", None)
    for section in PER_SCHEME:
        sec = out[section]
        for scheme in softsmc.SCHEMES:
            table = sec.pop(scheme, None)
            if table is not None:
                sec[scheme] = {k: v for k, v in table.items() if v is not None}
    return out
