"""Configuration of the simulation study: load, validate, override, resolve.

The reference configuration is ``data/configs/simulation.toml``. Its schema is
:class:`study.settings.simulation.StudySettings` (types, bounds, units, one-line docs,
defaults taken from the library's dataclasses); an unknown key anywhere is rejected
with the list of valid keys. Overrides come from ``--set section.key=VALUE``
(:func:`study.settings.apply_sets`: VALUE is read as a TOML value, bare words as
strings) and ``--variant`` presets. :class:`StudyConfig` resolves the result to the
library's objects; a value the library refuses is named by its key (and its ``--set``).
"""

from __future__ import annotations

import copy
import functools
import json
from collections.abc import Iterable
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import softsmc
from softsmc import ERRATA, Disturbance, Limits, PlantParams, SimConfig, Variants
from softsmc.params import data_dir
from softsmc.readings import READINGS, divergence_bounds
from study.common.io import StudyError, read_toml
from study.settings import Section, apply_sets, check, library_error, set_origin
from study.settings import simulation as _schema
from study.settings.simulation import PER_SCHEME, check_divergence_keys, dump

DEFAULT_CONFIG = data_dir() / "configs" / "simulation.toml"

__all__ = ["DEFAULT_CONFIG", "PER_SCHEME", "StudyConfig", "VARIANT_PRESETS", "apply_variant", "from_resolved",
           "load"]


VARIANT_PRESETS = ("reference", "literal")


def apply_variant(doc: dict, name: str) -> None:
    """Apply a ``--variant`` preset: ``reference``, ``literal`` (every erratum literal), ``E7=literal`` (an
    erratum's reading) or ``A9=measured`` (a metric reading of :data:`softsmc.readings.READINGS`, which sets
    ``metrics.<key>``)."""
    v = doc.setdefault("variants", {})
    if name in VARIANT_PRESETS:
        chosen = Variants() if name == "reference" else Variants.literal()
        for k in list(v):
            if isinstance(v[k], dict):
                del v[k]
        v.update(chosen.as_dict())
        return
    if "=" in name:
        eid, reading = (x.strip() for x in name.split("=", 1))
        if eid in ERRATA:
            if reading not in ERRATA[eid].choices:
                raise StudyError(
                    f"--variant {name}: erratum {eid} has no reading {reading!r}; valid: {sorted(ERRATA[eid].choices)}"
                )
            v[eid] = reading
            return
        if eid in READINGS:
            r = READINGS[eid]
            if reading not in r.choices:
                raise StudyError(f"--variant {name}: assumption {eid} ({r.title}, metrics.{r.key}) has no reading "
                                 f"{reading!r}; valid: {list(r.choices)}")
            doc.setdefault("metrics", {})[r.key] = reading
            return
    raise StudyError(
        f"--variant {name!r} unknown; valid: {list(VARIANT_PRESETS)} or ID=READING with ID in "
        f"{list(ERRATA) + list(READINGS)}"
    )


def variant_set(name: str) -> str:
    """The ``--set`` a ``--variant`` amounts to, to name it in errors: ``variants.E7=literal``,
    ``metrics.angle_rmse=measured`` for ``A9=measured``, ``variants=literal`` for a preset."""
    if "=" not in name:
        return f"variants={name}"
    eid, reading = (x.strip() for x in name.split("=", 1))
    return f"metrics.{READINGS[eid].key}={reading}" if eid in READINGS else f"variants.{name}"


def _resolve(doc: dict, source: str, sets: tuple[str, ...] = ()) -> StudyConfig:
    settings = check(_schema.StudySettings, doc, source, sets=sets)
    return StudyConfig.from_settings(settings, source, doc, sets)


def load(
    path: str | Path | None = None,
    sets: Iterable[str] = (),
    variants: Iterable[str] = (),
    schemes: Iterable[str] | None = None,
) -> StudyConfig:
    """Read a config file, apply overrides, validate, and resolve it.

    The file is checked alone first (its errors name the file), then with the
    ``--variant`` / ``--set`` / ``--scheme`` overrides (an error names the ``--set`` that gave the key).
    """
    path = Path(path) if path is not None else DEFAULT_CONFIG
    doc = read_toml(path)
    cfg = _resolve(doc, str(path))
    sets = tuple(sets)
    variants, schemes = tuple(variants), tuple(schemes or ())
    if sets or variants or schemes:
        cfg = cfg.with_(sets, variants, schemes)
    return cfg


def from_resolved(data: dict, source: str = "") -> StudyConfig:
    """The :class:`StudyConfig` of a resolved configuration, as a study embeds it in its runs: resolving it again
    must give it back unchanged (else the runs were written by another version, and that is said). A None
    (a bound that does not apply, a default left open) is left out, as a TOML file has no null."""
    def given(d):
        return {k: given(v) if isinstance(v, dict) else v for k, v in d.items() if v is not None}

    cfg = _resolve(given(copy.deepcopy(data)), source)
    if cfg.data != data:
        changed = sorted(k for k in set(cfg.data) | set(data) if cfg.data.get(k) != data.get(k))
        raise StudyError(f"{source or 'the runs'}: the configuration embedded in the runs does not resolve to "
                         f"itself (sections {', '.join(changed)}): written by another softsmc version?")
    return cfg


def _field(scheme: str) -> str:
    """The attribute of a per-scheme table (``[gains.<scheme>]``, ``[variants.<scheme>]``) in the typed settings."""
    return scheme.replace("-", "_")


def _lineage(scheme: str) -> tuple[str, ...]:
    """``(parent, scheme)`` for an ablation, ``(scheme,)`` otherwise: whose per-scheme overrides apply, in order.

    ``--set gains.proposed.sigma=0.05`` then changes the proposed scheme and every ablation of it that has a
    ``sigma`` (the ablation table compares like with like); a gain the ablation does not have is skipped.
    """
    parent = softsmc.get_scheme(scheme).parent
    return (scheme,) if parent is None else (parent, scheme)


@dataclass(frozen=True)
class StudyConfig:
    """A validated study configuration and its resolution into library objects.

    ``settings`` is the resolved configuration, typed (:class:`study.settings.simulation.StudySettings`, frozen:
    every default filled in, the plant's m, L, kp, g from the gain set, the divergence bounds None where the A11
    reading replaces them); the study reads it by attribute (``cfg.settings.refinement.dts``). ``data`` is the
    same as a plain dict (TOML/JSON types): what runs embed in their metadata, and what ``cfg["section"]`` reads.
    """

    settings: Section
    source: str = ""
    raw: dict = field(default_factory=dict, repr=False, compare=False)
    sets: tuple[str, ...] = field(default=(), repr=False, compare=False)
    #: the ablations the study runs beside its schemes: those of :func:`softsmc.ablation_names` whose parent is
    #: among them, none if ``[output] ablations`` is off (stated once here, at resolution)
    ablations: tuple[str, ...] = field(default=(), compare=False)

    @classmethod
    def from_settings(cls, settings, source: str = "", raw: dict | None = None,
                      sets: tuple[str, ...] = ()) -> StudyConfig:
        """Resolve checked ``settings``: the plant from the gain set, the divergence bounds, the ablations; every
        scheme's library objects built once so that a bad value fails, named, before any run."""
        sets = tuple(sets)
        if check_divergence_keys(settings.metrics.divergence, raw or {}, source, sets) is not None:
            settings = settings.model_copy(update={"limits": settings.limits.model_copy(
                update={"q_bound": None, "qdot_bound": None})})  # the A11 reading's bounds apply (limits())
        schemes = tuple(settings.schemes.run)
        extra = tuple(a for a in softsmc.ablation_names() if softsmc.get_scheme(a).parent in schemes) \
            if settings.output.ablations else ()
        cfg = cls(settings, source, copy.deepcopy(raw or {}), sets, extra)
        base = cfg._build(("plant",), lambda: cfg.gain_set().plant)
        given = settings.plant
        plant = {f.name: getattr(base, f.name) if getattr(given, f.name) is None else getattr(given, f.name)
                 for f in fields(PlantParams)}
        cfg = cls(settings.model_copy(update={"plant": given.model_copy(update=plant)}), source, cfg.raw, sets, extra)
        # build everything once so bad values fail before any run
        overridden = [s for sec in (settings.gains, settings.variants) for s in softsmc.SCHEMES
                      if getattr(sec, _field(s)) is not None]
        for scheme in dict.fromkeys(cfg.schemes + tuple(overridden)):
            cfg.arguments(scheme)
        return cfg

    @functools.cached_property
    def data(self) -> dict:
        """The resolved configuration as a plain dict (:func:`study.settings.simulation.dump`)."""
        return dump(self.settings)

    def with_(self, sets: Iterable[str] = (), variants: Iterable[str] = (),
              schemes: Iterable[str] = ()) -> StudyConfig:
        """A copy with more ``--set`` / ``--variant`` (/ ``--scheme``) overrides, applied to the raw document."""
        sets, variants, schemes = tuple(sets), tuple(variants), tuple(schemes)
        doc = copy.deepcopy(self.raw)
        for name in variants:
            apply_variant(doc, name)
        doc = apply_sets(doc, sets)
        if schemes:
            check(_schema.StudySettings, {"schemes": {"run": list(schemes)}}, f"--scheme {','.join(schemes)}")
            doc.setdefault("schemes", {})["run"] = list(schemes)
            sets = sets + (f"schemes.run={json.dumps(list(schemes))}",)
        all_sets = self.sets + tuple(variant_set(v) for v in variants) + sets
        return _resolve(doc, self.source, all_sets)

    def __getitem__(self, section: str) -> dict:
        return self.data[section]

    @property
    def schemes(self) -> tuple[str, ...]:
        return tuple(self.settings.schemes.run)

    def to_json(self) -> str:
        return json.dumps({"source": self.source, **self.data}, sort_keys=True)

    # --- resolution into library objects ------------------------------------------------
    def _build(self, loc: tuple[str, ...], fn):
        """``fn()``; a ValueError of the library names the key (and the ``--set`` that gave it)."""
        try:
            return fn()
        except ValueError as exc:
            section = _schema.StudySettings.model_fields[loc[0]].annotation
            for part in loc[1:]:
                section = section.model_fields[part.replace("-", "_")].annotation
                section = next(a for a in getattr(section, "__args__", (section,)) if a is not type(None))
            key, msg = library_error(exc, section)
            full = (*loc, key) if key else loc
            where = set_origin(full, self.sets, self.source) if self.sets else self.source
            info = section.model_fields.get(key) if key else None
            doc = f" ({info.description})" if info is not None and info.description else ""
            name = ".".join(full)
            raise StudyError(f"{where}: {name} {msg}{doc}" if key else f"{where}: [{name}]{msg}") from None

    def sim_config(self, **changes) -> SimConfig:
        s = {**self.settings.simulation.model_dump(), **changes}
        s["qh0"] = tuple(s["qh0"])
        return self._build(("simulation",), lambda: SimConfig(**s))

    def disturbance(self) -> Disturbance:
        return self._build(("disturbance",), lambda: Disturbance(**self.settings.disturbance.model_dump()))

    def gain_set(self):
        return softsmc.load_gain_set(self.settings.gains.set)

    def plant(self) -> PlantParams:
        return self._build(("plant",), lambda: PlantParams(**self.settings.plant.model_dump()))

    def limits(self) -> Limits:
        """The saturation and the divergence bounds: ``[limits]``'s, or those of the A11 reading
        ``metrics.divergence`` (:func:`softsmc.readings.divergence_bounds`)."""
        lim = self.settings.limits
        bounds = divergence_bounds(self.settings.metrics.divergence) or (lim.q_bound, lim.qdot_bound)
        kw = {"q_bound": bounds[0], "qdot_bound": bounds[1]}
        if lim.saturate:
            kw.update(p_min=lim.p_min, p_max=lim.p_max)
        return self._build(("limits",), lambda: Limits(**kw))

    def _overrides(self, section: str, scheme: str) -> dict:
        """The keys of ``[section.<parent>]`` then ``[section.<scheme>]`` that are given (an ablation follows its
        parent's table, then its own: :func:`_lineage`)."""
        over: dict = {}
        for name in _lineage(scheme):
            table = getattr(getattr(self.settings, section), _field(name))
            if table is not None:
                over.update({k: v for k, v in table.model_dump().items() if v is not None})
        return over

    def variants(self, scheme: str) -> Variants:
        v = self.settings.variants
        base = {k: getattr(v, k) for k in ERRATA}
        base.update(self._overrides("variants", scheme))
        return self._build(("variants",), lambda: Variants(**base))

    def gains(self, scheme: str):
        """The scheme's SchemeGains with the ``[gains.<scheme>]`` overrides applied."""
        sg = self.gain_set()[scheme]
        over = self._overrides("gains", scheme)

        def build():
            parts = {}
            for part in ("observer", "surface", "controller"):
                obj = getattr(sg, part)
                names = {f.name for f in fields(obj)}
                mine = {k: over[k] for k in over if k in names}
                parts[part] = replace(obj, **mine) if mine else obj
            return type(sg)(**parts)

        return self._build(("gains", scheme), build)

    def noise(self, n_steps: int):
        """The measurement noise on q of a run of ``n_steps`` steps (rad per step), None for sigma = 0."""
        from softsmc.batch import noise_stream

        return noise_stream(self.settings.noise.sigma, self.settings.noise.seed, n_steps)

    def arguments(self, scheme: str, **sim_changes):
        """The typed arguments of :func:`softsmc.simulate` for ``scheme`` (:class:`softsmc.batch.Arguments`: all
        but the noise), ``sim_changes`` applied to its SimConfig."""
        from softsmc.batch import Arguments

        softsmc.get_scheme(scheme)
        return Arguments(gains=self.gains(scheme), variants=self.variants(scheme),
                         config=self.sim_config(**sim_changes), trajectory=self.settings.trajectory.name,
                         disturbance=self.disturbance(), plant=self.plant(), limits=self.limits())

    def simulate_kwargs(self, scheme: str, *, with_noise: bool = True, **sim_changes) -> dict:
        """Keyword arguments of :func:`softsmc.simulate` for ``scheme``: :meth:`arguments` and, with ``with_noise``,
        the ``[noise]`` stream of the run's step count (None when sigma = 0: the reference study is unchanged)."""
        a = self.arguments(scheme, **sim_changes)
        kw = {k: v for k, v in a.as_kwargs().items() if k not in ("model", "strict_condition")}
        return {**kw, "noise": self.noise(a.config.n_steps)} if with_noise else kw

    def batch_run(self, scheme: str):
        """The :class:`softsmc.batch.Run` of ``scheme`` under this configuration: its :meth:`arguments` (the
        divergence reading A11 in their limits), the ``[noise]`` stream's sigma and seed, and the readings of
        ``[metrics]`` (A6 with its tolerance, A9, A10)."""
        from softsmc.batch import Run

        m, n = self.settings.metrics, self.settings.noise
        return Run(scheme, self.arguments(scheme), noise_sigma=float(n.sigma), noise_seed=int(n.seed),
                   reaching_tol=float(m.reaching_tol), reaching=m.reaching, angle_rmse=m.angle_rmse,
                   velocity_rmse=m.velocity_rmse)
