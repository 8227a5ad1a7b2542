"""Ownership at any depth (issue 26, F20/F30/F21): a user's file anywhere inside a package output makes
the output foreign, and an output is never put inside another output.

The folders are real; the study is the smallest one `simulate` accepts. The rule lives in
:mod:`study.common.io`, so every command that writes a folder (simulate, figures, montecarlo, explain,
experiment, calibration) gets it from :func:`study.common.io.check_out`; one subprocess per command
line shows it reaches the user, the rest is checked on the function.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from study.common import io
from study.common.io import MANIFEST, StudyError

REPO = Path(__file__).resolve().parents[2]
TINY = ["--set", "simulation.T=0.2", "--set", "refinement.T=0.05", "--set", 'schemes.run=["proposed"]',
        "--set", "output.recording=false", "--set", "output.errata_effects=false", "--set", "output.ablations=false",
        "--quiet"]


def run(module: str, *argv, cwd=None, timeout=180):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", module, *map(str, argv)], cwd=cwd or REPO, env=env,
                          capture_output=True, text=True, timeout=timeout)


def one_error_line(proc) -> str:
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    return lines[0]


def snapshot(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def fake_output(folder: Path, files=("table2.csv", "runs/proposed.parquet", "figures/fig3_pressure.png"),
                command="python -m study simulate") -> Path:
    """A folder as a command of this package leaves it: its files and a manifest listing them (real files)."""
    for f in files:
        (folder / f).parent.mkdir(parents=True, exist_ok=True)
        (folder / f).write_text(f)
    io.write_manifest(folder, command)
    return folder


@pytest.fixture(scope="module")
def study_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("study") / "study"
    proc = run("study", "simulate", *TINY, "--out", out)
    assert proc.returncode == 0, proc.stderr
    return out


# ------------------------------------------------------------------ the manifest
def test_the_manifest_lists_every_file_and_folder_at_any_depth(study_dir):
    m = json.loads((study_dir / MANIFEST).read_text())
    on_disk = sorted(p.relative_to(study_dir).as_posix() for p in study_dir.rglob("*")
                     if p.is_file() and p.name != MANIFEST)
    assert m["files"] == on_disk
    assert "figures/fig6_position.png" in m["files"] and "runs/proposed.parquet" in m["files"]
    assert set(m["dirs"]) == {"figures", "runs"}
    assert io.foreign_entries(study_dir) == []


@pytest.mark.parametrize("user_path, expected", [
    ("figures/my_notes.txt", "figures/my_notes.txt"), ("runs/mine/keep.txt", "runs/mine/"),
    ("runs/mine/", "runs/mine/"),
    ("figures/a/b/c.txt", "figures/a/"), (".hidden_notes", ".hidden_notes"), ("notes/", "notes/")])
def test_a_user_entry_anywhere_in_the_tree_is_foreign(tmp_path, user_path, expected):
    out = fake_output(tmp_path / "out")
    target = out / user_path
    if user_path.endswith("/"):
        target.mkdir(parents=True)  # an empty folder of the user's: not ours either
    else:
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text("mine")
    # the outermost foreign entry is named once: runs/mine/ rather than each file in it
    assert io.foreign_entries(out) == [expected]
    with pytest.raises(StudyError, match="did not write") as err:
        io.check_out(out)
    assert expected in str(err.value) and "simulate" in str(err.value)


def test_a_symlink_the_user_put_in_is_foreign_and_never_followed(tmp_path):
    out = fake_output(tmp_path / "out")
    elsewhere = tmp_path / "thesis"
    elsewhere.mkdir()
    (elsewhere / "chapter.tex").write_text("mine")
    (out / "runs" / "link").symlink_to(elsewhere)
    assert io.foreign_entries(out) == ["runs/link"]


def test_a_subfolder_redrawn_by_a_later_command_is_checked_against_its_own_manifest(tmp_path):
    out = fake_output(tmp_path / "out")
    fake_output(out / "figures", files=("fig3_pressure.png", "fig9_new.png"), command="python -m study figures")
    assert io.foreign_entries(out) == []  # figures/ carries its own manifest: fig9_new.png is listed there
    (out / "figures" / "my_notes.txt").write_text("mine")
    assert io.foreign_entries(out) == ["figures/my_notes.txt"]


def test_an_older_manifest_without_folders_accepts_only_empty_folders(tmp_path):
    out = fake_output(tmp_path / "out")
    m = json.loads((out / MANIFEST).read_text())
    del m["dirs"]
    (out / MANIFEST).write_text(json.dumps(m))
    (out / "empty").mkdir()
    assert io.foreign_entries(out) == []  # removing an empty folder loses nothing
    (out / "empty" / "x.txt").write_text("mine")
    assert io.foreign_entries(out) == ["empty/"]


def test_rerunning_simulate_keeps_a_user_file_in_a_subfolder(tmp_path, monkeypatch, capsys):
    """F20/F30: the default results/simulation included (cwd is a folder outside any repository). The first run is
    a subprocess, as a user starts it; the refused reruns run the command lines' main() in this process."""
    from study.__main__ import main

    out = tmp_path / "results" / "simulation"
    assert run("study", "simulate", *TINY, cwd=tmp_path).returncode == 0
    (out / "figures" / "my_notes.txt").write_text("do not delete")
    (out / "runs" / "mine").mkdir()
    (out / "runs" / "mine" / "keep.txt").write_text("do not delete")
    before = snapshot(out)
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", *TINY]) == 2
    line = capsys.readouterr().err.strip()
    assert "figures/my_notes.txt" in line and "runs/mine/" in line
    assert "written by `python -m study simulate`" in line  # F11: not "not written by this package"
    assert snapshot(out) == before
    # figures --from refuses the same file: the two commands agree
    assert main(["figures", "--from", str(out)]) == 2
    assert "figures was written by" in (err := capsys.readouterr().err) and "(my_notes.txt)" in err
    assert snapshot(out) == before


# ------------------------------------------------------------------ nesting (F21)
def test_an_output_inside_another_output_is_refused(tmp_path):
    out = fake_output(tmp_path / "study")
    for inner in (out / "figures", out / "figures" / "new", out / "new"):
        with pytest.raises(StudyError, match="lies inside .* an output written by `python -m study simulate`"):
            io.check_out(inner)
    with pytest.raises(StudyError, match="never put inside another output"):
        io.check_out(out / "calibration.json", folder=False)  # a new file inside it too
    io.check_out(out / "table2.csv", folder=False)  # a file the output lists may be replaced (calibration fit)
    io.check_out(out / "figures", within=out)  # figures --from STUDY writes STUDY/figures


def test_a_protected_run_lets_no_file_be_replaced_inside_it(tmp_path):
    run_dir = fake_output(tmp_path / "run", files=("logs/run.json",))
    m = json.loads((run_dir / MANIFEST).read_text())
    (run_dir / MANIFEST).write_text(json.dumps({**m, "protected": True}))
    with pytest.raises(StudyError, match="lies inside"):
        io.check_out(run_dir / "logs" / "run.json", folder=False)


def test_an_output_inside_a_run_being_written_is_refused(tmp_path):
    run_dir = tmp_path / "runs" / "20261214T172326Z-sim"
    run_dir.mkdir(parents=True)
    (run_dir / ".softsmc-running").write_text('{"kind": "experiment-run"}')
    with pytest.raises(StudyError, match="a run being written"):
        io.check_out(run_dir / "mine")


@pytest.mark.parametrize("module, argv", [
    ("study", ["simulate", *TINY, "--out", "{inner}"]),
    ("study", ["figures", "--from", "{study}", "--out", "{inner}"]),
    ("study", ["montecarlo", "--draws", "2", "--out", "{inner}"]),
    ("study", ["explain", "--trials", "1", "--out", "{inner}"]),
    ("study", ["experiment", "--duration", "1", "--out", "{inner}"]),
    ("calibration", ["accuracy", "--quick", "--out", "{inner}"]),
])
def test_every_command_refuses_an_output_inside_a_study(study_dir, capsys, module, argv):
    """In this process (the command lines' own main(); one subprocess above shows the user's view)."""
    import importlib

    main = importlib.import_module(f"{module}.__main__").main
    inner = study_dir / "figures" / "nested"
    before = snapshot(study_dir)
    assert main([a.format(inner=inner, study=study_dir) for a in argv]) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "lies inside" in lines[0] and str(study_dir) in lines[0], lines
    assert snapshot(study_dir) == before and not inner.exists()


# ------------------------------------------------------------------ an output that cannot be replaced (F14/K57)
def _immutable(path: Path) -> bool:
    """Make ``path`` immutable (chattr +i): even root cannot rename it then. False where chattr is unavailable."""
    proc = subprocess.run(["chattr", "+i", str(path)], capture_output=True)
    return proc.returncode == 0


@pytest.fixture
def immutable_out(tmp_path):
    out = fake_output(tmp_path / "out")
    if not _immutable(out):
        pytest.skip("chattr +i is not available here")
    yield out
    subprocess.run(["chattr", "-i", str(out)], check=True)


def test_an_output_that_cannot_be_renamed_is_refused_before_the_work(immutable_out):
    line = one_error_line(run("study", "simulate", *TINY, "--out", immutable_out))
    assert "cannot be replaced" in line and "Operation not permitted" in line
    assert not list(immutable_out.parent.glob(".out.*"))  # no partial folder: nothing was started


def test_a_swap_that_fails_anyway_names_the_real_cause_and_keeps_the_old_output(immutable_out, tmp_path):
    before = snapshot(immutable_out)
    tmp = io.scratch_dir(immutable_out)
    (tmp / "table2.csv").write_text("new")
    with pytest.raises(StudyError, match=r"moving the previous .* aside failed \(Operation not permitted, EPERM\)"):
        io._swap(tmp, immutable_out)
    assert snapshot(immutable_out) == before


def test_a_virtual_file_system_is_not_called_missing():
    """F09: /proc exists; creating in it fails with ENOENT, which must not read "No such file or directory"."""
    with pytest.raises(StudyError, match="does not accept new files") as err:
        io.check_out("/proc/softsmc-out")
    assert "No such file" not in str(err.value)


def test_a_folder_given_as_a_config_is_called_a_folder(tmp_path):
    """C41."""
    line = one_error_line(run("study", "simulate", "--config", tmp_path, "--out", tmp_path / "out"))
    assert "is a folder; expected a TOML file" in line
