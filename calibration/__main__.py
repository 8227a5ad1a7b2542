"""Command line of the flex-sensor calibration: ``python -m calibration <command> ...``.

Commands: ``camera`` (intrinsics), ``plane`` (bending-plane homography), ``angles``
(bend angle per video frame), ``fit`` (sync + volts->angle fit), ``run`` (angles +
fit + report + Rerun recording), ``synth`` (synthetic session), ``accuracy``
(accuracy tables on synthetic sessions).
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

from .errors import CalibrationError


def _add_angle_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--camera", metavar="camera.json", help="intrinsics (undistortion, pnp)")
    p.add_argument("--plane", metavar="plane.json", help="bending-plane homography")
    p.add_argument("--method", choices=["aruco", "color"], default="aruco",
                   help="ArUco markers (default) or coloured dots")
    p.add_argument("--pose", choices=["auto", "plane", "pnp", "image"], default="auto",
                   help="ArUco orientation: plane homography, per-marker solvePnP, or image "
                        "(auto: plane if --plane, pnp if --camera, else image)")
    p.add_argument("--color-config", metavar="color.json",
                   help="HSV thresholds and base direction for --method color")
    p.add_argument("--flip-sign", action="store_true",
                   help="negate angles (inflation bends the other way in the image)")
    p.add_argument("--marker-mm", type=float, default=18.0,
                   help="ArUco black-square side in mm (pnp only; default 18)")
    p.add_argument("--led-roi", metavar="X,Y,W,H",
                   help="image box (px) of a sync LED; adds an 'led' column")


def _add_fit_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--degree", type=int, help="fixed polynomial degree (default: by CV)")
    p.add_argument("--max-degree", type=int, default=7, help="largest degree tried by CV")
    p.add_argument("--branches", action="store_true",
                   help="also fit separate inflate/deflate branches (hysteresis)")
    p.add_argument("--sync", choices=["auto", "led", "xcorr", "fixed"], default="auto",
                   help="clock sync: LED edges (auto if both files have 'led'), "
                        "cross-correlation, or fixed --offset/--drift-ppm")
    p.add_argument("--offset", type=float, default=0.0,
                   help="camera time at sensor time 0, s (with --sync fixed)")
    p.add_argument("--drift-ppm", type=float, default=0.0, help="clock drift (with --sync fixed)")
    p.add_argument("--max-offset", type=float, default=30.0,
                   help="largest clock offset searched, s (default 30)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--drift", dest="drift", action="store_true", default=None,
                   help="always estimate drift (default: when the overlap is >= 60 s)")
    g.add_argument("--no-drift", dest="drift", action="store_false", help="offset only")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m calibration",
        description="Camera-based flex-sensor calibration: bend angle from video, "
                    "voltage->angle fit.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("camera", help="camera intrinsics from checkerboard images",
                       description="Calibrate intrinsics with cv2.calibrateCamera.")
    p.add_argument("images", nargs="+", help="checkerboard images")
    p.add_argument("--board", required=True, help="inner corners COLSxROWS, e.g. 9x6")
    p.add_argument("--square-mm", type=float, required=True, help="square size (mm)")
    p.add_argument("--out", required=True, help="output camera.json")

    p = sub.add_parser("plane", help="bending-plane homography from a checkerboard image",
                       description="Homography from image to the bending plane, from one image "
                                   "of a checkerboard lying in that plane.")
    p.add_argument("image")
    p.add_argument("--board", required=True, help="inner corners COLSxROWS, e.g. 9x6")
    p.add_argument("--square-mm", type=float, required=True, help="square size (mm)")
    p.add_argument("--camera", metavar="camera.json", help="undistort first (recommended)")
    p.add_argument("--out", required=True, help="output plane.json")

    p = sub.add_parser("angles", help="bend angle for every video frame",
                       description="Bend angle per frame (timestamps from the video clock).")
    p.add_argument("video")
    _add_angle_options(p)
    p.add_argument("--out", required=True, help="output angles.csv")

    p = sub.add_parser("fit", help="synchronise clocks and fit volts -> angle",
                       description="Synchronise camera and sensor clocks, fit volts->angle.")
    p.add_argument("--angles", required=True, help="angles.csv from 'angles'")
    p.add_argument("--sensor", required=True, help="sensor CSV (t_s, volts[, led])")
    _add_fit_options(p)
    p.add_argument("--out", required=True, help="output calibration.json")

    p = sub.add_parser("run", help="angles + fit + report + Rerun recording",
                       description="Both steps; writes angles.csv, calibration.json, "
                                   "report.txt, fit.png and calibration.rrd into DIR.")
    p.add_argument("video")
    p.add_argument("sensor")
    _add_angle_options(p)
    _add_fit_options(p)
    p.add_argument("--every", type=int, default=5,
                   help="log every k-th frame as an image in the recording (default 5)")
    p.add_argument("--out", required=True, metavar="DIR")

    p = sub.add_parser("synth", help="render a synthetic calibration session",
                       description="Synthetic video + sensor log + ground truth.")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--angles", default="staircase",
                   help="profile: staircase, triangle, sine, list:A,B,... or CSV(t_s,angle_deg)")
    p.add_argument("--duration", type=float, default=12.0, help="seconds (default 12)")
    p.add_argument("--fps", type=float, default=30.0)
    p.add_argument("--size", default="640x480", help="WxH (default 640x480)")
    p.add_argument("--max-angle", type=float, default=180.0, help="deg (default 180)")
    p.add_argument("--camera-yaw", type=float, default=0.0, help="deg off square-on (default 0)")
    p.add_argument("--k1", type=float, default=-0.25, help="radial distortion k1")
    p.add_argument("--k2", type=float, default=0.06, help="radial distortion k2")
    p.add_argument("--noise", type=float, default=2.0, help="pixel noise sigma (grey levels)")
    p.add_argument("--blur", type=float, default=0.7, help="Gaussian blur sigma (px)")
    p.add_argument("--lighting", type=float, default=0.12, help="lighting change amplitude")
    p.add_argument("--hide-fraction", type=float, default=0.0,
                   help="fraction of frames with the tip marker covered")
    p.add_argument("--offset", type=float, default=-0.837,
                   help="clock offset: t_camera = offset + (1+drift) t_sensor (s)")
    p.add_argument("--drift-ppm", type=float, default=0.0)
    p.add_argument("--hysteresis", type=float, default=3.0, help="play width (deg)")
    p.add_argument("--led", action="store_true", help="draw and log a sync LED")
    p.add_argument("--codec", default="MJPG", help="AVI fourcc: MJPG (default) or XVID")
    p.add_argument("--calib-images", type=int, default=0,
                   help="also render N checkerboard views + a plane board image")
    p.add_argument("--seed", type=int, default=1)

    p = sub.add_parser("accuracy", help="accuracy tables on synthetic sessions",
                       description="Angle error vs angle and camera yaw, with and without "
                                   "undistortion/homography; clock offset and law recovery.")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--quick", action="store_true", help="fewer cases (for a smoke run)")
    return parser


def _angle_settings(args):
    from .angles import AngleSettings, ColorSettings
    roi = None
    if args.led_roi:
        try:
            roi = tuple(int(v) for v in args.led_roi.split(","))
            assert len(roi) == 4
        except (ValueError, AssertionError):
            raise CalibrationError(f"--led-roi: expected X,Y,W,H, got {args.led_roi!r}") from None
    color = ColorSettings.load(args.color_config) if args.color_config else ColorSettings()
    return AngleSettings(method=args.method, pose=args.pose, flip_sign=args.flip_sign,
                         marker_mm=args.marker_mm, color=color, led_roi=roi)


def _models(args):
    from .camera import CameraModel, PlaneModel
    cam = CameraModel.load(args.camera) if args.camera else None
    plane = PlaneModel.load(args.plane) if args.plane else None
    return cam, plane


def _fit_settings(args):
    from .fit import FitSettings
    from .sync import SyncSettings
    fs = FitSettings(degree=args.degree, max_degree=args.max_degree, branches=args.branches)
    ss = SyncSettings(method=args.sync, max_offset_s=args.max_offset, drift=args.drift,
                      offset_s=args.offset, drift_value=args.drift_ppm * 1e-6)
    return fs, ss


def _do_angles(args, out_csv: Path):
    from .angles import extract_angles
    from .files import write_csv
    cam, plane = _models(args)
    res = extract_angles(args.video, _angle_settings(args), cam, plane)
    write_csv(out_csv, res.table)
    n = len(res.table)
    print(f"angles: {n - res.n_failed} of {n} frames measured, {res.n_failed} failed "
          f"(method {res.table['method'].iat[0]})")
    return res


def _cmd_camera(args) -> None:
    from .camera import calibrate_camera, parse_board
    cam = calibrate_camera(args.images, parse_board(args.board), args.square_mm)
    cam.save(args.out)
    print(f"camera: {cam.n_images} of {len(args.images)} views used, RMS reprojection "
          f"{cam.rms_px:.3f} px, fx {cam.matrix[0, 0]:.1f} px")
    print(f"wrote {args.out}")


def _cmd_plane(args) -> None:
    from .camera import CameraModel, calibrate_plane, parse_board
    cam = CameraModel.load(args.camera) if args.camera else None
    pm = calibrate_plane(args.image, parse_board(args.board), args.square_mm, cam)
    pm.save(args.out)
    print(f"plane: board residual {pm.rms_mm:.3f} mm RMS "
          f"({'undistorted' if pm.undistorted else 'raw'} pixels)")
    print(f"wrote {args.out}")


def _cmd_angles(args) -> None:
    _do_angles(args, Path(args.out))
    print(f"wrote {args.out}")


def _fit_and_save(args, angles_csv, out_json, extra_sources=None):
    from .pipeline import fit_files
    from .report import format_report
    fs, ss = _fit_settings(args)
    run = fit_files(angles_csv, args.sensor, fs, ss, extra_sources)
    run.fit.model.save(out_json)
    text = format_report(run.fit)
    print(text)
    return run, text


def _cmd_fit(args) -> None:
    _fit_and_save(args, args.angles, args.out)
    print(f"wrote {args.out}")


def _cmd_run(args) -> None:
    from .files import write_text
    from .recording import write_recording
    from .report import plot_fit
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    res = _do_angles(args, out / "angles.csv")
    staged = out / ".calibration.json.staged"
    try:
        run, text = _fit_and_save(args, out / "angles.csv", staged,
                                  {"video": str(Path(args.video))})
        written = [out / "angles.csv"]
        written.append(write_text(out / "report.txt", text + "\n"))
        written.append(plot_fit(run.fit, out / "fit.png"))
        print("recording: writing calibration.rrd", file=sys.stderr, flush=True)
        written.append(write_recording(out / "calibration.rrd", args.video, res, run, text,
                                       every=max(1, args.every)))
        # calibration.json last: its presence marks a complete run
        staged.replace(out / "calibration.json")
        written.append(out / "calibration.json")
    finally:
        if staged.exists():
            staged.unlink()
    print(f"done in {time.perf_counter() - t0:.1f} s; wrote:")
    for p in written:
        print(f"  {p}")


def _cmd_synth(args) -> None:
    from .synth import SynthCamera, SynthSettings, VoltageLaw, synthesize
    try:
        w, h = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise CalibrationError(f"--size: expected WxH, got {args.size!r}") from None
    st = SynthSettings(profile=args.angles, duration_s=args.duration, fps=args.fps,
                       max_angle_deg=args.max_angle,
                       camera=SynthCamera(width=w, height=h, yaw_deg=args.camera_yaw,
                                          k1=args.k1, k2=args.k2),
                       blur_px=args.blur, noise=args.noise, lighting=args.lighting,
                       hide_fraction=args.hide_fraction, offset_s=args.offset,
                       drift_ppm=args.drift_ppm, law=VoltageLaw(hysteresis_deg=args.hysteresis),
                       led=args.led, codec=args.codec, calib_images=args.calib_images,
                       seed=args.seed)
    files = synthesize(args.out, st)
    print("synth: wrote")
    for role, p in files.items():
        print(f"  {p}  ({role})")


def _cmd_accuracy(args) -> None:
    from .accuracy import run_accuracy
    path = run_accuracy(args.out, quick=args.quick)
    print(path.read_text(encoding="utf-8"))
    print(f"wrote {path}")


def _show_warning(message, category, filename, lineno, file=None, line=None):
    print(f"warning: {message}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    handler = globals()[f"_cmd_{args.command}"]
    old = warnings.showwarning
    warnings.showwarning = _show_warning
    try:
        handler(args)
    except CalibrationError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    finally:
        warnings.showwarning = old
    return 0


if __name__ == "__main__":
    sys.exit(main())
