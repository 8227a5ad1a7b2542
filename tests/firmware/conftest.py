"""Firmware fixtures: ``ccore`` builds/loads the C core's host library (skips, naming why, when it cannot)."""

import pytest


@pytest.fixture(scope="session")
def ccore_lib():
    from study.rig.ccore import CCoreUnavailable, load

    try:
        return load()
    except CCoreUnavailable as exc:
        pytest.skip(str(exc))


@pytest.fixture(scope="session")
def twin_cfg():
    from study.rig.config import load_twin

    return load_twin()


@pytest.fixture(scope="session")
def exp_cfg():
    from study.rig.config import load_experiment

    return load_experiment()
