"""The Rerun recording of the simulation study (rerun-sdk 0.41): the whole run, and its verdict.

Every run-table column of every run (the paper's five schemes and the ablations) is in the
recording, on the ``time`` timeline (integer nanoseconds, ``send_columns``), at
``/simulation/<n>_<scheme>/<leaf>`` (``n``: the scheme's place in Table 1, so entities and
legends keep the paper's order) and ``/simulation/ablations/<m>_<name>/<leaf>`` (``m``: the
place in :func:`softsmc.ablation_names`). The leaf names the unit:

=================  ==============================  ===========  ============
column             entity leaf                     unit         rate
=================  ==============================  ===========  ============
p                  ``p_kPa``                       kPa          full
s                  ``s``                           (surface)    full
q                  ``q_rad``                       rad          full
err_q              ``err_q_deg``                   deg          full
qdot               ``qdot_deg_s``                  deg/s        full
err_qdot           ``err_qdot_deg_s``              deg/s        full
q_meas             ``q_meas_rad``                  rad          envelope
qh1, qh2, qh3      ``qh1_rad``, ``qh2_deg_s``,     rad, deg/s,  envelope
                   ``qh3_rad_s2``                  rad/s^2
d1                 ``d1_rad_s2``                   rad/s^2      envelope
e1, e2hat          ``e1_rad``, ``e2hat_rad_s``     rad, rad/s   envelope
sbar               ``sbar``                        (surface)    envelope
z, xi, eta         ``z``, ``xi``, ``eta``          as the table envelope
tau, u             ``tau_rad_s2``, ``u_Nm``        rad/s^2, N m envelope
k_s1 .. k_p2       ``k_s1`` .. ``k_p2``            as the table envelope
singular_term      ``singular_term_rad_s2``        rad/s^2      envelope
=================  ==============================  ===========  ============

plus three observer errors derived from them (:data:`OBSERVER_ERRORS`: q̂1 - q in deg,
q̂2 - q' in deg/s, q̂3 - d1 in rad/s^2, envelope). A scheme's absent signals (NaN
columns, ``SchemeSpec.absent``) are not logged. The reference columns (q_d, q_d', q_d'')
are the same in every run: logged once, from the first run, at ``/simulation/0_desired/``
(``q_rad``, ``qdot_deg_s`` full rate, ``qd_ddot_rad_s2`` envelope; named "desired",
light grey); a run whose reference differed would get its own copy under its root.

**Rates.** The signals of the paper's figures (first six rows) keep every sample of the
run table, for the zoomed insets. The rest, and every signal of an ablation run, are
decimated for the recording to their envelope (:func:`study.common.rrd.envelope`): per
``DECIMATE_S`` of samples the smallest and the largest (and the first NaN), plus the
first and last sample; kept samples are the table's own, so extremes, end values and
the band of a chattering signal are exact. The parquet run tables stay full rate.
Every series uses MinMax aggregation, so STO+LSM's pressure chattering and Figure 5's
s(0) survive the viewer's zoom-out.

**Tabs.** One per figure of the paper (schemes overlaid, Table 1 order), then Observer
(q̂1 - q, q̂2 - q', q̂3 - d1, and q̂3 against the lumped disturbance d1 per scheme),
Adaptation (z, ξ, k_s1/2, k_p1/2), Control (τ, u, the singular term, s̄, e1, ê2, η,
q_meas), Ablations (the proposed scheme against each ablation, with the ablation
table), Table 2 and, first and active, the Verdict (:func:`verdict_document`): the
claims table of report.md, Table 2, the notes on what was not reproduced, the errata
and assumptions in force. Figure 5 marks each surface's reaching time (A6) and the
paper's t_r (Table 2) on it; Figures 3, 7 and 8 carry notes computed from the run.
Panels are collapsed, the timeline is in "following" mode (the cursor at the end of the
run, not over the t = 0 transients), every plot has an explicit padded time window,
legends sit in a corner chosen per plot or are hidden in insets, and the zooms get a
fixed y range from the data (:func:`layout`, stored as the ``layout`` property so that
:mod:`study.screenshots` rebuilds the same blueprint). Rerun 0.41's TimeAxis has no
title, so units are in the plot titles and the x axis is the run time in s.

**Determinism.** The recording id is derived from the resolved configuration and the
package version (:func:`recording_id`); blueprint ids from it (:mod:`study.common.rrd`).
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import rerun as rr
import rerun.blueprint as rrb

import softsmc
from softsmc import metrics
from study.common import rrd

APPLICATION_ID = "softsmc_simulation"
ROOT = "/simulation"
ABLATIONS = f"{ROOT}/ablations"
DEG = 180.0 / math.pi
#: run-table column -> (entity leaf naming the unit, factor from the table's SI unit); full rate
LOGGED = {
    "p": ("p_kPa", 1e-3),
    "s": ("s", 1.0),
    "q": ("q_rad", 1.0),
    "err_q": ("err_q_deg", DEG),
    "qdot": ("qdot_deg_s", DEG),
    "err_qdot": ("err_qdot_deg_s", DEG),
}
#: the other run-table columns -> (entity leaf, factor); decimated to their envelope
EXTRA = {
    "q_meas": ("q_meas_rad", 1.0),
    "qh1": ("qh1_rad", 1.0),
    "qh2": ("qh2_deg_s", DEG),
    "qh3": ("qh3_rad_s2", 1.0),
    "d1": ("d1_rad_s2", 1.0),
    "e1": ("e1_rad", 1.0),
    "e2hat": ("e2hat_rad_s", 1.0),
    "sbar": ("sbar", 1.0),
    "z": ("z", 1.0),
    "xi": ("xi", 1.0),
    "eta": ("eta", 1.0),
    "tau": ("tau_rad_s2", 1.0),
    "u": ("u_Nm", 1.0),
    "k_s1": ("k_s1", 1.0),
    "k_s2": ("k_s2", 1.0),
    "k_p1": ("k_p1", 1.0),
    "k_p2": ("k_p2", 1.0),
    "singular_term": ("singular_term_rad_s2", 1.0),
}
#: derived observer errors: leaf -> (estimate column, true column, factor); decimated
OBSERVER_ERRORS = {
    "obs_err_q_deg": ("qh1", "q", DEG),
    "obs_err_qdot_deg_s": ("qh2", "qdot", DEG),
    "obs_err_d_rad_s2": ("qh3", "d1", 1.0),
}
#: reference column -> (leaf, factor, full rate); logged once, under DESIRED
REFERENCE = {"qd": ("q_rad", 1.0, True), "qd_dot": ("qdot_deg_s", DEG, True), "qd_ddot": ("qd_ddot_rad_s2", 1.0, False)}
#: columns that are no signal (the timeline, the run's name)
NOT_SIGNALS = ("t", "scheme")
DECIMATE_S = 0.05  #: envelope bucket (s of run time) of the decimated series
DESIRED = f"{ROOT}/0_desired"
DESIRED_NAME = "desired"
REFERENCE_COLOR = "#b0b0b0"  # light grey: the viewer background is dark (the PNGs draw it black)
DISTURBANCE_COLOR = "#e0e0e0"
AGGREGATION = "MinMax"
TABLE2 = f"{ROOT}/table2"
VERDICT = f"{ROOT}/verdict"
NOTES = f"{ROOT}/notes"  #: notes of the tabs: NOTES/<tab key>
FIG5_NOTES = f"{NOTES}/fig5"
MARKER = "reaching_time"  #: leaf of the reaching-time marker (A6) under each scheme's root
PAPER_MARKER = "reaching_time_paper"  #: leaf of the paper's t_r (Table 2) on the same surface
MARKER_COLOR = "#ffffff"  # white on the dark viewer: the PNGs' black dashed line
PAPER_MARKER_COLOR = "#ffd400"
MARKER_SIZE = 6.0  # points (radius)
PAD = 0.04  # fraction of a view's time range added at each end (the viewer centres a tick label on its tick)
Y_MARGIN = 0.5  # fraction of a tick step added above and below a zoom's fixed y range (:func:`nice_range`)


def paper_order(schemes) -> list[str]:
    """``schemes`` in Table 1's order (ablations and unknown names after, as given)."""
    table1 = list(softsmc.scheme_names())
    return sorted(schemes, key=lambda s: table1.index(s) if s in table1 else len(table1))


def ablation_order(names) -> list[str]:
    order = list(softsmc.ablation_names())
    return sorted(names, key=lambda s: order.index(s) if s in order else len(order))


def leaves() -> dict[str, tuple[str, float]]:
    """Every run-table signal column -> (entity leaf, factor)."""
    return {**LOGGED, **EXTRA}


def signals(scheme: str, df: pd.DataFrame) -> list[str]:
    """The full-rate figure columns of this scheme that the recording logs (present, not absent)."""
    absent = set(softsmc.get_scheme(scheme).absent)
    return [c for c in LOGGED if c in df.columns and c not in absent]


def columns(scheme: str, df: pd.DataFrame) -> list[str]:
    """Every signal column of this run table the recording logs under the run's root (not absent, not the
    reference, which is logged once under :data:`DESIRED`)."""
    absent = set(softsmc.get_scheme(scheme).absent)
    return [c for c in df.columns if c in leaves() and c not in absent]


def observer_errors(scheme: str) -> list[str]:
    absent = set(softsmc.get_scheme(scheme).absent)
    return [k for k, (est, true, _) in OBSERVER_ERRORS.items() if est not in absent and true not in absent]


def scheme_root(schemes: list[str], scheme: str) -> str:
    return f"{ROOT}/{paper_order(schemes).index(scheme) + 1}_{scheme}"


def ablation_root(ablations: list[str], name: str) -> str:
    return f"{ABLATIONS}/{ablation_order(ablations).index(name) + 1}_{name}"


def entity(schemes: list[str], scheme: str, signal: str) -> str:
    """Entity of run-table column (or derived observer error) ``signal`` of ``scheme``; the unit is in the leaf."""
    if signal in REFERENCE:
        return f"{DESIRED}/{REFERENCE[signal][0]}"
    return f"{scheme_root(schemes, scheme)}/{_leaf(signal)}"


def ablation_entity(ablations: list[str], name: str, signal: str) -> str:
    return f"{ablation_root(ablations, name)}/{_leaf(signal)}"


def _leaf(signal: str) -> str:
    return signal if signal in OBSERVER_ERRORS else leaves()[signal][0]


def decimation(df: pd.DataFrame) -> int:
    """Samples per envelope bucket of this run table (``DECIMATE_S`` of run time)."""
    t = df["t"].to_numpy()
    if len(t) < 2:
        return 1
    return max(1, int(round(DECIMATE_S / float(np.median(np.diff(t[: min(len(t), 1000)]))))))


def recording_id(cfg) -> str:
    """The recording id: derived from the resolved configuration and the package version (same inputs, same id)."""
    h = hashlib.sha256((cfg.to_json() + softsmc.__version__).encode()).hexdigest()[:16]
    return f"softsmc-simulation-{h}"


# ---------------------------------------------------------------- blueprint
def _range(lo: float, hi: float):
    """[lo, hi] s widened by ``PAD`` of its width each side, so that the end labels are not clipped."""
    pad = PAD * (hi - lo)
    return rrb.TimeRange(start=rrb.TimeRangeBoundary.absolute(seconds=lo - pad),
                         end=rrb.TimeRangeBoundary.absolute(seconds=hi + pad))


def _view(name: str, paths: list[str], window: tuple[float, float] | None = None,
          legend: rrb.Corner2D | None = rrb.Corner2D.RightTop, y: tuple[float, float] | None = None
          ) -> rrb.TimeSeriesView:
    """A time-series view of ``paths``; ``window`` (s) is the visible time range (the whole run or a zoom),
    ``legend`` its corner (None: hidden), ``y`` a fixed y range."""
    kw = {}
    if window is not None:
        kw["axis_x"] = rrb.TimeAxis(view_range=_range(*window))
    if y is not None:
        kw["axis_y"] = rrb.ScalarAxis(range=tuple(y))
    plot_legend = rrb.PlotLegend(visible=False) if legend is None else rrb.PlotLegend(legend, visible=True)
    return rrb.TimeSeriesView(name=name, origin=ROOT, contents=paths, plot_legend=plot_legend, **kw)


def windows(t_end: float) -> dict[str, tuple[float, float] | None]:
    """The visible time ranges (s) of the views: the whole run and the PNG figures' zooms (None: beyond the run)."""

    def clip(lo, hi):
        return (lo, min(hi, t_end)) if lo < t_end else None

    return {"run": (0.0, t_end), "fig4a": clip(0.0, 10.0), "fig4b": clip(28.0, 35.0), "fig5": clip(0.0, 10.0),
            "start": clip(0.0, 3.5), "end": clip(40.0, 44.0)}


def tab_names(bp: rrb.Blueprint) -> list[str]:
    """The names of the top-level tabs of ``bp`` (one screenshot each, :mod:`study.screenshots`)."""
    return [str(c.name) for c in bp.root_container.contents]


#: legend corners of the full-run plots, where the curves leave room (seen in the viewer: pressure rises from
#: about 1 kPa at the left, the angle's 45-50 s crest is at the right top, errors settle at 0 after the t = 0
#: transients, the gains grow from the left bottom); insets and per-scheme plots hide theirs
LEGEND = {"pressure": rrb.Corner2D.LeftTop, "angle": rrb.Corner2D.RightBottom, "error": rrb.Corner2D.RightBottom,
          "velocity": rrb.Corner2D.RightTop, "velocity_error": rrb.Corner2D.RightTop, "other": rrb.Corner2D.RightTop,
          "adaptation": rrb.Corner2D.LeftTop}


def blueprint(schemes: list[str], t_end: float = 50.0, active_tab: int = 0, ablations: list[str] | tuple = (),
              layout_: dict | None = None) -> rrb.Blueprint:
    """The Verdict, one tab per figure of the paper (schemes overlaid, Table 1 order), Observer, Adaptation,
    Control, Ablations and Table 2.

    Full-run views show [0, ``t_end``] s; zoomed views are the insets of the PNG figures
    (Fig. 4 a/b, Fig. 5 b: 0-10 s, Figs. 6-8: 0-3.5 s and 40-44 s), dropped when the run is
    shorter than their start; ``layout_`` (:func:`layout`) gives the zooms' y ranges.
    Tracking panels (a) get 3/5 of the height so that rad, deg and deg/s axes keep enough
    ticks. Fig. 5 is two 2 x 3 grids (whole run, 0-10 s) whose sixth cell is the note on
    the reaching times, marked on each surface beside the paper's.
    """
    schemes = paper_order(schemes)
    ablations = ablation_order(list(ablations))
    win = windows(t_end)
    run = win["run"]
    y = (layout_ or {}).get("y", {})

    def present(scheme, signal):
        est = OBSERVER_ERRORS.get(signal, (signal,))[0]
        absent = softsmc.get_scheme(scheme).absent
        return est not in absent and (signal not in OBSERVER_ERRORS or OBSERVER_ERRORS[signal][1] not in absent)

    def each(signal):
        return [entity(schemes, s, signal) for s in schemes if present(s, signal)]

    def one(scheme, signal):
        return [entity(schemes, scheme, signal)] if scheme in schemes and present(scheme, signal) else []

    def zoomed(title, paths, key):
        w = win[key]
        return [] if w is None else [_view(f"{title}, {w[0]:g}-{w[1]:g} s", paths, w, None, y.get(title))]

    def row(full, title, paths, key):
        views = [full, *zoomed(title, paths, key)]
        return views[0] if len(views) == 1 else rrb.Horizontal(*views, column_shares=[3, 2])

    def note(key, name):
        return rrb.TextDocumentView(name=name, origin=f"{NOTES}/{key}")

    def surfaces(window, suffix):
        views = [_view(f"{softsmc.get_scheme(s).label} s ({softsmc.get_scheme(s).surface_unit}){suffix}",
                       one(s, "s") + [marker(schemes, s), marker(schemes, s, paper=True)], window, None)
                 for s in schemes]
        return rrb.Grid(*views, rrb.TextDocumentView(name="Fig. 5 reaching times", origin=FIG5_NOTES),
                        grid_columns=2, name="Fig. 5 surfaces" if not suffix else "Fig. 5 0-10 s")

    qd, qd_dot = entity(schemes, "", "qd"), entity(schemes, "", "qd_dot")
    ftsm = "hosm-ftsm"
    q_all, q_ftsm = [qd] + each("q"), [qd] + one(ftsm, "q")
    v_all = [qd_dot] + each("qdot")
    fig4 = [_view("Fig. 4a p (kPa), 0-10 s", each("p"), win["fig4a"], LEGEND["pressure"]) if win["fig4a"] else None,
            _view("Fig. 4b p (kPa), 28-35 s", each("p"), win["fig4b"], None) if win["fig4b"] else None]
    tabs = [
        rrb.TextDocumentView(name="Verdict", origin=VERDICT),
        rrb.Vertical(_view("Fig. 3a pressure (kPa)", each("p"), run, LEGEND["pressure"]),
                     _view("Fig. 3b HOSM+FTSM pressure (kPa)", one(ftsm, "p"), run, LEGEND["pressure"]),
                     note("fig3", "Fig. 3 note"), row_shares=[5, 5, 2], name="Fig. 3 pressure"),
        rrb.Horizontal(*[v for v in fig4 if v is not None] or [_view("Fig. 4 p (kPa)", each("p"), run)],
                       name="Fig. 4 insets"),
        surfaces(run, ""),
        surfaces(win["fig5"] or run, ", {:g}-{:g} s".format(*(win["fig5"] or run))),
        rrb.Vertical(row(_view("Fig. 6a angle q (rad)", q_all, run, LEGEND["angle"]), "Fig. 6a q (rad)", q_all,
                         "start"),
                     row(_view("Fig. 6b q - q_d (deg)", each("err_q"), run, LEGEND["error"]), "Fig. 6b (deg)",
                         each("err_q"), "end"),
                     row_shares=[3, 2], name="Fig. 6 position"),
        rrb.Vertical(row(_view("Fig. 7a HOSM+FTSM q (rad)", q_ftsm, run, LEGEND["angle"]), "Fig. 7a q (rad)", q_ftsm,
                         "start"),
                     _view("Fig. 7b HOSM+FTSM q - q_d (deg)", one(ftsm, "err_q"), run, LEGEND["error"]),
                     note("fig7", "Fig. 7 note"), row_shares=[6, 4, 2], name="Fig. 7 HOSM+FTSM"),
        rrb.Vertical(row(_view("Fig. 8a velocity q' (deg/s)", v_all, run, LEGEND["velocity"]), "Fig. 8a q' (deg/s)",
                         v_all, "start"),
                     row(_view("Fig. 8b q' - q_d' (deg/s)", each("err_qdot"), run, LEGEND["velocity_error"]),
                         "Fig. 8b (deg/s)", each("err_qdot"), "end"),
                     note("fig8", "Fig. 8 note"), row_shares=[6, 4, 2], name="Fig. 8 velocity"),
        observer_tab(schemes, run, present, each),
        rrb.Grid(*[_view(title, each(sig), run, LEGEND["adaptation"] if sig == "k_s2" else None)  # all five
                   for title, sig in (("z (adaptive gain)", "z"), ("xi", "xi"), ("k_s1", "k_s1"),
                                     ("k_s2", "k_s2"), ("k_p1", "k_p1"), ("k_p2", "k_p2"))],
                 grid_columns=3, name="Adaptation"),
        rrb.Grid(*[_view(title, each(sig), run, LEGEND["other"] if i == 0 else None)
                   for i, (title, sig) in enumerate((("tau (rad/s2)", "tau"), ("u (N m)", "u"),
                                                     ("singular term (rad/s2)", "singular_term"), ("s bar", "sbar"),
                                                     ("e1 (rad)", "e1"), ("e2 hat (rad/s)", "e2hat"), ("eta", "eta"),
                                                     ("q_meas (rad)", "q_meas")))],
                 grid_columns=4, name="Control"),
    ]
    if ablations:
        tabs.append(ablation_tab(schemes, ablations, run, each))
    tabs.append(rrb.TextDocumentView(name="Table 2", origin=TABLE2))
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=active_tab),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(state="collapsed", timeline=rrd.TIMELINE, play_state="following"))


def observer_tab(schemes, run, present, each) -> rrb.Container:
    """Observer errors of every scheme overlaid, then q̂3 against the lumped disturbance d1, one plot per scheme."""
    errors = rrb.Horizontal(_view("q1 hat - q (deg)", each("obs_err_q_deg"), run, LEGEND["other"]),
                            _view("q2 hat - q' (deg/s)", each("obs_err_qdot_deg_s"), run, None),
                            _view("q3 hat - d1 (rad/s2)", each("obs_err_d_rad_s2"), run, None))
    per = [_view(f"{softsmc.get_scheme(s).label} q3 hat, d1 (rad/s2)",
                 [entity(schemes, s, "d1"), entity(schemes, s, "qh3")], run, LEGEND["other"])
           for s in schemes if present(s, "qh3")]
    return rrb.Vertical(errors, rrb.Grid(*per, rrb.TextDocumentView(name="Observer note", origin=f"{NOTES}/observer"),
                                         grid_columns=3), row_shares=[2, 3], name="Observer")


def ablation_tab(schemes, ablations, run, each) -> rrb.Container:
    """The proposed scheme (full rate) against each ablation (envelope), with the ablation table."""
    parent = [p for p in ("proposed",) if p in schemes]

    def paths(signal):
        absent = {a: softsmc.get_scheme(a).absent for a in ablations}
        return ([entity(schemes, p, signal) for p in parent]
                + [ablation_entity(ablations, a, signal) for a in ablations if signal not in absent[a]])

    views = [_view(title, paths(sig), run, LEGEND["error"] if i == 0 else None)
             for i, (title, sig) in enumerate((("q - q_d (deg)", "err_q"), ("p (kPa)", "p"), ("s", "s"),
                                               ("z", "z"), ("u (N m)", "u")))]
    return rrb.Grid(*views, rrb.TextDocumentView(name="Ablation table", origin=f"{NOTES}/ablations"),
                    grid_columns=3, name="Ablations")


def marker(schemes: list[str], scheme: str, paper: bool = False) -> str:
    """Entity of ``scheme``'s reaching-time marker (one point: t_r, s(t_r)) in the Fig. 5 views; ``paper``: the
    paper's t_r (Table 2) on our surface."""
    return f"{scheme_root(schemes, scheme)}/{PAPER_MARKER if paper else MARKER}"


def layout(runs: dict[str, pd.DataFrame], t_end: float) -> dict:
    """What the blueprint takes from the data: fixed y ranges of the zooms (title -> [lo, hi]), from the
    samples in each zoom's window, widened by ``Y_MARGIN`` of their span (the viewer's automatic range
    of a 40-44 s error zoom left one tick label)."""
    win = windows(t_end)
    out = {}
    for title, signal, key, factor in (("Fig. 6b (deg)", "err_q", "end", DEG),
                                       ("Fig. 8b (deg/s)", "err_qdot", "end", DEG),
                                       ("Fig. 6a q (rad)", "q", "start", 1.0),
                                       ("Fig. 8a q' (deg/s)", "qdot", "start", DEG)):
        w = win[key]
        if w is None:
            continue
        vals = []
        for s, df in runs.items():
            t = df["t"].to_numpy()
            sel = (t >= w[0]) & (t <= w[1])
            if signal in df.columns and signal not in softsmc.get_scheme(s).absent:
                vals.append(df[signal].to_numpy()[sel] * factor)
                if signal in ("q", "qdot"):
                    vals.append(df["qd" if signal == "q" else "qd_dot"].to_numpy()[sel] * factor)
        v = np.concatenate(vals) if vals else np.zeros(0)
        v = v[np.isfinite(v)]
        if len(v):
            out[title] = list(nice_range(float(v.min()), float(v.max())))
    return {"y": out}


def nice_range(lo: float, hi: float) -> tuple[float, float]:
    """[lo, hi] widened to whole steps of 1, 2 or 5 x 10^k (at most a third of the span, so at least three
    labelled ticks fall inside) plus ``Y_MARGIN`` of a step at each end. The viewer labels a tick only when
    ticks are some 60 px apart and leaves out a label at the very edge: on its automatic range the 40-44 s
    error zoom of Fig. 8 (+-0.95 deg/s, 200 px high) had one label, 0; with +-1.25 it has -1, 0 and 1."""
    span = max(hi - lo, 1e-12)
    k = math.floor(math.log10(span / 3))
    step = max(m * 10.0**k for m in (1, 2, 5) if m * 10.0**k <= span / 3)
    a, b = math.floor(lo / step) * step, math.ceil(hi / step) * step
    return a - Y_MARGIN * step, b + Y_MARGIN * step


# ---------------------------------------------------------------- notes and verdict
def reaching_times(runs: dict[str, pd.DataFrame], cfg) -> dict[str, float]:
    """Reaching time (A6) of each run, as Table 2 computes it (``softsmc.metrics.reaching_time``); NaN: never."""
    m = cfg["metrics"]
    return {s: metrics.reaching_time(df["t"].to_numpy(), df["s"].to_numpy(), m["reaching_tol"],
                                     mode=m["reaching"]) for s, df in runs.items()}


def paper_reaching_times(t2: pd.DataFrame | None) -> dict[str, float]:
    """The paper's t_r (Table 2, ``reaching_time_s_paper``) of each scheme; NaN where it gives none."""
    if t2 is None or "reaching_time_s_paper" not in t2.columns:
        return {}
    return {r["scheme"]: float(r["reaching_time_s_paper"]) for _, r in t2.iterrows()}


def fig5_notes(schemes: list[str], reaching: dict[str, float], cfg, paper: dict[str, float] | None = None,
               t_end: float = math.inf) -> str:
    """Markdown of the Fig. 5 note: each scheme's reaching time (the marker), the paper's and the unit of its
    surface; which markers lie beyond the 0-10 s zoom."""
    m = cfg["metrics"]
    paper = paper or {}
    tol = (f"{m['reaching_tol']:g} |s(0)|" if m["reaching"] == "relative" else f"{m['reaching_tol']:g} (surface units)")
    rule = ("s is 0 or has changed sign from s(0) at t_r, the first such sample" if m["reaching"] == "zero-crossing"
            else f"from t_r on, |s| stays within {tol}")
    lines = ["**Fig. 5: reaching times**", "",
             f"White diamond: our t_r (A6; {rule}). "
             "Yellow cross: the paper's t_r (Table 2), drawn on our surface.", "",
             "| scheme | t_r (s) | paper (s) | s unit |", "|---|---|---|---|"]
    for s in schemes:
        tr, tp = reaching.get(s, math.nan), paper.get(s, math.nan)
        spec = softsmc.get_scheme(s)
        lines.append(f"| {spec.label} | {f'{tr:.3g}' if math.isfinite(tr) else 'not reached'} "
                     f"| {f'{tp:.3g}' if math.isfinite(tp) else 'n/a'} | {spec.surface_unit} |")
    zoom = windows(t_end)["fig5"]
    if zoom is not None:
        late = [f"{softsmc.get_scheme(s).label} (t_r = {reaching[s]:.3g} s)" for s in schemes
                if math.isfinite(reaching.get(s, math.nan)) and reaching[s] > zoom[1]]
        if late:
            lines += ["", f"Beyond the {zoom[0]:g}-{zoom[1]:g} s zoom, so without a marker there: "
                      + ", ".join(late) + "; the whole-run tab shows them."]
    return "\n".join(lines) + "\n"


def tab_notes(t2: pd.DataFrame | None, claims: list[tuple[str, bool, str]], cfg) -> dict[str, str]:
    """The notes of the Fig. 3, 7, 8 and Observer tabs, from Table 2 and the claims (key -> markdown)."""
    notes = {}
    ftsm = [c for c in claims if c[0].startswith("HOSM+FTSM's singularity")]
    if ftsm and t2 is not None:
        t = t2.set_index("scheme")
        r = t.loc["hosm-ftsm"]
        claim, holds, _ = ftsm[0]
        what = "reproduced" if holds else "**not reproduced**"
        text = (f"The paper draws HOSM+FTSM oscillating at high gain (its Table 2: "
                f"{r['rmse_angle_deg_paper']:.3g} deg, {r['rmse_velocity_deg_s_paper']:.3g} deg/s RMSE). Here: "
                f"{r['rmse_angle_deg']:.3g} deg, {r['rmse_velocity_deg_s']:.3g} deg/s; the oscillation is {what} "
                "(Verdict tab, claim on HOSM+FTSM's singularity).")
        notes["fig3"] = notes["fig7"] = text + "\n"
    elif "hosm-ftsm" not in (t2["scheme"].tolist() if t2 is not None else []):
        notes["fig3"] = notes["fig7"] = "HOSM+FTSM is not in this study.\n"
    notes["fig8"] = ("The paper's Fig. 8 leaves HOSM+FTSM out; it is drawn here with the other four "
                     "(its oscillation bands can cover the desired curve in the full-run plots; the insets show it).\n")
    plant = cfg["plant"]
    mismatch = bool(plant.get("stiffness") or plant.get("damping"))
    notes["observer"] = ("**Observer.** q3 hat estimates the lumped disturbance of (8). "
                         + ("The plant has stiffness/damping the controller's model (36) leaves out (A3), so the "
                            "lumped disturbance is d1 plus that mismatch; d1 is its injected part. "
                            if mismatch else
                            "The plant is the model (36) (A3), so the lumped disturbance is d1, the disturbance "
                            "as an acceleration (A1). ")
                         + "STO schemes estimate no q3. Observer signals are decimated to their envelope "
                         f"({DECIMATE_S:g} s buckets).\n")
    return notes


def verdict_document(t2: pd.DataFrame | None, table2_md: str, cfg, effects: pd.DataFrame | None,
                     notes: dict[str, str], fig5: str) -> str:
    """The Verdict tab: the claims table with each verdict, Table 2, the notes on what was not reproduced,
    the errata and the assumptions in force (the same tables as report.md, :mod:`study.simulation.report`)."""
    from study.simulation import report

    lines = ["# Verdict: the paper's claims against this run", ""]
    if t2 is not None and len(t2):
        claims = report.claims(t2)
        held = sum(1 for _, h, _ in claims if h)
        lines += [f"**{held} of {len(claims)} claims hold.**", "", *report.claims_table(t2), ""]
    lines += ["## Table 2: ours / paper", "", table2_md.rstrip(), "",
              "## Figures", ""]
    for key, fig in (("fig3", "Fig. 3 and Fig. 7"), ("fig8", "Fig. 8")):
        if key in notes:
            lines.append(f"- {fig}: {notes[key].strip()}")
    late = [ln for ln in fig5.splitlines() if ln.startswith("Beyond")]
    lines.append("- Fig. 5: our t_r (white) and the paper's (yellow) on each surface. " + (late[0] if late else ""))
    lines += ["", "## Errata in force", "", *report.errata_table(cfg, effects), "",
              "## Assumptions in force", "", *report.assumptions_table(cfg.data), ""]
    return "\n".join(lines)


def table2_document(table2_md: str) -> str:
    """Table 2 as shown in the recording: the pipeline's markdown table with a title and how to read it."""
    return ("# Table 2 (simulation), regenerated\n\n" + table2_md
            + "\nCells: ours / paper, with ours minus paper in parentheses; ✗ marks a verdict that differs "
              "from the paper's. Reaching time: A6 (the markers of Fig. 5); continuity, singularity: A7.\n")


# ---------------------------------------------------------------- writing
def _send(rec, ent, df, col_values, t, *, full, bucket, name, color):
    v = np.asarray(col_values, dtype=np.float64)
    idx = slice(None) if full else rrd.envelope(v, bucket)
    rrd.send_series(rec, ent, t[idx], v[idx], name=name, color=color, aggregation=AGGREGATION)


def _log_run(rec, root: str, df: pd.DataFrame, scheme: str, *, full_rate: bool, reference: pd.DataFrame | None,
             name_prefix: str | None = None) -> None:
    """Every signal column of one run (and its observer errors) under ``root``."""
    spec = softsmc.get_scheme(scheme)
    t, bucket = df["t"].to_numpy(), decimation(df)
    label = name_prefix or spec.label
    for col in columns(scheme, df):
        leaf, factor = leaves()[col]
        _send(rec, f"{root}/{leaf}", df, df[col].to_numpy() * factor, t, full=full_rate and col in LOGGED,
              bucket=bucket, name=label if col != "d1" else f"d1 ({label})",
              color=spec.color if col != "d1" else DISTURBANCE_COLOR)
    for leaf in observer_errors(scheme):
        est, true, factor = OBSERVER_ERRORS[leaf]
        _send(rec, f"{root}/{leaf}", df, (df[est].to_numpy() - df[true].to_numpy()) * factor, t, full=False,
              bucket=bucket, name=label, color=spec.color)
    if reference is not None:  # a reference that differs from the one logged under DESIRED
        for col, (leaf, factor, full) in REFERENCE.items():
            if col in df.columns and not _same(df, reference, col):
                _send(rec, f"{root}/{leaf}", df, df[col].to_numpy() * factor, t, full=full, bucket=bucket,
                      name=f"{label} reference", color=REFERENCE_COLOR)


def _same(a: pd.DataFrame, b: pd.DataFrame, col: str) -> bool:
    return len(a) == len(b) and np.array_equal(a["t"].to_numpy(), b["t"].to_numpy()) and \
        np.array_equal(a[col].to_numpy(), b[col].to_numpy(), equal_nan=True)


def write(path: str | Path, runs: dict[str, pd.DataFrame], t2: pd.DataFrame | str, cfg, *,
          ablation_runs: dict[str, pd.DataFrame] | None = None, effects=None,
          ablation_md: str | None = None) -> Path:
    """Write the recording of ``runs`` (scheme -> run table) and ``ablation_runs`` to ``path``.

    ``t2`` is Table 2 (or its markdown, for a recording without the verdict's claims);
    ``effects`` the errata-effects table, or a function returning it that is called once every series is
    logged (the pipeline reruns the errata meanwhile), and ``ablation_md`` the ablation table of the study.
    """
    from study.simulation import report, tables

    path = Path(path)
    table = t2 if isinstance(t2, pd.DataFrame) else None
    table2_md = tables.to_markdown(t2) if table is not None else str(t2)
    ablation_runs = ablation_runs or {}
    schemes = paper_order(list(runs))
    ablations = ablation_order(list(ablation_runs))
    every = {**runs, **ablation_runs}
    t_end = max((float(df["t"].iloc[-1]) for df in runs.values() if len(df)), default=float(cfg["simulation"]["T"]))
    reaching = reaching_times(runs, cfg)
    paper_tr = paper_reaching_times(table)
    lay = layout(runs, t_end)
    claims = report.claims(table) if table is not None and len(table) else []
    notes = tab_notes(table, claims, cfg)
    fig5 = fig5_notes(schemes, reaching, cfg, paper_tr, t_end)
    rid = recording_id(cfg)
    with rrd.recording(path, APPLICATION_ID, rid, blueprint(schemes, t_end, ablations=ablations, layout_=lay)) as rec:
        rec.send_property("config", rr.AnyValues(json=cfg.to_json(), softsmc_version=softsmc.__version__,
                                                 source=cfg.source, schemes=schemes, ablations=ablations))
        rec.send_property("layout", rr.AnyValues(json=json.dumps(lay, sort_keys=True), t_end=t_end))
        rec.send_property("settings", rr.AnyValues(**_flat(cfg.data)))

        def doc(ent, md):
            rec.log(ent, rr.TextDocument(md, media_type=rr.MediaType.MARKDOWN), static=True)

        doc(TABLE2, table2_document(table2_md))
        doc(FIG5_NOTES, fig5)
        for key, md in notes.items():
            doc(f"{NOTES}/{key}", md)
        doc(f"{NOTES}/ablations", (ablation_md or "# Ablations\n\nNo ablation table in this study.\n")
            + "\nAblation signals are decimated to their envelope "
              f"({DECIMATE_S:g} s buckets); the proposed scheme's figure signals are full rate.\n")
        first = every[schemes[0]] if schemes else (every[ablations[0]] if ablations else None)
        if first is not None:
            t, bucket = first["t"].to_numpy(), decimation(first)
            for col, (leaf, factor, full) in REFERENCE.items():
                if col in first.columns:
                    _send(rec, f"{DESIRED}/{leaf}", first, first[col].to_numpy() * factor, t, full=full,
                          bucket=bucket, name=DESIRED_NAME, color=REFERENCE_COLOR)
        for scheme in schemes:
            df, spec = runs[scheme], softsmc.get_scheme(scheme)
            _log_run(rec, scheme_root(schemes, scheme), df, scheme, full_rate=True, reference=first)
            s_all, t_all = df["s"].to_numpy(), df["t"].to_numpy()
            for paper, tr in ((False, reaching[scheme]), (True, paper_tr.get(scheme, math.nan))):
                if not (math.isfinite(tr) and len(t_all) and tr <= t_all[-1]):
                    continue
                i = min(int(np.searchsorted(t_all, tr)), len(t_all) - 1)
                who = "paper" if paper else "ours"
                style = rr.SeriesPoints(names=f"{spec.label} t_r = {tr:.3g} s ({who})" if paper else
                                        f"{spec.label} t_r = {tr:.3g} s",
                                        colors=rrd.hex_to_rgb(PAPER_MARKER_COLOR if paper else MARKER_COLOR),
                                        markers=(rr.components.MarkerShape.Cross if paper else
                                                 rr.components.MarkerShape.Diamond), marker_sizes=MARKER_SIZE)
                rec.log(marker(schemes, scheme, paper), style, static=True)
                rec.send_columns(marker(schemes, scheme, paper), indexes=[rrd.time_column([tr])],
                                 columns=rr.Scalars.columns(scalars=[float(s_all[i])]))
        for name in ablations:
            _log_run(rec, ablation_root(ablations, name), ablation_runs[name], name, full_rate=False, reference=first)
        # the Verdict last: it shows the errata effects, which the caller may still be computing (a callable)
        doc(VERDICT, verdict_document(table, table2_md, cfg, effects() if callable(effects) else effects, notes, fig5))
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
