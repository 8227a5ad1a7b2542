"""The least-squares stage of the staged search: Levenberg-Marquardt on the log ratios.

D² is the mean of the squared log ratios r_{s,c} (:mod:`study.explain.objective`), so fitting a table
is a nonlinear least-squares problem in the continuous settings, and where the runs depend smoothly on
them a Gauss-Newton step goes to the optimum in a few iterations where a sampler needs hundreds of
draws (a reading that moves five settings inside their ranges, planted and fed back, is the test case:
``data/configs/explain_planted.toml``). One **chain** holds one categorical reading fixed (every
categorical and every exact-value choice of its start point) and moves the continuous settings
(``float`` and ``log-float``, a mixture's only when it is on its range; ``int`` settings stay) in unit
coordinates u in [0, 1] (log scale for ``log-float``). Each iteration:

1. the Jacobian of r by forward differences, one point per setting (a step of :data:`STEP` of the
   range, backwards at the upper bound), evaluated together as one batch of lanes;
2. one damped Gauss-Newton (Marquardt) step per damping of :data:`DAMPING`,
   ``(JᵀJ + λ diag(JᵀJ) + ε I) δ = -Jᵀ r``, clipped to the box, all evaluated as one batch;
3. the best of them is taken if it lowers the chain's merit, else the chain stops (a local optimum of
   its reading, as far as a first-order model sees).

The model and the merit are the RMSE cells only (:func:`smooth`): a reaching time is the time of an
event and jumps where s grazes its band, so a difference quotient across it is no slope. The reaching
times still count in every trial's D, which is what the report ranks.

A **sparse** chain (``Chain.sparse``, the last stage of the shared search) adds to the candidates of
step 2 the same step restricted to a few settings (:func:`sparse_steps`: the supports of 1 to
:data:`SUPPORT` settings that the linear model ranks best, by a beam search over supports), and chooses
between all candidates, and takes a probe, by the whole D (reaching times included). There are more
settings than modelled cells, so the full step is one of many that fit the model and it moves every
setting a little; a reading that moves a few settings (a planted one, or the printed one if the paper
changed a few things) is one of the sparse steps, and the event times tell apart readings that fit the
RMSE cells alike. Measured (Dec 24): one sparse chain from the released reference fits the planted tame
table to D = 0.058 in five iterations, where a chain of the earlier stages stalls at 0.43 and one that
chooses by the RMSE cells alone ends at 0.21.

All chains of a stage run in lockstep (one evaluator call per step); every evaluated point is a trial
of an Optuna study of its own (``lsq:<problem>:<chain>``, enqueued points, a sampler that draws nothing),
so the report reads them as any other stage's.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from study.explain import objective, search
from study.explain.search import Problem
from study.explain.space import Param

#: iterations of each chain (at most; a chain that cannot lower D stops)
ITERATIONS = 6
#: forward-difference step, as a fraction of each range (of its log for log-float)
STEP = 1e-3
#: a modelled cell whose log ratio moves by more than this over one difference step jumps there (a run
#: that crosses into or out of a singular start, a divergence): its entry of the Jacobian is a
#: discontinuity, not a slope, and is left out of the linear model (zero)
JUMP = 0.5
#: the Marquardt dampings tried at each iteration (relative to diag(JᵀJ))
DAMPING = (1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0)
#: a sparse step's largest support (settings moved), its beam width, and the steps kept per support size
SUPPORT = 8
BEAM = 8
PER_SIZE = 2
#: the damping of a sparse step
SPARSE_DAMPING = 1e-3


def residuals(problem: Problem, attrs: Mapping[str, object], value: float) -> np.ndarray:
    """The log ratios r of a trial of ``problem`` from its user attributes (the fitted numbers
    :func:`study.explain.search.run_studies` keeps), in the order of :func:`objective.cells`; a point the
    library refused (``value`` the penalty, no numbers) is PENALTY in every cell."""
    out = []
    for s in problem.schemes:
        for t in problem.targets:
            p = problem.paper.values[s][t]
            if math.isnan(p) and t != objective.UNDEFINED_OK:
                continue
            if attrs.get("error"):
                out.append(objective.PENALTY)
                continue
            v = attrs.get(f"{t}:{s}")
            out.append(objective.log_ratio(math.nan if v is None else float(v), p,
                                           bool(attrs.get(f"diverged:{s}", False))))
    r = np.asarray(out, dtype=float)
    if not attrs.get("error") and r.size and not math.isclose(float(np.sqrt(np.mean(r**2))), value, rel_tol=1e-9,
                                                               abs_tol=1e-12):
        raise AssertionError(f"residuals of a trial disagree with its D = {value}")
    return r


def smooth(problem: Problem) -> np.ndarray:
    """Which cells of :func:`residuals` the linear model fits: the RMSE cells, continuous functionals of the
    trajectory. A reaching time is the time of an event (the first entry of s into its band) and jumps
    when s grazes the band's edge: it is left out of the model and of a chain's merit, unless the problem
    fits nothing else. Every trial's value is still the whole D, and the report takes the best of those."""
    mask = []
    for s in problem.schemes:
        for t in problem.targets:
            if math.isnan(problem.paper.values[s][t]) and t != objective.UNDEFINED_OK:
                continue
            mask.append(t != "reaching_time_s")
    mask = np.asarray(mask, dtype=bool)
    return mask if mask.any() else np.ones_like(mask)


def moved(problem: Problem, point: Mapping[str, object]) -> tuple[Param, ...]:
    """The settings a chain from ``point`` moves: the continuous parameters ``problem`` samples that
    ``point`` holds, a mixture's only when it is on its range."""
    out = []
    for p in problem.sampled.params:
        if p.kind not in ("float", "log-float") or p.name not in point:
            continue
        if p.exact and point.get(p.exact_name, Param.RANGE) != Param.RANGE:
            continue
        if p.high <= p.low or (p.kind == "log-float" and p.low <= 0):
            continue
        out.append(p)
    return tuple(out)


def to_unit(p: Param, v: float) -> float:
    return min(1.0, max(0.0, p.unit_position(float(v))))


def from_unit(p: Param, u: float) -> float:
    u = float(u)
    if u <= 0.0 or u >= 1.0:  # the bounds themselves, exactly
        return float(p.low if u <= 0.0 else p.high)
    if p.kind == "log-float":
        v = math.exp(math.log(p.low) + u * (math.log(p.high) - math.log(p.low)))
    else:
        v = p.low + u * (p.high - p.low)
    return min(float(p.high), max(float(p.low), v))


@dataclass
class Chain:
    """One Levenberg-Marquardt chain: its study, its settings, and the current point, r and D."""

    problem: Problem
    study: object
    params: tuple[Param, ...]
    point: dict
    r: np.ndarray
    value: float
    sparse: bool = False  # sparse steps among the candidates, the choice by the whole D (module doc)
    stopped: bool = False
    history: list = field(default_factory=list)
    mask: np.ndarray = field(init=False)  # the modelled cells (:func:`smooth`), fixed by the problem

    def __post_init__(self) -> None:
        self.mask = smooth(self.problem)

    def merit(self, r: np.ndarray) -> float:
        """What the chain lowers: the mean square of the modelled cells (:func:`smooth`)."""
        return float(np.mean(r[self.mask] ** 2))

    def score(self, r: np.ndarray, value: float) -> float:
        """What the chain chooses candidates by and lowers, for a point of log ratios ``r`` and D ``value``: the
        merit, or for a sparse chain D itself."""
        return value if self.sparse else self.merit(r)

    @property
    def u(self) -> np.ndarray:
        return np.array([to_unit(p, self.point[p.name]) for p in self.params])

    def at(self, u: np.ndarray) -> dict:
        out = dict(self.point)
        for p, x in zip(self.params, u, strict=True):
            out[p.name] = from_unit(p, x)
        return out


def _run(chains: Sequence[Chain], points: Sequence[Sequence[dict]], evaluate, batch: int, bar) -> list[list]:
    """Evaluate each chain's points as enqueued trials of its study, all in lockstep; per chain, the
    (point, r, D) of each."""
    pairs, counts = [], []
    for c, pts in zip(chains, points, strict=True):
        names = set(c.problem.sampled.sampled_names)
        for pt in pts:
            c.study.enqueue_trial({k: v for k, v in pt.items() if k in names})
        pairs.append((c.study, c.problem))
        counts.append(len(pts))
    search.run_studies(pairs, evaluate, trials=counts, budget_s=None, batch=max(batch, max(counts, default=1)),
                       bar=bar)
    out = []
    for c, pts in zip(chains, points, strict=True):
        done = [t for t in c.study.get_trials(deepcopy=False) if t.state.name == "COMPLETE"][-len(pts):] if pts else []
        out.append([(c.problem.point(t.params), residuals(c.problem, t.user_attrs, float(t.value)), float(t.value))
                    for t in done])
    return out


def _solve(J: np.ndarray, r: np.ndarray, lam: float) -> np.ndarray:
    """The Marquardt step ``(JᵀJ + λ diag(JᵀJ) + ε I) δ = -Jᵀ r`` (``J``'s columns: the settings moved)."""
    A = J.T @ J
    g = J.T @ r
    d = np.diag(A).copy()
    A = A + lam * np.diag(np.where(d > 0, d, 1.0)) + 1e-12 * np.eye(len(d))
    try:
        return -np.linalg.solve(A, g)
    except np.linalg.LinAlgError:
        return -np.linalg.lstsq(A, g, rcond=None)[0]


def step(c: Chain, J: np.ndarray, lam: float) -> np.ndarray:
    """The Marquardt step of damping ``lam`` from ``c``'s u, clipped to the unit box."""
    return np.clip(c.u + _solve(J[c.mask], c.r[c.mask], lam), 0.0, 1.0)


def sparse_steps(c: Chain, J: np.ndarray, *, support: int = SUPPORT, beam: int = BEAM, per_size: int = PER_SIZE,
                 lam: float = SPARSE_DAMPING) -> list[np.ndarray]:
    """Marquardt steps of ``c`` that move a few settings: for each support size k = 1 .. ``support`` (at most
    the modelled cells and the settings with a nonzero slope), the ``per_size`` supports whose clipped step
    leaves the smallest linear-model residual |r + J δ|², by a beam search (the ``beam`` best supports of
    size k - 1, each grown by every other setting). The new points u, the best support first per size."""
    Jm, r, u = J[c.mask], c.r[c.mask], c.u
    live = [j for j in range(Jm.shape[1]) if np.any(Jm[:, j] != 0.0)]

    def scored(sup: tuple[int, ...]) -> tuple[float, np.ndarray]:
        delta = np.zeros(len(u))
        delta[list(sup)] = _solve(Jm[:, list(sup)], r, lam)
        new = np.clip(u + delta, 0.0, 1.0)
        pred = r + Jm @ (new - u)
        return float(pred @ pred), new

    out, frontier = [], [()]
    for _ in range(min(support, len(live), len(r))):
        grown = {tuple(sorted((*sup, j))) for sup in frontier for j in live if j not in sup}
        ranked = sorted(((*scored(sup), sup) for sup in grown), key=lambda x: (x[0], x[2]))
        out += [new for _, new, _ in ranked[:per_size]]
        frontier = [sup for _, _, sup in ranked[:beam]]
    return out


def lsq_stage(chains: Sequence[Chain], evaluate, *, iterations: int = ITERATIONS, batch: int, bar=None) -> None:
    """Run ``chains`` (in lockstep) for ``iterations`` Levenberg-Marquardt iterations each (module doc)."""
    for _ in range(iterations):
        live = [c for c in chains if not c.stopped and c.params and c.merit(c.r) > 0]
        if not live:
            return
        # 1. the Jacobian, by forward differences
        probes, hs = [], []
        for c in live:
            u = c.u
            h = np.where(u + STEP <= 1.0, STEP, -STEP)
            hs.append(h)
            probes.append([c.at(u + h[j] * np.eye(len(u))[j]) for j in range(len(u))])
        res = _run(live, probes, evaluate, batch, bar)
        jacobians = []
        for c, h, rows in zip(live, hs, res, strict=True):
            dr = np.column_stack([r - c.r for r, _ in ((r, v) for _, r, v in rows)])
            J = np.where(np.abs(dr) > JUMP, 0.0, dr) / h
            jacobians.append(J)
            for pt, r, v in rows:  # a probe that happens to be better is taken at once
                if c.score(r, v) < c.score(c.r, c.value):
                    c.point, c.r, c.value = pt, r, v
        # 2. the damped steps (and a sparse chain's sparse ones)
        steps = [[c.at(x) for x in [step(c, J, lam) for lam in DAMPING] + (sparse_steps(c, J) if c.sparse else [])]
                 for c, J in zip(live, jacobians, strict=True)]
        res = _run(live, steps, evaluate, batch, bar)
        for c, rows in zip(live, res, strict=True):
            pt, r, v = min(rows, key=lambda row: c.score(row[1], row[2]))
            c.history.append(v)
            if c.score(r, v) < c.score(c.r, c.value):
                c.point, c.r, c.value = pt, r, v
            else:
                c.stopped = True


def release(problem: Problem, point: Mapping[str, object]) -> dict:
    """``point`` with every mixture that sits on an exact value inside its range moved onto the range at
    that same value: the same configuration (the same runs, the same D), but a chain from it can move
    the setting (the reference's z(0) = 1 or q(0) = 0, which a reading a little away from them needs)."""
    out = dict(point)
    for p in problem.sampled.params:
        if p.exact and p.kind in ("float", "log-float") and out.get(p.exact_name, Param.RANGE) != Param.RANGE:
            v = out[p.exact_name]
            if isinstance(v, int | float) and p.low <= v <= p.high:
                out[p.exact_name], out[p.name] = Param.RANGE, float(v)
    return out


def open_chain(store, problem: Problem, start, index: int, *, seed: int, resume: bool,
               released: bool = False, sparse: bool = False) -> Chain:
    """A chain of ``problem`` from the trial ``start`` (a :class:`study.explain.stages.TrialView`): its
    categorical reading and every setting it does not move fixed at ``start``'s point; with ``released``,
    from :func:`release` of it (its exact values free to move); ``sparse``: a sparse chain (module doc)."""
    point = release(problem, start.params) if released else dict(start.params)
    params = moved(problem, point)
    names = tuple(p.name for p in params)
    sub = replace(problem, name=f"lsq:{problem.name}:{index}", searched=names,
                  fixed={k: v for k, v in point.items() if k not in names})
    st = search.open_study(store, sub, "fixed", seed, resume, with_reference=False)
    r = residuals(problem, start.user_attrs, start.value)
    return Chain(sub, st, params, point, r, float(start.value), sparse=sparse)
