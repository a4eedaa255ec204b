"""Display-only pictures for the viewer: small JPEGs of frames and PNG overlays of masks.

Everything here is for eyes, never for data. Frames are shrunk and JPEG'd
(a 640-pixel preview is tens of kilobytes instead of a megabyte raw), so a
browser on the lab's Wi-Fi keeps up and the viewer's CPU stays small next
to the daemon's. Masks are PNG with an alpha channel, drawn over the
preview by the browser, so hiding them costs no re-encoding.

Each class keeps one colour wherever it shows (prediction, label, strip):
a :class:`Palette` hands out colours by class name, the rig's label classes
first in the rig file's order, so a model and a labeller that order their
classes differently still agree, and the same rig file gives the same
colours every run.
"""

from __future__ import annotations

import threading
from collections.abc import Iterable, Mapping, Sequence

import cv2
import numpy as np

from ..infer import as_bgr8

#: Distinct, saturated colours that read on a grey table and a white cloth (BGR).
PALETTE: tuple[tuple[int, int, int], ...] = (
    (0, 200, 255),  # amber
    (255, 80, 200),  # violet
    (80, 255, 80),  # green
    (255, 160, 0),  # sky blue
    (60, 60, 255),  # red
    (255, 255, 0),  # cyan
    (180, 0, 255),  # magenta
    (0, 255, 200),  # lime
)
#: How opaque a mask's fill is; its outline is drawn solid.
FILL_ALPHA = 110


class Palette:
    """Class name to colour: distinct colours in order of first sight, then round again.

    Shared by the preview threads, hence the lock: two threads meeting a
    new class at once must not give it two colours.
    """

    def __init__(self, names: Iterable[str] = ()) -> None:
        self._colours: dict[str, tuple[int, int, int]] = {}
        self._lock = threading.Lock()
        for name in names:
            self.bgr(name)

    def bgr(self, name: str) -> tuple[int, int, int]:
        """The BGR colour of class ``name``."""
        with self._lock:
            colour = self._colours.get(name)
            if colour is None:
                colour = self._colours[name] = PALETTE[len(self._colours) % len(PALETTE)]
            return colour

    def css(self, name: str) -> str:
        """The colour as the ``#rrggbb`` a web page takes."""
        b, g, r = self.bgr(name)
        return f"#{r:02x}{g:02x}{b:02x}"


def fitted(shape: tuple[int, int], width: int) -> tuple[int, int]:
    """(h, w) of an image of ``shape`` (h, w) shrunk to at most ``width`` across, its aspect kept."""
    h, w = shape
    if w <= width:
        return h, w
    return max(1, round(h * width / w)), width


def fit(image: np.ndarray, width: int) -> np.ndarray:
    """``image`` as 8-bit BGR, shrunk to at most ``width`` pixels across (never enlarged)."""
    bgr = as_bgr8(image)
    h, w = fitted(bgr.shape[:2], width)
    if (h, w) == bgr.shape[:2]:
        return np.ascontiguousarray(bgr)
    return cv2.resize(bgr, (w, h), interpolation=cv2.INTER_AREA)


def jpeg(image: np.ndarray, quality: int) -> bytes:
    """A JPEG file of an 8-bit BGR image."""
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError(f"OpenCV could not JPEG-encode an image of shape {image.shape}")
    return buf.tobytes()


def _shrunk(mask: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """A 0/255 mask at ``size`` (h, w); any pixel of a thin line survives the shrinking."""
    h, w = size
    if mask.shape == (h, w):
        return mask
    # INTER_AREA averages: a 1-px needle at a third of the size keeps a third
    # of its value, and "> 0" keeps it visible where nearest-neighbour drops it.
    small = cv2.resize(mask, (w, h), interpolation=cv2.INTER_AREA)
    return np.where(small > 0, np.uint8(255), np.uint8(0))


def overlay_png(
    palette: Palette,
    masks: Mapping[str, np.ndarray],
    size: tuple[int, int],
    points: Mapping[str, Sequence[tuple[float, float]]] | None = None,
) -> bytes:
    """A transparent PNG (h, w = ``size``) with each class's mask filled and outlined in its colour.

    ``points`` (keypoints, in the PNG's pixels) are drawn as rings, which
    stay visible where a keypoint model's mask is a few pixels across.
    """
    h, w = size
    rgba = np.zeros((h, w, 4), np.uint8)
    for name, mask in masks.items():
        m = _shrunk(mask, size)
        colour = palette.bgr(name)
        inside = m > 0
        rgba[inside, :3] = colour
        rgba[inside, 3] = np.maximum(rgba[inside, 3], FILL_ALPHA)
        contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(rgba, contours, -1, (*colour, 255), 1)
    for name, found in (points or {}).items():
        colour = palette.bgr(name)
        for x, y in found:
            cv2.circle(rgba, (round(x), round(y)), 5, (*colour, 255), 2, cv2.LINE_AA)
    ok, buf = cv2.imencode(".png", rgba)
    if not ok:
        raise ValueError(f"OpenCV could not PNG-encode an overlay of size {size}")
    return buf.tobytes()


def blend(palette: Palette, image: np.ndarray, masks: Mapping[str, np.ndarray]) -> np.ndarray:
    """``image`` (8-bit BGR) with each class's mask tinted and outlined in its colour, for a JPEG."""
    out = image.copy()
    size = image.shape[:2]
    a = FILL_ALPHA / 255.0
    for name, mask in masks.items():
        m = _shrunk(mask, size)
        colour = np.array(palette.bgr(name), np.float32)
        inside = m > 0
        out[inside] = (out[inside] * (1.0 - a) + colour * a).astype(np.uint8)
        contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(out, contours, -1, tuple(int(c) for c in colour), 1)
    return out
