"""The compiled closed loop: one step for any scheme of the registry, written once, and the
fixed-step simulator built on it.

Everything numeric reaches compiled code through :class:`CoreParams`, a NamedTuple of plain
numbers generated from the registry (:func:`softsmc.parts.freeze`: the switches, the plant, the
controller's model, every registered part's gains under its namespace, the trajectory, the
disturbance, the limits) and filled by :func:`softsmc.schemes.build`; nothing here reads files or
knows names. A scheme is three integer codes, one per part; the dispatch on them
(``observer_coupling``, ``observer_rhs``, ``surface``, ``law``) is generated from the registry and
calls each part's kernel (:mod:`softsmc.paper_parts` for the paper's, a plugin's for its own).

:func:`step` is the one step: the controller (errors (E3, (9)), observer coupling, surface, law,
input and saturation, observer) and the plant (36), every law of the same shape

    tau = c_obs(qt1) - f(q1, qh2) + qd'' [- qh3] - L1 - i_obs - L2 + (reaching law) + g_obs eta

It serves :func:`closed_loop` (with a saving policy, the decimated recording, and a statistics
policy, the full-rate statistics), :func:`control` (the rig's :class:`softsmc.runtime.DiscreteController`)
and both batched kernels of :mod:`softsmc.lanes` (with their metric accumulation).

A code that no branch implements makes the dispatch return NaN, which ends the run as diverged
(status "non-finite") at its first step; :func:`softsmc.schemes.build` already refuses such a code,
so this is the second line of defence, never another law.

Controller state ``xc`` and the diagnostics are indexed by the enumerations of
:mod:`softsmc.signals`. Plant state ``y`` (float64[2]): q, q'.
"""

# ruff: noqa: F821 - the names generated from the registry (declared below) are bound by _install

from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import fields
from typing import NamedTuple

import numpy as np

from softsmc import controllers as ctl
from softsmc import parts
from softsmc._jit import JIT_DISABLED, inline_kernel, kernel
from softsmc.disturbances import CHANNELS, Disturbance, disturbance
from softsmc.elementary import float_bits
from softsmc.params import Limits, PlantParams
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
    Status,
)
from softsmc.trajectories import Trajectory, reference

__all__ = [
    "CoreParams", "RECORD_LAYOUT", "record_fields", "record_values", "make_params", "applied_input", "step",
    "control", "plant_rhs", "closed_loop", "SIGNALS", "STAT_NAMES", "DIAG_NAMES", "STATE_NAMES", "N_STATE",
    "N_DIAG", "N_SIGNALS", "N_STATS", "HIST_BINS", "hist_upper_edge",
]  # fmt: skip

#: histogram of the step-to-step input jump |u_k - u_{k-1}| (N m). With du = m 2^e (frexp,
#: 0.5 <= m < 1), bin = (e - HIST_E_LO) * HIST_SUB + floor((2 m - 1) HIST_SUB): HIST_SUB bins per
#: octave, linear in the mantissa (a bin spans at most 1/16 of an octave, 4.4 %). Bin 0 also
#: holds zeros and everything below 2^(HIST_E_LO - 1); the last bin everything above.
HIST_E_LO, HIST_SUB, HIST_OCTAVES = -60, 16, 80
HIST_BINS = HIST_SUB * HIST_OCTAVES
_HIST_SUB_BITS = HIST_SUB.bit_length() - 1  # HIST_SUB is a power of two: its bins are mantissa bits


def hist_upper_edge(k: int) -> float:
    """Upper edge (N m) of jump-histogram bin k."""
    octave, sub = divmod(int(k), HIST_SUB)
    return (0.5 + 0.5 * (sub + 1) / HIST_SUB) * 2.0 ** (octave + HIST_E_LO)


# --------------------------------------------------------------------------------------------
# The compiled parameter record, generated from the registry and the dataclasses
# --------------------------------------------------------------------------------------------

SWITCHES = parts.SWITCHES

#: fields whose dataclass value is not a number: how the record encodes it (kind, converter)
_ENCODE = {
    (Trajectory, "kind"): (int, lambda obj: obj.code),
    (Disturbance, "channel"): (int, lambda obj: CHANNELS[obj.channel]),
    (Limits, "p_min"): (float, lambda obj: -math.inf if obj.p_min is None else obj.p_min),
    (Limits, "p_max"): (float, lambda obj: math.inf if obj.p_max is None else obj.p_max),
}

_KINDS = {"bool": bool, "int": int}


def _blocks() -> tuple[tuple[type, str, str], ...]:
    """Record fields taken from a dataclass: (class, prefix, suffix); names are prefix + field + suffix."""
    return (
        (PlantParams, "", ""),  # the true plant (36) and twin deviations (A3)
        (PlantParams, "", "_model"),  # the controller's model of the plant
        *((cls, parts.namespace(cls) + "_", "") for cls in parts.gain_classes()),  # every part's gains
        (Trajectory, "traj_", ""),
        (Disturbance, "dist_", ""),
        (Limits, "", ""),
    )


def _block_fields(cls, prefix: str, suffix: str):
    for f in fields(cls):
        enc = _ENCODE.get((cls, f.name))
        ftype = f.type.__name__ if isinstance(f.type, type) else str(f.type)
        if enc is None and ftype not in ("float", "float | None", "int", "bool"):
            raise TypeError(f"CoreParams: {cls.__name__}.{f.name} ({f.type}) must be a float, int or bool "
                            "(or have an entry in core._ENCODE)")
        kind = enc[0] if enc else _KINDS.get(ftype, float)
        yield prefix + f.name + suffix, kind, f.name, enc


def _record_layout() -> tuple[tuple[str, type], ...]:
    out: list[tuple[str, type]] = [(n, k) for n, k, _ in SWITCHES]
    for cls, prefix, suffix in _blocks():
        out.extend((name, kind) for name, kind, _, _ in _block_fields(cls, prefix, suffix))
    names = [n for n, _ in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise TypeError(f"CoreParams: fields defined twice: {dup}")
    return tuple(out)


def _prefix(cls: type) -> str:
    for c, prefix, _ in _blocks()[2:-3]:
        if c is cls:
            return prefix
    return ""


def record_fields(cls: type, prefix: str | None = None, suffix: str = "") -> tuple[str, ...]:
    """The CoreParams field names that hold the fields of dataclass ``cls`` (a gains class: namespaced)."""
    return tuple(name for name, _, _, _ in _block_fields(cls, _prefix(cls) if prefix is None else prefix, suffix))


def record_values(obj, prefix: str | None = None, suffix: str = "") -> dict[str, object]:
    """The record fields of one dataclass instance (gains namespaced; else field names with ``prefix``/``suffix``)."""
    cls = type(obj)
    return {
        name: (enc[1](obj) if enc else getattr(obj, field))
        for name, _, field, enc in _block_fields(cls, _prefix(cls) if prefix is None else prefix, suffix)
    }


def make_params(values: dict[str, object]):
    """A CoreParams from a complete mapping, each value coerced to its field's kind."""
    layout = parts.frozen() and RECORD_LAYOUT
    missing = [n for n, _ in layout if n not in values]
    extra = sorted(set(values) - {n for n, _ in layout})
    if missing or extra:
        raise ValueError(f"CoreParams: missing fields {missing}, unknown fields {extra}")
    return CoreParams(**{n: kind(values[n]) for n, kind in layout})


# generated from the registry and installed by _install (softsmc.parts.freeze): declared here, bound there
CoreParams: type
RECORD_LAYOUT: tuple
observer_coupling: object
observer_rhs: object
observer_integrates: object
surface: object
law: object

_LAZY = ("CoreParams", "RECORD_LAYOUT", "observer_coupling", "observer_rhs", "observer_integrates", "surface",
         "law")  # fmt: skip


def __getattr__(name: str):
    if name in _LAZY:  # generated from the registry on first use
        parts.freeze()
        return globals()[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# --------------------------------------------------------------------------------------------
# Input, plant and the one step
# --------------------------------------------------------------------------------------------


@inline_kernel
def applied_input(tau: float, qm: float, qh2: float, P) -> tuple[float, float, float]:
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
def plant_given(q: float, qdot: float, p: float, d: float, P) -> tuple[float, float]:
    """``(q'', d1)`` of the true plant (36) under pressure p with the disturbance signal d(t) given, and
    the disturbance as acceleration d1 (A1 channel: 0 acceleration, 1 torque)."""
    M = inertia(q, P.m, P.L)
    if P.dist_channel == 0:
        d0, d1 = M * d, d
    else:
        d0, d1 = d, d / M
    return acceleration(q, qdot, P.kp * p, d0, P.m, P.L, P.g, P.full_gravity, P.stiffness, P.damping), d1


#: what one :func:`step` returns (units as in softsmc.signals)
StepOut = namedtuple("StepOut", ["p", "u", "tau", "e1", "e2h", "s", "sbar", "ks1", "ks2", "kp1", "kp2", "sing",
                                 "zb", "negbase", "ddq", "d1", "dqh1", "dqh2", "dqh3", "dz", "dxi", "deta"])


@inline_kernel
def step(qm, q, qdot, qh1, qh2, qh3, z, xi, eta, qd, qd1, qd2, dist, P):
    """One step of the closed loop at one time: the controller from the measured angle ``qm``, the state
    estimates and the reference (q_d, q_d', q_d''), then the plant (36) at its state (q, q') under the
    pressure it commands and the disturbance signal ``dist``. Returns a :data:`StepOut`: the command
    (p, u, applied tau), the diagnostics, q'' and the disturbance as acceleration, the controller state's
    derivatives. Scalars in, scalars out: the batched kernels call it once per lane."""
    e1 = qm - qd
    e2h = qh2 - (qd if P.e2h_literal else qd1)  # E3
    qt1 = qh1 - qm  # (9)
    cancel, inj, g_eta = observer_coupling(qt1, P)
    s, sb, L1, L2, ds_de1, sing, zb, negbase = surface(e1, e2h, qh2, observer_integrates(P), P)
    tau = cancel + ctl.model_feedforward(qm, qh2, qd2, qh3, P.use_q3)
    tau -= L1
    tau -= P.sto_sign * inj  # E10 (inj = 0 but for an integrating observer)
    tau -= L2
    tau, ks1, ks2, kp1, kp2, dz, dxi = law(tau, s, z, xi, P)
    tau += g_eta * eta
    deta = ds_de1 * inj  # (25): eta' = lam1 (-k1c sign(qt1) - k1d qt1); 0 for the HOSM
    p, u, tau_applied = applied_input(tau, qm, qh2, P)
    # observers see the control that was really applied
    d1, d2, d3 = observer_rhs(qm, qh1, qh2, qh3, tau_applied, P)
    ddq, dacc = plant_given(q, qdot, p, dist, P)
    return StepOut(p, u, tau_applied, e1, e2h, s, sb, ks1, ks2, kp1, kp2, sing, zb, negbase, ddq, dacc,
                   d1, d2, d3, dz, dxi, deta)


@inline_kernel
def _diagnostics(diag, qd: float, qd1: float, qd2: float, st) -> None:
    """The diagnostics of one step into ``diag`` (indexed by :class:`softsmc.signals.Diag`)."""
    diag[Diag.qd] = qd
    diag[Diag.qd_dot] = qd1
    diag[Diag.qd_ddot] = qd2
    diag[Diag.e1] = st.e1
    diag[Diag.e2hat] = st.e2h
    diag[Diag.s] = st.s
    diag[Diag.sbar] = st.sbar
    diag[Diag.k_s1] = st.ks1
    diag[Diag.k_s2] = st.ks2
    diag[Diag.k_p1] = st.kp1
    diag[Diag.k_p2] = st.kp2
    diag[Diag.singular_term] = st.sing
    diag[Diag.zero_base] = 1.0 if st.zb else 0.0
    diag[Diag.tau] = st.tau
    diag[Diag.u] = st.u
    diag[Diag.p] = st.p
    diag[Diag.neg_power_base] = st.negbase


@inline_kernel
def _derivatives(dxc, st) -> None:
    dxc[State.qh1] = st.dqh1
    dxc[State.qh2] = st.dqh2
    dxc[State.qh3] = st.dqh3
    dxc[State.z] = st.dz
    dxc[State.xi] = st.dxi
    dxc[State.eta] = st.deta


@inline_kernel
def _step_at(t: float, qm: float, y0: float, y1: float, xc, dist: float, P):
    qd, qd1, qd2 = reference(t, P.traj_kind, P.traj_c0, P.traj_c1, P.traj_c2, P.traj_c3)
    st = step(qm, y0, y1, xc[State.qh1], xc[State.qh2], xc[State.qh3], xc[State.z], xc[State.xi], xc[State.eta],
              qd, qd1, qd2, dist, P)  # fmt: skip
    return qd, qd1, qd2, st


@inline_kernel
def control(t: float, qm: float, xc, P, diag, dxc) -> float:
    """The controller of :func:`step` at time t, for a real-time loop: the derivatives of the controller
    state into ``dxc``, the diagnostics into ``diag``; returns the pressure p (Pa). Nothing else is mutated."""
    qd, qd1, qd2, st = _step_at(t, qm, qm, xc[State.qh2], xc, 0.0, P)
    _derivatives(dxc, st)
    _diagnostics(diag, qd, qd1, qd2, st)
    return st.p


@inline_kernel
def disturbance_signal(t: float, P) -> float:
    """The disturbance signal d(t) of the record (A1)."""
    return disturbance(t, P.dist_amplitude, P.dist_frequency, P.dist_phase, P.dist_bias, P.dist_step,
                       P.dist_step_time)  # fmt: skip


@inline_kernel
def plant_rhs(t: float, y, p: float, P) -> tuple[float, float, float]:
    """(q', q'', d1) of the true plant (36) driven by pressure p (Pa)."""
    ddq, d1 = plant_given(y[0], y[1], p, disturbance_signal(t, P), P)
    return y[1], ddq, d1


@inline_kernel
def _physics(stats, q: float, P) -> None:
    """Fold state q into the run's min_inertia (M(q) of (36)) and max_abs_q; a NaN q changes neither."""
    M = inertia(q, P.m, P.L)
    if M < stats[Stat.min_inertia]:
        stats[Stat.min_inertia] = M
    if abs(q) > stats[Stat.max_abs_q]:
        stats[Stat.max_abs_q] = abs(q)


@inline_kernel
def finite_step(st) -> bool:
    """The finiteness test of a step: the input, the plant's acceleration and the rates of qh2 and z."""
    return math.isfinite(st.u) and math.isfinite(st.ddq) and math.isfinite(st.dqh2) and math.isfinite(st.dz)


@inline_kernel
def in_bounds(q: float, qdot: float, P) -> bool:
    """The bound test of a state reached: finite, |q| <= q_bound, |q'| <= qdot_bound (A11)."""
    return math.isfinite(q) and math.isfinite(qdot) and abs(q) <= P.q_bound and abs(qdot) <= P.qdot_bound


@inline_kernel
def hist_bin(du: float) -> int:
    """The bin of ``du > 0`` (HIST_E_LO): frexp's exponent and top mantissa bits read off the bit pattern."""
    bits = float_bits(du)
    ex = (bits >> 52) - 1022  # du = m 2^ex, 0.5 <= m < 1 for a normal du (a subnormal lands in bin 0 either way)
    b = (ex - HIST_E_LO) * HIST_SUB + ((bits >> (52 - _HIST_SUB_BITS)) & (HIST_SUB - 1))
    return min(max(b, 0), HIST_BINS - 1)


@inline_kernel
def _statistics(stats, hist, k: int, u_prev: float, q: float, st, P) -> None:
    """The statistics policy of :func:`closed_loop`: every step's contribution at full resolution."""
    u, p = st.u, st.p
    if k > 0:
        du = abs(u - u_prev)
        stats[Stat.tv_u] += du
        if du > stats[Stat.max_du]:
            stats[Stat.max_du] = du
        b = 0
        if du > 0.0:
            b = hist_bin(du)
        hist[b] += 1
    stats[Stat.max_abs_u] = max(stats[Stat.max_abs_u], abs(u))
    stats[Stat.max_abs_p] = max(stats[Stat.max_abs_p], abs(p))
    stats[Stat.max_abs_tau] = max(stats[Stat.max_abs_tau], abs(st.tau))
    stats[Stat.max_singular_term] = max(stats[Stat.max_singular_term], st.sing)
    stats[Stat.zero_base_events] += 1.0 if st.zb else 0.0
    stats[Stat.min_neg_power_base] = min(stats[Stat.min_neg_power_base], st.negbase)
    if P.saturate and (p <= P.p_min or p >= P.p_max):
        stats[Stat.saturated_steps] += 1.0
    if inertia(q, P.m, P.L) < 0.0:
        stats[Stat.negative_inertia_steps] += 1.0


@inline_kernel
def _save(r, frame, diag, t: float, y, qm: float, xc, qd: float, qd1: float, qd2: float, st) -> None:
    """The saving policy of :func:`closed_loop`: one recorded row, the frame of softsmc.signals (loop
    quantities, state, diagnostics) in the order of SIGNALS."""
    _diagnostics(diag, qd, qd1, qd2, st)
    frame[Loop.t] = t
    frame[Loop.q] = y[0]
    frame[Loop.qdot] = y[1]
    frame[Loop.q_meas] = qm
    frame[Loop.d1] = st.d1
    for i in range(N_STATE):
        frame[N_LOOP + i] = xc[i]
    for i in range(N_DIAG):
        frame[N_LOOP + N_STATE + i] = diag[i]
    for j in range(N_SIGNALS):
        r[j] = frame[SIGNAL_SOURCE[j]]


_NON_FINITE = float(Status.non_finite)
_OUT_OF_BOUNDS = float(Status.out_of_bounds)


#: steps whose time-only terms (the reference q_d, q_d', q_d'' and the disturbance signal) :func:`closed_loop`
#: computes together, ahead of the steps: the sine calls then sit in a loop of their own instead of in the step's
#: dependent chain (the values are the same to the bit: the same functions of the same t = k dt)
TIME_BLOCK = 64


@kernel
def closed_loop(P, y0, xc0, dt: float, n_steps: int, decimation: int, noise, out, hist):
    """Explicit-Euler closed loop, the controller evaluated every step (A4).

    Parameters
    ----------
    P : CoreParams
    y0 : float64[2], initial q (rad), q' (rad/s).
    xc0 : float64[N_STATE], initial controller state (see softsmc.signals.STATE_NAMES).
    dt : step (s).  n_steps : number of steps.  decimation : record every k-th step.
    noise : float64[n_steps] added to the measured angle (rad), or an empty array.
    out : float64[rows, N_SIGNALS], filled row by row (the saving policy, :func:`_save`).
    hist : int64[HIST_BINS], histogram of |u_k - u_{k-1}| (see HIST_E_LO).

    Returns
    -------
    float64[N_STATS] statistics at full resolution (see STAT_NAMES; the statistics policy,
    :func:`_statistics`), with the run's :class:`softsmc.signals.Status`.

    The step is :func:`step` with the reference and the disturbance signal of :data:`TIME_BLOCK` steps computed
    ahead (as :func:`_step_at` would, to the bit), so that no libm call is left in the step's dependent chain
    (the jump histogram's bin is read off the bits, :func:`hist_bin`). Against the loop that called them (issue 24):
    10-20 % less time per 50 s run for every scheme, one thread, best of 3, and the same bits in every recorded
    signal, histogram and statistic of the study's ten runs, their dt = 1e-5 refinement runs and two noisy runs.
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
    tt = np.empty((4, TIME_BLOCK))
    k = 0
    while k < n_steps:
        b = k % TIME_BLOCK
        if b == 0:  # the time-only terms of the next TIME_BLOCK steps
            for i in range(min(TIME_BLOCK, n_steps - k)):
                ti = (k + i) * dt
                tt[0, i], tt[1, i], tt[2, i] = reference(ti, P.traj_kind, P.traj_c0, P.traj_c1, P.traj_c2,
                                                         P.traj_c3)
            for i in range(min(TIME_BLOCK, n_steps - k)):
                tt[3, i] = disturbance_signal((k + i) * dt, P)
        t = k * dt
        _physics(stats, y[0], P)  # the state q_k this step starts from (q_0 included)
        qm = y[0] + noise[k] if has_noise else y[0]
        qd, qd1, qd2 = tt[0, b], tt[1, b], tt[2, b]
        st = step(qm, y[0], y[1], xc[State.qh1], xc[State.qh2], xc[State.qh3], xc[State.z], xc[State.xi],
                  xc[State.eta], qd, qd1, qd2, tt[3, b], P)
        if not finite_step(st):
            stats[Stat.diverged] = 1.0
            stats[Stat.t_diverged] = t
            stats[Stat.status] = _NON_FINITE
            break
        _statistics(stats, hist, k, u_prev, y[0], st, P)
        u_prev = st.u
        if k % decimation == 0 and row < out.shape[0]:
            _save(out[row], frame, diag, t, y, qm, xc, qd, qd1, qd2, st)
            row += 1
        # explicit Euler
        _derivatives(dxc, st)
        y[0] += dt * y[1]
        y[1] += dt * st.ddq
        for i in range(N_STATE):
            xc[i] += dt * dxc[i]
        k += 1
        _physics(stats, y[0], P)  # the state reached, also the one the bound test refuses
        if not in_bounds(y[0], y[1], P):
            stats[Stat.diverged] = 1.0
            stats[Stat.t_diverged] = k * dt
            stats[Stat.status] = _OUT_OF_BOUNDS
            break
    stats[Stat.steps] = k
    stats[Stat.rows] = row
    return stats


# --------------------------------------------------------------------------------------------
# Installing what the registry generates
# --------------------------------------------------------------------------------------------

_LOOP_KERNELS = ("step", "_step_at", "control", "closed_loop")


def _install(fz) -> None:
    """Set the record and the dispatch generated by :func:`softsmc.parts.freeze`; after the first state,
    fresh dispatchers of the loop kernels, so that they compile against the new dispatch."""
    g = globals()
    layout = _record_layout()
    g["RECORD_LAYOUT"] = layout
    cp = NamedTuple("CoreParams", list(layout))
    cp.__doc__ = ("Every number the compiled loop needs, generated from the switches, the plant, every registered "
                  "part's gains (namespaced), the trajectory, the disturbance and the limits. Built by "
                  "softsmc.schemes.build.")
    g["CoreParams"] = cp
    g.update(fz.dispatch)
    if fz.generation > 0 and not JIT_DISABLED:
        for name in _LOOP_KERNELS:
            wrap = kernel if name == "closed_loop" else inline_kernel
            g[name] = wrap(g[name].py_func)


parts.on_freeze(_install)
