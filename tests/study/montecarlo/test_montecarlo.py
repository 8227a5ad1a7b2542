"""Monte Carlo study: determinism across seeds, executors and worker counts; divergence counted.

Tiny sweeps only (a few draws, T = 0.3-0.5 s); the 1000-draw run is a benchmark (make bench).
The command line (bad arguments, size checks, outputs) is in ``test_command.py``.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from study import montecarlo as mc
from study.common.io import StudyError, read_parquet

SCHEMES = ("sto-lsm", "hosm-lsm", "hosm-nftsm", "hosm-ftsm", "proposed")


@pytest.fixture(scope="module")
def cfg():
    # short horizon, but every randomized quantity active (step inside the horizon)
    return mc.load_config(overrides=["simulation.T=0.4", "simulation.decimation=10",
                                     "draw.disturbance.step_time=[0.1,0.3]",
                                     "draw.disturbance.step_probability=0.7"])


@pytest.fixture(scope="module")
def local2(cfg):
    return mc.run_sweep(cfg, 4, seed=7, scheduler="local", workers=2)


def test_config_file_loads_and_documents_reference_settings():
    c = mc.load_config()
    assert (c.T, c.dt) == (50.0, 1e-4)
    assert c.schemes == SCHEMES
    assert c.mismatch_m == c.mismatch_L == c.mismatch_kp == 0.2


@pytest.mark.parametrize("assignment, message", [
    ("simulation.horizon=3", "[simulation]: unknown key 'horizon'; valid: T, dt, decimation, z0"),
    ("draw.noise.sigma=[1e-3,0]", "draw.noise.sigma = [0.001, 0.0] must be a range [low, high] with low <= high"),
    ("draw.noise.sigma=[-1e-3,0]", "draw.noise.sigma = -0.001 must be >= 0 rad"),
    ("draw.initial.q0=[0.1]", "draw.initial.q0 = [0.1] must hold 2 values"),
    ("draw.initial.q0=[0, inf]", "draw.initial.q0 must be a finite number, got inf"),
    ("draw.disturbance.step_probability=1.5", "draw.disturbance.step_probability = 1.5 must be in [0, 1]"),
    ("variants.E1=bogus", "variants.E1 = 'bogus' must be one of ['reference', 'literal']"),
    ("limits.q_bound=6", "limits.q_bound = 6.0 violates 0 < q_bound <= 5.01996"),
])  # fmt: skip
def test_config_rejects_unknown_keys_and_bad_ranges(assignment, message):
    with pytest.raises(StudyError) as exc:
        mc.load_config(overrides=[assignment])
    text = str(exc.value)
    assert text.startswith(f"--set {assignment}: ") or text.startswith(f"--set {assignment} ["), text
    assert message in text and "\n" not in text, text


def test_draw_parameters_depend_only_on_seed_and_draw_id(cfg):
    a = mc.make_draws(11, 8, cfg)
    b = mc.make_draws(11, 3, cfg)
    assert a[:3] == b
    assert mc.make_draws(11, 3, cfg, start=5) == a[5:]  # a worker generates its own range
    # the documented stream: draw d of seed S is SeedSequence(S).spawn(N)[d]
    child = np.random.SeedSequence(11).spawn(8)[6]
    assert mc.sample_draw(np.random.default_rng(child), cfg) == replace(a[6], draw=-1)
    assert [d.draw for d in a] == list(range(8))
    assert mc.make_draws(12, 3, cfg) != b
    # ranges respected
    for d in a:
        assert cfg.amplitude[0] <= d.amplitude <= cfg.amplitude[1]
        assert abs(d.m_scale - 1) <= cfg.mismatch_m and abs(d.kp_scale - 1) <= cfg.mismatch_kp
        assert d.has_step or d.step == 0.0
    # the sampler is a pure function of the generator state
    assert mc.sample_draw(np.random.default_rng(5), cfg) == mc.sample_draw(np.random.default_rng(5), cfg)


def test_local_sweep_rows_sorted_and_complete(local2, cfg):
    assert list(local2["draw"]) == [d for d in range(4) for _ in SCHEMES]
    assert list(local2["scheme"][:5]) == list(SCHEMES)
    finite = local2[~local2["diverged"]]
    assert finite["rmse_q_deg"].notna().all() and (finite["peak_pressure_kPa"] > 0).all()


def test_same_results_for_one_and_two_workers_and_other_chunking(local2, cfg):
    one = mc.run_sweep(replace(cfg, chunk=3), 4, seed=7, scheduler="local", workers=1)
    pd.testing.assert_frame_equal(one, local2)


def test_same_results_under_dask_local_cluster(local2, cfg):
    pytest.importorskip("distributed")
    dk = mc.run_sweep(cfg, 4, seed=7, scheduler="dask", workers=2, dask_processes=False)
    pd.testing.assert_frame_equal(dk, local2)


def test_same_results_on_threads(local2, cfg):
    pd.testing.assert_frame_equal(mc.run_sweep(cfg, 4, seed=7, scheduler="threads", workers=2), local2)


def test_same_seed_same_results_and_different_seed_different_results(cfg):
    a = mc.run_chunk(mc.make_draws(3, 2, cfg), cfg)
    b = mc.run_chunk(mc.make_draws(3, 2, cfg), cfg)
    c = mc.run_chunk(mc.make_draws(4, 2, cfg), cfg)
    pd.testing.assert_frame_equal(pd.DataFrame(a), pd.DataFrame(b))
    ra = pd.DataFrame(a)["rmse_q_deg"].to_numpy()
    rc = pd.DataFrame(c)["rmse_q_deg"].to_numpy()
    assert not np.allclose(ra, rc, equal_nan=True)


def test_diverging_draw_is_counted_not_crashed(cfg):
    # the literal HOSM injection sign (E1) makes every HOSM-based scheme diverge
    bad = replace(cfg, variants={"E1": "literal"}, T=2.0)
    df = mc.run_sweep(bad, 2, seed=1, scheduler="local", workers=1)
    hosm = df[df["scheme"] != "sto-lsm"]
    assert hosm["diverged"].all()
    assert hosm["rmse_q_deg"].isna().all() and hosm["peak_pressure_kPa"].isna().all()
    assert (hosm["t_diverged"] > 0).all() and np.isfinite(hosm["t_diverged"]).all()
    sto = df[df["scheme"] == "sto-lsm"]
    assert not sto["diverged"].any() and sto["t_diverged"].isna().all()
    dist = mc.distributions(df, bad.schemes)
    frac = dist.groupby("scheme")["diverged_fraction"].first()
    assert frac["proposed"] == 1.0 and frac["sto-lsm"] == 0.0
    rank = mc.ranking(df, bad.schemes)
    assert rank["win_fraction"]["sto-lsm"] == 1.0 and not rank["proposed_best"]


def test_absurd_disturbance_diverges_and_is_counted(cfg):
    draw = replace(mc.make_draws(0, 1, cfg)[0], amplitude=1e9, noise_sigma=0.0)
    rows = mc.run_draw(draw, replace(cfg, T=0.2))
    assert all(r["diverged"] for r in rows)
    assert all(math.isnan(r["rmse_q_deg"]) for r in rows)


def test_command_end_to_end(tmp_path):
    from study.__main__ import main

    out = tmp_path / "mc"
    rc = main(["montecarlo", "--draws", "3", "--seed", "2", "--workers", "1", "--no-progress", "--out", str(out),
               "--set", "simulation.T=0.3", "--set", "simulation.decimation=10"])
    assert rc == 0
    for name in ("metrics.parquet", "distributions.csv", "boxplots.png", "summary.md", "timings.json"):
        assert (out / name).is_file(), name
    df, meta = read_parquet(out / "metrics.parquet")
    assert len(df) == 3 * len(SCHEMES) and meta["seed"] == 2 and meta["config"]["T"] == 0.3
    text = (out / "summary.md").read_text()
    assert "ranking hold" in text and "Proposed" in text
