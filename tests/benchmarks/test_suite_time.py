"""benchmarks/suite_time.py reads pytest's output right and replaces only its own section of performance.md."""

from __future__ import annotations

from benchmarks import suite_time

DURATIONS = """
============================= slowest 60 durations =============================
12.50s setup    tests/study/test_outputs.py::test_owned_folder_is_replaced
3.25s call     tests/study/test_interrupts.py::test_simulate_stops[2-130]
0.01s teardown tests/softsmc/test_jit.py::test_import_does_no_io
======= 1120 passed, 6 skipped, 13 deselected in 300.12s (0:05:00) =======
"""

JUNIT = """<?xml version="1.0" encoding="utf-8"?><testsuites><testsuite name="pytest">
<testcase classname="tests.study.test_outputs" name="test_a" time="2.5" />
<testcase classname="tests.study.test_outputs" name="test_b" time="1.0" />
<testcase classname="tests.softsmc.test_batch.TestLanes" name="test_c" time="0.25" />
</testsuite></testsuites>
"""


def test_durations_rows_and_summary_are_parsed():
    rows = suite_time.durations(DURATIONS)
    assert rows == [(12.5, "setup", "tests/study/test_outputs.py::test_owned_folder_is_replaced"),
                    (3.25, "call", "tests/study/test_interrupts.py::test_simulate_stops[2-130]"),
                    (0.01, "teardown", "tests/softsmc/test_jit.py::test_import_does_no_io")]
    assert suite_time.durations(DURATIONS, n=1) == rows[:1]
    assert suite_time.summary_line(DURATIONS).startswith("1120 passed, 6 skipped")


def test_per_file_sums_cases_and_strips_class_names(tmp_path):
    junit = tmp_path / "j.xml"
    junit.write_text(JUNIT)
    assert suite_time.per_file(junit) == {"tests/study/test_outputs.py": 3.5, "tests/softsmc/test_batch.py": 0.25}


def test_the_section_is_replaced_in_place_or_appended():
    doc = "# Performance\n\n## 1. A\n\nkeep a\n\n## Test suite\n\nold\n\n## 2. B\n\nkeep b\n"
    new = "## Test suite\n\nnew\n"
    out = suite_time.replace_section(doc, new)
    assert out == "# Performance\n\n## 1. A\n\nkeep a\n\n## Test suite\n\nnew\n\n## 2. B\n\nkeep b\n"
    assert suite_time.existing_section(out) == new
    appended = suite_time.replace_section("# Performance\n\n## 1. A\n\nkeep a\n", new)
    assert appended == "# Performance\n\n## 1. A\n\nkeep a\n\n## Test suite\n\nnew\n"
    assert suite_time.existing_section("# Performance\n") is None
    # a hand-written "## Test suite: ..." section after the generated one stays, and `make bench` carries both over
    notes = "## Test suite: notes\n\nby hand\n"
    doc2 = f"# Performance\n\n## Test suite\n\nold\n\n{notes}\n## 2. B\n\nkeep b\n"
    out2 = suite_time.replace_section(doc2, new)
    assert out2 == f"# Performance\n\n## Test suite\n\nnew\n\n{notes}\n## 2. B\n\nkeep b\n"
    assert suite_time.existing_section(out2) == f"## Test suite\n\nnew\n\n{notes}"
    # at the end of the file
    assert suite_time.replace_section(appended, "## Test suite\n\nnewer\n").endswith("## Test suite\n\nnewer\n")


def _run(label, wall, files):
    return {"label": label, "args": "-m 'not slow' -n 2", "date": "2026-12-24 02:00 UTC", "load_before": "0.10",
            "load_after": "0.20", "wall_s": wall, "cpu_s": wall * 1.5, "cache": "cold", "summary": "3 passed",
            "files": files, "durations": [(wall / 2, "call", f"tests/a.py::{label}")]}


def test_a_cold_and_a_warm_run_are_side_by_side():
    cold = _run("cold cache", 300.0, {"tests/a.py": 200.0, "tests/b.py": 100.0})
    warm = _run("warm cache", 120.0, {"tests/b.py": 90.0, "tests/a.py": 30.0})
    text = suite_time.section([cold, warm])
    assert text.startswith("## Test suite\n")
    assert "| | cold cache | warm cache |" in text
    assert "| wall time | **300 s** (5.0 min) | **120 s** (2.0 min) |" in text
    assert "| CPU time | 450 s | 180 s |" in text
    # the tables of the last run (warm), its files costliest first; the cold run's slowest phases after them
    assert text.index("| `tests/b.py` | 90.0 | 75% |") < text.index("| `tests/a.py` | 30.0 | 25% |")
    assert "`tests/a.py::warm cache`" in text and "slowest phases of the cold cache run" in text
    assert "cold cache run" not in suite_time.section([warm])


def test_the_cache_probe_finds_index_files_a_folder_deep(tmp_path, monkeypatch):
    """numba keeps its index files in a folder per source tree inside the hashed cache folder
    (softsmc/__pycache__/numba-<hash>/softsmc_<hash>/*.nbi): the probe finds them there."""
    from benchmarks import suite_time

    deep = tmp_path / "softsmc" / "__pycache__" / "numba-abc" / "softsmc_def"
    deep.mkdir(parents=True)
    monkeypatch.setattr(suite_time, "ROOT", tmp_path)
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    assert "absent (cold)" in suite_time.cache_state()
    (deep / "lanes.advance-1.py311.nbi").write_bytes(b"")
    assert "present" in suite_time.cache_state()
