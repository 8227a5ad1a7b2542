"""File helpers shared by every pipeline of ``study`` and ``calibration``: output
ownership, atomic output folders, parquet/JSON/TOML readers with one-line errors.

**The ownership rule** (one place for both command lines). A command replaces an
output folder only if the folder is empty or carries a manifest
(:data:`MANIFEST`) that this package wrote there, listing the files it wrote, and the
folder holds nothing else. A manifest marked ``protected`` (an experiment run: raw
rig logs that cannot be made again) is never replaced by any command. Anything else
is refused with an error naming the folder and a few of the foreign entries; nothing
is touched. An output that is, contains or
lies inside the package's own source tree, or that is or contains the current git
repository or any input of the command, is refused too (see :func:`check_out`).

A folder is written into a hidden temporary sibling (``.NAME.partial-PID-*``) and
swapped into place only when the command has finished, so an existing ``--out``
never holds a mix of old and new files and a failed or interrupted run never leaves
outputs that look complete. Partial folders left by a killed process (its PID no
longer alive) are removed by the next run into the same place. Files that must
survive a crash mid-run (the experiment's raw logs) are appended in place instead.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import os
import shutil
import sys
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

import softsmc
from study.errors import StudyError  # also re-exported: the pipelines import it from here

META_KEY = b"softsmc"
#: the manifest file that marks a folder as written by this package
MANIFEST = ".softsmc-manifest.json"
_PARTIAL = ".partial-"
_OLD = ".old-"




# ---------------------------------------------------------------- ownership
def _source_roots() -> list[Path]:
    """The package's own source folders (``softsmc``, ``study``, ``calibration``) and, for
    a source checkout, its top folder (the one holding ``pyproject.toml``)."""
    roots = [Path(__file__).resolve().parent.parent / name for name in ("softsmc", "study", "calibration")]
    roots = [r for r in roots if r.is_dir()]
    top = Path(__file__).resolve().parent.parent
    if (top / "pyproject.toml").is_file():
        roots.append(top)
    return roots


def _git_top(start: Path) -> Path | None:
    for d in (start, *start.parents):
        if (d / ".git").exists():
            return d
    return None


def _inside(a: Path, b: Path) -> bool:
    """Is ``a`` equal to ``b`` or inside it (both resolved)?"""
    return a == b or b in a.parents


def read_manifest(folder: Path) -> dict | None:
    """The manifest of ``folder`` if this package wrote one there, else None."""
    try:
        m = json.loads((folder / MANIFEST).read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    if not isinstance(m, dict) or m.get("tool") != "softsmc" or not isinstance(m.get("files"), list):
        return None
    return m


def foreign_entries(folder: Path) -> list[str]:
    """Entries of an existing folder that this package did not write (by its manifest).

    An empty folder has none. Without a manifest every entry is foreign; with one, every
    top-level entry the manifest does not account for is (stale partial folders of this
    package do not count).
    """
    entries = sorted(p.name for p in folder.iterdir() if not _is_own_scratch(p) and p.name != _SCRATCH_MARK)
    if not entries:
        return []
    listed = _listed_files(folder)
    if listed is None:
        return entries
    ours = {MANIFEST} | {f.split("/", 1)[0] for f in listed}
    return [e for e in entries if e not in ours]


def _listed_files(folder: Path) -> list[str] | None:
    """Files under ``folder`` that a manifest of this package lists: its own, or the nearest
    ancestor's (a study's ``figures/`` is listed by the study's manifest); None if no manifest."""
    m = read_manifest(folder)
    if m is not None:
        return m["files"]
    for anc in folder.parents:
        m = read_manifest(anc)
        if m is not None:
            prefix = folder.relative_to(anc).as_posix() + "/"
            return [f[len(prefix):] for f in m["files"] if f.startswith(prefix)] or None
    return None


def _is_own_scratch(p: Path) -> bool:
    """A scratch folder of this package: our name pattern and our mark, or our name pattern and empty
    (a process killed between creating the folder and marking it; removing an empty folder loses nothing)."""
    if not (p.name.startswith(".") and (_PARTIAL in p.name or _OLD in p.name) and p.is_dir()):
        return False
    return (p / _SCRATCH_MARK).exists() or not any(p.iterdir())


_SCRATCH_MARK = ".softsmc-partial"


def check_out(out: str | Path, *, inputs: Iterable[str | Path] = (), what: str = "--out",
              folder: bool = True) -> Path:
    """Resolve an output path and refuse, before any work starts, what the ownership rule forbids.

    Parameters
    ----------
    out : the requested output folder (or file, with ``folder=False``).
    inputs : files and folders the command reads; ``out`` may not be, contain or lie
        inside any of them (an input folder's own subfolder is allowed only when the
        caller passes the data folder itself, e.g. ``runs/`` rather than the study folder).
    what : how the output is named in errors (``--out``).
    folder : the output is a folder (the ownership rule applies) or a single file.

    Returns the resolved path. Raises :class:`StudyError` with a one-line message.
    """
    out = Path(out).expanduser().resolve()
    other = "choose another folder" if folder else "choose another file name"
    for root in _source_roots():
        if _inside(out, root) and root.name in ("softsmc", "study", "calibration"):
            raise StudyError(f"{what} {out} lies inside the package's source tree ({root}); {other}")
        if _inside(root, out):
            raise StudyError(f"{what} {out} is or contains the package's source tree ({root}); {other}")
    top = _git_top(Path.cwd().resolve())
    if top is not None and _inside(top, out):
        raise StudyError(f"{what} {out} is or contains the git repository {top}; choose a folder inside it "
                         "(e.g. results/NAME) or elsewhere")
    for inp in inputs:
        inp = Path(inp).expanduser().resolve()
        if _inside(out, inp) or _inside(inp, out):
            rel = "is" if out == inp else ("lies inside" if _inside(out, inp) else "contains")
            raise StudyError(f"{what} {out} {rel} the input {inp}; {other}")
    if out.exists() and not folder and out.is_dir():
        raise StudyError(f"{what} {out} is an existing folder; expected a file name")
    if out.exists() and folder and not out.is_dir():
        raise StudyError(f"{what} {out} exists and is not a folder")
    if folder and out.is_dir():
        m = read_manifest(out)
        if m is not None and m.get("protected"):
            raise StudyError(f"{what} {out} holds {m.get('what', 'raw data')} written by `{m.get('command')}`; "
                             "it is never replaced: choose an empty or new folder")
        foreign = foreign_entries(out)
        if foreign:
            shown = ", ".join(foreign[:4]) + (f" and {len(foreign) - 4} more" if len(foreign) > 4 else "")
            raise StudyError(f"{what} {out} holds files this package did not write ({shown}); it is never "
                             "replaced: choose an empty or new folder")
    probe = out.parent
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise StudyError(f"{what} {out} cannot be created: {probe} is not a folder")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".write-test-", dir=probe))
    except OSError as exc:
        raise StudyError(f"{what} {out} cannot be written: {probe}: {exc.strerror or exc}") from None
    return out


def check_writable(out: str | Path, *, inputs: Iterable[str | Path] = ()) -> Path:
    """:func:`check_out` for an output folder (kept for callers that only check)."""
    return check_out(out, inputs=inputs)


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def normal_permissions(path: Path) -> None:
    """Give a folder made by ``mkdtemp`` (mode 0700) the mode a plain ``mkdir`` would (umask)."""
    os.chmod(path, 0o777 & ~_umask())


def remove_stale(out: Path) -> list[Path]:
    """Remove this package's partial/old siblings of ``out`` whose writing process is gone.

    A previous output caught mid-swap by a kill (``.NAME.old-PID-x`` without a scratch
    mark, and no ``NAME``) is put back in place instead of removed.
    """
    removed = []
    if not out.parent.is_dir():
        return removed
    if not out.exists():
        for p in out.parent.glob(f".{out.name}{_OLD}*-x"):
            pid = _pid_of(p)
            if pid is not None and not _pid_alive(pid) and not (p / _SCRATCH_MARK).exists() and read_manifest(p):
                os.replace(p, out)
                break
    for p in out.parent.glob(f".{out.name}.*-*"):
        if not _is_own_scratch(p):
            continue
        pid = _pid_of(p)
        if pid is None or (pid != os.getpid() and _pid_alive(pid)):
            continue
        shutil.rmtree(p, ignore_errors=True)
        removed.append(p)
    return removed


def _pid_of(p: Path) -> int | None:
    try:
        return int(p.name.rsplit("-", 2)[-2])
    except (ValueError, IndexError):
        return None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def list_files(folder: Path) -> list[str]:
    """Every file under ``folder`` as a sorted list of ``/``-separated relative paths."""
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*")
                  if p.is_file() and p.name not in (MANIFEST, _SCRATCH_MARK))


def write_manifest(folder: Path, command: str, extra: dict | None = None) -> Path:
    """Mark ``folder`` as written by this package: command, version, time and every file in it."""
    m = {"tool": "softsmc", "version": softsmc.__version__, "command": command,
         "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
         "files": list_files(folder), **(extra or {})}
    path = folder / MANIFEST
    path.write_text(json.dumps(m, indent=1) + "\n")
    return path


def scratch_dir(out: Path, kind: str = "partial") -> Path:
    """A hidden sibling of ``out`` that :func:`remove_stale` recognises as this process's scratch."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.{kind}-{os.getpid()}-", dir=out.parent))
    (tmp / _SCRATCH_MARK).touch()
    normal_permissions(tmp)
    return tmp


@contextlib.contextmanager
def atomic_dir(out: str | Path, *, command: str | None = None,
               inputs: Iterable[str | Path] = ()) -> Iterator[Path]:
    """Yield a fresh temporary folder next to ``out``; on success it replaces ``out``.

    ``out`` is checked by :func:`check_out` first (nothing foreign is ever replaced).
    On success a manifest naming ``command`` and every file written is added. On any
    exception, Ctrl-C or SIGTERM included, the temporary folder is removed and ``out``
    is left as it was.
    """
    inputs = list(inputs)
    out = check_out(out, inputs=inputs)
    command = command or " ".join(["python -m", Path(sys.argv[0]).parent.name or "study", *sys.argv[1:2]])
    try:
        remove_stale(out)
        tmp = scratch_dir(out)
    except OSError as exc:
        raise StudyError(f"output folder {out} cannot be written: {exc.strerror or exc}") from None
    from study.cli import shielded

    try:
        yield tmp
        write_manifest(tmp, command)
        check_out(out, inputs=inputs)  # still ours (nothing was dropped into it meanwhile)
        old = None
        # The swap runs to its end whatever signal arrives. Killed in the middle (SIGKILL), the
        # previous output waits unmarked in .NAME.old-PID-x and the next run puts it back.
        try:
            with shielded():
                if out.exists():
                    old = out.parent / f".{out.name}{_OLD}{os.getpid()}-x"
                    os.replace(out, old)
                os.replace(tmp, out)
                (out / _SCRATCH_MARK).unlink(missing_ok=True)
        finally:
            if old is not None and out.is_dir():
                (old / _SCRATCH_MARK).touch()
                shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        with shielded():  # a second signal must not leave the partial folder half removed
            shutil.rmtree(tmp, ignore_errors=True)
        raise


def write_parquet(df: pd.DataFrame, path: str | Path, meta: dict) -> Path:
    """Write ``df`` to parquet with ``meta`` (JSON) and the package version embedded."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    table = pa.Table.from_pandas(df, preserve_index=False)
    payload = {"softsmc_version": softsmc.__version__, **meta}
    md = dict(table.schema.metadata or {})
    md[META_KEY] = json.dumps(payload, default=json_default).encode()
    table = table.replace_schema_metadata(md)
    tmp = path.with_suffix(path.suffix + ".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)
    return path


def read_parquet(path: str | Path, what: str = "table") -> tuple[pd.DataFrame, dict]:
    """Read a table written by :func:`write_parquet`; returns (DataFrame, metadata).

    A missing, truncated, corrupt or non-parquet file raises :class:`StudyError` naming it.
    """
    path = Path(path)
    if not path.is_file():
        raise StudyError(f"no such {what}: {path}")
    try:
        table = pq.read_table(path)
        raw = (table.schema.metadata or {}).get(META_KEY)
        meta = json.loads(raw) if raw else {}
        return table.to_pandas(), meta
    except (pa.ArrowException, OSError, ValueError) as exc:
        raise StudyError(f"{what} {path} is not a readable parquet file ({_first_line(exc)})") from None


def read_json(path: str | Path, what: str = "file", error: type[Exception] = StudyError) -> dict:
    """Read a JSON object; a missing, unreadable, binary, malformed or non-object file raises
    ``error`` (a user error of the calling package) naming the file and the problem."""
    path = Path(path)
    if path.is_dir():
        raise error(f"{path}: {what} expected, found a folder")
    try:
        obj = json.loads(path.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise error(f"{path}: {what} not found") from None
    except OSError as exc:
        raise error(f"{path}: cannot read {what} ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise error(f"{path}: {what} is not a JSON text file (binary or not UTF-8)") from None
    except json.JSONDecodeError as exc:
        raise error(f"{path}: not valid JSON (line {exc.lineno}: {exc.msg}); expected a {what}") from None
    if not isinstance(obj, dict):
        raise error(f"{path}: {what} must be a JSON object, found {type(obj).__name__}")
    return obj


def require_columns(df: pd.DataFrame, columns: Iterable[str], where: str | Path) -> None:
    """Refuse a table that lacks any of ``columns`` (a foreign or old file), naming it."""
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise StudyError(f"{where}: not a table of this package (missing column(s) {', '.join(missing)})")


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0][:160] if text else type(exc).__name__


def json_default(obj):
    """``json.dumps(default=...)`` for numpy scalars/arrays and paths."""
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
    except UnicodeDecodeError:
        raise StudyError(f"{what} {path} is not a text (TOML) file") from None
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"{what} {path}: not valid TOML ({exc})") from None


def parse_value(text: str):
    """A ``--set`` value: a TOML value (number, bool, quoted string, list); else the bare string."""
    import tomllib

    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


_json_default = json_default  # old private name, kept for callers being migrated
