"""The fixed-rate control loop on a rig, with safety stops and timing statistics.

Each tick: read a sample; check it; step the softsmc controller
(:class:`softsmc.runtime.DiscreteController`, the compiled law of the simulation
study) at the measured angle; turn its pressure p = u/k_p, limited to [0, p_max],
into valve action; log the row. Pacing: a board (``rig.paced``) clocks the loop with
its sensor stream; otherwise ``realtime=True`` sleeps to a fixed wall-clock
schedule and ``realtime=False`` runs as fast as possible (the twin's own clock
still advances exactly one period per tick).

Stop reasons (:data:`STOP_REASONS`): the loop always vents the rig before it
returns, whatever the reason.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from study.rig import protocol as proto
from study.rig.config import ExperimentConfig
from study.rig.interface import PressureCommand, Rig, RigError, SensorSample, ValveCommand
from study.rig.valves import limit_pressure

STOP_REASONS = {
    "completed": "ran for the full duration",
    "sensor_out_of_range": "a sensor reading left its safe range",
    "crc_errors": "too many corrupted frames",
    "link_lost": "no sensor frame within the link timeout",
    "board_watchdog": "the board's watchdog vented the actuator",
    "nonfinite_control": "the controller produced a non-finite command",
    "interrupted": "Ctrl-C",
    "end_of_log": "the replayed log ended",
    "rig_error": "the rig backend failed",
}


@dataclass
class RunSummary:
    """How a run went: why it stopped, how long, timing and link statistics."""

    scheme: str
    rig: str
    stop_reason: str = "completed"
    stop_detail: str = ""
    ticks: int = 0
    duration_s: float = 0.0
    rate_hz: float = 0.0
    realtime: bool = False
    paced_by_board: bool = False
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
    saturated_ticks: int = 0
    counters: dict = field(default_factory=dict)

    @property
    def completed(self) -> bool:
        return self.stop_reason == "completed"

    def as_dict(self) -> dict:
        d = asdict(self)
        d["stop_meaning"] = STOP_REASONS.get(self.stop_reason, "")
        return d


def check_sample(s: SensorSample, exp: ExperimentConfig) -> str | None:
    """Why the sample is unsafe (or None)."""
    if not (math.isfinite(s.angle_rad) and math.isfinite(s.pressure_pa)):
        return f"non-finite reading (angle {s.angle_rad}, pressure {s.pressure_pa})"
    if not exp.volts_min <= s.flex_v <= exp.volts_max:
        return f"flex voltage {s.flex_v:.3f} V outside [{exp.volts_min}, {exp.volts_max}] V (open or shorted sensor)"
    if not exp.angle_min <= s.angle_rad <= exp.angle_max:
        lo, hi = math.degrees(exp.angle_min), math.degrees(exp.angle_max)
        return f"angle {math.degrees(s.angle_rad):.1f} deg outside [{lo:.1f}, {hi:.1f}] deg"
    if s.pressure_pa > exp.pressure_abort:
        return f"pressure {s.pressure_pa / 1e3:.1f} kPa above the abort limit {exp.pressure_abort / 1e3:.1f} kPa"
    if s.flags & proto.FLAG_ADC_FAULT:
        return "board reports an ADC fault"
    return None


def _sleep_until(target: float) -> None:
    while True:
        left = target - time.perf_counter()
        if left <= 0:
            return
        time.sleep(left - 0.0005 if left > 0.002 else 0)  # coarse sleep, then spin the last half ms


def run_loop(rig: Rig, controller, policy, exp: ExperimentConfig, *, scheme: str, duration: float,
             realtime: bool, sinks=(), max_ticks: int | None = None) -> RunSummary:
    """Run one scheme on ``rig`` for ``duration`` seconds; returns the summary (the rig is vented).

    ``sinks`` receive every logged row (``append(row)``): the parquet logger, the live recording.
    """
    period = exp.period
    n_ticks = int(round(duration * exp.rate_hz)) if max_ticks is None else max_ticks
    summ = RunSummary(scheme=scheme, rig=rig.name, rate_hz=exp.rate_hz, realtime=realtime or rig.paced,
                      paced_by_board=rig.paced)
    walls: list[float] = []
    computes: list[float] = []
    t_board: list[int] = []
    p_max = exp.p_max
    k = 0
    t_us0 = None
    t_prev = None
    try:
        if hasattr(controller, "warm_up"):
            controller.warm_up()  # a cold numba cache costs seconds: never inside the watchdog window
        rig.start(exp.rate_hz)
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
            wall = time.perf_counter()
            if t_us0 is None:
                t_us0 = s.t_us
            t = (s.t_us - t_us0) * 1e-6
            dt = period if t_prev is None else t - t_prev
            if dt <= 0:
                dt = period
            why = check_sample(s, exp)
            if why:
                summ.stop_reason, summ.stop_detail = "sensor_out_of_range", f"t = {t:.3f} s: {why}"
                break
            if s.flags & proto.FLAG_WATCHDOG:
                summ.stop_reason = "board_watchdog"
                summ.stop_detail = f"t = {t:.3f} s: board vented (flags 0x{s.flags:02x})"
                break
            dropped = rig.dropped_frames
            if dropped > exp.crc_error_limit:
                summ.stop_reason = "crc_errors"
                summ.stop_detail = f"t = {t:.3f} s: {dropped} corrupted/malformed frames > limit {exp.crc_error_limit}"
                break
            state = np.array(controller.state, dtype=float)  # controller state at t (before the step)
            out = controller.step(t, s.angle_rad, dt)
            if not (math.isfinite(out.p) and math.isfinite(out.u)):
                summ.stop_reason, summ.stop_detail = "nonfinite_control", f"t = {t:.3f} s: p = {out.p}, u = {out.u}"
                break
            p_ref = limit_pressure(out.p, p_max)
            if p_ref != out.p:
                summ.saturated_ticks += 1
            assert 0.0 <= p_ref <= p_max
            cmd = policy(p_ref, s.pressure_pa)
            rig.command(cmd)
            done = time.perf_counter()
            walls.append(wall)
            computes.append(done - wall)
            t_board.append(s.t_us)
            summ.p_ref_max_pa = max(summ.p_ref_max_pa, p_ref)
            d = out.diag
            row = {
                "tick": k, "t": t, "t_us": s.t_us, "wall_s": wall - w0, "compute_s": done - wall,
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
            for sink in sinks:
                sink.append(row)
            t_prev = t
            k += 1
    except KeyboardInterrupt:
        summ.stop_reason, summ.stop_detail = "interrupted", "Ctrl-C"
    finally:
        try:
            rig.vent()
        except Exception as exc:  # noqa: BLE001 - venting must not hide the stop reason
            summ.stop_detail += f" (vent failed: {exc})"
    summ.ticks = k
    summ.duration_s = k * period
    summ.counters = rig.counters()
    _timing(summ, walls, computes, t_board, period, exp.late_factor, realtime or rig.paced)
    return summ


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
