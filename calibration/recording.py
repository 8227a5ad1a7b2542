"""Rerun recording of a calibration run (``DIR/calibration.rrd``).

Entities
--------
``video/frame``            every k-th video frame (JPEG), with ``video/frame/base``,
                           ``video/frame/tip`` (detected marker outlines or dots) and
                           ``video/frame/angle`` (measured angle as a label);
``series/before_sync/...`` angle (camera clock) and volts (raw sensor clock);
``series/after_sync/...``  angle and volts with the sensor mapped to the camera clock,
                           and the angle predicted from the volts by the fit;
``fit/...``                scatter of angle against volts with the fitted curve(s), drawn in
                           a 2-D view (x: 10 mV per unit, y: -deg);
``report``                 the fit report (markdown).

Timeline ``time``: camera clock, integer nanoseconds.
"""

from __future__ import annotations

import hashlib
import os
import warnings
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from .angles import AngleResult, iter_frames
from .files import atomic_path
from .pipeline import FitRun

APP_ID = "softsmc-calibration"


def _ns(t_s: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(t_s, dtype=float) * 1e9).astype("int64").astype("timedelta64[ns]")


def _series(rec: rr.RecordingStream, entity: str, t_s: np.ndarray, values: np.ndarray) -> None:
    ok = np.isfinite(values) & np.isfinite(t_s)
    rec.send_columns(entity, indexes=[rr.TimeColumn("time", duration=_ns(t_s[ok]))],
                     columns=rr.Scalars.columns(scalars=np.asarray(values, float)[ok]))


def blueprint() -> rrb.Blueprint:
    """Layout: video with overlays and report; series before/after sync; fit scatter."""
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Spatial2DView(name="video + detected markers", origin="video"),
                rrb.Spatial2DView(name="fit: angle vs volts", origin="fit"),
                rrb.TextDocumentView(name="report", origin="report"),
                column_shares=[2, 2, 1],
            ),
            # angle (deg) and volts (V) on separate axes: on one axis the volts would be a flat line
            rrb.Grid(
                rrb.TimeSeriesView(name="before sync: angle (camera clock)", origin="series/before_sync",
                                   contents=["$origin/angle_deg"]),
                rrb.TimeSeriesView(name="before sync: volts (sensor clock)", origin="series/before_sync",
                                   contents=["$origin/volts"]),
                rrb.TimeSeriesView(name="after sync: angle measured and from volts", origin="series/after_sync",
                                   contents=["$origin/angle_deg", "$origin/angle_from_volts"]),
                rrb.TimeSeriesView(name="after sync: volts (camera clock)", origin="series/after_sync",
                                   contents=["$origin/volts"]),
                grid_columns=2,
            ),
            row_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="time"),
        collapse_panels=True,
    )


def _recording_id(*parts: str) -> str:
    return hashlib.sha256("|".join(parts).encode()).hexdigest()[:32]


def write_recording(path: str | os.PathLike[str], video: str | os.PathLike[str],
                    angles: AngleResult, run: FitRun, report_text: str,
                    every: int = 5, jpeg_quality: int = 70, max_width: int = 640,
                    quiet: bool = False) -> Path:
    """Write the ``.rrd`` atomically (a progress bar on stderr when it is a terminal, unless ``quiet``).

    Parameters
    ----------
    every : int
        Log every this many video frames as an image (others only as data).
    jpeg_quality : int
        JPEG quality of the logged frames (1-100).
    max_width : int
        Frames wider than this (px) are downscaled (overlays are scaled too).
    """
    path = Path(path)
    sync = run.sync
    fit = run.fit
    model = fit.model
    t_cam = angles.table["t_s"].to_numpy(float)
    ang = angles.table["angle_deg"].to_numpy(float)
    ts = run.sensor["t_s"].to_numpy(float)
    volts = run.sensor["volts"].to_numpy(float)
    with atomic_path(path) as tmp:
        rid = _recording_id(str(video), str(len(t_cam)), f"{sync.offset_s:.9f}")
        with rr.RecordingStream(APP_ID, recording_id=rid) as rec:
            rec.save(str(tmp), default_blueprint=blueprint())
            rec.log("report", rr.TextDocument("```\n" + report_text + "\n```",
                                              media_type=rr.MediaType.MARKDOWN), static=True)
            rec.send_property("calibration", rr.AnyValues(
                offset_s=sync.offset_s, drift=sync.drift, sync_method=sync.method,
                degree=model.degree, kind=model.kind, rmse_deg=model.stats["rmse_deg"]))
            # ---- series
            styles = {
                "series/before_sync/angle_deg": ("angle (deg, camera clock)", [230, 120, 30]),
                "series/before_sync/volts": ("volts (V, sensor clock)", [40, 120, 230]),
                "series/after_sync/angle_deg": ("angle measured (deg)", [230, 120, 30]),
                "series/after_sync/volts": ("volts (V, on camera clock)", [40, 120, 230]),
                "series/after_sync/angle_from_volts": ("angle from volts (deg)", [40, 170, 60]),
            }
            for ent, (name, col) in styles.items():
                rec.log(ent, rr.SeriesLines(names=[name], colors=[col], widths=[1.5]),
                        static=True)
            _series(rec, "series/before_sync/angle_deg", t_cam, ang)
            _series(rec, "series/before_sync/volts", ts, volts)
            _series(rec, "series/after_sync/angle_deg", t_cam, ang)
            ts_cam = sync.to_camera(ts)
            _series(rec, "series/after_sync/volts", ts_cam, volts)
            inside = (volts >= model.valid_volts[0]) & (volts <= model.valid_volts[1])
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                pred = model(volts[inside])
            _series(rec, "series/after_sync/angle_from_volts", ts_cam[inside], pred)
            # ---- fit scatter (2-D view; x = volts / 10 mV, y = -angle)
            xy = np.column_stack([fit.volts * 100.0, -fit.angle])
            cols = np.where(fit.branch[:, None] > 0, [[220, 60, 60]], [[60, 110, 220]])
            rec.log("fit/data", rr.Points2D(xy, colors=cols.astype(np.uint8), radii=0.35),
                    static=True)
            vv = np.linspace(*model.valid_volts, 200)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                curves = {"fit/curve": (model(vv), [20, 20, 20])}
                for b, col in (("inflate", [150, 0, 0]), ("deflate", [0, 0, 150])):
                    if b in model.branches:
                        curves[f"fit/curve_{b}"] = (model(vv, branch=b), col)
            for ent, (yy, col) in curves.items():
                rec.log(ent, rr.LineStrips2D([np.column_stack([vv * 100.0, -yy])], colors=[col],
                                             radii=0.2), static=True)
            v0, v1 = model.valid_volts
            a0, a1 = float(np.min(fit.angle)), float(np.max(fit.angle))
            ticks_v = np.round(np.linspace(v0, v1, 5), 2)
            ticks_a = np.round(np.linspace(a0, a1, 5), -1)
            rec.log("fit/axes", rr.Points2D(
                np.vstack([np.column_stack([ticks_v * 100.0, np.full(5, -a0 + 8)]),
                           np.column_stack([np.full(5, v0 * 100.0 - 8), -ticks_a])]),
                labels=[f"{v:.2f} V" for v in ticks_v] + [f"{a:.0f}°" for a in ticks_a],
                radii=0.3, colors=[[120, 120, 120]]), static=True)
            # ---- video frames with overlays
            from study.cli import progress

            det = angles.detections
            for i, t, frame in progress(iter_frames(video), quiet=quiet, total=len(t_cam),
                                        desc="recording", unit="frame"):
                if i % every:
                    continue
                scale = min(1.0, max_width / frame.shape[1])
                if scale < 1.0:
                    import cv2
                    frame = cv2.resize(frame, None, fx=scale, fy=scale,
                                       interpolation=cv2.INTER_AREA)
                rec.set_time("time", duration=np.timedelta64(int(round(t * 1e9)), "ns"))
                rec.log("video/frame", rr.Image(frame, color_model="BGR").compress(
                    jpeg_quality=jpeg_quality))
                d = det.get(i, {})
                for role, col in (("base", [0, 200, 255]), ("tip", [255, 60, 200])):
                    pts = d.get(role)
                    if pts is None:
                        rec.log(f"video/frame/{role}", rr.Clear(recursive=False))
                    elif np.asarray(pts).size == 2:
                        rec.log(f"video/frame/{role}", rr.Points2D([np.asarray(pts) * scale],
                                                                   colors=[col], radii=4))
                    else:
                        p = np.asarray(pts) * scale
                        rec.log(f"video/frame/{role}", rr.LineStrips2D(
                            [np.vstack([p, p[:1]])], colors=[col], radii=1.5))
                a = ang[i] if i < ang.size else float("nan")
                where = d.get("tip", d.get("base"))
                anchor = (np.asarray(where).reshape(-1, 2).mean(axis=0) * scale
                          if where is not None else np.array([10.0, 20.0]))
                status = angles.table["status"].iat[i]
                label = f"{a:.1f}°" if np.isfinite(a) else f"no angle ({status})"
                rec.log("video/frame/angle", rr.Points2D([anchor + [0, -25]], labels=[label],
                                                         radii=0.5, colors=[[255, 255, 0]]))
    return path
