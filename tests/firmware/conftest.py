"""Firmware fixtures: ``ccore`` builds/loads the C core's host library (skips, naming why, when it cannot)."""

import pytest


@pytest.fixture(scope="session")
def ccore_lib():
    from study.experiment.rig.ccore import CCoreUnavailable, load

    try:
        return load()
    except CCoreUnavailable as exc:
        pytest.skip(str(exc))


@pytest.fixture(scope="session")
def twin_cfg():
    from study.settings.experiment import load_twin

    return load_twin()


@pytest.fixture(scope="session")
def exp_cfg():
    from study.settings.experiment import load_experiment

    return load_experiment()


#: modules here that depend on wall-clock timing of threads or processes (the pty emulator, QEMU on a 2-core
#: machine shared with the rest of the suite): rerun up to twice, as tests/conftest.py does for the rig's
TIMING = ("tests/firmware/test_cemulator.py", "tests/firmware/test_qemu.py")


def pytest_collection_modifyitems(config, items):
    for item in items:
        if any(item.path.as_posix().endswith(m) for m in TIMING):
            item.add_marker(pytest.mark.flaky(reruns=2, reruns_delay=1))
