"""The staged search of ``explain`` (issue 21): exact natural values, which settings move which scheme,
combinations of per-scheme bests, refinement of categorical readings, and planted answers recovered."""

from __future__ import annotations

import math
import textwrap
from dataclasses import replace

import optuna
import pandas as pd
import pytest

from softsmc import batch
from study.__main__ import main
from study.common.io import StudyError
from study.explain import space, stages
from study.explain.space import Param
from study.simulation import config


@pytest.fixture(scope="module")
def base():
    return config.load(sets=["simulation.T=1.0"])


def _space(tmp_path, text: str, base):
    p = tmp_path / "space.toml"
    p.write_text(textwrap.dedent(text))
    return space.load(p, base)


MIXTURE = """
[params.qh2_0]
key = "simulation.qh0[1]"
kind = "float"
low = -0.5
high = 0.5
exact = [0.0]
source = "A4"
[params.q0]
key = "simulation.q0"
kind = "float"
low = -0.1
high = 0.3
exact = [0.0, 0.1]
source = "A4"
[params.E9]
key = "variants.E9"
kind = "categorical"
choices = ["reference", "literal"]
source = "E9"
[params.a2]
key = "gains.hosm-ftsm.a2"
kind = "float"
low = 0.55
high = 0.95
source = "E9"
[params.sigma]
key = "gains.proposed.sigma"
kind = "log-float"
low = 0.002
high = 0.2
source = "E7"
"""


def test_an_exact_value_is_a_choice_beside_the_range(tmp_path, base):
    s = _space(tmp_path, MIXTURE, base)
    p = s["qh2_0"]
    assert p.exact == (0.0,) and p.exact_name == "qh2_0:exact" and p.exact_choices == [0.0, "range"]
    assert s.sampled_names[:2] == ("qh2_0:exact", "qh2_0")
    # the exact choice wins over the continuous draw; "range" takes the draw
    assert p.value_of({"qh2_0:exact": 0.0, "qh2_0": 0.37}) == 0.0
    assert p.value_of({"qh2_0:exact": "range", "qh2_0": 0.37}) == 0.37
    assert p.value_of({"qh2_0": 0.25}) == 0.25  # a point of a joint study without the mixture's choice
    cfg = s.config({"qh2_0:exact": 0.0, "qh2_0": 0.37, "q0:exact": 0.1, "q0": -0.05}, base)
    assert cfg["simulation"]["qh0"][1] == 0.0 and cfg["simulation"]["q0"] == 0.1
    cfg = s.config({"qh2_0:exact": "range", "qh2_0": 0.37, "q0:exact": "range", "q0": -0.05}, base)
    assert cfg["simulation"]["qh0"][1] == 0.37 and cfg["simulation"]["q0"] == -0.05
    # the reference (qh2(0) = 0, q(0) = 0) is the exact choices
    ref = s.reference(base)
    assert ref["qh2_0:exact"] == 0.0 and ref["q0:exact"] == 0.0
    # an exact value is plausible whatever the plausible range
    assert Param("x", "k", "float", "s", 0.0, 1.0, plausible=(0.4, 0.6), exact=(0.0,)).is_plausible(0.0)


def test_a_sampler_lands_on_the_exact_value_that_a_continuous_draw_never_hits(tmp_path, base):
    """The point of the mixture: with a continuous range alone the probability of qh2(0) = 0 exactly is 0."""
    s = _space(tmp_path, MIXTURE, base)
    st = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=1))
    vals = []
    for _ in range(40):
        t = st.ask()
        point = s.suggest(t)
        vals.append(s.values(point)["qh2_0"])
        st.tell(t, 0.0)
    assert 8 <= sum(v == 0.0 for v in vals) <= 32  # about half, by the choice
    assert all(v == 0.0 or -0.5 <= v <= 0.5 for v in vals)


@pytest.mark.parametrize("field, value, fragment", [
    ("exact", "['a']", "exact must be a list of finite numbers"),
    ("exact", "[0.0, 0.0]", "exact values must be distinct"),
])
def test_bad_exact_values_are_one_line_errors(tmp_path, base, field, value, fragment):
    text = f"""
    [params.q0]
    key = "simulation.q0"
    kind = "float"
    low = -0.1
    high = 0.3
    {field} = {value}
    source = "A4"
    """
    with pytest.raises(StudyError, match=fragment):
        _space(tmp_path, text, base)


def test_an_exact_value_the_config_refuses_is_named(tmp_path, base):
    text = """
    [params.z0]
    key = "simulation.z0"
    kind = "float"
    low = 0.5
    high = 2.0
    exact = [-1.0]
    source = "A4"
    """
    with pytest.raises(StudyError, match=r"params.z0 = -1.0"):
        _space(tmp_path, text, base)


def test_the_default_space_gives_exact_values_to_the_natural_settings():
    s = space.load()
    for name, value in {"qh2_0": 0.0, "qh1_0": 0.0, "qh3_0": 0.0, "q0": 0.0, "qdot0": 0.0, "xi0": 0.0,
                        "z0": 1.0, "bias": 0.0, "phase": 0.0, "noise_sigma": 0.0, "T": 50.0}.items():
        assert value in s[name].exact, name
    assert s.physics.p_max_Pa == 1.0e5 and s.physics.max_abs_q_rad == pytest.approx(math.pi)


def test_which_settings_move_which_scheme(tmp_path, base):
    s = _space(tmp_path, MIXTURE, base)
    assert stages.relevant(s, "hosm-ftsm") == ("qh2_0", "q0", "E9", "a2")
    assert stages.relevant(s, "proposed") == ("qh2_0", "q0", "sigma")
    assert stages.relevant(s, "sto-lsm") == ("qh2_0", "q0")
    assert stages.own(s, ["hosm-ftsm", "proposed"]) == {"hosm-ftsm": ("E9", "a2"), "proposed": ("sigma",)}
    # E9 concerns the FTSM surface only (the errata registry); E2 every HOSM scheme
    assert stages.concerns("variants.E2", "proposed") and not stages.concerns("variants.E2", "sto-lsm")
    assert stages.concerns("variants.hosm-ftsm.E9", "hosm-ftsm")
    assert not stages.concerns("variants.hosm-ftsm.E9", "proposed")


def test_combinations_put_each_schemes_own_settings_over_each_shared_best(tmp_path, base):
    s = _space(tmp_path, MIXTURE, base)
    ref = s.reference(base)
    bests = {"hosm-ftsm": {**ref, "E9": "literal", "a2": 0.68, "q0:exact": "range", "q0": 0.2},
             "proposed": {**ref, "sigma": 0.05, "qh2_0:exact": "range", "qh2_0": 0.3}}
    combos = stages.combinations(s, ref, bests)
    assert len(combos) == 3
    for c in combos:  # every combination carries every scheme's own best settings
        assert c["E9"] == "literal" and c["a2"] == 0.68 and c["sigma"] == 0.05
    # the shared settings come from the reference, then from each scheme's best in turn
    assert combos[0]["q0:exact"] == 0.0 and combos[0]["qh2_0:exact"] == 0.0
    assert combos[1]["q0:exact"] == "range" and combos[1]["q0"] == 0.2 and combos[1]["qh2_0:exact"] == 0.0
    assert combos[2]["qh2_0:exact"] == "range" and combos[2]["q0:exact"] == 0.0


def test_readings_group_the_trials_and_a_chain_holds_its_reading(tmp_path, base):
    s = _space(tmp_path, MIXTURE, base)
    from study.explain import objective, search

    prob = search.Problem("shared", ("hosm-ftsm",), ("rmse_angle_deg",), objective.Paper({}), s, base)
    a = stages.TrialView("shared", 3, 0.5, {"qh2_0:exact": 0.0, "qh2_0": 0.2, "q0:exact": "range", "q0": 0.05,
                                             "E9": "literal", "a2": 0.7, "sigma": 0.01})
    b = stages.TrialView("shared", 4, 0.7, {**a.params, "a2": 0.6})  # the same reading, worse
    c = stages.TrialView("shared", 5, 0.9, {**a.params, "E9": "reference"})
    assert stages.groups(s, [b, c, a], 5) == [a, c]
    # a least-squares chain from a holds its reading: qh2_0 sits on its exact value and is not moved; q0 is
    # on its range and moves with the other continuous settings
    from study.explain import lsq

    assert {p.name for p in lsq.moved(prob, a.params)} == {"q0", "a2", "sigma"}
    store = optuna.storages.InMemoryStorage()
    chain = lsq.open_chain(store, replace(prob, paper=objective.Paper({"hosm-ftsm": {"rmse_angle_deg": 1.0}})),
                           replace(a, user_attrs={"rmse_angle_deg:hosm-ftsm": math.exp(0.5)}), 0, seed=0,
                           resume=False)
    assert chain.problem.fixed["E9"] == "literal" and chain.problem.fixed["qh2_0:exact"] == 0.0
    assert chain.r.tolist() == [pytest.approx(0.5)]


# ---------------------------------------------------------------- planted answers, end to end
PLANT_FIXED = ["refinement.T=0.2", "output.recording=false",
               "output.errata_effects=false", "output.ablations=false", "output.figure_width_px=400",
               "output.figure_height_px=300"]
PLANT_SPACE = """
description = "planted test space"
fixed = [{fixed}]
[params.T]
key = "simulation.T"
kind = "float"
low = 2.0
high = 6.0
exact = [2.0, 4.0, 6.0]
source = "test"
[params.qh2_0]
key = "simulation.qh0[1]"
kind = "float"
low = -0.5
high = 0.5
exact = [0.0]
source = "test"
[params.E9]
key = "variants.E9"
kind = "categorical"
choices = ["reference", "literal"]
source = "test"
[params.a2]
key = "gains.hosm-ftsm.a2"
kind = "float"
low = 0.55
high = 0.95
source = "test"
[params.z0]
key = "simulation.z0"
kind = "log-float"
low = 0.2
high = 5.0
exact = [1.0]
source = "test"
"""
#: the planted reading: the singular HOSM+FTSM start (E9 literal, a2 in its narrow window, qh2(0) = 0 exactly)
PLANT = ["simulation.T=2.0", "variants.E9=\"literal\"", "gains.hosm-ftsm.a2=0.68", "simulation.z0=1.6",
         "simulation.qh0=[0.0, 0.0, 0.0]"]
PLANT_SCHEMES = ("hosm-ftsm", "proposed")


def test_a_planted_singular_reading_is_recovered(tmp_path):
    """A Table-2-shaped table computed by the evaluator from a singular HOSM+FTSM reading inside the space
    (with a reaching time that never happens for one scheme, accepted as undefined) is found again by the
    staged search to D <= 0.10, where a continuous range alone could not hold qh2(0) = 0."""
    fixed = [*PLANT_FIXED, f'schemes.run={list(PLANT_SCHEMES)!r}'.replace("'", '"')]
    cfg = config.load(sets=fixed + PLANT)
    m = batch.evaluate([cfg.batch_run(s) for s in PLANT_SCHEMES])
    m.insert(0, "scheme", list(PLANT_SCHEMES))
    ftsm = m.set_index("scheme").loc["hosm-ftsm"]
    assert ftsm["peak_pressure_kPa"] > 1e3  # the planted reading is the singular start-up spike
    assert math.isnan(ftsm["reaching_time_s"])  # and its reaching time never happens: an undefined cell
    paper = tmp_path / "paper.csv"
    m[["scheme", "rmse_angle_deg", "rmse_velocity_deg_s", "reaching_time_s"]].to_csv(paper, index=False)
    sp = tmp_path / "space.toml"
    sp.write_text(textwrap.dedent(PLANT_SPACE.format(fixed=", ".join(f"'{s}'" for s in fixed))))
    out = tmp_path / "out"
    args = ["explain", "--space", str(sp), "--paper", str(paper), "--trials", "48", "--batch", "8", "--seed", "0",
            "--workers", "1", "--out", str(out), "--quiet"]
    assert main(args) == 0
    fit = pd.read_csv(out / "fit.csv")
    d = math.sqrt(float((fit["log_ratio"] ** 2).mean()))
    assert d <= 0.10, fit
    trials = pd.read_parquet(out / "trials.parquet")
    assert {"per-scheme:hosm-ftsm", "per-scheme:proposed", "shared"} <= set(trials["problem"])
    assert "lsq:shared:sparse0" in set(trials["study"])  # the last stage: sparse chains of the shared study
    # the reference line: its own-settings start, one least-squares chain from it, one sparse chain from its best
    assert {"own:shared:line:r", "lsq:shared:line:0", "lsq:shared:line:sparse0"} <= set(trials["study"])
    # the physics of the singular run is reported, and judged unphysical
    mech = pd.read_csv(out / "mechanisms.csv")
    row = mech[(mech["scheme"] == "hosm-ftsm") & (mech["reading"] == "shared best")].iloc[0]
    assert not row["plausible"] and "peak pressure" in row["mechanism"]
    assert "attr:peak_pressure_kPa:hosm-ftsm" in trials.columns


def test_polish_neighbours_change_one_discrete_choice_each(tmp_path, base):
    s = _space(tmp_path, MIXTURE, base)
    point = {"qh2_0:exact": 0.0, "qh2_0": 0.2, "q0:exact": "range", "q0": 0.05, "E9": "reference", "a2": 0.7,
             "sigma": 0.01}
    nb = stages.neighbours(s, point)
    changed = [tuple(k for k in point if n[k] != point[k]) for n in nb]
    # qh2_0: exact -> range; q0: range -> 0.0 and -> 0.1; E9: reference -> literal; nothing else moves
    assert sorted(changed) == sorted([("qh2_0:exact",), ("q0:exact",), ("q0:exact",), ("E9",)])
    assert {n["q0:exact"] for n in nb if n["q0:exact"] != "range"} == {0.0, 0.1}
    assert stages.neighbours(s, point, names=("E9",)) == [{**point, "E9": "literal"}]


def test_explain_planted_reports_how_close_the_search_comes(tmp_path, capsys):
    """``python -m study explain-planted``: each planting's table is computed and searched; planted.csv
    says D of what was found (a tame planting, a few trials: D well below the reference's)."""
    fixed = [*PLANT_FIXED, 'schemes.run=["hosm-lsm", "proposed"]', "simulation.T=2.0"]
    sp = tmp_path / "space.toml"
    sp.write_text(textwrap.dedent(PLANT_SPACE.format(fixed=", ".join(f"'{s}'" for s in fixed))))
    plants = tmp_path / "plants.toml"
    plants.write_text('[plant.z]\nsets = ["simulation.z0=2.5"]\ndoc = "z(0) moved"\n')
    out = tmp_path / "out"
    assert main(["explain-planted", "--plants", str(plants), "--space", str(sp), "--trials", "16", "--batch", "8",
                 "--workers", "1", "--targets", "rmse_angle_deg,rmse_velocity_deg_s", "--out", str(out),
                 "--quiet"]) == 0
    df = pd.read_csv(out / "planted.csv")
    assert list(df["plant"]) == ["z"] and df["D"].iloc[0] < 0.25 * df["reference_D"].iloc[0]
    table = pd.read_csv(out / "z_table.csv")
    cfg = config.load(sets=fixed + ["simulation.z0=2.5"])
    want = batch.evaluate([cfg.batch_run("proposed")])["rmse_angle_deg"].iloc[0]
    assert table.set_index("scheme").loc["proposed", "rmse_angle_deg"] == pytest.approx(want, rel=1e-12)
    assert "explain-planted: 1 plantings" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["explain-planted", "--bogus"])


def test_the_staged_search_resumes_from_its_journal(tmp_path):
    """--resume reopens every stage's study by name and adds trials to each; the old folder stays whole."""
    fixed = [*PLANT_FIXED, 'schemes.run=["hosm-lsm", "proposed"]', "simulation.T=1.0"]
    sp = tmp_path / "space.toml"
    sp.write_text(textwrap.dedent(PLANT_SPACE.format(fixed=", ".join(f"'{s}'" for s in fixed))))
    out = tmp_path / "out"
    args = ["explain", "--space", str(sp), "--trials", "8", "--batch", "8", "--seed", "0", "--workers", "1",
            "--targets", "rmse_angle_deg", "--out", str(out), "--quiet"]
    assert main(args) == 0
    before = pd.read_parquet(out / "trials.parquet")
    assert main(args + ["--resume"]) == 0
    after = pd.read_parquet(out / "trials.parquet")
    for study in ("shared", "per-scheme:proposed"):
        n0, n1 = (len(t[t["study"] == study]) for t in (before, after))
        assert n1 == n0 + 8, study  # 8 more TPE trials in the same study
    assert after["value"].min() <= before["value"].min()
    # --resume --trials 0 rewrites the outputs from the journal: the same trials, the same fit
    fit = pd.read_csv(out / "fit.csv")
    a = list(args)
    a[a.index("--trials") + 1] = "0"
    assert main(a + ["--resume"]) == 0
    same = pd.read_parquet(out / "trials.parquet")
    assert len(same) == len(after) and sorted(set(same["study"])) == sorted(set(after["study"]))
    pd.testing.assert_frame_equal(pd.read_csv(out / "fit.csv"), fit)


def test_a_schemes_own_best_may_come_from_the_shared_trials(tmp_path, base):
    """A shared trial is a reading of each scheme alone too: when it fits one scheme better than that
    scheme's own stages did, it is that scheme's own best (D from the trial's recorded cells)."""
    from study.explain import objective, report, search

    s = _space(tmp_path, MIXTURE, base)
    paper = objective.Paper({"proposed": {"rmse_angle_deg": 1.0}, "hosm-lsm": {"rmse_angle_deg": 2.0}})
    shared = search.Problem("shared", ("hosm-lsm", "proposed"), ("rmse_angle_deg",), paper, s, base)
    per = search.Problem("per-scheme:proposed", ("proposed",), ("rmse_angle_deg",), paper, s, base)

    class _Outcome:
        def __init__(self, problem, trials):
            self.problem, self.trials = problem, trials

        @property
        def best(self):
            return min(self.trials, key=lambda t: t.value)

    own = stages.TrialView("per-scheme:proposed", 0, abs(math.log(1.5)), {"q0": 0.0},
                           {"rmse_angle_deg:proposed": 1.5, "diverged:proposed": False})
    good = stages.TrialView("shared", 7, 9.0, {"q0": 0.1}, {"rmse_angle_deg:proposed": 1.1, "diverged:proposed": False,
                                                          "rmse_angle_deg:hosm-lsm": 50.0, "diverged:hosm-lsm": False})
    t = report.own_best(_Outcome(per, [own]), [_Outcome(shared, [good])])
    assert t.study == "shared" and t.number == 7 and t.value == pytest.approx(math.log(1.1))
    assert report.scheme_distance(good, "hosm-lsm", shared) == pytest.approx(math.log(25.0))
    worse = stages.TrialView("shared", 8, 9.0, {}, {"rmse_angle_deg:proposed": 3.0, "diverged:proposed": False})
    assert report.own_best(_Outcome(per, [own]), [_Outcome(shared, [worse])]) is own


# ---------------------------------------------------------------- each scheme's own settings, alone
def test_own_candidates_cover_each_reading_and_stratify_the_range(tmp_path, base):
    s = _space(tmp_path, MIXTURE, base)
    point = {**s.reference(base), "E9": "reference", "a2": 0.75}
    cand = stages.own_candidates(s, point, ("E9", "a2"), 21, seed=3)
    assert cand[0] == point  # the point itself first: the fit can only keep or lower its D
    assert cand[1] == {**point, "E9": "literal"}  # each other reading with the point's a2 (its own is cand[0])
    moved = {k for c in cand for k in c if c[k] != point[k]}
    assert moved == {"E9", "a2"}  # nothing but the scheme's own settings moves
    for e9 in ("reference", "literal"):
        a2 = sorted(c["a2"] for c in cand[2:] if c["E9"] == e9 and c["a2"] != 0.75)
        assert len(a2) == 9  # (21 - 2) // 2 per reading (the point and the other reading first)
        # a Latin hypercube: one point in each ninth of [0.55, 0.95]
        assert [int((a - 0.55) / (0.4 / 9)) for a in a2] == list(range(9))
    # a mixture on an exact value has no continuous value to draw: that reading is a single point
    mix = stages.own_candidates(s, point, ("qh2_0",), 10, seed=0)
    exact = [c for c in mix if c["qh2_0:exact"] == 0.0]
    ranged = [c for c in mix if c["qh2_0:exact"] == "range"]
    assert len(exact) == 1 and len(ranged) == 9 and all(-0.5 <= c["qh2_0"] <= 0.5 for c in ranged)
    # log-float: uniform in log
    logs = sorted(c["sigma"] for c in stages.own_candidates(s, point, ("sigma",), 12, seed=1)[1:])
    assert [int(math.log(v / 0.002) / (math.log(100.0) / len(logs))) for v in logs] == list(range(len(logs)))


def test_own_fit_solves_each_scheme_alone_and_their_sum_is_the_shared_d(tmp_path, base):
    """D² is a mean over cells and a scheme's cells depend on the shared settings and its own alone: the
    point made of every scheme's best own settings has the D that their separate fits add up to, no more
    than the start's."""
    from study.explain import objective, search

    s = _space(tmp_path, MIXTURE, base)
    paper = objective.Paper({"hosm-ftsm": {"rmse_angle_deg": 4.0}, "proposed": {"rmse_angle_deg": 0.5}})
    shared = search.Problem("shared", ("hosm-ftsm", "proposed"), ("rmse_angle_deg",), paper, s, base)
    per = {p.schemes[0]: stages.Outcome(p) for p in stages.per_scheme_problems(shared)}
    evaluate = lambda runs: batch.evaluate(list(runs))  # noqa: E731
    store = optuna.storages.InMemoryStorage()
    ref = s.reference(base)
    (start,) = search.evaluate_points(shared, [ref], evaluate)
    line = stages.Outcome(replace(shared, name="shared:line"))
    stages.own_stage(store, [line], per, evaluate, n=8, seed=0, resume=False, batch=4, starts=[ref], tag="r")
    (ftsm,), (prop,) = per["hosm-ftsm"].studies, per["proposed"].studies
    assert ftsm.study_name == "own:per-scheme:hosm-ftsm:shared:line-r"
    best = {}
    for name, st in (("hosm-ftsm", ftsm), ("proposed", prop)):
        trials = st.get_trials(deepcopy=False)
        assert {k for t in trials for k in t.params} == ({"E9", "a2"} if name == "hosm-ftsm" else {"sigma"})
        best[name] = min(trials, key=lambda t: t.value)
    composite = line.best
    assert composite.study == "own:shared:line:r"
    assert composite.params["E9"] == best["hosm-ftsm"].params["E9"]
    assert composite.params["sigma"] == best["proposed"].params["sigma"]
    want = math.sqrt((best["hosm-ftsm"].value ** 2 + best["proposed"].value ** 2) / 2)
    assert composite.value == pytest.approx(want, rel=1e-12)
    assert composite.value < start["value"]  # a2, E9 and sigma move D here
    for name in best:  # each scheme's first candidate is the start's own settings: its fit is no worse
        first = per[name].studies[0].get_trials(deepcopy=False)[0]
        assert best[name].value <= first.value
