"""The lens blur, from the paint's edges, and the cut it calls for on parts of each width.

A pixel belongs to a part when more than half of it is painted. The lens
spreads each pixel's light over its neighbours, so a wide part's edge is a
ramp whose middle, half the glow, is the true outline; a thin part (a
needle a pixel or two wide) never reaches its full glow, and half of the
peak it does reach lies outside its outline. The right cut therefore
depends on the part's width against the blur.

Both are measured, and the cut follows from a model of the camera:

- *the blur*: at the steepest point of each edge of a wide part, the glow's
  slope as a share of the step; a one-dimensional camera (pixels that
  integrate a box of coverage, then a Gaussian lens) gives the slope for
  each blur, and the measured one gives the blur;
- *the widths*: each part's mean width, twice its area over its outline;
- *the cut*: the one with which the model camera, looking at lines of those
  widths at every sub-pixel offset, and taking the local peak as the
  labeller does (:func:`luvd.labelling.threshold.local_peak`), labels
  exactly the pixels more than half covered, or as nearly as any cut does.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import lru_cache

import cv2
import numpy as np

__all__ = ["best_cut", "edge_slopes", "part_widths", "sigma_from_slopes"]

#: Blurs the model knows (Gaussian sigma in pixels) and cuts it tries.
_SIGMAS = np.round(np.arange(0.15, 2.51, 0.05), 3)
_CUTS = np.round(np.arange(0.40, 0.801, 0.01), 3)
#: Sub-pixel offsets each model line is placed at.
_OFFSETS = np.arange(16) / 16.0
#: Parts at least this wide (pixels) have edges the blur can be read from.
WIDE_PX = 5.0
#: The local peak's reach, as in the labeller.
PEAK_RADIUS = 4
#: Fewer edge samples than this say nothing about the blur.
SLOPES_MIN = 40


def _kernel(sigma: float) -> np.ndarray:
    r = max(1, math.ceil(4 * sigma))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    return k / k.sum()


def _line(width: float, offset: float, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """A line ``width`` pixels wide centred at ``offset``: each pixel's coverage and the blurred glow."""
    n = int(2 * math.ceil(width / 2 + 4 * sigma + PEAK_RADIUS + 2) + 1)
    x = np.arange(n) - n // 2
    lo = np.maximum(x - 0.5, offset - width / 2)
    hi = np.minimum(x + 0.5, offset + width / 2)
    cover = np.clip(hi - lo, 0.0, 1.0)
    return cover, np.convolve(cover, _kernel(sigma), mode="same")


@lru_cache(maxsize=1)
def _slope_table() -> np.ndarray:
    """For each model blur, the mean normalised slope at the steepest pixel of a wide edge."""
    out = []
    for sigma in _SIGMAS:
        slopes = []
        for off in _OFFSETS:
            _, v = _line(40.0, off, float(sigma))
            d = (v[2:] - v[:-2]) / 2
            i = int(np.argmax(d[: len(d) // 2]))  # the rising edge
            slopes.append(d[i])
        out.append(np.mean(slopes))
    return np.asarray(out)


def sigma_from_slopes(slopes: np.ndarray) -> float | None:
    """The blur whose model edges are as steep as the median measured one; None without enough edges."""
    if slopes.size < SLOPES_MIN:
        return None
    table = _slope_table()  # falls as the blur grows
    s = float(np.median(slopes))
    return float(np.interp(s, table[::-1], _SIGMAS[::-1]))


def edge_slopes(value: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Normalised slopes at the steepest pixels of the wide parts' edges that run along a pixel axis.

    The slope is the central difference across the edge over twice the
    step (the local peak less the local floor), read where the gradient
    peaks across the edge.
    """
    if not mask.any():
        return np.zeros(0)
    v = value.astype(np.float32)
    m8 = mask.view(np.uint8)
    depth = cv2.dilate(cv2.distanceTransform(m8, cv2.DIST_L2, 3), np.ones((7, 7), np.uint8))
    ring = (cv2.dilate(m8, np.ones((3, 3), np.uint8)) != 0) & (cv2.erode(m8, np.ones((3, 3), np.uint8)) == 0)
    ring &= depth >= WIDE_PX / 2
    ring[:2, :] = ring[-2:, :] = False
    ring[:, :2] = ring[:, -2:] = False
    ys, xs = np.nonzero(ring)
    if not ys.size:
        return np.zeros(0)
    gx = (v[ys, xs + 1] - v[ys, xs - 1]) / 2
    gy = (v[ys + 1, xs] - v[ys - 1, xs]) / 2
    g = np.hypot(gx, gy)
    along_x = np.abs(gx) >= 0.92 * g
    along_y = np.abs(gy) >= 0.92 * g
    keep = (along_x | along_y) & (g > 0)
    ys, xs, g, along_x = ys[keep], xs[keep], g[keep], along_x[keep]
    dx, dy = np.where(along_x, 1, 0), np.where(along_x, 0, 1)
    # the gradient one pixel either way across the edge
    g_ahead = np.abs(v[ys + 2 * dy, xs + 2 * dx] - v[ys, xs]) / 2
    g_behind = np.abs(v[ys, xs] - v[ys - 2 * dy, xs - 2 * dx]) / 2
    top = (g >= g_ahead) & (g >= g_behind)
    kernel = np.ones((2 * PEAK_RADIUS + 1,) * 2, np.uint8)
    glow = np.where(mask, value, 0).astype(np.uint8)
    peak = cv2.dilate(glow, kernel).astype(np.float32)
    floor = cv2.erode(value.astype(np.uint8), kernel).astype(np.float32)
    step = (peak - floor)[ys[top], xs[top]]
    ok = step > 8
    return (g[top][ok] / step[ok]).astype(np.float64)


def part_widths(mask: np.ndarray, min_area: int) -> tuple[np.ndarray, np.ndarray]:
    """Each part's mean width (twice its area over its outline) and its length (area over width)."""
    contours, _ = cv2.findContours(mask.view(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    widths, lengths = [], []
    for c in contours:
        area = cv2.contourArea(c) + cv2.arcLength(c, True) / 2 + 1  # pixel count of the outline's blob
        if area < min_area:
            continue
        w = 2 * area / max(cv2.arcLength(c, True) + 4, 1.0)
        widths.append(w)
        lengths.append(area / max(w, 0.5))
    return np.asarray(widths), np.asarray(lengths)


@lru_cache(maxsize=512)
def _errors(width: float, sigma: float) -> np.ndarray:
    """Mislabelled pixels per unit length of a model line, for every cut."""
    out = np.zeros(len(_CUTS))
    for off in _OFFSETS:
        cover, v = _line(width, off, sigma)
        truth = cover > 0.5
        smooth = np.convolve(v, (0.25, 0.5, 0.25), mode="same")  # the labeller's 3 x 3 smoothing, across the line
        peak = np.array([smooth[max(0, i - PEAK_RADIUS) : i + PEAK_RADIUS + 1].max() for i in range(len(v))])
        for j, c in enumerate(_CUTS):
            out[j] += np.count_nonzero((v >= c * peak) & (peak > 0) != truth)
    return out / len(_OFFSETS)


def best_cut(widths: Sequence[float] | np.ndarray, lengths: Sequence[float] | np.ndarray, sigma: float | None) -> float:
    """The cut that mislabels the fewest pixels of lines of these widths, weighted by length; 0.5 without a blur."""
    if sigma is None or not len(widths):
        return 0.5
    s = float(np.clip(round(sigma / 0.05) * 0.05, _SIGMAS[0], _SIGMAS[-1]))
    total = np.zeros(len(_CUTS))
    for w, n in zip(widths, lengths):
        total += n * _errors(round(float(min(w, 40.0)) * 4) / 4, s)
    # ties: the cut nearest a half, the physics of a wide edge
    best = total.min()
    near = np.flatnonzero(total <= best * 1.0001 + 1e-9)
    return float(_CUTS[near[np.argmin(np.abs(_CUTS[near] - 0.5))]])
