"""HOSM (8)/(9) and STO (22) converge in finite time on a known signal."""

import math

import numpy as np
import pytest

from softsmc.observers import hosm_rhs, sto_rhs
from softsmc.plant import drift
from tests.tolerances import OBSERVER_BAND_DIST, OBSERVER_BAND_Q, OBSERVER_BAND_QDOT, OBSERVER_TAIL


def _signal(t):
    """q = 0.5 sin t driven with tau = 0: the lumped term is d1 = q'' - f(q, q')."""
    q, qd, qdd = 0.5 * math.sin(t), 0.5 * math.cos(t), -0.5 * math.sin(t)
    return q, qd, qdd - drift(q, qd)


def _run_hosm(p2, dt=1e-4, T=6.0, sign_conv=1.0):
    x = np.array([0.2, -0.5, 0.0])  # wrong initial estimates
    n = int(T / dt)
    err = np.empty((n, 3))
    for k in range(n):
        t = k * dt
        q, qd, d1 = _signal(t)
        err[k] = (x[0] - q, x[1] - qd, x[2] - d1)
        dx = hosm_rhs(q, x[0], x[1], x[2], 0.0, 7.0, 20.0, 10.0, 50.0, 20.0, 2 / 3, p2, sign_conv)
        x = x + dt * np.array(dx)
        if not np.all(np.isfinite(x)) or np.max(np.abs(x)) > 1e6:
            return err[: k + 1], False
    return err, True


def _settling_time(err, dt, tol):
    """First time after which |err| <= tol for the rest of the run (inf if never)."""
    idx = np.flatnonzero(np.abs(err) > tol)
    if idx.size == 0:
        return 0.0
    return math.inf if idx[-1] + 1 >= err.size else (idx[-1] + 1) * dt


def test_hosm_with_levant_exponents_converges_in_finite_time():
    """E2 variant (2/3, 1/3, 0): the homogeneous differentiator settles exactly (to rounding)."""
    err, ok = _run_hosm(1 / 3, T=4.0)
    assert ok
    assert abs(err[0, 0]) == pytest.approx(0.2)  # it started far away
    assert _settling_time(err[:, 0], 1e-4, OBSERVER_BAND_Q) < 1.5
    assert _settling_time(err[:, 1], 1e-4, OBSERVER_BAND_QDOT) < 1.5
    assert _settling_time(err[:, 2], 1e-4, OBSERVER_BAND_DIST) < 1.5
    tail = err[int(2.0 / 1e-4):]
    assert np.max(np.abs(tail[:, 1])) < OBSERVER_TAIL


def test_hosm_with_paper_exponents_converges_only_to_a_band():
    """E2 reference (2/3, 1/2, 0): errors fall fast, but a residual band stays (finding).

    The exponents are not homogeneous, so the discrete observer keeps oscillating:
    at dt = 1e-4 the velocity error stays around 1e-2 rad/s and the disturbance
    estimate around 0.5 rad/s^2, two to three orders above Levant's exponents.
    """
    err, ok = _run_hosm(0.5, T=6.0)
    assert ok
    tail = err[int(3.0 / 1e-4):]
    assert np.max(np.abs(tail[:, 0])) < 2e-4  # bounded and small in angle
    assert np.max(np.abs(tail[:, 1])) < 0.05
    assert np.max(np.abs(tail[:, 2])) > 0.1  # but no exact convergence of the disturbance estimate
    levant, _ = _run_hosm(1 / 3, T=6.0)
    assert np.max(np.abs(tail[:, 1])) > 100 * np.max(np.abs(levant[int(3.0 / 1e-4):, 1]))


def test_hosm_literal_sign_8_diverges():
    """E1: (8) as printed (injection in q1 - qh1 with the same signs) is unstable."""
    _, ok = _run_hosm(0.5, T=2.0, sign_conv=-1.0)
    assert not ok


def test_sto_converges_in_finite_time():
    dt, T = 1e-4, 6.0
    x = np.array([0.2, -0.5])
    n = int(T / dt)
    err = np.empty((n, 2))
    for k in range(n):
        t = k * dt
        q, qd, d1 = _signal(t)
        err[k] = (x[0] - q, x[1] - qd)
        # the STO has no disturbance state: the unknown d1 acts on the plant only,
        # so the observer sees tau = 0 while q'' = f + d1 with |d1| < k1c = 4
        dx = sto_rhs(q, x[0], x[1], 0.0, 7.0, 5.0, 4.0, 10.0, 1.0)
        x = x + dt * np.array(dx)
    tail = err[int(3.0 / dt):]
    assert np.max(np.abs(tail[:, 0])) < OBSERVER_TAIL
    assert np.max(np.abs(tail[:, 1])) < 5e-3
