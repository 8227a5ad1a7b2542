"""softsmc.elementary: our cube root and sine against 40-digit decimals, and the exact shortcuts
apow takes with them; softsmc.lanes' structure keys and lane parameters."""

from __future__ import annotations

import math
import subprocess
import sys
from decimal import Decimal, getcontext

import numpy as np
import pytest

from softsmc import elementary as el
from softsmc import lanes
from softsmc._jit import JIT_DISABLED, kernel
from softsmc.kernels import apow

getcontext().prec = 60
PI = Decimal("3.14159265358979323846264338327950288419716939937510582097494459230781640628620899")


def _ulps(got: float, exact: Decimal) -> float:
    return float(abs(Decimal(got) - exact) / Decimal(math.ulp(float(exact))))


def _sin_exact(x: float) -> Decimal:
    d = Decimal(x)
    r = d - (d / (2 * PI)).to_integral_value() * 2 * PI
    total, term, n = Decimal(0), r, 1
    while abs(term) > Decimal(10) ** -50:
        total += term
        term = -term * r * r / ((n + 1) * (n + 2))
        n += 2
    return total


@kernel
def _cbrt_all(x, out):
    for i in range(x.shape[0]):
        out[i] = el.cbrt(x[i])


@kernel
def _sin_all(x, out):
    for i in range(x.shape[0]):
        out[i] = el.sin(x[i])


def test_cbrt_within_0p75_ulp_over_the_whole_range():
    # 2^-1000 .. 2^1000, the scaled ends included; a planted error of 1 ulp would exceed the bound
    rng = np.random.default_rng(1)
    x = np.exp2(rng.uniform(-1000.0, 1000.0, 1500))
    got = np.empty_like(x)
    _cbrt_all(x, got)
    worst = max(_ulps(g, Decimal(v) ** (Decimal(1) / 3)) for g, v in zip(got, x, strict=True))
    assert worst <= 0.75


def test_cbrt_exact_cubes_and_special_values():
    x = np.array([8.0, 27.0, 0.125, 1e-300 * 1e-3, 0.0, math.inf])
    got = np.empty_like(x)
    _cbrt_all(x, got)
    assert got[:3].tolist() == [2.0, 3.0, 0.5]
    assert got[3] == pytest.approx(1e-101, rel=1e-15)
    assert got[4] == 0.0 and got[5] == math.inf
    nan = np.array([math.nan])
    _cbrt_all(nan, nan)
    assert math.isnan(nan[0])


@pytest.mark.parametrize(("lo", "hi", "bound"), [(-1.0, 1.0, 1.5), (-200.0, 200.0, 1.5), (-1e5, 1e5, 1.5),
                                                 (-8e8, 8e8, 2.5)])  # fmt: skip
def test_sin_within_its_documented_ulps(lo, hi, bound):
    rng = np.random.default_rng(2)
    x = rng.uniform(lo, hi, 1500)
    got = np.empty_like(x)
    _sin_all(x, got)
    assert max(_ulps(g, _sin_exact(v)) for g, v in zip(got, x, strict=True)) <= bound
    assert np.max(np.abs(got - np.sin(x))) < 1e-15 * max(1.0, hi / 1e5)


def test_sin_special_values():
    x = np.array([0.0, -0.0, math.pi / 2, -math.pi, math.inf, math.nan])
    got = np.empty_like(x)
    _sin_all(x, got)
    assert got[0] == 0.0 and got[2] == 1.0
    assert abs(got[3]) < 2e-16
    assert math.isnan(got[4]) and math.isnan(got[5])


def test_apow_takes_the_cube_root_for_one_third_and_two_thirds():
    for x in (1e-9, 0.37, 2.0, 5e4):
        c = el.cbrt(x)
        assert apow(x, 1.0 / 3.0) == c
        assert apow(x, 2.0 / 3.0) == c * c
        assert apow(x, 2.0 / 3.0) == pytest.approx(x ** (2.0 / 3.0), rel=4e-16)


@pytest.mark.skipif(JIT_DISABLED, reason="compares the compiled functions with the plain Python ones")
def test_plain_python_gives_the_same_bits():
    """Under NUMBA_DISABLE_JIT (the tests' reference mode) both functions compute the same bits."""
    x = np.concatenate([np.exp2(np.random.default_rng(3).uniform(-1000, 1000, 200)),
                        np.random.default_rng(4).uniform(-1e4, 1e4, 200)])  # fmt: skip
    c = np.empty_like(x)
    s = np.empty_like(x)
    _cbrt_all(np.abs(x), c)
    _sin_all(x, s)
    code = ("import sys\nfrom softsmc import elementary as el\n"
            "x = [float.fromhex(v) for v in sys.stdin.read().split()]\n"
            "print(' '.join(v.hex() for v in [el.cbrt(abs(v)) for v in x] + [el.sin(v) for v in x]))")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], input=" ".join(float(v).hex() for v in x),
                         capture_output=True, text=True, env={"NUMBA_DISABLE_JIT": "1", "PATH": ""},
                         check=True).stdout  # fmt: skip
    assert [float.fromhex(v) for v in out.split()] == c.tolist() + s.tolist()


def test_structure_key_fixes_codes_and_used_exponents_only():
    from softsmc import SimConfig
    from softsmc.batch import Run, prepare

    P = prepare(Run("hosm-lsm", {"config": SimConfig(T=0.01)})).params
    key = lanes.structure_key(P)
    assert key & 1
    # the lane matrix round trip: the generated lane parameters equal the record, codes as floats
    F = np.repeat(lanes.lane_matrix_column(P)[:, None], 3, axis=1)
    params = lanes.lane_params
    assert np.array_equal([float(v) for v in params(0, F, 1)], [float(v) for v in P], equal_nan=True)
    # exponents of surfaces HOSM+LSM does not have: NaN
    unused = {"ftsm_a2", "nftsm_a3", "nftsm_b3", "proposed_a", "proposed_b", "proposed_b2"}
    got = params(key, F, 1)._asdict()
    assert all(math.isnan(got[n]) for n in unused)
    names = [n for n in got if n not in unused]
    assert np.array_equal([float(got[n]) for n in names], [float(getattr(P, n)) for n in names], equal_nan=True)
    # an exponent a part reads but the key cannot hold: generic
    assert lanes.structure_key(P._replace(p1=0.6)) == 0
    # one it does not read (the HOSM+LSM scheme has no FTSM surface): still specialised, same key
    assert lanes.structure_key(P._replace(ftsm_a2=0.6)) == key
    # another part code: another key
    assert lanes.structure_key(P._replace(surface=P.surface + 1)) != key


def test_structure_key_takes_the_ftsm_exponent_as_general_unless_it_or_a2_minus_1_is_a_shortcut():
    from softsmc import SimConfig
    from softsmc.batch import Run, prepare

    P = prepare(Run("hosm-ftsm", {"config": SimConfig(T=0.01)})).params
    shift = lanes._EXP_SHIFT["ftsm_a2"]
    assert (lanes.structure_key(P) >> shift) & 15 == lanes.EXPONENTS.index(0.75)  # the reference: a constant
    general = lanes.structure_key(P._replace(ftsm_a2=0.66))
    assert (general >> shift) & 15 == lanes.GENERAL
    assert lanes.structure_key(P._replace(ftsm_a2=0.61)) == general  # one key for every such a2
    assert lanes.structure_key(P._replace(ftsm_a2=1.75)) == 0  # a2 - 1 = 3/4: a shortcut of apow
    assert lanes.structure_key(P._replace(ftsm_a2=math.nan)) == 0
    assert lanes.structure_key(P._replace(ftsm_a2=0.66, p1=0.6)) == 0  # the observer's exponents cannot be general
    # the generated lane parameters hand the value itself (a general exponent) to the parts
    F = lanes.lane_matrix_column(P._replace(ftsm_a2=0.66))[:, None]
    assert float(lanes.lane_params(general, F, 0).ftsm_a2) == 0.66


def test_shortcuts_are_the_exponents_apow_tests():
    """softsmc.kernels.SHORTCUTS (what a general exponent must miss) lists exactly the exponents apow
    compares its argument with."""
    import ast
    import inspect

    from softsmc import kernels

    fn = kernels.apow if JIT_DISABLED else kernels.apow.py_func
    tested = [eval(compile(ast.Expression(node.comparators[0]), "apow", "eval"), {})  # constants: 0.5, 2.0 / 3.0
              for node in ast.walk(ast.parse(inspect.getsource(fn)))
              if isinstance(node, ast.Compare) and isinstance(node.left, ast.Name) and node.left.id == "a"]
    assert tested == list(kernels.SHORTCUTS)
