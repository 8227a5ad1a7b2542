"""The least-squares stage of the staged search (study.explain.lsq): unit coordinates, released exact values,
residuals equal to D, the Marquardt step on an analytic problem, and a planted continuous reading recovered."""

from __future__ import annotations

import math
import textwrap

import numpy as np
import optuna
import pytest

from softsmc import batch
from study.explain import lsq, objective, search, space, stages
from study.explain.space import Param
from study.simulation import config

SPACE = """
description = "lsq test space"
fixed = [{fixed}]
[params.z0]
key = "simulation.z0"
kind = "log-float"
low = 0.2
high = 5.0
exact = [1.0]
source = "test"
[params.amplitude]
key = "disturbance.amplitude"
kind = "float"
low = 0.0
high = 3.0
source = "test"
[params.E9]
key = "variants.E9"
kind = "categorical"
choices = ["reference", "literal"]
source = "test"
"""
FIXED = ["simulation.T=2.0", "refinement.T=0.2", "output.recording=false", "output.errata_effects=false",
         "output.ablations=false", 'schemes.run=["hosm-lsm", "proposed"]']
SCHEMES = ("hosm-lsm", "proposed")


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    d = tmp_path_factory.mktemp("lsq")
    p = d / "space.toml"
    p.write_text(textwrap.dedent(SPACE.format(fixed=", ".join(f"'{s}'" for s in FIXED))))
    base = config.load(sets=FIXED)
    return space.load(p, base), base


def _paper(cfg):
    m = batch.evaluate([cfg.batch_run(s) for s in SCHEMES])
    m.insert(0, "scheme", list(SCHEMES))
    return objective.Paper.from_frame(m)


def test_unit_coordinates_round_trip_in_log_for_log_floats(setup):
    sp, _ = setup
    z, a = sp["z0"], sp["amplitude"]
    assert lsq.to_unit(z, 1.0) == pytest.approx(math.log(1.0 / 0.2) / math.log(5.0 / 0.2))
    for p, v in ((z, 1.7), (a, 2.3)):
        assert lsq.from_unit(p, lsq.to_unit(p, v)) == pytest.approx(v, rel=1e-12)
    assert lsq.from_unit(z, 1.5) == 5.0 and lsq.from_unit(a, -0.5) == 0.0  # clipped to the range


def test_release_frees_an_exact_value_without_changing_the_configuration(setup):
    sp, base = setup
    prob = search.Problem("p", SCHEMES, ("rmse_angle_deg",), objective.Paper({}), sp, base)
    ref = sp.reference(base)
    assert ref["z0:exact"] == 1.0  # the base's z(0) = 1 is the exact choice
    free = lsq.release(prob, ref)
    assert free["z0:exact"] == Param.RANGE and free["z0"] == 1.0
    assert sp.sets(sp.values(free), base) == sp.sets(sp.values(ref), base)
    assert "z0" not in {p.name for p in lsq.moved(prob, {**ref, "z0": 3.0})}  # on its exact value: held
    assert {p.name for p in lsq.moved(prob, free)} == {"z0", "amplitude"}  # categoricals never move


def test_residuals_are_the_cells_whose_rms_is_D(setup):
    sp, base = setup
    truth = base.with_(sets=["simulation.z0=1.6", "disturbance.amplitude=2.0"])
    paper = _paper(truth)
    prob = search.Problem("shared", SCHEMES, objective.TARGETS, paper, sp, base)
    store = optuna.storages.InMemoryStorage()
    st = search.open_study(store, prob, "fixed", 0, False)
    search.run_studies([(st, prob)], batch.evaluate, trials=1, budget_s=None, batch=1)
    t = st.trials[0]
    r = lsq.residuals(prob, t.user_attrs, t.value)
    m = batch.evaluate([base.batch_run(s) for s in SCHEMES])
    m.insert(0, "scheme", list(SCHEMES))
    np.testing.assert_allclose(r, objective.cells(m, paper, objective.TARGETS)["log_ratio"], rtol=1e-12)
    assert math.sqrt(np.mean(r**2)) == pytest.approx(t.value, rel=1e-12)
    assert (lsq.residuals(prob, {"error": "refused"}, objective.PENALTY) == objective.PENALTY).all()
    # the reaching times are events, not modelled: the RMSE cells are
    assert list(lsq.smooth(prob)) == [True, True, False] * 2
    only = search.Problem("shared", SCHEMES, ("reaching_time_s",), paper, sp, base)
    assert lsq.smooth(only).all()


def test_a_marquardt_step_solves_a_linear_least_squares_problem(setup):
    """r(u) = A u - b: with a small damping one step lands on the least-squares solution (clipped to the box)."""
    sp, base = setup
    paper = objective.Paper({s: {"rmse_angle_deg": 1.0} for s in SCHEMES})  # two cells, both modelled
    prob = search.Problem("p", SCHEMES, ("rmse_angle_deg",), paper, sp, base)
    params = (sp["amplitude"], sp["z0"])
    A = np.array([[2.0, 0.5], [0.3, 1.0]])
    u_star = np.array([0.4, 0.7])
    b = A @ u_star
    point = {"amplitude": lsq.from_unit(params[0], 0.1), "z0": lsq.from_unit(params[1], 0.2), "z0:exact": "range"}
    c = lsq.Chain(prob, None, params, point, np.zeros(2), 1.0)
    c.r = A @ c.u - b
    np.testing.assert_allclose(lsq.step(c, A, 1e-9), u_star, atol=1e-6)
    far = lsq.step(c, A, 1e3)  # heavy damping: a short step the same way
    assert 0 < np.linalg.norm(far - c.u) < 0.01 and np.dot(far - c.u, u_star - c.u) > 0


def test_a_chain_from_the_released_reference_recovers_a_planted_continuous_reading(setup):
    """A table planted at z(0) = 1.6 and amplitude 2.0 (the reference: z(0) = 1 exactly, amplitude 1): a chain
    from the reference, its z(0) released, lowers D at every iteration to below a tenth of the reference's."""
    sp, base = setup
    paper = _paper(base.with_(sets=["simulation.z0=1.6", "disturbance.amplitude=2.0"]))
    prob = search.Problem("shared", SCHEMES, ("rmse_angle_deg", "rmse_velocity_deg_s"), paper, sp, base)
    store = optuna.storages.InMemoryStorage()
    st = search.open_study(store, prob, "fixed", 0, False)
    search.run_studies([(st, prob)], batch.evaluate, trials=1, budget_s=None, batch=1)
    start = stages.Outcome(prob, [st]).trials[0]
    chain = lsq.open_chain(store, prob, start, 0, seed=1, resume=False, released=True)
    lsq.lsq_stage([chain], batch.evaluate, iterations=4, batch=8)
    assert chain.history == sorted(chain.history, reverse=True)
    assert chain.value < 0.1 * start.value, (start.value, chain.history)
    assert chain.point["E9"] == start.params["E9"]  # the categorical reading is held
    trials = [t for t in chain.study.trials if t.value is not None]
    assert min(t.value for t in trials) == pytest.approx(chain.value)  # every point is a trial


def test_a_sparse_step_finds_the_reading_that_moves_one_setting(setup):
    """r(u) = J (u - u*) with u* one setting away from u and more settings than cells: the full Marquardt step
    is the minimum-norm fit and moves every setting; the best sparse step of size one lands on u*."""
    sp, base = setup
    paper = objective.Paper({s: {"rmse_angle_deg": 1.0} for s in SCHEMES})  # two modelled cells
    prob = search.Problem("p", SCHEMES, ("rmse_angle_deg",), paper, sp, base)
    a = Param(name="a2", key="gains.hosm-ftsm.a2", kind="float", low=0.0, high=1.0, source="test")
    params = (sp["amplitude"], sp["z0"], a)
    J = np.array([[1.0, 0.8, 0.3], [0.2, 1.0, 0.9]])
    point = {"amplitude": lsq.from_unit(params[0], 0.5), "z0": lsq.from_unit(params[1], 0.5), "z0:exact": "range",
             "a2": 0.5}
    c = lsq.Chain(prob, None, params, point, np.zeros(2), 1.0, sparse=True)
    u_star = c.u + np.array([0.0, 0.25, 0.0])
    c.r = J @ (c.u - u_star)
    full = lsq.step(c, J, 1e-9)
    assert np.count_nonzero(np.abs(full - c.u) > 1e-6) == 3  # the minimum-norm fit moves all three
    np.testing.assert_allclose(J @ (full - u_star), 0.0, atol=1e-6)  # and fits the model exactly
    sparse = lsq.sparse_steps(c, J, lam=1e-12)
    assert len(sparse) == 2 * lsq.PER_SIZE  # sizes 1 and 2 (two cells), PER_SIZE each
    np.testing.assert_allclose(sparse[0], u_star, atol=1e-9)
    assert np.count_nonzero(np.abs(sparse[0] - c.u) > 1e-9) == 1


def test_a_sparse_chain_chooses_by_d_and_an_earlier_chain_by_the_rmse_cells(setup):
    """Of two candidates, one with the smaller RMSE-cell merit and one with the smaller D (its reaching time
    fits): a sparse chain takes the second, a chain of the earlier stages the first."""
    sp, base = setup
    paper = objective.Paper({s: {"rmse_angle_deg": 1.0, "reaching_time_s": 1.0} for s in SCHEMES})
    prob = search.Problem("p", SCHEMES, ("rmse_angle_deg", "reaching_time_s"), paper, sp, base)
    r0 = np.array([0.5, 0.5, 0.5, 0.5])
    rmse_fit = ({}, np.array([0.1, 2.0, 0.1, 2.0]), math.sqrt(np.mean(np.array([0.1, 2.0, 0.1, 2.0]) ** 2)))
    d_fit = ({}, np.array([0.3, 0.1, 0.3, 0.1]), math.sqrt(np.mean(np.array([0.3, 0.1, 0.3, 0.1]) ** 2)))
    for sparse, want in ((True, d_fit), (False, rmse_fit)):
        c = lsq.Chain(prob, None, (), {}, r0, 0.5, sparse=sparse)
        assert min([rmse_fit, d_fit], key=lambda row: c.score(row[1], row[2])) is want
        assert c.score(want[1], want[2]) < c.score(c.r, c.value)  # and it improves on the chain's point
    c = lsq.Chain(prob, None, (), {}, r0, 0.5, sparse=True)
    # its D (1.42) is worse than the chain's 0.5 though its RMSE cells fit better
    assert c.score(rmse_fit[1], rmse_fit[2]) > c.score(c.r, c.value)
