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
  with Gaussian noise (:mod:`study.rig.sensors`).

Integration: semi-implicit Euler at ``[integration].dt`` (2 kHz by default).
:class:`Board` adds what the firmware does (command handling, optional pressure
hysteresis loop at 1 kHz, watchdog); :class:`SimRig` exposes it as a :class:`Rig`.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq

from softsmc import plant as pk
from study.rig import protocol as proto
from study.rig.config import TwinConfig
from study.rig.interface import Conversion, PressureCommand, Rig, SensorSample, ValveCommand
from study.rig.sensors import AngleMap, adc_counts, flex_volts, mpx_volts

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
    """What the firmware does with the twin: valve/pressure commands, venting, watchdog.

    The pressure loop (PRESSURE frames) is a bang-bang hysteresis on the sensed
    pressure evaluated every ``loop_dt`` (1 ms). The watchdog vents when no valid
    host frame arrived for ``watchdog_ms`` (0 disables it).
    """

    LOOP_DT = 0.001

    def __init__(self, cfg: TwinConfig, seed: int | None = None) -> None:
        self.twin = Twin(cfg)
        self.cfg = cfg
        self.rng = np.random.default_rng(cfg.seed if seed is None else seed)
        self.reset()

    def reset(self, watchdog_ms: int = 0) -> None:
        self.twin.reset()
        self.vented = False
        self.watchdog_fired = False
        self.watchdog_ms = watchdog_ms
        self.setpoint: tuple[float, float] | None = None
        self.last_host_us = 0
        self.bits = 0

    @property
    def t_us(self) -> int:
        return int(round(self.twin.t * 1e6))

    def host_alive(self) -> None:
        self.last_host_us = self.t_us

    def set_valves(self, bits: int) -> None:
        self.host_alive()
        if self.vented:
            return
        self.setpoint = None
        self._drive(bits & (proto.INFLATE | proto.EXHAUST))

    def set_pressure(self, setpoint: float, band: float) -> None:
        self.host_alive()
        if self.vented:
            return
        self.setpoint = (float(setpoint), float(band))

    def vent(self) -> None:
        self.vented = True
        self.setpoint = None
        self._drive(proto.EXHAUST)

    def start(self, watchdog_ms: int) -> None:
        self.reset(watchdog_ms)
        self.host_alive()

    def _drive(self, bits: int) -> None:
        if bits != self.bits:
            self.bits = bits
            self.twin.command_valves(bits)

    def _pressure_loop(self) -> None:
        sp, band = self.setpoint
        p = self.twin.p_sensed
        if p < sp - band:
            self._drive(proto.INFLATE)
        elif p > sp + band:
            self._drive(proto.EXHAUST)
        else:
            self._drive(0)

    def advance(self, duration: float) -> None:
        """Run the twin and the firmware for ``duration`` seconds."""
        steps = int(round(duration / self.cfg.dt))
        per_loop = max(1, int(round(self.LOOP_DT / self.cfg.dt)))
        for i in range(steps):
            if i % per_loop == 0:
                if self.watchdog_ms and not self.vented and self.t_us - self.last_host_us > 1000 * self.watchdog_ms:
                    self.watchdog_fired = True
                    self.vent()
                if self.setpoint is not None and not self.vented:
                    self._pressure_loop()
            self.twin.substep()

    def flags(self) -> int:
        f = 0
        if self.vented:
            f |= proto.FLAG_VENTED
        if self.watchdog_fired:
            f |= proto.FLAG_WATCHDOG
        if self.setpoint is not None:
            f |= proto.FLAG_PRESSURE_LOOP
        return f

    def sample(self) -> tuple[int, int, int, int]:
        """(flex counts, pressure counts, applied valve bits, flags)."""
        fc, pc = self.twin.sample(self.rng)
        return fc, pc, self.twin.valves, self.flags()

    def truth(self) -> dict[str, float]:
        return {"q_true": self.twin.q, "qdot_true": self.twin.qdot, "p_true": self.twin.p}


class SimRig(Rig):
    """The ``sim`` backend: the twin stepped one loop period per :meth:`read` (no wall clock)."""

    name = "sim"
    paced = False

    def __init__(self, cfg: TwinConfig, calibration: AngleMap, seed: int | None = None) -> None:
        self.board = Board(cfg, seed)
        self.conv = Conversion(cfg, calibration)
        self.period = 0.0
        self._started = False
        self._first = True

    def start(self, rate_hz: float) -> None:
        self.period = 1.0 / rate_hz
        self.board.start(watchdog_ms=0)
        self._started = True
        self._first = True

    def read(self, timeout: float = 0.0) -> SensorSample:
        if not self._first:
            self.board.advance(self.period)
        self._first = False
        fc, pc, valves, flags = self.board.sample()
        return self.conv.sample(self.board.t_us, fc, pc, flags, valves, 0, self.board.truth())

    def command(self, cmd) -> None:
        if isinstance(cmd, ValveCommand):
            self.board.set_valves(cmd.bits)
        elif isinstance(cmd, PressureCommand):
            self.board.set_pressure(cmd.setpoint_pa, cmd.band_pa)
        else:
            raise TypeError(f"unknown command {cmd!r}")

    def vent(self) -> None:
        self.board.vent()

    def close(self) -> None:
        self.board.vent()
