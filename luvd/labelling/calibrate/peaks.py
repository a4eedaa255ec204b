"""Paints by their hue: the peaks of the glow's hue histogram, and which class each belongs to."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from luvd.config import LabelClass, LabelConfig
from luvd.labelling.calibrate.exposure import min_mass
from luvd.labelling.calibrate.hues import COLOUR_HUES, HUE_BINS

__all__ = [
    "Assignment",
    "HuePeak",
    "assign",
    "circ",
    "class_hue",
    "colour_name",
    "hue_interval",
    "hue_mask",
    "hue_peaks",
]

#: A peak a class is matched to may be this far (in OpenCV hue) from the class's hue.
MATCH_MAX = 30
#: A second peak a class also takes (one paint on surfaces of different colours) is this close to its own.
ATTACH_MAX = 12
#: Hue levels added on both sides of a class's spread, and the least half
#: width of an interval: hue is noisy at the dim edges of a part.
HUE_MARGIN = 5
HUE_HALF_MIN = 8


@dataclass(frozen=True, slots=True)
class HuePeak:
    """One paint's hue: the histogram's mode and the spread of its pixels around it."""

    hue: int
    pixels: int
    #: Offsets from ``hue`` that hold 99 % of its pixels (negative: lower hue, wrapping).
    spread: tuple[int, int]
    v_median: float


def circ(d: np.ndarray | float) -> Any:
    """Hue difference folded into [-90, 90)."""
    return (np.asarray(d) + 90) % HUE_BINS - 90


def _smooth(hist: np.ndarray, sigma: float = 1.5) -> np.ndarray:
    r = int(3 * sigma)
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    padded = np.concatenate([hist[-r:], hist, hist[:r]])
    return np.convolve(padded, k / k.sum(), mode="valid")


def hue_peaks(hues: np.ndarray, values: np.ndarray) -> tuple[list[HuePeak], np.ndarray]:
    """Peaks of the circular hue histogram of saturated paint pixels (their hues and V).

    Every bin climbs to its local maximum; neighbouring basins merge when
    the valley between them is at least half the lower peak (noise, not two
    paints), and basins holding too few pixels are dropped.
    """
    hues = hues.astype(np.int64)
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
        if members.size < min_mass(hues.size):
            continue
        d = circ(members - mode)
        spread = (int(np.floor(np.percentile(d, 0.5))), int(np.ceil(np.percentile(d, 99.5))))
        vm = float(np.median(values[owner[hues] == mode]))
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


def class_hue(cfg: LabelClass) -> float:
    """The centre of a class's first hue range, through red if it wraps."""
    lo, hi = cfg.ranges[0].h
    width = hi - lo if lo <= hi else hi + HUE_BINS - lo
    return (lo + width / 2) % HUE_BINS


def colour_name(hue: float) -> str:
    """The named colour nearest an OpenCV hue."""
    return min(COLOUR_HUES, key=lambda c: abs(float(circ(hue - COLOUR_HUES[c]))))


def _hue_dist(a: float, b: float) -> float:
    return abs(float(circ(a - b)))


@dataclass(frozen=True, slots=True)
class Assignment:
    """Which peaks each class got, and what matched nothing."""

    #: Class name to (its peaks, main one first; how it was matched: hint, config or new).
    classes: dict[str, tuple[list[HuePeak], str]]
    #: Requested classes (hinted, or in the config) with no paint near their hue.
    missing: dict[str, float]
    #: Peaks no class took.
    unclaimed: list[HuePeak]


def assign(peaks: Sequence[HuePeak], base: LabelConfig, hints: Mapping[str, float]) -> Assignment:
    """Which peaks each class gets: hints first, then existing classes by nearest hue.

    First one peak per class and one class per peak, nearest pairs first, so
    a wide red range's centre cannot steal the blue peak from the blue class.
    Then a peak left over goes to the nearest class within reach whose own
    peak is its direct neighbour: one paint on surfaces of different colours
    splits into close hues with nothing between. With no class asked for,
    every peak becomes a class named after its colour.
    """
    wanted: list[tuple[int, str, float]] = [(0, n, h) for n, h in hints.items()]
    wanted += [(1, n, class_hue(c)) for n, c in base.classes.items() if n not in hints]
    if not wanted:
        return Assignment(_name_by_colour(peaks), {}, [])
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
    missing = {name: hue for _, name, hue in wanted if name not in out}
    unclaimed = [p for i, p in enumerate(peaks) if i not in owner]
    return Assignment({name: out[name] for _, name, _ in wanted if name in out}, missing, unclaimed)


def _name_by_colour(peaks: Sequence[HuePeak]) -> dict[str, tuple[list[HuePeak], str]]:
    """No classes to match: one new class per peak, named after its colour."""
    out: dict[str, tuple[list[HuePeak], str]] = {}
    used: dict[str, int] = {}
    for p in peaks:
        name = colour_name(p.hue)
        used[name] = used.get(name, 0) + 1
        out[name if used[name] == 1 else f"{name}_{used[name]}"] = ([p], "new")
    return out


def _attach_leftovers(
    peaks: Sequence[HuePeak],
    owner: dict[int, str],
    out: dict[str, tuple[list[HuePeak], str]],
    hues: Mapping[str, float],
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
                if j in owner and _hue_dist(p.hue, peaks[j].hue) <= ATTACH_MAX
            ]
            if reach:
                _, name, _ = min(reach)
                out[name][0].append(p)
                owner[i] = name
                changed = True


def _span(own: Sequence[HuePeak]) -> tuple[int, int]:
    """Offsets from the first peak's hue that hold every peak's spread."""
    main = own[0]
    lo = min(int(circ(q.hue - main.hue)) + q.spread[0] for q in own)
    hi = max(int(circ(q.hue - main.hue)) + q.spread[1] for q in own)
    return lo, hi


def hue_interval(own: Sequence[HuePeak], peaks: Sequence[HuePeak]) -> tuple[int, int]:
    """The class's spread plus a margin, stopping halfway to any other peak's spread."""
    main = own[0]
    s_lo, s_hi = _span(own)
    lo = min(s_lo - HUE_MARGIN, -HUE_HALF_MIN)
    hi = max(s_hi + HUE_MARGIN, HUE_HALF_MIN)
    for other in peaks:
        if other in own:
            continue
        o_lo = int(circ(other.hue + other.spread[0] - main.hue))
        o_hi = int(circ(other.hue + other.spread[1] - main.hue))
        if int(circ(other.hue - main.hue)) > 0:
            hi = min(hi, (s_hi + o_lo) // 2)
        else:
            lo = max(lo, -((-s_lo - o_hi) // 2))
    return int((main.hue + lo) % HUE_BINS), int((main.hue + hi) % HUE_BINS)


def hue_mask(h: np.ndarray, band: tuple[int, int]) -> np.ndarray:
    lo, hi = band
    if lo <= hi:
        return cv2.inRange(h, lo, hi) > 0
    return (cv2.inRange(h, lo, 180) | cv2.inRange(h, 0, hi)) > 0
