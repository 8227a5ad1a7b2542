"""End-to-end command line: run, recording contents, errors on stderr."""

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from calibration.__main__ import main


@pytest.fixture(scope="module")
def run_dir(session, tmp_path_factory):
    files, _ = session
    out = tmp_path_factory.mktemp("run")
    rc = main(["run", str(files["video"]), str(files["sensor"]), "--out", str(out),
               "--branches", "--sync", "xcorr", "--every", "10"])
    assert rc == 0
    return out


def test_run_writes_everything(run_dir, capsys):
    for name in ("angles.csv", "calibration.json", "report.txt", "fit.png", "calibration.rrd"):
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


def test_recording_matches_csv_and_has_blueprint(run_dir, session):
    from rerun.chunk import RrdReader
    reader = RrdReader(run_dir / "calibration.rrd")
    assert len(reader.blueprints()) == 1
    angles = pd.read_csv(run_dir / "angles.csv", comment="#")
    ok = angles["angle_deg"].notna()

    def series(entity):
        t, v = [], []
        for ch in reader.stream().filter(content=entity, components="Scalars:scalars",
                                         is_static=False):
            b = ch.to_record_batch()
            t += b.column("time").to_pylist()
            v += [x[0] for x in b.column("Scalars:scalars").to_pylist()]
        order = np.argsort(np.array([x.value if hasattr(x, "value") else x for x in t],
                                    dtype="int64"))
        return np.array(v)[order]

    assert np.array_equal(series("series/before_sync/angle_deg"),
                          angles.loc[ok, "angle_deg"].to_numpy())
    sensor = pd.read_csv(session[0]["sensor"])
    assert np.array_equal(series("series/before_sync/volts"), sensor["volts"].to_numpy())


def test_cli_error_no_traceback(tmp_path):
    bad = tmp_path / "broken.avi"
    bad.write_bytes(b"\0" * 100)
    r = subprocess.run([sys.executable, "-m", "calibration", "angles", str(bad), "--out",
                        str(tmp_path / "a.csv")], capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.startswith("error: ") and "broken.avi" in r.stderr and r.stderr.count("\n") == 1
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "a.csv").exists()


def test_every_command_has_help():
    for cmd in ("camera", "plane", "angles", "fit", "run", "synth", "accuracy"):
        r = subprocess.run([sys.executable, "-m", "calibration", cmd, "--help"],
                           capture_output=True, text=True)
        assert r.returncode == 0 and "usage:" in r.stdout
