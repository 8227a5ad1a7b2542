"""The Rerun recording holds exactly the parquet values, verifies, and carries its blueprint."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

import softsmc
from study import recording, tables
from study.io import read_parquet
from study.rrd import to_ns


def _series(path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """entity -> (time ns, values) of every temporal Scalars chunk of the recording."""
    parts = defaultdict(list)
    for chunk in RrdReader(path).stream():
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        if "Scalars:scalars" not in batch.schema.names:
            continue
        t = batch.column("time").cast(pa.int64()).to_numpy()
        v = batch.column("Scalars:scalars").flatten().to_numpy(zero_copy_only=False)
        assert len(v) == len(t)  # one scalar per row
        parts[chunk.entity_path].append((t, v))
    out = {}
    for ent, chunks in parts.items():
        t = np.concatenate([c[0] for c in chunks])
        v = np.concatenate([c[1] for c in chunks])
        order = np.argsort(t, kind="stable")
        out[ent] = (t[order], v[order])
    return out


def test_recording_values_equal_the_parquet_tables_exactly(reduced):
    out, cfg, _ = reduced
    series = _series(out / "recordings" / "simulation.rrd")
    expected = set()
    for s in cfg.schemes:
        df, _ = read_parquet(out / "runs" / f"{s}.parquet")
        t_ns = to_ns(df["t"].to_numpy())
        for sig in recording.signals(s, df):
            ent = f"/simulation/{s}/{sig}"
            expected.add(ent)
            t, v = series[ent]
            np.testing.assert_array_equal(t, t_ns)
            np.testing.assert_array_equal(v, df[sig].to_numpy())  # exact, NaN == NaN
        for sig in softsmc.get_scheme(s).absent:
            assert f"/simulation/{s}/{sig}" not in series
    assert set(series) == expected


def test_rrd_verify_passes(reduced):
    out, _, _ = reduced
    exe = Path(sys.executable).with_name("rerun")
    if not exe.exists():
        exe = shutil.which("rerun")
    if exe is None:
        pytest.skip("rerun CLI not found")
    proc = subprocess.run([str(exe), "rrd", "verify", str(out / "recordings" / "simulation.rrd")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


def _static_text(path, entity: str, component: str) -> list[str]:
    found = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == entity and chunk.is_static:
            batch = chunk.to_record_batch()
            if component in batch.schema.names:
                found += [x for row in batch.column(component).to_pylist() for x in (row or [])]
    return found


def test_table2_document_and_config_property(reduced):
    out, cfg, _ = reduced
    path = out / "recordings" / "simulation.rrd"
    docs = _static_text(path, "/simulation/table2", "TextDocument:text")
    assert docs == [tables.to_markdown(tables.table2_from_dir(out))]
    media = _static_text(path, "/simulation/table2", "TextDocument:media_type")
    assert media == ["text/markdown"]
    (cfg_json,) = _static_text(path, "/__properties/config", "json")
    assert json.loads(cfg_json)["simulation"] == cfg["simulation"]
    (dt,) = _static_text(path, "/__properties/settings", "simulation.dt")
    assert dt == cfg["simulation"]["dt"]


def test_series_are_named_and_coloured_per_scheme(reduced):
    out, cfg, _ = reduced
    path = out / "recordings" / "simulation.rrd"
    for s in cfg.schemes:
        spec = softsmc.get_scheme(s)
        assert _static_text(path, f"/simulation/{s}/p", "SeriesLines:names") == [spec.label]
        colors = _static_text(path, f"/simulation/{s}/p", "SeriesLines:colors")
        rgba = int(spec.color.lstrip("#"), 16) << 8 | 0xFF
        assert colors == [rgba]


def test_blueprint_has_one_view_per_figure(reduced):
    out, _, _ = reduced
    reader = RrdReader(out / "recordings" / "simulation.rrd")
    (bp,) = reader.blueprints()
    names = []
    for chunk in reader.stream(store=bp):
        batch = chunk.to_record_batch()
        for col in ("ViewBlueprint:display_name", "ContainerBlueprint:display_name"):
            if col in batch.schema.names:
                names += [x for row in batch.column(col).to_pylist() for x in (row or [])]
    for fig in ("Fig. 3", "Fig. 4", "Fig. 5", "Fig. 6", "Fig. 7", "Fig. 8", "Table 2"):
        assert any(n.startswith(fig) for n in names), (fig, names)
