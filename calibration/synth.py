"""Synthetic calibration sessions with known ground truth.

The scene is the side face of a PneuNet-like actuator lying in the bending plane:
a rigid base block (ArUco id 0), a bending segment drawn as a constant-curvature
arc with chamber ribs, and a rigid tip cap (ArUco id 1); a green dot marks the
start and a magenta dot the end of the arc. The plane is drawn as a texture in
millimetres and imaged through a pinhole camera with lens distortion (exact
ray-plane intersection per pixel, 2x supersampled), then blurred, lit unevenly
and noised. A sensor log is produced from a known nonlinear, hysteretic voltage
law with ADC quantisation and noise, on a board clock with a known offset and drift.

Plane coordinates: mm, x along the base tangent, y downwards (towards the side
the actuator bends to under inflation).
"""

from __future__ import annotations

import functools
import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from .errors import CalibrationError
from .files import atomic_path, write_csv, write_text
from .flex import FlexLaw

TRUTH_SCHEMA = "softsmc.calibration.truth/1"


# --------------------------------------------------------------------------- sensor law
@dataclass(frozen=True)
class VoltageLaw:
    """Known flex-sensor law used by the synthetic sessions: the one law of
    :class:`calibration.flex.FlexLaw` with these numbers, plus the ADC and the hysteresis.

    ``R(theta) = r_flat * (1 + k1*x + k2*x**2)`` with ``x = theta / 90 deg`` (a 2.2"
    Spectra Symbol sensor: ~25 kOhm flat, ~70 kOhm at 90 deg, so ``k1 + k2 = 1.8``),
    read as the lower leg of a divider with ``r_fixed`` from ``vcc``:
    ``V = vcc * R / (R + r_fixed)``. The sensor sees the bend through a play
    (backlash) operator of width ``hysteresis_deg``, which gives inflate/deflate
    branches ``hysteresis_deg`` apart.

    Attributes
    ----------
    r_flat_ohm : float
        Resistance flat (Ohm).
    k1, k2 : float
        Linear and quadratic resistance coefficients (dimensionless).
    r_fixed_ohm : float
        Fixed divider resistor (Ohm), near the geometric mean of flat and bent R.
    vcc : float
        Divider and ADC reference voltage (V).
    adc_bits : int
        ADC resolution (bits).
    noise_lsb : float
        Gaussian ADC noise, standard deviation (LSB).
    hysteresis_deg : float
        Width of the play operator (deg).
    """

    r_flat_ohm: float = 25e3
    k1: float = 1.2
    k2: float = 0.6
    r_fixed_ohm: float = 56e3
    vcc: float = 3.3
    adc_bits: int = 12
    noise_lsb: float = 1.0
    hysteresis_deg: float = 3.0

    @property
    def flex(self) -> FlexLaw:
        """The sensor's resistance and divider law (:class:`calibration.flex.FlexLaw`, shared with the twin)."""
        return FlexLaw(r_flat=self.r_flat_ohm, k1=self.k1, k2=self.k2, r_fixed=self.r_fixed_ohm, v_supply=self.vcc,
                       bend_min_deg=0.0)

    def resistance(self, theta_deg: np.ndarray) -> np.ndarray:
        """Sensor resistance (Ohm) at effective bend ``theta_deg`` (deg, clipped at 0)."""
        return self.flex.resistance(theta_deg)

    def volts(self, theta_deg: np.ndarray) -> np.ndarray:
        """Noise-free divider voltage (V) at effective bend ``theta_deg`` (deg)."""
        return self.flex.volts(theta_deg)

    def inverse(self, volts: np.ndarray) -> np.ndarray:
        """Effective bend (deg) for a noise-free voltage: the midline of the two branches."""
        return self.flex.inverse(volts)

    def branch(self, volts: np.ndarray, branch: str) -> np.ndarray:
        """True bend (deg) on the ``inflate`` or ``deflate`` branch at ``volts``."""
        half = 0.5 * self.hysteresis_deg
        return self.inverse(volts) + (half if branch == "inflate" else -half)


def play_operator(x: np.ndarray, width: float) -> np.ndarray:
    """Play (backlash) hysteresis of total ``width``; starts on the rising branch."""
    y = np.empty_like(np.asarray(x, dtype=float))
    half = 0.5 * width
    prev = x[0] - half
    for i, xi in enumerate(x):
        prev = min(max(prev, xi - half), xi + half)
        y[i] = prev
    return y


# --------------------------------------------------------------------------- angle profiles
PROFILES = ("staircase", "triangle", "sine")


def parse_list_profile(spec: str) -> np.ndarray:
    """The angles (deg) of a ``list:A,B,...`` profile; :class:`CalibrationError` names a bad entry."""
    items = [v.strip() for v in spec[5:].split(",")]
    if not any(items):
        raise CalibrationError(f"--angles {spec!r}: the list is empty; expected list:A,B,... (deg)")
    vals = []
    for k, v in enumerate(items):
        if not v:
            continue
        try:
            x = float(v)
        except ValueError:
            raise CalibrationError(f"--angles {spec!r}: entry {k + 1} {v!r} is not a number; "
                                   "expected list:A,B,... in degrees") from None
        if not np.isfinite(x):
            raise CalibrationError(f"--angles {spec!r}: entry {k + 1} {v!r} is not finite; "
                                   "expected list:A,B,... in degrees")
        vals.append(x)
    return np.array(vals)


def read_profile_csv(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray]:
    """``(t_s, angle_deg)`` of a profile CSV; a bad file raises :class:`CalibrationError` naming it."""
    from .files import _numeric, _read_csv, _require

    path = Path(path)
    d = _read_csv(path, "angle profile")
    _require(path, d, ("t_s", "angle_deg"), "angle profile")
    if len(d) < 1:
        raise CalibrationError(f"{path}: angle profile CSV has no rows")
    t = _numeric(path, d, "t_s", "angle profile", allow_nan=False)
    a = _numeric(path, d, "angle_deg", "angle profile", allow_nan=False)
    if np.any(np.diff(t) <= 0):
        raise CalibrationError(f"{path}: angle profile 't_s' is not strictly increasing")
    return t, a


def check_profile(spec: str) -> Path | None:
    """Validate a profile spec before any work; returns the CSV path it reads, if any."""
    if spec.startswith("list:"):
        parse_list_profile(spec)
        return None
    if spec in PROFILES:
        return None
    path = Path(spec)
    if path.is_file():
        read_profile_csv(path)
        return path
    raise CalibrationError(f"--angles: unknown profile {spec!r}; expected one of {', '.join(PROFILES)}, "
                           "list:A,B,... (deg) or the path of a CSV with columns t_s, angle_deg")


def angle_profile(spec: str, t: np.ndarray, duration: float, max_angle: float,
                  frame_index: np.ndarray | None = None) -> np.ndarray:
    """Bend angle (deg) at camera times ``t`` (s) for a profile spec.

    ``staircase`` (default; steps up to ``max_angle`` and back, varied rates),
    ``triangle``, ``sine``, ``list:A,B,...`` (one angle per frame, cycling), or the
    path of a CSV with columns ``t_s, angle_deg`` (interpolated).
    """
    t = np.asarray(t, dtype=float)
    tt = np.clip(t, 0.0, duration)
    if spec.startswith("list:"):
        vals = parse_list_profile(spec)
        if frame_index is None:
            raise CalibrationError(f"angle profile {spec!r}: a list gives one angle per frame; "
                                   "pass frame_index (or interpolate the per-frame angles in time)")
        return vals[np.asarray(frame_index) % vals.size]
    if spec == "staircase":
        levels = max_angle * np.array([0, .12, .3, .45, .62, .8, 1.0, .85, .66, .5, .33, .15, 0])
        moves = np.array([0.5, 1.0, 0.6, 1.4, 0.8, 1.1, 0.7, 1.2, 0.5, 0.9, 1.3, 0.6])
        holds = np.full(levels.size, 0.6)
        seg = np.concatenate([[holds[0]], np.column_stack([moves, holds[1:]]).ravel()])
        knots = np.concatenate([[0.0], np.cumsum(seg)])
        knots *= duration / knots[-1]
        out = np.full_like(tt, levels[0])
        for k in range(moves.size):
            a, b = knots[2 * k + 1], knots[2 * k + 2]
            u = np.clip((tt - a) / (b - a), 0.0, 1.0)
            s = 0.5 - 0.5 * np.cos(np.pi * u)
            out = np.where(tt >= a, levels[k] + (levels[k + 1] - levels[k]) * s, out)
        return out
    if spec == "triangle":
        return max_angle * (1.0 - np.abs(2.0 * tt / duration - 1.0))
    if spec == "sine":
        ph = 2 * np.pi * tt / duration
        return max_angle * 0.5 * (1 - np.cos(3 * ph + 0.6 * np.sin(ph)))
    path = check_profile(spec)
    ts, angles = read_profile_csv(path)
    return np.interp(tt, ts, angles)


# --------------------------------------------------------------------------- camera + render
def _rot_y(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def _rot_x(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


def _rot_z(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


@dataclass(frozen=True)
class SynthCamera:
    """Pinhole camera of the synthetic rig.

    Attributes
    ----------
    width, height : int
        Image size (px).
    fov_mm : float
        Width of the plane (mm) covered at the aim point when looking square on.
    distance_mm : float
        Distance from the camera centre to the aim point (mm).
    yaw_deg : float
        Rotation of the camera about the vertical axis through the aim point (deg);
        0 looks square onto the bending plane.
    k1, k2 : float
        Radial distortion coefficients (dimensionless).
    aim_mm : (float, float)
        Plane point on the optical axis (mm); off the actuator centre on purpose.
    """

    width: int = 640
    height: int = 480
    fov_mm: float = 250.0
    distance_mm: float = 320.0
    yaw_deg: float = 0.0
    k1: float = -0.25
    k2: float = 0.06
    aim_mm: tuple[float, float] = (25.0, 15.0)

    @property
    def matrix(self) -> np.ndarray:
        f = self.width * self.distance_mm / self.fov_mm
        return np.array([[f, 0, (self.width - 1) / 2], [0, f, (self.height - 1) / 2],
                         [0, 0, 1.0]])

    @property
    def dist(self) -> np.ndarray:
        return np.array([self.k1, self.k2, 0.0, 0.0, 0.0])

    def plane_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(R, t) mapping bending-plane points (x, y, 0) mm to camera coordinates."""
        r = _rot_y(self.yaw_deg)
        aim = np.array([self.aim_mm[0], self.aim_mm[1], 0.0])
        centre = aim - self.distance_mm * r[2, :]
        return r, -r @ centre

    def project(self, plane_xy: np.ndarray) -> np.ndarray:
        """Image pixels (distorted) of bending-plane points (mm)."""
        r, t = self.plane_pose()
        pts = np.hstack([np.asarray(plane_xy, float).reshape(-1, 2),
                         np.zeros((np.asarray(plane_xy).reshape(-1, 2).shape[0], 1))])
        img, _ = cv2.projectPoints(pts, cv2.Rodrigues(r)[0], t, self.matrix, self.dist)
        return img.reshape(-1, 2)


@functools.lru_cache(maxsize=8)
def _camera_rays(width: int, height: int, k_bytes: bytes, d_bytes: bytes, ss: int) -> np.ndarray:
    k = np.frombuffer(k_bytes).reshape(3, 3)
    dist = np.frombuffer(d_bytes)
    us, vs = np.meshgrid((np.arange(width * ss) + 0.5) / ss - 0.5,
                         (np.arange(height * ss) + 0.5) / ss - 0.5)
    pix = np.stack([us.ravel(), vs.ravel()], axis=1).reshape(-1, 1, 2)
    norm = cv2.undistortPoints(pix, k, dist, criteria=(cv2.TERM_CRITERIA_COUNT
                                                       + cv2.TERM_CRITERIA_EPS, 40, 1e-10))
    rays = np.concatenate([norm.reshape(-1, 2), np.ones((norm.shape[0], 1))], axis=1)
    rays.flags.writeable = False
    return rays


def plane_remap(width: int, height: int, k: np.ndarray, dist: np.ndarray, r_pc: np.ndarray,
                t_pc: np.ndarray, origin_mm: tuple[float, float], ppm: float,
                ss: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Maps for ``cv2.remap`` from a plane texture to an ``ss``-times supersampled image.

    ``r_pc, t_pc`` map plane coordinates (mm, z = 0) to camera coordinates; the
    texture pixel (i, j) centre is plane point ``origin + (j, i) / ppm``. Each
    supersampled pixel's ray is intersected exactly with the plane.
    """
    rays = _camera_rays(width, height, np.ascontiguousarray(k, float).tobytes(),
                        np.ascontiguousarray(dist, float).ravel().tobytes(), ss)
    rt = r_pc.T
    a = rt @ t_pc
    d = rays @ rt.T
    lam = a[2] / d[:, 2]
    q = lam[:, None] * d - a
    bad = lam <= 0
    mx = ((q[:, 0] - origin_mm[0]) * ppm).astype(np.float32)
    my = ((q[:, 1] - origin_mm[1]) * ppm).astype(np.float32)
    mx[bad] = -1e6
    my[bad] = -1e6
    return mx.reshape(height * ss, width * ss), my.reshape(height * ss, width * ss)


def render_plane(texture: np.ndarray, maps: tuple[np.ndarray, np.ndarray], ss: int = 2,
                 border: tuple[int, int, int] = (90, 90, 90)) -> np.ndarray:
    """Image a plane texture through precomputed maps and average down by ``ss``."""
    big = cv2.remap(texture, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                    borderValue=border)
    h, w = big.shape[0] // ss, big.shape[1] // ss
    return cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA)


def checkerboard_texture(board: tuple[int, int], square_mm: float, ppm: float,
                         margin_mm: float) -> tuple[np.ndarray, tuple[float, float]]:
    """Texture of a checkerboard with ``board`` inner corners; returns (image, origin_mm).

    The first inner corner is at plane (0, 0) of the board frame.
    """
    cols, rows = board[0] + 1, board[1] + 1
    w_mm, h_mm = cols * square_mm + 2 * margin_mm, rows * square_mm + 2 * margin_mm
    origin = (-square_mm - margin_mm, -square_mm - margin_mm)
    wpx, hpx = int(round(w_mm * ppm)), int(round(h_mm * ppm))
    ys, xs = np.mgrid[0:hpx, 0:wpx]
    xm, ym = xs / ppm + origin[0], ys / ppm + origin[1]
    ci, ri = np.floor(xm / square_mm + 1), np.floor(ym / square_mm + 1)
    inside = (ci >= 0) & (ci < cols) & (ri >= 0) & (ri < rows)
    black = inside & ((ci + ri) % 2 == 0)
    img = np.full((hpx, wpx), 235, np.uint8)
    img[black] = 25
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR), origin


# --------------------------------------------------------------------------- actuator scene
@dataclass(frozen=True)
class Scene:
    """Geometry of the synthetic actuator (mm) in the bending plane.

    Attributes
    ----------
    length_mm : float
        Arc length of the bending segment.
    height_mm : float
        Width of the side face (perpendicular to the centreline).
    block_mm : float
        Length of the rigid base block and of the tip cap.
    marker_mm : float
        ArUco black-square side.
    dot_mm : float
        Diameter of the colour dots.
    chambers : int
        Number of chamber ribs drawn on the outer side.
    """

    length_mm: float = 90.0
    height_mm: float = 28.0
    block_mm: float = 34.0
    marker_mm: float = 18.0
    dot_mm: float = 5.0
    chambers: int = 8
    extent_mm: tuple[float, float, float, float] = (-130.0, -110.0, 190.0, 150.0)
    ppm: float | None = None   # texture px/mm; None: from the camera resolution
    led_mm: tuple[float, float] = (-25.0, -30.0)

    def centreline(self, theta_deg: float, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points (N, 2) and tangent angles (rad) along the arc at arc lengths ``s``."""
        s = np.asarray(s, dtype=float)
        kappa = np.radians(theta_deg) / self.length_mm
        phi = kappa * s
        if abs(kappa) < 1e-9:
            pts = np.stack([s, np.zeros_like(s)], axis=1)
        else:
            pts = np.stack([np.sin(phi) / kappa, (1 - np.cos(phi)) / kappa], axis=1)
        return pts, phi

    def tip_pose(self, theta_deg: float) -> tuple[np.ndarray, float]:
        """Arc end point (mm) and tip tangent angle (rad)."""
        p, phi = self.centreline(theta_deg, np.array([self.length_mm]))
        return p[0], float(phi[0])


def _marker_tile(marker_id: int, module_px: int) -> np.ndarray:
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    m = cv2.aruco.generateImageMarker(d, marker_id, 6 * module_px)
    m = cv2.copyMakeBorder(m, module_px, module_px, module_px, module_px,
                           cv2.BORDER_CONSTANT, value=255)
    m = np.where(m > 127, 240, 20).astype(np.uint8)
    return cv2.cvtColor(m, cv2.COLOR_GRAY2BGR)


class SceneRenderer:
    """Draws the actuator texture (plane, mm) for a given bend angle."""

    def __init__(self, scene: Scene = Scene(), ppm: float = 6.0, mirror_markers: bool = False):
        self.scene = scene
        self.ppm = scene.ppm or ppm
        x0, y0, x1, y1 = scene.extent_mm
        self.origin = (x0, y0)
        self.shape = (int(round((y1 - y0) * self.ppm)), int(round((x1 - x0) * self.ppm)))
        # mirror_markers: tiles drawn mirrored, so that a frame flipped afterwards (SynthSettings.mirror)
        # shows readable markers, as on a real actuator that bends the other way in the image
        self.tiles = {i: np.ascontiguousarray(_marker_tile(i, 24)[:, ::-1] if mirror_markers else _marker_tile(i, 24))
                      for i in (0, 1)}
        ys, xs = np.mgrid[0:self.shape[0], 0:self.shape[1]]
        shade = 150 + 25 * np.sin(xs / 90.0) * np.cos(ys / 70.0) + 0.05 * xs
        bg = np.clip(shade, 0, 255).astype(np.uint8)
        self.background = cv2.merge([bg, (bg * 0.97).astype(np.uint8),
                                     (bg * 0.92).astype(np.uint8)])

    def _px(self, pts_mm: np.ndarray) -> np.ndarray:
        p = (np.asarray(pts_mm, float) - self.origin) * self.ppm
        return np.round(p * 16).astype(np.int32)  # 4 fractional bits for fillPoly shift

    def _poly(self, img, pts, color):
        cv2.fillPoly(img, [self._px(pts)], color, lineType=cv2.LINE_AA, shift=4)

    def _paste_marker(self, img, marker_id: int, centre_mm, angle_rad: float) -> None:
        tile = self.tiles[marker_id]
        n = tile.shape[0]
        side = self.scene.marker_mm * 8.0 / 6.0          # tile incl. white quiet zone (mm)
        sm = side / n
        c, s = np.cos(angle_rad), np.sin(angle_rad)
        rot = np.array([[c, -s], [s, c]]) * sm * self.ppm
        off = (np.asarray(centre_mm) - self.origin) * self.ppm + \
            rot @ np.array([0.5 - n / 2.0, 0.5 - n / 2.0])
        a = np.hstack([rot, off[:, None]])
        corners = a @ np.array([[0, 0, 1], [n, 0, 1], [n, n, 1], [0, n, 1]], float).T
        x0, y0 = np.floor(corners.min(axis=1)).astype(int) - 2
        x1, y1 = np.ceil(corners.max(axis=1)).astype(int) + 2
        x0, y0 = max(x0, 0), max(y0, 0)
        x1, y1 = min(x1, img.shape[1]), min(y1, img.shape[0])
        if x1 <= x0 or y1 <= y0:
            return
        sub = np.ascontiguousarray(img[y0:y1, x0:x1])
        a[:, 2] -= (x0, y0)
        cv2.warpAffine(tile, a, (x1 - x0, y1 - y0), dst=sub, flags=cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_TRANSPARENT)
        img[y0:y1, x0:x1] = sub

    def draw(self, theta_deg: float, hide_tip: bool = False, led_on: bool | None = None
             ) -> np.ndarray:
        """Plane texture (BGR) with the actuator bent by ``theta_deg``."""
        sc = self.scene
        img = self.background.copy()
        h2 = sc.height_mm / 2
        body, rib, edge = (190, 205, 215), (170, 188, 200), (120, 130, 140)
        # base block
        self._poly(img, np.array([[-sc.block_mm, -h2], [0, -h2], [0, h2], [-sc.block_mm, h2]]),
                   (200, 200, 205))
        # bending segment: a band around the arc plus chamber ribs on the outer side
        s = np.linspace(0, sc.length_mm, 181)
        p, phi = sc.centreline(theta_deg, s)
        nrm = np.stack([-np.sin(phi), np.cos(phi)], axis=1)   # towards the bending side
        inner, outer = p + h2 * nrm, p - h2 * nrm
        self._poly(img, np.vstack([inner, outer[::-1]]), body)
        n = sc.chambers
        for k in range(n):
            a, b = (k + 0.12) / n * sc.length_mm, (k + 0.88) / n * sc.length_mm
            sk = np.linspace(a, b, 12)
            pk, fk = sc.centreline(theta_deg, sk)
            nk = np.stack([-np.sin(fk), np.cos(fk)], axis=1)
            lo, hi = pk - (h2 - 3) * nk, pk - (h2 + 7) * nk
            self._poly(img, np.vstack([lo, hi[::-1]]), rib)
        cv2.polylines(img, [self._px(inner)], False, edge, 1, cv2.LINE_AA, shift=4)
        # tip cap
        tip, ft = sc.tip_pose(theta_deg)
        tdir = np.array([np.cos(ft), np.sin(ft)])
        tn = np.array([-np.sin(ft), np.cos(ft)])
        cap = np.array([tip + h2 * tn, tip + h2 * tn + sc.block_mm * tdir,
                        tip - h2 * tn + sc.block_mm * tdir, tip - h2 * tn])
        self._poly(img, cap, (200, 200, 205))
        # markers and dots
        self._paste_marker(img, 0, (-sc.block_mm / 2, 0.0), 0.0)
        self._paste_marker(img, 1, tip + sc.block_mm / 2 * tdir, ft)
        r = sc.dot_mm / 2
        ang = np.linspace(0, 2 * np.pi, 40, endpoint=False)
        circle = np.stack([np.cos(ang), np.sin(ang)], axis=1) * r
        self._poly(img, circle, (40, 190, 40))
        self._poly(img, tip + circle, (200, 40, 200))
        if hide_tip:   # a finger-like occluder over the tip marker
            cm = tip + sc.block_mm / 2 * tdir
            occ = cm + np.stack([np.cos(ang) * 16, np.sin(ang) * 13], axis=1)
            self._poly(img, occ, (95, 120, 150))
        if led_on is not None:
            circ = np.asarray(sc.led_mm) + np.stack([np.cos(ang), np.sin(ang)], axis=1) * 4.0
            self._poly(img, circ, (70, 70, 255) if led_on else (55, 55, 60))
        return img


# --------------------------------------------------------------------------- session
@dataclass(frozen=True)
class SynthSettings:
    """Settings of a synthetic session (see ``python -m calibration synth --help``).

    Attributes
    ----------
    profile : str
        Angle profile spec (:func:`angle_profile`).
    duration_s : float
        Video length (s).
    fps : float
        Frame rate (frames/s).
    max_angle_deg : float
        Largest bend of the built-in profiles (deg).
    camera : SynthCamera
        Camera (size, yaw, distortion).
    blur_px : float
        Gaussian blur sigma (px); 0 for none.
    noise : float
        Gaussian pixel noise sigma (grey levels).
    lighting : float
        Relative amplitude of the slow global lighting change (0 for none).
    hide_fraction : float
        Fraction of frames in which the tip marker is covered.
    offset_s : float
        Clock offset: camera time = offset_s + (1 + drift) * sensor time (s).
    drift_ppm : float
        Sensor clock drift (ppm).
    sensor_hz : float
        Sensor sampling rate on the board clock (Hz).
    law : VoltageLaw
        Voltage law.
    led : bool
        Draw a sync LED driven by the board and log it.
    codec : str
        FourCC of the AVI video (``MJPG`` or ``XVID``).
    calib_images : int
        Also render this many checkerboard views for intrinsics plus one board
        image in the bending plane (0: none).
    seed : int
        Random seed.
    mirror : bool
        Flip every video frame horizontally (a mirrored camera placement: the actuator
        bends the other way in the image; ``truth.csv`` keeps the positive bend). The
        marker tiles are drawn mirrored before the flip, so the ArUco markers read as
        real ones would (they turn the other way, unmirrored); ``color.json`` holds the
        mirrored base direction for the colour dots.
    """

    profile: str = "staircase"
    duration_s: float = 12.0
    fps: float = 30.0
    max_angle_deg: float = 180.0
    camera: SynthCamera = field(default_factory=SynthCamera)
    blur_px: float = 0.7
    noise: float = 2.0
    lighting: float = 0.12
    hide_fraction: float = 0.0
    offset_s: float = -0.837
    drift_ppm: float = 0.0
    sensor_hz: float = 100.0
    law: VoltageLaw = field(default_factory=VoltageLaw)
    led: bool = False
    codec: str = "MJPG"
    calib_images: int = 0
    seed: int = 1
    scene: Scene = field(default_factory=Scene)
    mirror: bool = False

    def __post_init__(self) -> None:
        def need(ok: bool, option: str, value, expected: str) -> None:
            if not ok:
                raise CalibrationError(f"{option} {value!r}: expected {expected}")

        finite = np.isfinite
        need(finite(self.duration_s) and self.duration_s > 0, "--duration", self.duration_s, "seconds > 0")
        need(finite(self.fps) and self.fps > 0, "--fps", self.fps, "frames per second > 0")
        if not self.duration_s * self.fps <= 1e6:
            raise CalibrationError(f"--duration {self.duration_s:g} s at --fps {self.fps:g} makes "
                                   f"{self.duration_s * self.fps:.3g} frames; expected at most 1e6 frames "
                                   "(shorten --duration or lower --fps)")
        need(16 <= self.camera.width <= 8192 and 16 <= self.camera.height <= 8192, "--size",
             f"{self.camera.width}x{self.camera.height}", "WxH with each side 16-8192 px")
        need(0.0 <= self.hide_fraction <= 1.0, "--hide-fraction", self.hide_fraction, "a fraction in [0, 1]")
        need(finite(self.noise) and self.noise >= 0, "--noise", self.noise, "grey levels >= 0")
        need(finite(self.blur_px) and self.blur_px >= 0, "--blur", self.blur_px, "pixels >= 0")
        need(finite(self.max_angle_deg), "--max-angle", self.max_angle_deg, "a finite angle (deg)")
        need(finite(self.camera.yaw_deg) and abs(self.camera.yaw_deg) < 80, "--camera-yaw",
             self.camera.yaw_deg, "degrees within (-80, 80)")
        need(finite(self.offset_s) and finite(self.drift_ppm), "--offset/--drift-ppm",
             (self.offset_s, self.drift_ppm), "finite numbers")
        need(isinstance(self.codec, str) and len(self.codec) == 4, "--codec", self.codec,
             "a four-character code such as MJPG or XVID")
        need(self.calib_images >= 0, "--calib-images", self.calib_images, "a count >= 0")
        need(isinstance(self.seed, int) and 0 <= self.seed <= 2**32 - 1, "--seed", self.seed,
             "an integer in [0, 4294967295] (a numpy random seed)")


INTRINSICS_BOARD = (9, 6)
INTRINSICS_SQUARE_MM = 25.0
PLANE_BOARD = (9, 6)
PLANE_SQUARE_MM = 10.0


def _finish(img: np.ndarray, st: SynthSettings, gain: float, vignette: np.ndarray,
            noise_buf: np.ndarray) -> np.ndarray:
    f = img.astype(np.float32)
    if st.blur_px > 0:
        f = cv2.GaussianBlur(f, (0, 0), st.blur_px)
    f *= (gain * vignette)[..., None]
    if st.noise > 0:
        cv2.randn(noise_buf, 0.0, st.noise)
        f += noise_buf
    f += 0.5
    np.clip(f, 0, 255, out=f)
    return f.astype(np.uint8)


def render_intrinsics_views(cam: SynthCamera, n: int, seed: int = 0) -> list[np.ndarray]:
    """Grey checkerboard views at varied poses, for ``calibration camera``."""
    rng = np.random.default_rng(seed)
    tex, origin = checkerboard_texture(INTRINSICS_BOARD, INTRINSICS_SQUARE_MM, 4.0, 15.0)
    k = cam.matrix
    f = k[0, 0]
    bw = (INTRINSICS_BOARD[0] - 1) * INTRINSICS_SQUARE_MM
    bh = (INTRINSICS_BOARD[1] - 1) * INTRINSICS_SQUARE_MM
    views = []
    tries = 0
    while len(views) < n and tries < 20 * n:
        tries += 1
        z = f * bw / (cam.width * rng.uniform(0.45, 0.65))
        cx = rng.uniform(-0.22, 0.22) * cam.width * z / f
        cy = rng.uniform(-0.2, 0.2) * cam.height * z / f
        r = _rot_x(rng.uniform(-28, 28)) @ _rot_y(rng.uniform(-28, 28)) @ \
            _rot_z(rng.uniform(-15, 15))
        t = np.array([cx, cy, z]) - r @ np.array([bw / 2, bh / 2, 0.0])
        maps = plane_remap(cam.width, cam.height, k, cam.dist, r, t, origin, 4.0)
        img = render_plane(tex, maps, border=(120, 120, 120))
        img = cv2.GaussianBlur(img, (0, 0), 0.6)
        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        from .camera import find_board
        if find_board(gray, INTRINSICS_BOARD) is not None:
            views.append(gray)
    return views


def target_texture(target, ppm: float, margin_mm: float) -> tuple[np.ndarray, tuple[float, float]]:
    """Texture (BGR) of any :class:`~calibration.targets.Target` in its own board frame; (image, origin_mm).

    The texture pixel (i, j) centre is board point ``origin + (j, i) / ppm``, the frame of
    ``target.object_points()``: a chessboard's first inner corner, a grid's first centre,
    a ChArUco board's outer corner at (0, 0).
    """
    if target.pattern == "chessboard":
        return checkerboard_texture(tuple(target.size), target.square_mm, ppm, margin_mm)
    if target.pattern == "charuco":
        cols, rows = target.size
        w_mm, h_mm = cols * target.square_mm, rows * target.square_mm
        m = int(round(margin_mm * ppm))
        wpx, hpx = int(round(w_mm * ppm)) + 2 * m, int(round(h_mm * ppm)) + 2 * m
        img = target.charuco_board().generateImage((wpx, hpx), marginSize=m, borderBits=1)
        img = np.where(img > 127, 235, 25).astype(np.uint8)
        return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR), (0.5 / ppm - m / ppm, 0.5 / ppm - m / ppm)
    obj = target.object_points()[:, :2]
    radius = 0.3 * target.square_mm if target.pattern == "circles" else 0.4 * target.square_mm
    lo = obj.min(axis=0) - radius - margin_mm
    hi = obj.max(axis=0) + radius + margin_mm
    wpx, hpx = (int(v) for v in np.ceil((hi - lo) * ppm))
    img = np.full((hpx, wpx), 235, np.uint8)
    shift = 4  # subpixel drawing: coordinates in 1/16 px
    for x, y in obj:
        c = (int(round((x - lo[0]) * ppm * 2 ** shift)), int(round((y - lo[1]) * ppm * 2 ** shift)))
        cv2.circle(img, c, int(round(radius * ppm * 2 ** shift)), 25, -1, cv2.LINE_AA, shift)
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR), (float(lo[0]), float(lo[1]))


def render_target_views(cam: SynthCamera, target, n: int, seed: int = 0, blur_px: float = 0.8,
                        noise: float = 2.0, max_tilt_deg: float = 28.0, cover: float = 0.0
                        ) -> list[np.ndarray]:
    """Grey views of ``target`` at random poses through ``cam`` (distortion included), blurred and noisy.

    Each view is kept only if ``target.detect`` finds it. ``cover`` > 0 hides a random
    band of that fraction of the board (ChArUco is meant to survive it).
    """
    rng = np.random.default_rng(seed)
    ppm = 6.0
    tex, origin = target_texture(target, ppm, 0.6 * target.square_mm)
    obj = target.object_points()[:, :2]
    lo, hi = obj.min(axis=0), obj.max(axis=0)
    bw, bh = hi - lo
    k = cam.matrix
    f = k[0, 0]
    views: list[np.ndarray] = []
    tries = 0
    while len(views) < n and tries < 20 * n:
        tries += 1
        z = f * max(bw, bh * cam.width / cam.height) / (cam.width * rng.uniform(0.5, 0.7))
        cx = rng.uniform(-0.2, 0.2) * cam.width * z / f
        cy = rng.uniform(-0.18, 0.18) * cam.height * z / f
        r = _rot_x(rng.uniform(-max_tilt_deg, max_tilt_deg)) @ _rot_y(rng.uniform(-max_tilt_deg, max_tilt_deg)) \
            @ _rot_z(rng.uniform(-15, 15))
        t = np.array([cx, cy, z]) - r @ np.array([lo[0] + bw / 2, lo[1] + bh / 2, 0.0])
        view_tex = tex
        if cover > 0:
            view_tex = tex.copy()
            w = int(cover * tex.shape[1])
            x0 = int(rng.uniform(0, tex.shape[1] - w))
            view_tex[:, x0:x0 + w] = 150
        maps = plane_remap(cam.width, cam.height, k, cam.dist, r, t, origin, ppm)
        img = cv2.cvtColor(render_plane(view_tex, maps, border=(120, 120, 120)), cv2.COLOR_BGR2GRAY)
        img = img.astype(np.float32)
        if blur_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), blur_px)
        if noise > 0:
            img += rng.normal(0.0, noise, img.shape).astype(np.float32)
        gray = np.clip(img + 0.5, 0, 255).astype(np.uint8)
        if target.detect(gray) is not None:
            views.append(gray)
    return views


def render_plane_board(cam: SynthCamera, centre_mm: tuple[float, float] = (45.0, 25.0)
                       ) -> np.ndarray:
    """Grey image of a checkerboard lying in the bending plane, seen by the rig camera."""
    tex, origin = checkerboard_texture(PLANE_BOARD, PLANE_SQUARE_MM, 8.0, 8.0)
    bw = (PLANE_BOARD[0] - 1) * PLANE_SQUARE_MM
    bh = (PLANE_BOARD[1] - 1) * PLANE_SQUARE_MM
    r, t = cam.plane_pose()
    # board frame -> plane: translation only
    shift = np.array([centre_mm[0] - bw / 2, centre_mm[1] - bh / 2, 0.0])
    maps = plane_remap(cam.width, cam.height, cam.matrix, cam.dist, r, t + r @ shift,
                       origin, 8.0)
    img = render_plane(tex, maps, border=(150, 150, 150))
    return cv2.cvtColor(cv2.GaussianBlur(img, (0, 0), 0.6), cv2.COLOR_BGR2GRAY)


def _sensor_log(st: SynthSettings, rng: np.random.Generator, t_cam: np.ndarray,
                theta: np.ndarray) -> tuple[pd.DataFrame, np.ndarray | None]:
    """The sensor board's log on its own clock (``t_s``, ``volts``, ``adc``[, ``led``]): the bend through the
    play operator (hysteresis) and the voltage law, quantised with ADC noise; with ``st.led``, the LED the
    board switches at random intervals and its state at each camera frame (else None)."""
    drift = st.drift_ppm * 1e-6
    t_sensor = np.arange(0.0, (st.duration_s + 0.6 - st.offset_s) / (1 + drift),
                         1.0 / st.sensor_hz)
    t_sensor_cam = st.offset_s + (1 + drift) * t_sensor
    if st.profile.startswith("list:"):
        theta_s = np.interp(t_sensor_cam, t_cam, theta)
    else:
        theta_s = angle_profile(st.profile, t_sensor_cam, st.duration_s, st.max_angle_deg)
    law = st.law
    eff = play_operator(theta_s, law.hysteresis_deg)
    full = 2 ** law.adc_bits - 1
    code = np.round(law.volts(eff) / law.vcc * full + rng.normal(0, law.noise_lsb, eff.size))
    code = np.clip(code, 0, full).astype(int)
    sensor = pd.DataFrame({"t_s": np.round(t_sensor, 6), "volts": code * law.vcc / full,
                           "adc": code})
    if not st.led:
        return sensor, None
    on = np.zeros(t_sensor.size, bool)
    tk = 0.7
    while tk < t_sensor[-1]:
        on |= (t_sensor >= tk) & (t_sensor < tk + 0.25)
        tk += rng.uniform(1.2, 2.6)
    sensor["led"] = on.astype(int)
    # LED state at each frame time (board drives it on its own clock)
    ts_of_frame = (t_cam - st.offset_s) / (1 + drift)
    idx = np.clip(np.searchsorted(t_sensor, ts_of_frame, side="right") - 1, 0, None)
    return sensor, on[idx] & (ts_of_frame >= 0)


def _render_video(video: Path, st: SynthSettings, theta: np.ndarray, hidden: np.ndarray,
                  led_cam: np.ndarray | None, t_cam: np.ndarray, progress: bool) -> Path:
    """Render every frame (the scene on the plane, seen through the camera, lit, vignetted, noisy) into
    ``video``, written atomically."""
    from study.common.cli import progress as progress_bar

    cam = st.camera
    renderer = SceneRenderer(st.scene, ppm=max(3.0, 2.5 * cam.width / cam.fov_mm), mirror_markers=st.mirror)
    r, t = cam.plane_pose()
    maps = plane_remap(cam.width, cam.height, cam.matrix, cam.dist, r, t, renderer.origin,
                       renderer.ppm)
    yy, xx = np.mgrid[0:cam.height, 0:cam.width]
    rr2 = ((xx - cam.width * 0.3) ** 2 + (yy - cam.height * 0.4) ** 2) / (cam.width ** 2)
    vignette = (1.0 - 0.35 * rr2).astype(np.float32)
    noise_buf = np.zeros((cam.height, cam.width, 3), np.float32)
    cv2.setRNGSeed(st.seed)
    with atomic_path(video) as tmp:
        tmp_avi = tmp.with_suffix(".avi")
        writer = cv2.VideoWriter(str(tmp_avi), cv2.VideoWriter_fourcc(*st.codec), st.fps,
                                 (cam.width, cam.height))
        if not writer.isOpened():
            raise CalibrationError(f"{video}: cannot open a {st.codec} video writer")
        try:
            for i in progress_bar(range(len(theta)), quiet=not progress, desc="synth", unit="frame"):
                tex = renderer.draw(theta[i], hide_tip=bool(hidden[i]),
                                    led_on=None if led_cam is None else bool(led_cam[i]))
                img = render_plane(tex, maps)
                gain = 1.0 + st.lighting * np.sin(2 * np.pi * t_cam[i] / 5.3 + 0.4)
                frame = _finish(img, st, gain, vignette, noise_buf)
                writer.write(cv2.flip(frame, 1) if st.mirror else frame)
        finally:
            writer.release()
        os.replace(tmp_avi, tmp)
    return video


def _calibration_images(cdir: Path, st: SynthSettings, pb: np.ndarray) -> tuple[Path, float]:
    """Write ``calib/board_XX.png`` (intrinsics views) and ``calib/plane.png``; return the plane image and the
    base direction (deg) of the image points ``pb`` in the board frame that ``calibrate_plane`` will produce."""
    from .camera import CameraModel, calibrate_plane

    cam = st.camera
    cdir.mkdir(exist_ok=True)
    for j, g in enumerate(render_intrinsics_views(cam, st.calib_images, st.seed)):
        with atomic_path(cdir / f"board_{j:02d}.png") as tmp:
            cv2.imwrite(str(tmp.with_suffix(".png")), g)
            os.replace(tmp.with_suffix(".png"), tmp)
    plane_img = render_plane_board(cam)
    with atomic_path(cdir / "plane.png") as tmp:
        cv2.imwrite(str(tmp.with_suffix(".png")), plane_img)
        os.replace(tmp.with_suffix(".png"), tmp)
    true_cam = CameraModel(cam.matrix, cam.dist, (cam.width, cam.height))
    pm = calibrate_plane(cdir / "plane.png", PLANE_BOARD, PLANE_SQUARE_MM, true_cam)
    q = pm.to_plane(pb, true_cam)
    return cdir / "plane.png", float(np.degrees(np.arctan2(*(q[1] - q[0])[::-1])))


def synthesize(out_dir: str | os.PathLike[str], st: SynthSettings = SynthSettings(),
               progress: bool = True) -> dict[str, Path]:
    """Render a synthetic session into ``out_dir``; returns the written files by role.

    With ``progress``, a bar over the frames is shown on stderr when it is a terminal.

    Writes ``video.avi``, ``sensor.csv`` (t_s, volts, adc[, led]), ``truth.csv`` (per
    frame: frame, t_s, angle_deg, tip_hidden), ``truth.json`` (clock offset and drift,
    law, camera, settings), ``color.json`` (dot thresholds and base direction) and,
    with ``calib_images``, ``calib/board_XX.png`` and ``calib/plane.png``.
    """
    check_profile(st.profile)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(st.seed)
    cam = st.camera
    n_frames = int(round(st.duration_s * st.fps))
    if n_frames < 1:
        raise CalibrationError("synth: duration and fps give no frames")
    frame_idx = np.arange(n_frames)
    t_cam = frame_idx / st.fps
    theta = angle_profile(st.profile, t_cam, st.duration_s, st.max_angle_deg, frame_idx)
    hidden = rng.random(n_frames) < st.hide_fraction
    drift = st.drift_ppm * 1e-6

    sensor, led_cam = _sensor_log(st, rng, t_cam, theta)
    video = _render_video(out / "video.avi", st, theta, hidden, led_cam, t_cam, progress)
    law = st.law
    files = {"video": video}
    files["sensor"] = write_csv(out / "sensor.csv", sensor)
    truth = pd.DataFrame({"frame": frame_idx, "t_s": t_cam, "angle_deg": theta,
                          "tip_hidden": hidden.astype(int)})
    files["truth_csv"] = write_csv(out / "truth.csv", truth)

    # ---- colour config: base tangent direction as seen in the image (and in the plane)
    from .angles import ColorSettings
    pb = cam.project(np.array([[0.0, 0.0], [1.0, 0.0]]))
    base_dir_img = float(np.degrees(np.arctan2(*(pb[1] - pb[0])[::-1])))
    base_dir_plane = None
    if st.calib_images > 0:
        files["plane_image"], base_dir_plane = _calibration_images(out / "calib", st, pb)
    if st.mirror:   # x -> W - 1 - x turns a direction phi into 180 - phi
        base_dir_img, base_dir_plane = 180.0 - base_dir_img, None
    color = ColorSettings(base_direction_deg=base_dir_img,
                          base_direction_plane_deg=base_dir_plane)
    files["color"] = write_text(out / "color.json", json.dumps(color.to_dict(), indent=2) + "\n")

    led_px = cam.project(np.array([st.scene.led_mm]))[0]
    meta = {
        "schema": TRUTH_SCHEMA,
        "synthetic": True,
        "offset_s": st.offset_s, "drift": drift,
        "clock_convention": "t_camera = offset_s + (1 + drift) * t_sensor",
        "law": asdict(law),
        "camera_matrix": cam.matrix.tolist(), "dist_coeffs": cam.dist.tolist(),
        "led_roi": [int(led_px[0]) - 4, int(led_px[1]) - 4, 9, 9] if st.led else None,
        "n_frames": n_frames,
        "settings": json.loads(json.dumps(asdict(st), default=str)),
    }
    if not st.mirror:   # unmirrored sessions keep the truth.json of data/samples byte-identical
        meta["settings"].pop("mirror")
    files["truth_json"] = write_text(out / "truth.json", json.dumps(meta, indent=2) + "\n")
    return files
