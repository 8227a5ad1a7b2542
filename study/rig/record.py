"""Live Rerun recording of an experiment: ``/experiment/<scheme>/<signal>``.

Rows are buffered and sent with ``send_columns`` once per ``chunk_rows`` (one
second), so the recording grows during the run at negligible cost; the stream is
closed (footer written) by the ``study.rrd.recording`` context on every stop
reason. The blueprint has one tab per paper figure (10: angle tracking, 11:
observer angle errors, 12: observer velocity errors) plus pressure and loop timing.
"""

from __future__ import annotations

import math

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

import softsmc
from study import rrd

#: entity signal -> (row key or callable, unit label)
LIVE_SIGNALS = {
    "angle": (lambda r: math.degrees(r["angle"]), "deg"),
    "reference": (lambda r: math.degrees(r["qd"]), "deg"),
    "obs_angle_error": (lambda r: math.degrees(r["qh1"] - r["angle"]), "deg"),
    "pressure_ref": (lambda r: r["p_ref"] / 1e3, "kPa"),
    "pressure_meas": (lambda r: r["p_meas"] / 1e3, "kPa"),
    "z": (lambda r: r["z"], ""),
    "s": (lambda r: r["s"], ""),
    "compute_time": (lambda r: r["compute_s"] * 1e6, "us"),
}


def entity(scheme: str, signal: str) -> str:
    return f"/experiment/{scheme}/{signal}"


def blueprint(schemes: list[str]) -> rrb.Blueprint:
    def view(name, signals, ref=False):
        contents = [entity(s, sig) for s in schemes for sig in signals]
        if ref and schemes:
            contents.insert(0, entity(schemes[0], "reference"))
        return rrb.TimeSeriesView(name=name, origin="/experiment", contents=contents)

    return rrb.Blueprint(
        rrb.Tabs(
            view("Figure 10: angle tracking (deg)", ["angle"], ref=True),
            view("Figure 11: observer angle error (deg)", ["obs_angle_error"]),
            view("Figure 12: observer velocity error (deg/s)", ["obs_velocity_error"]),
            view("Pressure (kPa)", ["pressure_ref", "pressure_meas"]),
            view("Adaptive gain z and surface s", ["z", "s"]),
            view("Loop compute time (us)", ["compute_time"]),
        ),
        collapse_panels=True,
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

    def append(self, row: dict) -> None:
        self._t.append(row["t"])
        for k, (f, _) in LIVE_SIGNALS.items():
            self._v[k].append(f(row))
        if len(self._t) >= self.chunk_rows:
            self.flush()

    def flush(self) -> None:
        if not self._t:
            return
        for k, vals in self._v.items():
            name = f"{self.label} {k}" if k != "reference" else "reference q_d"
            color = "#b0b0b0" if k == "reference" else self.color  # light grey: visible on the dark viewer
            styled = None if self._styled else (name, color)
            rrd.send_series(self.rec, entity(self.scheme, k), self._t, vals,
                            name=styled[0] if styled else None, color=styled[1] if styled else None)
        self._styled = True
        self._t = []
        self._v = {k: [] for k in LIVE_SIGNALS}

    def close(self) -> None:
        self.flush()

    def send_velocity_error(self, t, err_deg_s) -> None:
        rrd.send_series(self.rec, entity(self.scheme, "obs_velocity_error"), t, np.asarray(err_deg_s),
                        name=f"{self.label} obs_velocity_error", color=self.color)
