"""Synthetic LUV scenes with ground truth, and a fast camera model for them.

LUV ("Labels from UltraViolet") paints objects with transparent paint that
fluoresces under 365 nm UV. Under white light the paint is nearly invisible;
under UV it glows in its own colour, and HSV thresholds on the UV image give
segmentation masks and keypoints for the white-light image.

A :class:`Scene` holds two linear layers, both float32 BGR:

``white``
    Reflectance in [0, 1]: what the camera sees per unit of white light.
``uv``
    Emission per unit of UV lamp output: paint glow, the blue glow of white
    materials (optical brighteners), the weak glow of some dark plastics, and
    the faint violet tail that 365 nm LEDs leak into the visible band,
    reflected by everything (``UV_LEAK``; it keeps a UV frame from being
    pitch black, as real ones are not, and stays far below any threshold).

A frame is their linear combination (:func:`render`), so a frame taken while
one lamp ramps down and the other ramps up is simply a partial mix, which is
exactly what a real camera sees during a lamp transition.

Tasks, after the paper: ``towel`` (a cloth painted all over in yellow,
class ``towel``, with blue dots on its corners painted over that, class
``towel_corner``: keypoints plus one small mask per dot), ``cables``
(2-5 thin curves, some looped, painted along their length), ``needles``
(thin partial circles) and ``mixed``. Every scene also carries distractors
that trip naive detectors: blocks whose *visible* colour matches a paint's
glow but which do not fluoresce, a white cloth that glows blue under UV,
dark objects that glow weakly, and a textured table.

Ground truth (``masks``, ``keypoints``) covers paint only, and only where it
is visible. ``generate_scene(..., painted=False)`` gives the same layout with
no paint, for test sets; its masks say where the paint *would* be.
"""

from __future__ import annotations

import math
import threading
import time
import zlib
from dataclasses import dataclass, field

import cv2
import numpy as np

__all__ = [
    "HSV_RANGES",
    "K",
    "PAINTS",
    "PAINT_GLOW",
    "TASKS",
    "Scene",
    "generate_scene",
    "paint_threshold",
    "render",
]

TASKS = ("towel", "cables", "needles", "mixed")

#: Camera response: digital levels per unit of (lamp output x reflectance)
#: at exposure = gain = 1. A white-lit frame then averages ~120 levels and a
#: white cloth (reflectance ~0.9) sits near 215, below clipping.
K = 235.0

#: Paint glow under full UV, BGR, in units of ``Scene.uv``. OpenCV hues
#: (0-180) at K: red ~6, yellow ~31, green ~78, blue ~121; all with
#: S > 190, V > 170. Yellow sits midway between red's band (up to 20) and
#: green's (from 65), so the red halo of a needle lying on the towel or the
#: green one of a cable beside it cannot pull it out of its own band. It is
#: the dimmest (V ~176): a towel painted all over covers up to half the
#: frame, and its UV frames reach ~0.75 of a white-lit one's mean luma,
#: which the simulated rig's ``capture.verify.uv_max_white_ratio`` allows.
PAINT_GLOW: dict[str, tuple[float, float, float]] = {
    "red": (0.08, 0.25, 0.92),
    "yellow": (0.07, 0.75, 0.74),
    "green": (0.56, 0.88, 0.08),
    "blue": (0.95, 0.20, 0.22),
}
#: The paint each class wears (the towel's corner dots are painted over its yellow).
PAINTS: dict[str, str] = {"towel": "yellow", "towel_corner": "blue", "cable": "green", "needle": "red"}
#: The colour dried transparent paint pulls a surface toward under white light.
PAINT_TINT: dict[str, tuple[float, float, float]] = {
    "red": (0.55, 0.50, 0.95),
    "yellow": (0.50, 0.92, 0.95),
    "green": (0.60, 0.95, 0.55),
    "blue": (0.95, 0.70, 0.60),
}
#: How strongly the paint tints (a few digital levels at nominal exposure).
TINT_ALPHA = 0.04
#: Glow of paint spread by scattering and lens flare, as a fraction of the glow.
HALO = 0.12
#: Optical brighteners in white fabric and paper glow blue (OpenCV H ~112-115,
#: V ~90 at K): inside the blue paint's hue band, but much dimmer.
WHITE_GLOW = (0.34, 0.16, 0.10)
#: Some dark plastics and rubbers glow faintly (V ~11 at K).
DARK_GLOW = (0.025, 0.045, 0.03)
#: Visible violet tail of 365 nm LEDs, reflected by every surface (V <= ~18).
UV_LEAK = (0.08, 0.008, 0.045)

#: OpenCV HSV ranges (lower, upper) that pick each paint out of a UV frame.
#: Red and green follow the original LUV code. Blue keeps LUV's hue band but
#: needs a higher V floor: white materials glow blue too, only dimmer.
#: Yellow (LUV had none) takes 22-42, clear of red (up to 20) and green
#: (from 65) on both sides.
HSV_RANGES: dict[str, tuple[tuple[tuple[int, int, int], tuple[int, int, int]], ...]] = {
    "red": (((0, 80, 100), (20, 255, 255)), ((130, 80, 100), (180, 255, 255))),
    "yellow": (((22, 80, 100), (42, 255, 255)),),
    "green": (((65, 80, 100), (100, 255, 255)),),
    "blue": (((110, 80, 150), (130, 255, 255)),),
}

_F32 = np.float32
_SHIFT_LOCK = threading.Lock()


# --------------------------------------------------------------------------- scene


@dataclass(frozen=True, eq=False)
class Scene:
    """One tabletop, as two linear light layers plus ground truth.

    All arrays are read-only. ``regions`` maps every kind of object in the
    scene ("table", "towel", "cable", "needle", "red_block", "green_block",
    "blue_block", "white_cloth", "dark_object", "yellow_block") to its
    visible pixels, which tests and tools use to check what a detector
    fires on.
    """

    task: str
    seed: int
    painted: bool
    white: np.ndarray
    uv: np.ndarray
    masks: dict[str, np.ndarray]
    keypoints: dict[str, np.ndarray]
    paint_hue: dict[str, str]
    regions: dict[str, np.ndarray] = field(default_factory=dict)
    # What :meth:`shifted` needs: the bare table, which stays put, the object
    # labels, which say what moves, and the paint halo, which moves with it.
    _table_white: np.ndarray | None = field(default=None, repr=False)
    _labels: np.ndarray | None = field(default=None, repr=False)
    _halo: np.ndarray | None = field(default=None, repr=False)
    # A camera re-renders a nudged scene every frame: keep the last few shifts.
    _shifts: dict[tuple[int, int], Scene] = field(default_factory=dict, repr=False)

    @property
    def height(self) -> int:
        return int(self.white.shape[0])

    @property
    def width(self) -> int:
        return int(self.white.shape[1])

    def shifted(self, dx: int, dy: int) -> Scene:
        """The same objects moved by ``(dx, dy)`` pixels over the fixed table.

        That is what a robot nudging the scene looks like: everything on the
        table moves, the table does not. Objects pushed out of the frame are
        cut off; masks and keypoints move with them (keypoints may leave the
        image). Results are cached per scene, so asking again is free.
        """
        dx, dy = int(dx), int(dy)
        if dx == 0 and dy == 0:
            return self
        cached = self._shifts.get((dx, dy))
        if cached is not None:
            return cached
        if self._labels is None or self._table_white is None:
            raise ValueError("this scene lacks the layers needed to shift it")
        labels = _shift(self._labels, dx, dy, 0)
        moving = labels != 0
        bare = (~moving).view(np.uint8)
        table = self._table_white
        white = _shift(self.white, dx, dy, 0.0)
        cv2.copyTo(table, bare, white)
        uv_base = self.uv if self._halo is None else cv2.subtract(self.uv, self._halo)
        uv = _shift(uv_base, dx, dy, 0.0)
        cv2.copyTo(cv2.multiply(table, (*UV_LEAK, 0.0)), bare, uv)
        halo = None
        if self._halo is not None:
            halo = _shift(self._halo, dx, dy, 0.0)
            cv2.add(uv, halo, dst=uv)
        masks = {k: _shift(m, dx, dy, False) for k, m in self.masks.items()}
        regions = {k: _shift(m, dx, dy, False) for k, m in self.regions.items()}
        regions["table"] = ~moving
        off = np.array([dx, dy], _F32)
        keypoints = {k: (p + off).astype(_F32) for k, p in self.keypoints.items()}
        out = _freeze(
            Scene(
                task=self.task,
                seed=self.seed,
                painted=self.painted,
                white=np.ascontiguousarray(white, _F32),
                uv=np.ascontiguousarray(uv, _F32),
                masks=masks,
                keypoints=keypoints,
                paint_hue=dict(self.paint_hue),
                regions=regions,
                _table_white=table,
                _labels=labels,
                _halo=halo,
            )
        )
        with _SHIFT_LOCK:
            while len(self._shifts) >= 4:  # a few nudges per scene is plenty
                self._shifts.pop(next(iter(self._shifts)))
            self._shifts[(dx, dy)] = out
        return out


def _shift(a: np.ndarray, dx: int, dy: int, fill) -> np.ndarray:
    out = np.full_like(a, fill)
    h, w = a.shape[:2]
    if abs(dx) >= w or abs(dy) >= h:
        return out
    src_y = slice(max(0, -dy), h - max(0, dy))
    dst_y = slice(max(0, dy), h - max(0, -dy))
    src_x = slice(max(0, -dx), w - max(0, dx))
    dst_x = slice(max(0, dx), w - max(0, -dx))
    out[dst_y, dst_x] = a[src_y, src_x]
    return out


def _freeze(scene: Scene) -> Scene:
    arrays = [scene.white, scene.uv, scene._table_white, scene._labels, scene._halo]
    arrays += list(scene.masks.values()) + list(scene.keypoints.values())
    arrays += list(scene.regions.values())
    for a in arrays:
        if a is not None:
            a.flags.writeable = False
    return scene


# --------------------------------------------------------------------------- rendering

_NOISE_BANKS: dict[int, np.ndarray] = {}
_NOISE_LOCK = threading.Lock()


def _noise_bank(n: int) -> np.ndarray:
    """Twice ``n`` standard normal values, made once per frame size.

    A frame takes a random contiguous window of it: as good as fresh noise
    for a camera model, and free compared with drawing ~700k normals a frame.
    """
    bank = _NOISE_BANKS.get(n)
    if bank is None:
        with _NOISE_LOCK:
            bank = _NOISE_BANKS.get(n)
            if bank is None:
                bank = np.random.default_rng(0x1F5EED).standard_normal(2 * n, dtype=_F32)
                bank.flags.writeable = False
                _NOISE_BANKS[n] = bank
    return bank


def render(
    scene: Scene,
    *,
    white: float,
    uv: float,
    ambient: float,
    exposure: float,
    gain: float,
    noise: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """One camera frame of ``scene``: H x W x 3 uint8 BGR.

    ``white`` and ``uv`` are the lamps' mean output over the exposure (0-1),
    ``ambient`` the room light that leaks in (a fraction of the white lamp,
    always present), ``exposure`` and ``gain`` linear factors (1 = nominal),
    ``noise`` the read-noise standard deviation in levels at gain 1 (gain
    amplifies it). Pixels saturate at 0 and 255::

        pixel = exposure*gain*K*((white + ambient)*scene.white + uv*scene.uv)
                + N(0, (noise*gain)^2)

    About 0.2-0.5 ms at 640x360.
    """
    params = {"white": white, "uv": uv, "ambient": ambient, "exposure": exposure, "gain": gain, "noise": noise}
    for name, value in params.items():
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"render: {name} must be finite and >= 0, got {value!r}")
    scale = exposure * gain * K
    a = scale * (white + ambient)
    b = scale * uv
    sigma = noise * gain
    if sigma <= 0:
        return cv2.addWeighted(scene.white, a, scene.uv, b, 0.0, dtype=cv2.CV_8U)
    bank = _noise_bank(scene.white.size)
    off = int(rng.integers(0, bank.size - scene.white.size + 1))
    nz = bank[off : off + scene.white.size].reshape(scene.white.shape)
    if b == 0:
        return cv2.addWeighted(scene.white, a, nz, sigma, 0.0, dtype=cv2.CV_8U)
    if a == 0:
        return cv2.addWeighted(scene.uv, b, nz, sigma, 0.0, dtype=cv2.CV_8U)
    signal = cv2.addWeighted(scene.white, a, scene.uv, b, 0.0)
    return cv2.addWeighted(signal, 1.0, nz, sigma, 0.0, dtype=cv2.CV_8U)


def paint_threshold(bgr: np.ndarray, colour: str) -> np.ndarray:
    """Where a uint8 BGR frame shows ``colour`` paint glowing (H x W bool),
    using :data:`HSV_RANGES`."""
    hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
    out = np.zeros(bgr.shape[:2], np.uint8)
    for lo, hi in HSV_RANGES[colour]:
        out |= cv2.inRange(hsv, np.array(lo, np.uint8), np.array(hi, np.uint8))
    return out != 0


# --------------------------------------------------------------------------- generation

_TOWEL_COLOURS = (
    (0.80, 0.62, 0.42),  # light blue
    (0.58, 0.72, 0.84),  # beige
    (0.55, 0.55, 0.56),  # grey
    (0.72, 0.62, 0.90),  # pink
    (0.42, 0.78, 0.86),  # yellow
    (0.62, 0.78, 0.52),  # mint
)
_CABLE_COLOURS = (
    (0.06, 0.06, 0.07),  # black
    (0.30, 0.30, 0.32),  # dark grey
    (0.55, 0.55, 0.55),  # grey
    (0.55, 0.70, 0.78),  # beige
    (0.65, 0.35, 0.12),  # blue
    (0.10, 0.70, 0.85),  # yellow
    (0.08, 0.38, 0.85),  # orange
)
_TABLES = (
    ((0.36, 0.52, 0.70), "wood"),  # light oak
    ((0.30, 0.42, 0.58), "wood"),  # darker wood
    ((0.52, 0.53, 0.54), "laminate"),  # grey laminate
    ((0.50, 0.56, 0.60), "laminate"),  # warm grey
)
_RED_BLOCK = (0.12, 0.16, 0.78)  # visible hue ~3: the red paint's glow hue
_YELLOW_BLOCK = (0.10, 0.72, 0.74)  # visible hue ~29: the yellow paint's glow hue
_GREEN_BLOCK = (0.46, 0.70, 0.14)  # visible hue ~78: the green paint's glow hue
_BLUE_BLOCK = (0.72, 0.26, 0.18)  # visible hue ~118
_WHITE_CLOTH = (0.88, 0.90, 0.90)
_DARK = (0.07, 0.06, 0.06)
_STEEL = (0.66, 0.66, 0.68)


@dataclass
class _Claim:
    id: int
    sl: tuple[slice, slice]
    m: np.ndarray  # bool, the ROI's pixels this object owns

    @property
    def empty(self) -> bool:
        return not self.m.any()


class _Canvas:
    """Objects are drawn top to bottom: each only takes pixels still free."""

    def __init__(self, h: int, w: int) -> None:
        self.h, self.w = h, w
        self.white = np.empty((h, w, 3), _F32)
        self.emit = np.zeros((h, w, 3), _F32)
        self.labels = np.zeros((h, w), np.uint8)  # 0 = table
        self.kinds: list[str] = ["table"]
        self._buf = np.zeros((h, w), np.uint8)

    def blank(self) -> np.ndarray:
        self._buf.fill(0)
        return self._buf

    def claim(self, drawn: np.ndarray, kind: str, within: _Claim | None = None) -> _Claim:
        """Take the free pixels of ``drawn`` (a uint8 mask) for a new object.

        With ``within``, take them from that object instead (paint on it).
        """
        ident = len(self.kinds)
        if ident > 255:
            raise RuntimeError("too many objects in one scene")
        self.kinds.append(kind)
        x, y, bw, bh = cv2.boundingRect(drawn)
        if bw == 0 or bh == 0:
            return _Claim(ident, (slice(0, 0), slice(0, 0)), np.zeros((0, 0), bool))
        sl = (slice(y, y + bh), slice(x, x + bw))
        owner = 0 if within is None else within.id
        m = (drawn[sl] != 0) & (self.labels[sl] == owner)
        self.labels[sl][m] = ident
        return _Claim(ident, sl, m)

    def fill(self, c: _Claim, colour, tex: np.ndarray | None = None, glow=None, glow_tex=None) -> None:
        if c.empty:
            return
        m = c.m.view(np.uint8)
        cv2.copyTo(_coloured(colour, tex, c.m.shape), m, self.white[c.sl])
        if glow is not None:
            cv2.copyTo(_coloured(glow, glow_tex, c.m.shape), m, self.emit[c.sl])


def _coloured(colour, tex: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray:
    """An H x W x 3 float32 image: ``colour`` (BGR) times ``tex`` (H x W)."""
    if tex is None:
        out = np.empty((*shape, 3), _F32)
        out[:] = np.asarray(colour, _F32)
        return out
    grey = cv2.cvtColor(np.asarray(tex, _F32), cv2.COLOR_GRAY2BGR)
    return cv2.multiply(grey, (*map(float, colour), 0.0))


def _smooth_noise(rng: np.random.Generator, h: int, w: int, cell: float, cell_x: float | None = None) -> np.ndarray:
    """Roughly unit-variance noise with features ``cell`` pixels across
    (``cell_x`` along x, if given: elongated features)."""
    cell_x = cell if cell_x is None else cell_x
    gh, gw = max(2, int(h / cell) + 2), max(2, int(w / cell_x) + 2)
    small = rng.standard_normal((gh, gw), dtype=_F32)
    if min(cell, cell_x) <= 6:
        return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    # smooth (cubic) at quarter size, then a cheap linear step to full size
    mid = cv2.resize(small, (max(w // 4, gw), max(h // 4, gh)), interpolation=cv2.INTER_CUBIC)
    return cv2.resize(mid, (w, h), interpolation=cv2.INTER_LINEAR)


def _sub(a: np.ndarray, c: _Claim) -> np.ndarray:
    return a[c.sl]


def _pts16(p: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(p, np.float64) * 16).astype(np.int32).reshape(-1, 1, 2)


_DILATE_2 = np.ones((2, 2), np.uint8)


def _stroke(buf: np.ndarray, draw, width: int) -> None:
    """Draw a stroke exactly ``width`` (1-5) pixels wide.

    OpenCV's ``thickness`` only makes odd widths (1, 3, 5); even ones are a
    narrower stroke grown by one pixel.
    """
    thickness = {1: 1, 2: 1, 3: 2, 4: 2, 5: 3}[width]
    draw(buf, thickness)
    if width in (2, 4):
        cv2.dilate(buf, _DILATE_2, dst=buf)


def _irregular_quad(rng, cx, cy, hw, hh, angle, jitter, wave):
    """A cloth outline: a jittered rotated rectangle with wavy edges.

    Returns the 4 corners and the outline polygon (corners included).
    """
    base = np.array([(-1, -1), (1, -1), (1, 1), (-1, 1)], np.float64)
    base = base * (hw, hh) + rng.uniform(-jitter, jitter, (4, 2)) * (hw, hh)
    ca, sa = math.cos(angle), math.sin(angle)
    corners = base @ np.array([[ca, sa], [-sa, ca]]) + (cx, cy)
    pts = []
    n_sub = 14
    t = np.arange(n_sub) / n_sub
    for i in range(4):
        p0, p1 = corners[i], corners[(i + 1) % 4]
        d = p1 - p0
        nrm = np.array([-d[1], d[0]]) / (np.hypot(*d) + 1e-9)
        k = rng.integers(1, 4)
        off = wave * np.sin(math.pi * t) * np.sin(k * math.pi * t + rng.uniform(0, 2 * math.pi))
        pts.append(p0 + t[:, None] * d + off[:, None] * nrm)
    return corners, np.concatenate(pts)


def _cable_path(rng, w, h, loop: bool) -> np.ndarray:
    """A smooth random walk that stays in frame; with ``loop``, one full turn."""
    margin = 12.0
    step = 3.0
    scale = min(w, h)
    length = rng.uniform(0.7, 1.4) * scale
    n = max(20, int(length / step))
    p = np.array([rng.uniform(margin, w - margin), rng.uniform(margin, h - margin)])
    heading = math.atan2(h / 2 - p[1], w / 2 - p[0]) + rng.uniform(-1.0, 1.0)
    kappa = 0.0
    loop_at = int(rng.uniform(0.25, 0.6) * n) if loop else -1
    loop_r = rng.uniform(12.0, 30.0)
    loop_steps = int(2 * math.pi * loop_r / step)
    loop_dir = rng.choice((-1.0, 1.0))
    kicks = rng.standard_normal(n) * 0.012
    out = np.empty((n + loop_steps, 2))
    i = 0
    k = 0
    while i < n + (loop_steps if loop else 0) and k < out.shape[0]:
        if loop and loop_at <= i < loop_at + loop_steps:
            heading += loop_dir * step / loop_r
        else:
            j = min(i, n - 1)
            kappa = 0.92 * kappa + kicks[j]
            heading += kappa
        nxt = p + step * np.array([math.cos(heading), math.sin(heading)])
        if not (margin <= nxt[0] <= w - margin and margin <= nxt[1] <= h - margin):
            # steer back toward the middle of the frame
            to_c = math.atan2(h / 2 - p[1], w / 2 - p[0])
            diff = (to_c - heading + math.pi) % (2 * math.pi) - math.pi
            heading += 0.5 * diff
            kappa = 0.0
            nxt = p + step * np.array([math.cos(heading), math.sin(heading)])
            nxt = np.clip(nxt, (margin, margin), (w - margin, h - margin))
        out[k] = p
        p = nxt
        k += 1
        i += 1
    return out[:k]


def _place(rng, canvas: _Canvas, draw, tries: int = 20, min_free: float = 0.6):
    """Draw a shape (``draw(rng, buf)``) where it overlaps little with what is there."""
    best = None
    for _ in range(tries):
        state = rng.bit_generator.state
        buf = canvas.blank()
        draw(rng, buf)
        x, y, bw, bh = cv2.boundingRect(buf)
        if bw == 0:
            continue
        sub = buf[y : y + bh, x : x + bw] != 0
        area = int(sub.sum())
        free = int((sub & (canvas.labels[y : y + bh, x : x + bw] == 0)).sum())
        frac = free / max(area, 1)
        if frac >= min_free:
            return buf
        if best is None or frac > best[0]:
            best = (frac, state)
    if best is None:
        return canvas.blank()
    # redraw the best candidate (restore the generator to where it drew it)
    after = rng.bit_generator.state
    rng.bit_generator.state = best[1]
    buf = canvas.blank()
    draw(rng, buf)
    rng.bit_generator.state = after
    return buf


def _glow_gains(
    claims: list[_Claim],
    white: np.ndarray,
    glow_range: tuple[float, float],
    key: tuple[str, int, int, int, str],
) -> np.ndarray:
    """One glow factor per painted object of a class, for HDR scenes.

    Factors are log-uniform over ``glow_range`` and stratified (one per
    equal slice of the log range), so every scene with two
    or more objects of a class has both weak and strong paint; they are then
    handed out by the objects' albedo, darkest first, because paint on a dark
    material glows weakly (the substrate absorbs what would scatter back).
    They come from their own generator, so the layout does not change.
    """
    n = len(claims)
    lo, hi = (float(x) for x in glow_range)
    task, seed, w, h, cls = key
    seq = np.random.SeedSequence([zlib.crc32(b"glow"), zlib.crc32(task.encode()), seed % (1 << 64), w, h,
                                  zlib.crc32(cls.encode())])
    rng = np.random.default_rng(seq)
    u = (np.arange(n) + rng.uniform(0.0, 1.0, n)) / max(n, 1)
    factors = lo * (hi / lo) ** u
    albedo = np.array([float(white[c.sl][c.m].mean()) if not c.empty else 0.0 for c in claims])
    out = np.empty(n)
    out[np.argsort(albedo, kind="stable")] = factors
    return out


def generate_scene(
    task: str,
    seed: int,
    width: int,
    height: int,
    *,
    painted: bool = True,
    glow_range: tuple[float, float] | None = None,
) -> Scene:
    """A deterministic scene for ``(task, seed, width, height)``.

    ``painted=False`` gives the same layout with no paint: no tint under
    white light, no paint glow under UV. Masks and keypoints are the same in
    both: they say where the painted parts are (or would be). ~15-25 ms at
    640x360.

    ``glow_range=(lo, hi)`` makes a high-dynamic-range scene for testing
    exposure fusion: each painted object's glow is scaled by its own factor
    in ``[lo, hi]`` (see :func:`_glow_gains`), so that paint on dark
    materials glows too weakly for a short exposure and thick coats on light
    ones saturate a long one. The layout is the same as without it; the
    default (``None``) leaves every scene exactly as it always was.
    """
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; expected one of {', '.join(TASKS)}")
    w, h = int(width), int(height)
    if w < 64 or h < 64:
        raise ValueError(f"scene must be at least 64x64 pixels, got {w}x{h}")
    if glow_range is not None:
        lo, hi = (float(x) for x in glow_range)
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
            raise ValueError(f"glow_range needs 0 < lo <= hi, got {glow_range!r}")
    seq = np.random.SeedSequence([zlib.crc32(task.encode()), int(seed) % (1 << 64), w, h])
    rng = np.random.default_rng(seq)
    s = min(w, h) / 360.0  # size unit for things that scale with the frame
    cv = _Canvas(h, w)
    fine = _smooth_noise(rng, h, w, 2.0)
    low = _smooth_noise(rng, h, w, 45.0 * max(s, 0.3))

    # ---- table
    base, kind = _TABLES[rng.integers(len(_TABLES))]
    if kind == "wood":
        # growth rings run along the boards (x) and wander slowly
        warp = _smooth_noise(rng, h, w, 90.0 * max(s, 0.3), 260.0 * max(s, 0.3))
        streak = _smooth_noise(rng, h, w, 1.5, 40.0)
        freq = rng.uniform(0.025, 0.05) / max(s, 0.3)
        yy = np.arange(h, dtype=_F32)[:, None]
        grain = np.sin((yy * freq + 0.8 * warp) * (2 * math.pi), dtype=_F32)
        tex = 1.0 + 0.05 * grain + 0.06 * low + 0.03 * streak + 0.015 * fine
    else:
        speck = (fine > 1.6).astype(_F32)
        tex = 1.0 + 0.05 * low + 0.05 * fine - 0.15 * speck
    cv2.multiply(cv2.cvtColor(tex, cv2.COLOR_GRAY2BGR), (*base, 0.0), dst=cv.white)
    table_white = cv.white.copy()

    classes: list[str] = []
    hues: dict[str, str] = {}
    keypoints: dict[str, np.ndarray] = {}
    paint_claims: dict[str, list[_Claim]] = {}
    want_towel = task in ("towel", "mixed")
    want_cables = task in ("cables", "mixed")
    want_needles = task in ("needles", "mixed")
    # Each class wears one paint, as in a lab, so one label config fits every
    # scene. Single-task scenes used to draw theirs; the draws stay so that
    # every seed keeps its layout.
    for cls, wanted in (("towel_corner", want_towel), ("cable", want_cables), ("needle", want_needles)):
        if wanted:
            hues[cls] = PAINTS[cls]
            if task != "mixed" and cls != "needle":
                rng.integers(2)
    if want_towel:  # came after those draws: it takes none
        hues["towel"] = PAINTS["towel"]

    # ---- plan the towel first: needles (drawn above it) keep off its corners
    towel = None
    if want_towel:
        frac = (0.22, 0.34) if task == "mixed" else (0.32, 0.44)
        for _ in range(50):
            hw = rng.uniform(*frac) * w
            hh = rng.uniform(*frac) * h
            if task == "mixed":
                cx = rng.uniform(0.3, 0.7) * w
                cy = rng.uniform(0.35, 0.65) * h
            else:
                cx = w / 2 + rng.uniform(-0.08, 0.08) * w
                cy = h / 2 + rng.uniform(-0.08, 0.08) * h
            corners, poly = _irregular_quad(
                rng, cx, cy, hw, hh, rng.uniform(-0.35, 0.35), 0.2, rng.uniform(3.0, 10.0) * s
            )
            m = 14 * s + 4
            inside = (poly[:, 0] > m).all() and (poly[:, 0] < w - m).all()
            inside = inside and (poly[:, 1] > m).all() and (poly[:, 1] < h - m).all()
            if inside:
                break
            frac = (frac[0] * 0.92, frac[1] * 0.92)
        r_dot = float(np.clip(rng.uniform(4.0, 7.0) * s, 3.0, 9.0))
        dots = []
        for i in range(4):
            u1 = corners[(i + 1) % 4] - corners[i]
            u2 = corners[(i - 1) % 4] - corners[i]
            u1 /= np.hypot(*u1)
            u2 /= np.hypot(*u2)
            half = 0.5 * math.acos(float(np.clip(u1 @ u2, -1.0, 1.0)))
            bis = u1 + u2
            bis /= np.hypot(*bis)
            dots.append(corners[i] + bis * (r_dot / max(math.sin(half), 0.3) + 2.0))
        towel = (poly, np.array(dots), r_dot, _TOWEL_COLOURS[rng.integers(len(_TOWEL_COLOURS))])
        keypoints["towel_corner"] = np.array(dots, _F32)

    # ---- needles: the top layer
    if want_needles:
        classes.append("needle")
        paint_claims["needle"] = []
        n = int(rng.integers(2, 5) if task == "mixed" else rng.integers(3, 7))
        circles: list[tuple[float, float, float]] = []
        for _ in range(n):
            for _attempt in range(30):
                length = rng.uniform(20.0, 80.0) * min(1.0, max(s, 0.4))
                sweep = (0.25, 0.375, 0.5, 0.625)[rng.integers(4)]
                r = length / (2 * math.pi * sweep)
                cx = rng.uniform(r + 6, w - r - 6)
                cy = rng.uniform(r + 6, h - r - 6)
                start = rng.uniform(0, 360)
                width_px = int(rng.integers(1, 4))
                ok = all(math.hypot(cx - a, cy - b) > r + c + 4 for a, b, c in circles)
                if ok and towel is not None:
                    ang = np.radians(start + np.linspace(0, 360 * sweep, 24))
                    arc = np.stack([cx + r * np.cos(ang), cy + r * np.sin(ang)], 1)
                    d = np.hypot(*(arc[:, None, :] - towel[1][None]).transpose(2, 0, 1))
                    ok = d.min() > towel[2] + 8
                if ok:
                    break
            circles.append((cx, cy, r))
            buf = cv.blank()
            centre, axes = (round(cx * 16), round(cy * 16)), (round(r * 16), round(r * 16))
            end = start + 360 * sweep
            _stroke(buf, lambda b, t: cv2.ellipse(b, centre, axes, 0.0, start, end, 255, t, cv2.LINE_8, 4), width_px)
            c = cv.claim(buf, "needle")
            shade = 1.0 + 0.12 * _sub(low, c) + 0.06 * _sub(fine, c)
            cv.fill(c, _STEEL, shade)
            paint_claims["needle"].append(c)

    # ---- towel, painted all over, with corner dots painted on top
    if towel is not None:
        classes += ["towel", "towel_corner"]
        poly, dots, r_dot, colour = towel
        buf = cv.blank()
        cv2.fillPoly(buf, [_pts16(poly)], 255, cv2.LINE_8, 4)
        body = cv.claim(buf, "towel")
        if not body.empty:
            ys, xs = body.sl
            yy = np.arange(ys.start, ys.stop, dtype=_F32)[:, None]
            xx = np.arange(xs.start, xs.stop, dtype=_F32)[None, :]
            weave = np.sin(xx * 1.9) * np.sin(yy * 1.9)
            folds = _smooth_noise(rng, ys.stop - ys.start, xs.stop - xs.start, 110.0 * max(s, 0.3))
            crease = 1.0 / (1.0 + (8.0 * folds) ** 2)  # thin lines where the folds turn over
            tex = (1.0 + 0.07 * folds - 0.09 * crease) * (1.0 + 0.035 * weave) + 0.02 * _sub(fine, body)
            cv.fill(body, colour, tex)
        # The whole visible cloth is painted, dots included: they lie on it.
        paint_claims["towel"] = [body]
        paint_claims["towel_corner"] = []
        for d in dots:
            buf = cv.blank()
            cv2.circle(buf, (round(d[0] * 16), round(d[1] * 16)), round(r_dot * 16), 255, -1, cv2.LINE_8, 4)
            paint_claims["towel_corner"].append(cv.claim(buf, "towel", within=body))

    # ---- cables, below the towel (a towel may lie across a cable)
    if want_cables:
        classes.append("cable")
        paint_claims["cable"] = []
        n = int(rng.integers(2, 4) if task == "mixed" else rng.integers(2, 6))
        for i in range(n):
            loop = i == 0 or rng.random() < 0.4
            path = _cable_path(rng, w, h, loop)
            width_px = int(rng.integers(2, 5))
            colour = np.asarray(_CABLE_COLOURS[rng.integers(len(_CABLE_COLOURS))], _F32)
            buf = cv.blank()
            line = [_pts16(path)]
            _stroke(buf, lambda b, t: cv2.polylines(b, line, False, 255, t, cv2.LINE_8, 4), width_px)
            c = cv.claim(buf, "cable")
            if not c.empty:
                shade = 1.0 + 0.05 * _sub(fine, c)
                cv.fill(c, colour, shade)
                if width_px >= 3:  # a specular line along the cable's crown
                    hl = np.zeros((h, w), np.uint8)
                    cv2.polylines(hl, line, False, 255, 1, cv2.LINE_8, 4)
                    hm = c.m & (hl[c.sl] != 0)
                    cv.white[c.sl][hm] = np.minimum(colour * 1.3 + 0.12, 1.0)
            paint_claims["cable"].append(c)

    # ---- distractors, under everything above
    sz = 28.0 * s

    def block(colour):
        def draw(rng, buf):
            cx, cy = rng.uniform(0.05, 0.95) * w, rng.uniform(0.05, 0.95) * h
            bw, bh = rng.uniform(1.0, 2.4) * sz, rng.uniform(0.8, 1.8) * sz
            box = cv2.boxPoints(((cx, cy), (bw, bh), rng.uniform(0, 180)))
            cv2.fillPoly(buf, [_pts16(box)], 255, cv2.LINE_8, 4)
        return draw

    for kind, colour in (("red_block", _RED_BLOCK), ("green_block", _GREEN_BLOCK), ("blue_block", _BLUE_BLOCK)):
        c = cv.claim(_place(rng, cv, block(colour)), kind)
        if not c.empty:
            cv.fill(c, colour, 1.0 + 0.04 * _sub(low, c) + 0.02 * _sub(fine, c))

    def white_cloth(rng, buf):
        hw, hh = rng.uniform(1.6, 3.0) * sz, rng.uniform(1.4, 2.6) * sz
        cx, cy = rng.uniform(0.1, 0.9) * w, rng.uniform(0.1, 0.9) * h
        _, poly = _irregular_quad(rng, cx, cy, hw, hh, rng.uniform(0, math.pi), 0.2, 4.0 * s)
        cv2.fillPoly(buf, [_pts16(poly)], 255, cv2.LINE_8, 4)

    c = cv.claim(_place(rng, cv, white_cloth), "white_cloth")
    if not c.empty:
        folds = _sub(low, c)
        tex = 1.0 + 0.05 * folds - 0.06 * np.abs(folds) + 0.02 * _sub(fine, c)
        cv.fill(c, _WHITE_CLOTH, tex, WHITE_GLOW, 0.92 + 0.08 * folds)

    def dark(rng, buf):
        cx, cy = rng.uniform(0.05, 0.95) * w, rng.uniform(0.05, 0.95) * h
        ax = (round(rng.uniform(0.6, 1.4) * sz * 16), round(rng.uniform(0.4, 1.0) * sz * 16))
        cv2.ellipse(buf, (round(cx * 16), round(cy * 16)), ax, rng.uniform(0, 180), 0, 360, 255, -1, cv2.LINE_8, 4)

    for _ in range(int(rng.integers(1, 3))):
        c = cv.claim(_place(rng, cv, dark), "dark_object")
        if not c.empty:
            cv.fill(c, _DARK, 1.0 + 0.1 * _sub(fine, c), DARK_GLOW, 1.0 + 0.2 * _sub(low, c))

    # Last, so that its draws leave every earlier object where it always was.
    c = cv.claim(_place(rng, cv, block(_YELLOW_BLOCK)), "yellow_block")
    if not c.empty:
        cv.fill(c, _YELLOW_BLOCK, 1.0 + 0.04 * _sub(low, c) + 0.02 * _sub(fine, c))

    # ---- ground truth: visible paint only
    labels = cv.labels
    masks: dict[str, np.ndarray] = {}
    for cls in classes:
        masks[cls] = np.zeros((h, w), bool)
        for c in paint_claims[cls]:
            masks[cls][c.sl] |= c.m
        keypoints.setdefault(cls, np.zeros((0, 2), _F32))
    kind_names = list(dict.fromkeys(cv.kinds))
    kind_lut = np.zeros(256, np.uint8)
    kind_lut[: len(cv.kinds)] = [kind_names.index(k) for k in cv.kinds]
    kind_map = kind_lut[labels]
    regions = {k: kind_map == i for i, k in enumerate(kind_names)}

    # ---- paint: a faint tint under white light, a bright glow under UV
    halo = None
    if painted and classes:
        glow_only = np.zeros((h, w, 3), _F32)
        # In drawing order: the corner dots' blue replaces the towel's yellow
        # glow under them (a top coat takes up the UV before the coat below
        # sees it), while their tints add up, as two coats of paint do.
        for cls in classes:
            tint = np.asarray(PAINT_TINT[hues[cls]], _F32) * TINT_ALPHA
            gains = None
            if glow_range is not None:
                gains = _glow_gains(paint_claims[cls], cv.white, glow_range, (task, int(seed), w, h, cls))
            for i, c in enumerate(paint_claims[cls]):
                if c.empty:
                    continue
                m = c.m.view(np.uint8)
                strength = 0.9 + 0.1 * np.clip(_sub(low, c), -1.0, 1.0)  # uneven coats
                if gains is not None:
                    strength = strength * _F32(gains[i])
                glow = _coloured(PAINT_GLOW[hues[cls]], strength, c.m.shape)
                cv2.copyTo(glow, m, cv.emit[c.sl])
                cv2.copyTo(glow, m, glow_only[c.sl])
                roi = cv.white[c.sl]
                cv2.copyTo(roi * (1.0 - TINT_ALPHA) + tint, m, roi)
        small = cv2.resize(glow_only, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
        halo = cv2.resize(cv2.GaussianBlur(small, (0, 0), 1.5), (w, h), interpolation=cv2.INTER_LINEAR)
        halo *= HALO

    white = np.clip(cv.white, 0.0, 1.0, out=cv.white)
    np.clip(table_white, 0.0, 1.0, out=table_white)
    uv = cv.emit
    cv2.add(uv, cv2.multiply(white, (*UV_LEAK, 0.0)), dst=uv)
    if halo is not None:
        uv += halo

    return _freeze(
        Scene(
            task=task,
            seed=int(seed),
            painted=bool(painted),
            white=white,
            uv=uv,
            masks=masks,
            keypoints=keypoints,
            paint_hue={cls: hues[cls] for cls in classes},
            regions=regions,
            _table_white=table_white,
            _labels=labels,
            _halo=halo,
        )
    )


# --------------------------------------------------------------------------- benchmark


def _main() -> None:
    rng = np.random.default_rng(0)
    w, h = 640, 360
    for task in TASKS:
        t0 = time.perf_counter()
        n = 10
        for seed in range(n):
            sc = generate_scene(task, seed, w, h)
        gen_ms = (time.perf_counter() - t0) / n * 1e3
        kw = dict(ambient=0.02, exposure=1.0, gain=1.0, noise=2.0, rng=rng)
        frames = {
            "white": render(sc, white=1.0, uv=0.0, **kw),
            "uv": render(sc, white=0.0, uv=1.0, **kw),
            "dark": render(sc, white=0.0, uv=0.0, **kw),
            "mix": render(sc, white=0.4, uv=0.6, **kw),
        }
        t0 = time.perf_counter()
        reps = 300
        for i in range(reps):
            render(sc, white=0.3, uv=0.7, **kw)
        mix_ms = (time.perf_counter() - t0) / reps * 1e3
        t0 = time.perf_counter()
        for i in range(reps):
            render(sc, white=1.0, uv=0.0, **kw)
        white_ms = (time.perf_counter() - t0) / reps * 1e3
        stats = " ".join(f"{k}={f.mean():.1f}" for k, f in frames.items())
        print(
            f"{task:8s} generate {gen_ms:5.1f} ms  render mixed {mix_ms:.2f} ms, white-only {white_ms:.2f} ms  "
            f"means: {stats}  white>=255: {(frames['white'] == 255).mean() * 100:.2f}%"
        )


if __name__ == "__main__":
    _main()
