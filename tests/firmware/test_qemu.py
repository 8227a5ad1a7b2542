"""The firmware cross-compiled with arm-none-eabi-gcc: the F103 image's size and vector table, the core's unit
tests on the Cortex-M3 under qemu-system-arm (semihosting: exit status = failed checks), and a smoke test of
the QEMU image with the real host (SerialRig) on its USART1 pty and the sensors/valves on its USART2 pty.

QEMU's clock is not real time (it drops SysTick periods under load): nothing here asserts a rate or a
duration. The toolchain is installed with apt when missing and this runs as root (firmware/tools/
ensure-toolchain.sh); elsewhere the tests skip, saying so."""

import os
import re
import struct
import subprocess
import threading
import time
import tty

import pytest

from study.experiment.rig import protocol as proto
from study.experiment.rig.ccore import ROOT
from study.experiment.rig.interface import StartTimeout, ValveCommand
from study.experiment.rig.sensors import LinearCalibration
from study.experiment.rig.serial_backend import SerialRig

FW = ROOT / "firmware"
OUT = ROOT / "build" / "firmware"
T = proto.FrameType


def _toolchain():
    r = subprocess.run([str(FW / "tools" / "ensure-toolchain.sh")], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip((r.stderr.strip().splitlines() or ["the ARM toolchain or QEMU is missing"])[-1])


def _make(*targets, out=OUT, extra=""):
    cmd = ["make", "-s", "--no-print-directory", "-C", str(FW), *targets, f"OUT={out}"]
    if extra:
        cmd.append(f"EXTRA_CFLAGS={extra}")
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout


@pytest.fixture(scope="module")
def images():
    _toolchain()
    _make("f103", "qemu", "qemu-tests")
    return OUT


def _semihost(elf, timeout=60):
    cmd = ["qemu-system-arm", "-M", "stm32vldiscovery", "-display", "none", "-monitor", "none", "-serial", "none",
           "-semihosting-config", "enable=on,target=native", "-kernel", str(elf)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def test_f103_image_fits_and_boots_from_its_vector_table(images):
    elf = images / "softsmc-f103.elf"
    r = subprocess.run(["arm-none-eabi-size", "-A", str(elf)], capture_output=True, text=True, check=True)
    sec = {m[0]: int(m[1]) for m in re.findall(r"^(\.\S+)\s+(\d+)", r.stdout, re.M)}
    flash = sec[".isr_vector"] + sec[".text"] + sec.get(".data", 0) + sec.get(".ARM.exidx", 0)
    ram = sec.get(".data", 0) + sec[".bss"] + sec["._stack"]
    assert flash <= 64 * 1024 and ram <= 20 * 1024
    assert sec[".isr_vector"] == 4 * (16 + 60)  # the core's 16 entries and the F103's 60 interrupts
    image = (images / "softsmc-f103.bin").read_bytes()
    assert len(image) == flash
    sp, reset = struct.unpack_from("<II", image)
    assert sp == 0x2000_0000 + 20 * 1024  # stack at the top of the C8's 20 KB
    assert reset & 1 and 0x0800_0000 < reset < 0x0800_0000 + len(image)  # a Thumb address inside the image
    usart1 = struct.unpack_from("<I", image, 4 * (16 + 37))[0]
    assert usart1 & 1 and usart1 != struct.unpack_from("<I", image, 4 * 2)[0]  # its own handler, not the default
    hexfile = (images / "softsmc-f103.hex").read_text().splitlines()
    assert hexfile[0].startswith(":") and hexfile[-1] == ":00000001FF"


def test_core_unit_tests_run_on_the_cortex_m3(images):
    r = _semihost(images / "core-tests-qemu.elf")
    out = r.stdout + r.stderr
    assert r.returncode == 0, out
    m = re.search(r"(\d+) checks, (\d+) failed", out)
    assert m and int(m[1]) >= 70 and m[2] == "0", out


def test_qemu_exit_status_is_the_failure_count(images, tmp_path):
    _make("qemu-tests", out=tmp_path, extra="-DFW_TEST_FORCE_FAIL=1")
    r = _semihost(tmp_path / "core-tests-qemu.elf")
    assert r.returncode == 2, r.stdout + r.stderr
    assert "2 failed" in r.stdout + r.stderr


class SideChannel:
    """USART2 of the QEMU image: sensor readings in (6-byte packets), valve bits out (0x80 | bits)."""

    def __init__(self, path, flex, pressure):
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(self.fd)
        os.set_blocking(self.fd, False)
        self.flex, self.pressure = flex, pressure
        self.valves: list[int] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            f, p = self.flex, self.pressure
            try:
                os.write(self.fd, bytes([0xC3, f >> 6, f & 0x3F, p >> 6, p & 0x3F, 0]))
                data = os.read(self.fd, 256)
                self.valves += [b & 0x7F for b in data if b & 0x80]
            except BlockingIOError:
                pass
            time.sleep(0.002)

    def close(self):
        self._stop.set()
        self._thread.join(2)
        os.close(self.fd)


@pytest.fixture
def qemu_board(images):
    proc = subprocess.Popen(["qemu-system-arm", "-M", "stm32vldiscovery", "-display", "none", "-monitor", "none",
                             "-serial", "pty", "-serial", "pty", "-kernel", str(images / "softsmc-qemu.elf")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ptys = []
    try:
        while len(ptys) < 2:  # QEMU prints "char device redirected to /dev/pts/N (label serialK)"
            line = proc.stdout.readline()
            if not line:
                pytest.fail(f"qemu did not start: {proc.stderr.read()}")
            ptys += re.findall(r"(/dev/pts/\d+)", line)
        yield ptys
    finally:
        proc.terminate()
        proc.wait(10)


def test_qemu_firmware_with_the_real_host(qemu_board, twin_cfg, exp_cfg):
    protocol_pty, side_pty = qemu_board
    side = SideChannel(side_pty, flex=2000, pressure=166)  # 166 counts: 0.07 kPa (the zero check passes)
    cal = LinearCalibration(exp_cfg.cal_v0, exp_cfg.cal_slope)
    # QEMU's board clock runs slow and irregular: a generous watchdog (the host's pace cannot trip it early)
    rig = SerialRig(protocol_pty, twin_cfg, cal, watchdog_ms=2000, p_max_pa=100e3, p_abort_pa=130e3,
                    ack_timeout=3.0, vent_timeout=3.0)
    try:
        # QEMU notices a new reader on its pty only by polling (about once a second): a START written before
        # that can be lost, so the host tries again, as an operator would (no timing is asserted)
        for attempt in range(3):
            try:
                rig.start(200)
                break
            except StartTimeout:
                if attempt == 2:
                    raise
        assert rig.ack == (0x21, 0, rig.session, 200, 2000, 100_000, 130_000)
        samples = []
        for _ in range(60):
            rig.command(ValveCommand(True, False))
            samples.append(rig.read(3.0))
        assert all(s.session == rig.session for s in samples)
        assert all(not s.anomalies for s in samples), [a for s in samples for a in s.anomalies]
        assert rig.counters()["dropped"] == 0  # every frame's CRC was right
        seqs = [s.seq for s in samples]
        assert all(b - a == s.frames for a, b, s in zip(seqs, seqs[1:], samples[1:], strict=False))
        # the ack is SEQ 0, EVENT LIMITS SEQ 1 (v2.1), no EVENT since: SENSOR SEQ n at period n - 1
        assert all(s.t_raw_us == 5000 * (s.seq - 1) for s in samples)
        assert rig.board_limits_counts == (1134, 911)
        assert (samples[-1].flex_v, samples[-1].valves) == (pytest.approx(2000 * 3.3 / 4095), proto.INFLATE)
        assert samples[-1].pressure_pa == pytest.approx(166 * 134.3034 - 22222.2, abs=1.0)
        deadline = time.monotonic() + 5
        while proto.INFLATE not in side.valves and time.monotonic() < deadline:
            time.sleep(0.01)
        assert proto.INFLATE in side.valves  # the valve bit reached the "pin"
        assert rig.vent() is True and rig.vent_acknowledged
        assert (proto.Event.VENTED, proto.VentCause.HOST_VENT) in rig.events
        rig._send(T.STOP)
        dec, status = proto.Decoder(), None
        deadline = time.monotonic() + 5
        while status is None and time.monotonic() < deadline:
            for f in dec.feed(rig.ser.read(4096)):
                if f.type == T.STATUS:
                    status = f
            time.sleep(0.01)
        assert status is not None, "no STATUS after STOP"
        session, state, version, flags = status.fields()
        assert (session, state, version) == (rig.session, proto.BoardState.IDLE, 0x21)
        assert flags & proto.FLAG_VENTED and flags & proto.FLAG_HOST_VENT
        time.sleep(0.3)
        assert side.valves[-1] == proto.EXHAUST
    finally:
        rig.close()
        side.close()
