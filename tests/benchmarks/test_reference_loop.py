"""The benchmarks' independent plain-Python loop and peer loop agree with the compiled code.

Agreement, not speed: the benchmark timings live in docs/performance.md (make bench).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import softsmc  # noqa: E402
from benchmarks import reference_loop  # noqa: E402
from softsmc import Disturbance, Limits, PlantParams, SimConfig, simulate  # noqa: E402
from softsmc.core import SIGNALS  # noqa: E402
from tests.tolerances import JIT_RTOL  # noqa: E402

#: agreement tolerance: |compiled - python| <= RTOL * (1 + |compiled|) for every recorded signal
RTOL = JIT_RTOL


def _assert_agree(res, data, stats, scheme):
    assert data.shape == res.data.shape, (data.shape, res.data.shape)
    absent = softsmc.get_scheme(scheme).absent
    for i, name in enumerate(SIGNALS):
        if name in absent:
            continue
        a, b = res.data[:, i], data[:, i]
        both_nan = np.isnan(a) & np.isnan(b)
        err = np.where(both_nan, 0.0, np.abs(a - b) / (1.0 + np.abs(a)))
        assert np.all(err <= RTOL), f"{scheme}: signal {name} differs by {np.nanmax(err):.3g} (relative)"
    for key in ("steps", "diverged", "max_abs_u", "max_abs_p", "tv_u"):
        assert stats[key] == pytest.approx(res.stats[key], rel=RTOL, abs=1e-15), key


@pytest.mark.parametrize("scheme", softsmc.SCHEME_NAMES)
def test_reference_loop_matches_compiled(scheme):
    cfg = SimConfig(T=0.5, decimation=1)
    res = simulate(scheme, config=cfg)
    data, stats = reference_loop.simulate_reference(scheme, config=cfg)
    _assert_agree(res, data, stats, scheme)


@pytest.mark.parametrize("scheme", ["sto-lsm", "proposed", "hosm-ftsm"])
def test_reference_loop_matches_with_mismatch_noise_step_and_saturation(scheme):
    cfg = SimConfig(T=0.4, decimation=7, q0=0.2)
    nominal = softsmc.load_gain_set("simulation").plant
    plant = PlantParams(m=nominal.m * 1.15, L=nominal.L * 0.9, kp=nominal.kp * 1.1, stiffness=1e-4, damping=1e-6)
    dist = Disturbance(amplitude=1.7, frequency=2.3, phase=0.4, bias=0.2, step=-0.8, step_time=0.2)
    noise = np.random.default_rng(3).standard_normal(cfg.n_steps) * 5e-4
    limits = Limits(p_min=-2e3, p_max=2e3)
    kw = dict(config=cfg, disturbance=dist, plant=plant, model=nominal, limits=limits, noise=noise)
    res = simulate(scheme, **kw)
    data, stats = reference_loop.simulate_reference(scheme, **kw)
    _assert_agree(res, data, stats, scheme)


def test_reference_loop_reports_divergence_like_compiled():
    from softsmc import Variants

    cfg = SimConfig(T=2.0, decimation=10)
    v = Variants(E1="literal")
    res = simulate("hosm-lsm", config=cfg, variants=v)
    _, stats = reference_loop.simulate_reference("hosm-lsm", config=cfg, variants=v)
    assert res.diverged and stats["diverged"] == 1.0
    assert stats["t_diverged"] == pytest.approx(res.t_diverged)


def test_peer_loop_matches_opensmc():
    pytest.importorskip("opensmc")
    from benchmarks import peer_opensmc as peer

    case = peer.STCase(T=0.5)
    a = peer.run_opensmc(case)
    b = peer.run_softsmc(case)
    assert a["t"].shape == b["t"].shape == (case.n_steps + 1,)
    diff = peer.compare(a, b)
    assert all(v <= 1e-9 for v in diff.values()), diff
