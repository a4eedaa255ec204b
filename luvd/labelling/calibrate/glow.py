"""What glows in the calibration pairs: the leak model, fluorescence, brighteners and paint.

Three steps that need no threshold from the user, pooled over every pair:

1. *The leak model.* A surface that does not fluoresce shows up under UV
   only through the room's light and the lamps' violet leak: as its std
   image scaled per channel. The scale is the median UV/std ratio of the
   pixels that do not glow, found from the lowest ratios up however much of
   the scenes is painted (:func:`~.exposure.leak_ratio`). This is the
   camera's :class:`~luvd.config.LeakModel`: the labeller subtracts it, so
   an inert red block or a red table is no longer red under UV.
2. *Fluorescence, and what is not paint.* Pixels far brighter than the leak
   explains fluoresce. White materials glow blue (optical brighteners):
   fluorescence of a blue to violet hue on a surface that is white in the
   std image is taken for brighteners and left out, never offered as paint.
   Dark plastics and a paint's halo glow far more weakly than paint: Otsu
   cuts them off while the two sides are far apart.
3. What is left is paint, and its hue histogram has one peak per paint
   (:mod:`.peaks`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from luvd.config import LabelConfig, LeakModel
from luvd.labelling.calibrate.exposure import FLUOR_MIN, FLUOR_SIGMAS, S_GLOW, HsvPlanes, leak_ratio, paint_level
from luvd.labelling.threshold import Labeller

__all__ = ["BRIGHTENER_HUES", "GlowModel", "PairGlow", "analyse"]

#: Optical brighteners in white materials glow in these OpenCV hues (blue to violet).
BRIGHTENER_HUES = (100, 135)
#: A surface is white in the std image when its smallest channel is at least
#: this share of its largest, and its largest at least ``WHITE_MIN``.
WHITE_BALANCE = 0.6
WHITE_MIN = 60
#: Away from blue only weak glow (dark materials, a paint's halo) competes:
#: a split must be this far apart to cut it off, so no paint is split.
WEAK_GLOW_RATIO = 8.0


@dataclass(frozen=True, slots=True, eq=False)
class PairGlow(HsvPlanes):
    """One calibration pair, as the labeller will see it and as calibration judges it."""

    name: str
    std: np.ndarray
    #: What the labeller thresholds: the fused UV exposures (or the picked one).
    image: np.ndarray
    #: ``image`` less the leak: the glow alone (what the labeller's rules see).
    glow: np.ndarray
    hsv: np.ndarray
    fluorescent: np.ndarray
    brightener: np.ndarray
    #: Fluorescent, not a brightener, saturated enough for a hue, at paint level.
    paint: np.ndarray


@dataclass(frozen=True, slots=True, eq=False)
class GlowModel:
    """The pooled judgement over every pair."""

    leak: LeakModel
    #: Noise of the glow image where nothing glows, in levels.
    sigma: float
    #: The glow V above which fluorescence is paint.
    level: int
    pairs: tuple[PairGlow, ...]
    brightener_px: int
    #: Pixels of non-fluorescent surfaces whose UV hue would have passed for paint without the leak model.
    explained_px: int


def analyse(pairs: Sequence[tuple[str, np.ndarray, np.ndarray]]) -> GlowModel:
    """Judge ``(name, std, labeller image)`` pairs together.

    Blue glow on a surface that is white under white light is always taken
    for brighteners, even when a class is blue: blue paint on white things
    cannot be told from them, and is better left out than invented.
    """
    stds = [p[1] for p in pairs]
    images = [p[2] for p in pairs]
    ratio, dim = leak_ratio(_stack(stds), _stack(images))
    leak = LeakModel(ratio=(round(float(ratio[0]), 4), round(float(ratio[1]), 4), round(float(ratio[2]), 4)))
    labeller = Labeller(LabelConfig(), leak)
    glows = [labeller.glow(img, std) for img, std in zip(images, stds)]
    resid = _stack(glows)[::2, ::2].max(axis=2).reshape(-1)[dim].astype(np.float32)
    sigma = max(1.0, 1.4826 * float(np.median(np.abs(resid - np.median(resid)))) + float(np.median(resid)))
    floor = max(FLUOR_SIGMAS * sigma, FLUOR_MIN)
    views = []
    explained = 0
    for (name, std, image), glow in zip(pairs, glows):
        hsv = cv2.cvtColor(glow, cv2.COLOR_BGR2HSV)
        v_img = image.max(axis=2)
        fluorescent = (hsv[..., 2] >= floor) & (hsv[..., 2] >= 0.5 * v_img)
        hue = hsv[..., 0]
        blue = (hue >= BRIGHTENER_HUES[0]) & (hue <= BRIGHTENER_HUES[1]) & (hsv[..., 1] >= S_GLOW // 2)
        lo, hi = std.min(axis=2), std.max(axis=2)
        white = (hi >= WHITE_MIN) & (lo >= WHITE_BALANCE * hi)
        views.append((name, std, image, glow, hsv, fluorescent, fluorescent & blue & white))
        raw = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
        explained += int(np.count_nonzero((raw[..., 2] >= floor) & (raw[..., 1] >= S_GLOW) & ~fluorescent))
    pool = np.concatenate([v[4][..., 2][v[5] & ~v[6] & (v[4][..., 1] >= S_GLOW)] for v in views])
    level = paint_level(pool, WEAK_GLOW_RATIO) if pool.size else 0
    out = []
    bright_px = 0
    for name, std, image, glow, hsv, fluorescent, brightener in views:
        paint = fluorescent & ~brightener & (hsv[..., 1] >= S_GLOW) & (hsv[..., 2] > level)
        bright_px += int(np.count_nonzero(brightener))
        out.append(PairGlow(name, std, image, glow, hsv, fluorescent, brightener, paint))
    return GlowModel(leak, sigma, int(level), tuple(out), bright_px, explained)


def _stack(images: Sequence[np.ndarray]) -> np.ndarray:
    """Pairs of any size, one above the other (narrower ones padded with black, which the leak fit skips)."""
    if len(images) == 1:
        return images[0]
    width = max(i.shape[1] for i in images)
    padded = [
        i if i.shape[1] == width else cv2.copyMakeBorder(i, 0, 0, 0, width - i.shape[1], cv2.BORDER_CONSTANT)
        for i in images
    ]
    return cv2.vconcat(padded)
