"""File helpers shared by every pipeline: atomic output folders, parquet with metadata,
clear errors for unwritable destinations.

A pipeline writes into a temporary sibling folder and swaps it into place only when
it has finished, so an existing ``--out`` never holds a mix of old and new files and
a failed run never leaves outputs that look complete. Files that must survive a
crash mid-run (the experiment's raw logs) are appended in place instead.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

import softsmc

META_KEY = b"softsmc"


class StudyError(ValueError):
    """A user-facing error of a pipeline (bad config, bad input, unwritable output)."""


def check_writable(out: str | Path) -> Path:
    """Resolve ``out`` and prove that it can be written, before any work starts.

    The nearest existing folder on the way to ``out`` must accept a new entry (tried
    for real: permission bits say nothing to root or on read-only mounts).
    """
    out = Path(out).resolve()
    if out.exists() and not out.is_dir():
        raise StudyError(f"output path {out} exists and is not a folder")
    probe = out.parent
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise StudyError(f"output folder {out} cannot be created: {probe} is not a folder")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".write-test-", dir=probe))
    except OSError as exc:
        raise StudyError(f"output folder {out} cannot be written: {probe}: {exc.strerror or exc}") from None
    return out


@contextlib.contextmanager
def atomic_dir(out: str | Path) -> Iterator[Path]:
    """Yield a fresh temporary folder next to ``out``; on success it replaces ``out``.

    On any exception the temporary folder is removed and ``out`` is left as it was.
    """
    out = check_writable(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    except OSError as exc:
        raise StudyError(f"output folder {out} cannot be written: {exc.strerror or exc}") from None
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    if out.exists():
        old = out.parent / f".{out.name}.old-{os.getpid()}"
        os.replace(out, old)
    os.replace(tmp, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def write_parquet(df: pd.DataFrame, path: str | Path, meta: dict) -> Path:
    """Write ``df`` to parquet with ``meta`` (JSON) and the package version embedded."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    table = pa.Table.from_pandas(df, preserve_index=False)
    payload = {"softsmc_version": softsmc.__version__, **meta}
    md = dict(table.schema.metadata or {})
    md[META_KEY] = json.dumps(payload, default=_json_default).encode()
    table = table.replace_schema_metadata(md)
    tmp = path.with_suffix(path.suffix + ".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)
    return path


def read_parquet(path: str | Path) -> tuple[pd.DataFrame, dict]:
    """Read a table written by :func:`write_parquet`; returns (DataFrame, metadata)."""
    path = Path(path)
    if not path.is_file():
        raise StudyError(f"no such table: {path}")
    table = pq.read_table(path)
    raw = (table.schema.metadata or {}).get(META_KEY)
    meta = json.loads(raw) if raw else {}
    return table.to_pandas(), meta


def _json_default(obj):
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def read_toml(path: str | Path, what: str = "config") -> dict:
    """Parse a TOML file; a missing or malformed file raises :class:`StudyError` naming it."""
    import tomllib

    path = Path(path)
    if not path.is_file():
        raise StudyError(f"{what} file not found: {path}")
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"{what} {path}: not valid TOML ({exc})") from None


def parse_value(text: str):
    """A ``--set`` value: a TOML value (number, bool, quoted string, list); else the bare string."""
    import tomllib

    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text
