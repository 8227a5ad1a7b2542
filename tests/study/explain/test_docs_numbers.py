"""The explain numbers that README.md and docs/reproduction.md quote are those of the committed fits in
docs/explain/ (written by `make explain` and `python -m study explain-planted`), so they cannot drift."""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[3]
EXPLAIN = ROOT / "docs" / "explain"


def _text(name: str) -> str:
    return " ".join((ROOT / name).read_text().split())


def _d(csv: str) -> str:
    df = pd.read_csv(EXPLAIN / csv)
    return f"{math.sqrt(float((df['log_ratio'] ** 2).mean())):.3g}"


@pytest.mark.parametrize("csv, docs", [
    ("fit.csv", ("docs/reproduction.md", "README.md")),
    ("angle_fit.csv", ("docs/reproduction.md", "README.md")),
    ("fit_plausible.csv", ("docs/reproduction.md", "README.md")),
    ("angle_fit_plausible.csv", ("docs/reproduction.md",)),
])
def test_the_quoted_distances_are_the_committed_fits(csv, docs):
    d = _d(csv)
    for doc in docs:
        assert f"D = {d}" in _text(doc), (csv, doc, d)


def test_the_committed_fits_are_those_of_the_summaries():
    for csv, md in (("fit.csv", "summary.md"), ("angle_fit.csv", "angle_summary.md")):
        d = float(_d(csv))
        assert f"D = {d:.3g}" in _text(f"docs/explain/{md}")


def test_the_quoted_planted_distances_are_the_committed_ones():
    planted = pd.read_csv(EXPLAIN / "planted.csv")
    text = _text("docs/reproduction.md")
    for _, r in planted.iterrows():
        assert f"{r['plant']}: D = {r['D']:.3g}" in text, r["plant"]


@pytest.mark.parametrize("name, quoted", [("previous_best.toml", 0.4586), ("seed1_best.toml", 0.4407)])
def test_a_kept_reading_still_gives_its_quoted_distance(name, quoted):
    """docs/explain/previous_best.toml (the best shared reading of the previous search) and seed1_best.toml
    (the all-targets best of this version's search at --seed 1 before the reference line had its chains, closer than
    the committed seed-0 run's), kept
    because they are closer to Table 2 than docs/explain/best.toml, re-run by this version: the D that
    docs/reproduction.md quotes for each."""
    from softsmc import batch
    from study.explain import objective
    from study.simulation import config

    cfg = config.load(EXPLAIN / name)
    m = batch.evaluate([cfg.batch_run(s) for s in cfg.schemes])
    m.insert(0, "scheme", list(cfg.schemes))
    d = objective.distance(m, objective.Paper.read(), objective.TARGETS)
    assert d == pytest.approx(quoted, abs=5e-4)
    assert f"D = {d:.3g}" in _text("docs/reproduction.md")
