"""Signals and crashes of a running experiment (subprocesses): SIGINT, SIGTERM and SIGHUP stop it like
Ctrl-C (vent, STOP, flush, close the recording, summary); a second signal never skips that; after a
SIGKILL, analyze-experiment works on the partial logs and repairs the recording (issue 10)."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from study.__main__ import main
from study.experiment.rig.logs import read_log
from study.experiment.rig.record import count_rows, entity, verify

ROOT = Path(__file__).resolve().parents[3]


#: a hang guard, not a speed limit: a stopped run still running this long hangs (a loaded 2-core machine slows a
#: clean stop tenfold; no test asserts a wall time)
HANG_S = 120.0


def latest(out: Path) -> Path:
    return out / (out / "latest").readlink()


def start(out, rig="sim", *extra, schemes="proposed", duration="30"):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "study", "experiment", "--rig", rig, "--realtime",
                             "--scheme", schemes, "--duration", duration, "--out", str(out), *extra],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def wait_parts(out, n, proc, timeout=60):
    """Wait until the running experiment has written ``n`` log parts; returns its run folder."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if (out / "latest").is_symlink():
            run = latest(out)
            if len(list((run / "logs" / "proposed").glob("part-*.parquet"))) >= n:
                return run
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError("no log parts appeared")


def stop_with(proc, *signums, gap=0.002):
    t0 = time.monotonic()
    for i, s in enumerate(signums):
        if i and gap:
            time.sleep(gap)
        proc.send_signal(s)
    stdout, stderr = proc.communicate(timeout=HANG_S)
    return stdout.decode(), stderr.decode(), time.monotonic() - t0


def check_closed_run(run, status="interrupted"):
    """What every clean stop leaves: summary, flushed logs, a verified recording, the manifest, no analysis."""
    summ = json.loads((run / "logs" / "proposed" / "summary.json").read_text())
    assert summ["stop_reason"] == "interrupted"
    n = len(read_log(run / "logs" / "proposed"))
    assert n == summ["log_rows"] == summ["ticks"] and n > 0  # flushed: every tick's row is on disk
    seg = run / "logs" / "proposed" / "recording.rrd"
    assert verify(seg) is None  # `rerun rrd verify`: footer written
    assert count_rows(seg, entity("proposed", "angle")) == n
    assert json.loads((run / "logs" / "run_summary.json").read_text())["status"] == status
    assert json.loads((run / ".softsmc-manifest.json").read_text())["status"] == status
    assert not (run / ".softsmc-running").exists()
    assert not (run / "analysis").exists()  # a stopped run never looks complete
    return summ


#: SIGHUP takes the same handler as SIGTERM and SIGINT (study.common.cli.STOP_SIGNALS): run by `make test-all`
@pytest.mark.parametrize("signum", [signal.SIGTERM, pytest.param(signal.SIGHUP, marks=pytest.mark.slow), signal.SIGINT],
                         ids=lambda s: s.name)
def test_stop_signal_vents_flushes_and_closes(tmp_path, signum):
    out = tmp_path / "sig"
    proc = start(out)
    run = wait_parts(out, 2, proc)
    stdout, stderr, took = stop_with(proc, signum)
    assert proc.returncode == 128 + signum, stderr
    assert "run INTERRUPTED: proposed: interrupted" in stdout and signum.name in stdout
    assert "the twin's actuator was vented" in stdout
    summ = check_closed_run(run)
    assert summ["signals"] == [signum.name] and summ["stop_detail"] == f"signal {signum.name}"
    assert summ["vent_acknowledged"] is True


def test_double_sigint_2ms_apart_still_closes_everything(tmp_path):
    out = tmp_path / "double"
    proc = start(out)
    run = wait_parts(out, 2, proc)
    stdout, stderr, took = stop_with(proc, signal.SIGINT, signal.SIGINT)
    assert proc.returncode == 130, stderr
    summ = check_closed_run(run)
    assert summ["signals"] == ["SIGINT", "SIGINT"] and summ["vent_acknowledged"] is True
    assert "Traceback" not in stderr


def test_signal_storm_never_skips_the_summary(tmp_path):
    """SIGINT, then nine SIGTERMs back to back (all inside the closing sequence): the first signal sets the exit
    status, everything is closed."""
    out = tmp_path / "storm"
    proc = start(out)
    run = wait_parts(out, 2, proc)
    stdout, stderr, took = stop_with(proc, signal.SIGINT, *[signal.SIGTERM] * 9, gap=0)
    summ = check_closed_run(run)
    # Sent back to back, SIGINT and the first SIGTERM may both be pending when the process looks, and the
    # kernel does not promise their order; the property is that the first signal *received* sets the status.
    first = summ["signals"][0]
    assert first in ("SIGINT", "SIGTERM") and len(summ["signals"]) >= 2  # the kernel merges pending repeats
    assert proc.returncode == 128 + signal.Signals[first], stderr
    assert "Traceback" not in stderr


def test_double_sigint_over_the_pty_vents_and_stops_the_board(tmp_path):
    from study.experiment.rig.emulator import PtyEmulator

    out = tmp_path / "pty"
    with PtyEmulator(seed=0) as emu:
        proc = start(out, f"serial:{emu.port}")
        run = wait_parts(out, 2, proc)
        assert emu.emulator.streaming
        stdout, stderr, took = stop_with(proc, signal.SIGINT, signal.SIGINT)
        time.sleep(0.1)
        vented, streaming = emu.emulator.board.vented, emu.emulator.streaming
    assert proc.returncode == 130, stderr
    assert vented and not streaming  # the board was vented and STOP ended its stream
    summ = check_closed_run(run)
    assert summ["vent_acknowledged"] is True  # the board confirmed the vent
    assert "the actuator was vented (the board acknowledged the vent)" in stdout


def test_sigkill_then_analyze_repairs_the_recording(tmp_path, capsys):
    out = tmp_path / "kill"
    proc = start(out, schemes="sto-lsm,proposed", duration="5")  # killed during the second scheme
    run = wait_parts(out, 2, proc)
    first = run / "logs" / "sto-lsm" / "recording.rrd"
    # a run that is still being written is not analysed (nor its open recording "repaired")
    assert main(["analyze-experiment", str(out)]) == 2
    assert "still being written" in capsys.readouterr().err
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    seg = run / "logs" / "proposed" / "recording.rrd"
    assert verify(seg) is not None  # the open segment has no footer
    assert verify(first) is None and count_rows(first, entity("sto-lsm", "angle")) == 1000  # closed: intact
    before_first = first.read_bytes()
    df = read_log(run / "logs" / "proposed")  # every renamed part is a complete parquet file
    assert len(df) >= 400 and len(df) % 200 == 0
    assert not (run / "analysis").exists() and (run / ".softsmc-running").exists()

    assert main(["analyze-experiment", str(out)]) == 0  # the --out folder: its latest run, the killed one
    printed = capsys.readouterr().out
    assert "repaired" in printed and "crashed" in printed
    assert verify(seg) is None
    assert count_rows(seg, entity("proposed", "angle")) > 0
    assert (seg.parent / "recording.rrd.unrepaired").is_file()  # the original is kept
    assert first.read_bytes() == before_first and not (first.parent / "recording.rrd.unrepaired").exists()
    assert "INCOMPLETE" in (run / "analysis" / "summary.md").read_text()
    assert main(["analyze-experiment", str(run)]) == 0  # again: nothing left to repair
    assert "repaired" not in capsys.readouterr().out

    # the crashed run is still recognised as ours: a new run goes beside it
    assert main(["experiment", "--rig", "sim", "--scheme", "proposed", "--duration", "1", "--out", str(out)]) == 0
    assert latest(out) != run and (run / "logs" / "proposed" / "part-00000.parquet").is_file()
