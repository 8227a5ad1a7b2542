"""Regression of the five reference-configuration runs against stored numbers.

The stored values are this implementation's own output (not the paper's): they
catch unintended changes. Regenerate deliberately with
``SOFTSMC_REGEN=1 pytest tests/softsmc/test_regression.py`` and explain the change
in the commit message.
"""

import os
from pathlib import Path

import pandas as pd
import pytest

import softsmc
from softsmc import SimConfig, metrics, simulate
from tests.tolerances import REGRESSION_RTOL

CSV = Path(__file__).parent / "data" / "reference_metrics.csv"

#: relative tolerance: loose enough for another CPU or numba version, tight enough
#: that any change of a law, gain or default moves at least one number past it
RTOL = REGRESSION_RTOL
COLUMNS = ["rmse_angle_deg", "rmse_velocity_deg_s", "reaching_time_s", "max_abs_p_pa",
           "chattering_nm_per_s", "z_final"]  # fmt: skip


def _metrics(name: str) -> dict:
    r = simulate(name, config=SimConfig())  # A4 reference: T = 50 s, dt = 1e-4 s
    df = r.to_pandas()
    ra, rv = metrics.tracking_rmse(df)
    return {
        "scheme": name,
        "rmse_angle_deg": ra,
        "rmse_velocity_deg_s": rv,
        "reaching_time_s": metrics.reaching_time(df["t"], df["s"], 0.05),
        "max_abs_p_pa": r.stats["max_abs_p"],
        "chattering_nm_per_s": r.stats["tv_u"] / 50.0,
        "z_final": float(df["z"].iloc[-1]) if softsmc.SCHEMES[name].adaptive else float("nan"),
    }


@pytest.fixture(scope="module")
def current():
    return pd.DataFrame([_metrics(n) for n in softsmc.SCHEME_NAMES]).set_index("scheme")


def test_reference_metrics_match_stored(current):
    if os.environ.get("SOFTSMC_REGEN"):
        CSV.parent.mkdir(exist_ok=True)
        current.reset_index().to_csv(CSV, index=False, float_format="%.10g")
    stored = pd.read_csv(CSV).set_index("scheme")
    assert list(stored.index) == list(softsmc.SCHEME_NAMES)
    for col in COLUMNS:
        pd.testing.assert_series_equal(current[col], stored[col], rtol=RTOL, check_names=False, obj=col)
