"""Firmware fixtures: ``ccore`` builds/loads the C core's host library (skips, naming why, when it cannot)."""

import pytest


@pytest.fixture(scope="session")
def ccore_lib():
    from study.rig.ccore import CCoreUnavailable, load

    try:
        return load()
    except CCoreUnavailable as exc:
        pytest.skip(str(exc))
