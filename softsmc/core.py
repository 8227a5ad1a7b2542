"""The compiled closed loop: one control step for any scheme of Table 1, and the
fixed-step simulator built on it.

Everything numeric reaches compiled code through :class:`CoreParams`, a NamedTuple
of plain numbers built by :func:`softsmc.schemes.build` from the validated
dataclasses; nothing here reads files or knows names. The scheme is an integer
code; its law is a chain of the small kernels of :mod:`surfaces`,
:mod:`controllers` and :mod:`observers`, so each equation exists once.

Controller state ``xc`` (float64[6]): qh1, qh2, qh3, z, xi, eta.
Plant state ``y`` (float64[2]): q, q'.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from softsmc import controllers as ctl
from softsmc import surfaces as srf
from softsmc._jit import inline_kernel, kernel
from softsmc.disturbances import disturbance
from softsmc.kernels import sgn, spow
from softsmc.observers import hosm_rhs, sto_rhs
from softsmc.plant import acceleration, inertia, input_from_tau, tau_from_input
from softsmc.trajectories import reference

# scheme codes (the registry in softsmc.schemes maps names to these)
STO_LSM, HOSM_LSM, HOSM_NFTSM, HOSM_FTSM, PROPOSED = 0, 1, 2, 3, 4

# controller state indices
QH1, QH2, QH3, Z, XI, ETA = 0, 1, 2, 3, 4, 5
N_STATE = 6

# diagnostics written by control()
D_QD, D_QD1, D_QD2, D_E1, D_E2H, D_S, D_SBAR, D_KS1, D_KS2, D_KP1, D_KP2, D_SING, D_ZB = range(13)
D_TAU, D_U, D_P, D_NEGBASE = 13, 14, 15, 16
N_DIAG = 17

#: recorded signals, in column order of the simulator output
SIGNALS: tuple[str, ...] = (
    "t", "q", "qdot", "q_meas", "qd", "qd_dot", "qd_ddot", "qh1", "qh2", "qh3",
    "e1", "e2hat", "s", "sbar", "z", "xi", "eta", "tau", "u", "p", "d1",
    "k_s1", "k_s2", "k_p1", "k_p2", "singular_term",
)  # fmt: skip
N_SIGNALS = len(SIGNALS)

# in-loop statistics (full resolution, every step)
S_STEPS, S_DIVERGED, S_T_DIV, S_MAX_DU, S_TV_U, S_MAX_U, S_MAX_P, S_MAX_SING = range(8)
S_ZERO_BASE, S_ROWS, S_MAX_TAU, S_SATURATED, S_MIN_NEGBASE = 8, 9, 10, 11, 12
N_STATS = 13
STAT_NAMES = (
    "steps", "diverged", "t_diverged", "max_du", "tv_u", "max_abs_u", "max_abs_p",
    "max_singular_term", "zero_base_events", "rows", "max_abs_tau", "saturated_steps",
    "min_neg_power_base",
)  # fmt: skip

#: histogram of the step-to-step input jump |u_k - u_{k-1}| (N m). With du = m 2^e (frexp,
#: 0.5 <= m < 1), bin = (e - HIST_E_LO) * HIST_SUB + floor((2 m - 1) HIST_SUB): HIST_SUB bins per
#: octave, linear in the mantissa (a bin spans at most 1/16 of an octave, 4.4 %). Bin 0 also
#: holds zeros and everything below 2^(HIST_E_LO - 1); the last bin everything above.
HIST_E_LO, HIST_SUB, HIST_OCTAVES = -60, 16, 80
HIST_BINS = HIST_SUB * HIST_OCTAVES


def hist_upper_edge(k: int) -> float:
    """Upper edge (N m) of jump-histogram bin k."""
    octave, sub = divmod(int(k), HIST_SUB)
    return (0.5 + 0.5 * (sub + 1) / HIST_SUB) * 2.0 ** (octave + HIST_E_LO)


class CoreParams(NamedTuple):
    """Every number the compiled loop needs. Built by :func:`softsmc.schemes.build`."""

    scheme: int
    # true plant (36) and twin deviations (A3)
    m: float
    L: float
    g: float
    kp: float
    full_gravity: bool
    stiffness: float
    damping: float
    # the controller's model of the plant
    m_model: float
    L_model: float
    kp_model: float
    full_gravity_model: bool
    stiffness_model: float  # the controller's estimate of k_e (0 in the paper's model)
    damping_model: float  # the controller's estimate of c_e (0 in the paper's model)
    # HOSM observer (8)/(9)
    k11: float
    k12: float
    k21: float
    k22: float
    k31: float
    p1: float  # 2/3
    p2: float  # 1/2 (E2: 1/3)
    obs_sign: float  # +1 (9), -1 literal (8) (E1)
    # STO (22)
    k1a: float
    k1b: float
    k1c: float
    k1d: float
    sto_sign: float  # +1 consistent with (22), -1 literal (24)/(25) (E10)
    # surfaces
    lam1: float
    lam21: float
    lam22: float
    a2: float
    ftsm_literal: bool  # E9
    lam31: float
    lam32: float
    a3: float
    b3: float
    lam11: float
    lam12: float
    lam13: float
    lam14: float
    a: float
    b: float
    b2: float
    sigma: float
    mu1: float
    mu2: float
    phi1_literal: bool  # E4
    e2h_literal: bool  # E3
    # controllers
    kz1: float
    kz2: float
    kz3: float
    kz4: float
    kzu: float
    sigma_s: float  # boundary layer (21)
    z_signed: bool  # E5 literal
    kp2_sign: float  # -1 (20), +1 literal (15) (E6)
    kp2_power: float  # 2 in (17), 1 in App. B (N1)
    k3g: float
    k3h: float
    q3_in_lsm_ftsm: bool  # E11
    # reference and disturbance
    traj_kind: int
    tr0: float
    tr1: float
    tr2: float
    tr3: float
    dist_channel: int  # 0 acceleration (A1), 1 torque
    d_amp: float
    d_freq: float
    d_phase: float
    d_bias: float
    d_step: float
    d_step_t: float
    # input limits and divergence bound
    saturate: bool
    p_min: float
    p_max: float
    q_bound: float
    qdot_bound: float


@inline_kernel
def control(t: float, qm: float, xc, P: CoreParams, diag, dxc) -> float:
    """One evaluation of observer + surface + controller at time t.

    Computes the additional control tau (rad/s^2), the physical input u (N m) and
    the pressure p (Pa, limited to [p_min, p_max] when ``P.saturate``), the time
    derivatives of the controller state into ``dxc`` and the diagnostics into
    ``diag``. Returns p. Nothing is mutated but ``diag`` and ``dxc``.
    """
    qd, qd1, qd2 = reference(t, P.traj_kind, P.tr0, P.tr1, P.tr2, P.tr3)
    qh1 = xc[QH1]
    qh2 = xc[QH2]
    qh3 = xc[QH3]
    z = xc[Z]
    xi = xc[XI]
    eta = xc[ETA]
    e1 = qm - qd
    e2h = qh2 - (qd if P.e2h_literal else qd1)  # E3
    qt1 = qh1 - qm  # (9)
    sb = math.nan
    sing = 0.0
    zb = False
    negbase = math.inf  # |base| of the law's negative power, if it has one (A7)
    dz = 0.0
    dxi = 0.0
    deta = 0.0
    scheme = P.scheme

    if scheme == HOSM_NFTSM:
        s = srf.nftsm(e1, e2h, P.lam31, P.lam32, P.a3, P.b3)  # (31)
        ks1, ks2, kp1, kp2 = P.k3g, P.k3h, math.nan, math.nan
        tau = (
            ctl.hosm_cancel(qt1, P.k21, P.k22, P.p2)
            + ctl.model_feedforward(qm, qh2, qd2, qh3, True)
            - ctl.nftsm_equivalent(e1, e2h, P.lam31, P.lam32, P.a3, P.b3)
            - P.k3g * spow(s, 0.5)
            - P.k3h * s
        )  # (33)
    else:
        # N1 concerns only the proposed controller: every other STC prints k_p2 ~ z^2
        power = P.kp2_power if scheme == PROPOSED else 2.0
        ks1, ks2, kp1, kp2 = ctl.adaptive_gains(z, P.kz1, P.kz2, P.kz3, P.kz4, power)  # (17)
        kp2_sign = -1.0
        if scheme == STO_LSM:
            s = srf.lsm(e1, e2h, P.lam1)  # (23)
            inj = -P.k1c * sgn(qt1) - P.k1d * qt1
            tau = (
                ctl.model_feedforward(qm, qh2, qd2, 0.0, False)
                - P.lam1 * e2h
                - P.sto_sign * inj
                + ctl.stc_output(s, ks1, ks2, xi)
                + P.sto_sign * eta
            )  # (25), E10
            deta = P.lam1 * inj
        elif scheme == HOSM_LSM:
            s = srf.lsm(e1, e2h, P.lam1)  # (23)
            tau = (
                ctl.hosm_cancel(qt1, P.k21, P.k22, P.p2)
                + ctl.model_feedforward(qm, qh2, qd2, qh3, P.q3_in_lsm_ftsm)
                - P.lam1 * e2h
                + ctl.stc_output(s, ks1, ks2, xi)
            )  # (35), E11
        elif scheme == HOSM_FTSM:
            s = srf.ftsm(e1, e2h, P.lam21, P.lam22, P.a2)  # (27)
            term, zb = ctl.ftsm_singular(e1, e2h, P.lam22, P.a2, P.ftsm_literal)  # E9
            sing = abs(term)
            negbase = abs(e2h) if P.ftsm_literal else abs(e1)
            tau = (
                ctl.hosm_cancel(qt1, P.k21, P.k22, P.p2)
                + ctl.model_feedforward(qm, qh2, qd2, qh3, P.q3_in_lsm_ftsm)
                - P.lam21 * e2h
                - term
                + ctl.stc_output(s, ks1, ks2, xi)
            )  # (29), E11
        else:  # PROPOSED
            sb = srf.sbar(e1, e2h, P.lam13, P.lam14, P.b2)  # (11), E8
            ph = srf.phi(e1, sb, P.a, P.b, P.sigma, P.mu1, P.mu2)  # (11)
            s = srf.proposed(e1, e2h, P.lam11, P.lam12, ph)  # (10)
            slope, zb = srf.phi_slope(e1, sb, P.a, P.b, P.sigma, P.mu1, P.mu2)
            phi1 = slope * (qh2 if P.phi1_literal else e2h)  # (16), E4
            sing = abs(P.lam12 * phi1)
            if sb == 0.0 or abs(e1) >= P.sigma:
                negbase = abs(e1)  # a |e1|^(a-1): bounded by a sigma^(a-1) unless s_bar = 0
            tau = (
                ctl.hosm_cancel(qt1, P.k21, P.k22, P.p2)
                + ctl.model_feedforward(qm, qh2, qd2, qh3, True)
                - P.lam11 * e2h
                - P.lam12 * phi1
                + ctl.stc_output(s, ks1, ks2, xi)
            )  # (15)
            kp2_sign = P.kp2_sign  # E6
        dz = ctl.z_rate(s, P.kzu, P.sigma_s, P.z_signed)  # (17)/(21), E5
        dxi = ctl.xi_rate(s, kp1, kp2, kp2_sign)  # (20), E6

    # physical input and pressure through the controller's model: u = M tau + G (+ k_e q + c_e qh2
    # when the model knows the elastomer), p = u / k_p
    elastic = P.stiffness_model * qm + P.damping_model * qh2
    u = input_from_tau(tau, qm, P.m_model, P.L_model, P.g, P.full_gravity_model) + elastic
    p = u / P.kp_model
    tau_applied = tau
    if P.saturate and (p < P.p_min or p > P.p_max):
        p = min(max(p, P.p_min), P.p_max)
        u = P.kp_model * p
        tau_applied = tau_from_input(u - elastic, qm, P.m_model, P.L_model, P.g, P.full_gravity_model)

    # observers see the control that was really applied
    if scheme == STO_LSM:
        d1, d2 = sto_rhs(qm, qh1, qh2, tau_applied, P.k1a, P.k1b, P.k1c, P.k1d, 1.0)
        d3 = 0.0
    else:
        d1, d2, d3 = hosm_rhs(
            qm, qh1, qh2, qh3, tau_applied, P.k11, P.k12, P.k21, P.k22, P.k31, P.p1, P.p2, P.obs_sign
        )
    dxc[QH1] = d1
    dxc[QH2] = d2
    dxc[QH3] = d3
    dxc[Z] = dz
    dxc[XI] = dxi
    dxc[ETA] = deta

    diag[D_QD] = qd
    diag[D_QD1] = qd1
    diag[D_QD2] = qd2
    diag[D_E1] = e1
    diag[D_E2H] = e2h
    diag[D_S] = s
    diag[D_SBAR] = sb
    diag[D_KS1] = ks1
    diag[D_KS2] = ks2
    diag[D_KP1] = kp1
    diag[D_KP2] = kp2
    diag[D_SING] = sing
    diag[D_ZB] = 1.0 if zb else 0.0
    diag[D_TAU] = tau_applied
    diag[D_U] = u
    diag[D_P] = p
    diag[D_NEGBASE] = negbase
    return p


@inline_kernel
def disturbance_accel(t: float, q: float, P: CoreParams) -> tuple[float, float]:
    """(d1, d0): the disturbance as acceleration (rad/s^2) and as torque (N m) (A1)."""
    d = disturbance(t, P.d_amp, P.d_freq, P.d_phase, P.d_bias, P.d_step, P.d_step_t)
    M = inertia(q, P.m, P.L)
    if P.dist_channel == 0:
        return d, M * d
    return d / M, d


@inline_kernel
def plant_rhs(t: float, y, p: float, P: CoreParams) -> tuple[float, float, float]:
    """(q', q'', d1) of the true plant (36) driven by pressure p (Pa)."""
    d1, d0 = disturbance_accel(t, y[0], P)
    acc = acceleration(
        y[0], y[1], P.kp * p, d0, P.m, P.L, P.g, P.full_gravity, P.stiffness, P.damping
    )
    return y[1], acc, d1


@kernel
def closed_loop(P: CoreParams, y0, xc0, dt: float, n_steps: int, decimation: int, noise, out, hist):
    """Explicit-Euler closed loop, the controller evaluated every step (A4).

    Parameters
    ----------
    P : CoreParams
    y0 : float64[2], initial q (rad), q' (rad/s).
    xc0 : float64[6], initial controller state.
    dt : step (s).  n_steps : number of steps.  decimation : record every k-th step.
    noise : float64[n_steps] added to the measured angle (rad), or an empty array.
    out : float64[rows, N_SIGNALS], filled row by row.
    hist : int64[HIST_BINS], histogram of |u_k - u_{k-1}| (see HIST_E_LO).

    Returns
    -------
    float64[N_STATS] statistics at full resolution (see STAT_NAMES).
    """
    stats = np.zeros(N_STATS)
    y = y0.copy()
    xc = xc0.copy()
    dxc = np.zeros(N_STATE)
    diag = np.zeros(N_DIAG)
    has_noise = noise.shape[0] > 0
    u_prev = 0.0
    row = 0
    stats[S_T_DIV] = math.nan
    stats[S_MIN_NEGBASE] = math.inf
    k = 0
    while k < n_steps:
        t = k * dt
        qm = y[0] + noise[k] if has_noise else y[0]
        p = control(t, qm, xc, P, diag, dxc)
        u = diag[D_U]
        dq, ddq, d1 = plant_rhs(t, y, p, P)
        if not (math.isfinite(u) and math.isfinite(ddq) and math.isfinite(dxc[QH2]) and math.isfinite(dxc[Z])):
            stats[S_DIVERGED] = 1.0
            stats[S_T_DIV] = t
            break
        # statistics at full resolution
        if k > 0:
            du = abs(u - u_prev)
            stats[S_TV_U] += du
            if du > stats[S_MAX_DU]:
                stats[S_MAX_DU] = du
            b = 0
            if du > 0.0:
                mant, ex = math.frexp(du)
                b = (ex - HIST_E_LO) * HIST_SUB + int((2.0 * mant - 1.0) * HIST_SUB)
                b = min(max(b, 0), HIST_BINS - 1)
            hist[b] += 1
        u_prev = u
        stats[S_MAX_U] = max(stats[S_MAX_U], abs(u))
        stats[S_MAX_P] = max(stats[S_MAX_P], abs(p))
        stats[S_MAX_TAU] = max(stats[S_MAX_TAU], abs(diag[D_TAU]))
        stats[S_MAX_SING] = max(stats[S_MAX_SING], diag[D_SING])
        stats[S_ZERO_BASE] += diag[D_ZB]
        stats[S_MIN_NEGBASE] = min(stats[S_MIN_NEGBASE], diag[D_NEGBASE])
        if P.saturate and (p <= P.p_min or p >= P.p_max):
            stats[S_SATURATED] += 1.0
        if k % decimation == 0 and row < out.shape[0]:
            r = out[row]
            r[0] = t
            r[1] = y[0]
            r[2] = y[1]
            r[3] = qm
            r[4] = diag[D_QD]
            r[5] = diag[D_QD1]
            r[6] = diag[D_QD2]
            r[7] = xc[QH1]
            r[8] = xc[QH2]
            r[9] = xc[QH3]
            r[10] = diag[D_E1]
            r[11] = diag[D_E2H]
            r[12] = diag[D_S]
            r[13] = diag[D_SBAR]
            r[14] = xc[Z]
            r[15] = xc[XI]
            r[16] = xc[ETA]
            r[17] = diag[D_TAU]
            r[18] = u
            r[19] = p
            r[20] = d1
            r[21] = diag[D_KS1]
            r[22] = diag[D_KS2]
            r[23] = diag[D_KP1]
            r[24] = diag[D_KP2]
            r[25] = diag[D_SING]
            row += 1
        # explicit Euler
        y[0] += dt * dq
        y[1] += dt * ddq
        for i in range(N_STATE):
            xc[i] += dt * dxc[i]
        k += 1
        if not (math.isfinite(y[0]) and math.isfinite(y[1])) or abs(y[0]) > P.q_bound or abs(y[1]) > P.qdot_bound:
            stats[S_DIVERGED] = 1.0
            stats[S_T_DIV] = k * dt
            break
    stats[S_STEPS] = k
    stats[S_ROWS] = row
    return stats
