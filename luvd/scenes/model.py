"""A scene: its two light layers, its ground truth, and how it moves."""

from __future__ import annotations

import math
import threading
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from luvd.scenes.layout import TASKS, Layout, lay_out, materials
from luvd.scenes.optics import Optics, draw_optics, expose
from luvd.scenes.paints import Paint, resolve_paints

__all__ = ["Scene", "generate_scene"]

_F32 = np.float32
_SHIFT_LOCK = threading.Lock()


@dataclass(frozen=True, slots=True, eq=False)
class _Surfaces:
    """What :meth:`Scene.shifted` needs: the objects apart from the table they move over."""

    reflectance: np.ndarray
    glow: np.ndarray
    cover: np.ndarray
    table: np.ndarray


@dataclass(frozen=True, eq=False)
class Scene:
    """One tabletop: two linear light layers plus ground truth.

    ``white`` and ``uv`` (H x W x 3 float32, read-only) are what the camera
    sees per unit of white and UV lamp output (:mod:`.optics`). ``masks``
    hold, per painted class, the pixels more than half covered by visible
    paint; ``keypoints`` the true centres of keypoint markers (pixel centres
    at integer coordinates). ``regions`` maps every kind of object to the
    pixels it covers more than half of, for checking what a labeller fires
    on. ``paint_hue`` names each class's paint and ``paints`` gives its glow.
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
    paints: dict[str, Paint] = field(default_factory=dict)
    optics: Optics | None = None
    _surfaces: _Surfaces | None = field(default=None, repr=False)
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
        table moves, the table and the lamps do not. Objects pushed out of
        the frame are cut off; masks and keypoints move with them (keypoints
        may leave the image). Results are cached per scene.
        """
        dx, dy = int(dx), int(dy)
        if dx == 0 and dy == 0:
            return self
        cached = self._shifts.get((dx, dy))
        if cached is not None:
            return cached
        if self._surfaces is None or self.optics is None:
            raise ValueError("this scene lacks the layers needed to shift it")
        sf = self._surfaces
        cover = _shift(sf.cover, dx, dy, 0.0)
        bare = (1.0 - cover)[..., None]
        refl = _shift(sf.reflectance, dx, dy, 0.0) + bare * sf.table
        glow = _shift(sf.glow, dx, dy, 0.0)
        white, uv = expose(refl, glow, self.optics)
        masks = {k: _shift(m, dx, dy, False) for k, m in self.masks.items()}
        regions = {k: _shift(m, dx, dy, False) for k, m in self.regions.items() if k != "table"}
        regions["table"] = cover <= 0.5
        off = np.array([dx, dy], _F32)
        keypoints = {k: (p + off).astype(_F32) for k, p in self.keypoints.items()}
        out = _freeze(
            Scene(
                task=self.task,
                seed=self.seed,
                painted=self.painted,
                white=white,
                uv=uv,
                masks=masks,
                keypoints=keypoints,
                paint_hue=dict(self.paint_hue),
                regions=regions,
                paints=dict(self.paints),
                optics=self.optics,
                _surfaces=sf,
            )
        )
        with _SHIFT_LOCK:
            while len(self._shifts) >= 4:
                self._shifts.pop(next(iter(self._shifts)))
            self._shifts[(dx, dy)] = out
        return out


def _shift(a: np.ndarray, dx: int, dy: int, fill) -> np.ndarray:
    out = np.full_like(a, fill)
    h, w = a.shape[:2]
    if abs(dx) >= w or abs(dy) >= h:
        return out
    src_y, dst_y = slice(max(0, -dy), h - max(0, dy)), slice(max(0, dy), h - max(0, -dy))
    src_x, dst_x = slice(max(0, -dx), w - max(0, dx)), slice(max(0, dx), w - max(0, -dx))
    out[dst_y, dst_x] = a[src_y, src_x]
    return out


def _freeze(scene: Scene) -> Scene:
    arrays = [scene.white, scene.uv, *scene.masks.values(), *scene.keypoints.values(), *scene.regions.values()]
    if scene._surfaces is not None:
        sf = scene._surfaces
        arrays += [sf.reflectance, sf.glow, sf.cover, sf.table]
    for a in arrays:
        a.flags.writeable = False
    return scene


def generate_scene(
    task: str,
    seed: int,
    width: int,
    height: int,
    *,
    painted: bool = True,
    paints: Mapping[Any, str | float | int] | None = None,
    glow_range: tuple[float, float] | None = None,
) -> Scene:
    """A deterministic scene for ``(task, seed, width, height)``.

    ``paints`` maps each class to paint to its colour (a name such as
    ``"red"`` or an OpenCV hue); the default is the simulated rig's
    (:data:`~.paints.DEFAULT_PAINTS`). A part whose class is not in it is
    there but unpainted. ``painted=False`` leaves all paint off (no tint, no
    glow) with the same layout, masks and keypoints: test sets need them.

    ``glow_range=(lo, hi)`` makes a high-dynamic-range scene for testing
    exposure fusion: each painted part's coat is scaled by its own factor in
    ``[lo, hi]``, weakest on the darkest surface.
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
    chosen = resolve_paints(paints)
    layout = lay_out(task, seed, w, h, chosen)
    layout.canvas.coverage()
    coats = None if glow_range is None else _hdr_coats(layout, glow_range, (task, int(seed), w, h))
    refl, glow, cover, table = materials(layout, chosen, painted, coats)
    optics = draw_optics(np.random.default_rng([zlib.crc32(b"optics"), int(seed) % (1 << 64), w, h]), w, h)
    bare = (1.0 - cover)[..., None]
    white, uv = expose(refl + bare * table, glow, optics)
    masks, regions = _truth(layout, cover)
    return _freeze(
        Scene(
            task=task,
            seed=int(seed),
            painted=bool(painted),
            white=white,
            uv=uv,
            masks=masks,
            keypoints=layout.keypoints,
            paint_hue={c: chosen[c].name for c in layout.classes},
            regions=regions,
            paints={c: chosen[c] for c in layout.classes},
            optics=optics,
            _surfaces=_Surfaces(refl, glow, cover, table),
        )
    )


def _truth(layout: Layout, cover: np.ndarray) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Per class the pixels more than half covered by its visible paint; per kind of object, likewise.

    ``cover`` is every object's coverage together (from :func:`~.layout.materials`): the table is the rest.
    """
    h, w = layout.canvas.h, layout.canvas.w
    by_class: dict[str, np.ndarray] = {c: np.zeros((h, w), _F32) for c in layout.classes}
    by_kind: dict[str, np.ndarray] = {}
    for sf in layout.surfaces:
        cl = sf.claim
        if cl.empty or cl.cover is None:
            continue
        sl = cl.slices
        by_kind.setdefault(sf.region, np.zeros((h, w), _F32))[sl] += cl.cover
        if sf.cls is not None and sf.cls in by_class:
            by_class[sf.cls][sl] += cl.cover
            if sf.cls == "towel_corner" and "towel" in by_class:
                by_class["towel"][sl] += cl.cover  # the dots lie on the painted cloth
    masks = {c: m > 0.5 for c, m in by_class.items()}
    regions = {k: m > 0.5 for k, m in by_kind.items()}
    regions["table"] = cover <= 0.5
    return masks, regions


def _hdr_coats(layout: Layout, glow_range: tuple[float, float], key: tuple[str, int, int, int]) -> dict[int, float]:
    """One coat factor per painted part, log-uniform and stratified over ``glow_range`` per class.

    Every class with two or more parts has both weak and strong paint; the
    weakest goes on the darkest surface. They come from their own generator,
    so the layout does not change.
    """
    lo, hi = glow_range
    task, seed, w, h = key
    out: dict[int, float] = {}
    for cls in layout.classes:
        parts = [sf for sf in layout.surfaces if sf.cls == cls and not sf.claim.empty]
        if not parts:
            continue
        rng = np.random.default_rng(
            [zlib.crc32(b"glow"), zlib.crc32(task.encode()), seed % (1 << 64), w, h, zlib.crc32(cls.encode())]
        )
        n = len(parts)
        u = (np.arange(n) + rng.uniform(0.0, 1.0, n)) / n
        factors = lo * (hi / lo) ** u
        albedo = [float(np.mean(sf.colour)) for sf in parts]
        for rank, i in enumerate(np.argsort(albedo, kind="stable")):
            out[parts[int(i)].claim.id] = float(factors[rank])
    return out
