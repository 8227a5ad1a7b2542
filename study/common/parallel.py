"""One cancellable executor for every pipeline: threads, local processes, Dask.

:func:`pmap` is ``[fn(x) for x in items]`` run in parallel, results in submission
order, the same way for every backend:

- ``"threads"``: daemon threads in this process. Right for the compiled loop, which
  releases the GIL (``simulate``, ``sensitivity``); ``fn`` may be a closure.
- ``"processes"`` (alias ``"local"``): spawned worker processes, one task in flight per
  worker over a pipe. ``fn`` and the items must pickle (module-level functions).
- ``"dask"``: a ``distributed.LocalCluster`` started for the call (worker processes,
  or threads with ``dask_processes=False``); ``"tcp://HOST:PORT"``: an existing
  scheduler, whose workers must have ``softsmc`` and ``study`` installed.

**Stopping.** A stop signal (:class:`study.common.cli.Interrupted`), an error or any other
exception in the caller ends the call at once: queued tasks are dropped, running
worker processes are terminated (SIGTERM, then SIGKILL after :data:`KILL_AFTER_S`),
Dask futures are cancelled, the LocalCluster's worker processes killed and the cluster
closed. A running *thread* cannot be stopped; it is a daemon, so it never delays the
exit of the process, it is given the lowest CPU priority (Linux) so that the clean-up
and the exit do not compete with it for the cores, and its result is discarded. The
clean-up runs under :func:`study.common.cli.shielded`, so a second Ctrl-C never skips it and
never shows a traceback from inside it.

**Worker processes never outlive the parent**, SIGKILL of the parent included: each
worker asks the kernel for SIGKILL when its parent dies (Linux ``PR_SET_PDEATHSIG``)
and runs a watchdog thread that exits as soon as ``os.getppid()`` changes (every
platform). Dask LocalCluster nannies live in the parent; their worker processes exit
when the parent's end of ``distributed``'s ``parent_alive_pipe`` closes (checked by the
tests with SIGKILL). Spawned workers ignore SIGINT from their first instruction: a
Ctrl-C on the terminal reaches the whole process group, and only the parent decides.

**Errors.** The first task to fail stops the call; its exception is re-raised in the
caller with the worker's traceback text attached as a note (an exception that cannot
cross the process boundary becomes a ``RuntimeError`` naming its type).

Progress is a :func:`study.common.cli.progress` bar (shown only on a terminal).
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import multiprocessing as mp
import os
import pickle
import queue
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from multiprocessing.connection import wait as mp_wait
from typing import Any

from study.common.cli import progress as progress_bar
from study.common.cli import shielded


def _study_error(msg: str) -> Exception:
    # imported here: study.common.io pulls in pandas, pyarrow and softsmc, which a spawned worker of an
    # unrelated task should not pay for
    from study.common.errors import StudyError

    return StudyError(msg)


#: backend names accepted by :func:`pmap` (``"tcp://HOST:PORT"`` is accepted too)
BACKENDS = ("threads", "processes", "dask")
_ALIASES = {"local": "processes"}
#: seconds a terminated worker process gets before SIGKILL
KILL_AFTER_S = 0.5
#: how often a waiting parent wakes (signals are handled at once regardless), and the watchdog polls
POLL_S = 0.2


@dataclass(frozen=True)
class Executor:
    """Where :func:`pmap` runs its tasks (validated on construction).

    Attributes
    ----------
    backend : "threads", "processes" (alias "local"), "dask" or "tcp://HOST:PORT".
    workers : worker count (threads, processes or LocalCluster workers); 0 = all cores.
    dask_processes : LocalCluster workers are processes (True) or threads (False).
    """

    backend: str = "threads"
    workers: int = 0
    dask_processes: bool = True

    def __post_init__(self) -> None:
        b = _ALIASES.get(self.backend, self.backend)
        if not isinstance(b, str) or not (b in BACKENDS or (b.startswith("tcp://") and len(b) > 6)):
            raise _study_error(f"scheduler {self.backend!r}: expected threads, local (processes), dask or "
                               "tcp://HOST:PORT")
        object.__setattr__(self, "backend", b)
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 0:
            raise _study_error(f"workers = {self.workers!r} must be an integer >= 1 (0 = all cores)")

    @property
    def n_workers(self) -> int:
        return self.workers or os.cpu_count() or 1

    def map(self, fn: Callable, items: Iterable, **kwargs) -> list:
        """:func:`pmap` on this executor."""
        return pmap(fn, items, backend=self.backend, workers=self.workers, dask_processes=self.dask_processes,
                    **kwargs)


def pmap(fn: Callable[[Any], Any], items: Iterable, *, backend: str = "threads", workers: int = 0,
         desc: str | None = None, unit: str = "task", weights: Sequence[int] | None = None,
         quiet: bool = False, dask_processes: bool = True) -> list:
    """``[fn(x) for x in items]`` on ``backend``, in submission order; cancellable (see the module doc).

    Parameters
    ----------
    fn, items : the task function and its arguments (one call per item).
    backend, workers, dask_processes : see :class:`Executor`.
    desc, unit : progress-bar label and unit.
    weights : progress units per item (e.g. draws per chunk); default 1 each.
    quiet : no progress bar even on a terminal.
    """
    ex = Executor(backend, workers, dask_processes)
    items = list(items)
    if weights is not None and len(weights) != len(items):
        raise ValueError(f"weights has {len(weights)} entries for {len(items)} items")
    w = list(weights) if weights is not None else [1] * len(items)
    if not items:
        return []
    n = max(1, min(ex.n_workers, len(items)))
    with progress_bar(total=sum(w), desc=desc, unit=unit, quiet=quiet) as bar:
        def done(i: int) -> None:
            bar.update(w[i])

        if ex.backend == "threads":
            return _run_threads(fn, items, n, done)
        if ex.backend == "processes":
            return _run_processes(fn, items, n, done)
        return _run_dask(fn, items, ex, n, done)


# ----------------------------------------------------------------------------- errors
def _portable(exc: BaseException, tb_text: str) -> BaseException:
    """``exc`` if it survives pickling, else a RuntimeError naming it; the traceback text as a note."""
    try:
        pickle.loads(pickle.dumps(exc))
    except Exception:
        exc = RuntimeError(f"{type(exc).__module__}.{type(exc).__qualname__}: {exc}")
    exc.__traceback__ = None
    exc.add_note(f"raised in a worker:\n{tb_text.rstrip()}")
    return exc


# ----------------------------------------------------------------------------- threads
def _run_threads(fn, items, n, done) -> list:
    tasks: queue.SimpleQueue = queue.SimpleQueue()
    results: queue.SimpleQueue = queue.SimpleQueue()
    stop = threading.Event()
    for i, x in enumerate(items):
        tasks.put((i, x))

    def worker() -> None:
        while not stop.is_set():
            try:
                i, x = tasks.get_nowait()
            except queue.Empty:
                return
            try:
                results.put((i, True, fn(x)))
            except BaseException as exc:  # noqa: BLE001 - handed to the caller
                stop.set()  # before the caller sees it: no queued task may start after a failure
                results.put((i, False, exc))

    # daemon threads, not ThreadPoolExecutor: its atexit hook joins every running task
    threads = [threading.Thread(target=worker, name=f"study.common.parallel-{k}", daemon=True) for k in range(n)]
    for t in threads:
        t.start()
    out: list = [None] * len(items)
    finished = False
    try:
        for _ in range(len(items)):
            i, ok, value = results.get()
            if not ok:
                raise value
            out[i] = value
            done(i)
        finished = True
        return out
    finally:
        stop.set()
        if not finished:
            _yield_cpu(threads)


def _yield_cpu(threads: list[threading.Thread]) -> None:
    """Lowest CPU priority for abandoned threads still inside a compiled run (Linux: per-thread nice),
    so that the caller's clean-up and the interpreter's exit are not slowed by them."""
    if not sys.platform.startswith("linux"):  # elsewhere the call would name a process, not a thread
        return
    for t in threads:
        if t.is_alive() and t.native_id is not None:
            with contextlib.suppress(OSError):
                os.setpriority(os.PRIO_PROCESS, t.native_id, 19)


# ----------------------------------------------------------------------------- processes
_PR_SET_PDEATHSIG = 1


def _die_with_parent(parent: int) -> None:
    """In a worker: SIGKILL when the parent dies (Linux), and a watchdog thread everywhere."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent:  # the parent died before the request took effect
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="study.common.parallel-watchdog", daemon=True).start()


@contextlib.contextmanager
def _sigint_ignored():
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def _worker_main(conn, parent: int) -> None:
    """A worker process: run ``(i, fn, x)`` tasks from the pipe until ``None`` or EOF."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and terminates us
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _die_with_parent(parent)
    _load_plugins()
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        i, fn, x = msg
        try:
            reply = (i, True, fn(x))
        except BaseException as exc:  # noqa: BLE001 - handed to the caller
            reply = (i, False, _portable(exc, traceback.format_exc()))
        try:
            conn.send(reply)
        except Exception as exc:  # an unpicklable result
            conn.send((i, False, _portable(exc, traceback.format_exc())))


class _Worker:
    def __init__(self, ctx) -> None:
        self.conn, child = ctx.Pipe(duplex=True)
        self.proc = ctx.Process(target=_worker_main, args=(child, os.getpid()), daemon=True,
                                name="study.common.parallel-worker")
        # SIGINT ignored in the child from its first instruction (an ignored disposition survives exec,
        # a blocked mask does not): a Ctrl-C on the terminal reaches the whole process group, and a
        # worker still importing must not print a KeyboardInterrupt traceback. The parent ignores it
        # only while the child is created (milliseconds).
        with _sigint_ignored():
            self.proc.start()
        child.close()
        self.task: int | None = None


def _run_processes(fn, items, n, done) -> list:
    ctx = mp.get_context("spawn")  # a clean interpreter (no inherited threads or locks)
    workers: list[_Worker] = []
    out: list = [None] * len(items)
    ok_end = False
    try:
        for _ in range(n):
            workers.append(_Worker(ctx))
        todo = iter(range(len(items)))
        remaining = len(items)

        def died(w: _Worker) -> RuntimeError:
            w.proc.join(KILL_AFTER_S)
            return RuntimeError(f"worker process {w.proc.pid} died (exit code {w.proc.exitcode}) while running "
                                f"task {w.task}")

        def feed(w: _Worker) -> None:
            i = next(todo, None)
            w.task = i
            if i is not None:
                try:
                    w.conn.send((i, fn, items[i]))
                except (BrokenPipeError, ConnectionResetError):
                    raise died(w) from None

        for w in workers:
            feed(w)
        while remaining:
            busy = [w for w in workers if w.task is not None]
            ready = set(mp_wait([w.conn for w in busy] + [w.proc.sentinel for w in busy], timeout=POLL_S))
            for w in busy:
                if w.conn in ready:
                    try:
                        i, ok, value = w.conn.recv()
                    except EOFError:
                        raise died(w) from None
                    if not ok:
                        raise value
                    out[i] = value
                    remaining -= 1
                    done(i)
                    feed(w)
                elif w.proc.sentinel in ready:  # exited without an answer: never a normal end
                    raise died(w)
        ok_end = True
        return out
    finally:
        with shielded():
            _stop_processes(workers, graceful=ok_end)


def _stop_processes(workers: list[_Worker], graceful: bool) -> None:
    """Ask idle workers to exit (after success) or terminate them; SIGKILL whatever lingers."""
    for w in workers:
        if graceful:
            with contextlib.suppress(OSError, ValueError):
                w.conn.send(None)
        elif w.proc.is_alive():
            with contextlib.suppress(OSError):
                w.proc.terminate()
    deadline = time.monotonic() + KILL_AFTER_S
    for w in workers:
        w.proc.join(max(0.0, deadline - time.monotonic()))
        if w.proc.is_alive():
            with contextlib.suppress(OSError):
                w.proc.kill()
            w.proc.join(1.0)
        w.conn.close()
        with contextlib.suppress(ValueError):
            w.proc.close()


# ----------------------------------------------------------------------------- dask
def _load_plugins() -> None:
    """The parent's ``--plugin`` files (``$SOFTSMC_PLUGINS``, inherited by a spawned worker): their schemes
    must exist here too before a task builds one."""
    import os

    if os.environ.get("SOFTSMC_PLUGINS"):
        from softsmc.registration import load_env_plugins

        load_env_plugins()


def _dask_call(fn, x):
    try:
        _load_plugins()
        return True, fn(x)
    except BaseException as exc:  # noqa: BLE001 - handed to the caller
        return False, _portable(exc, traceback.format_exc())


def _run_dask(fn, items, ex: Executor, n, done) -> list:
    try:
        from distributed import Client, LocalCluster, wait
    except ImportError:  # pragma: no cover - dask is an optional dependency
        raise _study_error("the dask scheduler needs dask[distributed] (pip install 'dask[distributed]')") from None
    cluster = client = None
    futures: list = []
    ok_end = False
    try:
        if ex.backend == "dask":
            # a signal during start-up is deferred to its end: a cluster half-built when the
            # exception flew could be closed by nobody (its atexit hook then prints a traceback)
            with shielded():
                cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=ex.dask_processes,
                                       dashboard_address=None, silence_logs=logging.ERROR)
                client = Client(cluster)
        else:
            try:
                client = Client(ex.backend, timeout="10s")
            except OSError as exc:
                raise _study_error(f"cannot connect to the Dask scheduler at {ex.backend}: {exc}") from None
        futures = [client.submit(_dask_call, fn, x, pure=False) for x in items]
        index = {f.key: i for i, f in enumerate(futures)}
        out: list = [None] * len(items)
        pending = set(futures)
        while pending:
            # a short timeout keeps the wait interruptible on every platform
            try:
                finished, pending = wait(pending, timeout=POLL_S, return_when="FIRST_COMPLETED")
            except TimeoutError:
                continue
            for f in finished:
                ok, value = f.result()
                if not ok:
                    raise value
                out[index[f.key]] = value
                done(index[f.key])
        ok_end = True
        return out
    finally:
        with shielded():
            _stop_dask(cluster, client, futures, graceful=ok_end)


def _stop_dask(cluster, client, futures, graceful: bool) -> None:
    quiet = logging.getLogger("distributed")
    level = quiet.level
    if not graceful:
        quiet.setLevel(logging.CRITICAL)  # workers killed on purpose: no "nanny restarting" noise
    try:
        if client is not None and futures and not graceful:
            with contextlib.suppress(Exception):
                client.cancel(futures, force=True)
        if cluster is not None and not graceful:
            _kill_dask_workers(cluster)
        if client is not None:
            with contextlib.suppress(Exception):
                client.close(timeout=2)
        if cluster is not None:
            with contextlib.suppress(Exception):
                cluster.close(timeout=5)
    finally:
        quiet.setLevel(level)


def _kill_dask_workers(cluster) -> None:
    """SIGKILL the LocalCluster's worker processes: a running task cannot be cancelled otherwise."""
    from distributed import Nanny

    for w in list(getattr(cluster, "workers", {}).values()):
        if not isinstance(w, Nanny):  # thread workers: nothing to kill
            continue
        with contextlib.suppress(Exception):
            w.close_gracefully(reason="study.common.parallel: interrupted")  # the nanny must not start a replacement
        pid = w.pid
        if pid:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
