"""Automatic calibration of a camera's labels: ``luvd calibrate``.

The paper picked the UV exposure by sweeping it by hand and the HSV
thresholds from a sample image, and named doing both automatically as future
work. This measures every rule of ``[labels]`` from a few pairs of the rig,
pooled (each a std frame and UV frames of one still scene at the rig's
exposures), taken from a running daemon or read from a pair folder, and
writes them into the rig file. ``luvd calibrate``, which can also ask a
running daemon for pairs, is a client program: :mod:`luvd_clients.calibrate`. Pooling matters: one scene rarely shows every
background, look-alike, brightener and dim paint the next one will.

The package, one module per step:

- :mod:`.sweep`: the frames of each pair, read from and written to PNG files;
- :mod:`.exposure`: which UV exposure separates paint best;
- :mod:`.glow`: the leak model, fluorescence, brighteners and paint;
- :mod:`.peaks`: the paints' hue peaks, and which class each belongs to;
- :mod:`.blur`: the lens blur from the edges, and the cut it calls for on parts of each width;
- :mod:`.picks`: one class's rules from its paint;
- :mod:`.thresholds`: all of it over the pooled pairs, :func:`calibrate`, its
  :class:`Calibration` and the leave-one-out estimate;
- :mod:`.hues`: colours as OpenCV hues, and the ``--class NAME=COLOUR[:keypoints]`` hints;
- :mod:`.rigfile`: the rules written into a rig file in place, comments kept;
- :mod:`.report`: a picture of what was picked and why;
- :mod:`.errors`: what goes wrong, as messages that say what to change.
"""

from luvd.labelling.calibrate.errors import CalibrationError, NoGlowError
from luvd.labelling.calibrate.hues import COLOUR_HUES, parse_hints
from luvd.labelling.calibrate.report import render_report, save_report
from luvd.labelling.calibrate.rigfile import labels_section, update_rig_text, write_labels
from luvd.labelling.calibrate.sweep import Sweep, load_pairs, load_sweep, save_sweeps
from luvd.labelling.calibrate.thresholds import Calibration, ClassPick, ExposureScore, HuePeak, calibrate

__all__ = [
    "COLOUR_HUES",
    "Calibration",
    "CalibrationError",
    "ClassPick",
    "ExposureScore",
    "HuePeak",
    "NoGlowError",
    "Sweep",
    "calibrate",
    "labels_section",
    "load_pairs",
    "load_sweep",
    "parse_hints",
    "render_report",
    "save_report",
    "save_sweeps",
    "update_rig_text",
    "write_labels",
]
