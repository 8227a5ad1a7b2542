"""A researcher's own observer, law and scheme, added by a plugin module without editing the package:
examples/leso_exponential.py (a linear extended state observer and the exponential reaching law on the
LSM surface, scheme ``leso-lsm-exp``).

The plugin runs in a subprocess: its parts change the registry, and with it the compiled loop kernels, which
the rest of the suite (in this process) compiles for the paper's registry.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import softsmc
from softsmc import parts
from softsmc.registration import load_plugin

ROOT = Path(__file__).resolve().parents[2]
PLUGIN = ROOT / "examples" / "leso_exponential.py"

SCRIPT = textwrap.dedent(
    """
    import json, math, sys
    import numpy as np
    sys.path.insert(0, sys.argv[2])
    import softsmc
    from softsmc import SimConfig, simulate, parts, lanes
    from softsmc.batch import Run, evaluate, evaluate_scalar, METRIC_NAMES
    softsmc.load_plugin(sys.argv[1])
    from benchmarks import reference_loop
    out = {"generation": parts.frozen().generation}
    spec = softsmc.get_scheme("leso-lsm-exp")
    out["kind"] = spec.kind
    out["absent"] = list(spec.absent)
    out["codes"] = list(spec.codes)
    out["observer_width"] = [w for k, _, w in parts.frozen().code_fields if k == "observer"][0]
    # the scalar loop against the plugin's own plain-Python references
    cfg = SimConfig(T=0.5, decimation=1)
    res = simulate("leso-lsm-exp", config=cfg)
    data, stats = reference_loop.simulate_reference("leso-lsm-exp", config=cfg)
    keep = [i for i, n in enumerate(softsmc.core.SIGNALS) if n not in spec.absent]
    a, b = res.data[:, keep], data[:, keep]
    out["ref_err"] = float(np.nanmax(np.abs(a - b) / (1.0 + np.abs(a))))
    # the batched evaluator: the same bits as the scalar loop, on the specialised and the generic kernel
    runs = [Run("leso-lsm-exp", {"config": SimConfig(T=1.0 + 0.01 * i)}, noise_sigma=1e-4 * (i % 3), noise_seed=i)
            for i in range(9)] + [Run("proposed", {"config": SimConfig(T=1.0)})]
    out["key"] = lanes.structure_key(softsmc.batch.prepare(runs[0]).params)
    batched = evaluate(runs)
    generic = evaluate(runs, specialise=False)
    scalar = [evaluate_scalar(r) for r in runs]
    same = True
    for i, row in enumerate(scalar):
        for m in METRIC_NAMES:
            x, y, z = batched[m][i], generic[m][i], row[m]
            if not ((math.isnan(x) and math.isnan(y) and math.isnan(z)) or (x == y and (x == z or m.startswith("rmse")
                    and abs(x - z) <= 1e-12 * abs(z)))):
                same = False
                out.setdefault("differs", []).append([i, m, x, y, z])
    out["same"] = same
    out["status"] = list(batched["status"])
    # the 50 s reference run (A4), the number the issue's scratch copy reported (0.211 deg)
    full = simulate("leso-lsm-exp")
    e = full["q"] - full["qd"]
    out["rmse_deg_50s"] = math.degrees(float(np.sqrt(np.mean(e * e))))
    out["diverged_50s"] = full.diverged
    print(json.dumps(out))
    """
)


@pytest.fixture(scope="module")
def plugin_run():
    env = {**os.environ}
    env.pop("SOFTSMC_PLUGINS", None)
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(PLUGIN), str(ROOT)], capture_output=True, text=True,
                          env=env, timeout=900, cwd=ROOT)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_the_plugin_scheme_is_an_extension_made_of_new_parts(plugin_run):
    r = plugin_run
    assert r["kind"] == "extension"
    assert r["generation"] == 0  # registered before the core was first built: compiled once
    assert set(r["absent"]) == {"eta", "sbar", "singular_term", "z", "xi", "k_p1", "k_p2"}
    assert r["codes"][0] == 2 and r["observer_width"] == 2  # a third observer: two bits, not key 0
    assert r["key"] & 1  # a specialised kernel


def test_the_plugin_scheme_agrees_with_its_python_reference(plugin_run):
    from tests.tolerances import JIT_RTOL

    assert plugin_run["ref_err"] <= JIT_RTOL


def test_the_batched_evaluator_gives_the_scalar_loops_numbers(plugin_run):
    assert plugin_run["same"], plugin_run.get("differs")
    assert plugin_run["status"] == ["completed"] * 10


def test_the_plugin_scheme_tracks_over_the_reference_run(plugin_run):
    assert not plugin_run["diverged_50s"]
    assert plugin_run["rmse_deg_50s"] < 1.0  # degrees; the value is reported in docs/architecture.md


def test_plugin_errors_are_one_line_naming_the_file(tmp_path):
    with pytest.raises(ValueError, match=r"^plugin .*nope.py: no such file$"):
        load_plugin(tmp_path / "nope.py")
    bad = tmp_path / "bad.py"
    bad.write_text("x = 1\nraise RuntimeError('my mistake')\n")
    with pytest.raises(ValueError, match=r"^plugin .*bad.py \(line 2\): RuntimeError: my mistake$"):
        load_plugin(bad)
    dup = tmp_path / "dup.py"
    dup.write_text("import softsmc\nsoftsmc.register_scheme(softsmc.get_scheme('proposed'))\n")
    with pytest.raises(ValueError, match=r"dup.py \(line 2\): ValueError: scheme 'proposed' is already registered"):
        load_plugin(dup)
    assert "proposed" in softsmc.SCHEMES and parts.OBSERVERS.keys() >= {"hosm", "sto"}


def test_register_refuses_what_is_not_a_part_or_a_bad_kernel():
    with pytest.raises(TypeError, match="cannot register int"):
        softsmc.register(3)
    hosm = parts.OBSERVERS["hosm"]
    with pytest.raises(ValueError, match="observer 'hosm' is already registered"):
        softsmc.register_observer(hosm)
    bad = parts.Law("two-args", "x", softsmc.params.AdaptiveSTC, lambda a, b: 0.0, lambda a, b: 0.0)
    with pytest.raises(TypeError, match="takes 2 arguments, the law signature has 6"):
        softsmc.register_law(bad)
    assert "two-args" not in parts.LAWS
    with pytest.raises(ValueError, match="exponent 'q' is neither a field of AdaptiveSTC nor a switch"):
        softsmc.register_law(parts.Law("bad-exp", "x", softsmc.params.AdaptiveSTC, parts.LAWS["stc"].kernel,
                                       parts.LAWS["stc"].reference, exponents=("q",)))
    assert not math.isnan(0.0)


REFREEZE = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    import softsmc
    from softsmc import SimConfig, simulate, parts
    from softsmc.batch import Run, evaluate, evaluate_scalar
    a = simulate("proposed", config=SimConfig(T=0.5))  # the core built for the paper's registry
    g0 = parts.frozen().generation
    softsmc.load_plugin(sys.argv[1])  # parts registered after: the record, dispatch and loop kernels again
    b = simulate("proposed", config=SimConfig(T=0.5))
    runs = [Run("leso-lsm-exp", {"config": SimConfig(T=0.5)}) for _ in range(9)]
    batched = evaluate(runs)["rmse_angle_deg"].tolist()
    scalar = [evaluate_scalar(r)["rmse_angle_deg"] for r in runs]
    print(json.dumps({"g0": g0, "g1": parts.frozen().generation, "same": bool(np.array_equal(a.data, b.data)),
                      "batched": batched, "scalar": scalar}))
    """
)


def test_parts_registered_after_the_core_was_built_rebuild_it():
    """In one process: the paper's schemes keep their bits, the new scheme runs in both loops."""
    env = {k: v for k, v in os.environ.items() if k != "SOFTSMC_PLUGINS"}
    proc = subprocess.run([sys.executable, "-c", REFREEZE, str(PLUGIN)], capture_output=True, text=True, env=env,
                          timeout=900, cwd=ROOT)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    assert r["g0"] == 0 and r["g1"] > 0 and r["same"]
    assert r["batched"] == pytest.approx(r["scalar"], rel=1e-12) and all(math.isfinite(x) for x in r["batched"])
