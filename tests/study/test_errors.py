"""Bad input and robustness: clear errors before any work, atomic output, diverged schemes."""

from __future__ import annotations

import pandas as pd
import pytest

import softsmc
from study import __main__ as cli
from study.common.io import StudyError
from study.simulation import command as simulation
from study.simulation import config, figures


def _no_simulation(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("a simulation started")

    monkeypatch.setattr(softsmc, "simulate", boom)


def test_unwritable_out_fails_before_any_simulation(tmp_path, monkeypatch, capsys):
    _no_simulation(monkeypatch)
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    rc = cli.main(["simulate", "--out", str(blocker / "sub"), "--quiet"])
    assert rc == 2
    assert "cannot be created" in capsys.readouterr().err


def test_out_that_is_a_file_is_refused(tmp_path, monkeypatch):
    _no_simulation(monkeypatch)
    f = tmp_path / "out"
    f.write_text("x")
    with pytest.raises(StudyError, match="exists and is not a folder"):
        simulation.run_study(simulation.SimulateRun.of(config.load(), f, progress=False))


def test_unknown_scheme_on_the_command_line(tmp_path, monkeypatch, capsys):
    _no_simulation(monkeypatch)
    rc = cli.main(["simulate", "--scheme", "pid", "--out", str(tmp_path / "o")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "unknown scheme(s) ['pid']" in err and "hosm-nftsm" in err


def test_bad_set_on_the_command_line(tmp_path, monkeypatch, capsys):
    _no_simulation(monkeypatch)
    assert cli.main(["simulate", "--set", "simulation.dt=0", "--out", str(tmp_path / "o")]) == 2
    assert "simulation.dt = 0.0 must be > 0" in capsys.readouterr().err


def test_rerun_replaces_the_old_output(tmp_path, tiny_sets):
    """An output folder this package wrote (manifest) is replaced whole: files of the old run go."""
    out = tmp_path / "sim"
    recorded = config.load(sets=tiny_sets + ["output.recording=true"])
    simulation.run_study(simulation.SimulateRun.of(recorded, out, progress=False))
    assert (out / "recordings" / "simulation.rrd").is_file()
    simulation.run_study(simulation.SimulateRun.of(config.load(sets=tiny_sets), out, progress=False))
    assert not (out / "recordings").exists()
    assert (out / "table2.csv").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sim"]


def test_a_failed_run_leaves_the_old_output_untouched(tmp_path, tiny_sets, monkeypatch):
    out = tmp_path / "sim"
    simulation.run_study(simulation.SimulateRun.of(config.load(sets=tiny_sets), out, progress=False))
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}

    def broken(*a, **k):
        raise RuntimeError("figures broke")

    monkeypatch.setattr(figures, "draw_all", broken)
    with pytest.raises(RuntimeError, match="figures broke"):
        simulation.run_study(simulation.SimulateRun.of(config.load(sets=tiny_sets), out, progress=False))
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sim"]


def test_a_diverged_scheme_gets_its_row_and_truncated_curves(tmp_path):
    """E1 literal (the printed sign of (8)) diverges within a second; the study goes on."""
    sets = ["simulation.T=1.5", "refinement.T=0.2", 'schemes.run=["hosm-lsm", "proposed"]',
            "variants.hosm-lsm.E1=literal", "output.errata_effects=false"]
    out = tmp_path / "sim"
    summary = simulation.run_study(simulation.SimulateRun.of(config.load(sets=sets), out, progress=False))
    t2 = pd.read_csv(out / "table2.csv").set_index("scheme")
    assert bool(t2.loc["hosm-lsm", "diverged"])
    assert 0.0 < t2.loc["hosm-lsm", "t_diverged_s"] < 1.5
    assert not bool(t2.loc["proposed", "diverged"])
    assert "hosm-lsm" in summary["diverged"]
    assert "diverged at t =" in (out / "table2.md").read_text()
    assert "**Diverged:** HOSM+LSM" in (out / "report.md").read_text()
    runs = {s: pd.read_parquet(out / "runs" / f"{s}.parquet") for s in ("hosm-lsm", "proposed")}
    assert len(runs["hosm-lsm"]) < len(runs["proposed"]) == 1500
    for name in figures.FIGURES:
        assert (out / "figures" / f"{name}.png").stat().st_size > 10_000
    assert (out / "recordings" / "simulation.rrd").is_file()


def test_read_only_mount_is_refused_before_any_simulation(monkeypatch, capsys):
    """Permission bits mean nothing to root: writability is tried for real (/proc takes no new folder)."""
    _no_simulation(monkeypatch)
    rc = cli.main(["simulate", "--out", "/proc/softsmc-out", "--quiet"])
    assert rc == 2
    assert "cannot be written: /proc" in capsys.readouterr().err
