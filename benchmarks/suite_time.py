"""Time the default test suite (``pytest -m "not slow"``) and write the "Test suite" section of docs/performance.md.

Runs ``python -m pytest -m "not slow" -q -p no:randomly --durations=60 --junitxml=...`` once in a subprocess
(the suite as ``make test`` runs it, ruff aside), with the machine's load average before and after (the
machine is shared; a loaded machine inflates every number). From the JUnit file: the per-file totals
(setup + call + teardown of each test, summed over the file); from pytest's ``--durations`` table: the 20
slowest phases, setup of shared fixtures shown separately. The section replaces the previous one;
``benchmarks/run.py`` (``make bench``) keeps it when it rewrites the rest of the file.

``--cold`` runs the suite with an empty numba cache (a fresh ``NUMBA_CACHE_DIR``, as CI's fresh clone starts: every
kernel compiles once); ``--cold-and-warm`` then runs it again on the cache the first run filled, and the section
shows both side by side (``make test-time``). Without either flag the suite runs on whatever cache there is.

Usage: ``.venv/bin/python benchmarks/suite_time.py [--out docs/performance.md] [--log FILE] [--cold |
--cold-and-warm] [PYTEST_ARGS...]`` (``make test-time`` passes the Makefile's ``PYTEST_WORKERS``, ``-n 2 --dist
loadfile``). A wall time here is a measurement, never a test: no test asserts one.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
HEADING = "## Test suite"


def load() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "unknown"


def cache_state() -> str:
    """Whether the run starts with an empty numba cache (as CI's fresh clone does: every kernel compiles once)."""
    env = os.environ.get("NUMBA_CACHE_DIR")
    if env:
        d = Path(env)
        empty = not d.exists() or not any(d.iterdir())
        return f"{'cold' if empty else 'warm'} (NUMBA_CACHE_DIR, {'empty' if empty else 'filled'} at the start)"
    pyc = ROOT / "softsmc" / "__pycache__"
    found = any(pyc.glob("numba-*/**/*.nbi")) if pyc.is_dir() else False  # the index files sit a folder deeper
    return "softsmc/__pycache__/numba-* " + ("present (warm if it matches the sources)" if found else "absent (cold)")


def per_file(junit: Path) -> dict[str, float]:
    """Seconds per test file, summed over its test cases (pytest's JUnit ``time`` is setup + call + teardown)."""
    totals: dict[str, float] = defaultdict(float)
    for case in ET.parse(junit).getroot().iter("testcase"):
        name = case.get("classname", "")
        parts = name.split(".")
        # classname is the dotted module path, plus a class name when the test is a method
        while parts and not (ROOT / Path(*parts)).with_suffix(".py").is_file():
            parts = parts[:-1]
        key = (Path(*parts).as_posix() + ".py") if parts else name
        totals[key] += float(case.get("time", 0.0))
    return dict(sorted(totals.items(), key=lambda kv: -kv[1]))


def durations(stdout: str, n: int = 20) -> list[tuple[float, str, str]]:
    """The first ``n`` rows of pytest's ``slowest durations`` table: (seconds, phase, test id)."""
    rows = []
    for m in re.finditer(r"^(\d+\.\d+)s (setup|call|teardown)\s+(\S.*)$", stdout, re.M):
        rows.append((float(m.group(1)), m.group(2), m.group(3).strip()))
    return rows[:n]


def summary_line(stdout: str) -> str:
    lines = [ln.strip("= ").strip() for ln in stdout.splitlines() if re.search(r"\d+ (passed|failed)", ln)]
    return lines[-1] if lines else "no summary line"


def section(runs: list[dict]) -> str:
    """The section for one or more runs (cold, then warm): a column each in the summary, the per-file and slowest
    tables of the last run (the warm one, when both ran)."""
    last = runs[-1]
    head = "| |" + "".join(f" {r['label']} |" for r in runs)
    L = [HEADING, "",
         "Written by `.venv/bin/python benchmarks/suite_time.py` (`make test-time`: the default suite, `pytest -m "
         "\"not slow\"`, as `make test` runs it after ruff, on the same 2 workers); do not edit by hand. The machine "
         "is shared by several engineers: the load average (1, 5, 15 min) before and after each run is given, and at a "
         "load above the 2 cores every time below is inflated. No test asserts a wall time.", "",
         head, "|---|" + "---|" * len(runs)]

    def row(name, fmt):
        return f"| {name} |" + "".join(f" {fmt(r)} |" for r in runs)

    L += [row("date", lambda r: r["date"]),
          row("pytest arguments", lambda r: f"`{r['args']}`"),
          row("load before", lambda r: r["load_before"]),
          row("load after", lambda r: r["load_after"]),
          row("wall time", lambda r: f"**{r['wall_s']:.0f} s** ({r['wall_s'] / 60:.1f} min)"),
          row("CPU time", lambda r: f"{r['cpu_s']:.0f} s"),
          row("numba cache", lambda r: r["cache"]),
          row("result", lambda r: r["summary"]), "",
          "Target: about 4 min (240 s) wall on the idle machine; CI (a fresh clone: a cold cache) well under its "
          "90 min. CPU time is user + system of pytest and every process it started (its workers included): less "
          "dependent on the load than the wall time.", ""]
    files = list(last["files"].items())
    L += [f"Per file, {last['label']} run (the {min(15, len(files))} costliest of {len(files)}; seconds of setup + "
          "call + teardown, shared fixtures counted in the file that first uses them):", "",
          "| file | s | share |", "|---|---|---|"]
    tot = sum(last["files"].values()) or 1.0
    L += [f"| `{f}` | {s:.1f} | {100 * s / tot:.0f}% |" for f, s in files[:15]]
    L += ["", f"The 20 slowest phases, {last['label']} run (pytest `--durations`; a `setup` row is a fixture's first "
          "build):", "", "| s | phase | test |", "|---|---|---|"]
    L += [f"| {s:.1f} | {ph} | `{t}` |" for s, ph, t in last["durations"]]
    if len(runs) > 1:
        first = runs[0]
        L += ["", f"The 10 slowest phases of the {first['label']} run (where compilation goes):", "",
              "| s | phase | test |", "|---|---|---|"]
        L += [f"| {s:.1f} | {ph} | `{t}` |" for s, ph, t in first["durations"][:10]]
    return "\n".join(L) + "\n"


def replace_section(text: str, new: str) -> str:
    """``text`` with its ``## Test suite`` section (up to the next ``## `` heading or the end) replaced by ``new``,
    or ``new`` appended."""
    m = re.search(rf"^{re.escape(HEADING)}\n.*?(?=^## |\Z)", text, re.M | re.S)
    if m:
        return text[:m.start()] + new + ("\n" if text[m.end():] else "") + text[m.end():]
    return text.rstrip("\n") + "\n\n" + new


def existing_section(text: str) -> str | None:
    """The ``## Test suite`` section of ``text`` and the hand-written ``## Test suite...`` sections right after it
    (for ``benchmarks/run.py`` to carry over), or None."""
    m = re.search(rf"^{re.escape(HEADING)}\n.*?(?=^## (?!{re.escape(HEADING[3:])})|\Z)", text, re.M | re.S)
    return m.group(0).rstrip("\n") + "\n" if m else None


def run_suite(extra: list[str], label: str, env: dict[str, str] | None = None, log: Path | None = None) -> dict:
    """One timed run of the default suite (a subprocess); the numbers of :func:`section`."""
    with tempfile.TemporaryDirectory(prefix="softsmc-suite-") as tmp:
        junit = Path(tmp) / "junit.xml"
        cmd = [sys.executable, "-m", "pytest", "-m", "not slow", "-q", "-p", "no:randomly", "--durations=60",
               f"--junitxml={junit}", *extra]
        res = {"label": label, "args": " ".join(["-m", "'not slow'", *extra]),
               "date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"), "load_before": load()}
        print(f"suite_time: {label}: {' '.join(cmd[1:])} (load {res['load_before']})", file=sys.stderr)
        old_env = os.environ.copy()
        os.environ.update(env or {})
        try:
            res["cache"] = cache_state()
        finally:
            os.environ.clear()
            os.environ.update(old_env)
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env={**os.environ, **(env or {})})
        res["wall_s"] = time.perf_counter() - t0
        ru = resource.getrusage(resource.RUSAGE_CHILDREN)  # pytest and every process it waited for
        res["cpu_s"] = (ru.ru_utime + ru.ru_stime) - (before.ru_utime + before.ru_stime)
        res["load_after"] = load()
        if log is not None:
            log.write_text(proc.stdout + proc.stderr)
        res["summary"] = summary_line(proc.stdout)
        res["durations"] = durations(proc.stdout)
        res["files"] = per_file(junit) if junit.is_file() else {}
        res["returncode"] = proc.returncode
    print(f"suite_time: {label}: {res['wall_s']:.0f} s wall, {res['cpu_s']:.0f} s CPU, {res['summary']}",
          file=sys.stderr)
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(ROOT / "docs" / "performance.md"))
    ap.add_argument("--log", help="also save pytest's full output here (FILE, and FILE.cold for the cold run)")
    cache = ap.add_mutually_exclusive_group()
    cache.add_argument("--cold", action="store_true", help="run on an empty numba cache (a fresh NUMBA_CACHE_DIR)")
    cache.add_argument("--cold-and-warm", action="store_true",
                       help="run on an empty numba cache, then again on the cache that run filled")
    args, extra = ap.parse_known_args(argv)
    log = Path(args.log) if args.log else None
    runs = []
    with tempfile.TemporaryDirectory(prefix="softsmc-numba-") as cache_dir:
        if args.cold or args.cold_and_warm:
            env = {"NUMBA_CACHE_DIR": cache_dir}
            runs.append(run_suite(extra, "cold cache", env, log.with_name(log.name + ".cold") if log else None))
            if args.cold_and_warm:
                runs.append(run_suite(extra, "warm cache", env, log))
        else:
            runs.append(run_suite(extra, "this run", None, log))
    out = Path(args.out)
    out.write_text(replace_section(out.read_text() if out.is_file() else "# Performance\n", section(runs)))
    print(f"suite_time: -> {out}", file=sys.stderr)
    return max(r["returncode"] for r in runs)


if __name__ == "__main__":
    sys.exit(main())
