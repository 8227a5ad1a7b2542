import json

import numpy as np
import pytest

from calibration.errors import CalibrationError, OutOfRangeWarning
from calibration.model import VoltageToAngle


def _model():
    return VoltageToAngle(kind="poly", coefficients=(90.0, 90.0), v_center=1.5, v_scale=0.5,
                          valid_volts=(1.0, 2.0))


def test_call_and_range_warning(tmp_path):
    m = _model()
    assert m(1.0) == pytest.approx(0.0) and isinstance(m(1.0), float)
    assert np.allclose(m(np.array([1.5, 2.0])), [90.0, 180.0])
    with pytest.warns(OutOfRangeWarning, match="outside the calibrated range"):
        assert m(2.5) == pytest.approx(270.0)
    with pytest.raises(ValueError, match="no branch"):
        m(1.5, branch="inflate")


def test_save_is_self_describing_and_versioned(tmp_path):
    p = _model().save(tmp_path / "c.json")
    d = json.loads(p.read_text())
    for key in ("schema", "schema_version", "kind", "basis", "coefficients", "degree",
                "valid_volts", "sync", "stats", "sources", "created_by", "units"):
        assert key in d
    d["schema_version"] = 99
    p.write_text(json.dumps(d))
    with pytest.raises(CalibrationError, match="schema_version 99"):
        VoltageToAngle.load(p)


def test_load_errors_name_file(tmp_path):
    with pytest.raises(CalibrationError, match="nope.json"):
        VoltageToAngle.load(tmp_path / "nope.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(CalibrationError, match="bad.json: not valid JSON"):
        VoltageToAngle.load(bad)


def test_synthetic_sample_regenerates_identically_with_the_shared_flex_law(tmp_path):
    # data/samples/calibration was rendered before the flex law moved to calibration.flex; its README's
    # command must still write the same sensor log (the law's volts, ADC codes) and ground truth, byte for byte
    from pathlib import Path

    from calibration.__main__ import main

    sample = Path(__file__).parents[2] / "data" / "samples" / "calibration"
    out = tmp_path / "s"
    assert main(["synth", "--out", str(out), "--duration", "12", "--size", "480x360", "--k1", "0", "--k2", "0",
                 "--codec", "XVID", "--seed", "1"]) == 0
    for name in ("sensor.csv", "truth.csv", "truth.json"):
        assert (out / name).read_bytes() == (sample / name).read_bytes(), name
