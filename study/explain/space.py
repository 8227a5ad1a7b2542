"""The search space of ``python -m study explain``: a TOML file of parameters (``data/configs/explain.toml``).

Each ``[params.NAME]`` table names the simulation-config key it sets, in the ``--set`` syntax of
:mod:`study.simulation.config` (``simulation.z0``, ``gains.hosm-ftsm.a2``, ``variants.E9``; an element of a
list as ``simulation.qh0[2]``), its kind and its range, and a ``source`` string arguing the range
(paper section, physics, assumption id A1-A8, erratum id E1-E12)::

    [params.z0]
    key = "simulation.z0"
    kind = "log-float"          # float | log-float | int | categorical
    low = 0.05
    high = 20.0
    source = "A4: z(0) > 0 is not given; ..."

A numeric parameter may also name **exact natural values** (``exact = [0.0, 0.1]``): the values a
paper's code would hold exactly (an initial estimate of 0, a state on the reference trajectory, no
noise, a round horizon). The parameter is then a mixture, ``exact value | range``: the sampler first
picks one of the exact values or ``"range"`` (the categorical ``NAME:exact``), and only in the last
case the continuous value. A continuous draw lands on an exact value with probability zero, and some
effects exist only there (a velocity estimate of exactly 0 leaves the FTSM's negative power a
floating-point residue as its base at t = 0, E9), so without the mixture the search cannot find them.
Each exact value is checked against the simulation config like a bound; it need not lie in the range.

A categorical parameter has ``choices`` and may set other keys with each choice
(``also = { "simulation.decimation" = [1, 10, 100] }``, one value per choice). ``fixed`` (a list of
``KEY=VALUE``) is applied to the base configuration before the search; ``[not_searched]`` names
settings the simulator cannot express, with the reason, so that the report lists them. ``[physics]``
(``p_max_Pa``, ``max_abs_q_rad``, ``source``) bounds a physically plausible run
(:mod:`study.explain.physics`).

The file's schema (unknown keys, wrong types, empty ranges, the exact values, ``also``, two
parameters setting one key) is stated once, as the models of :mod:`study.settings.explain`.
:func:`load` checks a file against it before any run, then resolves every bound of every parameter
through :class:`study.simulation.config.StudyConfig`, so an unknown config key or a value the
simulation schema refuses is a one-line error naming the file and the parameter as well.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from softsmc.params import data_dir
from study.common.io import StudyError, read_toml
from study.explain.physics import Bounds
from study.settings.explain import INDEXED as _INDEXED
from study.simulation.config import StudyConfig

DEFAULT_SPACE = data_dir() / "configs" / "explain.toml"


@dataclass(frozen=True)
class Param:
    """One searched setting.

    Attributes
    ----------
    name : the parameter's name in the space file, in Optuna and in ``trials.parquet``.
    key : the simulation-config key it sets (``--set`` syntax; ``key[i]`` for a list element).
    kind : ``float``, ``log-float`` (sampled uniformly in log), ``int`` or ``categorical``.
    low, high : the range of a numeric kind (the key's unit).
    choices : the values of a categorical kind.
    also : other keys a categorical choice sets, one value per choice.
    source : where the range comes from (paper section, physics, A-id, E-id).
    plausible : the sub-range (numeric) or the choices (categorical) argued physically or from
        the paper; the report says whether the best reading lies in it. Default: the whole range.
        An exact value counts as plausible.
    exact : exact natural values of a numeric kind (see the module docstring): the parameter is the
        mixture ``exact value | range``, chosen by the categorical :attr:`exact_name`.
    """

    name: str
    key: str
    kind: str
    source: str
    low: float | int | None = None
    high: float | int | None = None
    choices: tuple = ()
    also: Mapping[str, tuple] = field(default_factory=dict)
    plausible: tuple = ()
    exact: tuple = ()

    #: the choice of the mixture's categorical that means "the continuous range"
    RANGE = "range"

    @property
    def exact_name(self) -> str:
        """The name of the mixture's categorical (``NAME:exact``): one of :attr:`exact` or ``"range"``."""
        return f"{self.name}:exact"

    @property
    def exact_choices(self) -> list:
        return [*self.exact, self.RANGE]

    def suggest(self, trial) -> dict:
        """What an Optuna trial proposes for this parameter: ``{name: value}``, and with exact values
        also ``{exact_name: choice}``. The continuous value is always drawn (a fixed search space, which
        multivariate TPE needs), and ignored when an exact value is chosen (:meth:`value_of`)."""
        out = {}
        if self.exact:
            out[self.exact_name] = trial.suggest_categorical(self.exact_name, self.exact_choices)
        out[self.name] = self._suggest_one(trial)
        return out

    def value_of(self, point: Mapping[str, object]):
        """The value this parameter takes at ``point`` (a trial's parameters): the exact value chosen, or
        the continuous one; KeyError if the point does not hold the parameter."""
        if self.exact and self.exact_name in point and point[self.exact_name] != self.RANGE:
            return point[self.exact_name]
        return point[self.name]

    def distributions(self) -> dict:
        """``name -> optuna distribution`` of what :meth:`suggest` draws."""
        import optuna

        out = {}
        if self.exact:
            out[self.exact_name] = optuna.distributions.CategoricalDistribution(self.exact_choices)
        out[self.name] = self.distribution()
        return out

    def _suggest_one(self, trial):
        if self.kind == "float":
            return trial.suggest_float(self.name, self.low, self.high)
        if self.kind == "log-float":
            return trial.suggest_float(self.name, self.low, self.high, log=True)
        if self.kind == "int":
            return trial.suggest_int(self.name, self.low, self.high)
        return trial.suggest_categorical(self.name, list(self.choices))

    def distribution(self):
        """The Optuna distribution of this parameter (for reading trials back)."""
        import optuna

        if self.kind == "categorical":
            return optuna.distributions.CategoricalDistribution(list(self.choices))
        if self.kind == "int":
            return optuna.distributions.IntDistribution(self.low, self.high)
        return optuna.distributions.FloatDistribution(self.low, self.high, log=self.kind == "log-float")

    def unit_position(self, value) -> float:
        """Where ``value`` lies in the range, 0..1 (log scale for log-float); categorical: its index / (n-1)."""
        if self.kind == "categorical":
            return self.choices.index(value) / max(1, len(self.choices) - 1)
        if self.kind == "log-float":
            return (math.log(value) - math.log(self.low)) / (math.log(self.high) - math.log(self.low))
        return (value - self.low) / (self.high - self.low)

    def is_plausible(self, value) -> bool:
        if not self.plausible or value in self.exact:
            return True
        if self.kind == "categorical":
            return value in self.plausible
        return self.plausible[0] <= value <= self.plausible[1]

    def assignments(self, value) -> dict[str, object]:
        """``key -> value`` of everything this parameter sets for ``value``."""
        out = {self.key: value}
        if self.also:
            i = self.choices.index(value)
            out.update({k: v[i] for k, v in self.also.items()})
        return out


@dataclass(frozen=True)
class Space:
    """A validated search space: its parameters, the ``fixed`` overrides and the settings not searched."""

    params: tuple[Param, ...]
    source: str = ""
    fixed: tuple[str, ...] = ()
    not_searched: Mapping[str, str] = field(default_factory=dict)
    description: str = ""
    physics: Bounds = field(default_factory=Bounds)

    @property
    def names(self) -> tuple[str, ...]:
        """The parameters' names (one per :class:`Param`)."""
        return tuple(p.name for p in self.params)

    @property
    def sampled_names(self) -> tuple[str, ...]:
        """Every name a trial draws: each parameter's, and ``NAME:exact`` of each mixture."""
        return tuple(n for p in self.params for n in ((p.exact_name, p.name) if p.exact else (p.name,)))

    def suggest(self, trial) -> dict:
        """A trial's point: every name of :attr:`sampled_names` with its drawn value."""
        point: dict = {}
        for p in self.params:
            point.update(p.suggest(trial))
        return point

    def values(self, point: Mapping[str, object]) -> dict:
        """``name -> value`` of each parameter at ``point`` (exact choices resolved); parameters the point
        does not hold are left out."""
        out = {}
        for p in self.params:
            try:
                out[p.name] = p.value_of(point)
            except KeyError:
                continue
        return out

    def subspace(self, names) -> Space:
        """The space of the parameters ``names`` only (the others stay at the base configuration)."""
        keep = set(names)
        return Space(tuple(p for p in self.params if p.name in keep), self.source, self.fixed, self.not_searched,
                     self.description, self.physics)

    def __getitem__(self, name: str) -> Param:
        return next(p for p in self.params if p.name == name)

    def base(self, cfg: StudyConfig) -> StudyConfig:
        """``cfg`` with the space's ``fixed`` overrides."""
        return cfg.with_(sets=self.fixed) if self.fixed else cfg

    def sets(self, values: Mapping[str, object], base: StudyConfig) -> tuple[str, ...]:
        """The ``--set`` overrides of a point of the space (a trial's parameters, exact choices resolved;
        list elements merged into their list)."""
        assigned: dict[str, object] = {}
        lists: dict[str, list] = {}
        for p in self.params:
            try:
                value = p.value_of(values)
            except KeyError:
                continue
            for key, v in p.assignments(value).items():
                m = _INDEXED.match(key)
                if m:
                    k = m["key"]
                    if k not in lists:
                        lists[k] = list(_lookup(base.data, k))
                    lists[k][int(m["i"])] = v
                else:
                    assigned[key] = v
        assigned.update(lists)
        return tuple(f"{k}={toml_value(v)}" for k, v in assigned.items())

    def reference(self, base: StudyConfig) -> dict[str, object]:
        """The point of the space that ``base`` itself is: each parameter's value in ``base``, for the
        parameters whose base value lies in their range or is one of its exact values (a categorical's
        other keys matching too); the others are left out (e.g. lambda13 = None, "equal to lambda11",
        E8). A mixture's choice is the exact value when the base value is one, else ``"range"``."""
        out: dict[str, object] = {}
        for p in self.params:
            try:
                values = {k: _base_value(base, k) for k in p.assignments(
                    p.choices[0] if p.kind == "categorical" else p.low)}
            except KeyError:
                continue
            v = values[p.key]
            if p.kind == "categorical":
                if v in p.choices and all(values[k] == p.assignments(v)[k] for k in values):
                    out[p.name] = v
            elif _is_number(v) and p.exact and v in p.exact:
                out[p.exact_name] = p.exact[p.exact.index(v)]
                if p.low <= v <= p.high:
                    out[p.name] = int(v) if p.kind == "int" else float(v)
            elif _is_number(v) and p.low <= v <= p.high and (p.kind != "int" or float(v).is_integer()):
                out[p.name] = int(v) if p.kind == "int" else float(v)
                if p.exact:
                    out[p.exact_name] = Param.RANGE
        return out

    def config(self, values: Mapping[str, object], base: StudyConfig) -> StudyConfig:
        """The configuration of a point of the space (``base`` already holds the fixed overrides)."""
        return base.with_(sets=self.sets(values, base))


def toml_value(v) -> str:
    """A value as TOML text (what a ``--set`` reads back to the same value)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {type(v).__name__}")


def _lookup(data: dict, key: str):
    node = data
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            raise KeyError(key)
        node = node[part]
    return node


def _base_value(base: StudyConfig, key: str):
    """The value of ``key`` in ``base``; a gain the config does not override comes from the gain set."""
    try:
        return _lookup_indexed(base.data, key)
    except KeyError:
        parts = key.split(".")
        if len(parts) != 3 or parts[0] != "gains":
            raise
        sg = base.gains(parts[1])
        for part in (sg.observer, sg.surface, sg.controller):
            if hasattr(part, parts[2]):
                return getattr(part, parts[2])
        raise


def _lookup_indexed(data: dict, key: str):
    m = _INDEXED.match(key)
    if not m:
        return _lookup(data, key)
    lst = _lookup(data, m["key"])
    if not isinstance(lst, list) or int(m["i"]) >= len(lst):
        raise KeyError(key)
    return lst[int(m["i"])]


def _is_number(x) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def load(path: str | Path | None = None, base: StudyConfig | None = None) -> Space:
    """Read and check a space file against ``base`` (default: the reference configuration).

    Every problem is a :class:`StudyError` ``<file>: ...`` naming the parameter and the field.
    """
    from study.simulation import config as config_mod

    path = Path(path) if path is not None else DEFAULT_SPACE
    doc = read_toml(path, what="search space")
    where = str(path)
    base = base if base is not None else config_mod.load()
    return parse(doc, where, base)


def parse(doc: dict, where: str, base: StudyConfig) -> Space:
    """A :class:`Space` from a parsed space document (see :func:`load`): the file's schema is
    :mod:`study.settings.explain`; here the checks that need ``base``."""
    from study.settings.explain import validate

    model = validate(doc, where)
    try:
        base = base.with_(sets=model.fixed) if model.fixed else base
    except StudyError as exc:
        raise StudyError(f"{where}: fixed: {exc}") from None
    params = []
    for name, spec in model.params.items():
        p = _param(name, spec)
        _check_against_config(p, base, where)
        params.append(p)
    physics = {k: v for k, v in model.physics.model_dump().items() if v is not None}
    return Space(tuple(params), where, tuple(model.fixed), dict(model.not_searched), model.description,
                 Bounds(**physics))


def _param(name: str, spec) -> Param:
    """The :class:`Param` of a validated ``[params.NAME]`` table."""
    if spec.kind == "categorical":
        return Param(name, spec.key, spec.kind, spec.source, choices=tuple(spec.choices),
                     also={k: tuple(v) for k, v in spec.also.items()}, plausible=tuple(spec.plausible))
    return Param(name, spec.key, spec.kind, spec.source, low=spec.low, high=spec.high,
                 plausible=tuple(spec.plausible), exact=tuple(spec.exact))


def _check_against_config(p: Param, base: StudyConfig, where: str) -> None:
    """Resolve the configuration at every bound (numeric) or choice: an unknown key or refused value is named."""
    points = p.choices if p.kind == "categorical" else (p.low, p.high, *p.exact)
    space = Space((Param(p.name, p.key, p.kind, p.source, p.low, p.high, p.choices, p.also),), where)
    for v in points:
        m = _INDEXED.match(p.key)
        if m:
            try:
                lst = _lookup(base.data, m["key"])
            except KeyError:
                raise StudyError(f"{where}: params.{p.name}: key {p.key!r}: {m['key']} is not a key of the "
                                 "simulation config") from None
            if not isinstance(lst, list) or int(m["i"]) >= len(lst):
                raise StudyError(f"{where}: params.{p.name}: key {p.key!r}: {m['key']} is not a list with an "
                                 f"element {m['i']}")
        try:
            space.config({p.name: v}, base)
        except StudyError as exc:
            raise StudyError(f"{where}: params.{p.name} = {v!r}: {exc}") from None


def resolved(path: str | Path | None = None, sets=()) -> dict:
    """The checked space file as plain data, every default filled in (``python -m study settings --pipeline
    explain``); ``sets`` (``params.z0.high=5``) are applied to the file first, as ``--set`` is elsewhere."""
    from study.settings import apply_sets
    from study.settings.explain import validate
    from study.simulation import config as config_mod

    path = Path(path) if path is not None else DEFAULT_SPACE
    sets = tuple(s.strip() for s in sets)
    doc = apply_sets(read_toml(path, what="search space"), sets)
    where = str(path) if not sets else f"{path} with --set {', '.join(sets)}"
    parse(doc, where, config_mod.load())
    model = validate(doc, where)
    return {"source": str(path), **model.model_dump()}
