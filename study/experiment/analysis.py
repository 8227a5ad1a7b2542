"""``python -m study analyze-experiment RUN``: the experiment table and Figures 10-12 from logs alone.

The same code analyses the logs of ``python -m study experiment`` on any rig (twin,
board, replay), so a real rig's logs are treated exactly like the twin's.

- Table (the paper's section 5.3 table, angle RMSE (37) in degrees, with the
  paper's values from ``data/paper/experiment_rmse.csv`` beside it): the RMSE of
  the *measured* angle (flex sensor through the calibration) against q_d, as on a
  real rig; for the twin also against the true angle.
- Figure 10: angle tracking; Figure 11: observer angle error q^1 - q_meas;
  Figure 12: observer velocity error q^2 - q'_SG, where the "actual" velocity q'_SG
  is the Savitzky-Golay derivative (``scipy.signal.savgol_filter``, window and
  polynomial order from ``[analysis]`` of experiment.toml, recorded in the outputs)
  of the measured angle.

Recording integrity: before analysing, every recording segment of the run
(``logs/<scheme>/recording.rrd``) is checked with ``rerun rrd verify``; one left
without its footer by a SIGKILLed run is repaired (``study.experiment.rig.record.repair``).

Usage: ``analyze-experiment RUN [--out DIR]``, RUN being a run folder, its ``logs/``
folder or an experiment ``--out`` folder (then its latest run). The default output is
``RUN/analysis``, replaced atomically under the ownership rule of :mod:`study.common.io`;
an ``--out`` that is, contains or lies inside the logs is refused.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pandas as pd

import softsmc
from softsmc.metrics import rmse
from softsmc.params import data_dir
from study.common.io import StudyError, atomic_dir, check_out
from study.experiment.rig.logs import log_folder, read_json, read_log, read_run_json, run_writer, write_json

TABLE = "experiment_rmse.csv"
FIGURES = ("fig10_angle_tracking.png", "fig11_observer_angle_error.png", "fig12_observer_velocity_error.png")
COMMAND = "python -m study analyze-experiment"


def add_arguments(p) -> None:
    p.add_argument("logdir", metavar="RUN",
                   help="a run folder of `python -m study experiment`, its logs/ folder, or the experiment's --out "
                        "folder (then its latest run)")
    p.add_argument("--out", help="where to write the table and figures (default: RUN/analysis). An existing folder "
                                 "is replaced only if this package wrote it (its manifest); one that is, contains or "
                                 "lies inside the run's logs is refused")


def run(args) -> int:
    logs = log_folder(args.logdir).resolve()
    writer = run_writer(logs.parent)
    if writer is not None and writer != os.getpid():
        raise StudyError(f"{logs.parent} is still being written by process {writer}; analyse it when the run ends")
    out = Path(args.out) if args.out else logs.parent / "analysis"
    check_out(out, inputs=[logs], within=logs.parent)  # refuse before anything (the recording repair included) is done
    for note in repair_recordings(logs):
        print(f"recording: {note}")
    written = analyze(logs, out)
    print(render_table(pd.read_csv(Path(out) / TABLE)))
    print(f"wrote {len(written)} files to {Path(out).resolve()}: " + ", ".join(p.name for p in written))
    return 0


def repair_recordings(logs: Path) -> list[str]:
    """Verify each scheme's recording segment; repair one a killed run left without its footer."""
    from study.experiment.rig.record import repair

    notes = []
    for seg in sorted(Path(logs).glob("*/recording.rrd")):
        note = repair(seg)
        if note:
            notes.append(note)
    return notes


# ---------------------------------------------------------------- loading
def load_run(logs: Path) -> tuple[dict, dict[str, pd.DataFrame], dict[str, dict]]:
    """(run.json, {scheme: log rows}, {scheme: summary}) of the schemes that have logs.

    Corrupt, truncated, foreign or binary files raise :class:`StudyError` naming the file.
    """
    meta = read_run_json(logs)
    dfs, sums = {}, {}
    for scheme in meta["schemes"]:
        folder = logs / scheme
        if not any(folder.glob("part-*.parquet")):
            continue
        dfs[scheme] = read_log(folder)
        summ = folder / "summary.json"
        sums[scheme] = read_json(summ, "summary") if summ.is_file() else {
            "stop_reason": "crashed", "stop_detail": "no summary.json: the run died (SIGKILL or power loss)"}
    if not dfs:
        raise StudyError(f"{logs}: no scheme has any logged data")
    return meta, dfs, sums


def paper_rmse() -> dict[str, float]:
    df = pd.read_csv(data_dir() / "paper" / "experiment_rmse.csv")
    return dict(zip(df["scheme"], df["rmse_angle_deg"], strict=True))


def sg_velocity(t: np.ndarray, q: np.ndarray, window: int, polyorder: int) -> np.ndarray:
    """Savitzky-Golay derivative (rad/s) of the measured angle; NaN if the log is shorter than the window."""
    from scipy.signal import savgol_filter

    if len(q) < window or len(q) < 2:
        return np.full(len(q), np.nan)
    delta = float(np.median(np.diff(t)))
    return savgol_filter(q, window_length=window, polyorder=polyorder, deriv=1, delta=delta, mode="interp")


# ---------------------------------------------------------------- table
def experiment_table(meta: dict, dfs: dict[str, pd.DataFrame], sums: dict[str, dict]) -> pd.DataFrame:
    paper = paper_rmse()
    win, order = meta["analysis"]["savgol_window"], meta["analysis"]["savgol_polyorder"]
    rows = []
    for scheme, df in dfs.items():
        t, q, qd = df["t"].to_numpy(), df["angle"].to_numpy(), df["qd"].to_numpy()
        v = sg_velocity(t, q, win, order)
        qt = df["q_true"].to_numpy()
        rows.append({
            "scheme": scheme,
            "label": softsmc.get_scheme(scheme).label,
            "rmse_angle_deg": math.degrees(rmse(qd, q)),
            "paper_rmse_angle_deg": paper.get(scheme, math.nan),
            "rmse_angle_true_deg": math.degrees(rmse(qd, qt)) if np.isfinite(qt).all() else math.nan,
            "rmse_velocity_deg_s": math.degrees(rmse(df["qd_dot"].to_numpy(), v)),
            "obs_angle_err_rms_deg": math.degrees(rmse(df["qh1"].to_numpy(), q)),
            "obs_velocity_err_rms_deg_s": math.degrees(rmse(df["qh2"].to_numpy(), v)),
            "p_ref_max_kpa": float(df["p_ref"].max()) / 1e3,
            "duration_s": float(len(df)) / meta["rate_hz"],
            "stop_reason": sums[scheme].get("stop_reason", "unknown"),
        })  # fmt: skip
    return pd.DataFrame(rows)


def timing_table(sums: dict[str, dict]) -> pd.DataFrame:
    keys = ["stop_reason", "stop_detail", "ticks", "duration_board_s", "duration_host_s", "vent_acknowledged",
            "realtime", "paced_by_board", "interval_mean_us", "jitter_std_us", "jitter_p99_us", "jitter_max_us",
            "deadline_misses", "compute_mean_us", "compute_p99_us", "compute_max_us", "saturated_ticks"]
    rows = []
    for scheme, s in sums.items():
        r = {"scheme": scheme, **{k: s.get(k) for k in keys}}
        c = s.get("counters", {})
        r["dropped_frames"] = c.get("dropped", 0)
        r["skipped_frames"] = c.get("skipped_frames", 0)
        rows.append(r)
    return pd.DataFrame(rows)


def render_table(tab: pd.DataFrame) -> str:
    lines = ["| scheme | RMSE angle (deg) | paper (deg) | RMSE vs true angle (deg) | RMSE velocity (deg/s) | stop |",
             "|---|---|---|---|---|---|"]
    for _, r in tab.iterrows():
        lines.append(f"| {r['label']} | {r['rmse_angle_deg']:.3f} | {r['paper_rmse_angle_deg']:.3f} | "
                     f"{r['rmse_angle_true_deg']:.3f} | {r['rmse_velocity_deg_s']:.2f} | {r['stop_reason']} |")
    return "\n".join(lines)


# ---------------------------------------------------------------- figures
def figures(meta: dict, dfs: dict[str, pd.DataFrame], folder: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    win, order = meta["analysis"]["savgol_window"], meta["analysis"]["savgol_polyorder"]
    rig = meta.get("rig", "?")
    paths = []

    fig, (ax, axe) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True, height_ratios=[2, 1])
    first = next(iter(dfs.values()))
    ax.plot(first["t"], np.degrees(first["qd"]), "k--", lw=1.4, label="reference $q_d$")
    for scheme, df in dfs.items():
        spec = softsmc.get_scheme(scheme)
        ax.plot(df["t"], np.degrees(df["angle"]), color=spec.color, lw=1.0, label=spec.label)
        axe.plot(df["t"], np.degrees(df["angle"] - df["qd"]), color=spec.color, lw=0.8)
    ax.set_ylabel("bend angle (deg)")
    ax.set_title(f"Figure 10: angle tracking (measured angle, rig: {rig})")
    ax.legend(loc="best", fontsize=8)
    axe.set_ylabel("$q - q_d$ (deg)")
    axe.set_xlabel("time (s)")
    for a in (ax, axe):
        a.grid(alpha=0.3)
    fig.tight_layout()
    paths.append(folder / FIGURES[0])
    fig.savefig(paths[-1], dpi=130)
    plt.close(fig)

    n = len(dfs)
    for idx, (title, unit) in enumerate((("Figure 11: observer angle error $\\hat q_1 - q$", "deg"),
                                         ("Figure 12: observer velocity error $\\hat q_2 - \\dot q_{SG}$", "deg/s"))):
        fig, axes = plt.subplots(n, 1, figsize=(8, 1.8 * n + 1.2), sharex=True, squeeze=False)
        for a, (scheme, df) in zip(axes[:, 0], dfs.items(), strict=True):
            spec = softsmc.get_scheme(scheme)
            q = df["angle"].to_numpy()
            if idx == 0:
                err = np.degrees(df["qh1"].to_numpy() - q)
            else:
                err = np.degrees(df["qh2"].to_numpy() - sg_velocity(df["t"].to_numpy(), q, win, order))
            a.plot(df["t"], err, color=spec.color, lw=0.8, label=spec.label)
            a.set_ylabel(unit)
            a.legend(loc="upper right", fontsize=8)
            a.grid(alpha=0.3)
        axes[-1, 0].set_xlabel("time (s)")
        sub = "" if idx == 0 else (f"\n$\\dot q_{{SG}}$: Savitzky-Golay derivative of the measured angle, "
                                   f"window {win} samples, order {order}")
        axes[0, 0].set_title(title + sub, fontsize=10)
        fig.tight_layout()
        paths.append(folder / FIGURES[idx + 1])
        fig.savefig(paths[-1], dpi=130)
        plt.close(fig)
    return paths


# ---------------------------------------------------------------- everything
def summary_markdown(meta: dict, tab: pd.DataFrame, timing: pd.DataFrame) -> str:
    complete = bool((tab["stop_reason"] == "completed").all()) and len(tab) == len(meta["schemes"])
    a = meta["analysis"]
    lines = [f"# Experiment: {meta.get('rig', '?')}", ""]
    if not complete:
        lines += ["**INCOMPLETE RUN**: not every scheme ran to the end (see stop reasons).", ""]
    lines += [
        f"- rig: `{meta.get('rig')}`, loop {meta['rate_hz']:g} Hz, duration {meta['duration']:g} s, "
        f"valve mode {meta.get('valve_mode')}, p_max {meta['p_max'] / 1e3:g} kPa",
        f"- gains: {meta.get('gains')} (Appendix B, A5); trajectory: {meta.get('trajectory')} (A8)",
        f"- calibration: {meta.get('calibration')}",
        f"- HOSM+FTSM: {meta.get('ftsm_note', '')}",
        f"- velocity reference for Figure 12: Savitzky-Golay derivative of the measured angle "
        f"(scipy.signal.savgol_filter, window {a['savgol_window']} samples, polyorder {a['savgol_polyorder']})",
        "", "## Angle RMSE (37) vs the paper", "", render_table(tab), "",
        "## Stop reasons and loop timing", "",
        "| scheme | stop | detail | ticks | jitter std (us) | jitter p99 (us) | max (us) | deadline misses "
        "| compute mean/max (us) | dropped frames |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for _, r in timing.iterrows():
        def f(x):
            return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.0f}"
        lines.append(f"| {r['scheme']} | {r['stop_reason']} | {r['stop_detail'] or ''} | {r['ticks']} | "
                     f"{f(r['jitter_std_us'])} | {f(r['jitter_p99_us'])} | {f(r['jitter_max_us'])} | "
                     f"{r['deadline_misses']} | {f(r['compute_mean_us'])}/{f(r['compute_max_us'])} | "
                     f"{r['dropped_frames']} |")
    if not any(timing["realtime"].fillna(False)):
        lines += ["", "Jitter is n/a: the loop ran faster than real time on the twin (no wall-clock schedule)."]
    return "\n".join(lines) + "\n"


def analyze(logs: str | Path, out: str | Path) -> list[Path]:
    """Write the table, the timing table, Figures 10-12 and summary.md into ``out`` (atomically; ``out`` may not
    be, contain or lie inside ``logs``)."""
    logs = log_folder(logs)
    meta, dfs, sums = load_run(logs)
    tab = experiment_table(meta, dfs, sums)
    timing = timing_table(sums)
    with atomic_dir(out, command=COMMAND, inputs=[logs], within=Path(logs).resolve().parent) as tmp:
        tab.to_csv(tmp / TABLE, index=False, float_format="%.6g")
        timing.to_csv(tmp / "run_summary.csv", index=False)
        (tmp / "summary.md").write_text(summary_markdown(meta, tab, timing))
        write_json(tmp / "run_summary.json", {"run": meta, "schemes": sums})
        figures(meta, dfs, tmp)
        names = sorted(p.name for p in tmp.iterdir() if not p.name.startswith("."))
    out = Path(out)
    return [out / n for n in names]


def _rest_angle(df: pd.DataFrame) -> float:
    """The angle an actuator that never moves would hold: the twin's true starting angle where the log has it (the
    first *measured* angle carries the sensor's noise: 47.1 deg instead of the 46.98 of never leaving 0), else the
    first measured one (hardware)."""
    q0 = float(df["q_true"].iloc[0]) if "q_true" in df else math.nan
    return q0 if math.isfinite(q0) else float(df["angle"].iloc[0])


def summary_table(logs: str | Path, frames: dict[str, pd.DataFrame] | None = None, sums: dict | None = None
                  ) -> tuple[dict, pd.DataFrame | None, dict[str, dict], float]:
    """What the run's Summary tab shows, from the logs a run left (also after a safety stop).

    Returns ``(meta, table, summaries, qd_max)``: run.json, the :func:`experiment_table` with the
    RMSE of an actuator that never moves (``still_rmse_deg``, the error of holding the starting angle:
    the twin's true one, else the first measured one), or None when no scheme left logs; each scheme's
    summary; the largest q_d (rad).
    ``frames`` (and their ``sums``): the columns a run kept in memory, used instead of reading the logs.
    """
    logs = Path(logs)
    meta = read_run_json(logs)
    if frames:  # the columns the run kept in memory (the experiment's closing sequence): no re-reading
        dfs, found = frames, {k: (sums or {}).get(k, {}) for k in frames}
    else:
        try:
            meta, dfs, found = load_run(logs)
        except StudyError:
            return meta, None, {}, math.nan
    tab = experiment_table(meta, dfs, found)
    still = {k: math.degrees(rmse(df["qd"].to_numpy(), np.full(len(df), _rest_angle(df)))) for k, df in dfs.items()}
    tab["still_rmse_deg"] = tab["scheme"].map(still)
    qd_max = max(float(np.nanmax(df["qd"].to_numpy())) for df in dfs.values())
    return meta, tab, found, qd_max
