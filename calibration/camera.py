"""Camera intrinsics and the bending-plane homography, with their JSON files.

``camera.json`` holds the intrinsics from ``cv2.calibrateCamera`` (pixel units), the target
used and every view's RMS reprojection error; ``plane.json`` holds a homography from
(undistorted) image pixels to millimetres in the bending plane, measured from a board laid
in that plane. Any target of :mod:`calibration.targets` serves for both.

Calibration (:func:`calibrate_camera`) follows OpenCV's ``samples/cpp/calibration.cpp``:
flags ``CALIB_FIX_K3 | CALIB_USE_LU`` (``fix_k3=False`` frees k3). **Outlier views**: after
a first calibration, a view whose RMS reprojection error exceeds ``outlier_factor`` times
the median of the views' errors *and* :data:`OUTLIER_FLOOR_PX` is dropped (with a warning
naming it and its error) and the camera is calibrated again once on the rest; at least 3
views must remain. ``outlier_factor = 0`` keeps every view.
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
from .targets import Detection, Target, not_found_hint

CAMERA_SCHEMA = "softsmc.calibration.camera/1"
PLANE_SCHEMA = "softsmc.calibration.plane/1"
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-9)
#: default outlier rule: a view is dropped above this many times the median view error ...
OUTLIER_FACTOR = 3.0
#: ... and above this absolute error (px), so that uniformly tiny errors never drop a view
OUTLIER_FLOOR_PX = 0.5


@dataclass(frozen=True)
class ViewError:
    """One image given to :func:`calibrate_camera`.

    Attributes
    ----------
    image : str
        The image path as given.
    rms_px : float
        RMS reprojection error of its points (px) under the final camera; NaN when the
        target was not found.
    n_points : int
        Points detected (0 when not found).
    status : str
        ``used``, ``dropped`` (outlier; ``rms_px`` is then its error under the first
        calibration) or ``not_found``.
    """

    image: str
    rms_px: float
    n_points: int
    status: str

    def to_dict(self) -> dict:
        return {"image": self.image, "rms_px": None if not np.isfinite(self.rms_px) else self.rms_px,
                "n_points": self.n_points, "status": self.status}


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
        RMS reprojection error of the calibration over the views used (px).
    n_images : int
        Number of board views used.
    target : dict or None
        The target (:meth:`calibration.targets.Target.to_dict`), when known.
    views : tuple of ViewError
        Every image given, with its RMS reprojection error (px) and status.
    flags : int
        The ``cv2.calibrateCamera`` flags used.
    outlier_factor : float
        The outlier rule's factor (0: no view dropped).
    """

    matrix: np.ndarray
    dist: np.ndarray
    image_size: tuple[int, int]
    rms_px: float = float("nan")
    n_images: int = 0
    target: dict | None = None
    views: tuple[ViewError, ...] = ()
    flags: int = 0
    outlier_factor: float = OUTLIER_FACTOR

    def undistort_px(self, points: np.ndarray) -> np.ndarray:
        """Undistort pixel points; returns ideal pixel coordinates (same camera matrix)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 1, 2)
        out = cv2.undistortPoints(pts, self.matrix, self.dist, None, self.matrix,
                                  criteria=_UNDISTORT_CRITERIA)
        return out.reshape(-1, 2)

    def to_dict(self) -> dict:
        d = {"schema": CAMERA_SCHEMA, "camera_matrix": self.matrix.tolist(),
             "dist_coeffs": self.dist.ravel().tolist(), "image_size": list(self.image_size),
             "rms_px": self.rms_px, "n_images": self.n_images}
        if self.target is not None:
            d["target"] = self.target
        if self.views:
            d["flags"] = self.flags
            d["outlier_factor"] = self.outlier_factor
            d["outlier_rule"] = (f"a view is dropped when its RMS error exceeds {OUTLIER_FLOOR_PX} px and "
                                 f"{self.outlier_factor:g} x the median view error (0: never); the camera is "
                                 "calibrated again once on the rest")
            d["views"] = [v.to_dict() for v in self.views]
        return d

    def to_pandas(self):
        """The views as a DataFrame: ``image, rms_px, n_points, status``."""
        import pandas as pd
        return pd.DataFrame([{"image": v.image, "rms_px": v.rms_px, "n_points": v.n_points,
                              "status": v.status} for v in self.views],
                            columns=["image", "rms_px", "n_points", "status"])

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
                      n_images=int(d.get("n_images", 0)),
                      target=d.get("target") if isinstance(d.get("target"), dict) else None,
                      flags=int(d.get("flags", 0)),
                      outlier_factor=float(d.get("outlier_factor", OUTLIER_FACTOR)),
                      views=tuple(ViewError(str(v["image"]), float("nan") if v.get("rms_px") is None
                                            else float(v["rms_px"]), int(v.get("n_points", 0)),
                                            str(v.get("status", "used")))
                                  for v in d.get("views", [])))
        except KeyError as exc:
            raise CalibrationError(f"{path}: camera file lacks the key {exc}") from None
        except (ValueError, TypeError, AttributeError) as exc:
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
        RMS residual of the board points mapped into the plane (mm).
    target : dict or None
        The target (:meth:`calibration.targets.Target.to_dict`), when known.
    n_points : int
        Board points the homography was fitted to.
    """

    homography: np.ndarray
    undistorted: bool
    rms_mm: float = float("nan")
    target: dict | None = None
    n_points: int = 0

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
        d = {"schema": PLANE_SCHEMA, "homography": self.homography.tolist(),
             "undistorted": self.undistorted, "rms_mm": self.rms_mm}
        if self.target is not None:
            d.update(target=self.target, n_points=self.n_points)
        return d

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write ``plane.json`` atomically."""
        return write_text(path, json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> PlaneModel:
        """Read ``plane.json``; raises :class:`CalibrationError` on a bad file."""
        d = load_json(path, PLANE_SCHEMA, "plane file")
        try:
            pm = cls(homography=np.array(d["homography"], dtype=float).reshape(3, 3),
                     undistorted=bool(d["undistorted"]), rms_mm=float(d.get("rms_mm", "nan")),
                     target=d.get("target") if isinstance(d.get("target"), dict) else None,
                     n_points=int(d.get("n_points", 0)))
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


def find_board(gray: np.ndarray, board: tuple[int, int]) -> np.ndarray | None:
    """Detect the inner corners of a checkerboard (px, shape (N, 2)), or None."""
    return Target("chessboard", tuple(board), 1.0)._chessboard(gray)


def _as_target(board: tuple[int, int] | Target, square_mm: float | None) -> Target:
    if isinstance(board, Target):
        return board
    if square_mm is None:
        raise TypeError("square_mm is required with a (cols, rows) board")
    return Target("chessboard", tuple(board), float(square_mm))


def view_errors(obj: list[np.ndarray], img: list[np.ndarray], rvecs, tvecs, k: np.ndarray,
                dist: np.ndarray) -> np.ndarray:
    """RMS reprojection error of each view (px): sqrt(mean |x_i - proj(X_i)|^2) over its points."""
    out = []
    for o, i, r, t in zip(obj, img, rvecs, tvecs, strict=True):
        proj, _ = cv2.projectPoints(o.astype(np.float64), r, t, k, dist)
        out.append(float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - i.reshape(-1, 2)) ** 2, axis=1)))))
    return np.array(out)


def outlier_views(errors: np.ndarray, factor: float = OUTLIER_FACTOR) -> np.ndarray:
    """Boolean mask of the views to drop: error > factor x median and > OUTLIER_FLOOR_PX (factor 0: none)."""
    errors = np.asarray(errors, dtype=float)
    if factor <= 0 or errors.size == 0:
        return np.zeros(errors.shape, dtype=bool)
    return (errors > factor * float(np.median(errors))) & (errors > OUTLIER_FLOOR_PX)


def calibrate_camera(images: Sequence[str | os.PathLike[str]], board: tuple[int, int] | Target,
                     square_mm: float | None = None, fix_k3: bool = True,
                     outlier_factor: float = OUTLIER_FACTOR) -> CameraModel:
    """Intrinsics from several views of a target with ``cv2.calibrateCamera``.

    ``board`` is a :class:`~calibration.targets.Target` or, for a chessboard, its inner
    corners ``(cols, rows)`` with ``square_mm``. Flags ``CALIB_FIX_K3 | CALIB_USE_LU`` as in
    OpenCV's calibration sample (``fix_k3=False``: ``CALIB_USE_LU`` only). Outlier views are
    dropped by :func:`outlier_views` (warning naming each) and the camera calibrated again.

    Raises
    ------
    CalibrationError
        If an image cannot be read, sizes differ, the target is in no image (with a hint
        on what to check), or fewer than 3 views show it.
    """
    import warnings

    target = _as_target(board, square_mm)
    found: list[tuple[str, Detection]] = []
    views: dict[str, ViewError] = {}
    size = None
    for p in images:
        gray = _read_gray(p)
        if size is None:
            size = (gray.shape[1], gray.shape[0])
        elif size != (gray.shape[1], gray.shape[0]):
            raise CalibrationError(f"{p}: image size {gray.shape[1]}x{gray.shape[0]} differs "
                                   f"from the first image ({size[0]}x{size[1]})")
        det = target.detect(gray)
        if det is None:
            views[str(p)] = ViewError(str(p), float("nan"), 0, "not_found")
        else:
            found.append((str(p), det))
    if not found:
        raise CalibrationError(f"{target.describe()} not found in any of the {len(images)} image(s) "
                               f"(first: {images[0]}); {not_found_hint(target)}")
    if len(found) < 3:
        raise CalibrationError(f"{target.describe()} found in only {len(found)} of "
                               f"{len(images)} image(s); need at least 3")
    flags = (cv2.CALIB_FIX_K3 if fix_k3 else 0) | cv2.CALIB_USE_LU

    def run(dets):
        obj = [d.object_mm.astype(np.float32) for _, d in dets]
        img = [d.image_px.astype(np.float32).reshape(-1, 1, 2) for _, d in dets]
        rms, k, dist, rv, tv = cv2.calibrateCamera(obj, img, size, None, None, flags=flags)
        return float(rms), k, dist.ravel(), view_errors(obj, img, rv, tv, k, dist)

    rms, k, dist, err = run(found)
    drop = outlier_views(err, outlier_factor)
    if drop.any() and int((~drop).sum()) >= 3:
        med = float(np.median(err))
        for (name, det), e in zip([f for f, d in zip(found, drop, strict=True) if d], err[drop], strict=True):
            views[name] = ViewError(name, float(e), det.n_points, "dropped")
            warnings.warn(f"{name}: view dropped as an outlier (RMS reprojection {e:.3f} px > "
                          f"{outlier_factor:g} x median {med:.3f} px and > {OUTLIER_FLOOR_PX} px)", stacklevel=2)
        found = [f for f, d in zip(found, drop, strict=True) if not d]
        rms, k, dist, err = run(found)
    elif drop.any():
        warnings.warn(f"{int(drop.sum())} view(s) exceed the outlier rule but only {int((~drop).sum())} "
                      "would remain; all kept", stacklevel=2)
    for (name, det), e in zip(found, err, strict=True):
        views[name] = ViewError(name, float(e), det.n_points, "used")
    ordered = tuple(views[str(p)] for p in images if str(p) in views)
    return CameraModel(matrix=k, dist=dist, image_size=size, rms_px=rms, n_images=len(found),
                       target=target.to_dict(), views=ordered, flags=int(flags),
                       outlier_factor=float(outlier_factor))


def calibrate_plane(image: str | os.PathLike[str], board: tuple[int, int] | Target,
                    square_mm: float | None = None, camera: CameraModel | None = None) -> PlaneModel:
    """Homography from image to bending plane from one view of a target lying in that plane.

    The plane axes are oriented so that the mapping keeps the image's handedness
    (the camera sees the plane from the front); so angles keep their sign.
    """
    target = _as_target(board, square_mm)
    det = target.detect(_read_gray(image))
    if det is None or det.n_points < 4:
        raise CalibrationError(f"{image}: no {target.describe()} found; {not_found_hint(target)}")
    corners = det.image_px
    pts = camera.undistort_px(corners) if camera is not None else corners
    obj = det.object_mm[:, :2].copy()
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
    return PlaneModel(homography=h / h[2, 2], undistorted=camera is not None, rms_mm=rms,
                      target=target.to_dict(), n_points=det.n_points)
