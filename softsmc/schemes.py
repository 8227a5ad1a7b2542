"""The registry of Table 1, and :func:`build`, which turns a scheme, its gains and
the errata readings into the :class:`~softsmc.core.CoreParams` of the compiled loop.

    name         observer   surface      controller
    sto-lsm      STO (22)   LSM (23)     STC (25)
    hosm-lsm     HOSM (8)   LSM (23)     STC (35)
    hosm-nftsm   HOSM (8)   NFTSM (31)   (33)
    hosm-ftsm    HOSM (8)   FTSM (27)    STC (29)
    proposed     HOSM (8)   NFTSM (10)   STC (15)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from softsmc import core
from softsmc.disturbances import CHANNELS, Disturbance
from softsmc.errata import Variants
from softsmc.params import (
    AdaptiveSTC,
    FTSMSurface,
    HOSMGains,
    LSMSurface,
    NFTSMController,
    NFTSMSurface,
    PlantParams,
    ProposedSurface,
    SchemeGains,
    STOGains,
)
from softsmc.trajectories import Trajectory


@dataclass(frozen=True)
class SchemeSpec:
    """One row of Table 1."""

    name: str
    code: int
    label: str
    observer: str
    surface: str
    controller: str
    adaptive: bool
    color: str
    #: signals that do not exist for this scheme (NaN in results)
    absent: tuple[str, ...]


SCHEMES: dict[str, SchemeSpec] = {
    s.name: s
    for s in (
        SchemeSpec("sto-lsm", core.STO_LSM, "STO+LSM", "STO (22)", "LSM (23)", "STC (25)", True,
                   "#d62728", ("qh3", "sbar", "singular_term")),
        SchemeSpec("hosm-lsm", core.HOSM_LSM, "HOSM+LSM", "HOSM (8)", "LSM (23)", "STC (35)", True,
                   "#1f77b4", ("sbar", "eta", "singular_term")),
        SchemeSpec("hosm-nftsm", core.HOSM_NFTSM, "HOSM+NFTSM", "HOSM (8)", "NFTSM (31)", "(33)", False,
                   "#2ca02c", ("sbar", "z", "xi", "eta", "k_p1", "k_p2", "singular_term")),
        SchemeSpec("hosm-ftsm", core.HOSM_FTSM, "HOSM+FTSM", "HOSM (8)", "FTSM (27)", "STC (29)", True,
                   "#ff7f0e", ("sbar", "eta")),
        SchemeSpec("proposed", core.PROPOSED, "Proposed", "HOSM (8)", "NFTSM (10)", "STC (15)", True,
                   "#c531c5", ("eta",)),
    )
}  # fmt: skip

SCHEME_NAMES: tuple[str, ...] = tuple(SCHEMES)


def get_scheme(name: str) -> SchemeSpec:
    """Look up a scheme of Table 1 by name; the error lists the valid names."""
    try:
        return SCHEMES[name]
    except KeyError:
        raise ValueError(f"unknown scheme {name!r}; valid: {list(SCHEMES)}") from None


def _expect(scheme: str, part: str, obj, cls) -> None:
    if not isinstance(obj, cls):
        raise ValueError(f"scheme {scheme!r} needs {part} of type {cls.__name__}, got {type(obj).__name__}")


@dataclass(frozen=True)
class Limits:
    """Input saturation and divergence bounds.

    Attributes
    ----------
    p_min, p_max : pressure limits (Pa); None disables saturation (the simulation study has none, A4).
    q_bound : |q| (rad) beyond which a run is declared diverged; must stay below the
        zero of M(q) at 5.02 rad.
    qdot_bound : |q'| (rad/s) beyond which a run is declared diverged.
    """

    p_min: float | None = None
    p_max: float | None = None
    q_bound: float = 4.5
    qdot_bound: float = 1.0e4

    def __post_init__(self) -> None:
        from softsmc.plant import Q_SINGULAR

        if (self.p_min is None) != (self.p_max is None):
            raise ValueError("Limits: give both p_min and p_max, or neither")
        if self.p_min is not None and not self.p_min < self.p_max:
            raise ValueError(f"Limits: p_min = {self.p_min} must be < p_max = {self.p_max}")
        if not 0.0 < self.q_bound < Q_SINGULAR:
            raise ValueError(f"Limits.q_bound = {self.q_bound} violates 0 < q_bound < {Q_SINGULAR:.4f} (zero of M(q))")
        if not self.qdot_bound > 0.0:
            raise ValueError(f"Limits.qdot_bound = {self.qdot_bound} must be > 0")


def build(
    scheme: str,
    gains: SchemeGains,
    plant: PlantParams,
    *,
    model: PlantParams | None = None,
    variants: Variants | None = None,
    trajectory: Trajectory,
    disturbance: Disturbance,
    limits: Limits | None = None,
    strict_condition: bool = False,
) -> core.CoreParams:
    """Assemble the compiled-loop parameters of one scheme.

    Parameters
    ----------
    scheme : a name of :data:`SCHEMES`.
    gains : its :class:`SchemeGains` (e.g. ``load_gain_set("simulation")[scheme]``).
    plant : the true plant (36), possibly with twin deviations.
    model : the controller's model of the plant; defaults to ``plant`` without the twin terms.
    variants : errata readings (reference by default).
    strict_condition : raise instead of warning when the gain condition (18) fails.
    """
    spec = get_scheme(scheme)
    v = variants or Variants()
    lim = limits or Limits()
    if model is None:
        model = PlantParams(m=plant.m, L=plant.L, kp=plant.kp, g=plant.g)
    obs, surf, ctrl = gains.observer, gains.surface, gains.controller
    if spec.observer.startswith("STO"):
        _expect(scheme, "observer", obs, STOGains)
    else:
        _expect(scheme, "observer", obs, HOSMGains)
    surface_cls = {"lsm": LSMSurface, "ftsm": FTSMSurface, "nftsm": NFTSMSurface, "proposed": ProposedSurface}
    key = {"LSM (23)": "lsm", "FTSM (27)": "ftsm", "NFTSM (31)": "nftsm", "NFTSM (10)": "proposed"}[spec.surface]
    _expect(scheme, "surface", surf, surface_cls[key])
    _expect(scheme, "controller", ctrl, AdaptiveSTC if spec.adaptive else NFTSMController)
    if spec.adaptive:
        ctrl.check_condition(strict=strict_condition)

    nan = math.nan
    P = dict.fromkeys(core.CoreParams._fields, 0.0)
    P.update(
        scheme=spec.code,
        m=plant.m, L=plant.L, g=plant.g, kp=plant.kp, full_gravity=plant.full_gravity,
        stiffness=plant.stiffness, damping=plant.damping,
        m_model=model.m, L_model=model.L, kp_model=model.kp, full_gravity_model=model.full_gravity,
        stiffness_model=model.stiffness, damping_model=model.damping,
        p1=2.0 / 3.0, p2=(1.0 / 3.0 if v.E2 == "levant" else 0.5),
        obs_sign=(-1.0 if v.E1 == "literal" else 1.0),
        sto_sign=(-1.0 if v.E10 == "literal" else 1.0),
        ftsm_literal=v.E9 == "literal", phi1_literal=v.E4 == "literal", e2h_literal=v.E3 == "literal",
        z_signed=v.E5 == "literal", kp2_sign=(1.0 if v.E6 == "literal" else -1.0),
        kp2_power=(1.0 if v.N1 == "literal" else 2.0), q3_in_lsm_ftsm=v.E11 == "with-q3",
        sigma=nan, lam13=nan, lam14=nan,
        traj_kind=trajectory.code, tr0=trajectory.c0, tr1=trajectory.c1, tr2=trajectory.c2, tr3=trajectory.c3,
        dist_channel=CHANNELS[disturbance.channel], d_amp=disturbance.amplitude, d_freq=disturbance.frequency,
        d_phase=disturbance.phase, d_bias=disturbance.bias, d_step=disturbance.step,
        d_step_t=disturbance.step_time,
        saturate=lim.p_min is not None,
        p_min=(lim.p_min if lim.p_min is not None else -math.inf),
        p_max=(lim.p_max if lim.p_max is not None else math.inf),
        q_bound=lim.q_bound, qdot_bound=lim.qdot_bound,
    )  # fmt: skip
    if isinstance(obs, HOSMGains):
        P.update(k11=obs.k11, k12=obs.k12, k21=obs.k21, k22=obs.k22, k31=obs.k31)
    else:
        P.update(k1a=obs.k1a, k1b=obs.k1b, k1c=obs.k1c, k1d=obs.k1d)
    if isinstance(surf, LSMSurface):
        P.update(lam1=surf.lam1)
    elif isinstance(surf, FTSMSurface):
        P.update(lam21=surf.lam21, lam22=surf.lam22, a2=surf.a2)
    elif isinstance(surf, NFTSMSurface):
        P.update(lam31=surf.lam31, lam32=surf.lam32, a3=surf.a3, b3=surf.b3)
    else:
        mu1, mu2 = surf.mu(literal=v.E7 == "literal")
        lam13, lam14 = surf.sbar_gains
        P.update(lam11=surf.lam11, lam12=surf.lam12, lam13=lam13, lam14=lam14, a=surf.a, b=surf.b,
                 b2=surf.b2, sigma=surf.sigma, mu1=mu1, mu2=mu2)
    if isinstance(ctrl, AdaptiveSTC):
        P.update(kz1=ctrl.kz1, kz2=ctrl.kz2, kz3=ctrl.kz3, kz4=ctrl.kz4, kzu=ctrl.kzu, sigma_s=ctrl.sigma_s)
    else:
        P.update(k3g=ctrl.k3g, k3h=ctrl.k3h)
    ints = {"scheme", "traj_kind", "dist_channel"}
    bools = {"full_gravity", "full_gravity_model", "ftsm_literal", "phi1_literal", "e2h_literal",
             "z_signed", "q3_in_lsm_ftsm", "saturate"}
    typed = {k: (int(v_) if k in ints else bool(v_) if k in bools else float(v_)) for k, v_ in P.items()}
    return core.CoreParams(**typed)
