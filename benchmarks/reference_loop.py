"""A plain per-step Python implementation of the closed loop of :func:`softsmc.core.closed_loop`.

This is the independent check of the compiled simulator and the baseline of the
speed benchmark. It is written again from the paper's equations, in plain Python
floats and the :mod:`math` module: it does NOT call softsmc's kernels (not even with
``NUMBA_DISABLE_JIT``), so a mistake in a kernel shows up as a disagreement. Only
the numbers come from softsmc, through the :class:`~softsmc.core.CoreParams` that
:func:`softsmc.schemes.build` assembles from the validated gain dataclasses, and each
part's arithmetic is its spec's plain-Python reference (:attr:`softsmc.parts.Observer.reference`,
:mod:`softsmc.references` for the paper's parts, a plugin's own for its parts), found
by the part codes in the record: any registered part runs here too.

Conventions (as in softsmc): explicit Euler with the controller evaluated every step
(A4); e1 = q_meas - q_d, e2hat = qh2 - q_d' (E3 reference); observer error
qt1 = qh1 - q_meas (E1 reference, (9)); the disturbance enters the acceleration
channel (A1). The errata switches carried in CoreParams are honoured.
"""

from __future__ import annotations

import math

import numpy as np

from softsmc import parts
from softsmc.signals import SIGNALS

CoreParams = tuple  # a softsmc.core.CoreParams (generated from the registry)

#: |q| at which M(q) of (36) vanishes, squared: 504/20
_Q2_SINGULAR = 504.0 / 20.0


def _sgn(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def _spow(x: float, a: float) -> float:
    """x^[a] = |x|^a sign(x) (Notation 2); 0 at x = 0."""
    if x == 0.0:
        return 0.0
    return abs(x) ** a * _sgn(x)


def _abs_pow(x: float, a: float) -> tuple[float, bool]:
    """|x|^a, with a possibly negative; an exact zero base of a negative power gives (0, True) (E9)."""
    if x == 0.0 and a < 0.0:
        return 0.0, True
    return abs(x) ** a, False


def _reference(t: float, P: CoreParams) -> tuple[float, float, float]:
    """q_d, q_d', q_d'' (sections 5.2, 5.3 / A8)."""
    c0, c1, w, c3 = P.traj_c0, P.traj_c1, P.traj_c2, P.traj_c3
    if P.traj_kind == 0:  # c0 + c1 sin(w t + c3)
        a = w * t + c3
        return c0 + c1 * math.sin(a), c1 * w * math.cos(a), -c1 * w * w * math.sin(a)
    c, s, ex = math.cos(w * t), math.sin(w * t), math.exp(-w * t)
    if P.traj_kind == 1:  # c0 - c1 cos(w t) - c3 exp(-w t)
        return c0 - c1 * c - c3 * ex, c1 * w * s + c3 * w * ex, c1 * w * w * c - c3 * w * w * ex
    # c0 - c1 cos(w t) exp(-w t)
    return c0 - c1 * c * ex, c1 * w * ex * (s + c), -2.0 * c1 * w * w * ex * s


def _M(q: float, m: float, L: float) -> float:
    """Inertia of (36), kg m^2."""
    return m * L * L * (1.0 / 20.0 - q * q / 504.0)


def _G(q: float, m: float, L: float, g: float, full: bool) -> float:
    """Gravity torque of (36) (or the full constant-curvature term, A3), N m."""
    if full:
        return m * g * L * q * (15.0 - q * q) / 180.0
    return m * g * L * q / 12.0


def _f(q1: float, q2: float) -> float:
    """Drift f = -M^{-1} C q2 of (5) for (36)."""
    return q1 * q2 * q2 / (_Q2_SINGULAR - q1 * q1)


def _parts_of(P: CoreParams):
    """The registered (observer, surface, law) specs of the record's codes (None for an unknown code)."""
    return tuple(parts.part_by_code(kind, getattr(P, kind)) for kind in parts.KINDS)


def control(t: float, qm: float, x: list[float], P: CoreParams) -> dict[str, float]:
    """One evaluation of observer, surface and controller; returns every quantity by name.

    ``x`` = [qh1, qh2, qh3, z, xi, eta]. The returned dict holds the derivatives
    ``dx`` (list), the applied ``tau``, ``u``, ``p`` and the diagnostics.
    """
    qh1, qh2, qh3, z, xi, eta = x
    qd, qd1, qd2 = _reference(t, P)
    e1 = qm - qd
    e2h = qh2 - (qd if P.e2h_literal else qd1)
    qt1 = qh1 - qm
    nan = math.nan
    obs, surf, law = _parts_of(P)
    # what the law takes from its observer (the HOSM's injection is cancelled; the STO's (22) injection is
    # subtracted and integrated into eta as in (25), E10), the surface and its equivalent terms
    cancel, inj, g_eta = obs.reference[0](qt1, parts.gains_view(obs, P), P) if obs else (nan, nan, nan)
    if surf:
        s, sb, L1, L2, ds_de1, sing, zb, _ = surf.reference(e1, e2h, qh2, bool(obs and obs.integrates),
                                                            parts.gains_view(surf, P), P)  # fmt: skip
    else:
        s = sb = L1 = L2 = ds_de1 = sing = nan
        zb = False
    ff = -_f(qm, qh2) + qd2
    if P.use_q3:
        ff -= qh3
    tau = cancel + ff - L1 - P.sto_sign * inj - L2
    if law:
        tau, ks1, ks2, kp1, kp2, dz, dxi = law.reference(tau, s, z, xi, parts.gains_view(law, P), P)
    else:
        tau = ks1 = ks2 = kp1 = kp2 = dz = dxi = nan
    tau = tau + g_eta * eta
    deta = ds_de1 * inj

    # physical input through the controller's model: u = M tau + G, p = u / k_p
    u = _M(qm, P.m_model, P.L_model) * tau + _G(qm, P.m_model, P.L_model, P.g, P.full_gravity_model)
    p = u / P.kp_model
    tau_applied = tau
    if P.saturate and (p < P.p_min or p > P.p_max):
        p = min(max(p, P.p_min), P.p_max)
        u = P.kp_model * p
        tau_applied = (u - _G(qm, P.m_model, P.L_model, P.g, P.full_gravity_model)) / _M(qm, P.m_model, P.L_model)

    if obs:
        d1, d2, d3 = obs.reference[1](qm, qh1, qh2, qh3, tau_applied, parts.gains_view(obs, P), P)
    else:
        d1 = d2 = d3 = nan
    return {
        "dx": [d1, d2, d3, dz, dxi, deta], "qd": qd, "qd_dot": qd1, "qd_ddot": qd2, "e1": e1,
        "e2hat": e2h, "s": s, "sbar": sb, "tau": tau_applied, "u": u, "p": p, "k_s1": ks1, "k_s2": ks2,
        "k_p1": kp1, "k_p2": kp2, "singular_term": sing, "zero_base": zb,
    }  # fmt: skip


def plant_accel(t: float, q: float, qdot: float, p: float, P: CoreParams) -> tuple[float, float]:
    """(q'', d1) of the true plant (36) under pressure p and the disturbance (A1 channel)."""
    d = P.dist_amplitude * math.sin(P.dist_frequency * t + P.dist_phase) + P.dist_bias
    if P.dist_step != 0.0 and t >= P.dist_step_time:
        d += P.dist_step
    M = _M(q, P.m, P.L)
    if P.dist_channel == 0:
        d1, d0 = d, M * d
    else:
        d1, d0 = d / M, d
    coriolis = -P.m * P.L * P.L * q * qdot / 504.0
    rhs = P.kp * p + d0 - coriolis * qdot - _G(q, P.m, P.L, P.g, P.full_gravity)
    rhs -= P.stiffness * q + P.damping * qdot
    return rhs / M, d1


def closed_loop(
    P: CoreParams,
    y0: tuple[float, float],
    xc0: tuple[float, ...],
    dt: float,
    n_steps: int,
    decimation: int = 1,
    noise=None,
) -> tuple[np.ndarray, dict[str, float]]:
    """Run the loop; returns (rows x len(SIGNALS) array in softsmc's column order, stats).

    ``stats`` holds steps, diverged, t_diverged, max_abs_u, max_abs_p and tv_u, with
    the same definitions as softsmc's full-resolution statistics.
    """
    q, qdot = float(y0[0]), float(y0[1])
    x = [float(v) for v in xc0]
    rows: list[list[float]] = []
    stats = {"steps": 0.0, "diverged": 0.0, "t_diverged": math.nan, "max_abs_u": 0.0, "max_abs_p": 0.0,
             "tv_u": 0.0}  # fmt: skip
    u_prev = 0.0
    k = 0
    while k < n_steps:
        t = k * dt
        qm = q + float(noise[k]) if noise is not None and len(noise) else q
        c = control(t, qm, x, P)
        u, p, dx = c["u"], c["p"], c["dx"]
        acc, d1 = plant_accel(t, q, qdot, p, P)
        if not (math.isfinite(u) and math.isfinite(acc) and math.isfinite(dx[1]) and math.isfinite(dx[3])):
            stats["diverged"], stats["t_diverged"] = 1.0, t
            break
        if k > 0:
            stats["tv_u"] += abs(u - u_prev)
        u_prev = u
        stats["max_abs_u"] = max(stats["max_abs_u"], abs(u))
        stats["max_abs_p"] = max(stats["max_abs_p"], abs(p))
        if k % decimation == 0:
            sig = {"t": t, "q": q, "qdot": qdot, "q_meas": qm, "qh1": x[0], "qh2": x[1], "qh3": x[2],
                   "z": x[3], "xi": x[4], "eta": x[5], "d1": d1, **c}  # fmt: skip
            rows.append([float(sig[name]) for name in SIGNALS])
        q, qdot = q + dt * qdot, qdot + dt * acc
        x = [xi + dt * dxi for xi, dxi in zip(x, dx, strict=True)]
        k += 1
        if not (math.isfinite(q) and math.isfinite(qdot)) or abs(q) > P.q_bound or abs(qdot) > P.qdot_bound:
            stats["diverged"], stats["t_diverged"] = 1.0, k * dt
            break
    stats["steps"] = float(k)
    return np.array(rows, dtype=float).reshape(-1, len(SIGNALS)), stats


def simulate_reference(
    scheme: str,
    *,
    config=None,
    gains: str = "simulation",
    variants=None,
    trajectory: str = "simulation",
    disturbance=None,
    plant=None,
    model=None,
    limits=None,
    noise=None,
) -> tuple[np.ndarray, dict[str, float]]:
    """The pure-Python counterpart of :func:`softsmc.simulate` (same defaults and arguments)."""
    from softsmc import Disturbance, Limits, SimConfig, get_trajectory, load_gain_set
    from softsmc.schemes import build

    cfg = config or SimConfig()
    gs = load_gain_set(gains)
    P = build(scheme, gs[scheme], plant or gs.plant, model=model, variants=variants,
              trajectory=get_trajectory(trajectory), disturbance=disturbance or Disturbance(),
              limits=limits or Limits())  # fmt: skip
    y0 = (cfg.q0, cfg.qdot0)
    xc0 = (cfg.qh0[0], cfg.qh0[1], cfg.qh0[2], cfg.z0, cfg.xi0, 0.0)
    return closed_loop(P, y0, xc0, cfg.dt, cfg.n_steps, cfg.decimation, noise)
