"""The experiment's live recording reads back with readable names, paired colours, a tracking error and its notes."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from rerun.blueprint.components import Corner2D, PanelState, PlayState
from rerun.chunk import RrdReader
from rerun.components import AggregationPolicy

import softsmc
from study.common import rrd
from study.experiment.rig import record
from study.experiment.rig.record import verify
from tests import rrdread

SCHEMES = ["sto-lsm", "proposed"]


def _rows(n: int = 25):
    for i in range(n):
        t = i * 0.01
        yield {"t": t, "angle": 0.1 * t, "qd": 0.5 * t, "qh1": 0.2 * t, "p_ref": 20e3 + t, "p_meas": 19e3,
               "z": 1.0 + t, "s": -t, "compute_s": 1e-4}


def _write(tmp_path):
    path = tmp_path / "rec.rrd"
    with rrd.recording(path, "softsmc_experiment", "experiment-test", record.blueprint(SCHEMES)) as rec:
        for s in SCHEMES:
            live = record.LiveRecorder(rec, s, chunk_rows=10)
            for row in _rows():
                live.append(row)
            live.close()
    return path








_static = rrdread.static_values


def _values(path, entity):
    return rrdread.series(path, entity)[1]


def _blueprint(path, column):
    return rrdread.blueprint_values(path, column, with_entity=True)


def test_legend_names_are_readable(tmp_path):
    path = _write(tmp_path)
    label = softsmc.get_scheme("sto-lsm").label
    names = {sig: _static(path, record.entity("sto-lsm", sig), "SeriesLines:names") for sig in record.LIVE_SIGNALS}
    assert names["pressure_meas"] == [f"{label} pressure (measured)"]
    assert names["pressure_ref"] == [f"{label} pressure (reference)"]
    assert names["reference"] == ["desired"]
    assert not [n for (n,) in names.values() if "_" in n]  # no raw signal names


def test_paired_signals_have_distinct_colours(tmp_path):
    path = _write(tmp_path)
    for a, b in (("pressure_ref", "pressure_meas"), ("z", "s")):
        ca = _static(path, record.entity("proposed", a), "SeriesLines:colors")
        cb = _static(path, record.entity("proposed", b), "SeriesLines:colors")
        assert ca and cb and ca != cb, (a, b)


def test_tracking_error_is_logged_in_degrees_and_viewed(tmp_path):
    path = _write(tmp_path)
    err = _values(path, record.entity("sto-lsm", "tracking_error"))
    expected = [math.degrees(r["angle"] - r["qd"]) for r in _rows()]
    np.testing.assert_allclose(err, expected)
    names = [n for _, n in _blueprint(path, "ViewBlueprint:display_name")]
    assert any(n.startswith("Tracking error") for n in names), names
    assert max(map(len, names)) <= 32, names


def test_series_aggregate_min_max(tmp_path):
    path = _write(tmp_path)
    for sig in record.LIVE_SIGNALS:
        assert _static(path, record.entity("proposed", sig), "SeriesLines:aggregation_policy") == [
            AggregationPolicy.MinMax.value], sig


def test_notes_say_why_the_twin_does_not_track_and_panels_are_collapsed(tmp_path):
    path = _write(tmp_path)
    (notes,) = set(_static(path, record.NOTES, "TextDocument:text"))
    assert "stiffness" in notes and "--controller-model twin" in notes
    states = dict(_blueprint(path, "PanelBlueprint:state"))
    assert states == {"/blueprint_panel": PanelState.Collapsed.value, "/selection_panel": PanelState.Collapsed.value}
    corners = {c for _, c in _blueprint(path, "PlotLegend:corner")}
    assert Corner2D.RightTop.value in corners and corners <= {c.value for c in Corner2D}  # per plot (issue 23)


# ---------------------------------------------------------------- the run summary (issue 14)
def _latest(out):
    return out / (out / "latest").readlink()


def _experiment(out, *args) -> tuple[int, str]:
    import contextlib
    import io

    from study.__main__ import main

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["experiment", "--rig", "sim", "--out", str(out), *args])
    return code, buf.getvalue()


@pytest.fixture(scope="module")
def completed(tmp_path_factory):
    """A short twin run with the default (paper) controller model: (run folder, console output)."""
    out = tmp_path_factory.mktemp("summary") / "runs"
    code, text = _experiment(out, "--scheme", "sto-lsm,proposed", "--duration", "1.5")
    assert code == 0, text
    return _latest(out), text


def _summary(run) -> str:
    (doc,) = _static(run / "logs" / record.SUMMARY_FILE, record.SUMMARY, "TextDocument:text")
    return doc


def test_summary_rmse_equals_the_analysis_table_beside_the_papers(completed):
    run, _ = completed
    doc = _summary(run)
    tab = pd.read_csv(run / "analysis" / "experiment_rmse.csv")
    assert len(tab) == 2
    for _, r in tab.iterrows():
        ratio = r["rmse_angle_deg"] / r["paper_rmse_angle_deg"]
        row = (f"| {r['label']} | {r['rmse_angle_deg']:.3f} | {r['paper_rmse_angle_deg']:.3f} | {ratio:.1f}x "
               f"| {r['p_ref_max_kpa']:.2f} | 1.5 |")
        assert row in doc, (row, doc)
    paper = pd.read_csv(softsmc.params.data_dir() / "paper" / "experiment_rmse.csv").set_index("scheme")
    assert f"| {paper.loc['proposed', 'rmse_angle_deg']:.3f} |" in doc  # the paper's value, from data/paper
    assert "| STO+LSM | completed | ran for the full duration |" in doc
    assert "controller model: **paper**" in doc and "`sim`" in doc


def test_verdict_in_the_recording_and_on_the_console(completed):
    run, text = completed
    doc = _summary(run)
    (line,) = [ln for ln in doc.splitlines() if ln.startswith("**Verdict.** ")]
    verdict = line.removeprefix("**Verdict.** ")
    assert verdict.startswith("Nothing tracks") and "no elastomer stiffness" in verdict
    assert f"why: {verdict}" in text.splitlines()  # the console ends with the same line
    assert "--controller-model twin" in text and f"rerun {run / 'logs' / record.SUMMARY_FILE}" in text
    assert verify(run / "logs" / record.SUMMARY_FILE) is None  # a closed segment of the run's recording
    (rid,) = {r.recording_id for r in RrdReader(run / "logs" / record.SUMMARY_FILE).recordings()}
    (seg,) = {r.recording_id for r in RrdReader(run / "logs" / "proposed" / "recording.rrd").recordings()}
    assert rid == seg == f"experiment-{run.name}"


def test_summary_is_written_after_a_safety_stop(tmp_path):
    out = tmp_path / "runs"
    code, text = _experiment(out, "--scheme", "proposed,sto-lsm", "--duration", "3", "--controller-model", "twin",
                             "--set", "safety.angle_max=0.1")
    assert code == 1, text
    run = _latest(out)
    doc = _summary(run)
    assert "| Proposed | sensor_out_of_range |" in doc and "STO+LSM |" not in doc.split("## Stop reasons")[1]
    assert "Run STOPPED (Proposed: sensor_out_of_range" in doc and "controller model: **twin**" in doc
    assert [ln for ln in text.splitlines() if ln.startswith("why: Run STOPPED (Proposed: sensor_out_of_range")]


def test_verdict_is_computed_from_the_numbers():
    meta = {"rig": "sim", "controller_model": "paper", "twin_config": {"mechanics": {"stiffness": 0.013, "kp": 6.2e-7}}}
    sums = {"proposed": {"stop_reason": "completed"}, "sto-lsm": {"stop_reason": "completed"}}
    tab = pd.DataFrame({"label": ["STO+LSM", "Proposed"], "rmse_angle_deg": [40.0, 30.0],
                        "still_rmse_deg": [41.0, 41.0], "paper_rmse_angle_deg": [4.0, 3.0],
                        "p_ref_max_kpa": [0.25, 0.5]})
    v = record.verdict(meta, tab, "completed", sums, qd_max=1.0)
    # 0.013 N m/rad x 1 rad / 6.2e-7 N m/Pa = 20968 Pa
    assert v == ("Nothing tracks: angle RMSE 30.0-40.0 deg, about the 41.0 deg of not moving at all (the paper: "
                 "3.0-4.0 deg), because the controller's model (36) has no elastomer stiffness (A3): it commanded at "
                 "most 0.50 kPa where the twin's elastomer needs k_e max q_d / k_p = 21.0 kPa at the trajectory's "
                 "peak; `--controller-model twin` gives the controller that stiffness.")
    tab["rmse_angle_deg"] = [8.0, 6.1]  # 2.0x and 2.03x the paper's; both well below half of 41 deg
    v = record.verdict({**meta, "controller_model": "twin"}, tab, "completed", sums)
    assert v.startswith("2 of 2 schemes track (STO+LSM, Proposed): angle RMSE 6.1-8.0 deg, 2.0x the paper's; "
                        "the controller models the twin's stiffness")
    tab["rmse_angle_deg"] = [8.0, 20.5]  # 20.5 = half of 41: not tracking
    assert record.verdict(meta, tab, "completed", sums) == (
        "1 of 2 schemes track (STO+LSM): angle RMSE 8.0 deg, 2.0x the paper's; not tracking: Proposed.")
    assert record.verdict(meta, None, "stopped", {"proposed": {"stop_reason": "rig_error", "stop_meaning": "x"}}) == (
        "Run STOPPED (Proposed: rig_error, x); RMSE over the logged part only. No scheme logged any data, so there "
        "is nothing to compare with the paper.")


def test_blueprint_opens_on_the_summary_with_the_cursor_at_the_end(tmp_path):
    path = _write(tmp_path)
    # "following": the cursor at the end of the run, not over the t = 0 transients (issue 23)
    assert _blueprint(path, "TimePanelBlueprint:play_state") == [("/time_panel", PlayState.Following.value)]
    views = {e: n for e, n in _blueprint(path, "ViewBlueprint:display_name")}
    (tabs,) = [e for e, _ in _blueprint(path, "ContainerBlueprint:active_tab")]
    (active,) = [a for e, a in _blueprint(path, "ContainerBlueprint:active_tab") if e == tabs]
    assert views["/" + active.lstrip("/")] == "Summary"
    tabs = [str(c.name) for c in record.blueprint(SCHEMES).root_container.contents]
    assert tabs[0] == "Summary" and tabs[-1] == "Read me" and "Tracking error (deg)" in tabs
