"""One evaluation of the experiment on the digital twin: twin parameters in, each scheme's angle RMSE out.

The run is the ``--rig sim`` path of ``python -m study experiment`` (:mod:`study.experiment.command`):
:class:`study.experiment.rig.twin.SimRig`, the compiled law in :class:`softsmc.runtime.DiscreteController`
with the experiment gains (A5) along the experiment trajectory (A8), the valve policy of
:mod:`study.experiment.rig.valves`, the loop and safety checks of :func:`study.experiment.rig.loop.run_loop`, and
the controller's model from :func:`study.experiment.command.controller_model` (A3). The rows stay in
memory instead of going to parquet parts, and the RMSE is the analysis' own:
:func:`study.experiment.analysis.experiment_table` (the RMSE (37) of the measured angle
against q_d, in degrees), so the number is the one ``analyze-experiment`` prints.

Horizon: 40 s (A8, the experiment's default). Shorter horizons are not the same quantity:
the start-up transient weighs more in them (the sweep records the RMSE over the first two
periods of q_d, 25.1 s, beside the 40 s one, and the report states how far apart they are).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import asdict, dataclass

import pandas as pd

#: horizon of every evaluation (s): the experiment's duration (A8)
DURATION = 40.0
#: period of the experiment trajectory q_d = 0.8 - 0.4 cos(0.5 t) - 0.4 exp(-0.5 t) (A8)
PERIOD = 4.0 * math.pi
#: |log ratio| charged to a scheme whose run a safety check stopped (a factor of e^3 = 20)
STOPPED_LOG_RATIO = 3.0
MODELS = ("paper", "twin")
#: volts -> angle maps: experiment.toml's linear default, or the exact inverse of the twin's nominal flex curve
CALIBRATIONS = ("linear", "exact")


class ExactCalibration:
    """The exact inverse of the twin's nominal flex curve (volts -> rad): a perfect calibration, standing for
    the paper's camera calibration of the flex sensor (section 5.3), without its residual error."""

    def __init__(self, flex) -> None:
        self.flex = flex
        self.description = "exact inverse of the twin's nominal flex curve"

    def __call__(self, v: float) -> float:
        from study.experiment.rig.sensors import flex_angle_exact

        return flex_angle_exact(v, self.flex)


@dataclass(frozen=True)
class TwinParams:
    """The twin and rig settings an evaluation varies; None keeps the value of twin.toml / experiment.toml.

    Attributes
    ----------
    stiffness : elastomer bending stiffness k_e (N m/rad, A3).
    damping : elastomer damping c_e (N m s/rad, A3).
    valve_delay : valve switching delay, opening and closing alike (s).
    conductance : sonic conductance of the needle valve in series with each valve (dm^3/(s bar)).
    noise_lsb : ADC noise (LSB rms).
    band : hysteresis band of the valve policy (Pa, experiment.toml [pressure]).
    model : the controller's model, "paper" ((36) alone, A3) or "twin" (knows the twin's elastomer).
    calibration : "linear" (experiment.toml's default map, up to 7.4 deg off) or "exact".
    """

    stiffness: float | None = None
    damping: float | None = None
    valve_delay: float | None = None
    conductance: float | None = None
    noise_lsb: float | None = None
    band: float | None = None
    model: str = "paper"
    calibration: str = "linear"

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ValueError(f"model = {self.model!r}: expected one of {', '.join(MODELS)}")
        if self.calibration not in CALIBRATIONS:
            raise ValueError(f"calibration = {self.calibration!r}: expected one of {', '.join(CALIBRATIONS)}")

    def angle_map(self, exp, twin):
        """The volts -> rad map of the run."""
        from study.experiment.rig.sensors import LinearCalibration

        if self.calibration == "exact":
            return ExactCalibration(twin.flex)
        return LinearCalibration(exp.cal_v0, exp.cal_slope)

    def configs(self, exp=None, twin=None):
        """(ExperimentConfig, TwinConfig) with these settings applied (validated by the config classes)."""
        from study.settings.experiment import load_experiment, load_twin

        exp = exp if exp is not None else load_experiment()
        twin = twin if twin is not None else load_twin()
        mech = {k: v for k, v in (("stiffness", self.stiffness), ("damping", self.damping)) if v is not None}
        ch = {}
        if self.valve_delay is not None:
            ch.update(valve_delay_on=self.valve_delay, valve_delay_off=self.valve_delay)
        if self.conductance is not None:
            ch["restrictor_conductance"] = self.conductance
        twin = dataclasses.replace(
            twin, mechanics=dataclasses.replace(twin.mechanics, **mech),
            chamber=dataclasses.replace(twin.chamber, **ch),
            adc=twin.adc if self.noise_lsb is None else dataclasses.replace(twin.adc, noise_lsb=self.noise_lsb))
        ex = {"controller_model": self.model}
        if self.band is not None:
            ex["hysteresis_band"] = self.band
        return dataclasses.replace(exp, **ex), twin

    def resolved(self) -> TwinParams:
        """Every None replaced by the configs' value (for tables)."""
        exp, twin = self.configs()
        return TwinParams(stiffness=twin.mechanics.stiffness, damping=twin.mechanics.damping,
                          valve_delay=twin.chamber.valve_delay_on, conductance=twin.chamber.restrictor_conductance,
                          noise_lsb=twin.adc.noise_lsb, band=exp.hysteresis_band, model=self.model,
                          calibration=self.calibration)

    def as_dict(self) -> dict:
        return asdict(self)


class _Rows:
    """An in-memory row sink of :func:`study.experiment.rig.loop.run_loop` (the columns the analysis reads)."""

    COLUMNS = ("t", "angle", "qd", "qd_dot", "q_true", "qh1", "qh2", "p_ref")

    def __init__(self) -> None:
        self.cols: dict[str, list] = {c: [] for c in self.COLUMNS}

    def append(self, row) -> None:
        for c, v in self.cols.items():
            v.append(row[c])

    def frame(self) -> pd.DataFrame:
        return pd.DataFrame(self.cols)


def run_scheme(params: TwinParams, scheme: str, duration: float = DURATION) -> dict:
    """One scheme on the twin with ``params``: the analysis' RMSE over ``duration`` and over the first two periods.

    Returns a dict: scheme, rmse_deg (measured angle vs q_d, as the experiment table), rmse_true_deg,
    rmse_2periods_deg (the same over t < 2 x 4 pi s, NaN if the run is shorter), stop_reason, ticks.
    """
    import softsmc
    from softsmc.runtime import DiscreteController
    from study.experiment.analysis import experiment_table
    from study.experiment.command import controller_model
    from study.experiment.rig.loop import run_loop
    from study.experiment.rig.twin import SimRig
    from study.experiment.rig.valves import make_policy

    exp, twin = params.configs()
    gs = softsmc.load_gain_set(exp.gains)
    rig = SimRig(twin, params.angle_map(exp, twin), seed=None, p_max_pa=exp.p_max,
                 p_abort_pa=exp.pressure_abort)  # the sim backend as study.experiment.rig.factory.open_rig opens it
    ctl = DiscreteController(scheme, gs[scheme], controller_model(exp, twin, gs.plant),
                             trajectory=softsmc.get_trajectory(exp.trajectory),
                             limits=softsmc.Limits(p_min=0.0, p_max=exp.p_max), z0=exp.z0)
    rows = _Rows()
    summ = run_loop(rig, ctl, make_policy(exp), exp, scheme=scheme, duration=duration, realtime=False,
                    sinks=(rows,), twin=twin)
    df = rows.frame()
    meta = {"rate_hz": exp.rate_hz, "analysis": {"savgol_window": exp.savgol_window,
                                                 "savgol_polyorder": exp.savgol_polyorder}}
    sums = {scheme: summ.as_dict()}
    tab = experiment_table(meta, {scheme: df}, sums).iloc[0]
    two = 2.0 * PERIOD
    early = (experiment_table(meta, {scheme: df[df["t"] < two]}, sums).iloc[0]["rmse_angle_deg"]
             if duration >= two and len(df) else math.nan)
    return {"scheme": scheme, "rmse_deg": float(tab["rmse_angle_deg"]),
            "rmse_true_deg": float(tab["rmse_angle_true_deg"]),
            "rmse_2periods_deg": float(early), "stop_reason": summ.stop_reason, "ticks": int(summ.ticks)}


def task(item: tuple) -> dict:
    """:func:`run_scheme` on ``(params, scheme, duration)``: the picklable task of
    :func:`study.common.parallel.pmap`."""
    params, scheme, duration = item
    return run_scheme(params, scheme, duration)


def evaluate_many(items: list[tuple[TwinParams, str]], *, duration: float = DURATION, workers: int = 1,
                  progress: bool = False, desc: str | None = None) -> list[dict]:
    """:func:`run_scheme` for every (params, scheme), in order, on ``workers`` worker processes (1: in-process).

    Each run is deterministic (the twin's noise seed is twin.toml's), so the result does not depend on
    ``workers``.
    """
    from study.common.parallel import pmap

    backend = "threads" if workers <= 1 else "processes"
    return pmap(task, [(p, s, duration) for p, s in items], backend=backend, workers=max(1, workers), desc=desc,
                unit="run", quiet=not progress)


def evaluate(params: TwinParams, schemes: tuple[str, ...] | None = None, *, duration: float = DURATION,
             workers: int = 1) -> pd.DataFrame:
    """Every experiment scheme (experiment.toml [run].schemes) on the twin with ``params``: one row each."""
    if schemes is None:
        from study.settings.experiment import load_experiment

        schemes = load_experiment().schemes
    return pd.DataFrame(evaluate_many([(params, s) for s in schemes], duration=duration, workers=workers))


def standstill_rmse(duration: float = DURATION, rate_hz: float | None = None) -> float:
    """RMSE (deg) of an actuator that never leaves q = 0 (the rate's ticks over ``duration``): a scheme
    whose command stays inside the valves' hysteresis band scores this."""
    import numpy as np

    import softsmc
    from softsmc.metrics import rmse
    from study.settings.experiment import load_experiment

    exp = load_experiment()
    rate = rate_hz or exp.rate_hz
    t = np.arange(int(round(duration * rate))) / rate
    qd = softsmc.get_trajectory(exp.trajectory)(t)[0]
    return math.degrees(rmse(qd, np.zeros_like(qd)))


def log_ratios(rows: pd.DataFrame, paper: dict[str, float]) -> pd.Series:
    """ln(ours / paper) per scheme; a run stopped by a safety check counts as +STOPPED_LOG_RATIO."""
    out = {}
    for _, r in rows.iterrows():
        if r["stop_reason"] != "completed" or not (r["rmse_deg"] > 0 and math.isfinite(r["rmse_deg"])):
            out[r["scheme"]] = STOPPED_LOG_RATIO
        else:
            out[r["scheme"]] = math.log(r["rmse_deg"] / paper[r["scheme"]])
    return pd.Series(out, name="log_ratio")


def distance(rows: pd.DataFrame, paper: dict[str, float]) -> float:
    """The objective: root mean square of ln(ours / paper) over the schemes (0 = every printed RMSE hit)."""
    lr = log_ratios(rows, paper)
    return float(math.sqrt((lr ** 2).mean()))
