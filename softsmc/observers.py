"""State observers: the HOSM observer (8)/(9) and the super-twisting observer (22).

Both are written in terms of the estimation error ``qt1 = qh1 - q1`` of (9) (E1:
printed (8) uses ``q1 - qh1`` with the same signs, which diverges). ``sign_conv``
selects the reading: +1 is the reference (9), -1 the paper-literal (8).
"""

from __future__ import annotations

from softsmc._jit import kernel
from softsmc.kernels import sgn, spow
from softsmc.plant import drift


@kernel
def hosm_rhs(
    q1: float,
    qh1: float,
    qh2: float,
    qh3: float,
    tau: float,
    k11: float,
    k12: float,
    k21: float,
    k22: float,
    k31: float,
    p1: float,
    p2: float,
    sign_conv: float,
) -> tuple[float, float, float]:
    """Right-hand side of the HOSM observer (8)/(9).

    Parameters
    ----------
    q1 : measured angle (rad).
    qh1, qh2, qh3 : estimates of angle (rad), velocity (rad/s) and lumped disturbance (rad/s^2).
    tau : additional control of (5) applied to the plant (rad/s^2).
    k11, k12, k21, k22, k31 : observer gains.
    p1, p2 : injection exponents, 2/3 and 1/2 in the paper (E2: Levant's differentiator uses 1/3 for p2).
    sign_conv : +1 for (9), -1 for the literal (8) (E1).

    Returns
    -------
    (dqh1, dqh2, dqh3)
    """
    e = sign_conv * (qh1 - q1)
    dqh1 = -k11 * spow(e, p1) - k12 * e + qh2
    dqh2 = -k21 * spow(e, p2) - k22 * e + drift(q1, qh2) + tau + qh3
    dqh3 = -k31 * sgn(e)
    return dqh1, dqh2, dqh3


@kernel
def sto_rhs(
    q1: float,
    qh1: float,
    qh2: float,
    tau: float,
    k1a: float,
    k1b: float,
    k1c: float,
    k1d: float,
    sign_conv: float,
) -> tuple[float, float]:
    """Right-hand side of the super-twisting observer (22), with qt = qh1 - q1.

    The velocity injection ``-k1c sign(qt) - k1d qt`` is discontinuous; this is why
    STO+LSM is not continuous (section 4.1).
    """
    e = sign_conv * (qh1 - q1)
    dqh1 = -k1a * spow(e, 0.5) - k1b * e + qh2
    dqh2 = -k1c * sgn(e) - k1d * e + drift(q1, qh2) + tau
    return dqh1, dqh2
