"""Small scalar kernels shared by observers, surfaces and controllers.

All functions take and return floats and compile with numba (see :mod:`softsmc._jit`).
"""

from __future__ import annotations

import math

from softsmc._jit import kernel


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
    """
    if x == 0.0:
        return 0.0
    return math.pow(abs(x), a) * sgn(x)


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
    return math.pow(abs(x), a), False
