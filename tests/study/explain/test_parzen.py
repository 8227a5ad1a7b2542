"""The fused log density of TPE's Parzen estimators (study.explain.parzen) against optuna's own, bit for bit."""

import numpy as np
import pytest

optuna = pytest.importorskip("optuna")

from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution  # noqa: E402
from optuna.samplers._tpe.parzen_estimator import _ParzenEstimator, _ParzenEstimatorParameters  # noqa: E402

from study.explain import parzen, search  # noqa: E402

#: every parameter kind TPE has a kernel for, a discrete one between two categoricals and four categoricals in
#: a row (optuna adds the terms in the space's order, and the order of a sum of three or more changes its
#: rounding), a log-scaled integer
SPACE = {
    "x": FloatDistribution(-1.0, 2.0),
    "c1": CategoricalDistribution(["a", "b", "c"]),
    "n": IntDistribution(0, 9),
    "c2": CategoricalDistribution([1, 2.5]),
    "y": FloatDistribution(1e-4, 10.0, log=True),
    "m": IntDistribution(1, 64, log=True),
    "s": FloatDistribution(0.0, 1.0, step=0.125),
    "z": FloatDistribution(-3.0, -1.0),
    "c3": CategoricalDistribution(["p", "q", "r", "s"]),
    "c4": CategoricalDistribution([True, False, None]),
    "c5": CategoricalDistribution([0, 1]),
    "c6": CategoricalDistribution(["u", "v", "w"]),
}


def _observations(rng, n: int, space=SPACE) -> dict[str, np.ndarray]:
    out = {}
    for name, d in space.items():
        if isinstance(d, CategoricalDistribution):
            out[name] = rng.integers(len(d.choices), size=n).astype(np.float64)
        elif isinstance(d, IntDistribution):
            lo, hi = (np.log(d.low), np.log(d.high)) if d.log else (d.low, d.high)
            v = np.exp(rng.uniform(lo, hi, n)) if d.log else rng.uniform(lo, hi, n)
            out[name] = np.clip(np.round(v), d.low, d.high)
        elif d.step is not None:
            out[name] = d.low + d.step * rng.integers(round((d.high - d.low) / d.step) + 1, size=n)
        elif d.log:
            out[name] = np.exp(rng.uniform(np.log(d.low), np.log(d.high), n))
        else:
            out[name] = rng.uniform(d.low, d.high, n)
    return out


@pytest.mark.skipif(not parzen.supported(), reason="the installed optuna is not the code parzen mirrors")
@pytest.mark.parametrize("n_kernels", [0, 1, 7, 300])
@pytest.mark.parametrize("multivariate", [True, False])
def test_the_fused_log_density_is_optunas_to_the_bit(n_kernels, multivariate):
    """For estimators of every parameter kind, with and without the prior and magic clip, the log density of
    candidates drawn from them (and of candidates outside a range, at -inf) is optuna's, bit for bit."""
    rng = np.random.default_rng(n_kernels + 10 * multivariate)
    for prior_weight, clip, endpoints in ((1.0, True, False), (0.5, False, True)):
        params = _ParzenEstimatorParameters(prior_weight=prior_weight, consider_magic_clip=clip,
                                            consider_endpoints=endpoints, weights=lambda n: np.linspace(0.5, 1.0, n),
                                            multivariate=multivariate)  # fmt: skip
        est = _ParzenEstimator(_observations(rng, n_kernels), SPACE, params)
        samples = est.sample(np.random.RandomState(3), 24)
        samples["x"][:2] = (-1.0, 2.0)  # the range's ends
        samples["z"][2] = -1.0 + 1e-12
        ref = est.log_pdf(samples)
        got = parzen.log_pdf(est, samples)
        assert got.dtype == ref.dtype and got.shape == ref.shape == (24,)
        assert got.tobytes() == ref.tobytes(), np.abs(got - ref).max()
        # spaces of one kind only (no continuous, no categorical, only a discrete one)
        for names in (("c1",), ("c1", "c2", "c3", "c4", "c6"), ("x",), ("y", "z"), ("n",), ("s", "m")):
            sub = {k: SPACE[k] for k in names}
            est = _ParzenEstimator(_observations(rng, n_kernels, sub), sub, params)
            samples = est.sample(np.random.RandomState(4), 24)
            assert parzen.log_pdf(est, samples).tobytes() == est.log_pdf(samples).tobytes(), names
    # a kernel of zero width (one-value range): optuna's NaN, here too
    flat = {"v": FloatDistribution(1.0, 1.0), "c": CategoricalDistribution(["p", "q"])}
    est = _ParzenEstimator(_observations(rng, max(n_kernels, 1), flat), flat, params)
    samples = {"v": np.ones(5), "c": np.array([0.0, 1.0, 1.0, 0.0, 1.0])}
    with np.errstate(divide="ignore", invalid="ignore"):  # 0 / 0 and log 0, in optuna's code as in ours
        ref, got = est.log_pdf(samples), parzen.log_pdf(est, samples)
    assert np.isnan(ref).all() and np.isnan(got).all()  # a NaN's sign bit may differ (parzen's docstring)


def test_the_fused_log_density_checks_the_optuna_it_mirrors(monkeypatch):
    """The sampler takes the fused path only when optuna's log density is the code it mirrors (its source hash),
    and otherwise optuna's own: a changed fingerprint falls back, with the same samples."""
    if parzen.supported():
        assert parzen._fingerprint() == parzen.MIRRORED
    monkeypatch.setattr(parzen, "_supported", None)
    monkeypatch.setattr(parzen, "MIRRORED", "not-this-optuna")
    assert not parzen.supported()
    called = []
    monkeypatch.setattr(parzen, "log_pdf", lambda *a: called.append(a))
    study = optuna.create_study(sampler=search.make_sampler("tpe", 0))
    study.optimize(lambda t: t.suggest_float("x", 0.0, 1.0) ** 2, n_trials=14)
    assert not called and len(study.trials) == 14


def test_tpe_samples_the_same_trials_with_the_fused_log_density(monkeypatch):
    """A TPE study on a mixed space proposes the same trials with the fused log density as with optuna's."""
    if not parzen.supported():
        pytest.skip("the installed optuna is not the code parzen mirrors")

    def objective(t):
        x = t.suggest_float("x", -2.0, 2.0)
        c = t.suggest_categorical("c", ["a", "b", "c"])
        n = t.suggest_int("n", 1, 50, log=True)
        y = t.suggest_float("y", 1e-3, 1.0, log=True)
        return (x - 0.3) ** 2 + {"a": 0.0, "b": 0.5, "c": 1.0}[c] + abs(np.log(n / 7)) + y

    def run():
        study = optuna.create_study(sampler=search.make_sampler("tpe", 4))
        study.optimize(objective, n_trials=60)
        return [t.params for t in study.trials]

    fused = run()
    monkeypatch.setattr(parzen, "_supported", False)
    assert run() == fused
