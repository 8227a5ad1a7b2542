"""Notation 2 kernels and the plant (36), against hand-derived values and properties."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from softsmc import plant
from softsmc.kernels import neg_pow, sgn, spow
from tests.tolerances import ALGEBRA_ABS, ALGEBRA_REL, FORMULA_REL, HAND_REL, ULP_REL

finite = st.floats(-1e3, 1e3, allow_nan=False)
angles = st.floats(-3.0, 3.0, allow_nan=False)


def test_spow_hand_values():
    assert spow(-8.0, 1.0 / 3.0) == pytest.approx(-2.0, rel=ULP_REL)
    assert spow(4.0, 0.5) == 2.0
    assert spow(-4.0, 0.5) == -2.0
    assert spow(0.0, 0.5) == 0.0
    assert spow(0.0, 0.0) == 0.0  # 0^[0] = sign(0) = 0
    assert spow(-3.0, 0.0) == -1.0


@given(finite, st.floats(0.0, 3.0))
def test_spow_is_odd_and_has_power_magnitude(x, a):
    assert spow(-x, a) == -spow(x, a)
    assert abs(spow(x, a)) == pytest.approx(abs(x) ** a if x != 0 else 0.0, rel=HAND_REL)
    assert sgn(spow(x, a)) == sgn(x) or x == 0 or abs(x) ** a == 0


def test_neg_pow_counts_zero_base():
    assert neg_pow(0.0, -0.25) == (0.0, True)
    val, zb = neg_pow(16.0, -0.5)
    assert (val, zb) == (0.25, False)
    assert neg_pow(0.0, 0.5) == (0.0, False)


def test_plant_hand_values():
    m, L, g = 0.04, 0.1, 9.81
    # M(1) = m L^2 (1/20 - 1/504)
    assert plant.inertia(1.0, m, L) == pytest.approx(4e-4 * (0.05 - 1 / 504), rel=FORMULA_REL)
    assert plant.coriolis(1.0, 2.0, m, L) == pytest.approx(-4e-4 * 2 / 504, rel=FORMULA_REL)
    assert plant.gravity(1.2, m, g, L, False) == pytest.approx(m * g * L * 1.2 / 12, rel=FORMULA_REL)
    assert plant.gravity(1.2, m, g, L, True) == pytest.approx(m * g * L * 1.2 * (15 - 1.44) / 180, rel=FORMULA_REL)
    # f = q q'^2 / (504/20 - q^2)
    assert plant.drift(1.0, 2.0) == pytest.approx(4.0 / 24.2, rel=FORMULA_REL)
    assert plant.Q_SINGULAR == pytest.approx(math.sqrt(25.2))


def test_full_gravity_is_the_taylor_extension_of_36():
    # G_full / G_36 = (15 - q^2) / 15 = 1 - q^2/15: equal to first order in q, apart by q^2/15 at second
    m, L, g = 0.04, 0.1, 9.81
    for q in (1e-3, 1e-2, 0.5):
        ratio = plant.gravity(q, m, g, L, True) / plant.gravity(q, m, g, L, False)
        assert ratio == pytest.approx(1.0 - q * q / 15.0, rel=FORMULA_REL)
        assert 1.0 - ratio == pytest.approx(q * q / 15.0, rel=1e-6)  # the effect itself, not lost in a loose bound


@given(angles, st.floats(-20, 20), st.floats(-500, 500))
def test_u_tau_round_trip_and_state_form(q, qdot, tau):
    """u = M tau + G inverts tau = M^-1 (u - G), and (1) with that u gives q'' = f + tau (5)."""
    m, L, g = 0.04, 0.1, 9.81
    u = plant.input_from_tau(tau, q, m, L, g, False)
    assert plant.tau_from_input(u, q, m, L, g, False) == pytest.approx(tau, rel=ALGEBRA_REL, abs=ALGEBRA_ABS)
    acc = plant.acceleration(q, qdot, u, 0.0, m, L, g, False, 0.0, 0.0)
    assert acc == pytest.approx(plant.drift(q, qdot) + tau, rel=ALGEBRA_REL, abs=ALGEBRA_ABS)


def test_stiffness_and_damping_enter_with_minus_sign():
    m, L, g = 0.04, 0.1, 9.81
    q, qd = 0.5, 0.2
    base = plant.acceleration(q, qd, 0.01, 0.0, m, L, g, False, 0.0, 0.0)
    stiff = plant.acceleration(q, qd, 0.01, 0.0, m, L, g, False, 0.002, 0.0003)
    assert base - stiff == pytest.approx((0.002 * q + 0.0003 * qd) / plant.inertia(q, m, L), rel=HAND_REL)


def test_inertia_positive_inside_bound():
    qs = np.linspace(-4.5, 4.5, 101)
    assert all(plant.inertia(q, 0.04, 0.1) > 0 for q in qs)
