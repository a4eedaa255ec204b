"""What lies on the table: the painted parts, the things that fool a labeller, and the table.

Tasks, after the paper: ``towel`` (a cloth, painted all over for class
``towel``, with a dot of paint on each corner for ``towel_corner``),
``cables`` (2-5 thin curves, some looped), ``needles`` (thin partial
circles) and ``mixed``. Every scene also carries what trips a labeller:

- *look-alikes*: inert blocks and balls in each paint's colour, and now and
  then a red-stained table: under the UV lamp's visible leak they show
  their own colour, dimly;
- *optical brighteners*: white cloth and paper, which glow blue under UV;
- *dark substrates*: black cables and dark towels, on which paint glows at a
  third of its brightness on white, and a dark cloth cables may lie on;
- *occluders*: an inert block lying across a cable or a needle, so parts are
  partly covered;
- dark plastics that glow faintly, and textured tables.

Objects are planned first, then claimed top to bottom on the
:class:`~.raster.Canvas` (needles over the towel over cables over
everything else), so occlusion is exact.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from luvd.scenes.paints import BRIGHTENER_GLOW, DARK_GLOW, TINT_ALPHA, Paint, lookalike_reflectance, substrate_gain
from luvd.scenes.raster import Canvas, Claim, Disc, Polygon, Shape, Stroke

__all__ = ["TASKS", "Layout", "lay_out"]

TASKS = ("towel", "cables", "needles", "mixed")

_F32 = np.float32
Colour = tuple[float, float, float]

_TOWEL_COLOURS: tuple[Colour, ...] = (
    (0.80, 0.62, 0.42),  # light blue
    (0.58, 0.72, 0.84),  # beige
    (0.55, 0.55, 0.56),  # grey
    (0.72, 0.62, 0.90),  # pink
    (0.62, 0.78, 0.52),  # mint
    (0.30, 0.14, 0.08),  # navy: dim dots
    (0.12, 0.12, 0.13),  # charcoal: dim dots
)
_CABLE_COLOURS: tuple[Colour, ...] = (
    (0.05, 0.05, 0.06),  # black: dim paint
    (0.25, 0.25, 0.27),  # dark grey
    (0.55, 0.55, 0.55),  # grey
    (0.55, 0.70, 0.78),  # beige
    (0.65, 0.35, 0.12),  # blue
    (0.85, 0.86, 0.86),  # white
    (0.08, 0.38, 0.85),  # orange
)
_TABLES: tuple[tuple[Colour, str], ...] = (
    ((0.36, 0.52, 0.70), "wood"),  # light oak
    ((0.30, 0.42, 0.58), "wood"),  # darker wood
    ((0.16, 0.20, 0.62), "wood"),  # red-stained wood: a look-alike for red paint
    ((0.52, 0.53, 0.54), "laminate"),  # grey laminate
    ((0.50, 0.56, 0.60), "laminate"),  # warm grey
)
_WHITE_CLOTH: Colour = (0.88, 0.90, 0.90)
_PAPER: Colour = (0.92, 0.92, 0.91)
_DARK: Colour = (0.07, 0.06, 0.06)
_DARK_CLOTH: Colour = (0.09, 0.08, 0.10)
_STEEL: Colour = (0.66, 0.66, 0.68)
_GREY_BLOCK: Colour = (0.45, 0.47, 0.50)
_ORANGE: Colour = (0.08, 0.40, 0.88)


@dataclass(slots=True)
class Surface:
    """One claimed object and what it is made of."""

    claim: Claim
    region: str
    colour: Colour
    #: Brightness texture (H x W over the claim's box) for the colour, or None.
    tex: np.ndarray | None = None
    #: Fluorescence that is not paint (brighteners, dark plastics): colour and strength.
    glow: Colour | None = None
    glow_strength: float = 1.0
    #: The painted class, if any; the towel body's corner dots are painted on it.
    cls: str | None = None
    coat: float = 1.0


@dataclass(slots=True)
class Layout:
    """The claimed canvas, the surfaces on it and the keypoints, before any light."""

    canvas: Canvas
    table: tuple[Colour, str]
    table_tex: np.ndarray  # H x W brightness
    #: Slow unit-variance noise over the frame: uneven coats of paint follow it.
    low: np.ndarray
    surfaces: list[Surface]
    keypoints: dict[str, np.ndarray]
    classes: list[str]


def _smooth_noise(rng: np.random.Generator, h: int, w: int, cell: float, cell_x: float | None = None) -> np.ndarray:
    """Roughly unit-variance noise with features ``cell`` pixels across (``cell_x`` along x)."""
    cell_x = cell if cell_x is None else cell_x
    gh, gw = max(2, int(h / cell) + 2), max(2, int(w / cell_x) + 2)
    small = rng.standard_normal((gh, gw), dtype=_F32)
    if min(cell, cell_x) <= 6:
        return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    mid = cv2.resize(small, (max(w // 4, gw), max(h // 4, gh)), interpolation=cv2.INTER_CUBIC)
    return cv2.resize(mid, (w, h), interpolation=cv2.INTER_LINEAR)


def _irregular_quad(rng, cx, cy, hw, hh, angle, jitter, wave) -> tuple[np.ndarray, np.ndarray]:
    """A cloth outline: a jittered rotated rectangle with wavy edges; (corners, outline)."""
    base = np.array([(-1, -1), (1, -1), (1, 1), (-1, 1)], np.float64)
    base = base * (hw, hh) + rng.uniform(-jitter, jitter, (4, 2)) * (hw, hh)
    ca, sa = math.cos(angle), math.sin(angle)
    corners = base @ np.array([[ca, sa], [-sa, ca]]) + (cx, cy)
    pts = []
    t = np.arange(16) / 16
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
    margin, step = 12.0, 3.0
    n = max(20, int(rng.uniform(0.7, 1.4) * min(w, h) / step))
    p = np.array([rng.uniform(margin, w - margin), rng.uniform(margin, h - margin)])
    heading = math.atan2(h / 2 - p[1], w / 2 - p[0]) + rng.uniform(-1.0, 1.0)
    kappa = 0.0
    loop_at = int(rng.uniform(0.25, 0.6) * n) if loop else -1
    loop_r = rng.uniform(12.0, 30.0) * max(1.0, min(w, h) / 360.0)
    loop_steps = int(2 * math.pi * loop_r / step) if loop else 0
    loop_dir = rng.choice((-1.0, 1.0))
    kicks = rng.standard_normal(n) * 0.012
    out = np.empty((n + loop_steps, 2))
    for i in range(n + loop_steps):
        if loop and loop_at <= i < loop_at + loop_steps:
            heading += loop_dir * step / loop_r
        else:
            kappa = 0.92 * kappa + kicks[min(i, n - 1)]
            heading += kappa
        nxt = p + step * np.array([math.cos(heading), math.sin(heading)])
        if not (margin <= nxt[0] <= w - margin and margin <= nxt[1] <= h - margin):
            to_c = math.atan2(h / 2 - p[1], w / 2 - p[0])
            heading += 0.5 * ((to_c - heading + math.pi) % (2 * math.pi) - math.pi)
            kappa = 0.0
            nxt = np.clip(p + step * np.array([math.cos(heading), math.sin(heading)]), margin, (w - margin, h - margin))
        out[i] = p
        p = nxt
    return out


def _box(rng, cx: float, cy: float, bw: float, bh: float) -> Polygon:
    return Polygon(cv2.boxPoints(((cx, cy), (bw, bh), rng.uniform(0, 180))).astype(np.float64))


class _Builder:
    """Claims objects top to bottom and remembers what each is made of."""

    def __init__(self, rng: np.random.Generator, w: int, h: int) -> None:
        self.rng, self.w, self.h = rng, w, h
        self.s = min(w, h) / 360.0
        self.canvas = Canvas(h, w)
        self.surfaces: list[Surface] = []
        self.fine = _smooth_noise(rng, h, w, 2.0)
        self.low = _smooth_noise(rng, h, w, 45.0 * max(self.s, 0.3))

    def sub(self, field: np.ndarray, c: Claim) -> np.ndarray:
        return field[c.slices]

    def add(
        self,
        shapes: Shape | list[Shape],
        region: str,
        colour: Colour,
        *,
        within: Claim | None = None,
        tex: Callable[[Claim], np.ndarray] | None = None,
        **kw,
    ) -> Surface:
        c = self.canvas.claim(shapes, region, within)
        surface = Surface(c, region, colour, None if c.empty or tex is None else tex(c), **kw)
        self.surfaces.append(surface)
        return surface

    def shade(self, c: Claim, low: float, fine: float) -> np.ndarray:
        return 1.0 + low * self.sub(self.low, c) + fine * self.sub(self.fine, c)

    def place(self, make: Callable[[], Shape], tries: int = 20, min_free: float = 0.6) -> Shape:
        """A shape where it overlaps little with what is already claimed (above it)."""
        best: tuple[float, Shape] | None = None
        for _ in range(tries):
            shape = make()
            box = self.canvas._box(shape)
            free = self.canvas.free(box)
            if free >= min_free:
                return shape
            if best is None or free > best[0]:
                best = (free, shape)
        assert best is not None
        return best[1]


def lay_out(task: str, seed: int, w: int, h: int, paints: dict[str, Paint]) -> Layout:
    """Plan and claim every object of the scene ``(task, seed)``; deterministic."""
    seq = np.random.SeedSequence([zlib.crc32(task.encode()), int(seed) % (1 << 64), w, h, 2])
    rng = np.random.default_rng(seq)
    b = _Builder(rng, w, h)
    s = b.s
    want = {
        "towel": task in ("towel", "mixed"),
        "cable": task in ("cables", "mixed"),
        "needle": task in ("needles", "mixed"),
    }
    keypoints: dict[str, np.ndarray] = {}
    classes: list[str] = []

    # ---- plan the parts: the towel first, so needles keep off its corners
    towel = _plan_towel(rng, w, h, s, task) if want["towel"] else None
    needles = _plan_needles(rng, w, h, s, task, towel) if want["needle"] else []
    cables = _plan_cables(rng, w, h, s, task) if want["cable"] else []

    # ---- occluders: inert things lying across a part, on top of everything
    paths = [n.points for n in needles] + [c[0].points for c in cables]
    for _ in range(int(rng.integers(0, 3)) if paths else 0):
        path = paths[int(rng.integers(len(paths)))]
        cx, cy = path[int(rng.integers(len(path)))]
        size = rng.uniform(10.0, 22.0) * s
        b.add(
            _box(rng, cx, cy, size * rng.uniform(1.2, 2.2), size * rng.uniform(0.5, 0.9)),
            "occluder",
            _GREY_BLOCK,
            tex=lambda c: b.shade(c, 0.04, 0.02),
        )

    # ---- needles: steel, painted along their length
    if needles:
        classes.append("needle")
        for stroke in needles:
            b.add(
                stroke,
                "needle",
                _STEEL,
                tex=lambda c: b.shade(c, 0.12, 0.06),
                cls="needle" if "needle" in paints else None,
                coat=_coat(rng),
            )

    # ---- the towel, painted all over, with a dot of paint on each corner
    if towel is not None:
        classes += ["towel", "towel_corner"]
        poly, dots, r_dot, colour = towel
        body = b.add(
            Polygon(poly),
            "towel",
            colour,
            tex=lambda c: _weave(b, c),
            cls="towel" if "towel" in paints else None,
            coat=_coat(rng),
        )
        if "towel_corner" in paints:  # unpainted dots would only be more towel
            for d in dots:
                b.add(
                    Disc((float(d[0]), float(d[1])), r_dot),
                    "towel",
                    colour,
                    within=body.claim,
                    tex=lambda c: _weave(b, c),
                    cls="towel_corner",
                    coat=_coat(rng),
                )
            keypoints["towel_corner"] = np.asarray(dots, _F32)

    # ---- cables, below the towel (a towel may lie across a cable)
    if cables:
        classes.append("cable")
        for stroke, colour in cables:
            b.add(
                stroke,
                "cable",
                colour,
                tex=lambda c: b.shade(c, 0.0, 0.05),
                cls="cable" if "cable" in paints else None,
                coat=_coat(rng),
            )

    _distractors(b, paints)
    classes = [c for c in classes if c in paints]
    for cls in classes:
        keypoints.setdefault(cls, np.zeros((0, 2), _F32))
    keypoints = {k: v for k, v in keypoints.items() if k in classes}
    table = _TABLES[int(rng.integers(len(_TABLES)))]
    return Layout(b.canvas, table, _table_texture(rng, b), b.low, b.surfaces, keypoints, classes)


def _coat(rng: np.random.Generator) -> float:
    """How thick one part's coat is: parts glow unevenly, even with one paint."""
    return float(math.exp(rng.uniform(math.log(0.8), math.log(1.25))))


def _plan_towel(rng, w: int, h: int, s: float, task: str):
    frac = (0.22, 0.34) if task == "mixed" else (0.32, 0.44)
    for _ in range(50):
        hw, hh = rng.uniform(*frac) * w, rng.uniform(*frac) * h
        if task == "mixed":
            cx, cy = rng.uniform(0.3, 0.7) * w, rng.uniform(0.35, 0.65) * h
        else:
            cx, cy = w / 2 + rng.uniform(-0.08, 0.08) * w, h / 2 + rng.uniform(-0.08, 0.08) * h
        corners, poly = _irregular_quad(rng, cx, cy, hw, hh, rng.uniform(-0.35, 0.35), 0.2, rng.uniform(3.0, 10.0) * s)
        m = 14 * s + 4
        if (
            (poly[:, 0] > m).all()
            and (poly[:, 0] < w - m).all()
            and (poly[:, 1] > m).all()
            and (poly[:, 1] < h - m).all()
        ):
            break
        frac = (frac[0] * 0.92, frac[1] * 0.92)
    r_dot = float(np.clip(rng.uniform(4.0, 7.0) * s, 3.0, 9.0 * max(s, 1.0)))
    dots = []
    for i in range(4):
        u1 = corners[(i + 1) % 4] - corners[i]
        u2 = corners[(i - 1) % 4] - corners[i]
        u1, u2 = u1 / np.hypot(*u1), u2 / np.hypot(*u2)
        half = 0.5 * math.acos(float(np.clip(u1 @ u2, -1.0, 1.0)))
        bis = (u1 + u2) / np.hypot(*(u1 + u2))
        dots.append(corners[i] + bis * (r_dot / max(math.sin(half), 0.3) + 2.0 * max(s, 1.0)))
    colour = _TOWEL_COLOURS[int(rng.integers(len(_TOWEL_COLOURS)))]
    return poly, np.array(dots), r_dot, colour


def _plan_needles(rng, w: int, h: int, s: float, task: str, towel) -> list[Stroke]:
    out: list[Stroke] = []
    circles: list[tuple[float, float, float]] = []
    n = int(rng.integers(2, 5) if task == "mixed" else rng.integers(3, 7))
    for _ in range(n):
        for _attempt in range(30):
            length = rng.uniform(20.0, 80.0) * max(s, 0.4)
            sweep = (0.25, 0.375, 0.5, 0.625)[int(rng.integers(4))]
            r = length / (2 * math.pi * sweep)
            cx, cy = rng.uniform(r + 6, w - r - 6), rng.uniform(r + 6, h - r - 6)
            start = rng.uniform(0, 2 * math.pi)
            ang = start + np.linspace(0, 2 * math.pi * sweep, max(24, int(length)))
            arc = np.stack([cx + r * np.cos(ang), cy + r * np.sin(ang)], 1)
            ok = all(math.hypot(cx - a, cy - bb) > r + c + 4 for a, bb, c in circles)
            if ok and towel is not None:
                d = np.hypot(*(arc[:, None, :] - towel[1][None]).transpose(2, 0, 1))
                ok = d.min() > towel[2] + 8 * max(s, 1.0)
            if ok:
                break
        circles.append((cx, cy, r))
        out.append(Stroke(arc, float(rng.uniform(1.3, 2.2) * max(s, 0.5) ** 0.9)))
    return out


def _plan_cables(rng, w: int, h: int, s: float, task: str) -> list[tuple[Stroke, Colour]]:
    n = int(rng.integers(2, 4) if task == "mixed" else rng.integers(2, 6))
    out = []
    for i in range(n):
        path = _cable_path(rng, w, h, i == 0 or rng.random() < 0.4)
        width = float(rng.uniform(2.0, 3.6) * max(s, 0.5) ** 0.9)
        out.append((Stroke(path, width), _CABLE_COLOURS[int(rng.integers(len(_CABLE_COLOURS)))]))
    return out


def _weave(b: _Builder, c: Claim) -> np.ndarray:
    ys, xs = c.slices
    yy = np.arange(ys.start, ys.stop, dtype=_F32)[:, None]
    xx = np.arange(xs.start, xs.stop, dtype=_F32)[None, :]
    weave = np.sin(xx * 1.9) * np.sin(yy * 1.9)
    folds = b.sub(b.low, c)
    crease = 1.0 / (1.0 + (8.0 * folds) ** 2)
    return ((1.0 + 0.07 * folds - 0.09 * crease) * (1.0 + 0.035 * weave) + 0.02 * b.sub(b.fine, c)).astype(_F32)


def _distractors(b: _Builder, paints: dict[str, Paint]) -> None:
    """Everything under the parts that a labeller must leave alone."""
    rng, w, h, s = b.rng, b.w, b.h, b.s
    sz = 28.0 * s

    def block() -> Shape:
        cx, cy = rng.uniform(0.05, 0.95) * w, rng.uniform(0.05, 0.95) * h
        return _box(rng, cx, cy, rng.uniform(1.0, 2.4) * sz, rng.uniform(0.8, 1.8) * sz)

    def ball() -> Shape:
        return Disc((rng.uniform(0.05, 0.95) * w, rng.uniform(0.05, 0.95) * h), rng.uniform(0.5, 0.9) * sz)

    # look-alikes: one inert object in each paint's colour, blocks and balls in turn, and an orange ball
    looks = [lookalike_reflectance(p.glow) for p in dict.fromkeys(paints.values())]
    for i, colour in enumerate([*looks, _ORANGE]):
        shape = b.place(ball if i % 2 or colour is _ORANGE else block)
        kind = "ball" if isinstance(shape, Disc) else "block"
        b.add(shape, f"lookalike_{kind}", colour, tex=lambda c: b.shade(c, 0.06, 0.02))

    def cloth(scale: float) -> Callable[[], Shape]:
        def make() -> Shape:
            hw, hh = rng.uniform(1.6, 3.0) * sz * scale, rng.uniform(1.4, 2.6) * sz * scale
            _, poly = _irregular_quad(
                rng, rng.uniform(0.1, 0.9) * w, rng.uniform(0.1, 0.9) * h, hw, hh, rng.uniform(0, math.pi), 0.2, 4.0 * s
            )
            return Polygon(poly)

        return make

    # optical brighteners: a white cloth always, a sheet of paper often
    b.add(
        b.place(cloth(1.0)),
        "white_cloth",
        _WHITE_CLOTH,
        tex=lambda c: b.shade(c, 0.05, 0.02),
        glow=BRIGHTENER_GLOW,
        glow_strength=float(rng.uniform(0.6, 1.3)),
    )
    if rng.random() < 0.6:

        def paper() -> Shape:
            return _box(rng, rng.uniform(0.1, 0.9) * w, rng.uniform(0.1, 0.9) * h, 2.6 * sz, 1.9 * sz)

        b.add(
            b.place(paper),
            "paper",
            _PAPER,
            tex=lambda c: b.shade(c, 0.01, 0.01),
            glow=BRIGHTENER_GLOW,
            glow_strength=float(rng.uniform(0.8, 1.5)),
        )
    # dark plastics that glow faintly
    for _ in range(int(rng.integers(1, 3))):
        b.add(
            b.place(block),
            "dark_object",
            _DARK,
            tex=lambda c: b.shade(c, 0.0, 0.1),
            glow=DARK_GLOW,
            glow_strength=float(rng.uniform(0.7, 1.3)),
        )
    # a dark cloth the cables may lie on, under everything else
    if rng.random() < 0.5:
        b.add(b.place(cloth(2.2), min_free=0.0), "dark_cloth", _DARK_CLOTH, tex=lambda c: _weave(b, c))


def _table_texture(rng: np.random.Generator, b: _Builder) -> np.ndarray:
    kind_draw = rng.random()  # which texture, independent of the colour draw
    h, w, s = b.h, b.w, b.s
    if kind_draw < 0.5:
        warp = _smooth_noise(rng, h, w, 90.0 * max(s, 0.3), 260.0 * max(s, 0.3))
        streak = _smooth_noise(rng, h, w, 1.5, 40.0)
        freq = rng.uniform(0.025, 0.05) / max(s, 0.3)
        yy = np.arange(h, dtype=_F32)[:, None]
        grain = np.sin((yy * freq + 0.8 * warp) * (2 * math.pi), dtype=_F32)
        return (1.0 + 0.05 * grain + 0.06 * b.low + 0.03 * streak + 0.015 * b.fine).astype(_F32)
    speck = (b.fine > 1.6).astype(_F32)
    return (1.0 + 0.05 * b.low + 0.05 * b.fine - 0.15 * speck).astype(_F32)


def materials(
    layout: Layout, paints: dict[str, Paint], painted: bool, coats: dict[int, float] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The surfaces as images: (objects' reflectance, objects' glow, objects' coverage, table reflectance).

    The table glows nothing: under UV it only reflects the lamps' leak.

    Reflectance and glow are coverage-weighted sums over the objects, so a
    pixel on an edge mixes what is on both sides of it, as a sensor pixel
    does. ``coats`` overrides a surface's coat (by claim id), for HDR scenes.
    """
    c = layout.canvas
    h, w = c.h, c.w
    refl = np.zeros((h, w, 3), _F32)
    glow = np.zeros((h, w, 3), _F32)
    cover = np.zeros((h, w), _F32)
    for sf in layout.surfaces:
        cl = sf.claim
        if cl.empty or cl.cover is None:
            continue
        sl = cl.slices
        bh, bw = cl.cover.shape
        tex = np.ones((bh, bw), _F32) if sf.tex is None else sf.tex
        rho = np.empty((bh, bw, 3), _F32)
        for ch in range(3):
            rho[..., ch] = tex * sf.colour[ch]
        np.clip(rho, 0.0, 1.0, out=rho)
        em = None
        paint = paints.get(sf.cls) if sf.cls is not None and painted else None
        if paint is not None:
            coat = sf.coat if coats is None else coats.get(cl.id, sf.coat)
            rho = rho * (1.0 - TINT_ALPHA) + np.asarray(paint.tint, _F32) * TINT_ALPHA
            gain = substrate_gain(rho) * coat * (0.92 + 0.08 * np.clip(layout.low[sl], -1.0, 1.0))
            em = gain[..., None] * np.asarray(paint.glow, _F32)
        elif sf.glow is not None:
            white = rho.min(axis=2) * sf.glow_strength
            em = white[..., None] * np.asarray(sf.glow, _F32)
        cov = cl.cover[..., None]
        refl[sl] += cov * rho
        if em is not None:
            glow[sl] += cov * em
        cover[sl] += cl.cover
    colour, _ = layout.table
    table = np.empty((h, w, 3), _F32)
    for ch in range(3):
        table[..., ch] = layout.table_tex * colour[ch]
    np.clip(table, 0.0, 1.0, out=table)
    return refl, glow, np.minimum(cover, 1.0, out=cover), table
