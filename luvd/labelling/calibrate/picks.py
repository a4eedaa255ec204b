"""One class's rules, from its paint in every calibration pair.

- *Hue range*: the paint's own spread, a small margin, never past halfway
  to another paint (:func:`~.peaks.hue_interval`).
- *Glow colour*: the median colour of its brightest pixels, for unmixing a
  class painted on another.
- *S floor*: in the widest empty stretch between the paint's saturation and
  that of everything else of its hue.
- *Cut*: left to :mod:`.blur`, which reads the lens blur from the edges of
  every class's wide parts and the class's part widths, and cuts thin parts
  higher than wide ones.
- *Peak floor* (``peak_v``): just clear of the brightest other glow of its
  hue and saturation (leak residue, halos, speckle), and below the dimmest
  part's peak: paint on dark cloth glows at a third of the same coat on
  white, and the next scene may have such paint where these had none.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from luvd.config import Cleanup, HsvRange, LabelClass
from luvd.labelling.calibrate.blur import edge_slopes, part_widths
from luvd.labelling.calibrate.glow import GlowModel, PairGlow
from luvd.labelling.calibrate.peaks import HuePeak, hue_interval, hue_mask
from luvd.labelling.threshold import local_peak

__all__ = ["ClassPick", "pick_class"]

#: The lowest S floor ever written: below it, greys pass.
S_FLOOR_MIN = 40
#: A pixel looks for its local peak this far away (the labeller's default).
PEAK_RADIUS = 4


@dataclass(frozen=True, slots=True)
class ClassPick:
    """The rules chosen for one class, and the evidence."""

    name: str
    kind: str
    #: Its paint: its main peak first, then any close peaks it also took.
    peaks: tuple[HuePeak, ...]
    h: tuple[int, int]  # lo > hi wraps through red
    s_floor: int
    #: Noise floor for a single pixel.
    v_floor: int
    peak_v: int
    cut: float
    glow: tuple[float, float, float]
    #: ``hint`` (--class), ``config`` (nearest hue of the existing class) or ``new``.
    matched_by: str
    parts: int
    #: The dimmest part's peak V, and the brightest other glow of the class's hue.
    dimmest_part_v: float
    brightest_other_v: float
    edge_pixels: int
    on: str | None = None
    #: Evidence for the cut (:mod:`.blur`): edge slopes, and each part's width and length.
    slopes: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False, compare=False)
    widths: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False, compare=False)
    lengths: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False, compare=False)

    @property
    def peak(self) -> HuePeak:
        return self.peaks[0]

    def hsv_range(self) -> HsvRange:
        return HsvRange(h=self.h, s=(self.s_floor, 255), v=(self.v_floor, 255))

    def label_class(self, old: LabelClass | None, min_area: int) -> LabelClass:
        """The class's rules: the old class's kind, cleanup, ROI and count kept, its ranges replaced."""
        fields = {
            "ranges": [self.hsv_range()],
            "min_s": 0,
            "min_v": 0,
            "cut": round(self.cut, 3),
            "peak_v": self.peak_v,
            "peak_radius_px": PEAK_RADIUS,
            "glow": tuple(round(x, 3) for x in self.glow),
            "on": self.on,
        }
        if old is not None:
            return old.model_copy(update=fields)
        cleanup = Cleanup(min_area_px=min_area, fill_holes=self.kind == "keypoints")
        return LabelClass(kind=self.kind, cleanup=cleanup, **fields)  # type: ignore[arg-type]


def _local_peak(v: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The labeller's local peak (:func:`luvd.labelling.threshold.local_peak`) of ``v`` where ``mask``."""
    return local_peak(np.where(mask, v, 0).astype(np.uint8), np.ones((2 * PEAK_RADIUS + 1,) * 2, np.uint8))


def _floor(paint: np.ndarray, other: np.ndarray, lo: int) -> tuple[int, int]:
    """A floor between the paint's values and everything else's, and how many it misjudges.

    Every floor from ``lo`` to 255 is scored by the pixels it gets wrong:
    others at or above it plus paint below it. Of the floors that get (all
    but a handful) as few wrong as the best, the middle one is taken.
    """
    levels = np.arange(256)
    paint_below = np.concatenate([[0], np.cumsum(np.bincount(paint, minlength=256)[:256])])[levels]
    other_at_or_above = np.cumsum(np.bincount(other, minlength=256)[:256][::-1])[::-1]
    wrong = (paint_below + other_at_or_above)[lo:]
    best = int(wrong.min())
    near_best = wrong <= best + max(1, int(0.002 * paint.size))
    start = int(np.argmax(near_best))
    stop = start + int(np.argmin(np.append(near_best[start:], False)))
    return lo + (start + stop - 1) // 2, best


@dataclass(frozen=True, slots=True, eq=False)
class _Parts:
    """One pair's parts of the class: its mask at half maximum and each part's peak and area."""

    mask: np.ndarray
    peaks: np.ndarray
    areas: np.ndarray


def _parts(pair: PairGlow, core: np.ndarray, value: np.ndarray) -> _Parts:
    """The class's parts in one pair: core pixels at half their local peak, split into blobs."""
    peak = _local_peak(value, core)
    mask = core & (value.astype(np.int32) * 2 >= peak)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.view(np.uint8), connectivity=8)
    peaks = np.zeros(n, np.float64)
    np.maximum.at(peaks, labels[mask], value[mask])
    return _Parts(mask, peaks[1:], stats[1:, cv2.CC_STAT_AREA].astype(np.int64))


def pick_class(
    name: str,
    kind: str,
    how: str,
    own: Sequence[HuePeak],
    peaks: Sequence[HuePeak],
    model: GlowModel,
    *,
    unmix: np.ndarray | None = None,
    on: str | None = None,
) -> tuple[ClassPick, list[np.ndarray], list[str]]:
    """The class's rules from every pair; also its part masks per pair (for partners and the report).

    ``unmix`` (1 x 3) reads the class's glow with its partner's taken out,
    for a class painted ``on`` another.
    """
    warnings: list[str] = []
    band = hue_interval(own, peaks)
    cores, values, in_bands = [], [], []
    for pair in model.pairs:
        in_band = hue_mask(pair.h, band) & (pair.s >= S_FLOOR_MIN)
        core = in_band & pair.fluorescent & ~pair.brightener & (pair.v > model.level)
        value = pair.v if unmix is None else cv2.transform(pair.glow, unmix)
        cores.append(core)
        values.append(value)
        in_bands.append(in_band)
    parts = [_parts(p, c, v) for p, c, v in zip(model.pairs, cores, values)]
    masks = [p.mask for p in parts]
    inside = np.concatenate([p.glow[m] for p, m in zip(model.pairs, masks)]) if any(m.any() for m in masks) else None
    if inside is None or not len(inside):
        raise ValueError(f"class {name!r}: no paint pixels")  # the caller only asks for classes with a peak
    bright = inside[inside.max(axis=1) >= np.percentile(inside.max(axis=1), 50)].astype(np.float64)
    colour = np.median(bright, axis=0)
    r, g, b = (float(c) for c in colour / max(colour.max(), 1.0))
    glow = (r, g, b)

    s_paint = np.concatenate([p.s[m] for p, m in zip(model.pairs, masks)])
    s_other = np.concatenate([p.s[ib & ~m & (p.v > model.level)] for p, ib, m in zip(model.pairs, in_bands, masks)])
    s_floor, _ = _floor(s_paint, s_other, S_FLOOR_MIN)
    # Edges are dim, and a part's border mixes in what lies beside it (the blue of a white cloth under a
    # needle): its saturation falls there. Never cut into the paint's own spread, nor above half its median.
    s_floor = max(S_FLOOR_MIN, min(s_floor, int(np.percentile(s_paint, 1)) - 10, int(0.55 * np.median(s_paint))))

    # The peak floor: dimmest part against the brightest other glow of this hue and saturation.
    min_area = max(4, int(0.25 * np.percentile(np.concatenate([p.areas for p in parts]), 5)))
    part_peaks = np.concatenate([p.peaks[p.areas >= min_area] for p in parts])
    dimmest = float(part_peaks.min()) if part_peaks.size else 0.0
    grow = np.ones((2 * PEAK_RADIUS + 5,) * 2, np.uint8)
    others = []
    for pair, ib, m, value in zip(model.pairs, in_bands, masks, values):
        far = cv2.dilate(m.view(np.uint8), grow) == 0
        cand = ib & (pair.s >= s_floor) & far
        if cand.any():
            # what the labeller compares with peak_v: the local peak, which noise lifts above any one pixel
            others.append(_local_peak(value, cand)[cand])
    brightest = float(np.percentile(np.concatenate(others), 99.9)) if others and sum(o.size for o in others) else 0.0
    noise = math.ceil(3 * model.sigma)
    if dimmest <= brightest:
        warnings.append(
            f"class {name!r}: its dimmest part peaks at V {dimmest:.0f}, no brighter than other glow of its hue "
            f"(V {brightest:.0f}); thin coats or dark surfaces may be lost, or other glow labelled"
        )
        peak_v = round(brightest) + 1
    else:
        # Just clear of the other glow: paint on a dark surface may glow at a third of what these pairs show.
        clear = max(1.5 * brightest, brightest + 3 * model.sigma)
        peak_v = round(min(clear, math.sqrt(max(dimmest, 1.0) * max(brightest, noise, 1.0))))
    peak_v = min(max(peak_v, noise + 1, 2), 254)
    slopes = np.concatenate([edge_slopes(v, m) for v, m in zip(values, masks)])
    widths, lengths = zip(*(part_widths(m, min_area) for m in masks))
    pick = ClassPick(
        name=name,
        kind=kind,
        peaks=tuple(own),
        h=band,
        s_floor=int(s_floor),
        v_floor=max(1, noise),
        peak_v=int(peak_v),
        cut=0.5,
        glow=glow,
        matched_by=how,
        parts=int(part_peaks.size),
        dimmest_part_v=dimmest,
        brightest_other_v=brightest,
        edge_pixels=int(slopes.size),
        on=on,
        slopes=slopes,
        widths=np.concatenate(widths),
        lengths=np.concatenate(lengths),
    )
    return pick, masks, warnings


def min_area_of(masks: Sequence[np.ndarray], kind: str = "mask") -> int:
    """A blob-size floor for a new class, at least 4 pixels.

    A mask class keeps pieces down to a twelfth of its small parts' size
    (the tip of a needle that a block covers is still needle); a keypoint
    class drops blobs under a quarter of it, since every blob is a keypoint.
    """
    areas = []
    for m in masks:
        _n, _, stats, _ = cv2.connectedComponentsWithStats(m.view(np.uint8), connectivity=8)
        areas.append(stats[1:, cv2.CC_STAT_AREA])
    a = np.concatenate(areas) if areas else np.zeros(0)
    share = 0.25 if kind == "keypoints" else 1 / 12
    return max(4, int(share * np.percentile(a, 5))) if a.size else 4
