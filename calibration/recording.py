"""Rerun recording of a calibration run (``DIR/calibration.rrd``).

Tabs of the default blueprint (:func:`blueprint`; side panels and the time panel
collapsed, the timeline paused):

``Sync``    the video with the detected markers, and two plots of the bend angle on one
            linked time axis: *before sync* (the measured angle on the camera clock and the
            angle the fit gives from the volts on the raw sensor clock, so the clock offset
            shows as a horizontal shift) and *after sync* (both on the camera clock);
``Fit``     the fit as a plot with axes (angle against volts, inflating and deflating frames
            and each fitted curve named in a legend, residuals below; drawn by
            :func:`calibration.report.fit_image` in colours for the dark background) and the
            residuals over time;
``Volts``   the raw voltage on the sensor clock and mapped to the camera clock;
``Report``  the fit report.

Entities
--------
``video/frame``                        every k-th video frame (JPEG), with ``video/frame/base``,
                                       ``video/frame/tip`` (marker outlines or dots) and
                                       ``video/frame/angle`` (the measured angle as a label);
``series/before_sync/angle_deg``       measured angle, camera clock (deg);
``series/before_sync/angle_from_volts`` the fit applied to the volts, raw sensor clock (deg);
``series/before_sync/volts``           volts, raw sensor clock (V);
``series/after_sync/angle_deg``        measured angle, camera clock (deg);
``series/after_sync/angle_from_volts`` the fit applied to the volts, sensor mapped to the camera clock;
``series/after_sync/volts``            volts, camera clock (V);
``series/residual/inflate|deflate``    measured minus fitted angle at the paired frames (deg);
``fit/plot``                           the fit plot (RGB image);
``report``                             the fit report (markdown).

Timeline ``time``: camera clock, integer nanoseconds. The viewer opens with its time cursor
at the start of the timeline, so nothing is logged outside the video's span (first to last
frame time): sensor samples before it (a negative clock offset maps the first ones to
negative camera time) or after it are left out of the recording (they are in the sensor
file). So the file opens on the first frame, not on an empty video pane, and every time
plot autoscales to the same range: the before- and after-sync plots line up (their x axes
are linked too).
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
TIMELINE = "time"
#: series name and colour (Okabe-Ito, readable on the viewer's dark background) per entity
SERIES = {
    "series/before_sync/angle_deg": ("angle measured (camera clock)", (230, 159, 0)),
    "series/before_sync/angle_from_volts": ("angle from volts (sensor clock)", (86, 180, 233)),
    "series/before_sync/volts": ("volts (sensor clock)", (86, 180, 233)),
    "series/after_sync/angle_deg": ("angle measured", (230, 159, 0)),
    "series/after_sync/angle_from_volts": ("angle from volts (synchronised)", (86, 180, 233)),
    "series/after_sync/volts": ("volts (on the camera clock)", (0, 158, 115)),
}
RESIDUALS = {
    "series/residual/inflate": ("residual, inflating", (230, 159, 0)),
    "series/residual/deflate": ("residual, deflating", (86, 180, 233)),
}
TABS = ("Sync", "Fit", "Volts", "Report")


def _ns(t_s: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(t_s, dtype=float) * 1e9).astype("int64").astype("timedelta64[ns]")


def _series(rec: rr.RecordingStream, entity: str, t_s: np.ndarray, values: np.ndarray,
            window: tuple[float, float] = (-np.inf, np.inf)) -> None:
    t_s = np.asarray(t_s, dtype=float)
    values = np.asarray(values, dtype=float)
    ok = np.isfinite(values) & np.isfinite(t_s) & (t_s >= window[0]) & (t_s <= window[1])
    rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=_ns(t_s[ok]))],
                     columns=rr.Scalars.columns(scalars=values[ok]))


def _plot(name: str, contents: list[str], legend=rrb.Corner2D.LeftTop) -> rrb.TimeSeriesView:
    # every time plot follows one global x range: before and after sync line up, so the offset shows
    return rrb.TimeSeriesView(name=name, origin="/", contents=contents, plot_legend=legend,
                              axis_x=rrb.TimeAxis(link=rrb.components.LinkAxis.LinkToGlobal))


def blueprint() -> rrb.Blueprint:
    """Default layout: tabs Sync, Fit, Volts, Report (see the module docstring)."""
    sync = rrb.Horizontal(
        rrb.Spatial2DView(name="video + detected markers", origin="video"),
        rrb.Vertical(
            _plot("before sync: angle (deg)", ["series/before_sync/angle_deg",
                                              "series/before_sync/angle_from_volts"]),
            _plot("after sync: angle (deg)", ["series/after_sync/angle_deg",
                                             "series/after_sync/angle_from_volts"]),
        ),
        column_shares=[2, 3], name=TABS[0])
    fit = rrb.Horizontal(
        rrb.Spatial2DView(name="fit: angle vs volts", origin="fit"),
        _plot("residual (deg) over time", ["series/residual/inflate", "series/residual/deflate"]),
        column_shares=[3, 2], name=TABS[1])
    volts = rrb.Vertical(
        _plot("volts (V), sensor clock", ["series/before_sync/volts"]),
        _plot("volts (V), camera clock", ["series/after_sync/volts"]),
        name=TABS[2])
    report = rrb.TextDocumentView(name=TABS[3], origin="report")
    return rrb.Blueprint(
        rrb.Tabs(sync, fit, volts, report, active_tab=0),
        rrb.TimePanel(state="collapsed", timeline=TIMELINE, play_state="paused"),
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
            # ---- series, within the video's time span (the viewer opens at the earliest time, and
            # every plot then spans the same first-to-last frame range: before and after sync line up)
            t0 = (float(t_cam[0]), float(t_cam[-1])) if t_cam.size else (-np.inf, np.inf)
            for ent, (name, col) in {**SERIES, **RESIDUALS}.items():
                style = (rr.SeriesPoints(names=[name], colors=[col], marker_sizes=[2.0])
                         if ent in RESIDUALS else rr.SeriesLines(names=[name], colors=[col], widths=[2.0]))
                rec.log(ent, style, static=True)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                from_volts = np.asarray(model(volts), dtype=float)
            # outside the calibrated range the polynomial extrapolates (and may run off the plot)
            from_volts[(volts < model.valid_volts[0]) | (volts > model.valid_volts[1])] = np.nan
            ts_cam = sync.to_camera(ts)
            _series(rec, "series/before_sync/angle_deg", t_cam, ang, t0)
            _series(rec, "series/before_sync/angle_from_volts", ts, from_volts, t0)
            _series(rec, "series/before_sync/volts", ts, volts, t0)
            _series(rec, "series/after_sync/angle_deg", t_cam, ang, t0)
            _series(rec, "series/after_sync/angle_from_volts", ts_cam, from_volts, t0)
            _series(rec, "series/after_sync/volts", ts_cam, volts, t0)
            res = fit.angle - fit.predicted
            for ent, sign in (("series/residual/inflate", 1), ("series/residual/deflate", -1)):
                m = fit.branch == sign
                _series(rec, ent, fit.t[m], res[m], t0)
            # ---- the fit as a plot with axes and a legend
            from .report import fit_image
            rec.log("fit/plot", rr.Image(fit_image(fit), color_model="RGB"), static=True)
            # ---- video frames with overlays
            from study.common.cli import progress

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
                rec.set_time(TIMELINE, duration=np.timedelta64(int(round(t * 1e9)), "ns"))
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
