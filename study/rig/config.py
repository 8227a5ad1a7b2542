"""Twin and experiment settings: frozen dataclasses read from ``data/configs/*.toml``.

Each field's unit and source is documented in the TOML file itself
(``data/configs/twin.toml``, ``data/configs/experiment.toml``); this module only
parses and validates. Errors name the file, the table and the key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path

from softsmc.params import data_dir
from study.io import StudyError, read_toml


def configs_dir() -> Path:
    return data_dir() / "configs"


@dataclass(frozen=True)
class Mechanics:
    """Plant (36) + twin terms (A3): m (kg), L (m), kp (N m/Pa), g (m/s^2), stiffness (N m/rad),
    damping (N m s/rad), end stops q_min, q_max (rad)."""

    m: float
    L: float
    kp: float
    g: float
    full_gravity: bool
    stiffness: float
    damping: float
    q_min: float
    q_max: float


@dataclass(frozen=True)
class Chamber:
    """Pneumatic chamber and valves: volume (m^3), temperature (K), p_atm (Pa abs), p_supply (Pa gauge),
    conductances (dm^3/(s bar)), critical pressure ratio b, valve delays (s)."""

    volume: float
    temperature: float
    p_atm: float
    p_supply: float
    valve_conductance: float
    restrictor_conductance: float
    critical_ratio: float
    valve_delay_on: float
    valve_delay_off: float

    @property
    def conductance_si(self) -> float:
        """Series conductance of valve + restrictor in m^3/(s Pa) (ANR), by 1/C^3 = sum 1/C_i^3."""
        c = (self.valve_conductance ** -3 + self.restrictor_conductance ** -3) ** (-1.0 / 3.0)
        return c * 1e-3 / 1e5


@dataclass(frozen=True)
class Flex:
    """Flex sensor in a divider: r_flat, r_90, r_fixed (Ohm), v_supply (V)."""

    r_flat: float
    r_90: float
    r_fixed: float
    v_supply: float


@dataclass(frozen=True)
class PressureSensor:
    """MPX5500DP: v_supply (V), sensitivity (1/kPa), offset, p_range (Pa), time_constant (s), divider_ratio."""

    v_supply: float
    sensitivity: float
    offset: float
    p_range: float
    time_constant: float
    divider_ratio: float


@dataclass(frozen=True)
class ADC:
    """12-bit SAR ADC: bits, v_ref (V), noise_lsb (LSB rms)."""

    bits: int
    v_ref: float
    noise_lsb: float

    @property
    def full_scale(self) -> int:
        return (1 << self.bits) - 1


@dataclass(frozen=True)
class TwinConfig:
    mechanics: Mechanics
    chamber: Chamber
    flex: Flex
    pressure_sensor: PressureSensor
    adc: ADC
    dt: float
    seed: int
    source: str = ""


@dataclass(frozen=True)
class ExperimentConfig:
    """Settings of ``python -m study experiment`` (see data/configs/experiment.toml).

    The host plausibility checks (``pressure_floor_margin`` .. ``echo_grace``) are
    explained, with the derivation of each bound, in :mod:`study.rig.safety`.
    """

    gains: str
    trajectory: str
    duration: float
    schemes: tuple[str, ...]
    rate_hz: float
    z0: float
    p_max: float
    valve_mode: str
    hysteresis_band: float
    pwm_period: float
    pwm_full_scale: float
    angle_min: float
    angle_max: float
    pressure_abort: float
    volts_min: float
    volts_max: float
    crc_error_limit: int
    link_timeout: float
    watchdog_ms: int
    late_factor: float
    #: Pa: a reading more than this below 0 kPa gauge (the MPX5500DP's 0.2 V output floor) stops the run
    pressure_floor_margin: float
    #: s: a reading above p_max + p_max_margin for longer than this stops the run
    p_max_grace: float
    #: Pa: how far above p_max the hysteresis may overshoot (valve delay x filling rate) before the grace runs
    p_max_margin: float
    #: the measured pressure must move at least 1/response_safety_factor as fast as the chamber model's slowest rate
    response_safety_factor: float
    #: s of valve-open time, beyond the model's dead time, before the pressure-response check applies
    response_time: float
    #: Pa: the exhaust response is checked only above this pressure (the exhaust flow vanishes at 0 kPa)
    exhaust_check_min: float
    #: s: a bit-identical flex reading for longer than this ...
    flex_frozen_time: float
    #: Pa: ... while the pressure moves by more than this stops the run
    flex_frozen_dp: float
    #: s: a bit-identical flex reading for longer than this stops the run whatever the pressure (0: off)
    flex_frozen_time_max: float
    #: periods: the board clock running ahead of the host's by more than this (in one step) is a clock jump
    clock_step_periods: float
    #: s: the controller is never stepped with a larger dt (clamped, counted)
    max_dt: float
    #: s of host time (or rate_window x rate_hz frames, whichever fills first) over which the rate is measured
    rate_window: float
    #: relative: the stream rate and the board/host duration ratio must stay within 1 +- this
    rate_tolerance: float
    #: s: the valve echo may lag the command by the valve delay plus this
    echo_grace: float
    cal_v0: float
    cal_slope: float
    savgol_window: int
    savgol_polyorder: int
    part_seconds: float
    #: "paper": the controller's model is (36) alone (A3, the paper's situation);
    #: "twin": it also knows the twin's nominal stiffness, damping and full gravity
    controller_model: str = "paper"
    source: str = ""

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz


VALVE_MODES = ("hysteresis", "pwm", "board")
CONTROLLER_MODELS = ("paper", "twin")


def _check_keys(doc: dict, path: Path, tables: dict[str, tuple[str, ...]], optional: tuple[str, ...] = ()) -> None:
    """Refuse unknown top-level keys, unknown tables and unknown keys in every table (one line naming them)."""
    for key, value in doc.items():
        if key == "schema_version":
            continue
        if key not in tables:
            known = ", ".join(f"[{t}]" for t in tables)
            raise StudyError(f"{path}: unknown {'table' if isinstance(value, dict) else 'key'} {key!r}; "
                             f"valid: schema_version, {known}")
        if not isinstance(value, dict):
            raise StudyError(f"{path}: {key!r} must be a table [{key}]")
        for k in value:
            if k not in tables[key]:
                raise StudyError(f"{path} [{key}]: unknown key {k!r}; valid: {', '.join(tables[key])}")
    for t in tables:
        if t not in doc and t not in optional:
            raise StudyError(f"{path}: missing table [{t}]")


def _section(cls, table: dict, where: str, **extra):
    """A frozen dataclass from a TOML table: every field present and of its annotated type (int, float, bool)."""
    kwargs = dict(extra)
    for f in fields(cls):
        if f.name in kwargs or f.name == "source":
            continue
        if f.type in ("float", "int"):
            kwargs[f.name] = _number(table, f.name, where, float if f.type == "float" else int)
            continue
        if f.name not in table:
            raise StudyError(f"{where}: missing key {f.name!r}")
        if f.type == "bool" and not isinstance(table[f.name], bool):
            raise StudyError(f"{where}.{f.name} must be true or false, got {table[f.name]!r}")
        kwargs[f.name] = table[f.name]
    return cls(**kwargs)


def _number(table: dict, key: str, where: str, kind=float):
    """``table[key]`` as ``kind``; a missing key or a value of the wrong type is a one-line error."""
    if key not in table:
        raise StudyError(f"{where}: missing key {key!r}")
    v = table[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or (kind is int and not isinstance(v, int)):
        raise StudyError(f"{where}.{key} must be {'an integer' if kind is int else 'a number'}, got {v!r}")
    v = kind(v)
    if not math.isfinite(v):
        raise StudyError(f"{where}.{key} must be finite, got {v}")
    return v


_MECH_KEYS = tuple(f.name for f in fields(Mechanics) if f.name not in ("m", "L", "kp", "g"))


def load_twin(path: str | Path | None = None) -> TwinConfig:
    """Read the twin parameters (default ``data/configs/twin.toml``) and the plant of gains.toml."""
    path = Path(path) if path else configs_dir() / "twin.toml"
    doc = read_toml(path)
    from softsmc import load_gain_set

    tables = {"mechanics": _MECH_KEYS, "chamber": tuple(f.name for f in fields(Chamber)),
              "flex": tuple(f.name for f in fields(Flex)),
              "pressure_sensor": tuple(f.name for f in fields(PressureSensor)),
              "adc": tuple(f.name for f in fields(ADC)), "integration": ("dt", "seed")}
    _check_keys(doc, path, tables)
    plant = load_gain_set("experiment").plant
    mech = _section(Mechanics, doc["mechanics"], f"{path} [mechanics]", m=plant.m, L=plant.L, kp=plant.kp,
                    g=plant.g)
    where = f"{path} [integration]"
    cfg = TwinConfig(
        mechanics=mech,
        chamber=_section(Chamber, doc["chamber"], f"{path} [chamber]"),
        flex=_section(Flex, doc["flex"], f"{path} [flex]"),
        pressure_sensor=_section(PressureSensor, doc["pressure_sensor"], f"{path} [pressure_sensor]"),
        adc=_section(ADC, doc["adc"], f"{path} [adc]"),
        dt=_number(doc["integration"], "dt", where), seed=_number(doc["integration"], "seed", where, int),
        source=str(path),
    )
    for name in ("stiffness", "damping"):
        if getattr(cfg.mechanics, name) < 0:
            raise StudyError(f"{path} [mechanics].{name} must be >= 0")
    for name in ("volume", "valve_conductance", "restrictor_conductance", "p_atm"):
        if not getattr(cfg.chamber, name) > 0:
            raise StudyError(f"{path} [chamber].{name} must be > 0")
    if not 0 < cfg.chamber.critical_ratio < 1:
        raise StudyError(f"{path} [chamber].critical_ratio must be in (0, 1)")
    if not 0 < cfg.dt <= 0.002:
        raise StudyError(f"{path} [integration].dt = {cfg.dt} must be in (0, 0.002] s (1 kHz or finer)")
    return cfg


#: experiment.toml: table -> key -> (ExperimentConfig field, type); [controller] is optional
_EXPERIMENT_KEYS: dict[str, dict[str, tuple[str, type]]] = {
    "run": {"gains": ("gains", str), "trajectory": ("trajectory", str), "duration": ("duration", float),
            "schemes": ("schemes", tuple), "rate_hz": ("rate_hz", float), "z0": ("z0", float)},
    "controller": {"model": ("controller_model", str)},
    "pressure": {k: (k, str if k == "valve_mode" else float)
                 for k in ("p_max", "valve_mode", "hysteresis_band", "pwm_period", "pwm_full_scale")},
    "safety": {k: (k, int if k in ("crc_error_limit", "watchdog_ms") else float)
               for k in ("angle_min", "angle_max", "pressure_abort", "volts_min", "volts_max", "crc_error_limit",
                         "link_timeout", "watchdog_ms", "late_factor", "pressure_floor_margin", "p_max_grace",
                         "p_max_margin", "response_safety_factor", "response_time", "exhaust_check_min",
                         "flex_frozen_time", "flex_frozen_dp", "flex_frozen_time_max", "clock_step_periods",
                         "max_dt", "rate_window", "rate_tolerance", "echo_grace")},
    "calibration": {"v0": ("cal_v0", float), "slope": ("cal_slope", float)},
    "analysis": {"savgol_window": ("savgol_window", int), "savgol_polyorder": ("savgol_polyorder", int)},
    "logging": {"part_seconds": ("part_seconds", float)},
}


def load_experiment(path: str | Path | None = None) -> ExperimentConfig:
    """Read the experiment settings (default ``data/configs/experiment.toml``)."""
    path = Path(path) if path else configs_dir() / "experiment.toml"
    doc = read_toml(path)
    _check_keys(doc, path, {t: tuple(keys) for t, keys in _EXPERIMENT_KEYS.items()}, optional=("controller",))
    kwargs: dict = {}
    for table, keys in _EXPERIMENT_KEYS.items():
        sec = doc.get(table, {})
        where = f"{path} [{table}]"
        for key, (name, kind) in keys.items():
            if kind in (float, int):
                kwargs[name] = _number(sec, key, where, kind)
                continue
            if key not in sec:
                if table == "controller":
                    continue  # default "paper"
                raise StudyError(f"{where}: missing key {key!r}")
            v = sec[key]
            if kind is str and not isinstance(v, str):
                raise StudyError(f"{where}.{key} must be a string, got {v!r}")
            if kind is tuple:
                if not isinstance(v, list) or not all(isinstance(x, str) for x in v) or not v:
                    raise StudyError(f"{where}.{key} must be a non-empty list of names, got {v!r}")
                v = tuple(v)
            kwargs[name] = v
    cfg = ExperimentConfig(**kwargs, source=str(path))
    _validate_experiment(cfg, path)
    return cfg


def _validate_experiment(cfg: ExperimentConfig, path: Path) -> None:
    """Every bound a setting must respect; the error names the table, the key and the bound."""

    def need(ok: bool, table: str, key: str, bound: str) -> None:
        if not ok:
            name = _EXPERIMENT_KEYS[table][key][0]
            raise StudyError(f"{path} [{table}].{key} = {getattr(cfg, name)!r} must be {bound}")

    need(cfg.controller_model in CONTROLLER_MODELS, "controller", "model", f"one of {list(CONTROLLER_MODELS)}")
    need(cfg.valve_mode in VALVE_MODES, "pressure", "valve_mode", f"one of {list(VALVE_MODES)}")
    need(cfg.p_max > 0, "pressure", "p_max", "> 0 Pa")
    need(1.0 <= cfg.rate_hz <= 5000.0, "run", "rate_hz", "in [1, 5000] Hz")
    need(cfg.duration > 0, "run", "duration", "> 0 s")
    need(cfg.hysteresis_band >= 0, "pressure", "hysteresis_band", ">= 0 Pa")
    need(cfg.pwm_period > 0, "pressure", "pwm_period", "> 0 s")
    need(cfg.pwm_full_scale > 0, "pressure", "pwm_full_scale", "> 0 Pa")
    need(cfg.angle_min < cfg.angle_max, "safety", "angle_max", f"> angle_min = {cfg.angle_min} rad")
    need(cfg.volts_min < cfg.volts_max, "safety", "volts_max", f"> volts_min = {cfg.volts_min} V")
    need(cfg.pressure_abort > cfg.p_max, "safety", "pressure_abort", f"> [pressure].p_max = {cfg.p_max} Pa")
    need(cfg.crc_error_limit >= 0, "safety", "crc_error_limit", ">= 0")
    need(cfg.link_timeout > 0, "safety", "link_timeout", "> 0 s")
    need(1 <= cfg.watchdog_ms <= 0xFFFF, "safety", "watchdog_ms", "in [1, 65535] ms (a v2 board refuses 0)")
    need(cfg.late_factor >= 1, "safety", "late_factor", ">= 1")
    need(cfg.pressure_floor_margin >= 0, "safety", "pressure_floor_margin", ">= 0 Pa")
    need(cfg.p_max_grace >= 0, "safety", "p_max_grace", ">= 0 s")
    need(0 <= cfg.p_max_margin < cfg.pressure_abort - cfg.p_max, "safety", "p_max_margin",
         f"in [0, pressure_abort - p_max = {cfg.pressure_abort - cfg.p_max:g}) Pa")
    need(cfg.response_safety_factor >= 1, "safety", "response_safety_factor", ">= 1")
    need(cfg.response_time > 0, "safety", "response_time", "> 0 s")
    need(0 < cfg.exhaust_check_min < cfg.p_max, "safety", "exhaust_check_min", f"in (0, p_max = {cfg.p_max:g}) Pa")
    need(cfg.flex_frozen_time > 0, "safety", "flex_frozen_time", "> 0 s")
    need(cfg.flex_frozen_dp > 0, "safety", "flex_frozen_dp", "> 0 Pa")
    need(cfg.flex_frozen_time_max == 0 or cfg.flex_frozen_time_max > cfg.flex_frozen_time, "safety",
         "flex_frozen_time_max", f"0 (off) or > flex_frozen_time = {cfg.flex_frozen_time:g} s")
    need(cfg.clock_step_periods >= 1, "safety", "clock_step_periods", ">= 1 period")
    need(cfg.period <= cfg.max_dt <= 1.0, "safety", "max_dt", f"in [1/rate_hz = {cfg.period:g}, 1] s")
    need(cfg.rate_window >= 10 * cfg.period, "safety", "rate_window", f">= 10 periods = {10 * cfg.period:g} s")
    need(0 < cfg.rate_tolerance < 1, "safety", "rate_tolerance", "in (0, 1)")
    need(cfg.echo_grace >= 0, "safety", "echo_grace", ">= 0 s")
    need(cfg.savgol_window % 2 == 1 and cfg.savgol_window > cfg.savgol_polyorder, "analysis", "savgol_window",
         f"odd and > savgol_polyorder = {cfg.savgol_polyorder}")
    need(cfg.part_seconds > 0, "logging", "part_seconds", "> 0 s")
