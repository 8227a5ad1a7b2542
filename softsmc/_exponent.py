"""A float exponent known, at compile time, to be none of the shortcuts of :func:`softsmc.kernels.apow`.

:func:`~softsmc.kernels.apow` tests its exponent against the paper's exponents (1/2, 3/4, 2/3, ...)
and takes a square root or a product for them, ``math.pow`` for any other. In the batched loop
(:mod:`softsmc.lanes`) an exponent is either a compile-time constant (the tests fold away) or, in
the generic kernel, a load: then every power is a chain of branches per lane, and the step cannot
be vectorised. ``study explain`` searches the FTSM exponent a2 over an interval, so nearly every
value is a load.

:func:`general` marks a float64 as such an exponent: a value of its own numba type, stored as a
float64, which

- compares unequal to every number (``==`` is False, ``!=`` True: the shortcut tests fold away),
  and is ordered as its value (``<``, ``<=``, ``>``, ``>=``);
- shifted by a number (``+``, ``-``) is again a general exponent (``a2 - 1`` of the FTSM's
  singular term), and scaled (``*``, ``/``) is a plain float;
- as the exponent of ``math.pow`` is its value.

So ``apow(x, general(a))`` compiles to ``math.pow(x, a)``, which is what ``apow(x, a)`` computes for
an ``a`` that is not a shortcut, to the bit. The caller must make sure of that, for the value and for
every shift of it the parts compute (:func:`softsmc.lanes.structure_key` does). Under
``NUMBA_DISABLE_JIT`` :func:`general` returns the float itself, which is then the same thing.
"""

from __future__ import annotations

import math
import operator

from softsmc._jit import JIT_DISABLED

if JIT_DISABLED:

    def general(x: float) -> float:
        """``x`` as a general exponent (here: ``x`` itself)."""
        return x

else:
    from llvmlite import ir
    from numba.core import types
    from numba.extending import intrinsic, models, overload, register_model

    class GeneralExponent(types.Type):
        """numba type of a float64 exponent that is none of apow's shortcuts."""

        def __init__(self) -> None:
            super().__init__(name="GeneralExponent")

    general_exponent = GeneralExponent()

    @register_model(GeneralExponent)
    class _Model(models.PrimitiveModel):
        def __init__(self, dmm, fe_type) -> None:
            super().__init__(dmm, fe_type, ir.DoubleType())

    @intrinsic
    def general(typingctx, x):
        """``x`` (a float64) as a general exponent."""
        if x != types.float64:
            return None
        return general_exponent(x), lambda context, builder, sig, args: args[0]

    @intrinsic
    def _value(typingctx, a):
        if not isinstance(a, GeneralExponent):
            return None
        return types.float64(a), lambda context, builder, sig, args: args[0]

    def _gen(a) -> bool:
        return isinstance(a, GeneralExponent)

    def _num(b) -> bool:
        return isinstance(b, (types.Float, types.Integer))

    @overload(operator.eq)
    def _eq(a, b):
        if (_gen(a) and _num(b)) or (_num(a) and _gen(b)):
            return lambda a, b: False

    @overload(operator.ne)
    def _ne(a, b):
        if (_gen(a) and _num(b)) or (_num(a) and _gen(b)):
            return lambda a, b: True

    def _on_value(op):
        """``op`` with a general exponent on either side applied to its value (ordering, scaling)."""

        @overload(op)
        def _impl(a, b):
            if _gen(a) and _num(b):
                return lambda a, b: op(_value(a), b)
            if _num(a) and _gen(b):
                return lambda a, b: op(a, _value(b))

    def _shifted(op):
        """``op`` (a shift) of a general exponent by a number: again a general exponent."""

        @overload(op)
        def _impl(a, b):
            if _gen(a) and _num(b):
                return lambda a, b: general(op(_value(a), float(b)))

    for _op in (operator.lt, operator.le, operator.gt, operator.ge, operator.mul, operator.truediv):
        _on_value(_op)
    for _op in (operator.add, operator.sub):
        _shifted(_op)

    @overload(math.pow)
    def _pow(x, a):
        if _num(x) and _gen(a):
            return lambda x, a: math.pow(x, _value(a))
