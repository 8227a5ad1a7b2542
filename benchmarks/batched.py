"""The batched evaluator (issue 12) against the scalar loop, side by side in one process.

Throughput: for each of the paper's five schemes at the reference settings (T = 50 s,
dt = 1e-4 s, 1 kHz decimation, simulation gains, sin(t) disturbance), the scalar loop
(:func:`softsmc.simulate`, full recording, one run) and the batched evaluator
(:func:`softsmc.batch.evaluate`, ``lanes`` copies of the same run in lockstep) are timed in turn,
A B A B ..., on one thread; each side's figure is the best of ``repeat`` runs. Time is the
thread's CPU time (``time.thread_time``): on a shared machine it leaves out the time the thread
waits for a core, which wall time would charge to whichever side was unlucky; both sides are
measured the same way. steps/s = steps advanced / CPU seconds, i.e. per core.

Agreement: the largest relative difference of every metric of :data:`softsmc.batch.METRICS`
between :func:`softsmc.batch.evaluate` and :func:`softsmc.batch.evaluate_scalar` over a mixed set
of runs (every scheme, ablations included; measurement noise, another step and decimation, a
diverging disturbance), and whether their NaN patterns are equal.

``python benchmarks/batched.py [--T 50] [--lanes 64] [--repeat 3]`` prints both as a table.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

import softsmc  # noqa: E402
from softsmc import Disturbance, SimConfig, simulate  # noqa: E402
from softsmc.batch import DEFAULT_LANES, METRIC_NAMES, Run, evaluate, evaluate_scalar  # noqa: E402


def throughput(T: float = 50.0, lanes: int = DEFAULT_LANES, repeat: int = 3,
               schemes: tuple[str, ...] = softsmc.SCHEME_NAMES) -> list[dict]:  # fmt: skip
    """Scalar and batched steps per CPU second for each scheme (see the module docstring)."""
    cfg = SimConfig(T=T)
    rows = []
    for s in schemes:
        simulate(s, config=SimConfig(T=0.01))  # compile or load both loops from the numba cache
        evaluate([Run(s, {"config": SimConfig(T=0.01)})] * 2)
        runs = [Run(s, {"config": cfg})] * lanes
        best_s = best_b = math.inf
        for _ in range(repeat):
            t0 = time.thread_time()
            simulate(s, config=cfg)
            best_s = min(best_s, time.thread_time() - t0)
            t0 = time.thread_time()
            evaluate(runs, lanes=lanes)
            best_b = min(best_b, time.thread_time() - t0)
        n = cfg.n_steps
        rows.append({"scheme": s, "scalar_sps": n / best_s, "batched_sps": n * lanes / best_b,
                     "ratio": (n * lanes / best_b) / (n / best_s), "lanes": lanes, "T": T})  # fmt: skip
    return rows


def agreement_runs(T: float = 1.0) -> list[Run]:
    """Mixed runs for the agreement check: every registered scheme, four settings each."""
    runs = []
    for s in softsmc.SCHEMES:
        runs += [Run(s, {"config": SimConfig(T=T)}),
                 Run(s, {"config": SimConfig(T=T, dt=2e-4, decimation=3, q0=0.05)}, noise_sigma=1e-3, noise_seed=7),
                 Run(s, {"config": SimConfig(T=T), "disturbance": Disturbance(amplitude=3.0, frequency=2.0)},
                     noise_sigma=2e-4, noise_seed=8),
                 Run(s, {"config": SimConfig(T=T), "disturbance": Disturbance(amplitude=1e7)})]  # fmt: skip
    return runs


def agreement(T: float = 1.0) -> dict:
    """Largest relative metric difference batched vs scalar, and whether the NaN patterns agree."""
    runs = agreement_runs(T)
    a = evaluate(runs)[list(METRIC_NAMES)].to_numpy(dtype=float)  # the metrics (the status column is text)
    b = pd.DataFrame([evaluate_scalar(r) for r in runs], columns=list(METRIC_NAMES)).to_numpy(dtype=float)
    nan_equal = bool((np.isnan(a) == np.isnan(b)).all())
    ok = ~np.isnan(b) & ~np.isnan(a)
    rel = np.abs(a[ok] - b[ok]) / np.maximum(np.abs(b[ok]), np.finfo(float).tiny)
    return {"runs": len(runs), "max_rel": float(rel.max()) if rel.size else 0.0, "nan_equal": nan_equal,
            "diverged": int(np.nansum(a[:, METRIC_NAMES.index("diverged")])), "T": T}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--T", type=float, default=50.0, help="horizon of the throughput runs (s)")
    ap.add_argument("--lanes", type=int, default=DEFAULT_LANES)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    print("| scheme | scalar steps/s | batched steps/s | ratio |")
    print("|---|---|---|---|")
    for r in throughput(args.T, args.lanes, args.repeat):
        print(f"| {r['scheme']} | {r['scalar_sps'] / 1e6:.2f} M | {r['batched_sps'] / 1e6:.2f} M | {r['ratio']:.2f}x |",
              flush=True)
    ag = agreement()
    print(f"agreement over {ag['runs']} runs ({ag['diverged']} diverged): max relative difference {ag['max_rel']:.1e}, "
          f"NaN patterns equal: {ag['nan_equal']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
