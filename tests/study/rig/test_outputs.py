"""The experiment's outputs never damage an earlier run; bad inputs get one-line errors (issue 9)."""

import hashlib
import json
import re
from pathlib import Path

import pandas as pd
import pytest

from study.__main__ import main
from study.experiment.rig.logs import read_log


def latest(out: Path) -> Path:
    return out / (out / "latest").readlink()


def snapshot(folder: Path) -> dict[str, str]:
    """Every entry under ``folder`` (symlinks by target) with its content hash: a byte-identical check."""
    snap = {}
    for p in sorted(folder.rglob("*")):
        rel = p.relative_to(folder).as_posix()
        if p.is_symlink():
            snap[rel] = "-> " + str(p.readlink())
        elif p.is_file():
            snap[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
        else:
            snap[rel] = "dir"
    return snap


def one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


def sim(out, *extra, scheme="proposed", duration="1"):
    return main(["experiment", "--rig", "sim", "--scheme", scheme, "--duration", duration, "--out", str(out), *extra])


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """Two runs into one --out: a two-scheme run, then a proposed-only run."""
    out = tmp_path_factory.mktemp("outputs") / "exp"
    assert sim(out, scheme="sto-lsm,proposed") == 0
    first = latest(out)
    before = snapshot(first)
    assert sim(out) == 0
    return out, first, before


def test_each_run_gets_a_new_folder_and_latest_names_the_second(two_runs):
    out, first, before = two_runs
    runs = sorted(p.name for p in out.iterdir() if p.name != "latest")
    assert len(runs) == 2 and runs[0] == first.name
    assert (out / "latest").readlink() == Path(runs[1])  # relative link: the folder can be moved
    # never an existing name: a second run within the same second is named <stamp>-sim-2
    assert re.search(r"-sim(-\d+)?$", runs[1]) and runs[1] != runs[0]
    assert snapshot(first) == before  # `--scheme proposed` into the same --out left the first run untouched
    assert sorted(p.name for p in (first / "logs").iterdir() if p.is_dir()) == ["proposed", "sto-lsm"]
    second = latest(out)
    assert sorted(p.name for p in (second / "logs").iterdir() if p.is_dir()) == ["proposed"]
    assert (second / "analysis" / "summary.md").is_file()


def test_failed_serial_start_writes_nothing(two_runs, capsys):
    out, first, _ = two_runs
    before = snapshot(out)
    assert main(["experiment", "--rig", "serial:/dev/nonexistent", "--out", str(out)]) == 2
    assert "/dev/nonexistent" in one_error_line(capsys.readouterr().err)
    assert snapshot(out) == before  # every run byte-identical, no new folder, latest unchanged


def test_bad_duration_is_one_line_naming_it(tmp_path, capsys):
    for value in ("0", "inf", "nan", "-2"):
        assert sim(tmp_path / "d", duration=value) == 2
        assert "--duration" in one_error_line(capsys.readouterr().err)
    assert not (tmp_path / "d").exists()


def test_foreign_files_refuse_and_survive(tmp_path, capsys):
    out = tmp_path / "mine"
    (out / "sub").mkdir(parents=True)
    (out / "thesis.tex").write_text("my thesis")
    (out / "sub" / "data.csv").write_text("1,2\n")
    before = snapshot(out)
    assert sim(out) == 2
    assert "thesis.tex" in one_error_line(capsys.readouterr().err)
    assert snapshot(out) == before


def test_old_layout_and_other_outputs_are_not_run_folders(two_runs, tmp_path, capsys):
    out, first, _ = two_runs
    # a run folder is not a folder of runs (its logs/ and analysis/ are not runs): refused, untouched
    before = snapshot(first)
    assert sim(first) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "is itself a run folder of this command" in line and str(first.parent) in line  # X02: not "old layout"
    assert snapshot(first) == before
    # an experiment folder of the old layout (logs/ and analysis/ directly in --out)
    old = tmp_path / "old"
    (old / "logs").mkdir(parents=True)
    (old / "logs" / "run.json").write_text("{}")
    assert sim(old) == 2
    assert "old layout" in one_error_line(capsys.readouterr().err)
    # an output folder another command of this package owns (its manifest) is not a folder of runs either
    other = tmp_path / "other"
    other.mkdir()
    (other / "table.csv").write_text("a\n")
    from study.common.io import write_manifest

    write_manifest(other, "python -m study simulate")
    assert sim(other) == 2
    assert "table.csv" in one_error_line(capsys.readouterr().err)
    assert sorted(p.name for p in other.iterdir()) == [".softsmc-manifest.json", "table.csv"]


def test_git_repository_top_is_refused(tmp_path, monkeypatch, capsys):
    repo = tmp_path / "clone"
    (repo / ".git").mkdir(parents=True)
    (repo / ".git" / "HEAD").write_text("ref: refs/heads/main\n")
    monkeypatch.chdir(repo)
    assert sim(".") == 2
    assert "git repository" in one_error_line(capsys.readouterr().err)
    assert sorted(p.name for p in repo.iterdir()) == [".git"]


def test_analyze_into_the_run_itself_refuses_and_keeps_the_logs(two_runs, capsys):
    out, first, before = two_runs
    for target in (first, first / "logs", first / "logs" / "proposed"):
        assert main(["analyze-experiment", str(first), "--out", str(target)]) == 2
        assert "the input" in one_error_line(capsys.readouterr().err)
    assert snapshot(first) == before


def test_in_place_analysis_keeps_its_inputs(two_runs):
    out, first, _ = two_runs
    logs_before = snapshot(first / "logs")
    table = (first / "analysis" / "experiment_rmse.csv").read_text()
    assert main(["analyze-experiment", str(out)]) == 0  # the --out folder: its latest run
    assert main(["analyze-experiment", str(first)]) == 0  # a run folder: RUN/analysis, replaced
    assert snapshot(first / "logs") == logs_before
    assert (first / "analysis" / "experiment_rmse.csv").read_text() == table
    manifest = json.loads((first / "analysis" / ".softsmc-manifest.json").read_text())
    assert manifest["command"] == "python -m study analyze-experiment"


@pytest.fixture
def copy_of_run(two_runs, tmp_path):
    import shutil

    _, first, _ = two_runs
    dst = tmp_path / "copy"
    shutil.copytree(first, dst, symlinks=True)
    shutil.rmtree(dst / "analysis")
    return dst


@pytest.mark.parametrize("case", ["garbage-run-json", "binary-run-json", "run-json-missing-key", "part-not-parquet",
                                  "truncated-part", "foreign-parquet", "part-missing-column", "summary-garbage"])
def test_corrupt_inputs_are_one_line_errors(copy_of_run, case, capsys):
    logs = copy_of_run / "logs"
    part = logs / "proposed" / "part-00000.parquet"
    target = {"garbage-run-json": logs / "run.json", "binary-run-json": logs / "run.json",
              "run-json-missing-key": logs / "run.json", "summary-garbage": logs / "proposed" / "summary.json"}.get(
        case, part)
    if case == "garbage-run-json" or case == "summary-garbage":
        target.write_text("{ this is not json")
    elif case == "binary-run-json":
        target.write_bytes(b"\x00\xff\xfe\x89PNG")
    elif case == "run-json-missing-key":
        meta = json.loads(target.read_text())
        del meta["rate_hz"]
        target.write_text(json.dumps(meta))
    elif case == "part-not-parquet":
        target.write_bytes(b"PAR1 but not really parquet" * 10)
    elif case == "truncated-part":
        target.write_bytes(part.read_bytes()[:-100])
    elif case == "foreign-parquet":
        pd.DataFrame({"x": [1.0, 2.0]}).to_parquet(target)  # no softsmc metadata, no log columns
    elif case == "part-missing-column":
        df = read_log(logs / "proposed")
        import pyarrow as pa
        import pyarrow.parquet as pq

        meta = pq.read_schema(target).metadata
        t = pa.Table.from_pandas(df.drop(columns=["qh2"]), preserve_index=False)
        pq.write_table(t.replace_schema_metadata({b"softsmc": meta[b"softsmc"]}), target)
    before = snapshot(copy_of_run)
    assert main(["analyze-experiment", str(copy_of_run)]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert str(target) in line, line
    if case == "part-missing-column":
        assert "qh2" in line
    assert snapshot(copy_of_run) == before  # nothing written, nothing repaired
    if case != "summary-garbage":  # replay reads the same files through the same readers
        assert main(["experiment", "--rig", f"replay:{copy_of_run}", "--scheme", "proposed",
                     "--out", str(copy_of_run.parent / "replayed")]) == 2
        assert str(target) in one_error_line(capsys.readouterr().err)
        assert not (copy_of_run.parent / "replayed").exists()


def test_stopped_run_gets_no_analysis_and_says_so(tmp_path, capsys):
    """A safety stop (an angle below [safety].angle_min at t = 0): exit 1, no analysis, status 'stopped'."""
    dst = tmp_path / "stopped"
    assert main(["experiment", "--rig", "sim", "--scheme", "proposed", "--duration", "1", "--set",
                 "safety.angle_min=0.05", "--out", str(dst)]) == 1
    captured = capsys.readouterr().out
    assert "run STOPPED: proposed: sensor_out_of_range" in captured
    assert "no analysis was written" in captured and "the twin's actuator was vented" in captured
    run = latest(dst)
    assert not (run / "analysis").exists()
    assert json.loads((run / "logs" / "run_summary.json").read_text())["status"] == "stopped"
    summ = json.loads((run / "logs" / "proposed" / "summary.json").read_text())
    assert summ["stop_reason"] == "sensor_out_of_range"
    assert json.loads((run / ".softsmc-manifest.json").read_text())["status"] == "stopped"


def test_a_replay_longer_than_its_log_is_refused_up_front(two_runs, tmp_path, capsys):
    """E14/X16: the length of each scheme's log is known before the replay starts (it used to run and stop at
    end_of_log, exit 1); the source run is an input and stays untouched."""
    out, first, _ = two_runs
    before = snapshot(first)
    dst = tmp_path / "replays"
    assert main(["experiment", "--rig", f"replay:{first}", "--scheme", "proposed", "--duration", "3",
                 "--out", str(dst)]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "--duration 3 s is longer than the log of proposed" in line and "(200 ticks = 1 s)" in line
    assert main(["experiment", "--rig", f"replay:{first}", "--scheme", "hosm-lsm", "--out", str(dst)]) == 2
    assert "has no logged run of scheme(s) hosm-lsm; it logged: sto-lsm (1 s), proposed (1 s)" in \
        capsys.readouterr().err
    assert not dst.exists() and snapshot(first) == before


def test_replay_beside_its_source_run(two_runs):
    """Replaying into the --out that holds the source adds a run folder and leaves the source alone."""
    out, first, _ = two_runs
    before = snapshot(first)
    n = len(list(out.iterdir()))
    assert main(["experiment", "--rig", f"replay:{first}", "--scheme", "proposed", "--out", str(out)]) == 0
    assert len(list(out.iterdir())) == n + 1 and latest(out).name.endswith("-replay")
    assert snapshot(first) == before
    assert main(["experiment", "--rig", f"replay:{first}", "--out", str(first / "logs" / "x")]) == 2


def test_silent_board_is_one_line_and_a_failed_run(two_runs, capsys):
    """A port that opens but never acknowledges START: exit 2 with one line; the attempt is a 'failed' run
    folder (the rig had opened), the earlier runs are untouched."""
    import os
    import tty

    out, first, _ = two_runs
    before = snapshot(first)
    master, slave = os.openpty()
    try:
        tty.setraw(slave)
        rc = main(["experiment", "--rig", f"serial:{os.ttyname(slave)}", "--scheme", "proposed", "--duration", "1",
                   "--out", str(out)])
    finally:
        os.close(master)
        os.close(slave)
    assert rc == 2
    err = capsys.readouterr().err.splitlines()
    errors = [ln for ln in err if ln.startswith("error: ")]
    assert len(errors) == 1 and err[-1] == errors[0] and "Traceback" not in "\n".join(err)  # after the progress lines
    assert "START" in errors[0] and "failed run" in errors[0]
    run = latest(out)
    assert run.name.endswith("-serial") and not (run / "analysis").exists()
    assert json.loads((run / "logs" / "run_summary.json").read_text())["status"] == "failed"
    assert json.loads((run / "logs" / "proposed" / "summary.json").read_text())["stop_reason"] == "start_timeout"
    assert snapshot(first) == before


def test_latest_pointer_text_file_and_crashed_runs_are_resolved(tmp_path):
    """Where symlinks fail the pointer is a LATEST text file; a run with only its running marker is ours."""
    from study.experiment.rig.logs import RUN_MARKER, is_run_dir, latest_run, log_folder

    root = tmp_path / "runs"
    for name in ("20260101T000000Z-sim", "20260102T000000Z-serial"):
        (root / name / "logs").mkdir(parents=True)
        (root / name / RUN_MARKER).write_text(json.dumps({"kind": "experiment-run", "pid": 1 << 30}) + "\n")
        (root / name / "logs" / "run.json").write_text("{}")
    (root / "LATEST").write_text("20260101T000000Z-sim\n")
    assert is_run_dir(root / "20260102T000000Z-serial")  # crashed (a dead PID in its marker): still ours
    assert latest_run(root) == root / "20260101T000000Z-sim"  # the pointer, not the newest name
    assert log_folder(root) == root / "20260101T000000Z-sim" / "logs"
    (root / "LATEST").unlink()
    assert latest_run(root) == root / "20260102T000000Z-serial"  # no pointer: the newest run by name
    (root / "stray").mkdir()
    assert not is_run_dir(root / "stray")


def test_help_states_defaults_and_what_happens_to_out(capsys):
    with pytest.raises(SystemExit):
        main(["experiment", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "default results/experiment" in text and "NEW folder" in text and "earlier runs are never touched" in text
    assert "default sim" in text and "default all" in text and "experiment.toml's 40" in text
    with pytest.raises(SystemExit):
        main(["analyze-experiment", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "default: RUN/analysis" in text and "inside the run's logs is refused" in text
