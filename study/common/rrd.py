"""Rerun helpers shared by the pipelines (rerun-sdk 0.41).

Recordings never spawn a viewer: the stream saves to a file and is closed (footer
written) when the ``with`` block ends, also on error. Long series go through
``send_columns`` with an integer-nanosecond ``time`` timeline.

**Determinism.** The same inputs give the same decoded recording: the recording id is
the caller's (derived from the run), no ``RecordingInfo:start_time`` property is sent
(``send_properties=False``), the blueprint's views and containers get ids derived from
their place in the layout (:func:`stable_ids`, uuid5) and the blueprint stream is written
without its ``log_time`` timeline (:func:`blueprint_storage`). What rerun 0.41 still
makes differ from one write to the next, and cannot be set from the Python SDK: every
chunk id and row id (TUIDs: a wall-clock nanosecond time plus a counter, minted by the
SDK), the blueprint store's id (``new_blueprint`` takes none) and, through them, the
compressed bytes and the file length. ``test_same_inputs_give_the_same_recording``
(``tests/study/test_recording.py``) checks the decoded content (every entity, component and
value, blueprint included) instead.
"""

from __future__ import annotations

import contextlib
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

TIMELINE = "time"
#: namespace of the blueprint's view and container ids (uuid5 of the recording id and the element's place)
ID_NAMESPACE = uuid.UUID("6c1f3a52-5f0e-4d1b-9a61-1f2c3b4d5e6f")


def to_ns(t_s) -> np.ndarray:
    """Seconds to integer nanoseconds, rounded (float seconds would be truncated by Rerun)."""
    return np.round(np.asarray(t_s, dtype=np.float64) * 1e9).astype(np.int64)


def time_column(t_s) -> rr.TimeColumn:
    """The ``time`` timeline (a duration, integer nanoseconds) of sample times ``t_s`` (s)."""
    return rr.TimeColumn(TIMELINE, duration=to_ns(t_s).astype("timedelta64[ns]"))


@contextlib.contextmanager
def recording(path: str | Path, application_id: str, recording_id: str, blueprint=None) -> Iterator[rr.RecordingStream]:
    """Open a recording stream saving to ``path``; it is flushed and closed on exit."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with rr.RecordingStream(application_id, recording_id=recording_id, send_properties=False) as rec:
        if blueprint is None:
            rec.save(str(path))
        else:
            from rerun_bindings import save

            save(str(path), default_blueprint=blueprint_storage(application_id, recording_id, blueprint),
                 recording=rec.to_native())
        yield rec


def stable_ids(bp: rrb.Blueprint, seed: str) -> rrb.Blueprint:
    """Give every container and view of ``bp`` an id derived from ``seed`` and its place (uuid5), in place.

    The SDK draws them at random (``uuid4``); derived ids make the blueprint of a recording
    the same on every write.
    """

    def walk(item, where: str) -> None:
        if hasattr(item, "id"):
            item.id = uuid.uuid5(ID_NAMESPACE, f"{seed}/{where}")
        for i, child in enumerate(getattr(item, "contents", None) or []):
            if isinstance(child, rrb.Container | rrb.View):
                walk(child, f"{where}/{i}")

    walk(bp.root_container, "root")
    return bp


def blueprint_storage(application_id: str, recording_id: str, blueprint):
    """The blueprint as the in-memory stream ``save`` embeds: stable ids, no ``log_time`` timeline.

    The same steps as rerun 0.41's ``create_in_memory_blueprint``, with ``set_log_time_enabled(False)``.
    """
    from rerun_bindings import new_blueprint, set_log_time_enabled

    bp = stable_ids(blueprint.to_blueprint(), recording_id)
    stream = rr.RecordingStream._from_native(new_blueprint(application_id=application_id, make_default=False,
                                                           make_thread_default=False, default_enabled=True))
    set_log_time_enabled(False, recording=stream.to_native())
    stream.set_time("blueprint", sequence=0)
    bp._log_to_stream(stream)
    return stream.memory_recording().storage


def envelope(values, bucket: int) -> np.ndarray:
    """Indices of the samples kept when a series is decimated for the recording: per ``bucket`` consecutive
    samples, the smallest and the largest (and the first NaN, which the viewer draws as a gap), plus the
    first and last sample. Kept samples are the table's own (time, value) pairs, so the envelope, the
    extremes and the end values are exact; ``bucket <= 1`` keeps every sample."""
    v = np.asarray(values, dtype=np.float64)
    m = len(v)
    if bucket <= 1 or m <= 2 * bucket:
        return np.arange(m)
    nb = -(-m // bucket)
    padded = np.full(nb * bucket, np.nan)
    padded[:m] = v
    b = padded.reshape(nb, bucket)
    nan = np.isnan(b)
    nan[-1, m - (nb - 1) * bucket:] = False  # the padding is no gap
    base = np.arange(nb) * bucket
    lo = np.where(np.isnan(b), np.inf, b).argmin(axis=1)
    hi = np.where(np.isnan(b), -np.inf, b).argmax(axis=1)
    gaps = base[nan.any(axis=1)] + nan[nan.any(axis=1)].argmax(axis=1)
    keep = np.concatenate([[0, m - 1], base + lo, base + hi, gaps])
    return np.unique(keep[keep < m])


def send_series(rec: rr.RecordingStream, entity: str, t_s, values, *, name: str | None = None,
                color: str | None = None, width: float | None = None, aggregation: str | None = None) -> None:
    """Log one scalar series at once (``send_columns``), with optional static styling.

    ``aggregation`` is the viewer's policy when several samples fall on one pixel
    (``rr.components.AggregationPolicy``: "MinMax" keeps a chattering signal's band and a
    surface's initial value; the viewer's default averages them away).
    """
    values = np.asarray(values, dtype=np.float64)
    if name is not None or color is not None or aggregation is not None:
        kwargs = {}
        if name is not None:
            kwargs["names"] = name
        if color is not None:
            kwargs["colors"] = hex_to_rgb(color)
        if width is not None:
            kwargs["widths"] = width
        if aggregation is not None:
            kwargs["aggregation_policy"] = aggregation
        rec.log(entity, rr.SeriesLines(**kwargs), static=True)
    rec.send_columns(entity, indexes=[time_column(t_s)], columns=rr.Scalars.columns(scalars=values))


def hex_to_rgb(color: str) -> tuple[int, int, int]:
    c = color.lstrip("#")
    return int(c[0:2], 16), int(c[2:4], 16), int(c[4:6], 16)
