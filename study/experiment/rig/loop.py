"""The fixed-rate control loop on a rig, with safety stops and timing statistics.

Each tick: read a sample; show it to the :class:`study.experiment.rig.safety.SafetyMonitor`
(every host plausibility check, before the controller is stepped: a stop never lets
a faulty sample reach the controller); step the softsmc controller
(:class:`softsmc.runtime.DiscreteController`, the compiled law of the simulation
study) at the measured angle with a dt the monitor bounds (``max_dt``); turn its
pressure p = u/k_p, limited to [0, p_max], into valve action; log the row. Pacing:
a board (``rig.paced``) clocks the loop with its sensor stream; otherwise
``realtime=True`` sleeps to a fixed wall-clock schedule and ``realtime=False`` runs
as fast as possible (the twin's own clock still advances exactly one period per tick).

Stop reasons (:data:`STOP_REASONS`, one line each; the checks and their bounds are
documented in :mod:`study.experiment.rig.safety`). Whatever the reason (a stop signal and a
host error included) the loop vents the rig before it returns, inside
:func:`study.common.cli.shielded`: a second signal during the vent and the summary is
deferred, never skips them.
"""

from __future__ import annotations

import gc
import math
import os
import signal
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from study.common.cli import Interrupted, shielded
from study.experiment.rig.interface import PressureCommand, Rig, RigError, ValveCommand
from study.experiment.rig.safety import SafetyMonitor
from study.experiment.rig.valves import limit_pressure
from study.settings.experiment import ExperimentConfig, TwinConfig

STOP_REASONS = {
    "completed": "ran for the full duration",
    "sensor_out_of_range": "a flex reading or the angle left its safe range, or a reading was not finite",
    "pressure_abort": "the measured pressure exceeded the abort limit",
    "pressure_below_floor": "the pressure reading fell below the sensor's output floor (sensor or wiring fault)",
    "overpressure": "the measured pressure stayed above p_max for longer than the grace",
    "pressure_unresponsive": "the pressure did not follow an open valve as the chamber model requires",
    "flex_frozen": "the flex reading stayed bit-identical while the pressure moved",
    "clock_backwards": "the board clock did not strictly increase",
    "clock_jump": "the board clock jumped ahead (of the host clock)",
    "clock_drift": "board-time and host-time durations of the stream disagree",
    "stream_rate": "the board's frame rate left its tolerance",
    "seq_conflict": "a repeated SEQ carried different data",
    "seq_reorder": "a frame arrived with an older SEQ than its predecessor (reordered or replayed)",
    "foreign_session": "a sample of another session reached the loop",
    "board_vented": "the board vented and latched although the host did not vent",
    "board_overpressure": "the board vented on its own p_abort check",
    "board_adc_fault": "the board reports an ADC fault",
    "board_mismatch": "the board's valve echo or mode flags contradict the host's commands",
    "crc_errors": "too many corrupted frames",
    "link_lost": "no sensor frame within the link timeout",
    "board_watchdog": "the board's watchdog vented the actuator",
    "nonfinite_control": "the controller produced a non-finite command",
    "interrupted": "a stop signal (Ctrl-C, SIGTERM, SIGHUP)",
    "end_of_log": "the replayed log ended",
    "rig_error": "the rig backend failed",
    # raised by rig.start (StartError: also a StudyError, a one-line exit 2); listed for summaries that name them
    "start_failed": "the board did not start a session",
    "protocol_version": "the board speaks another protocol version",
    "start_timeout": "no START acknowledgement from the board",
    "start_refused": "the board refused START or acknowledged other limits",
    "pressure_offset": "the zero check found the pressure sensor off zero with the valves vented (before any command)",
    "host_stall": "the host loop stalled longer than the board's watchdog or the link timeout (not a board fault)",
}


@dataclass
class RunSummary:
    """How a run went: why it stopped, how long, timing and link statistics.

    ``duration_s`` is the board-time duration (``duration_board_s``): from the first
    sample to the last on the board's clock, plus one period (each sample stands for
    one period, so n healthy ticks give n/rate_hz). ``duration_host_s`` is the same on
    the host's clock (receipt times of a board's frames; the loop's wall clock
    otherwise, so an unpaced ``sim`` run shows its compute time). ``vent_acknowledged``
    is True only when the rig reports that the board confirmed the vent
    (``rig.vent_acknowledged``); None for a replay (no actuator).
    """

    scheme: str
    rig: str
    stop_reason: str = "completed"
    stop_detail: str = ""
    ticks: int = 0
    duration_s: float = 0.0
    duration_board_s: float = 0.0
    duration_host_s: float = 0.0
    rate_hz: float = 0.0
    realtime: bool = False
    paced_by_board: bool = False
    vent_acknowledged: bool | None = False
    #: who vented as the board reports it: "host" (VENT acknowledged), "watchdog", "overpressure", "board" (the
    #: board latched on its own and never acknowledged the VENT), "" (no confirmation, or no actuator)
    vented_by: str = ""
    interval_mean_us: float = math.nan
    jitter_std_us: float = math.nan
    jitter_p99_us: float = math.nan
    jitter_max_us: float = math.nan
    deadline_misses: int = 0
    compute_mean_us: float = math.nan
    compute_p99_us: float = math.nan
    compute_max_us: float = math.nan
    board_interval_max_us: float = math.nan
    p_ref_max_pa: float = 0.0
    #: ticks whose commanded pressure sat at a limit (0 or p_max)
    saturated_ticks: int = 0
    #: ticks whose controller dt was clamped to max_dt
    dt_clamped_ticks: int = 0
    #: board frames missing between returned samples (lost, dropped or skipped)
    seq_gaps: int = 0
    #: exact duplicate frames dropped
    duplicate_frames: int = 0
    #: smallest (observed / required) pressure change of the response check, per valve (NaN: never checked)
    response_margin_inflate: float = math.nan
    response_margin_exhaust: float = math.nan
    #: ms, the longest the host went between two commands (a host stall shows here; NaN: fewer than 2)
    host_gap_max_ms: float = math.nan
    counters: dict = field(default_factory=dict)

    @property
    def completed(self) -> bool:
        return self.stop_reason == "completed"

    def as_dict(self) -> dict:
        d = asdict(self)
        d["stop_meaning"] = STOP_REASONS.get(self.stop_reason, "")
        return d


def _sleep_until(target: float) -> None:
    while True:
        left = target - time.perf_counter()
        if left <= 0:
            return
        time.sleep(left - 0.0005 if left > 0.002 else 0)  # coarse sleep, then spin the last half ms


def _signal_name(exc: BaseException) -> str:
    if isinstance(exc, Interrupted):
        return signal.Signals(exc.signum).name
    return str(exc) or "SIGINT"


class _Steady:
    """The loop's process settings while it runs (protocol v2.1: a host that does not stall under ordinary
    load): the garbage collector is frozen and off (its pauses are the longest a CPython loop makes), and the
    process's scheduling priority is raised where that is allowed (root: nice -5); both restored on exit."""

    def __enter__(self) -> _Steady:
        self.gc_was = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        self.niced = 0
        try:
            os.nice(-5)
            self.niced = 5
        except (OSError, AttributeError):  # not allowed (not root) or not POSIX: ordinary priority
            pass
        return self

    def __exit__(self, *exc) -> None:
        if self.niced:
            try:
                os.nice(self.niced)
            except OSError:
                pass
        gc.unfreeze()
        if self.gc_was:
            gc.enable()


def _twin_of(rig: Rig) -> TwinConfig:
    """The twin config a rig was built with, else the default twin.toml (its chamber and sensor model)."""
    board = getattr(rig, "board", None)
    cfg = getattr(board, "cfg", None)
    if isinstance(cfg, TwinConfig):
        return cfg
    from study.settings.experiment import load_twin

    return load_twin()


def run_loop(rig: Rig, controller, policy, exp: ExperimentConfig, *, scheme: str, duration: float,
             realtime: bool, sinks=(), max_ticks: int | None = None, twin: TwinConfig | None = None,
             monitor: SafetyMonitor | None = None) -> RunSummary:
    """Run one scheme on ``rig`` for ``duration`` seconds; returns the summary (the rig is vented).

    ``sinks`` receive every logged row (``append(row)``): the parquet logger, the live recording.
    ``twin`` is the chamber/valve/sensor model the safety bounds derive from (default: the rig's own,
    else data/configs/twin.toml); ``monitor`` replaces the default :class:`SafetyMonitor`.
    """
    period = exp.period
    n_ticks = int(round(duration * exp.rate_hz)) if max_ticks is None else max_ticks
    summ = RunSummary(scheme=scheme, rig=rig.name, rate_hz=exp.rate_hz, realtime=realtime or rig.paced,
                      paced_by_board=rig.paced)
    if monitor is None:
        monitor = SafetyMonitor.from_configs(exp, twin if twin is not None else _twin_of(rig))
    walls: list[float] = []
    computes: list[float] = []
    t_board: list[int] = []
    hosts: list[float] = []
    p_max = exp.p_max
    k = 0
    t_us0 = None
    t_prev = None
    t_cmd: float | None = None  # perf_counter of the last command sent
    gap_max = 0.0
    steady = _Steady() if (realtime or rig.paced) else None
    if steady is not None:
        steady.__enter__()
    try:
        if hasattr(controller, "warm_up"):
            controller.warm_up()  # a cold numba cache costs seconds: never inside the watchdog window
        rig.start(exp.rate_hz)
        # a rig without an actuator (replay: vent_acknowledged None) does not answer this run's commands
        monitor.begin(getattr(rig, "session", 0),
                      commands_reach_board=getattr(rig, "vent_acknowledged", False) is not None,
                      numbered=hasattr(rig, "last_command_seq"))
        w0 = time.perf_counter()
        while True:
            if k >= n_ticks:
                summ.stop_reason = "completed"
                break
            if realtime and not rig.paced:
                _sleep_until(w0 + k * period)
            try:
                s = rig.read(exp.link_timeout)
            except RigError as exc:
                summ.stop_reason, summ.stop_detail = exc.reason, str(exc)
                break
            if monitor.duplicate(s):
                continue  # an exact copy of the previous frame: nothing new to act on
            wall = time.perf_counter()
            if t_us0 is None:
                t_us0 = s.t_us
            t = (s.t_us - t_us0) * 1e-6
            stop = monitor.check(s)
            if stop is not None:
                gap = wall - t_cmd if t_cmd is not None else 0.0
                gap_max = max(gap_max, gap)
                summ.stop_reason, summ.stop_detail = _stop_cause(stop, gap, t, exp.watchdog_ms)
                break
            dropped = rig.dropped_frames
            if dropped > exp.crc_error_limit:
                summ.stop_reason = "crc_errors"
                summ.stop_detail = f"t = {t:.3f} s: {dropped} corrupted/malformed frames > limit {exp.crc_error_limit}"
                break
            dt = monitor.controller_dt(period if t_prev is None else t - t_prev)
            state = np.array(controller.state, dtype=float)  # controller state at t (before the step)
            out = controller.step(t, s.angle_rad, dt)
            if not (math.isfinite(out.p) and math.isfinite(out.u)):
                summ.stop_reason, summ.stop_detail = "nonfinite_control", f"t = {t:.3f} s: p = {out.p}, u = {out.u}"
                break
            p_ref = limit_pressure(out.p, p_max)
            if p_ref <= 0.0 or p_ref >= p_max:
                summ.saturated_ticks += 1
            assert 0.0 <= p_ref <= p_max
            cmd = policy(p_ref, s.pressure_pa)
            rig.command(cmd)
            monitor.commanded(cmd, s.t_us, getattr(rig, "last_command_seq", None))
            done = time.perf_counter()
            if t_cmd is not None:
                gap_max = max(gap_max, done - t_cmd)
            t_cmd = done
            walls.append(wall)
            computes.append(done - wall)
            t_board.append(s.t_us)
            hosts.append(getattr(s, "t_host", math.nan))
            summ.p_ref_max_pa = max(summ.p_ref_max_pa, p_ref)
            row = _log_row(k, t, s, wall - w0, done - wall, state, out, p_ref, cmd)
            with shielded():  # a tick is logged whole: a signal never leaves one sink with a row another lacks
                for sink in sinks:
                    sink.append(row)
                t_prev = t
                k += 1
    except KeyboardInterrupt as exc:  # study.common.cli.Interrupted for SIGINT, SIGTERM, SIGHUP
        summ.stop_reason, summ.stop_detail = "interrupted", f"signal {_signal_name(exc)}"
    finally:
        if steady is not None:
            steady.__exit__()
        if t_cmd is not None and k > 1:
            summ.host_gap_max_ms = gap_max * 1e3
        try:
            with shielded():  # a second signal waits until the vent and the summary are done
                _vent(rig, monitor, summ)
                _finish(summ, rig, monitor, k, period, walls, computes, t_board, hosts, exp.late_factor,
                        realtime or rig.paced)
        except KeyboardInterrupt as exc:  # deferred during the vent: it is done; the run must still stop
            if summ.stop_reason == "completed":
                summ.stop_reason = "interrupted"
            summ.stop_detail += f"{'; ' if summ.stop_detail else ''}signal {_signal_name(exc)} during the vent"
    return summ


def _stop_cause(stop, gap_s: float, t: float, watchdog_ms: float) -> tuple[str, str]:
    """(reason, detail) of a safety stop at time ``t``; a board watchdog stop after the host itself was silent
    for ``gap_s`` > the watchdog is the host's stall (the board rightly vented)."""
    if stop.reason == "board_watchdog" and gap_s * 1000 > watchdog_ms:
        return "host_stall", (f"t = {t:.3f} s: the host loop stalled {gap_s * 1e3:.0f} ms between two commands "
                              f"(> watchdog {watchdog_ms} ms), so the board's watchdog vented ({stop.detail})")
    return stop.reason, stop.detail


def _log_row(k: int, t: float, s, wall_s: float, compute_s: float, state: np.ndarray, out, p_ref: float,
             cmd) -> dict:
    """The logged row of tick ``k``: the sample ``s``, the controller's state before the step and its output
    ``out``, the limited reference ``p_ref`` and the command ``cmd`` sent (the columns of docs/experiment.md)."""
    d = out.diag
    return {
        "tick": k, "t": t, "t_us": s.t_us, "wall_s": wall_s, "compute_s": compute_s,
        "angle": s.angle_rad, "flex_v": s.flex_v, "pressure_v": s.pressure_v, "p_meas": s.pressure_pa,
        "flags": s.flags, "valves_applied": s.valves, "seq": s.seq,
        "qd": d["qd"], "qd_dot": d["qd_dot"], "qd_ddot": d["qd_ddot"],
        "qh1": state[0], "qh2": state[1], "qh3": state[2], "z": state[3], "xi": state[4],
        "e1": d["e1"], "e2hat": d["e2hat"], "s": d["s"], "u": out.u, "tau": out.tau,
        "p_ctrl": out.p, "p_ref": p_ref,
        "inflate": int(cmd.inflate) if isinstance(cmd, ValveCommand) else -1,
        "exhaust": int(cmd.exhaust) if isinstance(cmd, ValveCommand) else -1,
        "setpoint": cmd.setpoint_pa if isinstance(cmd, PressureCommand) else math.nan,
        "q_true": s.truth.get("q_true", math.nan), "qdot_true": s.truth.get("qdot_true", math.nan),
        "p_true": s.truth.get("p_true", math.nan),
    }  # fmt: skip


def _vent(rig: Rig, monitor: SafetyMonitor, summ: RunSummary) -> None:
    monitor.vented()
    try:
        rig.vent()
    except Exception as exc:  # noqa: BLE001 - venting must not hide the stop reason
        summ.stop_detail += f" (vent failed: {exc})"
    summ.vent_acknowledged = getattr(rig, "vent_acknowledged", False)
    summ.vented_by = getattr(rig, "vented_by", None) or ""


def _finish(summ: RunSummary, rig: Rig, monitor: SafetyMonitor, k, period, walls, computes, t_board, hosts,
            late_factor, timed) -> None:
    summ.ticks = k
    if t_board:
        summ.duration_board_s = (t_board[-1] - t_board[0]) * 1e-6 + period
        h = np.asarray(hosts, dtype=float)
        if np.isfinite(h).all():
            summ.duration_host_s = float(h[-1] - h[0]) + period
        else:
            summ.duration_host_s = float(walls[-1] - walls[0]) + period
    summ.duration_s = summ.duration_board_s
    mc = monitor.counters()
    summ.dt_clamped_ticks, summ.seq_gaps, summ.duplicate_frames = mc["dt_clamped"], mc["seq_gaps"], mc["duplicates"]
    st = monitor.state
    summ.response_margin_inflate = st.min_margin_inflate if math.isfinite(st.min_margin_inflate) else math.nan
    summ.response_margin_exhaust = st.min_margin_exhaust if math.isfinite(st.min_margin_exhaust) else math.nan
    try:
        summ.counters = rig.counters()
    except Exception:  # noqa: BLE001 - statistics only
        summ.counters = {}
    _timing(summ, walls, computes, t_board, period, late_factor, timed)


def _timing(summ: RunSummary, walls, computes, t_board, period, late_factor, timed) -> None:
    if computes:
        c = np.asarray(computes) * 1e6
        summ.compute_mean_us = float(c.mean())
        summ.compute_p99_us = float(np.percentile(c, 99))
        summ.compute_max_us = float(c.max())
    if len(t_board) > 1:
        summ.board_interval_max_us = float(np.diff(np.asarray(t_board)).max())
    misses = int(np.sum(np.asarray(computes) > period)) if computes else 0
    if timed and len(walls) > 2:
        iv = np.diff(np.asarray(walls)) * 1e6
        dev = iv - period * 1e6
        summ.interval_mean_us = float(iv.mean())
        summ.jitter_std_us = float(dev.std())
        summ.jitter_p99_us = float(np.percentile(np.abs(dev), 99))
        summ.jitter_max_us = float(np.abs(dev).max())
        misses += int(np.sum(iv > late_factor * period * 1e6))
    summ.deadline_misses = misses
