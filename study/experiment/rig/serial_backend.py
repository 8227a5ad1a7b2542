"""The ``serial`` backend: a board (or the pty firmware emulator) over pyserial, protocol v2.

Session: :meth:`SerialRig.start` sends START (version, a fresh session id, rate,
watchdog, p_max, p_abort) and waits up to ``ack_timeout`` for the START_ACK of that
session; every byte before it is discarded (a board left streaming by a dead
session, a BOOT event, STATUS frames). After the ack only frames of the session
count; frames of another session are ignored and counted (``foreign_frames``).

The board paces the loop: it streams SENSOR frames at the rate sent in START, and
:meth:`SerialRig.read` returns the newest valid one. Older ones that piled up are
counted as skipped, but every frame goes through the :class:`protocol.StreamTracker`
(SEQ continuity, repeated SEQ with new data, clock steps; only a true 2**32 wrap is
absorbed), and what it finds is attached to the returned sample as ``anomalies``.
Corrupted or truncated frames are dropped by the decoder and counted per run
(``dropped``: since the session's START_ACK; before it: ``pre_ack_dropped``); the loop
stops when their number exceeds the limit.
"""

from __future__ import annotations

import secrets
import time

import serial

from study.common.io import StudyError
from study.experiment.rig import protocol as proto
from study.experiment.rig.interface import (
    Conversion,
    LinkLost,
    PressureCommand,
    PressureOffset,
    ProtocolMismatch,
    Rig,
    SensorSample,
    StartRefused,
    StartTimeout,
    ValveCommand,
)
from study.experiment.rig.sensors import AngleMap, counts_to_volts, mpx_pressure, pressure_counts_at_or_above
from study.settings.experiment import TwinConfig

BAUDRATE = 921600  # ignored by a pty and by USB CDC boards; set it for a real UART
T = proto.FrameType


def newer_or_equal(a: int, b: int) -> bool:
    """``a`` is ``b`` or later in uint16 sequence order (within half the range)."""
    return ((a - b) & 0xFFFF) < 0x8000


class SerialRig(Rig):
    """A v2 board on ``port``.

    Parameters
    ----------
    watchdog_ms : board watchdog period sent in START (ms, 1..65535; a v2 board refuses 0).
    p_max_pa : PRESSURE set-point ceiling the board enforces (Pa gauge).
    p_abort_pa : the board vents and latches when its measured pressure reaches this (Pa gauge).
    ack_timeout : s to wait for START_ACK.
    vent_timeout : s :meth:`vent` waits for the board to confirm the vent.
    max_clock_step_us : largest board clock step still "ok" and largest step accepted as a wrap.
    zero_check : v2.1: after START_ACK, while the board still drives the vented valves (no command yet), wait
        until ``zero_samples`` consecutive readings are within ``zero_tolerance_pa`` of 0 kPa [12.5 kPa: the
        MPX5500DP's +-2.5 % VFSS accuracy], at most ``zero_timeout`` s (a chamber still exhausting settles);
        else :class:`PressureOffset` before anything is inflated. Those samples are consumed (SEQ continues).
    """

    name = "serial"
    paced = True

    def __init__(self, port: str, cfg: TwinConfig, calibration: AngleMap, *, watchdog_ms: int, p_max_pa: float,
                 p_abort_pa: float, baudrate: int = BAUDRATE, ack_timeout: float = 1.0, vent_timeout: float = 0.2,
                 max_clock_step_us: int = proto.MAX_CLOCK_STEP_US, zero_check: bool = True,
                 zero_tolerance_pa: float = 12_500.0, zero_samples: int = 10, zero_timeout: float = 1.0) -> None:
        if not 0 < p_max_pa <= p_abort_pa < 2**32:
            raise StudyError(f"serial rig: need 0 < p_max ({p_max_pa} Pa) <= p_abort ({p_abort_pa} Pa)")
        if not 0 < int(watchdog_ms) <= 0xFFFF:
            raise StudyError(f"serial rig: watchdog_ms = {watchdog_ms} must be in 1..65535 (a v2 board refuses 0)")
        try:
            self.ser = serial.Serial(port, baudrate=baudrate, timeout=0.0, write_timeout=0.5)
        except (serial.SerialException, OSError) as exc:
            raise StudyError(f"cannot open serial port {port}: {exc}") from None
        self.port = port
        self.zero_check, self.zero_tolerance_pa = bool(zero_check), float(zero_tolerance_pa)
        self.zero_samples, self.zero_timeout = max(1, int(zero_samples)), float(zero_timeout)
        self.conv = Conversion(cfg, calibration)
        self.watchdog_ms = int(watchdog_ms)
        self.p_max_pa = int(round(p_max_pa))
        self.p_abort_pa = int(round(p_abort_pa))
        self.ack_timeout = float(ack_timeout)
        self.vent_timeout = float(vent_timeout)
        self.max_clock_step_us = int(max_clock_step_us)
        self.decoder = proto.Decoder()
        self.tracker = proto.StreamTracker(self.max_clock_step_us)
        self.seq = 0
        self.session = 0
        self.started = False
        self.ack: proto.StartAck | None = None
        self.last_command_seq: int | None = None
        self.vent_seq: int | None = None
        self.vent_acknowledged = False
        #: who vented, as the board's flags say once it has seen the VENT: "host" (acknowledged), "watchdog",
        #: "overpressure", "board" (its own reason; the VENT was ignored), None (no confirmation)
        self.vented_by: str | None = None
        #: v2.1: (c_abort, c_max) of the board's EVENT LIMITS: the readings it trips p_abort at and p_max is
        self.board_limits_counts: tuple[int, int] | None = None
        self.skipped = 0
        self.pre_ack_frames = 0
        self.foreign_frames = 0
        self.events: list[tuple[int, int]] = []
        self._pending: list[tuple[proto.Frame, float]] = []  # frames read but not yet consumed
        self._anomalies: list[proto.Anomaly] = []
        self._n_sensor = 0  # SENSOR frames of the session since the last sample
        self._dropped_before_ack = 0
        self._closed = False
        self._t0 = time.monotonic()

    # ------------------------------------------------------------ output
    def _send(self, ftype, *values) -> int:
        t_us = int((time.monotonic() - self._t0) * 1e6)
        seq = self.seq
        frame = proto.encode(ftype, seq, t_us, *values)
        self.seq = (self.seq + 1) & 0xFFFF
        try:
            self.ser.write(frame)
        except (serial.SerialException, OSError) as exc:
            raise LinkLost(f"write to {self.port} failed: {exc}") from None
        return seq

    def start(self, rate_hz: float) -> None:
        """START and wait for its START_ACK; see the module docstring. Raises a :class:`StartError`."""
        rate = int(round(rate_hz))
        old = self.session
        while self.session in (0, old):
            self.session = secrets.randbelow(0xFFFF) + 1
        self.decoder = proto.Decoder()  # link counters are per run
        self._dropped_before_ack = 0
        self.tracker = proto.StreamTracker(self.max_clock_step_us)
        self._pending.clear()
        self._anomalies.clear()
        self._n_sensor = 0
        self.events.clear()
        self.skipped = self.pre_ack_frames = self.foreign_frames = 0
        self.started = False
        self.vent_seq, self.vent_acknowledged, self.vented_by = None, False, None
        self.board_limits_counts = None
        self.last_command_seq = None
        try:
            self.ser.reset_input_buffer()
        except (serial.SerialException, OSError) as exc:
            raise LinkLost(f"{self.port}: {exc}") from None
        self.seq = 0  # START is host SEQ 0 (docs/protocol.md)
        request = (rate, self.watchdog_ms, self.p_max_pa, self.p_abort_pa)
        self._send(T.START, proto.PROTOCOL_VERSION, 0, self.session, *request)
        deadline = time.perf_counter() + self.ack_timeout
        while True:
            frames = self._receive(max(0.0, deadline - time.perf_counter()))
            for i, (f, _t_host) in enumerate(frames):
                if f.type != T.START_ACK or f.session != self.session:
                    self.pre_ack_frames += 1
                    continue
                version, status, _, *echo = f.fields()
                if version != proto.PROTOCOL_VERSION or status == proto.AckStatus.VERSION:
                    raise ProtocolMismatch(f"the board on {self.port} speaks protocol v{proto.version_name(version)}; "
                                           f"this host speaks v{proto.version_name(proto.PROTOCOL_VERSION)}")
                if status != proto.AckStatus.OK:
                    raise StartRefused(f"the board on {self.port} refused START (status {status}): "
                                       f"asked rate {rate} Hz, watchdog {self.watchdog_ms} ms, p_max "
                                       f"{self.p_max_pa} Pa, p_abort {self.p_abort_pa} Pa; its bounds {tuple(echo)}")
                if tuple(echo) != request:
                    raise StartRefused(f"the board on {self.port} acknowledged (rate, watchdog_ms, p_max, p_abort) = "
                                       f"{tuple(echo)}, not the requested {request}")
                self.ack = proto.StartAck(*f.fields())
                self.started = True
                self._dropped_before_ack = self.decoder.dropped  # garbage of a dead session is not this run's
                self.tracker.frame(f)  # START_ACK is board SEQ 0 of the session
                self._pending = frames[i + 1:]
                self._check_limits(deadline)
                if self.zero_check:
                    self._check_zero()
                return
            if time.perf_counter() >= deadline:
                raise StartTimeout(f"no START_ACK from {self.port} within {self.ack_timeout:g} s "
                                   f"(session {self.session}; {self.pre_ack_frames} other frames seen): the board is "
                                   f"silent or speaks another protocol version (this host speaks "
                                   f"v{proto.version_name(proto.PROTOCOL_VERSION)})")

    def _check_limits(self, deadline: float) -> None:
        """v2.1: the board's EVENT LIMITS (SEQ 1, right after the ack) names the reading it trips p_abort at; it
        must be this host's, within one count, or the two enforce different p_abort (docs/protocol.md, item 5)."""
        pend, self._pending = list(self._pending), []
        while True:
            for f, _t in pend:
                if f.type == T.EVENT and f.session == self.session and f.fields()[1] == proto.Event.LIMITS:
                    self._pending = pend
                    value = f.fields()[2]
                    c_board = value & 0xFFFF
                    adc, ps = self.conv.adc, self.conv.ps
                    c_host = pressure_counts_at_or_above(self.p_abort_pa, adc, ps)
                    if abs(c_board - c_host) > 1:
                        p_board = mpx_pressure(counts_to_volts(c_board, adc), ps)
                        raise StartRefused(
                            f"the board on {self.port} trips p_abort at reading {c_board}, which this host's "
                            f"[adc]/[pressure_sensor] read as {p_board / 1e3:.2f} kPa; this host puts p_abort "
                            f"{self.p_abort_pa / 1e3:.2f} kPa at reading {c_host}: their pressure conversions differ")
                    self.board_limits_counts = (c_board, value >> 16)
                    return
            left = deadline - time.perf_counter()
            if left <= 0:
                self._pending = pend
                raise StartRefused(f"the board on {self.port} acknowledged START but sent no EVENT LIMITS "
                                   f"(protocol v2.1: the readings it enforces p_abort and p_max at)")
            pend += self._receive(left)

    def _check_zero(self) -> None:
        """The zero check of the pressure sensor (see the class docstring); raises :class:`PressureOffset`."""
        deadline = time.perf_counter() + self.zero_timeout
        recent: list[float] = []
        while True:
            s = self.read(max(0.05, deadline - time.perf_counter()))
            recent = (recent + [s.pressure_pa])[-self.zero_samples:]
            worst = max(recent, key=abs)
            if len(recent) == self.zero_samples and abs(worst) <= self.zero_tolerance_pa:
                return
            if time.perf_counter() >= deadline:
                raise PressureOffset(f"zero check on {self.port}: the pressure sensor reads {worst / 1e3:.1f} kPa "
                                     f"with the valves vented (allowed +-{self.zero_tolerance_pa / 1e3:.1f} kPa over "
                                     f"{self.zero_samples} samples within {self.zero_timeout:g} s): a sensor offset; "
                                     f"refusing to run")
            self.heartbeat()  # nothing commanded yet: keep the watchdog fed

    def heartbeat(self) -> None:
        self._send(T.HEARTBEAT)

    def command(self, cmd) -> None:
        if isinstance(cmd, ValveCommand):
            self.last_command_seq = self._send(T.VALVES, cmd.bits)
        elif isinstance(cmd, PressureCommand):
            sp = int(round(min(max(cmd.setpoint_pa, 0.0), 0xFFFFFFFF)))
            band = int(round(min(max(cmd.band_pa, 0.0), 0xFFFF)))
            self.last_command_seq = self._send(T.PRESSURE, sp, band)
        else:
            raise TypeError(f"unknown command {cmd!r}")

    def vent(self) -> bool:
        """Send VENT and wait up to ``vent_timeout`` for the board to confirm it; never raises."""
        try:
            self.vent_seq = self._send(T.VENT)
        except LinkLost:
            return self.vent_acknowledged  # nothing more the host can do; the board's watchdog vents
        self.vent_acknowledged = False
        deadline = time.perf_counter() + self.vent_timeout
        while not self.vent_acknowledged and self.started:
            left = deadline - time.perf_counter()
            if left <= 0:
                break
            try:
                self._consume(self._receive(left))
            except LinkLost:
                break
        return self.vent_acknowledged

    # ------------------------------------------------------------ input
    def _receive(self, timeout: float) -> list[tuple[proto.Frame, float]]:
        """Frames decoded within ``timeout`` (returns as soon as at least one arrived), each with its t_host."""
        if self._pending:
            out, self._pending = self._pending, []
            return out
        deadline = time.perf_counter() + timeout
        while True:
            try:
                waiting = self.ser.in_waiting
                if waiting:
                    data = self.ser.read(waiting)
                else:
                    remaining = deadline - time.perf_counter()
                    if remaining <= 0:
                        return []
                    self.ser.timeout = min(remaining, 0.01)
                    data = self.ser.read(1)
            except (serial.SerialException, OSError) as exc:
                raise LinkLost(f"read from {self.port} failed: {exc}") from None
            t_host = time.perf_counter()
            frames = self.decoder.feed(data)
            if frames:
                return [(f, t_host) for f in frames]

    def _consume(self, frames) -> tuple[proto.Frame, float, int] | None:
        """Session filtering and tracking; the newest SENSOR (frame, t_host, unwrapped t_us), if any."""
        newest = None
        for f, t_host in frames:
            if f.type == T.START_ACK or f.session != self.session:
                self.foreign_frames += 1  # another session, a STATUS of an idle board, a stray ack
                continue
            self._anomalies += self.tracker.frame(f)
            if f.type == T.EVENT:
                self.events.append(f.fields()[1:])
            elif f.type == T.SENSOR:
                if newest is not None:
                    self.skipped += 1
                newest = (f, t_host, self.tracker.t_us, self.tracker.clock)
                self._n_sensor += 1
                _, _, _, _, flags, ack = f.fields()
                if (self.vent_seq is not None and flags & proto.FLAG_VENTED
                        and newer_or_equal(ack, self.vent_seq)):
                    # v2.1: acknowledged only when the board says a host VENT/STOP reached it (HOST_VENT); a latch
                    # of its own (a watchdog after an ignored VENT) is named as such, never as an acknowledgement
                    if flags & proto.FLAG_HOST_VENT:
                        self.vent_acknowledged, self.vented_by = True, "host"
                    elif not self.vent_acknowledged:
                        self.vented_by = ("watchdog" if flags & proto.FLAG_WATCHDOG else
                                          "overpressure" if flags & proto.FLAG_OVERPRESSURE else "board")
        return newest

    def read(self, timeout: float) -> SensorSample:
        if not self.started:
            # no session: nothing the board sends can be ours
            raise LinkLost(f"no session on {self.port}: start() was not called or failed")
        deadline = time.perf_counter() + timeout
        newest = None
        while True:
            got = self._consume(self._receive(0.0 if newest is not None else deadline - time.perf_counter()))
            if got is not None:
                newest = got
                continue
            if newest is not None:
                break
            if time.perf_counter() >= deadline:
                raise LinkLost(f"no sensor frame from {self.port} for {timeout * 1e3:.0f} ms")
        f, t_host, t_us, clock = newest
        _session, fc, pc, valves, flags, ack = f.fields()
        anomalies, self._anomalies = tuple(self._anomalies), []
        frames, self._n_sensor = self._n_sensor, 0
        return self.conv.sample(t_us, fc, pc, flags, valves, f.seq, None, ack_seq=ack, session=self.session,
                                t_host=t_host, t_raw_us=f.t_us, clock=clock, payload=f.payload, frames=frames,
                                anomalies=anomalies)

    def counters(self) -> dict[str, int]:
        c = self.decoder.counters()
        # SEQ statistics of the session only (the decoder's span pre-ack frames too)
        tc = self.tracker.counts
        c["seq_gaps"] = tc["missing_frames"]
        c["seq_repeats"] = tc["seq_backward"] + tc["seq_repeat"] + tc["seq_changed"]
        # CRC failures + malformed headers since the session's START_ACK (the run's; before it: pre_ack_dropped)
        c["dropped"] = self.decoder.dropped - self._dropped_before_ack
        c["pre_ack_dropped"] = self._dropped_before_ack
        c["skipped_frames"] = self.skipped
        c["events"] = len(self.events)
        c["pre_ack_frames"] = self.pre_ack_frames
        c["foreign_frames"] = self.foreign_frames
        c.update({f"stream_{k}": v for k, v in self.tracker.counts.items()})
        return c

    def close(self) -> None:
        """Vent (unless the board already confirmed it), STOP, release the port; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            if not self.vent_acknowledged:
                self.vent()
            self._send(T.STOP)
            self.ser.flush()
        except (LinkLost, serial.SerialException, OSError):
            pass
        try:
            self.ser.close()
        except (serial.SerialException, OSError):
            pass
