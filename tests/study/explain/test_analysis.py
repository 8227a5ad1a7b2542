"""study.explain.analysis: the trials it reads from a study."""

from __future__ import annotations

import optuna

from study.explain import analysis


class _NoCopies:
    """An optuna study whose ``trials`` (a deep copy of every trial) must not be read."""

    def __init__(self, study) -> None:
        self._study = study

    @property
    def trials(self):
        raise AssertionError("study.trials deep-copies every trial; completed() must not use it")

    def get_trials(self, deepcopy=True, states=None):
        assert deepcopy is False
        return self._study.get_trials(deepcopy=False, states=states)


def test_completed_reads_the_stored_trials_without_copying_them():
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=1))
    study.optimize(lambda t: t.suggest_float("x", -1.0, 1.0) ** 2, n_trials=6)
    failed = study.ask()
    study.tell(failed, state=optuna.trial.TrialState.FAIL)
    study.ask()  # running: not completed
    done = analysis.completed(_NoCopies(study))
    assert [t.number for t in done] == [t.number for t in study.trials if t.state.name == "COMPLETE"] == list(range(6))
    assert [t.value for t in done] == [t.value for t in study.trials[:6]]
    assert [t.number for t in analysis.best_trials(_NoCopies(study), minimum=2)][:2] == \
        [t.number for t in sorted(study.trials[:6], key=lambda t: t.value)][:2]
