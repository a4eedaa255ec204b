"""Frame statistics the sequencer decides with: brightness, ratios, motion.

Everything works on a small luma thumbnail (block-averaged, so thin painted
structures still register and sensor noise shrinks), computed once per
frame in well under a millisecond.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from luvd.cameras.base import Frame

#: Thumbnail width; height follows the aspect ratio.
THUMB_WIDTH = 160
#: Thumbnail pixels at or above this are treated as saturated.
SATURATED = 250.0


@dataclass(frozen=True, slots=True)
class Look:
    """A frame with the statistics every decision needs."""

    frame: Frame
    thumb: np.ndarray  # float32 luma, block averaged
    level: float  # mean of thumb

    @property
    def t_start(self) -> float:
        return self.frame.t_start


def look(frame: Frame) -> Look:
    image = frame.image
    h, w = image.shape[:2]
    tw = min(THUMB_WIDTH, w)
    th = max(1, round(h * tw / w))
    gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    thumb = cv2.resize(gray, (tw, th), interpolation=cv2.INTER_AREA).astype(np.float32)
    return Look(frame, thumb, float(thumb.mean()))


def ratio(a: Look, b: Look, *, ignore: np.ndarray | None = None) -> float:
    """Brightness of ``b`` relative to ``a`` over pixels unsaturated in both.

    Saturated pixels would make a longer exposure look less bright than it
    is, so they are left out; a frame that is saturated everywhere falls back
    to the plain means. Pixels set in ``ignore`` (a thumbnail-sized mask) are
    left out too, unless that would leave none.
    """
    ok = (a.thumb < SATURATED) & (b.thumb < SATURATED)
    if ignore is not None and (ok & ~ignore).any():
        ok &= ~ignore
    sa = float(a.thumb[ok].sum()) if ok.any() else a.level * a.thumb.size
    sb = float(b.thumb[ok].sum()) if ok.any() else b.level * b.thumb.size
    return sb / sa if sa > 1e-6 else (0.0 if sb <= 1e-6 else float("inf"))


def motion(a: Look, b: Look, *, gain: float, threshold: float, ignore: np.ndarray | None = None) -> float:
    """Fraction of the image that changed between two frames of one lighting.

    ``gain`` scales ``a`` into ``b``'s exposure. A pixel counts as changed when
    it differs by more than ``threshold`` levels (in the brighter frame's
    units) or three noise deviations, whichever is larger; the noise is
    estimated from the difference image itself, so the test stays fair when
    a short exposure is compared. Pixels set in ``ignore`` (a thumbnail-sized
    mask) are left out.
    """
    scaled = a.thumb * gain
    ok = (scaled < SATURATED) & (b.thumb < SATURATED)
    if ignore is not None:
        ok &= ~ignore
    diff = np.abs(b.thumb - scaled)[ok]
    if diff.size == 0:
        return 0.0
    noise = float(np.median(diff)) / 0.6745  # |N(0, s)| has median 0.6745 s
    limit = max(threshold * min(gain, 1.0), 3.0 * noise, 1.0)
    return float(np.count_nonzero(diff > limit)) / diff.size


def glowing(uv: Look, std: Look | None = None, *, factor: float = 3.0) -> np.ndarray:
    """Thumbnail pixels that glow under UV: paint, white cloth, fluorescing stuff.

    A frame caught while UV was coming on carries part of that glow, which
    is not motion; comparisons across the switch leave these pixels out.
    A pixel glows when it is ``factor`` times the UV frame's median, or,
    given the std frame, when it is brighter under UV than its reflectance
    explains by ``factor``: the lamps' leak lights every surface a little,
    so dim paint on a dark part may be no brighter than a white table, but
    it is far brighter than the table for what it reflects. The mask is
    dilated by one pixel so glow edges are left out too.
    """
    level = max(float(np.median(uv.thumb)), 1.0)
    mask = uv.thumb > factor * level
    if std is not None and std.thumb.shape == uv.thumb.shape:
        r = uv.thumb / np.maximum(std.thumb, 2.0)
        mask |= (uv.thumb > 0.75 * level) & (r > factor * max(float(np.median(r)), 1e-3))
    return cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
