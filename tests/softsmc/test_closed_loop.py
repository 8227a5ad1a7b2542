"""The compiled closed loop: sliding dynamics, adaptation, divergence, limits, errata switches."""

import math

import numpy as np
import pytest

import softsmc
from softsmc import Disturbance, Limits, SimConfig, Variants, simulate
from softsmc import surfaces as srf
from softsmc.errata import ERRATA
from softsmc.kernels import spow
from softsmc.schemes import concerned
from tests.tolerances import CLOSED_LOOP_REL, JIT_RTOL

FINE = SimConfig(T=3.0, dt=1e-5, decimation=1)


def _sdot_residual(res, expected):
    """Euler finite difference of s against the closed form, relative to the scale of s'."""
    s, t = res["s"], res["t"]
    fd = np.diff(s) / np.diff(t)
    resid = np.abs(fd - expected[:-1])
    return np.quantile(resid, 0.99) / np.max(np.abs(expected))


def _stc(res):
    s = res["s"]
    return -res["k_s1"] * np.vectorize(spow)(s, 0.5) - res["k_s2"] * s + res["xi"]


@pytest.fixture(scope="module")
def fine_runs():
    return {name: simulate(name, config=FINE) for name in softsmc.SCHEME_NAMES}


def test_proposed_sdot_follows_20(fine_runs, sim_gains):
    """(19)/(20): s' = -k_s1 s^[1/2] - k_s2 s + xi - (lam11 + lam12 phi'(e1)) qt2."""
    r = fine_runs["proposed"]
    surf = sim_gains["proposed"].surface
    mu1, mu2 = surf.mu()
    slope = np.array([srf.phi_slope(e, sb, surf.a, surf.b, surf.sigma, mu1, mu2)[0]
                      for e, sb in zip(r["e1"], r["sbar"], strict=True)])
    qt2 = r["qh2"] - r["qdot"]
    expected = _stc(r) - (surf.lam11 + surf.lam12 * slope) * qt2
    assert _sdot_residual(r, expected) < 2e-3


def test_sto_lsm_sdot_follows_26(fine_runs, sim_gains):
    """(26) with E10: s1' = -k1e s1^[1/2] - k1f s1 + xi1 + eta - lam1 qt2."""
    r = fine_runs["sto-lsm"]
    lam1 = sim_gains["sto-lsm"].surface.lam1
    expected = _stc(r) + r["eta"] - lam1 * (r["qh2"] - r["qdot"])
    assert _sdot_residual(r, expected) < 2e-3


def test_hosm_lsm_sdot_follows_35(fine_runs, sim_gains):
    """(35) without -qh3 (E11 literal): s1' = STC + qh3 - lam1 qt2."""
    r = fine_runs["hosm-lsm"]
    lam1 = sim_gains["hosm-lsm"].surface.lam1
    expected = _stc(r) + r["qh3"] - lam1 * (r["qh2"] - r["qdot"])
    assert _sdot_residual(r, expected) < 2e-3


def test_hosm_ftsm_sdot_follows_30(fine_runs, sim_gains):
    """(30) with E9: s2' = STC + qh3 - (lam21 + a2 lam22 |e1|^(a2-1)) qt2."""
    r = fine_runs["hosm-ftsm"]
    g = sim_gains["hosm-ftsm"].surface
    expected = _stc(r) + r["qh3"] - (g.lam21 + g.a2 * g.lam22 * np.abs(r["e1"]) ** (g.a2 - 1)) * (
        r["qh2"] - r["qdot"]
    )
    assert _sdot_residual(r, expected) < 2e-3


def test_hosm_nftsm_sdot_follows_34(fine_runs, sim_gains):
    """(34): s3' = lam32 b3 |e2h|^(b3-1) (-k3g s3^[1/2] - k3h s3) - qt2 (1 + lam31 a3 |e1|^(a3-1))."""
    r = fine_runs["hosm-nftsm"]
    g = sim_gains["hosm-nftsm"]
    sf, c = g.surface, g.controller
    s = r["s"]
    expected = sf.lam32 * sf.b3 * np.abs(r["e2hat"]) ** (sf.b3 - 1) * (
        -c.k3g * np.vectorize(spow)(s, 0.5) - c.k3h * s
    ) - (r["qh2"] - r["qdot"]) * (1 + sf.lam31 * sf.a3 * np.abs(r["e1"]) ** (sf.a3 - 1))
    assert _sdot_residual(r, expected) < 2e-3


def test_sdot_residual_detects_a_wrong_law(fine_runs):
    """The residual check is sharp: dropping the observer-error term breaks it."""
    r = fine_runs["hosm-lsm"]
    assert _sdot_residual(r, _stc(r)) > 1e-2


@pytest.mark.parametrize("scheme", ["sto-lsm", "hosm-lsm", "hosm-ftsm", "proposed"])
def test_z_non_decreasing_under_reference_E5(scheme, fine_runs):
    z = fine_runs[scheme]["z"]
    assert np.all(np.diff(z) >= 0)
    assert z[-1] > z[0]


def test_z_decreases_under_literal_E5():
    r = simulate("proposed", config=SimConfig(T=3.0), variants=Variants(E5="literal"))
    assert np.any(np.diff(r["z"]) < 0)


def test_divergence_is_detected_with_its_time():
    r = simulate("hosm-lsm", config=SimConfig(T=5.0), disturbance=Disturbance(amplitude=1e9))
    assert r.diverged
    assert 0.0 <= r.t_diverged < 5.0
    assert r.data.shape[0] < SimConfig(T=5.0).n_rows
    assert np.all(np.isfinite(r["u"]))  # no non-finite row was recorded
    df = r.to_pandas()
    assert df.attrs["stats"]["diverged"] == 1.0


def test_literal_E1_observer_diverges_and_is_marked():
    r = simulate("proposed", config=SimConfig(T=5.0), variants=Variants(E1="literal"))
    assert r.diverged and r.t_diverged < 5.0


def test_pressure_saturation_is_respected():
    lim = Limits(p_min=0.0, p_max=5000.0)
    r = simulate("proposed", config=SimConfig(T=10.0, decimation=1), limits=lim)
    p = r["p"]
    assert p.max() <= 5000.0 and p.min() >= 0.0
    assert r.stats["saturated_steps"] > 0
    assert r.stats["max_abs_p"] <= 5000.0


def test_reference_runs_are_healthy_and_track():
    for name in softsmc.SCHEME_NAMES:
        r = simulate(name, config=SimConfig(T=20.0, decimation=100))
        assert not r.diverged, name
        e = r["q"] - r["qd"]
        assert abs(e[0]) == pytest.approx(0.1)  # q(0) = 0, q_d(0) = 0.1 rad
        assert np.max(np.abs(e[r["t"] >= 15.0])) < math.radians(1.0), name


@pytest.mark.parametrize("eid", sorted(ERRATA))
def test_every_erratum_switch_changes_its_schemes(eid):
    """Each erratum is a real switch: its non-reference reading changes the runs of its schemes.

    z0 = 1.5, not 1: with z = 1 the frozen gains of proposed-fixed make k_p2 = kz4 z^2 = kz4 z (N1).
    """
    err = ERRATA[eid]
    alt = next(c for c in err.choices if c != err.reference)
    cfg = SimConfig(T=2.0, decimation=100, z0=1.5)
    for scheme in concerned(eid):
        ref = simulate(scheme, config=cfg)
        var = simulate(scheme, config=cfg, variants=Variants().with_(**{eid: alt}))
        n = min(ref.data.shape[0], var.data.shape[0])
        assert var.diverged or not np.allclose(ref["u"][:n], var["u"][:n], rtol=JIT_RTOL, atol=0), (eid, scheme)


def test_result_to_pandas_schema():
    r = simulate("sto-lsm", config=SimConfig(T=0.5))
    df = r.to_pandas()
    assert list(df.columns) == ["scheme", *softsmc.core.SIGNALS]
    assert len(df) == 500
    assert df["qh3"].isna().all()  # the STO has no third state
    assert df["eta"].notna().all()
    assert df.attrs["config"]["sim"]["dt"] == 1e-4
    assert df["t"].iloc[1] - df["t"].iloc[0] == pytest.approx(1e-3)


def test_bad_inputs_name_the_problem():
    with pytest.raises(ValueError, match="unknown scheme 'pid'.*proposed"):
        simulate("pid")
    with pytest.raises(ValueError, match="E7: unknown reading 'maybe'"):
        Variants(E7="maybe")
    with pytest.raises(ValueError, match="SimConfig.dt"):
        SimConfig(dt=0.0)
    with pytest.raises(ValueError, match="decimation"):
        SimConfig(decimation=0)
    with pytest.raises(ValueError, match="q_bound"):
        Limits(q_bound=6.0)
    with pytest.raises(ValueError, match="noise must have shape"):
        simulate("proposed", config=SimConfig(T=0.1), noise=np.zeros(3))
    with pytest.raises(ValueError, match="unknown errata"):
        Variants().with_(E99="literal")


def test_a_model_that_knows_the_elastomer_cancels_it():
    """Twin terms (A3): unmodelled stiffness degrades tracking; the same stiffness in the model restores it."""
    gs = softsmc.load_gain_set("simulation")
    # the twin's elastomer (data/configs/twin.toml)
    stiff = softsmc.PlantParams(m=gs.plant.m, L=gs.plant.L, kp=gs.plant.kp, stiffness=0.013, damping=8e-4)
    cfg = SimConfig(T=10.0, decimation=10)
    nominal = simulate("proposed", config=cfg)
    unmodelled = simulate("proposed", config=cfg, plant=stiff)
    modelled = simulate("proposed", config=cfg, plant=stiff, model=stiff)
    rmse = [softsmc.metrics.tracking_rmse(r.to_pandas())[0] for r in (nominal, unmodelled, modelled)]
    assert rmse[1] > 10 * rmse[0]  # about 26 deg against 0.7 deg over the first 10 s
    assert rmse[2] == pytest.approx(rmse[0], rel=CLOSED_LOOP_REL)
    # the pressure now also holds the elastomer: p ~ (G + k_e q)/k_p
    assert modelled.stats["max_abs_p"] > nominal.stats["max_abs_p"] * 1.5


def _inertia(q):
    from softsmc.plant import inertia

    p = softsmc.load_gain_set("simulation").plant
    return np.array([inertia(float(x), p.m, p.L) for x in np.atleast_1d(q)])


@pytest.mark.parametrize("reading", ["bound", "inertia", "never"])
def test_physics_statistics_over_every_state_and_the_divergence_readings(reading):
    """The run's physics (issue 21) by hand from a record of every step: max_abs_q and min_inertia over the
    recorded states q_0 .. q_(steps-1) and the last state, q_(steps-1) + dt q'_(steps-1) (the Euler update the
    bound test judged); negative_inertia_steps = the recorded states with M(q) < 0. A huge disturbance swings
    q past 4.5 rad: "bound" ends the run there (A11), "inertia" past the zero of M(q), "never" only on a
    non-finite value (then the refused state is q_(steps), recorded as a step start, and not past)."""
    from softsmc.plant import Q_SINGULAR
    from softsmc.readings import divergence_limits

    dt = 1e-4
    res = simulate("hosm-lsm", config=SimConfig(T=0.1, dt=dt, decimation=1),
                   disturbance=Disturbance(amplitude=1e5), limits=divergence_limits(reading))
    st, q, qdot = res.stats, res["q"], res["qdot"]
    assert res.diverged and st["rows"] == st["steps"] == len(q)
    last = q[-1] + dt * qdot[-1]
    states = np.append(q, last) if math.isfinite(last) else q
    assert st["max_abs_q"] == np.max(np.abs(states))
    assert st["min_inertia"] == np.min(_inertia(states))
    assert st["negative_inertia_steps"] == np.sum(_inertia(q) < 0.0)
    if reading == "bound":
        assert np.max(np.abs(q)) <= 4.5 < abs(last) < Q_SINGULAR and st["negative_inertia_steps"] == 0
    elif reading == "inertia":
        assert np.max(np.abs(q)) <= Q_SINGULAR < abs(last) and st["negative_inertia_steps"] == 0
        assert st["min_inertia"] < 0.0  # the refused state has M(q) < 0
    else:
        assert np.max(np.abs(q)) > Q_SINGULAR and st["negative_inertia_steps"] > 0


def test_limits_bounds_accept_the_divergence_readings():
    from softsmc.plant import Q_SINGULAR
    from softsmc.readings import divergence_limits

    assert divergence_limits("bound") == Limits()
    assert (divergence_limits("inertia").q_bound, divergence_limits("inertia").qdot_bound) == (Q_SINGULAR, math.inf)
    assert (divergence_limits("never").q_bound, divergence_limits("never").qdot_bound) == (math.inf, math.inf)
    sat = Limits(p_min=0.0, p_max=1e5)
    assert divergence_limits("never", sat).p_max == 1e5  # the saturation stays
    with pytest.raises(ValueError, match="q_bound = 5.03 violates 0 < q_bound <= 5.01996"):
        Limits(q_bound=5.03)
    with pytest.raises(ValueError, match="divergence = 'sometimes' is not a reading of A11"):
        divergence_limits("sometimes")
