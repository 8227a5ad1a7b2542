"""Firmware emulator: the digital twin behind a pseudo-terminal, speaking protocol v2 (docs/protocol.md).

It does what the board's firmware must do (the state machine of docs/protocol.md):
after power-up it is IDLE (vented), sends EVENT BOOT and a STATUS frame every
0.5 s; on a START of its version with acceptable limits it answers START_ACK,
resets its clock and SEQ, and streams a SENSOR frame every period (wall-clock
paced, the twin advanced in real time) carrying the session id; it applies VALVES
and PRESSURE (set-point clamped to p_max), vents and latches on VENT, on its
watchdog and when its own measured pressure reaches p_abort; STOP vents and
returns to IDLE. The firmware logic on the twin is :class:`study.experiment.rig.twin.Board`.

Every fault of issue 10 can be injected (:class:`Faults`, times in s after START on
the board's clock). Command line (prints the slave device, e.g. ``/dev/pts/5``, then
serves until Ctrl-C)::

    python -m study.experiment.rig.emulator [--twin FILE] [--fault NAME=VALUE ...] [--seed 1]
    python -m study.experiment.rig.emulator --fault pressure_rail_at=1.0 --fault stiffness=0.08
    python -m study.experiment.rig.emulator --core c            # the firmware's C core (study.experiment.rig.cemulator)
    python -m study experiment --rig serial:/dev/pts/5 --out results/experiment-pty
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import os
import select
import sys
import threading
import time
import tty
from dataclasses import dataclass

import numpy as np

from study.experiment.rig import protocol as proto
from study.experiment.rig.sensors import adc_counts, pressure_counts_at_or_above
from study.experiment.rig.twin import Board
from study.settings.experiment import TwinConfig, load_twin

T = proto.FrameType

#: limits the emulated firmware accepts in START (a real board has its own, fixed in its firmware)
RATE_RANGE = (1, 2000)              # Hz
WATCHDOG_RANGE = (10, 5000)         # ms; 0 (no watchdog) is refused
P_ABORT_CEILING = 200_000           # Pa gauge: the firmware's hard ceiling for p_abort
STATUS_PERIOD = 0.5                 # s between STATUS frames while IDLE


@dataclass(frozen=True)
class Faults:
    """Injected faults. Times (``*_at``) are seconds after START on the board's clock; None: never.

    Link
    ----
    corrupt : fraction of SENSOR frames with one bit flipped.
    truncate : fraction of SENSOR frames cut short.
    drop_at : the link goes silent both ways (the firmware runs on: its watchdog vents).
    latency : s, every board frame is delivered this late (a USB/OS buffer).

    Sensors (the board's own measurement sees them too, so its p_abort check is blind to them)
    -------
    pressure_rail_at, pressure_rail_v : the pressure channel reads ``pressure_rail_v`` volts
        (ADC side; 0 V is below the MPX5500DP's 0.2 V floor) from then on.
    pressure_freeze_at : the pressure channel holds its reading from then on.
    pressure_offset_pa : Pa, the pressure channel reads this much high from power-up (a sensor offset: the
        v2.1 host's zero check refuses it before anything inflates).
    flex_freeze_at : the flex channel holds its reading from then on.

    Board clock (what T_US says; the firmware's own timing stays right)
    -----------
    t0_us : the clock at START (near 2**32 to exercise the wrap).
    clock_step_at, clock_step_us : T_US steps by ``clock_step_us`` (positive: forward jump,
        default 2210 s; negative, e.g. -1_000_000: a 1 s backstep) and stays shifted.
    clock_glitch_at, clock_glitch_us : one SENSOR frame's T_US is ``clock_glitch_us`` earlier
        (default 2**31 + 1 s back: the glitch a naive unwrapper takes for a wrap).

    Stream
    ------
    rate_factor, rate_at : from ``rate_at`` the board streams at ``rate_factor`` x the START rate
        (10: ten times too fast, 0.2: five times too slow), with a correct clock.
    reorder_at : from then on every pair of SENSOR frames is sent swapped.
    repeat_seq_at : one SENSOR frame reuses the previous frame's SEQ with new data.

    Board
    -----
    self_vent_at : the board vents and latches on its own (EVENT VENTED, cause INTERNAL).
    stale_session : the board is already streaming for this (dead) session at power-up,
        clock from ``stale_t0_us`` (601 s), at ``stale_rate_hz``, until a START.
    ignore_p_abort : the firmware does not enforce p_abort (host-side checks are all there is).
    ignore_p_max : the firmware does not clamp PRESSURE set-points to p_max.
    ignore_vent : the firmware acknowledges VENT frames (ack_seq, watchdog) but does not act on them: only its
        watchdog vents once the host falls silent (the v2.1 host must not call that an acknowledged vent).
    version : the protocol version the board speaks (another one: START is refused).
    limits_counts_offset : counts added to the thresholds the board reports in EVENT LIMITS, as a board whose
        pressure conversion differs from the host's would report them (the v2.1 host refuses more than one).
    stiffness : N m/rad, replaces [mechanics].stiffness of the twin (a stiff actuator reaches
        the 150 kPa supply within the angle limits); None keeps the configured one.
    """

    corrupt: float = 0.0
    truncate: float = 0.0
    drop_at: float | None = None
    latency: float = 0.0
    pressure_rail_at: float | None = None
    pressure_rail_v: float = 0.0
    pressure_freeze_at: float | None = None
    pressure_offset_pa: float = 0.0
    flex_freeze_at: float | None = None
    t0_us: int = 0
    clock_step_at: float | None = None
    clock_step_us: int = 2_210_000_000
    clock_glitch_at: float | None = None
    clock_glitch_us: int = (1 << 31) + 1_000_000
    rate_factor: float = 1.0
    rate_at: float = 0.0
    reorder_at: float | None = None
    repeat_seq_at: float | None = None
    self_vent_at: float | None = None
    stale_session: int | None = None
    stale_t0_us: int = 601_000_000
    stale_rate_hz: int = 200
    ignore_p_abort: bool = False
    ignore_p_max: bool = False
    ignore_vent: bool = False
    version: int = proto.PROTOCOL_VERSION
    limits_counts_offset: int = 0
    stiffness: float | None = None

    def __post_init__(self) -> None:
        if not self.rate_factor > 0:
            raise ValueError(f"Faults.rate_factor must be > 0, got {self.rate_factor}")
        if self.stale_session is not None and not 0 < self.stale_session <= 0xFFFF:
            raise ValueError(f"Faults.stale_session must be in 1..65535, got {self.stale_session}")


def twin_for(cfg: TwinConfig, faults: Faults) -> TwinConfig:
    """The twin config with the fault's stiffness, if any."""
    if faults.stiffness is None:
        return cfg
    return dataclasses.replace(cfg, mechanics=dataclasses.replace(cfg.mechanics, stiffness=float(faults.stiffness)))


class Emulator:
    """Serve the protocol on a file descriptor (the pty master, non-blocking).

    Observable for tests: ``board`` (the firmware state and the twin's true state),
    ``session``, ``streaming``, ``fired`` (fault name -> board time it fired), ``sent``,
    ``corrupted``, ``truncated``, ``overflow`` (frames lost on a full output buffer),
    ``max_p_true`` (highest true chamber pressure since START).
    """

    def __init__(self, fd: int, cfg: TwinConfig, faults: Faults = Faults(), seed: int | None = None) -> None:
        self.fd = fd
        self.faults = faults
        self.board = Board(twin_for(cfg, faults), seed)
        self.board.pressure_offset_pa = float(faults.pressure_offset_pa)
        self.rng = np.random.default_rng(None if seed is None else seed + 1)
        self.decoder = proto.Decoder()
        self.seq = 0
        self.session = 0
        self.streaming = False
        self.period = 0.005
        self.link_dropped = False
        self.sent = self.corrupted = self.truncated = self.overflow = 0
        self.last_host_seq = 0
        self.fired: dict[str, float] = {}
        self.max_p_true = 0.0
        self.starts = 0
        self._out: collections.deque[tuple[float, bytes]] = collections.deque()
        self._clock0 = 0
        self._held: bytes | None = None
        self._last_sensor_seq: int | None = None
        self._boot = time.monotonic()
        self._next = time.monotonic()
        self._next_status = time.monotonic()
        self.board.twin.substep()  # load the compiled plant kernels now, not in the first real-time period
        self.board.reset()
        self._emit(self._frame(T.EVENT, 0, int(proto.Event.BOOT), faults.version, t_us=0))
        if faults.stale_session is not None:
            self._begin(faults.stale_session, faults.stale_rate_hz, 0, None, None, clock0=faults.stale_t0_us)

    # ------------------------------------------------------------ output
    def _clock(self) -> int:
        return self.board.t_us + self._clock0

    def _frame(self, ftype, *values, seq: int | None = None, t_us: int | None = None) -> bytes:
        if seq is None:
            seq = self.seq
            self.seq = (self.seq + 1) & 0xFFFF
        return proto.encode(ftype, seq, self._clock() if t_us is None else t_us, *values)

    def _send(self, ftype, *values) -> None:
        self._emit(self._frame(ftype, *values))

    def _emit(self, frame: bytes, faults: bool = False) -> None:
        if self.link_dropped:
            return
        frame = bytearray(frame)
        if faults and self.faults.truncate and self.rng.random() < self.faults.truncate:
            frame = frame[: int(self.rng.integers(1, len(frame)))]
            self.truncated += 1
        elif faults and self.faults.corrupt and self.rng.random() < self.faults.corrupt:
            i = int(self.rng.integers(2, len(frame)))
            frame[i] ^= 1 << int(self.rng.integers(0, 8))
            self.corrupted += 1
        self._out.append((time.monotonic() + self.faults.latency, bytes(frame)))
        self._flush()

    def _flush(self) -> None:
        now = time.monotonic()
        while self._out and self._out[0][0] <= now:
            _, frame = self._out.popleft()
            try:
                os.write(self.fd, frame)
                self.sent += 1
            except BlockingIOError:  # nobody reads: the UART's buffer is full, the frame is lost
                self.overflow += 1
            except OSError:  # the host side closed
                pass

    # ------------------------------------------------------------ state machine
    def _begin(self, session: int, rate: int, wd: int, p_max, p_abort, clock0: int) -> None:
        """Enter RUN for ``session``: clock and SEQ restart, the board's limits armed."""
        self.period = 1.0 / rate
        self.board.start(wd, p_max, p_abort)
        self.board.enforce_p_abort = not self.faults.ignore_p_abort
        self.board.clamp_p_max = not self.faults.ignore_p_max
        self.board.pressure_counts_fault = self.board.flex_counts_fault = None
        self.session = session
        self.streaming = True
        self.fired.clear()
        self.max_p_true = 0.0
        self._clock0 = clock0
        self._held = None
        self._last_sensor_seq = None
        self._next = time.monotonic() + self.period

    def _start(self, f: proto.Frame) -> None:
        version, _reserved, session, rate, wd, p_max, p_abort = f.fields()
        # any START first ends what runs: vented, not streaming
        self.board.stop()
        self.streaming = False
        self.seq = 0
        self._clock0 = self.faults.t0_us
        echo = (rate, wd, p_max, p_abort)
        self._next_status = time.monotonic() + STATUS_PERIOD  # a refusal: IDLE, STATUS from 0.5 s on
        if version != self.faults.version:  # v2.1: a refusal is SEQ 0 at T_US 0
            self._emit(self._frame(T.START_ACK, self.faults.version, int(proto.AckStatus.VERSION), session, *echo,
                                   t_us=0))
            return
        ok = (RATE_RANGE[0] <= rate <= RATE_RANGE[1] and WATCHDOG_RANGE[0] <= wd <= WATCHDOG_RANGE[1]
              and 0 < p_max <= p_abort <= P_ABORT_CEILING and session != 0)
        if not ok:
            self._emit(self._frame(T.START_ACK, version, int(proto.AckStatus.LIMITS), session, *echo, t_us=0))
            return
        self.starts += 1
        self._begin(session, rate, wd, p_max, p_abort, clock0=self.faults.t0_us)
        self._send(T.START_ACK, version, int(proto.AckStatus.OK), session, *echo)
        # v2.1: the readings the board trips p_abort (and clamps p_max) at, by its conversion
        adc, ps = self.board.cfg.adc, self.board.cfg.pressure_sensor
        c_abort = pressure_counts_at_or_above(p_abort, adc, ps) + self.faults.limits_counts_offset
        c_max = pressure_counts_at_or_above(p_max, adc, ps) + self.faults.limits_counts_offset
        self._send(T.EVENT, session, int(proto.Event.LIMITS), (c_abort & 0xFFFF) | (c_max & 0xFFFF) << 16)

    def _handle(self, f: proto.Frame) -> None:
        self.last_host_seq = f.seq
        if f.type == T.START:
            self._start(f)
            return
        if not self.streaming:
            return  # IDLE: only START is acted on
        if f.type == T.STOP:
            # v2.1: the queued EVENTs and VENTED(2) (from RUN) with the session's clock, then at once the
            # STATUS that acknowledges the STOP (IDLE, the stopped session, its flags)
            self.board.stop()
            for code, value in self.board.events:
                self._send(T.EVENT, self.session, int(code), int(value))
            self.board.events.clear()
            self.streaming = False
            self._send_status()
            self._next_status = time.monotonic() + STATUS_PERIOD
        elif f.type == T.VALVES:
            self.board.set_valves(f.fields()[0])
        elif f.type == T.PRESSURE:
            self.board.set_pressure(*f.fields())
        elif f.type == T.VENT:
            self.board.host_alive()
            if not self.faults.ignore_vent:
                self.board.vent(proto.VentCause.HOST_VENT)
        elif f.type == T.HEARTBEAT:
            self.board.host_alive()

    def _read(self) -> None:
        try:
            data = os.read(self.fd, 4096)
        except OSError:
            return
        if self.link_dropped:
            return
        for f in self.decoder.feed(data):
            self._handle(f)

    # ------------------------------------------------------------ faults
    def _due(self, name: str, t: float) -> bool:
        at = getattr(self.faults, name)
        if at is None or name in self.fired or t < at:
            return False
        self.fired[name] = t
        return True

    def _apply_faults(self, t: float) -> None:
        b, fa = self.board, self.faults
        if self._due("drop_at", t):
            self.link_dropped = True
        if self._due("pressure_rail_at", t):
            b.pressure_counts_fault = adc_counts(fa.pressure_rail_v, b.cfg.adc)
        if self._due("pressure_freeze_at", t):
            b.pressure_counts_fault = b.noiseless_counts()[1]
        if self._due("flex_freeze_at", t):
            b.flex_counts_fault = b.noiseless_counts()[0]
        if self._due("clock_step_at", t):
            self._clock0 += fa.clock_step_us
        if self._due("self_vent_at", t):
            b.vent(proto.VentCause.INTERNAL)

    def _period_now(self) -> float:
        if self.faults.rate_factor != 1.0 and self.board.twin.t >= self.faults.rate_at:
            return self.period / self.faults.rate_factor
        return self.period

    def _tick(self, dt: float) -> None:
        b = self.board
        b.advance(dt)
        t = b.twin.t
        self.max_p_true = max(self.max_p_true, b.twin.p)
        self._apply_faults(t)
        for code, value in b.events:
            self._send(T.EVENT, self.session, int(code), int(value))
        b.events.clear()
        fc, pc, valves, flags = b.sample()
        t_us = self._clock()
        if self._due("clock_glitch_at", t):
            t_us -= self.faults.clock_glitch_us
        seq = None
        if self._last_sensor_seq is not None and self._due("repeat_seq_at", t):
            seq = self._last_sensor_seq
        frame = self._frame(T.SENSOR, self.session, fc, pc, valves, flags, self.last_host_seq, seq=seq,
                            t_us=t_us & 0xFFFFFFFF)
        self._last_sensor_seq = proto.HEADER.unpack_from(frame)[3]
        if self.faults.reorder_at is not None and t >= self.faults.reorder_at:
            self.fired.setdefault("reorder_at", t)
            if self._held is None:
                self._held = frame
                return
            held, self._held = self._held, None
            self._emit(frame, faults=True)
            self._emit(held, faults=True)
            return
        self._emit(frame, faults=True)

    def _send_status(self) -> None:
        since_boot = int((time.monotonic() - self._boot) * 1e6)  # IDLE: the clock since power-up
        self._emit(self._frame(T.STATUS, self.session, int(self.board.state), self.faults.version,
                               self.board.flags(), t_us=since_boot & 0xFFFFFFFF))

    # ------------------------------------------------------------ main loop
    def serve(self, stop: threading.Event) -> None:
        self._next = max(self._next, time.monotonic()) if self.streaming else time.monotonic()
        while not stop.is_set():
            now = time.monotonic()
            waits = [0.02]
            if self.streaming:
                waits.append(self._next - now)
            if self._out:
                waits.append(self._out[0][0] - now)
            r, _, _ = select.select([self.fd], [], [], max(0.0, min(waits)))
            if r:
                self._read()
            self._flush()
            now = time.monotonic()
            if not self.streaming:
                if now >= self._next_status:
                    self._next_status = now + STATUS_PERIOD
                    self._send_status()
                continue
            while self.streaming and now >= self._next:
                # catching up after a stall: still read the host between frames, as an interrupt-driven UART would
                if select.select([self.fd], [], [], 0)[0]:
                    self._read()
                    if not self.streaming:
                        break
                dt = self._period_now()
                self._tick(dt)
                self._next += dt


#: board logic behind the pty: "py" (study.experiment.rig.twin.Board) or "c" (the firmware's C core,
#: study.experiment.rig.cemulator)
CORES = ("py", "c")


class PtyEmulator:
    """An :class:`Emulator` on a fresh pty, served from a daemon thread. ``port`` is the slave device.

    ``core="c"``: the reference firmware's C core instead (:class:`study.experiment.rig.cemulator.CoreEmulator`)."""

    def __init__(self, cfg: TwinConfig | None = None, faults: Faults = Faults(), seed: int | None = 0,
                 core: str = "py") -> None:
        if core not in CORES:
            raise ValueError(f"core {core!r}: use one of {', '.join(CORES)}")
        cls = Emulator
        if core == "c":
            from study.experiment.rig.cemulator import CoreEmulator as cls
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self.master, False)
        self.port = os.ttyname(self._slave)
        try:
            self.emulator = cls(self.master, cfg or load_twin(), faults, seed)
        except BaseException:
            os.close(self.master)
            os.close(self._slave)
            raise
        self.core = core
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self.emulator.serve, args=(self._stop,), daemon=True,
                                        name="firmware-emulator")

    def __enter__(self) -> PtyEmulator:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass


def parse_fault(text: str) -> tuple[str, object]:
    """``NAME=VALUE`` of a :class:`Faults` field: ``none``, ``true``/``false``, an int or a float."""
    name, sep, value = text.partition("=")
    names = {f.name for f in dataclasses.fields(Faults)}
    if not sep or name not in names:
        raise argparse.ArgumentTypeError(f"--fault {text!r}: use NAME=VALUE with NAME one of {sorted(names)}")
    low = value.strip().lower()
    if low == "none":
        return name, None
    if low in ("true", "false"):
        return name, low == "true"
    try:
        return name, int(value)
    except ValueError:
        pass
    try:
        return name, float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--fault {text!r}: {value!r} is not a number") from None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m study.experiment.rig.emulator", description=__doc__.splitlines()[0])
    ap.add_argument("--twin", help="twin config (default data/configs/twin.toml)")
    ap.add_argument("--fault", action="append", type=parse_fault, default=[], metavar="NAME=VALUE",
                    help="a Faults field (repeatable), e.g. pressure_rail_at=1.0, rate_factor=10, stale_session=7")
    ap.add_argument("--corrupt", type=float, default=0.0, help="fraction of frames with a flipped bit")
    ap.add_argument("--truncate", type=float, default=0.0, help="fraction of frames cut short")
    ap.add_argument("--drop-at", type=float, default=None, help="go silent this many seconds after START")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--core", choices=CORES, default="py",
                    help="board logic: py (the Python board) or c (the firmware's C core, built with gcc on first use)")
    args = ap.parse_args(argv)
    try:
        faults = Faults(corrupt=args.corrupt, truncate=args.truncate, drop_at=args.drop_at, **dict(args.fault))
    except (TypeError, ValueError) as exc:
        ap.error(str(exc))
    from study.common.errors import StudyError

    try:
        emu = PtyEmulator(load_twin(args.twin), faults, args.seed, core=args.core)
    except StudyError as exc:  # the C core cannot be built here
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:  # a fault the C core has no switch for
        ap.error(str(exc))
    print(emu.port, flush=True)
    print(f"firmware emulator ({args.core} core, protocol v{faults.version}) serving on {emu.port} (Ctrl-C to stop)",
          file=sys.stderr, flush=True)
    with emu:
        try:
            while True:
                time.sleep(0.5)
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
