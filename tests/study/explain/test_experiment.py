"""``explain --experiment``: the twin evaluation, the stiffness sweep, the joint search and their outputs."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from study.common.errors import StudyError
from study.explain import experiment as ex
from study.explain import experiment_ecoflex as ecoflex
from study.explain.experiment_eval import (
    STOPPED_LOG_RATIO,
    TwinParams,
    distance,
    log_ratios,
    run_scheme,
    standstill_rmse,
)

#: a plan small enough for a test: one scheme, two stiffnesses, 1.5 s runs
TINY = ex.Plan(stiffness=(1e-3, 1e-2), models=("paper",), duration=1.5, schemes=("proposed",))


# ---------------------------------------------------------------- physics
def test_a_model_that_knows_the_elastomer_tracks_far_better():
    """On the default twin (k_e = 0.013 N m/rad) the paper's model (36) leaves the elastomer to the slow
    disturbance estimate and the actuator barely moves; the model with k_e q + c_e q' + full gravity tracks
    (docs/experiment.md: 44 vs 6 deg over 40 s). Over 8 s the gap is a factor of more than 4."""
    paper = run_scheme(TwinParams(model="paper"), "proposed", 8.0)
    twin = run_scheme(TwinParams(model="twin"), "proposed", 8.0)
    assert paper["stop_reason"] == twin["stop_reason"] == "completed"
    assert paper["ticks"] == twin["ticks"] == 1600  # 8 s at 200 Hz
    assert twin["rmse_deg"] < paper["rmse_deg"] / 4
    assert paper["rmse_deg"] > 30.0  # the q_d the actuator never follows: 0 -> 0.8 rad ramp


def test_a_softer_elastomer_lowers_the_rmse_with_either_model():
    """Less unmodelled (paper model) or less to compensate (twin model) stiffness tracks better. Over 10 s,
    k_e = 3e-4 (the Ecoflex beam estimate) against the twin's effective 0.013 N m/rad: measured here
    36.9 vs 47.8 deg (paper model) and 2.4 vs 7.5 deg (twin model); asserted with margin."""
    rmse = {(k, m): run_scheme(TwinParams(stiffness=k, model=m), "proposed", 10.0)["rmse_deg"]
            for k in (3e-4, 0.013) for m in ("paper", "twin")}
    assert rmse[3e-4, "paper"] < rmse[0.013, "paper"] - 5.0
    assert rmse[3e-4, "twin"] < rmse[0.013, "twin"] / 2


def test_exact_calibration_removes_the_linear_maps_error():
    """With a perfect volts -> angle map the measured-angle RMSE equals the true-angle RMSE to the ADC
    quantisation (0.09 deg per LSB, 1 LSB noise); the linear default map is up to 7.4 deg off."""
    p = TwinParams(model="twin", calibration="exact")
    r = run_scheme(p, "proposed", 4.0)
    assert abs(r["rmse_deg"] - r["rmse_true_deg"]) < 0.2
    lin = run_scheme(TwinParams(model="twin"), "proposed", 4.0)
    assert abs(lin["rmse_deg"] - lin["rmse_true_deg"]) > abs(r["rmse_deg"] - r["rmse_true_deg"])


# ---------------------------------------------------------------- same number as the experiment path
def test_evaluation_equals_the_experiment_commands_analysis(tmp_path):
    """The in-memory evaluation gives the number `python -m study experiment --rig sim` + its analysis
    writes, for non-default settings passed the command's way (--set, --controller-model)."""
    from study.__main__ import main

    out = tmp_path / "runs"
    rc = main(["experiment", "--rig", "sim", "--scheme", "hosm-lsm", "--duration", "2", "--out", str(out),
               "--controller-model", "twin", "--set", "twin.mechanics.stiffness=0.002",
               "--set", "twin.chamber.valve_delay_on=0.01", "--set", "twin.chamber.valve_delay_off=0.01",
               "--set", "pressure.hysteresis_band=500.0"])
    assert rc == 0
    tab = pd.read_csv(out / "latest" / "analysis" / "experiment_rmse.csv")
    ours = run_scheme(TwinParams(stiffness=0.002, valve_delay=0.01, band=500.0, model="twin"), "hosm-lsm", 2.0)
    assert ours["rmse_deg"] == pytest.approx(float(tab["rmse_angle_deg"].iloc[0]), rel=1e-5)  # CSV: 6 digits
    assert ours["rmse_true_deg"] == pytest.approx(float(tab["rmse_angle_true_deg"].iloc[0]), rel=1e-5)


# ---------------------------------------------------------------- objective, thresholds, Ecoflex
def test_distance_is_the_rms_log_ratio_and_charges_stopped_runs():
    paper = {"a": 2.0, "b": 4.0}
    rows = pd.DataFrame({"scheme": ["a", "b"], "rmse_deg": [2.0 * math.e, 4.0 / math.e],
                         "stop_reason": ["completed", "completed"]})
    assert list(log_ratios(rows, paper)) == pytest.approx([1.0, -1.0])
    assert distance(rows, paper) == pytest.approx(1.0)
    rows.loc[1, "stop_reason"] = "sensor_out_of_range"
    assert distance(rows, paper) == pytest.approx(math.sqrt((1.0 + STOPPED_LOG_RATIO ** 2) / 2))


def test_thresholds_take_the_largest_stiffness_that_reaches_the_printed_rmse():
    still = standstill_rmse(40.0)
    sw = pd.DataFrame({"stiffness": [1e-4, 1e-3, 1e-2] * 3, "model": ["paper"] * 9,
                       "scheme": ["a"] * 3 + ["b"] * 3 + ["c"] * 3,
                       "rmse_deg": [1.0, 2.9, 9.0, 5.0, 6.0, 7.0, still, 1.01 * still, 0.99 * still],
                       "paper_deg": [3.0] * 3 + [4.0] * 6, "stop_reason": ["completed"] * 9})
    th = ex.thresholds(sw, 40.0).set_index("scheme")
    assert th.loc["a", "k_reached"] == 1e-3
    assert math.isnan(th.loc["b", "k_reached"])
    assert (th.loc["b", "min_rmse_deg"], th.loc["b", "k_at_min"]) == (5.0, 1e-4)
    assert list(th["moves"]) == [True, True, False]  # c stays within 2 % of standing still


def test_standstill_rmse_by_hand():
    """q_d = 0.8 - 0.4 cos(0.5 t) - 0.4 exp(-0.5 t) sampled at 200 Hz over 40 s, against q = 0."""
    t = np.arange(8000) / 200.0
    qd = 0.8 - 0.4 * np.cos(0.5 * t) - 0.4 * np.exp(-0.5 * t)
    assert standstill_rmse(40.0) == pytest.approx(math.degrees(math.sqrt(np.mean(qd ** 2))), rel=1e-12)


def test_ecoflex_band_by_hand():
    """k_e = E I / L: central E = 100 kPa, I = W h^3/3 with W = 15 mm, h = H3 - H1 = 4 mm, L = 0.1 m;
    low 40 kPa, I = W h^3/12, L = 14 x 10 mm; high 150 kPa, I = W H3^3/12, L = 0.1 m."""
    e = ecoflex.estimate()
    assert e.central == pytest.approx(100e3 * 0.015 * 0.004 ** 3 / 3 / 0.1)  # 3.2e-4
    assert e.low == pytest.approx(40e3 * 0.015 * 0.004 ** 3 / 12 / 0.14)  # 2.29e-5
    assert e.high == pytest.approx(150e3 * 0.015 * 0.011 ** 3 / 12 / 0.1)  # 2.50e-3
    assert e.modulus_100_pa == pytest.approx(68947.57, rel=1e-6)  # 10 psi
    assert e.e_neo_hookean_pa == pytest.approx(3 * 68947.57 / 1.75, rel=1e-6)
    assert e.low < e.central < e.high < 0.013  # the beam band lies below the twin's effective stiffness


# ---------------------------------------------------------------- search and outputs
def test_search_is_seed_deterministic():
    a = ex.search(3, seed=11, plan=TINY)
    b = ex.search(3, seed=11, plan=TINY)
    pd.testing.assert_frame_equal(a, b)
    c = ex.search(3, seed=12, plan=TINY)
    assert not a[list(ex.SPACE)].equals(c[list(ex.SPACE)])
    assert set(ex.SPACE) <= set(a.columns) and {"trial", "value", "rmse_proposed"} <= set(a.columns)
    for name, (kind, lo, hi, *_r) in ex.SPACE.items():  # every trial inside the declared space
        if kind == "cat":
            assert a[name].isin(lo).all()
        else:
            assert a[name].between(lo, hi).all()


def test_run_writes_its_files_and_returns_a_section(tmp_path):
    from study.common.io import read_parquet

    md = ex.run(tmp_path, trials=2, seed=0, workers=1, progress=False, plan=TINY)
    sw = pd.read_csv(tmp_path / "experiment_sweep.csv")
    assert {"stiffness", "scheme", "rmse_deg", "paper_deg"} <= set(sw.columns)
    assert sorted(sw["stiffness"]) == [1e-3, 1e-2] and (sw["paper_deg"] == 3.169).all()  # proposed, printed
    fit = pd.read_csv(tmp_path / "experiment_fit.csv")
    assert list(fit.columns)[:5] == ["scheme", "paper", "fitted", "reference", "log_ratio"]
    assert fit["log_ratio"].iloc[0] == pytest.approx(math.log(fit["fitted"].iloc[0] / fit["paper"].iloc[0]),
                                                     rel=1e-5)  # CSV: 6 digits
    trials, meta = read_parquet(tmp_path / "experiment_trials.parquet")
    assert trials["search"].value_counts().to_dict() == {"joint": 2, "paper-model": 1} and meta["seed"] == 0
    assert (trials.loc[trials["search"] == "paper-model", "model"] == "paper").all()
    assert (tmp_path / "experiment_stiffness.png").stat().st_size > 10_000
    best = pd.read_csv(tmp_path / "experiment_best_trials.csv")  # what docs/explain commits
    for name, rows in best.groupby("search"):
        mine = trials[trials["search"] == name]
        assert len(rows) == min(10, len(mine)) and rows["value"].is_monotonic_increasing
        assert rows["value"].iloc[0] == pytest.approx(mine["value"].min(), rel=1e-5)
    assert md.startswith("## ") and "### Stiffness sweep" in md and "consistency, not proof" in md
    assert "doi:10.1089/soro.2015.0002" in md  # the Ecoflex source is cited


def test_bad_input_is_one_line_exit_2(tmp_path, capsys):
    assert ex.main(["--out", str(tmp_path / "o"), "--workers", "0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --workers = 0") and err.count("\n") == 1
    with pytest.raises(StudyError, match="--trials = 0"):
        ex.run(tmp_path, trials=0, seed=0, workers=1, progress=False, plan=TINY)
    with pytest.raises(ValueError, match="model = 'exact'"):
        TwinParams(model="exact")


def test_worker_processes_give_the_same_numbers():
    """Each run is seeded by twin.toml, so spreading the runs over worker processes changes nothing."""
    from study.explain.experiment_eval import evaluate_many

    items = [(TwinParams(model="twin", noise_lsb=2.0), "proposed"), (TwinParams(band=300.0), "sto-lsm")]
    two, one = (pd.DataFrame(evaluate_many(items, duration=1.0, workers=w)) for w in (2, 1))
    pd.testing.assert_frame_equal(two, one, check_exact=True)  # NaN (no 2-period window in 1 s) equal to NaN
