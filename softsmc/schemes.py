"""The scheme registry: Table 1 and the ablations, one row per scheme, and :func:`build`,
which turns a scheme, its gains and the errata readings into the
:class:`~softsmc.core.CoreParams` of the compiled loop.

A row names one observer, one surface and one law of :mod:`softsmc.parts`, and the
gains.toml tables its gains are read from. Everything else derives from the parts:
the gain classes and layout (:func:`softsmc.gainsets.parse_gain_set`), the compiled
codes, the signals that are absent, the unit of s, and which errata concern the
scheme (:meth:`softsmc.errata.Erratum.concerns`).

    name          observer   surface      law          gains from (observer, surface, law)
    sto-lsm       STO (22)   LSM (23)     STC (25)     sto, sto-lsm, sto-lsm
    hosm-lsm      HOSM (8)   LSM (23)     STC (35)     hosm, hosm-lsm, hosm-lsm
    hosm-nftsm    HOSM (8)   NFTSM (31)   (33)         hosm, hosm-nftsm, hosm-nftsm
    hosm-ftsm     HOSM (8)   FTSM (27)    STC (29)     hosm, hosm-ftsm, hosm-ftsm
    proposed      HOSM (8)   NFTSM (10)   STC (15)     hosm, proposed, proposed

Ablations of the proposed scheme (``ablation=True``, ``parent="proposed"``), each
changing one ingredient and taking every gain from the paper's sets (no tuning):

    proposed-fixed   the STC (15) with z' = 0: gains frozen at their values for z0 (17)
    proposed-sto     the STO (22) observer (and its coupling (25)) instead of the HOSM (8); eta integrates
                     (ds/de1) times the STO injection, which is (25)'s lam1 on the LSM (assumption)
    proposed-lsm     the adaptive STC (15) on the LSM (23) surface, lam1 of HOSM+LSM
    proposed-ftsm    the adaptive STC (15) on the FTSM (27) surface of HOSM+FTSM, whose
                     (lam21, lam22, a2) = (lam11, lam12, a): phi without its inner branch
    proposed-no-q3   the proposed surface with the comparison STC (35): no -qh3 feedforward

Adding a scheme made of existing parts is one :func:`register` call (or one entry in
:data:`SCHEMES` below) plus its gains (its own gains.toml table, or tables it borrows).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from softsmc import core
from softsmc import parts as _parts
from softsmc._jit import enable_cache
from softsmc.disturbances import Disturbance
from softsmc.errata import ERRATA, Variants
from softsmc.params import Limits, PlantParams, SchemeGains
from softsmc.parts import KINDS, LAWS, OBSERVERS, SURFACES, Law, Observer, Surface, get_part
from softsmc.signals import SIGNALS
from softsmc.trajectories import Trajectory

__all__ = ["SchemeSpec", "SCHEMES", "SCHEME_NAMES", "get_scheme", "register", "unregister", "ablation_names",
           "scheme_names", "scheme_table", "Limits", "build"]  # fmt: skip


@dataclass(frozen=True)
class SchemeSpec:
    """One scheme: a row of Table 1 or an ablation.

    Attributes
    ----------
    name : registry key (also the gains.toml table of its own gains).
    label : display label.  color : plot colour (hex).
    observer, surface, law : part names of :mod:`softsmc.parts`.
    controller : display name of the law with its equation number (default: the law's).
    ablation : an ablation of ``parent`` (excluded from :data:`SCHEME_NAMES` and Table 2).
    paper : the paper reports this scheme (Table 1/2: its printed numbers are compared); a row that is
        neither in the paper nor an ablation is an extension (a composition or a plugin's scheme).
    parent : the scheme an ablation differs from by one ingredient.
    gains_from : gains.toml tables of the observer, surface and law gains; None means the
        observer's shared table (``[set.hosm]``, ``[set.sto]``) or the scheme's own table.
    doc : one line on what the row isolates (ablations) or where it comes from.
    """

    name: str
    label: str
    color: str
    observer: str
    surface: str
    law: str
    controller: str = ""
    ablation: bool = False
    parent: str | None = None
    gains_from: tuple[str | None, str | None, str | None] = (None, None, None)
    doc: str = ""
    paper: bool = False

    def __post_init__(self) -> None:
        for kind in KINDS:
            get_part(kind, getattr(self, kind))
        if self.ablation and not self.parent:
            raise ValueError(f"scheme {self.name!r}: an ablation needs its parent scheme")
        if self.ablation and self.paper:
            raise ValueError(f"scheme {self.name!r}: a row is a paper row or an ablation, not both")
        if len(self.gains_from) != 3:
            raise ValueError(f"scheme {self.name!r}: gains_from must name three tables (observer, surface, law)")

    @property
    def observer_part(self) -> Observer:
        return OBSERVERS[self.observer]

    @property
    def surface_part(self) -> Surface:
        return SURFACES[self.surface]

    @property
    def law_part(self) -> Law:
        return LAWS[self.law]

    @property
    def parts(self) -> tuple[Observer, Surface, Law]:
        return self.observer_part, self.surface_part, self.law_part

    @property
    def codes(self) -> tuple[int, int, int]:
        """(observer, surface, law) codes of the compiled core."""
        return tuple(p.code for p in self.parts)

    @property
    def kind(self) -> str:
        """"paper" (a row of Table 1), "ablation" or "extension" (neither: a composition or a plugin's)."""
        return "paper" if self.paper else ("ablation" if self.ablation else "extension")

    @property
    def adaptive(self) -> bool:
        return self.law_part.adaptive

    @property
    def equations(self) -> tuple[str, str, str]:
        """Display names of the observer, surface and law (Table 1)."""
        return self.observer_part.equation, self.surface_part.equation, self.controller or self.law_part.equation

    @property
    def gain_classes(self) -> tuple[type, type, type]:
        return tuple(p.gains for p in self.parts)

    @property
    def gain_tables(self) -> tuple[str, str, str]:
        """The gains.toml tables (within a gain set) of the observer, surface and law gains."""
        o, s, c = self.gains_from
        return (o or self.observer_part.table, s or self.name, c or self.name)

    @property
    def surface_unit(self) -> str:
        """Unit of the surface s (rad/s, or rad for NFTSM (31))."""
        return self.surface_part.unit

    @property
    def absent(self) -> tuple[str, ...]:
        """Signals that do not exist for this scheme (NaN in results), in SIGNALS order."""
        gone = {n for p in self.parts for n in p.absent}
        return tuple(n for n in SIGNALS if n in gone)

    @property
    def errata(self) -> tuple[str, ...]:
        """Ids of the errata whose reading changes this scheme."""
        return tuple(eid for eid, e in ERRATA.items() if e.concerns(self))


_PAPER = (
    SchemeSpec("sto-lsm", "STO+LSM", "#d62728", "sto", "lsm", "stc", "STC (25)", doc="Table 1, (22)-(26)", paper=True),
    SchemeSpec("hosm-lsm", "HOSM+LSM", "#1f77b4", "hosm", "lsm", "stc", "STC (35)", doc="Table 1, (35)", paper=True),
    SchemeSpec("hosm-nftsm", "HOSM+NFTSM", "#2ca02c", "hosm", "nftsm", "nftsm33", doc="Table 1, (31)-(34)",
               paper=True),
    SchemeSpec("hosm-ftsm", "HOSM+FTSM", "#ff7f0e", "hosm", "ftsm", "stc", "STC (29)", doc="Table 1, (27)-(30)",
               paper=True),
    SchemeSpec("proposed", "Proposed", "#c531c5", "hosm", "proposed", "stc15", doc="Table 1, (8)-(21)", paper=True),
)  # fmt: skip

_ABLATIONS = (
    SchemeSpec("proposed-fixed", "Proposed, fixed gains", "#8c564b", "hosm", "proposed", "stc15-fixed",
               ablation=True, parent="proposed", gains_from=(None, "proposed", "proposed"),
               doc="adaptation (17): the proposed gains frozen at z = z0"),
    SchemeSpec("proposed-sto", "Proposed, STO", "#e377c2", "sto", "proposed", "stc15",
               ablation=True, parent="proposed", gains_from=(None, "proposed", "proposed"),
               doc="observer: the STO (22) with the gains of STO+LSM instead of the HOSM (8)"),
    SchemeSpec("proposed-lsm", "Proposed STC on LSM", "#7f7f7f", "hosm", "lsm", "stc15",
               ablation=True, parent="proposed", gains_from=(None, "hosm-lsm", "proposed"),
               doc="surface: LSM (23) with lam1 of HOSM+LSM instead of NFTSM (10)"),
    SchemeSpec("proposed-ftsm", "Proposed STC on FTSM", "#bcbd22", "hosm", "ftsm", "stc15",
               ablation=True, parent="proposed", gains_from=(None, "hosm-ftsm", "proposed"),
               doc="switching: FTSM (27), i.e. the outer branch of phi (11) everywhere"),
    SchemeSpec("proposed-no-q3", "Proposed without qh3", "#17becf", "hosm", "proposed", "stc", "STC (35)",
               ablation=True, parent="proposed", gains_from=(None, "proposed", "proposed"),
               doc="disturbance feedforward: the law (35) without -qh3 (E11 reference)"),
)  # fmt: skip

#: every registered scheme (paper rows first, then ablations and any registered later)
SCHEMES: dict[str, SchemeSpec] = {s.name: s for s in _PAPER + _ABLATIONS}

#: the five schemes of Table 1 (what the paper's tables and the study's defaults iterate over)
SCHEME_NAMES: tuple[str, ...] = tuple(s.name for s in _PAPER)


def get_scheme(name: str) -> SchemeSpec:
    """Look up a registered scheme by name; the error lists the valid names."""
    try:
        return SCHEMES[name]
    except KeyError:
        raise ValueError(f"unknown scheme {name!r}; valid: {list(SCHEMES)}") from None


def scheme_names(*, ablations: bool = False) -> tuple[str, ...]:
    """The paper's five schemes, followed by every other registered row when ``ablations``."""
    if not ablations:
        return SCHEME_NAMES
    return SCHEME_NAMES + tuple(n for n in SCHEMES if n not in SCHEME_NAMES)


def ablation_names() -> tuple[str, ...]:
    """The registered ablations, in registration order."""
    return tuple(n for n, s in SCHEMES.items() if s.ablation)


def scheme_table(names: tuple[str, ...] | None = None):
    """The registry as a table (one row per scheme: label, parts with equation numbers, ablation, parent, doc)."""
    import pandas as pd

    rows = []
    for name in names if names is not None else tuple(SCHEMES):
        spec = get_scheme(name)
        obs, surf, law = spec.equations
        rows.append({"scheme": name, "label": spec.label, "observer": obs, "surface": surf, "law": law,
                     "adaptive": spec.adaptive, "ablation": spec.ablation, "paper": spec.paper,
                     "parent": spec.parent or "",
                     "surface_unit": spec.surface_unit, "errata": " ".join(spec.errata), "doc": spec.doc})  # fmt: skip
    return pd.DataFrame(rows).set_index("scheme")


def concerned(erratum_id: str) -> tuple[str, ...]:
    """Names of the registered schemes (paper rows and ablations) erratum ``erratum_id`` concerns."""
    err = ERRATA[erratum_id]
    return tuple(name for name, spec in SCHEMES.items() if err.concerns(spec))


def register(spec: SchemeSpec) -> SchemeSpec:
    """Add a scheme row; its parts must exist (checked by :class:`SchemeSpec`) and its name be new."""
    if not isinstance(spec, SchemeSpec):
        raise TypeError(f"register: expected a SchemeSpec, got {type(spec).__name__}")
    if spec.name in SCHEMES:
        raise ValueError(f"scheme {spec.name!r} is already registered")
    if spec.parent is not None:
        get_scheme(spec.parent)
    SCHEMES[spec.name] = spec
    return spec


def unregister(name: str) -> None:
    """Remove a row added by :func:`register` (the paper's rows and the ablations stay)."""
    if name in SCHEME_NAMES or name in {s.name for s in _ABLATIONS}:
        raise ValueError(f"scheme {name!r} is built in and cannot be removed")
    get_scheme(name)
    del SCHEMES[name]


def _expect(scheme: str, part: str, obj, cls) -> None:
    if not isinstance(obj, cls):
        raise ValueError(f"scheme {scheme!r} needs {part} of type {cls.__name__}, got {type(obj).__name__}")


def _check_codes(spec: SchemeSpec) -> None:
    for kind, part in zip(KINDS, spec.parts, strict=True):
        if _parts.REGISTRIES[kind].get(part.name) is not part or part.kernels not in _parts._KERNEL_CODES[kind]:
            raise ValueError(f"scheme {spec.name!r}: {kind} {part.name!r} is not a registered part, which the "
                             f"compiled core does not implement (register it: softsmc.register)")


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
):
    """Assemble the compiled-loop parameters of one scheme.

    Parameters
    ----------
    scheme : a name of :data:`SCHEMES`.
    gains : its :class:`SchemeGains` (e.g. ``load_gain_set("simulation")[scheme]``).
    plant : the true plant (36), possibly with twin deviations.
    model : the controller's model of the plant; defaults to ``plant`` without the twin terms.
    variants : errata readings (reference by default). A reading of an erratum that does not
        concern the scheme (:attr:`SchemeSpec.errata`) is ignored, so it cannot change the run.
    strict_condition : raise instead of warning when the gain condition (18) fails.

    Raises
    ------
    ValueError : unknown scheme, a part code the compiled core does not implement, or gains
        of the wrong classes.
    """
    spec = get_scheme(scheme)
    _check_codes(spec)
    enable_cache()  # the numba cache policy runs here, before the loop first compiles, not at import
    v = variants or Variants()
    lim = limits or Limits()
    if model is None:
        model = PlantParams(m=plant.m, L=plant.L, kp=plant.kp, g=plant.g)
    obs, surf, ctrl = gains.observer, gains.surface, gains.controller
    for part, obj, cls in zip(("observer", "surface", "controller"), (obs, surf, ctrl), spec.gain_classes,
                              strict=True):  # fmt: skip
        _expect(scheme, part, obj, cls)
    check = getattr(ctrl, "check_condition", None)
    if check is not None:  # a law with a gain condition, such as (18)
        check(strict=strict_condition)

    def reading(eid: str) -> str:
        e = ERRATA[eid]
        return getattr(v, eid) if e.concerns(spec) else e.reference

    _parts.freeze()
    values: dict[str, object] = {}
    for cls in _parts.gain_classes():  # gains of parts the scheme does not have: NaN, never read
        values.update(dict.fromkeys(core.record_fields(cls), math.nan))
    for part, obj in zip(spec.parts, (obs, surf, ctrl), strict=True):
        values.update(core.record_values(obj))
        hook = getattr(part, "record", None)
        if hook is not None:  # derived gains (the proposed surface's mu1, mu2 of (14), E7, and lam13, lam14, E8)
            ns = _parts.namespace(part.gains)
            values.update({f"{ns}_{k}": x for k, x in hook(obj, reading).items()})
    values.update(core.record_values(plant, ""))
    values.update(core.record_values(model, "", suffix="_model"))
    values.update(core.record_values(trajectory, prefix="traj_"))
    values.update(core.record_values(disturbance, prefix="dist_"))
    values.update(core.record_values(lim, ""))
    o, s, c = spec.parts
    q3 = c.q3 == "always" or (c.q3 == "E11" and reading("E11") == "with-q3")
    values.update(
        observer=o.code, surface=s.code, law=c.code,
        p1=2.0 / 3.0, p2=(1.0 / 3.0 if reading("E2") == "levant" else 0.5),
        obs_sign=(-1.0 if reading("E1") == "literal" else 1.0),
        sto_sign=(-1.0 if reading("E10") == "literal" else 1.0),
        ftsm_literal=reading("E9") == "literal", phi1_literal=reading("E4") == "literal",
        e2h_literal=reading("E3") == "literal", z_signed=reading("E5") == "literal",
        kp2_sign=(1.0 if reading("E6") == "literal" else -1.0),
        kp2_power=(1.0 if reading("N1") == "literal" else 2.0),
        use_q3=q3 and o.estimates_disturbance,
        saturate=lim.p_min is not None,
    )  # fmt: skip
    return core.make_params(values)
