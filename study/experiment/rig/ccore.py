"""The reference firmware's C core (``firmware/core``) as a host shared library, through ctypes.

The very code that goes on the STM32F103 (docs/firmware.md) runs here behind the same interface:
:meth:`CCore.rx` takes the bytes from the host, :meth:`CCore.tick` is one millisecond with that
millisecond's ADC readings and returns the valve bits, :meth:`CCore.tx` hands out the bytes to send.
``python -m study.experiment.rig.emulator --core c`` serves it on a pty with the twin as the plant
(:class:`study.experiment.rig.emulator.CoreEmulator`).

The library is built on first use with the host's ``gcc -shared -fPIC`` into ``build/ccore/`` of the
checkout (never into the source tree), and rebuilt when a source is newer. ``SOFTSMC_CCORE_SANITIZE=1``
builds it with UBSan and ASan (``make firmware-test``; loading an ASan library into Python needs
``LD_PRELOAD=$(gcc -print-file-name=libasan.so)``).

Pressure conversion (the board's, :func:`conversion_q32`): ``p[Pa] = (counts A - B) / 2**32`` with
``A = 2**32 * 1000 v_ref / (full_scale divider v_supply sensitivity)`` and ``B = 2**32 * 1000 offset /
sensitivity`` (the inverse of :func:`study.experiment.rig.sensors.mpx_volts` on the ADC's count grid).
"""

from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
import tempfile
from fractions import Fraction
from pathlib import Path

from study.common.errors import StudyError

ROOT = Path(__file__).resolve().parents[3]
CORE_DIR = ROOT / "firmware" / "core"
SOURCES = ("fw_core.c", "fw_proto.c")
HEADERS = ("fw_core.h", "fw_proto.h", "fw_board_config.h")
BUILD_DIR = ROOT / "build" / "ccore"
CFLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-shared", "-fPIC")
SANITIZE = ("-fsanitize=undefined,address", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g")

INFO_FIELDS = ("state", "cause", "valves", "flags", "session", "seq", "ack_seq", "t_ms", "t_us", "uptime_ms",
               "rx_frames", "rx_crc_errors", "rx_bad_header", "tx_frames", "tx_overflow",
               "abort_counts", "lo_counts", "hi_counts", "loop_on", "clamped")
_SIGNED = {"abort_counts", "lo_counts", "hi_counts"}


class CCoreUnavailable(StudyError):
    """The C core cannot be built here (no gcc, or the compiler failed)."""


class _Info(ctypes.Structure):
    _fields_ = [(n, ctypes.c_int32 if n in _SIGNED else ctypes.c_uint32) for n in INFO_FIELDS]


class _Inputs(ctypes.Structure):
    _fields_ = [("flex_adc", ctypes.c_uint16), ("pressure_adc", ctypes.c_uint16), ("adc_fault", ctypes.c_uint8),
                ("estop", ctypes.c_uint8)]


class _Conv(ctypes.Structure):
    _fields_ = [("pa_per_count_q32", ctypes.c_int64), ("offset_pa_q32", ctypes.c_int64)]


def sanitized() -> bool:
    return os.environ.get("SOFTSMC_CCORE_SANITIZE", "") not in ("", "0")


def library_path(sanitize: bool | None = None) -> Path:
    return BUILD_DIR / ("libfwcore-san.so" if (sanitized() if sanitize is None else sanitize) else "libfwcore.so")


def build(sanitize: bool | None = None, force: bool = False) -> Path:
    """Compile the core into ``build/ccore/`` unless an up-to-date library is there; its path."""
    sanitize = sanitized() if sanitize is None else sanitize
    lib = library_path(sanitize)
    srcs = [CORE_DIR / s for s in SOURCES]
    deps = srcs + [CORE_DIR / h for h in HEADERS]
    missing = [str(p) for p in deps if not p.exists()]
    if missing:
        raise CCoreUnavailable(f"C core: source missing: {missing[0]}")
    if not force and lib.exists() and lib.stat().st_mtime >= max(p.stat().st_mtime for p in deps):
        return lib
    cc = os.environ.get("CC", "gcc")
    if shutil.which(cc) is None:
        raise CCoreUnavailable(f"C core: the C compiler {cc!r} is not installed (apt-get install gcc)")
    BUILD_DIR.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=BUILD_DIR)  # atomic: parallel test processes may build too
    os.close(fd)
    cmd = [cc, *CFLAGS, *(SANITIZE if sanitize else ()), "-o", tmp, *map(str, srcs)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        os.unlink(tmp)
        first = (proc.stderr.strip().splitlines() or ["(no output)"])[0]
        raise CCoreUnavailable(f"C core: {cc} failed: {first}")
    os.replace(tmp, lib)
    return lib


_LIBS: dict[Path, ctypes.CDLL] = {}


def load(sanitize: bool | None = None) -> ctypes.CDLL:
    """The loaded library (built if needed), with argument types declared."""
    path = build(sanitize)
    lib = _LIBS.get(path)
    if lib is not None:
        return lib
    lib = ctypes.CDLL(str(path))
    vp, u8p = ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint8)
    lib.fw_state_size.restype = ctypes.c_size_t
    lib.fw_init.argtypes = [vp, ctypes.POINTER(_Conv)]
    lib.fw_rx.argtypes = [vp, ctypes.c_char_p, ctypes.c_size_t]
    lib.fw_tick_1ms.argtypes = [vp, ctypes.POINTER(_Inputs)]
    lib.fw_tick_1ms.restype = ctypes.c_uint8
    lib.fw_valves.argtypes = [vp]
    lib.fw_valves.restype = ctypes.c_uint8
    lib.fw_tx.argtypes = [vp, u8p, ctypes.c_size_t]
    lib.fw_tx.restype = ctypes.c_size_t
    lib.fw_info.argtypes = [vp, ctypes.POINTER(_Info)]
    lib.fw_crc16.argtypes = [ctypes.c_char_p, ctypes.c_size_t, ctypes.c_uint16]
    lib.fw_crc16.restype = ctypes.c_uint16
    for name in ("fw_counts_at_or_above", "fw_counts_at_or_below"):
        getattr(lib, name).argtypes = [ctypes.POINTER(_Conv), ctypes.c_int32]
        getattr(lib, name).restype = ctypes.c_int32
    lib.fw_pa_floor.argtypes = [ctypes.POINTER(_Conv), ctypes.c_int32]
    lib.fw_pa_floor.restype = ctypes.c_int32
    _LIBS[path] = lib
    return lib


def conversion_q32(cfg) -> tuple[int, int]:
    """(A, B) of the board's pressure conversion for a :class:`study.settings.experiment.TwinConfig`, exact
    decimals."""
    ps, adc = cfg.pressure_sensor, cfg.adc
    d = Fraction(str(ps.divider_ratio))
    a = 1000 * Fraction(str(adc.v_ref)) / (adc.full_scale * d * Fraction(str(ps.v_supply))
                                           * Fraction(str(ps.sensitivity)))
    b = 1000 * Fraction(str(ps.offset)) / Fraction(str(ps.sensitivity))
    return round(a * 2**32), round(b * 2**32)


class CCore:
    """One firmware instance (its ``fw_t`` in a ctypes buffer). ``conv``: (A, B) of :func:`conversion_q32`,
    None for the constants compiled for the mini F103 (``firmware/core/fw_board_config.h``).

    Power-up happens in the constructor (EVENT BOOT is waiting in :meth:`tx`).
    """

    def __init__(self, conv: tuple[int, int] | None = None, sanitize: bool | None = None) -> None:
        self.lib = load(sanitize)
        self._mem = ctypes.create_string_buffer(self.lib.fw_state_size())
        self._fw = ctypes.cast(self._mem, ctypes.c_void_p)
        self._conv = _Conv(*conv) if conv is not None else None
        self._in = _Inputs()
        self._info = _Info()
        self._out = (ctypes.c_uint8 * 4096)()
        self.lib.fw_init(self._fw, ctypes.byref(self._conv) if self._conv is not None else None)

    def rx(self, data: bytes) -> None:
        self.lib.fw_rx(self._fw, data, len(data))

    def tick(self, flex_adc: int, pressure_adc: int, adc_fault: bool = False, estop: bool = False) -> int:
        """One millisecond with these readings; the valve bits to drive."""
        i = self._in
        i.flex_adc, i.pressure_adc, i.adc_fault, i.estop = flex_adc, pressure_adc, adc_fault, estop
        return self.lib.fw_tick_1ms(self._fw, ctypes.byref(i))

    @property
    def valves(self) -> int:
        return self.lib.fw_valves(self._fw)

    def tx(self) -> bytes:
        n = self.lib.fw_tx(self._fw, self._out, len(self._out))
        return bytes(self._out[:n])

    def info(self) -> dict[str, int]:
        self.lib.fw_info(self._fw, ctypes.byref(self._info))
        return {n: getattr(self._info, n) for n in INFO_FIELDS}

    def counts_at_or_above(self, pa: int) -> int:
        return self.lib.fw_counts_at_or_above(self._conv_ref(), pa)

    def counts_at_or_below(self, pa: int) -> int:
        return self.lib.fw_counts_at_or_below(self._conv_ref(), pa)

    def pa_floor(self, counts: int) -> int:
        return self.lib.fw_pa_floor(self._conv_ref(), counts)

    def _conv_ref(self):
        if self._conv is None:
            self._conv = _Conv.in_dll(self.lib, "FW_DEFAULT_CONV")
        return ctypes.byref(self._conv)
