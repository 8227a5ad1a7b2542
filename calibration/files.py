"""File helpers: atomic writes, CSV reading and validation of the two CSV formats.

Angles CSV (written by ``calibration angles``)
    ``frame`` (int, 0-based), ``t_s`` (s, video clock from ``CAP_PROP_POS_MSEC``),
    ``angle_deg`` (deg, NaN when not measured), ``method`` (str), ``residual``
    (fit residual, units depend on the method), ``status`` (``ok`` or the reason),
    optional ``led`` (0/1, LED seen in the region of interest).

Sensor CSV (from the sensor board)
    ``t_s`` (s, board clock, strictly increasing), ``volts`` (V), optional ``led`` (0/1).
    Extra columns are ignored.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd

from .errors import CalibrationError

ANGLE_COLUMNS = ("frame", "t_s", "angle_deg", "method", "residual", "status")
SENSOR_COLUMNS = ("t_s", "volts")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; rename it onto ``path`` on success.

    On an exception (or interruption) the temporary file is removed, so a failed
    run never leaves a file that looks complete.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part" + path.suffix,
                               dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp_path, 0o666 & ~umask)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` to ``path`` atomically and return the path."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def write_csv(path: str | os.PathLike[str], frame: pd.DataFrame) -> Path:
    """Write a DataFrame as CSV atomically (no index)."""
    with atomic_path(path) as tmp:
        frame.to_csv(tmp, index=False)  # full precision: values round-trip exactly
    return Path(path)


def _read_csv(path: str | os.PathLike[str], what: str) -> pd.DataFrame:
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"{path}: {what} file not found")
    try:
        return pd.read_csv(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{path}: cannot parse {what} CSV ({exc})") from None


def _require(path: Path, df: pd.DataFrame, columns: tuple[str, ...], what: str) -> None:
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise CalibrationError(
            f"{path}: {what} CSV is missing column(s) {', '.join(missing)} "
            f"(found: {', '.join(map(str, df.columns)) or 'none'})")


def _numeric(path: Path, df: pd.DataFrame, col: str, what: str, allow_nan: bool) -> np.ndarray:
    values = pd.to_numeric(df[col], errors="coerce").to_numpy(dtype=float)
    if not allow_nan and np.isnan(values).any():
        rows = np.flatnonzero(np.isnan(values))
        raise CalibrationError(
            f"{path}: {what} column '{col}' has {rows.size} NaN/non-numeric value(s), "
            f"first at data row {rows[0] + 1}")
    return values


def _monotonic(path: Path, t: np.ndarray, what: str) -> None:
    finite = t[np.isfinite(t)]
    bad = np.flatnonzero(np.diff(finite) <= 0)
    if bad.size:
        raise CalibrationError(
            f"{path}: {what} timestamps 't_s' are not strictly increasing "
            f"({bad.size} time(s), first at data row {bad[0] + 2})")


def read_sensor_csv(path: str | os.PathLike[str]) -> pd.DataFrame:
    """Read and validate a sensor log (columns ``t_s``, ``volts``, optional ``led``).

    Raises
    ------
    CalibrationError
        If the file is missing or unparsable, a column is missing, a value is NaN,
        the log is empty, or the timestamps are not strictly increasing.
    """
    path = Path(path)
    df = _read_csv(path, "sensor")
    _require(path, df, SENSOR_COLUMNS, "sensor")
    if len(df) < 2:
        raise CalibrationError(f"{path}: sensor CSV has {len(df)} row(s); need at least 2")
    out = pd.DataFrame({
        "t_s": _numeric(path, df, "t_s", "sensor", allow_nan=False),
        "volts": _numeric(path, df, "volts", "sensor", allow_nan=False),
    })
    if "led" in df.columns:
        out["led"] = _numeric(path, df, "led", "sensor", allow_nan=False)
    _monotonic(path, out["t_s"].to_numpy(), "sensor")
    return out


def read_angles_csv(path: str | os.PathLike[str]) -> pd.DataFrame:
    """Read and validate an angles CSV as written by ``calibration angles``.

    ``angle_deg`` may be NaN (frames without a measurement); ``t_s`` may not.
    """
    path = Path(path)
    df = _read_csv(path, "angles")
    _require(path, df, ("frame", "t_s", "angle_deg"), "angles")
    if len(df) < 1:
        raise CalibrationError(f"{path}: angles CSV has no rows")
    out = df.copy()
    out["t_s"] = _numeric(path, df, "t_s", "angles", allow_nan=False)
    out["angle_deg"] = _numeric(path, df, "angle_deg", "angles", allow_nan=True)
    if "led" in df.columns:
        out["led"] = _numeric(path, df, "led", "angles", allow_nan=True)
    _monotonic(path, out["t_s"].to_numpy(), "angles")
    if not np.isfinite(out["angle_deg"]).any():
        raise CalibrationError(f"{path}: angles CSV has no measured angle (all NaN)")
    return out


def load_json(path: str | os.PathLike[str], schema: str, what: str = "file") -> dict:
    """Read a JSON file that must carry ``"schema": schema``; errors name the file and the problem."""
    path = Path(path)
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CalibrationError(f"{path}: {what} not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(d, dict) or d.get("schema") != schema:
        raise CalibrationError(f"{path}: expected a {schema!r} file, "
                               f"found schema {d.get('schema') if isinstance(d, dict) else None!r}")
    return d
