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
    """Settings of ``python -m study experiment`` (see data/configs/experiment.toml)."""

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


def _section(cls, table: dict, where: str, **extra):
    kwargs = dict(extra)
    for f in fields(cls):
        if f.name in kwargs or f.name == "source":
            continue
        if f.name not in table:
            raise StudyError(f"{where}: missing key {f.name!r}")
        kwargs[f.name] = table[f.name]
    for k, v in kwargs.items():
        if isinstance(v, float) and not math.isfinite(v):
            raise StudyError(f"{where}.{k} must be finite, got {v}")
    return cls(**kwargs)


def load_twin(path: str | Path | None = None) -> TwinConfig:
    """Read the twin parameters (default ``data/configs/twin.toml``) and the plant of gains.toml."""
    path = Path(path) if path else configs_dir() / "twin.toml"
    doc = read_toml(path)
    from softsmc import load_gain_set

    plant = load_gain_set("experiment").plant
    try:
        mech = _section(Mechanics, doc["mechanics"], f"{path} [mechanics]", m=plant.m, L=plant.L,
                        kp=plant.kp, g=plant.g)
        cfg = TwinConfig(
            mechanics=mech,
            chamber=_section(Chamber, doc["chamber"], f"{path} [chamber]"),
            flex=_section(Flex, doc["flex"], f"{path} [flex]"),
            pressure_sensor=_section(PressureSensor, doc["pressure_sensor"], f"{path} [pressure_sensor]"),
            adc=_section(ADC, doc["adc"], f"{path} [adc]"),
            dt=float(doc["integration"]["dt"]), seed=int(doc["integration"]["seed"]), source=str(path),
        )
    except KeyError as exc:
        raise StudyError(f"{path}: missing table [{exc.args[0]}]") from None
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


def load_experiment(path: str | Path | None = None) -> ExperimentConfig:
    """Read the experiment settings (default ``data/configs/experiment.toml``)."""
    path = Path(path) if path else configs_dir() / "experiment.toml"
    doc = read_toml(path)
    try:
        run, pr, sf, cal = doc["run"], doc["pressure"], doc["safety"], doc["calibration"]
        an, lg = doc["analysis"], doc["logging"]
        cfg = ExperimentConfig(
            gains=run["gains"], trajectory=run["trajectory"], duration=float(run["duration"]),
            schemes=tuple(run["schemes"]), rate_hz=float(run["rate_hz"]), z0=float(run["z0"]),
            p_max=float(pr["p_max"]), valve_mode=pr["valve_mode"], hysteresis_band=float(pr["hysteresis_band"]),
            pwm_period=float(pr["pwm_period"]), pwm_full_scale=float(pr["pwm_full_scale"]),
            angle_min=float(sf["angle_min"]), angle_max=float(sf["angle_max"]),
            pressure_abort=float(sf["pressure_abort"]), volts_min=float(sf["volts_min"]),
            volts_max=float(sf["volts_max"]), crc_error_limit=int(sf["crc_error_limit"]),
            link_timeout=float(sf["link_timeout"]), watchdog_ms=int(sf["watchdog_ms"]),
            late_factor=float(sf["late_factor"]), cal_v0=float(cal["v0"]), cal_slope=float(cal["slope"]),
            savgol_window=int(an["savgol_window"]), savgol_polyorder=int(an["savgol_polyorder"]),
            part_seconds=float(lg["part_seconds"]),
            controller_model=str(doc.get("controller", {}).get("model", "paper")), source=str(path),
        )
    except KeyError as exc:
        raise StudyError(f"{path}: missing key or table {exc.args[0]!r}") from None
    if cfg.controller_model not in CONTROLLER_MODELS:
        raise StudyError(f"{path} [controller].model = {cfg.controller_model!r}; valid: {list(CONTROLLER_MODELS)}")
    if cfg.valve_mode not in VALVE_MODES:
        raise StudyError(f"{path} [pressure].valve_mode = {cfg.valve_mode!r}; valid: {list(VALVE_MODES)}")
    if not cfg.p_max > 0:
        raise StudyError(f"{path} [pressure].p_max must be > 0")
    if not 1.0 <= cfg.rate_hz <= 5000.0:
        raise StudyError(f"{path} [run].rate_hz = {cfg.rate_hz} must be in [1, 5000]")
    if cfg.savgol_window % 2 == 0 or cfg.savgol_window <= cfg.savgol_polyorder:
        raise StudyError(f"{path} [analysis].savgol_window must be odd and > savgol_polyorder")
    return cfg
