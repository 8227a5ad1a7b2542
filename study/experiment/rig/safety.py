"""Host plausibility checks on the board's sensor stream: :class:`SafetyMonitor`.

The control loop (:func:`study.experiment.rig.loop.run_loop`) shows the monitor every sample,
before the controller is stepped, together with the command it sent last; the
monitor answers ``None`` or a named :class:`Stop` (a reason of
:data:`study.experiment.rig.loop.STOP_REASONS` and a detail with the numbers). On a stop the
loop vents the rig and ends the run with a non-zero exit. The monitor's state is
explicit (:class:`MonitorState`, one dataclass) and its bounds are one frozen
dataclass (:class:`SafetyLimits`) built from ``data/configs/experiment.toml``
``[safety]`` and the chamber, valve and sensor model of ``data/configs/twin.toml``.

Host safety checks
------------------
Numbers in brackets are the values of the shipped configs (200 Hz, p_max = 100 kPa,
p_abort = 130 kPa, the twin's 20 mL chamber behind a C = 0.02 dm^3/(s bar) needle
valve on a 150 kPa supply). The first check that trips names the stop; they run in
this order: the backend's stream anomalies (session, SEQ, its clock verdict), the
board's flags, the reading ranges (angle, flex volts, p_abort, floor), the clock
against the host, p_max with its grace, the board's echo, the pressure response, the
frozen flex, the stream rate.

``foreign_session``
    A sample whose ``session`` differs from the run's (the backend already drops
    frames of other sessions and frames before the START acknowledgement; this is the
    second line).
``seq_conflict``, ``seq_reorder``
    The backend's stream tracker reports, for every board frame (skipped ones too), a
    repeated SEQ with different data (``seq_changed``: two frames claim the same
    number, so one of them is not what the board measured) and a SEQ older than the
    previous one (``seq_backward``: reordered or replayed frames). Either stops the
    run. An exact duplicate (same SEQ, same bytes) carries nothing new: it is dropped
    and counted (``duplicates``), never stepped. A SEQ gap (frames lost or skipped) is
    counted (``seq_gaps``), not a stop.
``clock_backwards``, ``clock_jump``
    The board clock must strictly increase from sample to sample (a 1 s backstep, or
    a glitch that a naive unwrapper takes for a 2**32 wrap, shows here: the backend
    absorbs only a true wrap). It must not gain on the host clock: with ``t_host`` the
    host's receipt time, ``offset = t_board - t_host`` can only fall by delivery
    latency, never rise; a rise of more than ``clock_step_periods`` periods [5 x 5 ms
    = 25 ms] over its running maximum is a jump (a late host read lowers the offset,
    so host stalls never trip it). Without a host clock (``sim``, ``replay``) a board
    step of more than ``clock_step_periods`` periods per frame is a jump. Whatever passes, the
    loop clamps the controller's dt to ``max_dt`` [25 ms] and counts the clamped
    ticks: the adaptive gain never sees a 2210 s step.
``board_watchdog``, ``board_overpressure``, ``board_vented``, ``board_adc_fault``
    SENSOR flags: the board's watchdog vented; the board's own p_abort check on its
    measured pressure vented; the vent latch (VENTED, or HOST_VENT) is set although
    the host never vented (the board vented on its own: a self-vent, an emergency
    input, a reset); an ADC conversion failed.
``sensor_out_of_range``
    A non-finite reading, a flex voltage outside [volts_min, volts_max] (open or
    shorted sensor), an angle outside [angle_min, angle_max].
``pressure_abort``
    A measured pressure above the host's abort limit, at once: ``pressure_abort`` [130 kPa, what START sends
    as the board's p_abort] minus the host's abort margin (protocol v2.1, issue 22: a host that aborts at the
    board's own p_abort overshoots it when the board does not enforce it). The margin is what the chamber can
    fill, at the model's rate at p_abort, while the host reacts: a sample is up to one period old and another
    period passes before the VENT goes out, the inflate valve closes ``valve_delay_off`` later and the sensor
    lags 5 time constants: ``margin = inflate_rate(p_abort) (2 period + valve_delay_off + 5 tau)`` [3.5 kPa at
    130 kPa and 200 Hz with twin.toml; the true pressure then stays below p_abort without the board's help].
``pressure_below_floor``
    The MPX5500DP's output is V = Vs (0.0018 P[kPa] + 0.04) (twin.toml
    ``[pressure_sensor]``): 0 kPa gauge gives Vs x offset = 0.2 V, the bottom of its
    0.2-4.7 V output range, and the chamber, vented to atmosphere, never goes below
    0 kPa. A reading more than ``pressure_floor_margin`` below 0 kPa [12.5 kPa: the
    datasheet's +-2.5 % VFSS accuracy over the 4.5 V span] is a sensor, divider or
    wiring fault. A channel railed at 0 V reads -22.2 kPa and trips at its first
    sample.
``overpressure``
    A measured pressure above p_max + ``p_max_margin`` for longer than
    ``p_max_grace`` [100 + 5 kPa for 50 ms]. The hysteresis policy stops inflating at
    p_ref - band <= p_max - 1 kPa, but it decides once per 5 ms period and the inflate
    valve closes 15 ms later (``valve_delay_off``), while the chamber fills at up to
    176 kPa/s near p_max: up to 20 ms x 176 kPa/s = 3.5 kPa past p_max - 1 kPa, a peak
    near p_max + 2.5 kPa (103.1 kPa measured on the twin, above p_max for at most 8
    ticks), inside the margin. A reading that stays above it (a reading of 120 kPa,
    or a pressure that the exhaust does not bring down) stops the run well before it
    could reach p_abort by a slow drift.
``pressure_unresponsive``
    The pressure must follow the valves (the valve echo of the board: the bits it
    drives, so the check also works in ``board`` mode). Chamber model of twin.toml
    (isothermal, constant volume V, ISO 6358 flow through the series conductance
    C = (C_valve^-3 + C_restrictor^-3)^(-1/3)):

        dp/dt = (T / T_ANR) p_ANR Q / V,   Q = C p_up            (p_down / p_up <= b)
                                          Q = C p_up sqrt(1 - ((p_down/p_up - b)/(1 - b))^2)   (otherwise)

    With the inflate valve open (supply p_s = 150 kPa gauge upstream) the filling rate
    falls as the chamber pressure p rises; with the exhaust open it falls as p
    approaches atmosphere. So while the inflate valve is open and the measured
    pressure stays below p_max, the true pressure rises at least at
    r_in(p_hi) [176 kPa/s at p_max, 248 kPa/s at 0], p_hi the highest reading of the
    episode; while the exhaust is open and the reading stays above
    ``exhaust_check_min`` [10 kPa] it falls at least at r_ex(p_lo) [55 kPa/s at
    10 kPa, 193 kPa/s at 100 kPa], p_lo the lowest reading. An episode starts when the
    valve opens and accumulates the time that valve is open (holds in between add
    nothing: a PWM or hysteresis train is one episode) until the other valve opens.
    Once the open time exceeds the dead time t_d = valve_delay_on + 5 tau_sensor +
    one period [15 + 5 + 5 ms] by ``response_time`` [50 ms], the change of the
    reading since the episode began must be at least

        r(p_extreme) / response_safety_factor x (t_open - t_d) - 3 LSB

    [at least 44 kPa/s x 50 ms = 2.2 kPa of rise; 3 LSB = 0.4 kPa of ADC noise]. The
    safety factor [4] covers the model's uncertainty (volume, conductance, supply)
    and the 200 Hz snapshot of a valve that switches at 1 kHz in ``board`` mode; the
    healthy twin keeps a margin of several times on every scheme and mode
    (tests/study/rig/test_safety.py). A pressure channel frozen or railed inside the range
    (the inflate valve then stays open, the true pressure heads for the supply) trips
    within t_d + response_time [75 ms] of continuous inflation; whatever the duty
    cycle (PWM, the board's loop), an episode admits at most that much open time
    without a visible response, some 75 ms x 248 kPa/s = 19 kPa of true pressure.
    An exhaust opening in between starts a new episode (and lowers the true
    pressure): a reading frozen right at the command could be fed by alternating
    valves, which only the angle loop (the controller sees the actuator bend)
    bounds.
``flex_frozen``
    A bit-identical flex reading for longer than ``flex_frozen_time`` [0.1 s] while
    the measured pressure moved by more than ``flex_frozen_dp`` [1.5 kPa], or for
    longer than ``flex_frozen_time_max`` [1 s] whatever the pressure. Near rest the
    twin's static compliance is k_p / (k_e + m g L / 12) = 3.8e-5 rad/Pa, so 1.5 kPa
    bends it by about 0.057 rad, some 60 ADC counts of flex signal (0.88 V/rad,
    1241 counts/V), and its mechanical time constant is 1/omega_n = 35 ms; 1.5 kPa is
    also three times the range of 20 samples of the pressure channel's 1 LSB
    (134 Pa) rms noise, so noise alone does not make the pressure "move". The second
    bound rests on the flex channel's own ADC noise (1 LSB rms in the twin, inside
    the STM32F103's +-2 LSB): a live channel repeats a count with a probability well
    below 1/2 per conversion, never 200 times in a row; set it to 0 on a rig whose
    ADC is quieter. The controller's adaptive gain climbs while the angle is frozen
    (1.35 -> 5.35 in 20 s in the issue); the stop comes within 0.1-1 s.
``stream_rate``, ``clock_drift``
    Over a sliding window of ``rate_window`` s of host time or rate_window x rate_hz
    frames, whichever fills first [0.5 s, 100 frames], the board's SENSOR frames (all
    of them, skipped ones included) per host second must be rate_hz x (1 +-
    ``rate_tolerance``) [160-240 Hz], and the board-clock duration of the window over
    its host-time duration 1 +- ``rate_tolerance``. The frame count matters: at ten
    times the rate the loop (paced by the stream) would finish its ticks before 0.5 s
    of host time; 100 frames arrive within 50 ms and trip it. A fifth of the rate, or
    a board clock that runs fast or slow, trip it at the first full 0.5 s.
``board_mismatch``
    The board's echo contradicts the commands. A SENSOR frame carries ``ack_seq``, the
    SEQ of the last host frame the board acted on, and the valve bits it drives after
    acting on it: when ``ack_seq`` names one of this run's commands, the echo must be
    exactly that command (VALVES bits; for PRESSURE the PRESSURE_LOOP flag). Where no
    SEQ ties them (the frames before the first command, a rig without SEQ) each
    valve's echoed state must be its state in one of the commands of the last
    valve_delay + ``echo_grace`` s [15 + 50 ms]. The board must have acknowledged the
    command sent ``ack_window`` ago [the echo window, at least the watchdog period:
    100 ms], else its commands do not reach it (or reach it later than the board's
    own watchdog bound on the host). CLAMPED must never be set (the host never asks
    for more than p_max). Off for a replay (its echo answers the recorded run).

All host-time checks need ``t_host`` (a board's stream); on ``sim`` and ``replay``
they are off (``t_host`` is NaN).

What these checks cannot see: a pressure reading that is wrong but plausible and
moving (an offset inside the 12.5 kPa margin, a gain error), a frozen pressure
channel while both valves hold (harmless until a valve opens), a flex channel
frozen at rest with a noise-free ADC (``flex_frozen_time_max`` = 0). The board's own
p_abort check uses the same sensor; a mechanical relief valve below the actuator's
burst pressure is the only protection that does not depend on any sensor.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field

from study.experiment.rig import protocol as proto
from study.experiment.rig.interface import PressureCommand, SensorSample, ValveCommand
from study.experiment.rig.sensors import counts_to_volts, mpx_pressure
from study.experiment.rig.twin import P_ANR, T_ANR, sonic_flow
from study.settings.experiment import Chamber, ExperimentConfig, TwinConfig

#: stops whose faulty sample carries a meaningless board time
CLOCK_STOPS = ("clock_backwards", "clock_jump", "seq_reorder", "seq_conflict")

#: ADC noise allowance of the pressure-response check, in LSB of the pressure channel
NOISE_LSB = 3


@dataclass(frozen=True)
class Stop:
    """A safety stop: ``reason`` (a key of ``study.experiment.rig.loop.STOP_REASONS``) and ``detail`` with the
    numbers."""

    reason: str
    detail: str


@dataclass(frozen=True)
class SafetyLimits:
    """The monitor's bounds, in SI units, derived from the experiment and twin configs (:meth:`from_configs`)."""

    #: s, the loop period 1/rate_hz
    period: float
    #: Pa gauge, the command limit
    p_max: float
    #: Pa gauge, the board's p_abort (START); the host aborts ``abort_margin`` below it
    p_abort: float
    #: Pa gauge, lowest plausible reading (0 kPa = the sensor's 0.2 V floor, minus its accuracy)
    p_floor: float
    #: Pa, allowed overshoot above p_max before the grace runs
    p_max_margin: float
    #: s, how long a reading may stay above p_max + p_max_margin
    p_max_grace: float
    angle_min: float
    angle_max: float
    volts_min: float
    volts_max: float
    #: twin.toml [chamber], for the model's filling and exhaust rates
    chamber: Chamber
    #: Pa/s per (m^3/s ANR): (T/T_ANR) p_ANR / V
    chamber_gain: float
    #: m^3/(s Pa), series sonic conductance of valve + restrictor
    conductance: float
    #: the reading must move at >= 1/this of the model's rate
    response_safety_factor: float
    #: s, valve delay + 5 sensor time constants + one period
    dead_time: float
    #: s of open time beyond the dead time before the response is checked
    response_time: float
    #: Pa, the exhaust response is checked above this reading only
    exhaust_check_min: float
    #: Pa, ADC noise allowance of the response check (NOISE_LSB of the pressure channel)
    noise_pa: float
    flex_frozen_time: float
    flex_frozen_dp: float
    #: s, a bit-identical flex reading longer than this stops whatever the pressure (0: off)
    flex_frozen_time_max: float
    #: us, largest gain of the board clock on the host clock (clock_step_periods periods)
    clock_step_us: float
    #: s, the controller's dt is clamped to this
    max_dt: float
    rate_hz: float
    rate_window: float
    rate_tolerance: float
    #: s, how far the valve echo may lag the command when no SEQ ties them (valve delay + echo_grace)
    echo_window: float
    #: s, the board must acknowledge a command within this (the echo window, at least the watchdog period)
    ack_window: float
    #: Pa, the host's abort sits this far below p_abort (see ``pressure_abort``)
    abort_margin: float = 0.0

    @property
    def host_abort(self) -> float:
        """Pa gauge, the host's immediate abort limit: p_abort - abort_margin."""
        return self.p_abort - self.abort_margin

    @classmethod
    def from_configs(cls, exp: ExperimentConfig, twin: TwinConfig) -> SafetyLimits:
        ch, ps, adc = twin.chamber, twin.pressure_sensor, twin.adc
        if not ch.p_supply > exp.p_max:
            from study.common.io import StudyError

            raise StudyError(f"{twin.source} [chamber].p_supply = {ch.p_supply:g} Pa must exceed {exp.source} "
                             f"[pressure].p_max = {exp.p_max:g} Pa: the supply could not fill the chamber to p_max, "
                             f"and the pressure-response check needs a filling rate there")
        lsb_v = counts_to_volts(1, adc)
        noise_pa = NOISE_LSB * (mpx_pressure(lsb_v, ps) - mpx_pressure(0.0, ps))
        gain = (ch.temperature / T_ANR) * P_ANR / ch.volume
        fill = gain * sonic_flow(ch.p_supply + ch.p_atm, exp.pressure_abort + ch.p_atm, ch.conductance_si,
                                 ch.critical_ratio)
        margin = max(fill, 0.0) * (2 * exp.period + ch.valve_delay_off + 5 * ps.time_constant)
        return cls(
            period=exp.period, p_max=exp.p_max, p_abort=exp.pressure_abort, p_floor=-exp.pressure_floor_margin,
            p_max_margin=exp.p_max_margin, p_max_grace=exp.p_max_grace, angle_min=exp.angle_min,
            angle_max=exp.angle_max, volts_min=exp.volts_min, volts_max=exp.volts_max, chamber=ch,
            chamber_gain=(ch.temperature / T_ANR) * P_ANR / ch.volume, conductance=ch.conductance_si,
            response_safety_factor=exp.response_safety_factor,
            dead_time=max(ch.valve_delay_on, ch.valve_delay_off) + 5 * ps.time_constant + exp.period,
            response_time=exp.response_time, exhaust_check_min=exp.exhaust_check_min, noise_pa=noise_pa,
            flex_frozen_time=exp.flex_frozen_time, flex_frozen_dp=exp.flex_frozen_dp,
            flex_frozen_time_max=exp.flex_frozen_time_max,
            clock_step_us=exp.clock_step_periods * exp.period * 1e6, max_dt=exp.max_dt, rate_hz=exp.rate_hz,
            rate_window=exp.rate_window, rate_tolerance=exp.rate_tolerance,
            echo_window=max(ch.valve_delay_on, ch.valve_delay_off) + exp.echo_grace,
            ack_window=max(max(ch.valve_delay_on, ch.valve_delay_off) + exp.echo_grace, exp.watchdog_ms / 1000),
            abort_margin=margin,
        )  # fmt: skip

    def inflate_rate(self, p: float) -> float:
        """Model filling rate (Pa/s) at gauge pressure p with the inflate valve open, exhaust closed."""
        ch = self.chamber
        return self.chamber_gain * sonic_flow(ch.p_supply + ch.p_atm, p + ch.p_atm, self.conductance,
                                              ch.critical_ratio)

    def exhaust_rate(self, p: float) -> float:
        """Model exhaust rate (Pa/s, positive) at gauge pressure p with the exhaust open, inflate closed."""
        ch = self.chamber
        return self.chamber_gain * sonic_flow(p + ch.p_atm, ch.p_atm, self.conductance, ch.critical_ratio)


@dataclass
class Episode:
    """One valve's open episode for the pressure-response check."""

    valve: str          # "inflate" or "exhaust"
    p0: float           # Pa, reading when it began
    t0_us: int          # board time when it began
    open_us: int = 0    # us the valve was open since
    p_hi: float = -math.inf  # highest / lowest reading since
    p_lo: float = math.inf


@dataclass
class MonitorState:
    """Everything the monitor remembers between samples."""

    samples: int = 0
    prev: SensorSample | None = None
    #: the board answers this run's commands (False for a replay): echo and ack_seq are checked
    echo: bool = True
    #: board time (us) of the first sample
    t0_us: int | None = None
    session: int = 0
    host_vented: bool = False
    #: board time (us) since which the reading is above p_max + margin
    above_since_us: int | None = None
    episode: Episode | None = None
    #: the current run of bit-identical flex readings: its value, start (us), pressure range
    flex_value: float = math.nan
    flex_since_us: int = 0
    flex_p_lo: float = math.inf
    flex_p_hi: float = -math.inf
    #: running maximum of t_board - t_host (us)
    offset_max_us: float = -math.inf
    #: (t_host, SENSOR frames so far, t_us) of recent samples, for the rate window
    window: collections.deque = field(default_factory=collections.deque)
    frames: int = 0
    #: recent commands (board time of the sample they answered, ValveCommand bits or None for PRESSURE, SEQ)
    commands: collections.deque = field(default_factory=collections.deque)
    #: counters
    seq_gaps: int = 0
    duplicates: int = 0
    dt_clamped: int = 0
    min_margin_inflate: float = math.inf   # smallest (observed / required) response seen (diagnostic)
    min_margin_exhaust: float = math.inf


def _ms(us: float) -> str:
    return f"{us / 1e3:.1f} ms"


class SafetyMonitor:
    """Checks every sample against :class:`SafetyLimits`; see the module docstring for each check.

    Use: :meth:`begin` after the rig started (with its session id), then per tick
    :meth:`duplicate` (skip the sample if True), :meth:`check` before the controller
    step (a :class:`Stop` ends the run), :meth:`controller_dt` for the step, and
    :meth:`commanded` after sending the command.
    """

    def __init__(self, limits: SafetyLimits, *, valve_mode: str = "hysteresis") -> None:
        self.limits = limits
        self.valve_mode = valve_mode
        self.state = MonitorState()

    @classmethod
    def from_configs(cls, exp: ExperimentConfig, twin: TwinConfig) -> SafetyMonitor:
        return cls(SafetyLimits.from_configs(exp, twin), valve_mode=exp.valve_mode)

    # ------------------------------------------------------------ lifecycle
    def begin(self, session: int = 0, *, commands_reach_board: bool = True, numbered: bool = False) -> None:
        """A new run: forget everything; ``session`` is the run's session id (0: none).

        ``commands_reach_board`` False (a replay: the echo and ``ack_seq`` are the recorded run's, not
        answers to this run's commands) turns the echo and acknowledgement checks off. ``numbered``: the
        rig numbers its frames (START is host SEQ 0, :meth:`commanded` gets each command's SEQ), so
        ``ack_seq`` says which command an echo answers.
        """
        self.state = MonitorState(session=int(session or 0), echo=bool(commands_reach_board))
        # after START the board drives the vented valves until the first command
        self.state.commands.append((-math.inf, proto.VENTED_VALVES, 0 if numbered else None))

    def vented(self) -> None:
        """The host vented: the board's vent latch is expected from now on."""
        self.state.host_vented = True

    def commanded(self, cmd: ValveCommand | PressureCommand, t_us: int, seq: int | None = None) -> None:
        """The host sent ``cmd`` (its frame's SEQ ``seq``, if the rig numbers them) in answer to the sample at
        board time ``t_us``."""
        bits = cmd.bits if isinstance(cmd, ValveCommand) else None
        self.state.commands.append((t_us, bits, seq))

    def counters(self) -> dict[str, int]:
        st = self.state
        return {"seq_gaps": st.seq_gaps, "duplicates": st.duplicates, "dt_clamped": st.dt_clamped}

    # ------------------------------------------------------------ per sample
    def duplicate(self, s: SensorSample) -> bool:
        """True (and counted) when ``s`` is an exact copy of the previous sample: drop it, do not step."""
        prev = self.state.prev
        if prev is None or s.seq != prev.seq or s.t_us != prev.t_us:
            return False
        if _payload(s) != _payload(prev):
            return False
        self.state.duplicates += 1
        return True

    def controller_dt(self, dt: float) -> float:
        """The dt to step the controller with: never above ``max_dt`` (clamped and counted), never <= 0."""
        lim = self.limits
        if not dt > 0:
            return lim.period
        if dt > lim.max_dt:
            self.state.dt_clamped += 1
            return lim.max_dt
        return dt

    def check(self, s: SensorSample) -> Stop | None:
        """The first check that ``s`` fails, or None. The detail starts with the time since the first
        sample (``t = ... s``); for a clock fault it is the last good sample's time (the faulty one's is
        meaningless)."""
        st = self.state
        prev = st.prev
        if st.t0_us is None:
            st.t0_us = s.t_us
        stop = (self._stream(s, prev) or self._flags(s) or self._ranges(s) or self._clock(s, prev)
                or self._overpressure(s) or self._echo(s) or self._response(s, prev) or self._flex(s)
                or self._rate(s))
        if stop is not None:
            clock = stop.reason in CLOCK_STOPS and prev is not None
            t = ((prev if clock else s).t_us - st.t0_us) * 1e-6
            stop = Stop(stop.reason, f"t = {t:.3f} s{' (last good sample)' if clock else ''}: {stop.detail}")
        st.prev = s
        st.samples += 1
        return stop

    # ------------------------------------------------------------ the checks
    def _stream(self, s: SensorSample, prev: SensorSample | None) -> Stop | None:
        st = self.state
        session = getattr(s, "session", 0)
        if st.session and session and session != st.session:
            return Stop("foreign_session", f"sample of session {session}, the run's is {st.session}")
        anomalies = getattr(s, "anomalies", ())
        repeats = {(a.seq, a.t_us) for a in anomalies if a.kind == "seq_repeat"}
        for a in anomalies:
            if a.kind == "seq_changed":
                return Stop("seq_conflict", a.detail)
            if a.kind == "seq_backward":
                return Stop("seq_reorder", a.detail)
        for a in anomalies:
            if a.kind == "seq_gap":
                st.seq_gaps += max(1, _leading_int(a.detail))
            elif a.kind == "seq_repeat":
                st.duplicates += 1
            elif a.kind == "clock_backward" and (a.seq, a.t_us) not in repeats:
                return Stop("clock_backwards", a.detail)
            elif a.kind == "clock_jump":
                return Stop("clock_jump", a.detail)
        if prev is not None and s.seq == prev.seq and _payload(s) != _payload(prev):
            return Stop("seq_conflict", f"SEQ {s.seq} again with different data")
        return None

    def _flags(self, s: SensorSample) -> Stop | None:
        f = s.flags
        names = proto.flag_names(f) if hasattr(proto, "flag_names") else f"0x{f:02x}"
        if f & proto.FLAG_WATCHDOG:
            return Stop("board_watchdog", f"the board's watchdog vented the actuator (flags {names})")
        over = getattr(proto, "FLAG_OVERPRESSURE", 0)
        if over and f & over:
            return Stop("board_overpressure", f"the board vented on its own p_abort check (flags {names}, "
                                              f"reading {s.pressure_pa / 1e3:.1f} kPa)")
        latched = proto.FLAG_VENTED | getattr(proto, "FLAG_HOST_VENT", 0)
        if f & latched and not self.state.host_vented:
            return Stop("board_vented", f"the board reports its vent latch set although the host never vented "
                                        f"(flags {names}, valves 0x{s.valves:02x})")
        if f & proto.FLAG_ADC_FAULT:
            return Stop("board_adc_fault", f"the board reports an ADC fault (flags {names})")
        return None

    def _ranges(self, s: SensorSample) -> Stop | None:
        lim = self.limits
        if not (math.isfinite(s.angle_rad) and math.isfinite(s.pressure_pa)):
            return Stop("sensor_out_of_range", f"non-finite reading (angle {s.angle_rad}, pressure {s.pressure_pa})")
        if not lim.volts_min <= s.flex_v <= lim.volts_max:
            return Stop("sensor_out_of_range", f"flex voltage {s.flex_v:.3f} V outside [{lim.volts_min}, "
                                               f"{lim.volts_max}] V (open or shorted sensor)")
        if not lim.angle_min <= s.angle_rad <= lim.angle_max:
            lo, hi = math.degrees(lim.angle_min), math.degrees(lim.angle_max)
            return Stop("sensor_out_of_range", f"angle {math.degrees(s.angle_rad):.1f} deg outside "
                                               f"[{lo:.1f}, {hi:.1f}] deg")
        if s.pressure_pa > lim.host_abort:
            return Stop("pressure_abort", f"pressure {s.pressure_pa / 1e3:.1f} kPa above the host's abort limit "
                                          f"{lim.host_abort / 1e3:.1f} kPa (p_abort {lim.p_abort / 1e3:.1f} kPa - "
                                          f"margin {lim.abort_margin / 1e3:.1f} kPa)")
        if s.pressure_pa < lim.p_floor:
            return Stop("pressure_below_floor", f"pressure reading {s.pressure_pa / 1e3:.1f} kPa "
                                                f"({s.pressure_v:.3f} V at the ADC) below the sensor's floor: "
                                                f"0 kPa (0.2 V out) - {-lim.p_floor / 1e3:.1f} kPa")
        return None

    def _clock(self, s: SensorSample, prev: SensorSample | None) -> Stop | None:
        st, lim = self.state, self.limits
        t_host = getattr(s, "t_host", math.nan)
        if prev is not None:
            step = s.t_us - prev.t_us
            if step <= 0:
                return Stop("clock_backwards", f"board clock stepped by {step} us (from {prev.t_us} to {s.t_us} "
                                               f"us): not strictly increasing")
            if not math.isfinite(t_host) and step > lim.clock_step_us * max(1, getattr(s, "frames", 1)):
                return Stop("clock_jump", f"board clock stepped by {_ms(step)} > {_ms(lim.clock_step_us)} "
                                          f"({lim.clock_step_us / 1e6 / lim.period:g} periods)")
        if math.isfinite(t_host):
            offset = s.t_us - t_host * 1e6
            if prev is not None and offset - st.offset_max_us > lim.clock_step_us:
                host_step = (t_host - prev.t_host) * 1e6 if prev is not None else math.nan
                board_step = s.t_us - prev.t_us if prev is not None else math.nan
                return Stop("clock_jump", f"board clock gained {_ms(offset - st.offset_max_us)} on the host "
                                          f"clock (> {_ms(lim.clock_step_us)}): board step {_ms(board_step)}, "
                                          f"host step {_ms(host_step)}")
            st.offset_max_us = max(st.offset_max_us, offset)
        return None

    def _overpressure(self, s: SensorSample) -> Stop | None:
        st, lim = self.state, self.limits
        if s.pressure_pa <= lim.p_max + lim.p_max_margin:
            st.above_since_us = None
            return None
        if st.above_since_us is None:
            st.above_since_us = s.t_us
        held = (s.t_us - st.above_since_us) * 1e-6
        if held > lim.p_max_grace:
            return Stop("overpressure", f"pressure {s.pressure_pa / 1e3:.1f} kPa above p_max "
                                        f"{lim.p_max / 1e3:.1f} + {lim.p_max_margin / 1e3:.1f} kPa for "
                                        f"{held * 1e3:.0f} ms > {lim.p_max_grace * 1e3:.0f} ms")
        return None

    def _echo(self, s: SensorSample) -> Stop | None:
        st, lim = self.state, self.limits
        cmds = st.commands
        keep = s.t_us - lim.ack_window * 1e6
        while len(cmds) > 1 and cmds[1][0] <= keep:  # keep the last command older than the ack window
            cmds.popleft()
        if st.prev is None or not st.echo:
            return None
        names = proto.flag_names(s.flags) if hasattr(proto, "flag_names") else f"0x{s.flags:02x}"
        clamped = getattr(proto, "FLAG_CLAMPED", 0)
        if clamped and s.flags & clamped:
            return Stop("board_mismatch", f"the board clamped a set-point the host sent within p_max "
                                          f"(flags {names})")
        ack = getattr(s, "ack_seq", None)
        old_seq = cmds[0][2] if cmds[0][0] <= keep else None  # in force since the ack window began
        if old_seq is not None and ack is not None and ((ack - old_seq) & 0xFFFF) >= 0x8000:
            return Stop("board_mismatch", f"the board acknowledges host SEQ {ack} only, but SEQ {old_seq} was sent "
                                          f"more than {lim.ack_window * 1e3:.0f} ms ago (its commands do not reach "
                                          f"the board)")
        acked = next((c for c in reversed(cmds) if c[2] is not None and c[2] == ack), None)
        if acked is not None:  # the echo answers exactly this command (the board applies commands at once)
            return self._echo_of(s, [acked], f"host SEQ {ack}, which the board acknowledges,", names)
        horizon = s.t_us - lim.echo_window * 1e6  # no SEQ to match: any command of the echo window
        recent = [c for c in cmds if c[0] > horizon]
        older = [c for c in cmds if c[0] <= horizon]
        return self._echo_of(s, older[-1:] + recent, f"every command of the last {lim.echo_window * 1e3:.0f} ms",
                             names)

    def _echo_of(self, s: SensorSample, cmds: list, which: str, names: str) -> Stop | None:
        """The echo (valve bits, pressure-loop flag) must be what one of ``cmds`` asks for."""
        kinds = {bits is None for _, bits, _ in cmds}
        if kinds == {True}:  # PRESSURE commands only: the board's loop must be on
            if not s.flags & proto.FLAG_PRESSURE_LOOP:
                return Stop("board_mismatch", f"{which} is a PRESSURE set-point, but the board's pressure loop is "
                                              f"off (flags {names})")
            return None
        if kinds == {False} and s.flags & proto.FLAG_PRESSURE_LOOP:
            return Stop("board_mismatch", f"{which} sets the valves, but the board runs its pressure loop "
                                          f"(flags {names})")
        if True in kinds:
            return None  # a mode change among them: either valve state is plausible
        for bit, name in ((proto.INFLATE, "inflate"), (proto.EXHAUST, "exhaust")):
            allowed = {bool(bits & bit) for _, bits, _ in cmds}
            echoed = bool(s.valves & bit)
            if echoed not in allowed:
                want = "open" if allowed == {True} else "closed"
                return Stop("board_mismatch", f"the board drives the {name} valve {'open' if echoed else 'closed'}"
                                              f" (valves 0x{s.valves:02x}) although {which} had it {want}")
        return None

    def _response(self, s: SensorSample, prev: SensorSample | None) -> Stop | None:
        st, lim = self.state, self.limits
        if prev is None:
            return None
        bits = prev.valves  # the valve state during the interval prev -> s
        inflate, exhaust = bool(bits & proto.INFLATE), bool(bits & proto.EXHAUST)
        valve = "inflate" if inflate and not exhaust else "exhaust" if exhaust and not inflate else None
        if inflate and exhaust:
            st.episode = None  # both open: the model says nothing simple
            return None
        ep = st.episode
        if valve is not None and (ep is None or ep.valve != valve):
            ep = st.episode = Episode(valve, prev.pressure_pa, prev.t_us, p_hi=prev.pressure_pa,
                                      p_lo=prev.pressure_pa)
        if ep is None:
            return None
        p = s.pressure_pa
        ep.p_hi, ep.p_lo = max(ep.p_hi, p), min(ep.p_lo, p)
        if valve is not None:
            ep.open_us += max(0, s.t_us - prev.t_us)
        t_eff = (ep.open_us - round(lim.dead_time * 1e6)) * 1e-6  # whole us: 15 periods are exactly 75 ms
        if t_eff < lim.response_time - 1e-9:
            return None
        if ep.valve == "inflate":
            if p >= lim.p_max:
                return None
            rate = lim.inflate_rate(ep.p_hi)
            change = "rise"
            moved = p - ep.p0
        else:
            if p <= lim.exhaust_check_min:
                return None
            rate = lim.exhaust_rate(ep.p_lo)
            change = "fall"
            moved = ep.p0 - p
        required = rate / lim.response_safety_factor * t_eff - lim.noise_pa
        margin = (moved + lim.noise_pa) / (required + lim.noise_pa)
        if ep.valve == "inflate":
            st.min_margin_inflate = min(st.min_margin_inflate, margin)
        else:
            st.min_margin_exhaust = min(st.min_margin_exhaust, margin)
        if moved < required:
            return Stop("pressure_unresponsive",
                        f"the {ep.valve} valve was open for {ep.open_us / 1e3:.0f} ms but the pressure reading went "
                        f"from {ep.p0 / 1e3:.1f} to {p / 1e3:.1f} kPa, a {change} of {moved / 1e3:.2f} kPa; at least "
                        f"{required / 1e3:.2f} kPa was due (1/{lim.response_safety_factor:g} of the chamber model's "
                        f"slowest {change} there, {rate / 1e3:.0f} kPa/s, after {lim.dead_time * 1e3:.0f} ms dead "
                        f"time, less {lim.noise_pa / 1e3:.2f} kPa noise)")
        return None

    def _flex(self, s: SensorSample) -> Stop | None:
        st, lim = self.state, self.limits
        if s.flex_v != st.flex_value:
            st.flex_value, st.flex_since_us = s.flex_v, s.t_us
            st.flex_p_lo = st.flex_p_hi = s.pressure_pa
            return None
        st.flex_p_lo, st.flex_p_hi = min(st.flex_p_lo, s.pressure_pa), max(st.flex_p_hi, s.pressure_pa)
        held = (s.t_us - st.flex_since_us) * 1e-6
        dp = st.flex_p_hi - st.flex_p_lo
        frozen = (f"flex reading frozen at {s.flex_v:.4f} V ({math.degrees(s.angle_rad):.1f} deg) "
                  f"for {held * 1e3:.0f} ms")
        if held > lim.flex_frozen_time and dp > lim.flex_frozen_dp:
            return Stop("flex_frozen", f"{frozen} > {lim.flex_frozen_time * 1e3:.0f} ms while the pressure moved by "
                                       f"{dp / 1e3:.1f} kPa > {lim.flex_frozen_dp / 1e3:.1f} kPa")
        if lim.flex_frozen_time_max and held > lim.flex_frozen_time_max:
            return Stop("flex_frozen", f"{frozen} > {lim.flex_frozen_time_max * 1e3:.0f} ms (a live channel's ADC "
                                       f"noise changes its count; the pressure moved by {dp / 1e3:.1f} kPa)")
        return None

    def _rate(self, s: SensorSample) -> Stop | None:
        st, lim = self.state, self.limits
        t_host = getattr(s, "t_host", math.nan)
        if not math.isfinite(t_host):
            return None
        st.frames += max(1, int(getattr(s, "frames", 1)))
        win = st.window
        win.append((t_host, st.frames, s.t_us))
        n_window = lim.rate_window * lim.rate_hz  # frames a full window holds at the nominal rate

        def full(entry) -> bool:  # the stretch from entry to now spans the window's time or its frames
            return t_host - entry[0] >= lim.rate_window or st.frames - entry[1] >= n_window

        while len(win) > 2 and full(win[1]):
            win.popleft()
        h0, n0, b0 = win[0]
        span = t_host - h0
        if not full(win[0]) or span <= 0:
            return None
        rate = (st.frames - n0) / span
        tol = lim.rate_tolerance
        if abs(rate / lim.rate_hz - 1.0) > tol:
            return Stop("stream_rate", f"{st.frames - n0} SENSOR frames in {span:.3f} s of host time = {rate:.0f} Hz, "
                                       f"outside {lim.rate_hz:g} Hz +- {tol * 100:.0f} %")
        ratio = (s.t_us - b0) * 1e-6 / span
        if abs(ratio - 1.0) > tol:
            return Stop("clock_drift", f"{(s.t_us - b0) * 1e-6:.3f} s of board time in {span:.3f} s of host time "
                                       f"(ratio {ratio:.3f}, outside 1 +- {tol:g})")
        return None


def _payload(s: SensorSample) -> tuple:
    raw = getattr(s, "payload", b"")
    return (raw,) if raw else (s.flex_v, s.pressure_v, s.flags, s.valves)


def _leading_int(text: str) -> int:
    head = text.split(" ", 1)[0]
    return int(head) if head.isdigit() else 1
