"""The ``calibration.json`` schema: a fitted voltage -> bend-angle function.

Load it anywhere (softsmc, study) with::

    from calibration.model import VoltageToAngle
    cal = VoltageToAngle.load("calibration.json")
    angle_deg = cal(volts)                 # warns (OutOfRangeWarning) outside the valid range
    angle_deg = cal(volts, branch="deflate")   # hysteresis branch, if fitted

A calibration written by ``fit --force`` despite a failing quality gate carries
``"gates": {"passed": false, "failed": [...]}``; :meth:`VoltageToAngle.load` refuses it
unless ``allow_failed_gates=True`` (and then warns, :class:`FailedGatesWarning`). A file
without ``gates`` (written before the gates existed) counts as passed.

Each polynomial is ``angle_deg = sum_k c[k] * x**k`` with
``x = (volts - v_center) / v_scale`` (coefficients lowest power first).
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import CalibrationError, FailedGatesWarning, OutOfRangeWarning
from .files import load_json, write_text

SCHEMA = "softsmc.calibration/voltage-to-angle"
SCHEMA_VERSION = 1
BASIS = "angle_deg = sum_k coefficients[k] * ((volts - v_center) / v_scale)**k"


def created_by() -> str:
    """``softsmc-calibration <version>`` of the installed package."""
    try:
        from importlib.metadata import version
        return f"softsmc-calibration {version('softsmc')}"
    except Exception:  # noqa: BLE001 - not installed: source checkout
        return "softsmc-calibration (source)"


@dataclass(frozen=True)
class VoltageToAngle:
    """Calibration of the flex sensor: voltage (V) -> bend angle (deg).

    Attributes
    ----------
    kind : {"poly", "branches"}
        ``poly``: one polynomial; ``branches``: also inflate/deflate polynomials.
    coefficients : tuple of float
        Polynomial over all data (deg), lowest power first, in the scaled variable.
    v_center, v_scale : float
        Scaling of the input: ``x = (volts - v_center) / v_scale`` (V, V).
    valid_volts : (float, float)
        Voltage range covered by the calibration data (V).
    branches : dict
        ``{"inflate": coeffs, "deflate": coeffs}`` for ``kind="branches"``, else empty.
    sync : dict
        Clock mapping used (method, offset_s, drift, convention).
    stats : dict
        Fit statistics (RMSE, max error, hysteresis width, degrees, CV scores...).
    sources : dict
        Input files.
    created_by, created_utc : str
        Producer and time.
    schema_version : int
        Version of this file format.
    gates : dict
        Quality gates of the fit (:mod:`calibration.gates`): ``passed`` (bool), ``failed``
        (gate names), ``messages`` (name -> why), ``forced`` (written by ``--force``).
    """

    kind: str
    coefficients: tuple[float, ...]
    v_center: float
    v_scale: float
    valid_volts: tuple[float, float]
    branches: dict[str, tuple[float, ...]] = field(default_factory=dict)
    sync: dict[str, Any] = field(default_factory=dict)
    stats: dict[str, Any] = field(default_factory=dict)
    sources: dict[str, Any] = field(default_factory=dict)
    created_by: str = field(default_factory=created_by)
    created_utc: str = field(default_factory=lambda: _dt.datetime.now(_dt.UTC).isoformat(
        timespec="seconds"))
    schema_version: int = SCHEMA_VERSION
    gates: dict[str, Any] = field(default_factory=lambda: {"passed": True, "failed": [], "messages": {},
                                                           "forced": False})

    @property
    def passed_gates(self) -> bool:
        """False when the fit failed a quality gate and was written with ``--force``."""
        return bool(self.gates.get("passed", True))

    @property
    def degree(self) -> int:
        """Degree of the all-data polynomial."""
        return len(self.coefficients) - 1

    def _eval(self, coeffs, v: np.ndarray) -> np.ndarray:
        return np.polynomial.polynomial.polyval((v - self.v_center) / self.v_scale,
                                                np.asarray(coeffs, dtype=float))

    def __call__(self, volts, branch: str | None = None):
        """Bend angle (deg) at ``volts`` (V); scalar in, scalar out.

        Parameters
        ----------
        volts : float or array
            Sensor voltage (V).
        branch : {None, "inflate", "deflate"}
            Hysteresis branch (only for ``kind="branches"``); None uses the all-data fit.

        Warns
        -----
        OutOfRangeWarning
            If a voltage lies outside :attr:`valid_volts` (the value is extrapolated).
        """
        v = np.asarray(volts, dtype=float)
        lo, hi = self.valid_volts
        outside = np.isfinite(v) & ((v < lo) | (v > hi))
        if outside.any():
            warnings.warn(f"{int(outside.sum())} voltage(s) outside the calibrated range "
                          f"{lo:.4f}-{hi:.4f} V (e.g. {float(v[outside].flat[0]):.4f} V); "
                          "extrapolating", OutOfRangeWarning, stacklevel=2)
        if branch is None:
            coeffs = self.coefficients
        elif branch in self.branches:
            coeffs = self.branches[branch]
        else:
            raise ValueError(f"no branch {branch!r} in this calibration "
                             f"(kind={self.kind}, branches={sorted(self.branches)})")
        out = self._eval(coeffs, v)
        return float(out) if out.ndim == 0 else out

    def to_dict(self) -> dict[str, Any]:
        return {
            "schema": SCHEMA, "schema_version": self.schema_version,
            "description": "Flex-sensor calibration: sensor voltage (V) -> bend angle (deg)",
            "units": {"input": "V", "output": "deg"},
            "kind": self.kind, "basis": BASIS,
            "v_center": self.v_center, "v_scale": self.v_scale,
            "degree": self.degree, "coefficients": list(self.coefficients),
            "branches": {k: {"degree": len(c) - 1, "coefficients": list(c)}
                         for k, c in self.branches.items()},
            "valid_volts": list(self.valid_volts),
            "gates": self.gates,
            "sync": self.sync, "stats": self.stats, "sources": self.sources,
            "created_by": self.created_by, "created_utc": self.created_utc,
        }

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the JSON file atomically."""
        return write_text(path, json.dumps(self.to_dict(), indent=2, allow_nan=True) + "\n")

    @classmethod
    def load(cls, path: str | os.PathLike[str], allow_failed_gates: bool = False) -> VoltageToAngle:
        """Read a ``calibration.json``.

        Raises
        ------
        CalibrationError
            Missing file, not JSON, another schema, a newer schema version, or a calibration
            that failed its quality gates (written by ``fit --force``) unless
            ``allow_failed_gates`` (then :class:`FailedGatesWarning` is warned).
        """
        path = Path(path)
        d = load_json(path, SCHEMA, "calibration file")
        ver = d.get("schema_version")
        if not isinstance(ver, int) or ver > SCHEMA_VERSION:
            raise CalibrationError(f"{path}: schema_version {ver!r} is not supported "
                                   f"(this code reads up to {SCHEMA_VERSION})")
        gates = d.get("gates", {"passed": True, "failed": [], "messages": {}, "forced": False})
        if not isinstance(gates, dict) or not isinstance(gates.get("passed", True), bool):
            raise CalibrationError(f"{path}: malformed 'gates' entry {gates!r}; expected an object with "
                                   "'passed': true/false")
        if not gates.get("passed", True):
            failed = ", ".join(map(str, gates.get("failed", []))) or "?"
            if not allow_failed_gates:
                raise CalibrationError(
                    f"{path}: this calibration FAILED its quality gates ({failed}) and was written with "
                    "--force; refusing to use it (fix the session and fit again, or allow it explicitly: "
                    "VoltageToAngle.load(path, allow_failed_gates=True))")
            warnings.warn(f"{path}: using a calibration that FAILED its quality gates ({failed}); it was "
                          "written with --force and may be wrong", FailedGatesWarning, stacklevel=2)
        from .files import MAX_ABS_VOLTS

        try:
            lo, hi = (float(x) for x in d["valid_volts"])
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationError(f"{path}: malformed calibration file (valid_volts: {exc!r})") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi and max(abs(lo), abs(hi)) <= MAX_ABS_VOLTS):
            raise CalibrationError(f"{path}: valid_volts {lo:g}-{hi:g} is not a range of a flex divider's volts "
                                   f"(finite, low < high, within +-{MAX_ABS_VOLTS:g} V): built from a log in "
                                   "millivolts or ADC counts? Fit again from a log in volts")
        try:
            return cls(kind=d["kind"], coefficients=tuple(float(c) for c in d["coefficients"]),
                       v_center=float(d["v_center"]), v_scale=float(d["v_scale"]),
                       valid_volts=(float(d["valid_volts"][0]), float(d["valid_volts"][1])),
                       branches={k: tuple(float(c) for c in b["coefficients"])
                                 for k, b in d.get("branches", {}).items()},
                       sync=d.get("sync", {}), stats=d.get("stats", {}),
                       sources=d.get("sources", {}), created_by=d.get("created_by", ""),
                       created_utc=d.get("created_utc", ""), schema_version=ver, gates=gates)
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise CalibrationError(f"{path}: malformed calibration file ({exc!r})") from None
