"""Stop signals on real command lines (subprocesses): fast exits, clean folders, no stray workers.

Each test starts a command that would run for minutes, waits until it is really working
(its partial output folder exists; for Monte Carlo its worker processes run), then
signals it. Checked: the exit status (130 for SIGINT, 143 for SIGTERM), that it ends
(within :data:`HANG_S`, a hang guard, not a speed test: about a second is the goal, and no test
asserts a wall time on a shared machine), no traceback,
no partial folder, an earlier complete ``--out`` byte-identical, and every child
process gone (read from ``/proc`` before the signal).
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from study.__main__ import main
from study.common.io import write_manifest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")

#: a process still running this long after the signal hangs (the goal is about one second; a loaded
#: 2-core machine once took 5.8 s, so a tight limit only measured the machine)
HANG_S = 60.0
#: minutes of compiled runs queued on two threads (1 s each would end before a slow stop did)
LONG_SIMULATE = ["simulate", "--set", "simulation.T=2000", "--set", "simulation.decimation=1000", "--quiet"]
#: chunks of 4 draws run on the batched evaluator's generic kernel (fewer than softsmc.batch.SPECIALISE_MIN runs of a
#: scheme): the automatic chunk (64 draws) would first compile the wide kernel of every scheme (about 10 s each
#: with a cold numba cache), which no other default test needs; what is stopped, and how, is the same
LONG_MONTECARLO = ["montecarlo", "--draws", "1000", "--workers", "2", "--no-progress", "--set", "run.chunk=4"]


def _children(pid: int) -> set[int]:
    kids: set[int] = set()
    for f in Path(f"/proc/{pid}/task").glob("*/children"):
        try:
            kids |= {int(x) for x in f.read_text().split()}
        except OSError:
            pass
    return kids


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"  # a zombie has exited (its new parent reaps it)


def _wait_gone(pids, timeout: float) -> list[int]:
    end = time.monotonic() + timeout
    while time.monotonic() < end and any(_alive(p) for p in pids):
        time.sleep(0.05)
    return sorted(p for p in pids if _alive(p))


def _previous_output(out: Path) -> bytes:
    """A complete earlier output of this package (manifest and all)."""
    out.mkdir(parents=True)
    (out / "table2.csv").write_text("scheme,rmse\nproposed,0.1\n")
    write_manifest(out, "python -m study simulate")
    return (out / "table2.csv").read_bytes()


def _start(args: list[str], out: Path, workers: int = 0, settle: float = 0.5) -> subprocess.Popen:
    """Start ``python -m study ARGS --out OUT``; return once it is working (and its workers run).

    Output goes to files, not pipes: a stray worker holding a pipe open would block the reader.
    """
    log = out.parent.parent / f"{out.name}-{time.monotonic_ns()}.log"
    with open(log, "w") as fh:
        proc = subprocess.Popen([sys.executable, "-m", "study", *args, "--out", str(out)], stdout=fh, stderr=fh)
    proc.log = log
    end = time.monotonic() + 90
    while time.monotonic() < end and proc.poll() is None:
        partial = list(out.parent.glob(f".{out.name}.partial-*"))
        if partial and len(_children(proc.pid)) >= workers:
            break
        time.sleep(0.05)
    assert proc.poll() is None, log.read_text()
    time.sleep(settle)  # inside the compiled loops by now
    return proc


def _stop(proc: subprocess.Popen, sig: int, times: int = 1) -> tuple[float, str]:
    t0 = time.monotonic()
    for _ in range(times):
        proc.send_signal(sig)
        time.sleep(0.05)
    try:
        proc.wait(timeout=HANG_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        pytest.fail(f"still running {HANG_S:g} s after {signal.Signals(sig).name}")
    return time.monotonic() - t0, proc.log.read_text()


def _assert_clean(out: Path, old: bytes) -> None:
    assert sorted(p.name for p in out.parent.iterdir()) == [out.name]  # no .NAME.partial-* left
    assert (out / "table2.csv").read_bytes() == old


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130),
                                       pytest.param(signal.SIGTERM, 143, marks=pytest.mark.slow)])  # same path
def test_one_signal_stops_a_long_simulate(tmp_path, sig, code):
    out = tmp_path / "runs" / "sim"
    old = _previous_output(out)
    proc = _start(LONG_SIMULATE, out)
    _, err = _stop(proc, sig)
    assert proc.returncode == code, err
    assert "Traceback" not in err and f"interrupted ({signal.Signals(sig).name})" in err
    _assert_clean(out, old)


def test_repeated_ctrl_c_never_shows_a_traceback(tmp_path):
    out = tmp_path / "runs" / "sim"
    old = _previous_output(out)
    proc = _start(LONG_SIMULATE, out)
    _, err = _stop(proc, signal.SIGINT, times=3)
    # the first press stops the run; later ones are only recorded (study.common.cli), even during the exit
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    _assert_clean(out, old)


#: the default suite stops one sweep (SIGINT, local workers); SIGTERM and the Dask cluster (its start-up alone
#: takes seconds) run in the full suite (make test-all): the same code path, one more way in
@pytest.mark.parametrize("sig, code, scheduler", [
    (signal.SIGINT, 130, "local"),
    pytest.param(signal.SIGTERM, 143, "local", marks=pytest.mark.slow),
    pytest.param(signal.SIGINT, 130, "dask", marks=pytest.mark.slow),
])  # fmt: skip
def test_one_signal_stops_montecarlo_and_its_workers(tmp_path, sig, code, scheduler):
    out = tmp_path / "runs" / "mc"
    old = _previous_output(out)
    # Dask's worker processes appear while the cluster still starts (a signal then waits for it)
    proc = _start([*LONG_MONTECARLO, "--scheduler", scheduler], out, workers=2,
                  settle=2.0 if scheduler == "dask" else 0.5)
    kids = _children(proc.pid)
    assert len(kids) >= 2
    _, err = _stop(proc, sig)
    assert proc.returncode == code, err
    assert "Traceback" not in err
    assert _wait_gone(kids, HANG_S) == []  # every worker ends (a stray one would sleep on for minutes)
    _assert_clean(out, old)


@pytest.mark.parametrize("scheduler", ["local", pytest.param("dask", marks=pytest.mark.slow)])
def test_sigkill_of_montecarlo_takes_its_workers_and_a_rerun_cleans_up(tmp_path, scheduler):
    out = tmp_path / "runs" / "mc"
    proc = _start([*LONG_MONTECARLO, "--scheduler", scheduler], out, workers=2)
    kids = _children(proc.pid)
    assert len(kids) >= 2
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert _wait_gone(kids, HANG_S) == []  # workers (and the resource tracker) exit with their parent (hang guard)
    assert list(out.parent.glob(".mc.partial-*"))  # what SIGKILL leaves behind...
    assert main(["montecarlo", "--draws", "1", "--workers", "1", "--no-progress", "--out", str(out),
                 "--set", "simulation.T=0.3", "--set", "simulation.decimation=10"]) == 0
    assert sorted(p.name for p in out.parent.iterdir()) == ["mc"]  # ...the next run into the same --out removes
    assert (out / "metrics.parquet").is_file()
