"""The Rerun recording holds exactly the parquet values, verifies, and carries its blueprint."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import rerun.blueprint as rrb
from rerun.blueprint.components import Corner2D, PanelState, PlayState
from rerun.chunk import RrdReader
from rerun.components import AggregationPolicy

import softsmc
from study.common import rrd
from study.common.io import read_parquet
from study.common.rrd import to_ns
from study.simulation import ablations, recording, tables
from tests import rrdread


def _series(path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """entity -> (time ns, values) of every temporal Scalars chunk of the recording."""
    parts = defaultdict(list)
    for chunk in RrdReader(path).stream():
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        if "Scalars:scalars" not in batch.schema.names:
            continue
        t = batch.column("time").cast(pa.int64()).to_numpy()
        v = batch.column("Scalars:scalars").flatten().to_numpy(zero_copy_only=False)
        assert len(v) == len(t)  # one scalar per row
        parts[chunk.entity_path].append((t, v))
    out = {}
    for ent, chunks in parts.items():
        t = np.concatenate([c[0] for c in chunks])
        v = np.concatenate([c[1] for c in chunks])
        order = np.argsort(t, kind="stable")
        out[ent] = (t[order], v[order])
    return out


def _runs(out, cfg):
    """Every run of the study (the paper's schemes, then the ablations): name -> (table, root entity)."""
    schemes, abl = list(cfg.schemes), recording.ablation_order(ablations.names(cfg))
    out_runs = {}
    for s in schemes:
        out_runs[s] = (read_parquet(out / "runs" / f"{s}.parquet")[0], recording.scheme_root(schemes, s))
    for a in abl:
        out_runs[a] = (read_parquet(out / "runs" / f"{a}.parquet")[0], recording.ablation_root(abl, a))
    return out_runs


def _assert_envelope(t_rec, v_rec, t_tab, v_tab, what):
    """A decimated series: the table's own samples, its extremes and its ends, at most 2 per bucket plus a few."""
    t_tab_ns = to_ns(t_tab)
    idx = np.searchsorted(t_tab_ns, t_rec)
    assert np.all(idx < len(t_tab_ns)) and np.array_equal(t_tab_ns[idx], t_rec), what  # recorded times are rows
    np.testing.assert_array_equal(v_rec, v_tab[idx], err_msg=what)  # the rows' own values (NaN == NaN)
    assert t_rec[0] == t_tab_ns[0] and t_rec[-1] == t_tab_ns[-1], what
    finite = v_tab[np.isfinite(v_tab)]
    if len(finite):
        assert np.nanmax(v_rec) == finite.max() and np.nanmin(v_rec) == finite.min(), what


def test_every_run_table_column_of_every_run_is_in_the_recording(reduced):
    """Priority of issue 23: the recording is the whole run. Every signal column of every run table (the
    five schemes and the ablations) is in the .rrd: figure signals at every sample, the rest as the exact
    envelope of the table, the reference once under 0_desired, absent signals nowhere."""
    out, cfg, _ = reduced
    series = _series(out / "recordings" / "simulation.rrd")
    runs = _runs(out, cfg)
    assert len(runs) == len(cfg.schemes) + len(ablations.names(cfg)) and len(ablations.names(cfg)) >= 1
    first = runs[recording.paper_order(list(cfg.schemes))[0]][0]
    expected, checked = set(), 0
    for name, (df, root) in runs.items():
        spec = softsmc.get_scheme(name)
        t_ns = to_ns(df["t"].to_numpy())
        paper_scheme = name in cfg.schemes
        for col in df.columns:
            if col in recording.NOT_SIGNALS:
                continue
            checked += 1
            values = df[col].to_numpy()
            if col in recording.REFERENCE:
                leaf, factor, full = recording.REFERENCE[col]
                np.testing.assert_array_equal(values, first[col].to_numpy())  # the same in every run: logged once
                t, v = series[f"{recording.DESIRED}/{leaf}"]
                if full:
                    np.testing.assert_array_equal(t, t_ns)
                    np.testing.assert_array_equal(v, values * factor)
                else:
                    _assert_envelope(t, v, df["t"].to_numpy(), values * factor, (name, col))
                continue
            assert col in recording.leaves(), f"run-table column {col!r} has no entity in the recording"
            leaf, factor = recording.leaves()[col]
            ent = f"{root}/{leaf}"
            if col in spec.absent:
                assert np.isnan(values).all() and ent not in series, (name, col)
                continue
            expected.add(ent)
            t, v = series[ent]
            if paper_scheme and col in recording.LOGGED:
                np.testing.assert_array_equal(t, t_ns)
                np.testing.assert_array_equal(v, values * factor)
            else:
                _assert_envelope(t, v, df["t"].to_numpy(), values * factor, (name, col))
                assert len(t) <= 2 * len(t_ns) / recording.decimation(df) + 8, (name, col)
        for leaf in recording.observer_errors(name):
            est, true, factor = recording.OBSERVER_ERRORS[leaf]
            ent = f"{root}/{leaf}"
            expected.add(ent)
            t, v = series[ent]
            _assert_envelope(t, v, df["t"].to_numpy(), (df[est].to_numpy() - df[true].to_numpy()) * factor, ent)
    assert checked == sum(len(df.columns) - 2 for df, _ in runs.values())
    expected |= {f"{recording.DESIRED}/{leaf}" for leaf, _, _ in recording.REFERENCE.values()}
    markers = {recording.marker(list(cfg.schemes), s, paper) for s in cfg.schemes for paper in (False, True)}
    assert set(series) - markers == expected


def test_envelope_keeps_extremes_ends_and_gaps():
    v = np.array([0.0, 5.0, 1.0, 2.0, -3.0, 4.0, 7.0, np.nan, 1.0, 6.0, 2.0, 3.0, 9.0])
    # buckets of 3: [0 5 1] [2 -3 4] [7 nan 1] [6 2 3] [9]: min and max of each, the first NaN, both ends
    np.testing.assert_array_equal(rrd.envelope(v, 3), [0, 1, 4, 5, 6, 7, 8, 9, 10, 12])
    np.testing.assert_array_equal(rrd.envelope(v, 1), np.arange(len(v)))
    np.testing.assert_array_equal(rrd.envelope(v[:5], 3), np.arange(5))  # too short to decimate


def test_every_view_shows_only_logged_entities(reduced):
    """No plot of the blueprint (Observer, Adaptation, Control, Ablations included) names an entity that the
    file does not hold, and the new tabs hold what the issue asks for."""
    out, cfg, _ = reduced
    path = out / "recordings" / "simulation.rrd"
    logged = set(_series(path))
    contents = _blueprint_values(path, "ViewContents:query")
    shown = {q.removeprefix("+ ").strip() for q in contents}
    # a reaching-time marker exists only where the time lies within the run (A6; the paper's t_r)
    shown = {e for e in shown if not e.endswith(("/" + recording.MARKER, "/" + recording.PAPER_MARKER))}
    assert shown and shown <= logged | {"$origin/**"}, sorted(shown - logged)
    bp = recording.blueprint(list(cfg.schemes), 2.0, ablations=ablations.names(cfg))
    tabs = {str(t.name): t for t in bp.root_container.contents}
    assert list(tabs)[0] == "Verdict" and {"Observer", "Adaptation", "Control", "Ablations"} <= set(tabs)

    def paths(item):
        if isinstance(item, rrb.TimeSeriesView):
            return [str(c) for c in item.contents]
        return [p for c in getattr(item, "contents", []) for p in paths(c)]

    schemes = list(cfg.schemes)
    obs = paths(tabs["Observer"])
    for s in schemes:
        if "qh3" not in softsmc.get_scheme(s).absent:
            assert recording.entity(schemes, s, "qh3") in obs and recording.entity(schemes, s, "d1") in obs
        assert recording.entity(schemes, s, "obs_err_q_deg") in obs
    adapt = paths(tabs["Adaptation"])
    assert {recording.entity(schemes, "proposed", "z"), recording.entity(schemes, "proposed", "k_p2")} <= set(adapt)
    assert any("/ablations/" in p for p in paths(tabs["Ablations"]))


def test_units_are_the_papers_kpa_and_degrees(reduced):
    out, cfg, _ = reduced
    series = _series(out / "recordings" / "simulation.rrd")
    for s in cfg.schemes:
        root = recording.scheme_root(list(cfg.schemes), s)
        df, _ = read_parquet(out / "runs" / f"{s}.parquet")
        p = series[f"{root}/p_kPa"][1]
        assert np.nanmax(np.abs(p)) < 1000.0  # kPa: the actuator stays below 1 MPa
        np.testing.assert_allclose(p, df["p"].to_numpy() / 1e3)
        assert f"{root}/p" not in series and f"{root}/err_q" not in series
        np.testing.assert_allclose(series[f"{root}/err_q_deg"][1], np.degrees(df["err_q"].to_numpy()))
        np.testing.assert_allclose(series[f"{root}/err_qdot_deg_s"][1], np.degrees(df["err_qdot"].to_numpy()))


def test_reference_is_logged_once_as_desired(reduced):
    out, cfg, _ = reduced
    path = out / "recordings" / "simulation.rrd"
    series = _series(path)
    assert sorted(e for e in series if "desired" in e) == ["/simulation/0_desired/q_rad",
                                                          "/simulation/0_desired/qd_ddot_rad_s2",
                                                          "/simulation/0_desired/qdot_deg_s"]
    assert not [e for e in series if e.rsplit("/", 1)[1] in ("qd", "qd_dot", "qd_ddot", "d1")]
    assert _static_text(path, "/simulation/0_desired/q_rad", "SeriesLines:names") == ["desired"]
    assert not [e for e in series if "reference" in e.rsplit("/", 1)[1] and "reaching" not in e]


def test_every_series_aggregates_min_max(reduced):
    out, _, _ = reduced
    path = out / "recordings" / "simulation.rrd"
    minmax = AggregationPolicy.MinMax.value
    policy = rrdread.static_by_entity(path, "SeriesLines:aggregation_policy")
    for ent in _series(path):
        if ent.endswith(("/" + recording.MARKER, "/" + recording.PAPER_MARKER)):
            continue  # a single point
        assert policy.get(ent) == [minmax], ent


def test_entities_follow_table1_order(reduced):
    out, cfg, _ = reduced
    series = _series(out / "recordings" / "simulation.rrd")
    roots = sorted({e.split("/")[2] for e in series if not e.startswith(recording.ABLATIONS + "/")},
                   key=lambda r: int(r.split("_", 1)[0]))
    abl = sorted({e.split("/")[3] for e in series if e.startswith(recording.ABLATIONS + "/")},
                 key=lambda r: int(r.split("_", 1)[0]))
    assert abl == [f"{i}_{a}" for i, a in enumerate(ablations.names(cfg), 1)]
    assert roots == ["0_desired"] + [f"{i}_{s}" for i, s in enumerate(softsmc.scheme_names(), 1)
                                     if s in cfg.schemes]
    assert [r.split("_", 1)[1] for r in roots[1:]] == [s for s in softsmc.scheme_names() if s in cfg.schemes]


def test_rrd_verify_passes(reduced):
    out, _, _ = reduced
    exe = Path(sys.executable).with_name("rerun")
    if not exe.exists():
        exe = shutil.which("rerun")
    if exe is None:
        pytest.skip("rerun CLI not found")
    proc = subprocess.run([str(exe), "rrd", "verify", str(out / "recordings" / "simulation.rrd")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr




_static_text, _blueprint_values = rrdread.static_values, rrdread.blueprint_values


def test_table2_document_and_config_property(reduced):
    out, cfg, _ = reduced
    path = out / "recordings" / "simulation.rrd"
    (doc,) = _static_text(path, "/simulation/table2", "TextDocument:text")
    table = tables.to_markdown(tables.table2_from_dir(out))
    assert table in doc and doc.startswith("# Table 2") and "ours minus paper" in doc
    media = _static_text(path, "/simulation/table2", "TextDocument:media_type")
    assert media == ["text/markdown"]
    (cfg_json,) = _static_text(path, "/__properties/config", "json")
    assert json.loads(cfg_json)["simulation"] == cfg["simulation"]
    (dt,) = _static_text(path, "/__properties/settings", "simulation.dt")
    assert dt == cfg["simulation"]["dt"]


def test_series_are_named_and_coloured_per_scheme(reduced):
    out, cfg, _ = reduced
    path = out / "recordings" / "simulation.rrd"
    for s in cfg.schemes:
        spec = softsmc.get_scheme(s)
        ent = recording.entity(list(cfg.schemes), s, "p")
        assert _static_text(path, ent, "SeriesLines:names") == [spec.label]
        colors = _static_text(path, ent, "SeriesLines:colors")
        rgba = int(spec.color.lstrip("#"), 16) << 8 | 0xFF
        assert colors == [rgba]




def test_blueprint_has_one_view_per_figure(reduced):
    out, _, _ = reduced
    path = out / "recordings" / "simulation.rrd"
    names = (_blueprint_values(path, "ViewBlueprint:display_name")
             + _blueprint_values(path, "ContainerBlueprint:display_name"))
    assert max(map(len, names)) <= 32, names  # short titles: the viewer truncates long ones
    # the figures' units are the paper's (kPa, deg/s); a surface's own unit is rad/s or rad (Fig. 5)
    assert not [n for n in names if "(Pa)" in n or (n.startswith("Fig.") and "rad/s" in n)]
    for s in softsmc.scheme_names():
        spec = softsmc.get_scheme(s)
        assert f"{spec.label} s ({spec.surface_unit})" in names
    for fig in ("Fig. 3", "Fig. 4", "Fig. 5", "Fig. 6", "Fig. 7", "Fig. 8", "Table 2"):
        assert any(n.startswith(fig) for n in names), (fig, names)


def test_blueprint_collapses_panels_pauses_and_moves_legends(reduced):
    out, _, _ = reduced
    path = out / "recordings" / "simulation.rrd"
    collapsed = PanelState.Collapsed.value
    for panel in ("/blueprint_panel", "/selection_panel"):
        assert _blueprint_values(path, "PanelBlueprint:state", panel) == [collapsed], panel
    assert _blueprint_values(path, "TimePanelBlueprint:state") == [collapsed]
    # "following": the cursor sits at the end of the run, not over the t = 0 transients
    assert _blueprint_values(path, "TimePanelBlueprint:play_state") == [PlayState.Following.value]
    corners = _blueprint_values(path, "PlotLegend:corner")
    assert corners and set(corners) <= {c.value for c in recording.LEGEND.values()}
    names = dict(_blueprint_values(path, "ViewBlueprint:display_name", with_entity=True))
    corner = {names[e.rsplit("/", 1)[0]]: c for e, c in _blueprint_values(path, "PlotLegend:corner",
                                                                           with_entity=True)}
    assert corner["Fig. 3a pressure (kPa)"] == recording.LEGEND["pressure"].value
    assert corner["Fig. 6b q - q_d (deg)"] == recording.LEGEND["error"].value == Corner2D.RightBottom.value


def test_insets_hide_their_legends_and_zooms_have_fixed_y_ranges(reduced):
    out, _, _ = reduced
    path = out / "recordings" / "simulation.rrd"
    names = dict(_blueprint_values(path, "ViewBlueprint:display_name", with_entity=True))
    visible = {e.rsplit("/", 1)[0]: v for e, v in _blueprint_values(path, "PlotLegend:visible", with_entity=True)}
    for view, name in names.items():
        if name.endswith(" s") and view in visible:  # a zoom: "..., 0-3.5 s"
            # the Fig. 4 tab is two insets and no full-run plot: its first inset carries the legend
            assert visible[view] is name.startswith("Fig. 4a"), name
    ranges = {e.rsplit("/", 1)[0]: r for e, r in _blueprint_values(path, "ScalarAxis:range", with_entity=True)}
    lay = json.loads(_static_text(path, "/__properties/layout", "json")[0])["y"]
    assert lay  # the 0-3.5 s zooms exist in the 2 s run
    for view, r in ranges.items():
        title = names[view].rsplit(",", 1)[0]
        assert title in lay and list(r) == pytest.approx(lay[title]), names[view]
    assert {names[v].rsplit(",", 1)[0] for v in ranges} == set(lay)


def test_zoom_y_ranges_hold_the_data_with_a_margin(reduced):
    out, cfg, _ = reduced
    runs = {s: read_parquet(out / "runs" / f"{s}.parquet")[0] for s in cfg.schemes}
    lay = recording.layout(runs, 2.0)["y"]
    v = np.concatenate([df["q"].to_numpy() for df in runs.values()] + [runs["proposed"]["qd"].to_numpy()])
    lo, hi = lay["Fig. 6a q (rad)"]
    assert [lo, hi] == list(recording.nice_range(v.min(), v.max())) and lo < v.min() and hi > v.max()


def test_nice_range_ends_past_whole_ticks():
    # the 40-44 s error zoom of Fig. 8 (+-0.95 deg/s): steps of 0.5, ends at +-1 plus half a step
    assert recording.nice_range(-0.953, 0.957) == pytest.approx((-1.25, 1.25))
    assert recording.nice_range(-0.029, 0.324) == pytest.approx((-0.15, 0.45))  # step 0.1
    assert recording.nice_range(-1.92, 21.1) == pytest.approx((-7.5, 27.5))  # step 5: -5..25


# ---------------------------------------------------------------- figure features (issue 14)
def _view_ranges(path) -> dict[str, tuple[float, float]]:
    """View name -> visible time range (s) of every time-series view with an explicit x range."""
    reader = RrdReader(path)
    (bp,) = reader.blueprints()
    names, ranges = {}, {}
    for chunk in reader.stream(store=bp):
        batch = chunk.to_record_batch()
        ent = chunk.entity_path
        if "ViewBlueprint:display_name" in batch.schema.names:
            names[ent] = batch.column("ViewBlueprint:display_name").to_pylist()[0][0]
        if "TimeAxis:view_range" in batch.schema.names:
            (r,) = batch.column("TimeAxis:view_range").to_pylist()[0]
            ranges[ent.rsplit("/", 1)[0]] = (r["start"] / 1e9, r["end"] / 1e9)  # absolute boundaries, ns
    return {names[e]: ranges[e] for e in ranges if e in names}


def _padded(lo, hi):
    pad = recording.PAD * (hi - lo)
    return pytest.approx((lo - pad, hi + pad), abs=1e-9)


def test_every_plot_shows_the_whole_run_or_a_papers_zoom(reduced):
    out, cfg, _ = reduced
    t_end = max(float(read_parquet(out / "runs" / f"{s}.parquet")[0]["t"].iloc[-1]) for s in cfg.schemes)
    assert t_end == pytest.approx(cfg["simulation"]["T"], abs=0.01)  # the last sample, no diverged run
    ranges = _view_ranges(out / "recordings" / "simulation.rrd")
    path = out / "recordings" / "simulation.rrd"
    kinds = dict(_blueprint_values(path, "ViewBlueprint:class_identifier", with_entity=True))
    names = [n for e, n in _blueprint_values(path, "ViewBlueprint:display_name", with_entity=True)
             if kinds[e] == "TimeSeries"]
    assert set(ranges) == set(names)  # every plot has an explicit window
    zooms = {n: r for n, r in ranges.items() if n.endswith(" s")}
    assert ranges["Fig. 3a pressure (kPa)"] == _padded(0.0, t_end)
    # the 2 s reduced run: Figure 5's zoom and the 0-3.5 s insets end at the run's end, 40-44 s insets are absent
    def zoom(prefix):
        (r,) = [r for n, r in zooms.items() if n.startswith(prefix)]
        return r

    assert zoom("Proposed s (rad/s), 0-") == _padded(0.0, min(10.0, t_end))
    assert zoom("Fig. 6a q (rad), 0-") == _padded(0.0, min(3.5, t_end))
    assert zoom("Fig. 4a p (kPa), 0-") == _padded(0.0, min(10.0, t_end))
    assert not [n for n in names if "40-44" in n or "28-35" in n]
    assert set(recording.windows(50.0).values()) >= {(0.0, 10.0), (28.0, 35.0), (0.0, 3.5), (40.0, 44.0)}


def test_zoom_names_follow_the_full_length_windows():
    bp = recording.blueprint(list(softsmc.scheme_names()), 50.0)
    assert recording.tab_names(bp) == ["Verdict", "Fig. 3 pressure", "Fig. 4 insets", "Fig. 5 surfaces",
                                       "Fig. 5 0-10 s", "Fig. 6 position", "Fig. 7 HOSM+FTSM", "Fig. 8 velocity",
                                       "Observer", "Adaptation", "Control", "Table 2"]
    with_ablations = recording.blueprint(list(softsmc.scheme_names()), 50.0, ablations=softsmc.ablation_names())
    assert recording.tab_names(with_ablations)[-2:] == ["Ablations", "Table 2"]
    fig6 = bp.root_container.contents[5]
    assert [[v.name for v in row.contents] for row in fig6.contents] == [
        ["Fig. 6a angle q (rad)", "Fig. 6a q (rad), 0-3.5 s"], ["Fig. 6b q - q_d (deg)", "Fig. 6b (deg), 40-44 s"]]
    fig5 = bp.root_container.contents[3]
    assert len(fig5.contents) == 6 and isinstance(fig5.contents[-1], rrb.TextDocumentView)  # no empty sixth cell


def test_reaching_markers_sit_at_table2s_reaching_times(reduced):
    out, cfg, _ = reduced
    path = out / "recordings" / "simulation.rrd"
    series = _series(path)
    t2 = tables.table2_from_dir(out).set_index("scheme")
    schemes = list(cfg.schemes)
    seen = 0
    for s in schemes:
        tr = float(t2.loc[s, "reaching_time_s"])
        ent = recording.marker(schemes, s)
        if not np.isfinite(tr):
            assert ent not in series, s
            continue
        seen += 1
        t, v = series[ent]
        df, _ = read_parquet(out / "runs" / f"{s}.parquet")
        np.testing.assert_array_equal(t, to_ns([tr]))
        (i,) = np.flatnonzero(df["t"].to_numpy() == tr)
        assert v[0] == df["s"].to_numpy()[i]  # on the surface, at that sample
        assert _static_text(path, ent, "SeriesPoints:names") == [f"{softsmc.get_scheme(s).label} t_r = {tr:.3g} s"]
        assert f"| {softsmc.get_scheme(s).label} | {tr:.3g} |" in _static_text(path, recording.FIG5_NOTES,
                                                                               "TextDocument:text")[0]
    assert seen >= 2  # the reduced run reaches on most surfaces


def test_fig5_views_show_the_markers(reduced):
    out, cfg, _ = reduced
    schemes = recording.paper_order(list(cfg.schemes))
    bp = recording.blueprint(schemes, 2.0)
    full, zoom = bp.root_container.contents[3], bp.root_container.contents[4]
    for grid in (full, zoom):
        views = grid.contents[:-1]
        assert [v.name.split(" s")[0] for v in views] == [softsmc.get_scheme(s).label for s in schemes]


def test_paper_reaching_times_are_marked_on_our_surfaces(reduced):
    out, cfg, _ = reduced
    path = out / "recordings" / "simulation.rrd"
    series = _series(path)
    schemes = list(cfg.schemes)
    paper = read_csv_paper()
    (note,) = _static_text(path, recording.FIG5_NOTES, "TextDocument:text")
    for s in schemes:
        tp = paper[s]
        ent = recording.marker(schemes, s, paper=True)
        df, _ = read_parquet(out / "runs" / f"{s}.parquet")
        if tp > df["t"].iloc[-1]:  # the paper's t_r lies beyond the 2 s run: no marker
            assert ent not in series, s
            continue
        t, v = series[ent]
        np.testing.assert_array_equal(t, to_ns([tp]))
        i = int(np.searchsorted(df["t"].to_numpy(), tp))
        assert v[0] == df["s"].to_numpy()[i]
        label = softsmc.get_scheme(s).label
        assert _static_text(path, ent, "SeriesPoints:names") == [f"{label} t_r = {tp:.3g} s (paper)"]
    for s in schemes:
        assert f"| {tp_fmt(paper[s])} | {softsmc.get_scheme(s).surface_unit} |" in note


def read_csv_paper() -> dict[str, float]:
    """The paper's t_r of Table 2, read from the package's data (not from the recording)."""
    import pandas as pd

    from softsmc.params import data_dir

    t = pd.read_csv(data_dir() / "paper" / "table2.csv")
    return dict(zip(t["scheme"], t["reaching_time_s"].astype(float), strict=True))


def tp_fmt(x: float) -> str:
    return f"{x:.3g}"


def test_verdict_tab_is_the_reports_claims_errata_and_assumptions(reduced):
    out, cfg, _ = reduced
    path = out / "recordings" / "simulation.rrd"
    (doc,) = _static_text(path, recording.VERDICT, "TextDocument:text")
    report_md = (out / "report.md").read_text()

    def section(md, head):
        part = md.split(f"## {head}", 1)[1]
        return [ln for ln in part.split("\n## ", 1)[0].splitlines() if ln.startswith("|")]

    claims = section(report_md, "The paper's claims")
    assert len(claims) >= 3 and all(ln in doc for ln in claims)  # every claim row, verbatim
    held = sum(1 for ln in claims[2:] if "| yes |" in ln)
    assert f"**{held} of {len(claims) - 2} claims hold.**" in doc
    for head, ours in (("Errata used", "Errata in force"), ("Assumptions used", "Assumptions in force")):
        rows = section(report_md, head)
        assert rows and rows == section(doc, ours), head
    assert tables.to_markdown(tables.table2_from_dir(out)).strip() in doc
    t2 = tables.table2_from_dir(out).set_index("scheme")
    ftsm = t2.loc["hosm-ftsm"]
    (fig7,) = _static_text(path, f"{recording.NOTES}/fig7", "TextDocument:text")
    assert f"{ftsm['rmse_angle_deg']:.3g} deg" in fig7 and f"{ftsm['rmse_angle_deg_paper']:.3g} deg" in fig7
    holds = "| yes |" in [ln for ln in claims if "HOSM+FTSM's singularity" in ln][0]
    assert ("not reproduced" in fig7) is (not holds)
    assert "leaves HOSM+FTSM out" in _static_text(path, f"{recording.NOTES}/fig8", "TextDocument:text")[0]
    view_names = _blueprint_values(path, "ViewBlueprint:display_name")
    assert {"Fig. 3 note", "Fig. 7 note", "Fig. 8 note", "Observer note", "Ablation table"} <= set(view_names)


def test_fig5_note_says_which_markers_lie_beyond_the_zoom():
    import math

    cfg = type("C", (), {"__getitem__": lambda self, k: {"reaching_tol": 0.05, "reaching": "relative"}})()
    note = recording.fig5_notes(["sto-lsm", "proposed"], {"sto-lsm": 24.2, "proposed": 0.38}, cfg,
                                {"sto-lsm": 2.74, "proposed": math.nan}, 50.0)
    assert "| STO+LSM | 24.2 | 2.74 | rad/s |" in note and "| Proposed | 0.38 | n/a | rad/s |" in note
    assert "without a marker there: STO+LSM (t_r = 24.2 s); the whole-run tab" in note
    assert "Beyond" not in recording.fig5_notes(["proposed"], {"proposed": 0.38}, cfg, {}, 50.0)


# ---------------------------------------------------------------- determinism (issue 23)
def _rewrite(out, cfg, path):
    """The recording written again from the study's files alone (what the pipeline passed it)."""
    runs = {s: read_parquet(out / "runs" / f"{s}.parquet")[0] for s in cfg.schemes}
    abl = {a: read_parquet(out / "runs" / f"{a}.parquet")[0] for a in ablations.names(cfg)}
    md = out / ablations.MD
    return recording.write(path, runs, tables.table2_from_dir(out), cfg, ablation_runs=abl,
                           effects=tables.read_effects(out), ablation_md=md.read_text() if md.is_file() else None)


def test_same_inputs_give_the_same_recording(reduced, tmp_path):
    """Two writes of the same inputs decode to the same content (every entity, component, value and blueprint
    id; rerun mints chunk and row ids, TUIDs with a wall-clock part, and the blueprint store id itself, so the
    bytes differ there, study.common.rrd); the ids that can be derived from the run are."""
    out, cfg, _ = reduced
    a = _rewrite(out, cfg, tmp_path / "a.rrd")
    b = _rewrite(out, cfg, tmp_path / "b.rrd")
    ca = rrdread.content(a)
    assert ca == rrdread.content(b)
    assert ca == rrdread.content(out / "recordings" / "simulation.rrd")  # and the pipeline's own file
    (rec,) = RrdReader(a).recordings()
    assert rec.recording_id == recording.recording_id(cfg) == RrdReader(b).recordings()[0].recording_id
    assert rec.recording_id.startswith("softsmc-simulation-")
    names = {n for chunk in ca for n in chunk[3]}
    assert "log_time" not in names and "RecordingInfo:start_time" not in names  # no wall clock in the content
    views = sorted(e for _, e, *_ in ca if e.startswith("/view/"))
    assert views and views == sorted(e for _, e, *_ in rrdread.content(b) if e.startswith("/view/"))


def test_recording_id_follows_the_inputs(reduced):
    _, cfg, _ = reduced
    other = cfg.with_(sets=["simulation.T=1.0"])
    assert recording.recording_id(cfg) == recording.recording_id(cfg.with_())
    assert recording.recording_id(other) != recording.recording_id(cfg)


def test_tab_notes_follow_the_claims_and_the_plant():
    import pandas as pd

    t2 = pd.DataFrame({"scheme": ["hosm-ftsm"], "rmse_angle_deg": [30.0], "rmse_angle_deg_paper": [26.4],
                       "rmse_velocity_deg_s": [300.0], "rmse_velocity_deg_s_paper": [327.4]})
    claim = "HOSM+FTSM's singularity gives by far the largest RMSE (26.4 deg, 327.4 deg/s)"
    plain = {"plant": {"stiffness": 0.0, "damping": 0.0}}
    held = recording.tab_notes(t2, [(claim, True, "")], plain)
    assert "the oscillation is reproduced" in held["fig3"] and held["fig3"] == held["fig7"]
    assert "30 deg, 300 deg/s" in held["fig7"] and "26.4 deg, 327 deg/s" in held["fig7"]
    assert "**not reproduced**" in recording.tab_notes(t2, [(claim, False, "")], plain)["fig7"]
    assert "the lumped disturbance is d1," in held["observer"]
    stiff = recording.tab_notes(t2, [(claim, True, "")], {"plant": {"stiffness": 0.02, "damping": 0.0}})
    assert "d1 plus that mismatch" in stiff["observer"]
