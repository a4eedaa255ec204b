"""Automatic UV exposure and HSV threshold picking: ``luvd calibrate``.

The paper picked the UV exposure by sweeping it by hand and the HSV
thresholds from a sample image, and named doing both automatically as future
work. This does both from one std frame and UV frames of the same still
scene at several exposures (a sweep), taken from a running daemon or from
PNG files, and writes the thresholds into the rig file's ``[labels]``.

What is paint, in three steps that need no threshold from the user:

1. *Fluorescent pixels.* A surface that does not fluoresce shows up in a UV
   frame only through ambient light and the lamps' violet leak, i.e. as its
   std frame scaled per channel. The scale is the median UV/std ratio (most
   pixels do not glow), and pixels far brighter than their scaled std value
   are fluorescent. Objects that merely *look* like a paint's glow (a red
   block) are bright in the std frame as well, so they are fully explained
   and never become candidates.
2. *Paint level.* Fluorescent is not yet paint: white materials glow a dim
   blue (optical brighteners) and some dark plastics glow weakly. Paint
   glows far brighter, so the glow (the UV frame less the reflection) of
   fluorescent pixels is split by Otsu, again and again on the upper part,
   while the two sides are well apart; what is left on top is paint. This is
   judged once for the whole sweep, on the longest exposure that clips
   almost no glow: clipping squeezes paint down toward the dimmer glows.
   (A paint glowing less than about half as bright as the brightest paint
   falls below that level: calibrate it on its own.)
3. *Hue peaks, then floors.* The hue histogram of saturated paint pixels has
   one peak per paint. Each peak gets a hue interval from its own spread, and
   V and S floors in the middle of the widest empty stretch between the paint
   and everything else in that hue band (the cloth, the paint's halo, the
   look-alike blocks), so that noise on either side does not cross them.

The exposure picked is the one where paint stands furthest above the
brightest non-paint pixels, less a penalty for paint clipped at 255 (clipped
glow loses its hue). Thresholds are then picked on that frame.

OpenCV is kept to one thread by the command (``cv2.setNumThreads(1)``).
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import math
import os
import re
import sys
import tempfile
import time
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import cv2
import numpy as np
import tomlkit
from tomlkit.exceptions import TOMLKitError
from tomlkit.items import Table

from .. import protocol
from ..config import HsvRange, LabelClass, LabelConfig, RigConfig, load_rig, validate
from ..config.base import NAME_PATTERN
from ..config.load import EMBEDDED_SIM
from ..errors import LuvdError
from .hdr import fuse
from .threshold import Labeller

if TYPE_CHECKING:
    from ..bus import Inbox, Message

__all__ = [
    "COLOUR_HUES",
    "Calibration",
    "CalibrationError",
    "ClassPick",
    "ExposureScore",
    "HuePeak",
    "NoGlowError",
    "Sweep",
    "add_command",
    "calibrate",
    "capture_sweep",
    "labels_section",
    "load_sweep",
    "load_sweep_dir",
    "parse_hints",
    "render_report",
    "save_report",
    "save_sweep",
    "update_rig_text",
    "write_labels",
]

HUE_BINS = 180  # OpenCV's 8-bit hue: 0-179

#: What the thresholds are picked on: what the labeller sees, or the picked exposure alone.
Target = Literal["labeller", "picked"]

#: Nominal OpenCV hues for ``--class NAME=COLOUR`` hints and for naming
#: peaks that no class claims.
COLOUR_HUES: dict[str, int] = {
    "red": 0,
    "orange": 12,
    "yellow": 28,
    "lime": 45,
    "green": 70,
    "cyan": 95,
    "blue": 118,
    "violet": 138,
    "magenta": 152,
    "pink": 166,
}

#: Glow this unsaturated has no trustworthy hue; it takes no part in finding peaks.
S_GLOW = 64
#: The lowest S floor ever written: below it, greys pass.
S_FLOOR_MIN = 40
#: Fluorescence must exceed this many noise sigmas (and half the pixel's V).
FLUOR_SIGMAS = 6.0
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


class CalibrationError(LuvdError):
    """Calibration cannot run on this input: the message says what to change."""


class NoGlowError(CalibrationError):
    """The UV frames show no paint glowing."""


# --------------------------------------------------------------------------- input


@dataclass(frozen=True, slots=True)
class Sweep:
    """A std frame and UV frames of the same still scene, one per exposure.

    ``exposures`` are in the camera driver's units (``uv_exposures`` of the
    rig file); ``None`` where unknown (a single saved UV frame).
    """

    std: np.ndarray
    uv: tuple[np.ndarray, ...]
    exposures: tuple[float | None, ...]
    source: str = "sweep"

    def __post_init__(self) -> None:
        if not self.uv:
            raise CalibrationError(f"{self.source}: no UV frames; give at least one")
        if len(self.exposures) != len(self.uv):
            raise CalibrationError(
                f"{self.source}: {len(self.uv)} UV frames but {len(self.exposures)} exposures; give one per frame"
            )
        if len(self.uv) > 1 and None in self.exposures:
            raise CalibrationError(f"{self.source}: a sweep of several UV frames needs every frame's exposure")
        for what, image in (("std frame", self.std), *((f"UV frame {i}", u) for i, u in enumerate(self.uv))):
            if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
                raise CalibrationError(
                    f"{self.source}: {what} must be an 8-bit BGR colour image, got shape {image.shape} {image.dtype}"
                )
            if image.shape != self.std.shape:
                raise CalibrationError(
                    f"{self.source}: {what} is {_size(image)} but the std frame is {_size(self.std)}; "
                    "every frame must come from the same camera at the same resolution"
                )


def _size(image: np.ndarray) -> str:
    return f"{image.shape[1]}x{image.shape[0]}"


def _read_png(path: Path) -> np.ndarray:
    """An image file as 8-bit BGR, or a message that says what is wrong with it."""
    if not path.is_file():
        raise CalibrationError(f"{path}: no such file")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot read it: {exc.strerror}") from None
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise CalibrationError(f"{path}: not an image OpenCV can decode (expected a PNG)")
    return image


_EXPOSURE_IN_NAME = re.compile(r"(\d+(?:\.\d+)?)(?!.*\d)")


def _exposure_from_name(path: Path) -> float | None:
    """``uv_80.png`` -> 80: the last number in the file's stem."""
    m = _EXPOSURE_IN_NAME.search(path.stem)
    return float(m.group(1)) if m else None


def load_sweep(std: Path, uv: Sequence[Path], exposures: Sequence[float] | None = None) -> Sweep:
    """A sweep from files: ``std`` and one PNG per UV exposure.

    Exposures come from ``exposures`` (one per UV file, in order) or else
    from the last number in each UV file's name (``uv_80.png``).
    """
    if not uv:
        raise CalibrationError("no UV images: give --uv FILE (once per exposure) or --dir DIR")
    if exposures:
        if len(exposures) != len(uv):
            raise CalibrationError(f"{len(uv)} --uv files but {len(exposures)} --exposure values; give one per file")
        exp: list[float | None] = [float(e) for e in exposures]
    else:
        exp = [_exposure_from_name(p) for p in uv]
        if len(uv) > 1 and any(e is None for e in exp):
            missing = ", ".join(str(p) for p, e in zip(uv, exp) if e is None)
            raise CalibrationError(
                f"no exposure in the name of {missing}; name UV files uv_<exposure>.png or pass --exposure once per file"
            )
    return Sweep(_read_png(std), tuple(_read_png(p) for p in uv), tuple(exp), source=str(std.parent))


def load_sweep_dir(directory: Path) -> Sweep:
    """A sweep saved as ``DIR/std.png`` and ``DIR/uv_<exposure>.png`` (what ``--save`` writes)."""
    if not directory.is_dir():
        raise CalibrationError(f"{directory}: no such directory")
    uv = sorted(directory.glob("uv_*.png"), key=lambda p: -(_exposure_from_name(p) or 0.0))
    if not uv:
        raise CalibrationError(f"{directory}: no uv_<exposure>.png files")
    return load_sweep(directory / "std.png", uv)


def save_sweep(sweep: Sweep, directory: Path) -> list[Path]:
    """Write a sweep as ``std.png`` and ``uv_<exposure>.png``, to calibrate again offline."""
    directory.mkdir(parents=True, exist_ok=True)
    out = [directory / "std.png"]
    _write_png(out[0], sweep.std)
    for i, (image, e) in enumerate(zip(sweep.uv, sweep.exposures)):
        path = directory / f"uv_{e:g}.png" if e is not None else directory / f"uv_frame{i}.png"
        _write_png(path, image)
        out.append(path)
    return out


def _write_png(path: Path, image: np.ndarray) -> None:
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise CalibrationError(f"{path}: could not encode the image as PNG")
    try:
        path.write_bytes(data.tobytes())
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot write it: {exc.strerror}") from None


def parse_hints(items: Sequence[str]) -> dict[str, float]:
    """``["needle=red", "cable=78"]`` -> class name to OpenCV hue."""
    hints: dict[str, float] = {}
    for item in items:
        name, sep, colour = item.partition("=")
        name, colour = name.strip(), colour.strip().lower()
        if not sep or not name or not colour:
            raise CalibrationError(f"--class {item!r}: expected NAME=COLOUR, e.g. needle=red")
        if not re.fullmatch(NAME_PATTERN, name):
            raise CalibrationError(f"--class {item!r}: {name!r} is not a valid class name (1 to 64 of A-Z a-z 0-9 _ -)")
        if colour in COLOUR_HUES:
            hints[name] = float(COLOUR_HUES[colour])
            continue
        try:
            hue = float(colour)
        except ValueError:
            hue = math.nan
        if not 0 <= hue <= 180:
            raise CalibrationError(
                f"--class {item!r}: colour must be one of {', '.join(COLOUR_HUES)} or an OpenCV hue 0-180"
            )
        hints[name] = hue % HUE_BINS
    return hints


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
    paint_level: int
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


def _leak_ratio(std: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Per channel, what fraction of the std frame a non-fluorescent surface shows under UV.

    The median over well-exposed pixels: paint and brighteners are a
    minority of any scene, so they do not move it.
    """
    s = std[::2, ::2].reshape(-1, 3).astype(np.float32)
    u = uv[::2, ::2].reshape(-1, 3).astype(np.float32)
    ratio = np.empty(3, np.float32)
    for c in range(3):
        ok = (s[:, c] >= 16) & (s[:, c] <= 250) & (u[:, c] < 255)
        if ok.sum() < 100:
            raise CalibrationError(
                "the std frame is too dark or too bright to tell reflection from fluorescence; "
                "take it with the white lamps on, at an exposure that clips nothing"
            )
        ratio[c] = float(np.median(u[ok, c] / s[ok, c]))
    return ratio


def _analyse(std: np.ndarray, uv: np.ndarray) -> _Frame:
    hsv = cv2.cvtColor(uv, cv2.COLOR_BGR2HSV)
    v = hsv[..., 2]
    ratio = _leak_ratio(std, uv)
    leak = std.astype(np.float32) * ratio
    leak_v = leak.max(axis=2)
    excess = (uv.astype(np.float32) - leak).max(axis=2)
    resid = v.astype(np.float32) - leak_v
    sample = resid[::2, ::2]
    sigma = max(1.0, 1.4826 * float(np.median(np.abs(sample - np.median(sample)))))
    fluorescent = (excess >= max(FLUOR_SIGMAS * sigma, 8.0)) & (excess >= 0.5 * v)
    # Split on the glow alone, reflection taken out: under strong ambient
    # light a white cloth reflects nearly as much as it glows.
    glow_level = np.clip(excess, 0, 255).astype(np.uint8)
    level = _paint_level(glow_level[fluorescent])
    paint = fluorescent & (glow_level > level)
    glow = paint & (hsv[..., 1] >= S_GLOW)
    clipped = (uv == 255).any(axis=2)
    return _Frame(hsv, fluorescent, paint, glow, leak_v, sigma, level, clipped, glow_level)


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
    return dataclasses.replace(frame, paint=ref.paint, glow=glow, paint_level=ref.paint_level, judge=ref)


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


# --------------------------------------------------------------------------- TOML


def _range_line(pick: ClassPick) -> str:
    """``ranges = [{ h = [..], s = [..], v = [..] }]`` in the shipped files' style, with a note."""
    lo, hi = pick.h
    hues = ", ".join(str(p.hue) for p in pick.peaks)
    note = f"luvd calibrate: paint at H {hues}" + (", wraps through red" if lo > hi else "")
    return f"ranges = [{{ h = [{lo}, {hi}], s = [{pick.s_floor}, 255], v = [{pick.v_floor}, 255] }}]  # {note}"


def _range_item(pick: ClassPick) -> Any:
    return tomlkit.parse(_range_line(pick))["ranges"]


def _new_class_table(cfg: LabelClass, pick: ClassPick) -> Table:
    """A whole class table, for a class the file does not have yet: nothing of it may be lost.

    Written as text and parsed, so it reads like the hand-written tables
    (inline tables with spaces, a blank line after it).
    """
    lines = ["[new]"]
    for key, value in cfg.model_dump(mode="json", exclude_defaults=True).items():
        if key == "ranges":
            lines.append(_range_line(pick))
        elif isinstance(value, dict):
            pairs = ", ".join(f"{k} = {tomlkit.item(v).as_string()}" for k, v in value.items())
            lines.append(f"{key} = {{ {pairs} }}")
        else:
            lines.append(f"{key} = {tomlkit.item(value).as_string()}")
    table: Table = tomlkit.parse("\n".join(lines) + "\n\n")["new"]  # type: ignore[assignment]
    return table


def update_rig_text(text: str, cal: Calibration, source: str = "<rig>") -> str:
    """``text`` (a rig file) with the calibrated classes' ranges replaced in place.

    Everything else stays as written, comments included: the file is edited
    with tomlkit, only ``ranges`` (and stale ``min_s``/``min_v``) of the
    calibrated classes change, and classes the file lacks are appended whole.
    The result is validated as a whole rig, and its calibrated classes must
    read back as the calibration made them, before it is returned.
    """
    try:
        doc = tomlkit.parse(text)
    except TOMLKitError as exc:
        raise CalibrationError(f"{source}: not valid TOML: {exc}") from None
    labels = doc.get("labels")
    if labels is None:
        labels = tomlkit.table()
        if not text.endswith("\n\n"):
            doc.add(tomlkit.nl())
        doc.add(tomlkit.comment("Colour rules, picked by luvd calibrate (OpenCV HSV: H 0-180, S and V 0-255)."))
        doc["labels"] = labels
    classes = labels.get("classes")
    if classes is None:
        classes = tomlkit.table(is_super_table=True)
        labels["classes"] = classes
    for name, pick in cal.picks.items():
        table = classes.get(name)
        if table is None:
            classes[name] = _new_class_table(cal.labels.classes[name], pick)
            continue
        for stale in ("min_s", "min_v"):
            if stale in table:
                del table[stale]
        table["ranges"] = _range_item(pick)
    new = tomlkit.dumps(doc)
    rig = validate(RigConfig, tomllib.loads(new), source)
    for name in cal.picks:
        if rig.labels.classes[name] != cal.labels.classes[name]:
            raise CalibrationError(
                f"{source}: [labels.classes.{name}] differs from the config the calibration started from; "
                "calibrate with this file as --config"
            )
    return new


def labels_section(text: str, cal: Calibration) -> str:
    """The ``[labels]`` section the calibration would write, as TOML."""
    doc = tomlkit.parse(update_rig_text(text, cal))
    out = tomlkit.document()
    out["labels"] = doc["labels"]
    return tomlkit.dumps(out)


def write_labels(path: Path, cal: Calibration) -> Path:
    """Rewrite the rig file at ``path`` (through symlinks) with the calibrated ranges, atomically."""
    target = path.resolve()
    try:
        text = target.read_text(encoding="utf-8")
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot read it: {exc.strerror}") from None
    new = update_rig_text(text, cal, str(path))
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", dir=target.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(new)
        os.replace(tmp, target)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise CalibrationError(f"{path}: cannot write it: {exc.strerror}") from None
    return target


# --------------------------------------------------------------------------- report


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
        text = f"{name}: h [{lo},{hi}] s>={pick.s_floor} v>={pick.v_floor}"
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
    labels = Labeller(cal.labels).label(cal.uv)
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
    _write_png(path, render_report(cal))
    return path


# --------------------------------------------------------------------------- live rig


async def capture_sweep(
    cfg: RigConfig, *, camera: str | None = None, robot: str = "calibrate", timeout: float = 10.0, pairs: int = 1
) -> Sweep:
    """A sweep from a running daemon: its UV exposures are the sweep.

    With ``pairs`` > 1 the pairs are stacked, so statistics pool over them
    (move the scene between them, if a robot can, to see more paint).
    """
    from clients.robot import RigClient

    from ..bus import Bus, client_config

    protocol.validate_name("robot", robot)
    cam = camera or next(iter(cfg.cameras))
    if cam not in cfg.cameras:
        raise CalibrationError(f"no camera {cam!r} in rig {cfg.rig!r}; it has {', '.join(cfg.cameras)}")
    got: list[protocol.CameraShot] = []
    async with Bus(client_config(cfg.zenoh)) as bus:
        client = RigClient(cfg.rig, bus=bus)
        await client.wait_for_daemon(timeout=min(timeout, 10.0))
        # Subscribed before asking: a pair published before its reply is read would be missed.
        inbox = bus.subscribe(protocol.pairs_selector(cfg.rig, robot), capacity=4)
        for n in range(pairs):
            result = await client.capture(robot, meta={"purpose": "calibrate", "n": n}, cameras=[cam], timeout=timeout)
            got.append(await _pair_shot(inbox, result.pair_id, cam, timeout))
    return _stack([s.std for s in got], [s.uv for s in got], [s.uv_exposures for s in got], f"rig {cfg.rig!r} camera {cam!r}")


async def _pair_shot(inbox: Inbox[Message], pair_id: str, camera: str, timeout: float) -> protocol.CameraShot:
    """The camera's shot from the pair ``pair_id``, skipping any other pair of this robot."""
    deadline = time.monotonic() + timeout
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise CalibrationError(f"pair {pair_id} was captured but never arrived within {timeout:.0f} s")
        try:
            msg = await asyncio.wait_for(inbox.get(), remaining)
        except TimeoutError:
            continue
        pair = protocol.PairMessage.decode(msg.payload.to_bytes())
        if pair.pair_id == pair_id:
            return pair.cameras[camera]


def _stack(stds: list[np.ndarray], uvs: list[list[np.ndarray]], exposures: list[list[float]], source: str) -> Sweep:
    if any(list(e) != list(exposures[0]) for e in exposures):
        raise CalibrationError(f"{source}: the pairs have different UV exposures; calibrate them separately")
    std = cv2.vconcat(stds) if len(stds) > 1 else stds[0]
    uv = tuple(cv2.vconcat([u[i] for u in uvs]) if len(uvs) > 1 else uvs[0][i] for i in range(len(uvs[0])))
    return Sweep(std, uv, tuple(float(e) for e in exposures[0]), source=source)


# --------------------------------------------------------------------------- command


def add_command(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Register ``luvd calibrate`` on the CLI's subparsers."""
    s = sub.add_parser(
        "calibrate",
        help="pick the UV exposure and each paint's HSV thresholds automatically",
        description=(
            "Without --std/--dir, ask the running daemon of --config for a pair (its UV exposures are the sweep). "
            "With --std and --uv (once per exposure; exposures from --exposure or from file names like uv_80.png), "
            "or --dir DIR holding std.png and uv_<exposure>.png, calibrate from files. Prints the [labels] TOML, "
            "or rewrites the rig file in place with --write."
        ),
    )
    s.add_argument("--config", type=Path, help="rig TOML file (default: the embedded simulated rig)")
    s.add_argument("--camera", help="camera to calibrate (default: the rig's first)")
    s.add_argument("--robot", default="calibrate", help="robot name for the capture request (default calibrate)")
    s.add_argument("--pairs", type=int, default=1, help="pairs to capture and pool (default 1)")
    s.add_argument("--timeout", type=float, default=10.0, help="seconds per capture (default 10)")
    s.add_argument("--std", type=Path, help="saved std frame (PNG)")
    s.add_argument("--uv", type=Path, action="append", default=[], help="saved UV frame (PNG), once per exposure")
    s.add_argument("--exposure", type=float, action="append", default=[], help="exposure of each --uv, in order")
    s.add_argument("--dir", type=Path, help="directory with std.png and uv_<exposure>.png")
    s.add_argument("--class", dest="hints", action="append", default=[], metavar="NAME=COLOUR",
                   help=f"class NAME wears COLOUR paint ({', '.join(COLOUR_HUES)} or an OpenCV hue); repeatable")
    s.add_argument("--on", choices=["labeller", "picked"], default="labeller",
                   help="pick thresholds on what the labeller sees under [labels] hdr (default), "
                   "or on the picked exposure alone (a rig that will capture only that one)")
    s.add_argument("--write", action="store_true", help="rewrite --config's [labels] in place, comments kept")
    s.add_argument("--report", type=Path, metavar="PATH.png", help="save a report image")
    s.add_argument("--save", type=Path, metavar="DIR", help="save the sweep used, to calibrate again offline")
    s.set_defaults(run=run)


async def run(args: argparse.Namespace) -> int:
    """``luvd calibrate``: see :func:`add_command` for the flags."""
    cv2.setNumThreads(1)
    if args.write and args.config is None:
        raise CalibrationError("--write needs --config FILE: the embedded simulated rig is not yours to rewrite")
    if args.pairs < 1:
        raise CalibrationError(f"--pairs must be at least 1, got {args.pairs}")
    hints = parse_hints(args.hints)
    cfg = load_rig(args.config)
    sweep = await _sweep_from_args(args, cfg)
    if args.save is not None:
        save_sweep(sweep, args.save)
    cal = await asyncio.to_thread(lambda: calibrate(sweep, cfg.labels, hints, on=args.on))
    for line in cal.warnings:
        print(f"luvd calibrate: warning: {line}", file=sys.stderr)
    if args.report is not None:
        save_report(cal, args.report)
    summary = "\n".join(f"# {line}" for line in cal.summary())
    if args.write:
        path = write_labels(args.config, cal)
        print(f"{summary}\n# wrote [labels] of {path}")
    else:
        text = (args.config or EMBEDDED_SIM).read_text(encoding="utf-8")
        print(f"{summary}\n{labels_section(text, cal)}", end="")
    return 0


async def _sweep_from_args(args: argparse.Namespace, cfg: RigConfig) -> Sweep:
    if args.dir is not None:
        if args.std is not None or args.uv:
            raise CalibrationError("give either --dir or --std/--uv, not both")
        return load_sweep_dir(args.dir)
    if args.std is not None or args.uv:
        if args.std is None:
            raise CalibrationError("--uv needs --std: the std frame tells reflection from glow")
        return load_sweep(args.std, args.uv, args.exposure)
    if args.exposure:
        raise CalibrationError("--exposure only applies to --uv files; a live rig reports its own exposures")
    return await capture_sweep(cfg, camera=args.camera, robot=args.robot, timeout=args.timeout, pairs=args.pairs)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m luvd.labelling.calibrate``: the command on its own, errors as messages."""
    parser = argparse.ArgumentParser(prog="luvd")
    add_command(parser.add_subparsers())
    args = parser.parse_args(["calibrate", *(sys.argv[1:] if argv is None else argv)])
    try:
        return int(asyncio.run(args.run(args)) or 0)
    except LuvdError as exc:
        print(f"luvd: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
