"""Outputs never destroy what the package did not write; every user error is one line, exit 2.

Real video files through OpenCV: a tiny rendered session for complete runs, and the committed
sample video repeated into a longer one where a test must show that an error comes *before*
the video is read (it returns in a fraction of the time reading it takes).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import pandas as pd
import pytest

# imported up front, so that timings measure the command, not the first import of its modules
import calibration.accuracy  # noqa: F401
import calibration.recording  # noqa: F401
import calibration.report  # noqa: F401
import study.common.cli  # noqa: F401
import study.common.io  # noqa: F401
from calibration.__main__ import main
from calibration.files import read_angles_csv
from calibration.synth import SynthCamera, SynthSettings, synthesize

ROOT = Path(__file__).resolve().parents[2]
SAMPLE = ROOT / "data" / "samples" / "calibration"
MANIFEST = ".softsmc-manifest.json"
#: a hang guard, not a speed limit: how long a run may take to start or to stop on a loaded machine
HANG_S = 120.0


# ---------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A 3 s, 320x240 rendered session (fast to process end to end)."""
    d = tmp_path_factory.mktemp("tiny")
    st = SynthSettings(duration_s=3.0, camera=SynthCamera(width=320, height=240, k1=0.0, k2=0.0), seed=3)
    return synthesize(d, st, progress=False)


@pytest.fixture(scope="module")
def long_video(tmp_path_factory):
    """The committed sample video, four times over (1440 frames, 48 s)."""
    src = cv2.VideoCapture(str(SAMPLE / "video.avi"))
    frames = []
    while True:
        ok, f = src.read()
        if not ok:
            break
        frames.append(f)
    src.release()
    path = tmp_path_factory.mktemp("long") / "long.avi"
    h, w = frames[0].shape[:2]
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (w, h))
    for _ in range(4):
        for f in frames:
            out.write(f)
    out.release()
    return path


def _run_args(tiny, out, *extra):
    return ["run", str(tiny["video"]), str(tiny["sensor"]), "--out", str(out), "--sync", "fixed",
            "--offset", "-0.837", "--every", "30", *extra]


@pytest.fixture(scope="module")
def complete_run(tiny, tmp_path_factory):
    """A complete ``run`` output folder (with its manifest)."""
    out = tmp_path_factory.mktemp("complete") / "cal"
    assert main(_run_args(tiny, out)) == 0
    return out


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _siblings(out: Path) -> list[str]:
    """Hidden partial/old folders left next to ``out``."""
    return sorted(p.name for p in out.parent.glob(f".{out.name}.*"))


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


@pytest.fixture
def no_video_read(monkeypatch):
    """Fail the test if the frames of the video are read (the refusal must come before that work)."""
    import calibration.angles

    def read(*a, **k):
        raise AssertionError("the video was read before the refusal")

    monkeypatch.setattr(calibration.angles, "extract_angles", read)


# ---------------------------------------------------------------- single-file outputs
def test_angles_out_onto_input_video_refuses(tiny, tmp_path, capsys):
    video = tmp_path / "video.avi"
    shutil.copy(tiny["video"], video)
    before = video.read_bytes()
    assert main(["angles", str(video), "--out", str(video)]) == 2
    line = _one_error_line(capsys)
    assert "video.avi" in line and "input" in line
    assert video.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["video.avi"]


def test_single_file_out_overwrites_only_own_file_of_same_kind(tiny, tmp_path, capsys):
    out = tmp_path / "new" / "sub" / "angles.csv"          # missing parents are created
    assert main(["angles", str(tiny["video"]), "--out", str(out)]) == 0
    stdout = capsys.readouterr().out.strip().splitlines()
    assert stdout[-1] == f"wrote {out.resolve()}"           # says what it wrote and where
    assert out.read_text().startswith("frame,t_s,angle_deg,")  # a plain CSV: the header first
    side = json.loads((out.parent / "angles.csv.json").read_text())
    assert side["describes"] == "softsmc.calibration.angles/1" and side["file"] == "angles.csv"
    assert side["sha256"] == hashlib.sha256(out.read_bytes()).hexdigest()
    assert len(read_angles_csv(out)) == 90
    os.utime(out, (0, 0))
    assert main(["angles", str(tiny["video"]), "--out", str(out)]) == 0   # our own angles CSV: replaced
    assert out.stat().st_mtime > 0
    capsys.readouterr()

    foreign = tmp_path / "notes.csv"
    foreign.write_text("frame,t_s,angle_deg\n0,0.0,1.0\n")   # same columns, but not written by us
    assert main(["angles", str(tiny["video"]), "--out", str(foreign)]) == 2
    assert "not written by this package" in _one_error_line(capsys)
    assert foreign.read_text() == "frame,t_s,angle_deg\n0,0.0,1.0\n"

    other = tmp_path / "camera.json"                          # ours, but another kind of file
    other.write_text(json.dumps({"schema": "softsmc.calibration.camera/1", "camera_matrix": []}))
    before = other.read_bytes()
    assert main(["fit", "--angles", str(out), "--sensor", str(tiny["sensor"]), "--out", str(other)]) == 2
    assert "softsmc.calibration.camera/1" in _one_error_line(capsys)
    assert other.read_bytes() == before

    empty = tmp_path / "empty.json"                           # nothing to lose: replaced
    empty.touch()
    assert main(["fit", "--angles", str(out), "--sensor", str(tiny["sensor"]), "--out", str(empty),
                 "--sync", "fixed", "--offset", "-0.837"]) == 0
    assert json.loads(empty.read_text())["schema"] == "softsmc.calibration/voltage-to-angle"
    assert not [p for p in tmp_path.rglob(".*")]              # no temporary files left


def _angles_table() -> pd.DataFrame:
    return pd.DataFrame({"frame": [0, 1, 2], "t_s": [0.0, 0.1, 0.2], "angle_deg": [1.0, float("nan"), 3.0],
                         "method": "aruco-plane", "residual": [0.1, float("nan"), 0.2],
                         "status": ["ok", "no_markers", "ok"]})


def test_angles_csv_is_plain_and_its_sidecar_is_the_mark_of_ownership(tmp_path):
    from calibration.errors import CalibrationError
    from calibration.files import ANGLES_SCHEMA, check_file_out, file_schema, write_angles_csv

    out = write_angles_csv(tmp_path / "angles.csv", _angles_table())
    df = pd.read_csv(out)                                      # no options
    assert list(df.columns) == ["frame", "t_s", "angle_deg", "method", "residual", "status"]
    assert df["angle_deg"].isna().tolist() == [False, True, False]
    assert file_schema(out) == ANGLES_SCHEMA
    assert check_file_out(out, schema=ANGLES_SCHEMA) == out.resolve()
    assert file_schema(tmp_path / "angles.csv.json") == "softsmc.sidecar/1"   # never taken for an angles CSV
    with pytest.raises(CalibrationError, match="is a softsmc.sidecar/1 file"):
        check_file_out(tmp_path / "angles.csv.json", schema=ANGLES_SCHEMA)

    out.write_text(out.read_text() + "3,0.3,4.0,manual,0.0,ok\n")  # edited by hand since: no longer ours
    assert file_schema(out) is None
    with pytest.raises(CalibrationError, match="not written by this package"):
        check_file_out(out, schema=ANGLES_SCHEMA)

    fresh = tmp_path / "fresh.csv"                             # a foreign file at the sidecar's name is kept
    (tmp_path / "fresh.csv.json").write_text('{"notes": "mine"}')
    with pytest.raises(CalibrationError, match="sidecar .*fresh.csv.json exists and was not written"):
        check_file_out(fresh, schema=ANGLES_SCHEMA)
    assert (tmp_path / "fresh.csv.json").read_text() == '{"notes": "mine"}'


def test_angles_csv_of_an_earlier_version_is_still_read_and_owned(tmp_path):
    from calibration.files import ANGLES_SCHEMA, check_file_out, file_schema, write_angles_csv

    old = tmp_path / "old.csv"
    old.write_text("# softsmc.calibration.angles/1, written by softsmc 0.9.0\n" + _angles_table().to_csv(index=False))
    assert file_schema(old) == ANGLES_SCHEMA
    assert read_angles_csv(old)["t_s"].tolist() == [0.0, 0.1, 0.2]
    write_angles_csv(check_file_out(old, schema=ANGLES_SCHEMA), _angles_table())   # replaced, now plain
    assert old.read_text().startswith("frame,") and file_schema(old) == ANGLES_SCHEMA


def test_existing_folder_given_for_a_file(tiny, tmp_path, capsys):
    (tmp_path / "d").mkdir()
    assert main(["angles", str(tiny["video"]), "--out", str(tmp_path / "d")]) == 2
    assert "existing folder" in _one_error_line(capsys)
    assert not list((tmp_path / "d").iterdir())


@pytest.mark.parametrize("command", ["angles", "run"])
def test_out_parent_is_a_file_refuses_before_the_video_is_read(command, long_video, tmp_path, capsys, no_video_read):
    blocker = tmp_path / "blocker"
    blocker.write_text("a file, not a folder\n")
    argv = ([command, str(long_video)] + ([str(SAMPLE / "sensor.csv")] if command == "run" else [])
            + ["--out", str(blocker / "out")])
    assert main(argv) == 2
    line = _one_error_line(capsys)
    assert "blocker" in line and "not a folder" in line
    assert blocker.read_text() == "a file, not a folder\n"


# ---------------------------------------------------------------- folder outputs
@pytest.mark.parametrize("command", ["run", "synth", "accuracy"])
def test_folder_with_foreign_files_refuses_and_files_survive(command, tiny, tmp_path, capsys, no_video_read):
    out = tmp_path / "mine"
    (out / "sub").mkdir(parents=True)
    (out / "thesis.tex").write_text("\\documentclass{article}\n")
    (out / "sub" / "data.csv").write_text("a,b\n1,2\n")
    before = _snapshot(out)
    argv = {"run": _run_args(tiny, out), "synth": ["synth", "--out", str(out), "--duration", "1"],
            "accuracy": ["accuracy", "--out", str(out), "--quick"]}[command]
    assert main(argv) == 2
    line = _one_error_line(capsys)
    assert "thesis.tex" in line and str(out) in line
    assert _snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine"]   # no partial sibling


def test_run_failing_at_fit_keeps_previous_complete_output(complete_run, tiny, tmp_path, capsys):
    out = tmp_path / "cal"
    shutil.copytree(complete_run, out)
    before = _snapshot(out)
    assert {"angles.csv", "calibration.json", "report.txt", "fit.png", "calibration.rrd", MANIFEST} <= set(before)
    late = tmp_path / "late.csv"                     # valid sensor log, but 1000 s after the video
    s = pd.read_csv(tiny["sensor"])
    s["t_s"] += 1000.0
    s.to_csv(late, index=False)
    argv = ["run", str(tiny["video"]), str(late), "--out", str(out), "--sync", "fixed", "--offset", "0"]
    assert main(argv) == 2
    assert "do not overlap" in _one_error_line(capsys)
    assert _snapshot(out) == before                  # never new angles.csv beside old calibration.json
    assert _siblings(out) == []


def test_run_replaces_its_own_previous_output(complete_run, tiny, tmp_path, capsys):
    out = tmp_path / "cal"
    shutil.copytree(complete_run, out)
    (out / "stale.txt").write_text("x")              # a file the manifest does not list: foreign
    assert main(_run_args(tiny, out)) == 2
    assert "stale.txt" in _one_error_line(capsys)
    (out / "stale.txt").unlink()
    old = json.loads((out / MANIFEST).read_text())
    time.sleep(1.1)                                  # manifests record the time to the second
    assert main(_run_args(tiny, out, "--degree", "2")) == 0
    new = json.loads((out / MANIFEST).read_text())
    assert new["created"] != old["created"] and "--degree 2" in new["command"]
    assert json.loads((out / "calibration.json").read_text())["degree"] == 2
    assert json.loads((out / "calibration.json").read_text())["sources"]["angles"] == str(out / "angles.csv")
    assert _siblings(out) == []


def test_run_missing_sensor_refuses_before_the_video_is_read(long_video, tmp_path, capsys, no_video_read):
    out = tmp_path / "cal"
    assert main(["run", str(long_video), str(tmp_path / "nosuch.csv"), "--out", str(out)]) == 2
    assert "nosuch.csv" in _one_error_line(capsys)
    assert not out.exists() and _siblings(out) == []


@pytest.mark.parametrize("sig, code", [pytest.param(signal.SIGTERM, 143, marks=pytest.mark.slow),  # same path
                                       (signal.SIGINT, 130)])
def test_signal_during_run_leaves_no_partial_folder(sig, code, long_video, complete_run, tmp_path):
    out = tmp_path / "cal"
    shutil.copytree(complete_run, out)
    before = _snapshot(out)
    proc = subprocess.Popen([sys.executable, "-m", "calibration", "run", str(long_video),
                             str(SAMPLE / "sensor.csv"), "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    deadline = time.monotonic() + HANG_S
    while not _siblings(out) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    time.sleep(0.3)                                  # well inside the video (it takes > 1 s)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=HANG_S)
    assert proc.returncode == code, err
    assert "Traceback" not in err and "interrupted" in err
    assert _siblings(out) == []
    assert _snapshot(out) == before


def test_killed_run_leaves_a_partial_folder_that_the_next_run_removes(long_video, tiny, tmp_path):
    out = tmp_path / "cal"
    proc = subprocess.Popen([sys.executable, "-m", "calibration", "run", str(long_video),
                             str(SAMPLE / "sensor.csv"), "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + HANG_S
    while not _siblings(out) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    proc.kill()                                      # SIGKILL: no chance to clean up
    proc.wait(timeout=HANG_S)
    assert len(_siblings(out)) == 1 and not out.exists()
    assert main(_run_args(tiny, out)) == 0
    assert _siblings(out) == [] and (out / "calibration.json").is_file()


# ---------------------------------------------------------------- one error style
def _bad_inputs(tmp_path: Path, tiny) -> dict[str, Path]:
    binary = tmp_path / "binary.json"
    binary.write_bytes(bytes(range(256)) * 4)
    listjson = tmp_path / "list.json"
    listjson.write_text("[1, 2, 3]\n")
    nocols = tmp_path / "nocols.csv"
    nocols.write_text("time,voltage\n0,1\n1,2\n")
    binary_csv = tmp_path / "binary.csv"
    binary_csv.write_bytes(b"\x89PNG\r\n\x1a\n\0\0\0" + bytes(range(256)))
    corrupt = tmp_path / "corrupt.avi"
    corrupt.write_bytes(b"not a video" * 50)
    (tmp_path / "folder").mkdir()
    return {"folder": tmp_path / "folder", "binary": binary, "listjson": listjson, "nocols": nocols,
            "binary_csv": binary_csv, "corrupt": corrupt, "video": tiny["video"], "sensor": tiny["sensor"],
            "out": tmp_path / "out"}


CASES = {
    "synth list with a word": (["synth", "--out", "{out}", "--angles", "list:0,90,abc"], "'abc'"),
    "synth unknown profile": (["synth", "--out", "{out}", "--angles", "zigzag"], "zigzag"),
    "synth bad size": (["synth", "--out", "{out}", "--size", "640"], "--size"),
    "synth zero fps": (["synth", "--out", "{out}", "--fps", "0"], "--fps"),
    "synth profile CSV without columns": (["synth", "--out", "{out}", "--angles", "{nocols}"], "angle_deg"),
    "camera binary json": (["angles", "{video}", "--camera", "{binary}", "--out", "{out}"], "binary.json"),
    "plane not an object": (["angles", "{video}", "--plane", "{listjson}", "--out", "{out}"], "list.json"),
    "colour config binary": (["angles", "{video}", "--method", "color", "--color-config", "{binary}",
                              "--out", "{out}"], "binary.json"),
    "corrupt video": (["angles", "{corrupt}", "--out", "{out}"], "corrupt.avi"),
    "bad led roi": (["angles", "{video}", "--led-roi", "1,2", "--out", "{out}"], "--led-roi"),
    "sensor without columns": (["run", "{video}", "{nocols}", "--out", "{out}"], "volts"),
    "binary sensor": (["run", "{video}", "{binary_csv}", "--out", "{out}"], "binary.csv: sensor file is binary"),
    "missing video": (["run", "{out}.avi", "{sensor}", "--out", "{out}"], "out.avi"),
    "video is a folder": (["angles", "{folder}", "--out", "{out}"], "expected a video file"),
    "sensor is a folder": (["run", "{video}", "{folder}", "--out", "{out}"], "found a folder"),
    "bad --every": (["run", "{video}", "{sensor}", "--every", "0", "--out", "{out}"], "--every"),
    "bad --degree": (["fit", "--angles", "{nocols}", "--sensor", "{sensor}", "--degree", "0",
                      "--out", "{out}"], "--degree"),
    "angles CSV without columns": (["fit", "--angles", "{nocols}", "--sensor", "{sensor}", "--out", "{out}"],
                                   "angle_deg"),
    "bad board": (["camera", "{corrupt}", "--board", "9", "--square-mm", "25", "--out", "{out}"], "--board"),
    "unreadable image": (["plane", "{corrupt}", "--board", "9x6", "--square-mm", "10", "--out", "{out}"],
                         "corrupt.avi"),
    "out is the checkout": (["synth", "--out", str(ROOT)], "source tree"),
    "out inside the source": (["angles", "{video}", "--out", str(ROOT / "calibration" / "a.csv")], "source tree"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_user_errors_are_one_line_exit_2(case, tiny, tmp_path, capsys):
    argv, expected = CASES[case]
    paths = _bad_inputs(tmp_path, tiny)
    argv = [a.format(**paths) for a in argv]
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main(argv) == 2
    line = _one_error_line(capsys)
    assert expected in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == before   # nothing written


def test_synth_bad_list_in_a_subprocess_has_no_traceback(tmp_path):
    r = subprocess.run([sys.executable, "-m", "calibration", "synth", "--out", str(tmp_path / "s"),
                        "--angles", "list:0,90,abc"], capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.splitlines() == [r.stderr.strip()] and r.stderr.startswith("error: ")
    assert "'abc'" in r.stderr and not (tmp_path / "s").exists()


# ---------------------------------------------------------------- progress, help, reports
def test_no_progress_output_when_stderr_is_not_a_terminal(tmp_path):
    out = tmp_path / "s"
    r = subprocess.run([sys.executable, "-m", "calibration", "synth", "--out", str(out), "--duration", "4",
                        "--size", "160x120", "--noise", "0"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""                             # no bar and no progress lines in a log
    lines = r.stdout.splitlines()
    assert lines[0] == f"synth: wrote into {out.resolve()}:"
    assert f"  {out.resolve() / 'video.avi'}  (video)" in lines
    assert json.loads((out / MANIFEST).read_text())["files"] == sorted(
        p.name for p in out.iterdir() if p.name != MANIFEST)


@pytest.mark.parametrize("command, default", [("run", "(default: 5)"), ("synth", "(default: 640x480)"),
                                             ("angles", "(default: aruco)"), ("fit", "(default: 7)")])
def test_help_shows_defaults_and_what_happens_to_out(command, default, capsys):
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert default in text
    assert "refused, untouched" in text and "written by this package" in text


@pytest.mark.parametrize("quiet", [False, True])
def test_progress_bar_on_a_terminal_unless_quiet(quiet, tmp_path):
    import fcntl
    import pty
    import struct
    import termios

    leader, follower = pty.openpty()
    fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))  # a 100-column terminal
    argv = [sys.executable, "-m", "calibration", "synth", "--out", str(tmp_path / "s"), "--duration", "1",
            "--size", "160x120"] + (["--quiet"] if quiet else [])
    env = {**os.environ, "TERM": "xterm"}
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=follower, env=env)
    os.close(follower)
    chunks = []
    while True:
        try:
            data = os.read(leader, 4096)
        except OSError:                               # the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    os.close(leader)
    assert proc.wait(timeout=60) == 0
    err = b"".join(chunks).decode(errors="replace")
    assert ("synth" in err and "30/30" in err) != quiet, err


def test_camera_file_that_opencv_would_reject_mid_video(tiny, tmp_path, capsys):
    cam = tmp_path / "camera.json"
    cam.write_text(json.dumps({"schema": "softsmc.calibration.camera/1", "camera_matrix": [[500, 0, 160],
                              [0, 500, 120], [0, 0, 1]], "dist_coeffs": [0.1, 0.0], "image_size": [320, 240]}))
    assert main(["angles", str(tiny["video"]), "--camera", str(cam), "--out", str(tmp_path / "a.csv")]) == 2
    assert "dist_coeffs has 2 values" in _one_error_line(capsys)
    assert not (tmp_path / "a.csv").exists()
