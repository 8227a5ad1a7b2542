"""Firmware emulator: the digital twin behind a pseudo-terminal, speaking docs/protocol.md.

It does what the board's firmware must do: wait for START, then stream a SENSOR
frame every period (wall-clock paced, the twin advanced in real time), apply VALVES
and PRESSURE commands, vent on VENT/STOP, and vent on its own (watchdog) when no
valid host frame arrives for ``watchdog_ms``.

Injectable faults: a fraction of outgoing frames with one byte flipped
(``corrupt``), a fraction cut short (``truncate``), and a link that goes silent at
``drop_at`` seconds after START (the firmware keeps running, so its watchdog vents).

Command line (prints the slave device, e.g. ``/dev/pts/5``, then serves until Ctrl-C)::

    python -m study.rig.emulator [--twin FILE] [--corrupt 0.01] [--drop-at 10] [--seed 1]
    python -m study experiment --rig serial:/dev/pts/5 --out results/experiment-pty
"""

from __future__ import annotations

import argparse
import os
import select
import sys
import threading
import time
import tty
from dataclasses import dataclass

import numpy as np

from study.rig import protocol as proto
from study.rig.config import TwinConfig, load_twin
from study.rig.twin import Board


@dataclass(frozen=True)
class Faults:
    """Injected faults: corrupt/truncate are per-frame probabilities; drop_at in s after START (None: never)."""

    corrupt: float = 0.0
    truncate: float = 0.0
    drop_at: float | None = None
    t0_us: int = 0  # board clock at START (set near 2**32 to exercise the wrap-around)


class Emulator:
    """Serve the protocol on a file descriptor (the pty master)."""

    def __init__(self, fd: int, cfg: TwinConfig, faults: Faults = Faults(), seed: int | None = None) -> None:
        self.fd = fd
        self.board = Board(cfg, seed)
        self.faults = faults
        self.rng = np.random.default_rng(None if seed is None else seed + 1)
        self.decoder = proto.Decoder()
        self.seq = 0
        self.streaming = False
        self.period = 0.005
        self.link_dropped = False
        self.sent = 0
        self.corrupted = 0
        self.truncated = 0
        self.last_host_seq = 0
        self.started_at: float | None = None
        self._wd_reported = False
        self.board.twin.substep()  # load the compiled plant kernels now, not in the first real-time period
        self.board.reset()

    # ------------------------------------------------------------ output
    def _send(self, ftype, *values, faults: bool = False) -> None:
        if self.link_dropped:
            return
        frame = bytearray(proto.encode(ftype, self.seq, self.board.t_us + self.faults.t0_us, *values))
        self.seq = (self.seq + 1) & 0xFFFF
        if faults and self.faults.truncate and self.rng.random() < self.faults.truncate:
            frame = frame[: int(self.rng.integers(1, len(frame)))]
            self.truncated += 1
        elif faults and self.faults.corrupt and self.rng.random() < self.faults.corrupt:
            i = int(self.rng.integers(2, len(frame)))
            frame[i] ^= 1 << int(self.rng.integers(0, 8))
            self.corrupted += 1
        try:
            os.write(self.fd, bytes(frame))
            self.sent += 1
        except OSError:  # the host side closed
            pass

    # ------------------------------------------------------------ input
    def _handle(self, f: proto.Frame) -> None:
        T = proto.FrameType
        self.last_host_seq = f.seq
        if f.type == T.START:
            rate, wd = f.fields()
            self.period = 1.0 / max(rate, 1)
            self.board.start(watchdog_ms=wd)
            self.streaming = True
            self.started_at = time.monotonic()
            self._next = self.started_at
            self._wd_reported = False
            self._send(T.EVENT, int(proto.Event.BOOT), 0)
        elif f.type == T.STOP:
            self.board.vent()
            self.streaming = False
        elif f.type == T.VALVES:
            self.board.set_valves(f.fields()[0])
        elif f.type == T.PRESSURE:
            sp, band = f.fields()
            self.board.set_pressure(sp, band)
        elif f.type == T.VENT:
            self.board.host_alive()
            self.board.vent()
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

    # ------------------------------------------------------------ main loop
    def serve(self, stop: threading.Event) -> None:
        self._next = time.monotonic()
        while not stop.is_set():
            now = time.monotonic()
            wait = max(0.0, self._next - now) if self.streaming else 0.02
            r, _, _ = select.select([self.fd], [], [], min(wait, 0.02))
            if r:
                self._read()
            if not self.streaming:
                continue
            now = time.monotonic()
            if (self.faults.drop_at is not None and not self.link_dropped
                    and now - self.started_at >= self.faults.drop_at):
                self.link_dropped = True
            while self.streaming and now >= self._next:
                # catching up after a stall: still read the host between frames, as an interrupt-driven UART would
                if select.select([self.fd], [], [], 0)[0]:
                    self._read()
                self.board.advance(self.period)
                self._next += self.period
                if self.board.watchdog_fired and not self._wd_reported:
                    self._wd_reported = True
                    self._send(proto.FrameType.EVENT, int(proto.Event.WATCHDOG), self.board.watchdog_ms)
                fc, pc, valves, flags = self.board.sample()
                self._send(proto.FrameType.SENSOR, fc, pc, valves, flags, self.last_host_seq, faults=True)


class PtyEmulator:
    """An :class:`Emulator` on a fresh pty, served from a daemon thread. ``port`` is the slave device."""

    def __init__(self, cfg: TwinConfig | None = None, faults: Faults = Faults(), seed: int | None = 0) -> None:
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self.emulator = Emulator(self.master, cfg or load_twin(), faults, seed)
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m study.rig.emulator", description=__doc__.splitlines()[0])
    ap.add_argument("--twin", help="twin config (default data/configs/twin.toml)")
    ap.add_argument("--corrupt", type=float, default=0.0, help="fraction of frames with a flipped bit")
    ap.add_argument("--truncate", type=float, default=0.0, help="fraction of frames cut short")
    ap.add_argument("--drop-at", type=float, default=None, help="go silent this many seconds after START")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    emu = PtyEmulator(load_twin(args.twin), Faults(args.corrupt, args.truncate, args.drop_at), args.seed)
    print(emu.port, flush=True)
    print(f"firmware emulator serving on {emu.port} (Ctrl-C to stop)", file=sys.stderr, flush=True)
    with emu:
        try:
            while True:
                time.sleep(0.5)
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
