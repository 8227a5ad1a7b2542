"""``python -m study experiment``: the hardware experiment of section 5.3 on a rig.

Runs the experimental schemes with the Appendix B experiment gains (A5) along the
experiment trajectory (A8) on ``--rig sim`` (digital twin), ``serial:PORT`` (a board
or the pty firmware emulator) or ``replay:LOG`` (a recorded run). The controllers are
the library's compiled laws, stepped by :class:`softsmc.runtime.DiscreteController`
at the loop rate; the controller's model is (36) without stiffness (A3), and the
pressure command p = u/k_p is limited to [0, p_max].

HOSM+FTSM is excluded by default for safety, as in the paper (A8); ``--scheme
hosm-ftsm`` runs it on the twin (or a replay) only.

Outputs: ``--out`` is a folder of run folders; every run gets a new one and never
touches the others (docs/experiment.md, "Run folders")::

    OUT/latest -> 20261214T172326Z-sim       the most recently started run
    OUT/20261214T172326Z-sim/
        .softsmc-running                    while the run is written (a crashed run keeps it)
        .softsmc-manifest.json              written when the run ends (status, schemes, files)
        logs/run.json, logs/run_summary.json
        logs/<scheme>/part-*.parquet, summary.json, recording.rrd
        analysis/                           only if every scheme completed (or by analyze-experiment)

Nothing is written before the rig has opened. SIGINT, SIGTERM and SIGHUP stop the
run the same way (vent, STOP, flush the logs, close the recording, write the
summary) and the closing sequence is shielded from a second signal.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import datetime as _dt
import json
import math
import os
import signal
import sys
from pathlib import Path

import softsmc
from softsmc.runtime import DiscreteController
from study.common import rrd
from study.common.cli import STOP_SIGNALS, check_seed, progress, shielded, stop_signals
from study.common.io import StudyError, check_out, write_manifest
from study.experiment.rig import logs as runlogs
from study.experiment.rig.factory import open_rig
from study.experiment.rig.logs import LATEST, RUN_KIND, RUN_MARKER, PartLogger, log_folder, read_run_json, write_json
from study.experiment.rig.loop import STOP_REASONS, run_loop
from study.experiment.rig.record import SUMMARY_FILE, LiveRecorder, blueprint, write_summary
from study.experiment.rig.replay import logged_ticks
from study.experiment.rig.sensors import AngleMap, FileCalibration, LinearCalibration
from study.experiment.rig.valves import make_policy
from study.settings.experiment import (
    CONTROLLER_MODELS,
    VALVE_MODES,
    ExperimentConfig,
    TwinConfig,
    load_experiment,
    load_twin,
)

FTSM = "hosm-ftsm"
FTSM_NOTE = ("excluded by default for safety, as in the paper (A8); `--scheme hosm-ftsm` runs it on "
             "the twin (--rig sim) or a replay, never on hardware")
COMMAND = "python -m study experiment"
APPLICATION_ID = "softsmc-experiment"
#: stop reasons this command adds when the loop itself could not return a summary
HOST_STOPS = {
    "interrupted": "a stop signal (SIGINT/Ctrl-C, SIGTERM or SIGHUP)",
    "host_error": "the host program failed (see stop_detail)",
}


def controller_model(exp, twin, plant: softsmc.PlantParams) -> softsmc.PlantParams:
    """The controller's model of the plant: (36) alone ("paper", A3) or with the twin's nominal elastomer."""
    if exp.controller_model == "paper":
        return plant
    mech = twin.mechanics
    return softsmc.PlantParams(m=mech.m, L=mech.L, kp=mech.kp, g=mech.g, stiffness=mech.stiffness,
                               damping=mech.damping, full_gravity=mech.full_gravity)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rig", default="sim", help="sim | serial:PORT | replay:RUN (a run folder, its logs/ or an "
                   "--out folder of runs: its latest run) (default sim)")
    p.add_argument("--scheme", default="all",
                   help="all (the four experimental schemes; HOSM+FTSM " + FTSM_NOTE + ") or NAME[,NAME...] of "
                   + ", ".join(softsmc.SCHEME_NAMES) + " (default all)")
    p.add_argument("--duration", type=float, default=None,
                   help="seconds per scheme, a positive finite number (default: experiment.toml's 40, or the "
                        "replayed log's)")
    p.add_argument("--calibration",
                   help="calibration.json (volts -> angle); default: the linear map of experiment.toml")
    p.add_argument("--out", default="results/experiment",
                   help="folder of run folders (default results/experiment). Each run goes into a NEW folder "
                        "OUT/<UTC time>-<rig>/ and OUT/latest points to it; earlier runs are never touched. An "
                        "--out holding anything but this command's run folders is refused")
    p.add_argument("--config", help="experiment settings (default data/configs/experiment.toml)")
    p.add_argument("--twin", help="twin / rig electronics parameters (default data/configs/twin.toml)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="override a setting, e.g. --set safety.max_dt=0.02 (experiment.toml) or --set "
                        "twin.chamber.volume=3e-5 (twin.toml); VALUE is TOML, repeatable")
    p.add_argument("--valve-mode", choices=VALVE_MODES, help="override [pressure].valve_mode (default: the config's)")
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
    if not names:
        raise StudyError(f"--scheme {text!r} names no scheme")
    for n in names:
        try:
            softsmc.get_scheme(n)
        except ValueError as exc:
            raise StudyError(str(exc)) from None
    if FTSM in names and rig_kind == "serial":
        raise StudyError("HOSM+FTSM is " + FTSM_NOTE)
    return names


def check_duration(value: float | None) -> float | None:
    """``--duration``: None (the default) or a positive finite number of seconds."""
    if value is None:
        return None
    if not (math.isfinite(value) and value > 0):
        raise StudyError(f"--duration must be a positive finite number of seconds, got {value:g}")
    return float(value)


# ---------------------------------------------------------------- run folders
def _ignorable(p: Path) -> bool:
    """Transient entries of a runs folder: the latest pointer being replaced, check_out's write probes."""
    return p.name.startswith((f".{LATEST}.tmp-", ".write-test-"))


def check_runs_folder(out: str | Path) -> Path:
    """Resolve ``--out`` (a folder of run folders) and refuse it by the ownership rule of :mod:`study.common.io`.

    Allowed: a new or empty folder, or one holding only run folders of this command and its
    ``latest`` pointer. Refused (nothing touched): anything else in it, the source tree,
    the git repository or a folder containing it, an unwritable place.
    """
    out = Path(out).expanduser().resolve()
    if out.exists() and not out.is_dir():
        raise StudyError(f"--out {out} exists and is not a folder")
    probe = out / "new-run"
    try:  # what a new run folder inside it must pass: not in the source tree, writable
        check_out(probe, within=out)
    except StudyError as exc:
        raise StudyError(str(exc).replace(str(probe), str(out))) from None
    top = next((d for d in (Path.cwd().resolve(), *Path.cwd().resolve().parents) if (d / ".git").exists()), None)
    if top is not None and (top == out or out in top.parents):
        raise StudyError(f"--out {out} is or contains the git repository {top}; choose a folder inside it "
                         "(e.g. results/experiment) or elsewhere")
    entries = [p for p in out.iterdir() if not _ignorable(p)] if out.is_dir() else []
    foreign = [p.name for p in entries if not (runlogs.is_run_dir(p) or (p.name == LATEST and p.is_symlink())
                                               or (p.name == runlogs.LATEST_FILE and p.is_file()))]
    if foreign:  # a folder another command of this package owns (its manifest) is not a folder of runs either
        shown = ", ".join(sorted(foreign)[:4]) + (f" and {len(foreign) - 4} more" if len(foreign) > 4 else "")
        if runlogs.is_run_dir(out):  # X02: a run folder of the current layout is not "old"
            raise StudyError(f"--out {out} is itself a run folder of this command; --out takes the folder that "
                             f"holds the run folders (here {out.parent}) or a new folder")
        hint = (" (an experiment folder of the old layout, logs/ directly inside: give a new --out)"
                if (out / "logs" / "run.json").is_file() else "")
        raise StudyError(f"--out {out} holds entries that are not run folders of this command ({shown}){hint}; "
                         "nothing in it is touched: choose an empty or new folder")
    return out


def new_run_folder(root: Path, kind: str) -> Path:
    """Create ``root/<UTC time>-<kind>`` (never an existing name), mark it as running, point ``latest`` at it."""
    root.mkdir(parents=True, exist_ok=True)
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    for i in range(1, 1000):
        run = root / (f"{stamp}-{kind}" if i == 1 else f"{stamp}-{kind}-{i}")
        try:
            run.mkdir()
        except FileExistsError:
            continue
        break
    else:
        raise StudyError(f"--out {root}: could not find a new run folder name for {stamp}-{kind}")
    marker = {"kind": RUN_KIND, "pid": os.getpid(), "started": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
              "command": " ".join([COMMAND, *sys.argv[2:]])}
    (run / RUN_MARKER).write_text(json.dumps(marker) + "\n")
    runlogs.set_latest(root, run)
    return run


# ---------------------------------------------------------------- signals
class SignalLog:
    """Remember every stop signal that arrives; hand the **first** on to :mod:`study.common.cli`'s handler
    (which raises :class:`study.common.cli.Interrupted`, or defers it inside :func:`study.common.cli.shielded`)
    and sets the exit status. Later signals are only recorded: once a stop is under way nothing
    may interrupt its vent, STOP, flush and summary, not even between two shielded sections."""

    def __init__(self) -> None:
        self.seen: list[int] = []

    def __enter__(self) -> SignalLog:
        self._old = {s: signal.getsignal(s) for s in STOP_SIGNALS}

        def handler(signum, frame):
            self.seen.append(signum)
            if len(self.seen) > 1:
                return  # a stop is already under way: a second signal is recorded, never raised into it
            old = self._old.get(signum)
            if callable(old):
                old(signum, frame)
            else:
                raise KeyboardInterrupt(signal.Signals(signum).name)

        for s in STOP_SIGNALS:
            signal.signal(s, handler)
        return self

    def __exit__(self, *exc) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)

    @property
    def first(self) -> int | None:
        return self.seen[0] if self.seen else None

    def names(self) -> list[str]:
        return [signal.Signals(s).name for s in self.seen]


# ---------------------------------------------------------------- one scheme
@dataclasses.dataclass
class Plan:
    """Everything a run needs, resolved before the rig opens."""

    rig_spec: str  #: ``--rig`` as given
    kind: str  #: sim | serial | replay
    exp: ExperimentConfig
    twin: TwinConfig
    calibration: AngleMap  #: volts -> angle (rad)
    schemes: list[str]
    duration: float  #: s per scheme
    realtime: bool
    seed: int | None
    gains: object  #: the experiment gain set (softsmc.load_gain_set)
    trajectory: object  #: q_d(t) (softsmc.get_trajectory)
    limits: softsmc.Limits
    model: softsmc.PlantParams  #: the controller's model of the plant
    #: s per scheme where they differ (a replay runs each scheme for the length of its log)
    durations: dict[str, float] = dataclasses.field(default_factory=dict)

    def duration_of(self, scheme: str) -> float:
        return self.durations.get(scheme, self.duration)

    @property
    def rows_per_part(self) -> int:
        return max(1, round(self.exp.part_seconds * self.exp.rate_hz))


class _Columns:
    """A row sink keeping, in float64 arrays (8 bytes a value), the columns the velocity-error series and the
    Summary tab need: closing a run then never re-reads its logs, so a stop takes the same short time however
    long the run was (reading back an hour of parquet parts took seconds)."""

    NAMES = ("t", "angle", "qd", "qd_dot", "qh1", "qh2", "p_ref", "q_true")

    def __init__(self) -> None:
        from array import array

        self.cols = {k: array("d") for k in self.NAMES}
        self.t, self.angle, self.qh2 = self.cols["t"], self.cols["angle"], self.cols["qh2"]

    def append(self, row) -> None:
        for k, col in self.cols.items():
            col.append(row[k])

    def frame(self):
        """The kept columns as a DataFrame (numpy views of the arrays, no copy)."""
        import numpy as np
        import pandas as pd

        return pd.DataFrame({k: np.frombuffer(col, dtype=float) for k, col in self.cols.items()})


class _Progress:
    def __init__(self, bar, every: int) -> None:
        self.bar, self.every, self.n = bar, every, 0

    def append(self, row) -> None:
        self.n += 1
        if self.n % self.every == 0:
            self.bar.update(self.every)


def _guard(errors: list[str], what: str, fn, *a) -> None:
    """Run one step of the closing sequence; a failure is recorded, never skips the next steps."""
    try:
        fn(*a)
    except Exception as exc:  # noqa: BLE001 - every closing step must run
        errors.append(f"{what} failed: {type(exc).__name__}: {exc}")


def run_scheme(plan: Plan, rig, scheme: str, logs: Path, recording_id: str,
               signals: SignalLog, kept: dict | None = None) -> tuple[dict, BaseException | None]:
    """One scheme on ``rig`` (an open rig, or a callable that opens it); the rig is closed on return.
    Returns (summary, a host error to re-raise). ``kept`` (scheme -> :class:`_Columns`) receives the
    columns the Summary tab needs.

    Stop signals never escape: a signal stops the loop (vent), and the closing sequence
    (vent again if the loop could not, close the rig (STOP), flush the logs, close the
    recording segment, write summary.json) runs in a ``finally`` under
    :func:`study.common.cli.shielded`; :class:`SignalLog` never raises a second signal, so
    nothing can cut the closing short.
    """
    exp = plan.exp
    folder = logs / scheme
    n_ticks = int(round(plan.duration_of(scheme) * exp.rate_hz))
    summ = None
    error: BaseException | None = None
    stopped_by_signal = bool(signals.seen)  # a stop already under way: set up, then straight to the closing
    logger = recorder = segment = bar = None
    columns = _Columns()
    d: dict = {}
    opener, rig = (rig, None) if callable(rig) else (None, rig)
    try:
        if opener is not None:
            try:
                with shielded():
                    rig = opener()
            except StudyError as exc:  # e.g. the port vanished between two schemes: a rig stop, not a crash
                d = {"scheme": scheme, "stop_reason": "rig_error", "ticks": 0,
                     "stop_detail": f"opening the rig failed: {exc}", "stop_meaning": STOP_REASONS.get("rig_error", ""),
                     "vent_acknowledged": False, "signals": signals.names()}
                write_json(_mkdir(folder) / "summary.json", d)
                return d, None
        try:
            with shielded():  # the rig is open: set up everything the closing sequence needs, in one piece
                logger = PartLogger(folder, plan.rows_per_part, {"scheme": scheme, "rig": plan.rig_spec})
                segment = rrd.recording(folder / "recording.rrd", APPLICATION_ID, recording_id=recording_id,
                                        blueprint=blueprint(plan.schemes, duration=plan.duration))
                recorder = LiveRecorder(segment.__enter__(), scheme, plan.rows_per_part)
                bar = progress(total=n_ticks, desc=scheme, unit="tick", leave=False)
        except KeyboardInterrupt:
            stopped_by_signal = True  # deferred to the end of the set-up: go straight to the closing sequence
        except Exception as exc:  # noqa: BLE001 - closed below, then re-raised
            error = exc
        if not stopped_by_signal and error is None:
            try:
                recorder.rec.send_property("run", rrd.rr.AnyValues(rig=plan.rig_spec, scheme=scheme,
                                                                   duration=plan.duration_of(scheme),
                                                                   rate_hz=exp.rate_hz))
                controller = DiscreteController(scheme, plan.gains[scheme], plan.model, trajectory=plan.trajectory,
                                                limits=plan.limits, z0=exp.z0)
                summ = run_loop(rig, controller, make_policy(exp), exp, scheme=scheme,
                                duration=plan.duration_of(scheme),
                                realtime=plan.realtime, sinks=(logger, recorder, columns, _Progress(bar, 200)),
                                twin=plan.twin)
            except KeyboardInterrupt:
                stopped_by_signal = True  # the loop may not have vented: the closing sequence vents
            except Exception as exc:  # noqa: BLE001 - a host bug still vents, closes and records
                error = exc
    except KeyboardInterrupt:
        stopped_by_signal = True  # a first signal between the steps above
    finally:
        try:
            with shielded():
                if rig is not None:
                    d = _close_scheme(plan, rig, scheme, folder, summ, logger, recorder, columns, segment, bar,
                                      stopped_by_signal, error, signals)
                if kept is not None and len(columns.t):
                    kept[scheme] = columns
        except KeyboardInterrupt:
            pass  # a signal deferred over the closing: counted by ``signals``; the run stops after this scheme
    return d, error


def _mkdir(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def _close_scheme(plan, rig, scheme, folder, summ, logger, recorder, columns, segment, bar, stopped_by_signal,
                  error, signals) -> dict:
    """The closing sequence of one scheme, safety first: vent, close the rig (STOP), then logs, recording, summary.

    Every step runs even if an earlier one fails (the failures go into ``closing_errors``);
    parts that the set-up never created (None) are skipped.
    """
    errors: list[str] = []
    if summ is None:  # the loop did not return: vent here (the loop's own vent may have been skipped)
        _guard(errors, "vent", rig.vent)
    counters = {}
    with contextlib.suppress(Exception):
        counters = rig.counters()
    _guard(errors, "rig close (vent, STOP)", rig.close)
    rig_ack = getattr(rig, "vent_acknowledged", None)
    if bar is not None:
        _guard(errors, "progress bar", bar.close)
    if logger is not None:
        _guard(errors, "log flush", logger.close)
    if recorder is not None:
        _guard(errors, "recording flush", recorder.close)
        if len(columns.t):
            _guard(errors, "velocity-error series", _send_velocity_error, plan, recorder, columns)
    if segment is not None:
        _guard(errors, "recording close", segment.__exit__, None, None, None)
    rows, parts = (logger.rows, logger.parts) if logger is not None else (0, 0)

    if summ is not None:
        d = summ.as_dict()
    else:
        if error is not None:  # e.g. the board refused or never acknowledged START (a StartError's reason)
            reason = str(getattr(error, "reason", "host_error"))
        else:
            reason = "interrupted"
        d = {"scheme": scheme, "rig": rig.name, "stop_reason": reason,
             "stop_detail": (f"{type(error).__name__}: {error}" if error is not None else
                             "a stop signal arrived while the loop was stopping; its summary was lost, "
                             "counts are from the logs"),
             "ticks": rows, "duration_s": rows / plan.exp.rate_hz, "rate_hz": plan.exp.rate_hz,
             "realtime": plan.realtime or rig.paced, "paced_by_board": rig.paced, "counters": counters,
             "stop_meaning": HOST_STOPS.get(reason) or STOP_REASONS.get(reason, reason)}
    if d.get("stop_reason") == "interrupted":
        d["stop_meaning"] = HOST_STOPS["interrupted"]
        if signals.seen:
            d["stop_detail"] = "signal " + ", then ".join(signals.names())
    # acknowledged if the loop's vent or the close's (serial: VENT, STOP) was confirmed by the board
    if d.get("vent_acknowledged") is True or rig_ack is True:
        d["vent_acknowledged"] = True
    else:
        d["vent_acknowledged"] = None if plan.kind == "replay" else False
    d["signals"] = signals.names()
    d["log_rows"], d["log_parts"] = rows, parts
    d["recording"] = "recording.rrd"
    if errors:
        d["closing_errors"] = errors
    _guard(errors, "summary write", write_json, folder / "summary.json", d)
    return d


def _send_velocity_error(plan, recorder, columns: _Columns) -> None:
    import numpy as np

    from study.experiment.analysis import sg_velocity

    t, angle, qh2 = (np.frombuffer(c, dtype=float) for c in (columns.t, columns.angle, columns.qh2))
    v = sg_velocity(t, angle, plan.exp.savgol_window, plan.exp.savgol_polyorder)
    recorder.send_velocity_error(t, np.degrees(qh2 - v))


# ---------------------------------------------------------------- the command
def plan_run(args) -> tuple[Plan, list[Path]]:
    """Resolve settings, schemes and the replay source; raises StudyError before anything is opened."""
    from study.settings.experiment import split_sets

    exp_sets, twin_sets = split_sets(getattr(args, "sets", None) or [])
    exp = load_experiment(args.config, exp_sets)
    twin = load_twin(args.twin, twin_sets)
    kind = args.rig.partition(":")[0]
    if kind not in ("sim", "serial", "replay"):
        raise StudyError(f"unknown rig {args.rig!r}; use sim, serial:PORT or replay:RUN")
    duration = check_duration(args.duration)
    check_seed(args.seed)
    inputs: list[Path] = []
    logged: dict[str, int] = {}
    if kind == "replay":
        src = log_folder(args.rig.partition(":")[2])
        inputs.append(src.resolve())
        src_meta = read_run_json(src)
        exp = dataclasses.replace(exp, rate_hz=float(src_meta["rate_hz"]), p_max=float(src_meta["p_max"]))
        logged = logged_ticks(src, src_meta["schemes"])  # an interrupted run logged less than run.json planned
        default_schemes = tuple(s for s in src_meta["schemes"] if logged.get(s))
        if not default_schemes:
            raise StudyError(f"replay: the log {src} holds no logged tick of any scheme")
        unlogged = [s for s in src_meta["schemes"] if not logged.get(s)]
        if unlogged and args.scheme == "all":
            print(f"replay: {', '.join(unlogged)} never logged a tick in {src} (the run stopped before): replaying "
                  f"{', '.join(default_schemes)}", file=sys.stderr)
        duration = duration or max(logged.values()) / exp.rate_hz
    else:
        default_schemes = exp.schemes
    if args.valve_mode:
        exp = dataclasses.replace(exp, valve_mode=args.valve_mode)
    if getattr(args, "controller_model", None):
        exp = dataclasses.replace(exp, controller_model=args.controller_model)
    duration = check_duration(float(duration or exp.duration))
    schemes = resolve_schemes(args.scheme, default_schemes, kind)
    durations: dict[str, float] = {}
    if kind == "replay":
        durations = replay_durations(src, schemes, logged, exp.rate_hz, args.duration)
        duration = max(durations.values())
    realtime = args.realtime if args.realtime is not None else kind == "serial"
    calibration = (FileCalibration(args.calibration) if args.calibration
                   else LinearCalibration(exp.cal_v0, exp.cal_slope))
    if args.calibration:  # X06: a map built for other volts stops the run at t = 0; refuse it when loaded
        lo, hi = calibration.model.valid_volts
        if hi < exp.volts_min or lo > exp.volts_max:
            raise StudyError(f"--calibration {args.calibration}: its valid range {lo:g}-{hi:g} V lies outside the "
                             f"flex voltages the rig accepts ([safety] volts_min..volts_max = {exp.volts_min:g}-"
                             f"{exp.volts_max:g} V): built for another sensor or unit; fit it again")
    gs = softsmc.load_gain_set(exp.gains)
    for scheme in schemes:  # a registered extension may lack this gain set's tables: say so before any rig opens
        if scheme in gs.missing:
            try:
                gs[scheme]
            except ValueError as exc:
                raise StudyError(f"--scheme {scheme}: {exc}") from None
    import scipy.signal  # noqa: F401 - the velocity-error series needs it; seconds to import, never when closing

    import study.experiment.analysis  # noqa: F401 - likewise
    plan = Plan(rig_spec=args.rig, kind=kind, exp=exp, twin=twin, calibration=calibration, schemes=schemes,
                duration=duration, realtime=realtime, seed=args.seed, gains=gs,
                trajectory=softsmc.get_trajectory(exp.trajectory), limits=softsmc.Limits(p_min=0.0, p_max=exp.p_max),
                model=controller_model(exp, twin, gs.plant), durations=durations)
    return plan, inputs


def replay_durations(src: Path, schemes: list[str], logged: dict[str, int], rate_hz: float,
                     asked: float | None) -> dict[str, float]:
    """Seconds each replayed scheme runs: the length of its log (E14, X16: an interrupted run logged less than its
    run.json planned), or ``--duration`` if given and no longer than every log. Refused up front: a scheme
    without a log, a ``--duration`` longer than a log."""
    missing = [s for s in schemes if not logged.get(s)]
    if missing:
        have = ", ".join(f"{s} ({n / rate_hz:g} s)" for s, n in logged.items() if n) or "none"
        raise StudyError(f"replay: the log {src} has no logged run of scheme(s) {', '.join(missing)}; it logged: "
                         f"{have}")
    out = {}
    for s in schemes:
        length = logged[s] / rate_hz
        if asked is not None and round(asked * rate_hz) > logged[s]:
            raise StudyError(f"replay: --duration {asked:g} s is longer than the log of {s} in {src} "
                             f"({logged[s]} ticks = {length:g} s); give --duration <= {length:g} or leave it out")
        out[s] = float(asked) if asked is not None else length
    return out


def run(args) -> int:
    from study.common import budget

    plan, inputs = plan_run(args)
    root = check_runs_folder(args.out)
    budget.check_experiment(plan.duration, plan.exp.rate_hz, len(plan.schemes), root)
    for inp in inputs:  # a new run folder may sit beside the replayed run, never inside its logs
        if inp == root or inp in root.parents:
            raise StudyError(f"--out {root} lies inside the replayed log {inp}; choose another folder")
    with stop_signals(), SignalLog() as signals:
        return _run(plan, root, signals)


def _open(plan: Plan, scheme: str):
    return open_rig(plan.rig_spec, plan.exp, plan.twin, plan.calibration, scheme=scheme, seed=plan.seed)


def _run(plan: Plan, root: Path, signals: SignalLog) -> int:
    exp = plan.exp
    rig = run_dir = None
    try:
        with shielded():  # a signal here is deferred: never a rig left open, never half a run folder
            rig = _open(plan, plan.schemes[0])  # nothing is written before the rig has opened
            run_dir = new_run_folder(root, plan.kind)
            logs = run_dir / "logs"
            logs.mkdir()
            write_json(logs / "run.json", _meta(plan, run_dir))
    except KeyboardInterrupt:
        if run_dir is None:  # not reached: the shield defers signals until the block is done
            raise
    except BaseException:
        if rig is not None:
            with shielded():
                rig.close()
        raise
    print(f"experiment on {plan.rig_spec} into {run_dir}: {', '.join(plan.schemes)}; {plan.duration:g} s each at "
          f"{exp.rate_hz:g} Hz{' (real time)' if plan.realtime else ''}; HOSM+FTSM {FTSM_NOTE}", file=sys.stderr)
    summaries: dict[str, dict] = {}
    kept: dict[str, _Columns] = {}
    error: BaseException | None = None
    try:
        for i, scheme in enumerate(plan.schemes):
            if signals.seen and i > 0:
                break  # (a signal before the first scheme still goes through its closing sequence: vent, STOP)
            opener = None if i == 0 else (lambda s=scheme: _open(plan, s))
            d, error = run_scheme(plan, rig if i == 0 else opener, scheme, logs, f"experiment-{run_dir.name}",
                                  signals, kept)
            summaries[scheme] = d
            print(f"  {scheme}: {_scheme_line(d)}", file=sys.stderr)
            if error is not None or d.get("stop_reason") != "completed":
                break
    except KeyboardInterrupt:
        pass  # a first signal between schemes (every rig opened so far is closed); recorded by ``signals``
    status = _status(plan, summaries, signals, error)
    verdict = None
    try:
        with shielded():
            write_json(logs / "run_summary.json", {"status": status, "signals": signals.names(),
                                                   "schemes": summaries})
            verdict = _write_summary(logs, f"experiment-{run_dir.name}", status, summaries, kept)
            extra = {"kind": RUN_KIND, "status": status, "rig": plan.rig_spec, "schemes": plan.schemes,
                     "protected": True, "what": "the raw logs of an experiment run"}
            write_manifest(run_dir, COMMAND, extra=extra)  # at every moment the marker or a manifest says "ours"
            (run_dir / RUN_MARKER).unlink(missing_ok=True)
            write_manifest(run_dir, COMMAND, extra=extra)
    except KeyboardInterrupt:
        pass
    if isinstance(error, StudyError):  # e.g. the board never acknowledged START: one line, exit 2
        raise StudyError(f"{error} (recorded as a failed run in {run_dir})") from None
    if error is not None:
        raise error
    return _report(plan, run_dir, summaries, status, signals, verdict)


def _write_summary(logs: Path, recording_id: str, status: str, summaries: dict,
                   kept: dict | None = None) -> str | None:
    """The recording's Summary tab (``logs/summary.rrd``), also after a stop; returns its verdict line.
    ``kept``: the columns each scheme kept in memory (the logs are then not read back).

    A failure here is reported and never stops the closing sequence (the logs are already written).
    """
    try:
        from study.experiment.analysis import summary_table

        frames = {k: c.frame() for k, c in kept.items()} if kept else None
        meta, tab, found, qd_max = summary_table(logs, frames, summaries)
        sums = dict(summaries if summaries is not None else found)
        return write_summary(logs, APPLICATION_ID, recording_id, status, meta, tab, sums, qd_max)[1]
    except Exception as exc:  # noqa: BLE001 - the summary is a view of the logs; they are what matters
        print(f"warning: the run summary recording could not be written: {type(exc).__name__}: {exc}",
              file=sys.stderr)
        return None


def _meta(plan: Plan, run_dir: Path) -> dict:
    exp, twin = plan.exp, plan.twin
    return {
        "run": run_dir.name, "rig": plan.rig_spec, "schemes": plan.schemes, "duration": plan.duration,
        "rate_hz": exp.rate_hz, "p_max": exp.p_max, "valve_mode": exp.valve_mode,
        "controller_model": exp.controller_model, "gains": exp.gains, "trajectory": exp.trajectory, "z0": exp.z0,
        "realtime": plan.realtime, "calibration": plan.calibration.description, "ftsm_note": FTSM_NOTE,
        "analysis": {"savgol_window": exp.savgol_window, "savgol_polyorder": exp.savgol_polyorder},
        "experiment_config": dataclasses.asdict(exp), "twin_config": dataclasses.asdict(twin),
        "softsmc_version": softsmc.__version__,
        "started": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
    }  # fmt: skip


def _status(plan, summaries, signals, error) -> str:
    """completed | stopped (a safety or rig stop: the headline even if a signal followed) | interrupted | failed."""
    if error is not None:
        return "failed"
    reasons = [d.get("stop_reason") for d in summaries.values()]
    if any(r not in ("completed", "interrupted") for r in reasons):
        return "stopped"
    if "interrupted" in reasons or signals.seen:
        return "interrupted"
    return "completed" if len(reasons) == len(plan.schemes) else "stopped"


def _durations(d: dict) -> str:
    board, host = d.get("duration_board_s"), d.get("duration_host_s")
    parts = []
    if isinstance(board, int | float) and math.isfinite(board):
        parts.append(f"board time {board:.2f} s")
    if isinstance(host, int | float) and math.isfinite(host):
        parts.append(f"host time {host:.2f} s")
    if not parts:
        parts.append(f"{d.get('duration_s', 0.0):.2f} s")
    return ", ".join(parts)


def _scheme_line(d: dict) -> str:
    detail = d.get("stop_detail") or ""
    return f"{d.get('stop_reason')} after {d.get('ticks', 0)} ticks ({_durations(d)}){': ' + detail if detail else ''}"


def _vent_line(plan: Plan, d: dict) -> str:
    ack = d.get("vent_acknowledged")
    if plan.kind == "replay":
        return "replay: there is no actuator to vent"
    if ack is True:
        return "the actuator was vented (the board acknowledged the vent)" if plan.kind == "serial" else \
            "the twin's actuator was vented"
    by = d.get("vented_by") or ""
    if by and by != "host":  # protocol v2.1: the board latched on its own; it never acknowledged the VENT
        return (f"the board did NOT acknowledge the VENT; its flags say its {by} latch vented the actuator: "
                "check by hand that it is depressurised (close the supply, open the exhaust)")
    return ("a VENT was sent but the board did NOT acknowledge it: check by hand that the actuator is "
            "depressurised (close the supply, open the exhaust)")


def _why(plan: Plan, logs: Path, verdict: str | None) -> str:
    """The last console lines: why the result looks as it does (the recording's verdict) and how to look."""
    line = f"why: {verdict}" if verdict else "why: no verdict (the run summary could not be written)"
    if plan.kind == "sim" and plan.exp.controller_model == "paper":
        line += ("\nnote: --rig sim runs the paper's controller model (36) by default, as on hardware "
                 "(docs/experiment.md); --controller-model twin adds the twin's stiffness")
    return line + f"\nsee: rerun {logs / SUMMARY_FILE} {logs}/*/recording.rrd (Summary tab first)"


def _report(plan: Plan, run_dir: Path, summaries: dict, status: str, signals: SignalLog,
            verdict: str | None = None) -> int:
    logs = run_dir / "logs"
    parts = sum(d.get("log_parts", 0) for d in summaries.values())
    wrote = (f"wrote run {run_dir} ({run_dir.parent / LATEST} points to it): logs/run.json, run_summary.json, "
             f"{SUMMARY_FILE} and, per scheme, parquet parts ({parts} in all), summary.json, recording.rrd")
    if status == "completed":
        import pandas as pd

        from study.experiment.analysis import TABLE, analyze, render_table

        try:
            written = analyze(logs, run_dir / "analysis")
        except KeyboardInterrupt:
            print(f"{wrote}\ninterrupted during the analysis: no analysis was written; the run itself is complete "
                  f"(`python -m study analyze-experiment {run_dir}`)")
            return 128 + (signals.first or signal.SIGINT)
        print(render_table(pd.read_csv(run_dir / "analysis" / TABLE)))
        print(f"{wrote}; and {len(written)} files to {run_dir / 'analysis'}: " + ", ".join(p.name for p in written))
        print(_why(plan, logs, verdict))
        return 0
    last = summaries[list(summaries)[-1]] if summaries else {"stop_reason": "interrupted", "stop_detail": ""}
    reason = last.get("stop_reason", "?")
    meaning = last.get("stop_meaning") or STOP_REASONS.get(reason) or HOST_STOPS.get(reason, "")
    word = "INTERRUPTED" if status == "interrupted" else "STOPPED"
    print(f"run {word}: {last.get('scheme', '')}: {reason} ({meaning}): {last.get('stop_detail', '')}")
    print(_vent_line(plan, last) + f"; {_durations(last)} of {plan.duration:g} s ran")
    print(f"{wrote}\nno analysis was written (`python -m study analyze-experiment {run_dir}` analyses the partial "
          "logs, marked INCOMPLETE)")
    print(_why(plan, logs, verdict))
    if status == "interrupted":
        return 128 + (signals.first or signal.SIGINT)
    return 1
