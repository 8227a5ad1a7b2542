"""Errors and warnings raised by the calibration package."""

from __future__ import annotations


class CalibrationError(ValueError):
    """A user-facing problem with the input (file, data or option).

    The command line prints it as one line ``error: <message>`` and exits with status 2,
    without a traceback (:func:`study.common.cli.run_main`, the same as ``python -m study``). The
    message names the file, key or value and what is expected.
    """


class OutOfRangeWarning(UserWarning):
    """A voltage passed to a calibration lies outside its valid (fitted) range."""


class PartialDetectionWarning(UserWarning):
    """Some video frames gave no angle (marker or dot not found)."""


class GateError(CalibrationError):
    """A quality gate of ``fit`` failed (issue 13): the data cannot give a trustworthy calibration.

    ``gate`` names it (``time_unit``, ``sync_score``, ``sync_edge``, ``sync_overlap``, ``angle_range``,
    ``branch_points``, ``rmse``). ``fit --force`` writes the calibration anyway, marked as
    failing (:mod:`calibration.gates`); without it this is a one-line error like any other.
    """

    def __init__(self, gate: str, message: str) -> None:
        super().__init__(message)
        self.gate = gate


class FailedGatesWarning(UserWarning):
    """A calibration failed a quality gate and was written (or is being used) because of ``--force``."""
