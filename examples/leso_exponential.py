"""A plugin: a linear extended state observer and the exponential reaching law, composed with the LSM
surface as the scheme ``leso-lsm-exp``. Nothing in softsmc is edited; this file registers everything:

    python -m study simulate --plugin examples/leso_exponential.py --set schemes.run='["leso-lsm-exp"]'

The observer (LESO) estimates q, q' and the lumped disturbance of the plant (36) written as
q'' = f(q, q') + tau + d (the form of (5)), with e = qh1 - q (the error form (9)):

    qh1' = qh2 - b1 e,   qh2' = qh3 + f(q, qh2) + tau - b2 e,   qh3' = -b3 e,
    (b1, b2, b3) = (3 w_o, 3 w_o^2, w_o^3)   (all three observer poles at -w_o, bandwidth w_o)

The law cancels its injection into qh2 as the HOSM's is cancelled in (15) (c_obs = b2 qt1) and subtracts
the disturbance estimate qh3. The exponential reaching law makes s' = -eps sign(s) - k s; with a boundary
layer phi > 0 the sign is replaced by sat(s / phi), which makes the law continuous (phi = 0: the sign).
Gains: the tables of leso_exponential.toml, registered here for the simulation gain set only (the
experiment set has none: that scheme is then left out of it, and asking for it names the missing table).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import softsmc
from softsmc import inline_kernel
from softsmc.kernels import sgn
from softsmc.plant import drift

# --------------------------------------------------------------------------------------------
# gains (frozen, validated, with units)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LESOGains:
    """Linear extended state observer: bandwidth omega_o (rad/s) > 0; gains 3 w_o, 3 w_o^2, w_o^3."""

    omega_o: float

    def __post_init__(self) -> None:
        if not (isinstance(self.omega_o, (int, float)) and math.isfinite(self.omega_o) and self.omega_o > 0.0):
            raise ValueError(f"LESOGains.omega_o = {self.omega_o!r} violates 0 < omega_o")

    @property
    def betas(self) -> tuple[float, float, float]:
        w = self.omega_o
        return 3.0 * w, 3.0 * w * w, w * w * w


@dataclass(frozen=True)
class ExponentialReaching:
    """Exponential reaching law s' = -eps sign(s) - k s: eps (unit of s per s) >= 0, k (1/s) > 0, boundary
    layer phi (unit of s) >= 0 (0: the sign itself; > 0: sat(s / phi), a continuous law)."""

    eps: float
    k: float
    phi: float = 0.0

    def __post_init__(self) -> None:
        for name, lo, strict in (("eps", 0.0, False), ("k", 0.0, True), ("phi", 0.0, False)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and (v > lo if strict else v >= lo)):
                raise ValueError(f"ExponentialReaching.{name} = {v!r} violates {lo} {'<' if strict else '<='} {name}")


# --------------------------------------------------------------------------------------------
# compiled kernels (the signatures of softsmc.parts) and their plain-Python references
# --------------------------------------------------------------------------------------------


@inline_kernel
def leso_coupling(qt1, G, P):
    """(cancel, inj, g_eta): the law cancels the injection b2 qt1 into qh2; no integrated injection."""
    return 3.0 * G.omega_o * G.omega_o * qt1, 0.0, 0.0


@inline_kernel
def leso_rhs(qm, qh1, qh2, qh3, tau, G, P):
    """(qh1', qh2', qh3') of the LESO, e = qh1 - q_meas."""
    w = G.omega_o
    e = qh1 - qm
    return qh2 - 3.0 * w * e, qh3 + drift(qm, qh2) + tau - 3.0 * w * w * e, -(w * w * w) * e


@inline_kernel
def exponential_law(tau, s, z, xi, G, P):
    """(tau, k_s1, k_s2, k_p1, k_p2, z', xi'): tau - eps sat(s/phi) - k s; k_s1 = eps, k_s2 = k, no integral."""
    if G.phi > 0.0:
        sw = min(max(s / G.phi, -1.0), 1.0)
    else:
        sw = sgn(s)
    nan = math.nan
    return tau - G.eps * sw - G.k * s, G.eps, G.k, nan, nan, 0.0, 0.0


def _sgn(x):
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def leso_coupling_ref(qt1, G, P):
    b2 = 3.0 * G.omega_o ** 2
    return b2 * qt1, 0.0, 0.0


def leso_rhs_ref(qm, qh1, qh2, qh3, tau, G, P):
    w = G.omega_o
    b1, b2, b3 = 3.0 * w, 3.0 * w * w, w * w * w
    e = qh1 - qm
    f = qm * qh2 * qh2 / (504.0 / 20.0 - qm * qm)  # the drift of (5) for (36)
    return qh2 - b1 * e, qh3 + f + tau - b2 * e, -b3 * e


def exponential_law_ref(tau, s, z, xi, G, P):
    sw = max(-1.0, min(1.0, s / G.phi)) if G.phi > 0.0 else _sgn(s)
    return tau - G.eps * sw - G.k * s, G.eps, G.k, math.nan, math.nan, 0.0, 0.0


# --------------------------------------------------------------------------------------------
# registration
# --------------------------------------------------------------------------------------------

LESO = softsmc.Observer(
    "leso", "LESO (linear ESO)", LESOGains, leso_coupling, leso_rhs, (leso_coupling_ref, leso_rhs_ref),
    estimates_disturbance=True, absent=("eta",))
EXPONENTIAL = softsmc.Law(
    "exp-reaching", "exponential reaching", ExponentialReaching, exponential_law, exponential_law_ref,
    adaptive=False, q3="always", absent=("z", "xi", "k_p1", "k_p2"))
softsmc.register(LESO, EXPONENTIAL)  # the parts first: a SchemeSpec checks that its parts exist

SCHEME = softsmc.SchemeSpec(
    "leso-lsm-exp", "LESO+LSM+exp", "#000080", observer="leso", surface="lsm", law="exp-reaching",
    doc="plugin example: linear ESO, LSM (23), exponential reaching law")
softsmc.register(SCHEME, Path(__file__).with_name("leso_exponential.toml"))
