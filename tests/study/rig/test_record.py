"""The experiment's live recording reads back with readable names, paired colours, a tracking error and its notes."""

from __future__ import annotations

import math

import numpy as np
import pyarrow as pa
from rerun.blueprint.components import Corner2D, PanelState
from rerun.chunk import RrdReader
from rerun.components import AggregationPolicy

import softsmc
from study import rrd
from study.rig import record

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


def _static(path, entity, component):
    out = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == entity and chunk.is_static:
            batch = chunk.to_record_batch()
            if component in batch.schema.names:
                out += [x for row in batch.column(component).to_pylist() for x in (row or [])]
    return out


def _values(path, entity):
    t, v = [], []
    for chunk in RrdReader(path).stream().filter(content=entity, components="Scalars:scalars", is_static=False):
        b = chunk.to_record_batch()
        t.append(b.column("time").cast(pa.int64()).to_numpy())
        v.append(b.column("Scalars:scalars").flatten().to_numpy(zero_copy_only=False))
    t, v = np.concatenate(t), np.concatenate(v)
    return v[np.argsort(t, kind="stable")]


def _blueprint(path, column):
    reader = RrdReader(path)
    (bp,) = reader.blueprints()
    out = []
    for chunk in reader.stream(store=bp):
        batch = chunk.to_record_batch()
        if column in batch.schema.names:
            out += [(chunk.entity_path, x) for row in batch.column(column).to_pylist() for x in (row or [])]
    return out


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
    assert {c for _, c in _blueprint(path, "PlotLegend:corner")} == {Corner2D.RightTop.value}
