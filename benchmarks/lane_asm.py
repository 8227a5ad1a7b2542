"""What the compiled lane loop of :func:`softsmc.lanes.advance` is made of, per scheme (issue 24).

For each Monte Carlo scheme the specialised 64-lane kernel is compiled afresh (numba does not show the
assembly of cached code, so a private ``NUMBA_CACHE_DIR`` in a temporary folder), and the innermost loop
that holds the step's divisions (the loop over the lanes) is read from ``inspect_asm``: its instructions
per iteration (4 lanes per float64 AVX2 vector, one or more vectors per iteration: the step of the lane
index), the vector divisions and square roots,
the other vector arithmetic, masked stores and calls. From those, a compute limit per lane-step:

- the divider: ``vdivpd`` and ``vsqrtpd`` on 256-bit vectors share one unit; on this AMD Zen 3 core a
  ``vdivpd ymm`` issues every ~5 cycles and a ``vsqrtpd ymm`` every ~9 (the vendor's and Agner Fog's
  instruction tables, not measured here);
- the front end: at most 6 instructions dispatched per cycle;

the larger of the two, per lane, at the clock measured by a dependent multiply-add chain (6 cycles).

``python benchmarks/lane_asm.py`` prints the table (about a minute per scheme: each kernel compiles).
"""

from __future__ import annotations

import collections
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DIV_CYCLES, SQRT_CYCLES, DISPATCH = 5.0, 9.0, 6.0
_ARITH = ("vmulpd", "vaddpd", "vsubpd", "vmaxpd", "vminpd")


def loop_stats(asm: str) -> dict:
    """Instruction counts of the innermost loop around the first ``vdivpd`` (the vectorised lane loop)."""
    lines = asm.splitlines()
    label_at = {m.group(1): i for i, ln in enumerate(lines) if (m := re.match(r"^(\.?L?[\w$.]+):", ln))}
    first = next((i for i, ln in enumerate(lines) if "vdivpd" in ln), None)
    if first is None:
        return {"vectorised": False}
    loops = []
    for i, ln in enumerate(lines):
        m = re.match(r"\s+j[a-z]+\s+(\S+)", ln)
        if m and m.group(1) in label_at and label_at[m.group(1)] < first < i:
            loops.append((i - label_at[m.group(1)], label_at[m.group(1)], i))
    _, a, b = min(loops)
    body = [ln for ln in lines[a:b + 1] if re.match(r"\s+[a-z]", ln)]
    ops = collections.Counter(re.match(r"\s+([a-z0-9]+)", ln).group(1) for ln in body)
    # lanes per iteration: the step of the lane index, the index register of the commonest address (base, index, 8)
    index = collections.Counter(m.group(1) for ln in body if (m := re.search(r"\(%\w+,(%\w+),8\)", ln)))
    lanes = 4
    if index:
        reg = index.most_common(1)[0][0]
        steps = [int(m.group(1)) for ln in body if (m := re.match(rf"\s+addq\s+\$(\d+), {reg}$", ln.rstrip()))]
        lanes = steps[0] if steps else 4
    return {"vectorised": True, "lanes": lanes, "instructions": len(body), "vdivpd": ops["vdivpd"],
            "vsqrtpd": ops["vsqrtpd"],
            "arith": sum(ops[k] for k in _ARITH),
            "masked_stores": sum(1 for ln in body if re.match(r"\s+vmaskmovpd\s+%ymm\d+, %ymm\d+, ", ln)),
            "calls": sum(1 for ln in body if "call" in ln)}


def clock_ghz() -> float:
    """The core clock from a dependent multiply-add chain (6 cycles per iteration: two 3-cycle operations)."""
    import numba

    @numba.njit
    def chain(n):
        x = 0.0
        for _ in range(n):
            x = x * 0.999999 + 1.0
        return x

    chain(10)
    t0 = time.thread_time()
    chain(100_000_000)
    return 6.0 * 100_000_000 / (time.thread_time() - t0) / 1e9


def _one(scheme: str) -> dict:
    """(In a child process with a fresh cache) compile the scheme's 64-lane kernel and read its loop."""
    sys.path.insert(0, str(ROOT))
    from softsmc import batch, lanes
    from study import montecarlo as mc
    from study.montecarlo.draws import draw_runs

    cfg = mc.load_config(overrides=["simulation.T=1.0"])
    run = next(r for r in draw_runs(mc.make_draws(0, 1, cfg)[0], cfg) if r.scheme == scheme)
    key = lanes.structure_key(batch.prepare(run).params)
    batch.evaluate([run] * lanes.WIDTH)
    sig = next(s for s in lanes._compiled if s[0].literal_value == key and s[1].literal_value == lanes.WIDTH)
    return {"scheme": scheme, "key": key, **loop_stats(lanes.advance.inspect_asm(sig))}


def limits(row: dict, ghz: float) -> dict:
    """The compute limit (ns per lane-step) of one scheme's loop: the divider's and the front end's."""
    lanes = row.get("lanes", 4)
    div = (row["vdivpd"] * DIV_CYCLES + row["vsqrtpd"] * SQRT_CYCLES) / lanes
    front = row["instructions"] / DISPATCH / lanes
    return {"divider_ns": div / ghz, "dispatch_ns": front / ghz, "limit_ns": max(div, front) / ghz}


def table(schemes=None) -> tuple[list[dict], float]:
    """One row per scheme (each compiled in its own child process), and the clock (GHz)."""
    import json

    from study import montecarlo as mc

    schemes = schemes or mc.load_config().schemes
    rows = []
    for s in schemes:
        with tempfile.TemporaryDirectory(prefix="softsmc-asm-") as tmp:
            env = {**os.environ, "NUMBA_CACHE_DIR": tmp}
            out = subprocess.run([sys.executable, __file__, "--one", s], env=env, capture_output=True, text=True,
                                 check=True)  # fmt: skip
            rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    return rows, clock_ghz()


def main() -> int:
    import json

    if len(sys.argv) == 3 and sys.argv[1] == "--one":
        print(json.dumps(_one(sys.argv[2])))
        return 0
    rows, ghz = table(sys.argv[1:] or None)
    print(f"clock {ghz:.2f} GHz")
    print("| scheme | lanes / iteration | instructions | vdivpd | vsqrtpd | mul/add/sub/max | masked stores | calls | "
          "divider ns | dispatch ns |")
    for r in rows:
        if not r["vectorised"]:
            print(f"| {r['scheme']} | not vectorised | | | | | | | |")
            continue
        lim = limits(r, ghz)
        print(f"| {r['scheme']} | {r['lanes']} | {r['instructions']} | {r['vdivpd']} | {r['vsqrtpd']} | {r['arith']} | "
              f"{r['masked_stores']} | {r['calls']} | {lim['divider_ns']:.1f} | {lim['dispatch_ns']:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
