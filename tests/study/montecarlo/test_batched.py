"""Monte Carlo through the batched evaluator: the same table as the scalar loop it replaced.

``_scalar_draw`` is the per-draw path Monte Carlo used before issue 12 (softsmc.simulate per scheme,
then softsmc.metrics on the recorded output), kept here as the definition the chunk is held to.
"""

from __future__ import annotations

import math
from dataclasses import asdict, replace

import numpy as np
import pandas as pd
import pytest

import softsmc
from softsmc import Disturbance, Limits, PlantParams, Variants, load_gain_set
from softsmc import metrics as mt
from study import montecarlo as mc
from tests.tolerances import ALGEBRA_REL

METRIC_COLS = ("rmse_q_deg", "rmse_qdot_deg_s", "reaching_time_s", "chattering_Nm_s", "peak_pressure_kPa",
               "max_du_Nm")  # fmt: skip


def _scalar_draw(draw, cfg) -> list[dict]:
    gs = load_gain_set(cfg.gains)
    nominal = gs.plant
    plant = replace(nominal, m=nominal.m * draw.m_scale, L=nominal.L * draw.L_scale, kp=nominal.kp * draw.kp_scale)
    model = PlantParams(m=nominal.m, L=nominal.L, kp=nominal.kp, g=nominal.g)
    dist = Disturbance(amplitude=draw.amplitude, frequency=draw.frequency, phase=draw.phase, bias=draw.bias,
                       step=draw.step, step_time=draw.step_time)  # fmt: skip
    sim = cfg.sim_config(q0=draw.q0)
    noise = None
    if draw.noise_sigma > 0.0:
        noise = np.random.default_rng(draw.noise_seed).standard_normal(sim.n_steps) * draw.noise_sigma
    rows = []
    for scheme in cfg.schemes:
        res = softsmc.simulate(scheme, gains=gs, variants=Variants(**cfg.variants), config=sim,
                               trajectory=cfg.trajectory, disturbance=dist, plant=plant, model=model,
                               limits=Limits(q_bound=cfg.q_bound, qdot_bound=cfg.qdot_bound), noise=noise)  # fmt: skip
        row = {"draw": draw.draw, "scheme": scheme, "diverged": res.diverged, "t_diverged": res.t_diverged}
        row.update(dict.fromkeys(METRIC_COLS, math.nan))
        if not res.diverged:
            row.update(rmse_q_deg=math.degrees(mt.rmse(res["qd"], res["q"])),
                       rmse_qdot_deg_s=math.degrees(mt.rmse(res["qd_dot"], res["qdot"])),
                       reaching_time_s=mt.reaching_time(res["t"], res["s"], cfg.reaching_tol,
                                                        mode=cfg.reaching),
                       chattering_Nm_s=mt.run_chattering(res.stats, cfg.dt),
                       peak_pressure_kPa=res.stats["max_abs_p"] / 1e3, max_du_Nm=res.stats["max_du"])  # fmt: skip
        row.update(asdict(draw))
        rows.append(row)
    return rows


@pytest.fixture(scope="module")
def cfg():
    # every randomized quantity active (a step inside the horizon, noise on every draw)
    return mc.load_config(overrides=["simulation.T=0.5", "simulation.decimation=10",
                                     "draw.disturbance.step_time=[0.1,0.4]",
                                     "draw.disturbance.step_probability=0.7"])


def test_chunk_equals_the_scalar_path(cfg):
    draws = mc.make_draws(5, 6, cfg)
    # one draw that diverges in every scheme, one in none: the lanes of one scheme mix both
    draws[2] = replace(draws[2], amplitude=1e9)
    new = pd.DataFrame(mc.run_chunk(draws, cfg, lanes=4))
    old = pd.DataFrame([r for d in draws for r in _scalar_draw(d, cfg)])
    assert list(new.columns) == list(old.columns[:4]) + list(METRIC_COLS) + list(old.columns[10:])
    exact = [c for c in old.columns if c not in METRIC_COLS]
    pd.testing.assert_frame_equal(new[exact], old[exact], check_exact=True)
    assert new["diverged"].dtype == bool and new["diverged"].sum() >= len(cfg.schemes)
    assert not new.loc[new["draw"] == draws[0].draw, "diverged"].all()
    for c in METRIC_COLS:
        a, b = new[c].to_numpy(), old[c].to_numpy()
        assert (np.isnan(a) == np.isnan(b)).all(), c
        ok = ~np.isnan(b)
        np.testing.assert_allclose(a[ok], b[ok], rtol=ALGEBRA_REL, atol=0.0, err_msg=c)


def test_run_draw_is_its_chunk_of_one(cfg):
    d = mc.make_draws(1, 1, cfg)[0]
    pd.testing.assert_frame_equal(pd.DataFrame(mc.run_draw(d, cfg)), pd.DataFrame(mc.run_chunk([d], cfg, lanes=1)))


def test_calibrate_measures_a_positive_speed(cfg):
    mc.warm_cache(cfg)
    assert mc.draws.calibrate(cfg, steps=2000, draws=2) > 0
