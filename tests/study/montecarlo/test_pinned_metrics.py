"""The Monte Carlo metrics pinned to the bit (issue 24: a faster loop must give the same numbers).

The stored tables were written by the code before the issue-24 kernel changes (main at 33ed164),
so that every later speed-up is held to that code's numbers, not to its own:

- ``data/pinned_short.csv``: draws 0..47 of seed 0 at the reference settings but T = 2 s (every
  scheme on the wide specialised kernel: 48 runs of one structure key), by :func:`_short`;
- ``data/pinned_chunk0.csv`` (slow test): draws 0..63 at the reference settings (T = 50 s), the first
  chunk of ``python -m study montecarlo --draws 1000 --workers 2``, taken from that command's
  ``metrics.parquet``.

Floats are stored as ``float.hex``: exact. ``python tests/study/montecarlo/test_pinned_metrics.py``
rewrites the short table from the code as it is now (only ever to pin a deliberate change of numbers).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from study import montecarlo as mc

DATA = Path(__file__).parent / "data"
COLS = ("diverged", "t_diverged", "rmse_q_deg", "rmse_qdot_deg_s", "reaching_time_s", "chattering_Nm_s",
        "peak_pressure_kPa", "max_du_Nm")  # fmt: skip


def _table(draws: int, T: float | None) -> pd.DataFrame:
    overrides = [] if T is None else [f"simulation.T={T}"]
    cfg = mc.load_config(overrides=overrides)
    rows = mc.run_chunk(mc.make_draws(0, draws, cfg), cfg)
    return pd.DataFrame(rows)[["draw", "scheme", *COLS]]


def _short() -> pd.DataFrame:
    return _table(48, 2.0)


def _write(df: pd.DataFrame, path: Path) -> None:
    out = df.copy()
    out["diverged"] = out["diverged"].astype(int)
    for c in COLS[1:]:
        out[c] = [float(v).hex() for v in out[c]]
    path.parent.mkdir(parents=True, exist_ok=True)
    out.to_csv(path, index=False)


def _read(path: Path) -> pd.DataFrame:
    df = pd.read_csv(path, dtype=str, keep_default_na=False)
    df["draw"] = df["draw"].astype(int)
    df["diverged"] = df["diverged"].astype(int).astype(bool)
    for c in COLS[1:]:
        df[c] = [float.fromhex(v) for v in df[c]]
    return df


def _assert_bits(new: pd.DataFrame, old: pd.DataFrame) -> None:
    assert list(new["draw"]) == list(old["draw"]) and list(new["scheme"]) == list(old["scheme"])
    assert list(new["diverged"]) == list(old["diverged"])
    for c in COLS[1:]:
        a, b = new[c].to_numpy(float), old[c].to_numpy(float)
        same = (a == b) | (np.isnan(a) & np.isnan(b))
        bad = np.flatnonzero(~same)
        assert bad.size == 0, f"{c}: {bad.size} values differ, first {[(a[i], b[i]) for i in bad[:3]]}"


def test_short_sweep_metrics_are_the_pinned_bits():
    old = _read(DATA / "pinned_short.csv")
    assert len(old) == 48 * 5 and old["diverged"].any() and not old["diverged"].all()
    assert old["reaching_time_s"].isna().any() and old["reaching_time_s"].notna().any()
    _assert_bits(_short(), old)


@pytest.mark.slow
def test_first_chunk_of_the_reference_sweep_is_the_pinned_bits():
    old = _read(DATA / "pinned_chunk0.csv")
    assert len(old) == 64 * 5 and old["diverged"].any() and math.isnan(old["rmse_q_deg"][old["diverged"]].iloc[0])
    _assert_bits(_table(64, None), old)


if __name__ == "__main__":
    _write(_short(), DATA / "pinned_short.csv")
