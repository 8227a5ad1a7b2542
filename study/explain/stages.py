"""The staged search of ``python -m study explain`` (issue 21): narrow optima that act together.

One joint search of some 40 dimensions, a few hundred trials, misses optima that are narrow in several
settings at once (the singular HOSM+FTSM reading needs E9 literal, E3 reference, a2 in a window of
about 0.06 and q̂2(0) exactly 0), and a sampler needs hundreds of draws for what a Gauss-Newton step
does in one (a reading that moves five continuous settings inside their ranges). The stages run for
every scheme alone first, then for the shared configuration:

1. **TPE** (``per-scheme:<scheme>``, then ``shared``): over the parameters that move that scheme
   (:func:`relevant`: its own gains, the errata that concern its parts, and every setting all schemes
   share), the others at the reference; one per-scheme trial is one run, a fifth of a shared trial.
   The shared study's first trials are the reference, every scheme's best alone and their
   combinations (:func:`combinations`: the settings each scheme alone owns, from its own best, over
   the shared settings of each scheme's best in turn).
2. **Least squares** (``lsq:<study>:<chain>``, :mod:`study.explain.lsq`): Levenberg-Marquardt chains on
   the log ratios of the RMSE cells, each holding one categorical reading: from the best trials of the
   :data:`LSQ_READINGS` best readings, and from the reference with its exact values released.
3. **Blocks** (``block:<study>:<round>:<block>``): TPE over one block of settings at a time (a
   scheme's own settings, or one group of the shared ones: horizon, initial state, disturbance, plant,
   limits, measurement, errata), the rest held at the best point so far (:func:`block_stage`): readings
   a few settings away from the reference, which a draw of every setting at once never makes.
4. **Polish** (``polish:<study>:c<k>-<round>``, in the cycles of 5): from the best point so far, every
   other choice of every categorical and of every exact-value choice, one at a time (a greedy coordinate
   step over the discrete readings), round after round until one finds nothing better (at most
   :data:`POLISH_ROUNDS`). A narrow optimum that needs one more discrete setting (a round horizon, an
   erratum reading) is one trial away from a point TPE found near it.
5. **Cycles** (:func:`cycles`, ``polish:<study>:c<k>-<round>`` and ``lsq:<study>:c<k>-final0``): up to
   :data:`CYCLES` times, the polish and then one least-squares chain from the best point (a discrete
   change moves the continuous optimum, and a continuous move can make another discrete change pay),
   until a cycle lowers D by less than :data:`GAIN`.
6. **Sparse chains** (``lsq:shared:sparse<i>``, the shared outcomes only, :func:`sparse_stage`): sparse
   least-squares chains (:mod:`study.explain.lsq`, steps that move a few settings, chosen by the whole D)
   from the best point and from the reference, exact values released (the reference line: from its best
   point), then one more cycle for an outcome they moved. They come
   last so that every stage before runs as it did without them: D can only go down. At make explain's
   budget they take the planted tame table from D = 0.34 to 0.044 (by a reading other than the planted one).
7. **The reference line** (``own:shared:line:r``, then ``<stage>:shared:line:...``, :func:`reference_line`): a
   second shared outcome that starts at the reference with each scheme's own settings fitted alone
   (:func:`own_stage`: a scheme's cells depend on the shared settings and its own alone, so these are separate
   single-run problems) and goes through stages 2 to 6 beside the TPE's best, in lockstep: one least-squares
   chain from that start, the blocks of the shared settings, :data:`LINE_CYCLES` cycles, each with another
   own-settings fit between polish and least squares, and one sparse chain from its best point (then one more
   cycle if it moved it); its studies then join the shared outcome (docs/reproduction.md: what the two chains did
   at three seeds). Its start is the same for every seed: the angle column's
   odd row (HOSM+FTSM an order of magnitude above the others) is an own-settings reading (literal E9, a2 in its window)
   plus a round horizon from it, where the TPE's best reached it at seed 0 and missed it at seed 1 (D = 1.02
   without the line).

Every study lives in the one journal; a trial's whole point is its parameters over its study's
fixed ones (:meth:`study.explain.search.Problem.point`, kept in the study's ``fixed`` attribute), so
every trial of every stage can be read back as a point of the whole space (:class:`TrialView`).
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from types import SimpleNamespace

import softsmc
from study.explain import lsq, search
from study.explain.search import Problem
from study.explain.space import Param, Space

#: distinct categorical readings a least-squares chain starts from, per study (besides the reference)
LSQ_READINGS = 2
#: rounds of the polish stage (one-at-a-time changes of the discrete readings)
POLISH_ROUNDS = 4
#: the relative drop of D below which a polish round, or a cycle of polish and least squares, counts as
#: having found nothing
GAIN = 0.005
#: cycles of polish then least squares from the best point, after the blocks (fewer when a cycle finds nothing)
CYCLES = 3
#: trials of each block of the coordinate stage: the TPE budget divided by this
BLOCK_SHARE = 8
#: runs of one scheme's own-settings fit (:func:`own_stage`) at one point: the TPE budget times this
OWN_SHARE = 0.5
#: cycles of the reference line (:func:`reference_line`), at most
LINE_CYCLES = 2

_COMPLETE = SimpleNamespace(name="COMPLETE")


@dataclass(frozen=True)
class TrialView:
    """A completed trial of any stage, as a point of the whole space.

    ``study`` names its Optuna study, ``number`` is its number there, ``params`` the whole point
    (the trial's parameters over its study's fixed ones), ``user_attrs`` its fitted numbers.
    """

    study: str
    number: int
    value: float
    params: Mapping[str, object]
    user_attrs: Mapping[str, object] = field(default_factory=dict)

    @property
    def state(self):
        return _COMPLETE


@dataclass
class Outcome:
    """What the stages found for one problem: its studies (the TPE study first) and their trials.

    ``trials`` is every completed trial of those studies, in the order they ran (TPE study, then
    each refinement), each as a :class:`TrialView`; :attr:`best` is the lowest D, the earliest on ties.
    """

    problem: Problem
    studies: list = field(default_factory=list)

    @property
    def main(self):
        return self.studies[0]

    @property
    def trials(self) -> list[TrialView]:
        out = []
        for st in self.studies:
            fixed = json.loads(st.user_attrs.get("fixed", "{}"))
            for t in st.get_trials(deepcopy=False):
                if t.state.name == "COMPLETE" and t.value is not None:
                    out.append(TrialView(st.study_name, t.number, float(t.value), {**fixed, **t.params},
                                         dict(t.user_attrs)))
        return out

    @property
    def best(self) -> TrialView:
        trials = self.trials
        return min(trials, key=lambda t: t.value) if trials else None


# ---------------------------------------------------------------- which settings move which scheme
def concerns(key: str, scheme: str) -> bool:
    """Whether the config key ``key`` (``--set`` syntax) can change a run of ``scheme``: a gain of
    another scheme's table or an erratum that concerns none of its parts cannot."""
    parts = key.split("[")[0].split(".")
    spec = softsmc.get_scheme(scheme)
    lineage = {scheme} | ({spec.parent} if spec.parent else set())
    if parts[0] == "gains" and len(parts) >= 2:
        return parts[1] in lineage
    if parts[0] == "variants" and len(parts) >= 2:
        if parts[1] in softsmc.SCHEMES:
            return parts[1] in lineage and (len(parts) < 3 or parts[2] in spec.errata)
        return parts[1] in spec.errata or parts[1] not in softsmc.ERRATA
    return True


def _keys(p: Param) -> tuple[str, ...]:
    return tuple(p.assignments(p.choices[0] if p.kind == "categorical" else p.low))


def relevant(space: Space, scheme: str) -> tuple[str, ...]:
    """The parameters of ``space`` that can move ``scheme`` (any of their keys concerns it)."""
    return tuple(p.name for p in space.params if any(concerns(k, scheme) for k in _keys(p)))


def own(space: Space, schemes: Sequence[str]) -> dict[str, tuple[str, ...]]:
    """Per scheme, the parameters that move it and no other of ``schemes`` (its own gains and errata)."""
    rel = {s: set(relevant(space, s)) for s in schemes}
    return {s: tuple(n for n in space.names if n in rel[s] and all(n not in rel[r] for r in schemes if r != s))
            for s in schemes}


def _names_of(space: Space, names: Sequence[str]) -> set[str]:
    """Every sampled name (with ``NAME:exact``) of the parameters ``names``."""
    keep = set(names)
    return {n for p in space.params if p.name in keep for n in ((p.exact_name, p.name) if p.exact else (p.name,))}


def combinations(space: Space, reference: Mapping[str, object], bests: Mapping[str, Mapping[str, object]]
                 ) -> list[dict]:
    """Points that combine each scheme's best alone (``bests``: scheme -> point): for each scheme s in
    turn (and for the reference), its best point's shared settings with every scheme's own settings
    (:func:`own`) from that scheme's best. Duplicates are left out."""
    schemes = list(bests)
    owned = {s: _names_of(space, names) for s, names in own(space, schemes).items()}
    mine = {}
    for s in schemes:
        mine.update({k: v for k, v in bests[s].items() if k in owned[s]})
    out, seen = [], set()
    for donor in [None, *schemes]:
        point = dict(reference)
        if donor is not None:
            point.update(bests[donor])
        point.update(mine)
        key = json.dumps(point, sort_keys=True, default=str)
        if key not in seen:
            seen.add(key)
            out.append(point)
    return out


# ---------------------------------------------------------------- categorical readings
def categorical_names(space: Space) -> tuple[str, ...]:
    """The names that make a point's categorical reading: every categorical and every exact-value choice."""
    return tuple(n for p in space.params
                 for n in ((p.name,) if p.kind == "categorical" else ((p.exact_name,) if p.exact else ())))


def reading_of(space: Space, point: Mapping[str, object]) -> tuple:
    """The categorical reading of a point (:func:`categorical_names`' values, missing as None)."""
    return tuple(point.get(n) for n in categorical_names(space))


def groups(space: Space, trials: Sequence[TrialView], n: int) -> list[TrialView]:
    """The best trial of each of the ``n`` best distinct categorical readings among ``trials``."""
    best: dict[tuple, TrialView] = {}
    for t in sorted(trials, key=lambda t: (t.value, t.study, t.number)):
        best.setdefault(reading_of(space, t.params), t)
    return sorted(best.values(), key=lambda t: t.value)[:n]


# ---------------------------------------------------------------- the stages
@dataclass(frozen=True)
class Budget:
    """Trials of each TPE study (shared and per scheme); the other stages are bounded by their own counts
    (blocks: ``tpe // BLOCK_SHARE`` trials each; polish: the neighbours, :data:`POLISH_ROUNDS` rounds at most;
    least squares: :data:`study.explain.lsq.ITERATIONS` iterations per chain)."""

    tpe: int

    @classmethod
    def of(cls, trials: int) -> Budget:
        return cls(trials)


@dataclass(frozen=True)
class OwnFit:
    """The own-settings fits of the reference line's cycles (:func:`cycles`, :func:`own_stage`): the per-scheme
    outcomes (scheme -> outcome) their studies join, runs per scheme, the names of the problems they are for, and
    how many cycles those problems run (:data:`LINE_CYCLES`)."""

    per: Mapping[str, Outcome]
    n: int
    problems: frozenset
    cycles: int


def tpe_stage(store, problems: Sequence[Problem], evaluate, budget: Budget, *, sampler: str, seed: int,
              resume: bool, batch: int, bar=None, enqueue: Sequence[Mapping] = (),
              budget_s: float | None = None) -> list[Outcome]:
    """Stage 1 or 2: one TPE study per problem (``enqueue`` first after the reference), run in lockstep."""
    studies = [search.open_study(store, p, sampler, seed, resume, enqueue=enqueue) for p in problems]
    search.run_studies(list(zip(studies, problems, strict=True)), evaluate,
                       trials=budget.tpe if budget_s is None else None, budget_s=budget_s, batch=batch, bar=bar)
    return [Outcome(p, [st]) for p, st in zip(problems, studies, strict=True)]


def blocks(space: Space, schemes: Sequence[str], names: Sequence[str] | None = None) -> list[tuple[str, tuple]]:
    """The blocks of the coordinate stage: each scheme's own parameters (:func:`own`; a narrow optimum of
    one scheme, such as the FTSM's a2 with its E9 reading, lies within one block), then the shared ones by
    what they set: the horizon and step, the initial states, the disturbance, the plant, the limits, the
    measurement (metrics and noise), the errata readings, anything else. ``names`` restricts the parameters."""
    keep = set(space.names if names is None else names)
    owned = own(space, schemes)
    taken = {n for ns in owned.values() for n in ns}
    out = [(f"own:{s}", tuple(n for n in ns if n in keep)) for s, ns in owned.items()]
    groups: dict[str, list[str]] = {}
    for p in space.params:
        if p.name in taken or p.name not in keep:
            continue
        section, _, rest = p.key.partition(".")
        if section == "simulation":
            section = "horizon" if rest.split("[")[0] in ("T", "dt", "decimation") else "initial state"
        elif section in ("metrics", "noise"):
            section = "measurement"
        groups.setdefault(section, []).append(p.name)
    out += [(g, tuple(ns)) for g, ns in groups.items()]
    return [(g, ns) for g, ns in out if ns]


def block_stage(store, outcomes: Sequence[Outcome], evaluate, *, trials: int, seed: int, resume: bool, batch: int,
                schemes: Sequence[str], bar=None, rounds: int = 1, shared_only: Sequence[str] = ()) -> None:
    """Block coordinate descent with TPE: for each block of :func:`blocks` in turn, a TPE study of that
    block's parameters alone (``trials`` trials, the current best point first), everything else held at
    the best point so far; ``rounds`` passes. A reading that moves a few settings away from the reference
    (exact zeros kept) is in reach of it, where a draw of every setting at once moves them all. The
    outcomes' i-th blocks run in lockstep. ``schemes`` (all the study's) decide which settings are a
    scheme's own (:func:`own`), also for an outcome that fits one scheme alone. The outcomes of the problems
    named in ``shared_only`` skip the schemes' own blocks (:func:`own_stage` fits those)."""
    for r in range(rounds):
        plans = [[(g, ns) for g, ns in blocks(o.problem.space, schemes, o.problem.searched)
                  if o.problem.name not in shared_only or not g.startswith("own:")] for o in outcomes]
        for i in range(max((len(p) for p in plans), default=0)):
            pairs, owners, counts = [], [], []
            for outcome, plan in zip(outcomes, plans, strict=True):
                if i >= len(plan) or outcome.best is None:
                    continue
                g, names = plan[i]
                problem, best = outcome.problem, outcome.best
                params = [problem.space[n] for n in names]
                n = trials
                if all(p.kind == "categorical" for p in params):  # all discrete: no more trials than readings
                    n = min(n, math.prod(len(p.choices) for p in params))
                sub = replace(problem, name=f"block:{problem.name}:{r}:{g}", searched=names,
                              fixed={k: v for k, v in best.params.items()
                                     if k not in _names_of(problem.space, names)})
                st = search.open_study(store, sub, "tpe", seed + 200 + r, resume, enqueue=[best.params],
                                       with_reference=False)
                pairs.append((st, sub))
                owners.append(outcome)
                counts.append(n)
            if pairs:
                search.run_studies(pairs, evaluate, trials=counts, budget_s=None, batch=batch, bar=bar)
                for (st, _), outcome in zip(pairs, owners, strict=True):
                    outcome.studies.append(st)


def neighbours(space: Space, point: Mapping[str, object], names: Sequence[str] | None = None) -> list[dict]:
    """``point`` with one discrete choice changed: each other choice of each categorical and of each
    mixture's exact-value choice (a continuous value is kept; a mixture moved to its range takes the
    point's continuous value, or the range's middle if it has none). ``names`` restricts the parameters."""
    keep = set(space.names if names is None else names)
    out = []
    for p in space.params:
        if p.name not in keep:
            continue
        if p.kind == "categorical":
            for c in p.choices:
                if c != point.get(p.name):
                    out.append({**point, p.name: c})
        elif p.exact:
            for c in p.exact_choices:
                if c != point.get(p.exact_name):
                    q = {**point, p.exact_name: c}
                    if c == Param.RANGE and p.name not in q:
                        q[p.name] = p.low if p.kind == "int" else (p.low + p.high) / 2
                    out.append(q)
    return out


def polish_stage(store, outcomes: Sequence[Outcome], evaluate, *, seed: int, resume: bool, batch: int, bar=None,
                 rounds: int = POLISH_ROUNDS, tag: str = "") -> None:
    """Greedy rounds, each evaluating every :func:`neighbours` of each outcome's best point (enqueued in a
    study of their own, all outcomes in lockstep); a round's study is appended to its outcome, whose best
    point then starts the next round. An outcome whose round found nothing better stops; at most
    ``rounds`` rounds. ``tag`` tells a later polish's studies from an earlier one's."""
    live = list(outcomes)
    for r in range(rounds):
        pairs, owners, counts, before = [], [], [], []
        for outcome in live:
            best = outcome.best
            if best is None:
                continue
            names = outcome.problem.searched
            cand = neighbours(outcome.problem.space, best.params, names)
            if not cand:
                continue
            sub = replace(outcome.problem, name=f"polish:{outcome.problem.name}:{tag}{r}")
            st = search.open_study(store, sub, "fixed", seed + 100 + r, resume, enqueue=cand, with_reference=False)
            pairs.append((st, sub))
            owners.append(outcome)
            counts.append(len(cand))
            before.append(best.value)
        if not pairs:
            return
        search.run_studies(pairs, evaluate, trials=counts, budget_s=None, batch=batch, bar=bar)
        live = []
        for (st, _), outcome, b in zip(pairs, owners, before, strict=True):
            outcome.studies.append(st)
            if outcome.best.value < (1.0 - GAIN) * b:
                live.append(outcome)


def lsq_stage(store, outcomes: Sequence[Outcome], evaluate, *, seed: int, resume: bool, batch: int, bar=None,
              iterations: int = lsq.ITERATIONS, final: bool = False, tag: str = "") -> None:
    """Levenberg-Marquardt chains (:mod:`study.explain.lsq`) for each outcome, all in lockstep: from the best
    trial of each of its :data:`LSQ_READINGS` best categorical readings, and from the reference (its TPE
    study's first trial: the reference's own basin, which a planted or printed reading a few continuous
    settings away lies in); ``final``: one chain from the best point alone (after the polish has moved its
    discrete choices). Their studies are appended to the outcomes."""
    plans = []
    for outcome in outcomes:
        n = 1 if final else LSQ_READINGS
        starts = [(t, False) for t in groups(outcome.problem.space, outcome.trials, n)]
        ref = _reference_trial(outcome)
        if not final and ref is not None:
            starts.append((ref, True))
        plans += [(outcome, start, f"{tag}final{i}" if final else f"{tag}{i}", seed + 300 + i, released)
                  for i, (start, released) in enumerate(starts)]
    _run_chains(store, plans, evaluate, resume=resume, batch=batch, bar=bar, iterations=iterations)


def _reference_trial(outcome: Outcome) -> TrialView | None:
    """The reference reading of ``outcome``: its TPE study's first trial (none for the reference line, which
    starts from the shared study's: :func:`reference_line`)."""
    if outcome.problem.name.endswith(f":{LINE}"):
        return None
    return next((t for t in outcome.trials if t.study == outcome.main.study_name and t.number == 0), None)


def _run_chains(store, plans: Sequence[tuple], evaluate, *, resume: bool, batch: int, bar, iterations: int,
                sparse: bool = False) -> None:
    """Open a least-squares chain per plan ``(outcome, start trial, index, seed, released)``, run them all in
    lockstep and append each chain's study to its outcome (a chain with nothing to move is left out)."""
    chains, owners = [], []
    for outcome, start, index, chain_seed, released in plans:
        chain = lsq.open_chain(store, outcome.problem, start, index, seed=chain_seed, resume=resume,
                               released=released, sparse=sparse)
        if chain.params:
            chains.append(chain)
            owners.append(outcome)
    lsq.lsq_stage(chains, evaluate, iterations=iterations, batch=batch, bar=bar)
    for chain, outcome in zip(chains, owners, strict=True):
        outcome.studies.append(chain.study)


def cycles(store, outcomes: Sequence[Outcome], evaluate, *, seed: int, resume: bool, batch: int, bar=None,
           n: int = CYCLES, tag: str = "", own_fit: OwnFit | None = None) -> None:
    """Up to ``n`` cycles of :func:`polish_stage` then one least-squares chain from the best point
    (:func:`lsq_stage` with ``final``): a discrete change moves the continuous optimum, and a continuous
    move can make another discrete change pay. An outcome whose cycle lowered D by less than :data:`GAIN`
    (relative) stops. ``tag`` tells a later set of cycles' studies from an earlier one's. ``own_fit`` puts
    :func:`own_stage` between the polish and the chain for the outcomes of its problems, which run at most its
    number of cycles."""
    live = list(outcomes)
    for c in range(n):
        if own_fit is not None:
            live = [o for o in live if o.problem.name not in own_fit.problems or c < own_fit.cycles]
        if not live:
            return
        before = [o.best.value if o.best is not None else math.inf for o in live]
        polish_stage(store, live, evaluate, seed=seed + 10 * c, resume=resume, batch=batch, bar=bar, tag=f"{tag}c{c}-")
        fitted = [o for o in live if own_fit is not None and o.problem.name in own_fit.problems]
        if fitted:
            own_stage(store, fitted, own_fit.per, evaluate, n=own_fit.n, seed=seed + 10 * c, resume=resume,
                      batch=batch, bar=bar, tag=f"{tag}c{c}")
        lsq_stage(store, live, evaluate, seed=seed + 10 * c, resume=resume, batch=batch, bar=bar, final=True,
                  tag=f"{tag}c{c}-")
        live = [o for o, b in zip(live, before, strict=True) if o.best is not None and o.best.value < (1.0 - GAIN) * b]


def sparse_stage(store, outcomes: Sequence[Outcome], evaluate, *, seed: int, resume: bool, batch: int, bar=None,
                 iterations: int = lsq.ITERATIONS) -> None:
    """Stage 6: sparse chains (:class:`study.explain.lsq.Chain` with ``sparse``) from each outcome's best point
    and from its reference (its TPE study's first trial), both with their exact values released, in lockstep;
    their studies are appended to the outcomes."""
    plans = []
    for outcome in outcomes:
        starts = [outcome.best]
        ref = _reference_trial(outcome)
        if ref is not None and ref.params != outcome.best.params:
            starts.append(ref)
        plans += [(outcome, start, f"sparse{i}", seed + 400 + i, True) for i, start in enumerate(starts)]
    _run_chains(store, plans, evaluate, resume=resume, batch=batch, bar=bar, iterations=iterations, sparse=True)


# ---------------------------------------------------------------- each scheme's own settings, alone
def own_candidates(space: Space, point: Mapping[str, object], names: Sequence[str], n: int, seed: int) -> list[dict]:
    """About ``n`` points that differ from ``point`` in ``names`` alone (one scheme's own settings): the point
    itself, then every discrete reading of ``names`` (the product of each categorical's choices and each
    mixture's exact-value choices) with the point's continuous values, and for each reading whose continuous
    settings are free (a mixture on its range) a Latin hypercube of them over their ranges (uniform, in log for
    ``log-float``; ``seed`` seeds it), the same number of points for each such reading."""
    params = [space[x] for x in names]
    discrete = [(p.name, list(p.choices)) if p.kind == "categorical" else (p.exact_name, p.exact_choices)
                for p in params if p.kind == "categorical" or p.exact]
    readings = [dict(zip([d[0] for d in discrete], combo, strict=True))
                for combo in itertools.product(*(d[1] for d in discrete))]
    out = _unique([dict(point)] + [{**point, **r} for r in readings])
    numeric = [p for p in params if p.kind != "categorical"]

    def free(p: Param, reading: Mapping[str, object]) -> bool:
        return not p.exact or reading.get(p.exact_name, point.get(p.exact_name)) == Param.RANGE

    open_readings = [(r, [p for p in numeric if free(p, r)]) for r in readings]
    open_readings = [(r, ps) for r, ps in open_readings if ps]
    if not open_readings:
        return out
    from scipy.stats import qmc

    m = max(2, (n - len(out)) // len(open_readings))
    rng = qmc.LatinHypercube(d=len(numeric), seed=seed)
    for r, ps in open_readings:
        for u in rng.random(m):
            q = {**point, **r}
            for p, x in zip(numeric, u, strict=True):
                if p in ps:
                    q[p.name] = _from_unit(p, float(x))
            out.append(q)
    return _unique(out)


def _unique(points: Sequence[dict]) -> list[dict]:
    """``points`` without repeats, in order."""
    seen, out = set(), []
    for q in points:
        key = json.dumps(q, sort_keys=True, default=str)
        if key not in seen:
            seen.add(key)
            out.append(q)
    return out


def _from_unit(p: Param, u: float):
    """The value at ``u`` in [0, 1] of ``p``'s range (log scale for ``log-float``; an ``int`` rounds down)."""
    if p.kind == "log-float":
        return float(math.exp(math.log(p.low) + u * (math.log(p.high) - math.log(p.low))))
    if p.kind == "int":
        return int(min(p.high, p.low + math.floor(u * (p.high - p.low + 1))))
    return float(p.low + u * (p.high - p.low))


def own_stage(store, outcomes: Sequence[Outcome], per: Mapping[str, Outcome], evaluate, *, n: int, seed: int,
              resume: bool, batch: int, bar=None, tag: str = "", starts: Sequence[Mapping] | None = None) -> None:
    """Each scheme's own settings (:func:`own`: its gains and errata, which move no other scheme) fitted alone at
    the best point of each outcome (or at ``starts``, one point per outcome). D² is a mean over cells and a
    scheme's cells depend on the shared settings and its own alone, so for a given shared point the schemes'
    own settings are separate problems, each a run per trial where a shared trial is one run per scheme:
    each scheme's :func:`own_candidates` (``n`` runs) go to a study of the per-scheme problem (``per``: scheme ->
    its outcome, to which the study is appended; ``own:per-scheme:<scheme>:<outcome>-<tag>``), and the point with
    every scheme's best own settings is then evaluated as one trial of ``own:<outcome>:<tag>``, appended to the
    outcome. The point's own values are each scheme's first candidate, so its D is no higher than the start's.
    A narrow reading of one scheme's own settings (literal E9 with a2 in its window of about 0.06) is then
    reached wherever the shared settings allow it, where a draw or a step of all settings at once misses it."""
    jobs = []  # (outcome, start, [(scheme, its own sampled names, its study)])
    pairs, counts = [], []
    for k, outcome in enumerate(outcomes):
        problem = outcome.problem
        start = starts[k] if starts is not None else (outcome.best.params if outcome.best is not None else None)
        if start is None or len(problem.schemes) < 2:
            continue
        searched = set(problem.space.names if problem.searched is None else problem.searched)
        subs = []
        for i, (s, names) in enumerate(own(problem.space, problem.schemes).items()):
            names = tuple(x for x in names if x in searched)
            if not names or s not in per:
                continue
            cand = own_candidates(problem.space, start, names, n, seed + 500 + i)
            owned = _names_of(problem.space, names)
            sub = replace(per[s].problem, name=f"own:{per[s].problem.name}:{problem.name}-{tag}", searched=names,
                          fixed={key: v for key, v in start.items() if key not in owned})
            st = search.open_study(store, sub, "fixed", seed + 500 + i, resume, enqueue=cand, with_reference=False)
            subs.append((s, owned, st))
            pairs.append((st, sub))
            counts.append(len(cand))
        jobs.append((outcome, dict(start), subs))
    if pairs:
        # a candidate is one run where a shared trial is one per scheme: as many runs per call as a shared batch
        runs = max(len(o.problem.schemes) for o in outcomes)
        search.run_studies(pairs, evaluate, trials=counts, budget_s=None, batch=batch * runs, bar=bar)
    pairs, owners = [], []
    for outcome, start, subs in jobs:
        point = dict(start)
        for s, owned, st in subs:
            per[s].studies.append(st)
            done = [t for t in st.get_trials(deepcopy=False) if t.state.name == "COMPLETE" and t.value is not None]
            if done:
                best = min(done, key=lambda t: (t.value, t.number))
                point.update({key: v for key, v in best.params.items() if key in owned})
        sub = replace(outcome.problem, name=f"own:{outcome.problem.name}:{tag}")
        pairs.append((search.open_study(store, sub, "fixed", seed + 500, resume, enqueue=[point],
                                        with_reference=False), sub))
        owners.append(outcome)
    if pairs:
        search.run_studies(pairs, evaluate, trials=1, budget_s=None, batch=batch, bar=bar)
        for (st, _), outcome in zip(pairs, owners, strict=True):
            outcome.studies.append(st)


#: the name suffix of the reference line's problem (:func:`reference_line`)
LINE = "line"


def reference_line(store, main: Outcome, per: Mapping[str, Outcome], evaluate, *, n: int, seed: int, resume: bool,
                   batch: int, bar=None) -> Outcome | None:
    """The start of the reference line: a second shared outcome (its problem ``<shared>:line``, so its studies
    are the shared study's in the journal) whose first point is the reference (the shared TPE study's first
    trial) with each scheme's own settings fitted alone (:func:`own_stage`). One least-squares chain, the blocks of
    the shared settings, :data:`LINE_CYCLES` cycles and one sparse chain refine it beside the TPE's best, in
    lockstep (:func:`staged`), its cycles with :func:`own_stage` between polish and least squares; its studies then
    join the shared outcome. The reference is the same point
    for every seed, and the printed table's odd row (HOSM+FTSM an order of magnitude above the others)
    lies a few discrete settings from it (literal E9, a2 in its window, a round horizon), which the TPE's best
    reaches or not depending on the seed (seed 1: D = 1.02 without the line)."""
    ref = _reference_trial(main)
    if ref is None:
        return None
    line = Outcome(replace(main.problem, name=f"{main.problem.name}:{LINE}"), [])
    own_stage(store, [line], per, evaluate, n=n, seed=seed, resume=resume, batch=batch, bar=bar, tag="r",
              starts=[ref.params])
    return line if line.best is not None else None


def per_scheme_problems(shared: Problem) -> list[Problem]:
    """Stage 1's problems: each scheme of ``shared`` alone, on the settings that move it, the rest at the
    reference."""
    reference = shared.space.reference(shared.base)
    out = []
    for s in shared.schemes:
        names = relevant(shared.space, s)
        out.append(replace(shared, name=f"{search.PER_SCHEME}{s}", schemes=(s,), searched=names,
                           fixed={k: v for k, v in reference.items() if k not in _names_of(shared.space, names)}))
    return out


def reload(store, shared: Problem) -> list[Outcome]:
    """The outcomes of a finished staged search, from its journal (``--resume --trials 0``): every study
    of each problem (its TPE study, then its blocks, polish and refinements, in the order they were
    created)."""
    optuna = search._optuna()
    names = [s.study_name for s in optuna.get_all_study_summaries(store)]
    out = []
    for p in [shared, *per_scheme_problems(shared)]:
        mine = [n for n in names if n == p.name or any(n.startswith(f"{k}:{p.name}:") for k in
                                                        ("block", "polish", "refine", "lsq", "own"))]
        if p.name not in mine:
            raise search.StudyError(f"--resume: the journal holds no study {p.name!r}")
        mine.remove(p.name)
        studies = [optuna.load_study(study_name=n, storage=store) for n in [p.name, *mine]]
        out.append(Outcome(p, studies))
    return out


def staged(store, shared: Problem, evaluate, budget: Budget, *, sampler: str, seed: int, resume: bool, batch: int,
           bar=None, budget_s: float | None = None) -> list[Outcome]:
    """The stages for ``shared``'s schemes: the shared :class:`Outcome` first, then one per scheme alone.
    With ``budget_s`` (seconds), the two TPE stages (per scheme, shared) get half of it each instead of
    trial counts; the other stages are bounded by their own counts (:class:`Budget`)."""
    if resume and budget.tpe == 0 and budget_s is None:
        return reload(store, shared)
    half = None if budget_s is None else budget_s / 2
    reference = shared.space.reference(shared.base)
    per_problems = per_scheme_problems(shared)
    kw = dict(seed=seed, resume=resume, batch=batch, bar=bar)
    blocks_n = max(batch, budget.tpe // BLOCK_SHARE)
    per = tpe_stage(store, per_problems, evaluate, budget, sampler=sampler, budget_s=half, **kw)
    lsq_stage(store, per, evaluate, **kw)
    block_stage(store, per, evaluate, trials=blocks_n, schemes=shared.schemes, **kw)
    cycles(store, per, evaluate, **kw)
    bests = {o.problem.schemes[0]: dict(o.best.params) for o in per if o.best is not None}
    combos = combinations(shared.space, reference, bests) if len(bests) > 1 else []
    (main,) = tpe_stage(store, [shared], evaluate, budget, sampler=sampler, enqueue=combos, budget_s=half, **kw)
    per_by = {o.problem.schemes[0]: o for o in per}
    n_own = max(8, round(budget.tpe * OWN_SHARE))
    line = reference_line(store, main, per_by, evaluate, n=n_own, **kw)
    outs = [main] + ([line] if line is not None else [])
    lines = frozenset(o.problem.name for o in outs[1:])
    lsq_stage(store, outs, evaluate, **kw)  # the line: one chain, from its own-settings fit
    block_stage(store, outs, evaluate, trials=blocks_n, schemes=shared.schemes, shared_only=lines, **kw)
    cycles(store, outs, evaluate, own_fit=OwnFit(per_by, n_own, lines, LINE_CYCLES), **kw)
    before = [o.best.value for o in outs]
    sparse_stage(store, outs, evaluate, **kw)  # the line: one chain, from its best point
    moved = [o for o, b in zip(outs, before, strict=True) if o.best.value < (1.0 - GAIN) * b]
    if moved:  # a sparse step moved the point: its discrete choices again
        cycles(store, moved, evaluate, n=1, tag="s", **{**kw, "seed": seed + 1000})
    if line is not None:  # the line's studies are the shared study's (their names say which line)
        main.studies.extend(line.studies)
    # resumed, a stage may open fewer studies than the run before did (a polish that stops a round earlier):
    # every study in the journal is part of the search
    return reload(store, shared) if resume else [main, *per]


def total_trials(budget: Budget, shared: Problem) -> int:
    """Trials the stages add, estimated for a progress bar: TPE, blocks, polish (four rounds of the reference
    point's neighbours), the reference line's own-settings fits and least squares (the first chains and one per
    cycle, :data:`study.explain.lsq.ITERATIONS` iterations over half the continuous settings) for the shared study
    (both lines) and each scheme."""
    space = shared.space
    ref = space.reference(shared.base)
    polish = 4 * (len(neighbours(space, ref)) + sum(
        len(neighbours(space, ref, relevant(space, s))) for s in shared.schemes))
    per_block = max(16, budget.tpe // BLOCK_SHARE)
    n_blocks = len(blocks(space, shared.schemes)) + sum(
        len(blocks(space, shared.schemes, relevant(space, s))) for s in shared.schemes)
    cont = sum(1 for p in space.params if p.kind in ("float", "log-float"))
    shared_polish = 2 * LINE_CYCLES * len(neighbours(space, ref))
    shared_blocks = len(blocks(space, shared.schemes))
    chains = (LSQ_READINGS + 1 + CYCLES) * (len(shared.schemes) + 1) + LINE_CYCLES + 4  # + the line's, the sparse
    # the reference line (stage 7): the shared polish and blocks once more, and its own-settings fits
    n_own = max(8, round(budget.tpe * OWN_SHARE))
    own_fits = (1 + LINE_CYCLES) * n_own * sum(1 for ns in own(space, shared.schemes).values() if ns)
    return ((len(shared.schemes) + 1) * budget.tpe + polish + shared_polish + per_block * (n_blocks + shared_blocks)
            + own_fits + chains * lsq.ITERATIONS * (cont // 2 + len(lsq.DAMPING)))
