"""Plain-Python references of the paper's parts: the arithmetic of each part written again from the
equations, in Python floats and :mod:`math` only. They call no softsmc kernel, so a mistake in a kernel
shows up as a disagreement with ``benchmarks/reference_loop`` (which runs the loop on these).

Each function has the signature of its part's kernel (:mod:`softsmc.parts`): ``G`` is the part's gains
record (a namedtuple with the gains class's field names), ``P`` the whole CoreParams record.
"""

from __future__ import annotations

import math

#: |q| at which M(q) of (36) vanishes, squared: 504/20
Q2_SINGULAR = 504.0 / 20.0


def sgn(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def spow(x: float, a: float) -> float:
    """x^[a] = |x|^a sign(x) (Notation 2); 0 at x = 0."""
    if x == 0.0:
        return 0.0
    return abs(x) ** a * sgn(x)


def abs_pow(x: float, a: float) -> tuple[float, bool]:
    """|x|^a, with a possibly negative; an exact zero base of a negative power gives (0, True) (E9)."""
    if x == 0.0 and a < 0.0:
        return 0.0, True
    return abs(x) ** a, False


def drift(q1: float, q2: float) -> float:
    """Drift f = -M^{-1} C q2 of (5) for (36)."""
    return q1 * q2 * q2 / (Q2_SINGULAR - q1 * q1)


# observers: coupling (cancel, inj, g_eta) and rhs (qh1', qh2', qh3')


def hosm_coupling(qt1, G, P):
    return G.k21 * spow(qt1, P.p2) + G.k22 * qt1, 0.0, 0.0


def hosm_rhs(qm, qh1, qh2, qh3, tau, G, P):  # (8)/(9), E1
    e = P.obs_sign * (qh1 - qm)
    d1 = -G.k11 * spow(e, P.p1) - G.k12 * e + qh2
    d2 = -G.k21 * spow(e, P.p2) - G.k22 * e + drift(qm, qh2) + tau + qh3
    return d1, d2, -G.k31 * sgn(e)


def sto_coupling(qt1, G, P):  # (25), E10
    return 0.0, -G.k1c * sgn(qt1) - G.k1d * qt1, P.sto_sign


def sto_rhs(qm, qh1, qh2, qh3, tau, G, P):  # (22)
    e = qh1 - qm
    d1 = -G.k1a * spow(e, 0.5) - G.k1b * e + qh2
    d2 = -G.k1c * sgn(e) - G.k1d * e + drift(qm, qh2) + tau
    return d1, d2, 0.0


# surfaces: (s, sbar, L1, L2, ds/de1, singular size, zero base, |base| of a negative power)


def lsm_surface(e1, e2h, qh2, need_ds, G, P):  # (23)
    return e2h + G.lam1 * e1, math.nan, G.lam1 * e2h, 0.0, G.lam1, 0.0, False, math.inf


def ftsm_surface(e1, e2h, qh2, need_ds, G, P):  # (27), (29) with E9
    s = e2h + G.lam21 * e1 + G.lam22 * spow(e1, G.a2)
    if P.ftsm_literal:
        val, zb = abs_pow(e2h, G.a2 - 1.0)
        term = G.a2 * G.lam22 * val * sgn(e2h)
    else:
        val, zb = abs_pow(e1, G.a2 - 1.0)
        term = G.a2 * G.lam22 * val * e2h
    ds = G.lam21 + G.a2 * G.lam22 * abs_pow(e1, G.a2 - 1.0)[0]
    negbase = abs(e2h) if P.ftsm_literal else abs(e1)
    return s, math.nan, G.lam21 * e2h, term, ds, abs(term), zb, negbase


def nftsm_surface(e1, e2h, qh2, need_ds, G, P):  # (31), (33)
    s = e1 + G.lam31 * spow(e1, G.a3) + G.lam32 * spow(e2h, G.b3)
    shaping = spow(e2h, 2.0 - G.b3) * (1.0 + G.lam31 * G.a3 * abs(e1) ** (G.a3 - 1.0)) / (G.lam32 * G.b3)
    return s, math.nan, shaping, 0.0, 1.0 + G.lam31 * G.a3 * abs(e1) ** (G.a3 - 1.0), 0.0, False, math.inf


def proposed_surface(e1, e2h, qh2, need_ds, G, P):  # (10)-(16)
    sb = e2h + G.lam13 * e1 + G.lam14 * spow(e1, G.b2)
    zb = False
    negbase = math.inf
    if sb == 0.0 or abs(e1) >= G.sigma:
        ph = spow(e1, G.a)
        val, zb = abs_pow(e1, G.a - 1.0)
        slope = G.a * val
        negbase = abs(e1)
    else:
        ph = G.mu1 * e1 + G.mu2 * spow(e1, G.b)
        slope = G.mu1 + G.mu2 * G.b * abs(e1) ** (G.b - 1.0)
    s = e2h + G.lam11 * e1 + G.lam12 * ph
    phi1 = slope * (qh2 if P.phi1_literal else e2h)
    return s, sb, G.lam11 * e2h, G.lam12 * phi1, G.lam11 + G.lam12 * slope, abs(G.lam12 * phi1), zb, negbase


# laws: (tau, k_s1, k_s2, k_p1, k_p2, z', xi')


def _stc(tau, s, z, xi, G, P, adapt: bool):
    nan = math.nan
    ks1 = ks2 = kp1 = kp2 = nan
    if z >= 0.0:  # adaptive gains (17) (k_p2 = kz4 z^2, or z under N1)
        ks1, ks2, kp1, kp2 = G.kz1 * math.sqrt(z), G.kz2 * z, G.kz3 * z, G.kz4 * z**P.kp2_power
    tau = tau + (-ks1 * spow(s, 0.5) - ks2 * s + xi)
    if not adapt or abs(s) <= G.sigma_s:  # (17)/(21) with E5
        dz = 0.0
    elif P.z_signed:
        dz = G.kzu * spow(s, 0.5)
    else:
        dz = G.kzu * math.sqrt(abs(s))
    return tau, ks1, ks2, kp1, kp2, dz, -kp1 * sgn(s) + P.kp2_sign * kp2 * s  # (20), E6


def stc_law(tau, s, z, xi, G, P):
    return _stc(tau, s, z, xi, G, P, True)


def stc_fixed_law(tau, s, z, xi, G, P):
    return _stc(tau, s, z, xi, G, P, False)


def nftsm33_law(tau, s, z, xi, G, P):  # (33)
    return tau - G.k3g * spow(s, 0.5) - G.k3h * s, G.k3g, G.k3h, math.nan, math.nan, 0.0, 0.0
