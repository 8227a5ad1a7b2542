"""Planar geometry of the bend angle.

All 2-D angles use image-like axes: x to the right, y downwards, and an angle is
measured from +x towards +y (clockwise as seen on screen). The bend angle of the
actuator is the rotation of the tip tangent relative to the base tangent.
"""

from __future__ import annotations

import numpy as np

#: Marker corners in the marker's own frame (ArUco order: top-left, top-right,
#: bottom-right, bottom-left; y downwards), for a unit side.
UNIT_SQUARE = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])


def wrap_deg(angle: np.ndarray | float, lower: float = -90.0) -> np.ndarray | float:
    """Wrap angles (deg) into ``[lower, lower + 360)``."""
    return (np.asarray(angle) - lower) % 360.0 + lower


def square_orientation(corners: np.ndarray) -> tuple[float, float]:
    """In-plane orientation of a square from its four corners.

    Fits a similarity (rotation, scale, translation) from :data:`UNIT_SQUARE` to
    the corners by least squares (Procrustes).

    Parameters
    ----------
    corners : (4, 2) array
        Corners in ArUco order, in any planar units (px or mm).

    Returns
    -------
    angle_deg : float
        Rotation of the square's x axis from +x towards +y (deg).
    residual : float
        RMS distance of the corners from the fitted square (same units as input).
    """
    p = np.asarray(corners, dtype=float).reshape(4, 2)
    pc = p - p.mean(axis=0)
    zp = pc[:, 0] + 1j * pc[:, 1]
    zq = UNIT_SQUARE[:, 0] + 1j * UNIT_SQUARE[:, 1]
    a = np.sum(zp * np.conj(zq)) / np.sum(np.abs(zq) ** 2)  # scale * exp(i*angle)
    fit = a * zq
    residual = float(np.sqrt(np.mean(np.abs(zp - fit) ** 2)))
    return float(np.degrees(np.angle(a))), residual


def relative_rotation_deg(base_deg: float, tip_deg: float, lower: float = -90.0) -> float:
    """Rotation of the tip relative to the base (deg), wrapped into ``[lower, lower+360)``."""
    return float(wrap_deg(tip_deg - base_deg, lower))


def chord_angle_deg(base_xy: np.ndarray, tip_xy: np.ndarray, base_direction_deg: float,
                    lower: float = -90.0) -> float:
    """Bend angle of a constant-curvature arc from its two end points.

    For an arc the chord from base to tip leaves the base at half the bend angle
    from the base tangent, so ``theta = 2 * atan2(perpendicular, along)`` of the
    chord expressed in the base frame.

    Parameters
    ----------
    base_xy, tip_xy : (2,) arrays
        End points of the arc (same planar frame and units).
    base_direction_deg : float
        Direction of the base tangent in that frame (deg, from +x towards +y).
    lower : float
        Lower end of the output range (deg).

    Returns
    -------
    float
        Bend angle (deg).
    """
    d = np.asarray(tip_xy, dtype=float) - np.asarray(base_xy, dtype=float)
    phi = np.radians(base_direction_deg)
    along = d[0] * np.cos(phi) + d[1] * np.sin(phi)
    perp = -d[0] * np.sin(phi) + d[1] * np.cos(phi)
    return float(wrap_deg(2.0 * np.degrees(np.arctan2(perp, along)), lower))


def in_plane_rotation_deg(r_base: np.ndarray, r_tip: np.ndarray) -> float:
    """Rotation (deg) of the tip marker relative to the base marker about the marker normal.

    ``r_base`` and ``r_tip`` are marker-to-camera rotation matrices from
    ``solvePnP`` with object points whose y axis points up (the OpenCV marker
    convention); the sign is returned in the y-down convention of this module.
    """
    r_rel = np.asarray(r_base).T @ np.asarray(r_tip)
    return float(-np.degrees(np.arctan2(r_rel[1, 0], r_rel[0, 0])))
