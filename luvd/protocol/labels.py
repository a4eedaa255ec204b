"""Labels (labeller workers -> storage, viewers): every class's mask on every camera of one pair."""

from __future__ import annotations

from typing import Annotated, Any, Final, Literal, Self, get_args

import msgspec
import numpy as np

from luvd.protocol import codec, images
from luvd.protocol.images import WireImage
from luvd.protocol.names import label_key
from luvd.protocol.pairs import PairHeader

#: What one labelled class is: a segmentation mask, or keypoints at the
#: centroids of its blobs (with the mask of those blobs).
LabelKind = Literal["mask", "keypoints"]
LABEL_KINDS: Final = get_args(LabelKind)
#: How a pair's UV exposures were fused into the image the thresholds saw.
HdrMethod = Literal["best", "mertens", "first"]
HDR_METHODS: Final = get_args(HdrMethod)


class MaskPart(codec.Part, frozen=True, kw_only=True, eq=False):
    """A class's mask on one image, as labels and predictions carry it.

    ``mask_png`` is an 8-bit greyscale PNG of 0 and 255 at ``shape``:
    lossless, a storage writer saves it as it came, and a decoder checks its
    header against ``shape`` but leaves the pixels compressed until
    :meth:`mask`. ``area`` counts its 255 pixels; ``keypoints`` are ``(x, y)``
    in pixels. On the wire the PNG and its shape travel as one image map,
    ``mask``, so each subclass names its wire form (``_Wire``, a :class:`MaskWire`).
    """

    shape: codec.Shape2
    mask_png: bytes
    area: codec.Count
    keypoints: tuple[codec.Point, ...] = ()

    def _check(self) -> None:
        (h, w), png = self.shape, self.mask_png
        images.check_mask_png(png, self.shape, "field 'mask'")
        if self.area > h * w:
            raise codec.ProtocolError(f"field 'area' must be an int from 0 to {h * w} (pixels), {codec.got(self.area)}")
        for i, point in enumerate(self.keypoints):
            for axis, value, side in zip("xy", point, (w, h), strict=True):
                if not 0.0 <= value <= side:
                    raise codec.ProtocolError(
                        f"field 'keypoints'[{i}] {axis} must be a finite float between 0.0 and {float(side)}, {codec.got(value)}"
                    )

    @classmethod
    def from_mask(cls, mask: np.ndarray, **fields: Any) -> Self:
        """Build from a 0/255 ``uint8`` mask, PNG-encoding it (OpenCV defaults); ``area`` defaults to its count."""
        shape, png = images.mask_png(mask)
        fields.setdefault("area", int(np.count_nonzero(mask)))
        return cls(shape=shape, mask_png=png, **fields)

    def mask(self) -> np.ndarray:
        """The mask, decompressed and checked: ``uint8``, ``shape``, only 0 and 255."""
        return images.mask_pixels(self.mask_png, self.shape)

    def to_map(self, enc: str = "raw") -> dict[str, Any]:
        fields = super().to_map(enc)
        fields["mask"] = {"enc": "png", "shape": list(self.shape), "dtype": "uint8", "data": self.mask_png}
        return {key: fields[key] for key in self._Wire.__struct_fields__}


class MaskWire(codec.Wire, kw_only=True):
    """A :class:`MaskPart` as it travels: its PNG and shape as one image map, ``mask``, checked but never inflated."""

    def build(self, path: str, context: dict[str, Any]) -> Any:
        shape, png = images.mask_from_wire(getattr(self, "mask"), f"{path}.mask")  # noqa: B009 - declared by subclasses
        fields = {key: getattr(self, key) for key in self.__struct_fields__ if key != "mask"}
        return self.__real__(shape=shape, mask_png=png, **fields)


class _ClassWire(MaskWire, kw_only=True):
    kind: LabelKind
    mask: WireImage
    area: codec.Count
    bbox: tuple[int, int, int, int] | None = None
    keypoints: list[codec.Point]
    contrast: codec.NonNegative
    saturated: codec.Fraction
    count_ok: bool | None = None


class ClassLabels(MaskPart, frozen=True, kw_only=True, eq=False):
    """One class's labels on one camera's image (see :class:`MaskPart` and docs/protocol.md, Label message).

    ``bbox`` is ``None`` exactly when ``area`` is 0, and keypoints belong to
    ``kind == "keypoints"`` only.
    """

    _Wire = _ClassWire

    kind: LabelKind
    bbox: tuple[int, int, int, int] | None
    contrast: codec.NonNegative = 1.0
    saturated: codec.Fraction = 0.0
    count_ok: bool | None = None

    def _check(self) -> None:
        super()._check()
        (h, w), box = self.shape, self.bbox
        if box is None and self.area:
            raise codec.ProtocolError(f"field 'bbox' is nil but 'area' is {self.area}: a non-empty mask has a box")
        if box is not None:
            x, y, bw, bh = box
            if not (0 <= x and 0 <= y and bw >= 1 and bh >= 1 and x + bw <= w and y + bh <= h):
                raise codec.ProtocolError(f"field 'bbox' {list(box)} does not lie within the {w} x {h} image")
            if not self.area:
                raise codec.ProtocolError("field 'bbox' must be nil when 'area' is 0")
        if self.keypoints and self.kind != "keypoints":
            raise codec.ProtocolError(f"field 'keypoints' must be empty for a class of kind {self.kind!r}")


class CameraLabels(codec.Part, frozen=True, kw_only=True, eq=False):
    """Every class's labels on one camera of a pair; every class's mask has the camera's ``shape``."""

    shape: codec.Shape2
    classes: dict[codec.ClassName, ClassLabels]
    fuse_ms: codec.NonNegative = 0.0
    label_ms: codec.NonNegative = 0.0

    def _check(self) -> None:
        for name, labels in self.classes.items():
            if labels.shape != self.shape:
                raise codec.ProtocolError(f"class {name!r} has a {labels.shape} mask on a {self.shape} image")


class LabelMessage(PairHeader, frozen=True, kw_only=True, eq=False):
    """The labels of one pair, every camera in one message, at :func:`~luvd.protocol.label_key`.

    ``labeller_version`` and ``threshold_hash`` say which code and which
    colour rules made the masks, so a dataset can tell labels made with
    other rules apart; ``hdr`` is the fusion actually applied.
    """

    worker: codec.WorkerName
    labeller_version: codec.NonEmpty
    threshold_hash: codec.NonEmpty
    hdr: HdrMethod
    t_labelled: codec.NonNegative
    label_ms: codec.NonNegative
    cameras: Annotated[dict[codec.CameraName, CameraLabels], msgspec.Meta(min_length=1)]

    @property
    def key(self) -> str:
        return label_key(self.rig, self.robot, self.seq)


_LABEL: Final = codec.Codec(LabelMessage, "label", "label")
