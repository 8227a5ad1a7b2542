"""The batched evaluator (softsmc.batch.evaluate, softsmc.lanes.advance) against its definition,
evaluate_scalar (softsmc.simulate + softsmc.metrics), for every registered scheme, ablations included.

The lanes call the scalar loop's own kernels in the same order, so trajectories agree to the bit;
only the RMSE sums run sequentially instead of numpy's pairwise mean, hence ALGEBRA_REL ("a running
sum against its recomputation from the stored series") for the metrics and exact equality for the
divergence pattern, the times and the step counts.
"""

import math
import random

import numpy as np
import pandas as pd
import pytest

import softsmc
from softsmc import Disturbance, Limits, SimConfig
from softsmc.batch import COLUMNS, METRIC_NAMES, Run, evaluate, evaluate_scalar, noise_stream
from softsmc.plant import Q_SINGULAR
from softsmc.readings import divergence_limits
from tests.tolerances import ALGEBRA_REL

EXACT = ("diverged", "t_diverged", "steps", "min_inertia_kgm2", "max_abs_q_rad", "negative_inertia_s")
PHYSICS = ("peak_pressure_kPa", "min_inertia_kgm2", "max_abs_q_rad", "negative_inertia_s", "max_control_rate_Nm_s")


def _scalar(runs):
    return pd.DataFrame([evaluate_scalar(r) for r in runs], columns=list(COLUMNS))


def _assert_same(batched: pd.DataFrame, scalar: pd.DataFrame, runs) -> None:
    assert list(batched.columns) == list(COLUMNS)
    assert len(batched) == len(scalar) == len(runs)
    # how each run ended, a readable status: the same in both loops, and "completed" exactly when not diverged
    assert list(batched["status"]) == list(scalar["status"])
    assert ((batched["status"] == "completed") == (batched["diverged"] == 0.0)).all()
    for name in METRIC_NAMES:
        a, b = batched[name].to_numpy(), scalar[name].to_numpy()
        nan = np.isnan(b)
        bad = np.flatnonzero(np.isnan(a) != nan)
        assert bad.size == 0, f"{name}: NaN pattern differs at {[(runs[i].scheme, a[i], b[i]) for i in bad]}"
        if name in EXACT:
            np.testing.assert_array_equal(a[~nan], b[~nan], err_msg=name)
        else:
            np.testing.assert_allclose(a[~nan], b[~nan], rtol=ALGEBRA_REL, atol=0.0, err_msg=name)


PER_SCHEME = 9


def _mixed_runs(T: float = 0.6):
    """Per scheme: the reference, noise with another step and decimation, a huge disturbance
    (diverges), a tiny angle bound (diverges), an absolute reaching tolerance; the other metric
    readings on a noisy run (measured-angle RMSE A9, observer-velocity RMSE A10, zero crossing A6) and
    on a run that starts off the surface; the huge disturbance under the divergence readings A11
    "inertia" and "never" (it swings q past 4.5 rad)."""
    runs = []
    for s in softsmc.SCHEMES:
        readings = {"angle_rmse": "measured", "velocity_rmse": "observer", "reaching": "zero-crossing"}
        runs += [
            Run(s, {"config": SimConfig(T=T)}),
            Run(s, {"config": SimConfig(T=T * 0.8, dt=2e-4, decimation=3, q0=0.05)}, noise_sigma=1e-3,
                noise_seed=11),
            Run(s, {"config": SimConfig(T=T), "disturbance": Disturbance(amplitude=1e7)}),
            Run(s, {"config": SimConfig(T=T, decimation=7), "limits": Limits(q_bound=0.02)}, noise_sigma=1e-4,
                noise_seed=3),
            Run(s, {"config": SimConfig(T=T / 2, dt=5e-5, decimation=1)}, reaching_tol=0.5,
                reaching="absolute"),
            Run(s, {"config": SimConfig(T=T * 0.8, dt=2e-4, decimation=3, q0=0.05)}, noise_sigma=1e-3,
                noise_seed=11, **readings),
            Run(s, {"config": SimConfig(T=T, q0=0.2)}, reaching="zero-crossing"),
            Run(s, {"config": SimConfig(T=T), "disturbance": Disturbance(amplitude=1e7),
                    "limits": divergence_limits("inertia")}),
            Run(s, {"config": SimConfig(T=T), "disturbance": Disturbance(amplitude=1e5),
                    "limits": divergence_limits("never")}, noise_sigma=1e-4, noise_seed=5, **readings),
        ]  # fmt: skip
    return runs


@pytest.fixture(scope="module")
def mixed():
    runs = _mixed_runs()
    return runs, _scalar(runs)


def test_every_scheme_batched_equals_scalar(mixed):
    """All schemes (ablations included) in one call: grouping, divergence, noise, mixed dt/decimation."""
    runs, scalar = mixed
    assert {r.scheme for r in runs} == set(softsmc.SCHEMES)
    batched = evaluate(runs, lanes=3, block=1000)
    _assert_same(batched, scalar, runs)
    # both ways of diverging occur, each named: the finiteness test and the bound test
    assert {"completed", "non_finite", "out_of_bounds"} <= set(batched["status"])
    # the batch really mixes diverged and running lanes within one scheme
    div = batched["diverged"].to_numpy().reshape(len(softsmc.SCHEMES), PER_SCHEME)
    assert (div[:, 0] == 0).all() and (div[:, 2] == 1).all() and div[:, 3].sum() >= 5
    assert (div[:, 7] == 1).all() and (div[:, 8] == 1).all()
    assert np.isnan(batched.loc[batched.diverged == 1, "rmse_angle_deg"]).all()
    for name in PHYSICS:  # the physics columns describe every run, diverged or not
        assert batched[name].notna().all(), name
    assert np.isfinite(batched.loc[batched.diverged == 0, "rmse_angle_deg"]).all()
    assert (batched.loc[batched.diverged == 1, "t_diverged"] < 0.6).all()


def _specialised(monkeypatch, mixed, schemes):
    """The runs of ``schemes`` with every structure key specialised (however few runs share it)."""
    from softsmc import batch, lanes

    monkeypatch.setattr(batch, "SPECIALISE_MIN", 1)
    runs, scalar = mixed
    keep = [i for i, r in enumerate(runs) if r.scheme in schemes]
    sub = [runs[i] for i in keep]
    keys = {lanes.structure_key(batch.prepare(r).params) for r in sub}
    assert 0 not in keys and len(keys) == len(schemes)  # one specialisation per scheme, none generic
    _assert_same(evaluate(sub, lanes=4, block=1000), scalar.iloc[keep].reset_index(drop=True), sub)
    compiled = keys if lanes.JIT_DISABLED else {key for key, _ in _compiled_widths(lanes)}
    assert keys <= compiled


def test_specialised_kernels_equal_scalar(monkeypatch, mixed):
    """The kernel compiled for a structure key (codes and exponents as constants, vectorised) gives
    the scalar loop's numbers for each of the paper's five schemes, divergence and noise included."""
    _specialised(monkeypatch, mixed, softsmc.SCHEME_NAMES)


def _compiled_widths(lanes) -> set[tuple[int, int]]:
    return {(sig[0].literal_value, sig[1].literal_value) for sig in lanes._compiled}


@pytest.mark.parametrize("which", ["narrow", "wide"])
def test_specialise_false_gives_the_same_bits(which):
    """SPECIALISE_MIN runs of one structure key go to its narrow specialised kernel by default, WIDE_MIN
    runs to the wide one, and to the generic one with specialise=False: the same numbers to the bit."""
    from softsmc import batch, lanes

    n, width = (batch.SPECIALISE_MIN, lanes.NARROW) if which == "narrow" else (batch.WIDE_MIN, lanes.WIDTH)
    runs = [Run("hosm-lsm", {"config": SimConfig(T=0.3)}, noise_sigma=1e-4 * i, noise_seed=i) for i in range(n)]
    key = lanes.structure_key(batch.prepare(runs[0]).params)
    lanes._compiled.clear()
    a = evaluate(runs)
    assert lanes.JIT_DISABLED or _compiled_widths(lanes) == {(key, width)}  # it ran specialised, this wide
    b = evaluate(runs, specialise=False)
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    assert a["rmse_angle_deg"].nunique() == n  # the lanes differ


def test_a_group_ending_unevenly_finishes_on_the_tail_kernel_then_the_generic_one(monkeypatch):
    """Runs of one key with very different horizons: once fewer than TAIL_SHARE of the narrow kernel's
    lanes still run, the 2 to 4 of them go on on the tail kernel of the same key (lanes.TAIL lanes wide),
    and the last one on the generic kernel, with the same numbers to the bit and the scalar loop's numbers."""
    from softsmc import batch, lanes

    moved = []
    for name in ("_to_tail", "_to_generic"):
        real = getattr(batch._Group, name)
        monkeypatch.setattr(batch._Group, name, lambda self, running, real=real, name=name: (
            moved.append((name, len(running), self.F.shape[1])), real(self, running))[1])  # fmt: skip
    runs = [Run("proposed", {"config": SimConfig(T=0.02 if i < 11 else 0.2 + 0.05 * i)}, noise_sigma=1e-3,
                noise_seed=i % 3) for i in range(14)]  # fmt: skip
    a = evaluate(runs, block=200)
    # 3 of the 16 lanes ran on: to the tail kernel with those three; the last of them (T = 0.85 s) alone
    assert moved == [("_to_tail", 3, lanes.NARROW), ("_to_generic", 1, lanes.TAIL)]
    pd.testing.assert_frame_equal(a, evaluate(runs, specialise=False, block=200), check_exact=True)
    _assert_same(a, _scalar(runs), runs)


def test_general_exponent_kernel_equals_scalar():
    """HOSM+FTSM with a2 off the shortcut exponents (study explain searches it over an interval): the
    specialised kernel takes a2 as a general exponent (powers by math.pow, no branch) and gives the
    scalar loop's numbers, and the generic kernel's to the bit, under both readings of E9, with noise
    and a diverging run."""
    from softsmc import batch, lanes
    from softsmc.errata import Variants
    from softsmc.gainsets import load_gain_set

    sg = load_gain_set("simulation")["hosm-ftsm"]
    runs = []
    for i, a2 in enumerate((0.6, 0.66, 0.9, 0.7)):
        gains = sg.__class__(sg.observer, sg.surface.__class__(sg.surface.lam21, sg.surface.lam22, a2), sg.controller)
        for e9 in ("reference", "literal"):
            kw = {"config": SimConfig(T=0.4), "gains": gains, "variants": Variants(E9=e9)}
            runs.append(Run("hosm-ftsm", kw, noise_sigma=1e-3 * (i % 2), noise_seed=i))
    runs[-1] = Run("hosm-ftsm", {**runs[-1].kwargs, "disturbance": Disturbance(amplitude=1e7)})
    keys = {lanes.structure_key(batch.prepare(r).params) for r in runs}
    assert len(keys) == 1 and 0 not in keys  # one for every a2 (the E9 reading is a flag the kernel reads)
    assert all((k >> lanes._EXP_SHIFT["ftsm_a2"]) & 15 == lanes.GENERAL for k in keys)
    lanes._compiled.clear()
    a = evaluate(runs, block=1000)
    assert lanes.JIT_DISABLED or _compiled_widths(lanes) == {(k, lanes.NARROW) for k in keys}
    div = a["diverged"].to_numpy()
    assert div[-1] == 1.0 and div[0::2].sum() == 0.0  # the E9 reference runs on; the huge disturbance diverges
    pd.testing.assert_frame_equal(a, evaluate(runs, specialise=False, block=1000), check_exact=True)
    _assert_same(a, _scalar(runs), runs)


def test_threads_give_the_same_numbers_and_pass_errors_on(mixed, monkeypatch):
    """workers=2 advances the groups on two threads: the same numbers to the bit; an error in a group
    (whichever thread runs it) is raised by evaluate."""
    from softsmc import batch

    runs, _ = mixed
    pd.testing.assert_frame_equal(evaluate(runs, lanes=3, workers=2), evaluate(runs, lanes=3), check_exact=True)
    real = batch._Group.advance

    def advance(self, source):
        if self.rounds == 2 and self.slot and self.slot[0] is not None and self.slot[0][1].run.scheme == "proposed":
            raise RuntimeError("a planted failure")
        return real(self, source)

    monkeypatch.setattr(batch._Group, "advance", advance)
    with pytest.raises(RuntimeError, match="a planted failure"):
        evaluate(runs, lanes=3, block=100, workers=2)


#: the ablations whose part codes (observer, surface, law) no paper scheme has: the fixed-gain law, the STO observer
#: under the proposed surface. The others recombine the paper schemes' codes with other exponents or flags; their
#: kernels (each its own structure key: about 10 s of compilation each with a cold cache) run under `make test-all`.
NEW_CODES = ("proposed-fixed", "proposed-sto")


@pytest.mark.parametrize("which", ["new-codes", pytest.param("the-others", marks=pytest.mark.slow)])
def test_specialised_kernels_equal_scalar_for_ablations(monkeypatch, mixed, which):
    """The same for the ablations."""
    paper = {softsmc.SCHEMES[s].codes for s in softsmc.SCHEME_NAMES}
    ablations = tuple(s for s in softsmc.SCHEMES if s not in softsmc.SCHEME_NAMES)
    assert {s for s in ablations if softsmc.SCHEMES[s].codes not in paper} == set(NEW_CODES)
    _specialised(monkeypatch, mixed, tuple(s for s in ablations if (s in NEW_CODES) == (which == "new-codes")))


def test_lane_count_and_block_do_not_change_numbers(mixed):
    """One lane, more lanes than runs, and blocks that cut the noise stream anywhere: the same
    numbers to the bit (the trajectories are the same sequence of float operations)."""
    runs, _ = mixed
    a = evaluate(runs, lanes=1, block=8192)
    b = evaluate(runs, lanes=64, block=7)
    pd.testing.assert_frame_equal(a, b, check_exact=True)


def test_input_order_preserved(mixed):
    runs, scalar = mixed
    order = list(range(len(runs)))
    random.Random(4).shuffle(order)
    shuffled = [runs[i] for i in order]
    out = evaluate(shuffled, lanes=4, block=2000)
    _assert_same(out, scalar.iloc[order].reset_index(drop=True), shuffled)


def test_noise_stream_is_drawn_in_blocks():
    """The lanes draw each run's noise block by block; numpy's Generator gives the same numbers as
    one draw of the whole stream (the property the lanes rely on)."""
    n = 10_001
    whole = noise_stream(2e-3, 99, n)
    for cuts in ((1, 10_000), (4096, 4096, 1809), (7,) * 1428 + (5,)):
        g = np.random.default_rng(99)
        parts = np.concatenate([g.standard_normal(c) * 2e-3 for c in cuts])
        np.testing.assert_array_equal(parts, whole)


def test_noise_source_serves_every_block_of_the_stream():
    """The shared noise source returns the stream's normals wherever a lane asks: the same block twice
    (a second scheme of the draw), a shorter piece of it (a run's last block), the next block, a block
    ahead (skipped draws), a kept earlier block (a group a round behind: not drawn again), and one
    behind those kept (the stream started again); a stream nobody asked for between two forget()
    calls is dropped. The blocks are read-only (they are shared)."""
    from softsmc.batch import _NoiseSource

    whole = np.random.default_rng(5).standard_normal(2000)
    src = _NoiseSource()
    for start, m, pos in ((0, 100, 100), (0, 100, 100), (0, 60, 100), (100, 50, 150), (400, 7, 407),
                          (100, 50, 407), (40, 30, 70), (70, 1000, 1070)):  # fmt: skip
        got = src.normals(5, start, m)
        np.testing.assert_array_equal(got, whole[start:start + m], err_msg=f"{start}+{m}")
        assert src._streams[5].pos == pos, f"{start}+{m}"  # served from what is kept, or drawn
        assert not got.flags.writeable
    src.forget()  # stream 5 was asked for: kept
    np.testing.assert_array_equal(src.normals(6, 0, 3), np.random.default_rng(6).standard_normal(3))
    src.forget()
    assert set(src._streams) == {6}
    src.forget()
    assert src._streams == {}


def test_schemes_sharing_a_noise_seed_match_scalar():
    """Groups advance in turn and share the draws of a seed: runs of two schemes on one seed with other
    sigmas, another step size (its block positions differ) and a shorter horizon all get their own
    stream (noise_stream) to the bit, with the specialised kernel (32 runs per scheme) and generic."""
    runs = []
    for i in range(32):
        for s in ("hosm-lsm", "sto-lsm"):
            runs.append(Run(s, {"config": SimConfig(T=0.05 if i % 5 else 0.03, dt=1e-4 if i % 3 else 2e-4)},
                            noise_sigma=1e-3 * (1 + i % 4), noise_seed=i % 7))  # fmt: skip
    runs.append(Run("proposed", {"config": SimConfig(T=0.05)}, noise_sigma=2e-3, noise_seed=3))
    _assert_same(evaluate(runs, block=128), _scalar(runs), runs)


def test_lanes_run_refuses_arrays_of_the_wrong_shape():
    from softsmc import lanes

    key = lanes.structure_key(softsmc.batch.prepare(Run("proposed")).params)
    F, S = np.zeros((lanes.N_ROWS, lanes.WIDTH)), lanes.new_state(lanes.WIDTH)
    with pytest.raises(ValueError, match=r"lanes.run: F must be .* shape \(\d+, W\), W one of \(4, 16, 64\)"):
        lanes.run(key, F[:, :8].copy(), S, np.zeros((lanes.WIDTH, 0)), 10)
    with pytest.raises(ValueError, match="lanes.run: S must be"):
        lanes.run(key, F, np.asfortranarray(S), np.zeros((lanes.WIDTH, 0)), 10)
    with pytest.raises(ValueError, match="lanes.run: noise must have one row per lane"):
        lanes.run(key, F, S, np.zeros((lanes.WIDTH, 5)), 10)


def test_noise_changes_the_run_and_matches_scalar():
    cfg = {"config": SimConfig(T=0.5)}
    runs = [Run("proposed", cfg), Run("proposed", cfg, noise_sigma=1e-3, noise_seed=1),
            Run("proposed", cfg, noise_sigma=1e-3, noise_seed=2)]  # fmt: skip
    out = evaluate(runs, block=333)
    _assert_same(out, _scalar(runs), runs)
    rm = out["rmse_angle_deg"].to_numpy()
    assert rm[0] != rm[1] and rm[1] != rm[2]


def test_reaching_time_cases():
    """NaN when |s| ends outside the tolerance, 0 when it never leaves it (an absolute bound larger
    than any |s|), and a sample time (a multiple of decimation x dt) otherwise."""
    cfg = SimConfig(T=0.5, decimation=5)
    runs = [
        Run("hosm-lsm", {"config": cfg}, reaching_tol=1e-300),  # |s| never that small
        Run("hosm-lsm", {"config": cfg}, reaching_tol=1e12, reaching="absolute"),
        Run("hosm-lsm", {"config": cfg}, reaching_tol=0.05),
    ]
    out = evaluate(runs)
    _assert_same(out, _scalar(runs), runs)
    rt = out["reaching_time_s"].to_numpy()
    assert math.isnan(rt[0]) and rt[1] == 0.0
    if not math.isnan(rt[2]):
        assert rt[2] > 0 and abs(rt[2] / (5 * 1e-4) - round(rt[2] / (5 * 1e-4))) < 1e-9


def test_metric_readings_choose_among_one_trajectory():
    """The readings (A6, A9, A10) change what is read from a run, not the run: on one noisy trajectory the
    physics columns are the same to the bit under every reading; the measured-angle RMSE has the noise added
    to the true error in quadrature (sigma = 1 deg), the observer-velocity RMSE differs from the true one;
    each equals the scalar definition. The divergence readings (A11) end the same diverging run later and
    later: past 4.5 rad, past the zero of M(q), then only at a non-finite value."""
    kw = {"config": SimConfig(T=0.5)}
    sigma = math.radians(1.0)
    runs = [Run("hosm-lsm", kw, noise_sigma=sigma, noise_seed=4),
            Run("hosm-lsm", kw, noise_sigma=sigma, noise_seed=4, angle_rmse="measured", velocity_rmse="observer",
                reaching="zero-crossing"),
            Run("hosm-lsm", kw, noise_sigma=sigma, noise_seed=4, reaching="absolute", reaching_tol=1e9)]
    wild = {"config": SimConfig(T=0.5), "disturbance": Disturbance(amplitude=1e5)}
    runs += [Run("hosm-lsm", {**wild, "limits": divergence_limits(r)}) for r in ("bound", "inertia", "never")]
    out = evaluate(runs)
    _assert_same(out, _scalar(runs), runs)
    ref, alt, band = out.iloc[0], out.iloc[1], out.iloc[2]
    for name in PHYSICS + ("chattering_Nm_s", "max_du_Nm", "steps"):
        assert ref[name] == alt[name] == band[name], name
    # q_meas - q_d = (q - q_d) + noise: the mean squares add (the noise is independent of the error)
    assert math.sqrt(alt["rmse_angle_deg"] ** 2 - ref["rmse_angle_deg"] ** 2) == pytest.approx(1.0, rel=0.05)
    assert alt["rmse_velocity_deg_s"] != ref["rmse_velocity_deg_s"]
    assert band["reaching_time_s"] == 0.0  # an absolute band wider than any |s|: inside from the first sample
    bound, inertia, never = out.iloc[3], out.iloc[4], out.iloc[5]
    assert bound["diverged"] == inertia["diverged"] == never["diverged"] == 1.0
    assert bound["t_diverged"] < inertia["t_diverged"] < never["t_diverged"]
    assert 4.5 < bound["max_abs_q_rad"] < Q_SINGULAR < inertia["max_abs_q_rad"]
    assert bound["negative_inertia_s"] == inertia["negative_inertia_s"] == 0.0 < never["negative_inertia_s"]
    assert inertia["min_inertia_kgm2"] < 0.0 < bound["min_inertia_kgm2"]
    assert never["max_control_rate_Nm_s"] == never["max_control_rate_Nm_s"]  # filled (not NaN) though it diverged


def test_chattering_and_peaks_by_hand():
    """Two steps: the chattering is |u_1 - u_0| / dt and max_du the same jump (hand definition of
    softsmc.metrics.run_chattering over steps - 1 intervals)."""
    cfg = SimConfig(T=2e-4, dt=1e-4, decimation=1)
    res = softsmc.simulate("proposed", config=cfg)
    u = res["u"]
    out = evaluate([Run("proposed", {"config": cfg})]).iloc[0]
    assert out["steps"] == 2
    assert out["chattering_Nm_s"] == pytest.approx(abs(u[1] - u[0]) / 1e-4, rel=1e-12)
    assert out["max_du_Nm"] == abs(u[1] - u[0])
    assert out["max_control_rate_Nm_s"] == abs(u[1] - u[0]) / 1e-4
    assert out["peak_pressure_kPa"] == pytest.approx(np.max(np.abs(res["p"])) / 1e3, rel=1e-15)
    # the three states q_0, q_1 (recorded) and q_2 = q_1 + dt q'_1; M(q) of (36) at the largest |q|
    q = np.append(res["q"], res["q"][-1] + 1e-4 * res["qdot"][-1])
    p = softsmc.load_gain_set("simulation").plant
    assert out["max_abs_q_rad"] == np.max(np.abs(q))
    assert out["min_inertia_kgm2"] == pytest.approx(p.m * p.L**2 * (1 / 20 - np.max(q**2) / 504), rel=1e-15)
    assert out["negative_inertia_s"] == 0.0


def test_empty_input_and_progress():
    empty = evaluate([])
    assert list(empty.columns) == list(COLUMNS) and len(empty) == 0
    seen = []
    runs = [Run(s, {"config": SimConfig(T=0.05)}) for s in softsmc.SCHEME_NAMES] * 3
    evaluate(runs, lanes=2, block=100, progress=seen.append)
    assert sum(seen) == len(runs) and all(n >= 1 for n in seen)


def test_bad_arguments():
    with pytest.raises(ValueError, match="lanes"):
        evaluate([], lanes=0)
    with pytest.raises(ValueError, match="block"):
        evaluate([], block=True)
    with pytest.raises(ValueError, match="workers"):
        evaluate([], workers=0)
    with pytest.raises(TypeError, match="noise"):
        evaluate([Run("proposed", {"noise": np.zeros(3)})])
    with pytest.raises(ValueError, match="reaching_tol"):
        evaluate([Run("proposed", reaching_tol=0.0)])
    with pytest.raises(ValueError, match=r"Run.angle_rmse = 'noisy' is not a reading of A9 .*'true', 'measured'"):
        evaluate([Run("proposed", angle_rmse="noisy")])
    with pytest.raises(ValueError, match="Run.reaching = 'first' is not a reading of A6"):
        evaluate([Run("proposed", reaching="first")])
    with pytest.raises(ValueError, match="Run.velocity_rmse = 'qdot' is not a reading of A10"):
        evaluate([Run("proposed", velocity_rmse="qdot")])
    with pytest.raises(ValueError, match="scheme"):
        evaluate([Run("no-such-scheme")])


NO_JIT_SCRIPT = """
import numpy as np, softsmc
from softsmc import SimConfig
from softsmc.batch import METRIC_NAMES, Run, evaluate, evaluate_scalar
runs = [Run(s, {"config": SimConfig(T=0.003, dt=1e-4, decimation=1)}, noise_sigma=1e-3 * (i % 2), noise_seed=i)
        for i, s in enumerate(softsmc.SCHEMES)]
cols = list(METRIC_NAMES)
a = evaluate(runs, block=2)[cols].to_numpy(dtype=float)
b = np.array([[evaluate_scalar(r)[c] for c in cols] for r in runs])
assert (np.isnan(a) == np.isnan(b)).all()
ok = ~np.isnan(b)
assert np.allclose(a[ok], b[ok], rtol=1e-9, atol=0.0), np.abs(a - b)
import softsmc.batch as batch
batch.SPECIALISE_MIN = 1  # the specialised kernel too (its fixed-width view is a reshape here)
c = evaluate(runs, block=2)[cols].to_numpy(dtype=float)
assert (np.isnan(c) == np.isnan(b)).all() and np.allclose(c[ok], b[ok], rtol=1e-9, atol=0.0), np.abs(c - b)
print("ok")
"""


def test_batched_loop_runs_without_numba():
    """Under NUMBA_DISABLE_JIT=1 the lanes are plain Python (the parameters a recarray, so ``P.field``
    works on a lane's record as in numba) and still equal the scalar path."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "NUMBA_DISABLE_JIT": "1"}
    out = subprocess.run([sys.executable, "-c", NO_JIT_SCRIPT], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "ok"
