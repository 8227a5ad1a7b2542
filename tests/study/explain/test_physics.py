"""Is a reading a physical setup (issue 21): the bounds, the violations and the mechanism of a run."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from study.explain import physics

B = physics.Bounds(p_max_Pa=1.0e5, max_abs_q_rad=math.pi)


def _row(**kw):
    row = {"diverged": 0.0, "peak_pressure_kPa": 9.0, "min_inertia_kgm2": 1e-5, "max_abs_q_rad": 1.7,
           "negative_inertia_s": 0.0, "rmse_angle_deg": 1.0}
    row.update(kw)
    return row


def test_a_tame_run_is_plausible_and_each_bound_is_named():
    assert physics.violations(_row(), B) == []
    assert physics.violations(_row(peak_pressure_kPa=25837.0), B) == ["peak pressure 2.584e+04 kPa > p_max 100 kPa"]
    assert physics.violations(_row(negative_inertia_s=0.15, min_inertia_kgm2=-3e-6), B) == ["M(q) < 0 for 0.15 s"]
    assert physics.violations(_row(max_abs_q_rad=5.87), B) == ["|q| up to 5.87 rad > 3.14 rad"]
    assert physics.violations(_row(diverged=1.0), B) == ["diverged"]
    # a quantity the library does not compute is not judged
    assert physics.plausible({"diverged": 0.0, "peak_pressure_kPa": 9.0}, B)
    # exactly at p_max is still plausible
    assert physics.plausible(_row(peak_pressure_kPa=100.0), B)


def test_bounds_are_checked():
    with pytest.raises(ValueError, match="p_max_Pa = -1"):
        physics.Bounds(p_max_Pa=-1.0)


def _run(err_deg_of_t, T=10.0, dt=1e-3):
    t = np.arange(0.0, T, dt)
    return pd.DataFrame({"t": t, "err_q": np.radians(err_deg_of_t(t))})


def test_the_mechanism_tells_a_start_up_transient_from_a_persistent_error():
    spike = _run(lambda t: np.where(t < 0.5, 40.0, 0.1))  # all the error in the first half second
    assert physics.mechanism(spike, _row(rmse_angle_deg=9.0), B).startswith(
        "a start-up transient: 100 % of the squared angle error in the first 2 s")
    steady = _run(lambda t: 10.0 + 0 * t)
    assert physics.mechanism(steady, _row(rmse_angle_deg=10.0), B) == "no tracking: the error persists over the run"
    fine = _run(lambda t: 0.3 * np.sin(t))
    assert physics.mechanism(fine, _row(rmse_angle_deg=0.2), B).startswith("tracking")
    singular = physics.mechanism(spike, _row(rmse_angle_deg=9.0, peak_pressure_kPa=25837.0), B)
    assert "unphysical: peak pressure" in singular
    # the noise floor of an RMSE read on the measured angle (A9)
    noisy = physics.mechanism(fine, _row(rmse_angle_deg=1.0), B, noise_sigma=math.radians(1.0), measured=True)
    assert "the measurement noise (sigma = 1 deg) sets the angle RMSE" in noisy
    assert physics.mechanism(fine, _row(diverged=1.0, t_diverged=0.25), B) == "diverged at t = 0.25 s"
