"""Desired trajectories q_d(t) with analytic first and second derivatives.

- ``simulation`` (section 5.2): q_d = 0.9 + 0.8 sin(0.2 t - pi/2) rad.
- ``experiment`` (section 5.3, A8): q_d = 0.8 - 0.4 cos(0.5 t) - 0.4 exp(-0.5 t) rad
  (the printed formula lacks the operator before the exponential; with a minus
  q_d(0) = 0 and the actuator starts from rest).
- ``experiment-literal`` (A8 variant): the missing operator read as a product,
  q_d = 0.8 - 0.16 cos(0.5 t) exp(-0.5 t).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from softsmc._jit import kernel

SINE, COS_EXP, COS_TIMES_EXP = 0, 1, 2
_KINDS = {"sine": SINE, "cos-exp": COS_EXP, "cos-times-exp": COS_TIMES_EXP}


@dataclass(frozen=True)
class Trajectory:
    """A reference q_d(t), parametrised by four coefficients.

    ``sine``: q_d = c0 + c1 sin(c2 t + c3).
    ``cos-exp``: q_d = c0 - c1 cos(c2 t) - c3 exp(-c2 t).
    ``cos-times-exp``: q_d = c0 - c1 cos(c2 t) exp(-c2 t) (c3 unused).
    Angles in rad, frequencies in rad/s.
    """

    kind: str
    c0: float
    c1: float
    c2: float
    c3: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise ValueError(f"trajectory kind {self.kind!r} unknown; valid: {sorted(_KINDS)}")
        for name in ("c0", "c1", "c2", "c3"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"trajectory coefficient {name} must be finite")

    @property
    def code(self) -> int:
        return _KINDS[self.kind]

    def __call__(self, t):
        """(q_d, q_d', q_d'') at time(s) t, in rad, rad/s, rad/s^2."""
        tt = np.asarray(t, dtype=float)
        out = np.vectorize(lambda x: reference(x, self.code, self.c0, self.c1, self.c2, self.c3))(tt)
        return tuple(np.asarray(o, dtype=float) for o in out)


@kernel
def reference(
    t: float, kind: int, c0: float, c1: float, c2: float, c3: float
) -> tuple[float, float, float]:
    """(q_d, q_d', q_d'') of the trajectory ``kind`` at time t (see :class:`Trajectory`)."""
    if kind == SINE:
        arg = c2 * t + c3
        return c0 + c1 * math.sin(arg), c1 * c2 * math.cos(arg), -c1 * c2 * c2 * math.sin(arg)
    if kind == COS_EXP:
        c = math.cos(c2 * t)
        s = math.sin(c2 * t)
        ex = math.exp(-c2 * t)
        return (
            c0 - c1 * c - c3 * ex,
            c1 * c2 * s + c3 * c2 * ex,
            c1 * c2 * c2 * c - c3 * c2 * c2 * ex,
        )
    # COS_TIMES_EXP: q = c0 - c1 cos(w t) exp(-w t)
    c = math.cos(c2 * t)
    s = math.sin(c2 * t)
    ex = math.exp(-c2 * t)
    return (
        c0 - c1 * c * ex,
        c1 * c2 * ex * (s + c),
        -2.0 * c1 * c2 * c2 * ex * s,
    )


#: The named trajectories of the paper.
TRAJECTORIES: dict[str, Trajectory] = {
    "simulation": Trajectory("sine", 0.9, 0.8, 0.2, -math.pi / 2),
    "experiment": Trajectory("cos-exp", 0.8, 0.4, 0.5, 0.4),
    "experiment-literal": Trajectory("cos-times-exp", 0.8, 0.16, 0.5, 0.0),
}


def get_trajectory(name: str) -> Trajectory:
    """Look up a named trajectory; the error lists the valid names."""
    try:
        return TRAJECTORIES[name]
    except KeyError:
        raise ValueError(f"unknown trajectory {name!r}; valid: {sorted(TRAJECTORIES)}") from None
