"""study.common.forked: a function in a forked child beside the caller (the figures of `study simulate`)."""

import os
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
    with Forked("writing", _write, tmp_path / "a.txt", "done") as job:
        assert job.pid is not None and job.pid != os.getpid()
    assert (tmp_path / "a.txt").read_text() == "done"
    assert job.elapsed is not None and 0 <= job.elapsed < 30 and job.pid is None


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
