"""The tick-by-tick controller of a real-time loop is the simulation's controller."""

import numpy as np

from softsmc import SimConfig, get_trajectory, load_gain_set, simulate
from softsmc.core import plant_rhs
from softsmc.disturbances import Disturbance
from softsmc.runtime import DiscreteController
from softsmc.schemes import build
from tests.tolerances import STEPWISE_ATOL, STEPWISE_RTOL


def test_discrete_controller_reproduces_the_simulator():
    gs = load_gain_set("simulation")
    traj = get_trajectory("simulation")
    dt, n = 1e-4, 2000
    ref = simulate("proposed", config=SimConfig(T=n * dt, dt=dt, decimation=1))
    ctrl = DiscreteController("proposed", gs["proposed"], gs.plant, trajectory=traj)
    P = build("proposed", gs["proposed"], gs.plant, trajectory=traj, disturbance=Disturbance())
    y = np.zeros(2)
    ps = []
    for k in range(n):
        t = k * dt
        out = ctrl.step(t, y[0], dt)
        ps.append(out.p)
        dq, ddq, _ = plant_rhs(t, y, out.p, P)
        y = y + dt * np.array([dq, ddq])
    np.testing.assert_allclose(np.array(ps), ref["p"], rtol=STEPWISE_RTOL, atol=STEPWISE_ATOL)
    assert set(out.diag) >= {"s", "e1", "k_s1", "u", "p"}
    ctrl.reset()
    assert ctrl.state[3] == 1.0 and ctrl.state[0] == 0.0
