"""The experiment and twin settings: layout from the fields, unknown keys, bounds with units, --set."""

from __future__ import annotations

import dataclasses
import re

import pytest
from pydantic import ValidationError

import softsmc
from study.common.io import StudyError
from study.settings import experiment as rc

EXP_LAYOUT = rc.layout(rc.ExperimentConfig)
TWIN_LAYOUT = rc.layout(rc.TwinConfig, skip={"mechanics": rc.FROM_GAIN_SET})


def _write(tmp_path, name: str, extra_table: str, line: str):
    text = (rc.configs_dir() / name).read_text()
    head = f"[{extra_table}]"
    assert head in text
    path = tmp_path / name
    path.write_text(text.replace(head, f"{head}\n{line}", 1))
    return path


@pytest.mark.parametrize("table", list(EXP_LAYOUT))
def test_every_experiment_table_rejects_an_unknown_key(tmp_path, table):
    path = _write(tmp_path, "experiment.toml", table, "bogus_key = 1")
    with pytest.raises(StudyError) as exc:
        rc.load_experiment(path)
    text = str(exc.value)
    assert text.startswith(f"{path} [{table}]: unknown key 'bogus_key'; valid: ")
    assert text.endswith(", ".join(EXP_LAYOUT[table]))


@pytest.mark.parametrize("table", list(TWIN_LAYOUT))
def test_every_twin_table_rejects_an_unknown_key(tmp_path, table):
    path = _write(tmp_path, "twin.toml", table, "bogus_key = 1")
    with pytest.raises(StudyError) as exc:
        rc.load_twin(path)
    assert str(exc.value).startswith(f"{path} [{table}]: unknown key 'bogus_key'; valid: ")


def test_the_layout_is_the_file():
    """Every field is read from the shipped file, and the file holds no key the layout lacks."""
    import tomllib

    for name, lay in (("experiment.toml", EXP_LAYOUT), ("twin.toml", TWIN_LAYOUT)):
        doc = tomllib.loads((rc.configs_dir() / name).read_text())
        doc.pop("schema_version")
        assert {t: sorted(v) for t, v in doc.items()} == {t: sorted(v) for t, v in lay.items()}, name
    flat = {f for keys in EXP_LAYOUT.values() for f in keys.values()}
    assert flat == {(f.name,) for f in dataclasses.fields(rc.ExperimentConfig) if f.name != "source"}
    assert EXP_LAYOUT["calibration"] == {"v0": ("cal_v0",), "slope": ("cal_slope",)}
    assert EXP_LAYOUT["controller"] == {"model": ("controller_model",)}


def test_every_setting_has_a_doc():
    for cls in (rc.ExperimentConfig, rc.Mechanics, rc.Chamber, rc.Flex, rc.PressureSensor, rc.ADC):
        for name, info in cls.__pydantic_fields__.items():
            if name == "source" or dataclasses.is_dataclass(info.annotation):
                continue
            assert info.description, f"{cls.__name__}.{name}"


@pytest.mark.parametrize(("item", "message"), [
    ("run.rate_hz=0", "--set run.rate_hz=0: [run].rate_hz = 0.0 must be in [1, 5000] Hz (control loop rate)"),
    ("pressure.p_max=-1", "--set pressure.p_max=-1: [pressure].p_max = -1.0 must be > 0 Pa"),
    ("safety.watchdog_ms=70000", "[safety].watchdog_ms = 70000 must be in [1, 65535] ms"),
    ("pressure.valve_mode=auto", "[pressure].valve_mode = 'auto' must be one of ['hysteresis', 'pwm', 'board']"),
    ("run.gains=lab", "[run].gains = 'lab' must be one of ['simulation', 'experiment']"),
    ("run.schemes=[]", "[run].schemes = () must hold at least 1 values"),
    ("safety.max_dt=0.001", "--set safety.max_dt=0.001: [safety].max_dt = 0.001 must be in [1/rate_hz = 0.005, 1] s"),
    ("controller.model=fast", "[controller].model = 'fast' must be one of ['paper', 'twin']"),
    ("calibration.v0=true", "[calibration].v0 must be a number, got True"),
])  # fmt: skip
def test_experiment_set_errors_name_the_set_key_bound_and_unit(item, message):
    with pytest.raises(StudyError) as exc:
        rc.load_experiment(sets=[item])
    assert message in str(exc.value) and "\n" not in str(exc.value), str(exc.value)


@pytest.mark.parametrize(("item", "message"), [
    ("integration.dt=0.01", "[integration].dt = 0.01 must be in (0, 0.002] s"),
    ("chamber.critical_ratio=1", "[chamber].critical_ratio = 1.0 must be in (0, 1)"),
    ("chamber.volume=0", "[chamber].volume = 0.0 must be > 0 m^3"),
    ("mechanics.stiffness=-0.1", "[mechanics].stiffness = -0.1 violates 0.0 <= stiffness"),  # PlantParams' bound
    ("mechanics.m=1", "[mechanics]: unknown key 'm'"),  # from gains.toml [plant], not from the twin file
    ("adc.bits=12.5", "[adc].bits must be an integer, got 12.5"),
])  # fmt: skip
def test_twin_set_errors_name_the_key_and_bound(item, message):
    with pytest.raises(StudyError) as exc:
        rc.load_twin(sets=[item])
    assert message in str(exc.value), str(exc.value)


def test_set_overrides_experiment_and_twin():
    exp = rc.load_experiment(sets=["safety.max_dt=0.02", "calibration.v0=1.5", 'run.schemes=["proposed"]',
                                   'controller.model="twin"'])
    assert exp.max_dt == 0.02 and exp.cal_v0 == 1.5 and exp.schemes == ("proposed",)
    assert exp.controller_model == "twin"
    twin = rc.load_twin(sets=["chamber.volume=3e-5", "integration.seed=7"])
    assert twin.chamber.volume == 3e-5 and twin.seed == 7
    assert twin.mechanics.m == softsmc.load_gain_set("experiment").plant.m


def test_split_sets_routes_twin_keys_and_errors_name_them_as_given():
    exp, twin = rc.split_sets(["safety.max_dt=0.02", "twin.chamber.volume=3e-5"])
    assert exp == ["safety.max_dt=0.02"] and twin == ["twin.chamber.volume=3e-5"]
    assert rc.load_twin(sets=twin).chamber.volume == 3e-5
    with pytest.raises(StudyError, match=re.escape("--set twin.chamber.volume=-1: [chamber].volume = -1.0")):
        rc.load_twin(sets=["twin.chamber.volume=-1"])


def test_the_experiment_command_takes_set():
    import argparse

    from study.experiment import command as experiment

    p = argparse.ArgumentParser()
    experiment.add_arguments(p)
    args = p.parse_args(["--set", "safety.max_dt=0.02", "--set", "twin.integration.seed=3"])
    assert args.sets == ["safety.max_dt=0.02", "twin.integration.seed=3"]


def test_settings_stay_dataclasses_and_replace_revalidates():
    exp = rc.load_experiment()
    assert dataclasses.is_dataclass(exp)
    assert dataclasses.replace(exp, rate_hz=100.0).period == 0.01
    with pytest.raises(ValidationError):
        dataclasses.replace(exp, rate_hz=0.0)
    twin = rc.load_twin()
    assert dataclasses.asdict(twin)["chamber"]["volume"] == twin.chamber.volume


def test_missing_controller_table_defaults_to_paper(tmp_path):
    text = (rc.configs_dir() / "experiment.toml").read_text()
    start, end = text.index("[controller]"), text.index("[pressure]")
    path = tmp_path / "experiment.toml"
    path.write_text(text[:start] + text[end:])
    assert rc.load_experiment(path).controller_model == "paper"
    path.write_text(re.sub(r"\[safety\].*?\[calibration\]", "[calibration]", text, flags=re.S))
    with pytest.raises(StudyError, match=re.escape(f"{path}: missing table [safety]")):
        rc.load_experiment(path)
