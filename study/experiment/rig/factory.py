"""The rig factory: a backend opened by name (``sim``, ``serial:PORT``, ``replay:LOGDIR``).

It stands outside :mod:`study.experiment.rig.interface` so that the interface imports no backend
and every backend imports the interface: the arrows run one way.
"""

from __future__ import annotations

from study.common.io import StudyError
from study.experiment.rig.interface import Rig
from study.experiment.rig.replay import ReplayRig
from study.experiment.rig.sensors import AngleMap
from study.experiment.rig.serial_backend import SerialRig
from study.experiment.rig.twin import SimRig
from study.settings.experiment import ExperimentConfig, TwinConfig


def open_rig(spec: str, exp: ExperimentConfig, twin: TwinConfig, calibration: AngleMap, *,
             scheme: str | None = None, seed: int | None = None) -> Rig:
    """Open a backend from ``sim``, ``serial:PORT`` or ``replay:LOGDIR``."""
    kind, _, arg = spec.partition(":")
    if kind == "sim":
        return SimRig(twin, calibration, seed=seed, p_max_pa=exp.p_max, p_abort_pa=exp.pressure_abort)
    if kind == "serial":
        if not arg:
            raise StudyError("--rig serial needs a port, e.g. serial:/dev/ttyACM0 or serial:/dev/pts/3")
        return SerialRig(arg, twin, calibration, watchdog_ms=exp.watchdog_ms, p_max_pa=exp.p_max,
                         p_abort_pa=exp.pressure_abort)
    if kind == "replay":
        if not arg:
            raise StudyError("--rig replay needs a log folder, e.g. replay:results/experiment/logs")
        if scheme is None:
            raise StudyError("replay needs a scheme")
        return ReplayRig(arg, scheme, twin, calibration)
    raise StudyError(f"unknown rig {spec!r}; use sim, serial:PORT or replay:LOGDIR")
