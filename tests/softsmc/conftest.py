"""Shared fixtures and the one central tolerance of the library tests."""

import pytest

import softsmc

#: relative tolerance for hand-derived values (pure float arithmetic)
RTOL = 1e-12


@pytest.fixture(scope="session")
def sim_gains():
    return softsmc.load_gain_set("simulation")


@pytest.fixture(scope="session")
def exp_gains():
    return softsmc.load_gain_set("experiment")
