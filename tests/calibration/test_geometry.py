import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from calibration.geometry import chord_angle_deg, square_orientation, wrap_deg
from calibration.synth import Scene


@given(theta=st.floats(0.0, 200.0), phi=st.floats(-180, 180))
@settings(max_examples=60, deadline=None)
def test_chord_formula_recovers_arc_angle(theta, phi):
    sc = Scene()
    p, _ = sc.centreline(theta, np.array([0.0, sc.length_mm]))
    c, s = np.cos(np.radians(phi)), np.sin(np.radians(phi))
    rot = np.array([[c, -s], [s, c]])
    q = p @ rot.T + [3.0, -7.0]
    assert chord_angle_deg(q[0], q[1], phi) == pytest.approx(theta, abs=1e-6)


@given(angle=st.floats(-179, 179), scale=st.floats(1, 100))
@settings(max_examples=60, deadline=None)
def test_square_orientation(angle, scale):
    a = np.radians(angle)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    sq = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]]) * scale @ rot.T + 5
    got, res = square_orientation(sq)
    assert got == pytest.approx(angle, abs=1e-6)
    assert res < 1e-9


def test_wrap():
    assert wrap_deg(-100.0) == pytest.approx(260.0)
    assert wrap_deg(180.0) == pytest.approx(180.0)
