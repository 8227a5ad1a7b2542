"""Parameters as frozen, validated dataclasses with units: the bottom of the library.

Every field is checked on construction; a violation raises ``ValueError`` naming
the parameter and its bound. The paper's numbers live in ``data/paper/gains.toml``
(Appendix B, with the E12 typo fixes noted there), never as literals in code; they are
read by :mod:`softsmc.gainsets`, which needs the scheme registry and so sits above it.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, fields
from pathlib import Path

from softsmc import controllers as _ctl
from softsmc._resources import package_data_dir
from softsmc.surfaces import mu_from_sigma


def _check(owner: str, name: str, value: float, lo: float | None = None, hi: float | None = None,
           *, lo_open: bool = True, hi_open: bool = True) -> None:
    """Raise ValueError naming ``owner.name`` unless lo < value < hi (open or closed)."""
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise ValueError(f"{owner}.{name} must be a finite number, got {value!r}")
    bad = False
    if lo is not None:
        bad |= value <= lo if lo_open else value < lo
    if hi is not None:
        bad |= value >= hi if hi_open else value > hi
    if bad:
        left = "" if lo is None else f"{lo} {'<' if lo_open else '<='} "
        right = "" if hi is None else f" {'<' if hi_open else '<='} {hi}"
        raise ValueError(f"{owner}.{name} = {value} violates {left}{name}{right}")


def _positive(obj, *names: str) -> None:
    for n in names:
        _check(type(obj).__name__, n, getattr(obj, n), 0.0)


@dataclass(frozen=True)
class PlantParams:
    """The PneuNet actuator of (36) (App. B), plus the twin's deviations (A3).

    Attributes
    ----------
    m : mass (kg).
    L : length (m); not given by the paper (A2).
    kp : torque per pressure (N m/Pa), tau = kp p.
    g : gravity (m/s^2).
    stiffness : elastomer stiffness k_e (N m/rad), 0 in (36) (A3).
    damping : elastomer damping c_e (N m s/rad), 0 in (36) (A3).
    full_gravity : use G = m g L q (15 - q^2)/180 instead of m g L q/12 (A3).
    """

    m: float
    L: float
    kp: float
    g: float = 9.81
    stiffness: float = 0.0
    damping: float = 0.0
    full_gravity: bool = False

    def __post_init__(self) -> None:
        _positive(self, "m", "L", "kp", "g")
        _check("PlantParams", "stiffness", self.stiffness, 0.0, lo_open=False)
        _check("PlantParams", "damping", self.damping, 0.0, lo_open=False)


@dataclass(frozen=True)
class Limits:
    """Input saturation and divergence bounds.

    Attributes
    ----------
    p_min, p_max : pressure limits (Pa); None disables saturation (the simulation study has none, A4).
    q_bound : |q| (rad) beyond which a run is declared diverged; at most the zero of M(q) at
        5.02 rad (Q_SINGULAR, beyond which the plant (36) has no meaning), or inf: no bound (A11).
    qdot_bound : |q'| (rad/s) beyond which a run is declared diverged (inf: no bound, A11).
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
        if not (0.0 < self.q_bound <= Q_SINGULAR or self.q_bound == math.inf):
            raise ValueError(f"Limits.q_bound = {self.q_bound} violates 0 < q_bound <= {Q_SINGULAR:.5f} (zero of M(q)) "
                             "or inf (no bound)")
        if not self.qdot_bound > 0.0:
            raise ValueError(f"Limits.qdot_bound = {self.qdot_bound} must be > 0")


@dataclass(frozen=True)
class HOSMGains:
    """HOSM observer (8) gains k11, k12, k21, k22 (1/s-type units) and k31 (rad/s^3)."""

    k11: float
    k12: float
    k21: float
    k22: float
    k31: float

    def __post_init__(self) -> None:
        _positive(self, "k11", "k12", "k21", "k22", "k31")


@dataclass(frozen=True)
class STOGains:
    """Super-twisting observer (22) gains."""

    k1a: float
    k1b: float
    k1c: float
    k1d: float

    def __post_init__(self) -> None:
        _positive(self, "k1a", "k1b", "k1c", "k1d")


@dataclass(frozen=True)
class LSMSurface:
    """Linear surface (23): lam1 (1/s)."""

    lam1: float

    def __post_init__(self) -> None:
        _positive(self, "lam1")


@dataclass(frozen=True)
class FTSMSurface:
    """Fast terminal surface (27): lam21 (1/s), lam22, exponent 0 < a2 < 1 (E9: not given)."""

    lam21: float
    lam22: float
    a2: float

    def __post_init__(self) -> None:
        _positive(self, "lam21", "lam22")
        _check("FTSMSurface", "a2", self.a2, 0.0, 1.0)


@dataclass(frozen=True)
class NFTSMSurface:
    """Comparison nonsingular surface (31): lam31, lam32 > 0, 1 < b3 < 2, a3 > b3."""

    lam31: float
    lam32: float
    a3: float
    b3: float

    def __post_init__(self) -> None:
        _positive(self, "lam31", "lam32")
        _check("NFTSMSurface", "b3", self.b3, 1.0, 2.0)
        _check("NFTSMSurface", "a3", self.a3, self.b3)


@dataclass(frozen=True)
class ProposedSurface:
    """Proposed NFTSM surface (10)-(14).

    Attributes
    ----------
    lam11, lam12 : surface gains (> 0).
    a : exponent, 1/2 < a < 1.   b : exponent, 1 < b < 2.   b2 : exponent of s_bar, 0 < b2 < 1.
    sigma : switching radius (rad), > 0; not given by the paper (E7).
    mu1, mu2 : the printed coefficients of the inner branch (E7: they contradict (14)).
    lam13, lam14 : gains of s_bar; not given (E8), None means lam11, lam12.
    """

    lam11: float
    lam12: float
    a: float
    b: float
    b2: float
    sigma: float
    mu1: float
    mu2: float
    lam13: float | None = None
    lam14: float | None = None

    def __post_init__(self) -> None:
        _positive(self, "lam11", "lam12", "sigma", "mu1")
        _check("ProposedSurface", "a", self.a, 0.5, 1.0)
        _check("ProposedSurface", "b", self.b, 1.0, 2.0)
        _check("ProposedSurface", "b2", self.b2, 0.0, 1.0)
        _check("ProposedSurface", "mu2", self.mu2)
        for n in ("lam13", "lam14"):
            if getattr(self, n) is not None:
                _positive(self, n)

    def mu(self, literal: bool = False) -> tuple[float, float]:
        """(mu1, mu2): from (14) with sigma (E7 reference), or the printed values (literal)."""
        if literal:
            return self.mu1, self.mu2
        return mu_from_sigma(self.a, self.b, self.sigma)

    @property
    def sbar_gains(self) -> tuple[float, float]:
        """(lam13, lam14), defaulting to (lam11, lam12) (E8)."""
        return (self.lam11 if self.lam13 is None else self.lam13,
                self.lam12 if self.lam14 is None else self.lam14)


@dataclass(frozen=True)
class AdaptiveSTC:
    """Adaptive super-twisting gains (17) and boundary layer (21).

    k_s1 = kz1 sqrt(z), k_s2 = kz2 z, k_p1 = kz3 z, k_p2 = kz4 z^2, z' = kzu |s|^(1/2)
    outside |s| <= sigma_s (same unit as s; 0 disables the boundary layer).
    """

    kz1: float
    kz2: float
    kz3: float
    kz4: float
    kzu: float
    sigma_s: float = 0.0

    def __post_init__(self) -> None:
        _positive(self, "kz1", "kz2", "kz3", "kz4", "kzu")
        _check("AdaptiveSTC", "sigma_s", self.sigma_s, 0.0, lo_open=False)

    def condition(self) -> float:
        """Left-hand side of the gain condition (18); must be > 0."""
        return _ctl.gain_condition(self.kz1, self.kz2, self.kz3, self.kz4)

    def check_condition(self, *, strict: bool = False) -> bool:
        """Check (18); warn (or raise ValueError when ``strict``) if it fails. Returns whether it holds."""
        value = self.condition()
        if value > 0.0:
            return True
        msg = (f"gain condition (18) fails: -9 kz1^2 kz3^2 - 8 kz2 kz3^2 + 16 kz2 kz4 = {value:.6g} <= 0 "
               f"for kz1={self.kz1}, kz2={self.kz2}, kz3={self.kz3}, kz4={self.kz4}")
        if strict:
            raise ValueError(msg)
        import warnings

        warnings.warn(msg, stacklevel=2)
        return False


@dataclass(frozen=True)
class NFTSMController:
    """Gains of the (non-adaptive) controller (33)."""

    k3g: float
    k3h: float

    def __post_init__(self) -> None:
        _positive(self, "k3g", "k3h")


@dataclass(frozen=True)
class SchemeGains:
    """Observer, surface and controller parameters of one scheme: instances of the gains dataclasses of its
    parts (:attr:`softsmc.schemes.SchemeSpec.gain_classes`, checked by :func:`softsmc.schemes.build`), so a
    registered part's gains need no change here."""

    observer: object
    surface: object
    controller: object

    def as_dict(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for part in (self.observer, self.surface, self.controller):
            for f in fields(part):
                out[f.name] = getattr(part, f.name)
        return out


@dataclass(frozen=True)
class GainSet:
    """A named set of Appendix B parameters: the plant and the gains of every scheme."""

    name: str
    plant: PlantParams
    schemes: dict[str, SchemeGains]
    #: registered schemes whose tables this set lacks (optional for extensions): scheme -> the missing tables
    missing: dict[str, str] = field(default_factory=dict)

    def __getitem__(self, scheme: str) -> SchemeGains:
        try:
            return self.schemes[scheme]
        except KeyError:
            if scheme in self.missing:
                raise ValueError(f"gain set {self.name!r} has no gains for scheme {scheme!r}: missing "
                                 f"{self.missing[scheme]} (add the table to gains.toml or register it: "
                                 "softsmc.register_gains)") from None
            valid = sorted(self.schemes)
            raise ValueError(f"gain set {self.name!r} has no scheme {scheme!r}; valid: {valid}") from None


#: every gain dataclass a part of :mod:`softsmc.parts` may use (the compiled record holds all their fields)
GAIN_CLASSES = (HOSMGains, STOGains, LSMSurface, FTSMSurface, NFTSMSurface, ProposedSurface, AdaptiveSTC,
                NFTSMController)  # fmt: skip


def data_dir() -> Path:
    """The project's ``data/`` folder, shipped as the package data of ``softsmc.data``.

    A real path in editable and wheel installs alike (the repository's ``data/`` folder, or its copy inside
    the installed package); ``$SOFTSMC_DATA`` overrides.
    """
    env = os.environ.get("SOFTSMC_DATA")
    if env:
        return Path(env)
    return package_data_dir()
