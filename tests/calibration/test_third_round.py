"""Issue 26 (third bad-input round): silent wrong results and misleading wordings of ``calibration``.

K07: a sync found on a small part of the log; K13/X06: a sensor log in millivolts, and a calibration
built from one; K46: an LED region outside the frame; K15: "milliseconds?" asked of a merely short log;
K36: the wording of a synthetic session too long to write.
The session is the synthetic 12 s one of ``conftest.py`` (real video, real CSV files).
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pandas as pd
import pytest

from calibration.angles import AngleSettings, extract_angles
from calibration.errors import CalibrationError, GateError
from calibration.files import read_angles_csv, read_sensor_csv
from calibration.fit import FitSettings
from calibration.model import VoltageToAngle
from calibration.pipeline import fit_tables
from calibration.sync import SyncSettings


def _tables(session, session_angles):
    files, st = session
    return read_angles_csv(session_angles[0]), read_sensor_csv(files["sensor"]), st


def test_a_sync_on_a_tenth_of_the_log_is_refused_with_its_overlap(session, session_angles):
    """K07: 10 % of the video matched some stretch of the log (-11.69 s against a true -0.84 s), gates passing."""
    angles, sensor, st = _tables(session, session_angles)
    full = fit_tables(angles, sensor, FitSettings(), SyncSettings(method="xcorr"))
    assert full.sync.offset_s == pytest.approx(st.offset_s, abs=0.02)
    assert full.sync.overlap > 0.8 and full.fit.model.sync["overlap"] == full.sync.overlap
    cut = angles.iloc[: len(angles) // 10]
    with pytest.raises(GateError, match=r"uses only \d+% of the sensor log") as err:
        fit_tables(cut, sensor, FitSettings(), SyncSettings(method="xcorr"))
    assert err.value.gate == "sync_overlap" and "at least 25%" in str(err.value)
    with warnings.catch_warnings():  # forced: written, and flagged with its overlap
        warnings.simplefilter("ignore")
        forced = fit_tables(cut, sensor, FitSettings(), SyncSettings(method="xcorr"), force=True)
    assert forced.fit.model.gates["failed"] == ["sync_overlap"] and forced.sync.overlap < 0.25


def test_the_led_sync_is_held_to_the_same_overlap(session, session_angles):
    angles, sensor, _ = _tables(session, session_angles)
    with pytest.raises(GateError, match="uses only") as err:
        fit_tables(angles.iloc[: len(angles) // 5], sensor, FitSettings(), SyncSettings(method="led"))
    assert err.value.gate == "sync_overlap"


def test_a_sensor_log_in_millivolts_is_refused(tmp_path):
    """K13: 'valid range 1017.9-2374.9 V' was accepted."""
    p = tmp_path / "sensor_mv.csv"
    pd.DataFrame({"t_s": np.arange(100) * 0.01, "volts": np.linspace(1017.9, 2374.9, 100)}).to_csv(p, index=False)
    with pytest.raises(CalibrationError, match=r"sensor_mv\.csv: column 'volts' spans 1017\.9 to 2374\.9.*millivolts"):
        read_sensor_csv(p)


def test_a_calibration_built_from_millivolts_is_refused_when_loaded(session, session_angles, tmp_path):
    """X06: it stopped the experiment at t = 0 instead of being refused."""
    angles, sensor, _ = _tables(session, session_angles)
    run = fit_tables(angles, sensor, FitSettings(), SyncSettings(method="xcorr"))
    good = tmp_path / "calibration.json"
    run.fit.model.save(good)
    assert VoltageToAngle.load(good).valid_volts == run.fit.model.valid_volts
    d = json.loads(good.read_text())
    d["valid_volts"] = [1017.9, 2374.9]
    bad = tmp_path / "calibration_mv.json"
    bad.write_text(json.dumps(d))
    with pytest.raises(CalibrationError, match=r"calibration_mv\.json: valid_volts 1017\.9-2374\.9 is not a range"):
        VoltageToAngle.load(bad)


def test_an_led_region_outside_the_frame_is_refused(session):
    """K46: the led column was all zeros, with only numpy's 'All-NaN slice' warning."""
    files, _ = session  # 480 x 360 frames
    for roi, words in (((500, 10, 8, 8), "lies wholly outside the 480x360"), ((470, 10, 20, 8), "reaches outside")):
        with pytest.raises(CalibrationError, match=words):
            extract_angles(files["video"], AngleSettings(led_roi=roi))


def test_an_led_region_that_never_changes_is_warned_about(tmp_path):
    import cv2

    p = tmp_path / "still.avi"  # a grey video: the region never lights up (nor is any marker found)
    w = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (160, 120))
    for _ in range(5):
        w.write(np.full((120, 160, 3), 100, np.uint8))
    w.release()
    with pytest.warns(UserWarning, match="never changed brightness"), pytest.raises(CalibrationError, match="no"):
        extract_angles(p, AngleSettings(led_roi=(0, 0, 4, 4)))


@pytest.mark.parametrize("t_scale, step, words", [
    (1000.0, None, "milliseconds?"),          # a log in ms: 1000x the span, 10 ms steps read as 10 s
    (None, 0.01, "cut short"),                # a log of 0.2 s against 12 s of video: short, not ms
])
def test_the_time_unit_gate_names_the_likely_cause(session, session_angles, t_scale, step, words):
    """K15."""
    angles, sensor, _ = _tables(session, session_angles)
    if t_scale is not None:
        sensor = sensor.assign(t_s=sensor["t_s"] * t_scale)
    else:
        sensor = sensor.iloc[:20]
    with pytest.raises(GateError) as err:
        fit_tables(angles, sensor, FitSettings(), SyncSettings(method="xcorr"))
    assert err.value.gate == "time_unit" and words in str(err.value)
    if words != "milliseconds?":
        assert "milliseconds" not in str(err.value)


def test_a_too_long_synthetic_session_names_both_options_with_their_units():
    """K36: the refusal reads "--duration 1e+09 s at --fps 30 makes 3e+10 frames", each option beside its
    own value and unit (it once read "--duration x --fps 3e10")."""
    from calibration.synth import SynthSettings

    with pytest.raises(CalibrationError) as err:
        SynthSettings(duration_s=1e9, fps=30.0)
    msg = str(err.value)
    assert "--duration 1e+09 s at --fps 30 makes 3e+10 frames" in msg and "at most 1e6 frames" in msg
    SynthSettings(duration_s=3e4, fps=30.0)  # 9e5 frames, under the bound: accepted
