"""Sub-pixel geometry: shapes drawn at 4x4 samples per pixel, with exact occlusion.

A pixel belongs to a part when more than half of it is covered by the
part's *visible* paint, so ground truth needs each object's coverage of
every pixel, after everything above it took its share. Objects are drawn
top to bottom into one label map at :data:`SS` times the resolution; each
takes only the samples still free (or, painted *on* an object, only that
object's). Coverage is then each label's share of a pixel's 16 samples:
exact occlusion, to a sixteenth of a pixel.

Every shape is rasterised inside its own bounding box, so the cost follows
the objects' areas, not the frame's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["SS", "Canvas", "Claim", "Disc", "Polygon", "Shape", "Stroke"]

#: Samples per pixel along each axis.
SS = 4
_SHIFT = 4  # fractional bits for OpenCV's drawing functions
_ONE = 1 << _SHIFT


@dataclass(frozen=True, slots=True)
class Polygon:
    """A filled polygon, vertices in pixel coordinates (pixel centres at integers)."""

    points: np.ndarray  # N x 2 float

    def bounds(self) -> tuple[float, float, float, float]:
        p = self.points
        return float(p[:, 0].min()), float(p[:, 1].min()), float(p[:, 0].max()), float(p[:, 1].max())

    def draw(self, buf: np.ndarray, origin: tuple[int, int]) -> None:
        cv2.fillPoly(buf, [_fixed(self.points, origin)], 255, cv2.LINE_8, _SHIFT)


@dataclass(frozen=True, slots=True)
class Stroke:
    """A polyline ``width`` pixels wide with round ends (a cable, a needle)."""

    points: np.ndarray  # N x 2 float
    width: float
    closed: bool = False

    def bounds(self) -> tuple[float, float, float, float]:
        p, r = self.points, self.width / 2 + 1
        return float(p[:, 0].min() - r), float(p[:, 1].min() - r), float(p[:, 0].max() + r), float(p[:, 1].max() + r)

    def draw(self, buf: np.ndarray, origin: tuple[int, int]) -> None:
        thickness = max(1, round(self.width * SS))
        cv2.polylines(buf, [_fixed(self.points, origin)], self.closed, 255, thickness, cv2.LINE_8, _SHIFT)


@dataclass(frozen=True, slots=True)
class Disc:
    """A filled circle (a dot of paint, a ball)."""

    centre: tuple[float, float]
    radius: float

    def bounds(self) -> tuple[float, float, float, float]:
        (x, y), r = self.centre, self.radius + 1
        return x - r, y - r, x + r, y + r

    def draw(self, buf: np.ndarray, origin: tuple[int, int]) -> None:
        c = _fixed(np.array([self.centre]), origin)[0, 0]
        cv2.circle(buf, (int(c[0]), int(c[1])), max(1, round(self.radius * SS * _ONE)), 255, -1, cv2.LINE_8, _SHIFT)


Shape = Polygon | Stroke | Disc


def _fixed(points: np.ndarray, origin: tuple[int, int]) -> np.ndarray:
    """Pixel coordinates to OpenCV fixed point in the sample grid, relative to ``origin`` (samples)."""
    p = (np.asarray(points, np.float64).reshape(-1, 2) + 0.5) * SS - 0.5
    p -= np.asarray(origin, np.float64)
    return np.round(p * _ONE).astype(np.int32).reshape(-1, 1, 2)


@dataclass(slots=True)
class Claim:
    """One object (or one coat of paint on it) in the label map."""

    id: int
    kind: str
    #: Pixel box (x0, y0, x1, y1) holding every sample the object owns.
    box: tuple[int, int, int, int]
    #: Filled in by :meth:`Canvas.coverage`: the object's visible share of each pixel of ``box``, float32.
    cover: np.ndarray | None = None

    @property
    def slices(self) -> tuple[slice, slice]:
        x0, y0, x1, y1 = self.box
        return slice(y0, y1), slice(x0, x1)

    @property
    def empty(self) -> bool:
        return self.box[2] <= self.box[0] or self.box[3] <= self.box[1]


class Canvas:
    """A label map at :data:`SS` samples per pixel; objects are claimed top to bottom."""

    def __init__(self, height: int, width: int) -> None:
        self.h, self.w = height, width
        self.ids = np.zeros((height * SS, width * SS), np.uint8)  # 0: the table
        self.claims: list[Claim] = []

    def _box(self, shape: Shape) -> tuple[int, int, int, int]:
        x0, y0, x1, y1 = shape.bounds()
        bx0, by0 = max(0, math.floor(x0) - 1), max(0, math.floor(y0) - 1)
        bx1, by1 = min(self.w, math.ceil(x1) + 2), min(self.h, math.ceil(y1) + 2)
        return bx0, by0, max(bx0, bx1), max(by0, by1)

    def raster(self, shape: Shape) -> tuple[tuple[int, int, int, int], np.ndarray]:
        """The shape's samples inside its pixel box: (box, uint8 0/255 at sample resolution)."""
        box = self._box(shape)
        x0, y0, x1, y1 = box
        buf = np.zeros(((y1 - y0) * SS, (x1 - x0) * SS), np.uint8)
        if buf.size:
            shape.draw(buf, (x0 * SS, y0 * SS))
        return box, buf

    def claim(self, shapes: Shape | Sequence[Shape], kind: str, within: Claim | None = None) -> Claim:
        """Take the free samples of ``shapes`` (their union) for a new object.

        With ``within``, take them from that object instead: a coat of paint
        on part of it. Returns the claim, whose box may be empty.
        """
        ident = len(self.claims) + 1
        if ident > 255:
            raise RuntimeError("too many objects in one scene")
        parts = [shapes] if isinstance(shapes, Polygon | Stroke | Disc) else list(shapes)
        owner = 0 if within is None else within.id
        x0 = y0 = 1 << 30
        x1 = y1 = -1
        for shape in parts:
            box, drawn = self.raster(shape)
            bx0, by0, bx1, by1 = box
            if drawn.size == 0:
                continue
            ys, xs = slice(by0 * SS, by1 * SS), slice(bx0 * SS, bx1 * SS)
            region = self.ids[ys, xs]
            take = (drawn != 0) & (region == owner)
            if not take.any():
                continue
            region[take] = ident
            rows, cols = np.nonzero(take.any(axis=1))[0], np.nonzero(take.any(axis=0))[0]
            x0, x1 = min(x0, bx0 + int(cols[0]) // SS), max(x1, bx0 + int(cols[-1]) // SS + 1)
            y0, y1 = min(y0, by0 + int(rows[0]) // SS), max(y1, by0 + int(rows[-1]) // SS + 1)
        box = (x0, y0, x1, y1) if x1 >= 0 else (0, 0, 0, 0)
        c = Claim(ident, kind, box)
        self.claims.append(c)
        return c

    def coverage(self) -> None:
        """Each claim's visible share of its pixels, from the final label map (in place)."""
        for c in self.claims:
            if c.empty:
                c.cover = np.zeros((0, 0), np.float32)
                continue
            x0, y0, x1, y1 = c.box
            samples = self.ids[y0 * SS : y1 * SS, x0 * SS : x1 * SS]
            # 0 or 16 per sample, so each pixel's mean is its exact count of samples, 0-16.
            hits = cv2.bitwise_and(cv2.compare(samples, c.id, cv2.CMP_EQ), 16)
            counts = cv2.resize(hits, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
            c.cover = counts.astype(np.float32) * (1.0 / (SS * SS))

    def free(self, box: tuple[int, int, int, int]) -> float:
        """The share of the samples in a pixel box that no object has taken yet."""
        x0, y0, x1, y1 = box
        region = self.ids[y0 * SS : y1 * SS, x0 * SS : x1 * SS]
        return 1.0 if region.size == 0 else float(np.count_nonzero(region == 0)) / region.size
