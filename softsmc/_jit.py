"""The one place that decides how kernels are compiled, and where their cache lives.

Every numeric kernel of softsmc is decorated with :func:`kernel` (or
:func:`inline_kernel`): numba's ``njit``, with an on-disk cache that keeps compile
time out of repeated runs. ``NUMBA_DISABLE_JIT=1`` makes numba return the plain
Python function, which is the reference for tests and coverage.

Importing softsmc does no I/O. numba picks (and creates) a function's cache folder
when caching is enabled, so the decorators do not enable it; :func:`enable_cache`
does, for every kernel at once, the first time a scheme is built
(:func:`softsmc.schemes.build`, which every run goes through) or when a caller asks.

numba invalidates a cached function only when its *own* source file changes, not
when a kernel it calls (in another module) does. The cache therefore lives in a
folder named after a hash of every softsmc source file: any edit of the library
starts a fresh cache, and a stale compiled loop can never run. ``NUMBA_CACHE_DIR``
overrides the folder.
"""

from __future__ import annotations

import hashlib
import os
import threading
from pathlib import Path

import numba

JIT_DISABLED: bool = bool(numba.config.DISABLE_JIT)

_pending: list = []  # dispatchers whose caching is not enabled yet
_lock = threading.RLock()
_cache_dir_chosen: str | None = None


def _source_hash() -> str:
    h = hashlib.sha256()
    for path in sorted(Path(__file__).resolve().parent.glob("*.py")):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _registry_suffix() -> str:
    """``-<fingerprint>`` of the part registry when it is not the one softsmc ships (a plugin's parts compile
    into the loop kernels, so their cache must not be shared), else empty."""
    from softsmc import parts

    fp = parts.frozen().fingerprint
    return "" if fp == parts.builtin_fingerprint() else f"-{fp}"


def _cache_dir() -> str:
    """``softsmc/__pycache__/numba-<hash>`` if writable, else ``~/.cache/softsmc/numba-<hash>`` (with the
    registry's fingerprint when a plugin registered parts)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        suffix = _registry_suffix()
        return os.path.join(os.environ["NUMBA_CACHE_DIR"], f"registry{suffix}") if suffix else \
            os.environ["NUMBA_CACHE_DIR"]
    name = f"numba-{_source_hash()}{_registry_suffix()}"
    here = Path(__file__).resolve().parent / "__pycache__"
    for base in (here, Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "softsmc"):
        try:
            (base / name).mkdir(parents=True, exist_ok=True)
            probe = base / name / f".write-test-{os.getpid()}"  # per process: parallel ones probe at once
            probe.touch()
            probe.unlink()
            return str(base / name)
        except OSError:
            continue
    return str(here / name)


def enable_cache() -> str | None:
    """Choose the on-disk cache folder (once per process) and enable caching for every kernel.

    Returns the folder, or None under ``NUMBA_DISABLE_JIT``. Safe to call from any thread,
    any number of times; kernels defined later are cached from their definition on.
    """
    global _cache_dir_chosen
    if JIT_DISABLED:
        return None
    with _lock:
        if _cache_dir_chosen is None:
            numba.config.CACHE_DIR = _cache_dir()
            _cache_dir_chosen = numba.config.CACHE_DIR
        while _pending:
            _pending.pop().enable_caching()
        return _cache_dir_chosen


def registry_changed() -> None:
    """The part registry was frozen again (:func:`softsmc.parts.freeze`): kernels created from now on (the
    loop kernels, compiled again against the new dispatch) cache in the new registry's folder."""
    global _cache_dir_chosen
    if JIT_DISABLED:
        return
    with _lock:
        if _cache_dir_chosen is not None:
            numba.config.CACHE_DIR = _cache_dir_chosen = _cache_dir()


def _register(disp):
    if hasattr(disp, "enable_caching"):  # not under NUMBA_DISABLE_JIT (a plain function)
        with _lock:
            if _cache_dir_chosen is None:
                _pending.append(disp)
            else:
                disp.enable_caching()
    return disp


#: numpy's error model: a division by zero gives inf or NaN (which the loops' finiteness tests catch)
#: instead of raising; without the check a division is straight-line code, which the compiler can
#: vectorise (softsmc.lanes). Results are otherwise the same bits.
_OPTIONS = {"nogil": True, "error_model": "numpy"}


def kernel(fn):
    """Compile ``fn`` with numba (cached on disk once :func:`enable_cache` ran), or leave it as Python
    under NUMBA_DISABLE_JIT."""
    return _register(numba.njit(**_OPTIONS)(fn))


def inline_kernel(fn):
    """Like :func:`kernel`, but inlined into its numba callers (for the per-step functions of the loop)."""
    return _register(numba.njit(inline="always", **_OPTIONS)(fn))


def generated_inline_kernel(fn):
    """:func:`inline_kernel` for generated source (no file to cache from): only ever inlined into cached callers."""
    return fn if JIT_DISABLED else numba.njit(inline="always", **_OPTIONS)(fn)


if JIT_DISABLED:

    def fixed_shape(arr, rows: int, cols: int):
        """``arr`` (C-contiguous float64, ``rows * cols`` elements) as a (rows, cols) view."""
        return arr.reshape(rows, cols)

else:
    from llvmlite import ir
    from numba.core import cgutils, types
    from numba.core.imputils import impl_ret_borrowed
    from numba.extending import intrinsic
    from numba.np.arrayobj import make_array, populate_array

    @intrinsic
    def fixed_shape(typingctx, arr, rows, cols):
        """``arr`` (C-contiguous float64, ``rows * cols`` elements: the caller checks) as a (rows, cols)
        view whose shape and strides are compile-time constants (``rows`` and ``cols`` literal ints).

        Why: numba indexes a 2-D array through its runtime shape, so the compiler cannot prove that two
        rows of one array do not overlap, and before it vectorises a loop over the columns it emits a
        runtime check for every pair of rows the loop touches (thousands of comparisons for the lanes'
        step, or no vectorisation at all). With constant strides the rows are provably apart."""
        if not (isinstance(rows, types.IntegerLiteral) and isinstance(cols, types.IntegerLiteral)):
            return None
        if not (isinstance(arr, types.Array) and arr.dtype == types.float64 and arr.layout == "C"):
            return None
        retty = types.Array(types.float64, 2, "C")

        def codegen(context, builder, sig, args):
            src = make_array(sig.args[0])(context, builder, args[0])
            dst = make_array(retty)(context, builder)
            r, c = sig.args[1].literal_value, sig.args[2].literal_value
            intp = context.get_value_type(types.intp)
            populate_array(dst, data=src.data, shape=[ir.Constant(intp, r), ir.Constant(intp, c)],
                           strides=[ir.Constant(intp, c * 8), ir.Constant(intp, 8)], itemsize=src.itemsize,
                           meminfo=src.meminfo, parent=src.parent)  # fmt: skip
            return impl_ret_borrowed(context, builder, retty, dst._getvalue())

        return retty(arr, rows, cols), codegen


if JIT_DISABLED:

    def select(cond, a, b):
        """``a if cond else b``."""
        return a if cond else b

else:

    @intrinsic
    def select(typingctx, cond, a, b):
        """``a if cond else b`` for two float64 (or two booleans) as one LLVM ``select``: both sides are
        evaluated, no branch. Why: ``a if c else b`` is a branch in numba's IR; when a side loads from an
        array LLVM may not hoist the load (it cannot prove it safe), and a lane loop with dozens of such
        diamonds around its stores is not vectorised by the LLVM of numba 0.68 (softsmc.lanes.lane_update).
        The caller makes sure both sides are safe to evaluate (in bounds)."""
        if not isinstance(cond, types.Boolean):
            return None
        if a == types.float64 and b == types.float64:
            ty = types.float64
        elif isinstance(a, types.Boolean) and isinstance(b, types.Boolean):
            ty = types.boolean
        else:
            return None

        def codegen(context, builder, sig, args):
            c, x, y = args
            return builder.select(context.cast(builder, c, sig.args[0], types.boolean), x, y)

        return ty(cond, ty, ty), codegen


if JIT_DISABLED:

    def larger(a: float, b: float) -> float:
        """``max(b, a)`` for numbers that are not NaN."""
        return a if a > b else b

else:

    @intrinsic
    def larger(typingctx, a, b):
        """The larger of two float64 that are not NaN (LLVM's ``maxnum``): then Python's ``max(b, a)``,
        ``a if a > b else b``, to the bit, unless they are zeros of opposite signs (either may come back).
        Why: a running maximum ``S[r, j] = a if a > S[r, j] else S[r, j]`` is a select between a new value
        and the old one of the same address, which LLVM's x86 backend stores as a masked store (on AMD Zen 3
        as costly as tens of plain stores); ``maxnum`` is one ``vmaxpd`` and a plain store. The caller makes
        sure that neither operand is NaN and that no -0 meets a +0."""
        if not (a == types.float64 and b == types.float64):
            return None

        def codegen(context, builder, sig, args):
            d = ir.DoubleType()
            fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(d, [d, d]), "llvm.maxnum.f64")
            return builder.call(fn, args, fastmath=("nnan", "nsz"))  # no NaN fix-up: one vmaxpd

        return types.float64(types.float64, types.float64), codegen
