"""Twin and experiment settings: frozen, validated dataclasses read from ``data/configs/*.toml``.

Each class is a pydantic dataclass of the settings layer (:mod:`study.settings`): every
field states its type, bound, unit and one-line doc once; the TOML layout (which table
a key lives in, under which name) is the ``table`` / ``key`` of its field. Unknown
tables and keys are refused, every error is one line naming the file (or ``--set``),
the table, the key, the bound and the unit. The derivation of the safety bounds is in
:mod:`study.experiment.rig.safety`; where each number comes from is in the TOML files.
"""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path
from typing import Literal

from pydantic import ConfigDict, ValidationError
from pydantic.dataclasses import dataclass

import softsmc
from softsmc.params import data_dir
from study.common.io import StudyError, read_toml
from study.settings import apply_sets, library_error, setting
from study.settings import set_origin as _set_origin
from study.settings.engine import describe_error

#: strict types, finite numbers, unknown keyword arguments refused
RIG = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)

VALVE_MODES = ("hysteresis", "pwm", "board")
CONTROLLER_MODELS = ("paper", "twin")


def configs_dir() -> Path:
    return data_dir() / "configs"


def _at(table: str, key: str | None = None, default=..., *, unit: str = "", doc: str = "", **bounds):
    """A field stored in ``[table]`` of the TOML file (under ``key``, default its own name)."""
    f = setting(default, unit=unit, doc=doc, **bounds)
    f.json_schema_extra.update(table=table, **({"key": key} if key else {}))
    return f


def _plant_check(obj) -> None:
    """The plant terms must make a valid :class:`softsmc.PlantParams` (its bounds, stated once there)."""
    try:
        softsmc.PlantParams(m=obj.m, L=obj.L, kp=obj.kp, g=obj.g, stiffness=obj.stiffness, damping=obj.damping,
                            full_gravity=obj.full_gravity)
    except ValueError as exc:
        key, msg = library_error(exc, list(obj.__pydantic_fields__))
        raise ValueError(f"{key} {msg}" if key else msg) from None


@dataclass(frozen=True, config=RIG)
class Mechanics:
    """Plant (36) + twin terms (A3); m, L, kp, g are the gain set's [plant] (not in twin.toml)."""

    m: float = setting(unit="kg", doc="mass, from gains.toml [plant]")
    L: float = setting(unit="m", doc="length, from gains.toml [plant] (A2)")
    kp: float = setting(unit="N m/Pa", doc="torque per pressure, from gains.toml [plant]")
    g: float = setting(unit="m/s^2", doc="gravity, from gains.toml [plant]")
    full_gravity: bool = setting(doc="G = m g L q (15 - q^2)/180 instead of m g L q/12 (A3)")
    stiffness: float = setting(unit="N m/rad", doc="elastomer bending stiffness k_e (A3), checked by PlantParams")
    damping: float = setting(unit="N m s/rad", doc="elastomer damping c_e (A3), checked by PlantParams")
    q_min: float = setting(unit="rad", doc="mechanical end stop")
    q_max: float = setting(unit="rad", doc="mechanical end stop")

    def __post_init__(self) -> None:
        _plant_check(self)
        if not self.q_min < self.q_max:
            raise ValueError(f"q_max = {self.q_max} must be > q_min = {self.q_min} rad")


#: Mechanics fields read from gains.toml [plant], not from twin.toml
FROM_GAIN_SET = ("m", "L", "kp", "g")


@dataclass(frozen=True, config=RIG)
class Chamber:
    """Pneumatic chamber and valves."""

    volume: float = setting(unit="m^3", doc="chambers + tubing (isothermal, constant)", gt=0)
    temperature: float = setting(unit="K", doc="air temperature", gt=0)
    p_atm: float = setting(unit="Pa abs", doc="atmosphere", gt=0)
    p_supply: float = setting(unit="Pa gauge", doc="regulated supply (the monitor needs it above p_max)")
    valve_conductance: float = setting(unit="dm^3/(s bar)", doc="valve sonic conductance C", gt=0)
    restrictor_conductance: float = setting(unit="dm^3/(s bar)", doc="needle valve in series", gt=0)
    critical_ratio: float = setting(doc="critical pressure ratio b of ISO 6358", gt=0, lt=1)
    valve_delay_on: float = setting(unit="s", doc="valve opening delay", ge=0)
    valve_delay_off: float = setting(unit="s", doc="valve closing delay", ge=0)

    @property
    def conductance_si(self) -> float:
        """Series conductance of valve + restrictor in m^3/(s Pa) (ANR), by 1/C^3 = sum 1/C_i^3."""
        c = (self.valve_conductance ** -3 + self.restrictor_conductance ** -3) ** (-1.0 / 3.0)
        return c * 1e-3 / 1e5


@dataclass(frozen=True, config=RIG)
class Flex:
    """Flex sensor in a divider."""

    r_flat: float = setting(unit="Ohm", doc="resistance flat", gt=0)
    r_90: float = setting(unit="Ohm", doc="resistance at 90 deg", gt=0)
    r_fixed: float = setting(unit="Ohm", doc="divider resistor", gt=0)
    v_supply: float = setting(unit="V", doc="divider supply", gt=0)


@dataclass(frozen=True, config=RIG)
class PressureSensor:
    """MPX5500DP: Vout = v_supply (sensitivity P[kPa] + offset), through a divider."""

    v_supply: float = setting(unit="V", doc="sensor supply", gt=0)
    sensitivity: float = setting(unit="1/kPa", doc="transfer-function slope", gt=0)
    offset: float = setting(doc="transfer-function offset")
    p_range: float = setting(unit="Pa", doc="full scale", gt=0)
    time_constant: float = setting(unit="s", doc="first-order lag", gt=0)
    divider_ratio: float = setting(doc="output divider ratio", gt=0, le=1)


@dataclass(frozen=True, config=RIG)
class ADC:
    """12-bit SAR ADC."""

    bits: int = setting(doc="resolution", ge=1, le=32)
    v_ref: float = setting(unit="V", doc="reference voltage", gt=0)
    noise_lsb: float = setting(unit="LSB rms", doc="Gaussian conversion noise", ge=0)

    @property
    def full_scale(self) -> int:
        return (1 << self.bits) - 1


@dataclass(frozen=True, config=RIG)
class TwinConfig:
    """``data/configs/twin.toml``: the digital twin of the PneuNet rig (backend ``sim``, the emulator)."""

    mechanics: Mechanics
    chamber: Chamber
    flex: Flex
    pressure_sensor: PressureSensor
    adc: ADC
    dt: float = _at("integration", unit="s", doc="internal step of the twin (1 kHz or finer)", gt=0, le=0.002)
    seed: int = _at("integration", unit="", doc="ADC noise seed (np.random.default_rng)", ge=0)
    source: str = ""


@dataclass(frozen=True, config=RIG)
class ExperimentConfig:
    """Settings of ``python -m study experiment`` (``data/configs/experiment.toml``).

    The host plausibility checks (``pressure_floor_margin`` .. ``echo_grace``) are
    explained, with the derivation of each bound, in :mod:`study.experiment.rig.safety`.
    """

    gains: Literal[softsmc.GAIN_SETS] = _at("run", doc="Appendix B gain set (A5)")  # type: ignore[valid-type]
    trajectory: Literal[tuple(softsmc.TRAJECTORIES)] = _at("run", doc="reference trajectory (A8)")  # type: ignore
    duration: float = _at("run", unit="s", doc="per scheme (A8: not given by the paper)", gt=0)
    schemes: tuple[str, ...] = _at("run", doc="schemes run in order", min_length=1)
    rate_hz: float = _at("run", unit="Hz", doc="control loop rate", ge=1, le=5000)
    z0: float = _at("run", doc="initial adaptive gain state (A4)", gt=0)
    p_max: float = _at("pressure", unit="Pa", doc="commands are limited to [0, p_max]", gt=0)
    valve_mode: Literal[VALVE_MODES] = _at("pressure", doc="hysteresis, pwm or board")
    hysteresis_band: float = _at("pressure", unit="Pa", doc="inflate below p_ref - band, exhaust above + band", ge=0)
    pwm_period: float = _at("pressure", unit="s", doc="PWM period", gt=0)
    pwm_full_scale: float = _at("pressure", unit="Pa", doc="pressure error that gives 100 % duty", gt=0)
    angle_min: float = _at("safety", unit="rad", doc="a measured angle below this stops the run")
    angle_max: float = _at("safety", unit="rad", doc="a measured angle above this stops the run")
    pressure_abort: float = _at("safety", unit="Pa", doc="a measured pressure above this stops the run")
    volts_min: float = _at("safety", unit="V", doc="flex-divider voltage below this (short) stops the run")
    volts_max: float = _at("safety", unit="V", doc="flex-divider voltage above this (open) stops the run")
    crc_error_limit: int = _at("safety", doc="corrupted frames tolerated per run", ge=0)
    link_timeout: float = _at("safety", unit="s", doc="without a sensor frame: link lost", gt=0)
    watchdog_ms: int = _at("safety", unit="ms", doc="the board vents without a host frame this long; a v2 board "
                                                    "refuses 0", ge=1, le=0xFFFF)
    late_factor: float = _at("safety", doc="a tick longer than late_factor/rate_hz is a deadline miss", ge=1)
    pressure_floor_margin: float = _at("safety", unit="Pa", doc="a reading this far below 0 kPa gauge stops the run",
                                       ge=0)
    p_max_grace: float = _at("safety", unit="s", doc="a reading above p_max + p_max_margin this long stops the run",
                             ge=0)
    p_max_margin: float = _at("safety", unit="Pa", doc="overshoot allowed above p_max before the grace runs")
    response_safety_factor: float = _at("safety", doc="the pressure must move >= 1/this of the model's slowest rate",
                                        ge=1)
    response_time: float = _at("safety", unit="s", doc="valve-open time beyond the dead time before the response "
                                                       "check applies", gt=0)
    exhaust_check_min: float = _at("safety", unit="Pa", doc="the exhaust response is checked only above this")
    flex_frozen_time: float = _at("safety", unit="s", doc="a bit-identical flex reading this long ...", gt=0)
    flex_frozen_dp: float = _at("safety", unit="Pa", doc="... while the pressure moves this much stops the run", gt=0)
    flex_frozen_time_max: float = _at("safety", unit="s", doc="a bit-identical flex reading this long stops the run "
                                                              "whatever the pressure (0: off)", ge=0)
    clock_step_periods: float = _at("safety", unit="periods", doc="the board clock gaining more in one step is a "
                                                                  "clock jump", ge=1)
    max_dt: float = _at("safety", unit="s", doc="the controller is never stepped with a larger dt")
    rate_window: float = _at("safety", unit="s", doc="host time (or rate_window x rate_hz frames) over which the "
                                                     "rate is measured")
    rate_tolerance: float = _at("safety", doc="the stream rate and board/host duration ratio within 1 +- this",
                                gt=0, lt=1)
    echo_grace: float = _at("safety", unit="s", doc="the valve echo may lag the command by the valve delay + this",
                            ge=0)
    cal_v0: float = _at("calibration", "v0", unit="V", doc="default linear map: volts at 0 rad")
    cal_slope: float = _at("calibration", "slope", unit="rad/V", doc="default linear map: slope")
    savgol_window: int = _at("analysis", unit="samples", doc="Savitzky-Golay window of the 'actual' velocity, odd",
                             ge=1)
    savgol_polyorder: int = _at("analysis", doc="Savitzky-Golay polynomial order", ge=0)
    part_seconds: float = _at("logging", unit="s", doc="a parquet part file is closed every part_seconds", gt=0)
    controller_model: Literal[CONTROLLER_MODELS] = _at(
        "controller", "model", "paper", doc="'paper': (36) alone (A3); 'twin': also the twin's nominal stiffness, "
        "damping and full gravity")  # fmt: skip
    source: str = ""

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz


def _cross_checks(cfg: ExperimentConfig) -> str | None:
    """The bounds that tie two settings together: ``"<field> = <value> must be ..."`` or None."""
    checks = [
        (cfg.angle_min < cfg.angle_max, "angle_max", f"> angle_min = {cfg.angle_min} rad"),
        (cfg.volts_min < cfg.volts_max, "volts_max", f"> volts_min = {cfg.volts_min} V"),
        (cfg.pressure_abort > cfg.p_max, "pressure_abort", f"> [pressure].p_max = {cfg.p_max} Pa"),
        (0 <= cfg.p_max_margin < cfg.pressure_abort - cfg.p_max, "p_max_margin",
         f"in [0, pressure_abort - p_max = {cfg.pressure_abort - cfg.p_max:g}) Pa"),
        (0 < cfg.exhaust_check_min < cfg.p_max, "exhaust_check_min", f"in (0, p_max = {cfg.p_max:g}) Pa"),
        (cfg.flex_frozen_time_max == 0 or cfg.flex_frozen_time_max > cfg.flex_frozen_time, "flex_frozen_time_max",
         f"0 (off) or > flex_frozen_time = {cfg.flex_frozen_time:g} s"),
        (cfg.period <= cfg.max_dt <= 1.0, "max_dt", f"in [1/rate_hz = {cfg.period:g}, 1] s"),
        (cfg.rate_window >= 10 * cfg.period, "rate_window", f">= 10 periods = {10 * cfg.period:g} s"),
        (cfg.savgol_window % 2 == 1 and cfg.savgol_window > cfg.savgol_polyorder, "savgol_window",
         f"odd and > savgol_polyorder = {cfg.savgol_polyorder}"),
    ]  # fmt: skip
    for ok, name, bound in checks:
        if not ok:
            return f"{name} = {getattr(cfg, name)!r} must be {bound}"
    return None


# ---------------------------------------------------------------- the TOML layout, from the fields
def _fields(cls) -> dict:
    return cls.__pydantic_fields__


def _is_section(tp) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def layout(cls, skip: dict[str, tuple[str, ...]] | None = None) -> dict[str, dict[str, tuple[str, ...]]]:
    """``table -> key -> path of the field`` (``("chamber", "volume")`` or ``("cal_v0",)``) of a file class."""
    skip = skip or {}
    out: dict[str, dict[str, tuple[str, ...]]] = {}
    for name, info in _fields(cls).items():
        if name == "source":
            continue
        if _is_section(info.annotation):
            out[name] = {k: (name, k) for k in _fields(info.annotation) if k not in skip.get(name, ())}
        else:
            extra = info.json_schema_extra or {}
            out.setdefault(extra["table"], {})[extra.get("key", name)] = (name,)
    return out


def _where_of(path: str, lay: dict) -> dict[tuple[str, ...], tuple[str, str]]:
    return {field: (table, key) for table, keys in lay.items() for key, field in keys.items()}


def _table_error(cls, doc: dict, path: str, lay: dict, sets: tuple[str, ...]) -> None:
    """Unknown tables and keys, missing tables and keys: one line naming them and the valid ones."""
    for key, value in doc.items():
        if key == "schema_version":
            continue
        where = set_origin((key,), sets, path)
        if key not in lay:
            known = ", ".join(f"[{t}]" for t in lay)
            raise StudyError(f"{where}: unknown {'table' if isinstance(value, dict) else 'key'} {key!r}; "
                             f"valid: schema_version, {known}")
        if not isinstance(value, dict):
            raise StudyError(f"{where}: {key!r} must be a table [{key}]")
        for k in value:
            if k not in lay[key]:
                raise StudyError(f"{set_origin((key, k), sets, path)} [{key}]: unknown key {k!r}; "
                                 f"valid: {', '.join(lay[key])}")
    flat = _fields(cls)
    for table, keys in lay.items():
        for key, field in keys.items():
            info = flat[field[0]] if len(field) == 1 else _fields(flat[field[0]].annotation)[field[1]]
            if key not in doc.get(table, {}) and info.is_required():
                if table not in doc:
                    raise StudyError(f"{path}: missing table [{table}]")
                raise StudyError(f"{path} [{table}]: missing key {key!r}")


def _describe(exc: ValidationError, cls, section: str | None, lay: dict, path: str, sets: tuple[str, ...]) -> str:
    """One line for a ValidationError of ``cls`` (a section's class when ``section``), located by table and key."""
    err = exc.errors(include_url=False)[0]
    loc = tuple(x for x in err["loc"] if not isinstance(x, int))
    names = _fields(cls)
    if not loc and err["type"] == "value_error":  # a check across fields names its field first
        msg = str((err.get("ctx") or {}).get("error", err["msg"]))
        head, _, rest = msg.partition(" ")
        if head not in names:
            return f"{path} [{section}]: {msg}"
        table, key = (section, head) if section else _where_of(path, lay)[(head,)]
        return f"{set_origin((table, key), sets, path)}: [{table}].{key} {rest}"
    table, key = (section, loc[0]) if section else _where_of(path, lay)[loc[:1]]
    info = names[loc[0]]
    return describe_error({**err, "loc": (table, key)}, None, set_origin((table, key), sets, path), "table",
                          lookup=lambda _loc: ({key: info}, info))


def set_origin(key: tuple, sets, source: str) -> str:
    """The ``--set`` that gave ``key`` (a twin key may be given as ``twin.<table>.<key>``), else the file."""
    return _set_origin(key, sets, source, strip="twin")


def _read(path, sets) -> tuple[dict, str, tuple[str, ...]]:
    doc = read_toml(path)
    sets = tuple(s.strip() for s in sets)
    return apply_sets(doc, [s.removeprefix("twin.") for s in sets]), str(path), sets


def _make(cls, section: str | None, kwargs: dict, lay: dict, path: str, sets: tuple[str, ...]):
    for name, info in _fields(cls).items():  # TOML arrays are tuples here
        if typing.get_origin(info.annotation) is tuple and isinstance(kwargs.get(name), list):
            kwargs[name] = tuple(kwargs[name])
    _check_magnitudes(cls, section, kwargs, lay, path, sets)
    try:
        return cls(**kwargs)
    except ValidationError as exc:
        raise StudyError(_describe(exc, cls, section, lay, path, sets)) from None


def _check_magnitudes(cls, section, kwargs: dict, lay: dict, path: str, sets: tuple[str, ...]) -> None:
    """Every number gets a range (C37): one no narrower bound is stated for must lie within +-MAGNITUDE."""
    from study.settings.engine import MAGNITUDE

    for name, info in _fields(cls).items():
        v = kwargs.get(name)
        if info.annotation in (float, int) and isinstance(v, int | float) and not isinstance(v, bool) \
                and abs(v) > MAGNITUDE:
            table, key = (section, name) if section else _where_of(path, lay)[(name,)]
            extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
            unit = f" {extra['unit']}" if extra.get("unit") else ""
            raise StudyError(f"{set_origin((table, key), sets, path)}: [{table}].{key} = {v!r} must be within "
                             f"+-{MAGNITUDE:g}{unit} ({extra.get('doc', '')})")


def load_twin(path: str | Path | None = None, sets=()) -> TwinConfig:
    """Read the twin parameters (default ``data/configs/twin.toml``) and the plant of gains.toml."""
    path = Path(path) if path else configs_dir() / "twin.toml"
    doc, where, sets = _read(path, sets)
    lay = layout(TwinConfig, skip={"mechanics": FROM_GAIN_SET})
    _table_error(TwinConfig, doc, where, lay, sets)
    plant = softsmc.load_gain_set("experiment").plant
    parts = {}
    for name, info in _fields(TwinConfig).items():
        if _is_section(info.annotation):
            kwargs = dict(doc[name])
            if name == "mechanics":
                kwargs.update({k: getattr(plant, k) for k in FROM_GAIN_SET})
            parts[name] = _make(info.annotation, name, kwargs, lay, where, sets)
    flat = {field[0]: doc[table][key] for table, keys in lay.items() for key, field in keys.items()
            if len(field) == 1 and key in doc.get(table, {})}
    return _make(TwinConfig, None, {**parts, **flat, "source": where}, lay, where, sets)


def load_experiment(path: str | Path | None = None, sets=()) -> ExperimentConfig:
    """Read the experiment settings (default ``data/configs/experiment.toml``), with ``--set`` overrides."""
    path = Path(path) if path else configs_dir() / "experiment.toml"
    doc, where, sets = _read(path, sets)
    lay = layout(ExperimentConfig)
    _table_error(ExperimentConfig, doc, where, lay, sets)
    kwargs = {field[0]: doc[table][key] for table, keys in lay.items() for key, field in keys.items()
              if key in doc.get(table, {})}
    cfg = _make(ExperimentConfig, None, {**kwargs, "source": where}, lay, where, sets)
    bad = _cross_checks(cfg)
    if bad:
        name, _, rest = bad.partition(" ")
        table, key = _where_of(where, lay)[(name,)]
        raise StudyError(f"{set_origin((table, key), sets, where)}: [{table}].{key} {rest}")
    return cfg


def split_sets(sets) -> tuple[list[str], list[str]]:
    """The experiment's ``--set``: ``twin.<table>.<key>=V`` go to twin.toml (:func:`load_twin` takes them with
    or without the ``twin.``), the rest to experiment.toml."""
    exp, twin = [], []
    for item in sets:
        (twin if item.strip().startswith("twin.") else exp).append(item.strip())
    return exp, twin
