"""Configuration of the simulation study: load, validate, override, resolve.

The reference configuration is ``data/configs/simulation.toml``. Every key it may
hold is declared in :data:`SCHEMA` (with its type and bound); anything else is
rejected with the list of valid keys. Overrides come from ``--set section.key=VALUE``
(VALUE is read as a TOML value, bare words as strings) and ``--variant`` presets.
:class:`StudyConfig` resolves the result to the library's objects.
"""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, fields, replace
from pathlib import Path

import softsmc
from softsmc import ERRATA, Disturbance, Limits, PlantParams, SimConfig, Variants
from softsmc.params import data_dir
from study.io import StudyError, parse_value, read_toml

DEFAULT_CONFIG = data_dir() / "configs" / "simulation.toml"


@dataclass(frozen=True)
class Key:
    """One configuration key: default, accepted type, and an optional bound check."""

    default: object
    kind: str  # "float", "int", "bool", "str", "floats", "strs"
    check: Callable[[object], str | None] | None = None


def _gt0(v):
    return None if v > 0 else "must be > 0"


def _ge0(v):
    return None if v >= 0 else "must be >= 0"


def _ge1(v):
    return None if v >= 1 else "must be >= 1"


def _choice(*valid: str):
    def check(v):
        return None if v in valid else f"must be one of {list(valid)}"

    return check


def _len(n: int):
    def check(v):
        return None if len(v) == n else f"must hold {n} values"

    return check


def _dts(v):
    if len(v) < 2:
        return "must hold at least two steps"
    if any(not x > 0 for x in v):
        return "every step must be > 0"
    return None


def _schemes(v):
    bad = [s for s in v if s not in softsmc.SCHEMES]
    if bad:
        return f"unknown scheme(s) {bad}; valid: {list(softsmc.SCHEME_NAMES)}"
    if not v:
        return "must name at least one scheme"
    if len(set(v)) != len(v):
        return "must not repeat a scheme"
    return None


def _quantile(v):
    return None if 0 < v <= 1 else "must satisfy 0 < q <= 1"


_ERRATUM_KEYS = {eid: Key("reference", "str", _choice(*e.choices)) for eid, e in ERRATA.items()}

#: section -> key -> Key. ``gains.<scheme>`` and ``variants.<scheme>`` tables are checked separately.
SCHEMA: dict[str, dict[str, Key]] = {
    "simulation": {
        "T": Key(50.0, "float", _gt0), "dt": Key(1e-4, "float", _gt0), "decimation": Key(10, "int", _ge1),
        "q0": Key(0.0, "float"), "qdot0": Key(0.0, "float"), "qh0": Key([0.0, 0.0, 0.0], "floats", _len(3)),
        "z0": Key(1.0, "float", _gt0), "xi0": Key(0.0, "float"),
    },
    "gains": {"set": Key("simulation", "str", _choice(*softsmc.GAIN_SETS))},
    "trajectory": {"name": Key("simulation", "str", _choice(*softsmc.TRAJECTORIES))},
    "disturbance": {
        "channel": Key("acceleration", "str", _choice("acceleration", "torque")),
        "amplitude": Key(1.0, "float"), "frequency": Key(1.0, "float"), "phase": Key(0.0, "float"),
        "bias": Key(0.0, "float"), "step": Key(0.0, "float"), "step_time": Key(0.0, "float"),
    },
    "plant": {
        "m": Key(None, "float", _gt0), "L": Key(None, "float", _gt0), "kp": Key(None, "float", _gt0),
        "g": Key(None, "float", _gt0), "stiffness": Key(0.0, "float", _ge0),
        "damping": Key(0.0, "float", _ge0), "full_gravity": Key(False, "bool"),
    },
    "limits": {
        "saturate": Key(False, "bool"), "p_min": Key(0.0, "float"), "p_max": Key(3.0e5, "float"),
        "q_bound": Key(4.5, "float", _gt0), "qdot_bound": Key(1e4, "float", _gt0),
    },
    "variants": dict(_ERRATUM_KEYS),
    "metrics": {"reaching_tol": Key(0.05, "float", _gt0), "reaching_relative": Key(True, "bool")},
    "refinement": {
        "dts": Key([1e-3, 1e-4, 1e-5], "floats", _dts), "T": Key(10.0, "float", _gt0),
        "jump_quantile": Key(0.999, "float", _quantile), "continuity_slope": Key(0.5, "float"),
        "singularity_slope": Key(-0.1, "float"), "singular_base": Key(1e-6, "float", _gt0),
    },
    "schemes": {"run": Key(list(softsmc.SCHEME_NAMES), "strs", _schemes)},
    "output": {
        "figure_width_px": Key(1600, "int", _ge1), "figure_height_px": Key(1000, "int", _ge1),
        "figure_dpi": Key(100, "int", _ge1), "figure_stride": Key(5, "int", _ge1),
        "recording": Key(True, "bool"), "errata_effects": Key(True, "bool"),
    },
    "execution": {"workers": Key(0, "int", _ge0)},
}  # fmt: skip

#: sections that may hold one sub-table per scheme
PER_SCHEME = ("gains", "variants")


def _type_ok(kind: str, v) -> bool:
    num = isinstance(v, (int, float)) and not isinstance(v, bool)
    if kind == "float":
        return num and math.isfinite(v)
    if kind == "int":
        return isinstance(v, int) and not isinstance(v, bool)
    if kind == "bool":
        return isinstance(v, bool)
    if kind == "str":
        return isinstance(v, str)
    if kind == "floats":
        return isinstance(v, list) and all(_type_ok("float", x) for x in v)
    if kind == "strs":
        return isinstance(v, list) and all(isinstance(x, str) for x in v)
    raise AssertionError(kind)


_KIND_NAME = {"float": "a finite number", "int": "an integer", "bool": "true or false", "str": "a string",
              "floats": "a list of numbers", "strs": "a list of strings"}  # fmt: skip


def _check_value(where: str, key: Key, v) -> object:
    if not _type_ok(key.kind, v):
        raise StudyError(f"config {where} must be {_KIND_NAME[key.kind]}, got {v!r}")
    if key.kind == "float":
        v = float(v)
    elif key.kind == "floats":
        v = [float(x) for x in v]
    if key.check is not None:
        msg = key.check(v)
        if msg:
            raise StudyError(f"config {where} = {v!r} {msg}")
    return v


def scheme_gain_keys(gain_set: str, scheme: str) -> list[str]:
    """The parameter names that ``[gains.<scheme>]`` may override."""
    return list(softsmc.load_gain_set(gain_set)[scheme].as_dict())


def validate(doc: dict) -> dict:
    """Check a parsed config document; return the full configuration with defaults filled in."""
    doc = copy.deepcopy(doc)
    doc.pop("schema_version", None)
    unknown = sorted(set(doc) - set(SCHEMA))
    if unknown:
        raise StudyError(f"config: unknown section(s) {unknown}; valid: {list(SCHEMA)}")
    out: dict = {}
    for section, keys in SCHEMA.items():
        given = doc.get(section, {})
        if not isinstance(given, dict):
            raise StudyError(f"config [{section}] must be a table")
        res = {}
        for name, key in keys.items():
            if name in given and given[name] is not None:
                res[name] = _check_value(f"{section}.{name}", key, given[name])
            else:
                res[name] = copy.deepcopy(key.default)
        extra = sorted(k for k in given if k not in keys and not (section in PER_SCHEME and isinstance(given[k], dict)))
        if extra:
            raise StudyError(f"config [{section}]: unknown key(s) {extra}; valid: {list(keys)}")
        if section in PER_SCHEME:
            for sub, table in given.items():
                if not isinstance(table, dict):
                    continue
                if sub not in softsmc.SCHEMES:
                    raise StudyError(
                        f"config [{section}.{sub}]: unknown scheme {sub!r}; valid: {list(softsmc.SCHEME_NAMES)}"
                    )
                res[sub] = _per_scheme(section, sub, table, res)
        out[section] = res
    return out


def _per_scheme(section: str, scheme: str, table: dict, res: dict) -> dict:
    if section == "variants":
        valid = {k: v for k, v in _ERRATUM_KEYS.items()}
    else:
        names = scheme_gain_keys(res["set"], scheme)
        valid = {n: Key(None, "float") for n in names}
    unknown = sorted(set(table) - set(valid))
    if unknown:
        raise StudyError(f"config [{section}.{scheme}]: unknown key(s) {unknown}; valid: {list(valid)}")
    return {k: _check_value(f"{section}.{scheme}.{k}", valid[k], v) for k, v in table.items()}


def apply_set(doc: dict, assignment: str) -> None:
    """Apply one ``section.key=VALUE`` (or ``section.<scheme>.key=VALUE``) to a raw document."""
    if "=" not in assignment:
        raise StudyError(f"--set {assignment!r}: expected KEY=VALUE, e.g. simulation.dt=1e-5")
    path, text = assignment.split("=", 1)
    parts = path.strip().split(".")
    if parts[0] not in SCHEMA:
        raise StudyError(f"--set {path}: unknown section {parts[0]!r}; valid: {list(SCHEMA)}")
    if len(parts) == 3 and parts[0] in PER_SCHEME:
        doc.setdefault(parts[0], {}).setdefault(parts[1], {})[parts[2]] = parse_value(text.strip())
    elif len(parts) == 2:
        if parts[1] not in SCHEMA[parts[0]]:
            raise StudyError(f"--set {path}: unknown key {parts[1]!r} in [{parts[0]}]; valid: {list(SCHEMA[parts[0]])}")
        doc.setdefault(parts[0], {})[parts[1]] = parse_value(text.strip())
    else:
        raise StudyError(f"--set {path}: expected section.key (or {'/'.join(PER_SCHEME)}.<scheme>.key)")


VARIANT_PRESETS = ("reference", "literal")


def apply_variant(doc: dict, name: str) -> None:
    """Apply a ``--variant`` preset: ``reference``, ``literal`` (every erratum literal) or ``E7=literal``."""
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
    raise StudyError(
        f"--variant {name!r} unknown; valid: {list(VARIANT_PRESETS)} or ID=READING with ID in {list(ERRATA)}"
    )


def load(
    path: str | Path | None = None,
    sets: Iterable[str] = (),
    variants: Iterable[str] = (),
    schemes: Iterable[str] | None = None,
) -> StudyConfig:
    """Read a config file, apply overrides, validate, and resolve it."""
    path = Path(path) if path is not None else DEFAULT_CONFIG
    doc = read_toml(path)
    for name in variants:
        apply_variant(doc, name)
    for s in sets:
        apply_set(doc, s)
    if schemes:
        doc.setdefault("schemes", {})["run"] = list(schemes)
    return StudyConfig.from_doc(doc, source=str(path))


@dataclass(frozen=True)
class StudyConfig:
    """A validated study configuration and its resolution into library objects."""

    data: dict
    source: str = ""

    @classmethod
    def from_doc(cls, doc: dict, source: str = "") -> StudyConfig:
        cfg = cls(validate(doc), source)
        for scheme in cfg.schemes:  # build everything once so bad values fail before any run
            cfg.simulate_kwargs(scheme)
        return cfg

    def with_(self, sets: Iterable[str] = (), variants: Iterable[str] = ()) -> StudyConfig:
        """A copy with more ``--set`` / ``--variant`` overrides."""
        doc = copy.deepcopy(self.data)
        for name in variants:
            apply_variant(doc, name)
        for s in sets:
            apply_set(doc, s)
        return StudyConfig.from_doc(doc, self.source)

    def __getitem__(self, section: str) -> dict:
        return self.data[section]

    @property
    def schemes(self) -> tuple[str, ...]:
        return tuple(self.data["schemes"]["run"])

    def to_json(self) -> str:
        return json.dumps({"source": self.source, **self.data}, sort_keys=True)

    # --- resolution into library objects ------------------------------------------------
    def _build(self, what: str, fn):
        try:
            return fn()
        except ValueError as exc:
            raise StudyError(f"config [{what}]: {exc}") from None

    def sim_config(self, **changes) -> SimConfig:
        s = {**self.data["simulation"], **changes}
        s["qh0"] = tuple(s["qh0"])
        return self._build("simulation", lambda: SimConfig(**s))

    def disturbance(self) -> Disturbance:
        return self._build("disturbance", lambda: Disturbance(**self.data["disturbance"]))

    def gain_set(self):
        return softsmc.load_gain_set(self.data["gains"]["set"])

    def plant(self) -> PlantParams:
        base = self.gain_set().plant
        given = {k: v for k, v in self.data["plant"].items() if v is not None}
        return self._build("plant", lambda: replace(base, **given))

    def limits(self) -> Limits:
        lim = self.data["limits"]
        kw = {"q_bound": lim["q_bound"], "qdot_bound": lim["qdot_bound"]}
        if lim["saturate"]:
            kw.update(p_min=lim["p_min"], p_max=lim["p_max"])
        return self._build("limits", lambda: Limits(**kw))

    def variants(self, scheme: str) -> Variants:
        v = self.data["variants"]
        base = {k: v[k] for k in ERRATA}
        base.update(v.get(scheme, {}))
        return self._build("variants", lambda: Variants(**base))

    def gains(self, scheme: str):
        """The scheme's SchemeGains with the ``[gains.<scheme>]`` overrides applied."""
        sg = self.gain_set()[scheme]
        over = dict(self.data["gains"].get(scheme, {}))

        def build():
            parts = {}
            for part in ("observer", "surface", "controller"):
                obj = getattr(sg, part)
                names = {f.name for f in fields(obj)}
                mine = {k: over[k] for k in over if k in names}
                parts[part] = replace(obj, **mine) if mine else obj
            return type(sg)(**parts)

        return self._build(f"gains.{scheme}", build)

    def simulate_kwargs(self, scheme: str, **sim_changes) -> dict:
        """Keyword arguments of :func:`softsmc.simulate` for ``scheme``."""
        softsmc.get_scheme(scheme)
        return {
            "gains": self.gains(scheme),
            "variants": self.variants(scheme),
            "config": self.sim_config(**sim_changes),
            "trajectory": self.data["trajectory"]["name"],
            "disturbance": self.disturbance(),
            "plant": self.plant(),
            "limits": self.limits(),
        }
