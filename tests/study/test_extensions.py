"""The study driven by the registry: a scheme the paper does not report (an extension) shows "n/a" where the
paper has no value and takes no part in the paper's claims; claims and rankings are keyed by scheme ids; the
settings know a scheme registered at run time; ``--plugin`` failures are one line."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import softsmc
from softsmc.schemes import SchemeSpec, register, unregister
from study.montecarlo import summary
from study.simulation import config, report, tables

EXT = "sto-ftsm"


@pytest.fixture
def extension():
    """STO (22) + FTSM (27) + STC (29): a composition of the paper's parts, neither in the paper nor an ablation."""
    spec = register(SchemeSpec(EXT, "STO+FTSM", "#000000", "sto", "ftsm", "stc",
                               gains_from=(None, "hosm-ftsm", "hosm-ftsm"), doc="test-only composition"))  # fmt: skip
    yield spec
    unregister(EXT)


def test_an_extension_shows_na_and_takes_no_part_in_the_claims(reduced, extension):
    out, _, _ = reduced
    runs, refinement, cfg, stats = tables.load_runs(out)
    base = tables.table2(runs, refinement, cfg, stats)
    # the extension: HOSM+FTSM's run under another id (the numbers do not matter, the paper has none)
    runs = {**runs, EXT: runs["hosm-ftsm"]}
    ref = refinement[refinement["scheme"] == "hosm-ftsm"].assign(scheme=EXT)
    t2 = tables.table2(runs, pd.concat([refinement, ref]), cfg, {**stats, EXT: stats["hosm-ftsm"]})
    row = t2.set_index("scheme").loc[EXT]
    assert extension.kind == "extension" and not tables.has_paper(EXT)
    for f in tables.FLAGS:
        assert row[f"{f}_paper"] == tables.NA and row[f"{f}_agrees"] is None
    for m in tables.NUMERIC:
        assert np.isnan(row[f"{m}_paper"]) and np.isnan(row[f"{m}_diff"])
    md = [line for line in tables.to_markdown(t2).splitlines() if line.startswith("| STO+FTSM")]
    assert len(md) == 1 and md[0].count("n/a") == 5 and "✗" not in md[0]
    assert "n/a where the paper reports no such scheme" in tables.footnote(t2)
    assert "n/a" not in tables.footnote(base)
    # the paper's claims: the same with and without the extension row, and they never name it
    assert report.claims(t2) == report.claims(base)
    assert not any("STO+FTSM" in c + e for c, _, e in report.claims(t2))


def test_claims_compare_ids_not_labels(reduced, monkeypatch):
    """Relabelling a scheme changes the wording of the claims, never whether they hold."""
    out, _, _ = reduced
    t2 = tables.table2_from_dir(out)
    before = [held for _, held, _ in report.claims(t2)]
    spec = softsmc.get_scheme("proposed")
    monkeypatch.setitem(softsmc.SCHEMES, "proposed", SchemeSpec(**{**spec.__dict__, "label": "Ours"}))
    t2 = t2.assign(label=[softsmc.get_scheme(s).label for s in t2["scheme"]])
    claims = report.claims(t2)
    assert [held for _, held, _ in claims] == before
    assert any("Ours" in c + e for c, _, e in claims)


def test_the_robustness_ranking_is_keyed_by_ids_and_ignores_an_extension(extension):
    schemes = ("proposed", "hosm-lsm", EXT)
    rmse = {"proposed": [1.0, 1.2, 0.9], "hosm-lsm": [2.0, 2.1, 1.9], EXT: [0.1, 0.2, 0.1]}
    df = pd.DataFrame([{"draw": d, "scheme": s, "rmse_q_deg": v[d]} for s, v in rmse.items() for d in range(3)])
    r = summary.ranking(df, schemes)
    assert r["order"] == [EXT, "proposed", "hosm-lsm"]  # the extension ranks among ours
    assert r["paper_order"] == ["proposed", "hosm-lsm"]  # the paper's order covers its own schemes only
    assert r["holds_order"] and not r["proposed_best"]


def test_the_settings_know_a_scheme_registered_at_run_time(extension):
    cfg = config.load(sets=["gains.sto-ftsm.lam21=10", "variants.sto-ftsm.E9=literal",
                            'schemes.run=["proposed", "sto-ftsm"]'])  # fmt: skip
    assert cfg.gains(EXT).surface.lam21 == 10.0 and cfg.variants(EXT).E9 == "literal"


def test_an_unregistered_scheme_has_no_settings_table():
    from study.common.io import StudyError

    with pytest.raises(StudyError, match="unknown table 'sto-ftsm'"):
        config.load(sets=["gains.sto-ftsm.lam21=10"])


@pytest.mark.parametrize("command", ["simulate", "montecarlo", "explain", "experiment"])
def test_a_plugin_that_fails_is_one_line(command, tmp_path, capsys):
    from study.__main__ import main

    bad = tmp_path / "bad.py"
    bad.write_text("import softsmc\nraise RuntimeError('not today')\n")
    for plugin, expected in ((tmp_path / "missing.py", "no such file"),
                             (bad, "(line 2): RuntimeError: not today")):  # fmt: skip
        assert main([command, "--plugin", str(plugin), "--out", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: --plugin: plugin ") and expected in err and "\n" not in err
    assert not (tmp_path / "out").exists()


def test_the_rig_refuses_an_extension_without_experiment_gains_in_one_line(tmp_path):
    """examples/leso_exponential.py registers simulation gains only: the experiment set leaves its scheme out.
    (A subprocess: the plugin's parts would change this process's registry.)"""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    proc = subprocess.run([sys.executable, "-m", "study", "experiment", "--plugin",
                           str(root / "examples" / "leso_exponential.py"), "--rig", "sim", "--scheme", "leso-lsm-exp",
                           "--duration", "1", "--out", str(tmp_path / "exp")],
                          capture_output=True, text=True, timeout=300, cwd=root)  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.strip() == ("error: --scheme leso-lsm-exp: gain set 'experiment' has no gains for scheme "
                                   "'leso-lsm-exp': missing [experiment.leso], [experiment.leso-lsm-exp] (add the "
                                   "table to gains.toml or register it: softsmc.register_gains)")
    assert not (tmp_path / "exp").exists()
