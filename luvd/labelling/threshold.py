"""Colour thresholds on a UV image: the masks and keypoints of every class.

The paper took 125-221 ms per image; this takes a few milliseconds on one
core at 1280x720, by doing each expensive thing once per image and nothing
per pixel in Python:

- one HSV conversion and one channel split for all classes;
- hue ranges as single-channel ``inRange`` on H (wrapping ranges as two),
  and each distinct S/V floor as one threshold pair shared by the classes
  that use it, instead of a three-channel ``inRange`` per range;
- blobs from contours, not from a full-image connected-components pass:
  paint is sparse, so tracing its outlines costs a fraction of labelling
  every pixel. Areas come from the filled outlines (exact pixel counts for
  the blobs that decide anything), centroids from their moments.

OpenCV is kept to one thread (``cv2.setNumThreads(1)`` by the caller that
owns the process): several labellers share a machine with the daemon.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np

from ..config.labels import HsvRange, LabelClass, LabelConfig

#: A pixel with any channel at or above this counts as saturated.
SATURATED = 255


@dataclass(frozen=True, slots=True)
class ClassLabel:
    """One class's label on one image."""

    name: str
    kind: str
    mask: np.ndarray  # uint8, 0 or 255, the image's size
    area: int
    bbox: tuple[int, int, int, int] | None  # x, y, width, height; None when empty
    keypoints: tuple[tuple[float, float], ...]  # (x, y) blob centroids, keypoint classes only
    #: Mean V inside the mask over the mean V of the rest of the image: how
    #: well the paint stands out (1 means not at all).
    contrast: float
    #: Fraction of mask pixels with a channel at 255: glow too bright for the exposure.
    saturated: float
    #: For keypoint classes with an expected count: whether it was met.
    count_ok: bool | None


@dataclass(frozen=True, slots=True)
class LabelSet:
    """Every class's label on one image, and what it cost."""

    classes: dict[str, ClassLabel]
    ms: float


@dataclass(frozen=True, slots=True)
class _HueBand:
    lo: int
    hi: int


@dataclass(frozen=True, slots=True)
class _Rule:
    name: str
    cfg: LabelClass
    # Ranges grouped by their S/V box: each group is a list of hue bands.
    groups: tuple[tuple[tuple[int, int, int, int], tuple[_HueBand, ...]], ...]
    open_kernel: np.ndarray | None
    close_kernel: np.ndarray | None


class Labeller:
    """Turns UV images into labels with one label config; reusable across images.

    It keeps its channel buffers from one image to the next (fresh pages
    cost more than the split itself), so one Labeller serves one thread.
    """

    def __init__(self, cfg: LabelConfig) -> None:
        self.cfg = cfg
        self.threshold_hash = cfg.threshold_hash()
        self._rules = [_compile(name, c) for name, c in cfg.classes.items()]
        self._planes: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None

    def _buffers(self, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        if self._planes is None or self._planes[0].shape != shape:
            hsv = np.empty(shape, np.uint8)
            self._planes = (hsv, *(np.empty(shape[:2], np.uint8) for _ in range(3)))  # type: ignore[assignment]
        assert self._planes is not None
        return self._planes

    def label(self, uv: np.ndarray) -> LabelSet:
        """Label one UV image (BGR uint8, already fused if there were several exposures)."""
        t0 = time.perf_counter()
        if uv.ndim != 3 or uv.shape[2] != 3 or uv.dtype != np.uint8:
            raise ValueError(f"expected a BGR uint8 image, got shape {uv.shape} dtype {uv.dtype}")
        hsv, h, s, v = self._buffers(uv.shape)
        cv2.cvtColor(uv, cv2.COLOR_BGR2HSV, dst=hsv)
        cv2.split(hsv, [h, s, v])
        floors: dict[tuple[int, int, int, int], np.ndarray] = {}
        image = _Image(v)
        out: dict[str, ClassLabel] = {}
        for rule in self._rules:
            raw = self._threshold(rule, h, s, v, floors)
            out[rule.name] = _finish(rule, raw, image)
        return LabelSet(out, (time.perf_counter() - t0) * 1e3)

    def _threshold(
        self,
        rule: _Rule,
        h: np.ndarray,
        s: np.ndarray,
        v: np.ndarray,
        floors: dict[tuple[int, int, int, int], np.ndarray],
    ) -> np.ndarray:
        mask: np.ndarray | None = None
        for box, bands in rule.groups:
            sv = floors.get(box)
            if sv is None:
                sv = floors[box] = _sv_mask(s, v, box)
            hue: np.ndarray | None = None
            for band in bands:
                part = cv2.inRange(h, band.lo, band.hi)
                hue = part if hue is None else cv2.bitwise_or(hue, part, dst=hue)
            assert hue is not None
            both = cv2.bitwise_and(hue, sv, dst=hue)
            mask = both if mask is None else cv2.bitwise_or(mask, both, dst=mask)
        assert mask is not None
        roi = rule.cfg.roi
        if roi is not None:
            x, y, w, hh = roi
            keep = np.zeros_like(mask)
            keep[y : y + hh, x : x + w] = mask[y : y + hh, x : x + w]
            mask = keep
        return mask


def _compile(name: str, cfg: LabelClass) -> _Rule:
    groups: dict[tuple[int, int, int, int], list[_HueBand]] = {}
    for r in cfg.ranges:
        box = (max(r.s[0], cfg.min_s), r.s[1], max(r.v[0], cfg.min_v), r.v[1])
        groups.setdefault(box, []).extend(_bands(r))
    c = cfg.cleanup
    return _Rule(
        name=name,
        cfg=cfg,
        groups=tuple((box, tuple(b)) for box, b in groups.items()),
        open_kernel=np.ones((c.open_px, c.open_px), np.uint8) if c.open_px > 1 else None,
        close_kernel=np.ones((c.close_px, c.close_px), np.uint8) if c.close_px > 1 else None,
    )


def _bands(r: HsvRange) -> list[_HueBand]:
    lo, hi = r.h
    if lo <= hi:
        return [_HueBand(lo, hi)]
    return [_HueBand(lo, 180), _HueBand(0, hi)]  # wraps through red


def _sv_mask(s: np.ndarray, v: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
    s_lo, s_hi, v_lo, v_hi = box
    ms = cv2.inRange(s, s_lo, s_hi)
    mv = cv2.inRange(v, v_lo, v_hi)
    return cv2.bitwise_and(ms, mv, dst=ms)


class _Image:
    """Per-image statistics the quality figures share, computed once."""

    def __init__(self, v: np.ndarray) -> None:
        self.v = v
        self.v_sum = float(cv2.sumElems(v)[0])
        # V is the largest of B, G and R, so V at 255 means a clipped channel.
        self.clipped = cv2.inRange(v, SATURATED, 255)


def _finish(rule: _Rule, mask: np.ndarray, image: _Image) -> ClassLabel:
    cfg = rule.cfg
    if rule.open_kernel is not None:
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, rule.open_kernel)
    if rule.close_kernel is not None:
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, rule.close_kernel)
    keypoints: list[tuple[float, float]] = []
    need_blobs = cfg.cleanup.min_area_px > 0 or cfg.cleanup.fill_holes or cfg.kind == "keypoints"
    area = int(cv2.countNonZero(mask))
    bbox: tuple[int, int, int, int] | None = None
    if area and need_blobs:
        mask, keypoints, bbox = _blobs(mask, cfg)
        area = int(cv2.countNonZero(mask))
    elif area:
        x, y, w, h = cv2.boundingRect(mask)
        bbox = (x, y, w, h)
    contrast, saturated = _quality(mask, area, bbox, image)
    count_ok = None
    if cfg.kind == "keypoints" and cfg.expected_count is not None:
        count_ok = len(keypoints) == cfg.expected_count
    return ClassLabel(
        name=rule.name,
        kind=cfg.kind,
        mask=mask,
        area=area,
        bbox=bbox,
        keypoints=tuple(keypoints) if cfg.kind == "keypoints" else (),
        contrast=contrast,
        saturated=saturated,
        count_ok=count_ok,
    )


def _blobs(
    mask: np.ndarray, cfg: LabelClass
) -> tuple[np.ndarray, list[tuple[float, float]], tuple[int, int, int, int] | None]:
    """Drop small blobs, fill holes and find centroids, all from the outlines.

    A blob's pixel count is estimated from its outline (polygon area plus
    half the perimeter, exact for solid shapes; a one-pixel cable has no
    polygon area but the right count). Only blobs within a factor of four
    of ``min_area_px`` are counted exactly, inside their own bounding box,
    so the cost follows the paint's outlines, not the image or a long
    cable's box. Centroids are the outlines' moments, falling back to the
    pixels' for outlines with no area.
    """
    min_area = cfg.cleanup.min_area_px
    contours, hierarchy = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    out = mask.copy()
    keypoints: list[tuple[float, float]] = []
    kept: list[np.ndarray] = []
    dropped: list[np.ndarray] = []
    x0 = y0 = 1 << 30
    x1 = y1 = -1
    for i, c in enumerate(contours):
        if hierarchy[0][i][3] >= 0:
            continue  # a hole: its blob decides
        rect = cv2.boundingRect(c)
        if min_area > 0:
            estimate = cv2.contourArea(c) + cv2.arcLength(c, True) / 2 + 1
            if estimate < 4 * min_area and _pixels(mask, c, rect) < min_area:
                dropped.append(c)
                continue
        kept.append(c)
        if cfg.kind == "keypoints":
            keypoints.append(_centroid(mask, c, rect))
        x, y, w, h = rect
        x0, y0, x1, y1 = min(x0, x), min(y0, y), max(x1, x + w), max(y1, y + h)
    if dropped:
        cv2.drawContours(out, dropped, -1, 0, thickness=cv2.FILLED)
    if cfg.cleanup.fill_holes and kept:
        cv2.drawContours(out, kept, -1, 255, thickness=cv2.FILLED)
    return out, keypoints, ((x0, y0, x1 - x0, y1 - y0) if x1 >= 0 else None)


def _blob(mask: np.ndarray, c: np.ndarray, rect: tuple[int, int, int, int]) -> np.ndarray:
    """The mask's pixels inside one outline, cut to the outline's box."""
    x, y, w, h = rect
    solid = np.zeros((h, w), np.uint8)
    cv2.drawContours(solid, [c], 0, 255, thickness=cv2.FILLED, offset=(-x, -y))
    return cv2.bitwise_and(solid, mask[y : y + h, x : x + w], dst=solid)


def _pixels(mask: np.ndarray, c: np.ndarray, rect: tuple[int, int, int, int]) -> int:
    return int(cv2.countNonZero(_blob(mask, c, rect)))


def _centroid(mask: np.ndarray, c: np.ndarray, rect: tuple[int, int, int, int]) -> tuple[float, float]:
    m = cv2.moments(c)
    if m["m00"] > 1.0:
        return (m["m10"] / m["m00"], m["m01"] / m["m00"])
    m = cv2.moments(_blob(mask, c, rect), binaryImage=True)
    x, y = rect[0], rect[1]
    return (x + m["m10"] / max(m["m00"], 1e-9), y + m["m01"] / max(m["m00"], 1e-9))


def _quality(
    mask: np.ndarray, area: int, bbox: tuple[int, int, int, int] | None, image: _Image
) -> tuple[float, float]:
    """Fluorescence contrast and clipped fraction, looking only inside the label's box."""
    if area == 0 or bbox is None:
        return 1.0, 0.0
    x, y, w, h = bbox
    box_mask = mask[y : y + h, x : x + w]
    inside_sum = float(cv2.mean(image.v[y : y + h, x : x + w], mask=box_mask)[0]) * area
    outside_mean = (image.v_sum - inside_sum) / max(image.v.size - area, 1)
    contrast = (inside_sum / area) / max(outside_mean, 1.0)
    clipped = cv2.bitwise_and(image.clipped[y : y + h, x : x + w], box_mask)
    return float(contrast), cv2.countNonZero(clipped) / area
