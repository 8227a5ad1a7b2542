"""Desired trajectories: the analytic derivatives against central finite differences, and hand values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from softsmc.trajectories import TRAJECTORIES, Trajectory, get_trajectory
from tests.tolerances import FORMULA_REL, ROUNDOFF_ABS

TIMES = np.array([0.0, 0.37, 1.0, 2.5, 7.9, 13.0, 31.4])
H = 1e-5


@pytest.mark.parametrize("name", sorted(TRAJECTORIES))
def test_derivatives_match_central_differences(name):
    """q_d' and q_d'' of every trajectory are the derivatives of q_d and q_d' (central differences, O(h^2))."""
    traj = TRAJECTORIES[name]
    q, q1, q2 = traj(TIMES)
    qp, q1p, _ = traj(TIMES + H)
    qm, q1m, _ = traj(TIMES - H)
    np.testing.assert_allclose((qp - qm) / (2 * H), q1, rtol=0, atol=1e-9)
    np.testing.assert_allclose((q1p - q1m) / (2 * H), q2, rtol=0, atol=1e-9)
    # and q_d'' is the second difference of q_d
    np.testing.assert_allclose((qp - 2 * q + qm) / H**2, q2, rtol=0, atol=1e-4)


def test_hand_values():
    q, q1, q2 = get_trajectory("simulation")(0.0)  # 0.9 + 0.8 sin(0.2 t - pi/2)
    assert (float(q), float(q1), float(q2)) == pytest.approx((0.1, 0.0, 0.8 * 0.04))
    q, q1, q2 = get_trajectory("experiment")(0.0)  # 0.8 - 0.4 cos(0.5 t) - 0.4 exp(-0.5 t): starts at q = 0
    assert (float(q), float(q1)) == pytest.approx((0.0, 0.2), abs=ROUNDOFF_ABS)
    assert float(q2) == pytest.approx(0.4 * 0.25 - 0.4 * 0.25, abs=ROUNDOFF_ABS)
    q, _, _ = get_trajectory("experiment-literal")(2.0)  # 0.8 - 0.16 cos(1) e^-1
    assert float(q) == pytest.approx(0.8 - 0.16 * math.cos(1.0) * math.exp(-1.0), rel=FORMULA_REL)


def test_bad_trajectory_is_named():
    with pytest.raises(ValueError, match="kind 'ramp' unknown"):
        Trajectory("ramp", 0.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="unknown trajectory 'x'"):
        get_trajectory("x")
