"""Shared rig fixtures.

Configs: ``twin_cfg``, ``exp_cfg`` (the shipped TOML files), ``stiff_twin_cfg`` (the twin
with a stiff actuator, :data:`STIFF`: 150 kPa, the supply, holds only 1.48 rad, inside
the angle limits, so over-pressure is physically reachable without an angle stop),
``cal`` (the default linear calibration).

Factories (each closes what it opened at teardown)::

    def test_x(emulator, serial_rig):
        emu = emulator(Faults(pressure_rail_at=0.5), stiff=True)   # a started PtyEmulator
        rig = serial_rig(emu)                     # SerialRig on emu.port with exp_cfg's limits
        rig.start(200)                            # ... emu.emulator.board.twin.p is the true pressure

``emulator(faults=Faults(), *, stiff=False, cfg=None, seed=0)`` and
``serial_rig(emu, exp=None, **overrides)`` (``overrides``: SerialRig keyword arguments,
e.g. ``watchdog_ms=50``, ``ack_timeout=0.3``).
"""

import dataclasses

import pytest

from study.experiment.rig.sensors import LinearCalibration
from study.settings.experiment import load_experiment, load_twin

#: N m/rad, elastomer stiffness of the stiff actuator (twin.toml has 0.013)
STIFF = 0.06


@pytest.fixture(scope="session")
def twin_cfg():
    return load_twin()


@pytest.fixture(scope="session")
def exp_cfg():
    return load_experiment()


@pytest.fixture(scope="session")
def stiff_twin_cfg(twin_cfg):
    return dataclasses.replace(twin_cfg, mechanics=dataclasses.replace(twin_cfg.mechanics, stiffness=STIFF))


@pytest.fixture
def cal(exp_cfg):
    return LinearCalibration(exp_cfg.cal_v0, exp_cfg.cal_slope)


@pytest.fixture
def emulator(twin_cfg, stiff_twin_cfg):
    from study.experiment.rig.emulator import Faults, PtyEmulator

    opened = []

    def make(faults=None, *, stiff=False, cfg=None, seed=0):
        cfg = cfg or (stiff_twin_cfg if stiff else twin_cfg)
        emu = PtyEmulator(cfg, faults or Faults(), seed=seed).__enter__()
        opened.append(emu)
        return emu

    yield make
    for emu in opened:
        emu.close()


@pytest.fixture
def serial_rig(twin_cfg, exp_cfg, cal):
    from study.experiment.rig.serial_backend import SerialRig

    opened = []

    def make(emu, exp=None, **overrides):
        exp = exp or exp_cfg
        kw = {"watchdog_ms": exp.watchdog_ms, "p_max_pa": exp.p_max, "p_abort_pa": exp.pressure_abort}
        kw.update(overrides)
        rig = SerialRig(emu.port, twin_cfg, cal, **kw)
        opened.append(rig)
        return rig

    yield make
    for rig in opened:
        rig.close()
