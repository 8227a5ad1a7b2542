"""The scheme registry: rows composed of parts, the ablations, erratum isolation, unknown codes,
and the name tuples everything is indexed by."""

from __future__ import annotations

import math
import sys
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest

import softsmc
from softsmc import SimConfig, Variants, core, lanes, parts, schemes, signals, simulate
from softsmc import surfaces as srf
from softsmc.controllers import adaptive_gains
from softsmc.disturbances import Disturbance
from softsmc.errata import ERRATA
from softsmc.gainsets import load_gain_set
from softsmc.observers import sto_rhs
from softsmc.params import GAIN_CLASSES
from softsmc.runtime import DIAG_NAMES, DiscreteController
from softsmc.schemes import SchemeSpec, build, register, unregister
from softsmc.trajectories import get_trajectory
from tests.tolerances import ALGEBRA_ABS, HAND_ABS, HAND_REL, JIT_RTOL, ROUNDOFF_ABS

ROOT = Path(__file__).resolve().parents[2]
SHORT = SimConfig(T=2.0, decimation=10)
#: the paper's rows and the ablations, as the registry declares them (properties below hold for every row)
PAPER = tuple(n for n, s in softsmc.SCHEMES.items() if s.paper)
ABLATIONS = tuple(n for n, s in softsmc.SCHEMES.items() if s.ablation)


def _reference_loop():
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    from benchmarks import reference_loop

    return reference_loop


def _agree(res, data, scheme):
    """Every present signal of the compiled run equals the independent Python loop to JIT_RTOL."""
    assert data.shape == res.data.shape
    for i, name in enumerate(signals.SIGNALS):
        if name in softsmc.get_scheme(scheme).absent:
            continue
        a, b = res.data[:, i], data[:, i]
        err = np.where(np.isnan(a) & np.isnan(b), 0.0, np.abs(a - b) / (1.0 + np.abs(a)))
        assert np.all(err <= JIT_RTOL), (scheme, name, np.nanmax(err))


# --------------------------------------------------------------------------------------------
# the registry
# --------------------------------------------------------------------------------------------


def test_paper_schemes_and_ablations_are_separate():
    """Every row is exactly one of paper / ablation / extension; the name tuples follow from that."""
    assert len(PAPER) == 5  # Table 1
    assert softsmc.SCHEME_NAMES == PAPER
    assert softsmc.ablation_names() == ABLATIONS
    others = tuple(n for n in softsmc.SCHEMES if n not in PAPER)
    assert softsmc.scheme_names(ablations=True) == PAPER + others
    for name, spec in softsmc.SCHEMES.items():
        assert spec.kind == ("paper" if name in PAPER else "ablation" if name in ABLATIONS else "extension")
        if spec.ablation:
            assert spec.parent in softsmc.SCHEMES and spec.doc, name
    with pytest.raises(ValueError, match="paper row or an ablation"):
        SchemeSpec("x", "X", "#000000", "hosm", "lsm", "stc", ablation=True, parent="proposed", paper=True)


def test_every_row_derives_its_absent_signals_and_equations_from_its_parts():
    for name, spec in softsmc.SCHEMES.items():
        gone = {n for p in spec.parts for n in p.absent}
        assert spec.absent == tuple(n for n in signals.SIGNALS if n in gone), name
        assert spec.equations[:2] == (spec.observer_part.equation, spec.surface_part.equation)
        assert spec.surface_unit == spec.surface_part.unit and spec.adaptive == spec.law_part.adaptive
        assert spec.codes == tuple(p.code for p in spec.parts)


def test_every_part_code_fits_the_structure_key_and_has_a_dispatch_branch():
    """The lanes' code fields are as wide as the registry needs (a third observer once fell to key 0)."""
    fz = parts.frozen()
    widths = {kind: width for kind, _, width in fz.code_fields}
    for kind in parts.KINDS:
        for p in parts.REGISTRIES[kind].values():
            assert 0 <= p.code < 2 ** widths[kind], (kind, p.name)
            assert f"if P.{kind} == {p.code}:" in fz.dispatch_source, (kind, p.name)
    for name in softsmc.SCHEMES:
        P = build(name, load_gain_set("simulation")[name], load_gain_set("simulation").plant,
                  trajectory=get_trajectory("simulation"), disturbance=Disturbance())
        key = lanes.structure_key(P)
        assert key & 1, name  # every registered scheme with its gains gets a specialised kernel
        for kind, shift, width in fz.code_fields:
            assert (key >> shift) & ((1 << width) - 1) == getattr(P, kind), (name, kind)


def test_table1_rows_derive_what_was_hand_kept():
    """The parts give back Table 1, the absent signals and the surface units the code used to list by hand."""
    expected_absent = {
        "sto-lsm": {"qh3", "sbar", "singular_term"},
        "hosm-lsm": {"sbar", "eta", "singular_term"},
        "hosm-nftsm": {"sbar", "z", "xi", "eta", "k_p1", "k_p2", "singular_term"},
        "hosm-ftsm": {"sbar", "eta"},
        "proposed": {"eta"},
    }
    equations = {
        "sto-lsm": ("STO (22)", "LSM (23)", "STC (25)"),
        "hosm-lsm": ("HOSM (8)", "LSM (23)", "STC (35)"),
        "hosm-nftsm": ("HOSM (8)", "NFTSM (31)", "(33)"),
        "hosm-ftsm": ("HOSM (8)", "FTSM (27)", "STC (29)"),
        "proposed": ("HOSM (8)", "NFTSM (10)", "STC (15)"),
    }
    for name in PAPER:
        spec = softsmc.get_scheme(name)
        assert set(spec.absent) == expected_absent[name], name
        assert spec.equations == equations[name]
        assert spec.surface_unit == ("rad" if name == "hosm-nftsm" else "rad/s")
        assert spec.adaptive == (name != "hosm-nftsm")


def test_errata_applicability_matches_the_paper_rows():
    """Applicability by parts reproduces the per-scheme lists of docs/reproduction.md."""
    hosm = ("hosm-lsm", "hosm-nftsm", "hosm-ftsm", "proposed")
    expected = {
        "E1": hosm, "E2": hosm, "E3": PAPER, "E4": ("proposed",),
        "E5": ("sto-lsm", "hosm-lsm", "hosm-ftsm", "proposed"), "E6": ("proposed",),
        "E7": ("proposed",), "E9": ("hosm-ftsm",), "E10": ("sto-lsm",), "E11": ("hosm-lsm", "hosm-ftsm"),
        "N1": ("proposed",),
    }  # fmt: skip
    for eid, err in ERRATA.items():
        assert tuple(s for s in schemes.concerned(eid) if s in PAPER) == expected[eid], eid
        for kind, names in err.parts.items():
            for n in names:
                parts.get_part(kind, n)  # every part an erratum names exists
    assert "E5" not in softsmc.get_scheme("proposed-fixed").errata  # nothing adapts
    assert "E10" in softsmc.get_scheme("proposed-sto").errata and "E1" not in softsmc.get_scheme("proposed-sto").errata
    assert "E11" in softsmc.get_scheme("proposed-no-q3").errata


@pytest.mark.parametrize("gain_set", ["simulation", "experiment"])
def test_every_row_has_its_gains_in_both_sets(gain_set):
    gs = load_gain_set(gain_set)
    for name, spec in softsmc.SCHEMES.items():
        if spec.kind == "extension" and name not in gs.schemes:
            continue  # an extension's tables are optional per gain set
        g = gs[name]
        for obj, cls in zip((g.observer, g.surface, g.controller), spec.gain_classes, strict=True):
            assert type(obj) is cls, (name, cls)
    # the ablations borrow the paper's tables (no new numbers)
    assert gs["proposed-sto"].observer == gs["sto-lsm"].observer
    assert gs["proposed-sto"].controller == gs["proposed-fixed"].controller == gs["proposed"].controller
    assert gs["proposed-lsm"].surface == gs["hosm-lsm"].surface
    assert gs["proposed-ftsm"].surface == gs["hosm-ftsm"].surface
    assert gs["proposed-no-q3"].surface == gs["proposed"].surface


def test_scheme_table_lists_every_row():
    t = schemes.scheme_table()
    assert list(t.index) == list(softsmc.SCHEMES)
    assert list(t.index[t["paper"]]) == list(PAPER)
    assert t.loc["proposed-sto", "observer"] == "STO (22)" and t.loc["proposed-sto", "parent"] == "proposed"
    assert t.loc["hosm-nftsm", "surface_unit"] == "rad" and not t.loc["proposed", "ablation"]
    assert list(schemes.scheme_table(softsmc.ablation_names()).index) == list(ABLATIONS)


def test_register_rejects_bad_rows():
    with pytest.raises(ValueError, match="unknown surface 'sliding'"):
        SchemeSpec("x", "X", "#000000", "hosm", "sliding", "stc")
    with pytest.raises(ValueError, match="already registered"):
        register(softsmc.get_scheme("proposed"))
    with pytest.raises(ValueError, match="needs its parent"):
        SchemeSpec("x", "X", "#000000", "hosm", "lsm", "stc", ablation=True)
    with pytest.raises(ValueError, match="built in"):
        unregister("proposed-sto")


# --------------------------------------------------------------------------------------------
# a scheme composed of existing parts, through the registry alone
# --------------------------------------------------------------------------------------------


@pytest.fixture
def sto_ftsm():
    """STO (22) + FTSM (27) + STC (29): one row, gains borrowed from the paper's tables."""
    spec = register(SchemeSpec("sto-ftsm", "STO+FTSM", "#000000", "sto", "ftsm", "stc",
                               gains_from=(None, "hosm-ftsm", "hosm-ftsm"), doc="test-only composition"))  # fmt: skip
    yield spec
    unregister(spec.name)
    assert "sto-ftsm" not in softsmc.SCHEMES


def test_a_composed_scheme_runs_through_the_registry_alone(sto_ftsm):
    assert softsmc.SCHEME_NAMES == PAPER  # not a paper row
    assert set(sto_ftsm.absent) == {"qh3", "sbar"}
    assert set(sto_ftsm.errata) == {"E3", "E5", "E9", "E10"}
    gs = load_gain_set("simulation")
    assert gs["sto-ftsm"].observer == gs["sto-lsm"].observer
    res = simulate("sto-ftsm", config=SimConfig(T=10.0, decimation=100))
    assert not res.diverged
    e = res["q"] - res["qd"]
    assert np.max(np.abs(e[res["t"] >= 8.0])) < math.radians(2.0)  # it tracks
    assert np.isnan(res["qh3"]).all() and np.isfinite(res["eta"]).all()
    # the independent plain-Python loop agrees on the composition it was never told about
    cfg = SimConfig(T=0.5, decimation=1)
    data, _ = _reference_loop().simulate_reference("sto-ftsm", config=cfg)
    _agree(simulate("sto-ftsm", config=cfg), data, "sto-ftsm")


def test_an_unknown_code_is_refused_at_build_and_diverges_in_the_loop(monkeypatch):
    stc = parts.LAWS["stc"]
    pid = parts.Law("pid", "PID", softsmc.params.AdaptiveSTC, lambda tau, s, z, xi, G, P: None, stc.reference)
    monkeypatch.setitem(parts.LAWS, "pid", pid)  # in the table, never registered: no code
    register(SchemeSpec("hosm-pid", "HOSM+PID", "#000000", "hosm", "lsm", "pid", gains_from=(None, "hosm-lsm",
                                                                                              "hosm-lsm")))
    try:
        gs = load_gain_set("simulation")
        with pytest.raises(ValueError, match="law 'pid' is not a registered part, which the compiled core does not"):
            simulate("hosm-pid")
        with pytest.raises(ValueError, match="not a registered part"):
            DiscreteController("hosm-pid", gs["hosm-pid"], gs.plant, trajectory=get_trajectory("simulation"))
    finally:
        unregister("hosm-pid")
    # forced past build: NaN, flagged as a divergence at the first step; never another law
    gs = load_gain_set("simulation")
    P = build("proposed", gs["proposed"], gs.plant, trajectory=get_trajectory("simulation"), disturbance=Disturbance())
    for field in ("observer", "surface", "law"):
        bad = P._replace(**{field: 99})
        out = np.empty((10, core.N_SIGNALS))
        hist = np.zeros(core.HIST_BINS, dtype=np.int64)
        stats = core.closed_loop(bad, np.zeros(2), signals.initial_state(), 1e-4, 10, 1, np.zeros(0), out, hist)
        st = dict(zip(core.STAT_NAMES, stats, strict=True))
        assert st["diverged"] == 1.0 and st["t_diverged"] == 0.0 and st["rows"] == 0, field
        diag, dx = np.zeros(core.N_DIAG), np.zeros(core.N_STATE)
        assert math.isnan(core.control(0.0, 0.0, signals.initial_state(), bad, diag, dx)), field


# --------------------------------------------------------------------------------------------
# the ablations
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def runs():
    cfg = SimConfig(T=5.0, decimation=10)
    return {n: simulate(n, config=cfg) for n in ("proposed", *ABLATIONS)}


@pytest.mark.parametrize("name", ABLATIONS)
def test_each_ablation_runs_tracks_and_differs_from_its_parent(runs, name):
    res, parent = runs[name], runs["proposed"]
    assert not res.diverged
    e = res["q"] - res["qd"]
    # from 0.1 rad (5.7 deg) at t = 0 to within 3 deg after 4 s (the STO variant is the slowest, about 2.3 deg)
    assert np.max(np.abs(e[res["t"] >= 4.0])) < math.radians(3.0)
    assert not np.array_equal(res["u"], parent["u"])


def test_fixed_gain_stc_keeps_its_initial_gains(runs, sim_gains):
    r, c = runs["proposed-fixed"], sim_gains["proposed"].controller
    z0 = SimConfig().z0
    assert np.all(r["z"] == z0)
    for sig, value in zip(("k_s1", "k_s2", "k_p1", "k_p2"), adaptive_gains(z0, c.kz1, c.kz2, c.kz3, c.kz4, 2.0),
                          strict=True):  # fmt: skip
        assert np.all(r[sig] == value), sig
    assert runs["proposed"]["z"][-1] > z0  # while the adaptive parent's gains grow


def test_sto_variant_runs_the_sto_observer(runs, sim_gains):
    """Integrating (22) offline on the recorded q_meas and tau reproduces the recorded estimates."""
    res = simulate("proposed-sto", config=SimConfig(T=1.0, decimation=1))
    g = sim_gains["sto-lsm"].observer
    dt = 1e-4
    qm, tau = res["q_meas"], res["tau"]
    x = np.array([res["qh1"][0], res["qh2"][0]])
    est = np.empty((qm.size, 2))
    for k in range(qm.size):
        est[k] = x
        d1, d2 = sto_rhs(qm[k], x[0], x[1], tau[k], g.k1a, g.k1b, g.k1c, g.k1d, 1.0)
        x = x + dt * np.array([d1, d2])
    np.testing.assert_allclose(est[:, 0], res["qh1"], rtol=0, atol=HAND_ABS)
    np.testing.assert_allclose(est[:, 1], res["qh2"], rtol=0, atol=ALGEBRA_ABS)
    assert np.isnan(runs["proposed-sto"]["qh3"]).all()
    assert np.any(runs["proposed-sto"]["eta"] != 0.0)


def test_surface_ablations_run_their_surfaces(runs, sim_gains):
    r = runs["proposed-lsm"]
    lam1 = sim_gains["hosm-lsm"].surface.lam1
    np.testing.assert_allclose(r["s"], r["e2hat"] + lam1 * r["e1"], rtol=HAND_REL, atol=ROUNDOFF_ABS)
    assert np.isnan(r["sbar"]).all()
    r = runs["proposed-ftsm"]
    f = sim_gains["hosm-ftsm"].surface
    expected = [srf.ftsm(a, b, f.lam21, f.lam22, f.a2) for a, b in zip(r["e1"], r["e2hat"], strict=True)]
    np.testing.assert_array_equal(r["s"], expected)


def test_ftsm_is_the_outer_branch_of_the_proposed_surface(sim_gains):
    """Why proposed-ftsm isolates phi's inner branch: with the paper's gains (27) is (10) for |e1| >= sigma."""
    p, f = sim_gains["proposed"].surface, sim_gains["hosm-ftsm"].surface
    assert (f.lam21, f.lam22, f.a2) == (p.lam11, p.lam12, p.a)
    mu1, mu2 = p.mu()
    for e1 in (-0.3, -p.sigma, p.sigma, 0.05, 0.7):
        ph = srf.phi(e1, 1.0, p.a, p.b, p.sigma, mu1, mu2)
        assert srf.proposed(e1, 0.2, p.lam11, p.lam12, ph) == pytest.approx(srf.ftsm(e1, 0.2, f.lam21, f.lam22, f.a2))
    ph = srf.phi(p.sigma / 2, 1.0, p.a, p.b, p.sigma, mu1, mu2)
    assert srf.proposed(p.sigma / 2, 0.2, p.lam11, p.lam12, ph) != pytest.approx(
        srf.ftsm(p.sigma / 2, 0.2, f.lam21, f.lam22, f.a2), rel=1e-6)


def test_no_q3_ablation_is_the_proposed_scheme_once_E11_adds_qh3():
    """proposed-no-q3 differs from its parent only by -qh3: E11 'with-q3' restores it, bit for bit."""
    cfg = SimConfig(T=1.0, decimation=10)
    a = simulate("proposed-no-q3", config=cfg, variants=Variants(E11="with-q3"))
    np.testing.assert_array_equal(a.data, simulate("proposed", config=cfg).data)


@pytest.mark.parametrize("name", [*ABLATIONS, "sto-lsm", "hosm-nftsm"])
def test_ablations_agree_with_the_independent_python_loop(name):
    cfg = SimConfig(T=0.3, decimation=1)
    data, _ = _reference_loop().simulate_reference(name, config=cfg)
    _agree(simulate(name, config=cfg), data, name)


def test_discrete_controller_runs_an_ablation(sim_gains):
    ctrl = DiscreteController("proposed-sto", sim_gains["proposed-sto"], sim_gains.plant,
                              trajectory=get_trajectory("simulation"))  # fmt: skip
    out = ctrl.step(0.0, 0.0, 1e-3)
    assert math.isfinite(out.p) and set(out.diag) == set(DIAG_NAMES)


# --------------------------------------------------------------------------------------------
# erratum isolation: a reading that does not concern a scheme leaves it bit-identical
# --------------------------------------------------------------------------------------------

_UNCONCERNED = [
    (eid, name) for eid, err in ERRATA.items() for name, spec in schemes.SCHEMES.items() if not err.concerns(spec)
]


@pytest.mark.parametrize(("eid", "scheme"), _UNCONCERNED)
def test_an_erratum_that_does_not_concern_a_scheme_leaves_it_bit_identical(eid, scheme):
    err = ERRATA[eid]
    cfg = SimConfig(T=0.5, decimation=25)
    ref = simulate(scheme, config=cfg)
    for alt in (c for c in err.choices if c != err.reference):
        var = simulate(scheme, config=cfg, variants=Variants().with_(**{eid: alt}))
        np.testing.assert_array_equal(ref.data, var.data, err_msg=f"{eid}={alt} changed {scheme}")
        np.testing.assert_array_equal(list(ref.stats.values()), list(var.stats.values()))
        np.testing.assert_array_equal(ref.du_hist, var.du_hist)


# --------------------------------------------------------------------------------------------
# names declared once
# --------------------------------------------------------------------------------------------


def test_signal_indices_are_generated_from_the_names():
    assert DIAG_NAMES is signals.DIAG_NAMES
    assert [m.name for m in signals.Diag] == list(signals.DIAG_NAMES)
    assert [m.name for m in signals.State] == list(signals.STATE_NAMES)
    assert [m.name for m in signals.Stat] == list(signals.STAT_NAMES)
    for j, name in enumerate(signals.SIGNALS):
        assert signals.FRAME_NAMES[signals.SIGNAL_SOURCE[j]] == name
    # the recorded columns hold what their names say
    r = simulate("proposed", config=SimConfig(T=0.05, decimation=1))
    assert np.array_equal(r["t"], np.arange(500) * 1e-4)
    np.testing.assert_allclose(r["e1"], r["q_meas"] - r["qd"], rtol=0, atol=ROUNDOFF_ABS)
    np.testing.assert_allclose(r["p"], r["u"] / softsmc.load_gain_set().plant.kp, rtol=HAND_REL)


def test_core_params_are_generated_from_the_dataclasses():
    names = set(core.CoreParams._fields)
    assert set(GAIN_CLASSES) <= set(parts.gain_classes())
    for cls in parts.gain_classes():  # every registered part's gains, under its namespace
        ns = parts.namespace(cls)
        assert {f"{ns}_{f.name}" for f in fields(cls)} <= names, cls.__name__
    for f in fields(softsmc.PlantParams):
        assert {f.name, f.name + "_model"} <= names
    with pytest.raises(ValueError, match=r"missing fields \['observer'"):
        core.make_params({})
    gs = load_gain_set("simulation")
    P = build("proposed", gs["proposed"], gs.plant, trajectory=get_trajectory("simulation"), disturbance=Disturbance())
    assert P.stc_kz1 == 2.0 and P.proposed_lam11 == 14.0 and math.isnan(P.lsm_lam1) and math.isnan(P.sto_k1a)
    G = parts.gains_view(parts.SURFACES["proposed"], P)  # what the dispatch hands the part's kernel
    assert G.lam11 == 14.0 and G.mu1 == P.proposed_mu1
    assert (P.observer, P.surface, P.law) == softsmc.get_scheme("proposed").codes
    assert P.traj_c1 == 0.8 and P.dist_amplitude == 1.0 and P.p_max == math.inf and not P.saturate


def test_simulate_is_a_function_and_simulation_its_module():
    import importlib

    mod = importlib.import_module("softsmc.simulation")
    assert callable(softsmc.simulate) and mod.simulate is softsmc.simulate
    assert mod.SimConfig is softsmc.SimConfig and mod.Result is softsmc.Result
