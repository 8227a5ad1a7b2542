"""Table 2's run metrics (study.simulation.tables.run_metrics) under the metric readings of [metrics] (A6, A9, A10),
against hand values on a four-sample run table, and against softsmc.batch.metrics_of on a real run."""

from __future__ import annotations

import math

import pandas as pd
import pytest

import softsmc
from study.simulation import config, tables

RUN = pd.DataFrame({
    "t": [0.0, 0.1, 0.2, 0.3],
    "qd": [0.0, 0.0, 0.0, 0.0], "q": [0.01, 0.0, 0.0, 0.01], "q_meas": [0.03, 0.01, -0.01, 0.01],
    "qd_dot": [1.0, 1.0, 1.0, 1.0], "qdot": [1.0, 1.2, 1.0, 1.0], "qh2": [0.0, 1.0, 1.0, 1.0],
    "s": [2.0, 1.0, -0.05, 0.08],
})  # fmt: skip


def _metrics(**readings) -> dict:
    m = {"reaching_tol": 0.05, "reaching": "relative", "angle_rmse": "true", "velocity_rmse": "true",
         "divergence": "bound", **readings}  # fmt: skip
    return tables.run_metrics(RUN, {"metrics": m})


def test_run_metrics_hand_values_for_every_reading():
    ref = _metrics()
    assert ref["rmse_angle_deg"] == pytest.approx(math.degrees(math.sqrt(2e-4 / 4)), rel=1e-12)  # 0.01^2 twice
    assert ref["rmse_velocity_deg_s"] == pytest.approx(math.degrees(math.sqrt(0.04 / 4)), rel=1e-12)
    assert ref["reaching_time_s"] == 0.2  # bound 0.05 x |s(0)| = 0.1: outside up to sample 1
    meas = _metrics(angle_rmse="measured")["rmse_angle_deg"]
    assert meas == pytest.approx(math.degrees(math.sqrt((9e-4 + 1e-4 + 1e-4 + 1e-4) / 4)), rel=1e-12)
    obs = _metrics(velocity_rmse="observer")["rmse_velocity_deg_s"]
    assert obs == pytest.approx(math.degrees(math.sqrt(1.0 / 4)), rel=1e-12)  # only sample 0 is off, by 1
    # absolute: the bound is reaching_tol itself; |s| = 0.08 at the end
    assert math.isnan(_metrics(reaching="absolute")["reaching_time_s"])
    assert _metrics(reaching="absolute", reaching_tol=0.08)["reaching_time_s"] == 0.2  # inclusive
    assert _metrics(reaching="zero-crossing")["reaching_time_s"] == 0.2  # s(0) > 0, first below 0 at sample 2


def test_table2_metrics_equal_the_batch_definition_under_the_readings():
    """simulate's Table 2 (a run table of simulate) and softsmc.batch.metrics_of give the same numbers
    under the non-reference readings, with noise on."""
    from softsmc.batch import metrics_of

    cfg = config.load(sets=["simulation.T=0.3", "noise.sigma=0.01", "noise.seed=3"],
                      variants=["A6=zero-crossing", "A9=measured", "A10=observer"])
    res = softsmc.simulate("hosm-lsm", **cfg.simulate_kwargs("hosm-lsm"))
    got = tables.run_metrics(res.to_pandas(), cfg.data)
    want = metrics_of(res, cfg.batch_run("hosm-lsm"))
    assert got == {k: want[k] for k in got}
    ref = tables.run_metrics(res.to_pandas(), config.load(sets=["simulation.T=0.3"]).data)
    assert got["rmse_angle_deg"] != ref["rmse_angle_deg"] and got["rmse_velocity_deg_s"] != ref["rmse_velocity_deg_s"]


def test_simulate_variant_a9_changes_table2_and_old_studies_still_read(tmp_path, tiny_sets):
    """``simulate --variant A9=measured --variant A10=observer`` with measurement noise: Table 2's RMSE columns
    change, the runs do not; a study folder written before the readings (its stored [metrics] has
    reaching_relative) is read under the reference readings."""
    import json

    from study import __main__ as cli
    from study.common.io import read_parquet, write_parquet

    sets = [a for s in [*tiny_sets, "noise.sigma=0.01"] for a in ("--set", s)]
    ref, alt = tmp_path / "ref", tmp_path / "alt"
    assert cli.main(["simulate", "--out", str(ref), "--quiet", *sets]) == 0
    assert cli.main(["simulate", "--out", str(alt), "--quiet", *sets, "--variant", "A9=measured",
                     "--variant", "A10=observer"]) == 0  # fmt: skip
    a, b = pd.read_csv(ref / "table2.csv"), pd.read_csv(alt / "table2.csv")
    assert (a["rmse_angle_deg"] != b["rmse_angle_deg"]).all()
    assert (a["rmse_velocity_deg_s"] != b["rmse_velocity_deg_s"]).all()
    assert (a["reaching_time_s"].fillna(-1) == b["reaching_time_s"].fillna(-1)).all()
    run_a, _ = read_parquet(ref / "runs" / "proposed.parquet")
    run_b, _ = read_parquet(alt / "runs" / "proposed.parquet")
    pd.testing.assert_frame_equal(run_a, run_b)
    # the same study as an older version stored it
    for path in (ref / "runs").glob("*.parquet"):
        df, meta = read_parquet(path)
        m = meta["study_config"]["metrics"]
        for key in ("reaching", "angle_rmse", "velocity_rmse", "divergence"):
            del m[key]
        m["reaching_relative"] = True
        write_parquet(df, path, json.loads(json.dumps(meta)))
    pd.testing.assert_frame_equal(tables.table2_from_dir(ref).reset_index(drop=True), a, check_dtype=False)
