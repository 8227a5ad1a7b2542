"""Angle accuracy on rendered videos (written with VideoWriter, read with VideoCapture)."""

import warnings

import numpy as np
import pytest

from calibration.angles import AngleSettings, ColorSettings, extract_angles
from calibration.camera import CameraModel, PlaneModel, calibrate_plane
from calibration.synth import PLANE_BOARD, PLANE_SQUARE_MM


def _angles(files, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return extract_angles(files["video"], **kw).table


def test_square_on_clean_under_half_degree(grid_yaw0):
    files, truth = grid_yaw0
    t = _angles(files, settings=AngleSettings())
    assert (t["status"] == "ok").all()
    err = t["angle_deg"].to_numpy() - truth
    assert np.max(np.abs(err)) < 0.5            # stated bound: 0.5 deg, 0-180 deg
    # video clock from CAP_PROP_POS_MSEC
    assert np.allclose(t["t_s"], np.arange(len(t)) / 30.0, atol=1e-6)


def test_flip_sign(grid_yaw0):
    files, truth = grid_yaw0
    t = _angles(files, settings=AngleSettings(flip_sign=True))
    assert np.max(np.abs(t["angle_deg"].to_numpy() + truth)) < 0.5


def test_colour_dots_square_on(grid_yaw0):
    files, truth = grid_yaw0
    cs = ColorSettings.load(files["color"])
    t = _angles(files, settings=AngleSettings(method="color", color=cs))
    assert np.max(np.abs(t["angle_deg"].to_numpy() - truth)) < 0.5


def test_oblique_35deg_needs_and_gets_correction(grid_yaw35, camera35):
    files, truth = grid_yaw35
    plane = calibrate_plane(files["plane_image"], PLANE_BOARD, PLANE_SQUARE_MM, camera35)
    raw = _angles(files, settings=AngleSettings(pose="image"))
    corrected = _angles(files, settings=AngleSettings(pose="plane"),
                        camera=camera35, plane=plane)
    pnp = _angles(files, settings=AngleSettings(pose="pnp"), camera=camera35)
    e_raw = np.abs(raw["angle_deg"].to_numpy() - truth)
    e_cor = np.abs(corrected["angle_deg"].to_numpy() - truth)
    e_pnp = np.abs(pnp["angle_deg"].to_numpy() - truth)
    assert e_raw.max() > 2.0                     # the oblique view really biases raw angles
    assert e_cor.max() < 0.5                     # stated bound: undistortion + homography
    assert e_pnp.max() < 0.75                    # stated bound: per-marker solvePnP


def test_camera_calibration_recovers_intrinsics(camera35, tmp_path):
    from calibration.synth import SynthCamera
    true = SynthCamera(yaw_deg=35.0)
    assert camera35.rms_px < 0.2
    assert camera35.matrix[0, 0] == pytest.approx(true.matrix[0, 0], rel=0.01)
    assert camera35.dist[0] == pytest.approx(true.k1, abs=0.02)
    p = camera35.save(tmp_path / "camera.json")
    again = CameraModel.load(p)
    assert np.allclose(again.matrix, camera35.matrix)


def test_plane_json_roundtrip(grid_yaw35, camera35, tmp_path):
    files, _ = grid_yaw35
    pm = calibrate_plane(files["plane_image"], PLANE_BOARD, PLANE_SQUARE_MM, camera35)
    assert pm.rms_mm < 0.1
    again = PlaneModel.load(pm.save(tmp_path / "plane.json"))
    assert np.allclose(again.homography, pm.homography) and again.undistorted


def test_hidden_marker_frames_are_nan_with_status(session, session_angles):
    import pandas as pd
    files, _ = session
    _, res = session_angles
    truth = pd.read_csv(files["truth_csv"])
    hidden = truth["tip_hidden"].to_numpy(bool)
    t = res.table
    assert hidden.sum() >= 5
    assert t.loc[hidden, "angle_deg"].isna().all()
    assert (t.loc[hidden, "status"] == "no_tip_marker").all()
    ok = ~hidden
    assert (t.loc[ok, "status"] == "ok").all()
    err = t.loc[ok, "angle_deg"].to_numpy() - truth.loc[ok, "angle_deg"].to_numpy()
    assert np.sqrt(np.mean(err ** 2)) < 0.5      # 480x360 noisy moving footage: RMS bound


def test_partial_detection_warns_with_counts(session):
    from calibration.errors import PartialDetectionWarning
    files, _ = session
    with pytest.warns(PartialDetectionWarning, match=r"frames without an angle .*no_tip_marker"):
        extract_angles(files["video"], AngleSettings())
