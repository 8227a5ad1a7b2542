"""The one place that decides how kernels are compiled.

Every numeric kernel of softsmc is decorated with :func:`kernel`: numba's
``njit(cache=True)``, so an on-disk cache keeps compile time out of repeated runs.
``NUMBA_DISABLE_JIT=1`` makes numba return the plain Python function, which is the
reference for tests and coverage.

numba invalidates a cached function only when its *own* source file changes, not
when a kernel it calls (in another module) does. The cache therefore lives in a
folder named after a hash of every softsmc source file: any edit of the library
starts a fresh cache, and a stale compiled loop can never run.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numba

JIT_DISABLED: bool = bool(numba.config.DISABLE_JIT)


def _source_hash() -> str:
    h = hashlib.sha256()
    for path in sorted(Path(__file__).resolve().parent.glob("*.py")):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _cache_dir() -> str:
    """``softsmc/__pycache__/numba-<hash>`` if writable, else ``~/.cache/softsmc/numba-<hash>``."""
    name = f"numba-{_source_hash()}"
    here = Path(__file__).resolve().parent / "__pycache__"
    for base in (here, Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "softsmc"):
        try:
            (base / name).mkdir(parents=True, exist_ok=True)
            probe = base / name / ".write-test"
            probe.touch()
            probe.unlink()
            return str(base / name)
        except OSError:
            continue
    return str(here / name)


if not os.environ.get("NUMBA_CACHE_DIR"):
    numba.config.CACHE_DIR = _cache_dir()
CACHE_DIR: str = numba.config.CACHE_DIR


def kernel(fn):
    """Compile ``fn`` with numba (cached on disk), or leave it as Python under NUMBA_DISABLE_JIT."""
    return numba.njit(cache=True, nogil=True)(fn)


def inline_kernel(fn):
    """Like :func:`kernel`, but inlined into its numba callers (for the per-step functions of the loop)."""
    return numba.njit(cache=True, nogil=True, inline="always")(fn)
