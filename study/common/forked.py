"""One function run in a forked child process while the caller goes on: :class:`Forked`.

For work that holds the GIL (matplotlib's Agg rendering) beside work that runs on the other core: ``python -m
study simulate`` draws Figures 3-8 in a child while the parent computes the errata effects, the report and the
recording (issue 24). The child is a fork of the caller, so it has the caller's imports and data at no cost
(nothing is pickled or re-imported); it returns nothing but its exit status, so the function must write its
results itself (files).

Stopping: :meth:`Forked.join` waits for the child and re-raises the child's exception (pickled back, the
child's traceback attached as a note; :class:`study.common.errors.StudyError` when the child died without
one); :meth:`Forked.kill` (also on leaving the ``with`` block with an exception: an error or a stop signal in
the caller) terminates it at once and reaps it, so a child never outlives its caller's run. The child asks the
kernel for SIGKILL when the caller dies (Linux), ignores SIGINT (a Ctrl-C reaches the whole process group;
only the caller decides) and exits with ``os._exit`` (no atexit handlers, no flushing of the caller's buffers a
second time).

**Arguments sent later** (``deferred=True``): the child is forked at once, runs ``prepare()`` (its imports:
matplotlib, while the caller computes the data) and waits; :meth:`Forked.send` hands it the arguments (pickled
through a pipe, written by a thread of the caller so that the caller goes on), and only then does it call the
function. :attr:`Forked.elapsed` is the function's time from the arguments' arrival. A child that never gets
its arguments (the caller joins without sending) fails with a StudyError saying so.

Where ``os.fork`` does not exist the function runs in the caller (:attr:`Forked.inline`): at construction, or
with ``deferred=True`` in :meth:`Forked.send`.
"""

from __future__ import annotations

import ctypes
import os
import pickle
import signal
import sys
import tempfile
import threading
import time
import traceback

from study.common.errors import StudyError

PR_SET_PDEATHSIG = 1


def _report(fd: int, outcome: tuple) -> None:
    """The child's outcome for the parent, written at the start of the file ``fd`` both hold; an exception that
    does not pickle goes as a RuntimeError naming it."""
    try:
        data = pickle.dumps(outcome)
    except Exception:  # noqa: BLE001 - whatever the exception holds
        exc = outcome[1]
        data = pickle.dumps(("error", RuntimeError(f"{type(exc).__name__}: {exc}"), outcome[2]))
    try:
        done = 0
        while done < len(data):
            done += os.pwrite(fd, data[done:], done)
    except OSError:
        pass


class Forked:
    """``fn(*args)`` in a child process from construction on; ``join()`` for its outcome."""

    def __init__(self, what: str, fn, *args, deferred: bool = False, prepare=None) -> None:
        self.what = what
        self.pid: int | None = None
        #: seconds the function took in the child (set by a successful :meth:`join`)
        self.elapsed: float | None = None
        self.inline = not hasattr(os, "fork")
        self._fn, self._pipe, self._writer = fn, None, None
        if self.inline:
            if not deferred:
                self._call(fn, args)
            return
        # the outcome's file has no name (nothing is left on disk if both processes are killed): the child writes
        # at its start, the parent reads it back after waiting
        self._err = tempfile.TemporaryFile(prefix="softsmc-forked-")
        read_end = None
        if deferred:
            read_end, self._pipe = os.pipe()
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:  # the child
            code = 1
            try:
                signal.signal(signal.SIGINT, signal.SIG_IGN)
                signal.signal(signal.SIGTERM, signal.SIG_DFL)
                try:
                    ctypes.CDLL(None).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
                except (OSError, AttributeError):
                    pass
                if deferred:
                    os.close(self._pipe)
                    if prepare is not None:
                        prepare()
                    args = self._receive(read_end)
                t0 = time.perf_counter()
                fn(*args)
                _report(self._err.fileno(), ("ok", time.perf_counter() - t0))  # the child's own wall time, for timings
                code = 0
            except BaseException as exc:  # noqa: BLE001 - reported to the parent through the file
                _report(self._err.fileno(), ("error", exc, traceback.format_exc()))
            finally:
                try:
                    sys.stdout.flush()
                    sys.stderr.flush()
                finally:
                    os._exit(code)
        self.pid = pid
        if read_end is not None:
            os.close(read_end)

    def _call(self, fn, args) -> None:
        t0 = time.perf_counter()
        fn(*args)
        self.elapsed = time.perf_counter() - t0

    def _receive(self, fd: int) -> tuple:
        """In the child: the arguments :meth:`send` pickled, read from the pipe."""
        with os.fdopen(fd, "rb") as fh:
            try:
                return pickle.load(fh)
            except EOFError:
                raise StudyError(f"{self.what}: the caller ended before sending the data to draw") from None

    def send(self, *args) -> None:
        """Hand a ``deferred=True`` child its arguments: pickled here, written to the pipe by a daemon thread."""
        if self.inline:
            self._call(self._fn, args)
            return
        if self._pipe is None:
            raise RuntimeError(f"{self.what}: send() on a child that was given its arguments already")
        data = pickle.dumps(args, protocol=pickle.HIGHEST_PROTOCOL)
        fd, self._pipe = self._pipe, None

        def write() -> None:
            try:
                with os.fdopen(fd, "wb") as fh:
                    fh.write(data)
            except OSError:  # the child was killed: nobody reads any more
                pass

        self._writer = threading.Thread(target=write, name="study.common.forked-send", daemon=True)
        self._writer.start()

    def _close_pipe(self) -> None:
        if self._pipe is not None:
            os.close(self._pipe)
            self._pipe = None

    def join(self) -> None:
        """Wait for the child; re-raise its exception (its traceback text attached as a note) if it failed."""
        self._close_pipe()  # a child still waiting for its arguments gets EOF, and says so
        if self._writer is not None:
            self._writer.join()
        if self.pid is None:
            return
        _, status = os.waitpid(self.pid, 0)
        self.pid = None
        try:
            fd = self._err.fileno()
            outcome = pickle.loads(os.pread(fd, os.fstat(fd).st_size, 0))
        except (OSError, EOFError, pickle.UnpicklingError, AttributeError, ImportError, ValueError):
            outcome = None
        finally:
            self._close_outcome()
        code = os.waitstatus_to_exitcode(status)
        if code == 0 and outcome is not None and outcome[0] == "ok":
            self.elapsed = outcome[1]
            return
        if outcome is not None and outcome[0] == "error":
            exc = outcome[1]
            exc.add_note(f"in the child process of {self.what}:\n{outcome[2]}")
            raise exc
        raise StudyError(f"{self.what} failed in its child process (exit status {code})")

    def kill(self) -> None:
        self._close_pipe()
        if self.pid is None:
            return
        try:
            os.kill(self.pid, signal.SIGKILL)
            os.waitpid(self.pid, 0)
        except (ProcessLookupError, ChildProcessError):
            pass
        self.pid = None
        self._close_outcome()

    def _close_outcome(self) -> None:
        """Close the outcome's file (it has no name to remove)."""
        try:
            self._err.close()
        except (OSError, AttributeError):
            pass

    def __enter__(self) -> Forked:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.kill()
        else:
            self.join()
