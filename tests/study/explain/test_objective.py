"""The objective of ``explain``: RMS log ratio to the printed values, capped penalty for failures."""

from __future__ import annotations

import math

import pandas as pd
import pytest

from study.common.io import StudyError
from study.explain import objective


def test_log_ratio_by_hand_and_the_penalty():
    assert objective.log_ratio(2.0, 1.0) == pytest.approx(math.log(2.0))
    assert objective.log_ratio(0.5, 2.0) == pytest.approx(-math.log(4.0))
    for bad in (math.nan, 0.0, -1.0, math.inf):
        assert objective.log_ratio(bad, 1.0) == objective.PENALTY
    assert objective.log_ratio(1.0, 1.0, diverged=True) == objective.PENALTY
    # no finite cell counts more than a diverged one
    assert objective.log_ratio(1e30, 1.0) == objective.PENALTY and objective.log_ratio(1e-30, 1.0) == -objective.PENALTY


def test_distance_is_the_rms_log_ratio_over_schemes_and_targets():
    paper = objective.Paper({"a": {"rmse_angle_deg": 1.0, "reaching_time_s": 2.0},
                             "b": {"rmse_angle_deg": 4.0, "reaching_time_s": 1.0}})
    m = pd.DataFrame({"scheme": ["a", "b"], "rmse_angle_deg": [2.0, 4.0], "reaching_time_s": [2.0, math.nan],
                      "diverged": [0.0, 0.0]})
    targets = ("rmse_angle_deg", "reaching_time_s")
    # cells: ln 2, 0, 0, PENALTY (reaching time never reached)
    expected = math.sqrt((math.log(2.0) ** 2 + objective.PENALTY**2) / 4)
    assert objective.distance(m, paper, targets) == pytest.approx(expected)
    assert objective.distance(m, paper, ("rmse_angle_deg",)) == pytest.approx(math.log(2.0) / math.sqrt(2))
    m.loc[0, "diverged"] = 1.0
    c = objective.cells(m, paper, targets)
    assert list(c["log_ratio"]) == [objective.PENALTY, objective.PENALTY, 0.0, objective.PENALTY]


def test_the_printed_table_is_read_for_every_scheme_and_target():
    p = objective.Paper.read()
    assert p.values["hosm-ftsm"]["rmse_angle_deg"] == 26.4 and p.values["proposed"]["reaching_time_s"] == 1.52
    p.check(list(p.values), objective.TARGETS)
    with pytest.raises(StudyError, match="no row for scheme 'nosuch'"):
        p.check(["nosuch"], ("rmse_angle_deg",))
    bad = objective.Paper({"proposed": {"rmse_angle_deg": -1.0, "reaching_time_s": math.nan}})
    with pytest.raises(StudyError, match="proposed rmse_angle_deg must be a positive number or empty"):
        bad.check(["proposed"], ("rmse_angle_deg",))
    bad.check(["proposed"], ("reaching_time_s",))  # an undefined reaching time is accepted
    assert bad.skipped(["proposed"], ("reaching_time_s",)) == []


def test_an_undefined_printed_cell_is_fitted_as_undefined_or_skipped():
    """A printed reaching time that never happens (NaN) is matched by an undefined simulated one and by
    nothing else; an undefined printed RMSE is skipped (left out of D), and listed as such."""
    paper = objective.Paper({"a": {"reaching_time_s": math.nan, "rmse_angle_deg": math.nan},
                             "b": {"reaching_time_s": 2.0, "rmse_angle_deg": 1.0}})
    m = pd.DataFrame({"scheme": ["a", "b"], "diverged": [0.0, 0.0], "reaching_time_s": [math.nan, 2.0],
                      "rmse_angle_deg": [5.0, math.e]})
    targets = ("reaching_time_s", "rmse_angle_deg")
    c = objective.cells(m, paper, targets)
    assert list(zip(c["scheme"], c["target"], c["log_ratio"], strict=True)) == [
        ("a", "reaching_time_s", 0.0), ("b", "reaching_time_s", 0.0), ("b", "rmse_angle_deg", 1.0)]
    assert objective.distance(m, paper, targets) == pytest.approx(math.sqrt(1 / 3))
    assert paper.skipped(["a", "b"], targets) == [("a", "rmse_angle_deg")]
    m2 = m.assign(reaching_time_s=[3.0, 2.0])  # a number where the paper's is undefined
    assert objective.cells(m2, paper, targets)["log_ratio"].iloc[0] == objective.PENALTY
    m3 = m.assign(diverged=[1.0, 0.0])  # a diverged run does not match "never reached"
    assert objective.cells(m3, paper, targets)["log_ratio"].iloc[0] == objective.PENALTY


def test_targets_parse_and_refuse_unknown_columns():
    assert objective.parse_targets(None) == objective.TARGETS
    assert objective.parse_targets("rmse_angle_deg, reaching_time_s") == ("rmse_angle_deg", "reaching_time_s")
    with pytest.raises(StudyError, match=r"unknown column\(s\) \['rmse'\]; valid: rmse_angle_deg"):
        objective.parse_targets("rmse")
    with pytest.raises(StudyError, match="unknown column"):
        objective.parse_targets(" , ")
