"""The one place that decides how kernels are compiled.

Every numeric kernel of softsmc is decorated with :func:`kernel`. With numba
available it is ``numba.njit(cache=True, fastmath=False)``: an on-disk cache keeps
compile time out of repeated runs. ``NUMBA_DISABLE_JIT=1`` makes numba return the
plain Python function, which is the reference for tests and coverage.
"""

from __future__ import annotations

import numba

JIT_DISABLED: bool = bool(numba.config.DISABLE_JIT)


def kernel(fn):
    """Compile ``fn`` with numba (cached on disk), or leave it as Python under NUMBA_DISABLE_JIT."""
    return numba.njit(cache=True, nogil=True)(fn)


def inline_kernel(fn):
    """Like :func:`kernel`, but inlined into its numba callers (for the per-step functions of the loop)."""
    return numba.njit(cache=True, nogil=True, inline="always")(fn)
