import pytest

from study.rig.config import load_experiment, load_twin


@pytest.fixture(scope="session")
def twin_cfg():
    return load_twin()


@pytest.fixture(scope="session")
def exp_cfg():
    return load_experiment()
