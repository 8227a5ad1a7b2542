"""The Rerun recording of the simulation study (rerun-sdk 0.41).

Every signal of every run table is logged at ``/simulation/<scheme>/<signal>`` on the
``time`` timeline (integer nanoseconds) with ``send_columns``, so the recording holds
exactly the values of the parquet tables. Series carry the scheme's label and colour
(the same as the PNG figures); the reference signals (q_d, ...) are light grey. Table 2 is
a markdown TextDocument at ``/simulation/table2`` and the resolved configuration is a
recording property. The default blueprint has one tab per figure of the paper.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import rerun as rr
import rerun.blueprint as rrb

import softsmc
from study import rrd

APPLICATION_ID = "softsmc_simulation"
RECORDING_ID = "softsmc-simulation-study"
ROOT = "/simulation"
#: signals that are the same reference in every run (drawn black)
REFERENCE = ("qd", "qd_dot", "qd_ddot", "d1")
REFERENCE_COLOR = "#b0b0b0"  # light grey: the viewer background is dark (the PNGs draw it black)


def signals(scheme: str, df: pd.DataFrame) -> list[str]:
    """The columns of a run table that are signals of this scheme (not time, not absent)."""
    absent = set(softsmc.get_scheme(scheme).absent)
    return [c for c in df.columns if c not in ("scheme", "t") and c not in absent]


def entity(scheme: str, signal: str) -> str:
    return f"{ROOT}/{scheme}/{signal}"


def _range(lo: float, hi: float):
    return rrb.TimeRange(start=rrb.TimeRangeBoundary.absolute(seconds=lo),
                         end=rrb.TimeRangeBoundary.absolute(seconds=hi))


def _view(name: str, paths: list[str], window: tuple[float, float] | None = None) -> rrb.TimeSeriesView:
    kw = {}
    if window is not None:
        kw["axis_x"] = rrb.TimeAxis(view_range=_range(*window))
    return rrb.TimeSeriesView(name=name, origin=ROOT, contents=paths, **kw)


def blueprint(schemes: list[str]) -> rrb.Blueprint:
    """One tab per figure of the paper (schemes overlaid), plus Table 2."""
    ref = schemes[-1]

    def each(signal):
        return [entity(s, signal) for s in schemes]

    ftsm = ["hosm-ftsm"] if "hosm-ftsm" in schemes else []
    tabs = [
        rrb.Vertical(_view("Fig. 3a pressure p (Pa)", each("p")),
                     _view("Fig. 3b HOSM+FTSM pressure (Pa)", [entity(s, "p") for s in ftsm]),
                     name="Fig. 3 pressure"),
        rrb.Horizontal(_view("Fig. 4a p, t in [0, 10] s", each("p"), (0, 10)),
                       _view("Fig. 4b p, t in [28, 35] s", each("p"), (28, 35)), name="Fig. 4 insets"),
        rrb.Grid(*[_view(f"Fig. 5 {softsmc.get_scheme(s).label} surface s", [entity(s, "s")]) for s in schemes],
                 name="Fig. 5 surfaces"),
        rrb.Grid(_view("Fig. 6a angle q (rad)", each("q") + [entity(ref, "qd")]),
                 _view("Fig. 6a inset, t in [0, 3.5] s", each("q") + [entity(ref, "qd")], (0, 3.5)),
                 _view("Fig. 6b error q - q_d (rad)", each("err_q")),
                 _view("Fig. 6b inset, t in [40, 44] s", each("err_q"), (40, 44)),
                 grid_columns=2, name="Fig. 6 position"),
        rrb.Vertical(_view("Fig. 7a HOSM+FTSM angle (rad)", [entity(s, c) for s in ftsm for c in ("q", "qd")]),
                     _view("Fig. 7b HOSM+FTSM error (rad)", [entity(s, "err_q") for s in ftsm]),
                     name="Fig. 7 HOSM+FTSM"),
        rrb.Vertical(_view("Fig. 8a velocity q' (rad/s)", each("qdot") + [entity(ref, "qd_dot")]),
                     _view("Fig. 8b error q' - q_d' (rad/s)", each("err_qdot")), name="Fig. 8 velocity"),
        rrb.TextDocumentView(name="Table 2", origin=f"{ROOT}/table2"),
    ]
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=0), collapse_panels=False)


def write(path: str | Path, runs: dict[str, pd.DataFrame], table2_md: str, cfg) -> Path:
    """Write the recording of ``runs`` (scheme -> run table) to ``path``."""
    path = Path(path)
    schemes = list(runs)
    with rrd.recording(path, APPLICATION_ID, RECORDING_ID, blueprint(schemes)) as rec:
        rec.send_property("config", rr.AnyValues(json=cfg.to_json(), softsmc_version=softsmc.__version__,
                                                 source=cfg.source, schemes=schemes))
        rec.send_property("settings", rr.AnyValues(**_flat(cfg.data)))
        rec.log(f"{ROOT}/table2", rr.TextDocument(table2_md, media_type=rr.MediaType.MARKDOWN), static=True)
        for scheme, df in runs.items():
            spec = softsmc.get_scheme(scheme)
            t = df["t"].to_numpy()
            for sig in signals(scheme, df):
                ref = sig in REFERENCE
                rrd.send_series(rec, entity(scheme, sig), t, df[sig].to_numpy(),
                                name=sig if ref else spec.label, color=REFERENCE_COLOR if ref else spec.color)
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
