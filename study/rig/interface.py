"""The rig interface: read sensors, command valves (or a pressure set-point), vent, close.

Every backend (``sim``, ``serial``, ``replay``) returns :class:`SensorSample` values
with the board's microsecond timestamp, the flex voltage turned into an angle by the
calibration (a callable volts -> rad) and the pressure sensor voltage turned into
gauge pressure.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass, field

from study.rig import protocol as proto
from study.rig.config import ExperimentConfig, TwinConfig
from study.rig.sensors import AngleMap, counts_to_volts, mpx_pressure


class RigError(RuntimeError):
    """A backend failure that stops the run (its ``reason`` names the stop reason)."""

    reason = "rig_error"


class LinkLost(RigError):
    """No valid sensor frame within the link timeout."""

    reason = "link_lost"


class EndOfLog(RigError):
    """A replay ran out of recorded samples."""

    reason = "end_of_log"


@dataclass(frozen=True)
class SensorSample:
    """One sensor reading.

    Attributes
    ----------
    t_us : board clock (us), unwrapped, monotonic.
    angle_rad : bend angle from the flex voltage through the calibration (rad).
    pressure_pa : gauge pressure from the MPX5500DP voltage (Pa).
    flex_v, pressure_v : raw ADC-side voltages (V).
    flags : board status bits (``protocol.FLAG_*``).
    valves : valve bits the board applied (``protocol.INFLATE | EXHAUST``).
    seq : sequence number of the frame (0 for the twin).
    truth : twin only: the true angle, velocity and chamber pressure.
    """

    t_us: int
    angle_rad: float
    pressure_pa: float
    flex_v: float
    pressure_v: float
    flags: int = 0
    valves: int = 0
    seq: int = 0
    truth: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class ValveCommand:
    """Direct valve state: inflate (supply -> chamber) and exhaust (chamber -> atmosphere)."""

    inflate: bool
    exhaust: bool

    @property
    def bits(self) -> int:
        return (proto.INFLATE if self.inflate else 0) | (proto.EXHAUST if self.exhaust else 0)


VENT = ValveCommand(inflate=False, exhaust=True)


@dataclass(frozen=True)
class PressureCommand:
    """A pressure set-point (Pa gauge) for a board-side hysteresis loop of half-width ``band_pa``."""

    setpoint_pa: float
    band_pa: float


class Conversion:
    """ADC counts -> volts -> (angle, pressure), with the electronics of twin.toml [adc], [pressure_sensor]."""

    def __init__(self, twin: TwinConfig, calibration: AngleMap) -> None:
        self.adc = twin.adc
        self.ps = twin.pressure_sensor
        self.calibration = calibration

    def sample(self, t_us: int, flex_counts: int, pres_counts: int, flags: int = 0, valves: int = 0,
               seq: int = 0, truth: dict | None = None) -> SensorSample:
        fv = counts_to_volts(flex_counts, self.adc)
        pv = counts_to_volts(pres_counts, self.adc)
        return self.from_volts(t_us, fv, pv, flags, valves, seq, truth)

    def from_volts(self, t_us, fv, pv, flags=0, valves=0, seq=0, truth=None) -> SensorSample:
        angle = float(self.calibration(fv))
        return SensorSample(int(t_us), angle, mpx_pressure(pv, self.ps), fv, pv, int(flags), int(valves),
                            int(seq), truth or {})


class Rig(abc.ABC):
    """A rig backend.

    ``paced`` is True when the backend's own clock sets the loop rate (a board streaming
    sensor frames); otherwise the loop paces itself (or runs as fast as it can).
    """

    name: str = "rig"
    paced: bool = False

    @abc.abstractmethod
    def start(self, rate_hz: float) -> None:
        """Begin a run at ``rate_hz`` (the board starts streaming, the twin resets its clock)."""

    @abc.abstractmethod
    def read(self, timeout: float) -> SensorSample:
        """The next sensor sample; raises :class:`LinkLost` after ``timeout`` seconds without one."""

    @abc.abstractmethod
    def command(self, cmd: ValveCommand | PressureCommand) -> None:
        """Send a valve state or pressure set-point."""

    @abc.abstractmethod
    def vent(self) -> None:
        """Exhaust open, inflate closed, pressure loop off."""

    @abc.abstractmethod
    def close(self) -> None:
        """Vent and release the backend; safe to call twice."""

    def counters(self) -> dict[str, int]:
        """Link statistics (CRC errors, dropped frames, ...)."""
        return {}

    @property
    def dropped_frames(self) -> int:
        """Frames dropped as corrupted (bad CRC) or malformed so far."""
        return int(self.counters().get("dropped", 0))

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_rig(spec: str, exp: ExperimentConfig, twin: TwinConfig, calibration: AngleMap, *,
             scheme: str | None = None, seed: int | None = None) -> Rig:
    """Open a backend from ``sim``, ``serial:PORT`` or ``replay:LOGDIR``."""
    from study.io import StudyError

    kind, _, arg = spec.partition(":")
    if kind == "sim":
        from study.rig.twin import SimRig

        return SimRig(twin, calibration, seed=seed)
    if kind == "serial":
        if not arg:
            raise StudyError("--rig serial needs a port, e.g. serial:/dev/ttyACM0 or serial:/dev/pts/3")
        from study.rig.serial_backend import SerialRig

        return SerialRig(arg, twin, calibration, watchdog_ms=exp.watchdog_ms)
    if kind == "replay":
        if not arg:
            raise StudyError("--rig replay needs a log folder, e.g. replay:results/experiment/logs")
        from study.rig.replay import ReplayRig

        if scheme is None:
            raise StudyError("replay needs a scheme")
        return ReplayRig(arg, scheme, twin, calibration)
    raise StudyError(f"unknown rig {spec!r}; use sim, serial:PORT or replay:LOGDIR")


def finite(*xs: float) -> bool:
    return all(math.isfinite(x) for x in xs)
