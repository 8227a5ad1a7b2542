"""Accuracy of the calibration chain on synthetic sessions (``python -m calibration accuracy``).

Writes ``DIR/accuracy.md`` (the tables pasted into docs/calibration.md) and
``DIR/accuracy.json``. Everything is rendered through real video files.
"""

from __future__ import annotations

import json
import os
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from .angles import AngleSettings, ColorSettings, extract_angles
from .camera import CameraModel, calibrate_camera, calibrate_plane
from .files import write_angles_csv, write_text
from .fit import FitSettings
from .pipeline import fit_files
from .sync import SyncSettings, sync_clocks
from .synth import (
    INTRINSICS_BOARD,
    INTRINSICS_SQUARE_MM,
    PLANE_BOARD,
    PLANE_SQUARE_MM,
    SynthCamera,
    SynthSettings,
    VoltageLaw,
    synthesize,
)

GRID = tuple(float(a) for a in range(0, 181, 15))


def angle_errors(work: Path, yaw: float, camera: CameraModel, clean: bool = True,
                 grid=GRID, size=(640, 480)) -> dict[str, np.ndarray]:
    """Angle error (measured - true, deg) per method for a static grid of angles."""
    spec = "list:" + ",".join(f"{a:g}" for a in grid)
    st = SynthSettings(profile=spec, duration_s=len(grid) / 30.0,
                       camera=SynthCamera(width=size[0], height=size[1], yaw_deg=yaw),
                       noise=0.0 if clean else 2.0, blur_px=0.5 if clean else 0.8,
                       lighting=0.0 if clean else 0.12, calib_images=0, seed=3)
    d = work / f"grid_yaw{yaw:g}_{'clean' if clean else 'noisy'}"
    files = synthesize(d, st, progress=False)
    import cv2

    from .synth import render_plane_board
    cv2.imwrite(str(d / "plane.png"), render_plane_board(st.camera))
    plane = calibrate_plane(d / "plane.png", PLANE_BOARD, PLANE_SQUARE_MM, camera)
    plane_raw = calibrate_plane(d / "plane.png", PLANE_BOARD, PLANE_SQUARE_MM, None)
    # base direction in that plane frame, from the (calibrated) models
    pb = st.camera.project(np.array([[0.0, 0.0], [1.0, 0.0]]))
    q = plane.to_plane(pb, camera)
    color = ColorSettings(base_direction_deg=float(np.degrees(np.arctan2(*(pb[1] - pb[0])[::-1]))),
                          base_direction_plane_deg=float(np.degrees(np.arctan2(
                              *(q[1] - q[0])[::-1]))))
    truth = np.asarray(grid)
    cases = {
        "image (raw pixels)": dict(settings=AngleSettings(pose="image")),
        "image, undistorted": dict(settings=AngleSettings(pose="image"),
                                   camera=camera),
        "homography, no undistortion": dict(settings=AngleSettings(pose="plane"),
                                            plane=plane_raw),
        "undistortion + homography": dict(settings=AngleSettings(pose="plane"),
                                          camera=camera, plane=plane),
        "solvePnP (IPPE_SQUARE)": dict(settings=AngleSettings(pose="pnp"),
                                       camera=camera),
        "colour dots, undist. + homography": dict(
            settings=AngleSettings(method="color", color=color),
            camera=camera, plane=plane),
    }
    out = {}
    for name, kw in cases.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            a = extract_angles(files["video"], **kw, quiet=True).table["angle_deg"].to_numpy(float)
        out[name] = a - truth
    return out


def session_recovery(work: Path, seed: int, offset: float, led: bool,
                     size=(480, 360), duration=12.0) -> dict[str, float]:
    """Offset error and law recovery for one synthetic session (staircase profile)."""
    d = work / f"session_{seed}"
    st = SynthSettings(duration_s=duration, camera=SynthCamera(width=size[0], height=size[1],
                                                               k1=0.0, k2=0.0),
                       offset_s=offset, led=led, seed=seed)
    files = synthesize(d, st, progress=False)
    roi = json.loads(Path(files["truth_json"]).read_text())["led_roi"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = extract_angles(files["video"], AngleSettings(led_roi=tuple(roi) if roi else None),
                             quiet=True)
    write_angles_csv(d / "angles.csv", res.table)
    out: dict[str, float] = {}
    truth = pd.read_csv(files["truth_csv"])
    out["angle_rmse_deg"] = float(np.sqrt(np.nanmean((res.table["angle_deg"]
                                                      - truth["angle_deg"]) ** 2)))
    for method in (["xcorr", "led"] if led else ["xcorr"]):
        run = fit_files(d / "angles.csv", files["sensor"], FitSettings(branches=True),
                        SyncSettings(method=method))
        out[f"offset_error_ms_{method}"] = 1e3 * (run.sync.offset_s - offset)
    # law recovery (with the xcorr sync result as a user without an LED would have)
    run = fit_files(d / "angles.csv", files["sensor"], FitSettings(branches=True),
                    SyncSettings(method="xcorr"))
    m, law = run.fit.model, st.law
    vv = np.linspace(*m.valid_volts, 300)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mid = m(vv) - law.inverse(vv)
        # each branch over the voltage range its own data covers
        vi = np.linspace(*m.stats["inflate_volts"], 300)
        vd = np.linspace(*m.stats["deflate_volts"], 300)
        infl = m(vi, branch="inflate") - law.branch(vi, "inflate")
        defl = m(vd, branch="deflate") - law.branch(vd, "deflate")
    out["mid_rms_deg"] = float(np.sqrt(np.mean(mid ** 2)))
    out["mid_max_deg"] = float(np.max(np.abs(mid)))
    out["branch_rms_deg"] = float(np.sqrt(np.mean(np.r_[infl, defl] ** 2)))
    out["branch_max_deg"] = float(np.max(np.abs(np.r_[infl, defl])))
    out["hysteresis_est_deg"] = float(m.stats["hysteresis_width_deg"])
    out["hysteresis_true_deg"] = law.hysteresis_deg
    out["fit_rmse_deg"] = float(m.stats["rmse_deg"])
    out["degree"] = m.degree
    return out


def drift_recovery(seed: int, drift_ppm: float, duration: float = 240.0) -> dict[str, float]:
    """Offset and drift from cross-correlation on a long recording (signal level, no video).

    The camera angle is the true profile at 30 fps plus 0.15 deg noise; the sensor
    log follows the synthetic law with ADC noise on a drifting clock.
    """
    from .synth import angle_profile, play_operator
    rng = np.random.default_rng(seed)
    law = VoltageLaw()
    offset = rng.uniform(-2, 2)
    drift = drift_ppm * 1e-6
    t_cam = np.arange(0, duration, 1 / 30)
    # a long random staircase: repeat the built-in profile with random scaling
    prof = lambda t: angle_profile("staircase", np.mod(t, 20.0), 20.0, 180.0) * \
        (0.6 + 0.4 * np.abs(np.sin(0.05 * t + seed)))  # noqa: E731
    ang = prof(t_cam) + rng.normal(0, 0.15, t_cam.size)
    ts = np.arange(0, duration + 5, 0.01)
    tcs = offset + (1 + drift) * ts
    code = np.round(law.volts(play_operator(prof(np.clip(tcs, 0, None)), law.hysteresis_deg))
                    / law.vcc * 4095 + rng.normal(0, law.noise_lsb, ts.size))
    volts = code * law.vcc / 4095
    r = sync_clocks(t_cam, ang, ts, volts, settings=SyncSettings(method="xcorr", drift=True))
    return {"offset_error_ms": 1e3 * (r.offset_s - offset),
            "drift_error_ppm": 1e6 * (r.drift - drift)}


def _fmt_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def run_accuracy(out_dir: str | os.PathLike[str], quick: bool = False, quiet: bool = False) -> Path:
    """Run all accuracy experiments into ``out_dir``; returns the path of ``accuracy.md``.

    A progress bar over the experiments is shown on stderr when it is a terminal, unless ``quiet``.
    """
    from study.common.cli import progress

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results: dict = {}
    md: list[str] = []
    yaws = (0.0, 35.0) if quick else (0.0, 15.0, 25.0, 35.0)
    footage = (True,) if quick else (True, False)
    seeds = (11, 12) if quick else (11, 12, 13, 14, 15)
    drift_seeds = (1,) if quick else (1, 2, 3)
    bar = progress(total=4 + len(yaws) * len(footage) + len(seeds) + len(drift_seeds), quiet=quiet,
                   desc="accuracy", unit="step")

    def step(name: str) -> None:
        bar.set_postfix_str(name)
        bar.update(1)

    with bar, tempfile.TemporaryDirectory(prefix="calib-acc-") as tmp:
        work = Path(tmp)
        # intrinsics from rendered checkerboard views (same camera for all yaws)
        bar.set_postfix_str("camera calibration")
        cam_dir = work / "cam"
        synthesize(cam_dir, SynthSettings(profile="list:0", duration_s=1 / 30, calib_images=12),
                   progress=False)
        camera = calibrate_camera(sorted((cam_dir / "calib").glob("board_*.png")),
                                  INTRINSICS_BOARD, INTRINSICS_SQUARE_MM)
        step("camera calibration")
        true = SynthCamera()
        results["camera"] = {"rms_px": camera.rms_px, "fx": camera.matrix[0, 0],
                             "fx_true": true.matrix[0, 0], "k1": camera.dist[0],
                             "k1_true": true.k1}
        table_rows = []
        results["angles"] = {}
        for clean in footage:
            for yaw in yaws:
                errs = angle_errors(work, yaw, camera, clean)
                step(f"angle grid yaw {yaw:g} {'clean' if clean else 'noisy'}")
                for name, e in errs.items():
                    results["angles"][f"{name}|{yaw:g}|{clean}"] = e.tolist()
                    table_rows.append([("clean" if clean else "noisy"), f"{yaw:g}", name,
                                       f"{np.sqrt(np.nanmean(e ** 2)):.2f}",
                                       f"{np.nanmax(np.abs(e)):.2f}",
                                       f"{int(np.isnan(e).sum())}"])
        md.append("### Bend angle error, 0-180 deg in 15 deg steps (640x480, k1 = -0.25)\n")
        md.append(f"Intrinsics from {camera.n_images} rendered 9x6 board views: RMS "
                  f"{camera.rms_px:.3f} px, fx {camera.matrix[0, 0]:.1f} px (true "
                  f"{true.matrix[0, 0]:.1f}), k1 {camera.dist[0]:.3f} (true {true.k1}).\n")
        md.append(_fmt_table(["footage", "yaw (deg)", "method", "RMS error (deg)",
                              "max error (deg)", "failed frames"], table_rows))
        # clock offset and law recovery
        rng = np.random.default_rng(7)
        rows, sess = [], []
        for sd in seeds:
            off = float(rng.uniform(-2.0, 2.0))
            r = session_recovery(work, sd, off, led=True)
            step(f"session seed {sd}")
            r["offset_true_s"] = off
            sess.append(r)
            rows.append([str(sd), f"{off:+.3f}", f"{r['offset_error_ms_xcorr']:+.1f}",
                         f"{r['offset_error_ms_led']:+.1f}", f"{r['angle_rmse_deg']:.2f}",
                         f"{r['fit_rmse_deg']:.2f}", str(r["degree"]),
                         f"{r['mid_rms_deg']:.2f} / {r['mid_max_deg']:.2f}",
                         f"{r['branch_rms_deg']:.2f} / {r['branch_max_deg']:.2f}",
                         f"{r['hysteresis_est_deg']:.2f} ({r['hysteresis_true_deg']:g})"])
        results["sessions"] = sess
        md.append("\n### Clock offset and voltage-law recovery (12 s staircase sessions, "
                  "480x360, default noise/blur/lighting, 3 deg hysteresis)\n")
        md.append(_fmt_table(["seed", "true offset (s)", "xcorr error (ms)", "LED error (ms)",
                              "angle RMSE (deg)", "fit RMSE (deg)", "degree",
                              "single curve vs law RMS/max (deg)",
                              "branches vs law RMS/max (deg)",
                              "hysteresis est. (true) (deg)"], rows))
        drows, dres = [], []
        for sd in drift_seeds:
            r = drift_recovery(sd, 150.0)
            step(f"drift seed {sd}")
            dres.append(r)
            drows.append([str(sd), "150", f"{r['offset_error_ms']:+.1f}",
                          f"{r['drift_error_ppm']:+.1f}"])
        results["drift"] = dres
        md.append("\n### Offset + drift from cross-correlation, 240 s recording "
                  "(signal level, no video)\n")
        md.append(_fmt_table(["seed", "true drift (ppm)", "offset error (ms)",
                              "drift error (ppm)"], drows))
        # targets (real photographs, rendered boards) and the bending direction (issue 13)
        from .target_accuracy import direction_cases, real_photographs, rendered_targets
        for key, (text, res) in (("real_photographs", real_photographs(_fmt_table)),
                                 ("rendered_targets", rendered_targets(_fmt_table, 6 if quick else 10)),
                                 ("direction", direction_cases(_fmt_table, work))):
            step(key.replace("_", " "))
            results[key] = res
            md.append("\n" + text.rstrip("\n"))
    write_text(out / "accuracy.json", json.dumps(results, indent=1, default=float) + "\n")
    return write_text(out / "accuracy.md", "\n".join(md) + "\n")
