"""The Cortex-M3 cycle model of make firmware-bench (firmware/tools/m3cycles.py) and the tick budget it checks.

The unit checks price single instructions by hand from the Cortex-M3 TRM's timings and the F103's two flash
wait states; the end-to-end check runs the two bench scenarios (20 ms each) under QEMU and asserts the budget
of issue 24: the core's worst millisecond (the 1000 Hz stream with a command a tick, START and STOP included)
takes at most half of the 72 000 cycles of a 1 ms tick at 72 MHz, by the model and by its pessimistic bound."""

import importlib.util
import json
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
FW = ROOT / "firmware"
_spec = importlib.util.spec_from_file_location("m3cycles", FW / "tools" / "m3cycles.py")
m3 = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(m3)

PC = 0x08000100


def test_data_processing_and_memory_instructions():
    assert m3.cost(2, "adds", "r2, #1", PC, PC + 2) == (1, False, False)
    assert m3.cost(4, "ldr.w", "r2, [r0, #128]", PC, PC + 4) == (2, False, False)  # SRAM: no wait state
    assert m3.cost(2, "ldr", "r3, [pc, #52]", PC, PC + 2) == (2, False, True)  # a literal in flash
    assert m3.cost(2, "push", "{r4, r5, lr}", PC, PC + 2) == (4, False, False)  # 1 + N
    assert m3.cost(4, "ldrd", "r0, r1, [r2]", PC, PC + 4) == (3, False, False)
    assert m3.cost(4, "udiv", "r0, r0, r1", PC, PC + 4) == (12, False, False)  # the worst case of 2-12
    assert m3.cost(2, "itt", "ne", PC, PC + 2) == (1, False, False)


def test_branches_pay_the_refill_only_when_taken():
    assert m3.cost(2, "bne.n", "8000200 <x>", PC, PC + 2) == (1, False, False)  # not taken
    assert m3.cost(2, "bne.n", "8000200 <x>", PC, 0x08000200) == (1, True, False)
    assert m3.cost(2, "pop", "{r4, r5, pc}", PC, 0x08000300) == (4, True, False)
    assert m3.cost(2, "cbz", "r1, 80006b0 <f>", PC, 0x080006B0) == (1, True, False)
    # the refill: one flash access (1 + 2 wait states); a second one for a 32-bit target across a 64-bit line
    code = {0x08000200: (2, "movs", "r0, #1"), 0x08000206: (4, "ldr.w", "r0, [r1]")}
    assert m3.refill(0x08000200, code) == 3
    assert m3.refill(0x08000206, code) == 6


def test_mnemonics_with_condition_and_width_suffixes():
    assert m3._base("bne.n") == "b"
    assert m3._base("ldr.w") == "ldr"
    assert m3._base("addeq") == "add"
    assert m3._base("ittet") == "it"
    assert m3._nregs("{r4, r5, r6, r7, lr}") == 5
    assert m3._nregs("{r4-r7, pc}") == 5


def _toolchain():
    r = subprocess.run([str(FW / "tools" / "ensure-toolchain.sh")], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip((r.stderr.strip().splitlines() or ["the ARM toolchain or QEMU is missing"])[-1])


def test_the_worst_millisecond_fits_half_the_tick(tmp_path):
    _toolchain()
    r = subprocess.run(["make", "-s", "--no-print-directory", "-C", str(FW), "bench", f"OUT={tmp_path}",
                        "BENCH_N=20"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    paper = json.loads((tmp_path / "bench-paper.json").read_text())
    worst = json.loads((tmp_path / "bench-worst.json").read_text())
    assert paper["ticks"] == worst["ticks"] == 20
    half = 0.5 * 72e6 / 1000  # 36 000 cycles
    for res in (paper, worst):
        assert res["cycles"]["max"] <= res["cycles_bound"]["max"] <= half
        assert res["cycles"]["mean"] >= res["instructions"]["mean"]  # no instruction takes less than a cycle
    # the worst scenario carries more per millisecond (a SENSOR and a command every tick) than the paper's
    assert worst["instructions"]["mean"] > 2 * paper["instructions"]["mean"]
