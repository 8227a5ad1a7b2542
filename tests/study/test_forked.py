"""study.common.forked: a function in a forked child beside the caller (the figures of `study simulate`)."""

import os
import tempfile
import time

import pytest

from study.common.errors import StudyError
from study.common.forked import Forked


def _write(path, text):
    path.write_text(text)


def _fail():
    raise KeyError("no such figure")


def _sleep_and_write(path):
    time.sleep(30)
    path.write_text("late")


def test_the_child_writes_and_reports_its_time(tmp_path):
    t0 = time.perf_counter()
    with Forked("writing", _write, tmp_path / "a.txt", "done") as job:
        assert job.pid is not None and job.pid != os.getpid()
    took = time.perf_counter() - t0
    assert (tmp_path / "a.txt").read_text() == "done"
    # its own time, within the time the caller saw it take (no wall-time limit: the machine may be loaded)
    assert job.elapsed is not None and 0 <= job.elapsed <= took and job.pid is None


def test_the_childs_exception_is_raised_in_the_caller():
    job = Forked("failing", _fail)
    with pytest.raises(KeyError, match="no such figure") as info:
        job.join()
    assert any("in the child process of failing" in n for n in info.value.__notes__)


def test_an_error_in_the_caller_kills_the_child(tmp_path):
    with pytest.raises(RuntimeError, match="caller broke"):
        with Forked("sleeping", _sleep_and_write, tmp_path / "late.txt") as job:
            pid = job.pid
            raise RuntimeError("caller broke")
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)  # reaped: no such child any more
    time.sleep(0.1)
    assert not (tmp_path / "late.txt").exists()


def _prepared(path):
    path.write_text("imported")


def _append(path, text):
    with open(path, "a") as fh:
        fh.write(text)


def test_a_deferred_child_prepares_then_waits_for_its_arguments(tmp_path):
    """deferred=True: prepare() runs at once, the function only once send() handed it its arguments."""
    ready, out = tmp_path / "ready.txt", tmp_path / "out.txt"
    with Forked("drawing", _append, deferred=True, prepare=lambda: _prepared(ready)) as job:
        for _ in range(200):  # the child prepares while the caller goes on
            if ready.exists():
                break
            time.sleep(0.01)
        assert ready.read_text() == "imported"
        assert not out.exists()  # no arguments yet: the function has not run
        job.send(out, "x" * 300_000)  # larger than a pipe's buffer: written by a thread, the caller goes on
    assert out.read_text() == "x" * 300_000
    assert job.elapsed is not None and job.pid is None


def test_a_deferred_child_never_sent_its_arguments_fails_saying_so():
    job = Forked("Figures", _append, deferred=True)
    with pytest.raises(StudyError, match="Figures: the caller ended before sending"):
        job.join()


def test_send_twice_is_refused(tmp_path):
    with Forked("twice", _append, deferred=True) as job:
        job.send(tmp_path / "a.txt", "a")
        with pytest.raises(RuntimeError, match="given its arguments already"):
            job.send(tmp_path / "a.txt", "b")
    assert (tmp_path / "a.txt").read_text() == "a"


def test_the_outcome_file_has_no_name(tmp_path, monkeypatch):
    """The child's outcome goes through a file with no name: nothing is left on disk, even when both processes
    are killed (the named files of earlier versions stayed in the temporary folder after a SIGKILL)."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    with Forked("writing", _write, tmp_path / "a.txt", "done") as job:
        assert job.pid is not None and os.listdir(tmp_path / "tmp") == []
    assert job.elapsed is not None and (tmp_path / "a.txt").read_text() == "done"
    assert os.listdir(tmp_path / "tmp") == []
    with pytest.raises(KeyError, match="no such figure"), Forked("failing", _fail):
        pass
    assert os.listdir(tmp_path / "tmp") == []
