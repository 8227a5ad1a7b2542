"""Every named quantity of the closed loop, declared once as a tuple of names.

The compiled core indexes its arrays through the :class:`~enum.IntEnum` classes
generated here (numba reads their members as integer constants), so a name and its
index can never drift apart:

- :data:`STATE_NAMES` — the controller state ``xc`` (:class:`State`);
- :data:`DIAG_NAMES` — what one evaluation of :func:`softsmc.core.control` reports
  besides its derivatives (:class:`Diag`);
- :data:`LOOP_NAMES` — what only the loop knows (time, plant state, measurement,
  the disturbance as acceleration) (:class:`Loop`);
- :data:`SIGNALS` — the recorded columns, in output order; each is one of the above,
  and :data:`SIGNAL_SOURCE` (generated) says where the loop reads it;
- :data:`STAT_NAMES` — the full-resolution statistics of a run (:class:`Stat`).

Adding a signal: append its name to :data:`DIAG_NAMES` (and write ``diag[Diag.name]``
in :func:`softsmc.core.control`), then add it to :data:`SIGNALS` to record it.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

#: controller state: HOSM/STO estimates qh1 (rad), qh2 (rad/s), qh3 (rad/s^2), adaptive gain
#: state z, STC integral xi (rad/s^2, or rad/s for the NFTSM (31) surface) and the STO coupling
#: integral eta of (25) (rad/s^2)
STATE_NAMES: tuple[str, ...] = ("qh1", "qh2", "qh3", "z", "xi", "eta")

#: diagnostics of one control evaluation (units: rad, rad/s, rad/s^2, N m, Pa as in SIGNALS)
DIAG_NAMES: tuple[str, ...] = (
    "qd", "qd_dot", "qd_ddot", "e1", "e2hat", "s", "sbar", "k_s1", "k_s2", "k_p1", "k_p2",
    "singular_term", "zero_base", "tau", "u", "p", "neg_power_base",
)  # fmt: skip

#: quantities only the loop knows: time (s), plant angle (rad) and velocity (rad/s), the
#: measured angle (rad) and the disturbance as acceleration d1 (rad/s^2)
LOOP_NAMES: tuple[str, ...] = ("t", "q", "qdot", "q_meas", "d1")

#: recorded signals, in column order of the simulator output
SIGNALS: tuple[str, ...] = (
    "t", "q", "qdot", "q_meas", "qd", "qd_dot", "qd_ddot", "qh1", "qh2", "qh3",
    "e1", "e2hat", "s", "sbar", "z", "xi", "eta", "tau", "u", "p", "d1",
    "k_s1", "k_s2", "k_p1", "k_p2", "singular_term",
)  # fmt: skip

#: in-loop statistics (full resolution, every step). The physics of a run (issue 21) are taken over
#: every state the run reached, q_0 .. q_steps, the last one included (the one a divergence test
#: refused): min_inertia = the smallest M(q) of (36) (kg m^2), max_abs_q = the largest |q| (rad);
#: negative_inertia_steps counts the steps taken from a state with M(q) < 0 (times dt: the time spent there)
STAT_NAMES: tuple[str, ...] = (
    "steps", "diverged", "t_diverged", "max_du", "tv_u", "max_abs_u", "max_abs_p",
    "max_singular_term", "zero_base_events", "rows", "max_abs_tau", "saturated_steps",
    "min_neg_power_base", "min_inertia", "max_abs_q", "negative_inertia_steps", "status",
)  # fmt: skip

#: how a run ended (``stats["status"]``, a code of :class:`Status`): it took every step; a step's input,
#: plant acceleration or rate of qh2 or z was not finite (the finiteness test, diverged at t = k dt); or the
#: state an Euler update reached was not finite or beyond the bounds of ``Limits`` (diverged at (k + 1) dt)
STATUS_NAMES: tuple[str, ...] = ("completed", "non_finite", "out_of_bounds")
#: what each status says, for reports and error messages
STATUS_TEXT: dict[str, str] = {
    "completed": "completed every step",
    "non_finite": "diverged: a non-finite input, plant acceleration or observer/adaptation rate",
    "out_of_bounds": "diverged: the state left the bounds (|q| > q_bound, |q'| > qdot_bound or not finite)",
}


def _enum(name: str, names: tuple[str, ...]) -> type[IntEnum]:
    if len(set(names)) != len(names):
        raise ValueError(f"{name}: duplicate names in {names}")
    return IntEnum(name, list(names), start=0, module=__name__)


State = _enum("State", STATE_NAMES)
Diag = _enum("Diag", DIAG_NAMES)
Loop = _enum("Loop", LOOP_NAMES)
Stat = _enum("Stat", STAT_NAMES)
Status = _enum("Status", STATUS_NAMES)


def status_name(code: float) -> str:
    """The :data:`STATUS_NAMES` entry of a status code (as stored in the float statistics)."""
    return STATUS_NAMES[int(code)]

N_STATE = len(STATE_NAMES)
N_DIAG = len(DIAG_NAMES)
N_LOOP = len(LOOP_NAMES)
N_SIGNALS = len(SIGNALS)
N_STATS = len(STAT_NAMES)

#: the frame the loop assembles for a recorded row: loop quantities, then state, then diagnostics
FRAME_NAMES: tuple[str, ...] = LOOP_NAMES + STATE_NAMES + DIAG_NAMES
N_FRAME = len(FRAME_NAMES)
_ambiguous = sorted({n for n in FRAME_NAMES if FRAME_NAMES.count(n) > 1})
if _ambiguous:
    raise ValueError(f"signal names defined twice: {_ambiguous}")
_unknown = [n for n in SIGNALS if n not in FRAME_NAMES]
if _unknown:
    raise ValueError(f"recorded signals {_unknown} are neither loop quantities, state nor diagnostics")

#: for each recorded signal, its index in the frame (generated: column j = frame[SIGNAL_SOURCE[j]])
SIGNAL_SOURCE: np.ndarray = np.array([FRAME_NAMES.index(n) for n in SIGNALS], dtype=np.int64)
SIGNAL_SOURCE.setflags(write=False)


def initial_state(*, qh0=(0.0, 0.0, 0.0), z0: float = 1.0, xi0: float = 0.0, eta0: float = 0.0) -> np.ndarray:
    """The controller state ``xc`` (float64[N_STATE]) from named initial values."""
    x = np.zeros(N_STATE)
    x[State.qh1], x[State.qh2], x[State.qh3] = qh0
    x[State.z] = z0
    x[State.xi] = xi0
    x[State.eta] = eta0
    return x
