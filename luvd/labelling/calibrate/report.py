"""A picture of a calibration: the frames, the hue histogram and the masks it gives.

Numbers alone do not show a threshold cutting a paint in half or letting a
white cloth in; one image of the evidence does (``luvd calibrate --report``).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from luvd.labelling.calibrate.hues import HUE_BINS
from luvd.labelling.calibrate.sweep import write_png
from luvd.labelling.calibrate.thresholds import Calibration
from luvd.labelling.threshold import Labeller

__all__ = ["render_report", "save_report"]


def _hue_bgr(hue: float) -> tuple[int, int, int]:
    px = cv2.cvtColor(np.array([[[int(hue) % HUE_BINS, 255, 255]]], np.uint8), cv2.COLOR_HSV2BGR)[0, 0]
    return int(px[0]), int(px[1]), int(px[2])


def _histogram_panel(cal: Calibration, w: int, h: int) -> np.ndarray:
    """The paint hue histogram (log counts), each class's interval under it."""
    panel = np.full((h, w, 3), 24, np.uint8)
    n = max(1, len(cal.picks))
    top, bottom = 24, h - 12 - 7 * n - 16 * n
    counts, dim = np.log1p(cal.hue_hist), np.log1p(cal.dim_hist)
    scale = (bottom - top) / max(float(counts.max()), float(dim.max()), 1e-9)
    bin_w = w / HUE_BINS
    for i in range(HUE_BINS):
        x0, x1 = int(i * bin_w), max(int((i + 1) * bin_w) - 1, int(i * bin_w))
        cv2.rectangle(panel, (x0, bottom - int(dim[i] * scale)), (x1, bottom), (90, 90, 90), -1)
        if counts[i] > 0:
            cv2.rectangle(panel, (x0, bottom - int(counts[i] * scale)), (x1, bottom), _hue_bgr(i), -1)
    cv2.line(panel, (0, bottom), (w, bottom), (160, 160, 160), 1)
    for k, (name, pick) in enumerate(cal.picks.items()):
        y = bottom + 4 + 7 * k  # one thin row of interval bars per class, under the axis
        lo, hi = pick.h
        spans = [(lo, HUE_BINS - 1), (0, hi)] if lo > hi else [(lo, hi)]
        for a, b in spans:
            cv2.rectangle(panel, (int(a * bin_w), y), (int((b + 1) * bin_w) - 1, y + 3), _hue_bgr(pick.peak.hue), -1)
        text = f"{name}: h [{lo},{hi}] s>={pick.s_floor} cut {pick.cut:.2f} peak>={pick.peak_v}"
        _text(panel, text, (4, bottom + 7 * n + 18 + 16 * k), 0.4)
    title = f"hue of paint (colour) and dimmer glow (grey), log; {cal.uv_described}"
    _text(panel, title, (4, 16), 0.4)
    return panel


def _text(image: np.ndarray, text: str, at: tuple[int, int], size: float = 0.5) -> None:
    """White text on a black box: readable on any panel."""
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, size, 1)
    x, y = at
    cv2.rectangle(image, (x - 2, y - th - 2), (x + tw + 2, y + base), (0, 0, 0), -1)
    cv2.putText(image, text, at, cv2.FONT_HERSHEY_SIMPLEX, size, (255, 255, 255), 1, cv2.LINE_AA)


def _overlay_panel(cal: Calibration) -> np.ndarray:
    """The std frame, dimmed, with every class's mask in its paint's colour."""
    out = (cal.std // 2).astype(np.uint8)
    labels = Labeller(cal.labels, cal.labels.leak_for(cal.camera)).label(cal.uv, cal.std)
    for name, label in labels.classes.items():
        pick = cal.picks.get(name)
        colour = _hue_bgr(pick.peak.hue) if pick is not None else (255, 255, 255)
        out[label.mask > 0] = colour
        for x, y in label.keypoints:
            cv2.circle(out, (round(x), round(y)), 6, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def render_report(cal: Calibration) -> np.ndarray:
    """A 2x2 picture: std, the picked UV frame, the hue histogram, the masks on std."""
    h, w = cal.std.shape[:2]
    scale = min(1.0, 640 / w)
    size = (max(1, round(w * scale)), max(1, round(h * scale)))

    def fit(image: np.ndarray) -> np.ndarray:
        return cv2.resize(image, size, interpolation=cv2.INTER_AREA) if scale < 1.0 else image.copy()

    def caption(image: np.ndarray, text: str) -> np.ndarray:
        _text(image, text, (6, 18))
        return image

    std = caption(fit(cal.std), "std")
    uv = caption(fit(cal.uv), f"UV: {cal.uv_described}")
    hist = _histogram_panel(cal, size[0], size[1])
    masks = caption(fit(_overlay_panel(cal)), "labels on std")
    return cv2.vconcat([cv2.hconcat([std, uv]), cv2.hconcat([hist, masks])])


def save_report(cal: Calibration, path: Path) -> Path:
    """Write :func:`render_report` of ``cal`` to ``path`` as PNG."""
    write_png(path, render_report(cal))
    return path
