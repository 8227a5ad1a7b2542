"""Live Rerun recording of an experiment: ``/experiment/<scheme>/<signal>``.

Rows are buffered and sent with ``send_columns`` once per ``chunk_rows`` (one
second), so the recording grows during the run at negligible cost. The blueprint
has one tab per paper figure (10: angle tracking, 11: observer angle errors, 12:
observer velocity errors) plus pressure and loop timing.

**Integrity.** A run's recording is written in closed segments, one file per scheme
(``logs/<scheme>/recording.rrd``, all with the run's recording id, so the viewer
merges them: ``rerun RUN/logs/*/recording.rrd``). A segment is closed (footer
written) when its scheme ends, on every stop reason and signal. Only SIGKILL (or a
power cut) can leave the open segment without its footer; :func:`repair` (run by
``analyze-experiment``) rewrites such a segment with ``rerun rrd migrate``, which
keeps every complete message, checks it with ``rerun rrd verify`` and keeps the
original beside it as ``recording.rrd.unrepaired``.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import warnings
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

import softsmc
from study import rrd

#: entity signal -> (row key or callable, unit label)
LIVE_SIGNALS = {
    "angle": (lambda r: math.degrees(r["angle"]), "deg"),
    "reference": (lambda r: math.degrees(r["qd"]), "deg"),
    "obs_angle_error": (lambda r: math.degrees(r["qh1"] - r["angle"]), "deg"),
    "pressure_ref": (lambda r: r["p_ref"] / 1e3, "kPa"),
    "pressure_meas": (lambda r: r["p_meas"] / 1e3, "kPa"),
    "z": (lambda r: r["z"], ""),
    "s": (lambda r: r["s"], ""),
    "compute_time": (lambda r: r["compute_s"] * 1e6, "us"),
}


def entity(scheme: str, signal: str) -> str:
    return f"/experiment/{scheme}/{signal}"


def blueprint(schemes: list[str]) -> rrb.Blueprint:
    def view(name, signals, ref=False):
        contents = [entity(s, sig) for s in schemes for sig in signals]
        if ref and schemes:
            contents.insert(0, entity(schemes[0], "reference"))
        return rrb.TimeSeriesView(name=name, origin="/experiment", contents=contents)

    return rrb.Blueprint(
        rrb.Tabs(
            view("Figure 10: angle tracking (deg)", ["angle"], ref=True),
            view("Figure 11: observer angle error (deg)", ["obs_angle_error"]),
            view("Figure 12: observer velocity error (deg/s)", ["obs_velocity_error"]),
            view("Pressure (kPa)", ["pressure_ref", "pressure_meas"]),
            view("Adaptive gain z and surface s", ["z", "s"]),
            view("Loop compute time (us)", ["compute_time"]),
        ),
        collapse_panels=True,
    )


class LiveRecorder:
    """A row sink that streams one scheme's signals into an open recording."""

    def __init__(self, rec: rr.RecordingStream, scheme: str, chunk_rows: int) -> None:
        self.rec = rec
        self.scheme = scheme
        spec = softsmc.get_scheme(scheme)
        self.color = spec.color
        self.label = spec.label
        self.chunk_rows = max(1, int(chunk_rows))
        self._t: list[float] = []
        self._v: dict[str, list[float]] = {k: [] for k in LIVE_SIGNALS}
        self._styled = False

    def append(self, row: dict) -> None:
        self._t.append(row["t"])
        for k, (f, _) in LIVE_SIGNALS.items():
            self._v[k].append(f(row))
        if len(self._t) >= self.chunk_rows:
            self.flush()

    def flush(self) -> None:
        if not self._t:
            return
        for k, vals in self._v.items():
            name = f"{self.label} {k}" if k != "reference" else "reference q_d"
            color = "#b0b0b0" if k == "reference" else self.color  # light grey: visible on the dark viewer
            styled = None if self._styled else (name, color)
            rrd.send_series(self.rec, entity(self.scheme, k), self._t, vals,
                            name=styled[0] if styled else None, color=styled[1] if styled else None)
        self._styled = True
        self._t = []
        self._v = {k: [] for k in LIVE_SIGNALS}

    def close(self) -> None:
        self.flush()

    def send_velocity_error(self, t, err_deg_s) -> None:
        rrd.send_series(self.rec, entity(self.scheme, "obs_velocity_error"), t, np.asarray(err_deg_s),
                        name=f"{self.label} obs_velocity_error", color=self.color)


# ---------------------------------------------------------------- integrity
UNREPAIRED = ".unrepaired"


def rerun_cli() -> str | None:
    """The pinned ``rerun`` command-line binary shipped with rerun-sdk (else one on PATH), or None."""
    try:
        import rerun_cli as pkg

        exe = Path(pkg.__file__).parent / ("rerun.exe" if os.name == "nt" else "rerun")
        if exe.is_file():
            return str(exe)
    except ImportError:
        pass
    return shutil.which("rerun")


def has_footer(path: str | Path) -> bool:
    """Does the .rrd file end with its footer (the stream was closed)?"""
    from rerun_bindings import check_for_rrd_footer

    try:
        return bool(check_for_rrd_footer(str(path)))
    except Exception:  # noqa: BLE001 - an unreadable file has no footer
        return False


def verify(path: str | Path) -> str | None:
    """``rerun rrd verify`` of one file: None when it verifies, else the tool's first error line."""
    exe = rerun_cli()
    if exe is None:
        return None if has_footer(path) else "missing RRD footer (rerun CLI not found to check further)"
    proc = subprocess.run([exe, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
    if proc.returncode == 0:
        return None
    lines = [ln.strip() for ln in (proc.stderr + proc.stdout).splitlines() if ln.strip()]
    first = lines[0] if lines else f"rerun rrd verify exited {proc.returncode}"
    return first.removeprefix(f'"{path}":').strip()  # the tool names the file; the caller does too


def repair(path: str | Path) -> str | None:
    """Repair a recording segment that does not verify (a SIGKILLed run); returns what was done, or None.

    The repaired file (``rerun rrd migrate`` of a copy, then ``rerun rrd verify``) replaces
    ``path`` atomically; the original stays beside it as ``<name>.unrepaired``. A file that
    cannot be repaired is left as it is and the reason is returned.
    """
    from study.io import remove_stale, scratch_dir

    path = Path(path)
    problem = verify(path)
    if problem is None:
        return None
    exe = rerun_cli()
    if exe is None:
        return f"{path}: {problem}; not repaired (the rerun CLI was not found)"
    remove_stale(path)
    tmp = scratch_dir(path, "repair")
    try:
        work = tmp / path.name
        shutil.copy2(path, work)
        proc = subprocess.run([exe, "rrd", "migrate", str(work)], capture_output=True, text=True, timeout=300)
        still = verify(work) if proc.returncode == 0 else (proc.stderr.strip().splitlines() or ["migrate failed"])[0]
        if still is not None:
            return f"{path}: {problem}; could not be repaired ({still})"
        backup = path.with_name(path.name + UNREPAIRED)
        backup.unlink(missing_ok=True)
        os.link(path, backup)  # the original stays readable under both names until the swap
        os.replace(work, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return f"{path}: {problem}; repaired (rerun rrd migrate), original kept as {backup.name}"


def count_rows(path: str | Path, entity_path: str) -> int:
    """Rows of the scalar series ``entity_path`` in a recording (tests, checks)."""
    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a footer-less file warns that it is read by a whole-file scan
        chunks = RrdReader(str(path)).stream().filter(content=entity_path, components="Scalars:scalars",
                                                      is_static=False)
        return sum(c.num_rows for c in chunks)
