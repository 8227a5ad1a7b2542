"""The experiment recording's layout (issue 23): desired first, pressure per scheme, z and s apart,
padded windows, and a summary that says why the observer errors are large."""

from __future__ import annotations

import pandas as pd
import pytest
import rerun.blueprint as rrb

import softsmc
from study.experiment.rig import record

SCHEMES = ["sto-lsm", "hosm-lsm", "proposed"]


def _views(item) -> list[rrb.TimeSeriesView]:
    if isinstance(item, rrb.TimeSeriesView):
        return [item]
    return [v for c in getattr(item, "contents", []) for v in _views(c)]


def _tabs(duration=None) -> dict[str, object]:
    return {str(t.name): t for t in record.blueprint(SCHEMES, duration=duration).root_container.contents}


def test_desired_sorts_and_is_listed_first():
    (fig10,) = _views(_tabs()["Fig. 10 angle (deg)"])
    paths = [str(c) for c in fig10.contents]
    assert paths[0] == record.entity(SCHEMES[0], "reference") == "/experiment/0_desired/sto-lsm"
    assert paths[0] == min(paths)  # the viewer orders series by entity path: "desired" first in the legend
    assert paths[1:] == [record.entity(s, "angle") for s in SCHEMES]


def test_pressure_is_one_plot_per_scheme_and_z_and_s_are_apart():
    tabs = _tabs()
    pressure = _views(tabs["Pressure (kPa)"])
    assert [v.name for v in pressure] == [f"{softsmc.get_scheme(s).label} pressure (kPa)" for s in SCHEMES]
    for s, v in zip(SCHEMES, pressure, strict=True):
        assert [str(c) for c in v.contents] == [record.entity(s, "pressure_ref"), record.entity(s, "pressure_meas")]
    z, s = _views(tabs["z and s"])
    assert [str(c) for c in z.contents] == [record.entity(k, "z") for k in SCHEMES]
    assert [str(c) for c in s.contents] == [record.entity(k, "s") for k in SCHEMES]


def test_legends_sit_where_the_curves_leave_room():
    tabs = _tabs()
    corner = {v.name: v.properties["PlotLegend"].corner.as_arrow_array().to_pylist()[0]
              for t in tabs.values() for v in _views(t)}
    assert corner["adaptive gain z"] == rrb.Corner2D.LeftTop.value  # z grows from 1: the left top is empty
    assert corner["surface s"] == rrb.Corner2D.LeftBottom.value
    assert {corner[f"{softsmc.get_scheme(s).label} pressure (kPa)"] for s in SCHEMES} == {
        rrb.Corner2D.RightBottom.value}


def _window(view) -> tuple[float, float]:
    (r,) = view.properties["TimeAxis"].view_range.as_arrow_array().to_pylist()
    return r["start"] / 1e9, r["end"] / 1e9


@pytest.mark.parametrize("duration", [40.0, 10.0])
def test_every_plot_shows_the_run_padded(duration):
    views = [v for t in _tabs(duration).values() for v in _views(t)]
    assert len(views) == 4 + len(SCHEMES) + 2 + 1  # figures 10-12 + tracking, pressure per scheme, z, s, timing
    pad = record.PAD * duration
    for v in views:
        assert _window(v) == pytest.approx((-pad, duration + pad)), v.name
    # without a duration the viewer picks the range itself (a live run of unknown length)
    assert all("TimeAxis" not in v.properties for t in _tabs().values() for v in _views(t))


def test_summary_explains_the_observer_errors_with_the_runs_numbers():
    tab = pd.DataFrame({"scheme": ["proposed"], "label": ["Proposed"], "rmse_angle_deg": [43.9],
                        "paper_rmse_angle_deg": [3.169], "p_ref_max_kpa": [0.4], "duration_s": [40.0],
                        "obs_angle_err_rms_deg": [41.2], "obs_velocity_err_rms_deg_s": [612.0],
                        "still_rmse_deg": [47.0]})
    md = record.summary_markdown({"run": "r", "schemes": ["proposed"]}, tab, {}, "completed")
    part = md.split("## Why the observer errors (Figs. 11, 12) are large", 1)[1]
    assert "| Proposed | 41.20 | 612.00 | 43.90 |" in part
    assert "k21, k22" in part and "hysteresis" in part
    assert "of the size of the tracking error for Proposed (94 %)" in part and "stays small" not in part
    tab = pd.concat([tab, tab.assign(scheme="hosm-nftsm", label="HOSM+NFTSM", obs_angle_err_rms_deg=0.44,
                                     rmse_angle_deg=49.9)], ignore_index=True)
    md = record.summary_markdown({"run": "r", "schemes": ["proposed", "hosm-nftsm"]}, tab, {}, "completed")
    assert "It stays small for HOSM+NFTSM (0.44 deg)." in md
    assert "## Why the observer errors" not in record.summary_markdown({"run": "r"}, None, {}, "stopped")
