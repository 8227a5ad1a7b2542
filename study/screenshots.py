"""``python -m study.screenshots``: every tab of each recording, rendered by the real Rerun viewer.

The pinned viewer (rerun-sdk 0.41's ``rerun``) opens a recording with a blueprint file
(``.rbl``) whose active tab is the one wanted, under a virtual X server (``xvfb-run``),
and saves a screenshot (``--screenshot-to``; it renders at twice the window size, which
is scaled back to ``--size`` and stored as a 256-colour PNG, octree palette: the scheme
colours survive). Each tab is shot from the part of the recording it shows
(:func:`subset`: the viewer loads a file progressively), and a shot is kept only when the
viewer, run again, gives the same image (:func:`shoot`: the first shot can be taken before
the plot has settled). One file per tab:
``OUT/recording_<recording>_<tab>.png`` (default ``results/screenshots``); only files of
that name are ever written. ``--docs docs/img`` then copies the few the docs show
(``DOCS``) there; ``make screenshots`` does both.

Recordings: ``--simulation RRD``, ``--experiment RUN`` (a run folder or its ``logs/``:
its summary and every scheme's segment), ``--calibration RRD``; with none given, all
three are produced first by short runs in a temporary folder (the simulation study
with a short refinement, a 10 s twin experiment with the default settings, the
committed calibration sample).

System packages (Debian names): ``xvfb`` and ``xauth`` (``xvfb-run``) and
``mesa-vulkan-drivers`` (llvmpipe, the CPU Vulkan driver the viewer renders with; a
Vulkan loader ``libvulkan1`` comes with it). Without them the command prints why it
skips and exits 0. ``RUST_LOG=error`` keeps the viewer's start-up notices (software
rasteriser, container) from covering the plots; the virtual screen is four times the
window so that its pointer, at the screen centre, hovers nothing; ``--port auto`` keeps
another running viewer (port 9876) out of it; a fresh ``HOME`` keeps saved viewer
state out of it.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import rerun.blueprint as rrb

from study.common.cli import HelpFormatter, run_main
from study.common.io import StudyError, check_out

PREFIX = "recording_"
RECORDINGS = ("simulation", "experiment", "calibration")
PACKAGES = "xvfb xauth mesa-vulkan-drivers"
TIMEOUT_S = 240
#: the screenshots the docs show (``--docs DIR`` copies them there): rendered name -> name in DIR.
#: docs/reproduction.md shows recording_fig3.png, README.md the Fig. 5 tab, docs/experiment.md the Summary.
DOCS = {
    "recording_simulation_fig3_pressure.png": "recording_fig3.png",
    "recording_simulation_fig5_surfaces.png": "recording_simulation_fig5_surfaces.png",
    "recording_experiment_summary.png": "recording_experiment_summary.png",
}


@dataclasses.dataclass(frozen=True)
class Target:
    """One recording to photograph: its files, application id and blueprint (with a given active tab)."""

    name: str  #: simulation | experiment | calibration (the file-name part)
    files: tuple[Path, ...]  #: the .rrd files the viewer opens together
    application_id: str
    make_blueprint: Callable[[], rrb.Blueprint]

    def tabs(self) -> list[str]:
        """Names of the blueprint's top-level tabs; one entry ("layout") when its root is no Tabs container."""
        root = self.make_blueprint().root_container
        if isinstance(root, rrb.Tabs):
            return [str(c.name) for c in root.contents]
        return ["layout"]

    def blueprint(self, tab: int) -> rrb.Blueprint:
        bp = self.make_blueprint()
        if isinstance(bp.root_container, rrb.Tabs):
            bp.root_container.active_tab = tab
        return bp


def slug(text: str) -> str:
    """A tab name as a file-name part: "Fig. 5 0-10 s" -> "fig5_0-10s", "Tracking error (deg)" -> "tracking_error"."""
    text = re.sub(r"\(.*?\)", "", text.lower()).replace("fig. ", "fig")
    text = re.sub(r"(\d) s\b", r"\1s", text)
    return re.sub(r"[^a-z0-9-]+", "_", text).strip("_") or "tab"


def viewer() -> str | None:
    from study.experiment.rig.record import rerun_cli

    return rerun_cli()


def unavailable() -> str | None:
    """Why the viewer cannot be run here (None: it can)."""
    if sys.platform != "linux":
        return f"screenshots need Linux with Xvfb (this is {sys.platform})"
    if shutil.which("xvfb-run") is None:
        return f"xvfb-run not found (Debian: apt-get install {PACKAGES})"
    if viewer() is None:
        return "the rerun viewer binary was not found (rerun-sdk's rerun_cli)"
    if not any(Path(d).glob("lvp_icd*.json") for d in ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d")):
        return f"no software Vulkan driver (llvmpipe, lvp_icd*.json; Debian: apt-get install {PACKAGES})"
    return None


#: screenshots per tab at most: a shot is kept only when the next one is the same image (:func:`shoot`)
MAX_SHOTS = 4
#: two shots are the same image when at most SAME_FRACTION of the pixels of either differ by more than
#: SAME_LEVEL (0-255) from every pixel of the other within SAME_SHIFT px: the viewer's anti-aliased lines move
#: by a pixel from one run to the next (seen with rerun 0.41 on llvmpipe), a curve drawn at the wrong value
#: moves by tens of pixels
SAME_FRACTION, SAME_LEVEL, SAME_SHIFT = 1e-4, 24, 2


def _shot(files, rbl: Path, out: Path, size: tuple[int, int]):
    """One run of the viewer: its screenshot of ``files`` with blueprint ``rbl``, scaled to ``size`` (RGB)."""
    from PIL import Image

    w, h = size
    raw = out.with_name(f".{out.name}.raw.png")
    cmd = ["xvfb-run", "-a", "-s", f"-screen 0 {4 * w}x{4 * h}x24", viewer(), *map(str, files), str(rbl),
           "--screenshot-to", str(raw), "--window-size", f"{w}x{h}", "--port", "auto"]
    home = out.with_name(f".{out.name}.home")  # no viewer state of the user's, none left behind
    home.mkdir(exist_ok=True)
    env = {**os.environ, "RUST_LOG": "error", "HOME": str(home), "XDG_DATA_HOME": str(home),
           "XDG_CONFIG_HOME": str(home), "XDG_CACHE_HOME": str(home), "XDG_RUNTIME_DIR": str(home)}
    env.pop("RERUN", None)
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT_S, env=env)
        if proc.returncode != 0 or not raw.is_file():
            tail = (proc.stderr.strip().splitlines() or [f"exit {proc.returncode}"])[-1]
            raise StudyError(f"the viewer made no screenshot of {files[0]}: {tail}")
        with Image.open(raw) as im:
            return im.convert("RGB").resize(size, Image.LANCZOS)
    finally:
        raw.unlink(missing_ok=True)
        shutil.rmtree(home, ignore_errors=True)


def same_image(a, b, shift: int = SAME_SHIFT) -> bool:
    """Do two screenshots show the same thing? Each pixel of one must have a pixel within ``shift`` px in the
    other that is within ``SAME_LEVEL`` of it, for all but ``SAME_FRACTION`` of the pixels (both ways)."""
    import numpy as np

    x, y = np.asarray(a, dtype=np.int16), np.asarray(b, dtype=np.int16)
    if x.shape != y.shape:
        return False

    def unmatched(p, q):
        h, w = p.shape[:2]
        pad = np.pad(q, ((shift, shift), (shift, shift), (0, 0)), mode="edge")
        best = np.full((h, w), np.iinfo(np.int16).max, dtype=np.int16)
        for dy in range(2 * shift + 1):
            for dx in range(2 * shift + 1):
                np.minimum(best, np.abs(p - pad[dy:dy + h, dx:dx + w]).max(axis=-1), out=best)
        return float((best > SAME_LEVEL).mean())

    return max(unmatched(x, y), unmatched(y, x)) <= SAME_FRACTION


def shoot(files, rbl: Path, out: Path, size: tuple[int, int], max_shots: int = MAX_SHOTS) -> Path:
    """A settled screenshot of ``files`` opened with blueprint ``rbl``, scaled to ``size`` and written to ``out``.

    ``--screenshot-to`` can fire before the data has loaded and the plot has settled (a Fig. 5
    surface was once drawn at -0.86 where the data is +0.002; the next shot was right), and
    rerun 0.41 offers no state to wait on. So the viewer is run again until two consecutive
    shots agree (:func:`same_image`), at most ``max_shots`` times; the agreed image is kept.
    Never settling is an error naming the file. ``max_shots=1`` keeps the first shot.
    """
    from PIL import Image

    prev = None
    for _ in range(max(1, max_shots)):
        img = _shot(files, rbl, out, size)
        if max_shots <= 1 or (prev is not None and same_image(prev, img)):
            break
        prev = img
    else:
        raise StudyError(f"the viewer's screenshots of {files[0]} ({rbl.stem}) never settled: "
                         f"{max_shots} consecutive shots all differed")
    tmp = out.with_name(f".{out.name}.tmp")
    img.quantize(colors=256, method=Image.Quantize.FASTOCTREE).save(tmp, format="PNG", optimize=True)
    os.replace(tmp, out)
    return out


def line_rows(image, rgb: tuple[int, int, int], tol: int = 40):
    """(columns, rows): for each image column holding pixels within ``tol`` of colour ``rgb``, the median row
    of those pixels (where a plotted line of that colour is drawn). Used to check a screenshot against data."""
    import numpy as np

    im = np.asarray(image.convert("RGB"), dtype=np.int16)
    hit = (np.abs(im - np.asarray(rgb, dtype=np.int16)).max(axis=-1) <= tol)
    cols = np.flatnonzero(hit.any(axis=0))
    rows = np.array([np.median(np.flatnonzero(hit[:, c])) for c in cols])
    return cols, rows


def merge(files, out: Path) -> Path:
    """``rerun rrd merge`` of a recording's segments into one file: with several files the viewer
    keeps their embedded blueprint and ignores the ``.rbl`` (seen with rerun 0.41)."""
    proc = subprocess.run([viewer(), "rrd", "merge", *map(str, files), "-o", str(out)], capture_output=True,
                          text=True, timeout=TIMEOUT_S)
    if proc.returncode != 0 or not out.is_file():
        raise StudyError(f"rerun rrd merge of {files[0].parent} failed: "
                         f"{(proc.stderr.strip().splitlines() or ['?'])[-1]}")
    return out


def tab_entities(item) -> list[str] | None:
    """The entity paths the views of a tab (container or view) show, or None when one of them shows a whole
    subtree it cannot name (origin ``/``)."""
    out: list[str] = []
    if isinstance(item, rrb.View):
        contents = item.contents
        queries = [str(c) for c in contents] if isinstance(contents, list | tuple) else [str(contents)]
        for q in queries:
            q = q.strip().removeprefix("+").strip()
            path = q.replace("$origin", str(item.origin)).removesuffix("/**")
            if path in ("", "/"):
                return None
            out += [path, path + "/**"] if q.endswith("/**") else [path]
        return out
    for child in getattr(item, "contents", None) or []:
        sub = tab_entities(child)
        if sub is None:
            return None
        out += sub
    return out


def subset(path: Path, entities: list[str], out: Path, application_id: str) -> Path:
    """The part of recording ``path`` a tab shows (its entities, the recording properties), written to ``out``
    with the same application and recording id, so that the viewer opens it with the tab's blueprint.

    The viewer loads a file progressively and ``--screenshot-to`` may fire before the last chunk
    is in (a 46 MB simulation recording under load: four shots, four different images); a tab's
    few megabytes load before it.
    """
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    (rec,) = reader.recordings()
    keep = sorted(set(entities)) + ["/__properties/**"]
    reader.stream(store=rec).filter(content=keep).write_rrd(out, application_id=application_id,
                                                           recording_id=rec.recording_id)
    return out


def render(target: Target, out_dir: Path, size=(1400, 900), tabs: list[int] | None = None,
           log=print, max_shots: int = MAX_SHOTS) -> list[Path]:
    """Every tab (or those indexed by ``tabs``) of ``target`` into ``out_dir/recording_<name>_<tab>.png``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    names = target.tabs()
    written = []
    with tempfile.TemporaryDirectory(prefix="softsmc-shots-") as tmp:
        files = target.files if len(target.files) == 1 else (merge(target.files, Path(tmp) / "merged.rrd"),)
        for i, tab in enumerate(names):
            if tabs is not None and i not in tabs:
                continue
            rbl = Path(tmp) / f"tab{i}.rbl"
            bp = target.blueprint(i)
            bp.save(target.application_id, str(rbl))
            shown = tab_entities(bp.root_container.contents[i]) if isinstance(bp.root_container, rrb.Tabs) else None
            tab_files = files if shown is None else (subset(files[0], shown, Path(tmp) / f"tab{i}.rrd",
                                                            target.application_id),)
            png = check_out(out_dir / f"{PREFIX}{target.name}_{slug(tab) if len(names) > 1 else 'layout'}.png",
                            what="screenshot", folder=False)
            written.append(shoot(tab_files, rbl, png, size, max_shots))
            log(f"  {target.name}: {tab!r} -> {png}")
    return written


def copy_docs(written: list[Path], folder: Path) -> list[Path]:
    """Copy the rendered screenshots named in ``DOCS`` into ``folder`` under their docs names."""
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for src in written:
        if src.name in DOCS:
            dst = check_out(folder / DOCS[src.name], what="screenshot", folder=False)
            if dst.resolve() != src.resolve():
                tmp = dst.with_name(f".{dst.name}.tmp")
                shutil.copyfile(src, tmp)
                os.replace(tmp, dst)
            out.append(dst)
    return out


# ---------------------------------------------------------------- the three recordings
def simulation_target(rrd_path: str | Path) -> Target:
    """The simulation recording; its schemes and horizon come from the recording's config property."""
    import json

    from study.simulation import recording

    path = Path(rrd_path)
    cfg = json.loads(_property(path, "/__properties/config", "json"))
    schemes, t_end = list(cfg["schemes"]["run"]), float(cfg["simulation"]["T"])
    try:
        abl = list(_property(path, "/__properties/config", "ablations", single=False))
        layout = json.loads(_property(path, "/__properties/layout", "json"))
        t_end = float(_property(path, "/__properties/layout", "t_end"))
    except StudyError:  # a recording written before the layout property (issue 23)
        abl, layout = [], None
    return Target("simulation", (path,), recording.APPLICATION_ID,
                  lambda: recording.blueprint(schemes, t_end, ablations=abl, layout_=layout))


def experiment_target(run: str | Path) -> Target:
    """An experiment run (its folder or ``logs/``): the summary segment and every scheme's segment."""
    from study.experiment.command import APPLICATION_ID
    from study.experiment.rig import record
    from study.experiment.rig.logs import log_folder, read_run_json

    logs = log_folder(run)
    run = read_run_json(logs)
    schemes, duration = list(run["schemes"]), run.get("duration")
    files = [p for p in [logs / record.SUMMARY_FILE, *(logs / s / "recording.rrd" for s in schemes)] if p.is_file()]
    if not files:
        raise StudyError(f"{logs}: no recording (summary.rrd, <scheme>/recording.rrd)")
    return Target("experiment", tuple(files), APPLICATION_ID, lambda: record.blueprint(schemes, duration=duration))


def calibration_target(rrd_path: str | Path) -> Target:
    from calibration import recording as cal

    return Target("calibration", (Path(rrd_path),), cal.APP_ID, cal.blueprint)


def _property(path: Path, entity: str, column: str, single: bool = True):
    from rerun.chunk import RrdReader

    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path == entity and chunk.is_static:
            batch = chunk.to_record_batch()
            if column in batch.schema.names:
                values = batch.column(column).to_pylist()[0]
                return values[0] if single else values
    raise StudyError(f"{path}: no {entity} {column} (not a simulation recording of this package)")


def make_recordings(folder: Path, which=RECORDINGS, log=print) -> dict[str, Path]:
    """Short runs producing the recordings into ``folder``; returns name -> path given to its target."""
    py = sys.executable
    found = {}

    def run(cmd, what):
        log(f"  producing the {what} recording: {' '.join(cmd[1:])}")
        proc = subprocess.run([py, *cmd], capture_output=True, text=True, timeout=600)
        if proc.returncode != 0:
            raise StudyError(f"the {what} run failed: {(proc.stderr.strip().splitlines() or ['?'])[-1]}")

    if "simulation" in which:
        run(["-m", "study", "simulate", "--out", str(folder / "sim"), "--set", "refinement.T=0.2",
             "--set", "output.errata_effects=false"], "simulation")
        found["simulation"] = folder / "sim" / "recordings" / "simulation.rrd"
    if "experiment" in which:
        run(["-m", "study", "experiment", "--rig", "sim", "--duration", "10", "--out", str(folder / "exp")],
            "experiment")
        found["experiment"] = folder / "exp" / "latest"
    if "calibration" in which:
        from softsmc.params import data_dir

        sample = data_dir() / "samples" / "calibration"
        run(["-m", "calibration", "run", str(sample / "video.avi"), str(sample / "sensor.csv"), "--branches",
             "--out", str(folder / "cal")], "calibration")
        found["calibration"] = folder / "cal" / "calibration.rrd"
    return found


TARGETS = {"simulation": simulation_target, "experiment": experiment_target, "calibration": calibration_target}


def _size(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"(\d+)x(\d+)", text)
    if not m or not (200 <= int(m[1]) <= 4000 and 200 <= int(m[2]) <= 4000):
        raise argparse.ArgumentTypeError(f"--size {text!r}: expected WIDTHxHEIGHT, each 200-4000 px")
    return int(m[1]), int(m[2])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m study.screenshots", description=__doc__.split("\n\n")[0],
                                formatter_class=HelpFormatter)
    p.add_argument("--simulation", help="simulation.rrd (default: produced by a short run)")
    p.add_argument("--experiment", help="an experiment run folder or its logs/ (default: produced by a short run)")
    p.add_argument("--calibration", help="calibration.rrd (default: produced from the committed sample)")
    p.add_argument("--only", default=",".join(RECORDINGS), help="recordings to render (default: all three)")
    p.add_argument("--out", default="results/screenshots", help="folder of the PNGs, one per tab")
    p.add_argument("--docs", help="also copy the few screenshots the docs show into this folder (e.g. docs/img)")
    p.add_argument("--size", type=_size, default=(1400, 900), help="window size WIDTHxHEIGHT (default 1400x900)")
    args = p.parse_args(argv)

    def go() -> int:
        only = [s.strip() for s in args.only.split(",") if s.strip()]
        bad = [s for s in only if s not in RECORDINGS]
        if bad:
            raise StudyError(f"--only {','.join(bad)}: expected any of {', '.join(RECORDINGS)}")
        reason = unavailable()
        if reason:
            print(f"screenshots skipped: {reason}")
            return 0
        given = {k: getattr(args, k) for k in only if getattr(args, k)}
        with tempfile.TemporaryDirectory(prefix="softsmc-recordings-") as tmp:
            paths = {**make_recordings(Path(tmp), [k for k in only if k not in given]), **given}
            written = []
            for name in only:
                target = TARGETS[name](paths[name])
                written += render(target, Path(args.out), args.size)
        print(f"wrote {len(written)} screenshots to {args.out}")
        if args.docs:
            copied = copy_docs(written, Path(args.docs))
            print(f"copied {len(copied)} of them to {args.docs}: " + ", ".join(p.name for p in copied))
        return 0

    return run_main(go, (StudyError,))


if __name__ == "__main__":
    sys.exit(main())
