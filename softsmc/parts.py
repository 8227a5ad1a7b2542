"""The parts a scheme is composed of: observers, sliding surfaces and control laws.

Each part names the integer code of its branch in the compiled core
(:mod:`softsmc.core`), its gain dataclass (:mod:`softsmc.params`) and what it
implies for the recorded signals. A scheme (:mod:`softsmc.schemes`) is one row
naming one part of each kind; everything else (gain layout, compiled record,
errata applicability, figure units, absent signals) follows from the parts.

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

from dataclasses import dataclass

from softsmc import core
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


@dataclass(frozen=True)
class Observer:
    """A state observer.

    Attributes
    ----------
    name : registry key.  code : its branch in :func:`softsmc.core.observer_rhs`.
    equation : display name with the paper's equation number.  gains : its gain dataclass.
    gain_table : the gains.toml table holding its gains (shared by every scheme using it, A5).
    estimates_disturbance : it has a third state qh3 (rad/s^2) that a law may subtract.
    absent : recorded signals this observer does not produce (NaN in results).
    """

    name: str
    code: int
    equation: str
    gains: type
    gain_table: str
    estimates_disturbance: bool
    absent: tuple[str, ...] = ()


@dataclass(frozen=True)
class Surface:
    """A sliding surface. ``unit`` is the unit of s (for figures); ``absent`` as for :class:`Observer`."""

    name: str
    code: int
    equation: str
    gains: type
    unit: str
    absent: tuple[str, ...] = ()


@dataclass(frozen=True)
class Law:
    """A control law (the reaching part of tau).

    Attributes
    ----------
    adaptive : its gains adapt through z (17).
    q3 : when the law subtracts the observer's disturbance estimate qh3: "always"
        ((15), (33)), "E11" ((29), (35): only under the E11 reading "with-q3") or "never".
    """

    name: str
    code: int
    equation: str
    gains: type
    adaptive: bool
    q3: str
    absent: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.q3 not in ("always", "E11", "never"):
            raise ValueError(f"Law {self.name!r}: q3 = {self.q3!r} must be 'always', 'E11' or 'never'")


OBSERVERS: dict[str, Observer] = {
    p.name: p
    for p in (
        Observer("hosm", core.OBS_HOSM, "HOSM (8)", HOSMGains, "hosm", True, ("eta",)),
        Observer("sto", core.OBS_STO, "STO (22)", STOGains, "sto", False, ("qh3",)),
    )
}

SURFACES: dict[str, Surface] = {
    p.name: p
    for p in (
        Surface("lsm", core.SURF_LSM, "LSM (23)", LSMSurface, "rad/s", ("sbar", "singular_term")),
        Surface("ftsm", core.SURF_FTSM, "FTSM (27)", FTSMSurface, "rad/s", ("sbar",)),
        Surface("nftsm", core.SURF_NFTSM, "NFTSM (31)", NFTSMSurface, "rad", ("sbar", "singular_term")),
        Surface("proposed", core.SURF_PROPOSED, "NFTSM (10)", ProposedSurface, "rad/s"),
    )
}

LAWS: dict[str, Law] = {
    p.name: p
    for p in (
        Law("stc15", core.LAW_STC, "STC (15)", AdaptiveSTC, True, "always"),
        Law("stc", core.LAW_STC, "STC (25)/(29)/(35)", AdaptiveSTC, True, "E11"),
        Law("stc15-fixed", core.LAW_STC_FIXED, "STC (15), fixed gains", AdaptiveSTC, False, "always"),
        Law("nftsm33", core.LAW_NFTSM, "(33)", NFTSMController, False, "always", ("z", "xi", "k_p1", "k_p2")),
    )
}

#: kind -> (registry, codes the compiled core implements)
PARTS = {
    "observer": (OBSERVERS, core.OBSERVER_CODES),
    "surface": (SURFACES, core.SURFACE_CODES),
    "law": (LAWS, core.LAW_CODES),
}


def get_part(kind: str, name: str):
    """The part ``name`` of ``kind`` ("observer", "surface", "law"); the error lists the valid names."""
    try:
        registry = PARTS[kind][0]
    except KeyError:
        raise ValueError(f"unknown part kind {kind!r}; valid: {list(PARTS)}") from None
    try:
        return registry[name]
    except KeyError:
        raise ValueError(f"unknown {kind} {name!r}; valid: {list(registry)}") from None
