"""Screenshots of the recordings with the real viewer under Xvfb (skipped where it cannot run)."""

from __future__ import annotations

import numpy as np
import pytest
import rerun as rr
import rerun.blueprint as rrb

import softsmc
from study import screenshots
from study.common import rrd
from study.simulation import recording

SKIP = screenshots.unavailable()
needs_viewer = pytest.mark.skipif(SKIP is not None, reason=f"no viewer here: {SKIP}")
SIZE = (640, 400)


#: three constant lines (colour -> value) on a fixed [0, 1] y axis: their pixel rows must follow the values
LEVELS = {"#ff8000": 0.8, "#00c8ff": 0.5, "#ff40ff": 0.2}


def _tiny(tmp_path) -> screenshots.Target:
    """A two-tab recording: three constant lines on a fixed y range in a plot, and a markdown note."""
    path = tmp_path / "tiny.rrd"

    def bp():
        plot = rrb.TimeSeriesView(name="levels", origin="/tiny", contents=["/tiny/**"],
                                  axis_y=rrb.ScalarAxis(range=(0.0, 1.0)), plot_legend=rrb.PlotLegend(visible=False))
        return rrb.Blueprint(rrb.Tabs(plot, rrb.TextDocumentView(name="Note (md)", origin="/note")),
                             rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                             rrb.TimePanel(state="collapsed", play_state="paused"))

    with rrd.recording(path, "softsmc-screenshot-test", "tiny", bp()) as rec:
        t = np.linspace(0.0, 4.0, 400)
        for i, (color, level) in enumerate(LEVELS.items()):
            rrd.send_series(rec, f"/tiny/level{i}", t, np.full_like(t, level), name=f"level {level}", color=color,
                            width=3.0)
        rec.log("/note", rr.TextDocument("# A note\n\nwith **text**", media_type=rr.MediaType.MARKDOWN),
                static=True)
    return screenshots.Target("tiny", (path,), "softsmc-screenshot-test", bp)


def test_same_image_tolerates_nothing_visible():
    from PIL import Image

    a = Image.fromarray(np.zeros((100, 200, 3), dtype=np.uint8))
    b = np.zeros((100, 200, 3), dtype=np.uint8)
    b[0, 0] = 255  # one pixel of 20 000: 5e-5, within SAME_FRACTION
    assert screenshots.same_image(a, Image.fromarray(b))
    b[40:50, 40:60] = 200  # a curve drawn elsewhere: 1 % of the pixels
    assert not screenshots.same_image(a, Image.fromarray(b))
    assert not screenshots.same_image(a, Image.fromarray(np.zeros((100, 201, 3), dtype=np.uint8)))


def test_a_shot_is_kept_only_when_the_next_agrees(tmp_path, monkeypatch):
    """The settling rule of shoot(), with the viewer's shots replaced by a scripted sequence of images."""
    from PIL import Image

    def img(v):
        return Image.fromarray(np.full((20, 30, 3), v, dtype=np.uint8))

    seq = [img(0), img(90), img(90), img(200)]
    calls = []
    monkeypatch.setattr(screenshots, "_shot", lambda *a: calls.append(1) or seq[len(calls) - 1])
    out = screenshots.shoot(["x.rrd"], tmp_path / "t.rbl", tmp_path / "a.png", (30, 20))
    assert len(calls) == 3 and np.asarray(Image.open(out).convert("RGB"))[0, 0, 0] == 90  # the settled image
    calls.clear()
    seq[:] = [img(0), img(60), img(120), img(180)]
    with pytest.raises(screenshots.StudyError, match="never settled: 4 consecutive shots all differed"):
        screenshots.shoot(["x.rrd"], tmp_path / "t.rbl", tmp_path / "b.png", (30, 20))
    assert not (tmp_path / "b.png").exists()


def test_tab_file_names():
    assert screenshots.slug("Fig. 5 0-10 s") == "fig5_0-10s"
    assert screenshots.slug("Fig. 3 pressure") == "fig3_pressure"
    assert screenshots.slug("Tracking error (deg)") == "tracking_error"
    assert screenshots.slug("Fig. 12 observer error (deg/s)") == "fig12_observer_error"
    names = [screenshots.slug(t) for t in recording.tab_names(recording.blueprint(list(softsmc.scheme_names())))]
    assert len(set(names)) == len(names) == 12  # one distinct file per tab


def test_target_sets_the_active_tab(tmp_path):
    target = _tiny(tmp_path)
    assert target.tabs() == ["levels", "Note (md)"]
    assert [target.blueprint(i).root_container.active_tab for i in (0, 1)] == [0, 1]


def test_bad_arguments_are_one_line_errors(capsys):
    assert screenshots.main(["--only", "simulation,movies", "--out", "unused"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: --only movies: expected any of simulation, experiment, calibration"]
    with pytest.raises(SystemExit) as exc:
        screenshots.main(["--size", "10x10"])
    assert exc.value.code == 2
    assert "--size '10x10': expected WIDTHxHEIGHT, each 200-4000 px" in capsys.readouterr().err


def test_skips_with_a_reason_without_xvfb(monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(screenshots.shutil, "which", lambda name: None)
    assert screenshots.unavailable().startswith("xvfb-run not found (Debian: apt-get install xvfb xauth")
    assert screenshots.main(["--only", "simulation", "--out", str(tmp_path / "img")]) == 0
    assert capsys.readouterr().out.startswith("screenshots skipped: xvfb-run not found")
    assert not (tmp_path / "img").exists()


@needs_viewer
def test_viewer_renders_each_tab_and_the_plot_matches_the_data(tmp_path):
    from PIL import Image

    out = tmp_path / "img"
    target = _tiny(tmp_path)
    # the plot settled (two shots agree); the note in one shot (three viewer runs in all, for the default suite)
    paths = (screenshots.render(target, out, SIZE, tabs=[0], log=lambda *_: None)
             + screenshots.render(target, out, SIZE, tabs=[1], log=lambda *_: None, max_shots=1))
    assert [p.name for p in paths] == ["recording_tiny_levels.png", "recording_tiny_note.png"]
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in paths)  # no temporary files left
    images = [Image.open(p).convert("RGB") for p in paths]
    arrays = [np.asarray(im, dtype=np.int16) for im in images]
    for p, im in zip(paths, arrays, strict=True):
        assert im.shape == (SIZE[1], SIZE[0], 3), p
        assert len(np.unique(im.reshape(-1, 3), axis=0)) > 10, p  # not one colour: text (grey levels), lines
    assert (np.abs(arrays[0] - arrays[1]).max(axis=2) > 30).mean() > 0.01  # the two tabs differ
    # the image against the data: each level's line is a row across the plot, in the values' order and spacing
    rows = {}
    for color, level in LEVELS.items():
        cols, r = screenshots.line_rows(images[0], rrd.hex_to_rgb(color))
        assert len(cols) > 0.5 * SIZE[0], (color, len(cols))  # drawn across most of the width
        assert np.ptp(np.percentile(r, [10, 90])) <= 3, color  # flat: a constant
        rows[level] = float(np.median(r))
        assert not len(screenshots.line_rows(images[1], rrd.hex_to_rgb(color))[0]), color  # not on the note
    (lo, mid, hi) = (rows[v] for v in sorted(LEVELS.values()))
    assert lo > mid > hi  # larger values higher up
    assert (lo - mid) / (mid - hi) == pytest.approx((0.5 - 0.2) / (0.8 - 0.5), abs=0.08)  # a linear y axis


@needs_viewer
@pytest.mark.slow
def test_every_simulation_tab_renders_differently(reduced, tmp_path):
    from PIL import Image

    out_dir, _, _ = reduced
    target = screenshots.simulation_target(out_dir / "recordings" / "simulation.rrd")
    paths = screenshots.render(target, tmp_path, SIZE, log=lambda *_: None)
    assert len(paths) == len(target.tabs()) == 13  # with the Ablations tab
    images = [np.asarray(Image.open(p).convert("L"), dtype=np.int16) for p in paths]
    same_window = {"recording_simulation_fig5_surfaces.png", "recording_simulation_fig5_0-10s.png"}  # 2 s run
    for i in range(len(images)):
        for j in range(i + 1, len(images)):
            changed = (np.abs(images[i] - images[j]) > 30).mean()
            # Fig. 5's 0-10 s zoom of a 2 s run is its whole run: only the titles and the active tab differ
            least = 0.002 if {paths[i].name, paths[j].name} == same_window else 0.01
            assert changed > least, (paths[i].name, paths[j].name, changed)


def test_a_tab_is_shot_from_the_part_of_the_recording_it_shows(reduced, tmp_path):
    """The viewer loads a file progressively; each tab is shot from the entities it shows (same ids), values intact."""
    from tests import rrdread

    out, cfg, _ = reduced
    target = screenshots.simulation_target(out / "recordings" / "simulation.rrd")
    bp = target.blueprint(1)
    assert target.tabs()[1] == "Fig. 3 pressure"
    shown = screenshots.tab_entities(bp.root_container.contents[1])
    schemes = list(cfg.schemes)
    assert set(shown) >= {recording.entity(schemes, s, "p") for s in schemes} | {f"{recording.NOTES}/fig3"}
    part = screenshots.subset(target.files[0], shown, tmp_path / "tab1.rrd", target.application_id)
    kept = {c[1] for c in rrdread.content(part)}
    assert kept == {e for e in shown if not e.endswith("/**")} | {"/__properties/config", "/__properties/layout",
                                                                 "/__properties/settings"}
    ent = recording.entity(schemes, "proposed", "p")
    np.testing.assert_array_equal(rrdread.series(part, ent)[1], rrdread.series(target.files[0], ent)[1])
    full = rrdread.store_ids(target.files[0])["recordings"]
    assert rrdread.store_ids(part)["recordings"] == full  # the same application and recording id: the .rbl applies
    assert screenshots.tab_entities(rrb.TimeSeriesView(origin="/", name="all")) is None  # a whole tree: no subset
