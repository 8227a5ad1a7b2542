"""The study configuration: the reference file, validation, overrides, resolution."""

from __future__ import annotations

import re
import tomllib

import pytest

import softsmc
from softsmc import ERRATA, Variants
from study import config
from study.io import StudyError


def _file():
    with open(config.DEFAULT_CONFIG, "rb") as fh:
        return tomllib.load(fh)


def test_reference_file_states_every_key():
    doc = _file()
    for section, keys in config.SCHEMA.items():
        assert section in doc, section
        missing = set(keys) - set(doc[section])
        if section == "plant":  # m, kp, g are Appendix B values read from the gain set
            missing -= {"m", "kp", "g"}
        assert not missing, (section, missing)


def test_reference_file_names_every_assumption_and_erratum():
    text = config.DEFAULT_CONFIG.read_text()
    for aid in [f"A{i}" for i in range(1, 9)] + list(ERRATA):
        assert re.search(rf"\b{aid}\b", text), aid


def test_reference_resolves_to_library_defaults():
    cfg = config.load()
    assert cfg.schemes == softsmc.SCHEME_NAMES
    kw = cfg.simulate_kwargs("proposed")
    assert kw["config"] == softsmc.SimConfig()
    assert kw["variants"] == Variants()
    assert kw["disturbance"] == softsmc.Disturbance()
    assert kw["plant"] == softsmc.load_gain_set("simulation").plant
    assert kw["gains"] == softsmc.load_gain_set("simulation")["proposed"]
    assert kw["limits"] == softsmc.Limits()


@pytest.mark.parametrize("assignment, fragment", [
    ("simulation.dtt=1", "valid: ['T', 'dt', 'decimation'"),
    ("simulations.dt=1", "valid: ['simulation', 'gains'"),
    ("variants.E8=literal", "valid: ['E1', 'E2'"),
    ("gains.proposed.sigmaa=0.1", "'sigma'"),
    ("variants.hosm-ftsmm.E9=literal", "valid: ['sto-lsm'"),
])  # fmt: skip
def test_unknown_keys_list_the_valid_ones(assignment, fragment):
    with pytest.raises(StudyError, match=re.escape(fragment)):
        config.load(sets=[assignment])


def test_unknown_key_in_a_file_lists_the_valid_ones(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[metrics]\nreaching_tolerance = 0.1\n")
    with pytest.raises(StudyError, match=r"unknown key\(s\) \['reaching_tolerance'\]; valid: \['reaching_tol'"):
        config.load(path)


@pytest.mark.parametrize("assignment, fragment", [
    ("simulation.dt=-1", "simulation.dt = -1.0 must be > 0"),
    ("simulation.decimation=1.5", "simulation.decimation must be an integer"),
    ("simulation.dt=100", "dt <= T"),
    ("variants.E7=bogus", "must be one of ['reference', 'literal']"),
    ("disturbance.channel=force", "['acceleration', 'torque']"),
    ("refinement.dts=[1e-3]", "at least two"),
    ("metrics.reaching_tol=0", "metrics.reaching_tol = 0.0 must be > 0"),
    ("gains.proposed.a=1.5", "a < 1.0"),
    ("simulation.T=abc", "must be a finite number, got 'abc'"),
])  # fmt: skip
def test_bad_values_name_the_key_and_bound(assignment, fragment):
    with pytest.raises(StudyError, match=re.escape(fragment)):
        config.load(sets=[assignment])


def test_unknown_scheme_lists_the_names():
    with pytest.raises(StudyError, match=re.escape(str(list(softsmc.SCHEME_NAMES)))):
        config.load(schemes=["proposed", "pid"])


def test_set_values_are_toml_typed():
    cfg = config.load(sets=["simulation.T=2", "variants.E7=literal", 'schemes.run=["proposed", "sto-lsm"]',
                            "output.recording=false", "simulation.qh0=[0.1, 0, 0]"])
    assert cfg["simulation"]["T"] == 2.0 and isinstance(cfg["simulation"]["T"], float)
    assert cfg.variants("proposed").E7 == "literal"
    assert cfg.schemes == ("proposed", "sto-lsm")
    assert cfg["output"]["recording"] is False
    assert cfg.sim_config().qh0 == (0.1, 0.0, 0.0)


def test_per_scheme_overrides_touch_only_their_scheme():
    cfg = config.load(sets=["variants.hosm-ftsm.E9=literal", "gains.proposed.sigma=0.05"])
    assert cfg.variants("hosm-ftsm").E9 == "literal"
    assert cfg.variants("hosm-lsm").E9 == "reference"
    assert cfg.gains("proposed").surface.sigma == 0.05
    assert cfg.gains("hosm-ftsm") == softsmc.load_gain_set("simulation")["hosm-ftsm"]


def test_variant_presets():
    assert config.load(variants=["literal"]).variants("proposed") == Variants.literal()
    # presets apply before --set, so a --set refines a preset
    cfg = config.load(sets=["variants.hosm-ftsm.E9=literal"], variants=["literal"])
    assert cfg.variants("hosm-ftsm").E9 == "literal" and cfg.variants("proposed").E7 == "literal"
    cfg = config.load(sets=["variants.E7=reference"], variants=["literal"])
    assert cfg.variants("proposed").E7 == "reference" and cfg.variants("proposed").E4 == "literal"
    assert config.load(variants=["E2=levant"]).variants("proposed").E2 == "levant"
    with pytest.raises(StudyError, match=r"valid: \['reference', 'literal'\] or ID=READING"):
        config.load(variants=["paper"])
    with pytest.raises(StudyError, match=r"E7 has no reading 'x'; valid"):
        config.load(variants=["E7=x"])


def test_with_adds_overrides_without_touching_the_original():
    cfg = config.load()
    alt = cfg.with_(sets=["disturbance.channel=torque"])
    assert alt.disturbance().channel == "torque"
    assert cfg.disturbance().channel == "acceleration"
    assert '"channel": "torque"' in alt.to_json()
