"""The paper's gain sets: ``gains.toml`` read into :class:`~softsmc.params.GainSet` through the registry.

The layout of a gain set comes from the scheme registry (:mod:`softsmc.schemes`): every
registered scheme reads its observer, surface and law gains from the tables its row names.
That is why this module sits above the registry, and :mod:`softsmc.params` (the dataclasses)
below it: imports run gainsets -> schemes -> core/parts -> params.
"""

from __future__ import annotations

import tomllib
from dataclasses import fields
from functools import lru_cache
from pathlib import Path

from softsmc import params as _params
from softsmc.params import GainSet, PlantParams, SchemeGains, data_dir
from softsmc.schemes import SCHEMES

#: The gain sets of Appendix B.
GAIN_SETS = ("simulation", "experiment")


def _build(cls, table: dict, where: str, **extra):
    names = [f.name for f in fields(cls)]
    kwargs = {}
    for n in names:
        if n in table:
            kwargs[n] = table[n]
    kwargs.update(extra)
    try:
        return cls(**kwargs)
    except TypeError as exc:
        missing = [f.name for f in fields(cls) if f.name not in kwargs and f.default is f.default_factory]
        raise ValueError(f"{where}: cannot build {cls.__name__} ({exc}); required keys: {missing}") from None
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


def parse_gain_set(doc: dict, name: str, source: str = "gains.toml") -> GainSet:
    """Build a :class:`GainSet` from the parsed TOML document ``doc``.

    The layout comes from the scheme registry: every registered scheme reads its
    observer, surface and law gains from the tables its row names
    (:attr:`softsmc.schemes.SchemeSpec.gain_tables`), as instances of its parts' gain
    classes. A table may hold only keys of the classes read from it.
    """
    if name not in doc:
        valid = [k for k in doc if isinstance(doc[k], dict) and k != "plant"]
        raise ValueError(f"{source}: no gain set [{name}]; valid: {valid}")
    plant = _build(PlantParams, doc.get("plant", {}), f"{source} [plant]")
    sec = doc[name]
    where = f"{source} [{name}]"
    readers: dict[str, list[tuple[type, str]]] = {}  # table -> (class, scheme) read from it
    missing: dict[str, str] = {}  # an extension without its tables in this set: scheme -> what is missing
    for scheme, spec in SCHEMES.items():
        absent = list(dict.fromkeys(t for t in spec.gain_tables if t not in sec))
        if absent and spec.kind == "extension":  # optional per gain set (a plugin's scheme, a composition)
            missing[scheme] = ", ".join(f"[{name}.{t}]" for t in absent)
            continue
        for cls, table in zip(spec.gain_classes, spec.gain_tables, strict=True):
            readers.setdefault(table, []).append((cls, scheme))
    for table, users in readers.items():
        if table not in sec:
            needed = sorted({s for _, s in users})
            raise ValueError(f"{where}: missing table [{name}.{table}] (gains of {needed})")
        known = {f.name for cls, _ in users for f in fields(cls)}
        unknown = sorted(set(sec[table]) - known)
        if unknown:
            raise ValueError(f"{where}.{table}: unknown keys {unknown}; valid: {sorted(known)}")
    built: dict[tuple[type, str], object] = {}

    def part(cls: type, table: str):
        if (cls, table) not in built:
            built[cls, table] = _build(cls, sec[table], f"{where}.{table}")
        return built[cls, table]

    schemes = {
        scheme: SchemeGains(*(part(cls, t) for cls, t in zip(spec.gain_classes, spec.gain_tables, strict=True)))
        for scheme, spec in SCHEMES.items() if scheme not in missing
    }
    return GainSet(name, plant, schemes, missing)


@lru_cache(maxsize=8)
def _read_toml(path: str) -> dict:
    with open(path, "rb") as fh:
        return tomllib.load(fh)


#: gain tables registered by plugins (:func:`register_gains`): set name -> table -> keys
_EXTRA: dict[str, dict[str, dict]] = {}


def register_gains(tables: dict | str | Path) -> None:
    """Add gain tables for registered parts and schemes, as a gains.toml document (a dict or a TOML path):
    ``{"simulation": {"leso": {...}, "leso-lsm-exp": {...}}, "experiment": {...}}``. A table gains.toml
    (or an earlier call) already has is refused: a plugin adds gains, it does not change the paper's."""
    if not isinstance(tables, dict):
        path = Path(tables)
        try:
            with open(path, "rb") as fh:
                tables = tomllib.load(fh)
        except OSError as exc:
            raise ValueError(f"register_gains: cannot read {path}: {exc.strerror}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"register_gains: {path}: {exc}") from None
    tables = {k: v for k, v in tables.items() if k != "schema_version"}
    base = _read_toml(str(data_dir() / "paper" / "gains.toml")) if (data_dir() / "paper" / "gains.toml").is_file() \
        else {}
    for set_name, sec in tables.items():
        if set_name not in GAIN_SETS or not isinstance(sec, dict):
            raise ValueError(f"register_gains: [{set_name}] is not a gain set; valid: {list(GAIN_SETS)}")
        for table, keys in sec.items():
            if not isinstance(keys, dict):
                raise ValueError(f"register_gains: [{set_name}.{table}] must be a table of gains")
            if table in base.get(set_name, {}) or table in _EXTRA.get(set_name, {}):
                raise ValueError(f"register_gains: [{set_name}.{table}] is already defined")
    for set_name, sec in tables.items():
        _EXTRA.setdefault(set_name, {}).update(sec)
    _PARSED.clear()


def _with_extra(doc: dict) -> dict:
    if not _EXTRA:
        return doc
    out = dict(doc)
    for set_name, sec in _EXTRA.items():
        out[set_name] = {**doc.get(set_name, {}), **sec}
    return out


def load_gain_set(name: str = "simulation", path: str | Path | None = None) -> GainSet:
    """Load an Appendix B gain set (``"simulation"`` or ``"experiment"``) from ``gains.toml``, with the tables
    plugins registered (:func:`register_gains`)."""
    if path is None:
        path = data_dir() / "paper" / "gains.toml"
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"gain file not found: {path} (set SOFTSMC_DATA to the project's data/ folder)")
    if name not in GAIN_SETS:
        raise ValueError(f"unknown gain set {name!r}; valid: {list(GAIN_SETS)}")
    # parsed once per file, set and registry (a registered scheme reads tables of its own); a GainSet is read only
    key = (name, str(path), tuple((k, id(v)) for k, v in SCHEMES.items()))
    if key not in _PARSED:
        if len(_PARSED) >= 16:
            _PARSED.clear()
        _PARSED[key] = parse_gain_set(_with_extra(_read_toml(str(path))), name, str(path))
    return _PARSED[key]


#: :func:`load_gain_set`'s results (explain builds a configuration per trial, each reading the set once per scheme)
_PARSED: dict[tuple, GainSet] = {}


# The names below lived in softsmc.params before the registry moved the parsing up here. They stay readable
# there (``softsmc.params.load_gain_set``) without params importing this module: importing anything of
# softsmc runs softsmc/__init__.py, which imports this module, which hands the names down.
_params.GAIN_SETS = GAIN_SETS
_params.parse_gain_set = parse_gain_set
_params.load_gain_set = load_gain_set
