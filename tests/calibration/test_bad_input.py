"""Each bad input gives a CalibrationError naming the file and the problem."""

import cv2
import numpy as np
import pandas as pd
import pytest

from calibration.angles import AngleSettings, extract_angles
from calibration.errors import CalibrationError
from calibration.files import read_sensor_csv
from calibration.fit import FitSettings
from calibration.pipeline import fit_files
from calibration.sync import SyncSettings


def test_corrupt_video(tmp_path):
    p = tmp_path / "corrupt.avi"
    p.write_bytes(b"this is not a video" * 50)
    with pytest.raises(CalibrationError, match=r"corrupt\.avi: cannot open video"):
        extract_angles(p)


def test_missing_video(tmp_path):
    with pytest.raises(CalibrationError, match=r"missing\.avi: video file not found"):
        extract_angles(tmp_path / "missing.avi")


def test_zero_frame_video(tmp_path):
    p = tmp_path / "empty.avi"
    w = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (64, 48))
    w.release()
    with pytest.raises(CalibrationError, match=r"empty\.avi: (cannot open|video has zero)"):
        extract_angles(p)


def test_no_marker_in_any_frame(tmp_path):
    p = tmp_path / "blank.avi"
    w = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (160, 120))
    for i in range(5):
        w.write(np.full((120, 160, 3), 100 + i, np.uint8))
    w.release()
    with pytest.raises(CalibrationError, match=r"blank\.avi: no ArUco marker .* any of 5"):
        extract_angles(p, AngleSettings())
    with pytest.raises(CalibrationError, match=r"blank\.avi: no colour dot"):
        extract_angles(p, AngleSettings(method="color"))


def _sensor(tmp_path, df, name="sensor.csv"):
    p = tmp_path / name
    df.to_csv(p, index=False)
    return p


def test_sensor_missing_column(tmp_path):
    p = _sensor(tmp_path, pd.DataFrame({"t_s": [0, 1], "voltage": [1, 2]}))
    with pytest.raises(CalibrationError, match=r"sensor\.csv: .*missing column\(s\) volts"):
        read_sensor_csv(p)


def test_sensor_non_monotonic(tmp_path):
    p = _sensor(tmp_path, pd.DataFrame({"t_s": [0, 0.1, 0.05, 0.2], "volts": [1, 1, 1, 1]}))
    with pytest.raises(CalibrationError, match=r"sensor\.csv: .*not strictly increasing"):
        read_sensor_csv(p)


def test_sensor_nan(tmp_path):
    p = _sensor(tmp_path, pd.DataFrame({"t_s": [0, 0.1, 0.2], "volts": [1, np.nan, 1]}))
    with pytest.raises(CalibrationError, match=r"sensor\.csv: .*'volts' has 1 NaN"):
        read_sensor_csv(p)


def test_time_ranges_do_not_overlap(session, session_angles, tmp_path):
    files, _ = session
    path, _ = session_angles
    s = pd.read_csv(files["sensor"])
    s["t_s"] += 1000.0
    p = _sensor(tmp_path, s, "late.csv")
    with pytest.raises(CalibrationError, match=r"late\.csv.*do not overlap"):
        fit_files(path, p, FitSettings(), SyncSettings(method="xcorr"))
    with pytest.raises(CalibrationError, match=r"late\.csv.*do not overlap"):
        fit_files(path, p, FitSettings(), SyncSettings(method="fixed"))


def test_too_few_points_for_degree(session, session_angles, tmp_path):
    files, _ = session
    path, res = session_angles
    few = res.table.copy()
    few.loc[few.index[6:], "angle_deg"] = np.nan
    few = few.drop(columns=["led"])
    p = tmp_path / "few.csv"
    few.to_csv(p, index=False)
    with pytest.raises(CalibrationError, match=r"few\.csv.*too few points \(\d+\) for degree 7"):
        fit_files(p, files["sensor"], FitSettings(degree=7), SyncSettings(method="fixed",
                                                                          offset_s=-0.837))
