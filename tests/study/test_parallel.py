"""study.common.parallel: order, errors, cancellation and worker lifetime, for every backend.

Task functions for worker processes must be importable by the spawned interpreter, so
they live in a small module written to a temporary folder on ``PYTHONPATH``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from study.common import parallel
from study.common.cli import Interrupted
from study.common.io import StudyError

TASKS = '''
import os, time
from pathlib import Path

def square(x):
    return x * x

def slow_inverse(x):
    time.sleep(0.05 * (4 - x))  # later items finish first
    return x

def fail_on(x):
    if x == 2:
        raise ValueError(f"bad item {x}")
    return x

class Unpicklable(Exception):
    def __init__(self, a, b):
        super().__init__(a)

def fail_unpicklable(x):
    raise Unpicklable("odd", x)

def mark(args):
    folder, x = args
    Path(folder, f"started-{x}").write_text(str(os.getpid()))
    if x == 0:
        raise RuntimeError("first task fails")
    time.sleep(0.5)
    return x

def pid_then_sleep(args):
    folder, x = args
    Path(folder, f"pid-{x}-{os.getpid()}").write_text("")
    time.sleep(60)
    return x

def die(x):
    os._exit(3)
'''


@pytest.fixture(scope="module")
def tasks(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tasks")
    (folder / "pmap_tasks.py").write_text(TASKS)
    sys.path.insert(0, str(folder))
    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join([str(folder)] + ([old] if old else []))
    import pmap_tasks

    yield pmap_tasks
    sys.path.remove(str(folder))
    if old is None:
        os.environ.pop("PYTHONPATH")
    else:
        os.environ["PYTHONPATH"] = old


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"


def _wait_gone(pids, timeout: float) -> list[int]:
    end = time.monotonic() + timeout
    while time.monotonic() < end and any(_alive(p) for p in pids):
        time.sleep(0.05)
    return [p for p in pids if _alive(p)]


@pytest.mark.parametrize("backend", ["threads", "processes"])
def test_results_in_submission_order(tasks, backend):
    assert parallel.pmap(tasks.slow_inverse, range(4), backend=backend, workers=2) == [0, 1, 2, 3]
    assert parallel.pmap(tasks.square, [], backend=backend) == []


def test_dask_threads_results_in_order_and_errors(tasks):
    pytest.importorskip("distributed")
    assert parallel.pmap(tasks.square, range(5), backend="dask", workers=2, dask_processes=False) == [0, 1, 4, 9, 16]
    with pytest.raises(ValueError, match="bad item 2") as info:
        parallel.pmap(tasks.fail_on, range(4), backend="dask", workers=2, dask_processes=False)
    assert "fail_on" in "".join(info.value.__notes__)


def test_an_existing_dask_scheduler_by_address(tasks):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None,
                                   protocol="tcp") as c:
        assert c.scheduler_address.startswith("tcp://")
        assert parallel.pmap(tasks.slow_inverse, range(4), backend=c.scheduler_address) == [0, 1, 2, 3]


@pytest.mark.parametrize("backend", ["threads", "processes"])
def test_first_worker_error_is_reraised_with_its_type(tasks, backend):
    with pytest.raises(ValueError, match="bad item 2") as info:
        parallel.pmap(tasks.fail_on, range(5), backend=backend, workers=2)
    if backend == "processes":  # the traceback text from the worker is attached
        notes = "".join(getattr(info.value, "__notes__", []))
        assert "raised in a worker" in notes and "fail_on" in notes and 'raise ValueError' in notes


def test_unpicklable_worker_error_becomes_runtime_error_naming_it(tasks):
    with pytest.raises(RuntimeError, match="Unpicklable: odd"):
        parallel.pmap(tasks.fail_unpicklable, [1], backend="processes", workers=1)


@pytest.mark.parametrize("backend", ["threads", "processes"])
def test_an_error_cancels_the_queued_tasks(tasks, backend, tmp_path):
    # one worker: task 0 fails at once; none of the 6 queued tasks may start afterwards
    with pytest.raises(RuntimeError, match="first task fails"):
        parallel.pmap(tasks.mark, [(str(tmp_path), x) for x in range(7)], backend=backend, workers=1)
    time.sleep(0.3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["started-0"]


def test_a_dying_worker_is_an_error_not_a_hang(tasks):
    with pytest.raises(RuntimeError, match="died \\(exit code 3\\)"):
        parallel.pmap(tasks.die, [1, 2], backend="processes", workers=1)


def test_interrupt_returns_at_once_and_terminates_running_processes(tasks, tmp_path):
    """A stop signal while two tasks run and four wait: the call ends at once, the workers are gone."""
    items = [(str(tmp_path), x) for x in range(6)]
    sent: list[float] = []

    def interrupt_when_both_run():
        while len(list(tmp_path.iterdir())) < 2:
            time.sleep(0.02)
        sent.append(time.monotonic())
        signal.pthread_kill(threading.main_thread().ident, signal.SIGUSR1)

    def handler(signum, frame):
        raise Interrupted(signal.SIGINT)

    old = signal.signal(signal.SIGUSR1, handler)
    threading.Thread(target=interrupt_when_both_run, daemon=True).start()
    try:
        with pytest.raises(Interrupted):
            parallel.pmap(tasks.pid_then_sleep, items, backend="processes", workers=2)
    finally:
        signal.signal(signal.SIGUSR1, old)
    started = sorted(p.name for p in tmp_path.iterdir())
    assert len(started) == 2, started  # the four queued tasks never started
    pids = [int(name.rsplit("-", 1)[1]) for name in started]
    assert os.getpid() not in pids
    assert _wait_gone(pids, 30.0) == []  # terminated, not left sleeping for 60 s (the bound is a hang guard)


def test_interrupt_drops_queued_thread_tasks():
    """Threads cannot be stopped, but the call returns at once and no queued task starts."""
    started: list[int] = []
    release = threading.Event()

    def task(x):  # a closure: the threads backend takes any callable
        started.append(x)
        release.wait(10)  # held until the call has returned
        return x

    def interrupt_when_running():
        while not started:
            time.sleep(0.01)
        signal.pthread_kill(threading.main_thread().ident, signal.SIGUSR1)

    def handler(signum, frame):
        raise Interrupted(signal.SIGINT)

    old = signal.signal(signal.SIGUSR1, handler)
    threading.Thread(target=interrupt_when_running, daemon=True).start()
    try:
        with pytest.raises(Interrupted):
            parallel.pmap(task, range(5), backend="threads", workers=1)
    finally:
        signal.signal(signal.SIGUSR1, old)
        release.set()  # the running task ends now; nothing queued may start after it
    time.sleep(0.2)
    assert started == [0]


def test_worker_processes_die_with_a_killed_parent(tasks, tmp_path):
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(Path(tasks.__file__).parent)!r})
        import pmap_tasks
        from study.common import parallel
        parallel.pmap(pmap_tasks.pid_then_sleep, [({str(tmp_path)!r}, x) for x in range(2)],
                      backend="processes", workers=2)
    """)
    parent = subprocess.Popen([sys.executable, "-c", script], stderr=subprocess.PIPE)
    try:
        end = time.monotonic() + 60
        while len(list(tmp_path.iterdir())) < 2 and time.monotonic() < end and parent.poll() is None:
            time.sleep(0.05)
        pids = [int(p.name.rsplit("-", 1)[1]) for p in tmp_path.iterdir()]
        assert len(pids) == 2
        parent.send_signal(signal.SIGKILL)
        parent.wait()
        assert _wait_gone(pids, 5.0) == []
    finally:
        if parent.poll() is None:
            parent.kill()
        parent.communicate()


def test_executor_validation():
    with pytest.raises(StudyError, match="expected threads, local"):
        parallel.Executor("yarn")
    with pytest.raises(StudyError, match="integer >= 1"):
        parallel.Executor("threads", workers=-1)
    assert parallel.Executor("local").backend == "processes"
    assert parallel.Executor("tcp://10.0.0.1:8786").backend == "tcp://10.0.0.1:8786"
    with pytest.raises(ValueError, match="weights"):
        parallel.pmap(abs, [1, 2], weights=[1])
