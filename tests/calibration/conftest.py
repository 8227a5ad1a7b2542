"""Fixtures: small synthetic sessions rendered to real video files in tmp dirs."""

from __future__ import annotations

import glob
import warnings

import numpy as np
import pytest

from calibration.camera import calibrate_camera
from calibration.synth import INTRINSICS_BOARD, INTRINSICS_SQUARE_MM, SynthCamera, SynthSettings, synthesize

GRID = tuple(float(a) for a in range(0, 181, 20))


def grid_settings(yaw: float, k1: float = -0.25, clean: bool = True, size=(640, 480),
                  calib_images: int = 0) -> SynthSettings:
    spec = "list:" + ",".join(f"{a:g}" for a in GRID)
    return SynthSettings(profile=spec, duration_s=len(GRID) / 30.0,
                         camera=SynthCamera(width=size[0], height=size[1], yaw_deg=yaw,
                                            k1=k1, k2=0.06 if k1 else 0.0),
                         noise=0.0 if clean else 2.0, blur_px=0.5 if clean else 0.8,
                         lighting=0.0 if clean else 0.12, calib_images=calib_images, seed=5)


@pytest.fixture(scope="session")
def grid_yaw0(tmp_path_factory):
    """Static angle grid, camera square on, no lens distortion."""
    d = tmp_path_factory.mktemp("grid0")
    return synthesize(d, grid_settings(0.0, k1=0.0), progress=False), np.array(GRID)


@pytest.fixture(scope="session")
def grid_yaw35(tmp_path_factory):
    """Static angle grid, camera yawed 35 deg, barrel distortion, with board images."""
    d = tmp_path_factory.mktemp("grid35")
    return synthesize(d, grid_settings(35.0, calib_images=8), progress=False), np.array(GRID)


@pytest.fixture(scope="session")
def camera35(grid_yaw35):
    files, _ = grid_yaw35
    imgs = sorted(glob.glob(str(files["video"].parent / "calib" / "board_*.png")))
    return calibrate_camera(imgs, INTRINSICS_BOARD, INTRINSICS_SQUARE_MM)


@pytest.fixture(scope="session")
def session(tmp_path_factory):
    """A 12 s staircase session 0-180 deg with LED, 3 deg hysteresis, 4 % hidden tip frames."""
    d = tmp_path_factory.mktemp("session")
    st = SynthSettings(duration_s=12.0, camera=SynthCamera(width=480, height=360, k1=0.0,
                                                           k2=0.0),
                       offset_s=-0.837, led=True, hide_fraction=0.04, seed=21)
    files = synthesize(d, st, progress=False)
    return files, st


@pytest.fixture(scope="session")
def session_angles(session):
    """Angles CSV of the session (ArUco, image pose, LED column)."""
    import json

    from calibration.angles import AngleSettings, extract_angles
    from calibration.files import write_csv
    files, _ = session
    roi = json.loads(files["truth_json"].read_text())["led_roi"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = extract_angles(files["video"], AngleSettings(led_roi=tuple(roi)))
    path = files["video"].parent / "angles.csv"
    write_csv(path, res.table)
    return path, res
