"""Fusing a pair's UV exposures into the one image the thresholds see.

Paint glows over a wide range: on a dark cable it is barely above the noise
at the longest exposure, a thick coat on a white towel clips at it. The rig
therefore takes several UV exposures (100, 80, 60, 40, 20 in the original
code) and fuses them. Three methods, picked by ``labels.hdr``:

``first``
    The first exposure alone: what a single-exposure rig would label.
``mertens``
    The paper's Mertens exposure fusion (``cv2.createMergeMertens``) with the
    original code's weights: contrast 0.1, saturation 1, exposure 2. Its
    output is a blend, on no exposure's scale, so V floors tuned on a single
    frame only roughly hold; and it costs tens of milliseconds per pair.
``best``
    Per pixel, the longest exposure that is not saturated there, rescaled to
    the *first* exposure's scale (see :class:`Fuser` for why that scale).
    A few cheap full-frame passes, several times faster than Mertens.

All of it is vectorised OpenCV; callers that own the process keep OpenCV to
one thread (``cv2.setNumThreads(1)``), as the labeller and ``luvd bench label`` do.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

__all__ = ["METHODS", "SATURATED_AT", "Fuser", "Over", "fuse"]

Method = Literal["first", "mertens", "best"]
METHODS: tuple[str, ...] = ("first", "mertens", "best")

#: A pixel with any channel at or above this is treated as clipped. A little
#: under 255 because read noise pushes a clipped pixel's neighbours-in-value
#: down by a few levels, and a value that close to the rail is unreliable.
SATURATED_AT = 250

#: The original LUV code's Mertens weights: saturation 1,
#: exposure 2, contrast 0.1. OpenCV's argument order is (contrast, saturation,
#: exposure).
MERTENS_WEIGHTS = {"contrast_weight": 0.1, "saturation_weight": 1.0, "exposure_weight": 2.0}


def fuse(images: Sequence[np.ndarray], exposures: Sequence[float], method: str) -> np.ndarray:
    """Fuse one set of UV exposures into a BGR uint8 image.

    ``images[i]`` was taken at ``exposures[i]`` (any linear unit: only the
    ratios matter). A one-off convenience; a labeller that fuses every pair
    keeps a :class:`Fuser`, which reuses its buffers and Mertens object.
    """
    return Fuser(method).fuse(images, exposures)


@dataclass(frozen=True, slots=True)
class Over:
    """Pixels of a fused image that are brighter than 255 on the reference scale."""

    #: Flat pixel indices (row * width + column).
    index: np.ndarray
    #: Their brightest channel on the reference scale, uint16.
    value: np.ndarray


class Fuser:
    """Fuses UV exposure sets with one method, reusing buffers between calls.

    **The scale of ``best``.** Thresholds are tuned by hand on a single
    frame, the first exposure (the paper picked them on one sample image).
    Hue and saturation do not change with exposure, V does; so the fused
    image is expressed on the first exposure's scale: a pixel taken at
    exposure ``e`` is multiplied by ``exposures[0] / e``. Every pixel that
    is well exposed in the first frame then keeps its V, and a V floor such
    as the one that keeps a white cloth's dim blue glow out of the towel
    class still means what it meant on the frame it was tuned on. Pixels that
    are dim in the first frame take a longer exposure if there is one (more
    signal over the same read noise, scaled down). Pixels that clip in the
    first frame take the longest exposure that does not clip them; scaled
    up, they may exceed 255, and are then brought back by dividing all three
    channels by the same factor, so that their hue and saturation stay those
    of the real glow and V sits at 255 (the truth is brighter still, so any
    V floor passes, as it should). Plain per-channel clipping would instead
    bend the hue toward the clipped channels and wash saturation out, which
    is what makes strong paint fail its hue band in a single long exposure.
    """

    def __init__(self, method: str) -> None:
        if method not in METHODS:
            raise ValueError(f"unknown HDR method {method!r}; expected one of {', '.join(METHODS)}")
        self.method = method
        self._mertens: cv2.MergeMertens | None = None
        self._shape: tuple[int, ...] | None = None
        self._scaled: np.ndarray | None = None  # uint8 H x W x 3: a longer exposure, scaled down
        self._ok: np.ndarray | None = None  # uint8 H x W: unclipped pixels of one exposure
        self._any_ok: np.ndarray | None = None  # uint8 H x W: unclipped in the reference or a longer one
        self.over: Over | None = None

    def fuse(self, images: Sequence[np.ndarray], exposures: Sequence[float]) -> np.ndarray:
        """Fuse ``images`` (taken at ``exposures``) with this fuser's method.

        After a ``best`` fusion, :attr:`over` holds the pixels brought back
        into range and their true brightness on the reference scale (None
        if there were none): the labeller cuts bright parts on their real
        profile, not on one flattened to 255.
        """
        _check(images, exposures)
        self.over = None
        if self.method == "first" or len(images) == 1:
            return images[0]
        if self.method == "mertens":
            return self._fuse_mertens(images)
        return self._fuse_best(images, exposures)

    # ------------------------------------------------------------------ mertens

    def _fuse_mertens(self, images: Sequence[np.ndarray]) -> np.ndarray:
        if self._mertens is None:
            self._mertens = cv2.createMergeMertens(**MERTENS_WEIGHTS)
        fused = self._mertens.process(list(images))
        # Mertens returns roughly 0-1 with small over- and undershoots from
        # its pyramid blending: scale, round and clip to 0-255 (OpenCV's
        # saturating cast), never wrap and never fold negatives up.
        return cv2.multiply(fused, (255.0, 255.0, 255.0, 0.0), dtype=cv2.CV_8U)

    # ------------------------------------------------------------------ best

    def _buffers(self, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._shape != shape:
            self._shape = shape
            self._scaled = np.empty(shape, np.uint8)
            self._ok = np.empty(shape[:2], np.uint8)
            self._any_ok = np.empty(shape[:2], np.uint8)
        assert self._scaled is not None and self._ok is not None and self._any_ok is not None
        return self._scaled, self._ok, self._any_ok

    def _fuse_best(self, images: Sequence[np.ndarray], exposures: Sequence[float]) -> np.ndarray:
        """Two passes, both cheap.

        Dense, in uint8: start from the first exposure and let every longer
        one overwrite the pixels it does not clip (scaled down, so nothing
        can overflow). Sparse: the pixels that clip in the first exposure
        and every longer one (bright paint: mostly a fraction of a percent
        of a UV frame, but a third of it for a towel painted all over) are
        taken from the shorter exposures, each pixel from the longest one
        that does not clip it (the shortest if all do), scaled up and
        brought back into range keeping their hue. Which exposure serves
        which pixel is decided on whole-frame masks, so every clipped pixel
        is gathered and scaled once.
        """
        ref = float(exposures[0])
        out = images[0].copy()
        scaled, ok, any_ok = self._buffers(out.shape)
        over_idx: list[np.ndarray] = []
        over_v: list[np.ndarray] = []
        _unsaturated(images[0], any_ok)
        longer = sorted((i for i in range(1, len(images)) if exposures[i] > ref), key=lambda i: exposures[i])
        for i in longer:  # ascending, so the longest unclipped exposure is written last
            _unsaturated(images[i], ok)
            if not cv2.countNonZero(ok):
                continue
            cv2.convertScaleAbs(images[i], dst=scaled, alpha=ref / float(exposures[i]))
            cv2.copyTo(scaled, ok, out)
            cv2.bitwise_or(any_ok, ok, dst=any_ok)
        shorter = sorted((i for i in range(1, len(images)) if exposures[i] < ref), key=lambda i: -exposures[i])
        if not shorter:
            return out
        clipped = cv2.bitwise_not(any_ok)
        flat = out.reshape(-1, 3)
        for k, i in enumerate(shorter):  # descending, so each pixel takes the longest exposure that serves it
            if not cv2.countNonZero(clipped):
                break
            if k < len(shorter) - 1:
                take = cv2.bitwise_and(clipped, _unsaturated(images[i], ok))
                cv2.bitwise_xor(clipped, take, dst=clipped)  # what this exposure took is no longer to do
            else:
                take = clipped
            pts = cv2.findNonZero(take)
            if pts is None:
                continue
            pts = pts.reshape(-1, 2)  # (x, y) rows
            idx = pts[:, 1].astype(np.intp) * out.shape[1] + pts[:, 0]
            flat[idx], peak = _recover(_flat(images[i])[idx], ref / float(exposures[i]))
            over = peak > 255.0
            if over.any():
                over_idx.append(idx[over])
                over_v.append(peak[over])
        if over_idx:
            self.over = Over(np.concatenate(over_idx), np.minimum(np.concatenate(over_v), 65535.0).astype(np.uint16))
        return out


def _unsaturated(img: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """255 where every channel is below :data:`SATURATED_AT`, else 0."""
    return cv2.inRange(img, (0, 0, 0), (SATURATED_AT - 1,) * 3, dst=dst)


def _flat(img: np.ndarray) -> np.ndarray:
    return img.reshape(-1, 3) if img.flags.c_contiguous else np.ascontiguousarray(img).reshape(-1, 3)


def _recover(vals: np.ndarray, gain: float) -> tuple[np.ndarray, np.ndarray]:
    """Clipped pixels from a shorter exposure, on the reference scale, and their true brightness.

    ``vals`` is (pixels, 3) uint8 of that exposure and ``gain`` its factor
    to the reference scale. Scaled up, where a pixel's brightest channel
    exceeds 255 all three are divided by the same factor: hue and
    saturation of the real glow, V = 255. Clipping each channel alone would
    bend the hue toward the clipped ones and wash the saturation out. The
    brightest channel before that division is returned too.
    """
    chosen = vals.astype(np.float32) * np.float32(gain)
    peak = np.maximum(np.maximum(chosen[:, 0], chosen[:, 1]), chosen[:, 2])  # far faster than max(axis=1)
    chosen *= (255.0 / np.maximum(peak, 255.0))[:, None]
    return np.rint(chosen).astype(np.uint8), peak


def _check(images: Sequence[np.ndarray], exposures: Sequence[float]) -> None:
    """Reject sets that cannot be fused, naming what is wrong."""
    if len(images) == 0:
        raise ValueError("fuse: no images")
    if len(images) != len(exposures):
        raise ValueError(f"fuse: {len(images)} images but {len(exposures)} exposures")
    for i, e in enumerate(exposures):
        if not (isinstance(e, (int, float, np.floating, np.integer)) and math.isfinite(float(e)) and float(e) > 0):
            raise ValueError(f"fuse: exposures[{i}] must be a finite number > 0, got {e!r}")
    ref = images[0]
    for i, img in enumerate(images):
        if not isinstance(img, np.ndarray):
            raise TypeError(f"fuse: images[{i}] is a {type(img).__name__}, not a numpy array")
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(
                f"fuse: images[{i}] must be BGR uint8 (H x W x 3), got shape {img.shape} dtype {img.dtype}"
            )
        if img.shape != ref.shape:
            raise ValueError(
                f"fuse: images[{i}] is {img.shape[1]}x{img.shape[0]}, images[0] is {ref.shape[1]}x{ref.shape[0]};"
                " every exposure of a set must have the same size"
            )
