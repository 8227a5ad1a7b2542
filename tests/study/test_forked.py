"""study.common.forked: a function in a forked child beside the caller (the figures of `study simulate`)."""

import os
import time

import pytest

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
