"""Metrics of Table 2 against hand-derived values: RMSE (37), reaching time (A6), the jump
quantile, and the continuity / singularity indicators of A7."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from softsmc import SimConfig, core, metrics, simulate
from tests.tolerances import HAND_ABS, HAND_REL, ULP_REL


def test_rmse_37_hand_values():
    assert metrics.rmse([0.0, 0.0, 0.0], [1.0, -1.0, 1.0]) == 1.0
    assert metrics.rmse([1.0, 2.0], [1.0, 4.0]) == pytest.approx(math.sqrt(2.0), rel=HAND_REL)  # sqrt((0 + 4) / 2)
    assert metrics.rmse([3.0], [3.0]) == 0.0
    assert math.isnan(metrics.rmse([], []))
    with pytest.raises(ValueError, match="shapes differ"):
        metrics.rmse([1.0, 2.0], [1.0])


def test_tracking_rmse_is_37_in_degrees():
    import pandas as pd

    df = pd.DataFrame({"qd": [0.0, 0.0], "q": [0.01, -0.03], "qd_dot": [1.0, 1.0], "qdot": [1.0, 1.2]})
    ra, rv = metrics.tracking_rmse(df)
    assert ra == pytest.approx(math.degrees(math.sqrt((1e-4 + 9e-4) / 2)), rel=HAND_REL)
    assert rv == pytest.approx(math.degrees(math.sqrt(0.04 / 2)), rel=HAND_REL)


def test_reaching_time_A6_hand_values():
    t = [0.0, 1.0, 2.0, 3.0, 4.0]
    # relative: bound 0.05 * |s(0)| = 0.05; outside at samples 0, 1, 3 -> reached for good at t[4]
    assert metrics.reaching_time(t, [1.0, 0.5, 0.01, 0.2, 0.01], 0.05) == 4.0
    # absolute: bound 0.3 -> last outside sample is 1 -> t[2]
    assert metrics.reaching_time(t, [1.0, 0.5, 0.01, 0.2, 0.01], 0.3, mode="absolute") == 2.0
    # the sign does not matter; the bound is inclusive
    assert metrics.reaching_time(t, [-2.0, 0.1, -0.1, 0.1, -0.1], 0.05) == 1.0
    # never reached for good: NaN; every sample inside: the first time
    assert math.isnan(metrics.reaching_time(t, [1.0, 0.0, 0.0, 0.0, 0.5], 0.05))
    assert metrics.reaching_time(t, [0.0, 0.0, 0.0, 0.0, 0.0], 0.05) == 0.0  # s(0) = 0: bound = tol
    # NaN counts as outside
    assert metrics.reaching_time(t, [1.0, 0.0, np.nan, 0.0, 0.0], 0.05) == 3.0
    assert math.isnan(metrics.reaching_time([], [], 0.05))
    with pytest.raises(ValueError, match="tol"):
        metrics.reaching_time(t, t, 0.0)


def test_reaching_time_zero_crossing_A6_hand_values():
    t = [0.0, 1.0, 2.0, 3.0, 4.0]
    zc = "zero-crossing"
    # s(0) > 0: the first sample below 0 (sample 3), not a sample that only comes near 0
    assert metrics.reaching_time(t, [1.0, 0.5, 1e-300, -0.2, 0.3], 0.05, mode=zc) == 3.0
    # s(0) < 0: the first sample above 0; a sample exactly at 0 counts (sample 2)
    assert metrics.reaching_time(t, [-1.0, -0.5, 0.0, 0.2, -0.3], 0.05, mode=zc) == 2.0
    assert metrics.reaching_time(t, [-1.0, -0.5, -0.1, 0.2, 0.3], 0.05, mode=zc) == 3.0
    # s(0) = 0 (also -0.0): reached at t_0; never crossed: NaN
    assert metrics.reaching_time(t, [0.0, 1.0, 2.0, 3.0, 4.0], 0.05, mode=zc) == 0.0
    assert metrics.reaching_time([5.0, 6.0], [-0.0, 1.0], 0.05, mode=zc) == 5.0
    assert math.isnan(metrics.reaching_time(t, [1.0, 0.5, 0.1, 0.2, 1e-9], 0.05, mode=zc))
    # a NaN sample is no crossing; the band tolerance plays no part (any tol > 0 is accepted)
    assert metrics.reaching_time(t, [1.0, np.nan, np.nan, -1.0, 1.0], 1e9, mode=zc) == 3.0
    assert metrics.zero_crossing_time(t, [1.0, np.nan, np.nan, -1.0, 1.0]) == 3.0
    assert math.isnan(metrics.zero_crossing_time([], []))
    with pytest.raises(ValueError, match="mode = 'zero' must be one of"):
        metrics.reaching_time(t, t, 0.05, mode="zero")


def test_chattering_index_hand_value():
    assert metrics.chattering_index([0.0, 1.0, 2.0], [0.0, 1.0, -1.0]) == 1.5  # (1 + 2) / 2 s
    assert math.isnan(metrics.chattering_index([0.0], [1.0]))


def test_jump_histogram_bin_edges_hand_values():
    # bin k = 16 (e - HIST_E_LO) + floor(16 (2 m - 1)); upper edge (1/2 + (sub + 1)/32) 2^(octave + HIST_E_LO)
    assert core.hist_upper_edge(0) == pytest.approx((0.5 + 1 / 32) * 2.0**-60, rel=HAND_REL)
    k = (0 - core.HIST_E_LO) * core.HIST_SUB  # first bin of the octave [0.5, 1) * 2^0
    assert core.hist_upper_edge(k) == pytest.approx(0.5 + 1 / 32, rel=HAND_REL)
    assert core.hist_upper_edge(k + 15) == pytest.approx(1.0, rel=HAND_REL)


def test_jump_quantile_hand_values():
    h = np.zeros(core.HIST_BINS, dtype=np.int64)
    k = (0 - core.HIST_E_LO) * core.HIST_SUB
    h[k + 3] = 3  # three jumps in [0.5 + 3/32, 0.5 + 4/32)
    h[k + 20] = 1  # one in the next octave, bin 4: [1 + 8/32, 1 + 10/32)
    assert metrics.jump_quantile(h, 0.5) == pytest.approx(0.5 + 4 / 32, rel=HAND_REL)
    assert metrics.jump_quantile(h, 0.75) == pytest.approx(0.5 + 4 / 32, rel=HAND_REL)  # 3 of 4 samples
    assert metrics.jump_quantile(h, 0.76) == pytest.approx(2 * (0.5 + 5 / 32), rel=HAND_REL)
    assert math.isnan(metrics.jump_quantile(np.zeros(10), 0.5))
    with pytest.raises(ValueError, match="q = 1.5"):
        metrics.jump_quantile(h, 1.5)


def _frexp_bin(du: float) -> int:
    """The bin as the histogram's definition states it (HIST_E_LO), through frexp."""
    mant, ex = math.frexp(du)
    b = (ex - core.HIST_E_LO) * core.HIST_SUB + int((2.0 * mant - 1.0) * core.HIST_SUB)
    return min(max(b, 0), core.HIST_BINS - 1)


@given(st.floats(1e-12, 1e6))
def test_every_jump_lies_in_its_bin(du):
    """The loop's bin (read off the bits) puts du strictly below its bin's upper edge and at or above the one
    before, and is the bin of the definition through frexp."""
    b = core.hist_bin(du)
    assert b == _frexp_bin(du)
    if b == core.HIST_BINS - 1:  # the last bin also holds everything above the top octave, 2^19 N m and up
        assert du >= core.hist_upper_edge(b - 1)
    else:
        assert core.hist_upper_edge(b - 1) <= du * (1 + ULP_REL) and du < core.hist_upper_edge(b)


def test_bit_bin_is_the_frexp_bin_at_the_edges():
    """Powers of two, the doubles either side of every sub-bin edge, the clamped ends, subnormals, the largest."""
    vals = [5e-324, 2.2250738585072014e-308, 2.0**-61, 2.0**-60, 2.0**-59, 1e-300, 2.0**19, 2.0**20, 2.0**21,
            1.7976931348623157e308]
    for e in range(-62, 22, 3):
        for sub in range(16):
            edge = (0.5 + sub / 32) * 2.0 ** (e + 1)
            vals += [np.nextafter(edge, 0.0), edge, np.nextafter(edge, np.inf)]
    for du in vals:
        assert core.hist_bin(float(du)) == _frexp_bin(float(du)), du


def test_jump_quantile_of_a_run_is_the_true_quantile_to_one_bin():
    r = simulate("proposed", config=SimConfig(T=0.5, decimation=1))
    du = np.abs(np.diff(r["u"]))
    for q in (0.5, 0.9, 0.999):
        true = np.quantile(du, q, method="inverted_cdf")
        edge = metrics.jump_quantile(r.du_hist, q)
        assert true < edge <= true * (1 + 1 / 16), q  # a bin spans at most 1/16 of an octave
    assert r.du_hist.sum() == du.size
    assert r.stats["max_du"] == du.max()


def test_refinement_slope_hand_values():
    dts = [1e-3, 1e-4, 1e-5]
    assert metrics.refinement_slope(dts, [2e-3, 2e-4, 2e-5]) == pytest.approx(1.0, rel=HAND_REL)
    assert metrics.refinement_slope(dts, [5.0, 5.0, 5.0]) == pytest.approx(0.0, abs=HAND_ABS)
    assert metrics.refinement_slope(dts, [1.0, 10.0 ** 0.5, 10.0]) == pytest.approx(-0.5, rel=HAND_REL)
    assert math.isnan(metrics.refinement_slope(dts, [1.0, 0.0, 1.0]))
    assert math.isnan(metrics.refinement_slope(dts, [1.0, np.nan, 1.0]))
    assert math.isnan(metrics.refinement_slope([1e-3], [1.0]))


def test_continuity_A7_hand_values():
    dts = [1e-3, 1e-4, 1e-5]
    assert metrics.continuity(dts, [3e-3, 3e-4, 3e-5]) == (True, pytest.approx(1.0))  # jump ~ dt
    cont, slope = metrics.continuity(dts, [0.2, 0.2, 0.2])  # a discontinuous law's jump stays
    assert not cont and slope == pytest.approx(0.0, abs=HAND_ABS)
    assert metrics.continuity(dts, [1.0, 10**-0.4, 10**-0.8])[0] is False  # slope 0.4 < 0.5
    assert metrics.continuity(dts, [1.0, 10**-0.4, 10**-0.8], threshold=0.3)[0] is True


def test_singularity_A7_hand_values():
    dts = [1e-3, 1e-4, 1e-5]
    assert metrics.singularity(dts, [1.0, 10**0.5, 10.0]) == (True, pytest.approx(-0.5))  # peaks grow
    assert metrics.singularity(dts, [1.0, 1.0, 1.0]) == (False, pytest.approx(0.0, abs=HAND_ABS))
    assert metrics.singularity(dts, [1.0, 1.0, 1.0], zero_base_events=[0, 0, 2])[0] is True
    assert metrics.singularity(dts, [1.0, 1.0, 1.0], min_base=[1e-3, 1e-7, np.nan])[0] is True
    assert metrics.singularity(dts, [1.0, 1.0, 1.0], min_base=[1e-3, 1e-5, np.inf])[0] is False
    assert metrics.singularity(dts, [1.0, 1.0, 1.0], min_base=1e-5, base_threshold=1e-4)[0] is True
