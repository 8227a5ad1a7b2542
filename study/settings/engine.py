"""The schema engine of every pipeline's settings: pydantic v2 models, one ``--set`` parser, one-line errors.

A settings file is a pydantic model of sections (frozen, unknown keys forbidden,
strict types, finite numbers). Where the library has a dataclass for a section
(:class:`softsmc.SimConfig`, :class:`~softsmc.Disturbance`, ...), :func:`section_from`
builds the section from it: the field names, types and defaults are the dataclass's,
the one-line docs (with units) come from its numpydoc ``Attributes``, and its bounds
stay in its ``__post_init__``: :func:`library_error` maps the ``ValueError`` it raises
to the key. So a default or a bound is stated once, in the library.

Every error is one line naming where the value came from (the file, or the ``--set``
that gave it), the key, the bound and the unit (:func:`describe`).
"""

from __future__ import annotations

import copy
import dataclasses
import re
import types
import typing
from collections.abc import Iterable
from typing import Any

import annotated_types as at
from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model
from pydantic.fields import FieldInfo

from study.common.io import StudyError, parse_value

#: the model configuration of every settings section
STRICT = ConfigDict(frozen=True, extra="forbid", strict=True, allow_inf_nan=False)
#: the range of a number no narrower bound is stated for (a gain, a disturbance amplitude): every setting gets a
#: range (C37), and one this wide still refuses the 1e300 that would overflow a float in the first step
MAGNITUDE = 1.0e12


def bounded(tp, lo: float = -MAGNITUDE, hi: float = MAGNITUDE, *, exclusive_lo: bool = False):
    """``tp`` (float, int, their ``| None`` or a list of them) limited to [lo, hi] (or (lo, hi] with
    ``exclusive_lo``); other types unchanged."""
    args = typing.get_args(tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType) and type(None) in args:
        inner = [a for a in args if a is not type(None)]
        if len(inner) == 1:
            return bounded(inner[0], lo, hi, exclusive_lo=exclusive_lo) | None
        return tp
    if typing.get_origin(tp) is list and args:
        return list[bounded(args[0], lo, hi, exclusive_lo=exclusive_lo)]
    if typing.get_origin(tp) is typing.Annotated and args and typing.get_origin(args[0]) is list:
        return typing.Annotated[bounded(args[0], lo, hi, exclusive_lo=exclusive_lo), *tp.__metadata__]
    if typing.get_origin(tp) is typing.Annotated and args and args[0] in (float, int):
        if any(isinstance(m, at.Gt | at.Ge | at.Lt | at.Le | at.Interval) for m in tp.__metadata__):
            return tp
        return typing.Annotated[bounded(args[0], lo, hi, exclusive_lo=exclusive_lo), *tp.__metadata__]
    if tp in (float, int) and tp is not bool:
        low = Field(gt=lo) if exclusive_lo else Field(ge=lo)
        return typing.Annotated[tp, low, Field(le=hi)]
    return tp


class Section(BaseModel):
    """A table of a settings file: frozen, unknown keys rejected, strict types, finite numbers."""

    model_config = STRICT


def setting(default: Any = ..., *, unit: str = "", doc: str = "", **bounds) -> Any:
    """A field with its one-line doc and unit (both in the description) and its bounds (gt, ge, lt, le, ...)."""
    extra = {"unit": unit, "doc": doc}
    description = f"{doc} ({unit})" if unit and doc else (doc or unit)
    return Field(default, description=description, json_schema_extra=extra, **bounds)


# ---------------------------------------------------------------- sections from library dataclasses
def attribute_docs(cls: type) -> dict[str, str]:
    """``name -> one-line doc`` from the numpydoc ``Attributes`` section of ``cls``'s docstring.

    ``a, b : text`` documents both names; continuation lines are joined.
    """
    doc = cls.__doc__ or ""
    m = re.search(r"Attributes\n\s*-+\n(.*?)(?:\n\s*\n|\Z)", doc, re.S)
    if not m:
        return {}
    out: dict[str, str] = {}
    current: list[str] = []
    lines = [seg for line in m.group(1).splitlines() for seg in re.split(r"(?<=\.)\s{3,}", line)]
    for line in lines:
        line = line.replace("``", "")
        head = re.match(r"\s*([A-Za-z_][\w, ]*?)\s+:\s+(.*)", line)
        if head:
            current = [n.strip() for n in head.group(1).split(",")]
            for n in current:
                out[n] = head.group(2).strip()
        elif current and line.strip():
            for n in current:
                out[n] += " " + line.strip()
    return {k: v.rstrip(".") for k, v in out.items()}


def _pydantic_type(tp):
    """A dataclass annotation as a strict pydantic type: fixed tuples are read from TOML lists."""
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if args and args[-1] is not Ellipsis:
            return typing.Annotated[list[args[0]], at.Len(len(args), len(args))]
    return tp


def _upper(tp, hi: float):
    """``tp`` (a number or ``number | None``) limited to <= ``hi``."""
    if tp in (float, int):
        return typing.Annotated[tp, Field(le=hi)]
    args = typing.get_args(tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType) and type(None) in args:
        inner = [a for a in args if a is not type(None)]
        if len(inner) == 1 and inner[0] in (float, int):
            return typing.Annotated[inner[0], Field(le=hi)] | None
    return tp


def section_from(cls: type, name: str | None = None, *, skip: Iterable[str] = (), types: dict | None = None,
                 defaults: dict | None = None, extra: dict | None = None,
                 ranges: dict[str, tuple] | None = None, units: dict[str, str] | None = None) -> type[Section]:
    """A settings section built from the library dataclass ``cls``.

    Field names, types and defaults are the dataclass's (``types`` / ``defaults`` replace
    some, e.g. a ``Literal`` of the valid choices or ``None`` = "from the gain set");
    ``skip`` leaves fields out; ``extra`` adds study-only fields (name -> (type, Field)).
    ``Section.__library__`` is ``cls``: its construction checks the bounds (:func:`library_error`).
    ``ranges``: ``name -> (low, high)`` or ``(low, high, "gt")`` (an exclusive low) of a number, low None where
    the library states (and words) the lower bound; every other
    number gets [-MAGNITUDE, MAGNITUDE] (:func:`bounded`), so that every setting has a range in its schema;
    ``units``: ``name -> unit`` named in its errors.
    """
    hints = typing.get_type_hints(cls)
    docs = attribute_docs(cls)
    types, defaults, ranges, units = types or {}, defaults or {}, ranges or {}, units or {}
    spec: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        if f.name in defaults:
            default = defaults[f.name]
        elif f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            default = ...
        if isinstance(default, tuple):
            default = list(default)
        tp = types.get(f.name, _pydantic_type(hints[f.name]))
        lo, hi, *how = ranges.get(f.name, (-MAGNITUDE, MAGNITUDE))
        if lo is None:  # the library states the lower bound (and words its error): only the upper one here
            tp = _upper(tp, hi)
        else:
            tp = bounded(tp, lo, hi, exclusive_lo=how == ["gt"])
        extra_info = {"unit": units[f.name]} if f.name in units else None
        spec[f.name] = (tp, Field(default, description=docs.get(f.name, ""), json_schema_extra=extra_info))
    spec.update(extra or {})
    model = create_model(name or cls.__name__, __base__=Section, __doc__=cls.__doc__, **spec)
    model.__library__ = cls
    return model


def library_error(exc: ValueError, model) -> tuple[str | None, str]:
    """(key, message) of a library ``ValueError``: the first field of ``model`` (or of a list of names) it names.

    ``"SimConfig.dt = 0.0 must be > 0 s"`` gives ``("dt", "= 0.0 must be > 0 s")``; a
    message naming no field gives ``(None, message)``.
    """
    text = str(exc)
    names = list(model) if isinstance(model, list | tuple) else list(model.model_fields)
    m = re.match(r"^\w+\.(\w+) (.*)$", text)
    if m and m.group(1) in names:
        return m.group(1), m.group(2)
    hits = [(mm.start(), n) for n in names for mm in [re.search(rf"\b{re.escape(n)}\b", text)] if mm]
    if hits:
        return min(hits)[1], ": " + text
    return None, ": " + text


# ---------------------------------------------------------------- one --set parser
def split_set(assignment: str) -> tuple[list[str], Any]:
    """``"section.key=VALUE"`` -> (["section", "key"], value); VALUE is a TOML value, else the bare string."""
    if "=" not in assignment:
        raise StudyError(f"--set {assignment!r}: expected KEY=VALUE, e.g. simulation.dt=1e-5")
    key, text = assignment.split("=", 1)
    parts = key.strip().split(".")
    if len(parts) < 2 or not all(parts):
        raise StudyError(f"--set {assignment!r}: KEY must be section.key, e.g. simulation.T")
    return parts, parse_value(text.strip())


def apply_sets(doc: dict, sets: Iterable[str]) -> dict:
    """A copy of the raw document ``doc`` with every ``--set`` applied (checked later by the model)."""
    doc = copy.deepcopy(doc)
    for item in sets:
        parts, value = split_set(item)
        sec = doc
        for i, p in enumerate(parts[:-1]):
            sec = sec.setdefault(p, {})
            if not isinstance(sec, dict):
                raise StudyError(f"--set {item!r}: {'.'.join(parts[: i + 1])} is a value, not a section")
        sec[parts[-1]] = value
    return doc


def set_origin(key: tuple, sets: Iterable[str], source: str, strip: str = "") -> str:
    """Where the value at ``key`` came from: the last ``--set`` naming it (or a table above / a key below it);
    else ``source``, followed by the ``--set`` list when there is one (a bound across keys, such as dt <= T,
    may break by a ``--set`` of the other key).

    ``strip``: a leading section the ``--set`` keys may carry that is not part of the file (``twin``).
    """
    key = tuple(str(k) for k in key)
    sets = tuple(sets)
    hit = None
    for item in sets:
        parts = tuple(item.split("=", 1)[0].strip().split("."))
        if strip and parts[:1] == (strip,):
            parts = parts[1:]
        n = min(len(parts), len(key))
        if n and parts[:n] == key[:n]:
            hit = item
    if hit is not None:
        return f"--set {hit}"
    return f"{source} with --set {', '.join(sets)}" if sets else source


# ---------------------------------------------------------------- errors
_KIND = {"float_type": "a number", "int_type": "an integer", "bool_type": "true or false",
         "string_type": "a string", "list_type": "a list", "dict_type": "a table", "model_type": "a table",
         "tuple_type": "a list", "int_from_float": "an integer", "float_parsing": "a number",
         "finite_number": "a finite number"}  # fmt: skip


def _num(x) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def bound_text(info: FieldInfo) -> str:
    """``"> 0"``, ``"in (0, 1)"``, ``"in [1, 65535]"`` from a field's gt/ge/lt/le."""
    lo = hi = None
    for m in info.metadata:
        if isinstance(m, at.Gt):
            lo = ("(", m.gt)
        elif isinstance(m, at.Ge):
            lo = ("[", m.ge)
        elif isinstance(m, at.Lt):
            hi = (")", m.lt)
        elif isinstance(m, at.Le):
            hi = ("]", m.le)
    if lo and hi:
        return f"in {lo[0]}{_num(lo[1])}, {_num(hi[1])}{hi[0]}"
    if lo:
        return f"{'>' if lo[0] == '(' else '>='} {_num(lo[1])}"
    if hi:
        return f"{'<' if hi[0] == ')' else '<='} {_num(hi[1])}"
    return ""


def _fields_of(tp) -> dict[str, FieldInfo] | None:
    tp = _unwrap(tp)
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return tp.model_fields
    if isinstance(tp, type) and hasattr(tp, "__pydantic_fields__"):
        return tp.__pydantic_fields__
    return None


def _unwrap(tp):
    """The model type inside ``X | None``."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return tp


def walk(model, loc: tuple) -> tuple[dict[str, FieldInfo] | None, FieldInfo | None]:
    """(fields of the table holding ``loc[-1]``, the field at ``loc``) of a model (aliases are keys)."""
    table = _fields_of(model)
    info = None
    for i, part in enumerate(loc):
        if table is None:
            return None, None
        by_key = {(f.alias or n): f for n, f in table.items()}
        info = by_key.get(part)
        if i < len(loc) - 1:
            if info is None:
                return None, None
            table = _fields_of(info.annotation)
    return table, info


def keys_of(table: dict[str, FieldInfo]) -> str:
    return ", ".join(f.alias or n for n, f in table.items())


def key_text(loc: tuple, style: str) -> str:
    """``simulation.dt`` (style ``"dotted"``) or ``[safety].max_dt`` (style ``"table"``)."""
    loc = tuple(str(x) for x in loc)
    if style == "table" and len(loc) > 1:
        return f"[{'.'.join(loc[:-1])}].{loc[-1]}"
    return ".".join(loc)


def table_text(loc: tuple) -> str:
    return f"[{'.'.join(str(x) for x in loc)}]" if loc else "the top level"


def describe_error(err: dict, model, where: str, style: str = "dotted", lookup=None) -> str:
    """One line for one pydantic error: where, key, bound, unit.

    ``lookup(loc) -> (fields of the table, field info)`` finds the field when the
    error's location is not a path through ``model`` (default :func:`walk`).
    """
    loc = tuple(x for x in err["loc"] if not isinstance(x, int))
    kind = err["type"]
    table, info = lookup(loc) if lookup is not None else walk(model, loc)
    key = key_text(loc, style)
    if kind in ("extra_forbidden", "unexpected_keyword_argument"):
        what = "table" if isinstance(err.get("input"), dict) else "key"
        valid = f"; valid: {keys_of(table)}" if table else ""
        if len(loc) == 1:
            return f"{where}: unknown {what} {loc[0]!r}{valid}"
        return f"{where} {table_text(loc[:-1])}: unknown {what} {loc[-1]!r}{valid}"
    if kind == "missing":
        return f"{where} {table_text(loc[:-1])}: missing key {loc[-1]!r}"
    schema_extra = info.json_schema_extra if info is not None and isinstance(info.json_schema_extra, dict) else {}
    text = schema_extra.get("doc") or (info.description if info is not None else "")
    doc = f" ({text})" if text else ""
    value = err.get("input")
    unit = schema_extra.get("unit", "")
    if kind in _KIND:
        return f"{where}: {key} must be {_KIND[kind]}, got {value!r}{doc}"
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        if info is not None and info.annotation is float and isinstance(value, int):
            value = float(value)
        ctx = err.get("ctx") or {}
        sign = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}
        bound = (bound_text(info) if info is not None else "") or " ".join(
            f"{sign[k]} {_num(v)}" for k, v in ctx.items() if k in sign)
        return f"{where}: {key} = {value!r} must be {bound}{' ' + unit if unit else ''}{doc}"
    if kind == "literal_error":
        choices = [c for c in typing.get_args(info.annotation)] if info is not None else []
        return f"{where}: {key} = {value!r} must be one of {choices}{doc}"
    if kind in ("too_short", "too_long"):
        meta = info.metadata if info is not None else ()
        lo = next((m.min_length for m in meta if getattr(m, "min_length", None) is not None), None)
        hi = next((m.max_length for m in meta if getattr(m, "max_length", None) is not None), None)
        need = f"{lo}" if lo == hi else (f"at least {lo}" if kind == "too_short" else f"at most {hi}")
        return f"{where}: {key} = {value!r} must hold {need} values{doc}"
    if kind == "value_error":
        msg = str((err.get("ctx") or {}).get("error", err["msg"]))
        if not loc:  # a check across keys names its key first: "max_dt = ... must be ..."
            head = msg.split(" ", 1)[0]
            if table and head in table:
                return f"{where}: {key_text((head,), style)} {msg.split(' ', 1)[1]}"
        return f"{where}: {key} {msg}" if loc else f"{where}: {msg}"
    return f"{where}: {key}: {err['msg']}"


def describe(exc: ValidationError, model, where: str, style: str = "dotted", sets: Iterable[str] = ()) -> str:
    """The first error of ``exc`` as one line; ``where`` is replaced by the ``--set`` that gave the key."""
    err = exc.errors(include_url=False)[0]
    loc = tuple(x for x in err["loc"] if not isinstance(x, int))
    origin = set_origin(loc, sets, where) if sets else where
    return describe_error(err, model, origin, style).replace("\n", " ")


def check(model: type[BaseModel], doc: dict, where: str, *, style: str = "dotted", sets: Iterable[str] = ()):
    """``model`` validated from the raw document ``doc``; a bad value is a one-line :class:`StudyError`."""
    try:
        return model.model_validate(doc)
    except ValidationError as exc:
        raise StudyError(describe(exc, model, where, style, sets)) from None


def json_schema(model: type[BaseModel]) -> dict:
    """The JSON schema of a settings model (types, bounds, defaults, one-line docs with units)."""
    return model.model_json_schema(by_alias=True)
