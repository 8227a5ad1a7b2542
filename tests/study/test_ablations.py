"""The ablation table of the reduced study: present, one row per ablation beside its parent, and every
value recomputed here from the run parquet files with softsmc.metrics."""

from __future__ import annotations

import math

import pandas as pd
import pytest

import softsmc
from softsmc import metrics
from softsmc.schemes import scheme_table
from study.common.io import read_parquet
from study.simulation import ablations, config
from tests.tolerances import HAND_REL

#: the table's numbers round-trip through CSV (pandas writes floats at full precision); the recomputation
#: below uses the same formulas on the same arrays, so only float summation order could differ
RTOL = HAND_REL


@pytest.fixture(scope="module")
def table(reduced):
    out, _, _ = reduced
    return pd.read_csv(out / "ablations.csv")


def test_one_row_per_ablation_with_its_parent_and_the_parts_it_changes(reduced, table):
    out, _, summary = reduced
    assert list(table["scheme"]) == list(softsmc.ablation_names())
    assert summary["ablations"] == list(softsmc.ablation_names())
    reg = scheme_table()
    for _, r in table.iterrows():
        assert r["parent"] == softsmc.get_scheme(r["scheme"]).parent == "proposed"
        assert (out / "runs" / f"{r['scheme']}.parquet").is_file()
        changed = [k for k in ("observer", "surface", "law") if reg.loc[r["scheme"], k] != reg.loc["proposed", k]]
        assert changed, r["scheme"]
        for k in changed:
            assert f"{k}: {reg.loc['proposed', k]} -> {reg.loc[r['scheme'], k]}" in r["changes"]
    assert "adaptation: on -> off" in table.set_index("scheme").loc["proposed-fixed", "changes"]


def _recomputed(out, scheme: str, study_config: dict) -> dict:
    df, meta = read_parquet(out / "runs" / f"{scheme}.parquet")
    m = study_config["metrics"]
    ra, rv = metrics.tracking_rmse(df)
    st = meta["stats"]
    return {
        "rmse_angle_deg": ra,
        "rmse_velocity_deg_s": rv,
        "reaching_time_s": metrics.reaching_time(df["t"], df["s"], m["reaching_tol"], mode=m["reaching"]),
        # chattering: the definition over every step (tv_u / ((steps - 1) dt)), peak pressure in kPa
        "chattering_Nm_s": st["tv_u"] / ((st["steps"] - 1) * meta["run_config"]["sim"]["dt"]),
        "peak_pressure_kPa": st["max_abs_p"] / 1000.0,
    }


def test_values_equal_those_recomputed_from_the_run_files(reduced, table):
    out, cfg, _ = reduced
    parent = _recomputed(out, "proposed", cfg.data)
    for _, r in table.iterrows():
        mine = _recomputed(out, r["scheme"], cfg.data)
        for k in ablations.NUMERIC:
            for got, want in ((r[k], mine[k]), (r[f"{k}_parent"], parent[k])):
                if math.isnan(want):
                    assert math.isnan(got), (r["scheme"], k)
                else:
                    assert got == pytest.approx(want, rel=RTOL), (r["scheme"], k)


def test_the_markdown_and_the_report_sentences_come_from_the_numbers(reduced, table):
    out, _, _ = reduced
    md = (out / "ablations.md").read_text()
    report = (out / "report.md").read_text()
    assert "## Ablations: what each part of the proposed scheme buys" in report
    for _, r in table.iterrows():
        assert f"(`{r['scheme']}`)" in md
        # the sentence quotes the parent's and the ablation's angle RMSE as the table has them
        if not r["diverged"]:
            from study.simulation.tables import fmt

            assert f"RMSE angle {fmt(r['rmse_angle_deg_parent'])} -> {fmt(r['rmse_angle_deg'])} deg" in report
    # the STO-coupled ablation's assumption is named under the table
    assert "proposed-sto" in md and "assumption" in md.split("|")[-1]
    # Table 2 stays the paper's five
    assert list(pd.read_csv(out / "table2.csv")["scheme"]) == list(softsmc.SCHEME_NAMES)


def test_paragraph_counts_what_the_table_says():
    base = {"label": "X", "changes": "law: a -> b", "diverged": False, "t_diverged_s": math.nan,
            "continuity": "YES", "continuity_parent": "YES", "singularity_free": "YES",
            "singularity_free_parent": "YES", "scheme": "x", "parent": "p"}
    vals = {m: 1.0 for m in ablations.NUMERIC} | {f"{m}_parent": 1.0 for m in ablations.NUMERIC}
    t = pd.DataFrame([{**base, **vals, "label": "A", "rmse_angle_deg": 2.0},
                      {**base, **vals, "label": "B", "rmse_angle_deg": 0.5},
                      {**base, **vals, "label": "C", "diverged": True, "t_diverged_s": 3.0}])
    text = "\n".join(ablations.paragraph(t))
    assert "RMSE angle 1 -> 2 deg (x2)" in text
    assert "RMSE angle 1 -> 0.5 deg (x0.5)" in text
    assert "C (law: a -> b) diverges at t = 3 s" in text
    assert ("By more than 1% of the parent's value, the ablations raise / lower: RMSE angle 1 / 1, "
            "RMSE velocity 0 / 0, reaching time 0 / 0, chattering 0 / 0, peak pressure 0 / 0 "
            "(of 2 that ran to the end).") in text
    assert "The largest angle-RMSE increase is A's (1 -> 2 deg)" in text


def test_disabled_ablations_run_nothing():
    assert config.load(sets=["output.ablations=false"]).ablations == ()
    assert ablations.names(config.load(sets=['schemes.run=["proposed"]'])) == softsmc.ablation_names()
    # no parent in the study: no ablation
    assert config.load(sets=['schemes.run=["hosm-lsm"]']).ablations == ()


def test_ablations_follow_their_parents_overrides():
    """--set gains.proposed.* and variants.proposed.* reach the proposed scheme's ablations (that have the key), and
    an ablation's own table is applied after its parent's; other schemes are untouched."""
    from study.simulation import config

    cfg = config.load(sets=["gains.proposed.sigma=0.05", "gains.proposed.kz1=2.5", "gains.proposed-fixed.kz1=3.0",
                            "variants.proposed.E4=literal"])
    assert cfg.gains("proposed").surface.sigma == 0.05 and cfg.gains("proposed").controller.kz1 == 2.5
    fixed = cfg.gains("proposed-fixed")
    assert fixed.surface.sigma == 0.05 and fixed.controller.kz1 == 3.0  # its own override wins
    assert cfg.gains("proposed-sto").surface.sigma == 0.05 and cfg.gains("proposed-sto").controller.kz1 == 2.5
    assert not hasattr(cfg.gains("proposed-lsm").surface, "sigma")  # LSM surface: the key is skipped
    assert cfg.gains("proposed-lsm").controller.kz1 == 2.5
    assert cfg.variants("proposed-fixed").E4 == "literal" and cfg.variants("hosm-lsm").E4 == "reference"
    ref = config.load()
    assert cfg.gains("hosm-lsm") == ref.gains("hosm-lsm") and cfg.gains("sto-lsm") == ref.gains("sto-lsm")
