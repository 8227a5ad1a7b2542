"""The control loop's per-tick log: preallocated columns, handed to the sinks a chunk at a time.

Each tick of :func:`study.experiment.rig.loop.run_loop` writes its values into slot ``i`` of one
preallocated Python list per column (no dict, no list growth, no I/O in the tick); every ``chunk`` ticks, and
when the loop ends however it ends, the filled slots go to the sinks as one block of columns
(``append_columns(block)``: column name -> list of that many values, in :data:`COLUMNS` order). A sink that
only has ``append(row)`` (a test's probe) gets the block's rows as dicts, one by one, at the same moment.
The logged data are the ones a row dict per tick gave: the same columns, values and order.
"""

from __future__ import annotations

#: the logged columns, in order (tests/study/experiment/rig: the parquet parts keep this order)
COLUMNS = ("tick", "t", "t_us", "wall_s", "compute_s", "angle", "flex_v", "pressure_v", "p_meas", "flags",
           "valves_applied", "seq", "qd", "qd_dot", "qd_ddot", "qh1", "qh2", "qh3", "z", "xi", "e1", "e2hat", "s",
           "u", "tau", "p_ctrl", "p_ref", "inflate", "exhaust", "setpoint", "q_true", "qdot_true", "p_true")


#: ticks per block (0.1 s at 200 Hz): what a crash can lose on top of a sink's own buffer
CHUNK = 20


class TickLog:
    """``chunk`` preallocated slots per column; :meth:`put` fills the next one, :meth:`flush` hands them out.

    Sinks with ``append_columns`` get blocks; the others (``append(row)`` only) get each row at once, as a
    dict, in :meth:`put`: a probe that acts on a tick (a test's stall) still sees it when it happens.
    """

    def __init__(self, sinks, chunk: int = CHUNK) -> None:
        self.block_sinks = tuple(s for s in sinks if hasattr(s, "append_columns"))
        self.row_sinks = tuple(s for s in sinks if not hasattr(s, "append_columns"))
        self.chunk = max(1, int(chunk))
        self.cols = [[0] * self.chunk for _ in COLUMNS]
        self.n = 0
        self.rows = 0

    def put(self, values: tuple) -> None:
        """One tick's values, in :data:`COLUMNS` order."""
        i = self.n
        for col, v in zip(self.cols, values, strict=True):
            col[i] = v
        self.n = i + 1
        if self.row_sinks:
            row = dict(zip(COLUMNS, values, strict=True))
            for sink in self.row_sinks:
                sink.append(row)
        if self.n == self.chunk:
            self.flush()

    def flush(self) -> None:
        n = self.n
        if not n:
            return
        block = {name: col[:n] for name, col in zip(COLUMNS, self.cols, strict=True)}
        self.n = 0
        self.rows += n
        for sink in self.block_sinks:
            sink.append_columns(block)
