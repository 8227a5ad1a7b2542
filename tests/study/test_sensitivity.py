"""The sensitivity study, reduced: two alternatives on a short horizon."""

from __future__ import annotations

import pandas as pd
import pytest
from PIL import Image

from study import __main__ as cli
from study.common.io import StudyError
from study.simulation import sensitivity, tables


def test_reduced_sensitivity_end_to_end(tmp_path, capsys):
    out = tmp_path / "sens"
    rc = cli.main(["sensitivity", "--out", str(out), "--quiet", "--set", "simulation.T=1.0",
                   "--set", "refinement.T=0.2", "--set", 'schemes.run=["hosm-lsm", "proposed"]',
                   "--only", "E6-literal", "--only", "tol-0.2", "--only", "E1-literal"])
    assert rc == 0
    table = pd.read_csv(out / "sensitivity.csv")
    assert list(table["alternative"].unique()) == ["E6-literal", "tol-0.2", "E1-literal"]
    assert set(table["scheme"]) == {"hosm-lsm", "proposed"}
    for m in tables.NUMERIC:
        assert {m, f"{m}_reference", f"{m}_change"} <= set(table.columns)
    ref = pd.read_csv(out / "reference_table2.csv").set_index("scheme")
    t = table.set_index(["alternative", "scheme"])
    # E6 touches only the proposed scheme: HOSM+LSM is unchanged
    assert t.loc[("E6-literal", "hosm-lsm"), "rmse_angle_deg_change"] == 0.0
    # the tolerance changes the reaching time only
    assert t.loc[("tol-0.2", "proposed"), "rmse_angle_deg"] == ref.loc["proposed", "rmse_angle_deg"]
    assert t.loc[("tol-0.2", "proposed"), "reaching_time_s"] <= ref.loc["proposed", "reaching_time_s"]
    # E1 literal diverges: a result, not a crash
    assert t.loc[("E1-literal", "proposed"), "diverged"]
    assert "diverged at" in (out / "sensitivity.md").read_text()
    with Image.open(out / "sensitivity.png") as im:
        assert im.size == (1600, 1000)
    assert (out / "alternatives" / "E6-literal.csv").is_file()


def test_every_listed_alternative_is_a_valid_override():
    from study.simulation import config

    cfg = config.load()
    names = [a.name for a in sensitivity.ALTERNATIVES]
    assert len(names) == len(set(names))
    for alt in sensitivity.ALTERNATIVES:
        cfg.with_(sets=alt.sets)
    concerns = {a.concerns for a in sensitivity.ALTERNATIVES}
    assert {"E1", "E2", "E3", "E4", "E5", "E6", "E7", "E9", "E10", "E11", "N1", "A1", "A4", "A6", "A9",
            "A10"} <= concerns


def test_metric_readings_have_generated_alternatives_that_reuse_the_reference_runs():
    """One alternative per non-reference metric reading of softsmc.readings (A6, A9, A10), each only a
    metrics.* override, so it reuses the reference runs; A11 (it changes the runs) has none, and an
    override of metrics.divergence is never taken for metrics-only."""
    from softsmc.readings import READINGS

    by_name = {a.name: a for a in sensitivity.ALTERNATIVES}
    for r in READINGS.values():
        for reading, text in r.choices.items():
            name = f"{r.id}-{reading}"
            if reading == r.reference or r.simulates:
                assert name not in by_name
                continue
            alt = by_name[name]
            assert alt.sets == (f"metrics.{r.key}={reading}",) and alt.what == text and alt.metrics_only
    assert not sensitivity.Alternative("x", "A11", "", ("metrics.divergence=never",)).metrics_only
    assert sensitivity.Alternative("x", "A6", "", ("metrics.reaching_tol=0.1",)).metrics_only


def test_unknown_alternative_lists_the_names():
    with pytest.raises(StudyError, match=r"valid: \['E1-literal'"):
        sensitivity.get_alternatives(["E8-literal"])


def test_every_erratum_reading_has_a_generated_alternative():
    from softsmc import ERRATA

    by_name = {a.name: a for a in sensitivity.ALTERNATIVES}
    for eid, e in ERRATA.items():
        others = [r for r in e.choices if r != e.reference]
        assert len(e.choices) < 2 or others, eid
        for reading in others:
            alt = by_name[f"{eid}-{reading}"]
            assert alt.concerns == eid and alt.sets == (f"variants.{eid}={reading}",)
            assert alt.what == e.choices[reading]
    # generated, not kept by hand: the erratum alternatives are exactly the registry's readings
    errata = [a for a in sensitivity.ALTERNATIVES if a.concerns in ERRATA]
    assert len(errata) == sum(len(e.choices) - 1 for e in ERRATA.values())
    assert sensitivity.erratum_alternatives() == tuple(errata)
