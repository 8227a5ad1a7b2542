"""End to end: `python -m study experiment` on the twin, replay, analyze-experiment, the pty."""

import json
import math
from pathlib import Path

import pandas as pd
import pytest

from study.__main__ import main
from study.experiment.rig.logs import read_log
from study.experiment.rig.record import count_rows, entity, verify

SCHEMES = ["sto-lsm", "hosm-lsm", "hosm-nftsm", "proposed"]


def latest(out: Path) -> Path:
    """The run folder the ``latest`` pointer of an experiment --out names."""
    link = out / "latest"
    assert link.is_symlink()
    return out / link.readlink()


@pytest.fixture(scope="module")
def sim_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("exp") / "sim"
    assert main(["experiment", "--rig", "sim", "--duration", "3", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def sim_run(sim_out):
    return latest(sim_out)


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
        assert summ["stop_reason"] == "completed" and summ["ticks"] == 600 and summ["vent_acknowledged"] is True
    status = json.loads((sim_run / "logs" / "run_summary.json").read_text())
    assert status["status"] == "completed" and list(status["schemes"]) == SCHEMES
    manifest = json.loads((sim_run / ".softsmc-manifest.json").read_text())
    assert manifest["kind"] == "experiment-run" and manifest["status"] == "completed"
    assert "logs/proposed/part-00000.parquet" in manifest["files"]
    assert not (sim_run / ".softsmc-running").exists()


def test_recording_segments_verify_with_blueprint(sim_run):
    from rerun.chunk import RrdReader

    for s in SCHEMES:
        seg = sim_run / "logs" / s / "recording.rrd"
        assert verify(seg) is None, s  # `rerun rrd verify`, footer included
        r = RrdReader(str(seg))
        assert r.blueprints()
        assert [e.recording_id for e in r.recordings()] == [f"experiment-{sim_run.name}"]  # one recording, merged
        for sig in ("angle", "obs_angle_error", "obs_velocity_error"):
            assert count_rows(seg, entity(s, sig)) == 600, (s, sig)


def test_replay_reproduces_table_exactly(sim_out, sim_run, tmp_path):
    out = tmp_path / "replay"
    assert main(["experiment", "--rig", f"replay:{sim_out}", "--out", str(out)]) == 0  # --out folder: its latest run
    a = (sim_run / "analysis" / "experiment_rmse.csv").read_text()
    b = (latest(out) / "analysis" / "experiment_rmse.csv").read_text()
    assert a == b


def test_analyze_experiment_from_logs_alone(sim_run, tmp_path):
    out = tmp_path / "again"
    assert main(["analyze-experiment", str(sim_run / "logs"), "--out", str(out)]) == 0
    assert (out / "experiment_rmse.csv").read_text() == (sim_run / "analysis" / "experiment_rmse.csv").read_text()


def test_ftsm_only_off_hardware(tmp_path, capsys):
    assert main(["experiment", "--rig", "serial:/dev/null", "--scheme", "hosm-ftsm", "--out", str(tmp_path / "x")]) == 2
    assert "safety" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    assert main(["experiment", "--rig", "sim", "--scheme", "hosm-ftsm", "--duration", "1",
                 "--out", str(tmp_path / "f")]) == 0
    tab = pd.read_csv(latest(tmp_path / "f") / "analysis" / "experiment_rmse.csv")
    assert tab["scheme"].tolist() == ["hosm-ftsm"]


def test_experiment_over_the_pty(tmp_path, capsys):
    from study.experiment.rig.emulator import PtyEmulator

    out = tmp_path / "pty"
    with PtyEmulator(seed=0) as emu:
        rc = main(["experiment", "--rig", f"serial:{emu.port}", "--scheme", "proposed", "--duration", "2",
                   "--out", str(out)])
        vented, streaming = emu.emulator.board.vented, emu.emulator.streaming
    assert rc == 0 and vented and not streaming  # vented, and STOP ended the stream
    run = latest(out)
    assert run.name.endswith("-serial")
    summ = json.loads((run / "logs" / "proposed" / "summary.json").read_text())
    assert summ["stop_reason"] == "completed" and summ["paced_by_board"]
    assert summ["jitter_p99_us"] >= 0 and summ["ticks"] == 400
    assert summ["vent_acknowledged"] is True  # the board confirmed it (protocol v2)
    tab = pd.read_csv(run / "analysis" / "experiment_rmse.csv")
    assert tab["rmse_angle_true_deg"].isna().all()  # a board gives no ground truth
    assert verify(run / "logs" / "proposed" / "recording.rrd") is None


def test_calibration_file_is_used(tmp_path, sim_run):
    model = pytest.importorskip("calibration.model")

    from study.settings.experiment import load_experiment

    exp = load_experiment()
    # the default linear map, written as a calibration.json (deg = c0 + c1 x, x = v - v0)
    cal = model.VoltageToAngle(kind="poly", coefficients=(0.0, math.degrees(exp.cal_slope)), v_center=exp.cal_v0,
                               v_scale=1.0, valid_volts=(1.0, 2.2))
    path = cal.save(tmp_path / "calibration.json")
    out = tmp_path / "cal"
    assert main(["experiment", "--rig", "sim", "--scheme", "proposed", "--duration", "3", "--calibration",
                 str(path), "--out", str(out)]) == 0
    a = read_log(latest(out) / "logs" / "proposed")["angle"]
    b = read_log(sim_run / "logs" / "proposed")["angle"]
    pd.testing.assert_series_equal(a, b, rtol=1e-9)
    assert "calibration.json" in (latest(out) / "analysis" / "summary.md").read_text()


def test_controller_model_twin_tracks_far_better_than_the_paper_model(tmp_path):
    """[controller].model: with the twin's elastomer in the model the proposed scheme tracks (docs/experiment.md)."""
    rmse = {}
    for model in ("paper", "twin"):
        out = tmp_path / model
        code = main(["experiment", "--rig", "sim", "--scheme", "proposed", "--duration", "8",
                     "--controller-model", model, "--out", str(out)])
        assert code == 0
        table = pd.read_csv(latest(out) / "analysis" / "experiment_rmse.csv").set_index("scheme")
        rmse[model] = float(table.loc["proposed", "rmse_angle_deg"])
    assert rmse["twin"] < rmse["paper"] / 3
