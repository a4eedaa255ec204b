"""Live frames (daemon -> viewers, inference): each camera's white-lit idle stream."""

from __future__ import annotations

from typing import Annotated, Any, Final, Literal, Self

from . import images
from .codec import CameraName, Codec, Message, RigName, Seq, worded
from .images import ArrayField, check_array
from .names import live_key


class LiveFrame(Message, frozen=True, kw_only=True, eq=False):
    """A white-lit frame from the idle stream; never a UV frame.

    ``seq`` counts this camera's live frames; ``t`` is the exposure start in
    unix seconds; exposure and gain are in the driver's units.
    """

    rig: RigName
    camera: CameraName
    seq: Seq
    t: float
    lighting: Annotated[
        Literal["white"], worded("{field} must be 'white' (the live stream never carries UV), got {value}")
    ] = "white"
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

    @classmethod
    def decode(cls, data: bytes) -> Self:
        return _LIVE.decode(data)  # type: ignore[return-value]


_LIVE: Final = Codec(LiveFrame, "live frame", "live")
