"""End to end: `python -m study experiment` on the twin, replay, analyze-experiment, the pty, crashes."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from study.__main__ import main
from study.rig.logs import read_log

ROOT = Path(__file__).resolve().parents[2]
SCHEMES = ["sto-lsm", "hosm-lsm", "hosm-nftsm", "proposed"]


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("exp") / "sim"
    assert main(["experiment", "--rig", "sim", "--duration", "3", "--out", str(out)]) == 0
    return out


def test_sim_experiment_outputs(sim_run):
    a = sim_run / "analysis"
    for name in ("experiment_rmse.csv", "fig10_angle_tracking.png", "fig11_observer_angle_error.png",
                 "fig12_observer_velocity_error.png", "summary.md", "run_summary.csv"):
        assert (a / name).is_file(), name
    tab = pd.read_csv(a / "experiment_rmse.csv")
    assert list(tab["scheme"]) == SCHEMES  # HOSM+FTSM excluded by default
    assert tab["paper_rmse_angle_deg"].tolist() == [4.43, 4.039, 6.32, 3.169]
    assert (tab["stop_reason"] == "completed").all()
    assert tab["rmse_angle_deg"].notna().all() and tab["rmse_angle_true_deg"].notna().all()
    md = (a / "summary.md").read_text()
    assert "HOSM+FTSM" in md and "Savitzky-Golay" in md and "INCOMPLETE" not in md
    for s in SCHEMES:
        df = read_log(sim_run / "logs" / s)
        assert len(df) == 600 and len(list((sim_run / "logs" / s).glob("part-*.parquet"))) == 3
        assert df["p_ref"].between(0, 100e3).all()
        summ = json.loads((sim_run / "logs" / s / "summary.json").read_text())
        assert summ["stop_reason"] == "completed" and summ["ticks"] == 600


def test_recording_is_complete_with_blueprint(sim_run):
    from rerun.chunk import RrdReader

    r = RrdReader(str(sim_run / "logs" / "experiment.rrd"))
    assert r.blueprints()
    for s in SCHEMES:
        for sig in ("angle", "obs_angle_error", "obs_velocity_error"):
            chunks = list(r.stream().filter(content=f"/experiment/{s}/{sig}", components="Scalars:scalars",
                                            is_static=False))
            assert sum(c.to_record_batch().num_rows for c in chunks) == 600, (s, sig)


def test_replay_reproduces_table_exactly(sim_run, tmp_path):
    out = tmp_path / "replay"
    assert main(["experiment", "--rig", f"replay:{sim_run / 'logs'}", "--out", str(out)]) == 0
    a = (sim_run / "analysis" / "experiment_rmse.csv").read_text()
    b = (out / "analysis" / "experiment_rmse.csv").read_text()
    assert a == b


def test_analyze_experiment_from_logs_alone(sim_run, tmp_path):
    out = tmp_path / "again"
    assert main(["analyze-experiment", str(sim_run), "--out", str(out)]) == 0
    assert (out / "experiment_rmse.csv").read_text() == (sim_run / "analysis" / "experiment_rmse.csv").read_text()


def test_replay_refuses_to_overwrite_its_source(sim_run, capsys):
    assert main(["experiment", "--rig", f"replay:{sim_run}", "--out", str(sim_run)]) == 2
    assert "overwrite" in capsys.readouterr().err


def test_ftsm_only_off_hardware(tmp_path, capsys):
    assert main(["experiment", "--rig", "serial:/dev/null", "--scheme", "hosm-ftsm", "--out", str(tmp_path / "x")]) == 2
    assert "safety" in capsys.readouterr().err
    assert main(["experiment", "--rig", "sim", "--scheme", "hosm-ftsm", "--duration", "1",
                 "--out", str(tmp_path / "f")]) == 0
    assert pd.read_csv(tmp_path / "f" / "analysis" / "experiment_rmse.csv")["scheme"].tolist() == ["hosm-ftsm"]


def test_experiment_over_the_pty(tmp_path):
    from study.rig.emulator import PtyEmulator

    out = tmp_path / "pty"
    with PtyEmulator(seed=0) as emu:
        rc = main(["experiment", "--rig", f"serial:{emu.port}", "--scheme", "proposed", "--duration", "2",
                   "--out", str(out)])
        vented = emu.emulator.board.vented
    assert rc == 0 and vented
    summ = json.loads((out / "logs" / "proposed" / "summary.json").read_text())
    assert summ["stop_reason"] == "completed" and summ["paced_by_board"]
    assert summ["jitter_p99_us"] >= 0 and summ["ticks"] == 400
    tab = pd.read_csv(out / "analysis" / "experiment_rmse.csv")
    assert tab["rmse_angle_true_deg"].isna().all()  # a board gives no ground truth


def test_calibration_file_is_used(tmp_path, sim_run):
    model = pytest.importorskip("calibration.model")
    import math

    from study.rig.config import load_experiment

    exp = load_experiment()
    # the default linear map, written as a calibration.json (deg = c0 + c1 x, x = v - v0)
    cal = model.VoltageToAngle(kind="poly", coefficients=(0.0, math.degrees(exp.cal_slope)), v_center=exp.cal_v0,
                               v_scale=1.0, valid_volts=(1.0, 2.2))
    path = cal.save(tmp_path / "calibration.json")
    out = tmp_path / "cal"
    assert main(["experiment", "--rig", "sim", "--scheme", "proposed", "--duration", "3", "--calibration",
                 str(path), "--out", str(out)]) == 0
    a = read_log(out / "logs" / "proposed")["angle"]
    b = read_log(sim_run / "logs" / "proposed")["angle"]
    pd.testing.assert_series_equal(a, b, rtol=1e-9)
    assert "calibration.json" in (out / "analysis" / "summary.md").read_text()


def _start(out, *extra):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "study", "experiment", "--rig", "sim", "--realtime",
                             "--scheme", "proposed", "--duration", "30", "--out", str(out), *extra],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _wait_parts(folder, n, proc, timeout=60):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if len(list(folder.glob("part-*.parquet"))) >= n:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.1)
    raise AssertionError("no log parts appeared")


def test_killed_run_leaves_readable_parts(tmp_path):
    out = tmp_path / "kill"
    proc = _start(out)
    _wait_parts(out / "logs" / "proposed", 2, proc)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    df = read_log(out / "logs" / "proposed")  # every renamed part is a complete parquet file
    assert len(df) >= 400 and len(df) % 200 == 0
    assert not (out / "analysis").exists()  # a failed run never looks complete


def test_ctrl_c_vents_flushes_and_closes_recording(tmp_path):
    from rerun.chunk import RrdReader

    out = tmp_path / "int"
    proc = _start(out)
    _wait_parts(out / "logs" / "proposed", 2, proc)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 130, stderr.decode()
    assert b"interrupted" in stdout
    summ = json.loads((out / "logs" / "proposed" / "summary.json").read_text())
    assert summ["stop_reason"] == "interrupted"
    n = len(read_log(out / "logs" / "proposed"))
    assert n == summ["ticks"]  # flushed: nothing lost on a clean stop
    r = RrdReader(str(out / "logs" / "experiment.rrd"))
    chunks = list(r.stream().filter(content="/experiment/proposed/angle", components="Scalars:scalars",
                                    is_static=False))
    assert sum(c.to_record_batch().num_rows for c in chunks) == n
    assert not (out / "analysis").exists()


def test_controller_model_twin_tracks_far_better_than_the_paper_model(tmp_path):
    """[controller].model: with the twin's elastomer in the model the proposed scheme tracks (docs/experiment.md)."""
    import pandas as pd

    rmse = {}
    for model in ("paper", "twin"):
        out = tmp_path / model
        code = main(["experiment", "--rig", "sim", "--scheme", "proposed", "--duration", "8",
                     "--controller-model", model, "--out", str(out)])
        assert code == 0
        table = pd.read_csv(out / "analysis" / "experiment_rmse.csv").set_index("scheme")
        rmse[model] = float(table.loc["proposed", "rmse_angle_deg"])
    assert rmse["twin"] < rmse["paper"] / 3
