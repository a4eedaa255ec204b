"""Paints and materials: what each surface reflects, and what glows under UV.

Everything is linear BGR, per unit of lamp output at the camera's nominal
exposure (see :data:`K` in :mod:`.optics`):

- a *reflectance* (0-1 per channel) says what a surface returns of white
  light, of the room's light and of the UV lamp's visible leak;
- a *glow* says what a fluorescent surface emits per unit of UV.

A fluorescent paint is a transparent film. It glows in its own colour, and
how brightly depends on what is under it: half of the light it emits goes
down into the surface, which returns what it reflects, and the UV that
passes through the film is reflected back up for a second pass. Paint on a
black cable therefore glows at about a quarter of the same coat on white
(:func:`substrate_gain`). Under white light the film tints the surface a
little toward its glow colour: nearly invisible, as the paper describes.
"""

from __future__ import annotations

import colorsys
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "BRIGHTENER_GLOW",
    "CLASS_KINDS",
    "DARK_GLOW",
    "DEFAULT_PAINTS",
    "NAMED_GLOWS",
    "Paint",
    "lookalike_reflectance",
    "resolve_paints",
    "substrate_gain",
]

#: Glow of the named paints at full coat on a white surface, BGR. OpenCV
#: hues: red ~6, orange ~15, yellow ~30, green ~78, blue ~121, pink ~160.
#: Yellow is the dimmest: the sim's towel is painted all over with it, and
#: its UV frames must stay darker than white-lit ones.
NAMED_GLOWS: dict[str, tuple[float, float, float]] = {
    "red": (0.08, 0.25, 0.92),
    "orange": (0.06, 0.50, 0.95),
    "yellow": (0.07, 0.75, 0.74),
    "green": (0.56, 0.88, 0.08),
    "blue": (0.95, 0.20, 0.22),
    "pink": (0.66, 0.14, 0.92),
}

#: What the renderer can paint: the class each kind of painted part is labelled as.
#: ``towel`` is the whole visible cloth (its corner dots included),
#: ``towel_corner`` a dot of paint on each corner (keypoints at the dots'
#: centres), ``cable`` and ``needle`` the whole part.
CLASS_KINDS = ("towel", "towel_corner", "cable", "needle")

#: The embedded simulated rig's paints: the towel yellow all over, its
#: corner dots pink on top, cables green, needles red. None is blue: white
#: cloth and paper glow blue too, as brightly as paint on a dark surface.
DEFAULT_PAINTS: dict[str, str] = {"towel": "yellow", "towel_corner": "pink", "cable": "green", "needle": "red"}

#: Optical brighteners in white cloth and paper glow blue (OpenCV H ~114),
#: per unit of the material's whiteness.
BRIGHTENER_GLOW = (0.34, 0.16, 0.10)
#: Some dark plastics and rubbers glow faintly.
DARK_GLOW = (0.025, 0.045, 0.03)
#: How much a film tints the surface under white light (a few levels).
TINT_ALPHA = 0.04


@dataclass(frozen=True, slots=True)
class Paint:
    """One class's paint: a name for people and its glow colour."""

    name: str
    glow: tuple[float, float, float]

    @property
    def tint(self) -> tuple[float, float, float]:
        """The colour the dried film pulls a surface toward under white light."""
        peak = max(self.glow)
        b, g, r = (0.5 + 0.5 * c / peak for c in self.glow)
        return (b, g, r)


def glow_of(colour: str | float) -> tuple[str, tuple[float, float, float]]:
    """A paint's name and glow from a colour name or an OpenCV hue (0-180)."""
    if isinstance(colour, str):
        key = colour.strip().lower()
        if key in NAMED_GLOWS:
            return key, NAMED_GLOWS[key]
        try:
            hue = float(key)
        except ValueError:
            raise ValueError(
                f"unknown paint colour {colour!r}; expected one of {', '.join(NAMED_GLOWS)} or an OpenCV hue 0-180"
            ) from None
    else:
        hue = float(colour)
    if not (math.isfinite(hue) and 0 <= hue <= 180):
        raise ValueError(f"a paint hue must be an OpenCV hue 0-180, got {colour!r}")
    r, g, b = colorsys.hsv_to_rgb((hue % 180) / 180.0, 0.9, 0.92)
    return f"hue{hue:g}", (b, g, r)


def resolve_paints(paints: Mapping[Any, str | float | int] | None) -> dict[str, Paint]:
    """Class name to :class:`Paint`, in :data:`CLASS_KINDS` order; ``None`` gives the defaults."""
    chosen = DEFAULT_PAINTS if paints is None else paints
    unknown = [c for c in chosen if c not in CLASS_KINDS]
    if unknown:
        raise ValueError(f"cannot paint {', '.join(map(repr, unknown))}; the renderer paints {', '.join(CLASS_KINDS)}")
    out: dict[str, Paint] = {}
    for cls in CLASS_KINDS:
        if cls in chosen:
            name, glow = glow_of(chosen[cls])
            out[cls] = Paint(name, glow)
    return out


def substrate_gain(reflectance: np.ndarray) -> np.ndarray:
    """How brightly a film glows on a surface, relative to the same coat on white.

    Half the emitted light goes down and comes back by the surface's visible
    reflectance; the UV that crosses the film comes back by its UV
    reflectance, taken as its visible grey. Both halves matter, so black
    gives about a third and white 1.
    """
    grey = np.asarray(reflectance, np.float32).mean(axis=-1)
    return ((0.5 + 0.5 * grey) * (0.65 + 0.35 * grey)).astype(np.float32)


def lookalike_reflectance(glow: tuple[float, float, float]) -> tuple[float, float, float]:
    """An inert surface that looks like the paint's glow under white light.

    Same hue, bright and saturated: a red block beside red needles, a
    yellow block beside yellow paint. It does not fluoresce; under UV it
    shows only what it reflects of the lamp's leak and the room's light.
    """
    peak = max(glow)
    b, g, r = (0.05 + 0.8 * c / peak for c in glow)
    return (b, g, r)
