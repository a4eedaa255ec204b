"""Colour rules that turn a UV image into labels: one entry per painted class.

Hues are OpenCV's (0-180), S and V 0-255, as in the original LUV code, so
thresholds picked there (or with any OpenCV colour picker) paste in as they
are. A hue range whose low end is above its high end wraps through red:
``h = [170, 10]`` is 170-180 plus 0-10.
"""

from __future__ import annotations

import hashlib
import json
from typing import Literal

from pydantic import Field, model_validator

from luvd.config.base import Name, Section, invalid


class HsvRange(Section):
    """One box in HSV space; a pixel inside any of a class's boxes is a candidate."""

    h: tuple[int, int]
    s: tuple[int, int] = (0, 255)
    v: tuple[int, int] = (0, 255)

    @model_validator(mode="after")
    def _bounds(self) -> HsvRange:
        if not all(0 <= x <= 180 for x in self.h):
            raise invalid("h", "hues are OpenCV's, 0-180; write [lo, hi], with lo > hi to wrap through red")
        for key, (lo, hi) in (("s", self.s), ("v", self.v)):
            if not 0 <= lo <= hi <= 255:
                raise invalid(key, "needs [lo, hi] with 0 <= lo <= hi <= 255")
        return self


class Cleanup(Section):
    """What happens to a class's raw threshold mask before it becomes a label."""

    #: Side in pixels of the square used to open (remove specks) and then
    #: close (bridge one-pixel gaps) the mask; 0 skips the step.
    open_px: int = Field(default=0, ge=0, le=31)
    close_px: int = Field(default=0, ge=0, le=31)
    #: Connected blobs smaller than this many pixels are dropped.
    min_area_px: int = Field(default=0, ge=0)
    #: Fill holes inside blobs (a marker's specular highlight, a knot's eye).
    fill_holes: bool = False


class LabelClass(Section):
    """One painted class: a mask, or keypoints at the centroids of its blobs.

    Two ways to decide which pixels are paint. With ``cut`` unset, every
    pixel inside a range is (a global V floor). With ``cut`` set, a pixel
    must also reach ``cut`` times the brightest glow of its class within
    ``peak_radius_px`` of it, and that local peak must reach ``peak_v``: each
    part is cut at a fraction of its own glow (0.5 is the half maximum, where
    a blurred edge crosses the part's true outline), so dim paint on dark
    cloth and bright paint on white both come out right, and a part's blurred
    rim, halo and speckle stay out.
    """

    kind: Literal["mask", "keypoints"] = "mask"
    ranges: list[HsvRange] = Field(min_length=1, max_length=8)
    #: Floors applied on top of every range: the glow must be this saturated
    #: and this bright. They are what keeps a white cloth's dim blue glow out.
    min_s: int = Field(default=0, ge=0, le=255)
    min_v: int = Field(default=0, ge=0, le=255)
    #: The fraction of its local glow peak a pixel must reach; unset: no local cut.
    cut: float | None = Field(default=None, gt=0, lt=1)
    #: The V its local peak must reach for a part to count at all (with ``cut``).
    peak_v: int = Field(default=0, ge=0, le=255)
    #: How far, in pixels, a pixel looks for its local peak (with ``cut``):
    #: more than the blur of an edge, less than the gap between parts.
    peak_radius_px: int = Field(default=4, ge=1, le=15)
    #: The paint's glow colour, B, G, R with the largest at 1 (``luvd calibrate`` measures it).
    glow: tuple[float, float, float] | None = None
    #: The class whose paint this one is painted over (a towel's corner dots
    #: on the painted towel). A pixel on the border of the two mixes both
    #: glows, which no hue range sorts out: near this class's parts, its glow
    #: is unmixed from the other's (both need ``glow``), no other class but
    #: that one may claim the pixels there, and that one's mask includes this
    #: one's (the dots are part of the towel).
    on: Name | None = None
    cleanup: Cleanup = Field(default_factory=Cleanup)
    #: Only this part of the image, as [x, y, width, height] in pixels.
    roi: tuple[int, int, int, int] | None = None
    #: How many keypoints a scene should have (4 for a towel's corners);
    #: a label with another count is flagged, not dropped.
    expected_count: int | None = Field(default=None, ge=1)

    @model_validator(mode="after")
    def _consistent(self) -> LabelClass:
        if self.roi is not None and (self.roi[0] < 0 or self.roi[1] < 0 or self.roi[2] < 1 or self.roi[3] < 1):
            raise invalid("roi", "needs [x, y, width, height] with x, y >= 0 and a width and height of at least 1")
        if self.expected_count is not None and self.kind != "keypoints":
            raise invalid("expected_count", 'only applies to kind = "keypoints"')
        if self.glow is not None and not (all(0.0 <= x <= 1.0 for x in self.glow) and max(self.glow) > 0.5):
            raise invalid("glow", "needs three factors (B, G, R) between 0 and 1, the largest near 1")
        if self.on is not None and (self.cut is None or self.glow is None):
            raise invalid("on", "needs cut and glow as well: the border is unmixed by colour and cut like the rest")
        if self.peak_v and self.cut is None:
            raise invalid(
                "peak_v", "only applies with cut (the fraction of the local peak a pixel must reach), e.g. cut = 0.5"
            )
        return self


_LOCAL_DEFAULTS = {"cut": None, "peak_v": 0, "peak_radius_px": 4, "glow": None, "on": None}


class LeakModel(Section):
    """What a surface that does not fluoresce shows under UV, predicted from the std image.

    The UV lamps leak some violet and blue light and the room adds its own,
    so an inert red block shows up red, dimly, in a UV frame: to a
    threshold on the UV image alone it looks like red paint. Per channel
    (B, G, R) it shows ``ratio`` times its std level; the labeller subtracts
    that, so what is left is glow. ``luvd calibrate`` measures it per camera.
    """

    ratio: tuple[float, float, float]

    @model_validator(mode="after")
    def _bounds(self) -> LeakModel:
        if not all(0.0 <= x <= 4.0 for x in self.ratio):
            raise invalid("ratio", "needs three factors (B, G, R) between 0 and 4")
        return self


class LabelConfig(Section):
    """The ``[labels]`` section: how UV images become masks and keypoints."""

    #: How the UV exposures of a pair are fused before thresholding:
    #: ``best`` picks each pixel from its best-exposed frame (fast),
    #: ``mertens`` is the paper's exposure fusion, ``first`` uses the first
    #: exposure alone.
    hdr: Literal["best", "mertens", "first"] = "best"
    classes: dict[Name, LabelClass] = Field(default_factory=dict)
    #: Per camera, what inert surfaces show under UV; a camera without one
    #: is labelled from its UV image alone.
    leak: dict[Name, LeakModel] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _partners(self) -> LabelConfig:
        for name, cls in self.classes.items():
            if cls.on is None:
                continue
            other = self.classes.get(cls.on)
            if other is None or cls.on == name:
                raise invalid("classes", f"{name}.on = {cls.on!r} names no other class of [labels.classes]")
            if other.glow is None:
                raise invalid("classes", f"{name}.on = {cls.on!r}: class {cls.on!r} needs its glow colour too")
        return self

    def leak_for(self, camera: str | None) -> LeakModel | None:
        """The leak model of ``camera``; None when it has none (or no camera is named)."""
        return None if camera is None else self.leak.get(camera)

    def threshold_hash(self) -> str:
        """A short, stable fingerprint of everything that decides a label.

        Carried by every label message, so a dataset can say which rules
        made each mask, and two runs with the same rules agree.
        """
        body = self.model_dump(mode="json")
        # Keys at their defaults that older rules never had stay out, so those rules keep their hash.
        if not body["leak"]:
            del body["leak"]
        for cls in body["classes"].values():
            for key, default in _LOCAL_DEFAULTS.items():
                if cls[key] == default:
                    del cls[key]
        canonical = json.dumps(body, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(canonical.encode()).hexdigest()[:16]
