"""Which UV exposure of a sweep separates paint best.

Per exposure: which pixels fluoresce (far brighter than the std frame's
reflection explains), which of those glow at paint level (Otsu, split again
while the two sides are far apart), and how far the paint stands above the
brightest non-paint pixels, less a penalty for paint clipped at 255 (clipped
glow loses its hue). Paint is judged once per sweep, on the longest exposure
that clips almost no glow, and every exposure is scored by that judgement.
With several pairs, each exposure's score is the mean over the pairs.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from luvd.labelling.calibrate.errors import CalibrationError, NoGlowError
from luvd.labelling.calibrate.sweep import Sweep

__all__ = ["ExposureScore", "HsvPlanes", "paint_level", "score_exposures"]

#: Glow this unsaturated has no trustworthy hue.
S_GLOW = 64
#: Fluorescence must exceed this many noise sigmas, and at least FLUOR_MIN
#: levels (and half the pixel's V).
FLUOR_SIGMAS = 6.0
FLUOR_MIN = 8.0
#: Rounds allowed for the leak ratio to settle (it takes two or three).
LEAK_ROUNDS = 10
#: Otsu splits the fluorescent pixels' glow again while its upper side is at
#: least this many times as bright as its lower side.
LEVEL_RATIO = 1.8
#: A frame whose paint pixels are clipped loses this much score per unit of clipped fraction.
SATURATION_PENALTY = 2.0


class HsvPlanes:
    """The H, S and V planes of an ``hsv`` image, for the dataclasses that hold one."""

    __slots__ = ()
    hsv: np.ndarray

    @property
    def h(self) -> np.ndarray:
        return self.hsv[..., 0]

    @property
    def s(self) -> np.ndarray:
        return self.hsv[..., 1]

    @property
    def v(self) -> np.ndarray:
        return self.hsv[..., 2]


@dataclass(frozen=True, slots=True, eq=False)
class _Frame(HsvPlanes):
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


def leak_ratio(std: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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
    dim: np.ndarray = np.ones(len(u), bool)
    for _ in range(LEAK_ROUNDS):
        looks_dim = np.asarray((u < 2.0 * ratio * s + FLUOR_MIN).all(axis=1))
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
    ratio, dim = leak_ratio(std, uv)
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
    level = paint_level(glow_level[fluorescent])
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
        if clipped(i) <= max(min_mass(0), 0.005 * np.count_nonzero(frames[i].fluorescent)):
            return i
    return min(order, key=clipped)


def _with_paint(frame: _Frame, ref: _Frame) -> _Frame:
    """``frame`` judged by the reference frame's idea of what is paint."""
    glow = ref.paint & (frame.s >= S_GLOW)
    return dataclasses.replace(frame, paint=ref.paint, glow=glow, judge=ref)


def min_mass(n: int) -> int:
    """The fewest pixels a paint may cover and still count (a few needle pixels)."""
    return max(20, int(0.002 * n))


def _otsu(values: np.ndarray) -> int:
    t, _ = cv2.threshold(values.reshape(1, -1), 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    return int(t)


def paint_level(values: np.ndarray, ratio: float = LEVEL_RATIO) -> int:
    """The glow level above which fluorescence is paint, not brighteners or a halo.

    Otsu splits the values; while the upper side is far brighter than the
    lower, the lower side is something dimmer than paint and the upper side
    is split again. A split inside one paint's own spread is not far apart,
    which is where it stops.
    """
    level = 0
    n = values.size
    while values.size >= 2 * min_mass(n):
        t = _otsu(values)
        lo, hi = values[values <= t], values[values > t]
        if min(lo.size, hi.size) < min_mass(n) or hi.mean() < ratio * max(lo.mean(), 1.0):
            break
        level, values = t, hi
    return level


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
    if paint_v.size < min_mass(frame.fluorescent.sum()) or not frame.glow.any():
        return ExposureScore(index, exposure, 0.0, 0.0, 0.0, int(paint_v.size), -math.inf)
    low = float(np.percentile(paint_v, 5))
    gap = low - float(np.percentile(frame.v[~frame.paint], 99.5))
    saturated = float(frame.clipped[frame.paint].mean())
    score = gap / 255.0 - SATURATION_PENALTY * saturated
    return ExposureScore(index, exposure, gap, low, saturated, int(paint_v.size), score)


def score_exposures(sweeps: Sequence[Sweep]) -> tuple[ExposureScore, tuple[ExposureScore, ...]]:
    """Every exposure's score, pooled over the sweeps (one per pair), and the best one."""
    per_pair = []
    for sweep in sweeps:
        frames = [_analyse(sweep.std, uv) for uv in sweep.uv]
        ref = frames[_reference(frames, sweep.exposures)]
        frames = [_with_paint(f, ref) for f in frames]
        per_pair.append([_score(i, e, f) for i, (e, f) in enumerate(zip(sweep.exposures, frames))])
    pooled = []
    for i, exposure in enumerate(sweeps[0].exposures):
        got = [p[i] for p in per_pair if p[i].score > -math.inf]
        if not got:
            pooled.append(ExposureScore(i, exposure, 0.0, 0.0, 0.0, 0, -math.inf))
            continue
        pooled.append(
            ExposureScore(
                i,
                exposure,
                float(np.mean([g.gap for g in got])),
                float(np.mean([g.paint_v for g in got])),
                float(np.mean([g.saturated for g in got])),
                int(sum(g.paint_px for g in got)),
                float(np.mean([g.score for g in got])) - (len(per_pair) - len(got)),
            )
        )
    scores = tuple(pooled)
    best = max(scores, key=lambda s: s.score)
    if best.score == -math.inf:
        source = sweeps[0].source if len(sweeps) == 1 else f"{len(sweeps)} pairs"
        raise NoGlowError(
            f"{source}: no paint glows in any UV frame: is the UV lamp on, the white lamp off, "
            "painted objects in view, and the exposure long enough?"
        )
    return best, scores
