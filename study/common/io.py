"""File helpers shared by every pipeline of ``study`` and ``calibration``: output
ownership, atomic output folders, parquet/JSON/TOML readers with one-line errors.

**The ownership rule** (one place for both command lines). A command replaces an
output folder only if the folder is empty or carries a manifest (:data:`MANIFEST`)
that this package wrote there, listing every file and folder it wrote at any depth,
and the folder holds nothing else anywhere in its tree (a user's
``figures/my_notes.txt`` or ``runs/mine/`` is found, see :func:`foreign_entries`). A
manifest marked ``protected`` (an experiment run: raw rig logs that cannot be made
again) is never replaced by any command. Anything else is refused with an error naming
the folder and a few of the foreign entries; nothing is touched.

An output is never put inside another output of this package (``simulate --out
STUDY/figures``), except the subfolder a command writes into its own input (``figures
--from STUDY`` -> ``STUDY/figures``; ``within`` of :func:`check_out`). An output that
is, contains or lies inside the package's own source tree, or that is or contains the
current git repository or any input of the command, is refused too. An existing output
that the final swap could not move aside (an immutable folder, a mount point) is found
before any work.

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
from study.common.errors import StudyError  # also re-exported: the pipelines import it from here

META_KEY = b"softsmc"
#: the manifest file that marks a folder as written by this package
MANIFEST = ".softsmc-manifest.json"
_PARTIAL = ".partial-"
_OLD = ".old-"




# ---------------------------------------------------------------- ownership
def _source_roots() -> list[Path]:
    """The package's own source folders (``softsmc``, ``study``, ``calibration``) and, for
    a source checkout, its top folder (the one holding ``pyproject.toml``)."""
    roots = [Path(__file__).resolve().parents[2] / name for name in ("softsmc", "study", "calibration")]
    roots = [r for r in roots if r.is_dir()]
    top = Path(__file__).resolve().parents[2]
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


def foreign_entries(folder: Path, *, within: Path | None = None) -> list[str]:
    """Entries anywhere under an existing folder that this package did not write (by its manifests).

    An empty folder has none. Without a manifest every top-level entry is foreign. With one,
    the whole tree is compared with it: a file (or symbolic link, never followed) the manifest
    does not list is foreign, and so is a folder that holds no listed file and that the
    manifest does not list as written (a user's ``figures/mine/``). A subfolder with a
    manifest of its own (a study's ``figures/`` redrawn by ``figures --from``) is compared
    with that manifest. Scratch folders of this package do not count. A foreign folder is
    named once (``runs/mine/``), not file by file.

    ``within``: the output folder that may hold ``folder`` (``figures --from S`` writes
    ``S/figures``): a ``folder`` without a manifest of its own is then compared with the
    part of ``within``'s manifest under it.
    """
    m = read_manifest(folder)
    if m is None and within is not None:
        m = _sub_manifest(read_manifest(within), folder.relative_to(within).as_posix())
    if m is None:
        return sorted(p.name + ("/" if p.is_dir() and not p.is_symlink() else "") for p in _entries(folder))
    return sorted(_foreign_in(folder, m, ""))


def _entries(folder: Path) -> list[Path]:
    """The entries of ``folder`` minus this package's scratch folders and marks."""
    try:
        found = list(folder.iterdir())
    except OSError:
        return []
    return [p for p in found if not _is_own_scratch(p) and p.name != _SCRATCH_MARK]


def _sub_manifest(m: dict | None, prefix: str) -> dict | None:
    """The part of manifest ``m`` under the subfolder ``prefix`` (None if it lists nothing there)."""
    if m is None:
        return None
    pre = prefix.rstrip("/") + "/"
    files = [f[len(pre):] for f in m["files"] if f.startswith(pre)]
    dirs = [d[len(pre):] for d in m.get("dirs", []) if d.startswith(pre)]
    if not files and not dirs:
        return None
    return {**m, "files": files, **({"dirs": dirs} if "dirs" in m else {})}


def _foreign_in(folder: Path, m: dict, prefix: str) -> list[str]:
    """Foreign entries of ``folder`` against manifest ``m`` (paths relative to the manifest's folder)."""
    files = set(m["files"])
    dirs = {a for f in files for a in _ancestors(f)[:-1]} | {a for d in m.get("dirs", []) for a in _ancestors(d)}
    strict = "dirs" in m  # an older manifest lists no folders: an empty folder in it is then harmless
    out: list[str] = []

    def visit(d: Path, rel: str) -> None:
        for p in _entries(d):
            r = f"{rel}{p.name}"
            if p.is_symlink() or not p.is_dir():
                if r not in files and not (r == MANIFEST and not rel):
                    out.append(prefix + r)
                continue
            sub = read_manifest(p)
            if sub is not None:  # written by a later command of this package into this subfolder
                out.extend(_foreign_in(p, sub, prefix + r + "/"))
            elif r in dirs:
                visit(p, r + "/")
            elif strict or _any_entry(p):
                out.append(prefix + r + "/")

    visit(folder, "")
    return out


def _ancestors(rel: str) -> list[str]:
    parts = [x for x in rel.split("/") if x and x != "."]
    return ["/".join(parts[: i + 1]) for i in range(len(parts))]


def _any_entry(folder: Path) -> bool:
    try:
        return any(True for _ in os.scandir(folder))
    except OSError:
        return True


def owning_output(path: Path) -> tuple[Path, str] | None:
    """The nearest folder strictly above ``path`` that is an output of this package (its manifest, or the
    mark of an experiment run being written, or a folder of experiment runs), with what wrote it."""
    for anc in path.parents:
        m = read_manifest(anc)
        if m is not None:
            return anc, f"`{m.get('command', 'this package')}`"
        if (anc / _RUN_MARKER).is_file():
            return anc, "`python -m study experiment` (a run being written)"
        if (anc / _LATEST).is_symlink() and any((p / _RUN_MARKER).is_file() or read_manifest(p) is not None
                                                for p in _entries(anc) if p.is_dir() and not p.is_symlink()):
            return anc, "`python -m study experiment` (a folder of its runs)"
    return None


#: mirrors of study.experiment.rig.logs.RUN_MARKER and LATEST (that module imports this one)
_RUN_MARKER = ".softsmc-running"
_LATEST = "latest"


def _is_own_scratch(p: Path) -> bool:
    """A scratch folder of this package: our name pattern and our mark, or our name pattern and empty
    (a process killed between creating the folder and marking it; removing an empty folder loses nothing)."""
    if not (p.name.startswith(".") and (_PARTIAL in p.name or _OLD in p.name) and p.is_dir()):
        return False
    return (p / _SCRATCH_MARK).exists() or not any(p.iterdir())


_SCRATCH_MARK = ".softsmc-partial"


def check_out(out: str | Path, *, inputs: Iterable[str | Path] = (), what: str = "--out",
              folder: bool = True, within: str | Path | None = None) -> Path:
    """Resolve an output path and refuse, before any work starts, what the ownership rule forbids.

    Parameters
    ----------
    out : the requested output folder (or file, with ``folder=False``).
    inputs : files and folders the command reads; ``out`` may not be, contain or lie
        inside any of them (an input folder's own subfolder is allowed only when the
        caller passes the data folder itself, e.g. ``runs/`` rather than the study folder).
    what : how the output is named in errors (``--out``).
    folder : the output is a folder (the ownership rule applies) or a single file.
    within : the one output folder of this package that ``out`` may sit directly in
        (``figures --from S`` writes ``S/figures``, ``analyze-experiment RUN`` writes
        ``RUN/analysis``); any other output folder inside another output is refused.

    Returns the resolved path. Raises :class:`StudyError` with a one-line message.
    """
    out = Path(out).expanduser().resolve()
    within = Path(within).expanduser().resolve() if within is not None else None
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
    _check_not_nested(out, what, folder, within)
    if out.exists() and not folder and out.is_dir():
        raise StudyError(f"{what} {out} is an existing folder; expected a file name")
    if out.exists() and folder and not out.is_dir():
        raise StudyError(f"{what} {out} exists and is not a folder")
    if folder and out.is_dir():
        m = read_manifest(out)
        if m is not None and m.get("protected"):
            raise StudyError(f"{what} {out} holds {m.get('what', 'raw data')} written by `{m.get('command')}`; "
                             "it is never replaced: choose an empty or new folder")
        foreign = foreign_entries(out, within=within if within is not None and out.parent == within else None)
        if foreign:
            shown = ", ".join(foreign[:4]) + (f" and {len(foreign) - 4} more" if len(foreign) > 4 else "")
            owner = m or (read_manifest(within) if within is not None and out.parent == within else None)
            if owner is not None:
                raise StudyError(f"{what} {out} was written by `{owner.get('command')}` but now also holds "
                                 f"{len(foreign)} entr{'y' if len(foreign) == 1 else 'ies'} it did not write "
                                 f"({shown}); it is replaced only when it holds nothing else: move them out or "
                                 "choose another folder")
            raise StudyError(f"{what} {out} holds files and no manifest of this package ({MANIFEST}), so it was not "
                             f"written by this package ({shown}); it is never replaced: choose an empty or new "
                             "folder")
    probe = out.parent
    while not probe.exists() and not probe.is_symlink():
        probe = probe.parent
    if not probe.is_dir():
        raise StudyError(f"{what} {out} cannot be created: {probe} is not a folder")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".write-test-", dir=probe))
    except OSError as exc:
        raise StudyError(f"{what} {out} cannot be written: {_os_reason(probe, exc)}") from None
    if folder and out.is_dir():
        check_renamable(out, what)
    return out


def _os_reason(place: Path, exc: OSError) -> str:
    """Why creating something in ``place`` failed, in words that fit the place (``/proc`` exists, but a
    virtual file system refuses new entries with "No such file or directory")."""
    import errno

    if exc.errno in (errno.ENOENT, errno.ENOTDIR) and place.is_dir():
        return f"{place} does not accept new files (a virtual or special file system such as /proc or /sys)"
    if exc.errno == errno.EROFS:
        return f"{place} is on a read-only file system"
    if exc.errno in (errno.EACCES, errno.EPERM):
        return f"{place}: permission denied ({exc.strerror})"
    return f"{place}: {exc.strerror or exc}"


def _check_not_nested(out: Path, what: str, folder: bool, within: Path | None) -> None:
    """Refuse an output inside another output of this package (``simulate --out STUDY/figures``): the outer one's
    next rerun would replace it, or the outer one would end up holding a whole study. A file may replace one
    the outer output's manifest lists (``calibration fit --out RUN/calibration.json``), unless it is protected."""
    found = owning_output(out)
    if found is None:
        return
    outer, writer = found
    if within is not None and outer == within and out.parent == within:
        return
    m = read_manifest(outer)
    rel = out.relative_to(outer).as_posix()
    if not folder and m is not None and not m.get("protected") and rel in m["files"]:
        return
    kind = "folder" if folder else "file"
    raise StudyError(f"{what} {out} lies inside {outer}, an output written by {writer}; an output {kind} is never "
                     "put inside another output: choose a folder outside it")


def check_renamable(out: Path, what: str = "--out") -> None:
    """Refuse, before any work, an existing output folder that the final swap could not move aside
    (an immutable folder, a mount point, a sticky folder of another user): it is renamed to the name the
    swap uses and straight back. A kill in between leaves it where :func:`remove_stale` puts it back."""
    aside = out.parent / f".{out.name}{_OLD}{os.getpid()}-x"
    try:
        os.rename(out, aside)
    except OSError as exc:
        raise StudyError(f"{what} {out} exists and cannot be replaced: renaming it failed ({_os_text(exc)}); "
                         "choose another folder") from None
    try:
        os.rename(aside, out)
    except OSError as exc:  # pragma: no cover - the rename just worked the other way
        raise StudyError(f"{what} {out} was moved to {aside} by the rename check and could not be moved back "
                         f"({_os_text(exc)}); move it back by hand") from None


def _os_text(exc: OSError) -> str:
    import errno

    name = errno.errorcode.get(exc.errno or 0, "")
    return f"{exc.strerror or exc}{f', {name}' if name else ''}"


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


def _tree(folder: Path) -> tuple[list[str], list[str]]:
    """(files, folders) at any depth under ``folder``, as sorted ``/``-separated relative paths; a symbolic link
    is listed as a file and never followed; this package's manifest and marks are left out."""
    files, dirs = [], []
    for top, subdirs, names in os.walk(folder):
        rel = Path(top).relative_to(folder)
        for d in list(subdirs):
            if (Path(top) / d).is_symlink():
                names.append(d)
                subdirs.remove(d)
            else:
                dirs.append((rel / d).as_posix())
        for n in names:
            if rel == Path(".") and n in (MANIFEST, _SCRATCH_MARK):
                continue
            files.append((rel / n).as_posix())
    return sorted(files), sorted(dirs)


def write_manifest(folder: Path, command: str, extra: dict | None = None) -> Path:
    """Mark ``folder`` as written by this package: command, version, time and every file and folder in it
    (at any depth: anything else found there later is a user's, and the folder is then never replaced)."""
    files, dirs = _tree(folder)
    m = {"tool": "softsmc", "version": softsmc.__version__, "command": command,
         "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
         "files": files, "dirs": dirs, **(extra or {})}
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
               inputs: Iterable[str | Path] = (), within: str | Path | None = None) -> Iterator[Path]:
    """Yield a fresh temporary folder next to ``out``; on success it replaces ``out``.

    ``out`` is checked by :func:`check_out` first (nothing foreign is ever replaced; ``within``
    as there). On success a manifest naming ``command`` and every file and folder written is
    added. On any exception, Ctrl-C or SIGTERM included, the temporary folder is removed and
    ``out`` is left as it was. A swap that fails all the same is reported with its real cause.
    """
    inputs = list(inputs)
    out = check_out(out, inputs=inputs, within=within)
    command = command or " ".join(["python -m", Path(sys.argv[0]).parent.name or "study", *sys.argv[1:2]])
    try:
        remove_stale(out)
        tmp = scratch_dir(out)
    except OSError as exc:
        raise StudyError(f"output folder {out} cannot be written: {exc.strerror or exc}") from None
    from study.common.cli import shielded

    try:
        yield tmp
        write_manifest(tmp, command)
        check_out(out, inputs=inputs, within=within)  # still ours (nothing was dropped into it meanwhile)
        _swap(tmp, out)
    except BaseException:
        with shielded():  # a second signal must not leave the partial folder half removed
            shutil.rmtree(tmp, ignore_errors=True)
        raise


def _swap(tmp: Path, out: Path) -> None:
    """Move ``out`` aside, ``tmp`` into its place, remove the old one. The swap runs to its end whatever signal
    arrives. Killed in the middle (SIGKILL), the previous output waits unmarked in .NAME.old-PID-x and the next run
    puts it back. A rename that fails leaves ``out`` as it was and raises a one-line error with the cause."""
    from study.common.cli import shielded

    old = out.parent / f".{out.name}{_OLD}{os.getpid()}-x"
    moved = False
    with shielded():
        try:
            if out.exists():
                os.replace(out, old)
                moved = True
            os.replace(tmp, out)
        except OSError as exc:
            if moved and not out.exists():
                with contextlib.suppress(OSError):
                    os.replace(old, out)  # put the previous output back
            step = f"moving the finished output into {out}" if moved or not out.exists() else \
                f"moving the previous {out} aside"
            raise StudyError(f"output folder {out} could not be replaced: {step} failed ({_os_text(exc)}); "
                             "the previous output is as it was and nothing new was kept") from None
        (out / _SCRATCH_MARK).unlink(missing_ok=True)
        if moved:
            with contextlib.suppress(OSError):
                (old / _SCRATCH_MARK).touch()
            shutil.rmtree(old, ignore_errors=True)


def write_parquet(df: pd.DataFrame, path: str | Path, meta: dict) -> Path:
    """Write ``df`` to parquet with ``meta`` (JSON) and the package version embedded.

    Plain encoding, no dictionary pages: the run tables are float signals whose values hardly repeat, where
    the dictionary attempt cost five times the write itself (issue 24) and made the files larger; what a
    reader gets back is the same table either way."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    table = pa.Table.from_pandas(df, preserve_index=False)
    payload = {"softsmc_version": softsmc.__version__, **meta}
    md = dict(table.schema.metadata or {})
    md[META_KEY] = json.dumps(payload, default=json_default).encode()
    table = table.replace_schema_metadata(md)
    tmp = path.with_suffix(path.suffix + ".tmp")
    pq.write_table(table, tmp, use_dictionary=False)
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
    if path.is_dir():
        raise StudyError(f"{what} {path} is a folder; expected a TOML file")
    if not path.exists():
        raise StudyError(f"{what} file not found: {path}")
    if not path.is_file():
        raise StudyError(f"{what} {path} is not a regular file; expected a TOML file")
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except OSError as exc:
        raise StudyError(f"{what} {path} cannot be read ({exc.strerror or exc})") from None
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
