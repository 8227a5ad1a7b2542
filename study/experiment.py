"""``python -m study experiment``: the hardware experiment of section 5.3 on a rig.

Runs the experimental schemes with the Appendix B experiment gains (A5) along the
experiment trajectory (A8) on ``--rig sim`` (digital twin), ``serial:PORT`` (a board
or the pty firmware emulator) or ``replay:LOG`` (a recorded run). The controllers are
the library's compiled laws, stepped by :class:`softsmc.runtime.DiscreteController`
at the loop rate; the controller's model is (36) without stiffness (A3), and the
pressure command p = u/k_p is limited to [0, p_max].

HOSM+FTSM is excluded by default for safety, as in the paper (A8); ``--scheme
hosm-ftsm`` runs it on the twin (or a replay) only.

Outputs under ``--out``::

    logs/run.json, logs/<scheme>/part-*.parquet, logs/<scheme>/summary.json,
    logs/experiment.rrd           written during the run, survive a failure
    analysis/                     table, Figures 10-12, summary (atomically, only if every scheme completed)
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

from tqdm import tqdm

import softsmc
from softsmc.runtime import DiscreteController
from study import rrd
from study.io import StudyError, check_writable
from study.rig.config import CONTROLLER_MODELS, VALVE_MODES, load_experiment, load_twin
from study.rig.interface import open_rig
from study.rig.logs import PartLogger, read_json, read_log, write_json
from study.rig.loop import STOP_REASONS, run_loop
from study.rig.record import LiveRecorder, blueprint
from study.rig.sensors import FileCalibration, LinearCalibration
from study.rig.valves import make_policy

FTSM = "hosm-ftsm"
FTSM_NOTE = ("excluded by default for safety, as in the paper (A8); `--scheme hosm-ftsm` runs it on "
             "the twin (--rig sim) or a replay, never on hardware")


def controller_model(exp, twin, plant: softsmc.PlantParams) -> softsmc.PlantParams:
    """The controller's model of the plant: (36) alone ("paper", A3) or with the twin's nominal elastomer."""
    if exp.controller_model == "paper":
        return plant
    mech = twin.mechanics
    return softsmc.PlantParams(m=mech.m, L=mech.L, kp=mech.kp, g=mech.g, stiffness=mech.stiffness,
                               damping=mech.damping, full_gravity=mech.full_gravity)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rig", default="sim", help="sim | serial:PORT | replay:LOGDIR (default sim)")
    p.add_argument("--scheme", default="all",
                   help="all (the four experimental schemes; HOSM+FTSM " + FTSM_NOTE + ") or NAME[,NAME...] of "
                   + ", ".join(softsmc.SCHEME_NAMES))
    p.add_argument("--duration", type=float, default=None,
                   help="seconds per scheme (default 40, or the replayed log's)")
    p.add_argument("--calibration",
                   help="calibration.json (volts -> angle); default: the linear map of experiment.toml")
    p.add_argument("--out", default="results/experiment", help="output folder (default results/experiment)")
    p.add_argument("--config", help="experiment settings (default data/configs/experiment.toml)")
    p.add_argument("--twin", help="twin / rig electronics parameters (default data/configs/twin.toml)")
    p.add_argument("--valve-mode", choices=VALVE_MODES, help="override [pressure].valve_mode")
    p.add_argument("--controller-model", choices=CONTROLLER_MODELS,
                   help="override [controller].model: 'paper' = (36) alone (default), 'twin' = (36) + the twin's "
                        "nominal elastomer stiffness/damping")
    p.add_argument("--realtime", action=argparse.BooleanOptionalAction, default=None,
                   help="pace the loop by the wall clock (default: on for serial, off for sim and replay)")
    p.add_argument("--seed", type=int, default=None, help="twin noise seed (default: twin.toml's)")


def resolve_schemes(text: str, default: tuple[str, ...], rig_kind: str) -> list[str]:
    if text == "all":
        return list(default)
    names = [s.strip() for s in text.split(",") if s.strip()]
    for n in names:
        try:
            softsmc.get_scheme(n)
        except ValueError as exc:
            raise StudyError(str(exc)) from None
    if FTSM in names and rig_kind == "serial":
        raise StudyError("HOSM+FTSM is " + FTSM_NOTE)
    return names


class _Progress:
    def __init__(self, bar: tqdm, every: int) -> None:
        self.bar, self.every, self.n = bar, every, 0

    def append(self, row) -> None:
        self.n += 1
        if self.n % self.every == 0:
            self.bar.update(self.every)


def run(args) -> int:
    exp = load_experiment(args.config)
    twin = load_twin(args.twin)
    kind = args.rig.partition(":")[0]
    if kind not in ("sim", "serial", "replay"):
        raise StudyError(f"unknown rig {args.rig!r}; use sim, serial:PORT or replay:LOGDIR")
    out = check_writable(args.out)
    logs = out / "logs"
    duration = args.duration
    if kind == "replay":
        from study.rig.replay import log_folder

        src = log_folder(args.rig.partition(":")[2])
        if src.resolve() == logs.resolve():
            raise StudyError(f"--out {out} would overwrite the log being replayed; choose another folder")
        src_meta = read_json(src / "run.json")
        exp = dataclasses.replace(exp, rate_hz=float(src_meta["rate_hz"]), p_max=float(src_meta["p_max"]))
        duration = duration or float(src_meta["duration"])
        default_schemes = tuple(src_meta["schemes"])
    else:
        default_schemes = exp.schemes
    if args.valve_mode:
        exp = dataclasses.replace(exp, valve_mode=args.valve_mode)
    if getattr(args, "controller_model", None):
        exp = dataclasses.replace(exp, controller_model=args.controller_model)
    duration = float(duration or exp.duration)
    if not duration > 0:
        raise StudyError(f"--duration must be > 0, got {duration}")
    schemes = resolve_schemes(args.scheme, default_schemes, kind)
    realtime = args.realtime if args.realtime is not None else kind == "serial"
    calibration = (FileCalibration(args.calibration) if args.calibration
                   else LinearCalibration(exp.cal_v0, exp.cal_slope))
    gs = softsmc.load_gain_set(exp.gains)
    traj = softsmc.get_trajectory(exp.trajectory)
    limits = softsmc.Limits(p_min=0.0, p_max=exp.p_max)
    model = controller_model(exp, twin, gs.plant)

    logs.mkdir(parents=True, exist_ok=True)
    meta = {
        "rig": args.rig, "schemes": schemes, "duration": duration, "rate_hz": exp.rate_hz, "p_max": exp.p_max,
        "valve_mode": exp.valve_mode, "controller_model": exp.controller_model, "gains": exp.gains,
        "trajectory": exp.trajectory, "z0": exp.z0,
        "realtime": realtime, "calibration": calibration.description, "ftsm_note": FTSM_NOTE,
        "analysis": {"savgol_window": exp.savgol_window, "savgol_polyorder": exp.savgol_polyorder},
        "experiment_config": dataclasses.asdict(exp), "twin_config": dataclasses.asdict(twin),
        "softsmc_version": softsmc.__version__,
    }  # fmt: skip
    write_json(logs / "run.json", meta)
    for old in logs.glob("*/summary.json"):
        old.unlink()
    rows_per_part = max(1, round(exp.part_seconds * exp.rate_hz))
    summaries: dict[str, dict] = {}
    print(f"experiment on {args.rig}: {', '.join(schemes)}; {duration:g} s each at {exp.rate_hz:g} Hz"
          f"{' (real time)' if realtime else ''}; HOSM+FTSM {FTSM_NOTE}", file=sys.stderr)
    with rrd.recording(logs / "experiment.rrd", "softsmc-experiment", recording_id=f"experiment-{kind}",
                       blueprint=blueprint(schemes)) as rec:
        rec.send_property("run", rrd.rr.AnyValues(rig=args.rig, duration=duration, rate_hz=exp.rate_hz))
        for scheme in schemes:
            controller = DiscreteController(scheme, gs[scheme], model, trajectory=traj, limits=limits, z0=exp.z0)
            rig = open_rig(args.rig, exp, twin, calibration, scheme=scheme, seed=args.seed)
            logger = PartLogger(logs / scheme, rows_per_part, {"scheme": scheme, "rig": args.rig})
            recorder = LiveRecorder(rec, scheme, rows_per_part)
            n_ticks = int(round(duration * exp.rate_hz))
            bar = tqdm(total=n_ticks, desc=scheme, unit="tick", file=sys.stderr, leave=False,
                       disable=None)
            try:
                summ = run_loop(rig, controller, make_policy(exp), exp, scheme=scheme, duration=duration,
                                realtime=realtime, sinks=(logger, recorder, _Progress(bar, 200)))
            finally:
                bar.close()
                logger.close()
                recorder.close()
                rig.close()
            summaries[scheme] = summ.as_dict()
            write_json(logs / scheme / "summary.json", summaries[scheme])
            if logger.rows:
                import numpy as np

                from study.experiment_analysis import sg_velocity

                df = read_log(logs / scheme)
                v = sg_velocity(df["t"].to_numpy(), df["angle"].to_numpy(), exp.savgol_window, exp.savgol_polyorder)
                recorder.send_velocity_error(df["t"].to_numpy(), np.degrees(df["qh2"].to_numpy() - v))
            print(f"  {scheme}: {summ.stop_reason} after {summ.ticks} ticks ({summ.duration_s:.2f} s)"
                  f"{': ' + summ.stop_detail if summ.stop_detail else ''}", file=sys.stderr)
            if not summ.completed:
                break
    write_json(logs / "run_summary.json", {"schemes": summaries})
    done = [s for s in schemes if summaries.get(s, {}).get("stop_reason") == "completed"]
    if len(done) == len(schemes):
        import pandas as pd

        from study.experiment_analysis import TABLE, analyze, render_table

        written = analyze(logs, out / "analysis")
        print(render_table(pd.read_csv(out / "analysis" / TABLE)))
        print(f"wrote logs to {logs} (parquet parts, summaries, experiment.rrd) and "
              f"{len(written)} files to {out / 'analysis'}: " + ", ".join(p.name for p in written))
        return 0
    last = summaries[list(summaries)[-1]]
    reason = last["stop_reason"]
    print(f"run STOPPED: {reason} ({STOP_REASONS.get(reason, '')}): {last['stop_detail']}\n"
          f"the actuator was vented; logs and recording are in {logs}; no analysis was written "
          f"(run `python -m study analyze-experiment {logs}` to analyse the partial logs)")
    return 130 if reason == "interrupted" else 1
