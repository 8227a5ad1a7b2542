"""Output ownership (issue 9): a command replaces only what it wrote, refuses everything else.

Each case is one that destroyed data before the ownership rule of :mod:`study.common.io`.
The command-line cases run ``python -m study`` as a subprocess, as a user would.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from study.common import budget, io
from study.common.io import MANIFEST, StudyError

TINY = ["--set", "simulation.T=0.2", "--set", "refinement.T=0.05", "--set", 'schemes.run=["proposed"]',
        "--set", "output.recording=false", "--set", "output.errata_effects=false"]
REPO = Path(__file__).resolve().parents[2]


def study(*argv, cwd=None, timeout=120):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "study", *map(str, argv)], cwd=cwd or REPO, env=env,
                          capture_output=True, text=True, timeout=timeout)


def one_error_line(proc) -> str:
    """The run failed as a user error: exit 2 and a single ``error: ...`` line, no traceback."""
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    return lines[0]


def snapshot(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def made_study(tmp_path_factory) -> Path:
    """One study written by `simulate` (a subprocess, as a user runs it); tests that change it work on a copy."""
    out = tmp_path_factory.mktemp("made") / "study"
    proc = study("simulate", *TINY, "--out", out)
    assert proc.returncode == 0, proc.stderr
    return out


def copy_of(made: Path, tmp_path: Path) -> Path:
    """A copy of the study, manifest included (still a folder this package wrote)."""
    dst = tmp_path / "study"
    shutil.copytree(made, dst)
    return dst


def in_process_error(capsys, *argv) -> str:
    """``python -m study ARGV`` run in this process (no interpreter start-up): the one ``error:`` line of a refusal."""
    from study.__main__ import main

    assert main([str(a) for a in argv]) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    return lines[0]


# ------------------------------------------------------------------ the rule itself
def test_foreign_folder_is_refused_and_untouched(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "thesis.tex").write_text("\\documentclass{article}")
    (tmp_path / "sub" / "data.csv").write_text("a,b\n1,2\n")
    before = snapshot(tmp_path)
    line = one_error_line(study("simulate", *TINY, "--out", tmp_path))
    assert str(tmp_path) in line and "sub" in line and "thesis.tex" in line
    assert snapshot(tmp_path) == before


def test_out_dot_in_a_git_clone_refuses_and_keeps_git(tmp_path):
    clone = tmp_path / "clone"
    subprocess.run(["git", "init", "-q", str(clone)], check=True)
    (clone / "notes.md").write_text("mine")
    line = one_error_line(study("simulate", *TINY, "--out", ".", cwd=clone))
    assert "git repository" in line
    assert (clone / ".git" / "HEAD").is_file() and (clone / "notes.md").read_text() == "mine"


def test_source_tree_is_refused_inside_and_around():
    with pytest.raises(StudyError, match="source tree"):
        io.check_out(REPO / "softsmc" / "new")
    with pytest.raises(StudyError, match="source tree"):
        io.check_out(REPO)


def test_inputs_are_refused_equal_inside_or_containing(tmp_path):
    data = tmp_path / "runs"
    data.mkdir()
    for out, word in ((data, "is"), (data / "x", "lies inside"), (tmp_path, "contains")):
        with pytest.raises(StudyError, match=word):
            io.check_out(out, inputs=[data])


def test_owned_folder_is_replaced_but_not_after_a_foreign_file_is_added(made_study, tmp_path, capsys):
    out = copy_of(made_study, tmp_path)
    manifest = json.loads((out / MANIFEST).read_text())
    assert manifest["tool"] == "softsmc" and manifest["command"] == "python -m study simulate"
    assert "table2.csv" in manifest["files"] and "runs/proposed.parquet" in manifest["files"]
    assert study("simulate", *TINY, "--out", out).returncode == 0  # ours: replaced
    (out / "my_notes.txt").write_text("do not delete")
    line = in_process_error(capsys, "simulate", *TINY, "--out", out)
    assert "my_notes.txt" in line
    assert (out / "my_notes.txt").read_text() == "do not delete"


def test_figures_in_place_keeps_the_runs_and_refuses_the_study_folder(made_study, tmp_path, capsys):
    out = copy_of(made_study, tmp_path)
    runs = snapshot(out / "runs")
    in_process_error(capsys, "figures", "--from", out, "--out", out)
    in_process_error(capsys, "figures", "--from", out, "--out", out / "runs")
    from study.__main__ import main

    assert main(["figures", "--from", str(out)]) == 0  # default <from>/figures: the study's own subfolder
    assert snapshot(out / "runs") == runs
    assert (out / "figures" / "fig6_position.png").is_file() and (out / "figures" / MANIFEST).is_file()


def test_outputs_have_normal_permissions(made_study):
    out = made_study
    umask = os.umask(0o022)
    os.umask(umask)
    assert out.stat().st_mode & 0o777 == 0o777 & ~umask


def test_stale_partial_of_a_dead_process_is_removed(tmp_path):
    out = tmp_path / "study"
    # a partial folder left by a process that no longer exists (pid far above pid_max is never alive)
    stale = tmp_path / f".study.partial-{2**22 + 7}-abc"
    stale.mkdir()
    (stale / ".softsmc-partial").touch()
    (stale / "big.bin").write_bytes(b"x" * 1000)
    foreign_hidden = tmp_path / ".study.partial-notours"
    foreign_hidden.mkdir()  # no marker: not ours, never removed
    assert study("simulate", *TINY, "--out", out).returncode == 0
    assert not stale.exists() and foreign_hidden.exists()


def test_sigkill_mid_run_then_rerun_leaves_no_partial(tmp_path):
    out = tmp_path / "study"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-m", "study", "simulate", "--set", "simulation.T=400", "--quiet",
                             "--out", str(out)], cwd=REPO, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while not list(tmp_path.glob(".study.partial-*")) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert list(tmp_path.glob(".study.partial-*")), "the run never started writing"
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    assert not out.exists()  # a killed run never looks complete
    assert study("simulate", *TINY, "--out", out).returncode == 0
    assert not list(tmp_path.glob(".study.*")), list(tmp_path.iterdir())


# ------------------------------------------------------------------ size checks before work
@pytest.mark.parametrize("sets, words", [
    (["simulation.T=1", "simulation.dt=1"], "only 1 sample"),
    (["simulation.decimation=100000"], "only 5 sample"),
    (["simulation.T=1e6", "simulation.dt=1e-6"], "TiB of memory"),
])
def test_size_check_refuses_before_work(tmp_path, capsys, sets, words):
    argv = [x for s in sets for x in ("--set", s)]
    line = in_process_error(capsys, "simulate", *argv, "--out", tmp_path / "o")
    assert words in line
    assert not (tmp_path / "o").exists() and not list(tmp_path.glob(".o.*"))  # refused before any work


def test_estimate_hand_values():
    from softsmc import core

    est = budget.estimate(T=2.0, dt=1e-3, decimation=10, runs=5, refinement_steps=100.0)
    assert est.samples_per_run == 200 and est.steps == 5 * 2000 + 100
    assert est.bytes == 200 * core.N_SIGNALS * 8 * (5 + budget.COPIES)


# ------------------------------------------------------------------ one error style
def test_binary_config_is_one_line(tmp_path, capsys):
    cfg = tmp_path / "cfg.toml"
    cfg.write_bytes(bytes(range(256)))
    assert str(cfg) in in_process_error(capsys, "simulate", "--config", cfg, "--out", tmp_path / "o")


def test_corrupt_parquet_in_figures_is_one_line(made_study, tmp_path, capsys):
    out = copy_of(made_study, tmp_path)
    (out / "runs" / "proposed.parquet").write_bytes(b"PAR1 not really")
    assert "proposed.parquet" in in_process_error(capsys, "figures", "--from", out, "--out", tmp_path / "f")


def test_foreign_parquet_in_figures_is_one_line(made_study, tmp_path, capsys):
    import pandas as pd

    out = copy_of(made_study, tmp_path)
    pd.DataFrame({"x": [1.0, 2.0]}).to_parquet(out / "runs" / "proposed.parquet")
    assert "proposed.parquet" in in_process_error(capsys, "figures", "--from", out, "--out", tmp_path / "f")


def test_cleanup_helpers_leave_no_scratch(tmp_path):
    out = tmp_path / "o"
    with pytest.raises(RuntimeError), io.atomic_dir(out, command="test") as tmp:
        (tmp / "half.csv").write_text("1")
        raise RuntimeError("boom")
    assert not out.exists() and not list(tmp_path.iterdir())
    shutil.rmtree(tmp_path, ignore_errors=True)


def test_table2_footnote_counts_the_marks_it_promises():
    import pandas as pd

    from study.simulation import tables

    rows = {f"{f}_agrees": [True, True] for f in tables.FLAGS}
    assert "no continuity/singularity verdict differs" in tables.footnote(pd.DataFrame(rows))
    rows[f"{tables.FLAGS[0]}_agrees"] = [False, True]
    assert "1 verdict(s) differ" in tables.footnote(pd.DataFrame(rows))


def test_help_states_defaults():
    proc = study("simulate", "--help")
    assert proc.returncode == 0
    assert "default results/simulation" in proc.stdout and "written by this package" in proc.stdout


def test_output_caught_mid_swap_by_a_kill_is_put_back(tmp_path):
    out = tmp_path / "study"
    with io.atomic_dir(out, command="test") as tmp:
        (tmp / "table.csv").write_text("1\n")
    # a kill between the two renames of the swap leaves the previous output unmarked in .NAME.old-PID-x
    dead = tmp_path / f".study.old-{2**22 + 9}-x"
    os.replace(out, dead)
    io.remove_stale(out)
    assert (out / "table.csv").read_text() == "1\n" and not dead.exists()


def test_swap_survives_a_signal_raised_inside_it(tmp_path, monkeypatch):
    """A stop signal during the swap is deferred to its end: the new output is in place, nothing lost."""
    from study.common import cli

    out = tmp_path / "study"
    with io.atomic_dir(out, command="test") as tmp:
        (tmp / "v").write_text("old")
    real_replace = os.replace

    def replace_then_signal(a, b):
        real_replace(a, b)
        cli._handler(signal.SIGTERM, None)  # what the installed handler does when SIGTERM arrives

    monkeypatch.setattr(io.os, "replace", replace_then_signal)
    with pytest.raises(cli.Interrupted), io.atomic_dir(out, command="test") as tmp:
        (tmp / "v").write_text("new")
    monkeypatch.undo()
    assert (out / "v").read_text() == "new"
    assert [p.name for p in tmp_path.iterdir()] == ["study"]


def test_an_experiment_run_folder_is_never_replaced(tmp_path):
    """A run's raw logs (a ``protected`` manifest) survive any command pointed at them."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "logs").mkdir()
    (run / "logs" / "part-0.parquet").write_bytes(b"raw")
    io.write_manifest(run, "python -m study experiment", extra={"protected": True, "what": "raw logs"})
    line = one_error_line(study("simulate", *TINY, "--out", run))
    assert "never replaced" in line and (run / "logs" / "part-0.parquet").read_bytes() == b"raw"


def test_a_second_signal_never_interrupts_a_shielded_cleanup():
    from study.common import cli

    order = []
    with pytest.raises(cli.Interrupted) as info, cli.stop_signals():
        try:
            cli._handler(signal.SIGINT, None)  # the first Ctrl-C
        finally:
            cli._handler(signal.SIGTERM, None)  # a second signal during the cleanup: recorded, not raised
            order.append("cleanup finished")
    assert order == ["cleanup finished"] and info.value.signum == signal.SIGINT


def test_an_unmarked_empty_partial_of_a_dead_process_is_removed(tmp_path):
    """Killed between creating its partial folder and marking it: the folder is empty, ours by name."""
    out = tmp_path / "study"
    empty = tmp_path / f".study.partial-{2**22 + 11}-abc"
    empty.mkdir()
    full = tmp_path / f".study.partial-{2**22 + 12}-abc"
    full.mkdir()
    (full / "thesis.tex").write_text("not ours: no mark")
    io.remove_stale(out)
    assert not empty.exists() and (full / "thesis.tex").is_file()
