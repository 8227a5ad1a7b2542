"""Time the default test suite (``pytest -m "not slow"``) and write the "Test suite" section of docs/performance.md.

Runs ``python -m pytest -m "not slow" -q -p no:randomly --durations=60 --junitxml=...`` once in a subprocess
(the suite as ``make test`` runs it, ruff aside), with the machine's load average before and after (the
machine is shared; a loaded machine inflates every number). From the JUnit file: the per-file totals
(setup + call + teardown of each test, summed over the file); from pytest's ``--durations`` table: the 20
slowest phases, setup of shared fixtures shown separately. The section replaces the previous one;
``benchmarks/run.py`` (``make bench``) keeps it when it rewrites the rest of the file.

Usage: ``.venv/bin/python benchmarks/suite_time.py [--out docs/performance.md] [--log FILE] [PYTEST_ARGS...]``.
A wall time here is a measurement, never a test: no test asserts one.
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
    found = any(pyc.glob("numba-*/*.nbi")) if pyc.is_dir() else False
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


def section(res: dict) -> str:
    L = [HEADING, "",
         "Written by `.venv/bin/python benchmarks/suite_time.py` (the default suite, `pytest -m \"not slow\"`, as "
         "`make test` runs it after ruff); do not edit by hand. The machine is shared by several engineers: the load "
         "average (1, 5, 15 min) before and after the run is given, and at a load above the 2 cores every time "
         "below is inflated. No test asserts a wall time.", "",
         "| | |", "|---|---|",
         f"| date | {res['date']} |",
         f"| load before | {res['load_before']} |",
         f"| load after | {res['load_after']} |",
         f"| wall time | **{res['wall_s']:.0f} s** ({res['wall_s'] / 60:.1f} min; target: about 4 min idle, CI "
         "well under 15 min) |",
         f"| CPU time | {res['cpu_s']:.0f} s (user + system of pytest and the processes it started; "
         "less dependent on the load than the wall time) |",
         f"| numba cache | {res['cache']} |",
         f"| result | {res['summary']} |", ""]
    files = list(res["files"].items())
    L += [f"Per file (the {min(15, len(files))} costliest of {len(files)}; seconds of setup + call + teardown, "
          "shared fixtures counted in the file that first uses them):", "",
          "| file | s | share |", "|---|---|---|"]
    tot = sum(res["files"].values()) or 1.0
    L += [f"| `{f}` | {s:.1f} | {100 * s / tot:.0f}% |" for f, s in files[:15]]
    L += ["", "The 20 slowest phases (pytest `--durations`; a `setup` row is a fixture's first build):", "",
          "| s | phase | test |", "|---|---|---|"]
    L += [f"| {s:.1f} | {ph} | `{t}` |" for s, ph, t in res["durations"]]
    return "\n".join(L) + "\n"


def replace_section(text: str, new: str) -> str:
    """``text`` with its ``## Test suite`` section (up to the next ``## `` heading or the end) replaced by ``new``,
    or ``new`` appended."""
    m = re.search(rf"^{re.escape(HEADING)}\n.*?(?=^## |\Z)", text, re.M | re.S)
    if m:
        return text[:m.start()] + new + ("\n" if text[m.end():] else "") + text[m.end():]
    return text.rstrip("\n") + "\n\n" + new


def existing_section(text: str) -> str | None:
    """The ``## Test suite`` section of ``text`` (for ``benchmarks/run.py`` to carry over), or None."""
    m = re.search(rf"^{re.escape(HEADING)}\n.*?(?=^## |\Z)", text, re.M | re.S)
    return m.group(0).rstrip("\n") + "\n" if m else None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(ROOT / "docs" / "performance.md"))
    ap.add_argument("--log", help="also save pytest's full output here")
    args, extra = ap.parse_known_args(argv)
    with tempfile.TemporaryDirectory(prefix="softsmc-suite-") as tmp:
        junit = Path(tmp) / "junit.xml"
        cmd = [sys.executable, "-m", "pytest", "-m", "not slow", "-q", "-p", "no:randomly", "--durations=60",
               f"--junitxml={junit}", *extra]
        res = {"date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"), "load_before": load()}
        print(f"suite_time: {' '.join(cmd[1:])} (load {res['load_before']})", file=sys.stderr)
        res["cache"] = cache_state()
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        res["wall_s"] = time.perf_counter() - t0
        ru = resource.getrusage(resource.RUSAGE_CHILDREN)  # pytest and every process it waited for
        res["cpu_s"] = ru.ru_utime + ru.ru_stime
        res["load_after"] = load()
        if args.log:
            Path(args.log).write_text(proc.stdout + proc.stderr)
        res["summary"] = summary_line(proc.stdout)
        res["durations"] = durations(proc.stdout)
        res["files"] = per_file(junit) if junit.is_file() else {}
    out = Path(args.out)
    out.write_text(replace_section(out.read_text() if out.is_file() else "# Performance\n", section(res)))
    print(f"suite_time: {res['wall_s']:.0f} s, {res['summary']} -> {out}", file=sys.stderr)
    return proc.returncode


if __name__ == "__main__":
    sys.exit(main())
