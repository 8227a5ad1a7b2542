"""Shared fixtures of the simulation-study tests: one reduced study (T = 2 s) per session."""

from __future__ import annotations

import pytest

from study.simulation import command as simulation
from study.simulation import config

#: the reduced study: 2 s horizon, 0.5 s refinement runs; every scheme, every output
REDUCED = ("simulation.T=2.0", "refinement.T=0.5")


@pytest.fixture(scope="session")
def reduced(tmp_path_factory):
    """(out folder, StudyConfig, summary) of a reduced run of the whole pipeline."""
    cfg = config.load(sets=REDUCED)
    out = tmp_path_factory.mktemp("study") / "simulation"
    summary = simulation.run_study(simulation.SimulateRun.of(cfg, out, progress=False))
    return out, cfg, summary


@pytest.fixture
def tiny_sets():
    """Overrides for a very small study (one scheme, no recording, no errata reruns)."""
    return ["simulation.T=0.2", "refinement.T=0.05", 'schemes.run=["proposed"]',
            "output.recording=false", "output.errata_effects=false"]
