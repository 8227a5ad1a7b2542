"""Small scalar kernels shared by observers, surfaces and controllers.

All functions take and return floats and compile with numba (see :mod:`softsmc._jit`).
"""

from __future__ import annotations

import math

from softsmc._jit import kernel
from softsmc.elementary import cbrt


@kernel
def sgn(x: float) -> float:
    """sign(x) with sign(0) = 0 (the Filippov set-valued sign, evaluated at its centre)."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0


#: the exponents for which :func:`apow` takes a shortcut instead of ``math.pow`` (in its order)
SHORTCUTS: tuple[float, ...] = (0.5, 0.75, 1.0, 1.5, 2.0, -0.25, 2.0 / 3.0, 1.0 / 3.0)


@kernel
def apow(ax: float, a: float) -> float:
    """``ax^a`` for ``ax >= 0``.

    The exponents of the paper's laws and observer (1/2, 3/4, 1, 3/2, 2, the singular -1/4,
    and 2/3 and 1/3 of the HOSM observer (8), E2) take shortcuts through square roots,
    :func:`softsmc.elementary.cbrt` and products, which cost a fraction of a general power
    in the closed loop; any other exponent uses ``math.pow``.
    """
    if a == 0.5:
        return math.sqrt(ax)
    if a == 0.75:
        return math.sqrt(ax * math.sqrt(ax))
    if a == 1.0:
        return ax
    if a == 1.5:
        return ax * math.sqrt(ax)
    if a == 2.0:
        return ax * ax
    if a == -0.25:
        return 1.0 / math.sqrt(math.sqrt(ax))
    if a == 2.0 / 3.0:
        c = cbrt(ax)
        return c * c
    if a == 1.0 / 3.0:
        return cbrt(ax)
    return math.pow(ax, a)


@kernel
def spow(x: float, a: float) -> float:
    """Signed power ``x^[a] = |x|^a sign(x)`` (Notation 2), for a >= 0.

    ``spow(0, a) = 0`` for every a >= 0 (``0^[0] = sign(0) = 0``).
    """
    if x == 0.0:
        return 0.0
    r = apow(abs(x), a)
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
    return apow(abs(x), a), False
