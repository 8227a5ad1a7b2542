"""benchmarks/run.py --only: the named sections replace their namesakes in the report (or are appended); every
other line stays as the last full run wrote it."""

from benchmarks.run import splice

REPORT = ("# Performance\n\nintro\n\n## 2. Peer\n\npeer text\n\n## 3. `python -m study simulate`\n\nold 3\n\n"
          "## 4. MC\n\nmc\n")


def test_splice_replaces_a_section_and_appends_a_new_one(tmp_path):
    path = tmp_path / "performance.md"
    path.write_text(REPORT)
    info = {"date": "2026-12-23 23:00 UTC", "load": "1.00 1.00 1.00"}
    splice(path, [["## 3. `python -m study simulate`", "", "new 3", ""], ["## 7. Firmware", "", "fw", ""]], info)
    text = path.read_text()
    assert "old 3" not in text and "new 3" in text and text.count("## 3.") == 1
    assert text.index("## 2. Peer") < text.index("new 3") < text.index("## 4. MC") < text.index("## 7. Firmware")
    assert "peer text" in text and "\nmc\n" in text and text.rstrip().endswith("fw")
    assert text.count("benchmarks/run.py --only`, 2026-12-23 23:00 UTC") == 2


def test_the_explain_section_states_each_runs_own_target_and_a_timeout():
    from benchmarks.run import _explain_section

    joint = {"strategy": "joint", "trials": 2000, "wall_s": 250.0, "rc": 0, "stdout": ["explain: best D = 1.2"]}
    staged = {"strategy": "staged", "trials": 100, "wall_s": 1200.0, "timeout": True}
    lines = _explain_section([joint, staged])
    text = "\n".join(lines)
    assert lines[0] == "## 6. `python -m study explain`"
    assert "**250 s** wall (4.2 min; target: 2000 trials in at most 4 minutes, issue 24)" in text
    assert "`explain: best D = 1.2`" in text
    assert "--strategy staged --trials 100` did not finish within 1200 s" in text and "10 minutes, issue 21" in text
