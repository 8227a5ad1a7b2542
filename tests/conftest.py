"""Suite-wide settings.

Hypothesis runs derandomized: the same examples on every machine and every run, so
that CI cannot fail on an example a developer never saw. Set
``HYPOTHESIS_PROFILE=explore`` to search with fresh random examples instead.
"""

import os

from hypothesis import settings

settings.register_profile("deterministic", derandomize=True, deadline=None, print_blob=True)
settings.register_profile("explore", deadline=None, max_examples=500, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))

#: Test modules whose checks depend on wall-clock timing of other processes or threads
#: (a pty emulator streaming at up to 2 kHz, subprocesses stopped by signals, the real viewer
#: under Xvfb, which at a load of 8 was once captured with its plot half drawn). On this
#: 2-core machine a test can lose a time slice to the rest of the suite; such a test is
#: run again, up to twice. A real fault fails all three runs; the others never rerun.
TIMING_MODULES = (
    "tests/study/rig/", "tests/study/test_interrupts.py", "tests/study/test_outputs.py",
    "tests/study/test_parallel.py", "tests/calibration/test_outputs.py", "tests/study/test_screenshots.py",
)


def pytest_collection_modifyitems(config, items):
    import pytest

    for item in items:
        path = item.path.as_posix()
        if any(m in path for m in TIMING_MODULES):
            item.add_marker(pytest.mark.flaky(reruns=2, reruns_delay=1))
