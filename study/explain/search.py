"""The Optuna search of ``python -m study explain``: ask a batch, evaluate all its runs at once, tell.

The study lives in a journal file (``optuna.journal`` in the output folder,
:class:`optuna.storages.JournalStorage` on a file backend): ``--resume`` reopens it and adds trials
to the same study, and any process that opens the file (``optuna.load_study``) shares it. One
configuration is shared by the five schemes (the paper ran one setup): a trial is five runs. Trials
are asked ``batch`` at a time and all their runs go to the evaluator in one call
(:func:`softsmc.batch.evaluate`, whose batched loop advances them as lanes), then told.

A new study's first trial is the base (reference) reading, as far as the space holds it
(:meth:`study.explain.space.Space.reference`), so the best reading is never worse than it.

Determinism: the sampler is seeded (TPE, or CMA-ES with the ``cmaes`` package), the batch size does
not depend on the worker count and the evaluator returns rows in the order given, so the same seed
gives the same trials whatever ``--workers`` is. On ``--resume`` the sampler's seed is offset by the
number of trials already in the study, so the random start-up draws are not replayed.
"""

from __future__ import annotations

import json
import math
import os
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from study.common.io import StudyError
from study.explain import objective
from study.explain.space import Space
from study.simulation.config import StudyConfig

JOURNAL = "optuna.journal"
SAMPLERS = ("tpe", "cmaes")
#: the name of the shared study (all schemes) and the prefix of the per-scheme ones
SHARED = "shared"
PER_SCHEME = "per-scheme:"

Evaluator = Callable[[Sequence], pd.DataFrame]


@dataclass(frozen=True)
class Problem:
    """What one Optuna study fits.

    Attributes
    ----------
    name : the study name in the journal (``shared`` or ``per-scheme:<scheme>``).
    schemes : the schemes whose numbers are fitted with one configuration.
    targets : the fitted columns (:data:`study.explain.objective.TARGETS`).
    paper : the printed values.
    space : the search space (the whole of it: a point is turned into a configuration by it).
    base : the base configuration (the space's ``fixed`` overrides applied).
    searched : the names of the parameters this study samples (None: all of them).
    fixed : the values of the parameters it does not sample (a point of the space, as a trial's
        parameters); a parameter in neither stays at the base configuration.
    """

    name: str
    schemes: tuple[str, ...]
    targets: tuple[str, ...]
    paper: objective.Paper
    space: Space
    base: StudyConfig
    searched: tuple[str, ...] | None = None
    fixed: Mapping[str, object] = field(default_factory=dict)

    @property
    def sampled(self) -> Space:
        """The part of the space this study samples."""
        return self.space if self.searched is None else self.space.subspace(self.searched)

    def point(self, params: Mapping[str, object]) -> dict:
        """The whole point of a trial of this study: its parameters over the fixed ones."""
        return {**self.fixed, **params}


def _optuna():
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    return optuna


def _journal_backend_class():
    from optuna.storages.journal import BaseJournalBackend

    class AppendJournal(BaseJournalBackend):
        """optuna's journal file format (one JSON log per line), appended without an fsync per log.

        optuna's own ``JournalFileBackend`` takes a lock file and calls fsync for every log it appends,
        and a trial appends about 60 (one per parameter): a sixth of ``explain``'s time went to it on
        this machine. Here each append is one ``write`` of whole lines to the file opened with
        ``O_APPEND``, which a local file system applies as a unit, so processes sharing the journal do
        not interleave their lines; a process killed between trials loses nothing (the data is in the
        operating system's hands); only a crash of the machine itself can lose the last logs, which
        ``--resume`` then simply runs again. A reader stops before a line still being written. The file
        opens with optuna's ``JournalFileBackend`` too (tested)."""

        def __init__(self, path: str) -> None:
            self._path = path
            self._fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            # read through one descriptor kept open: optuna reads the journal about 110 times a trial, and an
            # up-to-date read that opened the file took 12.8-18 us against 2.5-3.9 us (a 2000-trial journal, issue 24)
            self._rfd = os.open(path, os.O_RDONLY)
            self._offsets = [0]  # byte offset of log i, as far as read

        def read_logs(self, log_number_from: int) -> list[dict]:
            n = min(log_number_from, len(self._offsets) - 1)
            start = self._offsets[n]
            size = os.fstat(self._rfd).st_size
            data = os.pread(self._rfd, size - start, start) if size > start else b""
            out = []
            pos = 0
            while (end := data.find(b"\n", pos)) >= 0:  # a line without its newline is being written: next time
                if n + 1 == len(self._offsets):
                    self._offsets.append(start + end + 1)
                if n >= log_number_from:
                    out.append(json.loads(data[pos:end + 1]))
                pos = end + 1
                n += 1
            return out

        def append_logs(self, logs: list[dict]) -> None:
            data = "".join(json.dumps(log, separators=(",", ":")) + "\n" for log in logs).encode()
            while data:
                data = data[os.write(self._fd, data):]

        def __del__(self, _close=os.close) -> None:  # os itself may be gone at interpreter exit
            for name in ("_fd", "_rfd"):
                fd = getattr(self, name, None)
                setattr(self, name, None)
                if fd is not None:
                    _close(fd)

    return AppendJournal


def storage(path: Path):
    """The journal storage of ``path`` (created if missing): optuna's journal format, appended without
    an fsync per log (see the backend's docstring)."""
    optuna = _optuna()
    return optuna.storages.JournalStorage(_journal_backend_class()(str(path)))


class _Converted:
    """The finished trials' parameters in the Parzen estimators' representation, one search space's: each
    parameter's values as one array, in the order the trials were first converted (:meth:`add`), so that
    the observations of any set of trials are these arrays indexed by the trials' positions (:meth:`columns`).

    An array's dtype is what ``np.asarray`` gives its values (float64 for floats and integers, which optuna
    converts to floats; int64 for a categorical's choice index). A parameter whose values are of more than one
    Python type (none is, in this optuna) is built from the values themselves, as optuna builds it."""

    def __init__(self, n: int) -> None:
        self.at: dict[int, int | None] = {}  # trial number -> position (None: a trial without every parameter)
        self.values: list[list] = [[] for _ in range(n)]
        self.types: list[set] = [set() for _ in range(n)]
        self._arrays: list[np.ndarray] | None = None

    def add(self, number: int, row: tuple | None) -> int | None:
        """Keep trial ``number``'s converted parameters (None: it lacks some); returns its position."""
        if row is None:
            self.at[number] = None
            return None
        at = self.at[number] = len(self.values[0]) if self.values else 0
        for vals, types, v in zip(self.values, self.types, row, strict=True):
            vals.append(v)
            types.add(type(v))
        self._arrays = None
        return at

    def columns(self, names: tuple, rows: list[int], fresh: list[tuple]) -> dict[str, np.ndarray]:
        """``{name: values}`` of the trials at positions ``rows`` (in that order), -(k + 1) meaning ``fresh[k]``."""
        if not names:
            return {}
        if not rows:
            return {n: np.asarray(()) for n in names}
        if self._arrays is None:
            self._arrays = [np.asarray(v) for v in self.values]
        index = np.asarray([r if r >= 0 else len(self.values[0]) - 1 - r for r in rows], dtype=np.intp)
        out = {}
        for i, name in enumerate(names):
            extra = [row[i] for row in fresh]
            types = self.types[i] | {type(v) for v in extra}
            if len(types) > 1 or not self.values[i]:  # as optuna builds it: from the values in order
                pool = self.values[i] + extra
                out[name] = np.asarray([pool[k] for k in index])
            elif extra:
                out[name] = np.concatenate([self._arrays[i], np.asarray(extra)])[index]
            else:
                out[name] = self._arrays[i][index]
        return out


def _batch_tpe_class():
    """optuna's TPESampler, converting each finished trial's parameters once (if this optuna's sampler
    converts them as 5.x does; else the sampler itself)."""
    import inspect

    optuna = _optuna()
    base = optuna.samplers.TPESampler
    convert = getattr(base, "_get_internal_repr", None)
    if convert is None or list(inspect.signature(convert).parameters) != ["self", "trials", "search_space", "study"]:
        return base

    class BatchTPESampler(base):
        """TPE that converts a finished trial's parameters to the estimators' representation once.

        To sample one trial, TPE fits two Parzen estimators to the trials so far, and builds their
        observations by converting every trial's parameters again, a Python loop over trials x
        parameters: at 2000 trials x 37 parameters that was half of the sampler's time (about 40 of
        80 ms a trial). A finished trial's parameters never change, so their conversion is kept per
        trial and search space (:class:`_Converted`: one array per parameter), and an ask's
        observations are those arrays indexed by its trials; running trials (the batch's earlier
        ones, which TPE counts among the bad) are converted afresh. The observations, and so the
        samples, are the same to the bit (tested against TPESampler).

        The candidates' scores under the two estimators are computed in fused loops
        (:mod:`study.explain.parzen`: 46 of the 83 ms a trial took at 2000 trials were optuna's numpy
        passes), optuna's numbers to the bit, when the installed optuna is the code those loops mirror."""

        def __init__(self, *args, **kwargs) -> None:
            super().__init__(*args, **kwargs)
            self._converted: dict[tuple, _Converted] = {}

        def _convert(self, trial, study, names, dists, search_space) -> tuple | None:
            params = self._get_params(trial, study)
            if not search_space.keys() <= params.keys():
                return None
            return tuple(d.to_internal_repr(params[n]) for n, d in zip(names, dists, strict=True))

        def _get_internal_repr(self, trials, search_space, study):
            names, dists = tuple(search_space), tuple(search_space.values())
            key = (study._study_id, tuple(search_space.items()))
            memo = self._converted.get(key)
            if memo is None:
                if len(self._converted) >= 64:
                    self._converted.clear()
                memo = self._converted[key] = _Converted(len(names))
            rows: list[int] = []  # per trial kept: its position in memo, or -(k + 1) for fresh[k]
            fresh: list[tuple] = []
            for trial in trials:
                if trial.state.is_finished():
                    at = memo.at.get(trial.number, False)
                    if at is False:
                        at = memo.add(trial.number, self._convert(trial, study, names, dists, search_space))
                    if at is not None:
                        rows.append(at)
                else:
                    row = self._convert(trial, study, names, dists, search_space)
                    if row is not None:
                        fresh.append(row)
                        rows.append(-len(fresh))
            return memo.columns(names, rows, fresh)

        def _compute_acquisition_func(self, samples, mpe_below, mpe_above):
            """log l(x) - log g(x) of the candidates, by :func:`study.explain.parzen.log_pdf` (optuna's numbers,
            in fused loops) when it mirrors this optuna's code, else by optuna's."""
            from study.explain import parzen

            if not parzen.supported():
                return super()._compute_acquisition_func(samples, mpe_below, mpe_above)
            return parzen.log_pdf(mpe_below, samples) - parzen.log_pdf(mpe_above, samples)

    return BatchTPESampler


def make_sampler(name: str, seed: int):
    """A seeded sampler: ``tpe`` (multivariate TPE), ``cmaes`` (needs the ``cmaes`` package) or ``fixed``
    (draws nothing of its own: for studies of enqueued points)."""
    optuna = _optuna()
    if name == "fixed":  # a study of enqueued points only (polish, least squares): nothing is drawn
        return optuna.samplers.RandomSampler(seed=seed)
    if name == "tpe":
        return _batch_tpe_class()(seed=seed, multivariate=True, n_startup_trials=10)
    if name == "cmaes":
        try:
            import cmaes  # noqa: F401
        except ImportError:
            raise StudyError("--sampler cmaes needs the cmaes package (pip install cmaes); use --sampler tpe") \
                from None
        # categorical parameters are sampled independently (random): CMA-ES works on the continuous ones
        return optuna.samplers.CmaEsSampler(seed=seed, warn_independent_sampling=False,
                                            independent_sampler=optuna.samplers.TPESampler(seed=seed))
    raise StudyError(f"--sampler {name!r}: valid: {', '.join(SAMPLERS)}")


def open_study(store, problem: Problem, sampler_name: str, seed: int, resume: bool,
               enqueue: Sequence[Mapping[str, object]] = (), with_reference: bool = True):
    """Create the study of ``problem`` in ``store`` (or reopen it with ``resume``). A new study's first
    trial is the reference reading (unless not ``with_reference``), then the points ``enqueue``
    (restricted to what it samples)."""
    optuna = _optuna()
    existing = {s.study_name: s for s in optuna.get_all_study_summaries(store)} if resume else {}
    n_before = existing[problem.name].n_trials if problem.name in existing else 0
    study = optuna.create_study(study_name=problem.name, storage=store, direction="minimize",
                                sampler=make_sampler(sampler_name, seed + n_before),
                                load_if_exists=resume)
    names = set(problem.sampled.sampled_names)
    if not resume or problem.name not in existing:
        study.set_user_attr("schemes", list(problem.schemes))
        study.set_user_attr("targets", list(problem.targets))
        study.set_user_attr("fixed", json.dumps(dict(problem.fixed)))
        # the first trial is the reference reading itself: the best found is never worse than it
        if with_reference:
            ref = problem.space.reference(problem.base)
            study.enqueue_trial({k: v for k, v in ref.items() if k in names})
    elif list(study.user_attrs.get("targets", [])) != list(problem.targets):
        raise StudyError(f"--resume: the study {problem.name!r} fitted --targets "
                         f"{','.join(study.user_attrs.get('targets', []))}, not {','.join(problem.targets)}")
    for point in enqueue:
        study.enqueue_trial({k: v for k, v in point.items() if k in names})
    return study


def evaluate_points(problem: Problem, points: Sequence[dict], evaluate: Evaluator) -> list[dict]:
    """The value and fitted numbers of each point of the space, in one evaluator call.

    Returns one dict per point: ``value`` (the distance D), ``metrics`` (one row per scheme) and
    ``error`` (a configuration the library refuses: ``value`` is then the penalty).
    """
    return evaluate_many([(problem, points)], evaluate)[0]


def evaluate_many(items: Sequence[tuple[Problem, Sequence[dict]]], evaluate: Evaluator) -> list[list[dict]]:
    """:func:`evaluate_points` of several problems' points in one evaluator call (so that the batched
    loop sees all their runs as lanes at once); one list of results per item."""
    outs: list[list[dict]] = []
    runs, owner = [], []
    for k, (problem, points) in enumerate(items):
        out: list[dict] = []
        for i, values in enumerate(points):
            try:
                cfg = problem.space.config(values, problem.base)
            except StudyError as exc:
                out.append({"value": objective.PENALTY, "metrics": None, "error": str(exc)})
                continue
            out.append({"value": math.nan, "metrics": None, "error": ""})
            for s in problem.schemes:
                runs.append(cfg.batch_run(s))
                owner.append((k, i, s))
        outs.append(out)
    if runs:
        df = evaluate(runs)
        df.insert(0, "scheme", [s for _, _, s in owner])
        df.insert(0, "point", [i for _, i, _ in owner])
        df.insert(0, "item", [k for k, _, _ in owner])
        for (k, i), grp in df.groupby(["item", "point"], sort=False):
            problem = items[k][0]
            m = grp.drop(columns=["item", "point"]).reset_index(drop=True)
            outs[k][i]["metrics"] = m
            outs[k][i]["value"] = objective.distance(m, problem.paper, problem.targets)
    return outs


#: the physics of a run kept with every trial (issue 21): the columns of softsmc.batch.METRICS that say
#: whether a reading is a physical setup, as far as this version of the library computes them
PHYSICS = ("peak_pressure_kPa", "min_inertia_kgm2", "max_abs_q_rad", "negative_inertia_s", "max_control_rate_Nm_s")


def _attrs(res: dict, targets: Sequence[str]) -> dict:
    attrs = {"error": res["error"]}
    if res["metrics"] is not None:
        for _, row in res["metrics"].iterrows():
            attrs[f"diverged:{row['scheme']}"] = bool(row["diverged"])
            for t in (*targets, *(c for c in PHYSICS if c in row.index and c not in targets)):
                v = float(row[t])
                attrs[f"{t}:{row['scheme']}"] = v if math.isfinite(v) else None
    return attrs


def run_study(study, problem: Problem, evaluate: Evaluator, *, trials: int | None, budget_s: float | None,
              batch: int, bar=None) -> int:
    """Add trials to ``study``: ``trials`` of them, or as many batches as start within ``budget_s`` seconds.

    Returns the number of trials added. ``bar`` (a tqdm bar) is advanced per trial and shows the best value.
    """
    return run_studies([(study, problem)], evaluate, trials=trials, budget_s=budget_s, batch=batch, bar=bar)


def run_studies(pairs: Sequence[tuple[object, Problem]], evaluate: Evaluator, *, trials: int | Sequence[int] | None,
                budget_s: float | None, batch: int, bar=None) -> int:
    """:func:`run_study` for several studies in lockstep: each asks a batch, all their runs go to the
    evaluator in one call, each is told. ``trials`` is per study (one number, or one per study). Returns
    the number of rounds' trials added (the largest count)."""
    t0 = time.monotonic()
    done = 0
    wanted = None if trials is None else ([trials] * len(pairs) if isinstance(trials, int) else list(trials))
    while pairs:
        if wanted is not None and done >= max(wanted, default=0):
            break
        if budget_s is not None and time.monotonic() - t0 >= budget_s and done > 0:
            break
        ks = [batch if wanted is None else max(0, min(batch, w - done)) for w in (wanted or [0] * len(pairs))]
        asked = [[study.ask() for _ in range(k)] for (study, _), k in zip(pairs, ks, strict=True)]
        items = []
        for (_, problem), ts in zip(pairs, asked, strict=True):
            sampled = problem.sampled
            items.append((problem, [problem.point(sampled.suggest(t)) for t in ts]))
        results = evaluate_many(items, evaluate)
        for (study, problem), ts, res in zip(pairs, asked, results, strict=True):
            for t, r in zip(ts, res, strict=True):
                for key, v in _attrs(r, problem.targets).items():
                    t.set_user_attr(key, v)
                study.tell(t, r["value"])
        done += max(ks)
        if bar is not None:
            bar.update(sum(ks))
            best = min((v for v in (_best_value(study) for study, _ in pairs) if v is not None), default=math.nan)
            bar.set_postfix_str(f"{pairs[0][1].name if len(pairs) == 1 else f'{len(pairs)} studies'} best D = "
                                f"{best:.4g}")
    return done


def _best_value(study) -> float | None:
    try:
        return study.best_value
    except ValueError:  # no completed trial yet
        return None
