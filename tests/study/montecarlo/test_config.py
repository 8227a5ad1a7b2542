"""``montecarlo.toml`` and its schema (:mod:`study.settings.montecarlo`): defaults stated once, file-first errors."""

from __future__ import annotations

import tomllib

import pytest

import softsmc
from softsmc import ERRATA, Limits, SimConfig, Variants
from study import montecarlo as mc
from study.common.io import StudyError
from study.montecarlo import draws
from study.settings.montecarlo import MonteCarloSettings
from study.settings.simulation import Metrics
from tests.configfiles import commented_defaults

#: data/configs/montecarlo.toml before the schema port: every value stated; it must load to the same sweep
OLD_FILE = """
schema_version = 1
[simulation]
T = 50.0
dt = 1.0e-4
decimation = 100
z0 = 1.0
[gains]
set = "simulation"
[trajectory]
name = "simulation"
[schemes]
run = ["sto-lsm", "hosm-lsm", "hosm-nftsm", "hosm-ftsm", "proposed"]
[variants]
[metrics]
reaching_tol = 0.05
reaching = "relative"
angle_rmse = "true"
velocity_rmse = "true"
divergence = "bound"
[limits]
q_bound = 4.5
qdot_bound = 1.0e4
[draw.disturbance]
amplitude = [0.5, 2.0]
frequency = [0.2, 3.0]
phase = [0.0, 6.283185307179586]
bias = [-0.5, 0.5]
step_probability = 0.5
step = [-1.0, 1.0]
step_time = [5.0, 45.0]
[draw.mismatch]
m = 0.2
L = 0.2
kp = 0.2
[draw.noise]
sigma = [0.0, 1.0e-3]
[draw.initial]
q0 = [-0.1, 0.3]
[run]
chunk = 0
"""


def _commented_defaults() -> dict[tuple[str, str], object]:
    """``(section, key) -> value`` of every ``# key = value`` line of the reference file."""
    return commented_defaults(mc.default_config_path())


def _tables(d: dict, prefix: str = ""):
    """``(dotted section, key, value)`` of every leaf of a nested settings dump."""
    for key, value in d.items():
        if isinstance(value, dict):
            yield from _tables(value, f"{prefix}{key}.")
        else:
            yield prefix.rstrip("."), key, value


def test_reference_file_documents_every_key_with_its_default():
    shown = _commented_defaults()
    leaves = [(s, k, v) for s, k, v in _tables(MonteCarloSettings().model_dump(mode="json")) if s]
    assert len(leaves) == 38  # every key of the schema (a section added without a line here fails)
    for section, key, value in leaves:
        assert (section, key) in shown, f"[{section}] {key} not documented"
        assert shown[section, key] == value, (section, key, shown[section, key], value)
    assert set(shown) == {(s, k) for s, k, _ in leaves}  # no line for a key the schema does not have


def test_reference_file_states_no_default_twice():
    """Only comments: every value in force is the schema's (or the library's) default."""
    with open(mc.default_config_path(), "rb") as fh:
        doc = tomllib.load(fh)
    assert [leaf for leaf in _tables(doc)] == [("", "schema_version", 1)], doc


def test_defaults_come_from_the_library_and_the_simulation_schema():
    s = MonteCarloSettings()
    assert (s.simulation.T, s.simulation.dt, s.simulation.z0) == (SimConfig().T, SimConfig().dt, SimConfig().z0)
    assert s.simulation.decimation == 100 != SimConfig().decimation  # the sweep's own: 100 Hz output
    assert (s.limits.q_bound, s.limits.qdot_bound) == (Limits().q_bound, Limits().qdot_bound)
    assert s.metrics == Metrics()
    assert tuple(s.schemes.run) == softsmc.SCHEME_NAMES
    assert Variants(**s.variants.model_dump()) == Variants()
    assert set(MonteCarloSettings.model_fields["variants"].annotation.model_fields) == set(ERRATA)


def test_the_old_file_and_an_empty_file_load_to_the_reference_sweep(tmp_path):
    old, empty = tmp_path / "old.toml", tmp_path / "empty.toml"
    old.write_text(OLD_FILE)
    empty.write_text("")
    ref = mc.load_config()
    assert mc.load_config(old) == ref == mc.load_config(empty)
    assert ref.variants == Variants().as_dict()  # the readings in force, recorded in the parquet metadata
    assert ref.amplitude == (0.5, 2.0) and isinstance(ref.amplitude, tuple)


def test_set_values_reach_the_config():
    cfg = mc.load_config(overrides=["simulation.T=2", "draw.noise.sigma=[0, 0]", "variants.E7=literal",
                                    'schemes.run=["proposed", "sto-lsm"]', "run.chunk=3", "draw.mismatch.L=0.5"])
    assert cfg.T == 2.0 and isinstance(cfg.T, float)
    assert cfg.noise_sigma == (0.0, 0.0) and cfg.variants["E7"] == "literal" and cfg.variants["E1"] == "reference"
    assert cfg.schemes == ("proposed", "sto-lsm") and cfg.chunk == 3 and cfg.mismatch_L == 0.5


def test_metric_readings_reach_the_sweep_and_its_runs():
    """[metrics] of the sweep is the simulation schema's: the readings (A6, A9, A10) reach every draw's Run, the
    divergence reading (A11) its limits; a [limits] bound together with another A11 reading is refused."""
    import math

    from softsmc.plant import Q_SINGULAR

    ref = mc.load_config()
    assert (ref.reaching, ref.angle_rmse, ref.velocity_rmse, ref.divergence) == ("relative", "true", "true", "bound")
    assert (ref.q_bound, ref.qdot_bound) == (Limits().q_bound, Limits().qdot_bound)
    cfg = mc.load_config(overrides=["metrics.reaching=zero-crossing", "metrics.angle_rmse=measured",
                                    "metrics.velocity_rmse=observer", "metrics.divergence=inertia"])
    assert (cfg.q_bound, cfg.qdot_bound) == (Q_SINGULAR, math.inf)
    run = draws.draw_runs(mc.make_draws(0, 1, cfg)[0], cfg)[0]
    assert (run.reaching, run.angle_rmse, run.velocity_rmse) == ("zero-crossing", "measured", "observer")
    assert run.kwargs["limits"] == Limits(q_bound=Q_SINGULAR, qdot_bound=math.inf)
    with pytest.raises(StudyError, match=r"^--set limits.q_bound=4: limits.q_bound is set, but metrics.divergence = "
                                         r"'never' \(A11\)"):
        mc.load_config(overrides=["metrics.divergence=never", "limits.q_bound=4"])


@pytest.mark.parametrize("assignment, table", [
    ("simulation.q0=0.1", "[simulation]: unknown key 'q0'; valid: T, dt, decimation, z0"),  # drawn: [draw.initial]
    ("gains.proposed.sigma=0.1", "[gains]: unknown table 'proposed'; valid: set"),  # no per-scheme gains in a sweep
    ("variants.proposed.E1=literal", "[variants]: unknown table 'proposed'; valid: E1, E2"),
    ("draw.initial.qdot0=1", "[draw.initial]: unknown key 'qdot0'; valid: q0"),
    ("draw.plant.m=1", "[draw]: unknown table 'plant'; valid: disturbance, mismatch, noise, initial"),
    ("limits.p_max=1", "[limits]: unknown key 'p_max'; valid: q_bound, qdot_bound"),  # A4: no saturation
    ("output.x=1", ": unknown table 'output'; valid: schema_version, simulation, gains"),
])  # fmt: skip
def test_keys_the_sweep_would_ignore_are_refused_with_the_valid_ones(assignment, table):
    with pytest.raises(StudyError) as exc:
        mc.load_config(overrides=[assignment])
    assert str(exc.value).startswith(f"--set {assignment}") and table in str(exc.value), str(exc.value)


def test_a_bad_value_in_a_file_names_the_file_even_with_sets(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[draw.noise]\nsigma = [1e-3, 0.0]\n")
    with pytest.raises(StudyError) as exc:
        mc.load_config(path, ["simulation.T=2"])
    assert str(exc.value).startswith(f"{path}: draw.noise.sigma = [0.001, 0.0] must be a range"), str(exc.value)
    path.write_text("[draw.mismatch]\nmass = 0.1\n")
    with pytest.raises(StudyError) as exc:
        mc.load_config(path)
    assert str(exc.value) == f"{path} [draw.mismatch]: unknown key 'mass'; valid: m, L, kp"


def test_a_bound_across_keys_broken_by_a_set_names_the_file_with_the_sets():
    path = mc.default_config_path()
    with pytest.raises(StudyError) as exc:
        mc.load_config(overrides=["simulation.T=1e-5"])
    assert str(exc.value).startswith(f"{path} with --set simulation.T=1e-5: simulation.dt = 0.0001 must be <= T")
    with pytest.raises(StudyError) as exc:
        mc.load_config(overrides=["simulation.T=1", "simulation.decimation=1000"])
    assert str(exc.value).startswith(f"{path} with --set simulation.T=1, simulation.decimation=1000: [simulation] "
                                     "T = 1 s, dt = 0.0001 s, decimation = 1000 record 10 sample(s) per run")


def test_every_range_has_a_unit_and_every_field_a_doc():
    for section in ("disturbance", "noise", "initial"):
        model = MonteCarloSettings.model_fields["draw"].annotation.model_fields[section].annotation
        for name, info in model.model_fields.items():
            assert info.description, f"draw.{section}.{name}"
            if name != "step_probability":  # a probability has no unit
                assert info.json_schema_extra["unit"], f"draw.{section}.{name} has no unit"
