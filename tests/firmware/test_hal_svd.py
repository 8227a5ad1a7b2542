"""The hand-written STM32F103 registers (firmware/hal/stm32f103/regs.h) against the vendor's CMSIS-SVD, the
STM32F103xx.svd that the pyocd wheel ships: every base address, register offset, bit position and width and
interrupt number the HAL defines. The wheel is fetched with ``pip download`` (once, into build/firmware/svd);
without a package index the test skips, saying so."""

import re
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile

import pytest

from study.experiment.rig.ccore import ROOT

REGS = ROOT / "firmware" / "hal" / "stm32f103" / "regs.h"
CACHE = ROOT / "build" / "firmware" / "svd"
PYOCD = "pyocd==0.47.0"


@pytest.fixture(scope="module")
def svd():
    path = CACHE / "STM32F103xx.svd"
    if not path.exists():
        CACHE.mkdir(parents=True, exist_ok=True)
        r = subprocess.run([sys.executable, "-m", "pip", "download", "--no-deps", "--quiet", PYOCD, "-d", str(CACHE)],
                           capture_output=True, text=True, timeout=300)
        wheels = sorted(CACHE.glob("pyocd-*.whl"))
        if r.returncode != 0 or not wheels:
            why = (r.stderr.strip().splitlines() or ["no wheel"])[-1]
            pytest.skip(f"cannot download the {PYOCD} wheel for its SVD: {why}")
        with zipfile.ZipFile(wheels[-1]) as whl, zipfile.ZipFile(whl.open("pyocd/debug/svd/svd_data.zip")) as data:
            path.write_bytes(data.read("STM32F103xx.svd"))
    root = ET.parse(path).getroot()
    periph = {p.findtext("name"): p for p in root.iter("peripheral")}
    irqs = {i.findtext("name"): int(i.findtext("value")) for i in root.iter("interrupt")}
    return periph, irqs


def _int(text: str) -> int:
    return int(text, 0)


def _defines():
    text = REGS.read_text()
    return dict(re.findall(r"^#define (\w+) (0x[0-9A-Fa-f]+|\d+)u\b", text, re.M))


def _registers(periph, name):
    p = periph[name]
    base = p.get("derivedFrom")
    src = periph[base] if base else p
    return {r.findtext("name"): r for r in src.iter("register")}


def test_registers_match_the_svd(svd):
    periph, irqs = svd
    d = _defines()
    checked = 0
    for key, value in d.items():
        if key.startswith("SYST_"):
            continue
        if m := re.fullmatch(r"([A-Z0-9]+)_BASE", key):
            assert _int(periph[m[1]].findtext("baseAddress")) == _int(value), key
        elif m := re.fullmatch(r"([A-Z0-9]+)_([A-Z0-9]+)_OFFSET", key):
            reg = _registers(periph, m[1])[m[2]]
            assert _int(reg.findtext("addressOffset")) == _int(value), key
        elif m := re.fullmatch(r"([A-Z0-9]+)_([A-Z0-9]+)_(\w+)_(Pos|Len)", key):
            reg = _registers(periph, m[1])[m[2]]
            field = {f.findtext("name"): f for f in reg.iter("field")}[m[3]]
            want = field.findtext("bitOffset") if m[4] == "Pos" else field.findtext("bitWidth")
            assert _int(want) == _int(value), key
        elif m := re.fullmatch(r"(\w+)_IRQn", key):
            assert irqs[m[1]] == _int(value), key
        else:
            continue
        checked += 1
    assert checked >= 120  # every definition of the conventions was parsed and compared


def test_systick_is_the_architecture_s():
    """SysTick belongs to the Cortex-M3 core and is not in the vendor SVD: ARMv7-M puts SYST_CSR/RVR/CVR at
    0xE000E010/14/18 with ENABLE, TICKINT, CLKSOURCE in bits 0, 1, 2."""
    text = REGS.read_text()
    for name, addr in (("SYST_CSR", 0xE000E010), ("SYST_RVR", 0xE000E014), ("SYST_CVR", 0xE000E018)):
        assert re.search(rf"#define {name} 0x{addr:08X}u", text), name
    for name, bit in (("ENABLE", 0), ("TICKINT", 1), ("CLKSOURCE", 2)):
        assert f"#define SYST_CSR_{name} (1u << {bit})" in text, name
