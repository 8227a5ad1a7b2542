"""Control laws of Table 1 and the adaptive super-twisting gains.

Every super-twisting controller (STC) here shares one structure, written once:

    tau = (scheme-specific cancellation) - k_s1 s^[1/2] - k_s2 s + xi,
    xi' = -k_p1 sign(s) - k_p2 s                         (20), E6

with the adaptive gains (17): k_s1 = kz1 sqrt(z), k_s2 = kz2 z, k_p1 = kz3 z,
k_p2 = kz4 z^2 and z' = kzu |s|^(1/2) (E5), or 0 inside the boundary layer
|s| <= sigma_s of (21).
"""

from __future__ import annotations

import math

from softsmc._jit import kernel
from softsmc.kernels import apow, neg_pow, sgn, spow
from softsmc.plant import drift


@kernel
def adaptive_gains(
    z: float, kz1: float, kz2: float, kz3: float, kz4: float, kp2_power: float
) -> tuple[float, float, float, float]:
    """Adaptive gains (17): (k_s1, k_s2, k_p1, k_p2) = (kz1 sqrt z, kz2 z, kz3 z, kz4 z^kp2_power).

    ``kp2_power`` is 2 in (17); Appendix B prints k_p2 = k_p02 z (N1). A negative z
    (possible only under the literal E5) gives NaN gains, which ends the run as diverged.
    """
    if z < 0.0:
        nan = math.nan
        return nan, nan, nan, nan
    zp = apow(z, kp2_power)
    return kz1 * math.sqrt(abs(z)), kz2 * z, kz3 * z, kz4 * zp  # abs: z >= 0 here; lets it be one instruction


@kernel
def z_rate(s: float, kzu: float, sigma_s: float, signed: bool) -> float:
    """Adaptation law (17)/(21): z' = kzu |s|^(1/2) outside |s| <= sigma_s, else 0.

    ``signed`` selects the paper-literal z' = kzu s^[1/2] (E5), which can decrease z.
    """
    if abs(s) <= sigma_s:
        return 0.0
    if signed:
        return kzu * spow(s, 0.5)
    return kzu * math.sqrt(abs(s))


@kernel
def stc_output(s: float, ks1: float, ks2: float, xi: float) -> float:
    """Super-twisting output -k_s1 s^[1/2] - k_s2 s + xi of (15)/(20)."""
    return -ks1 * spow(s, 0.5) - ks2 * s + xi


@kernel
def xi_rate(s: float, kp1: float, kp2: float, kp2_sign: float) -> float:
    """Integral state of the STC (20): xi' = -k_p1 sign(s) - k_p2 s (E6).

    ``kp2_sign = +1`` gives the literal reading of (15), -integral(k_p1 sign(s) - k_p2 s).
    """
    return -kp1 * sgn(s) + kp2_sign * kp2 * s


def gain_condition(kz1: float, kz2: float, kz3: float, kz4: float) -> float:
    """Left-hand side of (18): -9 kz1^2 kz3^2 - 8 kz2 kz3^2 + 16 kz2 kz4 (must be > 0)."""
    return -9.0 * kz1**2 * kz3**2 - 8.0 * kz2 * kz3**2 + 16.0 * kz2 * kz4


@kernel
def hosm_cancel(qt1: float, k21: float, k22: float, p2: float) -> float:
    """k21 qt1^[p2] + k22 qt1, the term of (15), (29), (33), (35) that cancels the HOSM injection."""
    return k21 * spow(qt1, p2) + k22 * qt1


@kernel
def ftsm_singular(
    e1: float, e2h: float, lam22: float, a2: float, literal: bool
) -> tuple[float, bool]:
    """The singular term of (29): d/dt of lam22 e1^[a2], with e1' replaced by e2h.

    Reference (E9): a2 lam22 |e1|^(a2-1) e2h, singular at e1 = 0.
    Literal (E9): a2 lam22 e2h^[a2-1], singular at e2h = 0 (what section 4.2 describes).
    Returns ``(term, zero_base)``.
    """
    if literal:
        val, zb = neg_pow(e2h, a2 - 1.0)
        return a2 * lam22 * val * sgn(e2h), zb
    val, zb = neg_pow(e1, a2 - 1.0)
    return a2 * lam22 * val * e2h, zb


@kernel
def nftsm_equivalent(e1: float, e2h: float, lam31: float, lam32: float, a3: float, b3: float) -> float:
    """The surface-shaping term of (33): (1/(lam32 b3)) e2h^[2-b3] (1 + lam31 a3 |e1|^(a3-1))."""
    return spow(e2h, 2.0 - b3) * (1.0 + lam31 * a3 * apow(abs(e1), a3 - 1.0)) / (lam32 * b3)


@kernel
def model_feedforward(q1: float, qh2: float, qdd: float, qh3: float, use_q3: bool) -> float:
    """-f(q1, qh2) + qd'' (- qh3): the model-based part common to every controller."""
    out = -drift(q1, qh2) + qdd
    if use_q3:
        out -= qh3
    return out
