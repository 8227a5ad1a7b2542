"""The settings layer: sections from library dataclasses, one --set parser, one-line errors, unknown keys."""

from __future__ import annotations

import dataclasses
import re

import pytest
from pydantic import BaseModel

import softsmc
from softsmc import Disturbance, Limits, PlantParams, SimConfig, Variants, metrics
from study import montecarlo as mc
from study.common.io import StudyError
from study.settings import apply_sets, attribute_docs, json_schema, section_from, set_origin, split_set
from study.settings.montecarlo import MonteCarloSettings
from study.settings.simulation import StudySettings
from study.simulation import config


def _sections(model, prefix=()):
    """Every (path, model) of a settings model, per-scheme tables included."""
    yield prefix, model
    for name, info in model.model_fields.items():
        tp = info.annotation
        tp = next((a for a in getattr(tp, "__args__", ()) if isinstance(a, type) and issubclass(a, BaseModel)), tp)
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            yield from _sections(tp, (*prefix, info.alias or name))


SECTIONS = [path for path, _ in _sections(StudySettings) if path]

#: pipeline -> (its settings model, its loader taking a list of --set)
PIPELINES = {
    "simulation": (StudySettings, lambda sets: config.load(sets=sets)),
    "montecarlo": (MonteCarloSettings, lambda sets: mc.load_config(overrides=sets)),
}
PIPELINE_SECTIONS = [(name, path) for name, (model, _) in PIPELINES.items()
                     for path, _ in _sections(model) if path]


@pytest.mark.parametrize(("pipeline", "path"), PIPELINE_SECTIONS, ids=lambda x: ".".join(x) if isinstance(x, tuple)
                         else x)
def test_every_section_rejects_an_unknown_key(pipeline, path):
    model, load = PIPELINES[pipeline]
    key = ".".join(path)
    with pytest.raises(StudyError) as exc:
        load([f"{key}.bogus_key=1"])
    text = str(exc.value)
    assert text.startswith(f"--set {key}.bogus_key=1 "), text
    assert f"[{key}]: unknown key 'bogus_key'; valid: " in text and "\n" not in text, text
    table = dict(_sections(model))[path]
    first = next(iter(table.model_fields.values()))
    assert (first.alias or next(iter(table.model_fields))) in text.split("valid: ")[1]


def test_the_montecarlo_sections_are_all_checked():
    paths = {p for name, p in PIPELINE_SECTIONS if name == "montecarlo"}
    assert {("draw", "disturbance"), ("draw", "noise"), ("run",), ("limits",), ("variants",)} <= paths
    assert len(paths) == 13


def test_the_sections_cover_every_per_scheme_table():
    assert ("gains", "proposed-sto") in SECTIONS and ("variants", "hosm-ftsm") in SECTIONS
    assert len([p for p in SECTIONS if p[0] == "gains" and len(p) == 2]) == len(softsmc.SCHEMES)


@pytest.mark.parametrize(("section", "cls"), [("simulation", SimConfig), ("disturbance", Disturbance),
                                              ("plant", PlantParams), ("limits", Limits), ("variants", Variants)])
def test_library_sections_take_names_and_defaults_from_the_dataclass(section, cls):
    model = StudySettings.model_fields[section].annotation
    assert model.__library__ is cls
    for f in dataclasses.fields(cls):
        assert f.name in model.model_fields, f.name
        info = model.model_fields[f.name]
        assert info.description, f"{section}.{f.name} has no doc"
        if section == "limits" and f.name in ("p_min", "p_max"):  # used only with the study's saturate switch (A4)
            assert info.default is not None
        elif section == "plant" and f.name in ("m", "L", "kp", "g"):
            assert info.default is None  # None = the gain set's [plant] value
        else:
            d = list(f.default) if isinstance(f.default, tuple) else f.default
            assert info.default == d, f.name


def test_every_default_is_the_library_one():
    s = StudySettings()
    assert s.simulation.dt == SimConfig().dt and s.simulation.T == SimConfig().T
    assert s.refinement.continuity_slope == metrics.CONTINUITY_SLOPE
    assert s.refinement.singularity_slope == metrics.SINGULARITY_SLOPE
    assert s.refinement.singular_base == metrics.SINGULAR_BASE
    assert s.limits.q_bound == Limits().q_bound and s.variants.E7 == Variants().E7


def test_a_library_default_changes_the_settings_default():
    """The section is built from the dataclass, not copied from it."""

    @dataclasses.dataclass(frozen=True)
    class Toy:
        """A toy.

        Attributes
        ----------
        dt : step (s).
        n : count.
        """

        dt: float = 0.25
        n: int = 3

    model = section_from(Toy)
    assert model().dt == 0.25 and model().n == 3
    assert model.model_fields["dt"].description == "step (s)"


def test_attribute_docs_read_numpydoc_lists():
    docs = attribute_docs(softsmc.params.ProposedSurface)
    assert docs["a"] == "exponent, 1/2 < a < 1" and docs["b2"] == "exponent of s_bar, 0 < b2 < 1"
    assert attribute_docs(Limits)["p_min"] == attribute_docs(Limits)["p_max"]
    assert "(s)" in attribute_docs(SimConfig)["dt"]


def test_json_schema_documents_every_field_with_bounds():
    schema = json_schema(StudySettings)
    sim = schema["$defs"]["Simulation"]["properties"]
    assert sim["dt"]["default"] == SimConfig().dt and "(s)" in sim["dt"]["description"]
    ref = schema["$defs"]["Refinement"]["properties"]
    assert ref["jump_quantile"]["exclusiveMinimum"] == 0 and ref["jump_quantile"]["maximum"] == 1


@pytest.mark.parametrize("pipeline", list(PIPELINES))
def test_every_field_is_documented(pipeline):
    schema = json_schema(PIPELINES[pipeline][0])
    assert schema["$defs"]

    def documented(prop: dict) -> bool:  # a table is documented by its own docstring (the $ref'd definition)
        ref = prop.get("$ref", "").rsplit("/", 1)[-1]
        return bool(prop.get("description") or (ref and schema["$defs"][ref].get("description")))

    for key, prop in schema["properties"].items():
        assert documented(prop), f"{key} undocumented"
    for name, d in schema["$defs"].items():
        assert d.get("description"), f"table {name} undocumented"
        for key, prop in d.get("properties", {}).items():
            assert documented(prop), f"{name}.{key} undocumented"


def test_the_montecarlo_json_schema_has_units_and_bounds():
    defs = json_schema(MonteCarloSettings)["$defs"]
    assert defs["MonteCarloSimulation"]["properties"]["dt"]["default"] == SimConfig().dt
    assert "(s)" in defs["MonteCarloSimulation"]["properties"]["dt"]["description"]
    assert defs["Noise"]["properties"]["sigma"]["items"]["minimum"] == 0
    assert defs["Noise"]["properties"]["sigma"]["description"].endswith("(rad)")
    assert defs["Mismatch"]["properties"]["m"]["exclusiveMaximum"] == 1
    assert defs["Run"]["properties"]["chunk"]["minimum"] == 0


# ---------------------------------------------------------------- the one --set parser
def test_split_set_reads_toml_values():
    assert split_set("simulation.dt=1e-5") == (["simulation", "dt"], 1e-5)
    assert split_set('schemes.run=["a", "b"]') == (["schemes", "run"], ["a", "b"])
    assert split_set("variants.E7=literal") == (["variants", "E7"], "literal")
    assert split_set("output.recording = false") == (["output", "recording"], False)


@pytest.mark.parametrize(("item", "message"), [
    ("simulation.dt", "expected KEY=VALUE"),
    ("simulation=3", "KEY must be section.key"),
    (".dt=3", "KEY must be section.key"),
])  # fmt: skip
def test_split_set_refuses_malformed_assignments(item, message):
    with pytest.raises(StudyError, match=re.escape(message)):
        split_set(item)


def test_apply_sets_nests_and_leaves_the_input_alone():
    doc = {"simulation": {"T": 1.0}}
    out = apply_sets(doc, ["simulation.dt=2e-4", "gains.proposed.sigma=0.1"])
    assert out == {"simulation": {"T": 1.0, "dt": 2e-4}, "gains": {"proposed": {"sigma": 0.1}}}
    assert doc == {"simulation": {"T": 1.0}}
    with pytest.raises(StudyError, match="simulation.T is a value, not a section"):
        apply_sets(doc, ["simulation.T.x=3"])


def test_set_origin_names_the_last_set_of_a_key():
    sets = ["simulation.dt=1", "simulation.T=2", "simulation.dt=3"]
    assert set_origin(("simulation", "dt"), sets, "f.toml") == "--set simulation.dt=3"
    assert set_origin(("simulation", "z0"), (), "f.toml") == "f.toml"
    assert set_origin(("simulation", "z0"), sets[:2], "f.toml") == (
        "f.toml with --set simulation.dt=1, simulation.T=2")
    assert set_origin(("gains", "proposed", "a"), ["gains.proposed.a=1"], "f") == "--set gains.proposed.a=1"


def test_the_commands_share_the_parser(monkeypatch):
    """simulate and sensitivity hand --set to study.simulation.config.load, which uses study.settings.apply_sets."""
    import study.simulation.config as cfg_mod

    seen = []
    real = cfg_mod.apply_sets
    monkeypatch.setattr(cfg_mod, "apply_sets", lambda doc, sets: seen.append(tuple(sets)) or real(doc, sets))
    cfg_mod.load(sets=["simulation.T=2"])
    assert ("simulation.T=2",) in seen


def test_the_settings_command_prints_resolved_settings_and_schema(capsys):
    import json

    from study.__main__ import main

    assert main(["settings", "--json", "--set", "simulation.T=3"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["simulation"]["T"] == 3.0 and out["simulation"]["dt"] == SimConfig().dt
    assert main(["settings", "--pipeline", "experiment", "--json-schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert schema["properties"]["max_dt"]["description"].endswith("(s)")
    assert main(["settings", "--pipeline", "twin", "--set", "integration.dt=1"]) == 2
    assert "[integration].dt = 1.0 must be in (0, 0.002] s" in capsys.readouterr().err
    assert main(["settings", "--pipeline", "montecarlo", "--json", "--set", "simulation.T=2"]) == 0
    assert json.loads(capsys.readouterr().out)["T"] == 2.0


def test_the_settings_command_shows_units_docs_and_ranges(capsys):
    """The README says `settings` prints every default with units and docs: one annotated line per key."""
    from study.__main__ import main

    assert main(["settings", "--set", "simulation.T=3"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "[simulation]" in lines and "[output]" in lines
    t = next(ln for ln in lines if ln.startswith("T "))
    assert t.split("#")[0].split("=")[1].strip() == "3.0" and "horizon (s)" in t and "<= 1e+07" in t
    width = next(ln for ln in lines if ln.startswith("figure_width_px"))
    assert "figure width (px) [16, 10000]" in width
    assert main(["settings", "--pipeline", "experiment"]) == 0
    rate = next(ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("rate_hz"))
    assert "control loop rate (Hz) [1, 5000]" in rate
