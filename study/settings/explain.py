"""The schema of the explain search space (``data/configs/explain.toml``, ``python -m study explain``).

The file's format is described in :mod:`study.explain.space`; its schema is stated here, once:
the top level (:class:`SpaceFile`: ``schema_version``, ``description``, ``fixed``, ``[params.*]``,
``[not_searched]``, ``[physics]``) and one model per kind of parameter, told apart by ``kind``
(:class:`NumericParam` for ``float`` / ``log-float``, :class:`IntParam`, :class:`CategoricalParam`).
A model checks what the file alone decides: types, unknown keys, empty ranges, a log range
through 0, the exact values and the plausible part, the ``also`` lists, two parameters setting
one key. What needs the simulation config (a key it does not have, a value it refuses) is
checked by :func:`study.explain.space.load`, which resolves every bound through it.

:func:`validate` words every error as one line ``<file>: params.NAME: ...`` (the parameter, the
field, the bound); errors outside ``[params.*]`` are worded by the engine
(:func:`study.settings.engine.describe_error`).
"""

from __future__ import annotations

import math
import re
from typing import Annotated, Any, Literal

from pydantic import Discriminator, Field, ValidationError, field_validator, model_validator

from study.common.io import StudyError
from study.settings.engine import MAGNITUDE, Section, bounded, describe_error, setting

KINDS = ("float", "log-float", "int", "categorical")
#: a list element as a key: ``simulation.qh0[2]``
INDEXED = re.compile(r"^(?P<key>[\w.-]+)\[(?P<i>\d+)\]$")


def _field(default: Any = ..., *, must: str, doc: str = "", unit: str = "", **bounds) -> Any:
    """A parameter's field; ``must`` words what it must be in an error (``"low must be <must>, found ..."``)."""
    f = setting(default, unit=unit, doc=doc, **bounds)
    f.json_schema_extra["must"] = must
    return f


Text = Annotated[str, Field(pattern=r"\S")]
Number = bounded(float)
Integer = bounded(int)


class _Param(Section):
    """What every parameter states: the config key it sets, its kind, the argument for its range."""

    key: Text = _field(must="a non-empty string", doc="the simulation-config key set (--set syntax; key[i] for a "
                                                      "list element)")
    source: Text = _field(must="a non-empty string", doc="where the range comes from (paper section, physics, "
                                                         "A-id, E-id)")
    plausible: list = _field([], must="a list", doc="the part of the range argued physically or from the paper")

    @field_validator("key")
    @classmethod
    def _dotted(cls, key: str) -> str:
        if "." not in key.split("[")[0]:
            raise ValueError(f"key {key!r} must be section.key of the simulation config, e.g. simulation.z0")
        return key

    def keys(self) -> tuple[str, ...]:
        """Every config key this parameter sets."""
        return (self.key,)


class _Range(_Param):
    """A numeric parameter: ``[low, high]``, its plausible part and its exact natural values."""

    @model_validator(mode="after")
    def _range(self):
        low, high = self.low, self.high
        if not low < high:
            raise ValueError(f"empty range: low = {low!r} must be < high = {high!r}")
        if self.kind == "log-float" and low <= 0:
            raise ValueError(f"a log-float range needs low > 0, found low = {low!r}")
        p = self.plausible
        if p and not (len(p) == 2 and all(_is_number(x) for x in p) and low <= p[0] <= p[1] <= high):
            raise ValueError("plausible must be [lo, hi] with low <= lo <= hi <= high")
        for v in self.exact:
            if self.kind == "log-float" and v <= 0:
                raise ValueError(f"exact value {v!r} of a log-float must be > 0")
        if len(set(self.exact)) != len(self.exact):
            raise ValueError(f"exact values must be distinct, found {self.exact}")
        return self

    @field_validator("exact", mode="before", check_fields=False)
    @classmethod
    def _listed(cls, v):
        """``exact = 0.0`` reads as ``exact = [0.0]``."""
        return v if isinstance(v, list) else [v]


class NumericParam(_Range):
    """``kind = "float"`` or ``"log-float"`` (sampled uniformly in log): a range of reals."""

    kind: Literal["float", "log-float"] = setting(doc="float, or log-float (sampled uniformly in log)")
    low: Number = _field(must="a finite number", doc="lower end of the range (the key's unit)")
    high: Number = _field(must="a finite number", doc="upper end of the range (the key's unit)")
    exact: list[Number] = _field([], must="a list of finite numbers", doc="exact natural values, sampled as a "
                                                                         "mixture with the range")


class IntParam(_Range):
    """``kind = "int"``: a range of integers."""

    kind: Literal["int"] = setting(doc="int: a range of integers")
    low: Integer = _field(must="an integer", doc="lower end of the range")
    high: Integer = _field(must="an integer", doc="upper end of the range")
    exact: list[Integer] = _field([], must="a list of finite integers", doc="exact natural values, sampled as a "
                                                                           "mixture with the range")


class CategoricalParam(_Param):
    """``kind = "categorical"``: ``choices``, and other keys each choice sets (``also``)."""

    kind: Literal["categorical"] = setting(doc="categorical: one of the choices")
    choices: list = _field(must="a list of at least two values (an empty or single-value range searches nothing; "
                                "put a single value in fixed)", doc="the values searched", min_length=2)
    also: dict[str, list] = _field({}, must="a table KEY = [one value per choice]",
                                   doc="other keys each choice sets, one value per choice")

    @field_validator("choices")
    @classmethod
    def _scalars(cls, choices: list) -> list:
        if any(isinstance(c, dict | list) for c in choices) or len(set(map(repr, choices))) != len(choices):
            raise ValueError("choices must be distinct scalars (number, string or bool)")
        return choices

    @model_validator(mode="after")
    def _per_choice(self):
        for k, vals in self.also.items():
            if len(vals) != len(self.choices):
                raise ValueError(f"also.{k} must list one value per choice ({len(self.choices)})")
        bad = [c for c in self.plausible if c not in self.choices]
        if bad:
            raise ValueError(f"plausible value {bad[0]!r} is not among the choices")
        return self

    def keys(self) -> tuple[str, ...]:
        return (self.key, *self.also)


Param = Annotated[NumericParam | IntParam | CategoricalParam, Discriminator("kind")]
_BY_KIND = {"float": NumericParam, "log-float": NumericParam, "int": IntParam, "categorical": CategoricalParam}


class Physics(Section):
    """``[physics]``: the limits of a physically plausible run (unset: :class:`study.explain.physics.Bounds`'s)."""

    p_max_Pa: bounded(float, 0.0, MAGNITUDE, exclusive_lo=True) | None = setting(
        None, unit="Pa gauge", doc="the largest pressure the rig delivers")
    max_abs_q_rad: bounded(float, 0.0, MAGNITUDE, exclusive_lo=True) | None = setting(
        None, unit="rad", doc="the largest bend of the actuator")
    source: str | None = setting(None, doc="where the numbers come from")


class SpaceFile(Section):
    """A search space file: the parameters, the overrides applied first and what is not searched."""

    schema_version: Literal[1] = setting(1, doc="this version reads 1")
    description: str = setting("", doc="what the space is for")
    fixed: list[str] = setting([], doc="KEY=VALUE overrides applied to the base configuration before the search")
    params: dict[str, Param] = setting({}, doc="the searched settings, one [params.NAME] table each")
    not_searched: dict[str, str] = setting({}, doc="a setting the simulator cannot express -> the reason")
    physics: Physics = setting(Physics(), doc="the limits of a physically plausible run")

    @model_validator(mode="after")
    def _one_key_each(self):
        if not self.params:
            raise ValueError("no [params.NAME] tables: a space needs at least one parameter")
        owner: dict[str, str] = {}
        for name, p in self.params.items():
            for key in p.keys():
                if key in owner:
                    raise ValueError(f"params.{name}: key {key!r} is already set by params.{owner[key]}")
                owner[key] = name
        return self


def _is_number(x) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


# ---------------------------------------------------------------- errors
_SIGN = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}


def _param_error(err: dict, name: str, spec, rest: tuple, at: str) -> str:
    """One line for an error inside ``[params.NAME]`` (``rest``: the location below it, the kind tag first)."""
    kind = err["type"]
    value = err.get("input")
    if kind in ("union_tag_invalid", "union_tag_not_found"):
        got = spec.get("kind") if isinstance(spec, dict) else None
        return f"{at}: kind = {got!r}; valid: {list(KINDS)}"
    if not rest:
        return f"{at}: expected a table [params.{name}], found {type(value).__name__}"
    model, field = _BY_KIND[rest[0]], rest[1:]
    if kind == "value_error":
        return f"{at}: {(err.get('ctx') or {}).get('error', err['msg'])}"
    if not field:
        return f"{at}: {err['msg']}"
    info = model.model_fields.get(field[0])
    if kind == "extra_forbidden":
        valid = ["kind", *(k for k in model.model_fields if k != "kind")]
        return f"{at}: unknown key {field[0]!r} for kind {rest[0]}; valid: {valid}"
    must = (info.json_schema_extra or {}).get("must") if info is not None else None
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        bound = " ".join(f"{_SIGN[k]} {v:g}" for k, v in (err.get("ctx") or {}).items() if k in _SIGN)
        return f"{at}: {field[0]} = {value!r} must be {bound}"
    if must and kind == "missing":
        return f"{at}: {field[0]} must be {must}"
    if must:
        return f"{at}: {field[0]} must be {must}, found {value!r}"
    return f"{at}: {'.'.join(map(str, field))}: {err['msg']}"


def validate(doc: dict, where: str) -> SpaceFile:
    """The space document ``doc`` (read from ``where``) as a :class:`SpaceFile`; an error is one
    :class:`StudyError` line naming the file, the parameter and the field."""
    try:
        return SpaceFile.model_validate(doc)
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        loc = tuple(err["loc"])
        if len(loc) >= 2 and loc[0] == "params":
            name = str(loc[1])
            spec = doc["params"].get(name) if isinstance(doc.get("params"), dict) else None
            rest = tuple(x for x in loc[2:] if not isinstance(x, int))
            raise StudyError(_param_error(err, name, spec, rest, f"{where}: params.{name}").replace("\n", " ")) \
                from None
        raise StudyError(describe_error(err, SpaceFile, where).replace("\n", " ")) from None
