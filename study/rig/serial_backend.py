"""The ``serial`` backend: a board (or the pty firmware emulator) over pyserial.

The board paces the loop: it streams SENSOR frames at the rate sent in START, and
:meth:`SerialRig.read` returns the newest valid one (older ones that piled up are
counted as skipped). Corrupted or truncated frames are dropped by the decoder and
counted; the loop stops when their number exceeds the configured limit.
"""

from __future__ import annotations

import time

import serial

from study.io import StudyError
from study.rig import protocol as proto
from study.rig.config import TwinConfig
from study.rig.interface import Conversion, LinkLost, PressureCommand, Rig, SensorSample, ValveCommand
from study.rig.sensors import AngleMap

BAUDRATE = 921600  # ignored by a pty and by USB CDC boards; set it for a real UART


class SerialRig(Rig):
    name = "serial"
    paced = True

    def __init__(self, port: str, cfg: TwinConfig, calibration: AngleMap, *, watchdog_ms: int = 100,
                 baudrate: int = BAUDRATE) -> None:
        try:
            self.ser = serial.Serial(port, baudrate=baudrate, timeout=0.0, write_timeout=0.5)
        except (serial.SerialException, OSError) as exc:
            raise StudyError(f"cannot open serial port {port}: {exc}") from None
        self.port = port
        self.conv = Conversion(cfg, calibration)
        self.watchdog_ms = int(watchdog_ms)
        self.decoder = proto.Decoder()
        self.unwrap = proto.Unwrapper()
        self.seq = 0
        self.skipped = 0
        self.events: list[tuple[int, int]] = []
        self._closed = False
        self._t0 = time.monotonic()

    # ------------------------------------------------------------ output
    def _send(self, ftype, *values) -> None:
        t_us = int((time.monotonic() - self._t0) * 1e6)
        frame = proto.encode(ftype, self.seq, t_us, *values)
        self.seq = (self.seq + 1) & 0xFFFF
        try:
            self.ser.write(frame)
        except (serial.SerialException, OSError) as exc:
            raise LinkLost(f"write to {self.port} failed: {exc}") from None

    def start(self, rate_hz: float) -> None:
        self.ser.reset_input_buffer()
        self._send(proto.FrameType.START, int(round(rate_hz)), self.watchdog_ms)

    def heartbeat(self) -> None:
        self._send(proto.FrameType.HEARTBEAT)

    def command(self, cmd) -> None:
        if isinstance(cmd, ValveCommand):
            self._send(proto.FrameType.VALVES, cmd.bits)
        elif isinstance(cmd, PressureCommand):
            sp = int(round(min(max(cmd.setpoint_pa, 0.0), 0xFFFFFFFF)))
            band = int(round(min(max(cmd.band_pa, 0.0), 0xFFFF)))
            self._send(proto.FrameType.PRESSURE, sp, band)
        else:
            raise TypeError(f"unknown command {cmd!r}")

    def vent(self) -> None:
        try:
            self._send(proto.FrameType.VENT)
        except LinkLost:
            pass  # nothing more the host can do; the board's watchdog vents

    # ------------------------------------------------------------ input
    def read(self, timeout: float) -> SensorSample:
        deadline = time.monotonic() + timeout
        newest = None
        n = 0
        while True:
            try:
                waiting = self.ser.in_waiting
                if waiting:
                    data = self.ser.read(waiting)
                else:
                    remaining = deadline - time.monotonic()
                    if newest is not None:
                        break
                    if remaining <= 0:
                        raise LinkLost(f"no sensor frame from {self.port} for {timeout * 1e3:.0f} ms")
                    self.ser.timeout = min(remaining, 0.01)
                    data = self.ser.read(1)
            except (serial.SerialException, OSError) as exc:
                raise LinkLost(f"read from {self.port} failed: {exc}") from None
            for f in self.decoder.feed(data):
                if f.type == proto.FrameType.SENSOR:
                    newest = f
                    n += 1
                elif f.type == proto.FrameType.EVENT:
                    self.events.append(f.fields())
        self.skipped += n - 1
        fc, pc, valves, flags, _ack = newest.fields()
        return self.conv.sample(self.unwrap(newest.t_us), fc, pc, flags, valves, newest.seq)

    def counters(self) -> dict[str, int]:
        c = self.decoder.counters()
        c["dropped"] = self.decoder.dropped  # CRC failures + malformed headers
        c["skipped_frames"] = self.skipped
        c["events"] = len(self.events)
        return c

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._send(proto.FrameType.VENT)
            self._send(proto.FrameType.STOP)
            self.ser.flush()
        except (LinkLost, serial.SerialException, OSError):
            pass
        try:
            self.ser.close()
        except (serial.SerialException, OSError):
            pass
