"""``fit`` refuses data it cannot calibrate from (issue 13): one line ``error: ...`` naming
the file or option, exit status 2, nothing written. And ``run``/``angles`` report a video
with fewer frames than its container declares."""

from __future__ import annotations

import json
import shutil
import warnings

import numpy as np
import pandas as pd
import pytest

from calibration.__main__ import main
from calibration.angles import AngleSettings, TruncatedVideoWarning, extract_angles
from calibration.files import write_angles_csv
from calibration.synth import SynthCamera, SynthSettings, synthesize

CAM = SynthCamera(width=320, height=240, k1=0.0, k2=0.0)


def _render(tmp_path_factory, name, **kw):
    files = synthesize(tmp_path_factory.mktemp(name), SynthSettings(camera=CAM, **kw), progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = extract_angles(files["video"], AngleSettings())
    files["angles"] = write_angles_csv(files["video"].parent / "angles.csv", res.table)
    return files


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    """A 4 s staircase session (120 frames); clock offset -0.837 s."""
    return _render(tmp_path_factory, "short", duration_s=4.0, seed=9)


@pytest.fixture(scope="module")
def other(tmp_path_factory):
    """Another session: a 6 s triangle."""
    return _render(tmp_path_factory, "other", profile="triangle", duration_s=6.0, seed=8)


def _refused(capsys, tmp_path, args, *patterns):
    out = tmp_path / "calibration.json"
    assert main(["fit", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    for p in patterns:
        assert p in err[0], err[0]
    assert not out.exists()
    return err[0]


def _sensor(files, tmp_path, edit):
    df = pd.read_csv(files["sensor"], comment="#")
    edit(df)
    p = tmp_path / "sensor.csv"
    df.to_csv(p, index=False)
    return p


def test_good_session_is_accepted(short, tmp_path):
    assert main(["fit", "--angles", str(short["angles"]), "--sensor", str(short["sensor"]),
                 "--out", str(tmp_path / "c.json")]) == 0


def test_random_volts_refused_by_rmse(short, tmp_path, capsys):
    rng = np.random.default_rng(0)
    p = _sensor(short, tmp_path, lambda df: df.__setitem__("volts", rng.uniform(1.0, 2.0, len(df))))
    _refused(capsys, tmp_path, ["--angles", str(short["angles"]), "--sensor", str(p), "--sync", "fixed",
                                "--offset", "-0.837"], "sensor.csv", "RMSE", "--max-rmse 5")


def test_random_volts_refused_by_sync(short, tmp_path, capsys):
    rng = np.random.default_rng(1)
    p = _sensor(short, tmp_path, lambda df: df.__setitem__("volts", rng.uniform(1.0, 2.0, len(df))))
    _refused(capsys, tmp_path, ["--angles", str(short["angles"]), "--sensor", str(p)], "sensor.csv")


def test_milliseconds_refused(short, tmp_path, capsys):
    p = _sensor(short, tmp_path, lambda df: df.__setitem__("t_s", df["t_s"] * 1000.0))
    _refused(capsys, tmp_path, ["--angles", str(short["angles"]), "--sensor", str(p)],
             "sensor.csv", "'t_s'", "milliseconds")


def test_single_inf_sample_refused_naming_the_row(short, tmp_path, capsys):
    def edit(df):
        df["volts"] = df["volts"].astype(object)
        df.loc[37, "volts"] = "inf"
    p = _sensor(short, tmp_path, edit)
    _refused(capsys, tmp_path, ["--angles", str(short["angles"]), "--sensor", str(p)],
             "sensor.csv", "'volts'", "infinite", "data row 38")


def test_another_sessions_angles_refused(short, other, tmp_path, capsys):
    err = _refused(capsys, tmp_path, ["--angles", str(other["angles"]), "--sensor", str(short["sensor"])],
                   "no credible correlation peak")
    assert str(other["angles"]) in err


def test_sync_fixed_needs_offset(short, tmp_path, capsys):
    _refused(capsys, tmp_path, ["--angles", str(short["angles"]), "--sensor", str(short["sensor"]),
                                "--sync", "fixed"], "--sync fixed", "--offset")


def test_motionless_video_refused(short, tmp_path, capsys):
    df = pd.read_csv(short["angles"], comment="#")
    df["angle_deg"] = np.random.default_rng(2).normal(0.0, 0.1, len(df))
    p = write_angles_csv(tmp_path / "still.csv", df)
    _refused(capsys, tmp_path, ["--angles", str(p), "--sensor", str(short["sensor"]), "--sync", "fixed",
                                "--offset", "-0.837"], "still.csv", "nothing to calibrate")


def test_degree_above_cap_refused(short, tmp_path, capsys):
    _refused(capsys, tmp_path, ["--angles", str(short["angles"]), "--sensor", str(short["sensor"]),
                                "--degree", "40"], "--degree 40", "at most 9")


def test_degree_above_points_refused(short, tmp_path, capsys):
    df = pd.read_csv(short["angles"], comment="#")
    p = write_angles_csv(tmp_path / "cut.csv", df.iloc[:75])      # fewer than the 90 points a degree 8 needs
    _refused(capsys, tmp_path, ["--angles", str(p), "--sensor", str(short["sensor"]), "--degree", "8"],
             "cut.csv", "too few points", "for degree 8", "10 per coefficient")


def test_branches_on_short_session_not_cruder_than_single_curve(short, tmp_path):
    out = tmp_path / "c.json"
    assert main(["fit", "--angles", str(short["angles"]), "--sensor", str(short["sensor"]), "--branches",
                 "--out", str(out)]) == 0
    s = json.loads(out.read_text())["stats"]
    assert s["inflate_degree"] >= s["degree"] and s["deflate_degree"] >= s["degree"]
    assert s["max_error_deg"] < 3.0 and s["rmse_deg"] <= s["rmse_single_deg"]   # measured 1.97 / 0.46


def test_branches_refused_when_a_branch_is_too_short(short, tmp_path, capsys):
    df = pd.read_csv(short["angles"], comment="#")
    p = write_angles_csv(tmp_path / "cut.csv", df.iloc[:75])      # about 2.5 s: 30-40 points per branch
    _refused(capsys, tmp_path, ["--angles", str(p), "--sensor", str(short["sensor"]), "--branches"],
             "--branches", "branch has", "per coefficient")


def test_truncated_video_warns_with_both_counts(short, tmp_path, capsys):
    data = short["video"].read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[:len(data) // 2])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = extract_angles(cut, AngleSettings())
    cut_warnings = [str(w.message) for w in caught if issubclass(w.category, TruncatedVideoWarning)]
    assert len(cut_warnings) == 1 and f"decoded {len(res.table)} of the 120 frames" in cut_warnings[0]
    assert res.container_frames == 120 and len(res.table) < 90
    out = tmp_path / "angles.csv"
    assert main(["angles", str(cut), "--out", str(out), "--quiet"]) == 0
    assert "the container declares 120 frames" in capsys.readouterr().out


def test_run_refuses_missing_sensor_before_the_video(short, tmp_path, capsys):
    shutil.copy(short["video"], tmp_path / "v.avi")
    assert main(["run", str(tmp_path / "v.avi"), str(tmp_path / "missing.csv"), "--out",
                 str(tmp_path / "o")]) == 2
    assert "missing.csv" in capsys.readouterr().err
