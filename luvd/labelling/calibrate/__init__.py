"""Automatic UV exposure and HSV threshold picking: ``luvd calibrate``.

The paper picked the UV exposure by sweeping it by hand and the HSV
thresholds from a sample image, and named doing both automatically as future
work. This does both from one std frame and UV frames of the same still
scene at several exposures (a sweep), taken from a running daemon or from
PNG files, and writes the thresholds into the rig file's ``[labels]``.

What is paint, in three steps that need no threshold from the user:

1. *Fluorescent pixels.* A surface that does not fluoresce shows up in a UV
   frame only through ambient light and the lamps' violet leak, i.e. as its
   std frame scaled per channel. The scale is the median UV/std ratio of
   the pixels that do not glow: glow only adds light, so they are found
   from the lowest ratios up, however much of the scene is painted (a towel
   painted all over). Pixels far brighter than their scaled std value are
   fluorescent. Objects that merely *look* like a paint's glow (a red
   block) are bright in the std frame as well, so they are fully explained
   and never become candidates.
2. *Paint level.* Fluorescent is not yet paint: white materials glow a dim
   blue (optical brighteners) and some dark plastics glow weakly. Paint
   glows far brighter, so the glow (the UV frame less the reflection) of
   fluorescent pixels is split by Otsu, again and again on the upper part,
   while the two sides are well apart; what is left on top is paint. This is
   judged once for the whole sweep, on the longest exposure that clips
   almost no glow: clipping squeezes paint down toward the dimmer glows.
   (A paint glowing less than about half as bright as the brightest paint
   falls below that level: calibrate it on its own.)
3. *Hue peaks, then floors.* The hue histogram of saturated paint pixels has
   one peak per paint. Each peak gets a hue interval from its own spread, and
   V and S floors in the middle of the widest empty stretch between the paint
   and everything else in that hue band (the cloth, the paint's halo, the
   look-alike blocks), so that noise on either side does not cross them.

The exposure picked is the one where paint stands furthest above the
brightest non-paint pixels, less a penalty for paint clipped at 255 (clipped
glow loses its hue). Thresholds are then picked on that frame.

The package, one module per step:

- :mod:`.sweep`: the frames calibration works on, read from and written to PNG files;
- :mod:`.live`: a sweep captured from a running daemon;
- :mod:`.hues`: colours as OpenCV hues, and the ``--class NAME=COLOUR`` hints;
- :mod:`.thresholds`: the method above, :func:`calibrate` and its :class:`Calibration`;
- :mod:`.rigfile`: the thresholds written into a rig file in place, comments kept;
- :mod:`.report`: a picture of what was picked and why;
- :mod:`.command`: ``luvd calibrate`` on the command line;
- :mod:`.errors`: what goes wrong, as messages that say what to change.
"""

from .command import add_command
from .errors import CalibrationError, NoGlowError
from .hues import COLOUR_HUES, parse_hints
from .live import capture_sweep
from .report import render_report, save_report
from .rigfile import labels_section, update_rig_text, write_labels
from .sweep import Sweep, load_sweep, load_sweep_dir, save_sweep
from .thresholds import Calibration, ClassPick, ExposureScore, HuePeak, calibrate

__all__ = [
    "COLOUR_HUES",
    "Calibration",
    "CalibrationError",
    "ClassPick",
    "ExposureScore",
    "HuePeak",
    "NoGlowError",
    "Sweep",
    "add_command",
    "calibrate",
    "capture_sweep",
    "labels_section",
    "load_sweep",
    "load_sweep_dir",
    "parse_hints",
    "render_report",
    "save_report",
    "save_sweep",
    "update_rig_text",
    "write_labels",
]
