"""File helpers: output ownership of single files, atomic writes, readers with one-line errors.

Angles CSV (written by ``calibration angles``)
    A plain CSV that ``pandas.read_csv(path)`` reads with no options: the header line, then
    ``frame`` (int, 0-based), ``t_s`` (s, video clock from ``CAP_PROP_POS_MSEC``),
    ``angle_deg`` (deg, NaN when not measured), ``method`` (str), ``residual``
    (fit residual, units depend on the method), ``status`` (``ok`` or the reason),
    optional ``led`` (0/1, LED seen in the region of interest). Its provenance is the sidecar
    ``angles.csv.json`` beside it (:func:`write_csv`): schema ``softsmc.calibration.angles/1``,
    the softsmc version that wrote it and the SHA-256 of the CSV's bytes. Files of earlier
    versions, whose first line was a ``# softsmc.calibration.angles/1 ...`` comment, are still
    read and still count as written by this package.

Sensor CSV (from the sensor board)
    ``t_s`` (s, board clock, strictly increasing), ``volts`` (V), optional ``led`` (0/1).
    Extra columns are ignored.

**Ownership of a single output file** (``camera --out camera.json``, ``plane --out``,
``angles --out``, ``fit --out``). Checked by :func:`check_file_out` before any work: the
output may not be, contain or lie inside an input, the source tree or the repository
(:func:`study.common.io.check_out`); an existing file is replaced only if it is empty or this
package wrote it *as the same kind of file*: a JSON object whose ``schema`` is the
expected ``softsmc.calibration...`` schema, or a CSV whose sidecar ``<name>.json`` carries
the expected schema and the SHA-256 of the CSV as it is now (a CSV edited or replaced since
is foreign), or an angles CSV of an earlier version (first line the
``# softsmc.calibration.angles/1`` comment). Anything else is refused with one line and
left untouched. The new file is written to a hidden temporary name next to it and
renamed over it only when complete (:func:`atomic_path`).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd

from .errors import CalibrationError

ANGLES_SCHEMA = "softsmc.calibration.angles/1"
#: the schema of a sidecar file ``<name>.csv.json``: the provenance of the CSV beside it
SIDECAR_SCHEMA = "softsmc.sidecar/1"
#: how long a file may be for :func:`file_schema` to look inside it (bytes); longer is foreign
_MAX_OWNED_BYTES = 50_000_000
ANGLE_COLUMNS = ("frame", "t_s", "angle_deg", "method", "residual", "status")
SENSOR_COLUMNS = ("t_s", "volts")
#: the largest |volts| a sensor log may hold: a flex divider read by a 3.3 V or 5 V ADC stays far below it, and
#: the extra-low-voltage limit of a bench rig is 60 V; millivolts (1017.9-2374.9) or raw ADC counts are above it
MAX_ABS_VOLTS = 60.0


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


def sidecar_path(path: str | os.PathLike[str]) -> Path:
    """The sidecar of a CSV: ``angles.csv`` -> ``angles.csv.json``."""
    path = Path(path)
    return path.with_name(path.name + ".json")


def write_csv(path: str | os.PathLike[str], frame: pd.DataFrame, schema: str | None = None) -> Path:
    """Write a DataFrame as a plain CSV atomically (no index, header first: ``pandas.read_csv(path)`` reads it).

    With ``schema``, the sidecar :func:`sidecar_path` is written too: ``{"schema": "softsmc.sidecar/1",
    "file": NAME, "describes": schema, "written_by": "softsmc X.Y.Z", "sha256": ...}``, the mark that this
    package wrote the CSV (:func:`file_schema`). Both files are renamed into place with stop signals
    deferred, so an interrupted run never leaves a new CSV beside an old sidecar.
    """
    import softsmc
    from study.common.cli import shielded

    path = Path(path)
    data = frame.to_csv(index=False).encode("utf-8")  # full precision: values round-trip exactly
    with contextlib.ExitStack() as stack:
        stack.enter_context(shielded())  # entered first, left last: both renames run under it
        tmp = stack.enter_context(atomic_path(path))
        tmp.write_bytes(data)
        if schema is not None:
            side = stack.enter_context(atomic_path(sidecar_path(path)))
            side.write_text(json.dumps({"schema": SIDECAR_SCHEMA, "file": path.name, "describes": schema,
                                        "written_by": f"softsmc {softsmc.__version__}",
                                        "sha256": hashlib.sha256(data).hexdigest()}, indent=2) + "\n",
                            encoding="utf-8")
    return path


def write_angles_csv(path: str | os.PathLike[str], table: pd.DataFrame) -> Path:
    """Write an angles table (see the module docstring) and its sidecar."""
    return write_csv(path, table, ANGLES_SCHEMA)


# ---------------------------------------------------------------- single-file ownership
def file_schema(path: Path) -> str | None:
    """The schema this package wrote into an existing file, or None for a foreign file.

    A JSON object with a ``schema`` key starting ``softsmc.``; a CSV whose sidecar
    (:func:`write_csv`) names it and holds the SHA-256 of its bytes; a text file whose first
    line is ``# softsmc.<...>`` (an angles CSV of an earlier version).
    """
    owned = _sidecar_schema(path)
    if owned is not None:
        return owned
    try:
        with open(path, "rb") as fh:
            head = fh.read(4096)
            if head.startswith(b"# softsmc."):
                first = head.split(b"\n", 1)[0].decode("utf-8", "replace")
                return first[2:].split(",", 1)[0].strip()
            if head.lstrip()[:1] != b"{" or path.stat().st_size > _MAX_OWNED_BYTES:
                return None
            raw = head + fh.read()
    except OSError:
        return None
    try:
        d = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        return None
    schema = d.get("schema") if isinstance(d, dict) else None
    return schema if isinstance(schema, str) and schema.startswith("softsmc.") else None


def _sidecar_schema(path: Path) -> str | None:
    """The schema a sidecar gives ``path``, if the sidecar names it and its SHA-256 is the file's own."""
    side = sidecar_path(path)
    try:
        if not side.is_file() or side.stat().st_size > 4096 or path.stat().st_size > _MAX_OWNED_BYTES:
            return None
        d = json.loads(side.read_text(encoding="utf-8"))
        if not (isinstance(d, dict) and d.get("schema") == SIDECAR_SCHEMA and d.get("file") == path.name):
            return None
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    schema = d.get("describes")
    if digest != d.get("sha256") or not (isinstance(schema, str) and schema.startswith("softsmc.")):
        return None
    return schema


def check_file_out(out: str | os.PathLike[str], *, schema: str, inputs=(), what: str = "--out") -> Path:
    """Resolve a single output file and refuse, before any work, what the ownership rule forbids.

    Parameters
    ----------
    out : the requested output file.
    schema : the schema of the file the command writes; an existing file is replaced only
        if it is empty or carries this schema (see the module docstring).
    inputs : the files the command reads (``out`` may not be one of them).
    what : how the output is named in errors.

    Returns the resolved path (its parent folders are created when it is written).
    Raises :class:`study.common.io.StudyError` or :class:`CalibrationError` with a one-line message.
    """
    from study.common.io import check_out

    inputs = [Path(p) for p in inputs if p is not None]
    target = Path(out).expanduser()
    for inp in inputs:  # named here as a file (check_out words it for folders); samefile catches hard links
        same = target.resolve() == inp.expanduser().resolve()
        with contextlib.suppress(OSError):
            same = same or os.path.samefile(target, inp)
        if same:
            raise CalibrationError(f"{what} {target} is the input {inp}; it is never overwritten: "
                                   "choose another file name")
    path = check_out(out, inputs=inputs, what=what, folder=False)
    if path.exists() or path.is_symlink():
        if not path.is_file():
            raise CalibrationError(f"{what} {path} exists and is not a regular file; expected a file name")
        if path.stat().st_size == 0:
            return path
        found = file_schema(path)
        if found is None:
            raise CalibrationError(f"{what} {path} exists and was not written by this package; it is never "
                                   "overwritten: choose a new file name (or remove the file yourself)")
        if found != schema:
            raise CalibrationError(f"{what} {path} is a {found} file; this command writes {schema}, "
                                   "so it is not overwritten: choose another file name")
    side = sidecar_path(path)
    if path.suffix.lower() == ".csv" and (side.exists() or side.is_symlink()) and (
            not side.is_file() or (side.stat().st_size and file_schema(side) != SIDECAR_SCHEMA)):
        raise CalibrationError(f"{what} {path}: its sidecar {side} exists and was not written by this package; "
                               "it is never overwritten: choose a new file name (or remove the file yourself)")
    return path


# ---------------------------------------------------------------- readers
def _clip(text: str, n: int = 80) -> str:
    text = " ".join(repr(text)[1:-1].split())
    return text if len(text) <= n else text[: n - 3] + "..."


def _read_csv(path: str | os.PathLike[str], what: str) -> pd.DataFrame:
    path = Path(path)
    if path.is_dir():
        raise CalibrationError(f"{path}: {what} file expected, found a folder")
    if not path.is_file():
        raise CalibrationError(f"{path}: {what} file not found")
    try:
        with open(path, "rb") as fh:
            head = fh.read(4096)
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot read {what} file ({exc.strerror or exc})") from None
    if b"\0" in head:
        raise CalibrationError(f"{path}: {what} file is binary, not a CSV text file")
    try:
        return pd.read_csv(path, skiprows=1 if head.startswith(b"#") else 0)
    except UnicodeDecodeError:
        raise CalibrationError(f"{path}: {what} file is not a CSV text file (not UTF-8)") from None
    except (ValueError, pd.errors.ParserError) as exc:  # EmptyDataError and ParserError are ValueErrors
        raise CalibrationError(f"{path}: cannot parse {what} CSV ({_clip(str(exc), 120)})") from None
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot read {what} file ({exc.strerror or exc})") from None


def _require(path: Path, df: pd.DataFrame, columns: tuple[str, ...], what: str) -> None:
    missing = [c for c in columns if c not in df.columns]
    if missing:
        found = _clip(", ".join(map(str, df.columns))) or "none"
        raise CalibrationError(
            f"{path}: {what} CSV is missing column(s) {', '.join(missing)} "
            f"(found: {found}); expected columns {', '.join(columns)}")


def _numeric(path: Path, df: pd.DataFrame, col: str, what: str, allow_nan: bool) -> np.ndarray:
    values = pd.to_numeric(df[col], errors="coerce").to_numpy(dtype=float)
    if not allow_nan and np.isnan(values).any():
        rows = np.flatnonzero(np.isnan(values))
        raise CalibrationError(
            f"{path}: {what} column '{col}' has {rows.size} NaN/non-numeric value(s), "
            f"first at data row {rows[0] + 1}")
    if np.isinf(values).any():   # NaN may mean "not measured"; an infinity never does
        rows = np.flatnonzero(np.isinf(values))
        raise CalibrationError(
            f"{path}: {what} column '{col}' has {rows.size} infinite value(s), first at data row "
            f"{rows[0] + 1} ({df[col].iat[rows[0]]!s:.20}); expected finite numbers")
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
    check_volts(out["volts"].to_numpy(), f"{path}: column 'volts'")
    return out


def check_volts(v: np.ndarray, where: str) -> None:
    """Refuse voltages that cannot be a flex divider's (K13): millivolts or ADC counts read as volts."""
    lo, hi = float(np.min(v)), float(np.max(v))
    if max(abs(lo), abs(hi)) > MAX_ABS_VOLTS:
        guess = "millivolts or ADC counts" if max(abs(lo), abs(hi)) <= 60_000 else "not volts at all"
        raise CalibrationError(f"{where} spans {lo:.6g} to {hi:.6g}; expected volts of the flex divider (within "
                               f"+-{MAX_ABS_VOLTS:g} V): {guess}? (divide millivolts by 1000, convert ADC counts "
                               "with the ADC's reference voltage)")


def read_angles_csv(path: str | os.PathLike[str]) -> pd.DataFrame:
    """Read and validate an angles CSV as written by ``calibration angles``.

    ``angle_deg`` may be NaN (frames without a measurement); ``t_s`` may not. The
    ``# softsmc...`` first line of an earlier version's file is skipped.
    """
    return check_angles_table(_read_csv(path, "angles"), Path(path))


def check_angles_table(df: pd.DataFrame, where: str | os.PathLike[str]) -> pd.DataFrame:
    """Validate an angles table (read from ``where``, or just measured); returns a numeric copy."""
    path = where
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


def read_json_object(path: str | os.PathLike[str], what: str = "file") -> dict:
    """Read a JSON object (:func:`study.common.io.read_json`); problems raise :class:`CalibrationError` naming
    the file."""
    from study.common.io import read_json

    return read_json(path, what, error=CalibrationError)


def load_json(path: str | os.PathLike[str], schema: str, what: str = "file") -> dict:
    """Read a JSON file that must carry ``"schema": schema``; errors name the file and the problem."""
    d = read_json_object(path, what)
    if d.get("schema") != schema:
        raise CalibrationError(f"{Path(path)}: expected a {what} with schema {schema!r}, "
                               f"found schema {_clip(str(d.get('schema')), 60)!r}")
    return d
