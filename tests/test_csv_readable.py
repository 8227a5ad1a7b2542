"""Every CSV a command writes loads with ``pandas.read_csv(path)`` and no options (issue 25, item 7).

Each command runs once, reduced, into a temporary folder; every ``*.csv`` it wrote is read back with bare
``pd.read_csv``: the header is the first line (no comment line taken for it, no unnamed index column), the
rows are there, the named columns are present and the numeric ones parse as numbers. The set of CSV
files each command writes is pinned, so that a new CSV is added here and checked too. Provenance lives in
the folder's manifest or a sidecar (``angles.csv.json``), never inside the CSV.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import pandas as pd
import pytest

from calibration.__main__ import main as calibration_main
from study.__main__ import main

SMALL = ["--set", "simulation.T=0.2", "--set", "refinement.T=0.05", "--set", "output.figure_width_px=400",
         "--set", "output.figure_height_px=300"]
TWO = ["--set", 'schemes.run=["hosm-lsm", "proposed"]']

#: explain's space for the test: two settings of the reduced study, searched a few trials
SPACE = """
    description = "csv test space"
    fixed = ['simulation.T=0.3', 'simulation.dt=1e-3', 'simulation.decimation=1',
             'schemes.run=["hosm-lsm", "proposed"]', 'refinement.T=0.1', 'output.recording=false',
             'output.errata_effects=false', 'output.ablations=false']
    [params.z0]
    key = "simulation.z0"
    kind = "log-float"
    low = 0.2
    high = 5.0
    source = "test: A4"
    [params.amplitude]
    key = "disturbance.amplitude"
    kind = "log-float"
    low = 0.2
    high = 5.0
    plausible = [0.5, 2.0]
    source = "test: A1"
"""

_FIT = ("scheme", "target", "paper", "fitted", "reference", "log_ratio")
_T2 = ("scheme", "label", "diverged", "rmse_angle_deg", "rmse_velocity_deg_s", "reaching_time_s")

#: per command: CSV file name -> (columns it must have, those of them that are numbers)
EXPECTED: dict[str, dict[str, tuple[tuple[str, ...], tuple[str, ...]]]] = {
    "simulate": {
        "table2.csv": (_T2, ("rmse_angle_deg", "rmse_velocity_deg_s")),
        "ablations.csv": (("scheme", "parent", "changes", "rmse_angle_deg"), ("rmse_angle_deg",)),
        "errata_effects.csv": (("erratum", "scheme", "reading", "rmse_angle_deg", "rmse_angle_deg_change"),
                               ("rmse_angle_deg",)),
    },
    "sensitivity": {
        "sensitivity.csv": (("alternative", "scheme", "rmse_angle_deg", "rmse_angle_deg_reference",
                             "rmse_angle_deg_change"), ("rmse_angle_deg", "rmse_angle_deg_change")),
        "reference_table2.csv": (_T2, ("rmse_angle_deg",)),
        "E6-literal.csv": (_T2, ("rmse_angle_deg",)),
    },
    "montecarlo": {
        "distributions.csv": (("scheme", "metric", "unit", "draws", "mean", "median", "p95"), ("draws", "mean")),
    },
    "experiment": {
        "experiment_rmse.csv": (("scheme", "rmse_angle_deg", "paper_rmse_angle_deg", "stop_reason"),
                                ("rmse_angle_deg", "paper_rmse_angle_deg")),
        "run_summary.csv": (("scheme", "stop_reason", "ticks", "duration_board_s"), ("ticks", "duration_board_s")),
    },
    "explain": {
        "fit.csv": (_FIT, ("paper", "fitted", "log_ratio")),
        "fit_plausible.csv": (_FIT, ("paper", "fitted", "log_ratio")),
        "mechanisms.csv": (("scheme", "reading", "D", "rmse_angle_deg"), ("D", "rmse_angle_deg")),
    },
    "explain-planted": {
        "planted.csv": (("plant", "D", "reference_D", "trials"), ("D", "reference_D", "trials")),
        "z_table.csv": (("scheme", "rmse_angle_deg", "rmse_velocity_deg_s"), ("rmse_angle_deg",)),
        "z_fit.csv": (_FIT, ("paper", "fitted")),
    },
    "calibration": {
        "sensor.csv": (("t_s", "volts"), ("t_s", "volts")),
        "truth.csv": (("frame", "t_s", "angle_deg"), ("frame", "t_s", "angle_deg")),
        "angles.csv": (("frame", "t_s", "angle_deg", "method", "residual", "status"), ("frame", "t_s", "angle_deg")),
    },
}


def _space(tmp: Path) -> Path:
    p = tmp / "space.toml"
    p.write_text(textwrap.dedent(SPACE))
    return p


def _run(command: str, tmp: Path) -> Path:
    """Run ``command`` reduced into ``tmp/out``; return the folder to search for CSVs."""
    out = tmp / "out"
    if command == "simulate":
        assert main(["simulate", "--out", str(out), "--quiet", *SMALL, "--set", "output.recording=false"]) == 0
    elif command == "sensitivity":
        assert main(["sensitivity", "--out", str(out), "--quiet", *SMALL, *TWO, "--only", "E6-literal"]) == 0
    elif command == "montecarlo":
        assert main(["montecarlo", "--draws", "2", "--workers", "1", "--no-progress", "--out", str(out),
                     "--set", "simulation.T=0.3", "--set", "simulation.decimation=10"]) == 0
    elif command == "experiment":
        assert main(["experiment", "--rig", "sim", "--duration", "1", "--scheme", "proposed", "--scheme", "hosm-lsm",
                     "--out", str(out)]) == 0
    elif command == "explain":
        assert main(["explain", "--strategy", "joint", "--space", str(_space(tmp)), "--trials", "4", "--batch", "4",
                     "--seed", "1", "--workers", "1", "--targets", "rmse_angle_deg,rmse_velocity_deg_s",
                     "--out", str(out), "--quiet"]) == 0
    elif command == "explain-planted":
        plants = tmp / "plants.toml"
        plants.write_text('[plant.z]\nsets = ["simulation.z0=2.5"]\ndoc = "z(0) moved"\n')
        assert main(["explain-planted", "--plants", str(plants), "--space", str(_space(tmp)), "--trials", "4",
                     "--batch", "4", "--workers", "1", "--targets", "rmse_angle_deg,rmse_velocity_deg_s",
                     "--out", str(out), "--quiet"]) == 0
    elif command == "calibration":
        session = tmp / "session"
        assert calibration_main(["synth", "--out", str(session), "--duration", "3", "--size", "320x240",
                                 "--calib-images", "0", "--quiet"]) == 0
        assert calibration_main(["angles", str(session / "video.avi"), "--out", str(tmp / "angles.csv"),
                                 "--quiet"]) == 0
        return tmp
    return out


@pytest.mark.parametrize("command", list(EXPECTED))
def test_every_csv_a_command_writes_loads_with_bare_read_csv(command, tmp_path):
    where = _run(command, tmp_path)
    found = {p.name: p for p in where.rglob("*.csv") if not p.name.startswith(".")}
    assert sorted(found) == sorted(EXPECTED[command])     # a new CSV is added to EXPECTED, and checked
    for name, (columns, numeric) in EXPECTED[command].items():
        path = found[name]
        df = pd.read_csv(path)                                                  # no options
        header = path.read_text(encoding="utf-8").split("\n", 1)[0]
        assert header == ",".join(map(str, df.columns)), f"{name}: the first line is not the header"
        assert not [c for c in df.columns if str(c).startswith(("#", "Unnamed"))], f"{name}: {list(df.columns)}"
        assert len(df) > 0, name
        assert set(columns) <= set(df.columns), f"{name} lacks {set(columns) - set(df.columns)}"
        for c in numeric:
            assert pd.api.types.is_numeric_dtype(df[c]), f"{name}: column {c} is {df[c].dtype}, not numbers"
