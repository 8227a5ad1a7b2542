"""Quality gates of ``fit`` and ``--force`` (issue 13).

Each gate is a check on the data that, when it fails, means the calibration cannot be
trusted (table in ``docs/calibration.md``):

========================  =====================================================================
``time_unit``             the sensor clock is not in seconds (span 50x off the video's, step > 0.5 s)
``sync_score``            no credible cross-correlation peak (score below ``SyncSettings.min_score``)
``sync_edge``             the cross-correlation peak lies at the edge of the offset search
``sync_overlap``          the synchronised video covers less than ``SyncSettings.min_overlap`` of the sensor log
``angle_range``           the paired angles cover less than ``FitSettings.min_angle_range_deg``
``branch_points``         a ``--branches`` branch has too few points for the single curve's degree
``rmse``                  the model's residual RMSE exceeds ``--max-rmse``
========================  =====================================================================

Without ``--force`` a failing gate raises :class:`~calibration.errors.GateError` (one line,
exit 2, nothing written). With ``--force`` it is recorded instead, a warning line is printed
for it, the fit goes on, and ``calibration.json`` carries ``"gates": {"passed": false,
"failed": [...], "messages": {...}}``. :meth:`calibration.model.VoltageToAngle.load` then
refuses the file unless ``allow_failed_gates=True``, and warns loudly when allowed.

Errors that are not gates (non-finite samples, ``--sync fixed`` without ``--offset``, a
degree above the cap, no overlap in time, a constant voltage) are never forced: either
the input is malformed or nothing can be computed at all.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

from .errors import FailedGatesWarning, GateError

GATES = ("time_unit", "sync_score", "sync_edge", "sync_overlap", "angle_range", "branch_points", "rmse")


@dataclass
class GateLog:
    """Collects the quality gates of one fit (mutable: filled while the fit runs).

    Attributes
    ----------
    force : bool
        Record failing gates instead of raising.
    failed : dict[str, str]
        Gate name -> message, in the order they failed.
    """

    force: bool = False
    failed: dict[str, str] = field(default_factory=dict)

    def check(self, ok: bool, gate: str, message: str) -> bool:
        """Pass (True) or fail the gate: raise :class:`GateError`, or with ``force`` record and warn."""
        if gate not in GATES:
            raise ValueError(f"unknown gate {gate!r}")
        if ok:
            return True
        if not self.force:
            raise GateError(gate, message)
        self.failed[gate] = message
        warnings.warn(f"--force: quality gate '{gate}' FAILED, calibration written anyway and marked as "
                      f"failing: {message}", FailedGatesWarning, stacklevel=2)
        return False

    def to_dict(self) -> dict:
        """The ``gates`` entry of ``calibration.json``."""
        return {"passed": not self.failed, "failed": list(self.failed), "messages": dict(self.failed),
                "forced": bool(self.force and self.failed)}
