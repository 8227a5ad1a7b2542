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


#: The costliest test files, costliest first (per-file seconds of the Test suite section of docs/performance.md,
#: warm cache). ``make test`` hands whole files to its 2 workers in collection order (``--dist loadfile
#: --no-loadscope-reorder``; xdist's own order is by test count, which put files of a few slow tests last):
#: these go first, so the run does not end on one worker finishing a 50 s file while the other idles.
#: Order is the only effect; a file missing from the list runs after these in its usual place.
COSTLIEST_FIRST = (
    "tests/study/rig/test_faults_pty.py", "tests/study/rig/test_signals.py", "tests/study/explain/test_stages.py",
    "tests/study/test_outputs.py", "tests/calibration/test_outputs.py", "tests/study/rig/test_serial_backend.py",
    "tests/study/explain/test_command.py", "tests/test_csv_readable.py", "tests/study/rig/test_experiment.py",
    "tests/calibration/test_targets.py", "tests/study/test_screenshots.py", "tests/study/test_ownership_tree.py",
    "tests/study/test_interrupts.py", "tests/study/montecarlo/test_montecarlo.py", "tests/study/test_pipeline.py",
)


def _cost_rank(item) -> int:
    path = item.path.as_posix()
    return next((i for i, f in enumerate(COSTLIEST_FIRST) if path.endswith(f)), len(COSTLIEST_FIRST))


def pytest_collection_modifyitems(config, items):
    import pytest

    items.sort(key=_cost_rank)  # stable: the order inside a file, and of the other files, is kept
    for item in items:
        path = item.path.as_posix()
        if any(m in path for m in TIMING_MODULES):
            item.add_marker(pytest.mark.flaky(reruns=2, reruns_delay=1))
