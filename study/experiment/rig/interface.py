"""The rig interface: read sensors, command valves (or a pressure set-point), vent, close.

Every backend (``sim``, ``serial``, ``replay``; opened by name with
:func:`study.experiment.rig.factory.open_rig`) returns :class:`SensorSample` values
with the board's microsecond timestamp, the flex voltage turned into an angle by the
calibration (a callable volts -> rad) and the pressure sensor voltage turned into
gauge pressure, plus the raw facts a host-side safety monitor needs.

How the host's safety monitor uses it (protocol v2, docs/protocol.md)
---------------------------------------------------------------------
``rig.start(rate_hz)``
    serial: sends START (version 2, a fresh session id, rate, watchdog, p_max,
    p_abort) and waits up to ``ack_timeout`` (1 s) for the matching START_ACK;
    everything received before it is discarded. Raises :class:`StartError`
    subclasses (they are both :class:`RigError` and :class:`study.common.io.StudyError`):
    :class:`ProtocolMismatch` (board speaks another version), :class:`StartTimeout`
    (no acknowledgement), :class:`StartRefused` (the board refused or changed the
    limits). ``rig.session`` is the session id afterwards.
``rig.read(timeout) -> SensorSample``
    the newest SENSOR frame of the session (older ones that piled up are skipped,
    but still checked: their anomalies are attached to the returned sample). Raises
    :class:`LinkLost` after ``timeout`` s without one.
``SensorSample`` fields for checks
    ``t_us`` (unwrapped board clock: only a true 2**32 wrap is absorbed; a backstep or
    a jump shows in it), ``t_raw_us``, ``clock`` (``protocol.CLOCK_*`` kind of this
    frame's step), ``t_host`` (``time.perf_counter()`` when its bytes arrived; NaN
    for sim/replay: no host-time checks there), ``seq``, ``session``, ``ack_seq``
    (last host SEQ the board acted on), ``flags`` (``protocol.FLAG_*``: VENTED,
    WATCHDOG, OVERPRESSURE, HOST_VENT, CLAMPED, ...), ``valves`` (bits the board
    drives), ``payload`` (raw SENSOR payload), ``frames`` (SENSOR frames of the
    session received since the previous sample, >= 1: >1 means some were skipped),
    ``anomalies`` (``protocol.Anomaly`` tuple: ``seq_gap``, ``seq_backward``,
    ``seq_repeat``, ``seq_changed``, ``clock_backward``, ``clock_jump`` found in
    any frame since the previous sample), ``flex_v``/``pressure_v`` (raw volts).
``rig.command(cmd)``, ``rig.last_command_seq``
    the SEQ of the last command frame sent (compare with ``ack_seq``: the echo in
    ``valves`` reflects the commands up to ``ack_seq``; sim acknowledges at once).
``rig.ack`` (serial)
    the ``protocol.StartAck`` the board answered (version, status, session, rate_hz,
    watchdog_ms, p_max_pa, p_abort_pa): what the board runs with.
``rig.vent() -> bool``
    sends VENT and waits up to ``vent_timeout`` (0.2 s) for a board frame with
    VENTED set and ``ack_seq`` >= the VENT's SEQ; returns and stores
    ``rig.vent_acknowledged`` (True only then; None for replay: no actuator).
``rig.close()``
    vent (if not yet acknowledged), STOP, release; safe to call twice.
``rig.counters()``
    link statistics; serial adds ``pre_ack_frames``, ``foreign_frames`` and the
    :class:`protocol.StreamTracker` counts.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass, field

from study.common.io import StudyError
from study.experiment.rig import protocol as proto
from study.experiment.rig.sensors import AngleMap, counts_to_volts, mpx_pressure
from study.settings.experiment import TwinConfig


class RigError(RuntimeError):
    """A backend failure that stops the run (its ``reason`` names the stop reason)."""

    reason = "rig_error"


class LinkLost(RigError):
    """No valid sensor frame within the link timeout."""

    reason = "link_lost"


class StartError(RigError, StudyError):
    """The board did not start a session (raised by :meth:`Rig.start`; also a StudyError: a clean exit 2)."""

    reason = "start_failed"


class ProtocolMismatch(StartError):
    """The board speaks another protocol version than the host."""

    reason = "protocol_version"


class StartTimeout(StartError):
    """No START_ACK for our session within the acknowledgement timeout."""

    reason = "start_timeout"


class StartRefused(StartError):
    """The board refused START (status LIMITS) or acknowledged other values than requested."""

    reason = "start_refused"


class PressureOffset(StartError):
    """The zero check after START (valves vented, no command yet) found the pressure sensor off zero (v2.1)."""

    reason = "pressure_offset"


class EndOfLog(RigError):
    """A replay ran out of recorded samples."""

    reason = "end_of_log"


@dataclass(frozen=True)
class SensorSample:
    """One sensor reading.

    Attributes
    ----------
    t_us : board clock (us), unwrapped: only a true 2**32 wrap is absorbed, any other
        backward step or jump passes through (see ``clock``).
    angle_rad : bend angle from the flex voltage through the calibration (rad).
    pressure_pa : gauge pressure from the MPX5500DP voltage (Pa).
    flex_v, pressure_v : raw ADC-side voltages (V).
    flags : board status bits (``protocol.FLAG_*``).
    valves : valve bits the board drives (``protocol.INFLATE | EXHAUST``): the valve echo.
    seq : sequence number of the frame (sim: tick count, replay: row index, both mod 65536).
    truth : twin only: the true angle, velocity and chamber pressure.
    ack_seq : SEQ of the last valid host frame the board acted on (serial; sim/replay: 0).
    session : session id the frame belongs to (serial; 0 otherwise).
    t_host : ``time.perf_counter()`` (s) when the frame's bytes arrived; NaN without a board.
    t_raw_us : the frame's T_US field as sent (uint32).
    clock : ``protocol.CLOCK_*`` kind of the step from the previous SENSOR frame.
    payload : the raw SENSOR payload (to tell a duplicate from a repeated SEQ with new data).
    frames : SENSOR frames of the session received since the previous sample (>= 1).
    anomalies : ``protocol.Anomaly`` items found in any board frame since the previous sample.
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
    ack_seq: int = 0
    session: int = 0
    t_host: float = math.nan
    t_raw_us: int = 0
    clock: str = proto.CLOCK_OK
    payload: bytes = b""
    frames: int = 1
    anomalies: tuple[proto.Anomaly, ...] = ()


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
               seq: int = 0, truth: dict | None = None, **extra) -> SensorSample:
        """A sample from ADC counts; ``extra`` sets the other :class:`SensorSample` fields."""
        fv = counts_to_volts(flex_counts, self.adc)
        pv = counts_to_volts(pres_counts, self.adc)
        return self.from_volts(t_us, fv, pv, flags, valves, seq, truth, **extra)

    def from_volts(self, t_us, fv, pv, flags=0, valves=0, seq=0, truth=None, **extra) -> SensorSample:
        angle = float(self.calibration(fv))
        extra.setdefault("t_raw_us", int(t_us) & 0xFFFFFFFF)
        return SensorSample(int(t_us), angle, mpx_pressure(pv, self.ps), fv, pv, int(flags), int(valves),
                            int(seq) & 0xFFFF, truth or {}, **extra)


class Rig(abc.ABC):
    """A rig backend.

    ``paced`` is True when the backend's own clock sets the loop rate (a board streaming
    sensor frames); otherwise the loop paces itself (or runs as fast as it can).
    """

    name: str = "rig"
    paced: bool = False
    #: True once the board confirmed the last vent (False before; None: no actuator, e.g. replay)
    vent_acknowledged: bool | None = False
    #: session id of the running session (serial; 0 otherwise)
    session: int = 0
    #: SEQ of the last command frame sent (compare with SensorSample.ack_seq); None before the first
    last_command_seq: int | None = None

    @abc.abstractmethod
    def start(self, rate_hz: float) -> None:
        """Begin a run at ``rate_hz`` (the board starts streaming, the twin resets its clock).

        Raises :class:`StartError` when the board does not acknowledge the session.
        """

    @abc.abstractmethod
    def read(self, timeout: float) -> SensorSample:
        """The next sensor sample; raises :class:`LinkLost` after ``timeout`` seconds without one."""

    @abc.abstractmethod
    def command(self, cmd: ValveCommand | PressureCommand) -> None:
        """Send a valve state or pressure set-point."""

    @abc.abstractmethod
    def vent(self) -> bool | None:
        """Exhaust open, inflate closed, pressure loop off, latched; returns :attr:`vent_acknowledged`.

        Never raises on a dead link (the board's watchdog vents then).
        """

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


def finite(*xs: float) -> bool:
    return all(math.isfinite(x) for x in xs)
