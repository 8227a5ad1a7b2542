"""Small scalar kernels shared by observers, surfaces and controllers.

All functions take and return floats and compile with numba (see :mod:`softsmc._jit`).
"""

from __future__ import annotations

import math

import numpy as np

from softsmc._jit import kernel

_TWO_THIRDS = 2.0 / 3.0


@kernel
def sgn(x: float) -> float:
    """sign(x) with sign(0) = 0 (the Filippov set-valued sign, evaluated at its centre)."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0


@kernel
def spow(x: float, a: float) -> float:
    """Signed power ``x^[a] = |x|^a sign(x)`` (Notation 2), for a >= 0.

    ``spow(0, a) = 0`` for every a >= 0 (``0^[0] = sign(0) = 0``).
    The exponents of the paper's laws (1/2, 2/3, 3/2) take exact shortcuts
    (sqrt, cbrt), which cost a fraction of a general power in the closed loop.
    """
    if x == 0.0:
        return 0.0
    ax = abs(x)
    if a == 0.5:
        r = math.sqrt(ax)
    elif a == _TWO_THIRDS:
        r = np.cbrt(ax * ax)
    elif a == 1.5:
        r = ax * math.sqrt(ax)
    elif a == 0.75:
        r = math.sqrt(ax * math.sqrt(ax))
    else:
        r = math.pow(ax, a)
    return r if x > 0.0 else -r


@kernel
def neg_pow(x: float, a: float) -> tuple[float, bool]:
    """``|x|^a`` for a possibly negative exponent ``a``.

    Returns ``(value, zero_base)``. For ``a < 0`` and ``x == 0`` the power is
    singular; the value is then set to 0 and ``zero_base`` is True so that the
    caller can count the event (E9: "a singular term evaluated at an exact zero
    base is set to 0 and counted").
    """
    if x == 0.0 and a < 0.0:
        return 0.0, True
    if a == -0.25:  # the singular exponent a - 1 of the paper's a = a2 = 0.75
        return 1.0 / math.sqrt(math.sqrt(abs(x))), False
    return math.pow(abs(x), a), False
