"""PneuNet bending actuator, eq. (36), in the state form (5).

    M(q) q'' + C(q, q') q' + G(q) = u + d0,        u = k_p p
    M = m L^2 (1/20 - q^2/504),  C = -m L^2 q q'/504,  G = m g L q / 12

The controller designs the "additional control" tau of (5), tau = M^{-1}(u - G), and
the physical input is recovered as u = M tau + G, p = u / k_p.

The digital twin may add what (36) lacks (A3): the full constant-curvature gravity
term G = m g L q (15 - q^2)/180 and an elastomer stiffness and damping
``k_e q + c_e q'`` on the left-hand side.
"""

from __future__ import annotations

from softsmc._jit import kernel

#: |q| (rad) at which M(q) of (36) vanishes: q^2 = 504/20.
Q_SINGULAR = (504.0 / 20.0) ** 0.5


@kernel
def inertia(q: float, m: float, L: float) -> float:
    """M(q) of (36) in kg m^2."""
    return m * L * L * (1.0 / 20.0 - q * q / 504.0)


@kernel
def coriolis(q: float, qdot: float, m: float, L: float) -> float:
    """C(q, q') of (36) in kg m^2/s."""
    return -m * L * L * q * qdot / 504.0


@kernel
def gravity(q: float, m: float, g: float, L: float, full: bool) -> float:
    """G(q) of (36) in N m; ``full`` keeps the cubic term m g L q (15 - q^2)/180 (A3)."""
    if full:
        return m * g * L * q * (15.0 - q * q) / 180.0
    return m * g * L * q / 12.0


@kernel
def drift(q1: float, q2: float) -> float:
    """f(q1, q2) = -M^{-1} C q2 of (5), in rad/s^2.

    For (36) m and L cancel: f = q1 q2^2 / (504/20 - q1^2).
    """
    return q1 * q2 * q2 / (504.0 / 20.0 - q1 * q1)


@kernel
def acceleration(
    q: float,
    qdot: float,
    u: float,
    d0: float,
    m: float,
    L: float,
    g: float,
    full_gravity: bool,
    stiffness: float,
    damping: float,
) -> float:
    """q'' from (1)/(36) for a physical input u (N m) and a torque disturbance d0 (N m).

    ``stiffness`` (N m/rad) and ``damping`` (N m s/rad) are the twin's elastomer terms (A3).
    """
    M = inertia(q, m, L)
    rhs = u + d0 - coriolis(q, qdot, m, L) * qdot - gravity(q, m, g, L, full_gravity)
    rhs -= stiffness * q + damping * qdot
    return rhs / M


@kernel
def input_from_tau(tau: float, q: float, m: float, L: float, g: float, full_gravity: bool) -> float:
    """Physical input u = M(q) tau + G(q) (N m) for the additional control tau of (5)."""
    return inertia(q, m, L) * tau + gravity(q, m, g, L, full_gravity)


@kernel
def tau_from_input(u: float, q: float, m: float, L: float, g: float, full_gravity: bool) -> float:
    """Additional control tau = M^{-1}(q)(u - G(q)) of (5), in rad/s^2."""
    return (u - gravity(q, m, g, L, full_gravity)) / inertia(q, m, L)
