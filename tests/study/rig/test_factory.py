"""The rig factory opens a backend by name; the interface imports no backend (no import cycle)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import study.experiment.rig.interface
from study.common.io import StudyError
from study.experiment.rig.factory import open_rig
from study.experiment.rig.twin import SimRig

BACKENDS = {"study.experiment.rig.twin", "study.experiment.rig.serial_backend", "study.experiment.rig.replay",
            "study.experiment.rig.factory"}


def test_interface_imports_no_backend():
    tree = ast.parse(Path(study.experiment.rig.interface.__file__).read_text())
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert not imported & BACKENDS


def test_open_sim_and_the_errors_name_the_forms(twin_cfg, exp_cfg, cal):
    with open_rig("sim", exp_cfg, twin_cfg, cal, seed=0) as rig:
        assert isinstance(rig, SimRig)
    for spec, msg in (("serial", "needs a port"), ("replay", "needs a log folder"),
                      ("replay:/nowhere", "replay needs a scheme"), ("usb", "use sim, serial:PORT or replay:LOGDIR")):
        with pytest.raises(StudyError, match=msg):
            open_rig(spec, exp_cfg, twin_cfg, cal)
