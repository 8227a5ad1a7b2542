"""The batched closed loop: many independent runs (lanes) of one scheme advanced in lockstep.

:func:`softsmc.core.closed_loop` is one run: one dependent chain of roots, divisions and
powers per step, on which the CPU mostly waits. Here the step loop is the outer loop and
the lanes the inner one, and the lane loop is straight-line code that the compiler turns
into vector instructions (4 lanes per instruction with AVX2). Each lane keeps only its state
and the accumulators of the metrics of :data:`softsmc.batch.METRICS` (no recorded signals):

    F        float64[N_ROWS, L]   the lane matrix: lane j's CoreParams fields in column j (L = WIDTH,
                                  NARROW or TAIL for a specialised kernel)
                                  (:data:`softsmc.core.RECORD_LAYOUT` order; codes and flags as floats)
    S        float64[N_S, L]      the lane state (:func:`new_state`): q, q', the controller state
                                  (:data:`softsmc.signals.STATE_NAMES`), the accumulators
                                  (:data:`ACC_NAMES`), steps taken, dt, steps to take, decimation
    noise    float64[L, n_block]  this block's measurement noise on q (rad), lane by lane; no columns = none

Specialisation: lanes of one group share a structure key (:func:`structure_key`): the part
codes and the exponents their parts use (2/3 and 1/2 of the HOSM observer, 3/4 of the FTSM,
...), when each of them is one of :data:`EXPONENTS`, or, for the FTSM's a2, any value that is
none of apow's shortcuts (a general exponent, :mod:`softsmc._exponent`: ``study explain``
searches a2 over an interval). :func:`advance` is compiled once per key and width with those as
constants (numba literal dispatch, cached on disk), so every branch on a code or an exponent is
decided at compile time, and :func:`lane_params` (generated per key from the record layout)
hands the part kernels a CoreParams whose other fields are loads from F. The kernel is
:data:`WIDTH`, :data:`NARROW` or :data:`TAIL` lanes wide and views F and S with compile-time strides
(:func:`softsmc._jit.fixed_shape`), so that the compiler can prove their rows apart; without
that it guards a vectorised loop with runtime overlap checks between every pair of rows. Key 0 runs
:func:`advance_generic`: the same steps with everything read from F and a branch around each
finished lane, for the readings no key covers; it does not vectorise.

What depends on time only, the reference (q_d, q_d', q_d'') and the disturbance signal, is
computed first for a sub-block of :data:`SUB` steps of every lane (once for lanes at the same
time on the same trajectory, or disturbance, and step), out of the dependent chain of the step,
and the block's noise is laid beside it (:func:`time_terms`). The step itself
is the glue of :func:`softsmc.core.control` and :func:`softsmc.core.plant_rhs` around the very
same part kernels (``core.observer_coupling``, ``core.surface``, ``core.law``,
``core.applied_input``, ``core.observer_rhs``, the plant (36)), in the same order, as the body
of one loop over the lanes (:func:`advance`), with the same explicit-Euler update and divergence
tests, written as selects. A lane's trajectory is thus the scalar run's to the last
bit (tested for every scheme through the metrics; vector instructions round as the scalar
ones do, and numba contracts nothing into fused multiply-adds). Only the RMSE (37) sums run
sequentially instead of numpy's pairwise ``mean``: a relative difference of order 1e-13 at most.

:func:`advance` runs one block of steps; the caller (:func:`softsmc.batch.evaluate`) feeds
each lane's noise block by block from its seed's generator, so memory stays bounded, progress
and Ctrl-C are handled between blocks, and a finished lane's slot takes the next run.
"""

# ruff: noqa: F821 - the names generated from the registry (declared below) are bound by _install

from __future__ import annotations

import math

import numba
import numpy as np
from numba import literally
from numba.extending import overload

from softsmc import core, parts
from softsmc._exponent import general
from softsmc._jit import JIT_DISABLED, fixed_shape, inline_kernel, kernel, larger, select
from softsmc.disturbances import disturbance
from softsmc.kernels import SHORTCUTS
from softsmc.plant import inertia
from softsmc.signals import N_STATE, State, Status
from softsmc.trajectories import reference

#: per-lane accumulators, one row of ``acc`` each
ACC_NAMES: tuple[str, ...] = (
    "done",  # 1 once the lane has taken its n_steps or diverged
    "diverged",  # the status of a diverged lane (softsmc.signals.Status: closed_loop's two tests), 0 if none
    "t_diverged",  # time of divergence (s), +0 until then (softsmc.batch.lane_metrics: NaN if none)
    "sum_e_q",  # sum over recorded samples of (q_d - q)^2 (rad^2)
    "sum_e_qdot",  # sum over recorded samples of (q_d' - q')^2 (rad^2/s^2)
    "rows",  # recorded samples (k % decimation == 0)
    "s_bound",  # the reaching tolerance in the unit of s (A6); before the first sample -tol if relative
    "last_out",  # step k of the last recorded sample with |s| outside the bound (-1: none)
    "last_rec",  # step k of the last recorded sample (-1: none)
    "tv_u",  # sum over steps k >= 1 of |u_k - u_(k-1)| (N m)
    "max_du",  # largest |u_k - u_(k-1)| (N m)
    "max_abs_p",  # largest |p| (Pa)
    "u_prev",  # u of the previous step (N m)
    "next_rec",  # step k of the next recorded sample (the next multiple of the decimation)
    "sum_e_qm",  # sum over recorded samples of (q_d - q_meas)^2 (rad^2): the measured-angle RMSE (A9)
    "sum_e_qh2",  # sum over recorded samples of (q_d' - qh2)^2 (rad^2/s^2): the observer-velocity RMSE (A10)
    "s_first",  # s at the first recorded sample (its sign is the zero crossing's reference, A6)
    "first_cross",  # step k of the first recorded sample with s = 0 or of the sign opposite to s_first (-1: none)
    "max_abs_q",  # largest |q| over every state reached (rad): q(0) (reset_acc), then each Euler update's
    #               (the smallest M(q) of (36) is M at this |q|: M falls with |q|, in floating point too)
    "neg_inertia_steps",  # steps taken from a state with M(q) < 0
)
N_ACC = len(ACC_NAMES)
#: the status codes the 'diverged' accumulator holds (0: not diverged)
STATUS_NON_FINITE = float(Status.non_finite)
STATUS_OUT_OF_BOUNDS = float(Status.out_of_bounds)
(A_DONE, A_DIV, A_TDIV, A_SQ, A_SQD, A_ROWS, A_BOUND, A_LOUT, A_LREC, A_TV, A_MDU, A_MP, A_UPREV, A_NEXT,
 A_SQM, A_SQO, A_S0, A_CROSS, A_MAXQ, A_NEGM) = range(N_ACC)

#: exponents a structure key can carry as constants (index 0: not one of them, or not used)
EXPONENTS: tuple[float, ...] = (math.nan, 0.5, 2.0 / 3.0, 1.0 / 3.0, 0.75, 1.0, 1.5, 2.0)
#: the index of a general exponent: read from F as a :func:`softsmc._exponent.general` value, known to be
#: none of apow's shortcuts (so its powers are math.pow, with no branch)
GENERAL = 15
#: the key layout, generated from the registry (:func:`softsmc.parts.freeze`, installed by :func:`_install`):
#: _CODE_FIELDS = (field, shift, bits) of each part code (bits enough for every registered code);
#: _EXP_FIELDS = the record fields the parts use as exponents; _EXP_SHIFT their shifts; _USES = (kind, code) ->
#: the exponents that code reads (the others are not encoded and need not be in EXPONENTS); _GENERAL_OK = the
#: exponents a key may carry as general, with the shifts at which the parts use them as exponents (each must
#: miss apow's shortcuts too): the FTSM's a2 (27) and a2 - 1 of its singular term (29), E9
_EXP_BITS = 4
_KEY_BITS = 62
# generated from the registry and installed by _install (softsmc.parts.freeze): declared here, bound there
ROW: dict
N_ROWS: int
_CODE_FIELDS: tuple
_EXP_FIELDS: tuple
_EXP_SHIFT: dict
_USES: dict
_GENERAL_OK: dict
_TRAJ_ROWS: tuple
_DIST_ROWS: tuple
lane_params: object
_LAZY = ("ROW", "N_ROWS", "_CODE_FIELDS", "_EXP_FIELDS", "_EXP_SHIFT", "_USES", "_GENERAL_OK")


def __getattr__(name: str):
    if name in _LAZY:  # generated from the registry on first use
        from softsmc import parts

        parts.freeze()
        return globals()[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def structure_key(P) -> int:
    """The structure key of a lane's :class:`~softsmc.core.CoreParams`: 0 (generic: every field read
    from the lane matrix) unless every exponent its parts use is one of :data:`EXPONENTS`, or general
    (:data:`_GENERAL_OK`: the FTSM's a2, when neither a2 nor a2 - 1 is a shortcut of
    :func:`softsmc.kernels.apow`); then bit 0 is set and the part codes and those exponents are
    encoded, so that :func:`advance` compiled for this key has them as constants, or as general
    exponents (:mod:`softsmc._exponent`): a loop of straight-line code the compiler can vectorise."""
    key = 1
    for name, shift, width in _CODE_FIELDS:
        code = int(getattr(P, name))
        if not 0 <= code < (1 << width):
            return 0
        key |= code << shift
        for ename in _USES.get((name, code), ()):
            if ename not in _EXP_SHIFT:
                return 0
            value = float(getattr(P, ename))
            if value in EXPONENTS[1:]:
                index = EXPONENTS.index(value)
            elif ename in _GENERAL_OK and math.isfinite(value) and all(
                    value + d not in SHORTCUTS for d in _GENERAL_OK[ename]):  # fmt: skip
                index = GENERAL
            else:
                return 0
            key |= index << _EXP_SHIFT[ename]
    return key


def lane_matrix_column(P) -> np.ndarray:
    """One lane's column of the lane matrix F: every CoreParams field as a float64, in layout order."""
    return np.array([float(v) for v in P], dtype=np.float64)


def _lane_params_source(key: int) -> str:
    """Source of ``lane_params(key, F, j)`` for one key: lane j's CoreParams, the key's part codes and
    exponents as constants (a general exponent as a :func:`softsmc._exponent.general` load), every
    other field a load from F. Key 0 (generic): every field a load."""
    lines = ["def lane_params(key, F, j):"]
    for name, kind in core.RECORD_LAYOUT:
        i = ROW[name]
        # an int field (a code) stays a float: compared with integer constants it is the same, and a
        # float-to-int conversion would keep the loop from vectorising
        expr = f"F[{i}, j] != 0.0" if kind is bool else f"F[{i}, j]"
        if key & 1:
            for cname, shift, width in _CODE_FIELDS:
                if name == cname:
                    expr = repr(float((key >> shift) & ((1 << width) - 1)))
            if name in _EXP_SHIFT:
                index = (key >> _EXP_SHIFT[name]) & ((1 << _EXP_BITS) - 1)
                expr = f"general({expr})" if index == GENERAL else f"EXPONENTS[{index}]"
        lines.append(f"    v{i} = {expr}  # {name}")
    lines.append(f"    return CoreParams({', '.join(f'v{i}' for i in range(N_ROWS))})")
    return "\n".join(lines) + "\n"


_generated: dict[tuple[int, bool], object] = {}


def _lane_params_for(key: int, python: bool = False):
    """The function of :func:`_lane_params_source` for ``key`` (built once per key and registry state), for
    numba or, with ``python``, to run in Python (where a general exponent is the float itself)."""
    fn = _generated.get((key, python))
    if fn is None:
        ns: dict = {"CoreParams": core.CoreParams, "EXPONENTS": EXPONENTS,
                    "general": float if python else general}  # fmt: skip
        exec(_lane_params_source(key), ns)  # noqa: S102 - generated from RECORD_LAYOUT, nothing external
        fn = _generated[key, python] = ns["lane_params"]
    return fn


def _make_lane_params():
    """A fresh ``lane_params(key, F, j)`` (and its numba overload) for the current registry state: lane j's
    CoreParams from the lane matrix, with the constants of structure key ``key`` (:func:`_lane_params_source`).
    In a kernel, ``key`` must be a compile-time constant (a literal): the function is generated for it and
    inlined; called from Python it runs the same source. Fresh per registry state, since numba keeps an
    overload's implementation per argument types."""

    def lane_params(key, F, j):
        return _lane_params_for(int(key), python=True)(key, F, j)

    if not JIT_DISABLED:

        @overload(lane_params, inline="always", prefer_literal=True)
        def _lane_params_overload(key, F, j):
            if isinstance(key, numba.types.IntegerLiteral):
                return _lane_params_for(key.literal_value)
            return None

    return lane_params


#: rows of the lane state ``S[N_S, L]``: q (rad), q' (rad/s), the controller state, the accumulators,
#: then steps taken, step (s), steps to take and decimation (integers held exactly as floats).
#: One array (and one scratch array in :func:`advance`) instead of seven: the compiler then needs few
#: runtime checks that the arrays do not overlap, and vectorises the lane loops.
S_Q, S_QDOT, S_X = 0, 1, 2
S_ACC = S_X + N_STATE
S_K, S_DT, S_N, S_DEC = S_ACC + N_ACC, S_ACC + N_ACC + 1, S_ACC + N_ACC + 2, S_ACC + N_ACC + 3
N_S = S_DEC + 1


def new_state(n: int) -> np.ndarray:
    """The lane state of ``n`` empty (finished) lanes."""
    S = np.zeros((N_S, n))
    S[S_ACC + A_DONE] = 1.0
    S[S_DT] = 1.0
    S[S_DEC] = 1.0
    return S


def reset_acc(acc: np.ndarray, j: int, reaching_tol: float, relative: bool, q0: float = 0.0) -> None:
    """Fresh accumulators for lane ``j``. Until the first sample the bound row holds the tolerance,
    negated when it is relative (a fraction of |s(t0)|, A6), the absolute bound otherwise. The zero
    crossing of s (A6) and both RMSE readings (A9, A10) are accumulated for every lane; the run's
    readings choose among them (:func:`softsmc.batch.lane_metrics`). The largest |q| starts at |q0|, the
    initial angle (the kernels fold in each state an Euler update reaches)."""
    acc[:, j] = 0.0
    acc[A_TDIV, j] = 0.0  # the time of divergence, added once (lane_update); batch.lane_metrics: NaN if none
    acc[A_LOUT, j] = -1.0
    acc[A_LREC, j] = -1.0
    acc[A_S0, j] = 0.0  # s(t0), added at the first sample (lane_update)
    acc[A_CROSS, j] = -1.0
    acc[A_MAXQ, j] = abs(q0)
    acc[A_BOUND, j] = -reaching_tol if relative else reaching_tol


#: steps per sub-block whose time-only terms (reference, disturbance signal) are computed ahead
SUB = 64


@kernel
def time_terms(F, S, noise, b0, n_sub, tt):
    """Fill ``tt[:, j, b]`` = (q_d, q_d', q_d'', d, noise) of lane ``j`` at step ``S[S_K, j] + b``, b < n_sub,
    the noise from column ``b0 + b`` of the block's ``noise`` (if it has columns). A lane at the same step and
    step size as the lane before it copies that lane's reference if their trajectories are the same, and its
    disturbance signal if their disturbances are."""
    for j in range(F.shape[1]):
        if S[S_ACC + A_DONE, j] != 0.0:
            continue
        h = S[S_DT, j]
        shared = j > 0 and S[S_ACC + A_DONE, j - 1] == 0.0 and S[S_K, j] == S[S_K, j - 1] and h == S[S_DT, j - 1]
        shared_d = shared
        for r in _TRAJ_ROWS:
            shared = shared and F[r, j] == F[r, j - 1]
        for r in _DIST_ROWS:
            shared_d = shared_d and F[r, j] == F[r, j - 1]
        kind = F[_TRAJ_ROWS[0], j]
        c0, c1, c2, c3 = F[_TRAJ_ROWS[1], j], F[_TRAJ_ROWS[2], j], F[_TRAJ_ROWS[3], j], F[_TRAJ_ROWS[4], j]
        amp, freq, phase = F[_DIST_ROWS[0], j], F[_DIST_ROWS[1], j], F[_DIST_ROWS[2], j]
        bias, step, step_time = F[_DIST_ROWS[3], j], F[_DIST_ROWS[4], j], F[_DIST_ROWS[5], j]
        for b in range(n_sub):
            t = (S[S_K, j] + b) * h
            if shared:
                tt[0, j, b] = tt[0, j - 1, b]
                tt[1, j, b] = tt[1, j - 1, b]
                tt[2, j, b] = tt[2, j - 1, b]
            else:
                qd, qd1, qd2 = reference(t, kind, c0, c1, c2, c3)
                tt[0, j, b] = qd
                tt[1, j, b] = qd1
                tt[2, j, b] = qd2
        if shared_d:
            for b in range(n_sub):
                tt[3, j, b] = tt[3, j - 1, b]
        else:
            for b in range(n_sub):  # a loop of its own: straight-line, so it vectorises
                tt[3, j, b] = disturbance((S[S_K, j] + b) * h, amp, freq, phase, bias, step, step_time)
        if noise.shape[1] > 0:
            for b in range(n_sub):
                tt[4, j, b] = noise[j, b0 + b]



#: lanes of the specialised kernel: its lane matrix and state are exactly this wide (a compile-time
#: constant, so that the compiler sees constant row strides; unused columns are finished lanes)
WIDTH = 64
#: lanes of the narrow specialised kernel, for a few runs of one key (study explain: 16 trials per call).
#: Not fewer: the compiler interleaves four 4-lane vectors, whose independent chains the CPU overlaps;
#: 8 lanes run at half the speed per lane (two chains), 16 at the wide kernel's for most schemes
NARROW = 16
#: lanes of the tail kernel: one vector (4 lanes of AVX2), for the last few long runs of a group
#: (:class:`softsmc.batch._Group`: runs of one key whose lengths differ, study explain's dt from 1e-3 to 1e-5 s)
TAIL = 4
#: the widths a specialised kernel is compiled for
WIDTHS = (TAIL, NARROW, WIDTH)
assert N_STATE == 6, "the lane update writes the Euler update of the six controller states out"


@inline_kernel
def _fold_max(x, S, r, j) -> None:
    """``S[r, j] = max(S[r, j], x)`` (Python's max: x only if it is larger) for an ``x`` and an ``S[r, j]``
    that are not NaN and not -0 (:func:`softsmc._jit.larger`)."""
    S[r, j] = larger(x, S[r, j])


@inline_kernel
def lane_update(S, j, live, qm, qd, qd1, st, P) -> None:
    """The rest of one lane's step after :func:`softsmc.core.step` (``st``), written once for both kernels
    without a branch: the finiteness test (divergence at t = k dt, status non-finite), the metric
    accumulation policy (full-rate statistics as :func:`softsmc.core.closed_loop`'s; at recorded samples
    the RMSE (37) sums, A6, A9, A10; no signal is saved), the explicit-Euler update, the bound test
    (divergence at (k + 1) dt, status out of bounds).

    A lane that does not ``go`` (it is finished, or this step ends it) keeps its steps taken and its
    accumulators; its state (q, q', the controller state, u of the previous step) takes the update all
    the same: a finished lane's state is never read again (its slot is loaded afresh), so it need not be
    kept. Every accumulator is updated by an addition of a selected term (0 when nothing is added: the sums
    start at +0 and never hold -0, so adding +0 keeps their bits) or by a running maximum (:func:`_fold_max`:
    the step indices, the flags and the magnitudes only grow). Why this form: the lane loop must be
    straight-line code to vectorise, and ``S[r, j] = x if c else S[r, j]`` (a select between a new value and
    the old one of the same address) is stored by LLVM's x86 backend as a masked store, which on this
    machine's core (AMD Zen 3) costs as much as tens of plain ones. Every choice is a
    :func:`softsmc._jit.select` (no branch) and every test a non-short-circuit ``&``/``|``. The numbers are
    the same bits as the selects of the old value (issue 24; tests/study/montecarlo/test_pinned_metrics.py)."""
    kk = S[S_K, j]
    h = S[S_DT, j]
    q = S[S_Q, j]
    qdot = S[S_QDOT, j]
    qh2 = S[S_X + State.qh2, j]
    u, p, s = st.u, st.p, st.s
    finite = core.finite_step(st)
    go = live & finite
    stop1 = live & (not finite)
    # full-rate statistics, as closed_loop
    du = abs(u - S[S_ACC + A_UPREV, j])
    later = go & (kk > 0.0)
    S[S_ACC + A_TV, j] = S[S_ACC + A_TV, j] + select(later, du, 0.0)
    _fold_max(select(later, du, 0.0), S, S_ACC + A_MDU, j)
    S[S_ACC + A_UPREV, j] = u
    _fold_max(select(go, abs(p), 0.0), S, S_ACC + A_MP, j)
    # a step taken from a state with M(q) < 0 (the plant's own M(q), shared with the plant's)
    negm = go & (inertia(q, P.m, P.L) < 0.0)
    S[S_ACC + A_NEGM, j] = S[S_ACC + A_NEGM, j] + select(negm, 1.0, 0.0)
    # recorded samples (k = next_rec, the next multiple of the decimation): RMSE (37) sums, A6, A9, A10
    rec = go & (kk == S[S_ACC + A_NEXT, j])
    eq = qd - q
    ev = qd1 - qdot
    em = qd - qm
    eo = qd1 - qh2
    S[S_ACC + A_SQ, j] = S[S_ACC + A_SQ, j] + select(rec, eq * eq, 0.0)
    S[S_ACC + A_SQD, j] = S[S_ACC + A_SQD, j] + select(rec, ev * ev, 0.0)
    S[S_ACC + A_SQM, j] = S[S_ACC + A_SQM, j] + select(rec, em * em, 0.0)
    S[S_ACC + A_SQO, j] = S[S_ACC + A_SQO, j] + select(rec, eo * eo, 0.0)
    acs = abs(s)
    tol = S[S_ACC + A_BOUND, j]
    rec0 = rec & (S[S_ACC + A_ROWS, j] == 0.0)  # the first recorded sample
    first = rec0 & (tol < 0.0)  # relative: a fraction of |s(t0)|: -tol |s|, or -tol if s = 0
    bound = tol * select(first, select(acs != 0.0, -acs, -1.0), 1.0)
    S[S_ACC + A_BOUND, j] = bound
    s0 = S[S_ACC + A_S0, j] + select(rec0, s, 0.0)  # +0 until the first sample (reset_acc)
    S[S_ACC + A_S0, j] = s0
    cross = rec & (S[S_ACC + A_CROSS, j] < 0.0) & ((s == 0.0) | ((s0 > 0.0) & (s < 0.0)) | ((s0 < 0.0) & (s > 0.0)))
    _fold_max(select(cross, kk, -1.0), S, S_ACC + A_CROSS, j)
    out = rec & (not (acs <= bound))  # NaN counts as outside
    _fold_max(select(out, kk, -1.0), S, S_ACC + A_LOUT, j)
    _fold_max(select(rec, kk, -1.0), S, S_ACC + A_LREC, j)
    S[S_ACC + A_ROWS, j] = S[S_ACC + A_ROWS, j] + select(rec, 1.0, 0.0)
    S[S_ACC + A_NEXT, j] = S[S_ACC + A_NEXT, j] + select(rec, S[S_DEC, j], 0.0)
    # explicit Euler (q' = q'' integrated; q' of the plant is the state's qdot itself)
    q1 = q + h * qdot
    qdot1 = qdot + h * st.ddq
    S[S_Q, j] = q1
    S[S_QDOT, j] = qdot1
    S[S_X + State.qh1, j] = S[S_X + State.qh1, j] + h * st.dqh1
    S[S_X + State.qh2, j] = qh2 + h * st.dqh2
    S[S_X + State.qh3, j] = S[S_X + State.qh3, j] + h * st.dqh3
    S[S_X + State.z, j] = S[S_X + State.z, j] + h * st.dz
    S[S_X + State.xi, j] = S[S_X + State.xi, j] + h * st.dxi
    S[S_X + State.eta, j] = S[S_X + State.eta, j] + h * st.deta
    # the largest |q| of the states reached (also one the bound test refuses; NaN is not larger)
    _fold_max(select(go, abs(q1), 0.0), S, S_ACC + A_MAXQ, j)
    # the bound test after the update (divergence at (k + 1) dt), steps taken, done
    S[S_K, j] = kk + select(go, 1.0, 0.0)
    stop2 = go & (not core.in_bounds(q1, qdot1, P))
    stop = stop1 | stop2
    # set once: a lane that stops is done, and never live again (both start at +0: reset_acc)
    S[S_ACC + A_DIV, j] = S[S_ACC + A_DIV, j] + select(stop, select(stop1, STATUS_NON_FINITE, STATUS_OUT_OF_BOUNDS),
                                                       0.0)  # fmt: skip
    S[S_ACC + A_TDIV, j] = S[S_ACC + A_TDIV, j] + select(stop, select(stop1, kk * h, (kk + 1.0) * h), 0.0)
    done = stop | (go & (kk + 1.0 >= S[S_N, j])) | (S[S_ACC + A_DONE, j] != 0.0)
    S[S_ACC + A_DONE, j] = select(done, 1.0, 0.0)


@kernel
def advance(key, width, F, S, noise, n_block):
    """Advance every unfinished lane by up to ``n_block`` steps (see the module docstring).

    ``key`` is the lanes' common :func:`structure_key` (not 0); the kernel is compiled once per
    key and ``width`` (one of :data:`WIDTHS`; numba literal dispatch, cached on disk), with that
    key's part codes and exponents as constants. ``F`` is the lane matrix
    (:func:`lane_matrix_column`), ``S`` the lane state (:data:`N_S` rows, see :func:`new_state`),
    both exactly ``width`` lanes wide (checked by :func:`run`), ``noise[j, b]`` the measurement
    noise of lane j at this block's step b (no columns: none).

    One step of every lane is one loop over the lanes whose body is the one step
    :func:`softsmc.core.step` of every loop on the lane's state and time terms, then
    :func:`lane_update`. The body holds no branch around a lane: every lane is computed, and a finished
    lane's state and accumulators are kept by selects, so with constant parts it is straight-line code,
    which the compiler vectorises across lanes (and within which it shares what two parts compute alike,
    such as the drift f(q1, qh2) of the feedforward and of the observer). Returns the number of lanes still running.
    """
    literally(key)
    literally(width)
    n = width
    F = fixed_shape(F, N_ROWS, width)  # constant strides: see softsmc._jit.fixed_shape
    S = fixed_shape(S, N_S, width)
    has_noise = noise.shape[1] > 0
    tt = np.zeros((5, n, SUB))
    for j in range(n):
        if S[S_ACC + A_DONE, j] == 0.0 and S[S_K, j] >= S[S_N, j]:
            S[S_ACC + A_DONE, j] = 1.0
    b0 = 0
    while b0 < n_block:
        n_sub = min(SUB, n_block - b0)
        time_terms(F, S, noise, b0, n_sub, tt)
        for bb in range(n_sub):
            for j in range(n):
                P = lane_params(key, F, j)
                live = (S[S_ACC + A_DONE, j] == 0.0) & (S[S_K, j] < S[S_N, j])
                q = S[S_Q, j]
                qm = select(has_noise, q + tt[4, j, bb], q)
                qd, qd1 = tt[0, j, bb], tt[1, j, bb]
                st = core.step(qm, q, S[S_QDOT, j], S[S_X + State.qh1, j], S[S_X + State.qh2, j],
                               S[S_X + State.qh3, j], S[S_X + State.z, j], S[S_X + State.xi, j],
                               S[S_X + State.eta, j], qd, qd1, tt[2, j, bb], tt[3, j, bb], P)  # fmt: skip
                lane_update(S, j, live, qm, qd, qd1, st, P)
        b0 += n_sub
    running = 0
    for j in range(n):
        if S[S_ACC + A_DONE, j] == 0.0:
            running += 1
    return running


@kernel
def advance_generic(F, S, noise, n_block):
    """:func:`advance` for the generic key 0: the same :func:`softsmc.core.step` and :func:`lane_update`,
    every field read from ``F``, on the lanes running at the start of each sub-block of :data:`SUB` steps
    (finished lanes are skipped). Nothing in it is constant, so nothing vectorises; it steps two lanes per
    loop body, two independent chains the CPU overlaps (one lane per body ran at 0.65-0.8 times the speed
    of the six short loops per part this kernel had before the step was written once). Returns the number
    of lanes still running.

    Both kernels call the step and the update directly: through one more inline function between them
    (a ``lane_step`` that called both) numba 0.68 lost the update's store of the done flag in this kernel.
    """
    n = F.shape[1]
    has_noise = noise.shape[1] > 0
    tt = np.zeros((5, n, SUB))
    idx = np.zeros(n, dtype=np.int64)
    for j in range(n):
        if S[S_ACC + A_DONE, j] == 0.0 and S[S_K, j] >= S[S_N, j]:
            S[S_ACC + A_DONE, j] = 1.0
    b0 = 0
    while b0 < n_block:
        n_sub = min(SUB, n_block - b0)
        time_terms(F, S, noise, b0, n_sub, tt)
        m = 0  # the lanes running at the start of this sub-block
        for j in range(n):
            if S[S_ACC + A_DONE, j] == 0.0:
                idx[m] = j
                m += 1
        for bb in range(n_sub):
            # two lanes per iteration: two independent chains in one body, which the CPU overlaps (an odd
            # last lane is paired with itself, whose second step is computed and dropped)
            for i in range(0, m, 2):
                ja = idx[i]
                jb = idx[i + 1] if i + 1 < m else ja
                live_a = S[S_ACC + A_DONE, ja] == 0.0 and S[S_K, ja] < S[S_N, ja]
                live_b = i + 1 < m and S[S_ACC + A_DONE, jb] == 0.0 and S[S_K, jb] < S[S_N, jb]
                Pa = lane_params(0, F, ja)
                Pb = lane_params(0, F, jb)
                qa, qb = S[S_Q, ja], S[S_Q, jb]
                qma = qa + tt[4, ja, bb] if has_noise else qa
                qmb = qb + tt[4, jb, bb] if has_noise else qb
                sta = core.step(qma, qa, S[S_QDOT, ja], S[S_X + State.qh1, ja], S[S_X + State.qh2, ja],
                                S[S_X + State.qh3, ja], S[S_X + State.z, ja], S[S_X + State.xi, ja],
                                S[S_X + State.eta, ja], tt[0, ja, bb], tt[1, ja, bb], tt[2, ja, bb], tt[3, ja, bb],
                                Pa)  # fmt: skip
                stb = core.step(qmb, qb, S[S_QDOT, jb], S[S_X + State.qh1, jb], S[S_X + State.qh2, jb],
                                S[S_X + State.qh3, jb], S[S_X + State.z, jb], S[S_X + State.xi, jb],
                                S[S_X + State.eta, jb], tt[0, jb, bb], tt[1, jb, bb], tt[2, jb, bb], tt[3, jb, bb],
                                Pb)  # fmt: skip
                lane_update(S, ja, live_a, qma, tt[0, ja, bb], tt[1, ja, bb], sta, Pa)
                if i + 1 < m:  # not for the odd lane's twin: lane_update moves the state of a lane that is not live
                    lane_update(S, jb, live_b, qmb, tt[0, jb, bb], tt[1, jb, bb], stb, Pb)
        b0 += n_sub
    running = 0
    for j in range(n):
        if S[S_ACC + A_DONE, j] == 0.0:
            running += 1
    return running


_compiled: dict[tuple, object] = {}


def _compile_vectorised(dispatcher, sig):
    """``dispatcher.compile(sig)`` with numba's first module pass at -O3 with the loop vectoriser (what
    ``NUMBA_OPT=max`` does for every function of a process), for this compilation only.

    Why: numba optimises a function before it links in its callees, then the linked module in a cheap
    pass at -O0 and a full one. For the lane loop of :func:`advance` (numba 0.68, LLVM 20) neither
    vectorises it: the first sees calls, the full pass sees the inlined loop after passes that leave it
    unvectorisable, and the step ran one lane at a time (about 4x slower than the vectorised loop).
    Vectorised in the cheap pass it runs 4 lanes per instruction. The same IEEE operations per lane
    (numba allows no reassociation or contraction): the same bits. A codegen without these attributes
    compiles as it is."""
    cg = dispatcher.targetctx.codegen()
    if not (hasattr(cg, "_loopvect") and hasattr(cg, "_opt_level")):
        return dispatcher.compile(sig)
    saved = cg._loopvect, cg._opt_level
    cg._loopvect, cg._opt_level = True, 3
    try:
        return dispatcher.compile(sig)
    finally:
        cg._loopvect, cg._opt_level = saved


def run(key: int, F: np.ndarray, S: np.ndarray, noise: np.ndarray, n_block: int) -> int:
    """:func:`advance` for structure key ``key`` (:func:`advance_generic` for key 0). A specialisation
    is compiled (or loaded from the cache) by its literal signature, once per process, and called
    directly: numba's literal dispatch would first type the call with a plain integer, which for
    this kernel takes seconds. Its arrays must be one of :data:`WIDTHS` lanes wide (the width it is
    compiled for) and C-contiguous (the kernel's strides are constants)."""
    width = F.shape[1] if F.ndim == 2 else -1
    for name, a, rows in (("F", F, N_ROWS), ("S", S, N_S)):
        if key != 0 and (a.shape not in ((rows, w) for w in WIDTHS) or a.shape[1] != width
                         or a.dtype != np.float64 or not a.flags.c_contiguous):
            raise ValueError(f"lanes.run: {name} must be a C-contiguous float64 array of shape ({rows}, W), "
                             f"W one of {WIDTHS} and the same for F and S, got {a.dtype} {a.shape}"
                             f"{'' if a.flags.c_contiguous else ' (not C-contiguous)'}")
    if noise.ndim != 2 or noise.shape[0] != F.shape[1] or 0 < noise.shape[1] < n_block:
        raise ValueError(f"lanes.run: noise must have one row per lane ({F.shape[1]}) and no columns or at least "
                         f"n_block = {n_block}, got shape {noise.shape}")
    if key == 0:
        return advance_generic(F, S, noise, n_block)
    if JIT_DISABLED:
        return advance(key, width, F, S, noise, n_block)
    sig = (numba.types.literal(int(key)), numba.types.literal(int(width)), numba.typeof(F), numba.typeof(S),
           numba.typeof(noise), numba.int64)
    entry = _compiled.get(sig)
    if entry is None:
        entry = _compiled[sig] = _compile_vectorised(advance, sig)
    return entry(int(key), int(width), F, S, noise, int(n_block))


_KERNELS = ("time_terms", "lane_update", "advance", "advance_generic")


def _install(fz) -> None:
    """Install the key layout and the lane-matrix rows generated by :func:`softsmc.parts.freeze`; after the
    first registry state, fresh dispatchers of the kernels (they compile against the new record and dispatch)."""
    g = globals()
    layout = core.RECORD_LAYOUT
    row = {name: i for i, (name, _) in enumerate(layout)}
    g.update(ROW=row, N_ROWS=len(layout), _CODE_FIELDS=fz.code_fields, _EXP_FIELDS=fz.exp_fields,
             _USES=fz.uses, _GENERAL_OK=fz.general, lane_params=_make_lane_params(),
             _TRAJ_ROWS=tuple(row[f"traj_{c}"] for c in ("kind", "c0", "c1", "c2", "c3")),
             _DIST_ROWS=tuple(row[f"dist_{c}"] for c in ("amplitude", "frequency", "phase", "bias", "step",
                                                          "step_time")))  # fmt: skip
    code_bits = sum(w for _, _, w in fz.code_fields)
    g["_EXP_SHIFT"] = {name: 1 + code_bits + _EXP_BITS * i for i, name in enumerate(fz.exp_fields)}
    if 1 + code_bits + _EXP_BITS * len(fz.exp_fields) > _KEY_BITS:
        g["_EXP_SHIFT"] = {}  # too many exponents for one key: every lane runs the generic kernel
    _generated.clear()
    _compiled.clear()
    if fz.generation > 0 and not JIT_DISABLED:
        for name in _KERNELS:
            wrap = inline_kernel if name == "lane_update" else kernel
            g[name] = wrap(g[name].py_func)


parts.on_freeze(_install)
