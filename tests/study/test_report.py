"""The report only reads results: it imports no simulator and takes the errata effects from the file the
pipeline wrote."""

from __future__ import annotations

import ast
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd

import study.simulation.report
from study.common.io import read_parquet, write_parquet
from study.simulation import effects, report, tables

RUNNERS = ("study.simulation.command", "study.simulation.runs", "study.simulation.effects", "study.common.parallel",
           "study.simulation.sensitivity")


def test_report_imports_no_simulator():
    code = ("import sys, study.simulation.report; "
            "print([m for m in sys.modules if m.startswith('study.') or m == 'softsmc.simulation'])")
    loaded = json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                       check=True).stdout.replace("'", '"'))
    for m in RUNNERS:
        assert m not in loaded, f"study.simulation.report pulls in {m}"
    # softsmc itself loads softsmc.simulation (it re-exports simulate); the report must never call it
    tree = ast.parse(Path(study.simulation.report.__file__).read_text())
    names = {n.attr if isinstance(n, ast.Attribute) else n.id for n in ast.walk(tree)
             if isinstance(n, (ast.Attribute, ast.Name))}
    assert not names & {"simulate", "simulation", "simulate_all", "errata_effects", "parallel_map", "pmap"}


def test_errata_effects_are_written_by_the_pipeline(reduced):
    out, cfg, _ = reduced
    csv = pd.read_csv(out / tables.EFFECTS_CSV)
    pq, meta = read_parquet(out / tables.EFFECTS_PARQUET)
    assert meta["kind"] == "errata_effects" and meta["study_config"] == json.loads(json.dumps(cfg.data))
    assert list(csv.columns) == list(effects.COLUMNS) == list(pq.columns)
    assert [tuple(x) for x in csv[["erratum", "scheme", "reading", "alternative"]].to_numpy()] == effects.jobs(cfg)
    # every erratum that concerns a scheme of the study is there, with every other reading
    assert set(csv["erratum"]) == {e for e, _, _, _ in effects.jobs(cfg)}
    assert (csv["reading"] != csv["alternative"]).all()


def test_report_reads_the_effects_table(reduced, tmp_path):
    out, cfg, _ = reduced
    copy = tmp_path / "study"
    shutil.copytree(out, copy)
    t, meta = read_parquet(copy / tables.EFFECTS_PARQUET)
    i = t.index[(t["erratum"] == "E4") & (t["scheme"] == "proposed")][0]
    t.loc[i, ["diverged", "t_diverged_s"]] = [True, 12.345]
    write_parquet(t, copy / tables.EFFECTS_PARQUET, meta)
    t2 = pd.read_csv(copy / "table2.csv")
    report.write(copy, t2, cfg)
    text = (copy / "report.md").read_text()
    assert "Proposed: diverges at t = 12.3 s" in text.split("| E4 |")[1].split("\n")[0]
    # without the table the report says so instead of computing it
    (copy / tables.EFFECTS_PARQUET).unlink()
    report.write(copy, t2, cfg)
    assert "| E4 | velocity in phi1 of (16) | reference |  | not computed |" in (copy / "report.md").read_text()
