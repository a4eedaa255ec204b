"""Colours as OpenCV hues: the hue circle, named colours, and ``--class NAME=COLOUR[:keypoints]``.

The analysis, the report and the command's hints all speak OpenCV's 8-bit
hue; the colour names are shared by the hints (``--class needle=red``) and
by the analysis naming paints that no class claims.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

from luvd.config.base import NAME_PATTERN
from luvd.labelling.calibrate.errors import CalibrationError

__all__ = ["COLOUR_HUES", "HUE_BINS", "parse_hints"]

HUE_BINS = 180  # OpenCV's 8-bit hue: 0-179

#: Nominal OpenCV hues for ``--class NAME=COLOUR`` hints and for naming
#: peaks that no class claims.
COLOUR_HUES: dict[str, int] = {
    "red": 5,
    "orange": 15,
    "yellow": 30,
    "lime": 45,
    "green": 70,
    "cyan": 95,
    "blue": 118,
    "violet": 138,
    "magenta": 152,
    "pink": 166,
}


def parse_hints(items: Sequence[str]) -> tuple[dict[str, float], dict[str, str]]:
    """``["needle=red", "corner=yellow:keypoints", "cable=78"]`` -> (class to OpenCV hue, class to kind).

    A class is a mask unless ``:keypoints`` follows its colour.
    """
    hints: dict[str, float] = {}
    kinds: dict[str, str] = {}
    for item in items:
        name, sep, colour = item.partition("=")
        name, colour = name.strip(), colour.strip().lower()
        colour, _, kind = colour.partition(":")
        kind = kind.strip() or "mask"
        if not sep or not name or not colour:
            raise CalibrationError(f"--class {item!r}: expected NAME=COLOUR[:keypoints], e.g. needle=red")
        if not re.fullmatch(NAME_PATTERN, name):
            raise CalibrationError(f"--class {item!r}: {name!r} is not a valid class name (1 to 64 of A-Z a-z 0-9 _ -)")
        if kind not in ("mask", "keypoints"):
            raise CalibrationError(f"--class {item!r}: the kind after ':' must be mask or keypoints, got {kind!r}")
        if name in hints:
            raise CalibrationError(f"--class {item!r}: class {name!r} is named twice")
        kinds[name] = kind
        if colour in COLOUR_HUES:
            hints[name] = float(COLOUR_HUES[colour])
            continue
        try:
            hue = float(colour)
        except ValueError:
            hue = math.nan
        if not 0 <= hue <= 180:
            raise CalibrationError(
                f"--class {item!r}: colour must be one of {', '.join(COLOUR_HUES)} or an OpenCV hue 0-180"
            )
        hints[name] = hue % HUE_BINS
    return hints, kinds
