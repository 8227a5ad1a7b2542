"""Chattering, the one definition (softsmc.metrics.chattering_index): hand values, and the run form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from softsmc import SimConfig, metrics, simulate
from tests.tolerances import ALGEBRA_REL, HAND_REL


def test_chattering_index_of_a_hand_built_signal():
    # u = 0, 1, -1, -1, 2 at t = 0, 0.5, 1, 1.5, 2 s: |1| + |-2| + 0 + |3| = 6 N m over 2 s
    t = [0.0, 0.5, 1.0, 1.5, 2.0]
    u = [0.0, 1.0, -1.0, -1.0, 2.0]
    assert metrics.total_variation(u) == 6.0
    assert metrics.chattering_index(t, u) == pytest.approx(3.0, rel=HAND_REL)
    # a constant input does not chatter; a square wave of amplitude A at f Hz varies 4 A f per second
    assert metrics.chattering_index(t, [0.7] * 5) == 0.0
    ts = np.arange(0, 1.0 + 1e-12, 0.125)  # 8 half-periods of 0.125 s: f = 4 Hz
    sq = np.where(np.arange(ts.size) % 2 == 0, 0.5, -0.5)
    assert metrics.chattering_index(ts, sq) == pytest.approx(4 * 0.5 * 4, rel=HAND_REL)


def test_chattering_index_refuses_what_has_no_rate():
    assert math.isnan(metrics.chattering_index([0.0], [1.0]))
    assert math.isnan(metrics.chattering_index([1.0, 1.0], [0.0, 1.0]))
    with pytest.raises(ValueError, match="shapes differ"):
        metrics.chattering_index([0.0, 1.0], [0.0])


def test_run_chattering_is_chattering_index_of_every_step():
    # recorded at every step (decimation 1), the samples are the loop's inputs: the full-rate sum of the
    # loop and the definition on the samples agree to rounding (summation order differs)
    r = simulate("sto-lsm", config=SimConfig(T=0.5, decimation=1))
    df = r.to_pandas()
    full = metrics.run_chattering(r.stats, 1e-4)
    assert full == pytest.approx(metrics.chattering_index(df["t"], df["u"]), rel=ALGEBRA_REL)
    # and decimation hides most of the STO's switching: the definition on 1 kHz samples is far below
    d = simulate("sto-lsm", config=SimConfig(T=0.5)).to_pandas()
    assert metrics.chattering_index(d["t"], d["u"]) < 0.5 * full
