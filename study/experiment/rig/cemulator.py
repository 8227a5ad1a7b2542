"""The reference firmware's C core (:mod:`study.experiment.rig.ccore`) behind the pty, with the digital twin as its
plant.

``python -m study.experiment.rig.emulator --core c`` serves this instead of the Python board logic: every millisecond
of wall-clock time the twin advances, its two ADC channels are sampled (with the twin's ADC noise), the core
runs one ``fw_tick_1ms`` on them, and the valve bits it drives go to the twin's valves. The core's output
bytes go to the pty, through the same link-fault layer as :class:`study.experiment.rig.emulator.Emulator`'s.

Faults (:class:`study.experiment.rig.emulator.Faults`) that a link, a sensor or a misbehaving clock/stream can cause are
applied around the core: ``corrupt``, ``truncate``, ``drop_at``, ``latency`` (link); ``pressure_rail_*``,
``pressure_freeze_at``, ``pressure_offset_pa``, ``flex_freeze_at`` (the core's ADC inputs, so its own p_abort
check sees them);
``t0_us``, ``clock_step_*``, ``clock_glitch_*``, ``reorder_at``, ``repeat_seq_at`` (the frames it sent are
rewritten, CRC recomputed); ``self_vent_at`` (the core's emergency-stop input); ``stiffness`` (the twin).
The faults of another firmware (``ignore_p_abort``, ``ignore_p_max``, ``version``, ``stale_session``,
``rate_factor``) have no switch in this one: asking for them is an error.
"""

from __future__ import annotations

import collections
import os
import select
import time

import numpy as np

from study.experiment.rig import protocol as proto
from study.experiment.rig.ccore import CCore, conversion_q32
from study.experiment.rig.emulator import Emulator, Faults, twin_for
from study.experiment.rig.sensors import adc_counts, mpx_volts
from study.experiment.rig.twin import Twin, offset_counts
from study.settings.experiment import TwinConfig

T = proto.FrameType
TICK = 0.001           # s, the core's tick
MAX_CATCH_UP = 200     # ticks run back to back after a stall before the rest are dropped (a frozen board)

#: Faults fields that describe another firmware's defects (value that means "absent")
FOREIGN = {"ignore_p_abort": False, "ignore_p_max": False, "ignore_vent": False, "version": proto.PROTOCOL_VERSION,
           "stale_session": None, "rate_factor": 1.0, "limits_counts_offset": 0}


class CoreBoard:
    """What tests read from ``emulator.board``: the twin, and the core's state as the Python Board names it."""

    def __init__(self, emu: CoreEmulator) -> None:
        self._emu = emu
        self.twin = emu.twin

    @property
    def state(self) -> proto.BoardState:
        return proto.BoardState(self._emu.core.info()["state"])

    @property
    def vented(self) -> bool:
        return self.state != proto.BoardState.RUN

    def flags(self) -> int:
        return self._emu.core.info()["flags"]

    @property
    def bits(self) -> int:
        return self._emu.core.valves

    def truth(self) -> dict[str, float]:
        return {"q_true": self.twin.q, "qdot_true": self.twin.qdot, "p_true": self.twin.p}


class CoreEmulator(Emulator):
    """Serve the C core on a file descriptor (the pty master, non-blocking). Observable like
    :class:`Emulator`: ``board`` (:class:`CoreBoard`), ``core``, ``session``, ``streaming``, ``fired``,
    ``sent``, ``corrupted``, ``truncated``, ``overflow``, ``max_p_true``, ``ticks``, ``stalled_ticks``."""

    def __init__(self, fd: int, cfg: TwinConfig, faults: Faults = Faults(), seed: int | None = None) -> None:
        bad = [f"{k}={getattr(faults, k)!r}" for k, off in FOREIGN.items() if getattr(faults, k) != off]
        if bad:
            raise ValueError(f"Faults {', '.join(bad)}: a defect of another firmware; the C core has no such "
                             f"switch (use the Python board, --core py)")
        self.fd = fd
        self.faults = faults
        cfg = twin_for(cfg, faults)
        self.cfg = cfg
        self.twin = Twin(cfg)
        self.twin.valves = proto.VENTED_VALVES
        self.core = CCore(conversion_q32(cfg))
        self.board = CoreBoard(self)
        self.rng = np.random.default_rng(None if seed is None else seed + 1)
        self.adc_rng = np.random.default_rng(cfg.seed if seed is None else seed)
        self.out_decoder = proto.Decoder()
        self.session = 0
        self.streaming = False
        self.link_dropped = False
        self.sent = self.corrupted = self.truncated = self.overflow = 0
        self.fired: dict[str, float] = {}
        self.max_p_true = 0.0
        self.starts = 0
        self.ticks = self.stalled_ticks = 0
        self._bits = proto.VENTED_VALVES
        self._per_tick = max(1, int(round(TICK / cfg.dt)))
        self._run_ms = 0
        self._period_ms = 5
        self._flex = 0
        self._clock0 = 0
        self._held: bytes | None = None
        self._last_sensor_seq: int | None = None
        self._pressure_fault: int | None = None
        self._flex_fault: int | None = None
        self._estop = False
        self._out: collections.deque[tuple[float, bytes]] = collections.deque()
        self.twin.substep()  # load the compiled plant kernels now, not in the first real-time tick
        self.twin.reset()
        self.twin.valves = proto.VENTED_VALVES
        self._drain()

    # ------------------------------------------------------------ core <-> twin
    def _drive(self) -> None:
        bits = self.core.valves
        if bits != self._bits:
            self._bits = bits
            self.twin.command_valves(bits)

    def _read(self) -> None:
        try:
            data = os.read(self.fd, 4096)
        except OSError:
            return
        if self.link_dropped or not data:
            return
        self.core.rx(data)
        self._drive()
        self._drain()

    def _tick_ms(self) -> None:
        if self.streaming:
            self._apply_faults(self._run_ms / 1000.0)
        for _ in range(self._per_tick):
            self.twin.substep()
        self.max_p_true = max(self.max_p_true, self.twin.p) if self.streaming else self.max_p_true
        # the pressure channel every millisecond (p_abort, the loop); the flex channel, whose conversion is
        # costly in Python, only in the tick whose SENSOR carries it (the core sends it every period_ms)
        pc = adc_counts(mpx_volts(self.twin.p_sensed, self.cfg.pressure_sensor), self.cfg.adc, self.adc_rng)
        if self.streaming and (self._run_ms + 1) % self._period_ms == 0:
            self._flex = self.twin.sample(self.adc_rng)[0]
        fc = self._flex
        if self.faults.pressure_offset_pa:
            pc = offset_counts(pc, self.faults.pressure_offset_pa, self.cfg)
        if self._flex_fault is not None:
            fc = self._flex_fault
        if self._pressure_fault is not None:
            pc = self._pressure_fault
        self.core.tick(fc, pc, estop=self._estop)
        self._estop = False
        self.ticks += 1
        if self.streaming:
            self._run_ms += 1
        self._drive()
        self._drain()

    def _apply_faults(self, t: float) -> None:
        fa = self.faults
        if self._due("drop_at", t):
            self.link_dropped = True
        if self._due("pressure_rail_at", t):
            self._pressure_fault = adc_counts(fa.pressure_rail_v, self.cfg.adc)
        if self._due("pressure_freeze_at", t):
            self._pressure_fault = self.twin.sample(None)[1]
        if self._due("flex_freeze_at", t):
            self._flex_fault = self.twin.sample(None)[0]
        if self._due("clock_step_at", t):
            self._clock0 += fa.clock_step_us
        if self._due("self_vent_at", t):
            self._estop = True

    # ------------------------------------------------------------ the core's frames, through the fault layer
    def _drain(self) -> None:
        data = self.core.tx()
        if not data:
            return
        for f in self.out_decoder.feed(data):
            self._forward(f)

    def _forward(self, f: proto.Frame) -> None:
        if f.type == T.START_ACK and f.fields()[1] == proto.AckStatus.OK:
            self.session = f.fields()[2]
            self.streaming = True
            self.starts += 1
            self.fired.clear()
            self.max_p_true = 0.0
            self._run_ms = 0
            self._period_ms = max(1, round(1000 / max(1, f.fields()[3])))
            self._clock0 = self.faults.t0_us
            self._pressure_fault = self._flex_fault = None
            self._held = None
            self._last_sensor_seq = None
            self._emit(proto.encode(f.type, f.seq, f.t_us + self._clock0, *f.fields()))
            return
        if f.type in (T.START_ACK, T.STATUS):
            self.streaming = False
            self._emit(self._raw(f))
            return
        if f.type == T.EVENT:
            self._emit(proto.encode(f.type, f.seq, f.t_us + self._clock0, *f.fields()))
            return
        if f.type != T.SENSOR:
            self._emit(self._raw(f))
            return
        t = self._run_ms / 1000.0
        t_us = f.t_us + self._clock0
        if self._due("clock_glitch_at", t):
            t_us -= self.faults.clock_glitch_us
        seq = f.seq
        if self._last_sensor_seq is not None and self._due("repeat_seq_at", t):
            seq = self._last_sensor_seq
        frame = proto.encode(T.SENSOR, seq, t_us & 0xFFFFFFFF, *f.fields())
        self._last_sensor_seq = seq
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

    @staticmethod
    def _raw(f: proto.Frame) -> bytes:
        return proto.encode(f.type, f.seq, f.t_us, *f.fields())

    # ------------------------------------------------------------ main loop
    def serve(self, stop) -> None:
        t0 = time.monotonic()
        while not stop.is_set():
            now = time.monotonic()
            due = int((now - t0) / TICK) - self.ticks - self.stalled_ticks
            if due > MAX_CATCH_UP:  # the process was frozen: so was the board; its clock does not replay it
                self.stalled_ticks += due - MAX_CATCH_UP
                due = MAX_CATCH_UP
            for _ in range(due):
                if select.select([self.fd], [], [], 0)[0]:  # an interrupt-driven UART between ticks
                    self._read()
                self._tick_ms()
            self._flush()
            waits = [t0 + (self.ticks + self.stalled_ticks + 1) * TICK - time.monotonic()]
            if self._out:
                waits.append(self._out[0][0] - time.monotonic())
            r, _, _ = select.select([self.fd], [], [], max(0.0, min(waits)))
            if r:
                self._read()

