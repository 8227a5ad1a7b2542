"""Reading a real ``.rrd`` back in tests: one reader of static components, temporal scalar series and
blueprint components, shared by the simulation, experiment and calibration recording tests."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
from rerun.chunk import RrdReader


def _flat(batch, column: str) -> list:
    return [x for row in batch.column(column).to_pylist() for x in (row or [])]


def static_by_entity(path, component: str) -> dict[str, list]:
    """entity -> every value of a static ``component`` logged there, in one pass over the file."""
    out: dict[str, list] = {}
    for chunk in RrdReader(path).stream().filter(is_static=True, components=component):
        batch = chunk.to_record_batch()
        if component in batch.schema.names:
            out.setdefault(chunk.entity_path, []).extend(_flat(batch, component))
    return out


def static_values(path, entity: str, component: str) -> list:
    """Every value of a static ``component`` (e.g. ``"SeriesLines:names"``) logged at ``entity``."""
    out = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == entity and chunk.is_static:
            batch = chunk.to_record_batch()
            if component in batch.schema.names:
                out += _flat(batch, component)
    return out


def series(path, entity: str) -> tuple[np.ndarray, np.ndarray]:
    """(time in s, values) of the temporal ``Scalars`` of ``entity`` on the ``time`` timeline, in time order."""
    t, v = [], []
    for chunk in RrdReader(path).stream().filter(content=entity, components="Scalars:scalars", is_static=False):
        batch = chunk.to_record_batch()
        t.append(batch.column("time").cast(pa.int64()).to_numpy())
        v.append(batch.column("Scalars:scalars").flatten().to_numpy(zero_copy_only=False))
    if not t:
        return np.zeros(0), np.zeros(0)
    t, v = np.concatenate(t), np.concatenate(v)
    order = np.argsort(t, kind="stable")
    return t[order] / 1e9, v[order]


def blueprint_values(path, column: str, entity: str | None = None, *, with_entity: bool = False) -> list:
    """Every value of blueprint ``column`` (of ``entity`` only, if given); ``(entity_path, value)`` pairs
    with ``with_entity``."""
    reader = RrdReader(path)
    (bp,) = reader.blueprints()
    found = []
    for chunk in reader.stream(store=bp):
        batch = chunk.to_record_batch()
        if column in batch.schema.names and (entity is None or chunk.entity_path == entity):
            values = _flat(batch, column)
            found += [(chunk.entity_path, x) for x in values] if with_entity else values
    return found


def content(path) -> list[tuple]:
    """The decoded content of a recording, blueprint included, without what rerun mints per write.

    One entry per chunk: (store kind, entity path, static, column names, values), the row-id
    column and the chunk id (TUIDs: wall-clock time and a counter) left out; every other
    column, timelines and component values, is kept. Sorted, so two writes of the same
    inputs compare equal exactly when they hold the same data.
    """
    reader = RrdReader(path)
    out = []
    for kind, stores in (("recording", reader.recordings()), ("blueprint", reader.blueprints())):
        for store in stores:
            for chunk in reader.stream(store=store):
                batch = chunk.to_record_batch()
                names = [n for n in batch.schema.names if not n.endswith("RowId")]
                values = tuple(_digest(batch.column(n)) for n in names)
                out.append((kind, chunk.entity_path, chunk.is_static, tuple(names), values))
    return sorted(out)


def _digest(column) -> str:
    """A digest of one Arrow column's type and values (its IPC serialisation, field metadata dropped)."""
    import hashlib

    batch = pa.RecordBatch.from_arrays([column], names=["c"])
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, batch.schema) as writer:
        writer.write_batch(batch)
    return hashlib.sha256(sink.getvalue().to_pybytes()).hexdigest()


def store_ids(path) -> dict[str, list[str]]:
    """Application and recording ids of the stores of a recording (``recordings``, ``blueprints``)."""
    reader = RrdReader(path)
    return {"recordings": [str(s) for s in reader.recordings()], "blueprints": [str(s) for s in reader.blueprints()]}
