"""Clock offset recovery and recovery of the known voltage law."""

import warnings

import numpy as np
import pytest

from calibration.fit import FitSettings, fit_voltage_to_angle
from calibration.model import VoltageToAngle
from calibration.pipeline import fit_files
from calibration.sync import SyncSettings, sync_clocks


def test_xcorr_recovers_offset(session, session_angles):
    files, st = session
    path, _ = session_angles
    run = fit_files(path, files["sensor"], FitSettings(), SyncSettings(method="xcorr"))
    assert run.sync.method == "xcorr"
    assert abs(run.sync.offset_s - st.offset_s) < 0.015     # stated bound: 15 ms


def test_led_recovers_offset(session, session_angles):
    files, st = session
    path, _ = session_angles
    run = fit_files(path, files["sensor"], FitSettings())   # auto -> led (both have led)
    assert run.sync.method == "led" and run.sync.n_edges >= 6
    assert abs(run.sync.offset_s - st.offset_s) < 0.015     # stated bound: 15 ms


def test_fit_recovers_known_law(session, session_angles, tmp_path):
    files, st = session
    path, _ = session_angles
    run = fit_files(path, files["sensor"], FitSettings(branches=True),
                    SyncSettings(method="xcorr"))
    m = run.fit.model
    law = st.law
    vv = np.linspace(*m.valid_volts, 200)
    mid = m(vv) - law.inverse(vv)
    assert np.sqrt(np.mean(mid ** 2)) < 1.0                  # single curve vs law midline
    for b in ("inflate", "deflate"):
        vb = np.linspace(*m.stats[f"{b}_volts"], 200)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            e = m(vb, branch=b) - law.branch(vb, b)
        assert np.sqrt(np.mean(e ** 2)) < 1.0                # each branch vs true branch
    assert m.stats["hysteresis_width_deg"] == pytest.approx(law.hysteresis_deg, abs=1.0)
    assert m.stats["rmse_deg"] < 1.0
    assert m.valid_volts[0] == pytest.approx(law.volts(0.0), abs=0.02)
    assert m.valid_volts[1] == pytest.approx(law.volts(180.0 - 1.5), abs=0.02)
    # json round trip, and the loaded function equals the fitted one
    again = VoltageToAngle.load(m.save(tmp_path / "calibration.json"))
    assert again.schema_version == 1 and again.kind == "branches"
    assert np.allclose(again(vv), m(vv))


def test_drift_recovered_on_long_signal():
    from calibration.accuracy import drift_recovery
    r = drift_recovery(seed=4, drift_ppm=150.0, duration=240.0)
    assert abs(r["offset_error_ms"]) < 20.0
    assert abs(r["drift_error_ppm"]) < 30.0


def test_cv_picks_true_degree_on_noisy_cubic():
    rng = np.random.default_rng(0)
    t = np.arange(600) / 30.0
    v = 1.0 + 1.5 * (0.5 - 0.5 * np.cos(t))
    x = (v - 1.75) / 0.75
    angle = 90 + 60 * x + 15 * x ** 2 - 10 * x ** 3 + rng.normal(0, 0.3, t.size)
    res = fit_voltage_to_angle(t, v, angle, FitSettings(max_degree=8))
    assert res.model.degree == 3
    assert res.model.stats["rmse_deg"] == pytest.approx(0.3, abs=0.05)


def test_xcorr_on_signals_with_gaps():
    rng = np.random.default_rng(1)
    t_cam = np.arange(0, 20, 1 / 30)
    ang = 90 * (1 - np.cos(2 * np.pi * t_cam / 7.0)) + 20 * np.sin(2 * np.pi * t_cam / 2.3)
    ang[rng.random(t_cam.size) < 0.1] = np.nan
    ts = np.arange(0, 22, 0.01)
    tc = 1.234 + ts
    v = 1 + 0.005 * (90 * (1 - np.cos(2 * np.pi * tc / 7.0)) + 20 * np.sin(2 * np.pi * tc / 2.3))
    r = sync_clocks(t_cam, ang, ts, -v)          # voltage falling with angle works too
    assert r.offset_s == pytest.approx(1.234, abs=0.005)
