"""End-to-end command line: run, the recording read back (entities, names, colours, blueprint), errors on stderr."""

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

from calibration.__main__ import main
from tests import rrdread


@pytest.fixture(scope="module")
def run_dir(session, tmp_path_factory):
    files, _ = session
    out = tmp_path_factory.mktemp("run")
    rc = main(["run", str(files["video"]), str(files["sensor"]), "--out", str(out),
               "--branches", "--sync", "xcorr", "--every", "10"])
    assert rc == 0
    return out


def test_run_writes_everything(run_dir, capsys):
    for name in ("angles.csv", "angles.csv.json", "calibration.json", "report.txt", "fit.png", "calibration.rrd"):
        assert (run_dir / name).stat().st_size > 0
    # nothing hidden but the ownership manifest, no leftover partial siblings
    assert [p.name for p in run_dir.glob(".*")] == [".softsmc-manifest.json"]
    assert not list(run_dir.parent.glob(f".{run_dir.name}.*"))
    manifest = json.loads((run_dir / ".softsmc-manifest.json").read_text())
    assert manifest["tool"] == "softsmc" and manifest["command"].startswith("python -m calibration run")
    assert sorted(manifest["files"]) == sorted(p.name for p in run_dir.iterdir() if not p.name.startswith("."))
    d = json.loads((run_dir / "calibration.json").read_text())
    assert d["kind"] == "branches" and d["sources"]["video"].endswith("video.avi")
    assert abs(d["sync"]["offset_s"] + 0.837) < 0.015






_series, _static, _blueprint = rrdread.series, rrdread.static_values, rrdread.blueprint_values


def test_recording_matches_csv_within_the_video_span(run_dir, session):
    path = run_dir / "calibration.rrd"
    angles = pd.read_csv(run_dir / "angles.csv")
    ok = angles["angle_deg"].notna()
    t0, t1 = angles["t_s"].iat[0], angles["t_s"].iat[-1]
    assert np.array_equal(_series(path, "series/before_sync/angle_deg")[1], angles.loc[ok, "angle_deg"].to_numpy())
    sensor = pd.read_csv(session[0]["sensor"])
    inside = (sensor["t_s"] >= t0) & (sensor["t_s"] <= t1)
    assert np.array_equal(_series(path, "series/before_sync/volts")[1], sensor.loc[inside, "volts"].to_numpy())


def test_recording_opens_on_the_first_frame(run_dir):
    """Nothing on the timeline before the first video frame (the viewer opens at the earliest time)."""
    from rerun.chunk import RrdReader
    path = run_dir / "calibration.rrd"
    t0 = pd.read_csv(run_dir / "angles.csv")["t_s"].iat[0]
    first = {}
    for ch in RrdReader(path).stream():
        if ch.is_static:
            continue
        b = ch.to_record_batch()
        if "time" in b.schema.names:
            tt = min(b.column("time").cast(pa.int64()).to_pylist()) / 1e9
            first[ch.entity_path] = min(first.get(ch.entity_path, tt), tt)
    assert min(first.values()) == pytest.approx(t0, abs=1e-9)
    assert first["/video/frame"] == pytest.approx(t0, abs=1e-9)
    # the sync offset (-0.837 s) maps the first sensor samples before the first frame: they were left out
    assert first["/series/after_sync/angle_from_volts"] >= t0


def test_before_and_after_sync_differ_by_the_clock_offset(run_dir, session):
    """The same model(volts) samples, on the sensor clock and on the camera clock: shifted by the offset."""
    from calibration.model import VoltageToAngle
    path = run_dir / "calibration.rrd"
    cal = VoltageToAngle.load(run_dir / "calibration.json")
    sensor = pd.read_csv(session[0]["sensor"])
    tb, vb = _series(path, "series/before_sync/angle_from_volts")
    ta, va = _series(path, "series/after_sync/angle_from_volts")
    lo, hi = cal.valid_volts
    with_v = sensor[(sensor["volts"] >= lo) & (sensor["volts"] <= hi)]
    # before: raw sensor clock, the fit's angle of each sample
    row = with_v.set_index("t_s").loc[tb[len(tb) // 2], "volts"]
    assert vb[len(tb) // 2] == pytest.approx(cal(float(row)), abs=1e-9)
    # after: t_camera = offset + (1 + drift) t_sensor, the same values
    off, drift = cal.sync["offset_s"], cal.sync["drift"]
    mapped = off + (1 + drift) * with_v["t_s"].to_numpy()
    keep = (mapped >= ta[0] - 1e-9) & (mapped <= ta[-1] + 1e-9)
    np.testing.assert_allclose(ta, mapped[keep], atol=1e-9)
    np.testing.assert_allclose(va, [cal(float(v)) for v in with_v["volts"].to_numpy()[keep]], atol=1e-9)
    assert abs(off + 0.837) < 0.015   # what the before/after plots show as a shift


def test_recording_series_are_named_and_readable_on_dark(run_dir):
    from calibration.recording import RESIDUALS, SERIES
    path = run_dir / "calibration.rrd"
    for ent, (name, rgb) in {**SERIES, **RESIDUALS}.items():
        kind = "SeriesPoints" if ent in RESIDUALS else "SeriesLines"
        assert _static(path, "/" + ent, f"{kind}:names") == [name], ent
        (rgba,) = _static(path, "/" + ent, f"{kind}:colors")
        assert rgba == (rgb[0] << 24 | rgb[1] << 16 | rgb[2] << 8 | 0xFF), ent
        # relative luminance (sRGB, WCAG) well above the viewer's near-black background (about 0.005)
        lin = [(c / 255 / 12.92) if c <= 10 else ((c / 255 + 0.055) / 1.055) ** 2.4 for c in rgb]
        assert 0.2126 * lin[0] + 0.7152 * lin[1] + 0.0722 * lin[2] > 0.15, ent
    # inflate and deflate are told apart by colour and named
    names = [n for n, _ in RESIDUALS.values()]
    assert "inflating" in names[0] and "deflating" in names[1]
    assert len({c for _, c in RESIDUALS.values()}) == 2
    # residuals: one point per paired frame, measured minus fitted
    d = json.loads((run_dir / "calibration.json").read_text())
    n = sum(len(_series(path, e)[1]) for e in RESIDUALS)
    assert n == d["stats"]["n_points"]
    res = np.concatenate([_series(path, e)[1] for e in RESIDUALS])
    assert np.sqrt(np.mean(res ** 2)) == pytest.approx(d["stats"]["rmse_deg"], rel=1e-9)


def test_recording_fit_plot_is_an_image(run_dir):
    shapes = _static(run_dir / "calibration.rrd", "/fit/plot", "Image:format")
    assert shapes, "no fit plot image"
    fmt = shapes[0]
    assert (fmt["width"], fmt["height"]) == (900, 820)


def test_fit_figure_names_every_series_in_dark_colours(run_dir, session):
    from matplotlib.colors import to_hex

    from calibration.files import read_angles_csv, read_sensor_csv
    from calibration.fit import FitSettings
    from calibration.pipeline import fit_tables
    from calibration.report import FIT_COLORS, fit_figure
    from calibration.sync import SyncSettings
    run = fit_tables(read_angles_csv(run_dir / "angles.csv"), read_sensor_csv(session[0]["sensor"]),
                     FitSettings(branches=True), SyncSettings(method="xcorr"))
    fig = fit_figure(run.fit, dark=True)
    ax = fig.axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    m = run.fit.model
    assert labels == ["inflating (measured)", "deflating (measured)", f"single curve (degree {m.degree})",
                      f"inflate branch (degree {len(m.branches['inflate']) - 1})",
                      f"deflate branch (degree {len(m.branches['deflate']) - 1})"]
    c = FIT_COLORS["dark"]
    colours = [to_hex(ln.get_color()).upper() for ln in ax.get_lines()]
    assert colours == [c["inflate"], c["deflate"], c["curve"], c["inflate_fit"], c["deflate_fit"]]
    assert to_hex(ax.get_facecolor()).upper() == c["face"]
    assert fig.axes[1].get_ylabel() == "residual (deg)"
    import matplotlib.pyplot as plt
    plt.close(fig)




def test_recording_blueprint(run_dir):
    from rerun.blueprint.components import LinkAxis, PanelState, PlayState
    path = run_dir / "calibration.rrd"
    assert sorted(_blueprint(path, "ContainerBlueprint:display_name")) == ["Fit", "Sync", "Volts"]
    views = _blueprint(path, "ViewBlueprint:display_name")
    assert "Report" in views and "fit: angle vs volts" in views
    assert {"before sync: angle (deg)", "after sync: angle (deg)"} <= set(views)
    # every time plot on one linked x axis (before/after sync line up), legends named
    kinds = _blueprint(path, "ViewBlueprint:class_identifier")
    links = _blueprint(path, "TimeAxis:link")
    assert len(links) == kinds.count("TimeSeries") == 5
    assert set(links) == {LinkAxis.LinkToGlobal.value}
    queries = _blueprint(path, "ViewContents:query")
    assert ["series/before_sync/angle_deg", "series/before_sync/angle_from_volts"] in \
        [list(q) for q in [queries[i:i + 2] for i in range(len(queries))]]
    collapsed = PanelState.Collapsed.value
    for panel in ("/blueprint_panel", "/selection_panel"):
        assert _blueprint(path, "PanelBlueprint:state", panel) == [collapsed]
    assert _blueprint(path, "TimePanelBlueprint:state") == [collapsed]
    assert _blueprint(path, "TimePanelBlueprint:play_state") == [PlayState.Paused.value]
    assert _blueprint(path, "TimePanelBlueprint:timeline") == ["time"]


def test_cli_error_no_traceback(tmp_path):
    bad = tmp_path / "broken.avi"
    bad.write_bytes(b"\0" * 100)
    r = subprocess.run([sys.executable, "-m", "calibration", "angles", str(bad), "--out",
                        str(tmp_path / "a.csv")], capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.startswith("error: ") and "broken.avi" in r.stderr and r.stderr.count("\n") == 1
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "a.csv").exists()


def test_every_command_has_help(capsys):
    """One subprocess (the user's view), the other commands' --help in this process (no interpreter start-up each)."""
    r = subprocess.run([sys.executable, "-m", "calibration", "camera", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "usage:" in r.stdout
    from calibration.__main__ import main

    for cmd in ("plane", "angles", "fit", "run", "synth", "accuracy"):
        with pytest.raises(SystemExit) as exc:
            main([cmd, "--help"])
        assert exc.value.code == 0 and "usage:" in capsys.readouterr().out
