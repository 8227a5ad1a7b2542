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
left) and the time cursor paused.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import rerun as rr
import rerun.blueprint as rrb

import softsmc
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
    return rrb.TimeRange(start=rrb.TimeRangeBoundary.absolute(seconds=lo),
                         end=rrb.TimeRangeBoundary.absolute(seconds=hi))


def _view(name: str, paths: list[str], window: tuple[float, float] | None = None) -> rrb.TimeSeriesView:
    kw = {}
    if window is not None:
        kw["axis_x"] = rrb.TimeAxis(view_range=_range(*window))
    return rrb.TimeSeriesView(name=name, origin=ROOT, contents=paths, plot_legend=rrb.Corner2D.RightTop, **kw)


def blueprint(schemes: list[str]) -> rrb.Blueprint:
    """One tab per figure of the paper (schemes overlaid, Table 1 order), plus Table 2."""
    schemes = paper_order(schemes)

    def each(signal):
        return [entity(schemes, s, signal) for s in schemes]

    def one(scheme, signal):
        return [entity(schemes, scheme, signal)] if scheme in schemes else []

    qd, qd_dot = entity(schemes, "", "qd"), entity(schemes, "", "qd_dot")
    ftsm = "hosm-ftsm"
    tabs = [
        rrb.Vertical(_view("Fig. 3a pressure (kPa)", each("p")),
                     _view("Fig. 3b HOSM+FTSM pressure (kPa)", one(ftsm, "p")),
                     name="Fig. 3 pressure"),
        rrb.Horizontal(_view("Fig. 4a p (kPa), 0-10 s", each("p"), (0, 10)),
                       _view("Fig. 4b p (kPa), 28-35 s", each("p"), (28, 35)), name="Fig. 4 insets"),
        rrb.Grid(*[_view(f"{softsmc.get_scheme(s).label} s", one(s, "s")) for s in schemes],
                 name="Fig. 5 surfaces"),
        rrb.Grid(_view("Fig. 6a angle q (rad)", [qd] + each("q")),
                 _view("Fig. 6a q (rad), 0-3.5 s", [qd] + each("q"), (0, 3.5)),
                 _view("Fig. 6b q - q_d (deg)", each("err_q")),
                 _view("Fig. 6b q - q_d (deg), 40-44 s", each("err_q"), (40, 44)),
                 grid_columns=2, name="Fig. 6 position"),
        rrb.Vertical(_view("Fig. 7a HOSM+FTSM q (rad)", [qd] + one(ftsm, "q")),
                     _view("Fig. 7b HOSM+FTSM q - q_d (deg)", one(ftsm, "err_q")),
                     name="Fig. 7 HOSM+FTSM"),
        rrb.Vertical(_view("Fig. 8a velocity q' (deg/s)", [qd_dot] + each("qdot")),
                     _view("Fig. 8b q' - q_d' (deg/s)", each("err_qdot")), name="Fig. 8 velocity"),
        rrb.TextDocumentView(name="Table 2", origin=f"{ROOT}/table2"),
    ]
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=0),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(state="collapsed", timeline=rrd.TIMELINE, play_state="paused"))


def write(path: str | Path, runs: dict[str, pd.DataFrame], table2_md: str, cfg) -> Path:
    """Write the recording of ``runs`` (scheme -> run table) to ``path``."""
    path = Path(path)
    schemes = paper_order(list(runs))
    with rrd.recording(path, APPLICATION_ID, RECORDING_ID, blueprint(schemes)) as rec:
        rec.send_property("config", rr.AnyValues(json=cfg.to_json(), softsmc_version=softsmc.__version__,
                                                 source=cfg.source, schemes=schemes))
        rec.send_property("settings", rr.AnyValues(**_flat(cfg.data)))
        rec.log(f"{ROOT}/table2", rr.TextDocument(table2_md, media_type=rr.MediaType.MARKDOWN), static=True)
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
