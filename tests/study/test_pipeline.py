"""The reduced study end to end: files, schemas, Table 2 recomputed from the files, figures."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pandas as pd
import pytest
from PIL import Image

import softsmc
from softsmc import core, metrics
from study import __main__ as cli
from study.common.io import read_parquet
from study.simulation import config, drawing, figures, tables
from study.simulation.runs import DERIVED
from tests.tolerances import HAND_ABS, HAND_REL

PHASES = {"simulation", "tables", "figures", "recording", "errata_effects", "report", "total"}


def test_every_output_is_written(reduced):
    out, cfg, summary = reduced
    for s in cfg.schemes:
        assert (out / "runs" / f"{s}.parquet").is_file()
    for name in ("runs/refinement.parquet", "table2.csv", "table2.md", "report.md", "timings.json",
                 "recordings/simulation.rrd"):
        assert (out / name).is_file(), name
    assert not list(out.parent.glob(".simulation.partial-*"))
    timings = json.loads((out / "timings.json").read_text())["timings_s"]
    assert set(timings) == PHASES
    assert all(v >= 0 for v in timings.values())
    assert summary["timings_s"] == timings


def test_run_tables_hold_every_sample_and_the_config(reduced):
    out, cfg, _ = reduced
    for s in cfg.schemes:
        df, meta = read_parquet(out / "runs" / f"{s}.parquet")
        assert list(df.columns) == ["scheme", *core.SIGNALS, *DERIVED]
        assert len(df) == 2000  # 2 s at 1e-4 s, every 10th step: 1 kHz
        np.testing.assert_allclose(df["t"].to_numpy(), np.arange(2000) * 1e-3, rtol=0, atol=HAND_ABS)
        assert (df["scheme"] == s).all()
        assert meta["softsmc_version"] == softsmc.__version__
        assert meta["study_config"] == json.loads(json.dumps(cfg.data))
        assert meta["run_config"]["variants"] == cfg.variants(s).as_dict()
        for sig in softsmc.get_scheme(s).absent:
            assert df[sig].isna().all()
        np.testing.assert_array_equal(df["err_q"], df["q"] - df["qd"])


def test_table2_schema_and_paper_values(reduced):
    out, cfg, _ = reduced
    t2 = pd.read_csv(out / "table2.csv")
    assert list(t2.columns) == list(tables.COLUMNS)
    assert list(t2["scheme"]) == list(cfg.schemes)
    paper = pd.read_csv(softsmc.params.data_dir() / "paper" / "table2.csv").set_index("scheme")
    for _, r in t2.iterrows():
        for m in tables.NUMERIC:
            assert r[f"{m}_paper"] == paper.loc[r["scheme"], m]
            assert r[f"{m}_diff"] == pytest.approx(r[m] - r[f"{m}_paper"], rel=HAND_REL, nan_ok=True)
        for f in tables.FLAGS:
            assert r[f"{f}_paper"] == paper.loc[r["scheme"], f]
            assert r[f"{f}_agrees"] == (r[f] == r[f"{f}_paper"])
    md = (out / "table2.md").read_text()
    for label in t2["label"]:
        assert f"| {label}" in md


def test_table2_equals_metrics_recomputed_from_the_files(reduced):
    """An independent recomputation from the parquet files, straight from the definitions."""
    out, cfg, _ = reduced
    t2 = pd.read_csv(out / "table2.csv").set_index("scheme")
    ref, _ = read_parquet(out / "runs" / "refinement.parquet")
    tol = cfg["metrics"]["reaching_tol"]
    for s in cfg.schemes:
        df, _ = read_parquet(out / "runs" / f"{s}.parquet")
        rmse_q = math.degrees(np.sqrt(np.mean((df["qd"] - df["q"]) ** 2)))
        rmse_v = math.degrees(np.sqrt(np.mean((df["qd_dot"] - df["qdot"]) ** 2)))
        # reaching time (A6) straight from its definition: the first time after which |s| <= tol |s(0)|
        a = np.abs(df["s"].to_numpy())
        inside = a <= tol * (a[0] if a[0] != 0 else 1.0)
        last_out = np.flatnonzero(~inside)
        tr = (math.nan if not inside[-1] else
              float(df["t"].iloc[0] if last_out.size == 0 else df["t"].iloc[last_out[-1] + 1]))
        row = t2.loc[s]
        assert row["rmse_angle_deg"] == pytest.approx(rmse_q, rel=HAND_REL)
        assert row["rmse_velocity_deg_s"] == pytest.approx(rmse_v, rel=HAND_REL)
        assert row["reaching_time_s"] == pytest.approx(tr, rel=HAND_REL, nan_ok=True)
        rows = ref[ref["scheme"] == s].sort_values("dt")
        assert list(rows["dt"]) == sorted(cfg["refinement"]["dts"])
        jumps = [metrics.jump_quantile(np.asarray(h), cfg["refinement"]["jump_quantile"]) for h in rows["du_hist"]]
        cont, slope = metrics.continuity(rows["dt"], jumps)
        peaks = rows["max_abs_u"] if "singular_term" in softsmc.get_scheme(s).absent else rows["max_singular_term"]
        sing, _ = metrics.singularity(rows["dt"], peaks, rows["zero_base_events"].sum(),
                                      rows["min_neg_power_base"].min())
        assert row["continuity"] == ("YES" if cont else "NO")
        assert row["singularity_free"] == ("NO" if sing else "YES")
        assert row["continuity_slope"] == pytest.approx(slope, rel=HAND_REL)
        # the A7 slope by hand: least squares of log(jump) on log(dt)
        assert slope == pytest.approx(np.polyfit(np.log(rows["dt"]), np.log(jumps), 1)[0], rel=HAND_REL)
        assert not row["diverged"]


def test_table2_from_files_matches_the_written_table(reduced):
    out, _, _ = reduced
    again = tables.table2_from_dir(out)
    written = pd.read_csv(out / "table2.csv")
    pd.testing.assert_frame_equal(again.reset_index(drop=True), written, check_dtype=False)


def test_sto_lsm_is_discontinuous_and_ftsm_singular(reduced):
    """The two qualitative facts A7 must detect even in the reduced run (else the test is blind)."""
    out, _, _ = reduced
    t2 = pd.read_csv(out / "table2.csv").set_index("scheme")
    assert t2.loc["sto-lsm", "continuity"] == "NO"
    assert t2.loc["proposed", "continuity"] == "YES"
    assert t2.loc["hosm-ftsm", "singularity_free"] == "NO"
    assert t2.loc["proposed", "singularity_free"] == "YES"


def test_figures_exist_with_the_configured_size(reduced):
    out, cfg, _ = reduced
    for name in figures.FIGURES:
        path = out / "figures" / f"{name}.png"
        assert path.stat().st_size > 20_000, name
        with Image.open(path) as im:
            assert im.size == (cfg["output"]["figure_width_px"], cfg["output"]["figure_height_px"])
            # not blank: many distinct colours
            assert len(im.convert("RGB").getcolors(maxcolors=1 << 20) or []) > 50


def test_figures_command_redraws_from_the_files(reduced, tmp_path, capsys):
    out, _, _ = reduced
    dest = tmp_path / "figs"
    assert cli.main(["figures", "--from", str(out), "--out", str(dest)]) == 0
    assert sorted(p.name for p in dest.iterdir()) == sorted([".softsmc-manifest.json"]
                                                            + [f"{n}.png" for n in figures.FIGURES])
    assert "wrote" in capsys.readouterr().out


def test_report_checks_claims_and_lists_errata_and_assumptions(reduced):
    out, _, _ = reduced
    text = (out / "report.md").read_text()
    assert "## The paper's claims" in text
    for eid in softsmc.ERRATA:
        assert f"| {eid} |" in text
    for aid in range(1, 12):  # A1-A8 and the metric readings A9-A11 (issue 21)
        assert f"| A{aid} |" in text
    assert "ordering of the schemes by angle RMSE" in text


@pytest.mark.parametrize(("sets", "variants"), [
    ((), ()), ((), ("literal",)), (("simulation.dt=2e-5",), ("A11=never", "A9=measured")),
    (("variants.hosm-ftsm.E9=literal", 'schemes.run=["hosm-ftsm", "proposed"]'), ())])
def test_the_configuration_embedded_in_the_runs_resolves_to_itself(sets, variants):
    """The outputs are computed from the folder: the configuration the runs embed (JSON) gives back the same
    StudyConfig, whatever the overrides were."""
    cfg = config.load(sets=sets, variants=variants)
    again = config.from_resolved(json.loads(json.dumps(cfg.data)), cfg.source)
    assert again.data == cfg.data and again.schemes == cfg.schemes and again.source == cfg.source
    assert again.simulate_kwargs("proposed", with_noise=False) == cfg.simulate_kwargs("proposed", with_noise=False)


def test_every_output_is_computed_from_the_runs_alone(tmp_path, tiny_sets):
    """write_outputs reads runs/ only: on a folder holding just the runs it writes the same tables and report."""
    from study.simulation import command, outputs

    out = tmp_path / "sim"
    command.run_study(command.SimulateRun.of(config.load(sets=tiny_sets), out, progress=False))
    before = {n: (out / n).read_bytes() for n in ("table2.csv", "table2.md", "report.md")}
    bare = tmp_path / "bare"
    shutil.copytree(out / "runs", bare / "runs")
    written, timings = outputs.write_outputs(bare)
    assert {"table2.csv", "table2.md", "report.md", "figures/"} <= set(written)
    assert {n: (bare / n).read_bytes() for n in before} == before
    assert set(timings) == {"tables", "figures", "report"}


def test_the_cheaper_drawing_settings_change_no_pixel(reduced, tmp_path):
    """figures.FAST (titles placed at the top of their axes, not by measuring the tick labels) and the PNG
    level PNG_LEVEL: the same pixels as matplotlib's defaults, in every figure of the reduced study."""
    import matplotlib

    out, cfg, _ = reduced
    written = {n: np.asarray(Image.open(out / "figures" / f"{n}.png").convert("RGB")) for n in figures.FIGURES}
    runs, refinement, study_config, stats = tables.load_runs(out)
    st = figures._Style(runs, study_config, tables.table2(runs, refinement, study_config, stats), drawing.looks(runs))
    with matplotlib.rc_context({k: matplotlib.rcParamsDefault[k] for k in figures.FAST}):
        for name, fn in zip(figures.FIGURES, (figures.fig3, figures.fig4, figures.fig5, figures.fig6,
                                              figures.fig7, figures.fig8), strict=True):
            fn(st).savefig(tmp_path / f"{name}.png", dpi=st.dpi)
            default = np.asarray(Image.open(tmp_path / f"{name}.png").convert("RGB"))
            np.testing.assert_array_equal(written[name], default, err_msg=name)


def test_run_tables_are_written_without_dictionary_pages(reduced):
    """The float signals hardly repeat: plain pages (issue 24: the dictionary attempt cost five times the write);
    the table read back is the run table all the same (test_run_tables_hold_every_sample_and_the_config)."""
    import pyarrow.parquet as pq

    out, cfg, _ = reduced
    md = pq.read_metadata(out / "runs" / f"{cfg.schemes[0]}.parquet")
    for i in range(md.num_columns):
        col = md.row_group(0).column(i)
        assert not col.has_dictionary_page and "RLE_DICTIONARY" not in col.encodings, col.path_in_schema


def test_background_hands_back_the_value_its_time_and_its_exception():
    """outputs.Background: the errata reruns beside the recording; result() waits, an error is raised in the caller."""
    import time

    from study.simulation.outputs import Background

    job = Background(lambda: (time.sleep(0.05), 42)[1])
    value, seconds = job.result()
    assert value == 42 and seconds >= 0.05

    def broken():
        raise KeyError("E7")

    with pytest.raises(KeyError, match="E7"):
        Background(broken).result()
