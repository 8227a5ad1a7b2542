"""The Rerun recording of the simulation study (rerun-sdk 0.41).

Only the signals a view shows are logged, in the paper's units (those of the PNG figures
and Table 2), at ``/simulation/<n>_<scheme>/<signal>_<unit>`` on the ``time`` timeline
(integer nanoseconds) with ``send_columns``; ``n`` is the scheme's place in Table 1, so
entities and legends keep the paper's order. The parquet run tables stay complete (every
signal, SI units); the recording is a view of them:

=============  ==============================  ===========
signal         entity (per scheme)             unit
=============  ==============================  ===========
p              ``p_kPa``                       kPa
s              ``s``                           (surface)
q              ``q_rad``                       rad
err_q          ``err_q_deg``                   deg
qdot           ``qdot_deg_s``                  deg/s
err_qdot       ``err_qdot_deg_s``              deg/s
=============  ==============================  ===========

The reference is the same in every run, so it is logged once, from the first run, at
``/simulation/0_desired/q_rad`` and ``.../qdot_deg_s`` (named "desired", light grey);
q_d'' and the disturbance d_1 appear in no figure and are only in the parquet tables.
Every series uses MinMax aggregation, so STO+LSM's pressure chattering and Figure 5's
s(0) survive the viewer's zoom-out. Series carry the scheme's label and colour (the same
as the PNG figures). Table 2 is a markdown TextDocument at ``/simulation/table2`` and the
resolved configuration is a recording property. The default blueprint has one tab per
figure of the paper, side panels collapsed, legends top right (the transients are on the
left) and the time cursor paused. Every plot has an explicit time window, the whole run or
one of the PNG figures' zooms (:func:`windows`), so the recording opens with the run in
view and readable 1 s / 10 s tick labels. Each surface carries its reaching time (A6,
computed as Table 2 does) as a one-point marker series at ``.../reaching_time``, drawn
in Figure 5's two tabs beside a note listing the times.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import rerun as rr
import rerun.blueprint as rrb

import softsmc
from softsmc import metrics
from study import rrd

APPLICATION_ID = "softsmc_simulation"
RECORDING_ID = "softsmc-simulation-study"
ROOT = "/simulation"
DEG = 180.0 / math.pi
#: run-table column -> (entity leaf naming the unit, factor from the table's SI unit)
LOGGED = {
    "p": ("p_kPa", 1e-3),
    "s": ("s", 1.0),
    "q": ("q_rad", 1.0),
    "err_q": ("err_q_deg", DEG),
    "qdot": ("qdot_deg_s", DEG),
    "err_qdot": ("err_qdot_deg_s", DEG),
}
#: reference column -> the logged signal it is drawn against (logged once, under DESIRED)
REFERENCE = {"qd": "q", "qd_dot": "qdot"}
DESIRED = f"{ROOT}/0_desired"
DESIRED_NAME = "desired"
REFERENCE_COLOR = "#b0b0b0"  # light grey: the viewer background is dark (the PNGs draw it black)
AGGREGATION = "MinMax"
TABLE2 = f"{ROOT}/table2"
FIG5_NOTES = f"{ROOT}/fig5_notes"
MARKER = "reaching_time"  #: leaf of the reaching-time marker (A6) under each scheme's root
MARKER_COLOR = "#ffffff"  # white on the dark viewer: the PNGs' black dashed line
MARKER_SIZE = 6.0  # points (radius)
PAD = 0.04  # fraction of a view's time range added at each end (the viewer centres a tick label on its tick)


def paper_order(schemes) -> list[str]:
    """``schemes`` in Table 1's order (ablations and unknown names after, as given)."""
    table1 = list(softsmc.scheme_names())
    return sorted(schemes, key=lambda s: table1.index(s) if s in table1 else len(table1))


def signals(scheme: str, df: pd.DataFrame) -> list[str]:
    """The run-table columns of this scheme that the recording logs (viewed, not absent)."""
    absent = set(softsmc.get_scheme(scheme).absent)
    return [c for c in LOGGED if c in df.columns and c not in absent]


def scheme_root(schemes: list[str], scheme: str) -> str:
    return f"{ROOT}/{paper_order(schemes).index(scheme) + 1}_{scheme}"


def entity(schemes: list[str], scheme: str, signal: str) -> str:
    """Entity of run-table column ``signal`` of ``scheme`` (its unit in the leaf name)."""
    if signal in REFERENCE:
        return f"{DESIRED}/{LOGGED[REFERENCE[signal]][0]}"
    return f"{scheme_root(schemes, scheme)}/{LOGGED[signal][0]}"


def _range(lo: float, hi: float):
    """[lo, hi] s widened by ``PAD`` of its width each side, so that the end labels are not clipped."""
    pad = PAD * (hi - lo)
    return rrb.TimeRange(start=rrb.TimeRangeBoundary.absolute(seconds=lo - pad),
                         end=rrb.TimeRangeBoundary.absolute(seconds=hi + pad))


def _view(name: str, paths: list[str], window: tuple[float, float] | None = None) -> rrb.TimeSeriesView:
    """A time-series view of ``paths``; ``window`` (s) is the visible time range (the whole run or a zoom)."""
    kw = {}
    if window is not None:
        kw["axis_x"] = rrb.TimeAxis(view_range=_range(*window))
    return rrb.TimeSeriesView(name=name, origin=ROOT, contents=paths, plot_legend=rrb.Corner2D.RightTop, **kw)


def windows(t_end: float) -> dict[str, tuple[float, float] | None]:
    """The visible time ranges (s) of the views: the whole run and the PNG figures' zooms (None: beyond the run)."""

    def clip(lo, hi):
        return (lo, min(hi, t_end)) if lo < t_end else None

    return {"run": (0.0, t_end), "fig4a": clip(0.0, 10.0), "fig4b": clip(28.0, 35.0), "fig5": clip(0.0, 10.0),
            "start": clip(0.0, 3.5), "end": clip(40.0, 44.0)}


def tab_names(bp: rrb.Blueprint) -> list[str]:
    """The names of the top-level tabs of ``bp`` (one screenshot each, :mod:`study.screenshots`)."""
    return [str(c.name) for c in bp.root_container.contents]


def blueprint(schemes: list[str], t_end: float = 50.0, active_tab: int = 0) -> rrb.Blueprint:
    """One tab per figure of the paper (schemes overlaid, Table 1 order), plus Table 2.

    Full-run views show [0, ``t_end``] s; zoomed views are the insets of the PNG figures
    (Fig. 4 a/b, Fig. 5 b: 0-10 s, Figs. 6-8: 0-3.5 s and 40-44 s), dropped when the run is
    shorter than their start. Tracking panels (a) get 3/5 of the height so that rad, deg
    and deg/s axes keep enough ticks. Fig. 5 is two 2 x 3 grids (whole run, 0-10 s) whose
    sixth cell is the note on the reaching times (two columns: the 0-10 s zoom needs the
    width for its 1 s tick labels), marked on each surface.
    """
    schemes = paper_order(schemes)
    win = windows(t_end)
    run = win["run"]

    def each(signal):
        return [entity(schemes, s, signal) for s in schemes]

    def one(scheme, signal):
        return [entity(schemes, scheme, signal)] if scheme in schemes else []

    def zoomed(title, paths, key):
        w = win[key]
        return [] if w is None else [_view(f"{title}, {w[0]:g}-{w[1]:g} s", paths, w)]

    def row(full, title, paths, key):
        views = [full, *zoomed(title, paths, key)]
        return views[0] if len(views) == 1 else rrb.Horizontal(*views, column_shares=[3, 2])

    def surfaces(window, suffix):
        views = [_view(f"{softsmc.get_scheme(s).label} s{suffix}", one(s, "s") + [marker(schemes, s)], window)
                 for s in schemes]
        return rrb.Grid(*views, rrb.TextDocumentView(name="Fig. 5 reaching times", origin=FIG5_NOTES),
                        grid_columns=2, name="Fig. 5 surfaces" if not suffix else "Fig. 5 0-10 s")

    qd, qd_dot = entity(schemes, "", "qd"), entity(schemes, "", "qd_dot")
    ftsm = "hosm-ftsm"
    q_all, q_ftsm = [qd] + each("q"), [qd] + one(ftsm, "q")
    v_all = [qd_dot] + each("qdot")
    fig4 = [_view("Fig. 4a p (kPa), 0-10 s", each("p"), win["fig4a"]) if win["fig4a"] else None,
            _view("Fig. 4b p (kPa), 28-35 s", each("p"), win["fig4b"]) if win["fig4b"] else None]
    tabs = [
        rrb.Vertical(_view("Fig. 3a pressure (kPa)", each("p"), run),
                     _view("Fig. 3b HOSM+FTSM pressure (kPa)", one(ftsm, "p"), run),
                     name="Fig. 3 pressure"),
        rrb.Horizontal(*[v for v in fig4 if v is not None] or [_view("Fig. 4 p (kPa)", each("p"), run)],
                       name="Fig. 4 insets"),
        surfaces(run, ""),
        surfaces(win["fig5"] or run, ", {:g}-{:g} s".format(*(win["fig5"] or run))),
        rrb.Vertical(row(_view("Fig. 6a angle q (rad)", q_all, run), "Fig. 6a q (rad)", q_all, "start"),
                     row(_view("Fig. 6b q - q_d (deg)", each("err_q"), run), "Fig. 6b (deg)", each("err_q"), "end"),
                     row_shares=[3, 2], name="Fig. 6 position"),
        rrb.Vertical(row(_view("Fig. 7a HOSM+FTSM q (rad)", q_ftsm, run), "Fig. 7a q (rad)", q_ftsm, "start"),
                     _view("Fig. 7b HOSM+FTSM q - q_d (deg)", one(ftsm, "err_q"), run),
                     row_shares=[3, 2], name="Fig. 7 HOSM+FTSM"),
        rrb.Vertical(row(_view("Fig. 8a velocity q' (deg/s)", v_all, run), "Fig. 8a q' (deg/s)", v_all, "start"),
                     row(_view("Fig. 8b q' - q_d' (deg/s)", each("err_qdot"), run), "Fig. 8b (deg/s)",
                         each("err_qdot"), "end"),
                     row_shares=[3, 2], name="Fig. 8 velocity"),
        rrb.TextDocumentView(name="Table 2", origin=TABLE2),
    ]
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=active_tab),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(state="collapsed", timeline=rrd.TIMELINE, play_state="paused"))


def marker(schemes: list[str], scheme: str) -> str:
    """Entity of ``scheme``'s reaching-time marker (one point: t_r, s(t_r)) in the Fig. 5 views."""
    return f"{scheme_root(schemes, scheme)}/{MARKER}"


def reaching_times(runs: dict[str, pd.DataFrame], cfg) -> dict[str, float]:
    """Reaching time (A6) of each run, as Table 2 computes it (``softsmc.metrics.reaching_time``); NaN: never."""
    m = cfg["metrics"]
    return {s: metrics.reaching_time(df["t"].to_numpy(), df["s"].to_numpy(), m["reaching_tol"],
                                     mode=m["reaching"]) for s, df in runs.items()}


def fig5_notes(schemes: list[str], reaching: dict[str, float], cfg) -> str:
    """Markdown of the Fig. 5 note: each scheme's reaching time (the marker) and the unit of its surface."""
    m = cfg["metrics"]
    tol = (f"{m['reaching_tol']:g} |s(0)|" if m["reaching"] == "relative" else f"{m['reaching_tol']:g} (surface units)")
    rule = ("s is 0 or has changed sign from s(0) at t_r, the first such sample" if m["reaching"] == "zero-crossing"
            else f"from t_r on, |s| stays within {tol}")
    lines = ["**Fig. 5: reaching times**", "",
             f"A marker (diamond) sits at the reaching time t_r (A6): {rule}.", "",
             "| scheme | t_r (s) | s unit |", "|---|---|---|"]
    for s in schemes:
        tr = reaching.get(s, math.nan)
        spec = softsmc.get_scheme(s)
        lines.append(f"| {spec.label} | {tr:.3g} |" if math.isfinite(tr) else f"| {spec.label} | not reached |")
        lines[-1] += f" {spec.surface_unit} |"
    return "\n".join(lines) + "\n"


def table2_document(table2_md: str) -> str:
    """Table 2 as shown in the recording: the pipeline's markdown table with a title and how to read it."""
    return ("# Table 2 (simulation), regenerated\n\n" + table2_md
            + "\nCells: ours / paper, with ours minus paper in parentheses; ✗ marks a verdict that differs "
              "from the paper's. Reaching time: A6 (the markers of Fig. 5); continuity, singularity: A7.\n")


def write(path: str | Path, runs: dict[str, pd.DataFrame], table2_md: str, cfg) -> Path:
    """Write the recording of ``runs`` (scheme -> run table) to ``path``."""
    path = Path(path)
    schemes = paper_order(list(runs))
    t_end = max((float(df["t"].iloc[-1]) for df in runs.values() if len(df)), default=float(cfg["simulation"]["T"]))
    reaching = reaching_times(runs, cfg)
    with rrd.recording(path, APPLICATION_ID, RECORDING_ID, blueprint(schemes, t_end)) as rec:
        rec.send_property("config", rr.AnyValues(json=cfg.to_json(), softsmc_version=softsmc.__version__,
                                                 source=cfg.source, schemes=schemes))
        rec.send_property("settings", rr.AnyValues(**_flat(cfg.data)))
        rec.log(TABLE2, rr.TextDocument(table2_document(table2_md), media_type=rr.MediaType.MARKDOWN), static=True)
        rec.log(FIG5_NOTES, rr.TextDocument(fig5_notes(schemes, reaching, cfg), media_type=rr.MediaType.MARKDOWN),
                static=True)
        if schemes:
            first = runs[schemes[0]]
            for ref, sig in REFERENCE.items():
                if ref in first.columns:
                    rrd.send_series(rec, entity(schemes, "", ref), first["t"].to_numpy(),
                                    first[ref].to_numpy() * LOGGED[sig][1], name=DESIRED_NAME,
                                    color=REFERENCE_COLOR, aggregation=AGGREGATION)
        for scheme in schemes:
            df, spec = runs[scheme], softsmc.get_scheme(scheme)
            for sig in signals(scheme, df):
                rrd.send_series(rec, entity(schemes, scheme, sig), df["t"].to_numpy(),
                                np.asarray(df[sig].to_numpy(), dtype=np.float64) * LOGGED[sig][1],
                                name=spec.label, color=spec.color, aggregation=AGGREGATION)
            tr = reaching[scheme]
            if math.isfinite(tr):
                s_tr = float(df["s"].to_numpy()[np.searchsorted(df["t"].to_numpy(), tr)])
                style = rr.SeriesPoints(names=f"{spec.label} t_r = {tr:.3g} s", colors=rrd.hex_to_rgb(MARKER_COLOR),
                                        markers=rr.components.MarkerShape.Diamond, marker_sizes=MARKER_SIZE)
                rec.log(marker(schemes, scheme), style, static=True)
                rec.send_columns(marker(schemes, scheme), indexes=[rrd.time_column([tr])],
                                 columns=rr.Scalars.columns(scalars=[s_tr]))
    return path


def _flat(d: dict, prefix: str = "") -> dict:
    """Nested config -> {"section.key": value} with values Rerun can store."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flat(v, key + "."))
        elif v is None:
            continue
        elif isinstance(v, list):
            out[key] = [str(x) for x in v] if any(isinstance(x, str) for x in v) else [float(x) for x in v]
        else:
            out[key] = v
    return out
