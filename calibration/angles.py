"""Per-frame bend angle from a video: ArUco markers (default) or coloured dots.

ArUco: two ``DICT_4X4_50`` markers, id 0 on the fixed base and id 1 at the tip, on
the side face in the bending plane. The angle is the rotation of the tip marker
relative to the base marker, measured

* ``plane``: in the bending plane, after undistortion and the plane homography;
* ``pnp``: from per-marker ``solvePnP(SOLVEPNP_IPPE_SQUARE)`` poses (needs intrinsics);
* ``image``: directly in the (optionally undistorted) image -- only right for a
  camera looking square onto the bending plane.

Colour: a dot at the base and one at the tip of the bending segment, found by HSV
thresholds; the angle is the constant-curvature chord formula with a known base
direction (:func:`calibration.geometry.chord_angle_deg`).
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from .camera import CameraModel, PlaneModel
from .errors import CalibrationError, PartialDetectionWarning
from .files import read_json_object
from .geometry import chord_angle_deg, in_plane_rotation_deg, relative_rotation_deg, square_orientation

COLOR_SCHEMA = "softsmc.calibration.color/1"


@dataclass(frozen=True)
class ColorSettings:
    """HSV thresholds (OpenCV scale: H 0-179, S and V 0-255) for the two dots.

    Attributes
    ----------
    base_lo, base_hi, tip_lo, tip_hi : (int, int, int)
        Inclusive HSV bounds. If ``lo[0] > hi[0]`` the hue range wraps through 0 (reds).
    base_direction_deg : float
        Direction of the base tangent in the image (deg, from +x towards +y, y down).
    base_direction_plane_deg : float or None
        The same direction in bending-plane coordinates, used with ``--plane``.
    min_area_px : float
        Smallest blob area accepted as a dot (px^2).
    """

    base_lo: tuple[int, int, int] = (45, 120, 60)
    base_hi: tuple[int, int, int] = (75, 255, 255)
    tip_lo: tuple[int, int, int] = (140, 120, 60)
    tip_hi: tuple[int, int, int] = (170, 255, 255)
    base_direction_deg: float = 0.0
    base_direction_plane_deg: float | None = None
    min_area_px: float = 6.0

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> ColorSettings:
        """Read a colour config JSON (keys as the attribute names; all optional).

        Raises :class:`CalibrationError` naming the file and the key for a missing,
        binary or malformed file, an unknown key or a value of the wrong shape.
        """
        path = Path(path)
        d = read_json_object(path, "colour config")
        schema = d.pop("schema", None)
        if schema is not None and schema != COLOR_SCHEMA:
            raise CalibrationError(f"{path}: expected a colour config (schema {COLOR_SCHEMA!r}), "
                                   f"found schema {str(schema)[:60]!r}")
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise CalibrationError(f"{path}: unknown colour config key(s) {sorted(unknown)}; expected "
                                   f"{', '.join(cls.__dataclass_fields__)}")
        for k, v in list(d.items()):
            try:
                if k in ("base_lo", "base_hi", "tip_lo", "tip_hi"):
                    d[k] = tuple(int(x) for x in v)
                    if len(d[k]) != 3:
                        raise ValueError
                elif k == "base_direction_plane_deg" and v is None:
                    continue
                elif not isinstance(v, (int, float)) or isinstance(v, bool):
                    raise ValueError
                else:
                    d[k] = float(v)
            except (TypeError, ValueError):
                shape = "[H, S, V] (three integers)" if k.endswith(("_lo", "_hi")) else "a number"
                raise CalibrationError(f"{path}: colour config key {k!r} = {str(v)[:40]}; expected {shape}") from None
        return cls(**d)

    def to_dict(self) -> dict:
        d = {"schema": COLOR_SCHEMA}
        d.update({k: (list(v) if isinstance(v, tuple) else v)
                  for k, v in self.__dict__.items()})
        return d


@dataclass(frozen=True)
class AngleSettings:
    """Settings of the angle extraction.

    Attributes
    ----------
    method : {"aruco", "color"}
        Marker type.
    pose : {"auto", "plane", "pnp", "image"}
        How ArUco orientations are measured; ``auto`` picks ``plane`` if a plane
        model is given, else ``pnp`` if intrinsics are given, else ``image``.
    flip_sign : bool
        Negate the angle (use when inflation bends the other way in the image); the same
        as ``direction="ccw"``.
    direction : {"auto", "cw", "ccw"}
        Sign convention. ``cw``: positive when the tip turns from image +x towards +y
        (y down, i.e. clockwise on screen); ``ccw``: the opposite. ``auto`` picks the
        one that makes the largest excursion from the first measured frame positive
        (inflation positive over the session). Applied to the unwrapped angles.
    marker_mm : float
        ArUco marker side (mm, black square), only for ``pnp``.
    base_id, tip_id : int
        ArUco ids of the base and tip markers.
    wrap_lower_deg : float
        The first measured frame is reported in ``[wrap_lower_deg, wrap_lower_deg + 360)``
        (deg); later frames are unwrapped from it (continuous, beyond 180° or below 0°).
    color : ColorSettings
        Dot thresholds for ``method="color"``.
    led_roi : (x, y, w, h) or None
        Image region (px) of a sync LED; adds an ``led`` column (0/1).
    max_step_deg : float
        A change of the bend larger than this between two consecutive measured frames
        (deg) is reported as a likely tracking failure (warning naming the frames).
    """

    method: str = "aruco"
    pose: str = "auto"
    flip_sign: bool = False
    direction: str = "auto"
    marker_mm: float = 18.0
    base_id: int = 0
    tip_id: int = 1
    wrap_lower_deg: float = -90.0
    color: ColorSettings = field(default_factory=ColorSettings)
    led_roi: tuple[int, int, int, int] | None = None
    max_step_deg: float = 90.0


@dataclass
class AngleResult:
    """Output of :func:`extract_angles`.

    Attributes
    ----------
    table : DataFrame
        One row per frame: frame, t_s, angle_deg, method, residual, status[, led].
    detections : dict[int, dict[str, ndarray]]
        Per frame, the detected image points (px) of ``base`` / ``tip`` (marker
        corners, or a dot centre), for overlays.
    fps : float
        Nominal frame rate of the video (frames/s).
    size : (int, int)
        Frame width, height (px).
    direction : str
        Sign convention used (``cw`` or ``ccw``; see :class:`AngleSettings`).
    container_frames : int or None
        Frame count the video container declares (None if it declares none).
    """

    table: pd.DataFrame
    detections: dict[int, dict[str, np.ndarray]]
    fps: float
    size: tuple[int, int]
    direction: str = "cw"
    container_frames: int | None = None

    @property
    def n_failed(self) -> int:
        return int((self.table["status"] != "ok").sum())


class TruncatedVideoWarning(PartialDetectionWarning):
    """Fewer frames decoded than the video container declares (cut or damaged file)."""


def unwrap_angles(angle: np.ndarray, lower: float = -90.0) -> np.ndarray:
    """Continuous bend angles (deg) from angles known modulo 360°.

    Each measured value is moved by the multiple of 360° that brings it closest to the
    previous measured value (NaN frames are skipped); the first measured value is put
    into ``[lower, lower + 360)``. Valid while the bend changes by less than 180°
    between measured frames.
    """
    a = np.asarray(angle, dtype=float)
    out = np.full(a.shape, np.nan)
    ok = np.flatnonzero(np.isfinite(a))
    if ok.size == 0:
        return out
    v = a[ok]
    steps = np.diff(v)
    steps -= 360.0 * np.round(steps / 360.0)
    first = (v[0] - lower) % 360.0 + lower
    out[ok] = first + np.concatenate([[0.0], np.cumsum(steps)])
    return out


def bend_sign(angle: np.ndarray) -> float:
    """+1 or -1: the sign that makes the largest excursion from the first measured frame positive."""
    a = np.asarray(angle, dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return 1.0
    d = a - a[0]
    return -1.0 if -d.min() > d.max() else 1.0


def check_led_roi(roi: tuple[int, int, int, int], width: int, height: int, video) -> None:
    """Refuse an ``--led-roi`` that does not lie wholly inside the ``width`` x ``height`` frame: outside it the
    ``led`` column would be all zeros (or NaN) and the LED sync would have nothing to match (K46)."""
    x, y, w, h = roi
    if width <= 0 or height <= 0:
        return  # the container does not say; the frames themselves are checked as they are read
    if x + w > width or y + h > height:
        where = "lies wholly outside" if x >= width or y >= height else "reaches outside"
        raise CalibrationError(f"--led-roi {x},{y},{w},{h} {where} the {width}x{height} frames of {video}; "
                               f"give X + W <= {width} and Y + H <= {height}")


def open_video(path: str | os.PathLike[str]) -> cv2.VideoCapture:
    """Open a video with OpenCV; :class:`CalibrationError` if missing or unreadable."""
    path = Path(path)
    if path.is_dir():
        raise CalibrationError(f"{path}: is a folder; expected a video file")
    if not path.is_file():
        raise CalibrationError(f"{path}: video file not found")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise CalibrationError(f"{path}: cannot open video (unreadable, corrupt or unsupported "
                               "format)")
    return cap


def iter_frames(path: str | os.PathLike[str]) -> Iterator[tuple[int, float, np.ndarray]]:
    """Yield ``(index, t_s, bgr_frame)`` using the video's own clock (``CAP_PROP_POS_MSEC``).

    Raises
    ------
    CalibrationError
        If the video cannot be opened or holds no decodable frame.
    """
    cap = open_video(path)
    i = 0
    try:
        while True:
            ok, frame = cap.read()
            if not ok or frame is None:
                break
            t = cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
            yield i, t, frame
            i += 1
    finally:
        cap.release()
    if i == 0:
        raise CalibrationError(f"{path}: video has zero decodable frames (empty or corrupt)")


def _aruco_detector() -> cv2.aruco.ArucoDetector:
    params = cv2.aruco.DetectorParameters()
    # Contour refinement (line fits to the marker edges) measured more robust than SUBPIX
    # on small markers: max error 0.6 vs 3.3 deg with a 29 px marker, 0.2 vs 0.3 deg at 46 px.
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_CONTOUR
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    return cv2.aruco.ArucoDetector(dictionary, params)


def resolve_pose(settings: AngleSettings, camera: CameraModel | None,
                 plane: PlaneModel | None) -> str:
    """The effective ArUco pose mode, validated against the given models."""
    pose = settings.pose
    if pose == "auto":
        pose = "plane" if plane is not None else ("pnp" if camera is not None else "image")
    if pose not in ("plane", "pnp", "image"):
        raise CalibrationError(f"--pose: unknown mode {pose!r} (plane, pnp, image, auto)")
    if pose == "plane" and plane is None:
        raise CalibrationError("--pose plane needs --plane plane.json")
    if pose == "pnp" and camera is None:
        raise CalibrationError("--pose pnp needs --camera camera.json")
    return pose


def _marker_angle(corners: np.ndarray, pose: str, camera: CameraModel | None,
                  plane: PlaneModel | None, marker_mm: float):
    """Orientation (deg, or rotation matrix for pnp) and residual of one marker."""
    if pose == "plane":
        return square_orientation(plane.to_plane(corners, camera))
    if pose == "image":
        pts = camera.undistort_px(corners) if camera is not None else corners
        return square_orientation(pts)
    s = marker_mm / 2.0
    obj = np.array([[-s, s, 0], [s, s, 0], [s, -s, 0], [-s, -s, 0]], dtype=np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, corners.reshape(-1, 1, 2), camera.matrix, camera.dist,
                                  flags=cv2.SOLVEPNP_IPPE_SQUARE)
    if not ok:
        return None, float("nan")
    proj, _ = cv2.projectPoints(obj, rvec, tvec, camera.matrix, camera.dist)
    res = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - corners) ** 2, axis=1))))
    return cv2.Rodrigues(rvec)[0], res


def _hsv_mask(hsv: np.ndarray, lo, hi) -> np.ndarray:
    lo, hi = np.array(lo, np.uint8), np.array(hi, np.uint8)
    if lo[0] <= hi[0]:
        return cv2.inRange(hsv, lo, hi)
    a = cv2.inRange(hsv, lo, np.array([179, hi[1], hi[2]], np.uint8))
    b = cv2.inRange(hsv, np.array([0, lo[1], lo[2]], np.uint8), hi)
    return cv2.bitwise_or(a, b)


def _find_dot(hsv: np.ndarray, lo, hi, min_area: float) -> np.ndarray | None:
    mask = _hsv_mask(hsv, lo, hi)
    n, _, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return None
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if stats[k, cv2.CC_STAT_AREA] < min_area:
        return None
    # Intensity-free centroid of the blob.
    return cents[k].astype(np.float64)


def _aruco_frame(frame: np.ndarray, detector, settings: AngleSettings, pose: str, camera: CameraModel | None,
                 plane: PlaneModel | None, raw_lower: float) -> tuple[float, float, str, dict]:
    """(angle, residual, status, detections) of one frame by the two ArUco markers."""
    angle, residual, det = float("nan"), float("nan"), {}
    gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    corners, ids, _ = detector.detectMarkers(gray)
    found = {}
    if ids is not None:
        for c, mid in zip(corners, ids.ravel(), strict=True):
            if int(mid) in (settings.base_id, settings.tip_id) and int(mid) not in found:
                found[int(mid)] = c.reshape(4, 2).astype(np.float64)
    if settings.base_id in found:
        det["base"] = found[settings.base_id]
    if settings.tip_id in found:
        det["tip"] = found[settings.tip_id]
    if not det:
        return angle, residual, "no_markers", det
    if "base" not in det:
        return angle, residual, "no_base_marker", det
    if "tip" not in det:
        return angle, residual, "no_tip_marker", det
    ob, rb = _marker_angle(det["base"], pose, camera, plane, settings.marker_mm)
    ot, rt = _marker_angle(det["tip"], pose, camera, plane, settings.marker_mm)
    if ob is None or ot is None:
        return angle, residual, "pnp_failed", det
    if pose == "pnp":
        angle = relative_rotation_deg(0.0, in_plane_rotation_deg(ob, ot), raw_lower)
    else:
        angle = relative_rotation_deg(ob, ot, raw_lower)
    return angle, max(rb, rt), "ok", det


def _color_frame(frame: np.ndarray, settings: AngleSettings, camera: CameraModel | None, plane: PlaneModel | None,
                 raw_lower: float) -> tuple[float, float, str, dict]:
    """(angle, residual, status, detections) of one frame by the two colour dots (no residual: NaN)."""
    cs = settings.color
    hsv = cv2.cvtColor(frame, cv2.COLOR_BGR2HSV)
    b = _find_dot(hsv, cs.base_lo, cs.base_hi, cs.min_area_px)
    tdot = _find_dot(hsv, cs.tip_lo, cs.tip_hi, cs.min_area_px)
    det = {k: v for k, v in (("base", b), ("tip", tdot)) if v is not None}
    if b is None and tdot is None:
        return float("nan"), float("nan"), "no_dots", det
    if b is None:
        return float("nan"), float("nan"), "no_base_dot", det
    if tdot is None:
        return float("nan"), float("nan"), "no_tip_dot", det
    if plane is not None:
        if cs.base_direction_plane_deg is None:
            raise CalibrationError("colour method with --plane needs "
                                   "'base_direction_plane_deg' in the colour config")
        pb, pt = plane.to_plane(np.array([b, tdot]), camera)
        phi = cs.base_direction_plane_deg
    else:
        pts = np.array([b, tdot])
        pb, pt = camera.undistort_px(pts) if camera is not None else pts
        phi = cs.base_direction_deg
    return chord_angle_deg(pb, pt, phi, raw_lower), float("nan"), "ok", det


def _continuous(table: pd.DataFrame, settings: AngleSettings, raw_lower: float, video) -> tuple[np.ndarray, float]:
    """The per-frame angles (known modulo 360) unwrapped over the frames, signed (``--direction``, or the
    bend's own sign) and shifted so that the first measured frame lies in ``[wrap_lower, wrap_lower + 360)``;
    a step larger than ``max_step_deg`` between measured frames is warned about. Returns (angles, sign)."""
    cont = unwrap_angles(table["angle_deg"].to_numpy(float), raw_lower)
    if settings.flip_sign or settings.direction == "ccw":
        sign = -1.0
    elif settings.direction == "cw":
        sign = 1.0
    else:
        sign = bend_sign(cont)
    cont = sign * cont
    ok = np.flatnonzero(np.isfinite(cont))
    if ok.size:
        lower = settings.wrap_lower_deg
        cont -= cont[ok[0]] - ((cont[ok[0]] - lower) % 360.0 + lower)
    steps = np.abs(np.diff(cont[ok]))
    jumps = np.flatnonzero(steps > settings.max_step_deg)
    if jumps.size:
        fr = table["frame"].to_numpy()[ok]
        first = ", ".join(f"frame {fr[j + 1]} ({steps[j]:.0f} deg after frame {fr[j]})" for j in jumps[:3])
        warnings.warn(f"{video}: {jumps.size} step(s) of the bend larger than {settings.max_step_deg:g} deg "
                      f"between measured frames (tracking failure?): {first}", PartialDetectionWarning,
                      stacklevel=3)
    return cont, sign


def _led_column(led_level: list[float], video) -> np.ndarray | int:
    """The LED state per frame (0/1, the mean brightness above the middle of its range), or 0 throughout (with a
    warning) when the region never changed by more than 20 grey levels."""
    lv = np.asarray(led_level)
    lo, hi = np.nanmin(lv), np.nanmax(lv)
    if hi - lo > 20:
        return (lv > 0.5 * (lo + hi)).astype(int)
    warnings.warn(f"{video}: the --led-roi region never changed brightness (grey levels {lo:.0f}-{hi:.0f}, "
                  "a switching LED differs by more than 20): the led column is all 0 and --sync led will "
                  "find no edge; check the region", PartialDetectionWarning, stacklevel=3)
    return 0


def extract_angles(video: str | os.PathLike[str], settings: AngleSettings = AngleSettings(),
                   camera: CameraModel | None = None,
                   plane: PlaneModel | None = None, quiet: bool = False) -> AngleResult:
    """Measure the bend angle in every frame of ``video``.

    A progress bar is shown on stderr when it is a terminal, unless ``quiet``.
    Frames where a marker or dot is missing get ``angle_deg = NaN`` and the reason
    in ``status``; a :class:`PartialDetectionWarning` reports the counts.

    Raises
    ------
    CalibrationError
        Unreadable video, zero frames, or no marker/dot found in any frame.
    """
    if settings.method not in ("aruco", "color"):
        raise CalibrationError(f"--method: unknown method {settings.method!r} (aruco, color)")
    if settings.direction not in ("auto", "cw", "ccw"):
        raise CalibrationError(f"--direction: unknown direction {settings.direction!r} (auto, cw, ccw)")
    pose = resolve_pose(settings, camera, plane) if settings.method == "aruco" else (
        "plane" if plane is not None else "image")
    method_name = f"{settings.method}-{pose}"
    detector = _aruco_detector() if settings.method == "aruco" else None
    # per frame the angle is only known modulo 360: measure in [-180, 180), unwrap over
    # the frames afterwards, then apply the sign (before the first frame's wrap)
    raw_lower = -180.0
    rows, detections, led_level = [], {}, []
    size = (0, 0)
    from study.common.cli import progress

    cap = open_video(video)
    fps = float(cap.get(cv2.CAP_PROP_FPS))
    n_frames = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) or None
    width, height = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    cap.release()
    if settings.led_roi is not None:
        check_led_roi(settings.led_roi, width, height, video)
    bar = progress(iter_frames(video), quiet=quiet, total=n_frames, desc="angles", unit="frame")
    for i, t, frame in bar:
        size = (frame.shape[1], frame.shape[0])
        if settings.method == "aruco":
            angle, residual, status, det = _aruco_frame(frame, detector, settings, pose, camera, plane, raw_lower)
        else:
            angle, residual, status, det = _color_frame(frame, settings, camera, plane, raw_lower)
        if det:
            detections[i] = det
        if settings.led_roi is not None:
            if not led_level:  # the decoded frame's own size (the container may not state one)
                check_led_roi(settings.led_roi, frame.shape[1], frame.shape[0], video)
            x, y, w, h = settings.led_roi
            roi = frame[y:y + h, x:x + w]
            led_level.append(float(roi.max(axis=2).mean()) if roi.size else float("nan"))
        rows.append((i, t, angle, method_name, residual, status))
    bar.close()
    table = pd.DataFrame(rows, columns=["frame", "t_s", "angle_deg", "method", "residual",
                                        "status"])
    table["angle_deg"], sign = _continuous(table, settings, raw_lower, video)
    if settings.led_roi is not None:
        table["led"] = _led_column(led_level, video)
    if not detections:
        what = f"ArUco marker (DICT_4X4_50 ids {settings.base_id}/{settings.tip_id})" \
            if settings.method == "aruco" else "colour dot"
        raise CalibrationError(f"{video}: no {what} found in any of {len(table)} frames")
    result = AngleResult(table=table, detections=detections, fps=fps, size=size,
                         direction="ccw" if sign < 0 else "cw", container_frames=n_frames)
    if n_frames is not None and len(table) < n_frames:
        warnings.warn(f"{video}: decoded {len(table)} of the {n_frames} frames the container declares "
                      "(video cut short or damaged?)", TruncatedVideoWarning, stacklevel=2)
    if result.n_failed:
        counts = table.loc[table["status"] != "ok", "status"].value_counts().to_dict()
        warnings.warn(f"{video}: {result.n_failed} of {len(table)} frames without an angle "
                      f"({', '.join(f'{k}: {v}' for k, v in counts.items())})",
                      PartialDetectionWarning, stacklevel=2)
    return result
