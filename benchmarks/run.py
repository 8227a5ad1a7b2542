"""``make bench``: measure softsmc's speed and write docs/performance.md.

Measured side by side in one run:

1. closed-loop steps per second of the compiled simulator, per scheme, against the
   plain per-step Python loop of :mod:`benchmarks.reference_loop` (and their agreement);
2. the peer: OpenSMC 2.0.0's Simulator + super-twisting ClassicalSMC on its
   DoubleIntegrator against the same law compiled from softsmc's kernels
   (:mod:`benchmarks.peer_opensmc`), with trajectory agreement;
3. the wall time of ``python -m study simulate`` and its phase split (from the
   ``timings.json`` the command writes, when it does);
4. the Monte Carlo study (``python -m study montecarlo``) at the reference settings,
   and how it scales with the number of workers;
5. the batched evaluator of issue 12 (:mod:`benchmarks.batched`): its steps per second against
   the scalar loop's for each paper scheme, and the agreement of its metrics;
6. ``python -m study explain`` end to end, when the command is available: ``--strategy joint --trials N``
   (the speed target's 2000 trials of the shared configuration, issue 24: at most 4 minutes) and the staged
   search at ``make explain``'s budget (``--trials 100``, one of its two runs: each scheme alone, the shared
   configuration, least squares, blocks, polish, sparse chains; issue 21: both runs within 10 minutes);
7. the firmware core's 1 ms tick (:mod:`benchmarks.firmware_tick`): Cortex-M3 cycles per millisecond from
   QEMU's trace, and microseconds per tick through the host binding.

``--only study,firmware,montecarlo,explain`` runs those sections alone and splices them into the existing report
(the other sections and their machine line stay as the last full run wrote them; the spliced ones say when they ran).

Usage: ``.venv/bin/python benchmarks/run.py [--quick] [--mc-draws N] [--scaling-draws N]
[--explain-trials N]``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numba  # noqa: E402
import numpy as np  # noqa: E402

import softsmc  # noqa: E402
from benchmarks import batched, firmware_tick, lane_asm, reference_loop, suite_time  # noqa: E402
from benchmarks import peer_opensmc as peer  # noqa: E402
from softsmc import SimConfig, simulate  # noqa: E402
from softsmc.core import SIGNALS  # noqa: E402


# --------------------------------------------------------------------------------------
def machine_info() -> dict[str, str]:
    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        import opensmc

        peer_version = opensmc.__version__
    except ImportError:
        peer_version = "not installed"
    load = os.getloadavg() if hasattr(os, "getloadavg") else (math.nan,) * 3
    return {
        "date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "cpu": cpu,
        "cores": str(os.cpu_count()),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": numba.__version__,
        "softsmc": softsmc.__version__,
        "opensmc": peer_version,
        "load": "{:.2f} {:.2f} {:.2f}".format(*load),
    }


def best_of(fn, repeat: int) -> tuple[object, float]:
    best, out = math.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return out, best


# --------------------------------------------------------------------------------------
def bench_compiled_vs_python(T_compiled: float, T_python: float, repeat: int) -> dict:
    """Steps/s of the compiled loop (horizon T_compiled) and of the Python loop (T_python)."""
    for s in softsmc.SCHEME_NAMES:  # compile or load from the numba cache
        simulate(s, config=SimConfig(T=0.01))
    cfg_c = SimConfig(T=T_compiled)  # the reference study settings: dt 1e-4, 1 kHz output
    cfg_p = SimConfig(T=T_python)
    rows = []
    total = 0.0
    for s in softsmc.SCHEME_NAMES:
        _, tc = best_of(lambda s=s: simulate(s, config=cfg_c), repeat)
        total += tc
        (data, _), tp = best_of(lambda s=s: reference_loop.simulate_reference(s, config=cfg_p), 1)
        short = simulate(s, config=cfg_p)
        absent = softsmc.get_scheme(s).absent
        err = 0.0
        for i, name in enumerate(SIGNALS):
            if name in absent:
                continue
            a, b = short.data[:, i], data[:, i]
            d = np.abs(a - b) / (1.0 + np.abs(a))
            err = max(err, float(np.nanmax(d)))
        rows.append({"scheme": s, "compiled_s": tc, "compiled_sps": cfg_c.n_steps / tc,
                     "python_s": tp, "python_sps": cfg_p.n_steps / tp, "agreement": err})  # fmt: skip
    return {"rows": rows, "total_s": total, "steps": cfg_c.n_steps * len(softsmc.SCHEME_NAMES),
            "T_compiled": T_compiled, "T_python": T_python}  # fmt: skip


def bench_cold_start() -> float:
    """Wall time of a fresh interpreter that imports softsmc and runs all five schemes for 50 s."""
    code = ("import softsmc\nfor s in softsmc.SCHEME_NAMES: softsmc.simulate(s)\n")
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
    return time.perf_counter() - t0


def bench_peer(T: float, repeat: int) -> dict:
    case = peer.STCase(T=T)
    peer.warm()
    a, tp = peer.timed(peer.run_opensmc, case, 1)
    b, ts = peer.timed(peer.run_softsmc, case, repeat)
    return {"case": case, "peer_s": tp, "softsmc_s": ts, "peer_sps": case.n_steps / tp,
            "softsmc_sps": case.n_steps / ts, "diff": peer.compare(a, b)}  # fmt: skip


#: timed runs of ``python -m study simulate`` (after one that fills the caches); the median is reported
STUDY_RUNS = 5


def bench_study(tmp: Path, runs: int = STUDY_RUNS) -> dict:
    """``python -m study simulate`` in fresh processes: a first run fills the caches (numba's, the OS's), then
    ``runs`` are timed (cold process, warm caches). The run of median wall time is reported, with its
    ``timings.json``, beside the range of all of them (on this shared machine one run's time moves by a third
    from hour to hour)."""
    out = tmp / "simulation"
    cmd = [sys.executable, "-m", "study", "simulate", "--out", str(out), "--quiet"]
    first = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    timed = []
    for _ in range(runs):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)  # fmt: skip
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)  # the command and its figure child (waited for)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        tj = out / "timings.json"
        timings = json.loads(tj.read_text()) if proc.returncode == 0 and tj.is_file() else None
        timed.append((wall, cpu, proc, timings))
        if proc.returncode != 0:
            break
    timed.sort(key=lambda r: r[0])
    wall, cpu, proc, timings = timed[len(timed) // 2]
    res = {"wall_s": wall, "cpu_s": cpu, "rc": proc.returncode or first.returncode,
           "stderr": (proc.stderr or first.stderr).strip().splitlines()[-3:],
           "walls": [r[0] for r in timed], "cpus": [r[1] for r in timed]}
    if timings is not None:
        res["timings"] = timings
    return res


def bench_montecarlo(tmp: Path, draws: int, workers: int, scheduler: str = "local", T: float | None = None) -> dict:
    out = tmp / f"mc-{scheduler}-{workers}-{draws}"
    cmd = [sys.executable, "-m", "study", "montecarlo", "--draws", str(draws), "--workers", str(workers),
           "--scheduler", scheduler, "--out", str(out), "--no-progress"]  # fmt: skip
    if T is not None:
        cmd += ["--set", f"simulation.T={T}"]
    load0 = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
    cpu0 = _children_cpu()
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        return {"wall_s": wall, "rc": proc.returncode, "stderr": proc.stderr[-2000:]}
    timings = json.loads((out / "timings.json").read_text())
    load1 = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
    return {"wall_s": wall, "rc": 0, "timings": timings, "summary": (out / "summary.md").read_text(), "out": out,
            "cpu_s": _children_cpu() - cpu0, "load": (load0, load1)}


def _children_cpu() -> float:
    """User + system CPU seconds of the finished child processes (the command and its workers)."""
    import resource

    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def bench_batched(T: float, repeat: int) -> dict:
    """Batched vs scalar steps per CPU second for each paper scheme, and the metric agreement."""
    return {"rows": batched.throughput(T=T, repeat=repeat), "agreement": batched.agreement(), "T": T,
            "repeat": repeat}  # fmt: skip


#: wall-time bound of each explain run (s): the run is stopped and reported as not finished
EXPLAIN_TIMEOUT_S = 1200


#: the staged search's budget of ``make explain`` (EXPLAIN_ARGS), timed beside the joint 2000 trials
STAGED_TRIALS = 100


def bench_explain(tmp: Path, trials: int, strategy: str = "joint") -> dict:
    """Wall time of ``python -m study explain --strategy S --trials N --out DIR``, or why it was skipped."""
    helped = subprocess.run([sys.executable, "-m", "study", "explain", "--help"], cwd=ROOT, capture_output=True,
                            text=True)  # fmt: skip
    if helped.returncode != 0:
        tail = (helped.stderr.strip().splitlines() or [""])[-1]
        return {"skipped": f"`python -m study explain --help` exited {helped.returncode}: {tail}"}
    out = tmp / f"explain-{strategy}"
    cmd = [sys.executable, "-m", "study", "explain", "--strategy", strategy, "--trials", str(trials), "--out",
           str(out), "--quiet"]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=EXPLAIN_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return {"trials": trials, "strategy": strategy, "timeout": True, "wall_s": time.perf_counter() - t0}
    wall = time.perf_counter() - t0
    res = {"trials": trials, "strategy": strategy, "wall_s": wall, "rc": proc.returncode,
           "stderr": proc.stderr.strip().splitlines()[-3:], "stdout": proc.stdout.strip().splitlines()[-2:]}
    return res


def bench_explain_runs(tmp: Path, trials: int) -> list[dict]:
    """Section 6's two runs: the joint search of ``trials`` trials, and the staged search at make explain's budget
    (at most ``trials``)."""
    out = []
    for strategy, n in (("joint", trials), ("staged", min(STAGED_TRIALS, trials))):
        print(f"bench: python -m study explain --strategy {strategy} --trials {n}", file=sys.stderr)
        out.append(bench_explain(tmp, n, strategy))
    return out


# --------------------------------------------------------------------------------------
def _fmt_sps(x: float) -> str:
    return f"{x / 1e6:.2f} M" if x >= 1e6 else f"{x / 1e3:.1f} k"


def _study_split(t: dict) -> tuple[list[str], float | None]:
    """Markdown lines for the study's phase split, and the recording + tables share (or None)."""
    phases = {k: v for k, v in t.items() if isinstance(v, int | float) and not isinstance(v, bool)}
    nested = next((t[k] for k in ("timings_s", "phases") if isinstance(t.get(k), dict)), None)
    if nested:
        phases = {k: v for k, v in nested.items() if isinstance(v, int | float)}
    total = phases.get("total_s") or phases.get("total") or sum(v for k, v in phases.items() if "total" not in k)
    lines = ["| phase | wall time (s) | share |", "|---|---|---|"]
    for k, v in phases.items():
        if "total" in k:
            continue
        lines.append(f"| {k} | {v:.2f} | {v / total:.0%} |" if total else f"| {k} | {v:.2f} | |")
    lines.append(f"| total (as reported) | {total:.2f} | |")
    rt = sum(v for k, v in phases.items() if ("record" in k or "table" in k) and "total" not in k)
    share = rt / total if total and rt else None
    return lines, share


def _section3(st: dict | None) -> list[str]:
    L: list[str] = []
    L += ["## 3. `python -m study simulate`", ""]
    if st is None:
        L += ["Skipped.", ""]
    elif st["rc"] != 0:
        L += [f"The command failed or is not available yet (exit {st['rc']}): "
              f"`{' '.join(st['stderr'])}`. Split unavailable.", ""]
    else:
        walls = st.get("walls", [st["wall_s"]])
        L += [f"End to end (subprocess, ten runs with the ablations and their refinement runs, tables, figures, "
              f"errata effects, report, recording), cold process with warm caches (after a first run that fills "
              f"them), the median of {len(walls)} runs: **{st['wall_s']:.2f} s** wall (range "
              f"{min(walls):.2f}-{max(walls):.2f} s; target: under 4 s, issue 24)."]
        if "cpu_s" in st:
            cores = os.cpu_count() or 1
            L += [f"CPU time of that run (user + system, the command and its figure child; less dependent on the "
                  f"load than the wall time): {st['cpu_s']:.1f} s on the {cores} cores, so no schedule of this work "
                  f"could end before {st['cpu_s'] / cores:.2f} s: under 4 s needs less CPU, not only more overlap."]
        L += [""]
        if "timings" in st:
            lines, share = _study_split(st["timings"])
            ph = st["timings"].get("timings_s", {})
            outside = st["wall_s"] - ph.get("total", math.nan)
            L += ["Phase split from the command's `timings.json`. Figures 3-8 are drawn in a forked child, forked",
                  "at start-up, before numba and pandas are imported (it imports matplotlib and pandas meanwhile,",
                  "on the other core) and drawing from the moment",
                  "the five paper runs are done: its time (the drawing alone) overlaps the rest of the simulation",
                  "phase (the ablations and the refinement runs), the errata effects, the report and the recording.",
                  "The errata reruns go on the pool's threads beside the recording's series, and the recording waits",
                  "for them (and the report) before its Verdict tab: its time includes theirs. So the shares add up",
                  "to more than 100 %:", ""] + lines + [""]
            L += [f"Outside the phases (interpreter start, imports, argument parsing, the output folder's commit): "
                  f"{outside:.2f} s.", ""]
            if share is not None:
                L += [f"Recording + tables: {share:.0%} of the reported total (target: at most 30 %; the recording's "
                      "time includes the errata reruns it waits for).", ""]
        else:
            L += ["The command wrote no `timings.json`: phase split unavailable.", ""]
    return L


def _section4(mc: dict | None, scaling: list) -> list[str]:
    """Section 4: the Monte Carlo timing run, its cost per lane-step, the scaling runs, the results."""
    L = ["## 4. Monte Carlo robustness study", ""]
    if mc is None:
        L += ["Skipped.", ""]
    elif mc["rc"] != 0:
        L += [f"Failed (exit {mc['rc']}): `{mc['stderr'][-500:]}`", ""]
    else:
        t = mc["timings"]
        L += [f"`python -m study montecarlo --draws {t['draws']} --workers {t['workers']}` at T = {t['T']:g} s, "
              f"dt = {t['dt']:g} s: {t['runs']} runs, {t['steps'] / 1e9:.2f} G steps, "
              f"**{t['total_s']:.0f} s** end to end (sweep {t['sweep_s']:.0f} s, outputs {t['outputs_s']:.1f} s; "
              f"target: 1000 draws x 5 schemes at most 30 s, issue 24). Process wall time {mc['wall_s']:.0f} s.",
              "Each worker evaluates its chunk of draws x schemes with the batched evaluator (section 5).", ""]
        L += _per_lane_step(mc)
    if scaling:
        base = next((s for s in scaling if s.get("rc") == 0 and s["timings"]["workers"] == 1
                     and s["timings"]["scheduler"] == "local"), None)  # fmt: skip
        L += ["Scaling with workers (same draws and seed, identical results):", "",
              "| executor | workers | draws | sweep (s) | runs/s | speed-up |", "|---|---|---|---|---|---|"]
        for s in scaling:
            if s.get("rc") != 0:
                L.append(f"| failed | | | | | `{s.get('stderr', '')[-200:]}` |")
                continue
            t = s["timings"]
            sp = base["timings"]["sweep_s"] / t["sweep_s"] if base else math.nan
            L.append(f"| {t['scheduler']} | {t['workers']} | {t['draws']} | {t['sweep_s']:.1f} | "
                     f"{t['runs'] / t['sweep_s']:.1f} | {sp:.2f}x |")
        L += [""]
    if mc is not None and mc["rc"] == 0:
        summary = mc["summary"].split("\n", 2)[2]  # drop the title
        summary = summary.replace("\n## ", "\n### ")
        L += ["### Results of this run", "", summary.strip(), ""]
        if mc.get("figure"):
            L += [f"![Monte Carlo distributions per scheme]({mc['figure']})", "",
                  f"The same figure comes out of `python -m study montecarlo --draws {mc['timings']['draws']} "
                  "--out results/montecarlo` (`boxplots.png`).", ""]
    return L


def _per_lane_step(mc: dict) -> list[str]:
    """The sweep's cost per lane-step (per core, from the wall time and the CPU time) beside the compute limit
    of the compiled lane loop (benchmarks/lane_asm.py), when that was measured."""
    t = mc["timings"]
    per_core = t["sweep_s"] * t["workers"] / t["steps"] * 1e9
    L = [f"Per lane-step: **{per_core:.1f} ns** per core (sweep wall time x {t['workers']} workers / {t['steps']:.3g} "
         f"steps); the command's CPU time {mc['cpu_s']:.0f} s (with any numba compilation a cold cache needs) is "
         f"{mc['cpu_s'] / t['steps'] * 1e9:.1f} ns per lane-step. Load average {mc['load'][0]:.2f} before the run, "
         f"{mc['load'][1]:.2f} after.", ""]
    asm = mc.get("asm")
    if asm:
        rows, ghz = asm
        L += [f"The compiled lane loop (`benchmarks/lane_asm.py`: the 64-lane kernel's innermost loop in numba's "
              f"`inspect_asm`, AVX2 float64 vectors of 4 lanes; clock {ghz:.2f} GHz from a dependent "
              "multiply-add chain). Compute limit per lane-step: the divider (`vdivpd` about 5 cycles, `vsqrtpd` "
              "about 9 per 256-bit vector on Zen 3, from the instruction tables) or the front end (6 instructions "
              "per cycle), whichever is larger; the loop has no libm call (the cube roots and the disturbance's "
              "sine are softsmc.elementary's, the reference's sine is computed once per step for all lanes).", "",
              "| scheme | lanes / iteration | instructions | vdivpd | vsqrtpd | vector mul/add/sub/max | masked stores "
              "| calls | limit (ns/lane-step) |", "|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            if not r.get("vectorised"):
                L.append(f"| {r['scheme']} | not vectorised | | | | | | | |")
                continue
            lim = lane_asm.limits(r, ghz)
            L.append(f"| {r['scheme']} | {r.get('lanes', 4)} | {r['instructions']} | {r['vdivpd']} | {r['vsqrtpd']} | "
                     f"{r['arith']} | {r['masked_stores']} | {r['calls']} | {lim['limit_ns']:.1f} |")
        L.append("")
    return L


def write_report(path: Path, info: dict, cvp: dict, cold: float | None, pr: dict | None, st: dict | None,
                 mc: dict | None, scaling: list[dict], quick: bool, bt: dict | None = None,
                 ex: list | None = None, fw: tuple | None = None) -> None:
    L: list[str] = []
    L += ["# Performance", "",
          "Written by `make bench` (`.venv/bin/python benchmarks/run.py`); do not edit by hand.",
          "Numbers are wall times on the machine below; it is shared, so the load average at the",
          "start of the run is given; the same code can time noticeably differently from one run to",
          "the next. Reproduce with `make bench` (about 20 minutes, the explain section bounded at",
          f"{EXPLAIN_TIMEOUT_S // 60} minutes; `--quick` for a smoke run with short horizons, `--mc-draws N",
          "--scaling-draws N --explain-trials N` to change the sweeps).", ""]
    if quick:
        L += ["**Quick run (short horizons): not the reference measurements.**", ""]
    L += ["## Machine", "", "| | |", "|---|---|"]
    L += [f"| {k} | {v} |" for k, v in info.items()]
    L += ["", "## 1. Compiled simulator vs plain Python loop", "",
          "Closed-loop steps per second, explicit Euler at dt = 1e-4 s, controller every step (A4),",
          "reference settings (simulation gains, sin(t) disturbance, 1 kHz output). Compiled: horizon",
          f"{cvp['T_compiled']:g} s, best of several runs after the numba cache is loaded. Python:",
          "`benchmarks/reference_loop.py`, the same closed loop written again from the paper's equations in",
          f"plain Python floats (it does not call the numba kernels), horizon {cvp['T_python']:g} s. Agreement is",
          "the largest |compiled - Python| / (1 + |compiled|) over every recorded signal of that horizon",
          "(the test suite holds it to 1e-9).", "",
          "| scheme | compiled steps/s | Python steps/s | ratio | agreement |", "|---|---|---|---|---|"]
    for r in cvp["rows"]:
        L.append(f"| {softsmc.get_scheme(r['scheme']).label} | {_fmt_sps(r['compiled_sps'])} | "
                 f"{_fmt_sps(r['python_sps'])} | {r['compiled_sps'] / r['python_sps']:.0f}x | {r['agreement']:.1e} |")
    L += ["", f"Five-scheme reference simulation ({cvp['steps'] / 1e6:.2f} M steps): "
          f"**{cvp['total_s']:.2f} s** compiled (target: well under 5 s)."]
    if cold is not None:
        L += [f"In a fresh interpreter (import, numba cache load, five 50 s runs): {cold:.2f} s."]
    L += [""]
    if pr is not None:
        c = pr["case"]
        ratio = pr["softsmc_sps"] / pr["peer_sps"]
        L += ["## 2. Peer: OpenSMC 2.0.0", "",
              "Same law, plant, step, horizon, reference and disturbance on both sides:",
              f"double integrator x'' = (u + d)/J with J = {c.J:g}; OpenSMC `ClassicalSMC` (linear surface",
              f"s = c e + e', c = {c.c:g}) with its `SuperTwisting` reaching law (k1 = {c.k1:g}, k2 = {c.k2:g}),",
              f"run by its `Simulator(method='euler', dt={c.dt:g}, T={c.T:g})`; softsmc: the same loop compiled",
              "with numba from `softsmc.controllers.stc_output`, `xi_rate` and `softsmc.kernels.spow`, `sgn`",
              "(`benchmarks/peer_opensmc.py`, which derives the sign mapping). Reference x_ref = 0.9 + 0.8",
              "sin(0.2 t - pi/2), its rate given to the controller, no reference acceleration (OpenSMC's Simulator",
              "passes only x_ref, x_ref'); disturbance d = sin(t) on the acceleration. Both record t, x, x', u",
              "and s at all N + 1 points.", "",
              "| | steps/s | wall time (s) |", "|---|---|---|",
              f"| OpenSMC | {_fmt_sps(pr['peer_sps'])} | {pr['peer_s']:.2f} |",
              f"| softsmc | {_fmt_sps(pr['softsmc_sps'])} | {pr['softsmc_s']:.4f} |", "",
              f"Ratio: **{ratio:.0f}x** the peer's steps per second (target: at least 100x). Largest trajectory",
              "difference over the run: " + ", ".join(f"{k} {v:.1e}" for k, v in pr["diff"].items() if k != "t") + ".",
              ""]  # fmt: skip
    L += _section3(st)
    L += _section4(mc, scaling)
    L += _batched_section(bt) + _explain_section(ex) + firmware_tick.section(*(fw or (None, None)))
    # the "Test suite" section is benchmarks/suite_time.py's: carried over, not measured here
    kept = suite_time.existing_section(path.read_text()) if path.is_file() else None
    if kept:
        L += [kept]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(L))


def splice(path: Path, sections: list[list[str]], info: dict) -> None:
    """Replace (or append) each section, by its ``## N.`` heading, in the report at ``path``."""
    text = path.read_text() if path.is_file() else "# Performance\n"
    for sec in sections:
        head = sec[0]
        num = head.split(" ", 2)[1]  # "3."
        stamp = [f"_This section: `benchmarks/run.py --only`, {info['date']}, load {info['load']} (the rest: the "
                 "last full run)._", ""]
        body = "\n".join([head, ""] + stamp + sec[2:]).rstrip() + "\n"
        lines = text.split("\n")
        start = next((i for i, ln in enumerate(lines) if ln.startswith(f"## {num} ")), None)
        if start is None:
            text = text.rstrip() + "\n\n" + body
            continue
        end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
        text = "\n".join(lines[:start]) + "\n" + body + ("\n" + "\n".join(lines[end:]) if end < len(lines) else "")
    path.write_text(text)


def _batched_section(bt: dict | None) -> list[str]:
    L = ["## 5. Batched evaluator (issue 12)", ""]
    if bt is None:
        return L + ["Skipped.", ""]
    L += ["`softsmc.batch.evaluate` (the compiled lockstep loop `softsmc.lanes.advance`, metrics only) against",
          "the scalar loop (`softsmc.simulate`, full recording), measured in turn in the same process on one",
          f"thread: the reference run (T = {bt['T']:g} s, dt = 1e-4 s, 1 kHz decimation), the batched side",
          f"{bt['rows'][0]['lanes']} copies of it in lockstep; best of {bt['repeat']} each. Steps per second of the",
          "thread's CPU time (`time.thread_time`), so per core, and fair on a shared machine",
          "(`benchmarks/batched.py`).", "",
          "| scheme | scalar steps/s | batched steps/s | ratio |", "|---|---|---|---|"]
    for r in bt["rows"]:
        L.append(f"| {softsmc.get_scheme(r['scheme']).label} | {_fmt_sps(r['scalar_sps'])} | "
                 f"{_fmt_sps(r['batched_sps'])} | {r['ratio']:.2f}x |")
    ratios = [r["ratio"] for r in bt["rows"]]
    met = min(ratios) >= 3.0
    L += ["", f"Ratio {min(ratios):.2f}x to {max(ratios):.2f}x (target: at least 3x for every scheme: "
          f"{'met' if met else 'not met'})."]
    ag = bt["agreement"]
    L += [f"Agreement over {ag['runs']} mixed runs (every scheme and ablation; noise, another dt and decimation, "
          f"{ag['diverged']} diverging): largest relative metric difference **{ag['max_rel']:.1e}** "
          f"(target: at most 1e-9), NaN patterns {'equal' if ag['nan_equal'] else 'DIFFERENT'}.", ""]
    return L


def _explain_section(runs: list | None) -> list[str]:
    L = ["## 6. `python -m study explain`", ""]
    if not runs:
        return L + ["Skipped.", ""]
    for ex in runs:
        L += _explain_run(ex)
    return L


def _explain_run(ex: dict) -> list[str]:
    L: list[str] = []
    cmd = f"python -m study explain --strategy {ex.get('strategy', 'joint')} --trials {ex.get('trials')}"
    target = ("target: 2000 trials in at most 4 minutes, issue 24" if ex.get("strategy", "joint") == "joint" else
              "make explain's budget, all targets, one of its two runs; target: both within 10 minutes, issue 21")
    if "skipped" in ex:
        return L + [f"Skipped: {ex['skipped']}.", ""]
    if ex.get("timeout"):
        return L + [f"`{cmd}` did not finish within {ex['wall_s']:.0f} s (stopped; {target}).", ""]
    if ex["rc"] != 0:
        return L + [f"`{cmd}` failed (exit {ex['rc']}): `{' '.join(ex['stderr'])}`.", ""]
    said = " ".join(x for x in ex.get("stdout", []) if x.startswith("explain:"))
    return L + [f"`{cmd} --out DIR` end to end (subprocess, default settings otherwise): **{ex['wall_s']:.0f} s** "
                f"wall ({ex['wall_s'] / 60:.1f} min; {target}). It said: `{said}`", ""]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(ROOT / "docs" / "performance.md"))
    ap.add_argument("--quick", action="store_true", help="short horizons, few draws (smoke run)")
    ap.add_argument("--mc-draws", type=int, default=1000, help="draws of the Monte Carlo timing run (0 skips)")
    ap.add_argument("--scaling-draws", type=int, default=100, help="draws of each scaling run (0 skips)")
    ap.add_argument("--skip-study", action="store_true", help="do not time python -m study simulate")
    ap.add_argument("--explain-trials", type=int, default=2000, help="trials of the explain timing run (0 skips)")
    ap.add_argument("--only", default="", help="comma-separated sections to run alone and splice into --out: "
                                               "study, firmware")
    args = ap.parse_args(argv)
    if args.only:
        return only(args)
    q = args.quick
    info = machine_info()
    print(f"bench: {info['cpu']}, {info['cores']} cores, load {info['load']}", file=sys.stderr)
    print("bench: compiled vs Python reference loop", file=sys.stderr)
    cvp = bench_compiled_vs_python(5.0 if q else 50.0, 0.5 if q else 2.0, 1 if q else 3)
    cold = None if q else bench_cold_start()
    print("bench: OpenSMC peer", file=sys.stderr)
    try:
        pr = bench_peer(2.0 if q else 50.0, 1 if q else 5)
    except ImportError as exc:
        print(f"bench: peer skipped ({exc}); install the bench extra", file=sys.stderr)
        pr = None
    print("bench: batched evaluator vs scalar loop", file=sys.stderr)
    bt = bench_batched(5.0 if q else 50.0, 1 if q else 3)
    mc, scaling, st, ex = None, [], None, None
    with tempfile.TemporaryDirectory(prefix="softsmc-bench-") as tmpdir:
        tmp = Path(tmpdir)
        if not args.skip_study:
            print("bench: python -m study simulate", file=sys.stderr)
            st = bench_study(tmp)
        T_mc = 1.0 if q else None
        n_scale = min(args.scaling_draws, 4) if q else args.scaling_draws
        if n_scale > 0:
            for sched, w in (("local", 1), ("local", 2), ("dask", 2)):
                print(f"bench: montecarlo scaling {sched} x{w} ({n_scale} draws)", file=sys.stderr)
                scaling.append(bench_montecarlo(tmp, n_scale, w, sched, T=T_mc))
        n_mc = min(args.mc_draws, 6) if q else args.mc_draws
        if n_mc > 0:
            print(f"bench: montecarlo {n_mc} draws", file=sys.stderr)
            mc = bench_montecarlo(tmp, n_mc, os.cpu_count() or 1, "local", T=T_mc)
            if not q and mc.get("rc") == 0:
                print("bench: the lane loop's assembly (benchmarks/lane_asm.py)", file=sys.stderr)
                mc["asm"] = lane_asm.table()
            fig = mc.get("out", Path()) / "boxplots.png" if mc.get("rc") == 0 else None
            if fig is not None and fig.is_file() and not q:
                img = Path(args.out).parent / "img" / "montecarlo_boxplots.png"
                img.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(fig, img)
                mc["figure"] = f"img/{img.name}"
        n_ex = min(args.explain_trials, 50) if q else args.explain_trials
        if n_ex > 0:
            ex = bench_explain_runs(tmp, n_ex)
    print("bench: firmware tick (QEMU trace, host binding)", file=sys.stderr)
    fw = (firmware_tick.cortex_m3(20 if q else 100), firmware_tick.host_binding(20_000 if q else 100_000))
    out = Path(args.out)
    write_report(out, info, cvp, cold, pr, st, mc, scaling, q, bt, ex, fw)
    print(f"wrote {out}")
    return 0


def only(args) -> int:
    """``--only``: the named sections alone, spliced into the existing report."""
    want = {w.strip() for w in args.only.split(",") if w.strip()}
    bad = want - {"study", "firmware", "montecarlo", "explain"}
    if bad:
        print(f"bench: --only {', '.join(sorted(bad))}: use study, firmware, montecarlo, explain", file=sys.stderr)
        return 2
    info = machine_info()
    sections = []
    if "study" in want:
        print(f"bench: python -m study simulate (a cache-filling run, then {STUDY_RUNS} timed)", file=sys.stderr)
        with tempfile.TemporaryDirectory(prefix="softsmc-bench-") as tmpdir:
            sections.append(_section3(bench_study(Path(tmpdir))))
    if "montecarlo" in want:  # the timing run alone (no scaling runs), the compiled loop's make-up beside it
        print(f"bench: montecarlo {args.mc_draws} draws", file=sys.stderr)
        with tempfile.TemporaryDirectory(prefix="softsmc-bench-") as tmpdir:
            mc = bench_montecarlo(Path(tmpdir), args.mc_draws, os.cpu_count() or 1, "local")
            fig = mc.get("out", Path()) / "boxplots.png" if mc.get("rc") == 0 else None
            if fig is not None and fig.is_file():
                img = Path(args.out).parent / "img" / "montecarlo_boxplots.png"
                img.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(fig, img)
                mc["figure"] = f"img/{img.name}"
            print("bench: the lane loop's assembly (benchmarks/lane_asm.py)", file=sys.stderr)
            mc["asm"] = lane_asm.table()
            sections.append(_section4(mc, []))
    if "explain" in want and args.explain_trials > 0:
        with tempfile.TemporaryDirectory(prefix="softsmc-bench-") as tmpdir:
            sections.append(_explain_section(bench_explain_runs(Path(tmpdir), args.explain_trials)))
    if "firmware" in want:
        print("bench: firmware tick (QEMU trace, host binding)", file=sys.stderr)
        sections.append(firmware_tick.section(firmware_tick.cortex_m3(), firmware_tick.host_binding()))
    out = Path(args.out)
    splice(out, sections, info)
    print(f"updated {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
