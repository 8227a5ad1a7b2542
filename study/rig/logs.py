"""Crash-safe experiment logs: parquet part files closed every ``part_seconds``.

A ``pyarrow.parquet.ParquetWriter`` that is never closed leaves a file without its
footer, which nothing can read. So each part is a complete parquet file, written to
``part-NNNNN.parquet.tmp`` and renamed into place: after a crash (even SIGKILL)
every renamed part is readable and at most the last ``part_seconds`` of data are
lost. :func:`read_log` concatenates the parts in order.

Layout of a run's log folder::

    logs/run.json                  configuration of the run (written first)
    logs/<scheme>/part-00000.parquet, part-00001.parquet, ...
    logs/<scheme>/summary.json     the run summary (stop reason, jitter, counters), written at the end
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from study.io import StudyError, _json_default


class PartLogger:
    """Append rows (dicts with a fixed set of keys); a part file is written every ``rows_per_part`` rows."""

    def __init__(self, folder: str | Path, rows_per_part: int, meta: dict | None = None) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        for old in self.folder.glob("part-*.parquet*"):  # a fresh run of this scheme replaces the old one
            old.unlink()
        self.rows_per_part = max(1, int(rows_per_part))
        self.meta = json.dumps(meta or {}, default=_json_default).encode()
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
        table = table.replace_schema_metadata({b"softsmc": self.meta})
        path = self.folder / f"part-{self.parts:05d}.parquet"
        tmp = path.with_name(path.name + ".tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, path)
        self.parts += 1
        self._cols = {k: [] for k in self._cols}
        self._n = 0

    def close(self) -> None:
        self.flush()


def read_log(folder: str | Path) -> pd.DataFrame:
    """All complete part files of one scheme's log, in order (half-written ``.tmp`` files are ignored)."""
    folder = Path(folder)
    parts = sorted(folder.glob("part-*.parquet"))
    if not parts:
        raise StudyError(f"no log parts in {folder}")
    frames = [pq.read_table(p).to_pandas() for p in parts]
    return pd.concat(frames, ignore_index=True)


def write_json(path: str | Path, obj: dict) -> None:
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, default=_json_default, allow_nan=True) + "\n")
    os.replace(tmp, path)


def read_json(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise StudyError(f"missing {path}")
    return json.loads(path.read_text())
