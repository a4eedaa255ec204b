"""Colour thresholds on a UV image and its std image: the masks and keypoints of every class.

Two things a threshold on the UV image alone gets wrong, and what this does
about them:

- *Look-alikes.* The UV lamps leak some visible light, so an inert red
  block shows up red under UV. What inert surfaces show is predicted from
  the std image by the camera's leak model (:class:`~luvd.config.LeakModel`)
  and subtracted first: what is left is glow. A painted part is nearly
  colourless under white light, so its glow survives; a look-alike has its
  colour in both images and vanishes. (White cloth's blue glow from optical
  brighteners is real glow: hue ranges keep it out.)
- *Blurred rims, and paint both dim and bright.* A global V floor just above
  the noise takes every blurred edge pixel as paint; one high enough for
  bright paint on white misses dim paint on dark cloth. A class with a
  ``cut`` keeps the pixels that reach that fraction of the brightest glow of
  their class around them (the half maximum, 0.5, is where a blurred edge
  crosses the true outline), for parts whose peak reaches ``peak_v``.
- *Paint on paint.* Where a dot of one paint sits on a part painted with
  another, the border pixels mix both glows into a hue of neither (pink on
  yellow passes for red). A class painted ``on`` another is unmixed from it
  by colour near its parts, and no third class may claim those pixels.

The paper took 125-221 ms per image; this takes a few milliseconds on one
core at 1280x720, by doing each expensive thing once per image and nothing
per pixel in Python, with work that does not grow with the image's content:

- one leak subtraction (two matrix transforms), one HSV conversion and one
  channel split for all classes;
- hue ranges as single-channel ``inRange`` on H (wrapping ranges as two),
  and each distinct S/V floor as one threshold pair shared by the classes
  that use it, instead of a three-channel ``inRange`` per range;
- a class's local peaks as one maximum filter (a dilation) per class;
- blobs from contours, not from a full-image connected-components pass:
  paint is sparse, so tracing its outlines costs a fraction of labelling
  every pixel. Areas come from the filled outlines (exact pixel counts for
  the blobs that decide anything), centroids from their moments. Speckle
  (more than :data:`BLOB_BUDGET` outlines) takes one connected-components
  pass instead, whose cost is bounded by the image.

OpenCV is kept to one thread (``cv2.setNumThreads(1)`` by the caller that
owns the process): several labellers share a machine with the daemon.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import cv2
import numpy as np

from luvd.config.labels import HsvRange, LabelClass, LabelConfig, LeakModel
from luvd.labelling.hdr import Over

#: A pixel with any channel at or above this counts as saturated.
SATURATED = 255
#: Outlines per class traced one by one; beyond this, one connected-components pass.
BLOB_BUDGET = 256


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
    #: The window a pixel's local peak is taken over (with ``cfg.cut``).
    peak_kernel: np.ndarray | None
    #: For a class painted ``on`` another: the 1 x 3 filter that gives its glow with the other's taken out,
    #: and the hue bands from its own hue to the other's, where the border pixels' mixed hues lie.
    unmix: np.ndarray | None = None
    mix_bands: tuple[_HueBand, ...] = ()


class Labeller:
    """Turns UV images (and their std images) into labels with one label config; reusable across images.

    ``leak`` is the camera's leak model (``cfg.leak_for(camera)``); without
    one, labels come from the UV image alone. It keeps its channel buffers
    from one image to the next (fresh pages cost more than the split
    itself), so one Labeller serves one thread.
    """

    def __init__(self, cfg: LabelConfig, leak: LeakModel | None = None) -> None:
        self.cfg = cfg
        self.leak = leak
        self.threshold_hash = cfg.threshold_hash()
        self._rules = [_compile(name, c, cfg) for name, c in cfg.classes.items()]
        self._planes: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._ratio = None if leak is None else np.diag(np.asarray(leak.ratio, np.float32))

    def _buffers(self, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        if self._planes is None or self._planes[0].shape != shape:
            hsv = np.empty(shape, np.uint8)
            self._planes = (hsv, *(np.empty(shape[:2], np.uint8) for _ in range(3)))  # type: ignore[assignment]
        assert self._planes is not None
        return self._planes

    def label(self, uv: np.ndarray, std: np.ndarray | None = None, *, over: Over | None = None) -> LabelSet:
        """Label one UV image (BGR uint8, already fused if there were several exposures).

        ``std`` is the pair's std image; a labeller with a leak model needs it.
        ``over`` is what the fusion brought back into range (:attr:`Fuser.over`):
        parts brighter than 255 are cut on their true glow.
        """
        t0 = time.perf_counter()
        _check_image("UV image", uv)
        if self.leak is not None:
            if std is None:
                raise ValueError("this labeller subtracts the UV lamps' leak, predicted from the std image: pass std")
            _check_image("std image", std)
            if std.shape != uv.shape:
                raise ValueError(
                    f"the std image is {std.shape[1]}x{std.shape[0]} but the UV image {uv.shape[1]}x{uv.shape[0]}"
                )
            uv = self.glow(uv, std)
        hsv, h, s, v = self._buffers(uv.shape)
        cv2.cvtColor(uv, cv2.COLOR_BGR2HSV, dst=hsv)
        cv2.split(hsv, [h, s, v])
        floors: dict[tuple[int, int, int, int], np.ndarray] = {}
        value = v if over is None else _true_value(v, over)
        raws = {rule.name: self._threshold(rule, h, s, v, floors, value) for rule in self._rules}
        for rule in self._rules:
            if rule.unmix is not None:
                assert rule.cfg.on is not None  # a marker's rule always has a partner
                raws[rule.name], zone = _painted_on(rule, uv, h, v, raws[rule.name])
                for other in self._rules:
                    if other.name not in (rule.name, rule.cfg.on):
                        cv2.bitwise_and(raws[other.name], cv2.bitwise_not(zone), dst=raws[other.name])
                # A marker is part of what it is painted on: the towel's mask holds its corner dots.
                partner = raws[rule.cfg.on]
                raws[rule.cfg.on] = cv2.bitwise_or(partner, raws[rule.name])
        image = _Image(v)
        out = {rule.name: _finish(rule, raws[rule.name], image) for rule in self._rules}
        return LabelSet(out, (time.perf_counter() - t0) * 1e3)

    def glow(self, uv: np.ndarray, std: np.ndarray) -> np.ndarray:
        """The UV image less what the leak model says inert surfaces show: the glow alone.

        The leak's level follows the UV lamps' light on the scene, which
        changes with how far they are, so the model is scaled to each pair:
        by the median, over a sparse grid of inert-looking pixels, of what
        they show under UV against what the model predicts.
        """
        if self._ratio is None:
            return uv
        scale = _leak_scale(uv, std, self._ratio)
        lit = cv2.transform(std, self._ratio * scale)
        return cv2.subtract(uv, lit, dst=lit)

    def _threshold(
        self,
        rule: _Rule,
        h: np.ndarray,
        s: np.ndarray,
        v: np.ndarray,
        floors: dict[tuple[int, int, int, int], np.ndarray],
        value: np.ndarray,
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
        if rule.peak_kernel is not None and rule.unmix is None:
            mask = _local_cut(rule, mask, value)
        roi = rule.cfg.roi
        if roi is not None:
            x, y, w, hh = roi
            keep = np.zeros_like(mask)
            keep[y : y + hh, x : x + w] = mask[y : y + hh, x : x + w]
            mask = keep
        return mask


def _compile(name: str, cfg: LabelClass, labels: LabelConfig) -> _Rule:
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
        peak_kernel=None if cfg.cut is None else np.ones((2 * cfg.peak_radius_px + 1,) * 2, np.uint8),
        unmix=None if cfg.on is None else unmixing(cfg.glow, labels.classes[cfg.on].glow),
        mix_bands=() if cfg.on is None else _mixing_arc(cfg, labels.classes[cfg.on]),
    )


def unmixing(glow: tuple[float, float, float] | None, under: tuple[float, float, float] | None) -> np.ndarray:
    """The 1 x 3 row that reads a pixel's share of the ``glow`` colour where it may mix with ``under``.

    Least squares on the two colours: a pixel that is pure ``glow`` paint
    reads its V, one that is pure ``under`` paint reads 0, and a border
    pixel reads its share of the first.
    """
    assert glow is not None and under is not None
    colours = np.array([glow, under], np.float64).T  # 3 x 2
    return np.linalg.pinv(colours)[0].astype(np.float32).reshape(1, 3)


def _mixing_arc(cfg: LabelClass, under: LabelClass) -> tuple[_HueBand, ...]:
    """The hues a mix of the two glows can take: the shorter way round from one hue range to the other."""
    a, b = _centre(cfg.ranges[0].h), _centre(under.ranges[0].h)
    d = (b - a + 90) % 180 - 90
    lo, hi = (a, a + d) if d > 0 else (a + d, a)
    lo, hi = math.floor(lo) % 180, math.ceil(hi) % 180
    return (_HueBand(lo, hi),) if lo <= hi else (_HueBand(lo, 180), _HueBand(0, hi))


def _centre(h: tuple[int, int]) -> float:
    lo, hi = h
    return (lo + ((hi - lo) % 180) / 2) % 180


_OPEN_2 = np.ones((2, 2), np.uint8)


def _painted_on(
    rule: _Rule, glow: np.ndarray, h: np.ndarray, v: np.ndarray, candidate: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The mask of a class painted on another, and the zone around its parts.

    The zone is its bright candidates (opened, so lone noisy pixels make
    none) grown by the peak radius: there only the two paints meet, so the
    unmixed glow is exact; the local cut then runs on that glow.
    """
    cfg = rule.cfg
    assert cfg.cut is not None and rule.unmix is not None and rule.peak_kernel is not None
    _, strong = cv2.threshold(v, max(cfg.peak_v, 1) - 1, 255, cv2.THRESH_BINARY)
    cv2.bitwise_and(strong, candidate, dst=strong)
    zone = cv2.dilate(cv2.morphologyEx(strong, cv2.MORPH_OPEN, _OPEN_2), rule.peak_kernel)
    keep = np.zeros_like(zone)
    # Markers are small: unmix only around each of them (the whole image if there are too many).
    outlines, _ = cv2.findContours(zone, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    pad = cfg.peak_radius_px + 2
    hgt, wid = zone.shape
    boxes = [(0, 0, wid, hgt)] if len(outlines) > BLOB_BUDGET // 4 else [cv2.boundingRect(c) for c in outlines]
    for x, y, w, hh in boxes:
        x0, y0 = max(0, x - pad), max(0, y - pad)
        sl = (slice(y0, min(hgt, y + hh + pad)), slice(x0, min(wid, x + w + pad)))
        share = cv2.transform(glow[sl], rule.unmix)
        cand = candidate[sl]
        peak = local_peak(cv2.bitwise_and(share, share, mask=cand), rule.peak_kernel)
        part = cv2.compare(share, cv2.convertScaleAbs(peak, alpha=cfg.cut), cv2.CMP_GE)
        cv2.bitwise_and(part, zone[sl], dst=part)
        mixed = cand.copy()
        for band in rule.mix_bands:
            cv2.bitwise_or(mixed, cv2.inRange(h[sl], band.lo, band.hi), dst=mixed)
        cv2.bitwise_and(part, mixed, dst=part)
        if cfg.peak_v > 0:
            cv2.bitwise_and(part, cv2.compare(peak, float(cfg.peak_v), cv2.CMP_GE), dst=part)
        cv2.bitwise_or(keep[sl], part, dst=keep[sl])
    return keep, zone


def local_peak(glow: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """The brightest glow around each pixel, of the glow lightly smoothed.

    A maximum over a window of raw pixels is lifted by their noise (the
    largest of some eighty noisy values lies two or three deviations above
    their mean), which would cut every part higher than its profile asks;
    a 3 x 3 smoothing first takes most of that out and barely lowers a
    part's ridge. Calibration models exactly this peak.
    """
    return cv2.dilate(cv2.GaussianBlur(glow, (3, 3), 0), kernel)


def _true_value(v: np.ndarray, over: Over) -> np.ndarray:
    """The glow's V, 16 bits wide, with the pixels the fusion compressed at their true brightness.

    (The leak is not taken from them: next to glow that bright it is noise.)
    """
    wide = v.astype(np.uint16)
    flat = wide.reshape(-1)
    flat[over.index] = np.maximum(flat[over.index], over.value)
    return wide


def _local_cut(rule: _Rule, mask: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Keep the pixels at ``cut`` of their class's local glow peak, where that peak reaches ``peak_v``.

    The local peak is a maximum filter of the class's candidate glow: a
    square window, separable, so its cost does not depend on the content.
    ``v`` is 8 or 16 bits (a fused image's true brightness).
    """
    cfg = rule.cfg
    assert cfg.cut is not None and rule.peak_kernel is not None
    glow = cv2.bitwise_and(v, v, mask=mask)
    peak = local_peak(glow, rule.peak_kernel)
    level = cv2.convertScaleAbs(peak, alpha=cfg.cut) if v.dtype == np.uint8 else cv2.multiply(peak, cfg.cut)
    keep = cv2.compare(glow, level, cv2.CMP_GE)
    cv2.bitwise_and(keep, mask, dst=keep)
    if cfg.peak_v > 0:
        cv2.bitwise_and(keep, cv2.compare(peak, float(cfg.peak_v), cv2.CMP_GE), dst=keep)
    return keep


#: Every how many pixels, along each axis, the leak's scale is sampled.
LEAK_GRID = 12
#: The scale a pair's leak may take, against the calibrated one.
LEAK_SCALE = (0.5, 2.0)


def _leak_scale(uv: np.ndarray, std: np.ndarray, ratio: np.ndarray) -> float:
    """How much brighter this pair's leak is than the calibrated one, from pixels that do not glow.

    Each sampled pixel's brightest channel under UV over its predicted
    leak; glow only adds light, so the pixels that glow have ratios far
    above the rest and the median of those below twice the current guess
    (from 1, twice) settles on the inert ones, however much is painted.
    """
    s = std[::LEAK_GRID, ::LEAK_GRID].reshape(-1, 3).astype(np.float32) @ ratio
    u = uv[::LEAK_GRID, ::LEAK_GRID].reshape(-1, 3).astype(np.float32)
    c = np.argmax(s, axis=1)
    rows = np.arange(len(s))
    pred, seen = s[rows, c], u[rows, c]
    ok = (pred >= 4.0) & (seen < 250)
    if np.count_nonzero(ok) < 50:
        return 1.0
    r = seen[ok] / pred[ok]
    scale = 1.0
    for _ in range(2):
        inert = r[r < 2.0 * scale]
        if inert.size < 50:
            break
        scale = float(np.median(inert))
    return float(np.clip(scale, *LEAK_SCALE))


def _check_image(what: str, image: np.ndarray) -> None:
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"expected the {what} as BGR uint8, got shape {image.shape} dtype {image.dtype}")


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
    if len(contours) > BLOB_BUDGET:
        return _blobs_by_components(mask, cfg)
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
            # An upper bound on the blob's pixels (Pick's theorem, the outline's length for its lattice points):
            # a speck below the floor by it is dropped without counting.
            estimate = cv2.contourArea(c) + cv2.arcLength(c, True) / 2 + 1
            if estimate < min_area or (estimate < 4 * min_area and _pixels(mask, c, rect) < min_area):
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


def _blobs_by_components(
    mask: np.ndarray, cfg: LabelClass
) -> tuple[np.ndarray, list[tuple[float, float]], tuple[int, int, int, int] | None]:
    """:func:`_blobs` for speckle: one connected-components pass, whatever the number of blobs."""
    _n, labels, stats, centroids = cv2.connectedComponentsWithStatsWithAlgorithm(mask, 8, cv2.CV_32S, cv2.CCL_GRANA)
    keep = stats[:, cv2.CC_STAT_AREA] >= max(cfg.cleanup.min_area_px, 1)
    keep[0] = False
    lut = np.where(keep, 255, 0).astype(np.uint8)
    out = lut[labels]
    kept = np.flatnonzero(keep)
    if cfg.cleanup.fill_holes and kept.size:
        outer, _ = cv2.findContours(out, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(out, outer, -1, 255, thickness=cv2.FILLED)
    keypoints = [(float(x), float(y)) for x, y in centroids[kept]] if cfg.kind == "keypoints" else []
    if not kept.size:
        return out, keypoints, None
    st = stats[kept]
    x0, y0 = int(st[:, cv2.CC_STAT_LEFT].min()), int(st[:, cv2.CC_STAT_TOP].min())
    x1 = int((st[:, cv2.CC_STAT_LEFT] + st[:, cv2.CC_STAT_WIDTH]).max())
    y1 = int((st[:, cv2.CC_STAT_TOP] + st[:, cv2.CC_STAT_HEIGHT]).max())
    return out, keypoints, (x0, y0, x1 - x0, y1 - y0)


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


def _quality(mask: np.ndarray, area: int, bbox: tuple[int, int, int, int] | None, image: _Image) -> tuple[float, float]:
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
