"""Camera intrinsics and the bending-plane homography, with their JSON files.

``camera.json`` holds the intrinsics from ``cv2.calibrateCamera`` (pixel units);
``plane.json`` holds a homography from (undistorted) image pixels to millimetres
in the bending plane, measured from a checkerboard laid in that plane.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .errors import CalibrationError
from .files import load_json, write_text

CAMERA_SCHEMA = "softsmc.calibration.camera/1"
PLANE_SCHEMA = "softsmc.calibration.plane/1"
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-9)


def parse_board(text: str) -> tuple[int, int]:
    """Parse ``"9x6"`` into inner-corner counts ``(columns, rows)``."""
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise CalibrationError(f"--board: expected COLSxROWS inner corners, e.g. 9x6, got {text!r}") from None
    if cols < 2 or rows < 2:
        raise CalibrationError(f"--board: need at least 2x2 inner corners, got {text!r}")
    return cols, rows


@dataclass(frozen=True)
class CameraModel:
    """Pinhole intrinsics with OpenCV distortion.

    Attributes
    ----------
    matrix : (3, 3) array
        Camera matrix (px).
    dist : (n,) array
        Distortion coefficients ``k1, k2, p1, p2[, k3...]`` (dimensionless).
    image_size : (int, int)
        Width, height (px) of the images it was calibrated on.
    rms_px : float
        RMS reprojection error of the calibration (px).
    n_images : int
        Number of board views used.
    """

    matrix: np.ndarray
    dist: np.ndarray
    image_size: tuple[int, int]
    rms_px: float = float("nan")
    n_images: int = 0

    def undistort_px(self, points: np.ndarray) -> np.ndarray:
        """Undistort pixel points; returns ideal pixel coordinates (same camera matrix)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 1, 2)
        out = cv2.undistortPoints(pts, self.matrix, self.dist, None, self.matrix,
                                  criteria=_UNDISTORT_CRITERIA)
        return out.reshape(-1, 2)

    def to_dict(self) -> dict:
        return {"schema": CAMERA_SCHEMA, "camera_matrix": self.matrix.tolist(),
                "dist_coeffs": self.dist.ravel().tolist(), "image_size": list(self.image_size),
                "rms_px": self.rms_px, "n_images": self.n_images}

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write ``camera.json`` atomically."""
        return write_text(path, json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> CameraModel:
        """Read ``camera.json``; raises :class:`CalibrationError` on a bad file."""
        d = load_json(path, CAMERA_SCHEMA, "camera file")
        try:
            cam = cls(matrix=np.array(d["camera_matrix"], dtype=float).reshape(3, 3),
                      dist=np.array(d["dist_coeffs"], dtype=float).ravel(),
                      image_size=tuple(int(v) for v in d["image_size"]),
                      rms_px=float(d.get("rms_px", float("nan"))),
                      n_images=int(d.get("n_images", 0)))
        except KeyError as exc:
            raise CalibrationError(f"{path}: camera file lacks the key {exc}") from None
        except (ValueError, TypeError) as exc:
            raise CalibrationError(f"{path}: malformed camera file ({exc}); expected camera_matrix 3x3, "
                                   "dist_coeffs, image_size [W, H]") from None
        # OpenCV accepts 4, 5, 8, 12 or 14 distortion coefficients; anything else fails mid-video
        if not np.isfinite(cam.matrix).all() or not np.isfinite(cam.dist).all():
            raise CalibrationError(f"{path}: camera_matrix and dist_coeffs must be finite numbers")
        if cam.dist.size not in (4, 5, 8, 12, 14):
            raise CalibrationError(f"{path}: dist_coeffs has {cam.dist.size} values; expected 4, 5, 8, 12 or 14")
        if len(cam.image_size) != 2 or min(cam.image_size) < 1:
            raise CalibrationError(f"{path}: image_size {list(cam.image_size)}; expected [W, H] in pixels")
        return cam


@dataclass(frozen=True)
class PlaneModel:
    """Homography from image pixels to the bending plane (mm).

    Attributes
    ----------
    homography : (3, 3) array
        Maps undistorted pixels (if ``undistorted``) or raw pixels to plane mm.
    undistorted : bool
        Whether image points must be undistorted with the camera model first.
    rms_mm : float
        RMS residual of the board corners mapped into the plane (mm).
    """

    homography: np.ndarray
    undistorted: bool
    rms_mm: float = float("nan")

    def to_plane(self, points_px: np.ndarray, camera: CameraModel | None) -> np.ndarray:
        """Map image points (raw px) into plane coordinates (mm)."""
        pts = np.asarray(points_px, dtype=np.float64).reshape(-1, 2)
        if self.undistorted:
            if camera is None:
                raise CalibrationError("plane.json was measured on undistorted images: "
                                       "pass --camera too")
            pts = camera.undistort_px(pts)
        return cv2.perspectiveTransform(pts.reshape(-1, 1, 2), self.homography).reshape(-1, 2)

    def to_dict(self) -> dict:
        return {"schema": PLANE_SCHEMA, "homography": self.homography.tolist(),
                "undistorted": self.undistorted, "rms_mm": self.rms_mm}

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write ``plane.json`` atomically."""
        return write_text(path, json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> PlaneModel:
        """Read ``plane.json``; raises :class:`CalibrationError` on a bad file."""
        d = load_json(path, PLANE_SCHEMA, "plane file")
        try:
            pm = cls(homography=np.array(d["homography"], dtype=float).reshape(3, 3),
                     undistorted=bool(d["undistorted"]), rms_mm=float(d.get("rms_mm", "nan")))
        except KeyError as exc:
            raise CalibrationError(f"{path}: plane file lacks the key {exc}") from None
        except (ValueError, TypeError) as exc:
            raise CalibrationError(f"{path}: malformed plane file ({exc}); expected homography 3x3 "
                                   "and undistorted true/false") from None
        if not np.isfinite(pm.homography).all():
            raise CalibrationError(f"{path}: homography must be finite numbers")
        return pm


def _read_gray(path: str | os.PathLike[str]) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise CalibrationError(f"{path}: cannot read image (missing, unreadable or not an image)")
    return img


def board_object_points(board: tuple[int, int], square_mm: float) -> np.ndarray:
    """Board corner coordinates (mm) in row-major order, z = 0, shape (N, 3)."""
    cols, rows = board
    grid = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2).astype(np.float64) * square_mm
    return np.hstack([grid, np.zeros((grid.shape[0], 1))])


def find_board(gray: np.ndarray, board: tuple[int, int]) -> np.ndarray | None:
    """Detect the inner corners of a checkerboard (px, shape (N, 2)), or None."""
    ok, corners = cv2.findChessboardCornersSB(gray, board, flags=cv2.CALIB_CB_ACCURACY)
    if not ok:
        ok, corners = cv2.findChessboardCorners(gray, board)
        if not ok:
            return None
        corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1),
                                   (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-4))
    return corners.reshape(-1, 2).astype(np.float64)


def calibrate_camera(images: Sequence[str | os.PathLike[str]], board: tuple[int, int],
                     square_mm: float, fix_k3: bool = True) -> CameraModel:
    """Intrinsics from several checkerboard views with ``cv2.calibrateCamera``.

    Raises
    ------
    CalibrationError
        If an image cannot be read, sizes differ, or fewer than 3 views show the board.
    """
    obj = board_object_points(board, square_mm).astype(np.float32)
    obj_pts, img_pts, size, skipped = [], [], None, []
    for p in images:
        gray = _read_gray(p)
        if size is None:
            size = (gray.shape[1], gray.shape[0])
        elif size != (gray.shape[1], gray.shape[0]):
            raise CalibrationError(f"{p}: image size {gray.shape[1]}x{gray.shape[0]} differs "
                                   f"from the first image ({size[0]}x{size[1]})")
        corners = find_board(gray, board)
        if corners is None:
            skipped.append(str(p))
            continue
        obj_pts.append(obj)
        img_pts.append(corners.astype(np.float32).reshape(-1, 1, 2))
    if len(img_pts) < 3:
        raise CalibrationError(f"board {board[0]}x{board[1]} found in only {len(img_pts)} of "
                               f"{len(images)} image(s); need at least 3")
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    rms, k, dist, _, _ = cv2.calibrateCamera(obj_pts, img_pts, size, None, None, flags=flags)
    return CameraModel(matrix=k, dist=dist.ravel(), image_size=size, rms_px=float(rms),
                       n_images=len(img_pts))


def calibrate_plane(image: str | os.PathLike[str], board: tuple[int, int], square_mm: float,
                    camera: CameraModel | None = None) -> PlaneModel:
    """Homography from image to bending plane from one checkerboard view in that plane.

    The plane axes are oriented so that the mapping keeps the image's handedness
    (the camera sees the plane from the front); so angles keep their sign.
    """
    corners = find_board(_read_gray(image), board)
    if corners is None:
        raise CalibrationError(f"{image}: no {board[0]}x{board[1]} checkerboard found")
    pts = camera.undistort_px(corners) if camera is not None else corners
    obj = board_object_points(board, square_mm)[:, :2]
    h, _ = cv2.findHomography(pts, obj, 0)
    if h is None:
        raise CalibrationError(f"{image}: homography estimation failed")
    # Jacobian sign of the mapping at the board centre: flip plane y if mirrored.
    c = pts.mean(axis=0)
    probe = np.array([c, c + [1.0, 0.0], c + [0.0, 1.0]])
    q = cv2.perspectiveTransform(probe.reshape(-1, 1, 2), h).reshape(-1, 2)
    if np.linalg.det(np.array([q[1] - q[0], q[2] - q[0]])) < 0:
        h = np.diag([1.0, -1.0, 1.0]) @ h
        obj = obj * [1.0, -1.0]
    mapped = cv2.perspectiveTransform(pts.reshape(-1, 1, 2), h).reshape(-1, 2)
    rms = float(np.sqrt(np.mean(np.sum((mapped - obj) ** 2, axis=1))))
    return PlaneModel(homography=h / h[2, 2], undistorted=camera is not None, rms_mm=rms)
