"""The compiled closed loop: one control step for any scheme of the registry, and the
fixed-step simulator built on it.

Everything numeric reaches compiled code through :class:`CoreParams`, a NamedTuple
of plain numbers generated from the parameter dataclasses and filled by
:func:`softsmc.schemes.build`; nothing here reads files or knows names. A scheme is
three integer codes, one per part, and each part is one small compiled function:

    observer_coupling / observer_rhs   OBS_HOSM (8)/(9), OBS_STO (22)
    surface                            SURF_LSM (23), SURF_FTSM (27), SURF_NFTSM (31), SURF_PROPOSED (10)
    law                                LAW_STC (15)/(25)/(29)/(35), LAW_STC_FIXED, LAW_NFTSM (33)

Every law has the same shape (the cancellation of the observer's injection, the
model feedforward, the surface's equivalent terms, then the reaching law):

    tau = c_obs(qt1) - f(q1, qh2) + qd'' [- qh3] - L1 - i_obs - L2 + (reaching law) + g_obs eta

A code that no branch implements makes its function return NaN, which ends the run
as diverged at its first step; :func:`softsmc.schemes.build` already refuses such a
code, so this is the second line of defence, never another law.

Controller state ``xc`` and the diagnostics are indexed by the enumerations of
:mod:`softsmc.signals`. Plant state ``y`` (float64[2]): q, q'.
"""

from __future__ import annotations

import math
from dataclasses import fields
from typing import NamedTuple

import numpy as np

from softsmc import controllers as ctl
from softsmc import surfaces as srf
from softsmc._jit import inline_kernel, kernel
from softsmc.disturbances import CHANNELS, Disturbance, disturbance
from softsmc.kernels import neg_pow, sgn, spow
from softsmc.observers import hosm_rhs, sto_rhs
from softsmc.params import GAIN_CLASSES, Limits, PlantParams
from softsmc.plant import acceleration, inertia, input_from_tau, tau_from_input
from softsmc.signals import (
    DIAG_NAMES,
    N_DIAG,
    N_FRAME,
    N_LOOP,
    N_SIGNALS,
    N_STATE,
    N_STATS,
    SIGNAL_SOURCE,
    SIGNALS,
    STAT_NAMES,
    STATE_NAMES,
    Diag,
    Loop,
    Stat,
    State,
)
from softsmc.trajectories import Trajectory, reference

__all__ = [
    "OBS_HOSM", "OBS_STO", "SURF_LSM", "SURF_FTSM", "SURF_NFTSM", "SURF_PROPOSED", "LAW_STC", "LAW_STC_FIXED",
    "LAW_NFTSM", "OBSERVER_CODES", "SURFACE_CODES", "LAW_CODES", "CoreParams", "RECORD_LAYOUT", "record_fields",
    "record_values", "make_params", "applied_input", "control",
    "plant_rhs", "closed_loop", "SIGNALS", "STAT_NAMES", "DIAG_NAMES", "STATE_NAMES", "N_STATE", "N_DIAG",
    "N_SIGNALS", "N_STATS", "HIST_BINS", "hist_upper_edge",
]  # fmt: skip

# part codes: the registry (softsmc.parts) maps part names to these; each has one branch below
OBS_HOSM, OBS_STO = 0, 1
SURF_LSM, SURF_FTSM, SURF_NFTSM, SURF_PROPOSED = 0, 1, 2, 3
LAW_STC, LAW_STC_FIXED, LAW_NFTSM = 0, 1, 2
#: the codes this core implements (build refuses any other)
OBSERVER_CODES = (OBS_HOSM, OBS_STO)
SURFACE_CODES = (SURF_LSM, SURF_FTSM, SURF_NFTSM, SURF_PROPOSED)
LAW_CODES = (LAW_STC, LAW_STC_FIXED, LAW_NFTSM)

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


# --------------------------------------------------------------------------------------------
# The compiled parameter record, generated from the dataclasses
# --------------------------------------------------------------------------------------------

#: switches that are not a dataclass field: part codes and errata readings (set by build)
SWITCHES: tuple[tuple[str, type, str], ...] = (
    ("observer", int, "observer code (OBS_*)"),
    ("surface", int, "surface code (SURF_*)"),
    ("law", int, "law code (LAW_*)"),
    ("p1", float, "first HOSM injection exponent, 2/3 (8)"),
    ("p2", float, "second HOSM injection exponent, 1/2 (E2: 1/3)"),
    ("obs_sign", float, "+1 error form (9), -1 literal (8) (E1)"),
    ("sto_sign", float, "+1 consistent with (22), -1 literal (24)/(25) (E10)"),
    ("ftsm_literal", bool, "singular term of (28)/(29) as printed (E9)"),
    ("phi1_literal", bool, "phi1 of (16) with qh2 (E4)"),
    ("e2h_literal", bool, "e2hat = qh2 - qd (E3)"),
    ("z_signed", bool, "z' = kzu s^[1/2] as printed (E5)"),
    ("kp2_sign", float, "-1 (20), +1 literal (15) (E6)"),
    ("kp2_power", float, "k_p2 = kz4 z^power: 2 in (17), 1 in App. B (N1)"),
    ("use_q3", bool, "the law subtracts qh3 ((15), (33); (29), (35) only under E11 with-q3)"),
    ("saturate", bool, "limit p to [p_min, p_max]"),
)

#: record fields taken from a dataclass: (class, prefix, suffix); names are prefix + field + suffix
_BLOCKS: tuple[tuple[type, str, str], ...] = (
    (PlantParams, "", ""),  # the true plant (36) and twin deviations (A3)
    (PlantParams, "", "_model"),  # the controller's model of the plant
    *((cls, "", "") for cls in GAIN_CLASSES),  # observer, surface and law gains
    (Trajectory, "traj_", ""),
    (Disturbance, "dist_", ""),
    (Limits, "", ""),
)

#: fields whose dataclass value is not a number: how the record encodes it (kind, converter)
_ENCODE = {
    (Trajectory, "kind"): (int, lambda obj: obj.code),
    (Disturbance, "channel"): (int, lambda obj: CHANNELS[obj.channel]),
    (Limits, "p_min"): (float, lambda obj: -math.inf if obj.p_min is None else obj.p_min),
    (Limits, "p_max"): (float, lambda obj: math.inf if obj.p_max is None else obj.p_max),
}

_KINDS = {"bool": bool, "int": int}


def _block_fields(cls, prefix: str, suffix: str):
    for f in fields(cls):
        enc = _ENCODE.get((cls, f.name))
        if enc is None and str(f.type) not in ("float", "float | None", "int", "bool"):
            raise TypeError(f"CoreParams: {cls.__name__}.{f.name} ({f.type}) needs an entry in core._ENCODE")
        kind = enc[0] if enc else _KINDS.get(str(f.type), float)
        yield prefix + f.name + suffix, kind, f.name, enc


def _record_layout() -> tuple[tuple[str, type], ...]:
    out: list[tuple[str, type]] = [(n, k) for n, k, _ in SWITCHES]
    for cls, prefix, suffix in _BLOCKS:
        out.extend((name, kind) for name, kind, _, _ in _block_fields(cls, prefix, suffix))
    names = [n for n, _ in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise TypeError(f"CoreParams: fields defined twice: {dup}")
    return tuple(out)


#: (name, kind) of every CoreParams field, in order
RECORD_LAYOUT = _record_layout()
CoreParams = NamedTuple("CoreParams", list(RECORD_LAYOUT))
CoreParams.__doc__ = (
    "Every number the compiled loop needs, generated from SWITCHES and the fields of "
    + ", ".join(sorted({c.__name__ for c, _, _ in _BLOCKS}))
    + ". Built by softsmc.schemes.build."
)


def record_fields(cls: type, prefix: str = "", suffix: str = "") -> tuple[str, ...]:
    """The CoreParams field names that hold the fields of dataclass ``cls``."""
    return tuple(name for name, _, _, _ in _block_fields(cls, prefix, suffix))


def record_values(obj, prefix: str = "", suffix: str = "") -> dict[str, object]:
    """The record fields of one dataclass instance (field names with ``prefix``/``suffix``)."""
    return {
        name: (enc[1](obj) if enc else getattr(obj, field))
        for name, _, field, enc in _block_fields(type(obj), prefix, suffix)
    }


def make_params(values: dict[str, object]) -> CoreParams:
    """A CoreParams from a complete mapping, each value coerced to its field's kind."""
    missing = [n for n, _ in RECORD_LAYOUT if n not in values]
    extra = sorted(set(values) - {n for n, _ in RECORD_LAYOUT})
    if missing or extra:
        raise ValueError(f"CoreParams: missing fields {missing}, unknown fields {extra}")
    return CoreParams(**{n: kind(values[n]) for n, kind in RECORD_LAYOUT})


# --------------------------------------------------------------------------------------------
# The parts: one compiled function each, dispatched on the part code
# --------------------------------------------------------------------------------------------


@inline_kernel
def observer_coupling(qt1: float, P: CoreParams) -> tuple[float, float, float]:
    """What the law needs from its observer: (c_obs, inj, g_obs).

    HOSM (8): c_obs = k21 qt1^[p2] + k22 qt1 cancels the injection into qh2 (15), (29),
    (33), (35); no STO terms. STO (22), as in (25) with E10: the law subtracts
    ``sto_sign * inj`` with inj = -k1c sign(qt1) - k1d qt1, and adds ``g_obs eta`` with
    g_obs = sto_sign. NaN for an unknown code.
    """
    if P.observer == OBS_HOSM:
        return ctl.hosm_cancel(qt1, P.k21, P.k22, P.p2), 0.0, 0.0
    if P.observer == OBS_STO:
        return 0.0, -P.k1c * sgn(qt1) - P.k1d * qt1, P.sto_sign
    nan = math.nan
    return nan, nan, nan


@inline_kernel
def observer_rhs(qm: float, qh1: float, qh2: float, qh3: float, tau: float, P: CoreParams):
    """(qh1', qh2', qh3') of the scheme's observer driven by the applied tau; NaN if unknown."""
    if P.observer == OBS_HOSM:
        return hosm_rhs(qm, qh1, qh2, qh3, tau, P.k11, P.k12, P.k21, P.k22, P.k31, P.p1, P.p2, P.obs_sign)
    if P.observer == OBS_STO:
        d1, d2 = sto_rhs(qm, qh1, qh2, tau, P.k1a, P.k1b, P.k1c, P.k1d, 1.0)
        return d1, d2, 0.0
    nan = math.nan
    return nan, nan, nan


@inline_kernel
def surface(e1: float, e2h: float, qh2: float, P: CoreParams):
    """The scheme's sliding surface and its equivalent-control terms.

    Returns ``(s, sbar, L1, L2, ds_de1, sing, zero_base, neg_base)``: the surface s, the
    switching surface s_bar (NaN if none), the two terms the law subtracts (L1 from
    the linear part, L2 from the nonlinear one), the gain ds/de1 with which the STO
    coupling integrates its injection (lam1 in (25)), the size of the singular term,
    whether a negative power met a zero base, and the |base| of that power (A7).
    NaN for an unknown code.
    """
    nan = math.nan
    if P.surface == SURF_LSM:
        s = srf.lsm(e1, e2h, P.lam1)  # (23)
        return s, nan, P.lam1 * e2h, 0.0, P.lam1, 0.0, False, math.inf
    if P.surface == SURF_FTSM:
        s = srf.ftsm(e1, e2h, P.lam21, P.lam22, P.a2)  # (27)
        term, zb = ctl.ftsm_singular(e1, e2h, P.lam22, P.a2, P.ftsm_literal)  # (29), E9
        negbase = abs(e2h) if P.ftsm_literal else abs(e1)
        ds = P.lam21
        if P.observer == OBS_STO:  # only the STO coupling needs ds/de1 (saves a power per step)
            val, _ = neg_pow(e1, P.a2 - 1.0)
            ds += P.a2 * P.lam22 * val
        return s, nan, P.lam21 * e2h, term, ds, abs(term), zb, negbase
    if P.surface == SURF_NFTSM:
        s = srf.nftsm(e1, e2h, P.lam31, P.lam32, P.a3, P.b3)  # (31)
        eq = ctl.nftsm_equivalent(e1, e2h, P.lam31, P.lam32, P.a3, P.b3)  # (33)
        ds = 1.0
        if P.observer == OBS_STO:
            ds += P.lam31 * P.a3 * abs(e1) ** (P.a3 - 1.0)
        return s, nan, eq, 0.0, ds, 0.0, False, math.inf
    if P.surface == SURF_PROPOSED:
        sb = srf.sbar(e1, e2h, P.lam13, P.lam14, P.b2)  # (11), E8
        ph = srf.phi(e1, sb, P.a, P.b, P.sigma, P.mu1, P.mu2)  # (11)
        s = srf.proposed(e1, e2h, P.lam11, P.lam12, ph)  # (10)
        slope, zb = srf.phi_slope(e1, sb, P.a, P.b, P.sigma, P.mu1, P.mu2)
        phi1 = slope * (qh2 if P.phi1_literal else e2h)  # (16), E4
        negbase = math.inf
        if sb == 0.0 or abs(e1) >= P.sigma:
            negbase = abs(e1)  # a |e1|^(a-1): bounded by a sigma^(a-1) unless s_bar = 0
        return s, sb, P.lam11 * e2h, P.lam12 * phi1, P.lam11 + P.lam12 * slope, abs(P.lam12 * phi1), zb, negbase
    return nan, nan, nan, nan, nan, nan, False, nan


@inline_kernel
def law(tau: float, s: float, z: float, xi: float, P: CoreParams):
    """The reaching law added to ``tau``, its gains and the rates of z and xi.

    Returns ``(tau, k_s1, k_s2, k_p1, k_p2, z', xi')``.

    - LAW_STC: the adaptive STC of (15)/(25)/(29)/(35): gains (17), output (20), z' of
      (17)/(21) (E5), xi' of (20) (E6).
    - LAW_STC_FIXED: the same STC with z' = 0, so its gains stay at their values for z0.
    - LAW_NFTSM: (33), -k3g s^[1/2] - k3h s with fixed gains and no integral.

    NaN for an unknown code.
    """
    nan = math.nan
    if P.law == LAW_NFTSM:
        return tau - P.k3g * spow(s, 0.5) - P.k3h * s, P.k3g, P.k3h, nan, nan, 0.0, 0.0
    if P.law == LAW_STC or P.law == LAW_STC_FIXED:
        ks1, ks2, kp1, kp2 = ctl.adaptive_gains(z, P.kz1, P.kz2, P.kz3, P.kz4, P.kp2_power)  # (17)
        tau = tau + ctl.stc_output(s, ks1, ks2, xi)
        dz = 0.0
        if P.law == LAW_STC:
            dz = ctl.z_rate(s, P.kzu, P.sigma_s, P.z_signed)  # (17)/(21), E5
        dxi = ctl.xi_rate(s, kp1, kp2, P.kp2_sign)  # (20), E6
        return tau, ks1, ks2, kp1, kp2, dz, dxi
    return nan, nan, nan, nan, nan, nan, nan


@inline_kernel
def applied_input(tau: float, qm: float, qh2: float, P: CoreParams) -> tuple[float, float, float]:
    """``(p, u, tau_applied)``: the pressure (Pa), physical input (N m) and applied tau of a commanded tau.

    Through the controller's model: u = M tau + G (+ k_e q + c_e qh2 when the model knows the
    elastomer), p = u / k_p; with ``P.saturate`` p is limited to [p_min, p_max] and tau_applied is
    the tau that limited pressure produces (what the observers must see).
    """
    elastic = P.stiffness_model * qm + P.damping_model * qh2
    u = input_from_tau(tau, qm, P.m_model, P.L_model, P.g, P.full_gravity_model) + elastic
    p = u / P.kp_model
    tau_applied = tau
    if P.saturate and (p < P.p_min or p > P.p_max):
        p = min(max(p, P.p_min), P.p_max)
        u = P.kp_model * p
        tau_applied = tau_from_input(u - elastic, qm, P.m_model, P.L_model, P.g, P.full_gravity_model)
    return p, u, tau_applied


@inline_kernel
def control(t: float, qm: float, xc, P: CoreParams, diag, dxc) -> float:
    """One evaluation of observer + surface + law at time t.

    Computes the additional control tau (rad/s^2), the physical input u (N m) and
    the pressure p (Pa, limited to [p_min, p_max] when ``P.saturate``), the time
    derivatives of the controller state into ``dxc`` and the diagnostics into
    ``diag``. Returns p. Nothing is mutated but ``diag`` and ``dxc``.
    """
    qd, qd1, qd2 = reference(t, P.traj_kind, P.traj_c0, P.traj_c1, P.traj_c2, P.traj_c3)
    qh1 = xc[State.qh1]
    qh2 = xc[State.qh2]
    qh3 = xc[State.qh3]
    e1 = qm - qd
    e2h = qh2 - (qd if P.e2h_literal else qd1)  # E3
    qt1 = qh1 - qm  # (9)

    cancel, inj, g_eta = observer_coupling(qt1, P)
    s, sb, L1, L2, ds_de1, sing, zb, negbase = surface(e1, e2h, qh2, P)
    tau = cancel + ctl.model_feedforward(qm, qh2, qd2, qh3, P.use_q3)
    tau -= L1
    tau -= P.sto_sign * inj  # E10 (inj = 0 for the HOSM)
    tau -= L2
    tau, ks1, ks2, kp1, kp2, dz, dxi = law(tau, s, xc[State.z], xc[State.xi], P)
    tau += g_eta * xc[State.eta]
    deta = ds_de1 * inj  # (25): eta' = lam1 (-k1c sign(qt1) - k1d qt1); 0 for the HOSM

    p, u, tau_applied = applied_input(tau, qm, qh2, P)

    # observers see the control that was really applied
    d1, d2, d3 = observer_rhs(qm, qh1, qh2, qh3, tau_applied, P)
    dxc[State.qh1] = d1
    dxc[State.qh2] = d2
    dxc[State.qh3] = d3
    dxc[State.z] = dz
    dxc[State.xi] = dxi
    dxc[State.eta] = deta

    diag[Diag.qd] = qd
    diag[Diag.qd_dot] = qd1
    diag[Diag.qd_ddot] = qd2
    diag[Diag.e1] = e1
    diag[Diag.e2hat] = e2h
    diag[Diag.s] = s
    diag[Diag.sbar] = sb
    diag[Diag.k_s1] = ks1
    diag[Diag.k_s2] = ks2
    diag[Diag.k_p1] = kp1
    diag[Diag.k_p2] = kp2
    diag[Diag.singular_term] = sing
    diag[Diag.zero_base] = 1.0 if zb else 0.0
    diag[Diag.tau] = tau_applied
    diag[Diag.u] = u
    diag[Diag.p] = p
    diag[Diag.neg_power_base] = negbase
    return p


@inline_kernel
def disturbance_accel(t: float, q: float, P: CoreParams) -> tuple[float, float]:
    """(d1, d0): the disturbance as acceleration (rad/s^2) and as torque (N m) (A1)."""
    d = disturbance(t, P.dist_amplitude, P.dist_frequency, P.dist_phase, P.dist_bias, P.dist_step,
                    P.dist_step_time)  # fmt: skip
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


@inline_kernel
def _physics(stats, q: float, P: CoreParams) -> None:
    """Fold state q into the run's min_inertia (M(q) of (36)) and max_abs_q; a NaN q changes neither."""
    M = inertia(q, P.m, P.L)
    if M < stats[Stat.min_inertia]:
        stats[Stat.min_inertia] = M
    if abs(q) > stats[Stat.max_abs_q]:
        stats[Stat.max_abs_q] = abs(q)


@kernel
def closed_loop(P: CoreParams, y0, xc0, dt: float, n_steps: int, decimation: int, noise, out, hist):
    """Explicit-Euler closed loop, the controller evaluated every step (A4).

    Parameters
    ----------
    P : CoreParams
    y0 : float64[2], initial q (rad), q' (rad/s).
    xc0 : float64[N_STATE], initial controller state (see softsmc.signals.STATE_NAMES).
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
    frame = np.zeros(N_FRAME)
    has_noise = noise.shape[0] > 0
    u_prev = 0.0
    row = 0
    stats[Stat.t_diverged] = math.nan
    stats[Stat.min_neg_power_base] = math.inf
    stats[Stat.min_inertia] = math.inf
    k = 0
    while k < n_steps:
        t = k * dt
        _physics(stats, y[0], P)  # the state q_k this step starts from (q_0 included)
        qm = y[0] + noise[k] if has_noise else y[0]
        p = control(t, qm, xc, P, diag, dxc)
        u = diag[Diag.u]
        dq, ddq, d1 = plant_rhs(t, y, p, P)
        if not (math.isfinite(u) and math.isfinite(ddq) and math.isfinite(dxc[State.qh2])
                and math.isfinite(dxc[State.z])):  # fmt: skip
            stats[Stat.diverged] = 1.0
            stats[Stat.t_diverged] = t
            break
        # statistics at full resolution
        if k > 0:
            du = abs(u - u_prev)
            stats[Stat.tv_u] += du
            if du > stats[Stat.max_du]:
                stats[Stat.max_du] = du
            b = 0
            if du > 0.0:
                mant, ex = math.frexp(du)
                b = (ex - HIST_E_LO) * HIST_SUB + int((2.0 * mant - 1.0) * HIST_SUB)
                b = min(max(b, 0), HIST_BINS - 1)
            hist[b] += 1
        u_prev = u
        stats[Stat.max_abs_u] = max(stats[Stat.max_abs_u], abs(u))
        stats[Stat.max_abs_p] = max(stats[Stat.max_abs_p], abs(p))
        stats[Stat.max_abs_tau] = max(stats[Stat.max_abs_tau], abs(diag[Diag.tau]))
        stats[Stat.max_singular_term] = max(stats[Stat.max_singular_term], diag[Diag.singular_term])
        stats[Stat.zero_base_events] += diag[Diag.zero_base]
        stats[Stat.min_neg_power_base] = min(stats[Stat.min_neg_power_base], diag[Diag.neg_power_base])
        if P.saturate and (p <= P.p_min or p >= P.p_max):
            stats[Stat.saturated_steps] += 1.0
        if inertia(y[0], P.m, P.L) < 0.0:
            stats[Stat.negative_inertia_steps] += 1.0
        if k % decimation == 0 and row < out.shape[0]:
            # the frame of softsmc.signals: loop quantities, state, diagnostics
            frame[Loop.t] = t
            frame[Loop.q] = y[0]
            frame[Loop.qdot] = y[1]
            frame[Loop.q_meas] = qm
            frame[Loop.d1] = d1
            for i in range(N_STATE):
                frame[N_LOOP + i] = xc[i]
            for i in range(N_DIAG):
                frame[N_LOOP + N_STATE + i] = diag[i]
            r = out[row]
            for j in range(N_SIGNALS):
                r[j] = frame[SIGNAL_SOURCE[j]]
            row += 1
        # explicit Euler
        y[0] += dt * dq
        y[1] += dt * ddq
        for i in range(N_STATE):
            xc[i] += dt * dxc[i]
        k += 1
        _physics(stats, y[0], P)  # the state reached, also the one the bound test refuses
        if not (math.isfinite(y[0]) and math.isfinite(y[1])) or abs(y[0]) > P.q_bound or abs(y[1]) > P.qdot_bound:
            stats[Stat.diverged] = 1.0
            stats[Stat.t_diverged] = k * dt
            break
    stats[Stat.steps] = k
    stats[Stat.rows] = row
    return stats
