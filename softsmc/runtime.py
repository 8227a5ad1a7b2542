"""A discrete-time controller for a real-time loop (rig or digital twin).

It runs exactly the compiled :func:`softsmc.core.control` of the simulation study,
one call per control tick, with the controller state advanced by explicit Euler
at the tick's own period.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from softsmc import core
from softsmc.disturbances import Disturbance
from softsmc.errata import Variants
from softsmc.params import Limits, PlantParams, SchemeGains
from softsmc.schemes import build
from softsmc.signals import DIAG_NAMES, initial_state
from softsmc.trajectories import Trajectory

__all__ = ["DIAG_NAMES", "ControlOutput", "DiscreteController"]


@dataclass(frozen=True)
class ControlOutput:
    """One tick's command: pressure p (Pa), physical input u (N m), additional control tau
    (rad/s^2), and the diagnostics (named by :data:`DIAG_NAMES`)."""

    p: float
    u: float
    tau: float
    diag: dict[str, float]


class DiscreteController:
    """Observer + surface + controller of one scheme, stepped tick by tick.

    Parameters are those of :func:`softsmc.schemes.build`; the controller's model is
    ``model`` (the plant argument is only used for the disturbance-free core, so a
    rig passes its nominal model twice).
    """

    def __init__(self, scheme: str, gains: SchemeGains, model: PlantParams, *, trajectory: Trajectory,
                 variants: Variants | None = None, limits: Limits | None = None, z0: float = 1.0,
                 qh0: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        self.scheme = scheme
        self.params = build(scheme, gains, model, model=model, variants=variants, trajectory=trajectory,
                            disturbance=Disturbance.none(), limits=limits)
        self._x0 = initial_state(qh0=qh0, z0=z0)
        self.state = self._x0.copy()
        self._dx = np.zeros(core.N_STATE)
        self._diag = np.zeros(core.N_DIAG)

    def reset(self) -> None:
        self.state[:] = self._x0

    def warm_up(self) -> None:
        """Load (or compile) the law now, on a scratch state, so that the first real tick is on time."""
        core.control(0.0, 0.0, self._x0.copy(), self.params, np.zeros(core.N_DIAG), np.zeros(core.N_STATE))

    def step(self, t: float, q_meas: float, dt: float) -> ControlOutput:
        """Compute the command at time t from the measured angle, then advance the state by dt."""
        p = float(core.control(float(t), float(q_meas), self.state, self.params, self._diag, self._dx))
        self.state += dt * self._dx
        d = dict(zip(DIAG_NAMES, (float(x) for x in self._diag), strict=True))
        return ControlOutput(p=p, u=d["u"], tau=d["tau"], diag=d)
