"""Errors and warnings raised by the calibration package."""

from __future__ import annotations


class CalibrationError(ValueError):
    """A user-facing problem with the input (file, data or option).

    The command line prints it as one line ``error: <message>`` and exits with status 2,
    without a traceback (:func:`study.cli.run_main`, the same as ``python -m study``). The
    message names the file, key or value and what is expected.
    """


class OutOfRangeWarning(UserWarning):
    """A voltage passed to a calibration lies outside its valid (fitted) range."""


class PartialDetectionWarning(UserWarning):
    """Some video frames gave no angle (marker or dot not found)."""
