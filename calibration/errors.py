"""Errors and warnings raised by the calibration package."""

from __future__ import annotations


class CalibrationError(ValueError):
    """A user-facing problem with the input (file, data or option).

    The command line prints ``error: <message>`` for it and exits non-zero,
    without a traceback. The message names the file and the problem.
    """


class OutOfRangeWarning(UserWarning):
    """A voltage passed to a calibration lies outside its valid (fitted) range."""


class PartialDetectionWarning(UserWarning):
    """Some video frames gave no angle (marker or dot not found)."""
