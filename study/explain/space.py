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

:func:`load` checks everything before any run: unknown keys, wrong types, empty ranges, and every
bound of every parameter is resolved through :class:`study.simulation.config.StudyConfig`, so an unknown config
key or a value the schema refuses is a one-line error naming the file and the parameter.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from softsmc.params import data_dir
from study.common.io import StudyError, read_toml
from study.explain.physics import Bounds
from study.simulation.config import StudyConfig

DEFAULT_SPACE = data_dir() / "configs" / "explain.toml"
KINDS = ("float", "log-float", "int", "categorical")
_TOP = ("schema_version", "description", "fixed", "params", "not_searched", "physics")
_FIELDS = {"float": ("low", "high", "exact"), "log-float": ("low", "high", "exact"), "int": ("low", "high", "exact"),
           "categorical": ("choices", "also")}
_COMMON = ("key", "kind", "source", "plausible")
_INDEXED = re.compile(r"^(?P<key>[\w.-]+)\[(?P<i>\d+)\]$")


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
    """A :class:`Space` from a parsed space document (see :func:`load`)."""
    bad = [k for k in doc if k not in _TOP]
    if bad:
        raise StudyError(f"{where}: unknown key {bad[0]!r}; valid: {list(_TOP)}")
    if doc.get("schema_version", 1) != 1:
        raise StudyError(f"{where}: schema_version = {doc['schema_version']!r}; this version reads 1")
    fixed = doc.get("fixed", [])
    if not isinstance(fixed, list) or not all(isinstance(s, str) for s in fixed):
        raise StudyError(f"{where}: fixed must be a list of KEY=VALUE strings")
    try:
        base = base.with_(sets=fixed) if fixed else base
    except StudyError as exc:
        raise StudyError(f"{where}: fixed: {exc}") from None
    not_searched = doc.get("not_searched", {})
    if not isinstance(not_searched, dict) or not all(isinstance(v, str) for v in not_searched.values()):
        raise StudyError(f"{where}: [not_searched] must map a setting's name to the reason (a string)")
    table = doc.get("params")
    if not isinstance(table, dict) or not table:
        raise StudyError(f"{where}: no [params.NAME] tables: a space needs at least one parameter")
    params, keys = [], {}
    for name, spec in table.items():
        p = _param(name, spec, where)
        for key in p.assignments(p.choices[0] if p.kind == "categorical" else p.low):
            if key in keys:
                raise StudyError(f"{where}: params.{name}: key {key!r} is already set by params.{keys[key]}")
            keys[key] = name
        _check_against_config(p, base, where)
        params.append(p)
    return Space(tuple(params), where, tuple(fixed), dict(not_searched), str(doc.get("description", "")),
                 _physics(doc.get("physics", {}), where))


def _physics(table, where: str) -> Bounds:
    """The ``[physics]`` table: ``p_max_Pa``, ``max_abs_q_rad`` and their ``source`` (all optional)."""
    if not isinstance(table, dict):
        raise StudyError(f"{where}: [physics] must be a table")
    valid = ("p_max_Pa", "max_abs_q_rad", "source")
    bad = [k for k in table if k not in valid]
    if bad:
        raise StudyError(f"{where}: [physics]: unknown key {bad[0]!r}; valid: {list(valid)}")
    try:
        return Bounds(**table)
    except (ValueError, TypeError) as exc:
        raise StudyError(f"{where}: {exc}") from None


def _param(name: str, spec, where: str) -> Param:
    at = f"{where}: params.{name}"
    if not isinstance(spec, dict):
        raise StudyError(f"{at}: expected a table [params.{name}], found {type(spec).__name__}")
    kind = spec.get("kind")
    if kind not in KINDS:
        raise StudyError(f"{at}: kind = {kind!r}; valid: {list(KINDS)}")
    valid = _COMMON + _FIELDS[kind]
    bad = [k for k in spec if k not in valid]
    if bad:
        raise StudyError(f"{at}: unknown key {bad[0]!r} for kind {kind}; valid: {list(valid)}")
    for req in ("key", "source"):
        if not isinstance(spec.get(req), str) or not spec[req].strip():
            raise StudyError(f"{at}: {req} must be a non-empty string")
    key = spec["key"]
    if "." not in key.split("[")[0]:
        raise StudyError(f"{at}: key {key!r} must be section.key of the simulation config, e.g. simulation.z0")
    plausible = spec.get("plausible", [])
    if not isinstance(plausible, list):
        raise StudyError(f"{at}: plausible must be a list")
    if kind == "categorical":
        choices = spec.get("choices")
        if not isinstance(choices, list) or len(choices) < 2:
            raise StudyError(f"{at}: choices must be a list of at least two values (an empty or single-value "
                             "range searches nothing; put a single value in fixed)")
        if any(isinstance(c, dict | list) for c in choices) or len(set(map(repr, choices))) != len(choices):
            raise StudyError(f"{at}: choices must be distinct scalars (number, string or bool)")
        also = spec.get("also", {})
        if not isinstance(also, dict):
            raise StudyError(f"{at}: also must be a table KEY = [one value per choice]")
        for k, vals in also.items():
            if not isinstance(vals, list) or len(vals) != len(choices):
                raise StudyError(f"{at}: also.{k} must list one value per choice ({len(choices)})")
        bad_p = [c for c in plausible if c not in choices]
        if bad_p:
            raise StudyError(f"{at}: plausible value {bad_p[0]!r} is not among the choices")
        return Param(name, key, kind, spec["source"], choices=tuple(choices),
                     also={k: tuple(v) for k, v in also.items()}, plausible=tuple(plausible))
    for b in ("low", "high"):
        v = spec.get(b)
        if kind == "int" and not (isinstance(v, int) and not isinstance(v, bool)):
            raise StudyError(f"{at}: {b} must be an integer, found {v!r}")
        if not _is_number(v):
            raise StudyError(f"{at}: {b} must be a finite number, found {v!r}")
    low, high = spec["low"], spec["high"]
    if not low < high:
        raise StudyError(f"{at}: empty range: low = {low!r} must be < high = {high!r}")
    if kind == "log-float" and low <= 0:
        raise StudyError(f"{at}: a log-float range needs low > 0, found low = {low!r}")
    if kind != "int":
        low, high = float(low), float(high)
    if plausible:
        if len(plausible) != 2 or not all(_is_number(x) for x in plausible) or not low <= plausible[0] <= \
                plausible[1] <= high:
            raise StudyError(f"{at}: plausible must be [lo, hi] with low <= lo <= hi <= high")
    exact = spec.get("exact", [])
    exact = exact if isinstance(exact, list) else [exact]
    for v in exact:
        if not _is_number(v) or (kind == "int" and not isinstance(v, int)):
            raise StudyError(f"{at}: exact must be a list of finite {'integers' if kind == 'int' else 'numbers'}, "
                             f"found {v!r}")
        if kind == "log-float" and v <= 0:
            raise StudyError(f"{at}: exact value {v!r} of a log-float must be > 0")
    if len(set(exact)) != len(exact):
        raise StudyError(f"{at}: exact values must be distinct, found {exact}")
    exact = tuple(float(v) if kind != "int" else v for v in exact)
    return Param(name, key, kind, spec["source"], low=low, high=high, plausible=tuple(plausible), exact=exact)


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
