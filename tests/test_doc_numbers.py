"""Numbers the docs state that the code computes are recomputed here, so that they cannot drift (issue 26).

Each test reads the sentence from the doc and the inputs from the committed data, and
compares the two. The costly ones (a 50 s study, a sensitivity run) are in the slow suite.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"


def _twin() -> dict:
    return tomllib.loads((REPO / "data" / "configs" / "twin.toml").read_text())


def test_the_flex_divider_volts_of_docs_and_twin_toml():
    """docs/experiment.md and the twin.toml comment: V = v_supply R/(R + r_fixed) at R = r_flat and r_90."""
    flex = _twin()["flex"]

    def volts(r):
        return flex["v_supply"] * r / (r + flex["r_fixed"])

    flat, ninety = f"{volts(flex['r_flat']):.2f}", f"{volts(flex['r_90']):.2f}"
    assert (flat, ninety) == ("1.21", "2.04")  # 3.3*25/68 and 3.3*70/113
    doc = " ".join((DOCS / "experiment.md").read_text().split())
    assert f"{flat} V flat, {ninety} V at 90°" in doc
    assert f"{flat} V flat, {ninety} V at 90 deg" in (REPO / "data" / "configs" / "twin.toml").read_text()


def _accuracy_rows(text: str) -> list[dict]:
    rows = []
    for m in re.finditer(r"^\| (clean|noisy) \| (\d+) \| ([^|]+?) \| ([\d.]+) \| ([\d.]+) \| \d+ \|$", text, re.M):
        rows.append({"footage": m[1], "yaw": int(m[2]), "method": m[3], "rms": float(m[4]), "max": float(m[5])})
    return rows


def test_the_square_on_camera_summary_matches_the_accuracy_table():
    """docs/calibration.md: the summary bullet states what its own table (written by `calibration accuracy`) shows."""
    text = (DOCS / "calibration.md").read_text()
    rows = [r for r in _accuracy_rows(text) if r["yaw"] == 0]
    assert len(rows) == 12
    assert max(r["rms"] for r in rows) < 0.3
    assert max(r["max"] for r in rows if r["footage"] == "clean") < 0.45
    noisy = {r["method"]: r["max"] for r in rows if r["footage"] == "noisy"}
    assert noisy.pop("solvePnP (IPPE_SQUARE)") == 0.62 and max(noisy.values()) < 0.35
    summary = " ".join(text.split())
    assert ("every method's RMS error stays under 0.3° over 0–180°, and its largest error under 0.45° on clean "
            "footage; on noisy footage solvePnP reaches 0.62°, every other method stays under 0.35°") in summary


@pytest.mark.slow
def test_the_recording_size_and_the_ftsm_pressure_peaks(tmp_path):
    """docs/reproduction.md: the size of recordings/simulation.rrd and the HOSM+FTSM pressure peaks (E9)."""
    import numpy as np

    from study.simulation import config as config_mod
    from study.simulation.command import SimulateRun, run_study
    from study.simulation.runs import simulate_scheme

    doc = " ".join((DOCS / "reproduction.md").read_text().split())
    cfg = config_mod.load(None, ["output.errata_effects=false"])  # the recording holds the ablation runs
    run_study(SimulateRun.of(cfg, tmp_path / "study", progress=False))
    mb = (tmp_path / "study" / "recordings" / "simulation.rrd").stat().st_size / 1e6
    size = re.search(r"simulation\.rrd` is ([\d.]+) MB", doc)
    assert size and abs(float(size[1]) - mb) < 0.5, mb
    peaks = {}
    for reading in ("reference", "literal"):
        c = config_mod.load(None, [f"variants.hosm-ftsm.E9={reading}"])
        df, _ = simulate_scheme(c, "hosm-ftsm")
        p = df["p"].to_numpy() / 1e3
        after = df["t"].to_numpy() > 0.01  # after the t = 0 spike of the literal reading
        t = df["t"].to_numpy()[after]
        peaks[reading] = (float(np.max(p)), float(np.max(p[after])), float(t[np.argmax(p[after])]))
    assert f"a single pressure spike of {peaks['literal'][0]:.0f} kPa" in doc
    assert f"{peaks['reference'][1]:.2f} kPa at t = {peaks['reference'][2]:.1f} s" in doc
    assert f"{peaks['literal'][1]:.2f} kPa after its spike" in doc


@pytest.mark.slow
def test_the_z0_sensitivity_range(tmp_path):
    """docs/reproduction.md (A4): the angle-RMSE change of z(0) = 0.5 or 2, from `study sensitivity`."""
    import pandas as pd

    from study.__main__ import main

    assert main(["sensitivity", "--only", "z0-0.5", "--only", "z0-2", "--quiet", "--out", str(tmp_path / "s")]) == 0
    d = pd.read_csv(tmp_path / "s" / "sensitivity.csv")
    pct = 100 * d["rmse_angle_deg_change"].abs() / d["rmse_angle_deg_reference"]
    adaptive = pct[d["scheme"] != "hosm-nftsm"]
    assert (pct[d["scheme"] == "hosm-nftsm"] == 0).all()
    doc = " ".join((DOCS / "reproduction.md").read_text().split())
    assert f"moves the angle RMSE by {adaptive.min():.0f}–{adaptive.max():.0f} %" in doc
