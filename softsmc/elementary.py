"""Our own cube root and sine: inline, branch-light, and the same in every loop.

Why not libm: the HOSM observer (8) needs |e|^(2/3) every step, and every run its
disturbance sine (A1). Through ``math.pow`` and ``math.sin`` each is a call into libm
(this llvmlite has no vector math library), which the batched evaluator
(:mod:`softsmc.lanes`) cannot overlap or vectorise: the two calls were about a quarter
of its time. These are a few multiplications, one to three divisions and no call.

Both the scalar loop (:func:`softsmc.core.closed_loop`) and the batched one use them, so
their trajectories stay equal to the last bit. They are not libm's bits: a run differs
from one with ``math.pow``/``math.sin`` by rounding only: a last-bit change of the 2/3 power
moved the metrics of ten 50 s runs (five schemes, two disturbances) by at most 1.2e-12 relative
(measured before the switch); the regression tolerances are far wider, and pass unchanged.

- :func:`cbrt`: the real cube root, at most about 0.7 ulp from the exact value for positive
  normal numbers (tested against 40-digit decimals).
- :func:`sin`: the sine, at most about 1.5 ulp from the exact value for |x| <= 1e5 rad
  and 2.5 ulp up to 8e8 rad (tested; libm's is 0.5); beyond, the reduction loses accuracy
  gradually.
  A 50 s run at 3 rad/s reaches 150 rad.

Method (textbook, written here from the formulas):

- cube root: a first guess from the exponent bits (the biased exponent divided by 3 gives
  the cube root's exponent, and the high word's mantissa bits divided with it make a
  piecewise-linear guess within 3.2 %), two Halley steps y <- y (y^3 + 2x) / (2 y^3 + x) (each triples the
  correct bits: 15, then 45), then one Newton step written as y + (x / y^2 - y) / 3,
  whose rounding errors are those of the small correction only.
- sine: Cody-Waite reduction x = n pi/2 + r with pi/2 split into four parts of 24
  significant bits (so n * part is exact for |n| < 2^29), |r| <= pi/4; then the Taylor
  series of sin r (to r^17) or cos r (to r^16) by the quadrant n mod 4. On |r| <= pi/4
  the first omitted term is below 1e-19 relative.
"""

from __future__ import annotations

import math
import struct
from decimal import Decimal, getcontext
from fractions import Fraction

import numpy as np

from softsmc._jit import JIT_DISABLED, inline_kernel

# --------------------------------------------------------------------------------------------
# the bits of a double
# --------------------------------------------------------------------------------------------
if JIT_DISABLED:

    def float_bits(x: float) -> int:
        """The IEEE-754 bit pattern of ``x`` as a signed 64-bit integer."""
        return struct.unpack("<q", struct.pack("<d", x))[0]

    def bits_float(i: int) -> float:
        """The double whose IEEE-754 bit pattern is the signed 64-bit integer ``i``."""
        return struct.unpack("<d", struct.pack("<q", i))[0]

else:
    from llvmlite import ir
    from numba import types
    from numba.extending import intrinsic

    @intrinsic
    def float_bits(typingctx, x):
        """The IEEE-754 bit pattern of ``x`` as a signed 64-bit integer (a register move)."""

        def codegen(context, builder, signature, args):
            return builder.bitcast(args[0], ir.IntType(64))

        return types.int64(types.float64), codegen

    @intrinsic
    def bits_float(typingctx, i):
        """The double whose IEEE-754 bit pattern is the signed 64-bit integer ``i``."""

        def codegen(context, builder, signature, args):
            return builder.bitcast(args[0], ir.DoubleType())

        return types.float64(types.int64), codegen


# --------------------------------------------------------------------------------------------
# cube root
# --------------------------------------------------------------------------------------------
#: high word of the first guess: hi(x)/3 + _CBRT_BIAS, i.e. 2/3 of the exponent bias (1023 << 20) * 2/3
#: = 715128832, less an offset chosen by a scan over [1, 8) for the smallest worst error (3.2 %)
_CBRT_BIAS = 715128832 - 35300
#: below _TINY and above _HUGE the guess works on x scaled by 2^192 or 2^-192 (no intermediate
#: under- or overflows: y^3 + 2x, x / y^2), and the root is scaled back by 2^-64 or 2^64
_TINY = 2.0**-900
_HUGE = 2.0**900
_UP, _DOWN, _UP3, _DOWN3 = 2.0**192, 2.0**-192, 2.0**64, 2.0**-64
_MAX = 1.7976931348623157e308


@inline_kernel
def cbrt(x: float) -> float:
    """The real cube root of ``x >= 0`` (see the module docstring); 0 for 0, and x itself for inf and
    NaN. Straight-line code: the cases are selects, so a loop over it vectorises."""
    small = x < _TINY
    big = x > _HUGE
    xs = x * _UP if small else (x * _DOWN if big else x)
    hi = float_bits(xs) >> 32
    y = bits_float((((hi * 1431655766) >> 32) + _CBRT_BIAS) << 32)  # (hi * 1431655766) >> 32 = hi // 3 for hi < 2^31
    y3 = y * y * y
    y = y * ((y3 + 2.0 * xs) / (2.0 * y3 + xs))
    y3 = y * y * y
    y = y * ((y3 + 2.0 * xs) / (2.0 * y3 + xs))
    y = y + (xs / (y * y) - y) / 3.0
    y = y * _DOWN3 if small else (y * _UP3 if big else y)
    return y if (x > 0.0 and x <= _MAX) else x


# --------------------------------------------------------------------------------------------
# sine
# --------------------------------------------------------------------------------------------
getcontext().prec = 60
_PIO2 = Fraction(Decimal("1.57079632679489661923132169163975144209858469968755291048747229615390820314"))


def _split(value: Fraction, parts: int, bits: int) -> tuple[float, ...]:
    """``value`` as ``parts`` doubles of at most ``bits`` significant bits each (the last one rounded)."""
    out = []
    rest = value
    for i in range(parts):
        if i == parts - 1:
            out.append(float(rest))
            break
        e = math.frexp(float(rest))[1]  # rest = m 2^e, 0.5 <= m < 1
        scale = Fraction(2) ** (bits - e)
        chunk = Fraction(math.floor(rest * scale)) / scale
        out.append(float(chunk))
        rest -= chunk
    return tuple(out)


_P1, _P2, _P3, _P4 = _split(_PIO2, 4, 24)
_INV_PIO2 = float(1 / _PIO2)
#: Taylor coefficients (-1)^k / (2k+1)! and (-1)^k / (2k)!, k = 1 .. 8
_S = tuple(float(Fraction((-1) ** k, math.factorial(2 * k + 1))) for k in range(1, 9))
_C = tuple(float(Fraction((-1) ** k, math.factorial(2 * k))) for k in range(2, 9))
S1, S2, S3, S4, S5, S6, S7, S8 = _S
C2, C3, C4, C5, C6, C7, C8 = _C


@inline_kernel
def sin(x: float) -> float:
    """sin(x) in radians (see the module docstring); NaN for inf and NaN."""
    n = np.floor(x * _INV_PIO2 + 0.5)  # a float (math.floor is an integer in numba)
    r = x - n * _P1  # exact, and so is the next difference while |x| is large (Sterbenz)
    r = r - n * _P2
    r = r - n * _P3
    r = r - n * _P4
    r2 = r * r
    s = r + r * r2 * (S1 + r2 * (S2 + r2 * (S3 + r2 * (S4 + r2 * (S5 + r2 * (S6 + r2 * (S7 + r2 * S8)))))))
    c = 1.0 - 0.5 * r2 + r2 * r2 * (C2 + r2 * (C3 + r2 * (C4 + r2 * (C5 + r2 * (C6 + r2 * (C7 + r2 * C8))))))
    quadrant = n - 4.0 * np.floor(0.25 * n)  # n mod 4, in 0, 1, 2, 3
    v = c if quadrant == 1.0 or quadrant == 3.0 else s
    return -v if quadrant >= 2.0 else v
