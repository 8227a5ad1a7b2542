"""The parts of the paper, each one spec of :mod:`softsmc.parts`: the HOSM (8) and STO (22)
observers, the surfaces LSM (23), FTSM (27), NFTSM (31) and the proposed NFTSM (10)-(14), the
adaptive STC laws (15)/(25)/(29)/(35) (and the ablation's frozen one) and the law (33).

Each part's kernel is the glue between the record (its gains ``G``, the switches of ``P``) and the
equation kernels of :mod:`softsmc.observers`, :mod:`softsmc.surfaces` and :mod:`softsmc.controllers`;
its reference is the plain-Python arithmetic of :mod:`softsmc.references`.

    observer   hosm      HOSM (8)/(9)      HOSMGains        table [set.hosm]
               sto       STO (22)          STOGains         table [set.sto]
    surface    lsm       LSM (23)          LSMSurface       s in rad/s
               ftsm      FTSM (27)         FTSMSurface      s in rad/s
               nftsm     NFTSM (31)        NFTSMSurface     s in rad
               proposed  NFTSM (10)-(14)   ProposedSurface  s in rad/s
    law        stc15     STC (15)          AdaptiveSTC      adaptive (17), uses qh3, E6, N1
               stc       STC (25)/(29)/(35) AdaptiveSTC     adaptive (17), qh3 only under E11
               stc15-fixed  STC (15), z' = 0  AdaptiveSTC   gains frozen at z0 (ablation)
               nftsm33   (33)              NFTSMController  fixed gains, no integral
"""

from __future__ import annotations

import math

from softsmc import controllers as ctl
from softsmc import references as ref
from softsmc import surfaces as srf
from softsmc._jit import inline_kernel
from softsmc.kernels import neg_pow, sgn, spow
from softsmc.observers import hosm_rhs, sto_rhs
from softsmc.params import (
    AdaptiveSTC,
    FTSMSurface,
    HOSMGains,
    LSMSurface,
    NFTSMController,
    NFTSMSurface,
    ProposedSurface,
    STOGains,
)
from softsmc.parts import Law, Observer, Surface, register_part

# --------------------------------------------------------------------------------------------
# observers
# --------------------------------------------------------------------------------------------


@inline_kernel
def hosm_coupling(qt1, G, P):
    """HOSM (8): c_obs = k21 qt1^[p2] + k22 qt1 cancels the injection into qh2 (15), (29), (33), (35)."""
    return ctl.hosm_cancel(qt1, G.k21, G.k22, P.p2), 0.0, 0.0


@inline_kernel
def hosm_observer(qm, qh1, qh2, qh3, tau, G, P):
    """(qh1', qh2', qh3') of the HOSM (8)/(9) (E1: P.obs_sign; E2: P.p2)."""
    return hosm_rhs(qm, qh1, qh2, qh3, tau, G.k11, G.k12, G.k21, G.k22, G.k31, P.p1, P.p2, P.obs_sign)


@inline_kernel
def sto_coupling(qt1, G, P):
    """STO (22), as in (25) with E10: the law subtracts ``sto_sign * inj``, inj = -k1c sign(qt1) - k1d qt1,
    and adds ``g_obs eta`` with g_obs = sto_sign."""
    return 0.0, -G.k1c * sgn(qt1) - G.k1d * qt1, P.sto_sign


@inline_kernel
def sto_observer(qm, qh1, qh2, qh3, tau, G, P):
    """(qh1', qh2', 0) of the STO (22)."""
    d1, d2 = sto_rhs(qm, qh1, qh2, tau, G.k1a, G.k1b, G.k1c, G.k1d, 1.0)
    return d1, d2, 0.0


# --------------------------------------------------------------------------------------------
# surfaces: (s, sbar, L1, L2, ds/de1, singular term, zero base, |base| of a negative power (A7))
# --------------------------------------------------------------------------------------------


@inline_kernel
def lsm_surface(e1, e2h, qh2, need_ds, G, P):
    """LSM (23); L1 = lam1 e2hat, ds/de1 = lam1 (the lam1 of (25))."""
    s = srf.lsm(e1, e2h, G.lam1)
    return s, math.nan, G.lam1 * e2h, 0.0, G.lam1, 0.0, False, math.inf


@inline_kernel
def ftsm_surface(e1, e2h, qh2, need_ds, G, P):
    """FTSM (27) and the singular term of (29) (E9: P.ftsm_literal); ds/de1 only when the observer needs it."""
    s = srf.ftsm(e1, e2h, G.lam21, G.lam22, G.a2)
    term, zb = ctl.ftsm_singular(e1, e2h, G.lam22, G.a2, P.ftsm_literal)
    negbase = abs(e2h) if P.ftsm_literal else abs(e1)
    ds = G.lam21
    if need_ds:  # only the STO coupling needs ds/de1 (saves a power per step)
        val, _ = neg_pow(e1, G.a2 - 1.0)
        ds += G.a2 * G.lam22 * val
    return s, math.nan, G.lam21 * e2h, term, ds, abs(term), zb, negbase


@inline_kernel
def nftsm_surface(e1, e2h, qh2, need_ds, G, P):
    """Comparison NFTSM (31) with the surface-shaping term of (33) as L1."""
    s = srf.nftsm(e1, e2h, G.lam31, G.lam32, G.a3, G.b3)
    eq = ctl.nftsm_equivalent(e1, e2h, G.lam31, G.lam32, G.a3, G.b3)
    ds = 1.0
    if need_ds:
        ds += G.lam31 * G.a3 * abs(e1) ** (G.a3 - 1.0)
    return s, math.nan, eq, 0.0, ds, 0.0, False, math.inf


@inline_kernel
def proposed_surface(e1, e2h, qh2, need_ds, G, P):
    """Proposed NFTSM (10)-(14): s_bar (11) (E8), phi (11), phi1 of (16) (E4)."""
    sb = srf.sbar(e1, e2h, G.lam13, G.lam14, G.b2)
    ph = srf.phi(e1, sb, G.a, G.b, G.sigma, G.mu1, G.mu2)
    s = srf.proposed(e1, e2h, G.lam11, G.lam12, ph)
    slope, zb = srf.phi_slope(e1, sb, G.a, G.b, G.sigma, G.mu1, G.mu2)
    phi1 = slope * (qh2 if P.phi1_literal else e2h)
    negbase = math.inf
    if sb == 0.0 or abs(e1) >= G.sigma:
        negbase = abs(e1)  # a |e1|^(a-1): bounded by a sigma^(a-1) unless s_bar = 0
    return s, sb, G.lam11 * e2h, G.lam12 * phi1, G.lam11 + G.lam12 * slope, abs(G.lam12 * phi1), zb, negbase


def proposed_record(gains: ProposedSurface, reading) -> dict[str, float]:
    """mu1, mu2 from (14) with sigma, or the printed ones (E7); lam13, lam14 of s_bar (E8)."""
    mu1, mu2 = gains.mu(literal=reading("E7") == "literal")
    lam13, lam14 = gains.sbar_gains
    return {"mu1": mu1, "mu2": mu2, "lam13": lam13, "lam14": lam14}


# --------------------------------------------------------------------------------------------
# laws: (tau, k_s1, k_s2, k_p1, k_p2, z', xi')
# --------------------------------------------------------------------------------------------


@inline_kernel
def stc_law(tau, s, z, xi, G, P):
    """The adaptive STC of (15)/(25)/(29)/(35): gains (17), output (20), z' of (17)/(21) (E5), xi' (20) (E6)."""
    ks1, ks2, kp1, kp2 = ctl.adaptive_gains(z, G.kz1, G.kz2, G.kz3, G.kz4, P.kp2_power)
    tau = tau + ctl.stc_output(s, ks1, ks2, xi)
    dz = ctl.z_rate(s, G.kzu, G.sigma_s, P.z_signed)
    dxi = ctl.xi_rate(s, kp1, kp2, P.kp2_sign)
    return tau, ks1, ks2, kp1, kp2, dz, dxi


@inline_kernel
def stc_fixed_law(tau, s, z, xi, G, P):
    """The STC (15) with z' = 0: its gains stay at their values for z0 (ablation)."""
    ks1, ks2, kp1, kp2 = ctl.adaptive_gains(z, G.kz1, G.kz2, G.kz3, G.kz4, P.kp2_power)
    tau = tau + ctl.stc_output(s, ks1, ks2, xi)
    dxi = ctl.xi_rate(s, kp1, kp2, P.kp2_sign)
    return tau, ks1, ks2, kp1, kp2, 0.0, dxi


@inline_kernel
def nftsm33_law(tau, s, z, xi, G, P):
    """(33): -k3g s^[1/2] - k3h s with fixed gains and no integral."""
    nan = math.nan
    return tau - G.k3g * spow(s, 0.5) - G.k3h * s, G.k3g, G.k3h, nan, nan, 0.0, 0.0


for _part in (
    Observer("hosm", "HOSM (8)", HOSMGains, hosm_coupling, hosm_observer, (ref.hosm_coupling, ref.hosm_rhs),
             estimates_disturbance=True, absent=("eta",), exponents=("p1", "p2")),
    Observer("sto", "STO (22)", STOGains, sto_coupling, sto_observer, (ref.sto_coupling, ref.sto_rhs),
             integrates=True, absent=("qh3",)),
    Surface("lsm", "LSM (23)", LSMSurface, lsm_surface, ref.lsm_surface, absent=("sbar", "singular_term")),
    Surface("ftsm", "FTSM (27)", FTSMSurface, ftsm_surface, ref.ftsm_surface, absent=("sbar",),
            exponents=("a2",), general={"a2": (0.0, -1.0)}),
    Surface("nftsm", "NFTSM (31)", NFTSMSurface, nftsm_surface, ref.nftsm_surface, unit="rad",
            absent=("sbar", "singular_term"), exponents=("a3", "b3")),
    Surface("proposed", "NFTSM (10)", ProposedSurface, proposed_surface, ref.proposed_surface,
            exponents=("a", "b", "b2"), record=proposed_record),
    Law("stc15", "STC (15)", AdaptiveSTC, stc_law, ref.stc_law, adaptive=True, q3="always",
        exponents=("kp2_power",), namespace="stc"),
    Law("stc", "STC (25)/(29)/(35)", AdaptiveSTC, stc_law, ref.stc_law, adaptive=True, q3="E11",
        exponents=("kp2_power",)),
    Law("stc15-fixed", "STC (15), fixed gains", AdaptiveSTC, stc_fixed_law, ref.stc_fixed_law, adaptive=False,
        q3="always", exponents=("kp2_power",)),
    Law("nftsm33", "(33)", NFTSMController, nftsm33_law, ref.nftsm33_law, adaptive=False, q3="always",
        absent=("z", "xi", "k_p1", "k_p2")),
):
    register_part(_part)
del _part
