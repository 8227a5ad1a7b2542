"""Cortex-M3 cycles of a QEMU instruction trace, per marked interval (make firmware-bench; docs/firmware.md).

QEMU counts instructions, not cycles: it has no timing model and no DWT cycle counter. This script turns the
trace QEMU writes with ``-singlestep -d exec,nochain`` (one line per executed instruction: its address) into
cycles of the STM32F103 at 72 MHz, from the instructions the compiler emitted (``arm-none-eabi-objdump -d`` of the
same image) and the Cortex-M3's published instruction timings (ARM DDI 0337, "Instruction timings"), with the
F103's flash in front of the core (two wait states above 48 MHz, 64-bit lines, prefetch buffer on).

Three numbers per interval (the time between two executions of the marker function, ``bench_mark``):

- ``instructions``: what QEMU executed;
- ``cycles``: the model. Each instruction costs its Cortex-M3 timing: 1 for data processing, MUL and IT; 2 for
  a single load or store (the TRM's pipelining of neighbouring loads and stores into one cycle each is not
  credited); 1+N for LDM/STM/PUSH/POP of N registers; MLA/MLS 2; the long multiplies 5 and the divides 12 (their
  data-dependent worst cases). A taken branch (B, BL, BX, CBZ/CBNZ, TBB/TBH, POP or LDR into pc) pays the
  pipeline refill from flash: 1 + 2 wait states, and 3 more when the target is a 32-bit instruction that
  straddles a 64-bit flash line. A load from flash (PC-relative literal, TBB/TBH table) pays the 2 wait states.
  Straight-line code cannot run faster than the flash delivers it: each run between taken branches costs at
  least 3 cycles per 64-bit line it fetches after its first.
- ``cycles_bound``: a pessimistic bound on the same trace: every 64-bit line the code is fetched from costs 3
  cycles that overlap nothing (no prefetch at all), on top of each instruction's own cycles and of every
  refill and flash load above.

Usage: ``python3 m3cycles.py IMAGE.elf TRACE.log [--marker bench_mark] [--hz 72e6] [--json OUT]``.
Only the standard library; ``arm-none-eabi-objdump`` and ``arm-none-eabi-nm`` from the ARM toolchain.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys

WAIT_STATES = 2  # FLASH_ACR LATENCY at 48 < SYSCLK <= 72 MHz (RM0008, 3.3.3)
LINE = 8         # bytes of a flash line (64-bit), one access of 1 + WAIT_STATES cycles
ACCESS = 1 + WAIT_STATES

_INSN = re.compile(r"^\s*([0-9a-f]+):\s+((?:[0-9a-f]{4}\s?)+)\s+(\S+)\s*(.*)$")
_TRACE = re.compile(r"\[[0-9a-f]+/([0-9a-f]+)/")

_ONE = {"mov", "movs", "movw", "movt", "mvn", "mvns", "add", "adds", "addw", "adc", "adcs", "sub", "subs", "subw",
        "sbc", "sbcs", "rsb", "rsbs", "cmp", "cmn", "tst", "teq", "and", "ands", "orr", "orrs", "orn", "orns", "eor",
        "eors", "bic", "bics", "lsl", "lsls", "lsr", "lsrs", "asr", "asrs", "ror", "rors", "rrx", "rrxs", "uxtb",
        "uxth", "sxtb", "sxth", "ubfx", "sbfx", "bfi", "bfc", "clz", "rbit", "rev", "rev16", "revsh", "mul", "muls",
        "nop", "adr", "cpsid", "cpsie", "ssat", "usat", "dmb", "dsb", "isb", "bkpt", "sev", "wfi", "wfe", "yield",
        "mrs", "msr", "neg", "negs", "it"}
_LOAD = {"ldr", "ldrb", "ldrh", "ldrsb", "ldrsh", "ldrex", "ldrexb", "ldrexh", "ldrt", "ldrbt", "ldrht"}
_STORE = {"str", "strb", "strh", "strex", "strexb", "strexh", "strt", "strbt", "strht"}
_BRANCH = {"b", "bl", "blx", "bx", "cbz", "cbnz"}


def _base(op: str) -> str:
    """The mnemonic without its condition code and width suffix (``bne.n`` -> ``b``, ``ldr.w`` -> ``ldr``)."""
    op = op.split(".")[0]
    if op.startswith("it") and set(op[2:]) <= {"t", "e"}:
        return "it"
    if op in _ONE | _LOAD | _STORE | _BRANCH:
        return op
    for cc in ("eq", "ne", "cs", "hs", "cc", "lo", "mi", "pl", "vs", "vc", "hi", "ls", "ge", "lt", "gt", "le", "al"):
        if op.endswith(cc) and op[: -len(cc)] in _ONE | _LOAD | _STORE | _BRANCH | {"ldrd", "strd", "tbb", "tbh"}:
            return op[: -len(cc)]
    return op


def _nregs(args: str) -> int:
    m = re.search(r"\{([^}]*)\}", args)
    if not m:
        return 1
    n = 0
    for part in m.group(1).split(","):
        part = part.strip()
        if "-" in part:
            a, b = (int(x.strip()[1:]) for x in part.split("-"))
            n += b - a + 1
        elif part:
            n += 1
    return n


def disassemble(elf: str, objdump: str = "arm-none-eabi-objdump") -> dict[int, tuple[int, str, str]]:
    """address -> (size in bytes, mnemonic, operands) of every instruction of the image's code."""
    out = subprocess.run([objdump, "-d", elf], capture_output=True, text=True, check=True).stdout
    code = {}
    for line in out.splitlines():
        m = _INSN.match(line)
        if m:
            size = len(m.group(2).replace(" ", "")) // 2
            code[int(m.group(1), 16)] = (size, m.group(3), m.group(4).split("@")[0].strip())
    return code


def symbol(elf: str, name: str, nm: str = "arm-none-eabi-nm") -> int:
    out = subprocess.run([nm, elf], capture_output=True, text=True, check=True).stdout
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[2] == name:
            return int(parts[0], 16) & ~1
    raise SystemExit(f"m3cycles: no symbol {name!r} in {elf}")


def cost(size: int, op: str, args: str, pc: int, nxt: int | None) -> tuple[int, bool, bool]:
    """(cycles of the instruction itself, the branch was taken, it read flash data) at pc, followed by nxt."""
    b = _base(op)
    taken = nxt is not None and nxt != pc + size
    writes_pc = "pc" in args.split(",")[0] or ("pc" in args and b in ("pop", "ldm", "ldmia"))
    flash_data = False
    if b in _LOAD:
        c = 2
        flash_data = "[pc" in args or (args.count(",") == 1 and "[" not in args)  # a literal: ldr r0, [pc, #n]
    elif b in _STORE:
        c = 2
    elif b in ("ldrd", "strd"):
        c = 3
    elif b in ("ldm", "ldmia", "ldmdb", "ldmfd", "pop", "stm", "stmia", "stmdb", "stmfd", "push"):
        c = 1 + _nregs(args)
    elif b in ("mla", "mls"):
        c = 2
    elif b in ("umull", "smull", "umlal", "smlal"):
        c = 5
    elif b in ("udiv", "sdiv"):
        c = 12
    elif b in ("tbb", "tbh"):
        c, flash_data = 2, True
    elif b in _BRANCH or b in _ONE:
        c = 1
    else:
        raise SystemExit(f"m3cycles: no timing for {op} {args} at {pc:#x}")
    if taken and not (b in _BRANCH or b in ("tbb", "tbh") or writes_pc):
        taken = False  # fell through an IT-skipped instruction or similar: not a branch
    return c, taken, flash_data


def refill(target: int, code: dict) -> int:
    """Cycles to refill the pipeline at a branch target from flash."""
    size = code.get(target, (2,))[0]
    straddles = size == 4 and target % LINE == LINE - 2
    return ACCESS + (ACCESS if straddles else 0)


def analyse(elf: str, trace: str, marker: str = "bench_mark", hz: float = 72e6) -> dict:
    code = disassemble(elf)
    mark = symbol(elf, marker)
    pcs = []
    with open(trace, errors="replace") as fh:
        for line in fh:
            m = _TRACE.search(line)
            if m:
                pcs.append(int(m.group(1), 16))
    intervals: list[dict] = []
    cur = None
    run_lines: set[int] = set()
    run_cycles = 0

    def close_run():
        nonlocal run_cycles
        if cur is not None:
            fetch = ACCESS * max(0, len(run_lines) - 1)
            cur["cycles"] += max(run_cycles, fetch)
        run_lines.clear()
        run_cycles = 0

    for i, pc in enumerate(pcs):
        if pc == mark:
            close_run()
            cur = {"instructions": 0, "cycles": 0, "cycles_bound": 0, "taken": 0, "flash_loads": 0, "_lines": 0,
                   "_lastline": None}
            intervals.append(cur)
        if cur is None or pc not in code:
            continue
        size, op, args = code[pc]
        nxt = pcs[i + 1] if i + 1 < len(pcs) else None
        c, taken, flash = cost(size, op, args, pc, nxt)
        extra = WAIT_STATES if flash else 0
        cur["instructions"] += 1
        cur["flash_loads"] += int(flash)
        run_cycles += c + extra
        run_lines.update({pc // LINE, (pc + size - 1) // LINE})
        lines = {pc // LINE, (pc + size - 1) // LINE}
        new = len(lines - {cur["_lastline"]})
        cur["_lastline"] = (pc + size - 1) // LINE
        cur["cycles_bound"] += c + extra + ACCESS * new
        if taken and nxt is not None:
            r = refill(nxt, code)
            cur["taken"] += 1
            close_run()
            cur["cycles"] += r
            cur["cycles_bound"] += r
    close_run()
    # the interval after the last marker is the program's tail (its exit), not a tick
    ticks = [{k: v for k, v in t.items() if not k.startswith("_")} for t in intervals[:-1]]
    if not ticks:
        raise SystemExit(f"m3cycles: {marker} ran fewer than twice in {trace}")

    def stats(key):
        v = [t[key] for t in ticks]
        return {"mean": sum(v) / len(v), "max": max(v), "min": min(v)}

    res = {"ticks": len(ticks), "hz": hz, "wait_states": WAIT_STATES}
    for key in ("instructions", "cycles", "cycles_bound", "taken", "flash_loads"):
        res[key] = stats(key)
    res["per_tick"] = ticks
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("elf")
    ap.add_argument("trace")
    ap.add_argument("--marker", default="bench_mark")
    ap.add_argument("--hz", type=float, default=72e6)
    ap.add_argument("--json", help="write the result (with every tick) here")
    ap.add_argument("--label", default="")
    a = ap.parse_args(argv)
    r = analyse(a.elf, a.trace, a.marker, a.hz)
    r["label"] = a.label
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(r, fh, indent=1)
    us = 1e6 / a.hz
    i, c, b = r["instructions"], r["cycles"], r["cycles_bound"]
    print(f"{a.label or a.elf}: {r['ticks']} ticks; instructions mean {i['mean']:.0f} max {i['max']}; "
          f"cycles mean {c['mean']:.0f} max {c['max']} ({c['max'] * us:.1f} us, "
          f"{100 * c['max'] * us / 1000:.2f} % of 1 ms); bound max {b['max']} ({b['max'] * us:.1f} us); "
          f"CPI {c['mean'] / max(1, i['mean']):.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
