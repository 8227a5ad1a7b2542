"""Errata switches: every printed equation that contradicts the rest of the paper.

Each erratum has a *reference* reading (the default, consistent with the rest of
the paper) and a *literal* reading (exactly as printed), plus, for some, further
alternatives. The ids follow docs/reproduction.md. :class:`Variants` holds one
choice per erratum; it is the single place where a reading is selected.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace


@dataclass(frozen=True)
class Erratum:
    """One erratum: id, what it is about, its readings, which is reference / literal, and the
    parts it concerns.

    ``parts`` maps a part kind ("observer", "surface", "law") to the part names of
    :mod:`softsmc.parts` the erratum is about; a scheme is concerned when, for every kind
    listed, its part is one of those names (no kind listed: every scheme). This is the one
    statement of applicability: :func:`softsmc.schemes.build` ignores the reading of an
    erratum that does not concern the scheme, and :func:`softsmc.schemes.concerned` lists the
    concerned rows (the registry knows the errata, never the other way round).
    """

    id: str
    title: str
    choices: dict[str, str]
    reference: str
    literal: str
    parts: dict[str, tuple[str, ...]] = field(default_factory=dict)

    def concerns(self, spec) -> bool:
        """Whether the reading of this erratum can change scheme ``spec`` (a SchemeSpec)."""
        return all(getattr(spec, kind) in names for kind, names in self.parts.items())


_HOSM = {"observer": ("hosm",)}
_ADAPTIVE = {"law": ("stc15", "stc")}  # the laws whose gains adapt through z
_LAW15 = {"law": ("stc15", "stc15-fixed")}  # the proposed law (15), adaptive or frozen
_PROPOSED_SURFACE = {"surface": ("proposed",)}

ERRATA: dict[str, Erratum] = {
    e.id: e
    for e in (
        Erratum("E1", "sign of the HOSM injection in (8)",
                {"reference": "error form (9): injections in qt1 = qh1 - q1 (stable)",
                 "literal": "(8) as printed: injections in q1 - qh1 with the same signs (diverges)"},
                "reference", "literal", _HOSM),
        Erratum("E2", "exponent of the second HOSM injection",
                {"reference": "the paper's 1/2 (2/3, 1/2, 0)",
                 "levant": "Levant's differentiator 1/3 (2/3, 1/3, 0)"},
                "reference", "reference", _HOSM),
        Erratum("E3", "estimated velocity error e2hat",
                {"reference": "e2hat = qh2 - qd_dot",
                 "literal": "e2hat = qh2 - qd (the printed 'qh2 - q^d' read as the position reference)"},
                "reference", "literal"),
        Erratum("E4", "velocity in phi1 of (16)",
                {"reference": "phi1 = slope * e2hat (e1' = q2 - qd_dot)",
                 "literal": "phi1 = slope * qh2 as printed"},
                "reference", "literal", _PROPOSED_SURFACE),
        Erratum("E5", "adaptation law (17)",
                {"reference": "z' = kzu |s|^(1/2) (z never decreases, as Remark 3 and App. A need)",
                 "literal": "z' = kzu s^[1/2] as printed (z may decrease and turn negative)"},
                "reference", "literal", _ADAPTIVE),
        Erratum("E6", "integral term of (15)",
                {"reference": "xi' = -k_p1 sign(s) - k_p2 s, tau contains +xi, as in (20)",
                 "literal": "-integral(k_p1 sign(s) - k_p2 s) as printed: xi' = -k_p1 sign(s) + k_p2 s"},
                "reference", "literal", _LAW15),
        Erratum("E7", "mu1, mu2 of the proposed surface",
                {"reference": "mu1, mu2 from (14) with sigma (phi, phi' continuous at |e1| = sigma)",
                 "literal": "App. B's mu1, mu2 (phi jumps at |e1| = sigma)"},
                "reference", "literal", _PROPOSED_SURFACE),
        Erratum("E9", "FTSM (27)-(29) power and its derivative",
                {"reference": "surface lam22 e1^[a2], singular term a2 lam22 |e1|^(a2-1) e2hat",
                 "literal": "singular term a2 lam22 e2hat^[a2-1] as printed in (28)/(29)"},
                "reference", "literal", {"surface": ("ftsm",)}),
        Erratum("E10", "sign of the STO injection in (24)/(25)",
                {"reference": "derived from (22): tau1 contains +k1c sign(qt1) + k1d qt1 and +eta, "
                              "eta' = lam1 (-k1c sign(qt1) - k1d qt1)",
                 "literal": "(25) as printed: -k1c sign(qt1) - k1d qt1 and -eta"},
                "reference", "literal", {"observer": ("sto",)}),
        Erratum("E11", "-qh3 in (29) and (35)",
                {"reference": "as printed: no -qh3 in (29), (35) (while (15), (33) have it)",
                 "with-q3": "add -qh3 to (29) and (35) like (15) and (33)"},
                "reference", "reference", {"observer": ("hosm",), "law": ("stc",)}),
        Erratum("N1", "power of z in k_p2 of the proposed controller",
                {"reference": "k_p2 = kz4 z^2 as in (17) (Remark 2 relies on it)",
                 "literal": "k_p2 = k_p02 z as printed in Appendix B"},
                "reference", "literal", _LAW15),
    )
}  # fmt: skip


@dataclass(frozen=True)
class Variants:
    """One reading per erratum; the default is the reference reading of each.

    Fields are erratum ids; values are choice names of :data:`ERRATA`.
    E8 (lam13, lam14) and E12 (App. B typos) are values, not readings: they live in
    :class:`softsmc.params.ProposedSurface` and ``data/paper/gains.toml``.
    """

    E1: str = "reference"
    E2: str = "reference"
    E3: str = "reference"
    E4: str = "reference"
    E5: str = "reference"
    E6: str = "reference"
    E7: str = "reference"
    E9: str = "reference"
    E10: str = "reference"
    E11: str = "reference"
    N1: str = "reference"

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            choices = ERRATA[f.name].choices
            if value not in choices:
                raise ValueError(f"erratum {f.name}: unknown reading {value!r}; valid: {sorted(choices)}")

    @classmethod
    def literal(cls) -> Variants:
        """Every erratum at its paper-literal reading."""
        return cls(**{f.name: ERRATA[f.name].literal for f in fields(cls)})

    def with_(self, **changes: str) -> Variants:
        """A copy with some readings changed; unknown ids raise ValueError listing the valid ones."""
        unknown = sorted(set(changes) - set(ERRATA))
        if unknown:
            raise ValueError(f"unknown errata {unknown}; valid: {list(ERRATA)}")
        return replace(self, **changes)

    def as_dict(self) -> dict[str, str]:
        return asdict(self)

    def deviations(self) -> dict[str, str]:
        """The errata whose reading differs from the reference."""
        return {k: v for k, v in self.as_dict().items() if v != ERRATA[k].reference}
