"""Shared fixtures of the library tests (the tolerances are in tests/tolerances.py)."""

import pytest

import softsmc


@pytest.fixture(scope="session")
def sim_gains():
    return softsmc.load_gain_set("simulation")


@pytest.fixture(scope="session")
def exp_gains():
    return softsmc.load_gain_set("experiment")
