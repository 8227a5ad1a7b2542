"""Issue 26 (third bad-input round) on the study command line: size checks, ranges, seeds, start-up
interrupts, empty curves, and the newcomer path (the README's list of outputs, phase lines).

Subprocesses run ``python -m study`` as a user would; the study is a short one (T = 0.5 s).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from study.common import budget, io
from study.common.io import StudyError

REPO = Path(__file__).resolve().parents[2]
SHORT = ["--set", "simulation.T=0.5", "--set", "refinement.T=0.05"]


def study(*argv, cwd=None, timeout=300):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "study", *map(str, argv)], cwd=cwd or REPO, env=env,
                          capture_output=True, text=True, timeout=timeout)


def in_process_error(capsys, *argv) -> str:
    """``python -m study ARGV`` in this process (no interpreter start-up): the one ``error:`` line, exit 2."""
    from study.__main__ import main

    assert main([str(a) for a in argv]) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    return lines[0]


@pytest.fixture(scope="module")
def full_study(tmp_path_factory):
    """Every output of the default study (ablations, errata effects, recording), on a short horizon."""
    out = tmp_path_factory.mktemp("full") / "simulation"
    proc = study("simulate", *SHORT, "--out", out)
    assert proc.returncode == 0, proc.stderr
    return out, proc


# ------------------------------------------------------------------ the newcomer path
def test_the_readme_lists_every_output_of_make_reproduce(full_study):
    out, _ = full_study
    readme = (REPO / "README.md").read_text()
    written = json.loads((out / "timings.json").read_text())["written"]
    assert {"errata_effects.csv", "errata_effects.parquet", "timings.json", "ablations.csv"} <= set(written)
    for name in written:
        shown = {"runs/": "runs/<scheme>.parquet"}.get(name, name)
        assert f"`{shown}`" in readme or f"`{shown}` /" in readme, name
    for run in sorted(p.stem for p in (out / "runs").glob("*.parquet")):
        if run.startswith("proposed-"):  # the ablation runs are named
            assert f"`{run}`" in readme, run
    assert "source .venv/bin/activate" in readme and ".venv/bin/python -m study" in readme
    assert "ruff" in readme.split("## Commands")[0]


def test_a_run_outside_a_terminal_prints_one_line_per_phase(full_study):
    _, proc = full_study
    phases = [ln for ln in proc.stderr.splitlines() if ln.startswith("simulate [")]
    # the figures start as soon as the study's own runs are done, before the ablations and refinement runs end
    assert [p.split("]: ", 1)[1].split(" ")[0] for p in phases] == ["simulating", "Figures", "Table", "the", "the",
                                                                     "the"]
    # the errata reruns go beside the recording's series; the report is written once they are in, and the
    # recording's Verdict tab, which shows the claims, errata and effects (issue 23), is logged after it
    assert "errata" in phases[3] and "recording" in phases[4] and "report" in phases[5]


# ------------------------------------------------------------------ G09: empty curves are named
def test_a_run_whose_q_is_all_nan_is_drawn_with_a_warning(full_study, tmp_path, capsys):
    import shutil

    src, _ = full_study
    copy = tmp_path / "study"
    shutil.copytree(src, copy)
    df, meta = io.read_parquet(copy / "runs" / "proposed.parquet")
    df["q"] = np.nan
    io.write_parquet(df, copy / "runs" / "proposed.parquet", {k: v for k, v in meta.items()
                                                              if k != "softsmc_version"})
    from study.__main__ import main

    assert main(["figures", "--from", str(copy), "--out", str(tmp_path / "figs")]) == 0
    assert "warning: proposed: column 'q' holds no finite value" in capsys.readouterr().err
    assert main(["figures", "--from", str(src), "--out", str(tmp_path / "figs2")]) == 0
    assert "warning" not in capsys.readouterr().err  # the intact study: no word


# ------------------------------------------------------------------ E07: the experiment's size, up front
@pytest.mark.parametrize("duration, words", [
    ("1e12", "ticks per scheme; they need about"), ("1e6", "of memory"), ("0.1", "records only 20 tick(s)"),
])
def test_an_experiment_too_long_or_too_short_is_refused_before_the_rig_opens(tmp_path, capsys, duration, words):
    line = in_process_error(capsys, "experiment", "--duration", duration, "--out", tmp_path / "exp")
    assert words in line and f"--duration {float(duration):g} s at 200 Hz" in line
    assert not (tmp_path / "exp").exists()


def test_outputs_that_would_not_fit_on_the_disk_are_refused(tmp_path):
    free = budget.free_disk(tmp_path)
    budget.check_disk(1.0, tmp_path / "new" / "out", "test", "hint")  # a missing folder: its first existing parent
    with pytest.raises(StudyError, match=r"test: the outputs need about .* on disk, more than 90% of the .* free"):
        budget.check_disk(free, tmp_path, "test", "hint")
    # 600 B per tick and scheme, measured on a 20 s run (docs: EXPERIMENT_DISK_PER_TICK)
    assert budget.check_experiment(40.0, 200.0, 4, tmp_path, quiet=True) == 40 * 200 * 4 * 600


# ------------------------------------------------------------------ E19: seeds
@pytest.mark.parametrize("argv", [["experiment", "--seed", "-1"], ["experiment", "--seed", str(2**32)],
                                  ["montecarlo", "--seed", "-1"]])
def test_a_seed_outside_numpys_range_is_one_line(tmp_path, capsys, argv):
    line = in_process_error(capsys, *argv, "--out", tmp_path / "o")
    assert "must be an integer in [0, 4294967295]" in line


# ------------------------------------------------------------------ C37: every setting gets a range
def _numeric_leaves(sch: dict) -> list[tuple[str, dict]]:
    defs = sch.get("$defs", {})
    found = []

    def walk(n, path):
        while "$ref" in n:
            n = defs[n["$ref"].split("/")[-1]]
        for alt in n.get("anyOf", []):
            walk(alt, path)
        if n.get("type") == "object":
            for k, sub in n.get("properties", {}).items():
                walk(sub, (*path, k))
        elif n.get("type") == "array" and "items" in n:
            walk(n["items"], path)
        elif n.get("type") in ("number", "integer") and "const" not in n:
            found.append((".".join(path), n))

    walk(sch, ())
    return found


@pytest.mark.parametrize("pipeline", ["simulation", "montecarlo"])
def test_every_number_of_the_study_settings_has_an_upper_bound_in_its_schema(pipeline):
    from study.settings.command import schema

    leaves = _numeric_leaves(schema(pipeline))
    assert len(leaves) > (150 if pipeline == "simulation" else 15)  # the gains, the draws: every leaf is seen
    unbounded = [k for k, n in leaves if "maximum" not in n and "exclusiveMaximum" not in n]
    assert unbounded == []


@pytest.mark.parametrize("pipeline", ["simulation", "montecarlo", "experiment", "twin"])
def test_a_huge_value_of_any_number_is_refused_when_loaded(pipeline):
    """C37: output.figure_width_px=10000000 ran the whole study, then matplotlib raised."""
    from study.settings.command import resolved, schema

    if pipeline in ("simulation", "montecarlo"):
        keys = sorted({k for k, _ in _numeric_leaves(schema(pipeline))} - {"schema_version"})
    else:
        from study.settings import experiment as rc

        cls = rc.ExperimentConfig if pipeline == "experiment" else rc.TwinConfig
        keys = sorted(f"{t}.{k}" for t, ks in rc.layout(cls, skip={"mechanics": rc.FROM_GAIN_SET}).items()
                      for k, f in ks.items()
                      if _is_number(resolved(pipeline, None, []), f))
    assert keys
    accepted = []
    for key in keys:
        try:
            resolved(pipeline, None, [f"{key}=1e300"])
        except StudyError:
            continue
        accepted.append(key)
    assert accepted == []


def _is_number(values: dict, field: tuple[str, ...]) -> bool:
    v = values
    for part in field:
        v = v[part]
    return isinstance(v, int | float) and not isinstance(v, bool)


# ------------------------------------------------------------------ I01: Ctrl-C while starting
def test_ctrl_c_during_the_start_up_imports_is_one_line_and_130(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    # started as from a terminal: SIGINT at its default (a suite run in the background, or by a CI runner,
    # hands its children SIGINT ignored, and a program that inherits an ignored SIGINT rightly keeps ignoring it)
    proc = subprocess.Popen([sys.executable, "-m", "study", "simulate", "--out", str(tmp_path / "o")], cwd=REPO,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    _wait_for_the_start_up_imports(proc.pid)  # inside main(), while build_parser imports the pipelines
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and err.strip().splitlines()[-1].startswith("interrupted (SIGINT)")
    assert not (tmp_path / "o").exists()


def _wait_for_the_start_up_imports(pid: int, timeout: float = 60.0) -> None:
    """Until the command's own imports run (numpy's extension is mapped: build_parser imports the pipelines).
    Earlier, during the interpreter's own `site` import, a SIGINT is Python's fatal error, not this package's."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            if "_multiarray_umath" in Path(f"/proc/{pid}/maps").read_text():
                return
        except OSError:
            pass
        time.sleep(0.01)
    raise AssertionError("the command never started importing its pipelines")


def test_a_closed_pipe_ends_quietly():
    proc = subprocess.run(f"{sys.executable} -m study settings | head -1", shell=True, cwd=REPO,
                          capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=120)
    assert proc.stdout.startswith("source = ") and "Traceback" not in proc.stderr


# ------------------------------------------------------------------ X02: a current run folder is not "old layout"
def test_a_run_folder_given_as_the_experiment_out_is_named_as_such(tmp_path, capsys):
    run = tmp_path / "exp" / "20261214T172326Z-sim"
    (run / "logs").mkdir(parents=True)
    (run / "logs" / "run.json").write_text("{}")
    io.write_manifest(run, "python -m study experiment", extra={"kind": "experiment-run", "protected": True})
    line = in_process_error(capsys, "experiment", "--duration", "1", "--out", run)
    assert "is itself a run folder of this command" in line and str(run.parent) in line and "old layout" not in line


# ------------------------------------------------------------------ X06: a calibration for other volts, when loaded
@pytest.mark.parametrize("valid, words", [((1017.9, 2374.9), "is not a range of a flex divider's volts"),
                                          ((5.0, 10.0), "lies outside the flex voltages the rig accepts")])
def test_a_calibration_for_other_volts_is_refused_before_the_run(tmp_path, capsys, valid, words):
    from calibration.model import VoltageToAngle

    cal = VoltageToAngle(kind="poly", coefficients=(0.0, 90.0), v_center=valid[0], v_scale=1.0, valid_volts=valid)
    path = cal.save(tmp_path / "calibration.json")
    line = in_process_error(capsys, "experiment", "--duration", "1", "--calibration", path, "--out", tmp_path / "exp")
    assert words in line and not (tmp_path / "exp").exists()
