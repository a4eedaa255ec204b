"""Synthetic LUV scenes with exact ground truth, rendered from the physics of the rig.

LUV paints objects with transparent paint that fluoresces under 365 nm UV:
nearly invisible under white light, glowing in its own colour under UV.
The simulator is honest about what makes that hard to label, so that it
does not flatter the labeller:

- :mod:`.raster`: geometry at 16 samples per pixel, exact occlusion, and
  ground truth as the pixels more than half covered by visible paint;
- :mod:`.paints`: paints (configurable per rig), brighteners, dark
  substrates on which paint glows dimly, and inert look-alikes;
- :mod:`.layout`: what lies on the table for each task;
- :mod:`.optics`: uneven UV lamps and their visible leak, vignetting, lens
  blur and flare, shot and read noise;
- :mod:`.model`: the :class:`Scene` and :func:`generate_scene`.

A frame is a linear mix of the scene's ``white`` and ``uv`` layers
(:func:`render`), so a frame taken while one lamp ramps down and the other
up is a partial mix, as a real camera sees during a lamp transition.
"""

from luvd.scenes.layout import TASKS
from luvd.scenes.model import Scene, generate_scene
from luvd.scenes.optics import K, Optics, render
from luvd.scenes.paints import CLASS_KINDS, DEFAULT_PAINTS, NAMED_GLOWS, Paint, resolve_paints

#: The simulated rig's class -> paint colour (kept under its old name for callers that list classes).
PAINTS = DEFAULT_PAINTS

__all__ = [
    "CLASS_KINDS",
    "DEFAULT_PAINTS",
    "NAMED_GLOWS",
    "PAINTS",
    "TASKS",
    "K",
    "Optics",
    "Paint",
    "Scene",
    "generate_scene",
    "render",
    "resolve_paints",
]
