"""Keypoints as heatmaps: the training target, and the points read back from a prediction.

A keypoint class is learnt as one heatmap channel: a Gaussian bump of
``sigma`` pixels at each point, peak 1. Reading points back takes the local
maxima above a threshold (at least ``min_distance`` apart) and refines each
to sub-pixel precision by the weighted centre of its 3x3 neighbourhood,
which keeps the error well under a pixel for a well-trained model.
Only numpy and OpenCV here: the live inference client and the evaluation
share it with training.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

#: Bump width of a training target, in pixels (at the training resolution).
DEFAULT_SIGMA = 2.0


def render(points: Sequence[tuple[float, float]], shape: tuple[int, int], sigma: float = DEFAULT_SIGMA) -> np.ndarray:
    """An ``h x w`` float32 heatmap with a unit Gaussian at each ``(x, y)``; overlaps keep the max."""
    h, w = shape
    out = np.zeros((h, w), np.float32)
    if not len(points):
        return out
    radius = max(1, int(np.ceil(3 * sigma)))
    for x, y in points:
        cx, cy = round(x), round(y)
        x0, x1 = max(0, cx - radius), min(w, cx + radius + 1)
        y0, y1 = max(0, cy - radius), min(h, cy + radius + 1)
        if x0 >= x1 or y0 >= y1:
            continue  # the point lies outside the image (after augmentation, say)
        gx = np.exp(-((np.arange(x0, x1, dtype=np.float32) - x) ** 2) / (2 * sigma**2))
        gy = np.exp(-((np.arange(y0, y1, dtype=np.float32) - y) ** 2) / (2 * sigma**2))
        np.maximum(out[y0:y1, x0:x1], np.outer(gy, gx), out=out[y0:y1, x0:x1])
    return out


def peaks(heatmap: np.ndarray, *, threshold: float = 0.5, min_distance: int = 3) -> list[tuple[float, float]]:
    """The ``(x, y)`` of each local maximum above ``threshold``, strongest first, sub-pixel refined."""
    hm = np.ascontiguousarray(heatmap, dtype=np.float32)
    size = 2 * max(1, int(min_distance)) + 1
    dilated = cv2.dilate(hm, np.ones((size, size), np.uint8))
    ys, xs = np.nonzero((hm >= dilated) & (hm >= threshold))
    order = np.argsort(-hm[ys, xs])
    taken: list[tuple[int, int]] = []
    out: list[tuple[float, float]] = []
    h, w = hm.shape
    for y, x in zip(ys[order], xs[order]):
        if any(abs(int(x) - tx) <= min_distance and abs(int(y) - ty) <= min_distance for tx, ty in taken):
            continue  # a plateau's second pixel, not a second point
        taken.append((int(x), int(y)))
        y0, y1, x0, x1 = max(0, y - 1), min(h, y + 2), max(0, x - 1), min(w, x + 2)
        patch = hm[y0:y1, x0:x1]
        total = float(patch.sum())
        gy, gx = np.mgrid[y0:y1, x0:x1]
        out.append((float((gx * patch).sum() / total), float((gy * patch).sum() / total)))
    return out
