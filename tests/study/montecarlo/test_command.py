"""``python -m study montecarlo``: one-line errors, size checks before work, owned outputs."""

from __future__ import annotations

import json

import pytest

from study import montecarlo as mc
from study.__main__ import build_parser, main
from study.common.io import MANIFEST, StudyError

TINY = ["--set", "simulation.T=0.3", "--set", "simulation.decimation=10"]


def _no_sweep(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("a sweep started")

    monkeypatch.setattr(mc.sweep, "run_sweep", boom)
    monkeypatch.setattr(mc.command, "warm_cache", boom)


@pytest.mark.parametrize("args, message", [
    (["--seed", "-1"], "--seed -1: must be an integer in [0, 4294967295]"),
    (["--draws", "0"], "--draws 0: must be an integer >= 1"),
    (["--draws", "-5"], "--draws -5: must be an integer >= 1"),
    (["--workers", "0"], "--workers 0: must be an integer >= 1"),
    (["--scheduler", "yarn"], "scheduler 'yarn': expected threads, local"),
    (["--set", "simulation=3"], "KEY must be section.key"),
    (["--set", "schema_version.x=3"], "--set 'schema_version.x=3': schema_version is a value, not a section"),
    # the file states no T (the default is SimConfig's), so simulation.T.x is a table where a number belongs
    (["--set", "simulation.T.x=3"], "--set simulation.T.x=3: simulation.T must be a number, got {'x': 3}"),
    (["--set", 'schemes.run="proposed"'], """--set schemes.run="proposed": schemes.run must be a list, got 'p"""),
    (["--set", 'schemes.run=["pid"]'], "schemes.run names unknown scheme(s) ['pid']; valid: ['sto-lsm', "),
    (["--set", 'simulation.T="long"'], """--set simulation.T="long": simulation.T must be a number, got 'long'"""),
    (["--set", "simulation.dt=0"], "--set simulation.dt=0: simulation.dt = 0.0 must be > 0 s (explicit-Euler step"),
    (["--set", "simulation.horizon=3"], "[simulation]: unknown key 'horizon'; valid: T, dt, decimation, z0"),
    (["--set", "draw.noise.sigma=[1e-3,0]"], "draw.noise.sigma = [0.001, 0.0] must be a range [low, high] with "
                                             "low <= high, in rad (range of the noise standard deviation)"),
    (["--set", "draw.mismatch.kp=1"], "--set draw.mismatch.kp=1: draw.mismatch.kp = 1.0 must be in [0, 1)"),
    (["--set", "run.chunk=-1"], "--set run.chunk=-1: run.chunk = -1 must be in [0, 1000000] draws"),
])  # fmt: skip
def test_bad_values_are_one_line_errors_before_any_work(args, message, tmp_path, monkeypatch, capsys):
    _no_sweep(monkeypatch)
    assert main(["montecarlo", *args, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert message in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("sets, samples", [
    (["simulation.T=1", "simulation.dt=1"], 1),  # the 1-sample horizon that gave five identical rows
    (["simulation.T=1", "simulation.decimation=1000"], 10),
])
def test_a_horizon_with_too_few_recorded_samples_is_refused_with_the_numbers(sets, samples):
    with pytest.raises(StudyError) as info:
        mc.load_config(overrides=sets)
    msg = str(info.value)
    assert f"record {samples} sample(s) per run" in msg and f"at least {mc.MIN_SAMPLES}" in msg
    mc.load_config(overrides=["simulation.T=1", "simulation.decimation=100"])  # 100 samples: enough


def test_a_sweep_that_cannot_fit_in_memory_is_refused_at_once(tmp_path, monkeypatch, capsys):
    _no_sweep(monkeypatch)
    import tracemalloc

    build_parser()  # imports every command module: not part of what is measured
    tracemalloc.start()
    try:
        assert main(["montecarlo", "--draws", "100000000", "--out", str(tmp_path / "o")]) == 2
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 50e6  # nothing proportional to the draws is built (one float per draw would be 800 MB)
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "100000000 draws x 5 schemes = 500000000 runs" in err and "is available" in err and "GiB" in err
    # a worker holds one noise block per lane of the batched evaluator (the schemes' groups advance in
    # turn, each with its lanes), never a whole run: a horizon of 1e12 steps needs no more worker
    # memory than one of a block
    from softsmc import batch, lanes

    cfg = mc.load_config(overrides=["simulation.T=1e6", "simulation.dt=1e-6"])
    huge = mc.estimate(cfg, 1, workers=2)
    short = mc.estimate(mc.load_config(overrides=["simulation.T=0.05", "simulation.decimation=1"]), 1, workers=2)
    bound = 8 * max(batch.DEFAULT_LANES, lanes.WIDTH) * len(cfg.schemes) * (batch.DEFAULT_BLOCK + 500)
    assert huge.worker_bytes < bound  # + state and time terms
    assert short.worker_bytes < huge.worker_bytes and huge.fits  # a block at most, however long the run


def test_estimate_counts_steps_and_table():
    cfg = mc.load_config()
    est = mc.estimate(cfg, 1000, workers=2)
    assert est.runs == 5000 and est.steps == 5000 * 500_000
    assert est.table_bytes == 5000 * mc.sweep.ROW_BYTES * mc.sweep.COPIES
    assert est.seconds == pytest.approx(est.steps / mc.sweep.NOMINAL_STEPS_PER_S / 2)
    assert est.fits and "1000 draws x 5 schemes = 5000 runs" in est.describe()


def test_command_prints_its_estimate_and_owns_its_output(tmp_path, capsys):
    out = tmp_path / "mc"
    assert main(["montecarlo", "--draws", "2", "--workers", "1", "--no-progress", "--out", str(out), *TINY]) == 0
    err = capsys.readouterr().err
    assert "montecarlo: 2 draws x 5 schemes = 10 runs, 3e+04 steps" in err
    manifest = json.loads((out / MANIFEST).read_text())
    assert manifest["command"] == "python -m study montecarlo"
    assert sorted(manifest["files"]) == sorted(mc.command.OUTPUTS)
    timings = json.loads((out / "timings.json").read_text())
    assert timings["estimate"]["runs"] == 10
    # a folder this package did not write is never replaced
    foreign = tmp_path / "thesis"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("x")
    assert main(["montecarlo", "--draws", "1", "--out", str(foreign), *TINY]) == 2
    assert (foreign / "thesis.tex").read_text() == "x"
