"""The analysis: which UV exposure separates paint best, and each paint's HSV thresholds.

This is the method of the package docstring: fluorescent pixels, the paint
level, hue peaks and floors, the exposure score. It works on a
:class:`~.sweep.Sweep` and knows nothing of files, rigs or TOML; what it
decided comes back as a :class:`Calibration`, with the evidence the report
draws.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np

from ...config import HsvRange, LabelClass, LabelConfig
from ..hdr import fuse
from .errors import CalibrationError, NoGlowError
from .hues import COLOUR_HUES, HUE_BINS
from .sweep import Sweep

__all__ = ["Calibration", "ClassPick", "ExposureScore", "HuePeak", "Target", "calibrate"]

#: What the thresholds are picked on: what the labeller sees, or the picked exposure alone.
Target = Literal["labeller", "picked"]

#: Glow this unsaturated has no trustworthy hue; it takes no part in finding peaks.
S_GLOW = 64
#: The lowest S floor ever written: below it, greys pass.
S_FLOOR_MIN = 40
#: Fluorescence must exceed this many noise sigmas, and at least FLUOR_MIN
#: levels (and half the pixel's V).
FLUOR_SIGMAS = 6.0
FLUOR_MIN = 8.0
#: Rounds allowed for the leak ratio to settle (it takes two or three).
LEAK_ROUNDS = 10
#: Otsu splits the fluorescent pixels' glow again while its upper side is at
#: least this many times as bright as its lower side.
LEVEL_RATIO = 1.8
#: Optical brighteners in white materials glow in these OpenCV hues (blue to violet).
BRIGHTENER_HUES = (100, 135)
#: Away from those hues only weak glow (dark materials, a paint's halo)
#: competes: a split must be this far apart to cut it off, so no paint is split.
WEAK_GLOW_RATIO = 8.0
#: Hue levels added on both sides of a peak's spread, and the least half
#: width of an interval: hue is noisy at the edges of a blob.
HUE_MARGIN = 5
HUE_HALF_MIN = 8
#: A peak a class is matched to may be this far (in OpenCV hue) from the class's hue.
MATCH_MAX = 30
#: A frame whose paint pixels are clipped loses this much score per unit of clipped fraction.
SATURATION_PENALTY = 2.0


# --------------------------------------------------------------------------- analysis


@dataclass(frozen=True, slots=True, eq=False)
class _Frame:
    """What one UV frame shows, pixel by pixel, before any threshold is chosen."""

    hsv: np.ndarray
    #: Fluorescent: far brighter than the std frame's reflection explains.
    fluorescent: np.ndarray
    #: Fluorescent and at paint level (any saturation); once the sweep is
    #: judged, the reference frame's mask, shared by every frame.
    paint: np.ndarray
    #: Paint saturated enough to have a hue.
    glow: np.ndarray
    #: The V this frame would show without any fluorescence.
    leak_v: np.ndarray
    sigma: float
    clipped: np.ndarray  # a channel at 255
    #: The glow alone (UV less the reflection), clipped to 0-255.
    glow_of: np.ndarray
    #: The frame whose ``paint`` this frame was given (the sweep's reference); None: itself.
    judge: _Frame | None = None

    @property
    def h(self) -> np.ndarray:
        return self.hsv[..., 0]

    @property
    def s(self) -> np.ndarray:
        return self.hsv[..., 1]

    @property
    def v(self) -> np.ndarray:
        return self.hsv[..., 2]


def _leak(std: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per channel, what fraction of the std frame a non-fluorescent surface shows under UV.

    That is the median UV/std ratio of the well-exposed pixels that do not
    glow; returned with those pixels (flat, of every other row and column),
    on which the noise is judged too. Paint may cover most of a scene (a
    towel painted all over), so the median of all pixels will not do. Glow
    only adds light, though: from the 5th percentile up, the median is taken
    again and again over the pixels that no channel shows twice as bright
    (plus noise) as the ratios so far explain, until it settles. All
    channels judge a pixel together, because a paint glows in one or two of
    them and its other channels must not pass for reflection.
    """
    s = std[::2, ::2].reshape(-1, 3).astype(np.float32)
    u = uv[::2, ::2].reshape(-1, 3).astype(np.float32)
    ok = (s >= 16) & (s <= 250) & (u < 255)
    if (ok.sum(axis=0) < 100).any():
        raise CalibrationError(
            "the std frame is too dark or too bright to tell reflection from fluorescence; "
            "take it with the white lamps on, at an exposure that clips nothing"
        )
    ratio = np.array([np.percentile(u[ok[:, c], c] / s[ok[:, c], c], 5) for c in range(3)], np.float32)
    dim = np.ones(len(u), bool)
    for _ in range(LEAK_ROUNDS):
        looks_dim = (u < 2.0 * ratio * s + FLUOR_MIN).all(axis=1)
        use = ok & looks_dim[:, None]
        if (use.sum(axis=0) < 100).any():
            break
        settled, dim = ratio, looks_dim
        ratio = np.array([np.median(u[use[:, c], c] / s[use[:, c], c]) for c in range(3)], np.float32)
        if np.allclose(ratio, settled, rtol=1e-3, atol=0.0):
            break
    return ratio, dim


def _analyse(std: np.ndarray, uv: np.ndarray) -> _Frame:
    hsv = cv2.cvtColor(uv, cv2.COLOR_BGR2HSV)
    v = hsv[..., 2]
    ratio, dim = _leak(std, uv)
    leak = std.astype(np.float32) * ratio
    leak_v = leak.max(axis=2)
    excess = (uv.astype(np.float32) - leak).max(axis=2)
    resid = v.astype(np.float32) - leak_v
    sample = resid[::2, ::2].reshape(-1)[dim]
    sigma = max(1.0, 1.4826 * float(np.median(np.abs(sample - np.median(sample)))))
    fluorescent = (excess >= max(FLUOR_SIGMAS * sigma, FLUOR_MIN)) & (excess >= 0.5 * v)
    # Split on the glow alone, reflection taken out: under strong ambient
    # light a white cloth reflects nearly as much as it glows.
    glow_level = np.clip(excess, 0, 255).astype(np.uint8)
    level = _paint_level(glow_level[fluorescent])
    paint = fluorescent & (glow_level > level)
    glow = paint & (hsv[..., 1] >= S_GLOW)
    clipped = (uv == 255).any(axis=2)
    return _Frame(hsv, fluorescent, paint, glow, leak_v, sigma, clipped, glow_level)


def _reference(frames: Sequence[_Frame], exposures: Sequence[float | None]) -> int:
    """The frame that decides which pixels are paint, for every frame of the sweep.

    The longest exposure that clips (almost) no glow: clipping squeezes the
    paint's glow down toward the brighteners' and would let a white cloth
    pass for paint, while a short exposure buries the dim glows in noise.
    Failing that, the frame that clips the fewest.
    """

    def clipped(i: int) -> int:
        return int(np.count_nonzero(frames[i].clipped & frames[i].fluorescent))

    order = sorted(range(len(frames)), key=lambda i: -(exposures[i] or 0.0))
    for i in order:
        if clipped(i) <= max(_min_mass(0), 0.005 * np.count_nonzero(frames[i].fluorescent)):
            return i
    return min(order, key=clipped)


def _with_paint(frame: _Frame, ref: _Frame) -> _Frame:
    """``frame`` judged by the reference frame's idea of what is paint."""
    glow = ref.paint & (frame.s >= S_GLOW)
    return dataclasses.replace(frame, paint=ref.paint, glow=glow, judge=ref)


def _min_mass(n: int) -> int:
    """The fewest pixels a paint may cover and still count (a few needle pixels)."""
    return max(20, int(0.002 * n))


def _otsu(values: np.ndarray) -> int:
    t, _ = cv2.threshold(values.reshape(1, -1), 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    return int(t)


def _paint_level(values: np.ndarray, ratio: float = LEVEL_RATIO) -> int:
    """The glow level above which fluorescence is paint, not brighteners or a halo.

    Otsu splits the values; while the upper side is far brighter than the
    lower, the lower side is something dimmer than paint and the upper side
    is split again. A split inside one paint's own spread is not far apart,
    which is where it stops.
    """
    level = 0
    n = values.size
    while values.size >= 2 * _min_mass(n):
        t = _otsu(values)
        lo, hi = values[values <= t], values[values > t]
        if min(lo.size, hi.size) < _min_mass(n) or hi.mean() < ratio * max(lo.mean(), 1.0):
            break
        level, values = t, hi
    return level


# --------------------------------------------------------------------------- exposure


@dataclass(frozen=True, slots=True)
class ExposureScore:
    """How well one UV frame of the sweep separates paint from the rest."""

    index: int
    exposure: float | None
    #: V levels between paint (its 5th percentile) and the brightest non-paint (99.5th).
    gap: float
    #: The paint's 5th percentile of V: how much of the range it uses.
    paint_v: float
    #: Fraction of paint pixels with a channel at 255.
    saturated: float
    paint_px: int
    score: float


def _score(index: int, exposure: float | None, frame: _Frame) -> ExposureScore:
    paint_v = frame.v[frame.paint]
    if paint_v.size < _min_mass(frame.fluorescent.sum()) or not frame.glow.any():
        return ExposureScore(index, exposure, 0.0, 0.0, 0.0, int(paint_v.size), -math.inf)
    low = float(np.percentile(paint_v, 5))
    gap = low - float(np.percentile(frame.v[~frame.paint], 99.5))
    saturated = float(frame.clipped[frame.paint].mean())
    score = gap / 255.0 - SATURATION_PENALTY * saturated
    return ExposureScore(index, exposure, gap, low, saturated, int(paint_v.size), score)


def _pick_exposure(scores: Sequence[ExposureScore], source: str) -> ExposureScore:
    best = max(scores, key=lambda s: s.score)
    if best.score == -math.inf:
        raise NoGlowError(
            f"{source}: no paint glows in any UV frame: is the UV lamp on, the white lamp off, "
            "painted objects in view, and the exposure long enough?"
        )
    return best


# --------------------------------------------------------------------------- hue peaks


@dataclass(frozen=True, slots=True)
class HuePeak:
    """One paint's hue: the histogram's mode and the spread of its pixels around it."""

    hue: int
    pixels: int
    #: Offsets from ``hue`` that hold 99 % of its pixels (negative: lower hue, wrapping).
    spread: tuple[int, int]
    v_median: float


def _circ(d: np.ndarray | float) -> Any:
    """Hue difference folded into [-90, 90)."""
    return (np.asarray(d) + 90) % HUE_BINS - 90


def _smooth(hist: np.ndarray, sigma: float = 1.5) -> np.ndarray:
    r = int(3 * sigma)
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    padded = np.concatenate([hist[-r:], hist, hist[:r]])
    return np.convolve(padded, k / k.sum(), mode="valid")


def _hue_peaks(frame: _Frame) -> tuple[list[HuePeak], np.ndarray]:
    """Peaks of the circular hue histogram of saturated paint pixels.

    Every bin climbs to its local maximum; neighbouring basins merge when
    the valley between them is at least half the lower peak (noise, not two
    paints), and basins holding too few pixels are dropped.
    """
    hues = frame.h[frame.glow].astype(np.int64)
    hist = np.bincount(hues, minlength=HUE_BINS)[:HUE_BINS].astype(np.float64)
    sm = _smooth(hist)
    if not hues.size:
        return [], hist
    live = sm > 1e-3 * sm.max()
    owner = np.full(HUE_BINS, -1)
    for i in np.flatnonzero(live):
        j = i
        while True:
            left, right = (j - 1) % HUE_BINS, (j + 1) % HUE_BINS
            nxt = left if sm[left] > sm[j] and sm[left] >= sm[right] else right if sm[right] > sm[j] else j
            if nxt == j:
                break
            j = nxt
        owner[i] = j
    _merge_basins(owner, sm)
    peaks = []
    for mode in np.unique(owner[owner >= 0]):
        members = hues[owner[hues] == mode]
        if members.size < _min_mass(hues.size):
            continue
        d = _circ(members - mode)
        spread = (int(np.floor(np.percentile(d, 0.5))), int(np.ceil(np.percentile(d, 99.5))))
        vm = float(np.median(frame.v[frame.glow][owner[hues] == mode]))
        peaks.append(HuePeak(int(mode), int(members.size), spread, vm))
    peaks.sort(key=lambda p: p.hue)
    return peaks, hist


def _merge_basins(owner: np.ndarray, sm: np.ndarray) -> None:
    """Merge neighbouring basins split only by a shallow valley (in place)."""
    merged = True
    while merged:
        merged = False
        for i in range(HUE_BINS):
            a, b = owner[i], owner[(i + 1) % HUE_BINS]
            if a < 0 or b < 0 or a == b:
                continue
            valley = min(sm[i], sm[(i + 1) % HUE_BINS])
            if valley >= 0.5 * min(sm[a], sm[b]):
                keep, drop = (a, b) if sm[a] >= sm[b] else (b, a)
                owner[owner == drop] = keep
                merged = True
                break


# --------------------------------------------------------------------------- classes


@dataclass(frozen=True, slots=True)
class ClassPick:
    """The thresholds chosen for one class, and why."""

    name: str
    #: The class's paint: its main peak first, then any peaks it also took
    #: (one paint on differently coloured surfaces can show as two close hues).
    peaks: tuple[HuePeak, ...]
    h: tuple[int, int]  # lo > hi wraps through red
    s_floor: int
    v_floor: int
    #: ``hint`` (--class), ``config`` (nearest hue of the existing class) or ``new``.
    matched_by: str

    @property
    def peak(self) -> HuePeak:
        return self.peaks[0]

    def hsv_range(self) -> HsvRange:
        return HsvRange(h=self.h, s=(self.s_floor, 255), v=(self.v_floor, 255))


def _class_hue(cfg: LabelClass) -> float:
    """The centre of a class's first hue range, through red if it wraps."""
    lo, hi = cfg.ranges[0].h
    width = hi - lo if lo <= hi else hi + HUE_BINS - lo
    return (lo + width / 2) % HUE_BINS


def _colour_name(hue: float) -> str:
    return min(COLOUR_HUES, key=lambda c: abs(float(_circ(hue - COLOUR_HUES[c]))))


def _hue_dist(a: float, b: float) -> float:
    return abs(float(_circ(a - b)))


def _assign(
    peaks: Sequence[HuePeak], base: LabelConfig, hints: Mapping[str, float]
) -> tuple[dict[str, tuple[list[HuePeak], str]], list[str]]:
    """Which peaks each class gets: hints first, then existing classes by nearest hue.

    First one peak per class and one class per peak, nearest pairs first, so
    a wide red range's centre cannot steal the blue peak from the blue class.
    Then a peak left over goes to the nearest class within reach whose own
    peak is its direct neighbour: one paint on surfaces of different colours
    (under strong ambient light) splits into close hues with nothing between.
    """
    wanted: list[tuple[int, str, float]] = [(0, n, h) for n, h in hints.items()]
    wanted += [(1, n, _class_hue(c)) for n, c in base.classes.items() if n not in hints]
    if not wanted:
        return _name_by_colour(peaks), []
    pairs = sorted(
        (prio, _hue_dist(p.hue, hue), name, i)
        for prio, name, hue in wanted
        for i, p in enumerate(peaks)
        if _hue_dist(p.hue, hue) <= MATCH_MAX
    )
    owner: dict[int, str] = {}
    out: dict[str, tuple[list[HuePeak], str]] = {}
    for prio, _, name, i in pairs:
        if name in out or i in owner:
            continue
        how = "hint" if prio == 0 or name not in base.classes else "config"
        out[name] = ([peaks[i]], "new" if name not in base.classes else how)
        owner[i] = name
    _attach_leftovers(peaks, owner, out, {name: hue for _, name, hue in wanted})
    warnings = []
    for _, name, hue in wanted:
        if name not in out:
            keep = "kept its thresholds" if name in base.classes else "not added"
            warnings.append(f"class {name!r}: no paint glows near hue {hue:.0f}; {keep}")
    for i, p in enumerate(peaks):
        if i not in owner:
            warnings.append(
                f"glow at hue {p.hue} ({_colour_name(p.hue)}, {p.pixels} px) matches no class; "
                f"name it with --class NAME={p.hue}"
            )
    return out, warnings


def _name_by_colour(peaks: Sequence[HuePeak]) -> dict[str, tuple[list[HuePeak], str]]:
    """No classes to match: one new class per peak, named after its colour."""
    out: dict[str, tuple[list[HuePeak], str]] = {}
    used: dict[str, int] = {}
    for p in peaks:
        name = _colour_name(p.hue)
        used[name] = used.get(name, 0) + 1
        out[name if used[name] == 1 else f"{name}_{used[name]}"] = ([p], "new")
    return out


def _attach_leftovers(
    peaks: Sequence[HuePeak], owner: dict[int, str], out: dict[str, tuple[list[HuePeak], str]], hues: Mapping[str, float]
) -> None:
    """Give each unclaimed peak to the nearest class that reaches it across no other peak (in place)."""
    changed = True
    while changed:
        changed = False
        for i, p in enumerate(peaks):
            if i in owner:
                continue
            n = len(peaks)
            neighbours = {(i - 1) % n, (i + 1) % n} - {i}  # peaks are sorted by hue: these have nothing between
            reach = [
                (_hue_dist(p.hue, hues[owner[j]]), owner[j], j)
                for j in neighbours
                if j in owner and _hue_dist(p.hue, hues[owner[j]]) <= MATCH_MAX
            ]
            if reach:
                _, name, _ = min(reach)
                out[name][0].append(p)
                owner[i] = name
                changed = True


def _span(own: Sequence[HuePeak]) -> tuple[int, int]:
    """Offsets from the first peak's hue that hold every peak's spread."""
    main = own[0]
    lo = min(int(_circ(q.hue - main.hue)) + q.spread[0] for q in own)
    hi = max(int(_circ(q.hue - main.hue)) + q.spread[1] for q in own)
    return lo, hi


def _hue_interval(own: Sequence[HuePeak], peaks: Sequence[HuePeak]) -> tuple[int, int]:
    """The class's spread plus a margin, stopping halfway to any other peak's spread."""
    main = own[0]
    s_lo, s_hi = _span(own)
    lo = min(s_lo - HUE_MARGIN, -HUE_HALF_MIN)
    hi = max(s_hi + HUE_MARGIN, HUE_HALF_MIN)
    for other in peaks:
        if other in own:
            continue
        o_lo = int(_circ(other.hue + other.spread[0] - main.hue))
        o_hi = int(_circ(other.hue + other.spread[1] - main.hue))
        if int(_circ(other.hue - main.hue)) > 0:
            hi = min(hi, (s_hi + o_lo) // 2)
        else:
            lo = max(lo, -((-s_lo - o_hi) // 2))
    return int((main.hue + lo) % HUE_BINS), int((main.hue + hi) % HUE_BINS)


def _hue_mask(h: np.ndarray, band: tuple[int, int]) -> np.ndarray:
    lo, hi = band
    if lo <= hi:
        return cv2.inRange(h, lo, hi) > 0
    return (cv2.inRange(h, lo, 180) | cv2.inRange(h, 0, hi)) > 0


def _floor(paint: np.ndarray, other: np.ndarray, lo: int) -> tuple[int, int]:
    """A floor between the paint's values and everything else's, and how many it misjudges.

    Every floor from ``lo`` to 255 is scored by the pixels it gets wrong:
    others at or above it plus paint below it. Of the floors that get (all
    but a handful) as few wrong as the best, the middle one is taken: as far
    from the paint above as from the brightest other thing below, so that
    noise on either side does not cross it.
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


def _core(frame: _Frame, in_band: np.ndarray, own: Sequence[HuePeak]) -> np.ndarray:
    """The class's paint pixels: saturated glow in its hue band, at its own paint level.

    The level is judged again on the class's band alone, which also takes
    in dimmer objects of the same paint that the whole image's split left
    out (their hue drifts a little with the surface under them). Away from
    blue only the weak glow of dark materials and the paint's own halo
    compete, far below any paint, so a paint whose coats or surfaces make it
    glow from dim to very bright stays whole. Near blue, white materials'
    brighteners glow too, and the split is as strict as for the whole image.
    """
    judge = frame.judge or frame
    glowing = in_band & judge.fluorescent & (frame.s >= S_GLOW)
    blue = any(BRIGHTENER_HUES[0] <= q.hue <= BRIGHTENER_HUES[1] for q in own)
    level = _paint_level(judge.glow_of[glowing], LEVEL_RATIO if blue else WEAK_GLOW_RATIO)
    return glowing & (judge.glow_of > level)


def _pick_class(
    name: str, how: str, own: Sequence[HuePeak], peaks: Sequence[HuePeak], frame: _Frame
) -> tuple[ClassPick, list[str]]:
    """Hue interval from the peaks, then V and S floors between the paint and the rest of its hue."""
    warnings: list[str] = []
    band = _hue_interval(own, peaks)
    in_band = _hue_mask(frame.h, band)
    core = _core(frame, in_band, own)
    near = in_band & (frame.s >= S_FLOOR_MIN) & ~core
    # Never below what a non-fluorescent surface of this hue shows under UV.
    reflected = float(np.percentile(frame.leak_v[near], 99.9)) if near.any() else 0.0
    v_floor, wrong = _floor(frame.v[core], frame.v[near], min(math.ceil(reflected + 4 * frame.sigma), 254))
    if wrong > 0.05 * np.count_nonzero(core):
        warnings.append(
            f"class {name!r}: its paint and other glow of its hue overlap in V ({wrong} px either side of "
            f"v >= {v_floor}); a cleaner exposure or less ambient light would separate them"
        )
    others = in_band & (frame.v >= v_floor) & ~core
    s_floor, _ = _floor(frame.s[core], frame.s[others], S_FLOOR_MIN)
    return ClassPick(name, tuple(own), band, int(s_floor), int(v_floor), how), warnings


def _label_config(base: LabelConfig, picks: Mapping[str, ClassPick]) -> LabelConfig:
    """The base config with each picked class's ranges replaced; kind and cleanup kept."""
    classes = dict(base.classes)
    for name, pick in picks.items():
        old = classes.get(name)
        ranges = [pick.hsv_range()]
        if old is None:
            classes[name] = LabelClass(ranges=ranges)
        else:
            # The floors now live in the range: old class-wide floors would undo them.
            classes[name] = old.model_copy(update={"ranges": ranges, "min_s": 0, "min_v": 0})
    return LabelConfig.model_validate({**base.model_dump(), "classes": {n: c.model_dump() for n, c in classes.items()}})


# --------------------------------------------------------------------------- the whole thing


@dataclass(frozen=True, slots=True, eq=False)
class Calibration:
    """Everything ``calibrate`` decided, and the evidence for the report."""

    labels: LabelConfig
    picks: dict[str, ClassPick]
    exposure: ExposureScore
    scores: tuple[ExposureScore, ...]
    peaks: tuple[HuePeak, ...]
    hue_hist: np.ndarray  # saturated paint pixels per OpenCV hue
    #: Fluorescent pixels below paint level (white materials, halo) per hue: what the floors keep out.
    dim_hist: np.ndarray
    warnings: tuple[str, ...]
    std: np.ndarray
    #: The image the thresholds were picked on (see ``on`` of :func:`calibrate`).
    uv: np.ndarray
    uv_described: str
    ms: float

    def summary(self) -> list[str]:
        """Human-readable lines: the sweep's scores, the pick, each class's thresholds."""
        lines = ["exposure sweep (gap = paint p5 V - brightest non-paint V; clipped = paint at 255):"]
        for s in self.scores:
            mark = "  <- picked" if s is self.exposure else ""
            score = "no paint" if s.score == -math.inf else f"score {s.score:+.3f}"
            lines.append(
                f"  exposure {_fmt_exposure(s.exposure)}: gap {s.gap:5.0f}, clipped {100 * s.saturated:4.1f} %, "
                f"paint {s.paint_px} px, {score}{mark}"
            )
        lines.append(f"thresholds picked on: {self.uv_described}")
        for name, p in self.picks.items():
            lines.append(
                f"class {name} ({p.matched_by}): peak H {p.peak.hue} ({p.peak.pixels} px), "
                f"h = [{p.h[0]}, {p.h[1]}], s >= {p.s_floor}, v >= {p.v_floor}"
            )
        return lines


def _fmt_exposure(e: float | None) -> str:
    return "?" if e is None else f"{e:g}"


def calibrate(
    sweep: Sweep,
    base: LabelConfig | None = None,
    hints: Mapping[str, float] | None = None,
    *,
    on: Target = "labeller",
) -> Calibration:
    """Pick the UV exposure of ``sweep``, then each paint's thresholds.

    Thresholds are picked on the image they will be applied to: with ``on =
    "labeller"`` the one the labeller makes of such a sweep under
    ``base.hdr`` (the fused exposures, or the first one for ``hdr =
    "first"``); with ``on = "picked"`` the picked exposure alone, for a rig
    that will capture only that one. Classes of ``base`` are matched to the
    paints by nearest hue (or by ``hints``: class name to OpenCV hue) and
    keep their kind, expected count, cleanup and ROI; classes with no
    matching paint keep their thresholds.
    """
    t0 = time.perf_counter()
    base = base or LabelConfig()
    frames = [_analyse(sweep.std, uv) for uv in sweep.uv]
    ref = frames[_reference(frames, sweep.exposures)]
    frames = [_with_paint(f, ref) for f in frames]
    scores = tuple(_score(i, e, f) for i, (e, f) in enumerate(zip(sweep.exposures, frames)))
    best = _pick_exposure(scores, sweep.source)
    image, described = _target_image(sweep, best, base.hdr, on)
    frame = frames[best.index] if image is sweep.uv[best.index] else _with_paint(_analyse(sweep.std, image), ref)
    peaks, hist = _hue_peaks(frame)
    if not peaks:
        raise NoGlowError(f"{sweep.source}: the glow has no clear colour (no hue peak); is the paint saturated?")
    assignment, warnings = _assign(peaks, base, hints or {})
    picks: dict[str, ClassPick] = {}
    for name, (own, how) in assignment.items():
        pick, more = _pick_class(name, how, own, peaks, frame)
        picks[name] = pick
        warnings += more + _dimmer_than_before(pick, base.classes.get(name))
    warnings += _exposure_warnings(best, scores)
    if on == "labeller" and base.hdr == "first" and best.index != 0:
        warnings.append(
            f'the labeller sees the first exposure alone (hdr = "first"), {_fmt_exposure(sweep.exposures[0])}, '
            f"but {_fmt_exposure(best.exposure)} separates paint better: put it first in uv_exposures and calibrate again"
        )
    return Calibration(
        labels=_label_config(base, picks),
        picks=picks,
        exposure=best,
        scores=scores,
        peaks=tuple(peaks),
        hue_hist=hist,
        dim_hist=_dim_hist(frame),
        warnings=tuple(warnings),
        std=sweep.std,
        uv=image,
        uv_described=described,
        ms=(time.perf_counter() - t0) * 1e3,
    )


def _target_image(sweep: Sweep, best: ExposureScore, hdr: str, on: Target) -> tuple[np.ndarray, str]:
    """The image thresholds are picked on, and how to say what it is."""
    if on == "picked" or len(sweep.uv) == 1:
        return sweep.uv[best.index], f"exposure {_fmt_exposure(best.exposure)}"
    if hdr == "first":
        return sweep.uv[0], f"exposure {_fmt_exposure(sweep.exposures[0])} (hdr = first)"
    exposures = [float(e) for e in sweep.exposures if e is not None]
    if len(exposures) != len(sweep.uv) or min(exposures) <= 0:
        raise CalibrationError(f"{sweep.source}: fusing the sweep (hdr = {hdr}) needs every exposure, all above 0")
    return fuse(sweep.uv, exposures, hdr), f"{hdr} fusion of {', '.join(f'{e:g}' for e in exposures)}"


def _dim_hist(frame: _Frame) -> np.ndarray:
    dim = frame.fluorescent & ~frame.paint & (frame.s >= S_GLOW)
    return np.bincount(frame.h[dim].astype(np.int64), minlength=HUE_BINS)[:HUE_BINS].astype(np.float64)


def _dimmer_than_before(pick: ClassPick, old: LabelClass | None) -> list[str]:
    """A class whose "paint" would fail its own old V floor may be a white material's glow, not paint."""
    if old is None:
        return []
    floor = max(min(r.v[0] for r in old.ranges), old.min_v)
    if pick.peak.v_median >= floor:
        return []
    message = (
        f"class {pick.name!r}: what glows at its hue (median V {pick.peak.v_median:.0f}) is below its old V floor "
        f"({floor}); if that is a white material's dim glow and not paint, calibrate with the paint in view"
    )
    return [message]


def _exposure_warnings(best: ExposureScore, scores: Sequence[ExposureScore]) -> list[str]:
    out = []
    if best.saturated > 0.05:
        out.append(f"{100 * best.saturated:.0f} % of the paint is clipped even at the best exposure; sweep shorter ones")
    known = [s.exposure for s in scores if s.exposure is not None]
    if known and best.exposure == max(known) and best.paint_v < 128:
        out.append(
            f"the longest exposure was best and the paint still uses half the range at most (V from {best.paint_v:.0f}): "
            "a longer exposure or more UV gain would separate it better"
        )
    return out
