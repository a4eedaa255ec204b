"""What goes wrong in calibration: one exception family, so the CLI can print it as one line.

Every module of the package raises these, and ``luvd`` prints any
:class:`~luvd.errors.LuvdError` as a message rather than a traceback.
"""

from __future__ import annotations

from luvd.errors import LuvdError

__all__ = ["CalibrationError", "NoGlowError"]


class CalibrationError(LuvdError):
    """Calibration cannot run on this input: the message says what to change."""


class NoGlowError(CalibrationError):
    """The UV frames show no paint glowing."""
