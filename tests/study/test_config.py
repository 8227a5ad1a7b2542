"""The study configuration: the reference file, validation, overrides, resolution."""

from __future__ import annotations

import json
import math
import re
import tomllib

import pytest

import softsmc
from softsmc import ERRATA, Variants
from study.common.io import StudyError
from study.settings.simulation import StudySettings
from study.simulation import config
from tests.configfiles import commented_defaults

#: data/configs/simulation.toml as it was before the settings layer: every value stated
#: (a2, sigma and L duplicated from gains.toml); it must still load to the same study
OLD_FILE = """
schema_version = 1
[simulation]
T = 50.0
dt = 1.0e-4
decimation = 10
q0 = 0.0
qdot0 = 0.0
qh0 = [0.0, 0.0, 0.0]
z0 = 1.0
xi0 = 0.0
[gains]
set = "simulation"
[gains.hosm-ftsm]
a2 = 0.75
[gains.proposed]
sigma = 0.02
[trajectory]
name = "simulation"
[disturbance]
channel = "acceleration"
amplitude = 1.0
frequency = 1.0
phase = 0.0
bias = 0.0
step = 0.0
step_time = 0.0
[plant]
L = 0.1
stiffness = 0.0
damping = 0.0
full_gravity = false
[limits]
saturate = false
p_min = 0.0
p_max = 3.0e5
q_bound = 4.5
qdot_bound = 1.0e4
[variants]
E1 = "reference"
E2 = "reference"
E3 = "reference"
E4 = "reference"
E5 = "reference"
E6 = "reference"
E7 = "reference"
E9 = "reference"
E10 = "reference"
E11 = "reference"
N1 = "reference"
[metrics]
reaching_tol = 0.05
reaching = "relative"
angle_rmse = "true"
velocity_rmse = "true"
divergence = "bound"
[refinement]
dts = [1.0e-3, 1.0e-4, 1.0e-5]
T = 10.0
jump_quantile = 0.999
continuity_slope = 0.5
singularity_slope = -0.1
singular_base = 1.0e-6
[schemes]
run = ["sto-lsm", "hosm-lsm", "hosm-nftsm", "hosm-ftsm", "proposed"]
[output]
figure_width_px = 1600
figure_height_px = 1000
figure_dpi = 100
figure_stride = 5
recording = true
errata_effects = true
[execution]
workers = 0
"""


def _file():
    with open(config.DEFAULT_CONFIG, "rb") as fh:
        return tomllib.load(fh)


def _commented_defaults() -> dict[tuple[str, str], object]:
    """``(section, key) -> value`` of every ``# key = value`` line of the reference file."""
    return commented_defaults(config.DEFAULT_CONFIG)


def test_reference_file_documents_every_key_with_its_default():
    """Every key of the schema appears in the file as "# key = value" equal to the schema's default."""
    shown = _commented_defaults()
    defaults = StudySettings().model_dump(mode="json", by_alias=True)
    for section in StudySettings.model_fields:
        if section == "schema_version":
            continue
        for key, value in defaults[section].items():
            if section == "plant" and key in ("m", "L", "kp", "g"):  # the gain set's values (A2: L)
                continue
            if section in config.PER_SCHEME and key in softsmc.SCHEMES:  # optional per-scheme tables
                continue
            assert (section, key) in shown, f"[{section}] {key} not documented"
            assert shown[section, key] == value, (section, key, shown[section, key], value)


def test_reference_file_states_no_default_twice():
    """Only comments: every value in force is the schema's (or the library's) default."""
    doc = _file()
    assert {k: v for k, v in doc.items() if v} == {"schema_version": 1}, doc
    assert "dt" not in doc["simulation"] and "L" not in doc["plant"]
    assert "hosm-ftsm" not in doc["gains"] and "proposed" not in doc["gains"]  # a2 and sigma live in gains.toml


def test_reference_file_names_every_assumption_and_erratum():
    from softsmc.readings import READINGS

    text = config.DEFAULT_CONFIG.read_text()
    for aid in [f"A{i}" for i in range(1, 9)] + list(READINGS) + list(ERRATA):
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
    assert cfg["plant"]["L"] == softsmc.load_gain_set("simulation").plant.L  # the report's A2 line reads it here


def test_an_empty_file_is_the_reference_study(tmp_path):
    path = tmp_path / "empty.toml"
    path.write_text("")
    empty, ref = config.load(path), config.load()
    assert empty.data == ref.data
    for s in softsmc.SCHEMES:
        assert empty.simulate_kwargs(s) == ref.simulate_kwargs(s)


def test_the_old_file_still_loads_to_the_same_study(tmp_path):
    path = tmp_path / "old.toml"
    path.write_text(OLD_FILE)
    old, ref = config.load(path), config.load()
    for s in softsmc.SCHEMES:
        assert old.simulate_kwargs(s) == ref.simulate_kwargs(s), s
    assert {k: v for k, v in old.data.items() if k != "gains"} == {k: v for k, v in ref.data.items() if k != "gains"}


def test_gains_toml_is_the_one_source_of_a2_and_sigma():
    gs = softsmc.load_gain_set("simulation")
    cfg = config.load()
    assert cfg.gains("hosm-ftsm").surface.a2 == gs["hosm-ftsm"].surface.a2 == 0.75
    assert cfg.gains("proposed").surface.sigma == gs["proposed"].surface.sigma == 0.02


@pytest.mark.parametrize("assignment, fragment", [
    ("simulation.dtt=1", "[simulation]: unknown key 'dtt'; valid: T, dt, decimation"),
    ("simulations.dt=1", "unknown table 'simulations'; valid: schema_version, simulation, gains"),
    ("variants.E8=literal", "[variants]: unknown key 'E8'; valid: E1, E2"),
    ("gains.proposed.sigmaa=0.1", "[gains.proposed]: unknown key 'sigmaa'; valid: k11"),
    ("variants.hosm-ftsmm.E9=literal", "[variants]: unknown table 'hosm-ftsmm'; valid: E1"),
])  # fmt: skip
def test_unknown_keys_list_the_valid_ones(assignment, fragment):
    with pytest.raises(StudyError, match=re.escape(fragment)) as exc:
        config.load(sets=[assignment])
    assert str(exc.value).startswith(f"--set {assignment}")


def test_unknown_key_in_a_file_names_the_file_and_the_valid_ones(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[metrics]\nreaching_tolerance = 0.1\n")
    with pytest.raises(StudyError) as exc:
        config.load(path)
    assert str(exc.value) == (f"{path} [metrics]: unknown key 'reaching_tolerance'; valid: reaching_tol, "
                              "reaching, angle_rmse, velocity_rmse, divergence")


@pytest.mark.parametrize("assignment, fragment", [
    ("simulation.dt=-1", "simulation.dt = -1.0 must be > 0 s (explicit-Euler step (s)"),
    ("simulation.dt=0", "simulation.dt = 0.0 must be > 0 s"),
    ("simulation.decimation=1.5", "simulation.decimation must be an integer, got 1.5"),
    ("simulation.dt=100", "simulation.dt = 100.0 must be <= T = 50.0 s"),
    ("simulation.qh0=[0, 0]", "simulation.qh0 = [0, 0] must hold 3 values"),
    ("variants.E7=bogus", "variants.E7 = 'bogus' must be one of ['reference', 'literal']"),
    ("disturbance.channel=force", "must be one of ['acceleration', 'torque']"),
    ("refinement.dts=[1e-3]", "refinement.dts = [0.001] must hold at least 2 values"),
    ("refinement.dts=[1e-3, 0]", "refinement.dts = 0 must be > 0 s"),
    ("refinement.jump_quantile=1.5", "refinement.jump_quantile = 1.5 must be in (0, 1]"),
    ("metrics.reaching_tol=0", "metrics.reaching_tol = 0.0 must be in (0, 1e+06]"),
    ("output.figure_dpi=0", "output.figure_dpi = 0 must be in [10, 1000] dpi"),
    ("gains.proposed.a=1.5", "gains.proposed.a = 1.5 violates 0.5 < a < 1.0 (exponent, 1/2 < a < 1)"),
    ("limits.q_bound=6", "limits.q_bound = 6.0 violates 0 < q_bound <= 5.01996"),
    ("plant.m=-1", "plant.m = -1.0 violates 0.0 < m (mass (kg))"),
    ("simulation.T=abc", "simulation.T must be a number, got 'abc'"),
    ("simulation.T=inf", "simulation.T must be a finite number, got inf"),
    ("output.recording=1", "output.recording must be true or false, got 1"),
])  # fmt: skip
def test_bad_values_name_the_set_the_key_the_bound_and_the_unit(assignment, fragment):
    with pytest.raises(StudyError) as exc:
        config.load(sets=[assignment])
    text = str(exc.value)
    assert text.startswith(f"--set {assignment}: ") and fragment in text and "\n" not in text, text


def test_a_bound_across_keys_broken_by_a_set_names_the_set():
    with pytest.raises(StudyError) as exc:
        config.load(sets=["simulation.T=1e-5"])
    assert str(exc.value).startswith(f"{config.DEFAULT_CONFIG} with --set simulation.T=1e-5: simulation.dt = "
                                     "0.0001 must be <= T = 1e-05 s")


def test_a_bad_value_in_a_file_names_the_file(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[simulation]\ndt = 0.0\n")
    with pytest.raises(StudyError, match=re.escape(f"{path}: simulation.dt = 0.0 must be > 0 s")):
        config.load(path, sets=["simulation.T=2"])


def test_unknown_scheme_lists_the_names():
    with pytest.raises(StudyError, match=re.escape(str(list(softsmc.SCHEME_NAMES)))) as exc:
        config.load(schemes=["proposed", "pid"])
    assert str(exc.value).startswith("--scheme proposed,pid: schemes.run names unknown scheme(s) ['pid']")


def test_set_values_are_toml_typed():
    cfg = config.load(sets=["simulation.T=2", "variants.E7=literal", 'schemes.run=["proposed", "sto-lsm"]',
                            "output.recording=false", "simulation.qh0=[0.1, 0, 0]", "output.ablations=false"])
    assert cfg["simulation"]["T"] == 2.0 and isinstance(cfg["simulation"]["T"], float)
    assert cfg.variants("proposed").E7 == "literal"
    assert cfg.schemes == ("proposed", "sto-lsm")
    assert cfg["output"]["recording"] is False and cfg["output"]["ablations"] is False
    assert cfg.sim_config().qh0 == (0.1, 0.0, 0.0)


def test_every_resolved_value_round_trips_through_set():
    """--set of every resolved value reproduces the configuration; a changed one changes only its key."""
    ref = config.load()
    sets = [f"{section}.{key}={json.dumps(value)}" for section, table in ref.data.items()
            for key, value in table.items() if not isinstance(value, dict)]
    assert config.load(sets=sets).data == ref.data
    alt = config.load(sets=sets + ["refinement.singular_base=2e-6"])
    assert alt["refinement"]["singular_base"] == 2e-6
    assert {k: v for k, v in alt.data.items() if k != "refinement"} == {
        k: v for k, v in ref.data.items() if k != "refinement"}


def test_per_scheme_overrides_touch_only_their_scheme():
    cfg = config.load(sets=["variants.hosm-ftsm.E9=literal", "gains.proposed.sigma=0.05"])
    assert cfg.variants("hosm-ftsm").E9 == "literal"
    assert cfg.variants("hosm-lsm").E9 == "reference"
    assert cfg.gains("proposed").surface.sigma == 0.05
    assert cfg.gains("hosm-ftsm") == softsmc.load_gain_set("simulation")["hosm-ftsm"]
    assert cfg["gains"]["proposed"] == {"sigma": 0.05} and "hosm-lsm" not in cfg["gains"]


def test_a_gain_override_of_a_scheme_not_run_is_still_checked():
    with pytest.raises(StudyError, match=re.escape("gains.hosm-nftsm.b3 = 2.5 violates 1.0 < b3 < 2.0")):
        config.load(sets=['schemes.run=["proposed"]', "gains.hosm-nftsm.b3=2.5"])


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
    cfg = config.load(sets=["simulation.T=3"])
    alt = cfg.with_(sets=["disturbance.channel=torque"])
    assert alt.disturbance().channel == "torque" and alt["simulation"]["T"] == 3.0
    assert cfg.disturbance().channel == "acceleration"
    assert '"channel": "torque"' in alt.to_json()
    # an error of the later override names it
    with pytest.raises(StudyError, match=re.escape("--set simulation.dt=0: simulation.dt = 0.0 must be > 0")):
        cfg.with_(sets=["simulation.dt=0"])


# ---------------------------------------------------------------- [noise]: measurement noise on q
def test_noise_is_off_in_the_reference_and_its_stream_is_the_batch_one():
    """sigma = 0 passes no noise (the reference study is unchanged); sigma > 0 passes
    softsmc.batch.noise_stream(sigma, seed, n_steps) of the run's own step count."""
    from softsmc.batch import noise_stream

    ref = config.load(sets=["simulation.T=0.5"])
    assert ref["noise"] == {"sigma": 0.0, "seed": 0}
    assert ref.simulate_kwargs("proposed")["noise"] is None
    cfg = ref.with_(sets=["noise.sigma=0.01", "noise.seed=7"])
    kw = cfg.simulate_kwargs("proposed")
    n = kw["config"].n_steps
    assert n == 5000 and kw["noise"].shape == (n,)
    assert (kw["noise"] == noise_stream(0.01, 7, n)).all()
    assert abs(kw["noise"].std() - 0.01) < 0.001  # 5000 draws: std error of the std 1e-4
    # the refinement runs draw a stream of their own length
    assert cfg.simulate_kwargs("proposed", T=0.1)["noise"].shape == (1000,)
    run = cfg.batch_run("proposed")
    assert (run.noise_sigma, run.noise_seed, run.reaching_tol) == (0.01, 7, 0.05) and "noise" not in run.kwargs


def test_noise_changes_the_measured_angle_only_when_on():
    cfg = config.load(sets=["simulation.T=0.3", 'schemes.run=["proposed"]'])
    a = softsmc.simulate("proposed", **cfg.simulate_kwargs("proposed"))
    b = softsmc.simulate("proposed", config=softsmc.SimConfig(T=0.3))  # the library's call without noise
    assert (a["q"] == b["q"]).all() and (a["p"] == b["p"]).all()  # sigma = 0 is bit-identical
    c = softsmc.simulate("proposed", **cfg.with_(sets=["noise.sigma=0.01"]).simulate_kwargs("proposed"))
    assert not (a["q"] == c["q"]).all()


@pytest.mark.parametrize(("assignment", "fragment"), [
    ("noise.sigma=-0.1", "noise.sigma = -0.1 must be in [0, 1] rad"),
    ("noise.seed=-1", "noise.seed = -1 must be in [0, 4294967295]"),
    ("noise.amplitude=1", "amplitude"),
])  # fmt: skip
def test_bad_noise_settings_name_the_key(assignment, fragment):
    with pytest.raises(StudyError, match=re.escape(fragment)):
        config.load(sets=[assignment])


# ---------------------------------------------------------------- [metrics]: the metric readings A6, A9, A10, A11
def test_metric_readings_by_variant_and_set_reach_the_batch_run():
    """--variant A9=measured is --set metrics.angle_rmse=measured; each reading reaches softsmc.batch.Run,
    the divergence reading the limits (the kernels' bounds); the reference readings are the defaults."""
    from softsmc.plant import Q_SINGULAR
    from softsmc.readings import READINGS

    ref = config.load()
    assert {r.key: ref["metrics"][r.key] for r in READINGS.values()} == {r.key: r.reference for r in READINGS.values()}
    run = ref.batch_run("proposed")
    assert (run.reaching, run.angle_rmse, run.velocity_rmse) == ("relative", "true", "true")
    assert run.kwargs["limits"] == softsmc.Limits()
    by_variant = ref.with_(variants=["A6=zero-crossing", "A9=measured", "A10=observer", "A11=inertia"])
    by_set = ref.with_(sets=["metrics.reaching=zero-crossing", "metrics.angle_rmse=measured",
                             "metrics.velocity_rmse=observer", "metrics.divergence=inertia"])
    assert by_variant.data == by_set.data
    run = by_variant.batch_run("hosm-ftsm")
    assert (run.reaching, run.angle_rmse, run.velocity_rmse) == ("zero-crossing", "measured", "observer")
    assert (run.kwargs["limits"].q_bound, run.kwargs["limits"].qdot_bound) == (Q_SINGULAR, math.inf)
    never = ref.with_(variants=["A11=never"])
    assert never.simulate_kwargs("proposed")["limits"] == softsmc.Limits(q_bound=math.inf, qdot_bound=math.inf)
    # the bounds that do not apply are None in the resolved configuration, which loads again as it is
    assert never["limits"]["q_bound"] is None and never["limits"]["qdot_bound"] is None
    assert config.load(sets=["metrics.divergence=never"]).data == never.data


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"variants": ["A9=noisy"]},
     "--variant A9=noisy: assumption A9 (angle RMSE (37), metrics.angle_rmse) has no reading 'noisy'; "
     "valid: ['true', 'measured']"),
    ({"variants": ["A12=x"]}, "ID=READING with ID in ['E1'"),
    ({"sets": ["metrics.velocity_rmse=qhat"]}, "--set metrics.velocity_rmse=qhat: metrics.velocity_rmse = 'qhat' "
                                              "must be one of ['true', 'observer']"),
    ({"sets": ["metrics.reaching_relative=false"]},
     '--set metrics.reaching_relative=false: metrics has no key reaching_relative any more: use metrics.reaching = '
     '"relative", "absolute" (was reaching_relative = false) or "zero-crossing" (A6)'),
    ({"sets": ["limits.q_bound=4", "metrics.divergence=never"]},
     "--set limits.q_bound=4: limits.q_bound is set, but metrics.divergence = 'never' (A11) replaces the divergence "
     'bounds; remove it or use metrics.divergence = "bound"'),
    ({"sets": ["limits.qdot_bound=100"], "variants": ["A11=inertia"]},
     "--set limits.qdot_bound=100: limits.qdot_bound is set, but metrics.divergence = 'inertia' (A11)"),
])  # fmt: skip
def test_bad_metric_readings_are_one_line_errors(kwargs, message):
    with pytest.raises(StudyError) as exc:
        config.load().with_(**kwargs)
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_an_old_reaching_relative_key_in_a_file_names_metrics_reaching(tmp_path):
    path = tmp_path / "old.toml"
    path.write_text("[metrics]\nreaching_relative = false\n")
    with pytest.raises(StudyError, match=re.escape(f"{path}: metrics has no key reaching_relative any more: use "
                                                   "metrics.reaching")):
        config.load(path)


def test_the_resolved_configuration_is_typed_and_its_dict_derived():
    """StudyConfig.settings is the typed, frozen resolution (issue 25 item 3); data is its plain-dict form."""
    import pydantic

    from study.settings.simulation import dump

    cfg = config.load(sets=["gains.proposed.sigma=0.05"], variants=["A11=never"])
    s = cfg.settings
    assert s.refinement.dts == [1.0e-3, 1.0e-4, 1.0e-5] and s.schemes.run == list(cfg.schemes)
    plant = softsmc.load_gain_set("simulation").plant
    assert (s.plant.m, s.plant.L) == (plant.m, plant.L)  # filled in from the gain set
    assert s.limits.q_bound is None and s.limits.qdot_bound is None  # the A11 reading "never" replaces them
    assert s.gains.proposed.sigma == 0.05
    assert cfg.data == dump(s) and cfg["limits"]["q_bound"] is None
    with pytest.raises(pydantic.ValidationError):
        s.noise.sigma = 1.0  # frozen


def test_a_batch_run_carries_typed_arguments():
    from softsmc.batch import Arguments, Run

    cfg = config.load()
    run = cfg.batch_run("proposed")
    assert isinstance(run.arguments, Arguments)
    assert run.arguments.config == cfg.sim_config() and run.arguments.variants == cfg.variants("proposed")
    assert Run("proposed", {"config": softsmc.SimConfig(T=1.0)}).arguments == Arguments(config=softsmc.SimConfig(T=1.0))
    assert run.kwargs == {**cfg.simulate_kwargs("proposed", with_noise=False), "model": None,
                          "strict_condition": False}
    with pytest.raises(TypeError, match=r"\['noise'\] are not arguments of softsmc.simulate\(\)"):
        Run("proposed", {"noise": None})
