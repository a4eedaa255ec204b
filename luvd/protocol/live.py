"""Live frames (daemon -> viewers, inference): each camera's white-lit idle stream."""

from __future__ import annotations

from typing import Any, Final, Literal

from luvd.protocol import codec, images
from luvd.protocol.images import ArrayField, check_array
from luvd.protocol.names import live_key


class LiveFrame(codec.Message, frozen=True, kw_only=True, eq=False):
    """A white-lit frame from the idle stream; never a UV frame.

    ``seq`` counts this camera's live frames; ``t`` is the exposure start in
    unix seconds; exposure and gain are in the driver's units.
    """

    rig: codec.RigName
    camera: codec.CameraName
    seq: codec.Seq
    t: float
    lighting: Literal["white"] = "white"  # the live stream never carries UV
    exposure: float
    gain: float
    image: ArrayField

    def _check(self) -> None:
        check_array(self.image)

    @property
    def key(self) -> str:
        return live_key(self.rig, self.camera)

    def to_map(self, enc: str = "raw") -> dict[str, Any]:
        return super().to_map(enc) | {"image": images.encode_image(self.image, enc)}


_LIVE: Final = codec.Codec(LiveFrame, "live frame", "live")
