"""What a finished ``explain`` study says: importances, spread of the best trials, distinct optima,
physical plausibility of the best reading. Every number is read from the Optuna study (the trials
that were run), never from the paper.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from study.explain.space import Space

#: two of the best trials are distinct optima if their RMS distance in unit positions exceeds this
DISTINCT = 0.3
#: a parameter is "well determined" when the best trials span less than this fraction of its range
DETERMINED = 0.25


def completed(study) -> list:
    """The completed trials of an Optuna study, or of every stage of a
    :class:`study.explain.stages.Outcome` (as points of the whole space). Read only: an Optuna study's
    are its stored trials, not deep copies (``study.trials`` copies every one: 6 s of a 2000-trial
    run's outputs, issue 24)."""
    trials = study.get_trials(deepcopy=False) if hasattr(study, "get_trials") else study.trials
    return [t for t in trials if t.state.name == "COMPLETE" and t.value is not None]


def best_trials(study, fraction: float = 0.1, minimum: int = 5) -> list:
    """The best ``fraction`` of the completed trials (at least ``minimum``), best first."""
    done = sorted(completed(study), key=lambda t: (t.value, t.number))
    return done[: max(minimum, int(math.ceil(fraction * len(done))))]


def importances(study, space: Space, seed: int = 0) -> pd.Series:
    """PED-ANOVA importance of each parameter for the objective (they sum to 1), largest first;
    empty if the study is too small or flat to compute them.

    PED-ANOVA (:class:`optuna.importance.PedAnovaImportanceEvaluator`) measures how much the
    distribution of a parameter among the best trials (top 10 %) differs from its distribution over
    all trials: the importance for *reaching good values*, which is the question here. It needs no
    scikit-learn (fANOVA would). ``seed`` is kept for evaluators that draw random numbers.
    """
    import optuna

    del seed
    if len(completed(study)) < 4:
        return pd.Series(dtype=float)
    try:
        ev = optuna.importance.PedAnovaImportanceEvaluator()
        names = [n for n in space.sampled_names if n in study.best_trial.params]
        imp = optuna.importance.get_param_importances(study, evaluator=ev, params=names)
    except (ValueError, RuntimeError, ZeroDivisionError):
        return pd.Series(dtype=float)
    return pd.Series(imp, dtype=float).sort_values(ascending=False)


def positions(trials: list, space: Space) -> np.ndarray:
    """Unit positions (0..1 in each range) of ``trials``: one row per trial, one column per parameter."""
    return np.array([[p.unit_position(p.value_of(t.params)) for p in space.params] for t in trials])


def spread(trials: list, space: Space) -> pd.DataFrame:
    """Per parameter over ``trials`` (the best ones): best value, min, max, the span as a fraction of
    the range (categorical: the number of distinct choices), and whether it is well determined."""
    rows = []
    for p in space.params:
        vals = [p.value_of(t.params) for t in trials]
        best = vals[0]
        if p.kind == "categorical":
            distinct = sorted(set(map(str, vals)))
            share = sum(v == best for v in vals) / len(vals)
            rows.append({"param": p.name, "best": best, "low": "", "high": "", "span": 1.0 - share,
                         "determined": share >= 1.0 - DETERMINED, "values": ", ".join(distinct)})
            continue
        pos = [p.unit_position(v) for v in vals]
        span = max(pos) - min(pos)
        rows.append({"param": p.name, "best": best, "low": min(vals), "high": max(vals), "span": span,
                     "determined": span < DETERMINED, "values": ""})
    return pd.DataFrame(rows)


def optima(trials: list, space: Space, weights: pd.Series | None = None) -> list[list]:
    """Group the best trials into distinct optima: greedy, best first, a trial joins the first group
    whose leader lies within :data:`DISTINCT` (RMS over parameters of the unit-position difference,
    weighted by importance when given; a differing categorical choice counts 1)."""
    if not trials:
        return []
    w = np.ones(len(space.params))
    if weights is not None and not weights.empty:
        w = np.array([float(weights.get(p.name, 0.0)) for p in space.params])
        w = w / w.sum() * len(w) if w.sum() > 0 else np.ones(len(space.params))
    pos = positions(trials, space)
    cat = np.array([p.kind == "categorical" for p in space.params])
    groups: list[list[int]] = []
    for i in range(len(trials)):
        for g in groups:
            d = np.abs(pos[i] - pos[g[0]])
            d[cat] = (d[cat] > 0).astype(float)
            if math.sqrt(float(np.mean(w * d**2))) <= DISTINCT:
                g.append(i)
                break
        else:
            groups.append([i])
    return [[trials[i] for i in g] for g in groups]


def plausibility(best_params: dict, space: Space, imp: pd.Series) -> pd.DataFrame:
    """Per parameter: the best value, its plausible range (from the space file), inside or not, importance."""
    rows = []
    for p in space.params:
        v = p.value_of(best_params)
        if p.kind == "categorical":
            rng = " / ".join(map(str, p.choices))
            pl = " / ".join(map(str, p.plausible)) if p.plausible else "any"
        else:
            rng = f"{p.low:g} .. {p.high:g}"
            pl = f"{p.plausible[0]:g} .. {p.plausible[1]:g}" if p.plausible else "any"
        rows.append({"param": p.name, "key": p.key, "best": v, "range": rng, "plausible": pl,
                     "inside": p.is_plausible(v), "importance": float(imp.get(p.name, math.nan)),
                     "source": p.source})
    return pd.DataFrame(rows)
