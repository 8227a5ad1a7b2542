"""``python -m study explain`` end to end on tiny spaces (T = 1 s, two schemes, a few dozen trials):
planted truth, the best.toml round trip through ``simulate``, ``--resume``, seeded determinism, bad input."""

from __future__ import annotations

import math
import textwrap

import pandas as pd
import pytest

from softsmc import batch
from study.__main__ import main
from study.common.io import read_parquet
from study.simulation import config

SCHEMES = ("hosm-lsm", "proposed")
FIXED = ["simulation.T=1.0", "simulation.dt=1e-3", "simulation.decimation=1",
         'schemes.run=["hosm-lsm", "proposed"]', "refinement.T=0.2", "output.recording=false",
         "output.errata_effects=false", "output.ablations=false",
         "output.figure_width_px=400", "output.figure_height_px=300"]
#: the planted configuration the "paper" values are generated from
TRUTH = {"z0": 1.7, "amplitude": 2.3}
TARGETS = "rmse_angle_deg,rmse_velocity_deg_s"


def _space(tmp_path, extra: str = "") -> str:
    fixed = ", ".join(f"'{s}'" for s in FIXED)
    text = f"""
        description = "test space"
        fixed = [{fixed}]
        [params.z0]
        key = "simulation.z0"
        kind = "log-float"
        low = 0.2
        high = 5.0
        source = "test: A4"
        [params.amplitude]
        key = "disturbance.amplitude"
        kind = "log-float"
        low = 0.2
        high = 5.0
        plausible = [0.5, 2.0]
        source = "test: A1"
    """ + extra
    p = tmp_path / "space.toml"
    p.write_text(textwrap.dedent(text))
    return str(p)


@pytest.fixture(scope="module")
def planted(tmp_path_factory):
    """A paper table generated from TRUTH and one explain run fitting it (40 trials)."""
    tmp = tmp_path_factory.mktemp("explain")
    cfg = config.load(sets=FIXED + [f"simulation.z0={TRUTH['z0']}", f"disturbance.amplitude={TRUTH['amplitude']}"])
    m = batch.evaluate([cfg.batch_run(s) for s in SCHEMES])
    m.insert(0, "scheme", list(SCHEMES))
    paper = tmp / "paper.csv"
    m[["scheme", "rmse_angle_deg", "rmse_velocity_deg_s"]].to_csv(paper, index=False)
    space = _space(tmp)
    out = tmp / "out"
    args = ["explain", "--strategy", "joint", "--space", space, "--paper", str(paper), "--targets", TARGETS,
            "--trials", "40",
            "--batch", "8", "--seed", "3", "--workers", "1", "--out", str(out), "--quiet"]
    assert main(args) == 0
    return tmp, out, m.set_index("scheme"), args


def test_planted_truth_is_found(planted):
    _, out, truth, _ = planted
    fit = pd.read_csv(out / "fit.csv")
    assert list(fit.columns[:6]) == ["scheme", "target", "paper", "fitted", "reference", "log_ratio"]
    # the physics of the best reading's runs (issue 21): each run of this tame space is plausible
    assert {"diverged", "peak_pressure_kPa", "plausible"} <= set(fit.columns)
    assert fit["plausible"].all() and not fit["diverged"].any()
    assert len(fit) == len(SCHEMES) * 2
    # the "paper" values are the planted numbers, and the fit reproduces them within 5 %
    for _, r in fit.iterrows():
        assert r["paper"] == pytest.approx(truth.loc[r["scheme"], r["target"]], rel=1e-12)
        assert abs(r["log_ratio"]) < math.log(1.05), r.to_dict()
        assert r["log_ratio"] == pytest.approx(math.log(r["fitted"] / r["paper"]))
    # the reference reading (z0 = 1, amplitude = 1) is further away than the fit
    ref = (fit["reference"] / fit["paper"]).map(math.log).abs()
    assert ref.max() > fit["log_ratio"].abs().max()
    trials, meta = read_parquet(out / "trials.parquet")
    assert len(trials) == 40 and meta["kind"] == "explain-trials"
    assert {"param:z0", "param:amplitude", "value"} <= set(trials.columns)
    assert trials["value"].min() == pytest.approx(math.sqrt((fit["log_ratio"] ** 2).mean()))
    # the first trial is the reference reading (z0 = 1, amplitude = 1), its value D of the reference column
    first = trials.set_index("number").loc[0]
    assert (first["param:z0"], first["param:amplitude"]) == (1.0, 1.0)
    ref_d = math.sqrt(((fit["reference"] / fit["paper"]).map(math.log) ** 2).mean())
    assert first["value"] == pytest.approx(ref_d, rel=1e-12)
    report = (out / "report.md").read_text()
    assert "evidence of consistency, not proof" in report and "| z0 |" in report
    for f in ("best.toml", "summary.md", "optuna.journal", "figures/convergence.png", "figures/importances.png",
              "figures/fig6_best_vs_reference.png"):
        assert (out / f).is_file(), f


def test_best_toml_runs_in_simulate_and_reproduces_the_fitted_numbers(planted):
    tmp, out, _, _ = planted
    sim = tmp / "sim"
    assert main(["simulate", "--config", str(out / "best.toml"), "--out", str(sim), "--quiet"]) == 0
    t2 = pd.read_csv(sim / "table2.csv").set_index("scheme")
    fit = pd.read_csv(out / "fit.csv")
    assert set(t2.index) == set(SCHEMES)
    for _, r in fit.iterrows():
        assert t2.loc[r["scheme"], r["target"]] == pytest.approx(r["fitted"], rel=1e-9), r.to_dict()


def test_resume_continues_the_same_study(planted, tmp_path):
    _, out, _, args = planted
    before, _ = read_parquet(out / "trials.parquet")
    # a copy of the finished folder, resumed with 8 more trials
    import shutil

    again = tmp_path / "again"
    shutil.copytree(out, again)
    a = list(args)
    a[a.index("--out") + 1] = str(again)
    a[a.index("--trials") + 1] = "8"
    assert main(a + ["--resume"]) == 0
    after, _ = read_parquet(again / "trials.parquet")
    assert len(after) == len(before) + 8
    cols = ["number", "value", "param:z0", "param:amplitude"]
    pd.testing.assert_frame_equal(after[cols].iloc[: len(before)], before[cols])
    assert after["value"].min() <= before["value"].min()
    # --trials 0 with --resume rewrites the outputs from the journal: same trials, same fit
    fit = pd.read_csv(again / "fit.csv")
    a[a.index("--trials") + 1] = "0"
    assert main(a + ["--resume"]) == 0
    same, _ = read_parquet(again / "trials.parquet")
    pd.testing.assert_frame_equal(same[cols], after[cols])
    pd.testing.assert_frame_equal(pd.read_csv(again / "fit.csv"), fit)


def test_same_seed_same_result_whatever_the_worker_count(planted, tmp_path):
    tmp, out, _, args = planted
    first, _ = read_parquet(out / "trials.parquet")
    for workers in ("1", "2"):
        a = list(args)
        a[a.index("--out") + 1] = str(tmp_path / f"w{workers}")
        a[a.index("--trials") + 1] = "16"
        a[a.index("--workers") + 1] = workers
        assert main(a) == 0
        again, _ = read_parquet(tmp_path / f"w{workers}" / "trials.parquet")
        cols = ["number", "value", "param:z0", "param:amplitude"]
        pd.testing.assert_frame_equal(again[cols], first[cols].iloc[:16])
    b = list(args)
    b[b.index("--out") + 1] = str(tmp_path / "other")
    b[b.index("--trials") + 1] = "16"
    b[b.index("--seed") + 1] = "4"
    assert main(b) == 0
    other, _ = read_parquet(tmp_path / "other" / "trials.parquet")
    assert not other["param:z0"].equals(first["param:z0"].iloc[:16])


def test_per_scheme_fits_each_scheme_alone(planted, tmp_path):
    tmp, _, _, args = planted
    a = list(args)
    a[a.index("--out") + 1] = str(tmp_path / "per")
    a[a.index("--trials") + 1] = "8"
    assert main(a + ["--per-scheme"]) == 0
    per = pd.read_csv(tmp_path / "per" / "fit_per_scheme.csv")
    assert sorted(set(per["scheme"])) == sorted(SCHEMES) and len(per) == 4
    trials, _ = read_parquet(tmp_path / "per" / "trials.parquet")
    assert sorted(set(trials["study"])) == ["per-scheme:hosm-lsm", "per-scheme:proposed", "shared"]
    assert "Each scheme alone" in (tmp_path / "per" / "report.md").read_text()


@pytest.mark.parametrize(("extra_args", "fragment"), [
    (["--targets", "rmse"], "--targets 'rmse': unknown column(s) ['rmse']"),
    (["--trials", "0"], "--trials 0: must be >= 1 (0 only with --resume"),
    (["--resume"], "holds no optuna.journal"),
    (["--scheduler", "carrier-pigeon"], "scheduler 'carrier-pigeon'"),
    (["--space", "/nonexistent/space.toml"], "search space file not found: /nonexistent/space.toml"),
])  # fmt: skip
def test_bad_input_is_one_line_exit_2(tmp_path, capsys, extra_args, fragment):
    args = ["explain", "--space", _space(tmp_path), "--trials", "2", "--out", str(tmp_path / "o"), "--quiet"]
    args += extra_args
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and fragment in err and "\n" not in err, err
    assert not (tmp_path / "o").exists()


def test_experiment_missing_is_a_one_line_error(tmp_path, capsys, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "study.explain.experiment" else real(name, *a))
    args = ["explain", "--space", _space(tmp_path), "--trials", "2", "--out", str(tmp_path / "o"), "--quiet",
            "--experiment"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --experiment: study.explain.experiment is not installed") and "\n" not in err


def test_budget_runs_whole_batches_until_the_time_is_spent(planted, tmp_path):
    _, _, _, args = planted
    a = [x for x in args if x not in ("--trials", "40")]
    a[a.index("--out") + 1] = str(tmp_path / "budget")
    a[a.index("--batch") + 1] = "4"
    assert main(a + ["--budget", "0.01"]) == 0
    trials, _ = read_parquet(tmp_path / "budget" / "trials.parquet")
    assert len(trials) == 4  # at least one batch is always run; none starts after the budget


def test_experiment_section_is_appended_and_its_files_listed(tmp_path, monkeypatch, capsys):
    """--experiment calls study.explain.experiment.run(out_dir, trials=, seed=, workers=, progress=) on the
    partial output folder and puts the markdown it returns into report.md (the twin search itself is
    tested in test_experiment.py; here a stand-in records the call)."""
    import study.explain.experiment as experiment

    calls = []

    def fake(out_dir, *, trials, seed, workers, progress):
        calls.append((out_dir.name, trials, seed, workers, progress))
        (out_dir / "experiment_fit.csv").write_text("scheme,paper\n")
        return "## The experiment: stand-in section\n\nmarker-12345\n"

    monkeypatch.setattr(experiment, "run", fake)
    out = tmp_path / "o"
    args = ["explain", "--space", _space(tmp_path), "--trials", "2", "--batch", "2", "--seed", "5", "--out", str(out),
            "--quiet", "--experiment", "--experiment-trials", "3", "--workers", "1"]
    assert main(args) == 0
    # the twin search gets its own trial count, not the Table 2 one (its trials cost ~4 CPU-s each)
    assert len(calls) == 1 and calls[0][1:] == (3, 5, 1, False) and ".o.partial-" in calls[0][0]
    report = (out / "report.md").read_text()
    assert "marker-12345" in report and report.index("marker-12345") < report.index("## Files")
    assert "- `experiment_fit.csv`" in report and (out / "experiment_fit.csv").is_file()
    assert "experiment_fit.csv" in capsys.readouterr().out


def test_experiment_trials_below_one_is_refused(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["explain", "--trials", "1", "--experiment", "--experiment-trials", "0", "--out", str(out)]) == 2
    assert capsys.readouterr().err.strip() == "error: --experiment-trials 0: must be >= 1"
    assert not out.exists()


def test_resume_with_other_targets_is_refused_and_leaves_the_folder_whole(planted, tmp_path, capsys):
    import shutil

    _, out, _, args = planted
    again = tmp_path / "again"
    shutil.copytree(out, again)
    before = sorted(p.name for p in again.iterdir())
    journal = (again / "optuna.journal").read_bytes()
    a = list(args)
    a[a.index("--out") + 1] = str(again)
    a[a.index("--targets") + 1] = "rmse_angle_deg"
    assert main(a + ["--resume"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --resume: the study 'shared' fitted --targets rmse_angle_deg,rmse_velocity_deg_s")
    assert sorted(p.name for p in again.iterdir()) == before and (again / "optuna.journal").read_bytes() == journal


def test_cmaes_sampler_is_seeded_and_stays_in_the_space(planted, tmp_path):
    """--sampler cmaes (optuna's CmaEsSampler on the cmaes package): same seed, same trials; inside the ranges."""
    _, _, _, args = planted
    runs = []
    for name in ("c1", "c2"):
        a = list(args)
        a[a.index("--out") + 1] = str(tmp_path / name)
        a[a.index("--trials") + 1] = "16"
        assert main(a + ["--sampler", "cmaes"]) == 0
        runs.append(read_parquet(tmp_path / name / "trials.parquet")[0])
    cols = ["number", "value", "param:z0", "param:amplitude"]
    pd.testing.assert_frame_equal(runs[0][cols], runs[1][cols])
    assert runs[0]["param:z0"].between(0.2, 5.0).all() and runs[0]["param:amplitude"].between(0.2, 5.0).all()
    assert runs[0]["param:z0"].nunique() > 8  # it samples, not repeats the reference


def test_balanced_chunks_split_trials_by_cost_and_keep_each_trial_whole():
    """Trials (consecutive runs on one noise stream and horizon) go whole to the least loaded worker,
    largest first: costs 100, 10, 10, 10, 60 (steps x runs) on two workers give {100} and {60, 10, 10, 10}."""
    from softsmc import SimConfig
    from softsmc.batch import Run
    from study.explain.command import balanced_chunks

    def trial(seed, T):
        return [Run(s, {"config": SimConfig(T=T, dt=0.1, decimation=1)}, noise_seed=seed) for s in ("a", "b")]

    runs = trial(1, 5.0) + trial(2, 0.5) + trial(3, 0.5) + trial(4, 0.5) + trial(5, 3.0)
    chunks = balanced_chunks(runs, 2)
    assert sorted(i for c in chunks for i in c) == list(range(10))
    assert chunks == [[0, 1], [2, 3, 4, 5, 6, 7, 8, 9]]
    assert balanced_chunks(runs, 1) == [list(range(10))]
    assert balanced_chunks(runs[:2], 4) == [[0, 1]]  # never more chunks than trials


def test_journal_is_optunas_format_and_skips_a_line_being_written(tmp_path):
    """The append-only journal (study.explain.search.storage) opens with optuna's own JournalFileBackend
    with every trial, and a reader does not take a half-written last line for a log."""
    import optuna
    from optuna.storages.journal import JournalFileBackend

    from study.explain import search

    path = tmp_path / "j.journal"
    st = optuna.create_study(storage=search.storage(path), study_name="s", sampler=optuna.samplers.RandomSampler(1))
    st.optimize(lambda t: t.suggest_float("x", 0.0, 1.0) ** 2, n_trials=5)
    theirs = optuna.load_study(study_name="s", storage=optuna.storages.JournalStorage(JournalFileBackend(str(path))))
    assert [t.params for t in theirs.trials] == [t.params for t in st.trials] and len(st.trials) == 5
    backend = search._journal_backend_class()(str(path))
    n = len(backend.read_logs(0))
    with open(path, "ab") as f:
        f.write(b'{"op_code": 0, "worker_id": "x", "study_na')  # another process, mid-write
    assert len(backend.read_logs(0)) == n and backend.read_logs(n) == []
    with open(path, "ab") as f:
        f.write(b'me": "t2", "directions": [1]}\n')
    assert backend.read_logs(n) == [{"op_code": 0, "worker_id": "x", "study_name": "t2", "directions": [1]}]


def test_batch_tpe_sampler_samples_what_optunas_tpe_samples():
    """explain's TPE keeps each finished trial's converted parameters; asked in batches (the trials of a
    batch running while the next are sampled), it samples what optuna's TPESampler samples, to the bit."""
    import optuna

    from study.explain import search

    cls = search._batch_tpe_class()
    assert cls is not optuna.samplers.TPESampler  # this optuna converts as 5.x does: the memo is in use

    def params(sampler_cls):
        study = optuna.create_study(sampler=sampler_cls(seed=3, multivariate=True, n_startup_trials=10))
        for _ in range(6):
            asked = [study.ask() for _ in range(8)]
            for t in asked:
                x = t.suggest_float("x", -2.0, 2.0)
                y = t.suggest_float("y", 1e-3, 1.0, log=True)
                c = t.suggest_categorical("c", ["a", "b", "c"])
                n = t.suggest_int("n", 0, 5)
                t.set_user_attr("v", (x - 0.3) ** 2 + abs(math.log10(y) + 1) + (c != "b") + 0.1 * n)
            for t in asked:
                study.tell(t, t.user_attrs["v"])
        return [t.params for t in study.trials], study.sampler

    ours, sampler = params(cls)
    assert ours == params(optuna.samplers.TPESampler)[0] and len(ours) == 48
    assert sum(len(m.at) for m in sampler._converted.values()) >= 38  # finished trials were kept, not reconverted


def test_batch_tpe_observations_are_optunas_for_any_set_of_trials():
    """The kept conversions give, for any set and order of trials (finished, running, lacking a parameter),
    the observation arrays optuna's own conversion gives: the same dtypes and values, bit for bit; a parameter
    of mixed Python types is built from its values as optuna builds it."""
    import numpy as np
    import optuna

    from study.explain import search

    cls = search._batch_tpe_class()
    ours, theirs = cls(seed=0), optuna.samplers.TPESampler(seed=0)
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=5))
    for i in range(30):
        t = study.ask()
        t.suggest_float("x", -1.0, 1.0)
        t.suggest_int("n", 0, 9)
        t.suggest_categorical("c", [1, "a", 2.5])
        if i % 4:
            t.suggest_float("y", 1e-3, 1.0, log=True)
        if i < 25:
            study.tell(t, float(i))
    space = {"x": optuna.distributions.FloatDistribution(-1.0, 1.0), "n": optuna.distributions.IntDistribution(0, 9),
             "c": optuna.distributions.CategoricalDistribution([1, "a", 2.5]),
             "y": optuna.distributions.FloatDistribution(1e-3, 1.0, log=True)}
    trials = study.get_trials(deepcopy=False)
    rng = np.random.default_rng(1)
    for subset in (trials, trials[::-1], [trials[k] for k in rng.permutation(30)[:12]], trials[26:], [],
                   [trials[k] for k in rng.permutation(30)], trials):  # fmt: skip
        for sp in (space, {k: space[k] for k in ("c", "x")}):
            a = ours._get_internal_repr(subset, sp, study)
            b = theirs._get_internal_repr(subset, sp, study)
            assert list(a) == list(b)
            for k in b:
                assert a[k].dtype == b[k].dtype and a[k].tobytes() == b[k].tobytes(), (k, a[k], b[k])
    assert len(ours._converted) == 2 and len(next(iter(ours._converted.values())).at) == 25  # finished only
    mixed = search._Converted(1)
    mixed.add(0, (1,))
    mixed.add(1, (2.5,))
    got = mixed.columns(("p",), [1, 0, -1], [(3,)])["p"]
    assert got.dtype == np.float64 and got.tolist() == [2.5, 1.0, 3.0]
    assert mixed.columns(("p",), [0, 0], [])["p"].dtype == np.int64  # np.asarray([1, 1]), not the kept column's float64


def test_a_remembered_evaluator_runs_each_run_once_and_returns_the_same_rows():
    """The staged search asks for the same run again and again; the evaluator runs it once and looks up its
    repeats, rows in the order asked and equal to the bit to those of a fresh evaluation."""
    from study.explain.command import Remembered

    cfg = config.load(sets=["simulation.T=0.5"])
    a, b = cfg.batch_run("hosm-lsm"), cfg.batch_run("proposed")
    c = config.load(sets=["simulation.T=0.5", "simulation.q0=0.01"]).batch_run("proposed")
    zero = config.load(sets=["simulation.T=0.5", "simulation.q0=-0.0"]).batch_run("hosm-lsm")
    calls = []

    def counted(runs):
        calls.append(len(runs))
        return batch.evaluate(list(runs))

    ev = Remembered(counted)
    first = ev([a, b, a])
    assert calls == [2] and ev.evaluated == 2  # a repeat inside one call is run once
    pd.testing.assert_frame_equal(first, batch.evaluate([a, b, a]))
    again = ev([c, b, zero, a])  # two new runs (q0 = -0.0 is not q0 = 0.0), two looked up, across frames
    assert calls == [2, 2] and ev.evaluated == 4
    pd.testing.assert_frame_equal(again, batch.evaluate([c, b, zero, a]))
    assert ev([b, a]).equals(first.iloc[[1, 0]].reset_index(drop=True)) and calls == [2, 2]
