"""The ``fit`` step on files: read, validate, synchronise, pair and fit."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from .errors import CalibrationError, GateError
from .files import read_angles_csv, read_sensor_csv
from .fit import FitResult, FitSettings, fit_voltage_to_angle, pair_samples
from .gates import GateLog
from .sync import SyncResult, SyncSettings, sync_clocks


@dataclass(frozen=True)
class FitRun:
    """Everything the fit step produced (for reports and the recording).

    Attributes
    ----------
    fit : FitResult
        Model and paired samples.
    sync : SyncResult
        Clock mapping.
    angles, sensor : DataFrame
        The inputs as read.
    """

    fit: FitResult
    sync: SyncResult
    angles: pd.DataFrame
    sensor: pd.DataFrame


def fit_files(angles_csv: str | os.PathLike[str], sensor_csv: str | os.PathLike[str],
              fit_settings: FitSettings = FitSettings(),
              sync_settings: SyncSettings = SyncSettings(),
              extra_sources: dict | None = None) -> FitRun:
    """Run synchronisation and fit on an angles CSV and a sensor CSV.

    Raises
    ------
    CalibrationError
        Bad files, no overlap after synchronisation, or too few points.
    """
    angles = read_angles_csv(angles_csv)
    sensor = read_sensor_csv(sensor_csv)
    sources = {"angles": str(Path(angles_csv)), "sensor": str(Path(sensor_csv))}
    sources.update(extra_sources or {})
    return fit_tables(angles, sensor, fit_settings, sync_settings, sources,
                      names=(str(angles_csv), str(sensor_csv)))


MAX_SPAN_RATIO = 50.0
MAX_SENSOR_STEP_S = 0.5


def check_time_units(t_cam: np.ndarray, t_sensor: np.ndarray, sensor_name: str,
                     gates: GateLog | None = None) -> None:
    """Refuse a sensor clock that is not in seconds (quality gate ``time_unit``).

    A log in milliseconds (or microseconds, or minutes) shows up as a time span more than
    ``MAX_SPAN_RATIO`` times longer or shorter than the video's, or as a median sample step
    above ``MAX_SENSOR_STEP_S`` (a sensor read slower than 2 Hz cannot follow the bend).
    """
    span_v = float(t_cam[-1] - t_cam[0])
    span_s = float(t_sensor[-1] - t_sensor[0])
    step = float(np.median(np.diff(t_sensor)))
    ratio = span_s / span_v if span_v > 0 else 1.0
    ok = step <= MAX_SENSOR_STEP_S and 1 / MAX_SPAN_RATIO <= ratio <= MAX_SPAN_RATIO
    (gates or GateLog()).check(
        ok, "time_unit",
        f"{sensor_name}: column 't_s' spans {span_s:.6g} s with a median step of {step:.3g} s, against "
        f"{span_v:.3g} s of video; expected seconds (a span within {MAX_SPAN_RATIO:g}x the video's and a "
        f"step of at most {MAX_SENSOR_STEP_S:g} s): {_unit_guess(ratio, step)}")


def _unit_guess(ratio: float, step: float) -> str:
    """What a sensor clock that fails ``time_unit`` most likely is (K15: a log that is merely short is not
    in milliseconds): too long with large steps is a finer unit, too short with seconds-like steps a cut log."""
    if ratio > MAX_SPAN_RATIO:
        unit = "microseconds" if ratio > 1e5 else "milliseconds"
        return f"timestamps in {unit}?" if step > MAX_SENSOR_STEP_S else \
            "a sensor log far longer than the video (the wrong video, or a log of several sessions)?"
    if ratio < 1 / MAX_SPAN_RATIO:
        return "timestamps in minutes or hours?" if step > MAX_SENSOR_STEP_S else \
            "a sensor log cut short (it covers only a small part of the video), or the wrong file?"
    return "a sensor read slower than 2 Hz cannot follow the bend; timestamps in minutes?"


def fit_tables(angles: pd.DataFrame, sensor: pd.DataFrame,
               fit_settings: FitSettings = FitSettings(),
               sync_settings: SyncSettings = SyncSettings(),
               sources: dict | None = None,
               names: tuple[str, str] = ("angles", "sensor"), force: bool = False) -> FitRun:
    """Synchronise and fit validated tables (:func:`~calibration.files.check_angles_table`,
    :func:`~calibration.files.read_sensor_csv`).

    ``sources`` is recorded in the calibration; ``names`` label the two inputs in errors.
    ``force``: a failing quality gate (:mod:`calibration.gates`) is recorded in the model's
    ``gates`` and warned about instead of refusing the fit.
    """
    import dataclasses

    gates = GateLog(force=force)
    angles_csv, sensor_csv = names
    t_cam = angles["t_s"].to_numpy(float)
    ang = angles["angle_deg"].to_numpy(float)
    ts = sensor["t_s"].to_numpy(float)
    volts = sensor["volts"].to_numpy(float)
    led_c = angles["led"].to_numpy(float) if "led" in angles else None
    led_s = sensor["led"].to_numpy(float) if "led" in sensor else None
    check_time_units(t_cam, ts, sensor_csv, gates)
    try:
        sync = sync_clocks(t_cam, ang, ts, volts, led_c, led_s, sync_settings, gates=gates)
    except GateError as exc:  # still a gate (its name kept, so that --force and callers can tell)
        raise GateError(exc.gate, f"{angles_csv} vs {sensor_csv}: {exc}") from None
    except CalibrationError as exc:
        raise CalibrationError(f"{angles_csv} vs {sensor_csv}: {exc}") from None
    ts_cam = sync.to_camera(ts)
    finite = np.isfinite(ang)
    lo, hi = max(t_cam[finite].min(), ts_cam[0]), min(t_cam[finite].max(), ts_cam[-1])
    if hi <= lo:
        raise CalibrationError(
            f"{angles_csv} ({t_cam[finite].min():.3f}-{t_cam[finite].max():.3f} s) and "
            f"{sensor_csv} ({ts_cam[0]:.3f}-{ts_cam[-1]:.3f} s on the camera clock after "
            f"{sync.method} sync, offset {sync.offset_s:+.3f} s) do not overlap in time")
    t, v, a = pair_samples(t_cam, ang, ts_cam, volts)
    try:
        fit = fit_voltage_to_angle(t, v, a, fit_settings, sync=sync.to_dict(), sources=dict(sources or {}),
                                   gates=gates)
    except CalibrationError as exc:
        raise CalibrationError(f"{angles_csv} + {sensor_csv}: {exc}") from None
    fit = dataclasses.replace(fit, model=dataclasses.replace(fit.model, gates=gates.to_dict()))
    return FitRun(fit=fit, sync=sync, angles=angles, sensor=sensor)
