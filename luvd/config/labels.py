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

from .base import Name, Section, invalid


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
    """One painted class: a mask, or keypoints at the centroids of its blobs."""

    kind: Literal["mask", "keypoints"] = "mask"
    ranges: list[HsvRange] = Field(min_length=1, max_length=8)
    #: Floors applied on top of every range: the glow must be this saturated
    #: and this bright. They are what keeps a white cloth's dim blue glow out.
    min_s: int = Field(default=0, ge=0, le=255)
    min_v: int = Field(default=0, ge=0, le=255)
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
        return self


class LabelConfig(Section):
    """The ``[labels]`` section: how UV images become masks and keypoints."""

    #: How the UV exposures of a pair are fused before thresholding:
    #: ``best`` picks each pixel from its best-exposed frame (fast),
    #: ``mertens`` is the paper's exposure fusion, ``first`` uses the first
    #: exposure alone.
    hdr: Literal["best", "mertens", "first"] = "best"
    classes: dict[Name, LabelClass] = Field(default_factory=dict)

    def threshold_hash(self) -> str:
        """A short, stable fingerprint of everything that decides a label.

        Carried by every label message, so a dataset can say which rules
        made each mask, and two runs with the same rules agree.
        """
        canonical = json.dumps(self.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(canonical.encode()).hexdigest()[:16]
