"""TPE's acquisition, l(x) / g(x) of the two Parzen estimators, computed in fused loops (issue 24).

To sample one trial, optuna's multivariate TPE draws 24 candidates from the estimator of the good
trials and scores each by its log density under both estimators. Under the estimator of the other
trials (one kernel per trial: about 2000 at the end of a 2000-trial search, 57 dimensions in the
joint search) optuna's ``_MixtureOfProductDistribution.log_pdf`` makes about a dozen numpy passes
over a candidates x kernels x dimensions array, and for each categorical a gather and a log of
candidates x kernels: 46 ms of the 83 a trial took at 2000 trials (a study of 2000 random trials of the
joint space, Dec 24; 11 ms here, for the same numbers). A 2000-trial joint search took 200 s and 260
CPU-s against 240 s and 322 CPU-s before (one run each, the same outputs byte for byte).

:func:`log_pdf` computes the same numbers:

- each categorical's log weights once per kernel and choice (instead of once per candidate and
  kernel), and their sum over the categoricals in one loop (:func:`_add_categorical`), in optuna's
  order (a discrete numerical parameter between two categoricals is added between them, by optuna's
  own expressions);
- the continuous parameters' truncated-normal log densities in one loop (:func:`_trunc_norm_terms`),
  each the same IEEE operations, in the same order, as ``_truncnorm.logpdf``'s numpy expressions; their
  normalising mass and log scale by optuna's own functions (per kernel and dimension, as optuna);
- the sums over dimensions and kernels by numpy itself, on arrays of the same shape and values.

So the scores are optuna's to the bit (tested against ``_ParzenEstimator.log_pdf`` on estimators of
every parameter kind), but for the sign bit of a NaN score (a kernel of zero width: nothing reads that
bit, and the compiler may fold a negation into the division that follows it, which keeps a NaN's sign).
The loops mirror one optuna version's code: :func:`supported` checks that the installed optuna's
functions are that code (a hash of their source), and the sampler falls back to optuna's own
``log_pdf`` otherwise.
"""

from __future__ import annotations

import hashlib
import inspect
import math

import numpy as np

from softsmc._jit import JIT_DISABLED, kernel

#: sha256 (first 16 hex digits) of the sources this module mirrors or relies on, optuna 5.1.0's
#: ``TPESampler._compute_acquisition_func``, ``_ParzenEstimator.log_pdf`` and ``_transform``,
#: ``_MixtureOfProductDistribution.log_pdf``, ``_truncnorm.logpdf`` and ``_truncnorm._norm_logpdf``
MIRRORED = "fd89a3cc2976db39"

_supported: bool | None = None


def _fingerprint() -> str:
    from optuna.samplers import TPESampler
    from optuna.samplers._tpe import _truncnorm
    from optuna.samplers._tpe.parzen_estimator import _ParzenEstimator
    from optuna.samplers._tpe.probability_distributions import _MixtureOfProductDistribution

    h = hashlib.sha256()
    for fn in (TPESampler._compute_acquisition_func, _ParzenEstimator.log_pdf, _ParzenEstimator._transform,
               _MixtureOfProductDistribution.log_pdf, _truncnorm.logpdf, _truncnorm._norm_logpdf):
        h.update(inspect.getsource(fn).encode())
    return h.hexdigest()[:16]


def supported() -> bool:
    """Whether the installed optuna's log density is the code :func:`log_pdf` mirrors (and the loops are
    compiled: under ``NUMBA_DISABLE_JIT`` optuna's numpy code is the faster)."""
    global _supported
    if JIT_DISABLED:
        return False
    if _supported is None:
        try:
            _supported = _fingerprint() == MIRRORED
        except (ImportError, AttributeError, OSError, TypeError):
            _supported = False
    return _supported


@kernel
def _add_categorical(wlp, logw, choice):
    """``wlp[n, k] += logw[k, t, choice[n, t]]`` for t in order: the log weight of candidate n's choice
    of categorical t under kernel k, added one categorical after the other (optuna's order)."""
    n_x, n_k = wlp.shape
    n_t = logw.shape[1]
    for k in range(n_k):
        for i in range(n_x):
            acc = wlp[i, k]
            for t in range(n_t):
                acc += logw[k, t, choice[i, t]]
            wlp[i, k] = acc


@kernel
def _trunc_norm_terms(x, mu, sigma, a, b, log_mass, log_scale, log_c, out):
    """``out[n, k, d]``: the log density of candidate n's coordinate d under kernel k's truncated normal,
    as ``_truncnorm.logpdf``: z = (x - mu) / sigma; -(z^2) / 2 - log sqrt(2 pi) - log mass - log sigma;
    NaN where a = b, -inf outside [a, b] (a and b in units of sigma)."""
    n_x, n_d = x.shape
    n_k = mu.shape[0]
    for i in range(n_x):
        for k in range(n_k):
            for d in range(n_d):
                z = (x[i, d] - mu[k, d]) / sigma[k, d]
                v = -(z * z) / 2.0 - log_c - log_mass[k, d] - log_scale[k, d]
                if a[k, d] == b[k, d]:
                    v = math.nan
                elif z < a[k, d] or z > b[k, d]:
                    v = -math.inf
                out[i, k, d] = v


def _flush(wlp: np.ndarray, x: np.ndarray, cats: list) -> None:
    """Add the categoricals ``cats`` (index, distribution) to ``wlp``, in their order, and empty ``cats`` (the
    caller collects the next run of categoricals in it)."""
    if not cats:
        return
    n_c = max(d.weights.shape[1] for _, d in cats)
    w = np.ones((wlp.shape[1], len(cats), n_c))  # log 1 = 0 in the columns past a categorical's choices
    for t, (_, d) in enumerate(cats):
        w[:, t, :d.weights.shape[1]] = d.weights
    logw = np.log(w)  # elementwise, so each value is log(weight) as optuna computes it
    choice = np.ascontiguousarray(x[:, [i for i, _ in cats]].astype(np.int64))
    _add_categorical(wlp, logw, choice)
    cats.clear()


def mixture_log_pdf(mixture, x: np.ndarray) -> np.ndarray:
    """``mixture.log_pdf(x)`` (optuna's ``_MixtureOfProductDistribution``) for the candidates ``x``
    (candidates x dimensions, the estimator's internal representation)."""
    from optuna.samplers._tpe import _truncnorm
    from optuna.samplers._tpe.probability_distributions import (
        _BatchedCategoricalDistributions,
        _log_gauss_mass_unique,
        _unique_inverse_2d,
    )

    x = np.asarray(x, dtype=np.float64)
    wlp = np.zeros((len(x), len(mixture.weights)), dtype=np.float64)
    cats: list = []
    cont, x_cont, lows, highs = [], [], [], []
    for i, d in enumerate(mixture.distributions):
        if isinstance(d, _BatchedCategoricalDistributions):
            cats.append((i, d))
            continue
        is_log = d.is_log
        if (step := d.step) == 0.0:
            cont.append(d)
            x_cont.append(np.log(x[:, i]) if is_log else x[:, i])
            lows.append(d.adapted_low)
            highs.append(d.adapted_high)
        else:  # a discrete numerical parameter: optuna's expressions, in its place among the categoricals
            _flush(wlp, x, cats)
            xi_uniq, xi_inv = np.unique(x[:, i], return_inverse=True)
            mu_uniq, sigma_uniq, mu_sigma_inv = _unique_inverse_2d(d.mu, d.sigma)
            left = np.log(xi_uniq - step / 2) if is_log else (xi_uniq - step / 2)
            right = np.log(xi_uniq + step / 2) if is_log else (xi_uniq + step / 2)
            wlp += _log_gauss_mass_unique((left[:, np.newaxis] - mu_uniq) / sigma_uniq,
                                          (right[:, np.newaxis] - mu_uniq) / sigma_uniq)[np.ix_(xi_inv, mu_sigma_inv)]
            wlp -= _truncnorm._log_gauss_mass((d.adapted_low - mu_uniq) / sigma_uniq,
                                              (d.adapted_high - mu_uniq) / sigma_uniq)[mu_sigma_inv]
    _flush(wlp, x, cats)
    if x_cont:
        # the arrays as optuna lays them out (kernels x dimensions, transposed views), so that every numpy
        # function gets the same layout as in optuna's code; the loop reads contiguous copies
        mus = np.asarray([d.mu for d in cont]).T
        sigmas = np.asarray([d.sigma for d in cont]).T
        a = (np.asarray(lows) - mus) / sigmas
        b = (np.asarray(highs) - mus) / sigmas
        log_mass = np.ascontiguousarray(_truncnorm._log_gauss_mass(a, b))
        log_scale = np.ascontiguousarray(np.log(sigmas))
        mus, sigmas = np.ascontiguousarray(mus), np.ascontiguousarray(sigmas)
        a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
        terms = np.empty((len(x), mus.shape[0], mus.shape[1]))
        _trunc_norm_terms(np.ascontiguousarray(np.asarray(x_cont).T), mus, sigmas, a, b, log_mass, log_scale,
                          _truncnorm._norm_pdf_logC, terms)
        wlp += terms.sum(axis=-1)
    wlp += np.log(mixture.weights[np.newaxis])
    max_ = wlp.max(axis=1)
    max_[np.isneginf(max_)] = 0
    with np.errstate(divide="ignore"):
        return np.log(np.exp(wlp - max_[:, None]).sum(axis=1)) + max_


def log_pdf(estimator, samples: dict[str, np.ndarray]) -> np.ndarray:
    """``estimator.log_pdf(samples)`` for an optuna ``_ParzenEstimator``, through :func:`mixture_log_pdf`."""
    return mixture_log_pdf(estimator._mixture_distribution, estimator._transform(samples))
