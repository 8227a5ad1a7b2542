"""The ``replay`` backend: a recorded experiment log fed back through the pipeline.

It returns the logged sensor samples in order (timestamps and raw voltages as
recorded, and the twin's true state when the log has it; the angle is recomputed from the flex voltage with the current
calibration, so a log can be re-run with a new calibration.json). Commands are
accepted and ignored. With the same calibration the controller sees exactly the
logged inputs, so the replayed run reproduces the original table.

``replay:PATH`` takes a run folder, its ``logs`` folder, or a ``--out`` folder of
runs (its latest run); a corrupt or foreign log part is refused with one line
naming the file.
"""

from __future__ import annotations

from pathlib import Path

from study.common.io import META_KEY, StudyError
from study.experiment.rig.interface import Conversion, EndOfLog, Rig, SensorSample
from study.experiment.rig.logs import LOG_COLUMNS, log_folder, read_log
from study.experiment.rig.sensors import AngleMap
from study.settings.experiment import TwinConfig

__all__ = ["ReplayRig", "log_folder", "logged_ticks"]


def logged_ticks(logs: Path, schemes) -> dict[str, int]:
    """Ticks each scheme's log holds (rows of its complete part files, read from the parquet footers only);
    0 for a scheme without a log. A corrupt part is refused with one line naming it."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = {}
    for scheme in schemes:
        n = 0
        for part in sorted((Path(logs) / scheme).glob("part-*.parquet")):
            try:
                f = pq.ParquetFile(part)
            except (pa.ArrowException, OSError) as exc:
                raise StudyError(f"log part {part} is not a readable parquet file ({str(exc)[:160]})") from None
            if META_KEY not in (f.schema_arrow.metadata or {}):
                raise StudyError(f"log part {part} is not a log part of this package (no softsmc metadata in it)")
            missing = [c for c in LOG_COLUMNS if c not in f.schema_arrow.names]
            if missing:
                raise StudyError(f"log part {part}: not a table of this package (missing column(s) "
                                 f"{', '.join(missing)})")
            n += f.metadata.num_rows
        out[scheme] = n
    return out


class ReplayRig(Rig):
    name = "replay"
    paced = False
    vent_acknowledged = None  # no actuator

    def __init__(self, path: str | Path, scheme: str, cfg: TwinConfig, calibration: AngleMap) -> None:
        folder = log_folder(path) / scheme
        if not folder.is_dir():
            raise StudyError(f"the log {folder.parent} has no run of scheme {scheme!r}")
        self.df = read_log(folder)
        self.conv = Conversion(cfg, calibration)
        self.i = 0
        cols = ["t_us", "flex_v", "pressure_v", "flags", "valves_applied", "q_true", "qdot_true", "p_true"]
        self._rows = list(zip(*(self.df[c].to_numpy() for c in cols), strict=True))

    def start(self, rate_hz: float) -> None:
        self.i = 0

    def read(self, timeout: float = 0.0) -> SensorSample:
        if self.i >= len(self._rows):
            raise EndOfLog(f"log ended after {self.i} samples")
        t_us, fv, pv, flags, valves, qt, vt, pt = self._rows[self.i]
        self.i += 1
        truth = {"q_true": float(qt), "qdot_true": float(vt), "p_true": float(pt)}  # NaN unless logged by the twin
        return self.conv.from_volts(int(t_us), float(fv), float(pv), int(flags), int(valves), self.i - 1, truth)

    def command(self, cmd) -> None:
        pass

    def vent(self) -> None:
        return None  # no actuator: nothing to vent, nothing acknowledged

    def close(self) -> None:
        pass
