"""Command line of the flex-sensor calibration: ``python -m calibration <command> ...``.

Commands: ``camera`` (intrinsics), ``plane`` (bending-plane homography), ``angles``
(bend angle per video frame), ``fit`` (sync + volts->angle fit), ``run`` (angles +
fit + report + Rerun recording), ``synth`` (synthetic session), ``accuracy``
(accuracy tables on synthetic sessions).

Every output is checked before any work starts: folders by the shared ownership rule
(:func:`study.common.io.atomic_dir`), single files by :func:`calibration.files.check_file_out`.
A user error is one line ``error: ...`` and exit status 2; Ctrl-C / SIGTERM remove
partial outputs and exit 130 / 143 (:func:`study.common.cli.run_main`).
"""

from __future__ import annotations

import argparse
import math
import shlex
import sys
import time
import warnings
from pathlib import Path

from .errors import CalibrationError

FILE_OUT = ("missing folders are created; an existing file is replaced only if it is empty or was written "
            "by this package as {kind} (otherwise refused, untouched); never an input")
DIR_OUT = ("output folder, written completely before it replaces an existing one; an existing folder "
           "is replaced only if it is empty or was written by this package (its .softsmc-manifest.json "
           "lists every file); a folder holding anything else is refused, untouched")


class _Formatter(argparse.ArgumentDefaultsHelpFormatter):
    """Show ``(default: X)`` for options that take a value and have a default."""

    def _get_help_string(self, action):
        if action.default is None or action.default is argparse.SUPPRESS or action.nargs == 0:
            return action.help
        return super()._get_help_string(action)


def _add_angle_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--camera", metavar="camera.json", help="intrinsics (undistortion, pnp)")
    p.add_argument("--plane", metavar="plane.json", help="bending-plane homography")
    p.add_argument("--method", choices=["aruco", "color"], default="aruco",
                   help="ArUco markers or coloured dots")
    p.add_argument("--pose", choices=["auto", "plane", "pnp", "image"], default="auto",
                   help="ArUco orientation: plane homography, per-marker solvePnP, or image "
                        "(auto: plane if --plane, pnp if --camera, else image)")
    p.add_argument("--color-config", metavar="color.json",
                   help="HSV thresholds and base direction for --method color")
    p.add_argument("--direction", choices=["auto", "cw", "ccw"], default="auto",
                   help="angle sign: cw = positive when the tip turns from image +x towards +y (clockwise "
                        "on screen), ccw = the opposite, auto = the sign that makes the bend positive "
                        "(largest excursion from the first frame); applied to the unwrapped angles")
    p.add_argument("--flip-sign", action="store_true",
                   help="negate angles, the same as --direction ccw")
    p.add_argument("--marker-mm", type=float, default=18.0,
                   help="ArUco black-square side in mm (pnp only)")
    p.add_argument("--led-roi", metavar="X,Y,W,H",
                   help="image box (px) of a sync LED; adds an 'led' column")


def _add_fit_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--degree", type=int, help="fixed polynomial degree (default: chosen by CV)")
    p.add_argument("--max-degree", type=int, default=7, help="largest degree tried by CV")
    p.add_argument("--branches", action="store_true",
                   help="also fit separate inflate/deflate branches (hysteresis)")
    p.add_argument("--sync", choices=["auto", "led", "xcorr", "fixed"], default="auto",
                   help="clock sync: LED edges (auto if both files have 'led'), "
                        "cross-correlation, or fixed --offset/--drift-ppm")
    p.add_argument("--offset", type=float,
                   help="camera time at sensor time 0, s (required with --sync fixed)")
    p.add_argument("--drift-ppm", type=float, default=0.0, help="clock drift (with --sync fixed)")
    p.add_argument("--max-offset", type=float, default=30.0, help="largest clock offset searched, s")
    p.add_argument("--max-rmse", type=float, default=5.0,
                   help="refuse the fit (nothing written) when its residual RMSE exceeds this, deg")
    p.add_argument("--force", action="store_true",
                   help="write the calibration even when a quality gate fails (sensor time unit, sync "
                        "credibility, angle range, branch points, --max-rmse); it is marked "
                        "'gates': {'passed': false, ...}, a warning is printed per failed gate, and readers "
                        "(VoltageToAngle.load) refuse it unless told to allow it")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--drift", dest="drift", action="store_true", default=None,
                   help="always estimate drift (default: when the overlap is >= 60 s)")
    g.add_argument("--no-drift", dest="drift", action="store_false", help="offset only")


def _add_target_options(p: argparse.ArgumentParser) -> None:
    from .targets import CORNER_METHODS, PATTERNS
    p.add_argument("--pattern", choices=PATTERNS, default="chessboard",
                   help="target: chessboard, symmetric (circles) or asymmetric (acircles) circle grid, ChArUco")
    p.add_argument("--board", required=True,
                   help="COLSxROWS: inner corners (chessboard, e.g. 9x6), circles per row x rows (circles, "
                        "acircles, e.g. 4x11), squares (charuco, e.g. 5x7)")
    p.add_argument("--square-mm", type=float, required=True,
                   help="square side (chessboard, charuco), centre spacing (circles), row spacing (acircles: "
                        "centres of a row are twice that apart), mm")
    p.add_argument("--marker-mm", type=float, help="ChArUco marker side, mm (required with --pattern charuco)")
    p.add_argument("--dictionary", default="DICT_4X4_50", help="ChArUco ArUco dictionary (OpenCV name)")
    p.add_argument("--charuco-legacy", action="store_true",
                   help="ChArUco layout of OpenCV < 4.6 (differs only for an even number of rows)")
    p.add_argument("--corners", choices=CORNER_METHODS, default="sb",
                   help="chessboard corners: sb = findChessboardCornersSB (CALIB_CB_ACCURACY); subpix = "
                        "findChessboardCorners + cornerSubPix, as OpenCV's calibration sample")
    p.add_argument("--subpix-window", type=int, default=11,
                   help="cornerSubPix half-window (px) with --corners subpix")


def _target(args):
    from .targets import Target, parse_size
    if args.pattern != "charuco" and args.marker_mm is not None:
        raise CalibrationError(f"--marker-mm is for --pattern charuco, not {args.pattern}")
    return Target(pattern=args.pattern, size=parse_size(args.board, "--board"),
                  square_mm=_positive("--square-mm", args.square_mm), marker_mm=args.marker_mm,
                  dictionary=args.dictionary, legacy=args.charuco_legacy, corners=args.corners,
                  subpix_window=args.subpix_window)


def _add_quiet(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quiet", action="store_true",
                   help="no progress bars (they are only shown when stderr is a terminal)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m calibration",
        description="Camera-based flex-sensor calibration: bend angle from video, "
                    "voltage->angle fit. Errors: one line 'error: ...', exit status 2.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    def add(name: str, help_text: str, description: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=help_text, description=description, formatter_class=_Formatter)

    p = add("camera", "camera intrinsics from views of a calibration target",
            "Calibrate intrinsics with cv2.calibrateCamera (flags CALIB_FIX_K3 | CALIB_USE_LU, as OpenCV's "
            "calibration sample); writes camera.json with every view's RMS reprojection error. Outlier views "
            "are dropped (see --outlier-factor) and the camera calibrated again once on the rest.")
    p.add_argument("images", nargs="+", help="images of the target")
    _add_target_options(p)
    p.add_argument("--outlier-factor", type=float, default=3.0,
                   help="drop a view whose RMS reprojection error exceeds this many times the median view "
                        "error and 0.5 px; 0 keeps every view")
    p.add_argument("--free-k3", action="store_true", help="also estimate k3 (default: fixed at 0, as OpenCV's sample)")
    p.add_argument("--out", required=True, metavar="camera.json",
                   help="output file; " + FILE_OUT.format(kind="a camera file"))

    p = add("plane", "bending-plane homography from an image of a target in that plane",
            "Homography from image to the bending plane, from one image of a calibration target lying "
            "in that plane; writes plane.json.")
    p.add_argument("image")
    _add_target_options(p)
    p.add_argument("--camera", metavar="camera.json", help="undistort first (recommended)")
    p.add_argument("--out", required=True, metavar="plane.json",
                   help="output file; " + FILE_OUT.format(kind="a plane file"))

    p = add("angles", "bend angle for every video frame",
            "Bend angle per frame (timestamps from the video clock); writes angles.csv.")
    p.add_argument("video")
    _add_angle_options(p)
    p.add_argument("--out", required=True, metavar="angles.csv",
                   help="output file (its provenance goes to the sidecar angles.csv.json beside it); "
                        + FILE_OUT.format(kind="an angles CSV (its sidecar holds the CSV's SHA-256)"))
    _add_quiet(p)

    p = add("fit", "synchronise clocks and fit volts -> angle",
            "Synchronise camera and sensor clocks, fit volts->angle; writes calibration.json.")
    p.add_argument("--angles", required=True, help="angles.csv from 'angles'")
    p.add_argument("--sensor", required=True, help="sensor CSV (t_s, volts[, led])")
    _add_fit_options(p)
    p.add_argument("--out", required=True, metavar="calibration.json",
                   help="output file; " + FILE_OUT.format(kind="a calibration file"))

    p = add("run", "angles + fit + report + Rerun recording",
            "Both steps; writes angles.csv (and its sidecar angles.csv.json), calibration.json, report.txt, "
            "fit.png and calibration.rrd into DIR. The inputs and DIR are checked before the video is read.")
    p.add_argument("video")
    p.add_argument("sensor", help="sensor CSV (t_s, volts[, led])")
    _add_angle_options(p)
    _add_fit_options(p)
    p.add_argument("--every", type=int, default=5,
                   help="log every k-th frame as an image in the recording")
    p.add_argument("--out", required=True, metavar="DIR", help=DIR_OUT)
    _add_quiet(p)

    p = add("synth", "render a synthetic calibration session",
            "Synthetic video + sensor log + ground truth.")
    p.add_argument("--out", required=True, metavar="DIR", help=DIR_OUT)
    _add_synth_options(p)
    _add_quiet(p)

    p = add("accuracy", "accuracy tables on synthetic sessions",
            "Angle error vs angle and camera yaw, with and without undistortion/homography; "
            "clock offset and law recovery. Writes accuracy.md and accuracy.json into DIR.")
    p.add_argument("--out", required=True, metavar="DIR", help=DIR_OUT)
    p.add_argument("--quick", action="store_true", help="fewer cases (for a smoke run)")
    _add_quiet(p)
    return parser


def _add_synth_options(p: argparse.ArgumentParser) -> None:
    """The session ``synth`` renders: profile, clip, camera, image quality, clocks, sensor law, LED, seed."""
    p.add_argument("--angles", default="staircase",
                   help="profile: staircase, triangle, sine, list:A,B,... (deg, one per frame) or "
                        "a CSV with columns t_s, angle_deg")
    p.add_argument("--duration", type=float, default=12.0, help="seconds")
    p.add_argument("--fps", type=float, default=30.0, help="frames per second")
    p.add_argument("--size", default="640x480", help="WxH (px)")
    p.add_argument("--max-angle", type=float, default=180.0, help="deg")
    p.add_argument("--camera-yaw", type=float, default=0.0, help="deg off square-on")
    p.add_argument("--k1", type=float, default=-0.25, help="radial distortion k1")
    p.add_argument("--k2", type=float, default=0.06, help="radial distortion k2")
    p.add_argument("--noise", type=float, default=2.0, help="pixel noise sigma (grey levels)")
    p.add_argument("--blur", type=float, default=0.7, help="Gaussian blur sigma (px)")
    p.add_argument("--lighting", type=float, default=0.12, help="lighting change amplitude")
    p.add_argument("--hide-fraction", type=float, default=0.0,
                   help="fraction of frames with the tip marker covered")
    p.add_argument("--offset", type=float, default=-0.837,
                   help="clock offset: t_camera = offset + (1+drift) t_sensor (s)")
    p.add_argument("--drift-ppm", type=float, default=0.0, help="sensor clock drift (ppm)")
    p.add_argument("--hysteresis", type=float, default=3.0, help="play width (deg)")
    p.add_argument("--led", action="store_true", help="draw and log a sync LED")
    p.add_argument("--codec", default="MJPG", help="AVI fourcc: MJPG or XVID")
    p.add_argument("--calib-images", type=int, default=0,
                   help="also render N checkerboard views + a plane board image")
    p.add_argument("--seed", type=int, default=1, help="random seed")


# ---------------------------------------------------------------- option checks (before any work)
def _positive(option: str, value: float) -> float:
    if not (math.isfinite(value) and value > 0):
        raise CalibrationError(f"{option} {value!r}: expected a finite number > 0")
    return value


def _angle_settings(args):
    from .angles import AngleSettings, ColorSettings
    roi = None
    if args.led_roi:
        try:
            roi = tuple(int(v) for v in args.led_roi.split(","))
            if len(roi) != 4 or min(roi) < 0 or roi[2] < 1 or roi[3] < 1:
                raise ValueError
        except ValueError:
            raise CalibrationError(f"--led-roi {args.led_roi!r}: expected X,Y,W,H in pixels "
                                   "(integers, W and H at least 1)") from None
    _positive("--marker-mm", args.marker_mm)
    if args.flip_sign and args.direction == "cw":
        raise CalibrationError("--flip-sign contradicts --direction cw; give one of them")
    color = ColorSettings.load(args.color_config) if args.color_config else ColorSettings()
    return AngleSettings(method=args.method, pose=args.pose, flip_sign=args.flip_sign,
                         direction=args.direction,
                         marker_mm=args.marker_mm, color=color, led_roi=roi)


def _models(args):
    from .camera import CameraModel, PlaneModel
    cam = CameraModel.load(args.camera) if args.camera else None
    plane = PlaneModel.load(args.plane) if args.plane else None
    return cam, plane


def _fit_settings(args):
    from .fit import FitSettings
    from .sync import SyncSettings
    if args.degree is not None and args.degree < 1:
        raise CalibrationError(f"--degree {args.degree}: expected an integer >= 1")
    if args.max_degree < 1:
        raise CalibrationError(f"--max-degree {args.max_degree}: expected an integer >= 1")
    _positive("--max-offset", args.max_offset)
    _positive("--max-rmse", args.max_rmse)
    if args.sync == "fixed" and args.offset is None:
        raise CalibrationError("--sync fixed: --offset S is required (camera time at sensor time 0, s)")
    offset = 0.0 if args.offset is None else args.offset
    for option, value in (("--offset", offset), ("--drift-ppm", args.drift_ppm)):
        if not math.isfinite(value):
            raise CalibrationError(f"{option} {value!r}: expected a finite number")
    fs = FitSettings(degree=args.degree, max_degree=args.max_degree, branches=args.branches,
                     max_rmse_deg=args.max_rmse)
    if args.degree is not None and args.degree > fs.degree_cap:
        raise CalibrationError(f"--degree {args.degree}: expected at most {fs.degree_cap}")
    ss = SyncSettings(method=args.sync, max_offset_s=args.max_offset, drift=args.drift,
                      offset_s=offset, drift_value=args.drift_ppm * 1e-6)
    return fs, ss


def _inputs(*paths) -> list[Path]:
    return [Path(p) for p in paths if p]


def _command(args) -> str:
    return "python -m calibration " + shlex.join(args._argv)


# ---------------------------------------------------------------- commands
def _cmd_camera(args) -> None:
    from .camera import CAMERA_SCHEMA, calibrate_camera
    from .files import check_file_out
    target = _target(args)
    if not (math.isfinite(args.outlier_factor) and args.outlier_factor >= 0):
        raise CalibrationError(f"--outlier-factor {args.outlier_factor!r}: expected a finite number >= 0")
    inputs = _inputs(*args.images)
    out = check_file_out(args.out, schema=CAMERA_SCHEMA, inputs=inputs)
    cam = calibrate_camera(args.images, target, fix_k3=not args.free_k3, outlier_factor=args.outlier_factor)
    cam.save(check_file_out(out, schema=CAMERA_SCHEMA, inputs=inputs))
    missing = [v.image for v in cam.views if v.status == "not_found"]
    if missing:
        warnings.warn(f"{target.describe()} not found in {len(missing)} of {len(args.images)} image(s): "
                      + ", ".join(missing[:4]) + (" ..." if len(missing) > 4 else ""), stacklevel=1)
    dropped = sum(v.status == "dropped" for v in cam.views)
    print(f"camera: {target.describe()}, {cam.n_images} of {len(args.images)} views used ({dropped} dropped "
          f"as outlier(s), {len(missing)} without the target), RMS reprojection {cam.rms_px:.3f} px, "
          f"fx {cam.matrix[0, 0]:.1f} px, fy {cam.matrix[1, 1]:.1f} px, cx {cam.matrix[0, 2]:.1f} px, "
          f"cy {cam.matrix[1, 2]:.1f} px")
    for v in cam.views:
        err = "-" if not math.isfinite(v.rms_px) else f"{v.rms_px:.3f} px"
        print(f"  {v.image}: {err} ({v.status}, {v.n_points} points)")
    print(f"wrote {out}")


def _cmd_plane(args) -> None:
    from .camera import PLANE_SCHEMA, CameraModel, calibrate_plane
    from .files import check_file_out
    target = _target(args)
    cam = CameraModel.load(args.camera) if args.camera else None
    inputs = _inputs(args.image, args.camera)
    out = check_file_out(args.out, schema=PLANE_SCHEMA, inputs=inputs)
    pm = calibrate_plane(args.image, target, camera=cam)
    pm.save(check_file_out(out, schema=PLANE_SCHEMA, inputs=inputs))
    print(f"plane: {target.describe()}, {pm.n_points} points, board residual {pm.rms_mm:.3f} mm RMS "
          f"({'undistorted' if pm.undistorted else 'raw'} pixels)")
    print(f"wrote {out}")


def _gates_note(model) -> str:
    if model.passed_gates:
        return ""
    return (f" -- FAILED quality gates ({', '.join(model.gates['failed'])}), written only because of --force; "
            "readers refuse it unless allowed")


def _print_angles(res) -> None:
    n = len(res.table)
    declared = res.container_frames
    cut = f" (the container declares {declared} frames)" if declared and declared > n else ""
    print(f"angles: {n - res.n_failed} of {n} frames measured{cut}, {res.n_failed} failed "
          f"(method {res.table['method'].iat[0]}, direction {res.direction})")


def _cmd_angles(args) -> None:
    from .angles import extract_angles, open_video
    from .files import ANGLES_SCHEMA, check_file_out, write_angles_csv
    settings = _angle_settings(args)
    cam, plane = _models(args)
    inputs = _inputs(args.video, args.camera, args.plane, args.color_config)
    out = check_file_out(args.out, schema=ANGLES_SCHEMA, inputs=inputs)
    open_video(args.video).release()
    res = extract_angles(args.video, settings, cam, plane, quiet=args.quiet)
    write_angles_csv(check_file_out(out, schema=ANGLES_SCHEMA, inputs=inputs), res.table)
    _print_angles(res)
    print(f"wrote {out}")


def _cmd_fit(args) -> None:
    from .files import check_file_out, read_angles_csv, read_sensor_csv
    from .model import SCHEMA
    from .pipeline import fit_tables
    from .report import format_report
    fs, ss = _fit_settings(args)
    inputs = _inputs(args.angles, args.sensor)
    out = check_file_out(args.out, schema=SCHEMA, inputs=inputs)
    angles, sensor = read_angles_csv(args.angles), read_sensor_csv(args.sensor)
    run = fit_tables(angles, sensor, fs, ss, {"angles": args.angles, "sensor": args.sensor},
                     names=(args.angles, args.sensor), force=args.force)
    run.fit.model.save(check_file_out(out, schema=SCHEMA, inputs=inputs))
    print(format_report(run.fit))
    print(f"wrote {out}" + _gates_note(run.fit.model))


def _cmd_run(args) -> None:
    from study.common.io import atomic_dir

    from .angles import extract_angles, open_video
    from .files import check_angles_table, read_sensor_csv, write_angles_csv, write_text
    from .pipeline import fit_tables
    from .recording import write_recording
    from .report import format_report, plot_fit
    t0 = time.perf_counter()
    # every input and option is checked before the video is read
    settings = _angle_settings(args)
    cam, plane = _models(args)
    fs, ss = _fit_settings(args)
    if args.every < 1:
        raise CalibrationError(f"--every {args.every}: expected an integer >= 1")
    sensor = read_sensor_csv(args.sensor)
    open_video(args.video).release()
    inputs = _inputs(args.video, args.sensor, args.camera, args.plane, args.color_config)
    names = ("angles.csv", "angles.csv.json", "calibration.json", "report.txt", "fit.png", "calibration.rrd")
    with atomic_dir(args.out, command=_command(args), inputs=inputs) as tmp:
        out = Path(args.out).expanduser().resolve()
        res = extract_angles(args.video, settings, cam, plane, quiet=args.quiet)
        _print_angles(res)
        write_angles_csv(tmp / "angles.csv", res.table)
        angles = check_angles_table(res.table, f"{args.video} (measured angles)")
        sources = {"angles": str(Path(args.out) / "angles.csv"), "sensor": str(Path(args.sensor)),
                   "video": str(Path(args.video))}
        run = fit_tables(angles, sensor, fs, ss, sources,
                         names=(f"{args.video} (measured angles)", str(args.sensor)), force=args.force)
        run.fit.model.save(tmp / "calibration.json")
        text = format_report(run.fit)
        print(text)
        write_text(tmp / "report.txt", text + "\n")
        plot_fit(run.fit, tmp / "fit.png")
        write_recording(tmp / "calibration.rrd", args.video, res, run, text, every=args.every,
                        quiet=args.quiet)
    print(f"done in {time.perf_counter() - t0:.1f} s; wrote into {out}{_gates_note(run.fit.model)}:")
    for name in names:
        print(f"  {out / name}")


def _cmd_synth(args) -> None:
    from study.common.io import atomic_dir

    from .synth import SynthCamera, SynthSettings, VoltageLaw, check_profile, synthesize
    try:
        w, h = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise CalibrationError(f"--size {args.size!r}: expected WxH in pixels, e.g. 640x480") from None
    profile_csv = check_profile(args.angles)
    st = SynthSettings(profile=args.angles, duration_s=args.duration, fps=args.fps,
                       max_angle_deg=args.max_angle,
                       camera=SynthCamera(width=w, height=h, yaw_deg=args.camera_yaw,
                                          k1=args.k1, k2=args.k2),
                       blur_px=args.blur, noise=args.noise, lighting=args.lighting,
                       hide_fraction=args.hide_fraction, offset_s=args.offset,
                       drift_ppm=args.drift_ppm, law=VoltageLaw(hysteresis_deg=args.hysteresis),
                       led=args.led, codec=args.codec, calib_images=args.calib_images,
                       seed=args.seed)
    with atomic_dir(args.out, command=_command(args), inputs=_inputs(profile_csv)) as tmp:
        out = Path(args.out).expanduser().resolve()
        files = synthesize(tmp, st, progress=not args.quiet)
    print(f"synth: wrote into {out}:")
    for role, p in files.items():
        print(f"  {out / Path(p).relative_to(tmp)}  ({role})")


def _cmd_accuracy(args) -> None:
    from study.common.io import atomic_dir

    from .accuracy import run_accuracy
    with atomic_dir(args.out, command=_command(args)) as tmp:
        out = Path(args.out).expanduser().resolve()
        path = run_accuracy(tmp, quick=args.quick, quiet=args.quiet)
        text = path.read_text(encoding="utf-8")
    print(text)
    print(f"wrote {out / 'accuracy.md'} and {out / 'accuracy.json'}")


def _show_warning(message, category, filename, lineno, file=None, line=None):
    print(f"warning: {message}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    try:
        from study.common.cli import run_main
        from study.common.io import StudyError
    except KeyboardInterrupt:  # a Ctrl-C during the start-up imports: one line, exit 130, no traceback
        print("interrupted (SIGINT) while starting: nothing was written", file=sys.stderr)
        return 130

    exiting = argv is None  # the real command line (not a test calling main([...]))
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    args._argv = argv
    handler = globals()[f"_cmd_{args.command}"]
    old = warnings.showwarning
    warnings.showwarning = _show_warning
    try:
        return run_main(lambda: handler(args), (CalibrationError, StudyError), exiting=exiting)
    finally:
        warnings.showwarning = old


if __name__ == "__main__":
    sys.exit(main())
