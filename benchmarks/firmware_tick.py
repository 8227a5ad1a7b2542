"""The firmware core's 1 ms tick (issue 24, item 4): on the Cortex-M3 and through the host binding.

- :func:`cortex_m3`: ``make -C firmware bench`` (QEMU's instruction trace priced in Cortex-M3 cycles by
  ``firmware/tools/m3cycles.py``) for the 200 Hz "paper" scenario and the 1000 Hz "worst" one; the budget is
  half of the 72 000 cycles of a millisecond at 72 MHz.
- :func:`host_binding`: microseconds per tick of ``CCore`` from Python, best of ``repeat`` runs of ``n`` ticks,
  for the call paths the emulator uses: ``tick`` alone, ``tick`` + ``tx`` (two foreign calls), and the one-call
  ``tick_tx``; with a HEARTBEAT ``rx`` every 5 ticks as the host's command of each 200 Hz period. The budget
  is 5 us a tick.
"""

from __future__ import annotations

import binascii
import json
import struct
import subprocess
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CYCLES_PER_MS = 72_000  # the F103 at 72 MHz
HOST_BUDGET_US = 5.0


def _frame(ftype: int, seq: int, payload: bytes = b"") -> bytes:
    body = bytes([len(payload), ftype]) + struct.pack("<HI", seq, 0) + payload
    return b"\xa5\x5a" + body + struct.pack("<H", binascii.crc_hqx(body, 0xFFFF))


def cortex_m3(n: int = 100) -> dict:
    """Per-tick instructions and cycles of both scenarios, or {"skipped": why}."""
    with tempfile.TemporaryDirectory(prefix="softsmc-fwbench-") as tmp:
        try:
            proc = subprocess.run(["make", "-s", "--no-print-directory", "-C", str(ROOT / "firmware"), "bench",
                                   f"OUT={tmp}", f"BENCH_N={n}"], capture_output=True, text=True, timeout=900)
        except (OSError, subprocess.TimeoutExpired) as exc:
            return {"skipped": f"make firmware bench: {exc}"}
        if proc.returncode != 0:
            tail = (proc.stderr.strip() or proc.stdout.strip()).splitlines()[-1:] or [""]
            return {"skipped": f"make -C firmware bench exited {proc.returncode}: {tail[0]}"}
        res = {}
        for s in ("paper", "worst"):
            r = json.loads((Path(tmp) / f"bench-{s}.json").read_text())
            r.pop("per_tick", None)
            res[s] = r
    return res


def host_binding(n: int = 100_000, repeat: int = 5) -> dict:
    """us per tick through ctypes for each call path, or {"skipped": why}."""
    try:
        from study.experiment.rig.ccore import CCore, CCoreUnavailable
    except ImportError:  # before the per-pipeline layout
        from study.rig.ccore import CCore, CCoreUnavailable
    try:
        core = CCore()
    except CCoreUnavailable as exc:
        return {"skipped": str(exc)}
    start = _frame(0x10, 0, bytes([0x21, 0]) + struct.pack("<HHHII", 0x1234, 200, 100, 100_000, 130_000))
    core.rx(start)
    core.rx(_frame(0x13, 1, struct.pack("<IH", 60_000, 1000)))
    core.tx()
    hb = _frame(0x03, 2)

    def tick_only():
        for i in range(n):
            core.tick(1500, 600)
            if i % 5 == 4:
                core.rx(hb)
                core.tx()

    def tick_and_tx():
        for i in range(n):
            core.tick(1500, 600)
            core.tx()
            if i % 5 == 4:
                core.rx(hb)

    def tick_tx():
        for i in range(n):
            core.tick_tx(1500, 600)
            if i % 5 == 4:
                core.rx_tx(hb)

    res = {"n": n, "repeat": repeat}
    for name, fn in (("tick", tick_only), ("tick + tx", tick_and_tx), ("tick_tx", tick_tx)):
        best = float("inf")
        for _ in range(repeat):
            t0 = time.perf_counter()
            fn()
            best = min(best, time.perf_counter() - t0)
        res[name] = best / n * 1e6
    res["state"] = core.info()["state"]  # 1: RUN, the session stayed up (the heartbeats fed the watchdog)
    return res


def section(m3: dict | None, host: dict | None) -> list[str]:
    """docs/performance.md lines."""
    L = ["## 7. Firmware core: the 1 ms tick", ""]
    if m3 is None and host is None:
        return L + ["Skipped.", ""]
    if m3 is not None and "skipped" in m3:
        L += [f"Cortex-M3: skipped ({m3['skipped']}).", ""]
    elif m3 is not None:
        half = CYCLES_PER_MS // 2
        L += ["On the STM32F103 at 72 MHz (`make firmware-bench`): each millisecond of the board's main loop with",
              "the core in it (the host's bytes of that millisecond into `fw_rx`, `fw_tick_1ms`, `fw_tx`), QEMU's",
              "instruction trace priced in Cortex-M3 cycles from the compiler's instructions (TRM timings, two",
              "flash wait states; `firmware/tools/m3cycles.py`, docs/firmware.md). Budget: half the tick,",
              f"{half} cycles. The bound charges every 64-bit flash line fetched with 3 cycles, no prefetch.", "",
              "| scenario | ticks | instructions mean / max | cycles mean / max | max (us) | share of 1 ms "
              "| bound max |",
              "|---|---|---|---|---|---|---|"]
        for s, what in (("paper", "200 Hz, PRESSURE loop, HEARTBEAT / 5 ms"),
                        ("worst", "1000 Hz, a PRESSURE command every ms, START and STOP")):
            r = m3[s]
            i, c, b = r["instructions"], r["cycles"], r["cycles_bound"]
            L.append(f"| {s}: {what} | {r['ticks']} | {i['mean']:.0f} / {i['max']} | {c['mean']:.0f} / {c['max']} | "
                     f"{c['max'] / 72:.0f} | {c['max'] / CYCLES_PER_MS:.1%} | {b['max']} "
                     f"({b['max'] / CYCLES_PER_MS:.1%}) |")
        worst = max(m3[s]["cycles_bound"]["max"] for s in ("paper", "worst"))
        L += ["", f"Worst millisecond by the bound: {worst / CYCLES_PER_MS:.1%} of the tick "
              f"({'within' if worst <= half else 'over'} the 50 % budget).", ""]
    if host is not None and "skipped" in host:
        L += [f"Host binding: skipped ({host['skipped']}).", ""]
    elif host is not None:
        L += ["Through the host binding (`CCore`, ctypes), us per 1 ms tick including the Python side, best of",
              f"{host['repeat']} runs of {host['n']} ticks, a HEARTBEAT received every 5 ticks:", "",
              "| call path | us per tick |", "|---|---|"]
        for k in ("tick", "tick + tx", "tick_tx"):
            L.append(f"| `{k}` | {host[k]:.2f} |")
        L += ["", f"The emulator's path (`tick_tx`: the tick and the drain of its output in one foreign call): "
              f"**{host['tick_tx']:.2f} us** (budget {HOST_BUDGET_US:g} us).", ""]
    return L


if __name__ == "__main__":
    print("\n".join(section(cortex_m3(), host_binding())))
