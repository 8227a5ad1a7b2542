"""The figure child of ``python -m study simulate``, forked at start-up (study.simulation.drawing, issue 24)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import study.__main__ as cli
from study.simulation import drawing
from study.simulation.figures import FIGURES

REPO = Path(__file__).resolve().parents[2]
TINY = ["--set", "simulation.T=0.3", "--set", "refinement.T=0.05", "--set", "output.errata_effects=false",
        "--set", "output.recording=false", "--set", "output.ablations=false", "--quiet"]


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"


@pytest.fixture
def forks(monkeypatch):
    """The pids of the early children main() forks in this process."""
    pids: list[int] = []
    real = drawing.fork_early

    def fork():
        real()
        pids.append(drawing._early[-1].job.pid)

    monkeypatch.setattr(drawing, "fork_early", fork)
    yield pids
    drawing.discard_early()


def test_a_command_line_that_fails_to_parse_kills_the_early_child(forks, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["study", "simulate", "--no-such-option"])
    with pytest.raises(SystemExit) as info:
        cli.main()
    assert info.value.code == 2 and "--no-such-option" in capsys.readouterr().err
    assert len(forks) == 1 and drawing._early == []
    assert _gone(forks[0])  # killed and reaped


def test_help_and_in_process_calls_fork_nothing_early(forks, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["study", "simulate", "--help"])
    with pytest.raises(SystemExit):
        cli.main()
    assert "--out" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        cli.main(["simulate", "--no-such-option"])  # a caller's argument list: its own child, forked in run()
    assert forks == [] and drawing._early == []


def test_the_command_line_draws_with_its_early_child_and_leaves_no_file(tmp_path):
    """End to end on the real command line: the early child draws every figure; the temporary folder the
    processes use stays empty; OpenBLAS was given one thread."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {**os.environ, "TMPDIR": str(tmp)}
    env.pop("OPENBLAS_NUM_THREADS", None)
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "study", "simulate", *TINY, "--out", str(out)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in (out / "figures").glob("*.png")) == sorted(f"{n}.png" for n in FIGURES)
    assert os.listdir(tmp) == []


def test_one_blas_thread_is_set_only_for_its_commands_and_never_over_the_callers():
    probe = ("import os, sys; import study.__main__ as m; sys.argv = ['study', sys.argv[1], '--help'];\n"
             "try: m.main()\nexcept SystemExit: pass\nprint(os.environ.get('OPENBLAS_NUM_THREADS'), file=sys.stderr)")
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}

    def blas(command: str, **extra) -> str:
        return subprocess.run([sys.executable, "-c", probe, command], cwd=REPO, env={**env, **extra},
                              capture_output=True, text=True, timeout=120).stderr.strip().splitlines()[-1]

    assert blas("simulate") == "1"
    assert blas("montecarlo") == "None"
    assert blas("simulate", OPENBLAS_NUM_THREADS="2") == "2"


def test_the_early_helper_imports_nothing_heavy_before_it_forks():
    """What ``study.__main__`` imports before the fork: the standard library and the light study modules only
    (a heavy import there would run before the fork, on one core, and undo the point of forking early)."""
    probe = ("import sys, study.__main__, study.common.forked, study.simulation.drawing\n"
             "print(sorted(m for m in sys.modules if m.split('.')[0] in ('numpy', 'pandas', 'numba', 'softsmc', "
             "'matplotlib', 'rerun', 'tqdm', 'pyarrow', 'pydantic')))")
    out = subprocess.run([sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True, timeout=120,
                         check=True).stdout.strip()
    assert out == "[]"
