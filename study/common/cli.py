"""Command-line plumbing shared by ``python -m study`` and ``python -m calibration``:
one error style, signals that stop a run cleanly, progress bars only on a terminal.

- Every user error is one line ``error: ...`` on stderr, exit status 2 (:func:`run_main`).
- Ctrl-C (SIGINT), SIGTERM and SIGHUP all raise :class:`Interrupted` (a
  ``KeyboardInterrupt``) in the main thread, so ``finally`` blocks and
  :func:`study.common.io.atomic_dir` clean up the same way for each; the exit status is
  128 + the signal number (130 for Ctrl-C, 143 for SIGTERM).
- :func:`shielded` defers signals over a section that must run to its end (the
  rig's vent, STOP and summary): a second signal during it never skips it.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator

from tqdm import tqdm

#: the signals that stop a command like Ctrl-C does
STOP_SIGNALS = tuple(s for s in (signal.SIGINT, signal.SIGTERM, getattr(signal, "SIGHUP", None)) if s is not None)

_pending: list[int] = []
_depth = 0
_stopping = False  # a stop signal has been raised: later ones are recorded, never raised


class Interrupted(KeyboardInterrupt):
    """A stop signal arrived; ``signum`` says which (SIGINT for Ctrl-C)."""

    def __init__(self, signum: int = signal.SIGINT) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum

    @property
    def exit_code(self) -> int:
        return 128 + int(self.signum)


def exit_code(exc: BaseException) -> int:
    """Exit status for an interrupt: 128 + signal number (130 for a plain KeyboardInterrupt)."""
    return exc.exit_code if isinstance(exc, Interrupted) else 130


def _handler(signum, frame) -> None:
    """Raise the first stop signal (deferred inside :func:`shielded`); only record later ones, so
    that nothing can interrupt the cleanup a first stop has started."""
    global _stopping
    if _depth > 0 or _stopping:
        _pending.append(signum)
        return
    _stopping = True
    raise Interrupted(signum)


@contextlib.contextmanager
def stop_signals(restore: bool = True) -> Iterator[None]:
    """Within this block SIGINT, SIGTERM and SIGHUP raise :class:`Interrupted` (main thread only).

    On leaving, the previous handlers come back (``restore``), or, for a process about to
    exit, later stop signals are ignored so that nothing interrupts the exit itself.
    """
    global _stopping
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    _stopping = False
    _pending.clear()
    for s in STOP_SIGNALS:
        signal.signal(s, _handler)
    try:
        yield
    finally:
        for s, h in old.items():
            # SIG_IGN, not a Python handler: the interpreter resets Python handlers to the default while
            # it shuts down, and a late Ctrl-C would then kill the exiting process (status -2)
            signal.signal(s, h if restore else signal.SIG_IGN)


@contextlib.contextmanager
def shielded() -> Iterator[None]:
    """Run the block to its end even if stop signals arrive; re-raise the first one afterwards.

    Used around the rig's vent / STOP / summary, so that a second Ctrl-C (or a SIGTERM
    after a Ctrl-C) can never skip them. Nested blocks re-raise at the outermost exit.
    """
    global _depth, _stopping
    _depth += 1
    try:
        yield
    except BaseException:
        if _depth == 1:
            _pending.clear()  # the block failed: its own exception stops the command; drop the deferred signal
        raise
    finally:
        _depth -= 1
    if _depth == 0 and _pending:
        signum = _pending[0]
        _pending.clear()
        if not _stopping:
            _stopping = True
            raise Interrupted(signum)


#: whether this command shows progress (bars on a terminal, phase lines otherwise): ``--quiet`` turns it off
#: for the whole command, once, through :func:`display`; a plain global, so that threads see it too
_showing = True


@contextlib.contextmanager
def display(progress: bool) -> Iterator[None]:
    """Show progress inside the block or not (``--quiet``): read once at the top of a command, not handed down
    through every function that draws a bar; the previous setting comes back afterwards."""
    global _showing
    before, _showing = _showing, bool(progress)
    try:
        yield
    finally:
        _showing = before


def progress(iterable=None, *, quiet: bool = False, **kwargs) -> tqdm:
    """A tqdm bar on stderr, shown only when stderr is a terminal, not ``quiet`` and inside ``display(True)``."""
    kwargs.setdefault("file", sys.stderr)
    kwargs.setdefault("dynamic_ncols", True)
    disable = quiet or not _showing or not _isatty(kwargs["file"])
    return tqdm(iterable, disable=disable, **kwargs)


def phase_lines(command: str) -> Callable[[str], None]:
    """``say(text)``: one line per phase on stderr when it is not a terminal (a log, ``make reproduce | tee``,
    CI), where no progress bar shows; a terminal gets the bars instead, ``display(False)`` neither."""
    import time

    t0 = time.perf_counter()
    loud = _showing and not _isatty(sys.stderr)

    def say(text: str) -> None:
        if loud:
            print(f"{command} [{time.perf_counter() - t0:5.1f} s]: {text}", file=sys.stderr, flush=True)

    return say


def _isatty(stream) -> bool:
    try:
        return stream.isatty() and os.environ.get("TERM") != "dumb"
    except (AttributeError, ValueError):
        return False


def run_main(run: Callable[[], int], user_errors: tuple[type[BaseException], ...], exiting: bool = False) -> int:
    """Run a command: user errors -> one line ``error: ...`` and exit 2; signals -> 128 + signum.

    ``exiting``: the process ends when this returns (the real command line, not a test calling
    ``main([...])``): signals arriving after the command has finished are then only recorded.
    """
    try:
        with stop_signals(restore=not exiting):
            return int(run() or 0)
    except user_errors as exc:
        msg = " ".join(str(exc).split("\n")).strip() or type(exc).__name__
        print(f"error: {msg}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # the reader went away (`| head`): stop quietly, as a filter does
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 128 + int(getattr(signal, "SIGPIPE", 13))
    except KeyboardInterrupt as exc:
        name = signal.Signals(exc.signum).name if isinstance(exc, Interrupted) else "SIGINT"
        print(f"interrupted ({name}): partial outputs were removed; earlier complete outputs are untouched",
              file=sys.stderr)
        return exit_code(exc)
    finally:
        if exiting:
            fast_exit()


def fast_exit() -> None:
    """Let a process that is about to exit skip the garbage collection of everything it made: a long run
    leaves millions of objects, and collecting them at shutdown took seconds after a Ctrl-C (atexit
    handlers still run; only the collector is stopped)."""
    import gc

    gc.disable()
    gc.freeze()


#: the largest seed every consumer accepts (numpy's legacy RandomState, which Optuna's samplers use, takes < 2**32)
MAX_SEED = 2**32 - 1


def check_seed(seed, option: str = "--seed", error: type[Exception] | None = None) -> int | None:
    """A ``--seed``: None (the default) or an integer in [0, :data:`MAX_SEED`]; else a one-line user error."""
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        if error is None:
            from study.common.errors import StudyError as error
        raise error(f"{option} {seed!r}: must be an integer in [0, {MAX_SEED}] (a numpy random seed)")
    return seed


class HelpFormatter(argparse.HelpFormatter):
    """``--help`` that states every default: appends ``(default: X)`` unless the text already says it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        d = action.default
        if ("default" in text or d is None or d is False or d == [] or d is argparse.SUPPRESS
                or isinstance(action, argparse._HelpAction)):
            return text
        return f"{text} (default: %(default)s)"
