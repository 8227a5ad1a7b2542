"""Digital twin of the PneuNet rig, and the board logic that drives it.

Physics (parameters and sources in ``data/configs/twin.toml``, derivation in
docs/experiment.md):

- mechanics: the plant (36) with the untruncated gravity term, elastomer stiffness
  and damping (A3), through :func:`softsmc.plant.acceleration`; end stops;
- chamber: isothermal, constant volume V; ``dp/dt = (T/T_ANR) p_ANR (Q_in - Q_out)/V``
  with the ISO 6358 sonic-conductance flow ``Q = C p_up`` (choked, ratio <= b) or
  ``C p_up sqrt(1 - ((r - b)/(1 - b))^2)``; torque k_p p on the actuator;
- valves: two on/off valves (inflate from the supply, exhaust to atmosphere), each
  switching a fixed delay after its command;
- sensors: MPX5500DP with a first-order lag, flex sensor in a divider, 12-bit ADC
  with Gaussian noise (:mod:`study.experiment.rig.sensors`).

Integration: semi-implicit Euler at ``[integration].dt`` (2 kHz by default).
:class:`Board` adds what the firmware does (command handling, optional pressure
hysteresis loop at 1 kHz, watchdog); :class:`SimRig` exposes it as a :class:`Rig`.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq

from softsmc import plant as pk
from study.experiment.rig import protocol as proto
from study.experiment.rig.interface import Conversion, PressureCommand, Rig, SensorSample, ValveCommand
from study.experiment.rig.sensors import AngleMap, adc_counts, counts_to_volts, flex_volts, mpx_pressure, mpx_volts
from study.settings.experiment import TwinConfig

P_ANR = 100000.0  # Pa, ISO 8778 standard reference atmosphere of the conductance C
T_ANR = 293.15    # K


def sonic_flow(p_up: float, p_down: float, conductance: float, b: float) -> float:
    """ISO 6358 volume flow (m^3/s ANR) from p_up to p_down (Pa abs); negative if the flow reverses."""
    if p_up < p_down:
        return -sonic_flow(p_down, p_up, conductance, b)
    if p_up <= 0.0:
        return 0.0
    r = p_down / p_up
    if r <= b:
        return conductance * p_up
    x = (r - b) / (1.0 - b)
    return conductance * p_up * math.sqrt(max(0.0, 1.0 - x * x))


class Twin:
    """The physical rig: state q (rad), qdot (rad/s), chamber gauge pressure p (Pa)."""

    def __init__(self, cfg: TwinConfig) -> None:
        self.cfg = cfg
        ch = cfg.chamber
        self._c = ch.conductance_si
        self._gain = (ch.temperature / T_ANR) * P_ANR / ch.volume  # Pa per (m^3/s ANR) per s
        self._lag = 1.0 - math.exp(-cfg.dt / cfg.pressure_sensor.time_constant)
        self.reset()

    def reset(self) -> None:
        self.n = 0
        self.q = 0.0
        self.qdot = 0.0
        self.p = 0.0
        self.p_sensed = 0.0
        self.valves = 0            # actual valve bits
        self._pending: list[tuple[int, int, bool]] = []  # (step at which it applies, bit, on)

    @property
    def t(self) -> float:
        return self.n * self.cfg.dt

    def command_valves(self, bits: int) -> None:
        """Schedule the valves to reach ``bits``: each changes state a switching delay later."""
        ch = self.cfg.chamber
        target = {b: bool(bits & b) for b in (proto.INFLATE, proto.EXHAUST)}
        # the last scheduled state of each valve, to avoid re-scheduling the same transition
        last = {b: bool(self.valves & b) for b in target}
        for _, b, on in self._pending:
            last[b] = on
        for b, on in target.items():
            if on != last[b]:
                delay = ch.valve_delay_on if on else ch.valve_delay_off
                self._pending.append((self.n + int(round(delay / self.cfg.dt)), b, on))

    def _apply_pending(self) -> None:
        keep = []
        for item in self._pending:
            step, b, on = item
            if step <= self.n:
                self.valves = (self.valves | b) if on else (self.valves & ~b)
            else:
                keep.append(item)
        self._pending = keep

    def pressure_rate(self, p: float, valves: int) -> float:
        """dp/dt (Pa/s) of the chamber at gauge pressure p with the given valve bits."""
        ch = self.cfg.chamber
        pa = p + ch.p_atm
        q = 0.0
        if valves & proto.INFLATE:
            q += sonic_flow(ch.p_supply + ch.p_atm, pa, self._c, ch.critical_ratio)
        if valves & proto.EXHAUST:
            q -= sonic_flow(pa, ch.p_atm, self._c, ch.critical_ratio)
        return self._gain * q

    def substep(self) -> None:
        cfg, me = self.cfg, self.cfg.mechanics
        dt = cfg.dt
        if self._pending:
            self._apply_pending()
        self.p = max(self.p + dt * self.pressure_rate(self.p, self.valves), -self.cfg.chamber.p_atm)
        acc = pk.acceleration(self.q, self.qdot, me.kp * self.p, 0.0, me.m, me.L, me.g, me.full_gravity,
                              me.stiffness, me.damping)
        self.qdot += dt * acc
        self.q += dt * self.qdot
        if self.q < me.q_min or self.q > me.q_max:  # end stop: inelastic contact
            self.q = min(max(self.q, me.q_min), me.q_max)
            self.qdot = 0.0
        self.p_sensed += self._lag * (self.p - self.p_sensed)
        self.n += 1

    def advance(self, duration: float) -> None:
        for _ in range(int(round(duration / self.cfg.dt))):
            self.substep()

    def sample(self, rng: np.random.Generator | None) -> tuple[int, int]:
        """(flex counts, pressure counts) of the 12-bit ADC now."""
        adc = self.cfg.adc
        return (adc_counts(flex_volts(self.q, self.cfg.flex), adc, rng),
                adc_counts(mpx_volts(self.p_sensed, self.cfg.pressure_sensor), adc, rng))

    # ------------------------------------------------------------ documented curves
    def static_pressure(self, q: float) -> float:
        """Gauge pressure (Pa) that holds angle q at rest: k_p p = k_e q + G(q)."""
        me = self.cfg.mechanics
        return (me.stiffness * q + pk.gravity(q, me.m, me.g, me.L, me.full_gravity)) / me.kp

    def static_angle(self, p: float) -> float:
        """Angle (rad) held at rest by gauge pressure p (Pa), inverse of :meth:`static_pressure`."""
        return brentq(lambda q: self.static_pressure(q) - p, -0.5, 3.0)

    def small_signal(self) -> tuple[float, float]:
        """(natural frequency rad/s, damping ratio) of the linearised mechanics at q = 0."""
        me = self.cfg.mechanics
        k = me.stiffness + me.m * me.g * me.L / 12.0
        M = pk.inertia(0.0, me.m, me.L)
        wn = math.sqrt(k / M)
        return wn, me.damping / (2.0 * math.sqrt(k * M))


class Board:
    """What any firmware does with the twin (docs/protocol.md, state machine).

    States (``protocol.BoardState``): IDLE (vented, not streaming: after power-up,
    STOP or a refused START), RUN (commands applied, watchdog and limits armed),
    LATCHED (vented and latched, commands ignored until the next START). The vent is
    exhaust open, inflate closed, pressure loop off.

    Every ``loop_dt`` (1 ms) in RUN the board checks, in this order: the watchdog
    (no valid host frame for ``watchdog_ms``, 0 disables), its measured pressure
    against ``p_abort`` (at or above: vent and latch, ``FLAG_OVERPRESSURE``), and runs
    the PRESSURE hysteresis loop on that measurement with the set-point clamped to
    ``p_max``. The measurement is what the ADC sees (so a pressure-sensor fault
    defeats the board's check too: that is the host's and the relief valve's job).

    Options for fault injection (tests, the emulator): ``enforce_p_abort`` and
    ``clamp_p_max`` (False: a board that ignores them), ``pressure_counts_fault`` /
    ``flex_counts_fault`` (a forced ADC reading: rail or freeze).
    Latches and trips are queued in ``events`` as ``(protocol.Event, value)`` for
    the emulator to send.
    """

    LOOP_DT = 0.001

    def __init__(self, cfg: TwinConfig, seed: int | None = None) -> None:
        self.twin = Twin(cfg)
        self.cfg = cfg
        self.rng = np.random.default_rng(cfg.seed if seed is None else seed)
        self.enforce_p_abort = True
        self.clamp_p_max = True
        self.pressure_counts_fault: int | None = None
        self.flex_counts_fault: int | None = None
        #: Pa, a pressure-sensor offset (fault injection): the channel, and so the board's own measurement, reads
        #: this much high
        self.pressure_offset_pa = 0.0
        self.reset()

    def reset(self, watchdog_ms: int = 0) -> None:
        """Power-up: IDLE, vented (the latch set), the twin at rest."""
        self.twin.reset()
        self.state = proto.BoardState.IDLE
        self.cause: proto.VentCause | None = None
        self.watchdog_ms = watchdog_ms
        self.p_max: float | None = None
        self.p_abort: float | None = None
        self.setpoint: tuple[float, float] | None = None
        self.clamped = False
        self.last_host_us = 0
        self.host_vent = False  # v2.1: a host VENT/STOP frame arrived this session (it set the latch or found it)
        self.events: list[tuple[proto.Event, int]] = []
        self.bits = proto.VENTED_VALVES
        self.twin.valves = proto.VENTED_VALVES

    # ------------------------------------------------------------ state
    @property
    def vented(self) -> bool:
        """The vent latch is set (IDLE or LATCHED)."""
        return self.state != proto.BoardState.RUN

    @property
    def watchdog_fired(self) -> bool:
        return self.cause == proto.VentCause.WATCHDOG

    @property
    def t_us(self) -> int:
        return int(round(self.twin.t * 1e6))

    def start(self, watchdog_ms: int, p_max_pa: float | None = None, p_abort_pa: float | None = None) -> None:
        """START accepted: RUN, clock 0, latch cleared; vented valves until the first command.

        ``p_max_pa``/``p_abort_pa`` None: no board-side limit (the ``sim`` backend of v1).
        """
        self.reset(watchdog_ms)
        self.state = proto.BoardState.RUN
        self.p_max = p_max_pa
        self.p_abort = p_abort_pa
        self.host_alive()

    def stop(self) -> None:
        """STOP: vent, latch, IDLE (streaming ends)."""
        if self.state == proto.BoardState.RUN:
            self.vent(proto.VentCause.HOST_STOP)
        self.state = proto.BoardState.IDLE

    def host_alive(self) -> None:
        self.last_host_us = self.t_us

    def set_valves(self, bits: int) -> None:
        self.host_alive()
        if self.state != proto.BoardState.RUN:
            return
        self.setpoint = None
        self.clamped = False
        self._drive(bits & (proto.INFLATE | proto.EXHAUST))

    def set_pressure(self, setpoint: float, band: float) -> None:
        self.host_alive()
        if self.state != proto.BoardState.RUN:
            return
        sp = float(setpoint)
        self.clamped = False
        if self.clamp_p_max and self.p_max is not None and sp > self.p_max:
            sp, self.clamped = self.p_max, True
        self.setpoint = (sp, float(band))

    def vent(self, cause: proto.VentCause = proto.VentCause.HOST_VENT) -> None:
        """Exhaust open, inflate closed, pressure loop off; latched until the next START (RUN -> LATCHED)."""
        if cause in (proto.VentCause.HOST_VENT, proto.VentCause.HOST_STOP):
            self.host_vent = True
        if self.state == proto.BoardState.RUN:
            self.state = proto.BoardState.LATCHED
            self.cause = proto.VentCause(cause)
            self.events.append((proto.Event.VENTED, int(cause)))
        self.setpoint = None
        self.clamped = False
        self._drive(proto.VENTED_VALVES)

    def _drive(self, bits: int) -> None:
        if bits != self.bits:
            self.bits = bits
            self.twin.command_valves(bits)

    # ------------------------------------------------------------ measurement
    def measured_pressure(self) -> float:
        """The board's own pressure reading (Pa gauge): the sensed pressure, or the faulted ADC reading."""
        if self.pressure_counts_fault is None:
            return self.twin.p_sensed + self.pressure_offset_pa
        return mpx_pressure(counts_to_volts(self.pressure_counts_fault, self.cfg.adc), self.cfg.pressure_sensor)

    def noiseless_counts(self) -> tuple[int, int]:
        """(flex, pressure) counts without ADC noise (what a frozen channel holds)."""
        return self.twin.sample(None)

    # ------------------------------------------------------------ firmware loop
    def _pressure_loop(self, p: float) -> None:
        sp, band = self.setpoint
        if p < sp - band:
            self._drive(proto.INFLATE)
        elif p > sp + band:
            self._drive(proto.EXHAUST)
        else:
            self._drive(0)

    def _check(self) -> None:
        if self.state != proto.BoardState.RUN:
            return
        silent_us = self.t_us - self.last_host_us
        if self.watchdog_ms and silent_us > 1000 * self.watchdog_ms:
            self.events.append((proto.Event.WATCHDOG, silent_us // 1000))
            self.vent(proto.VentCause.WATCHDOG)
            return
        p = self.measured_pressure()
        if self.enforce_p_abort and self.p_abort is not None and p >= self.p_abort:
            self.events.append((proto.Event.OVERPRESSURE, int(max(p, 0.0))))
            self.vent(proto.VentCause.OVERPRESSURE)
            return
        if self.setpoint is not None:
            self._pressure_loop(p)

    def advance(self, duration: float) -> None:
        """Run the twin and the firmware for ``duration`` seconds."""
        steps = int(round(duration / self.cfg.dt))
        per_loop = max(1, int(round(self.LOOP_DT / self.cfg.dt)))
        for i in range(steps):
            if i % per_loop == 0:
                self._check()
            self.twin.substep()

    def flags(self) -> int:
        f = 0
        if self.vented:
            f |= proto.FLAG_VENTED
        if self.cause == proto.VentCause.WATCHDOG:
            f |= proto.FLAG_WATCHDOG
        if self.cause == proto.VentCause.OVERPRESSURE:
            f |= proto.FLAG_OVERPRESSURE
        if self.host_vent:
            f |= proto.FLAG_HOST_VENT
        if self.setpoint is not None:
            f |= proto.FLAG_PRESSURE_LOOP
        if self.clamped:
            f |= proto.FLAG_CLAMPED
        return f

    def sample(self) -> tuple[int, int, int, int]:
        """(flex counts, pressure counts, driven valve bits, flags) now, with ADC noise and any channel fault."""
        fc, pc = self.twin.sample(self.rng)
        if self.pressure_offset_pa:
            pc = offset_counts(pc, self.pressure_offset_pa, self.cfg)
        if self.flex_counts_fault is not None:
            fc = self.flex_counts_fault
        if self.pressure_counts_fault is not None:
            pc = self.pressure_counts_fault
        return fc, pc, self.bits, self.flags()

    def truth(self) -> dict[str, float]:
        return {"q_true": self.twin.q, "qdot_true": self.twin.qdot, "p_true": self.twin.p}


def offset_counts(counts: int, offset_pa: float, cfg: TwinConfig) -> int:
    """A pressure reading shifted by ``offset_pa`` on the ADC's count grid (clipped to its range)."""
    adc, ps = cfg.adc, cfg.pressure_sensor
    per_count = mpx_pressure(counts_to_volts(1, adc), ps) - mpx_pressure(0.0, ps)
    return int(min(max(counts + round(offset_pa / per_count), 0), adc.full_scale))


class SimRig(Rig):
    """The ``sim`` backend: the twin stepped one loop period per :meth:`read` (no wall clock).

    The board logic is the firmware's (:class:`Board`): with ``p_max_pa``/``p_abort_pa``
    it clamps PRESSURE set-points and latches the vent on over-pressure like a v2
    board; None leaves them off. Samples carry ``seq`` = tick mod 65536, the SENSOR
    payload the board would send (session 0), and ``t_host`` NaN (no host-time checks).
    The watchdog is off: nothing can silence the host in a simulation.
    """

    name = "sim"
    paced = False

    def __init__(self, cfg: TwinConfig, calibration: AngleMap, seed: int | None = None, *,
                 p_max_pa: float | None = None, p_abort_pa: float | None = None) -> None:
        self.board = Board(cfg, seed)
        self.conv = Conversion(cfg, calibration)
        self.p_max_pa = p_max_pa
        self.p_abort_pa = p_abort_pa
        self.period = 0.0
        self._started = False
        self._first = True
        self._k = 0
        self.vent_acknowledged = False
        self.vented_by: str | None = None
        self.last_command_seq = None

    def start(self, rate_hz: float) -> None:
        self.period = 1.0 / rate_hz
        self.board.start(0, self.p_max_pa, self.p_abort_pa)
        self._started = True
        self._first = True
        self._k = 0
        self.vent_acknowledged = False
        self.last_command_seq = None

    def read(self, timeout: float = 0.0) -> SensorSample:
        if not self._first:
            self.board.advance(self.period)
        self._first = False
        self.board.events.clear()  # nobody to send them to
        fc, pc, valves, flags = self.board.sample()
        seq = self._k & 0xFFFF
        self._k += 1
        ack = self.last_command_seq or 0
        payload = proto.PAYLOADS[proto.FrameType.SENSOR].pack(0, fc, pc, valves, flags, ack)
        return self.conv.sample(self.board.t_us, fc, pc, flags, valves, seq, self.board.truth(), payload=payload,
                                ack_seq=ack)

    def command(self, cmd) -> None:
        # the twin's board acts on a command at once: it is acknowledged by the next sample
        self.last_command_seq = 0 if self.last_command_seq is None else (self.last_command_seq + 1) & 0xFFFF
        if isinstance(cmd, ValveCommand):
            self.board.set_valves(cmd.bits)
        elif isinstance(cmd, PressureCommand):
            self.board.set_pressure(cmd.setpoint_pa, cmd.band_pa)
        else:
            raise TypeError(f"unknown command {cmd!r}")

    def vent(self) -> bool:
        self.board.vent()
        self.vent_acknowledged = self.board.vented
        self.vented_by = "host" if self.vent_acknowledged else None
        return self.vent_acknowledged

    def close(self) -> None:
        self.vent()
