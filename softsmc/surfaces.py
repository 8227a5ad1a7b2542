"""Sliding surfaces: LSM (23), FTSM (27), comparison NFTSM (31), proposed NFTSM (10)-(14).

Arguments follow one order everywhere: tracking error ``e1 = q1 - q_d`` (rad),
estimated velocity error ``e2h = qh2 - qd_dot`` (rad/s, E3), then gains.
"""

from __future__ import annotations

import math

from softsmc._jit import kernel
from softsmc.kernels import apow, neg_pow, spow


@kernel
def lsm(e1: float, e2h: float, lam1: float) -> float:
    """Linear surface (23): s1 = e2h + lam1 e1 (rad/s)."""
    return e2h + lam1 * e1


@kernel
def ftsm(e1: float, e2h: float, lam21: float, lam22: float, a2: float) -> float:
    """Fast terminal surface (27), s2 = e2h + lam21 e1 + lam22 e1^[a2] (E9: signed power)."""
    return e2h + lam21 * e1 + lam22 * spow(e1, a2)


@kernel
def nftsm(e1: float, e2h: float, lam31: float, lam32: float, a3: float, b3: float) -> float:
    """Comparison nonsingular surface (31), s3 = e1 + lam31 e1^[a3] + lam32 e2h^[b3] (rad)."""
    return e1 + lam31 * spow(e1, a3) + lam32 * spow(e2h, b3)


def mu_from_sigma(a: float, b: float, sigma: float) -> tuple[float, float]:
    """mu1, mu2 of (14), the unique values that make phi and phi' continuous at |e1| = sigma.

    mu1 = (b - a)/(b - 1) sigma^(a-1),  mu2 = (a - 1)/(b - 1) sigma^(a-b).
    Note mu2 < 0 whenever a < 1 (E7), although the text asks mu2 > 0.
    """
    if not sigma > 0.0:
        raise ValueError(f"sigma must be > 0 rad, got {sigma}")
    if not 1.0 < b:
        raise ValueError(f"b must be > 1 for (14), got {b}")
    mu1 = (b - a) / (b - 1.0) * math.pow(sigma, a - 1.0)
    mu2 = (a - 1.0) / (b - 1.0) * math.pow(sigma, a - b)
    return mu1, mu2


@kernel
def sbar(e1: float, e2h: float, lam13: float, lam14: float, b2: float) -> float:
    """Switching surface s_bar = e2h + lam13 e1 + lam14 e1^[b2] of (11)."""
    return e2h + lam13 * e1 + lam14 * spow(e1, b2)


@kernel
def phi(e1: float, sb: float, a: float, b: float, sigma: float, mu1: float, mu2: float) -> float:
    """Switching function phi(e1) of (11).

    ``e1^[a]`` when s_bar = 0 or |e1| >= sigma, else ``mu1 e1 + mu2 e1^[b]``.
    """
    if sb == 0.0 or abs(e1) >= sigma:
        return spow(e1, a)
    return mu1 * e1 + mu2 * spow(e1, b)


@kernel
def phi_slope(
    e1: float, sb: float, a: float, b: float, sigma: float, mu1: float, mu2: float
) -> tuple[float, bool]:
    """d phi / d e1, the factor of (12) and (16): phi' = slope * e1', phi1 = slope * e2h.

    ``a |e1|^(a-1)`` on the outer branch (bounded by a sigma^(a-1) when s_bar != 0),
    ``mu1 + mu2 b |e1|^(b-1)`` inside. Returns ``(slope, zero_base)``; the outer
    branch is singular only at e1 = 0 with s_bar = 0, which is counted.
    """
    if sb == 0.0 or abs(e1) >= sigma:
        val, zb = neg_pow(e1, a - 1.0)
        return a * val, zb
    return mu1 + mu2 * b * apow(abs(e1), b - 1.0), False


@kernel
def proposed(e1: float, e2h: float, lam11: float, lam12: float, phi_value: float) -> float:
    """Proposed NFTSM surface (10): s = e2h + lam11 e1 + lam12 phi(e1) (rad/s)."""
    return e2h + lam11 * e1 + lam12 * phi_value
