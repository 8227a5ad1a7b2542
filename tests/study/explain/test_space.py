"""The search space file of ``python -m study explain``: the default space, and bad files as one-line errors."""

from __future__ import annotations

import re
import textwrap

import pytest

import softsmc
from study.common.io import StudyError
from study.explain import space
from study.simulation import config


@pytest.fixture(scope="module")
def base():
    return config.load(sets=["simulation.T=1.0"])


def _write(tmp_path, text: str):
    p = tmp_path / "space.toml"
    p.write_text(textwrap.dedent(text))
    return p


GOOD = """
[params.z0]
key = "simulation.z0"
kind = "log-float"
low = 0.1
high = 10.0
source = "A4"
"""


def test_the_default_space_covers_every_erratum_and_argues_every_range():
    s = space.load()
    keys = {p.key for p in s.params}
    for eid, e in softsmc.ERRATA.items():
        p = next(p for p in s.params if p.key == f"variants.{eid}")
        assert p.kind == "categorical" and set(p.choices) == set(e.choices), eid
    for key in ("simulation.T", "simulation.dt", "simulation.z0", "simulation.xi0", "simulation.qh0[2]",
                "disturbance.amplitude", "disturbance.frequency", "disturbance.phase", "plant.L",
                "gains.proposed.sigma", "gains.hosm-ftsm.a2", "gains.proposed.lam13", "gains.proposed.lam14",
                "metrics.reaching_tol", "noise.sigma", "noise.seed", "limits.saturate", "limits.p_max"):
        assert key in keys, key
    for p in s.params:
        assert len(p.source) > 20, p.name  # an argument, not a placeholder
    # the stated cost bounds: horizon up to the paper's 50 s, step not below 1e-5 s, output kept at 1 kHz
    assert s["T"].high == 50.0 and min(s["dt"].choices) == 1e-5
    assert [dt * d for dt, d in zip(s["dt"].choices, s["dt"].also["simulation.decimation"], strict=True)] == \
        pytest.approx([1e-3] * len(s["dt"].choices))
    assert "sensor_quantisation" in s.not_searched


def test_a_point_becomes_set_overrides_with_list_elements_merged(base, tmp_path):
    s = space.load(_write(tmp_path, GOOD + """
        [params.qh3]
        key = "simulation.qh0[2]"
        kind = "float"
        low = -1.0
        high = 1.0
        source = "A4"
        [params.dt]
        key = "simulation.dt"
        kind = "categorical"
        choices = [1e-3, 1e-4]
        also = { "simulation.decimation" = [1, 10] }
        source = "A4"
        [params.E9]
        key = "variants.E9"
        kind = "categorical"
        choices = ["reference", "literal"]
        source = "E9"
        """), base)
    sets = s.sets({"z0": 2.5, "qh3": -0.5, "dt": 1e-4, "E9": "literal"}, base)
    assert sets == ("simulation.z0=2.5", "simulation.dt=0.0001", "simulation.decimation=10",
                    'variants.E9="literal"', "simulation.qh0=[0.0, 0.0, -0.5]")
    cfg = s.config({"z0": 2.5, "qh3": -0.5, "dt": 1e-4, "E9": "literal"}, base)
    assert cfg["simulation"]["qh0"] == [0.0, 0.0, -0.5] and cfg["simulation"]["decimation"] == 10
    assert cfg.variants("hosm-ftsm").E9 == "literal" and cfg["simulation"]["z0"] == 2.5
    # unit positions: log scale for log-float, index for categorical
    assert s["z0"].unit_position(1.0) == pytest.approx(0.5)
    assert s["dt"].unit_position(1e-4) == 1.0


@pytest.mark.parametrize(("text", "fragment"), [
    ("[params.z0]\nkey = 'simulation.z0'\nkind = 'float'\nlow = 1.0\nhigh = 1.0\nsource = 'x'",
     "params.z0: empty range: low = 1.0 must be < high = 1.0"),
    ("[params.z0]\nkey = 'simulation.z0'\nkind = 'float'\nlow = 2.0\nhigh = 1.0\nsource = 'x'",
     "params.z0: empty range"),
    ("[params.z0]\nkey = 'simulation.z0'\nkind = 'float'\nlow = 'a'\nhigh = 1.0\nsource = 'x'",
     "params.z0: low must be a finite number, found 'a'"),
    ("[params.n]\nkey = 'noise.seed'\nkind = 'int'\nlow = 0.5\nhigh = 3\nsource = 'x'",
     "params.n: low must be an integer, found 0.5"),
    ("[params.z0]\nkey = 'simulation.z0'\nkind = 'log-float'\nlow = 0.0\nhigh = 1.0\nsource = 'x'",
     "params.z0: a log-float range needs low > 0"),
    ("[params.z0]\nkey = 'simulation.z0'\nkind = 'float'\nlow = 0.1\nhigh = 1.0\nsource = 'x'\nstep = 2",
     "params.z0: unknown key 'step' for kind float"),
    ("[params.z0]\nkey = 'simulation.z0'\nkind = 'uniform'\nlow = 0.1\nhigh = 1.0\nsource = 'x'",
     "params.z0: kind = 'uniform'; valid: ['float', 'log-float', 'int', 'categorical']"),
    ("[params.z0]\nkey = 'simulation.z0'\nkind = 'float'\nlow = 0.1\nhigh = 1.0",
     "params.z0: source must be a non-empty string"),
    ("[params.E9]\nkey = 'variants.E9'\nkind = 'categorical'\nchoices = []\nsource = 'x'",
     "params.E9: choices must be a list of at least two values"),
    ("[params.dt]\nkey = 'simulation.dt'\nkind = 'categorical'\nchoices = [1e-3, 1e-4]\nsource = 'x'\n"
     "also = { 'simulation.decimation' = [1] }", "params.dt: also.simulation.decimation must list one value per"),
    ("[params.x]\nkey = 'simulation.zz'\nkind = 'float'\nlow = 0.1\nhigh = 1.0\nsource = 'x'",
     "params.x = 0.1: "),
    ("[params.x]\nkey = 'nosuch.key'\nkind = 'float'\nlow = 0.1\nhigh = 1.0\nsource = 'x'", "params.x = 0.1: "),
    ("[params.z0]\nkey = 'simulation.z0'\nkind = 'float'\nlow = -1.0\nhigh = 1.0\nsource = 'x'",
     "params.z0 = -1.0: "),
    ("[params.E9]\nkey = 'variants.E9'\nkind = 'categorical'\nchoices = ['reference', 'typo']\nsource = 'x'",
     "params.E9 = 'typo': "),
    ("[params.q]\nkey = 'simulation.qh0[5]'\nkind = 'float'\nlow = 0.0\nhigh = 1.0\nsource = 'x'",
     "params.q: key 'simulation.qh0[5]': simulation.qh0 is not a list with an element 5"),
    ("[params.a]\nkey = 'simulation.z0'\nkind = 'float'\nlow = 0.1\nhigh = 1.0\nsource = 'x'\n"
     "[params.b]\nkey = 'simulation.z0'\nkind = 'float'\nlow = 0.1\nhigh = 1.0\nsource = 'x'",
     "params.b: key 'simulation.z0' is already set by params.a"),
    ("colour = 'red'\n" + GOOD, "unknown key 'colour'; valid:"),
    ("fixed = ['simulation.T=-1']\n" + GOOD, "fixed: "),
    ("description = 'empty'", "no [params.NAME] tables"),
    ("[params\n", "not valid TOML"),
])  # fmt: skip
def test_bad_space_files_are_one_line_errors_naming_file_and_parameter(base, tmp_path, text, fragment):
    path, msg = _refusal(base, tmp_path, text, fragment)
    assert str(path) in msg


def _refusal(base, tmp_path, text: str, fragment: str):
    """The space file ``text`` is refused with a one-line StudyError holding ``fragment``: (its path, the message)."""
    path = _write(tmp_path, text)
    with pytest.raises(StudyError) as err:
        space.load(path, base)
    msg = str(err.value)
    assert fragment in msg and "\n" not in msg, msg
    return path, msg


def test_an_unknown_config_key_names_the_valid_ones(base, tmp_path):
    path = _write(tmp_path, "[params.x]\nkey = 'simulation.zz'\nkind = 'float'\nlow = 0.1\nhigh = 1.0\nsource = 'x'")
    with pytest.raises(StudyError, match=re.escape("zz")) as err:
        space.load(path, base)
    assert "z0" in str(err.value)  # the valid keys are listed


def test_toml_values_read_back_through_set():
    from study.common.io import parse_value

    for v in (1e-5, 0.1, 3, True, False, "literal", [0.0, 1.5, -2.0], 2.0):
        assert parse_value(space.toml_value(v)) == v


def test_the_reference_point_is_the_base_configuration_where_the_space_holds_it():
    s = space.load()
    ref = s.reference(config.load())
    assert ref["T"] == 50.0 and ref["dt"] == 1e-4 and ref["z0"] == 1.0 and ref["qh3_0"] == 0.0
    assert ref["a2"] == 0.75 and ref["sigma"] == 0.02  # from the gain set (E9, E7)
    assert ref["noise_sigma"] == 0.0 and ref["E9"] == "reference" and ref["saturate"] is False
    assert "lam13" not in ref  # None in the gain set (E8: equal to lambda11), left to the sampler
    # a base whose decimation does not match dt's coupled choice is not the dt choice's point
    assert "dt" not in s.reference(config.load(sets=["simulation.decimation=5"]))


@pytest.mark.parametrize(("text", "fragment"), [
    ("params = { z0 = 3 }", "params.z0: expected a table [params.z0], found int"),
    ("[params.z0]\nkey = 'simulation.z0'\nlow = 0.1\nhigh = 1.0\nsource = 'x'", "params.z0: kind = None; valid: "),
    ("[params.z0]\nkey = 'z0'\nkind = 'float'\nlow = 0.1\nhigh = 1.0\nsource = 'x'",
     "params.z0: key 'z0' must be section.key of the simulation config"),
    ("[params.z0]\nkey = 'simulation.z0'\nkind = 'float'\nlow = 0.1\nhigh = 1.0\nsource = 'x'\nexact = [1e300]",
     "params.z0: exact = 1e+300 must be <= 1e+12"),
    ("[params.n]\nkey = 'noise.seed'\nkind = 'int'\nlow = 0\nhigh = 3\nsource = 'x'\nexact = [1.5]",
     "params.n: exact must be a list of finite integers, found 1.5"),
    ("[params.z0]\nkey = 'simulation.z0'\nkind = 'float'\nlow = 0.1\nhigh = 1.0\nsource = 'x'\nplausible = [0.0, 0.5]",
     "params.z0: plausible must be [lo, hi] with low <= lo <= hi <= high"),
    ("[params.E9]\nkey = 'variants.E9'\nkind = 'categorical'\nchoices = ['reference', 'literal']\nsource = 'x'\n"
     "plausible = ['typo']", "params.E9: plausible value 'typo' is not among the choices"),
    ("[params.E9]\nkey = 'variants.E9'\nkind = 'categorical'\nchoices = ['reference', 'reference']\nsource = 'x'",
     "params.E9: choices must be distinct scalars"),
    ("[params.z0]\nkey = 'simulation.z0'\nkind = 'float'\nlow = 0.1\nhigh = 1.0\nsource = 'x'\n"
     "[physics]\np_max_Pa = -1.0", "physics.p_max_Pa = -1.0 must be > 0 Pa gauge"),
    ("schema_version = 2", "schema_version = 2 must be one of [1] (this version reads 1)"),
])  # fmt: skip
def test_the_schema_models_word_each_refusal_in_one_line(base, tmp_path, text, fragment):
    """The file's schema (study.settings.explain) refuses what the file alone decides, before the config is asked."""
    path, msg = _refusal(base, tmp_path, text, fragment)
    assert msg.startswith(f"{path}")


def test_an_unknown_key_lists_the_kinds_keys_kind_first(base, tmp_path):
    path = _write(tmp_path, GOOD + "step = 2\n")
    with pytest.raises(StudyError) as err:
        space.load(path, base)
    assert str(err.value).endswith("unknown key 'step' for kind log-float; valid: ['kind', 'key', 'source', "
                                   "'plausible', 'low', 'high', 'exact']")


def test_physics_keys_left_out_take_the_bounds_defaults(base, tmp_path):
    from study.explain.physics import DEFAULT_MAX_ABS_Q_RAD

    s = space.load(_write(tmp_path, GOOD + "[physics]\np_max_Pa = 2.0e5\nsource = 'a rig'\n"), base)
    assert s.physics.p_max_Pa == 2.0e5 and s.physics.max_abs_q_rad == DEFAULT_MAX_ABS_Q_RAD
    assert s.physics.source == "a rig"
    # an int low of a float kind reads as a float, an int kind's values stay integers; a scalar exact is a list
    s = space.load(_write(tmp_path, "[params.z0]\nkey = 'simulation.z0'\nkind = 'float'\nlow = 1\nhigh = 2\n"
                                    "exact = 1\nsource = 'x'\n[params.n]\nkey = 'noise.seed'\nkind = 'int'\n"
                                    "low = 0\nhigh = 3\nexact = [1]\nsource = 'x'\n"), base)
    assert (s["z0"].low, s["z0"].exact) == (1.0, (1.0,)) and isinstance(s["z0"].low, float)
    assert (s["n"].low, s["n"].exact) == (0, (1,)) and isinstance(s["n"].exact[0], int)


def test_the_settings_command_shows_the_space_with_its_docs(capsys):
    import json

    from study.__main__ import main
    from study.settings.engine import json_schema
    from study.settings.explain import SpaceFile

    assert main(["settings", "--pipeline", "explain", "--json", "--set", "params.z0.high=15.0"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["params"]["z0"]["high"] == 15.0 and out["params"]["E9"]["kind"] == "categorical"
    assert main(["settings", "--pipeline", "explain"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "[params.z0]" in lines
    low = next(ln for ln in lines[lines.index("[params.z0]"):] if ln.startswith("low "))
    assert "lower end of the range" in low
    assert main(["settings", "--pipeline", "explain", "--set", "params.z0.low=-1"]) == 2
    assert "params.z0: a log-float range needs low > 0" in capsys.readouterr().err
    schema = json_schema(SpaceFile)
    for name, d in schema["$defs"].items():  # every key of every table documented
        assert d.get("description"), name
        for key, prop in d.get("properties", {}).items():
            assert prop.get("description") or "$ref" in prop, f"{name}.{key}"
