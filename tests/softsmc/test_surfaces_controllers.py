"""Surfaces (10)-(14), (23), (27), (31) and the controller kernels (17), (18), (20), (21)."""

import math
from dataclasses import replace

import pytest
from hypothesis import given
from hypothesis import strategies as st

from softsmc import controllers as ctl
from softsmc import surfaces as srf
from softsmc.params import ProposedSurface
from tests.tolerances import ALGEBRA_REL, FORMULA_REL, HAND_REL

A, B, SIGMA = 0.75, 1.5, 0.02


def test_mu_from_14_hand_values():
    mu1, mu2 = srf.mu_from_sigma(A, B, SIGMA)
    assert mu1 == pytest.approx(1.5 * 0.02**-0.25, rel=FORMULA_REL)
    assert mu2 == pytest.approx(-0.5 * 0.02**-0.75, rel=FORMULA_REL)
    assert mu2 < 0  # E7: (14) forces mu2 < 0 for a < 1


def _both_sides(fn, mu1, mu2, eps=1e-12):
    inside = fn(SIGMA * (1 - eps), 1.0, A, B, SIGMA, mu1, mu2)
    outside = fn(SIGMA, 1.0, A, B, SIGMA, mu1, mu2)
    return inside, outside


def test_phi_and_slope_continuous_at_sigma_with_mu_from_14():
    mu1, mu2 = srf.mu_from_sigma(A, B, SIGMA)
    pin, pout = _both_sides(srf.phi, mu1, mu2)
    assert pin == pytest.approx(pout, rel=ALGEBRA_REL)
    (sin_, _), (sout, _) = _both_sides(srf.phi_slope, mu1, mu2)
    assert sin_ == pytest.approx(sout, rel=ALGEBRA_REL)


def test_phi_jumps_at_sigma_with_literal_mu():
    pin, pout = _both_sides(srf.phi, 4.0, 2.0)
    # inside: 4 sigma + 2 sigma^1.5 = 0.0857; outside: sigma^0.75 = 0.0532
    assert pin == pytest.approx(4 * SIGMA + 2 * SIGMA**1.5, rel=ALGEBRA_REL)
    assert pout == pytest.approx(SIGMA**0.75, rel=HAND_REL)
    assert abs(pin - pout) > 0.03


def test_phi_outer_branch_when_sbar_is_zero():
    mu1, mu2 = srf.mu_from_sigma(A, B, SIGMA)
    e1 = 0.001
    assert srf.phi(e1, 0.0, A, B, SIGMA, mu1, mu2) == pytest.approx(e1**A, rel=FORMULA_REL)
    assert srf.phi(e1, 0.3, A, B, SIGMA, mu1, mu2) == pytest.approx(mu1 * e1 + mu2 * e1**B, rel=FORMULA_REL)
    slope, zb = srf.phi_slope(0.0, 0.0, A, B, SIGMA, mu1, mu2)
    assert (slope, zb) == (0.0, True)  # singular branch at e1 = 0 is counted


@given(st.floats(-1.0, 1.0, allow_nan=False))
def test_phi_is_odd(e1):
    mu1, mu2 = srf.mu_from_sigma(A, B, SIGMA)
    assert srf.phi(-e1, 1.0, A, B, SIGMA, mu1, mu2) == -srf.phi(e1, 1.0, A, B, SIGMA, mu1, mu2)


def test_surface_hand_values():
    assert srf.lsm(-0.1, 0.2, 50.0) == pytest.approx(0.2 - 5.0)
    assert srf.ftsm(-0.0625, 0.1, 14.0, 2.0, 0.75) == pytest.approx(0.1 - 0.875 - 2 * 0.125)
    assert srf.nftsm(-0.1, 0.25, 42.0, 0.1, 2.0, 1.5) == pytest.approx(-0.1 - 0.42 + 0.1 * 0.125)
    assert srf.sbar(0.25, 0.1, 14.0, 2.0, 0.5) == pytest.approx(0.1 + 3.5 + 1.0)
    assert srf.proposed(0.5, 0.1, 14.0, 2.0, 0.3) == pytest.approx(0.1 + 7.0 + 0.6)


def test_gain_condition_18_hand_value_and_both_sets(sim_gains, exp_gains):
    assert ctl.gain_condition(2, 3, 0.05, 2) == pytest.approx(-9 * 4 * 0.0025 - 8 * 3 * 0.0025 + 96)
    for gs in (sim_gains, exp_gains):
        for name, g in gs.schemes.items():
            if hasattr(g.controller, "condition"):
                assert g.controller.condition() > 0, (gs.name, name)
                assert g.controller.check_condition(strict=True)


def test_gain_condition_failure_warns_or_raises(sim_gains):
    bad = replace(sim_gains["proposed"].controller, kz4=1e-6, kz3=5.0)
    assert bad.condition() < 0
    with pytest.warns(UserWarning, match=r"\(18\)"):
        assert not bad.check_condition()
    with pytest.raises(ValueError, match=r"\(18\)"):
        bad.check_condition(strict=True)


def test_adaptive_gains_17():
    assert ctl.adaptive_gains(4.0, 2.0, 3.0, 0.05, 2.0, 2.0) == pytest.approx((4.0, 12.0, 0.2, 32.0))
    assert ctl.adaptive_gains(4.0, 2.0, 3.0, 0.05, 2.0, 1.0)[3] == pytest.approx(8.0)  # N1 literal
    assert all(math.isnan(x) for x in ctl.adaptive_gains(-1.0, 2.0, 3.0, 0.05, 2.0, 2.0))


@given(st.floats(-1e3, 1e3, allow_nan=False), st.floats(0.0, 1.0))
def test_z_rate_reference_never_negative(s, sigma_s):
    assert ctl.z_rate(s, 0.5, sigma_s, False) >= 0.0
    if abs(s) <= sigma_s:
        assert ctl.z_rate(s, 0.5, sigma_s, False) == 0.0  # boundary layer (21)


def test_z_rate_literal_can_be_negative():
    assert ctl.z_rate(-4.0, 0.5, 0.0, True) == pytest.approx(-1.0)
    assert ctl.z_rate(-4.0, 0.5, 0.0, False) == pytest.approx(1.0)


def test_xi_rate_20_and_literal_15():
    assert ctl.xi_rate(2.0, 0.1, 3.0, -1.0) == pytest.approx(-0.1 - 6.0)
    assert ctl.xi_rate(2.0, 0.1, 3.0, +1.0) == pytest.approx(-0.1 + 6.0)


def test_ftsm_singular_term_readings():
    term, zb = ctl.ftsm_singular(0.0625, 0.5, 2.0, 0.75, False)
    assert term == pytest.approx(0.75 * 2.0 * 0.0625**-0.25 * 0.5) and not zb
    term, zb = ctl.ftsm_singular(0.0625, -0.0625, 2.0, 0.75, True)
    assert term == pytest.approx(-0.75 * 2.0 * 0.0625**-0.25) and not zb
    assert ctl.ftsm_singular(0.0, 0.5, 2.0, 0.75, False) == (0.0, True)


def test_nftsm_equivalent_term_33():
    v = ctl.nftsm_equivalent(-0.1, 0.25, 42.0, 0.1, 2.0, 1.5)
    assert v == pytest.approx(0.25**0.5 * (1 + 42 * 2 * 0.1) / (0.1 * 1.5))


@pytest.mark.parametrize(
    "field,value,bound",
    [("a", 1.2, "a < 1.0"), ("a", 0.4, "0.5 <"), ("b", 2.5, "b < 2.0"), ("b2", 1.0, "b2 < 1.0"),
     ("sigma", 0.0, "0.0 < sigma"), ("lam11", -1.0, "0.0 < lam11")],
)  # fmt: skip
def test_proposed_surface_validation_names_parameter_and_bound(sim_gains, field, value, bound):
    surf = sim_gains["proposed"].surface
    with pytest.raises(ValueError, match=rf"ProposedSurface\.{field} = .*{bound}"):
        replace(surf, **{field: value})


def test_nftsm_validation_a3_above_b3(sim_gains):
    with pytest.raises(ValueError, match=r"NFTSMSurface\.a3"):
        replace(sim_gains["hosm-nftsm"].surface, a3=1.4)
    with pytest.raises(ValueError, match=r"NFTSMSurface\.b3"):
        replace(sim_gains["hosm-nftsm"].surface, b3=2.0, a3=3.0)


def test_proposed_mu_reference_and_literal(sim_gains):
    surf: ProposedSurface = sim_gains["proposed"].surface
    assert surf.mu(literal=True) == (4.0, 2.0)
    assert surf.mu() == pytest.approx(srf.mu_from_sigma(0.75, 1.5, 0.02))
    assert surf.sbar_gains == (14.0, 2.0)  # E8
