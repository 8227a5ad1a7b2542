"""The full reference study (T = 50 s, every output), as `make reproduce` runs it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_full_reference_study(tmp_path):
    out = tmp_path / "simulation"
    proc = subprocess.run([sys.executable, "-m", "study", "simulate", "--out", str(out), "--quiet"],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "wall time" in proc.stdout
    t2 = pd.read_csv(out / "table2.csv").set_index("scheme")
    assert not t2["diverged"].any()
    assert list(t2.loc[:, "continuity"]) == ["NO", "YES", "YES", "YES", "YES"]
    assert t2.loc["hosm-ftsm", "singularity_free"] == "NO"
    rerun = Path(sys.executable).with_name("rerun")
    if rerun.exists():
        v = subprocess.run([str(rerun), "rrd", "verify", str(out / "recordings" / "simulation.rrd")],
                           capture_output=True, text=True, timeout=300)
        assert v.returncode == 0, v.stderr
