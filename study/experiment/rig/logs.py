"""Crash-safe experiment logs: parquet part files closed every ``part_seconds``.

A ``pyarrow.parquet.ParquetWriter`` that is never closed leaves a file without its
footer, which nothing can read. So each part is a complete parquet file, written to
``part-NNNNN.parquet.tmp`` and renamed into place: after a crash (even SIGKILL)
every renamed part is readable and at most the last ``part_seconds`` of data are
lost. :func:`read_log` concatenates the parts in order, refusing (one line naming
the file) a part that is not parquet, is not one of this package's log parts, or
lacks a column.

Layout of a run's log folder (see ``study.experiment.command`` for the run folder around it)::

    logs/run.json                  configuration of the run (written first)
    logs/<scheme>/part-00000.parquet, part-00001.parquet, ...
    logs/<scheme>/recording.rrd    the scheme's Rerun recording segment (closed when the scheme ends)
    logs/<scheme>/summary.json     the run summary (stop reason, jitter, counters), written at the end
    logs/run_summary.json          every scheme's summary and the run's status, written at the end
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from study.common.io import META_KEY, StudyError, json_default, read_parquet, require_columns
from study.common.io import read_json as _read_json

#: columns every log part has (those the analysis and the replay backend read)
LOG_COLUMNS = ("tick", "t", "t_us", "angle", "flex_v", "pressure_v", "p_meas", "flags", "valves_applied", "qd",
               "qd_dot", "qh1", "qh2", "p_ref", "q_true", "qdot_true", "p_true")


class PartLogger:
    """Append rows (dicts with a fixed set of keys); a part file is written every ``rows_per_part`` rows.

    ``folder`` must be new or empty: a logger never deletes parts it did not write.
    """

    def __init__(self, folder: str | Path, rows_per_part: int, meta: dict | None = None) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        if any(self.folder.glob("part-*.parquet*")):
            raise StudyError(f"{self.folder} already holds log parts; a run never writes into an earlier run's logs")
        self.rows_per_part = max(1, int(rows_per_part))
        self.meta = json.dumps(meta or {}, default=json_default).encode()
        self._cols: dict[str, list] | None = None
        self._n = 0
        self.parts = 0
        self.rows = 0

    def append(self, row: dict) -> None:
        if self._cols is None:
            self._cols = {k: [] for k in row}
        for k, v in row.items():
            self._cols[k].append(v)
        self._n += 1
        self.rows += 1
        if self._n >= self.rows_per_part:
            self.flush()

    def flush(self) -> None:
        if not self._n:
            return
        table = pa.table(self._cols)
        table = table.replace_schema_metadata({META_KEY: self.meta})
        path = self.folder / f"part-{self.parts:05d}.parquet"
        tmp = path.with_name(path.name + ".tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, path)
        self.parts += 1
        self._cols = {k: [] for k in self._cols}
        self._n = 0

    def close(self) -> None:
        self.flush()


def read_part(path: Path) -> pd.DataFrame:
    """One log part; a file that is not a log part of this package raises :class:`StudyError` naming it."""
    df, meta = read_parquet(path, what="log part")
    if not meta:
        raise StudyError(f"log part {path} is not a log part of this package (no softsmc metadata in it)")
    require_columns(df, LOG_COLUMNS, f"log part {path}")
    return df


def read_log(folder: str | Path) -> pd.DataFrame:
    """All complete part files of one scheme's log, in order (half-written ``.tmp`` files are ignored)."""
    folder = Path(folder)
    parts = sorted(folder.glob("part-*.parquet"))
    if not parts:
        raise StudyError(f"no log parts in {folder}")
    return pd.concat([read_part(p) for p in parts], ignore_index=True)


def write_json(path: str | Path, obj: dict) -> None:
    """Write a JSON object atomically (``.tmp`` then rename): a reader never sees half a file."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, default=json_default, allow_nan=True) + "\n")
    os.replace(tmp, path)


def read_json(path: str | Path, what: str = "file") -> dict:
    """:func:`study.common.io.read_json`: a missing, binary or malformed file raises :class:`StudyError` naming it."""
    return _read_json(path, what)


# ---------------------------------------------------------------- run folders
#: marker file of a run folder while its run is being written (a crashed run keeps it)
RUN_MARKER = ".softsmc-running"
#: the manifest ``extra`` key that says a folder is an experiment run (see study.common.io.write_manifest)
RUN_KIND = "experiment-run"
#: the pointer to the most recently started run of a ``--out`` folder (symlink; a text file where links fail)
LATEST = "latest"
LATEST_FILE = "LATEST"


def is_run_dir(path: Path) -> bool:
    """Is ``path`` a run folder written by ``python -m study experiment`` (finished, stopped or crashed)?"""
    from study.common.io import read_manifest

    if path.is_symlink() or not path.is_dir():
        return False
    m = read_manifest(path)
    if m is not None and m.get("kind") == RUN_KIND:
        return True
    try:
        marker = json.loads((path / RUN_MARKER).read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return False
    return isinstance(marker, dict) and marker.get("kind") == RUN_KIND


def run_writer(path: Path) -> int | None:
    """The PID of the live process still writing the run folder ``path``, else None."""
    try:
        marker = json.loads((path / RUN_MARKER).read_text())
        pid = int(marker["pid"])
    except (OSError, ValueError, UnicodeDecodeError, KeyError, TypeError):
        return None
    if pid == os.getpid():
        return pid
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except PermissionError:
        return pid
    return pid


def latest_run(root: Path) -> Path | None:
    """The run the ``latest`` pointer of ``root`` names (else the newest run folder by name), or None."""
    name = None
    link = root / LATEST
    if link.is_symlink():
        name = os.readlink(link)
    elif (root / LATEST_FILE).is_file():
        name = (root / LATEST_FILE).read_text(errors="replace").strip()
    if name and "/" not in name and is_run_dir(root / name):
        return root / name
    runs = sorted(p for p in root.iterdir() if is_run_dir(p)) if root.is_dir() else []
    return runs[-1] if runs else None


def set_latest(root: Path, run: Path) -> Path:
    """Point ``root/latest`` at ``run`` (atomically replaced; ``root/LATEST`` text file where symlinks fail)."""
    tmp = root / f".{LATEST}.tmp-{os.getpid()}"
    try:
        tmp.unlink(missing_ok=True)
        os.symlink(run.name, tmp)
        os.replace(tmp, root / LATEST)
        return root / LATEST
    except OSError:
        tmp.unlink(missing_ok=True)
        write_json_text(root / LATEST_FILE, run.name + "\n")
        return root / LATEST_FILE


def write_json_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def log_folder(path: str | Path) -> Path:
    """The ``logs`` folder of a run, given the run folder, its ``logs`` folder or a ``--out`` folder of runs
    (then its latest run). Raises :class:`StudyError` for anything else."""
    path = Path(path)
    if (path / "logs" / "run.json").is_file():
        return path / "logs"
    if (path / "run.json").is_file():
        return path
    if path.is_dir():
        run = latest_run(path)
        if run is not None and (run / "logs" / "run.json").is_file():
            return run / "logs"
        if run is not None:
            raise StudyError(f"{path}: its latest run {run.name} has no logs/run.json (the run failed before "
                             "it started logging)")
    elif not path.exists():
        raise StudyError(f"no such experiment folder: {path}")
    raise StudyError(f"{path} is not an experiment run (no run.json in it or in {path / 'logs'}, and no run "
                     "folders in it)")


def read_run_json(logs: str | Path) -> dict:
    """``logs/run.json`` checked for the keys the analysis and the replay use (one-line errors naming it)."""
    import math

    import softsmc

    path = Path(logs) / "run.json"
    meta = read_json(path, "run file")

    def bad(key, expected):
        return StudyError(f"run file {path}: {key} must be {expected}, got {meta.get(key, '(missing)')!r}")

    schemes = meta.get("schemes")
    if not (isinstance(schemes, list) and schemes and all(isinstance(s, str) for s in schemes)):
        raise bad("schemes", "a non-empty list of scheme names")
    for s in schemes:
        try:
            softsmc.get_scheme(s)
        except ValueError:
            raise StudyError(f"run file {path}: unknown scheme {s!r} in schemes") from None
    for key in ("rate_hz", "p_max", "duration"):
        v = meta.get(key)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
            raise bad(key, "a positive number")
    a = meta.get("analysis")
    if not (isinstance(a, dict) and isinstance(a.get("savgol_window"), int) and a["savgol_window"] >= 3
            and isinstance(a.get("savgol_polyorder"), int) and 0 <= a["savgol_polyorder"] < a["savgol_window"]):
        raise bad("analysis", "{savgol_window: int >= 3, savgol_polyorder: int below it}")
    return meta
