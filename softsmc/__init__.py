"""softsmc: observer-based continuous adaptive sliding mode control for soft actuators.

The library is math only: the PneuNet plant (36), the HOSM (8) and STO (22)
observers, the sliding surfaces (10), (23), (27), (31), the five controllers of
Table 1 with the adaptive gains (17)/(21) and ablations of the proposed scheme (one
registry of schemes composed of an observer, a surface and a law), a fixed-step
closed-loop simulator and the metrics. The pipelines that read and write files live in ``study`` and
``calibration``.
"""

from softsmc import metrics
from softsmc.disturbances import Disturbance
from softsmc.errata import ERRATA, Variants
from softsmc.gainsets import GAIN_SETS, load_gain_set
from softsmc.params import GainSet, PlantParams, SchemeGains
from softsmc.registration import (
    Law,
    Observer,
    SchemeSpec,
    Surface,
    inline_kernel,
    load_plugin,
    register,
    register_gains,
    register_law,
    register_observer,
    register_scheme,
    register_surface,
)
from softsmc.schemes import SCHEME_NAMES, SCHEMES, Limits, ablation_names, get_scheme, scheme_names
from softsmc.simulation import Result, SimConfig, simulate
from softsmc.trajectories import TRAJECTORIES, Trajectory, get_trajectory

__version__ = "0.1.0"

__all__ = [
    "metrics", "Disturbance", "ERRATA", "Variants", "GAIN_SETS", "GainSet", "PlantParams", "SchemeGains",
    "load_gain_set", "SCHEME_NAMES", "SCHEMES", "Limits", "get_scheme", "ablation_names", "scheme_names",
    "Result", "SimConfig",
    "simulate", "TRAJECTORIES", "Trajectory", "get_trajectory", "__version__",
    "Observer", "Surface", "Law", "SchemeSpec", "register", "register_observer", "register_surface", "register_law",
    "register_scheme", "register_gains", "load_plugin", "inline_kernel",
]  # fmt: skip
