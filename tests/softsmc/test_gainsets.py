"""Appendix B gain sets: loaded from data, E12 fixes in place, bad files named."""

import pytest

from softsmc import load_gain_set
from softsmc.gainsets import parse_gain_set
from softsmc.params import HOSMGains


def test_simulation_set_values(sim_gains):
    p = sim_gains["proposed"]
    assert (p.surface.lam11, p.surface.lam12, p.surface.a, p.surface.b, p.surface.b2) == (14, 2, 0.75, 1.5, 0.5)
    assert (p.controller.kz1, p.controller.kz2, p.controller.kz3, p.controller.kz4) == (2, 3, 0.05, 2)
    assert p.observer == HOSMGains(7, 20, 10, 50, 20)  # A5: shared HOSM gains
    assert sim_gains["sto-lsm"].controller.kz1 == 1.8  # E12: printed k_{1eg}
    assert sim_gains["hosm-ftsm"].controller.kz3 == 0.05  # E12: printed k_{2g}
    assert sim_gains.plant.kp == 6.2e-7 and sim_gains.plant.m == 0.04


def test_experiment_set_values(exp_gains):
    assert exp_gains["sto-lsm"].controller.kz1 == 0.6  # E12: printed "1 0.6"
    assert exp_gains["hosm-ftsm"].controller.kz2 == 2.1  # E12: printed "k_{02z} = 0 2.1"
    assert exp_gains["proposed"].surface.b == 1.5  # E12: printed "b = 0 1.5"
    assert exp_gains["hosm-nftsm"].surface.a3 == 1.8
    assert exp_gains["hosm-lsm"].observer == HOSMGains(3, 12, 5, 13, 0.5)


def _doc(sim_gains):
    import tomllib

    from softsmc.params import data_dir

    with open(data_dir() / "paper" / "gains.toml", "rb") as fh:
        return tomllib.load(fh)


def test_unknown_key_is_named(sim_gains):
    doc = _doc(sim_gains)
    doc["simulation"]["proposed"]["lambda11"] = 3.0
    with pytest.raises(ValueError, match=r"simulation\]\.proposed: unknown keys \['lambda11'\]"):
        parse_gain_set(doc, "simulation", "my.toml")


def test_missing_table_and_bad_value_are_named(sim_gains):
    doc = _doc(sim_gains)
    del doc["simulation"]["hosm-ftsm"]
    with pytest.raises(ValueError, match=r"my.toml \[simulation\]: missing table \[simulation.hosm-ftsm\]"):
        parse_gain_set(doc, "simulation", "my.toml")
    doc = _doc(sim_gains)
    doc["simulation"]["proposed"]["a"] = 1.5
    with pytest.raises(ValueError, match=r"my.toml \[simulation\]\.proposed: ProposedSurface\.a = 1.5"):
        parse_gain_set(doc, "simulation", "my.toml")


def test_unknown_gain_set_and_missing_file(tmp_path):
    with pytest.raises(ValueError, match="unknown gain set 'lab'"):
        load_gain_set("lab")
    with pytest.raises(FileNotFoundError, match="gain file not found"):
        load_gain_set("simulation", tmp_path / "nope.toml")


def test_the_params_path_still_reads_gain_sets():
    """The gain-set readers moved up to softsmc.gainsets; the names stay readable at softsmc.params."""
    from softsmc import gainsets, params

    assert params.load_gain_set is gainsets.load_gain_set is load_gain_set
    assert params.parse_gain_set is parse_gain_set and params.GAIN_SETS == gainsets.GAIN_SETS


def test_params_is_the_bottom_of_the_registry():
    """params imports only kernels below the registry: no arrow from params up to schemes/core/parts/gainsets."""
    import ast
    from pathlib import Path

    import softsmc.params

    tree = ast.parse(Path(softsmc.params.__file__).read_text())
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    above = {"softsmc.schemes", "softsmc.core", "softsmc.parts", "softsmc.gainsets", "softsmc.simulation"}
    assert imported & above == set()
