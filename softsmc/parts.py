"""The parts a scheme is composed of (observers, sliding surfaces, control laws): one spec each, and
the registry everything compiled is generated from.

A part is one frozen spec (:class:`Observer`, :class:`Surface`, :class:`Law`): its name and
equation, its gains dataclass, its compiled kernel(s) (numba ``inline_kernel`` functions with the
fixed signatures below), the exponents it uses, the signals it does not produce, and its plain-Python
reference (the same arithmetic written again, for ``benchmarks/reference_loop``). Registering a part
(:func:`register_part`) gives it an integer code; from the registry :func:`freeze` generates

- the parameter record :class:`softsmc.core.CoreParams`: the switches, the plant, then the fields of
  every gains class *namespaced* by its part (``hosm_k11``, ``stc_kz1``, ...), so gain names may
  collide across parts;
- the dispatch of the compiled core (``observer_coupling``, ``observer_rhs``, ``surface``, ``law``):
  one branch per code, calling the part's kernel with its gains record ``G`` (the gains class's own
  field names: a kernel reads ``G.k11``, never the namespaced name) and the whole record ``P``
  (switches such as the errata readings, the model);
- the structure-key layout of the batched loop (:mod:`softsmc.lanes`): the bits of each code field
  (enough for every registered code) and the exponent fields the parts declare.

The kernel signatures (every return value a float but ``zero_base``, a bool):

    observer   coupling(qt1, G, P) -> (cancel, inj, g_eta)
                   cancel: what the law adds to cancel the observer's injection into qh2;
                   inj: an injection the law subtracts (times P.sto_sign) and, when ``integrates``,
                   integrates into eta with ds/de1; g_eta: the gain of eta in tau
               rhs(qm, qh1, qh2, qh3, tau, G, P) -> (qh1', qh2', qh3')
    surface    kernel(e1, e2h, qh2, need_ds, G, P) -> (s, sbar, L1, L2, ds_de1, singular, zero_base, neg_base)
                   need_ds: whether the observer integrates its injection (else ds_de1 may be cheap)
    law        kernel(tau, s, z, xi, G, P) -> (tau, k_s1, k_s2, k_p1, k_p2, z', xi')

The registry freezes when the compiled core is first built (every simulation goes through
:func:`softsmc.schemes.build`); registering a part afterwards is allowed and regenerates the
record, the dispatch and the loop kernels (they then compile again, in a cache folder of their own).
"""

from __future__ import annotations

import hashlib
import inspect
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

KINDS = ("observer", "surface", "law")


class _Part:
    """What every part spec derives: its ``code`` in the compiled core (one per distinct kernel tuple of its
    kind, :func:`_code`) and, for a one-kernel part, its ``kernels``."""

    @property
    def kernels(self) -> tuple:
        return (self.kernel,)

    @property
    def code(self) -> int:
        return _code(self)


@dataclass(frozen=True)
class Observer(_Part):
    """A state observer.

    Attributes
    ----------
    name : registry key.  equation : display name with the paper's equation number.
    gains : its gains dataclass (frozen, validated).
    coupling, rhs : its compiled kernels (see the module docstring).
    reference : ``(coupling, rhs)`` in plain Python (same signatures; ``G`` a namedtuple, ``P`` the record).
    gain_table : the gains.toml table holding its gains (shared by every scheme using it, A5); default ``name``.
    estimates_disturbance : it has a third state qh3 (rad/s^2) that a law may subtract.
    integrates : the coupling's injection is integrated into eta with ds/de1 (the STO (25)).
    absent : recorded signals this observer does not produce (NaN in results).
    exponents : the record fields it uses as exponents (switches such as ``p1``, or its own gain fields);
        the batched loop may compile them as constants.
    namespace : prefix of its gains in the record (default ``name``).
    """

    name: str
    equation: str
    gains: type
    coupling: Callable
    rhs: Callable
    reference: tuple[Callable, Callable]
    gain_table: str = ""
    estimates_disturbance: bool = False
    integrates: bool = False
    absent: tuple[str, ...] = ()
    exponents: tuple[str, ...] = ()
    namespace: str = ""
    kind = "observer"

    @property
    def kernels(self) -> tuple:
        return (self.coupling, self.rhs)

    @property
    def table(self) -> str:
        return self.gain_table or self.name


@dataclass(frozen=True)
class Surface(_Part):
    """A sliding surface. ``unit`` is the unit of s (for figures); ``general`` maps an exponent field to
    the shifts at which the kernel uses it as an exponent (it may then be a general exponent of the
    batched loop, :mod:`softsmc._exponent`); ``record(gains, reading)`` returns record values of its
    gain fields that differ from the dataclass (derived gains; ``reading(eid)`` is an erratum's
    reading for the scheme). The other attributes as for :class:`Observer`."""

    name: str
    equation: str
    gains: type
    kernel: Callable
    reference: Callable
    unit: str = "rad/s"
    absent: tuple[str, ...] = ()
    exponents: tuple[str, ...] = ()
    general: dict[str, tuple[float, ...]] = field(default_factory=dict)
    record: Callable | None = None
    namespace: str = ""
    kind = "surface"



@dataclass(frozen=True)
class Law(_Part):
    """A control law (the reaching part of tau).

    Attributes
    ----------
    adaptive : its gains adapt through z (17).
    q3 : when the law subtracts the observer's disturbance estimate qh3: "always"
        ((15), (33)), "E11" ((29), (35): only under the E11 reading "with-q3") or "never".
    The other attributes as for :class:`Surface`. Laws sharing a kernel share a code.
    """

    name: str
    equation: str
    gains: type
    kernel: Callable
    reference: Callable
    adaptive: bool = True
    q3: str = "always"
    absent: tuple[str, ...] = ()
    exponents: tuple[str, ...] = ()
    record: Callable | None = None
    namespace: str = ""
    kind = "law"

    def __post_init__(self) -> None:
        if self.q3 not in ("always", "E11", "never"):
            raise ValueError(f"Law {self.name!r}: q3 = {self.q3!r} must be 'always', 'E11' or 'never'")



OBSERVERS: dict[str, Observer] = {}
SURFACES: dict[str, Surface] = {}
LAWS: dict[str, Law] = {}
REGISTRIES: dict[str, dict] = {"observer": OBSERVERS, "surface": SURFACES, "law": LAWS}
_CLASSES = {"observer": Observer, "surface": Surface, "law": Law}
#: kind -> kernels (tuple) -> code, in registration order
_KERNEL_CODES: dict[str, dict[tuple, int]] = {k: {} for k in KINDS}
#: gains class -> its namespace in the record (the first part registering it names it)
NAMESPACES: dict[type, str] = {}
_lock = threading.RLock()


def _code(part) -> int:
    try:
        return _KERNEL_CODES[part.kind][part.kernels]
    except KeyError:
        raise ValueError(f"{part.kind} {part.name!r} is not registered") from None


def codes(kind: str) -> tuple[int, ...]:
    """The codes the compiled core implements for ``kind`` (one per distinct kernel)."""
    return tuple(_KERNEL_CODES[kind].values())


def _check_kernel(part, fn: Callable, n_args: int) -> None:
    py = getattr(fn, "py_func", fn)
    if not callable(py):
        raise TypeError(f"{part.kind} {part.name!r}: kernel {fn!r} is not callable")
    try:
        n = len(inspect.signature(py).parameters)
    except (TypeError, ValueError):
        return
    if n != n_args:
        raise TypeError(f"{part.kind} {part.name!r}: kernel {getattr(py, '__name__', py)} takes {n} arguments, "
                        f"the {part.kind} signature has {n_args} (see softsmc.parts)")


_N_ARGS = {"observer": (3, 7), "surface": (6,), "law": (6,)}


def register_part(part):
    """Add a part to the registry: the next code of its kind unless its kernels already have one.

    Checks: a spec of a known kind, a new name, a gains dataclass, kernels of the kind's signature, a
    namespace no other gains class uses, exponents that are switches or fields of its gains. Returns
    the part. A part registered after the core was built regenerates it (:func:`freeze`).
    """
    if not isinstance(part, (Observer, Surface, Law)):
        raise TypeError(f"register_part: expected an Observer, Surface or Law, got {type(part).__name__}")
    kind = part.kind
    registry = REGISTRIES[kind]
    with _lock:
        if part.name in registry:
            raise ValueError(f"{kind} {part.name!r} is already registered")
        if not (isinstance(part.gains, type) and hasattr(part.gains, "__dataclass_fields__")):
            raise TypeError(f"{kind} {part.name!r}: gains must be a dataclass, got {part.gains!r}")
        for fn, n in zip(part.kernels, _N_ARGS[kind], strict=True):
            _check_kernel(part, fn, n)
        ns = NAMESPACES.get(part.gains) or part.namespace or part.name.replace("-", "_")
        if not ns.isidentifier():
            raise ValueError(f"{kind} {part.name!r}: namespace {ns!r} must be an identifier")
        other = [c.__name__ for c, n in NAMESPACES.items() if n == ns and c is not part.gains]
        if other:
            raise ValueError(f"{kind} {part.name!r}: namespace {ns!r} is already used by the gains {other[0]}; "
                             "give the part another namespace")
        gain_fields = {f.name for f in fields(part.gains)}
        for e in part.exponents:
            if e not in gain_fields and e not in SWITCH_NAMES:
                raise ValueError(f"{kind} {part.name!r}: exponent {e!r} is neither a field of {part.gains.__name__} "
                                 f"nor a switch ({sorted(SWITCH_NAMES)})")
        NAMESPACES.setdefault(part.gains, ns)
        table = _KERNEL_CODES[kind]
        if part.kernels not in table:
            table[part.kernels] = len(table)
        registry[part.name] = part
        _thaw()
    return part


def register_observer(part: Observer) -> Observer:
    """Register an :class:`Observer` (see :func:`register_part`)."""
    if not isinstance(part, Observer):
        raise TypeError(f"register_observer: expected an Observer, got {type(part).__name__}")
    return register_part(part)


def register_surface(part: Surface) -> Surface:
    """Register a :class:`Surface` (see :func:`register_part`)."""
    if not isinstance(part, Surface):
        raise TypeError(f"register_surface: expected a Surface, got {type(part).__name__}")
    return register_part(part)


def register_law(part: Law) -> Law:
    """Register a :class:`Law` (see :func:`register_part`)."""
    if not isinstance(part, Law):
        raise TypeError(f"register_law: expected a Law, got {type(part).__name__}")
    return register_part(part)


#: kind -> (registry, codes the compiled core implements) (codes: a call, the registry may grow)
PARTS = {kind: REGISTRIES[kind] for kind in KINDS}


def get_part(kind: str, name: str):
    """The part ``name`` of ``kind`` ("observer", "surface", "law"); the error lists the valid names."""
    try:
        registry = REGISTRIES[kind]
    except KeyError:
        raise ValueError(f"unknown part kind {kind!r}; valid: {list(KINDS)}") from None
    try:
        return registry[name]
    except KeyError:
        raise ValueError(f"unknown {kind} {name!r}; valid: {list(registry)}") from None


def gain_classes() -> tuple[type, ...]:
    """Every gains class of a registered part, in registration order (each once)."""
    return tuple(NAMESPACES)


def namespace(cls: type) -> str:
    """The record namespace of gains class ``cls``: its fields are ``<namespace>_<field>`` in CoreParams."""
    try:
        return NAMESPACES[cls]
    except KeyError:
        raise ValueError(f"gains class {cls.__name__} belongs to no registered part") from None


def record_name(part, name: str) -> str:
    """The CoreParams field of ``name`` as ``part`` uses it: its namespaced gain, or a switch."""
    if name in {f.name for f in fields(part.gains)}:
        return f"{namespace(part.gains)}_{name}"
    return name


# --------------------------------------------------------------------------------------------
# switches: record fields that are no dataclass field (codes and errata readings, set by build)
# --------------------------------------------------------------------------------------------

SWITCHES: tuple[tuple[str, type, str], ...] = (
    ("observer", int, "observer code"),
    ("surface", int, "surface code"),
    ("law", int, "law code"),
    ("p1", float, "first HOSM injection exponent, 2/3 (8)"),
    ("p2", float, "second HOSM injection exponent, 1/2 (E2: 1/3)"),
    ("obs_sign", float, "+1 error form (9), -1 literal (8) (E1)"),
    ("sto_sign", float, "+1 consistent with (22), -1 literal (24)/(25) (E10)"),
    ("ftsm_literal", bool, "singular term of (28)/(29) as printed (E9)"),
    ("phi1_literal", bool, "phi1 of (16) with qh2 (E4)"),
    ("e2h_literal", bool, "e2hat = qh2 - qd (E3)"),
    ("z_signed", bool, "z' = kzu s^[1/2] as printed (E5)"),
    ("kp2_sign", float, "-1 (20), +1 literal (15) (E6)"),
    ("kp2_power", float, "k_p2 = kz4 z^power: 2 in (17), 1 in App. B (N1)"),
    ("use_q3", bool, "the law subtracts qh3 ((15), (33); (29), (35) only under E11 with-q3)"),
    ("saturate", bool, "limit p to [p_min, p_max]"),
)
SWITCH_NAMES = frozenset(n for n, _, _ in SWITCHES)


# --------------------------------------------------------------------------------------------
# freezing: the record, the dispatch and the key layout generated from the registry
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Frozen:
    """What :func:`freeze` generated for one state of the registry.

    generation : counts the states frozen in this process (0 first).  fingerprint : a hash of the
    registry (part names, codes, namespaces, the source files of their kernels).
    gains_records : gains class -> the namedtuple class its kernels receive as ``G``.
    dispatch : name -> the generated dispatch function (compiled, inlined into the loops).
    code_fields : (field, shift, width) of each code in a structure key.
    exp_fields : the record fields a structure key may carry as constant exponents.
    general : record field -> the shifts of a general exponent (:mod:`softsmc._exponent`).
    uses : (kind, code) -> the exponent fields that code reads.
    """

    generation: int
    fingerprint: str
    gains_records: dict
    dispatch: dict
    dispatch_source: str
    code_fields: tuple[tuple[str, int, int], ...]
    exp_fields: tuple[str, ...]
    general: dict[str, tuple[float, ...]]
    uses: dict[tuple[str, int], tuple[str, ...]]


_frozen: Frozen | None = None
_generation = -1
_listeners: list[Callable[[Frozen], None]] = []


def on_freeze(fn: Callable[[Frozen], None]) -> None:
    """Call ``fn(frozen)`` whenever the registry is (re)frozen (the core and the lanes install what they need)."""
    _listeners.append(fn)


def _thaw() -> None:
    """The registry changed: the next :func:`freeze` regenerates (if it had frozen, right away)."""
    global _frozen
    if _frozen is not None:
        _frozen = None
        freeze()


def fingerprint() -> str:
    """A hash of the registry: every part's kind, name, code, namespace, gains fields and exponents,
    and the source files of kernels outside softsmc (a plugin's module)."""
    h = hashlib.sha256()
    here = Path(__file__).resolve().parent
    sources = set()
    for kind in KINDS:
        for p in REGISTRIES[kind].values():
            h.update(f"{kind}:{p.name}:{p.code}:{namespace(p.gains)}:{[f.name for f in fields(p.gains)]}:"
                     f"{p.exponents}".encode())
            for fn in p.kernels:
                py = getattr(fn, "py_func", fn)
                try:
                    path = Path(inspect.getsourcefile(py)).resolve()
                except TypeError:
                    continue
                if path.parent != here:
                    sources.add(path)
    for path in sorted(sources):
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def builtin_fingerprint() -> str:
    """The fingerprint of the registry as softsmc ships it (no plugin part)."""
    return _BUILTIN_FINGERPRINT


def _gains_record(cls: type):
    from collections import namedtuple

    return namedtuple(f"{cls.__name__}Record", [f.name for f in fields(cls)])


def _args(cls: type, ns: str) -> str:
    return ", ".join(f"P.{ns}_{f.name}" for f in fields(cls))


_NAN3 = "    nan = math.nan\n    return nan, nan, nan\n"


def _dispatch_source(records: dict) -> tuple[str, dict]:
    """The dispatch functions as Python source, and the namespace they run in."""
    env: dict[str, Any] = {"math": math}
    lines: list[str] = []

    def branches(kind: str, call: Callable[[Any, str], str]) -> None:
        seen = set()
        for p in REGISTRIES[kind].values():
            if p.code in seen:
                continue
            seen.add(p.code)
            g = f"G_{namespace(p.gains)}"
            env[g] = records[p.gains]
            gexpr = f"{g}({_args(p.gains, namespace(p.gains))})"
            lines.append(f"    if P.{kind} == {p.code}:  # {p.name}")
            lines.append(f"        return {call(p, gexpr)}")

    def kernel_name(p, i: int) -> str:
        name = f"k_{p.kind}_{p.code}_{i}"
        env[name] = p.kernels[i]
        return name

    lines.append("def observer_coupling(qt1, P):")
    branches("observer", lambda p, g: f"{kernel_name(p, 0)}(qt1, {g}, P)")
    lines.append(_NAN3)
    lines.append("def observer_rhs(qm, qh1, qh2, qh3, tau, P):")
    branches("observer", lambda p, g: f"{kernel_name(p, 1)}(qm, qh1, qh2, qh3, tau, {g}, P)")
    lines.append(_NAN3)
    integrating = sorted({p.code for p in OBSERVERS.values() if p.integrates})
    lines.append("def observer_integrates(P):")
    lines.append("    return " + (" or ".join(f"P.observer == {c}" for c in integrating) or "False") + "\n")
    lines.append("def surface(e1, e2h, qh2, need_ds, P):")
    branches("surface", lambda p, g: f"{kernel_name(p, 0)}(e1, e2h, qh2, need_ds, {g}, P)")
    lines.append("    nan = math.nan\n    return nan, nan, nan, nan, nan, nan, False, nan\n")
    lines.append("def law(tau, s, z, xi, P):")
    branches("law", lambda p, g: f"{kernel_name(p, 0)}(tau, s, z, xi, {g}, P)")
    lines.append("    nan = math.nan\n    return nan, nan, nan, nan, nan, nan, nan\n")
    return "\n".join(lines) + "\n", env


def freeze() -> Frozen:
    """Generate the record, the dispatch and the key layout from the registry (once per registry state),
    and hand them to the modules that install them (:func:`on_freeze`)."""
    global _frozen, _generation
    with _lock:
        if _frozen is not None:
            return _frozen
        from softsmc._jit import generated_inline_kernel

        records = {cls: _gains_record(cls) for cls in gain_classes()}
        src, env = _dispatch_source(records)
        exec(compile(src, f"<softsmc.parts dispatch {len(OBSERVERS)}/{len(SURFACES)}/{len(LAWS)}>", "exec"), env)  # noqa: S102
        dispatch = {name: generated_inline_kernel(env[name]) for name in
                    ("observer_coupling", "observer_rhs", "observer_integrates", "surface", "law")}
        code_fields, shift = [], 1
        for kind in KINDS:
            width = max(1, (max(len(_KERNEL_CODES[kind]), 1) - 1).bit_length())
            code_fields.append((kind, shift, width))
            shift += width
        exp_fields: list[str] = []
        general: dict[str, tuple[float, ...]] = {}
        uses: dict[tuple[str, int], tuple[str, ...]] = {}
        for kind in KINDS:
            for p in REGISTRIES[kind].values():
                names = tuple(record_name(p, e) for e in p.exponents)
                uses.setdefault((kind, p.code), names)
                for n in names:
                    if n not in exp_fields:
                        exp_fields.append(n)
                for e, shifts in getattr(p, "general", {}).items():
                    general[record_name(p, e)] = tuple(shifts)
        _generation += 1
        fz = Frozen(_generation, fingerprint(), records, dispatch, src, tuple(code_fields), tuple(exp_fields),
                    general, uses)
        _frozen = fz
        if fz.generation > 0:
            from softsmc._jit import registry_changed

            registry_changed()
        from softsmc import core, lanes  # noqa: F401 - they install what they need (on_freeze)

        for fn in _listeners:
            fn(fz)
        return fz


def frozen() -> Frozen:
    """The current frozen state (freezing now if needed)."""
    return _frozen or freeze()


def gains_view(part, P):
    """The gains record ``G`` of ``part`` from a CoreParams ``P`` (what the dispatch hands its kernels)."""
    cls = part.gains
    ns = namespace(cls)
    return frozen().gains_records[cls](*(getattr(P, f"{ns}_{f.name}") for f in fields(cls)))


def part_by_code(kind: str, code) -> object | None:
    """The first registered part of ``kind`` with ``code`` (None if none)."""
    for p in REGISTRIES[kind].values():
        if p.code == int(code):
            return p
    return None


# the parts of the paper register themselves here, so the registry is never empty
from softsmc import paper_parts as _paper_parts  # noqa: E402,F401

_BUILTIN_FINGERPRINT = fingerprint()
