"""The peer comparison: OpenSMC 2.0.0 against softsmc on the same super-twisting loop.

What is compared (like for like)
--------------------------------
Plant: the double integrator x'' = (u + d)/J (OpenSMC ``DoubleIntegrator``), J = 1.
Law: OpenSMC's ``ClassicalSMC`` with its ``SuperTwisting`` reaching law and its
default linear surface. With OpenSMC's sign convention e = x_ref - x,

    s   = c e + e'
    u   = J (x_ref'' + c e') - J (-k1 s^[1/2] + w),     w' = -k2 sign(s)

where x_ref'' = 0, because OpenSMC's ``Simulator`` hands the controller only
(x_ref, x_ref') (a third entry does not fit its reference history array). In softsmc's
convention (e1 = x - x_ref, s_soft = -s, xi = -w) this is exactly

    s_soft = e2 + c e1,   u = -J c e2 + J stc_output(s_soft, k1, 0, xi),   xi' = xi_rate(s_soft, k2, 0, -1)

(e2 = x' - x_ref')

with the kernels :func:`softsmc.controllers.stc_output` and
:func:`softsmc.controllers.xi_rate` of (15)/(20), and :func:`softsmc.kernels.spow`, ``sgn``.
Both sides integrate with explicit Euler at the same dt, evaluate the controller
once per step, use the same reference x_ref = 0.9 + 0.8 sin(0.2 t - pi/2) (the
paper's simulation trajectory), the same disturbance d = sin(t) on the acceleration,
the same horizon, and both store t, x, x', u and s at every one of the N + 1 points
(OpenSMC's Simulator records every step). Steps per second counts the N plant steps.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numba
import numpy as np

from softsmc.controllers import stc_output, xi_rate
from softsmc.kernels import sgn


@dataclass(frozen=True)
class STCase:
    """The shared settings of both sides.

    Attributes
    ----------
    T : horizon (s).  dt : Euler step (s).
    c : surface slope (1/s).  k1 : proportional super-twisting gain.  k2 : integral gain.
    J : plant inertia.  ref_* : x_ref = ref_c0 + ref_c1 sin(ref_w t + ref_phase) (rad).
    d_amp, d_freq : disturbance d = d_amp sin(d_freq t) on the acceleration.
    """

    T: float = 10.0
    dt: float = 1.0e-4
    c: float = 10.0
    k1: float = 15.0
    k2: float = 10.0
    J: float = 1.0
    ref_c0: float = 0.9
    ref_c1: float = 0.8
    ref_w: float = 0.2
    ref_phase: float = -math.pi / 2
    d_amp: float = 1.0
    d_freq: float = 1.0

    @property
    def n_steps(self) -> int:
        return int(self.T / self.dt)  # as OpenSMC's Simulator


def run_opensmc(case: STCase) -> dict[str, np.ndarray]:
    """OpenSMC's Simulator (Euler) + ClassicalSMC(SuperTwisting) on DoubleIntegrator."""
    from opensmc.controllers.classical import ClassicalSMC
    from opensmc.plants.double_integrator import DoubleIntegrator
    from opensmc.reaching.super_twisting import SuperTwisting
    from opensmc.simulator import Simulator

    c0, c1, w, ph = case.ref_c0, case.ref_c1, case.ref_w, case.ref_phase

    def ref(t):
        return np.array([c0 + c1 * math.sin(w * t + ph), c1 * w * math.cos(w * t + ph)])

    def dist(t):
        # [0, d]: OpenSMC's DoubleIntegrator takes the acceleration disturbance from entry 1
        return np.array([0.0, case.d_amp * math.sin(case.d_freq * t)])

    ctl = ClassicalSMC(reaching=SuperTwisting(k1=case.k1, k2=case.k2, dt=case.dt), c=case.c, J=case.J)
    res = Simulator(dt=case.dt, T=case.T, method="euler").run(ctl, DoubleIntegrator(J=case.J), ref, dist)
    # report s in softsmc's convention (e1 = x - x_ref)
    return {"t": res["t"], "x": res["x"][:, 0], "v": res["x"][:, 1], "u": res["u"][:, 0], "s": -res["s"][:, 0]}


@numba.njit(cache=True, nogil=True)
def _st_loop(n, dt, c, k1, k2, J, c0, c1, w, ph, d_amp, d_freq, out):  # pragma: no cover - compiled
    x = 0.0
    v = 0.0
    xi = 0.0
    for i in range(n + 1):
        t = i * dt
        a = w * t + ph
        xr = c0 + c1 * math.sin(a)
        vr = c1 * w * math.cos(a)
        e1 = x - xr
        e2 = v - vr
        s = e2 + c * e1  # softsmc's LSM-type surface, = -s of OpenSMC
        u = -J * c * e2 + J * stc_output(s, k1, 0.0, xi)
        out[i, 0] = t
        out[i, 1] = x
        out[i, 2] = v
        out[i, 3] = u
        out[i, 4] = s
        if i < n:
            d = d_amp * math.sin(d_freq * t)
            x += dt * v
            v += dt * (u + d) / J
            xi += dt * xi_rate(s, k2, 0.0, -1.0)
    return out


def run_softsmc(case: STCase) -> dict[str, np.ndarray]:
    """The same loop compiled with numba from softsmc's kernels."""
    n = case.n_steps
    out = np.empty((n + 1, 5))
    _st_loop(n, case.dt, case.c, case.k1, case.k2, case.J, case.ref_c0, case.ref_c1, case.ref_w,
             case.ref_phase, case.d_amp, case.d_freq, out)  # fmt: skip
    return {"t": out[:, 0], "x": out[:, 1], "v": out[:, 2], "u": out[:, 3], "s": out[:, 4]}


def warm() -> None:
    """Compile (or load from the numba cache) the softsmc side."""
    run_softsmc(STCase(T=1e-3))
    _ = sgn(0.0)


def compare(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict[str, float]:
    """Largest absolute difference of each trajectory (same length required)."""
    return {k: float(np.max(np.abs(a[k] - b[k]))) for k in ("t", "x", "v", "u", "s")}


def timed(fn, case: STCase, repeat: int = 1) -> tuple[dict[str, np.ndarray], float]:
    """(result, best wall time in s) of ``repeat`` runs."""
    best = math.inf
    res = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = fn(case)
        best = min(best, time.perf_counter() - t0)
    return res, best
