"""Live Rerun recording of an experiment: ``/experiment/<n>_<scheme>/<signal>`` (:func:`entity`).

Rows are buffered and sent with ``send_columns`` once per ``chunk_rows`` (one
second), so the recording grows during the run at negligible cost. The blueprint
has one tab per paper figure (10: angle tracking, 11: observer angle errors, 12:
observer velocity errors) plus tracking error, pressure, z and s, loop timing, a
"Read me" document saying why the twin with the paper's model does not track, and,
first and active, the run's **Summary** (:func:`write_summary`): the angle RMSE beside
the paper's, each scheme's stop reason, the settings (the controller model among them)
and a one-line verdict computed from the run. It is its own closed segment,
``logs/summary.rrd``, written when the run ends, a safety stop included. Legend
names are readable ("STO+LSM pressure (measured)"), the second signal of a pair
(reference pressure, s) is a light tint of the scheme colour, and every series uses MinMax
aggregation. The timeline opens paused.

**Integrity.** A run's recording is written in closed segments, one file per scheme
(``logs/<scheme>/recording.rrd``, all with the run's recording id, so the viewer
merges them: ``rerun RUN/logs/*/recording.rrd``). A segment is closed (footer
written) when its scheme ends, on every stop reason and signal. Only SIGKILL (or a
power cut) can leave the open segment without its footer; :func:`repair` (run by
``analyze-experiment``) rewrites such a segment with ``rerun rrd migrate``, which
keeps every complete message, checks it with ``rerun rrd verify`` and keeps the
original beside it as ``recording.rrd.unrepaired``.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import warnings
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

import softsmc
from study.common import rrd

#: entity signal -> (value of a row, unit, legend name after the scheme's label); the order is the legend order
LIVE_SIGNALS = {
    "reference": (lambda r: math.degrees(r["qd"]), "deg", "desired"),
    "angle": (lambda r: math.degrees(r["angle"]), "deg", "angle"),
    "tracking_error": (lambda r: math.degrees(r["angle"] - r["qd"]), "deg", "tracking error"),
    "obs_angle_error": (lambda r: math.degrees(r["qh1"] - r["angle"]), "deg", "observer angle error"),
    "pressure_ref": (lambda r: r["p_ref"] / 1e3, "kPa", "pressure (reference)"),
    "pressure_meas": (lambda r: r["p_meas"] / 1e3, "kPa", "pressure (measured)"),
    "z": (lambda r: r["z"], "", "adaptive gain z"),
    "s": (lambda r: r["s"], "", "surface s"),
    "compute_time": (lambda r: r["compute_s"] * 1e6, "us", "loop compute time"),
}
#: the second signal of a pair shown in one view is drawn in a light tint of the scheme colour
TINTED = ("pressure_ref", "s")
REFERENCE_COLOR = "#b0b0b0"  # light grey: visible on the dark viewer
AGGREGATION = "MinMax"  # keep the valves' switching band and the surfaces' extremes when zoomed out
NOTES = "/experiment/notes"
SUMMARY = "/experiment/summary"
SUMMARY_FILE = "summary.rrd"  #: the summary segment, beside the per-scheme folders of ``logs/``
#: a scheme "tracks" when its angle RMSE is below this fraction of the error of not moving at all
TRACKS_BELOW = 0.5
NOTES_MD = """# Reading this recording

**If nothing tracks** (angle stuck near 0°, RMSE tens of degrees): that is the expected result of
the twin (`--rig sim`) with the paper's controller model (36), `[controller] model = "paper"`.
The model has no elastomer stiffness: it asks for a few hundred Pa where the actuator needs about
25 kPa per rad, the slow experiment gains cannot make up the difference, and commands below the
1 kPa valve hysteresis band do not open a valve. With `--controller-model twin` (the twin's
stiffness, damping and gravity in the controller's model) STO+LSM, HOSM+LSM and the proposed
scheme track at about twice the paper's errors. See docs/experiment.md,
"Result on the twin, and why it differs from the paper".

Tabs: Figure 10 (angle and desired), tracking error, Figure 11/12 (observer errors),
pressure (one plot per scheme: reference light, measured dark), z and s (one plot each),
loop compute time. The Summary says why the observer errors are large.
"""


DESIRED = "/experiment/0_desired"
PAD = 0.04  #: fraction of a view's time range added at each end (as the simulation recording)


def entity(scheme: str, signal: str) -> str:
    """``/experiment/<n>_<scheme>/<signal>``, n the scheme's place in Table 1 (the registry's order), so that
    the viewer, which orders series by entity path, lists legends in the paper's order. Each scheme's
    reference is ``/experiment/0_desired/<scheme>``: "desired" sorts, and is listed, first."""
    if signal == "reference":
        return f"{DESIRED}/{scheme}"
    return f"/experiment/{list(softsmc.SCHEMES).index(scheme) + 1}_{scheme}/{signal}"


def tint(color: str, amount: float = 0.55) -> str:
    """``color`` mixed with white by ``amount`` (0: unchanged, 1: white)."""
    r, g, b = rrd.hex_to_rgb(color)
    return "#" + "".join(f"{round(c + (255 - c) * amount):02x}" for c in (r, g, b))


def blueprint(schemes: list[str], active_tab: int = 0, duration: float | None = None) -> rrb.Blueprint:
    """The experiment's tabs (the run summary first), panels collapsed, the timeline following (the cursor at
    the end of the run). ``duration`` (s): every plot shows [0, duration] padded by ``PAD`` each side.
    Pressure is one plot per scheme (reference light, measured dark: eight series on one axis buried the
    references), z and s one plot each (their scales differ by an order of magnitude)."""
    kw = {}
    if duration is not None and duration > 0:
        pad = PAD * duration
        kw["axis_x"] = rrb.TimeAxis(view_range=rrb.TimeRange(start=rrb.TimeRangeBoundary.absolute(seconds=-pad),
                                                             end=rrb.TimeRangeBoundary.absolute(
                                                                 seconds=duration + pad)))

    def view(name, signals, ref=False, only=None, legend=rrb.Corner2D.RightTop):
        contents = [entity(s, sig) for s in (only or schemes) for sig in signals]
        if ref and schemes:
            contents.insert(0, entity(schemes[0], "reference"))
        return rrb.TimeSeriesView(name=name, origin="/experiment", contents=contents, plot_legend=legend, **kw)

    # legends where the curves leave room (seen in the viewer on a twin run): z grows from 1 at the left, s dips
    # from 0 after the start, the quantised measured pressure is densest around the reference
    pressure = [view(f"{softsmc.get_scheme(s).label} pressure (kPa)", ["pressure_ref", "pressure_meas"], only=[s],
                     legend=rrb.Corner2D.RightBottom) for s in schemes]
    return rrb.Blueprint(
        rrb.Tabs(
            rrb.TextDocumentView(name="Summary", origin=SUMMARY),
            view("Fig. 10 angle (deg)", ["angle"], ref=True),
            view("Tracking error (deg)", ["tracking_error"]),
            view("Fig. 11 observer error (deg)", ["obs_angle_error"]),
            view("Fig. 12 observer error (deg/s)", ["obs_velocity_error"]),
            rrb.Grid(*pressure, grid_columns=2, name="Pressure (kPa)") if pressure else view("Pressure (kPa)", []),
            rrb.Vertical(view("adaptive gain z", ["z"], legend=rrb.Corner2D.LeftTop),
                         view("surface s", ["s"], legend=rrb.Corner2D.LeftBottom), name="z and s"),
            view("Compute time (us)", ["compute_time"]),
            rrb.TextDocumentView(name="Read me", origin=NOTES),
            active_tab=active_tab,
        ),
        rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=rrd.TIMELINE, play_state="following"),
    )


class LiveRecorder:
    """A row sink that streams one scheme's signals into an open recording."""

    def __init__(self, rec: rr.RecordingStream, scheme: str, chunk_rows: int) -> None:
        self.rec = rec
        self.scheme = scheme
        spec = softsmc.get_scheme(scheme)
        self.color = spec.color
        self.label = spec.label
        self.chunk_rows = max(1, int(chunk_rows))
        self._t: list[float] = []
        self._v: dict[str, list[float]] = {k: [] for k in LIVE_SIGNALS}
        self._styled = False
        rec.log(NOTES, rr.TextDocument(NOTES_MD, media_type=rr.MediaType.MARKDOWN), static=True)

    def style(self, signal: str) -> tuple[str, str]:
        """(legend name, colour) of one signal of this scheme."""
        name = LIVE_SIGNALS[signal][2] if signal in LIVE_SIGNALS else signal
        if signal == "reference":
            return name, REFERENCE_COLOR
        return f"{self.label} {name}", tint(self.color) if signal in TINTED else self.color

    def append(self, row: dict) -> None:
        self._t.append(row["t"])
        for k, (f, _, _) in LIVE_SIGNALS.items():
            self._v[k].append(f(row))
        if len(self._t) >= self.chunk_rows:
            self.flush()

    def flush(self) -> None:
        if not self._t:
            return
        for k, vals in self._v.items():
            name, color = self.style(k) if not self._styled else (None, None)
            rrd.send_series(self.rec, entity(self.scheme, k), self._t, vals, name=name, color=color,
                            aggregation=None if self._styled else AGGREGATION)
        self._styled = True
        self._t = []
        self._v = {k: [] for k in LIVE_SIGNALS}

    def close(self) -> None:
        self.flush()

    def send_velocity_error(self, t, err_deg_s) -> None:
        rrd.send_series(self.rec, entity(self.scheme, "obs_velocity_error"), t, np.asarray(err_deg_s),
                        name=f"{self.label} observer velocity error", color=self.color, aggregation=AGGREGATION)


# ---------------------------------------------------------------- run summary
def _f(x, fmt=".2f") -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)


def verdict(meta: dict, tab, status: str, sums: dict[str, dict], qd_max: float = math.nan) -> str:
    """One line on what the run shows and why, computed from the run (``tab``: the analysis table).

    A scheme tracks when its angle RMSE is below ``TRACKS_BELOW`` times the error of not
    moving at all (``still_rmse_deg``: q_d against the starting angle), whatever the run's
    length. On the twin with the paper's controller model (36) a line that nothing tracks
    compares the largest commanded pressure with what the twin's elastomer needs at the
    trajectory's peak, k_e max q_d / k_p (A3): the stiffness the model leaves out.
    """
    head = ""
    stopped = [(k, d) for k, d in sums.items() if d.get("stop_reason") != "completed"]
    if status != "completed" and stopped:
        k, d = stopped[0]
        head = (f"Run {status.upper()} ({softsmc.get_scheme(k).label}: {d.get('stop_reason')}, "
                f"{d.get('stop_meaning') or ''}); RMSE over the logged part only. ")
    if tab is None or not len(tab):
        return head + "No scheme logged any data, so there is nothing to compare with the paper."
    good = tab[tab["rmse_angle_deg"] < TRACKS_BELOW * tab["still_rmse_deg"]]
    ratio = tab["rmse_angle_deg"] / tab["paper_rmse_angle_deg"]
    model = meta.get("controller_model", "paper")
    on_twin = str(meta.get("rig", "")).startswith("sim")
    if good.empty:
        line = (f"Nothing tracks: angle RMSE {_span(tab['rmse_angle_deg'])} deg, about the "
                f"{_span(tab['still_rmse_deg'])} deg of not moving at all (the paper: "
                f"{_span(tab['paper_rmse_angle_deg'])} deg)")
        mech = (meta.get("twin_config") or {}).get("mechanics") or {}
        if on_twin and model == "paper" and mech.get("stiffness") and mech.get("kp") and math.isfinite(qd_max):
            need = mech["stiffness"] * qd_max / mech["kp"] / 1e3
            line += (f", because the controller's model (36) has no elastomer stiffness (A3): it commanded at most "
                     f"{tab['p_ref_max_kpa'].max():.2f} kPa where the twin's elastomer needs "
                     f"k_e max q_d / k_p = {need:.1f} kPa at the trajectory's peak; "
                     "`--controller-model twin` gives the controller that stiffness")
        elif model == "twin":
            line += ", even with the twin's stiffness in the controller's model (see the stop reasons)"
        return head + line + "."
    line = (f"{len(good)} of {len(tab)} schemes track ({', '.join(good['label'])}): angle RMSE "
            f"{_span(good['rmse_angle_deg'])} deg, {_span(ratio[good.index], '.1f')}x the paper's")
    if len(good) < len(tab):
        line += "; not tracking: " + ", ".join(tab.loc[~tab.index.isin(good.index), "label"])
    if on_twin and model == "twin":
        line += ("; the controller models the twin's stiffness (a documented deviation from (36)); the rest of "
                 "the gap is the slow experiment observer and the 1 kPa valve band")
    return head + line + "."


def _span(values, fmt: str = ".1f") -> str:
    lo, hi = float(values.min()), float(values.max())
    return format(lo, fmt) if format(lo, fmt) == format(hi, fmt) else f"{lo:{fmt}}-{hi:{fmt}}"


def summary_markdown(meta: dict, tab, sums: dict[str, dict], status: str, qd_max: float = math.nan) -> str:
    """The run summary of the recording: verdict, RMSE beside the paper's, stop reasons, settings."""
    lines = [f"# Run summary: {meta.get('run', '')} ({status})", "",
             "**Verdict.** " + verdict(meta, tab, status, sums, qd_max), "",
             "## Angle RMSE (37) beside the paper's", ""]
    if tab is not None and len(tab):
        lines += ["| scheme | RMSE angle (deg) | paper (deg) | ours / paper | max p_ref (kPa) | ran (s) |",
                  "|---|---|---|---|---|---|"]
        for _, r in tab.iterrows():
            lines.append(f"| {r['label']} | {_f(r['rmse_angle_deg'], '.3f')} | {_f(r['paper_rmse_angle_deg'], '.3f')}"
                         f" | {_f(r['rmse_angle_deg'] / r['paper_rmse_angle_deg'], '.1f')}x"
                         f" | {_f(r['p_ref_max_kpa'], '.2f')} | {_f(r['duration_s'], '.1f')} |")
    else:
        lines.append("No scheme logged any data.")
    lines += observer_section(tab)
    lines += ["", "## Stop reasons", "", "| scheme | stop | meaning | detail |", "|---|---|---|---|"]
    for k, d in sums.items():
        detail = str(d.get("stop_detail") or "").replace("|", "/")
        lines.append(f"| {softsmc.get_scheme(k).label} | {d.get('stop_reason')} | {d.get('stop_meaning') or ''} "
                     f"| {detail} |")
    model = meta.get("controller_model", "?")
    model_text = {"paper": "(36) alone, no elastomer stiffness (A3), as in the paper",
                  "twin": "(36) + the twin's nominal stiffness, damping and full gravity (a deviation from (36))"}
    lines += ["", "## Settings", "",
              f"- controller model: **{model}**: {model_text.get(model, '')}",
              f"- rig `{meta.get('rig')}`; schemes {', '.join(meta.get('schemes', []))}; "
              f"{_f(meta.get('duration'), 'g')} s each at {_f(meta.get('rate_hz'), 'g')} Hz"
              f"{' (real time)' if meta.get('realtime') else ''}",
              f"- valves: {meta.get('valve_mode')}; p_max {_f((meta.get('p_max') or math.nan) / 1e3, 'g')} kPa; "
              f"gains: {meta.get('gains')} (A5); trajectory: {meta.get('trajectory')} (A8); z0 = {meta.get('z0')}",
              f"- calibration: {meta.get('calibration')}",
              f"- HOSM+FTSM: {meta.get('ftsm_note', '')}",
              "", "The Read me tab explains the tabs; docs/experiment.md, \"Result on the twin\", the finding."]
    return "\n".join(lines) + "\n"


def observer_section(tab) -> list[str]:
    """Why the observer errors of Figures 11 and 12 are large, with this run's numbers (``tab``: the analysis
    table, ``obs_*_err_rms_deg*`` and the angle RMSE)."""
    if tab is None or not len(tab) or "obs_angle_err_rms_deg" not in tab.columns:
        return []
    lines = ["", "## Why the observer errors (Figs. 11, 12) are large", "",
             "| scheme | q1 hat - q RMS (deg) | q2 hat - q' RMS (deg/s) | angle RMSE (deg) |", "|---|---|---|---|"]
    for _, r in tab.iterrows():
        lines.append(f"| {r['label']} | {_f(r['obs_angle_err_rms_deg'])} | {_f(r['obs_velocity_err_rms_deg_s'])} "
                     f"| {_f(r['rmse_angle_deg'])} |")
    lines += ["", "Every HOSM law of the paper ((15), (29), (33), (35)) contains the opposite of the observer's "
              "velocity injection of (8) (k21, k22) and -f(q1, q2 hat) - q3 hat: substituted into (8), they cancel, "
              "so q2 hat follows the model's prediction (about q_d') with no measurement in its rate. The design "
              "relies on the plant executing tau exactly, so that the plant follows the observer. Here the valves "
              "realise the pressure only within their hysteresis band, p >= 0 clips and the chamber lags, so "
              "estimate and actuator can drift apart. " + _drift(tab) + "The paper's small errors need a plant "
              "that executes tau; the simulation study, where it does, has small observer errors. "
              "docs/experiment.md, \"Why the observer errors of Figure 11 stay at several degrees\"."]
    return lines


def _drift(tab) -> str:
    """Which schemes' observer angle error is of the size of their tracking error (at least half), from ``tab``."""
    ratio = tab["obs_angle_err_rms_deg"] / tab["rmse_angle_deg"]
    big = [f"{r['label']} ({100 * x:.0f} %)" for (_, r), x in zip(tab.iterrows(), ratio, strict=True) if x >= 0.5]
    small = [f"{r['label']} ({_f(r['obs_angle_err_rms_deg'])} deg)" for (_, r), x in
             zip(tab.iterrows(), ratio, strict=True) if not x >= 0.5]
    out = ""
    if big:
        out += "In this run the observer angle error is of the size of the tracking error for " + ", ".join(big) + \
            " (RMS error over angle RMSE). "
    if small:
        out += "It stays small for " + ", ".join(small) + ". "
    return out


def write_summary(logs: str | Path, application_id: str, recording_id: str, status: str, meta: dict, tab,
                  sums: dict[str, dict], qd_max: float = math.nan) -> tuple[Path, str]:
    """Write ``logs/summary.rrd`` (the Summary tab); returns (path, verdict line).

    ``meta``, ``tab`` (None when no scheme left logs), ``sums`` and ``qd_max`` come from
    :func:`study.experiment.analysis.summary_table`, which reads what the run left, so this
    works after a safety stop too; a scheme without logs appears only among the stop reasons.
    """
    line = verdict(meta, tab, status, sums, qd_max)
    path = Path(logs) / SUMMARY_FILE
    bp = blueprint(list(meta.get("schemes", [])), duration=meta.get("duration"))
    with rrd.recording(path, application_id, recording_id, bp) as rec:
        rec.log(SUMMARY, rr.TextDocument(summary_markdown(meta, tab, sums, status, qd_max),
                                         media_type=rr.MediaType.MARKDOWN), static=True)
    return path, line


# ---------------------------------------------------------------- integrity
UNREPAIRED = ".unrepaired"


def rerun_cli() -> str | None:
    """The pinned ``rerun`` command-line binary shipped with rerun-sdk (else one on PATH), or None."""
    try:
        import rerun_cli as pkg

        exe = Path(pkg.__file__).parent / ("rerun.exe" if os.name == "nt" else "rerun")
        if exe.is_file():
            return str(exe)
    except ImportError:
        pass
    return shutil.which("rerun")


def has_footer(path: str | Path) -> bool:
    """Does the .rrd file end with its footer (the stream was closed)?"""
    from rerun_bindings import check_for_rrd_footer

    try:
        return bool(check_for_rrd_footer(str(path)))
    except Exception:  # noqa: BLE001 - an unreadable file has no footer
        return False


def verify(path: str | Path) -> str | None:
    """``rerun rrd verify`` of one file: None when it verifies, else the tool's first error line."""
    exe = rerun_cli()
    if exe is None:
        return None if has_footer(path) else "missing RRD footer (rerun CLI not found to check further)"
    proc = subprocess.run([exe, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
    if proc.returncode == 0:
        return None
    lines = [ln.strip() for ln in (proc.stderr + proc.stdout).splitlines() if ln.strip()]
    first = lines[0] if lines else f"rerun rrd verify exited {proc.returncode}"
    return first.removeprefix(f'"{path}":').strip()  # the tool names the file; the caller does too


def repair(path: str | Path) -> str | None:
    """Repair a recording segment that does not verify (a SIGKILLed run); returns what was done, or None.

    The repaired file (``rerun rrd migrate`` of a copy, then ``rerun rrd verify``) replaces
    ``path`` atomically; the original stays beside it as ``<name>.unrepaired``. A file that
    cannot be repaired is left as it is and the reason is returned.
    """
    from study.common.io import remove_stale, scratch_dir

    path = Path(path)
    problem = verify(path)
    if problem is None:
        return None
    exe = rerun_cli()
    if exe is None:
        return f"{path}: {problem}; not repaired (the rerun CLI was not found)"
    remove_stale(path)
    tmp = scratch_dir(path, "repair")
    try:
        work = tmp / path.name
        shutil.copy2(path, work)
        proc = subprocess.run([exe, "rrd", "migrate", str(work)], capture_output=True, text=True, timeout=300)
        still = verify(work) if proc.returncode == 0 else (proc.stderr.strip().splitlines() or ["migrate failed"])[0]
        if still is not None:
            return f"{path}: {problem}; could not be repaired ({still})"
        backup = path.with_name(path.name + UNREPAIRED)
        backup.unlink(missing_ok=True)
        os.link(path, backup)  # the original stays readable under both names until the swap
        os.replace(work, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return f"{path}: {problem}; repaired (rerun rrd migrate), original kept as {backup.name}"


def count_rows(path: str | Path, entity_path: str) -> int:
    """Rows of the scalar series ``entity_path`` in a recording (tests, checks)."""
    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a footer-less file warns that it is read by a whole-file scan
        chunks = RrdReader(str(path)).stream().filter(content=entity_path, components="Scalars:scalars",
                                                      is_static=False)
        return sum(c.num_rows for c in chunks)
