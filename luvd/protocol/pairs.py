"""Pairs (daemon -> subscribers): every camera's std and UV images of one capture, in one message."""

from __future__ import annotations

from typing import Annotated, Any, Final, Self

import msgspec

from luvd.protocol import codec, images
from luvd.protocol.images import ImageField, check_array
from luvd.protocol.names import pair_key

VERIFY_KEYS: Final = ("white_ratio", "uv_ratio", "motion")
LIGHT_ROLES: Final = ("uv", "white")


class PairHeader(codec.Message, frozen=True, kw_only=True):
    """The fields a pair and everything about a pair carry, first on the wire after ``v``."""

    pair_id: codec.PairId
    seq: codec.Seq
    rig: codec.RigName
    robot: codec.RobotName


class CameraShot(codec.Part, frozen=True, kw_only=True, eq=False):
    """One camera's part of a pair (see docs/protocol.md, Pair message).

    A shot is an immutable snapshot: its wire form is computed once per
    encoding and kept in ``_wire``, because the robots of a coalesced cycle
    get pairs built from the same shots, and PNG compression is the costly
    part. Equality is identity (arrays have no single truth value).
    """

    std: ImageField
    t_std: float
    std_exposure: float
    std_gain: float
    uv: Annotated[list[ImageField], msgspec.Meta(min_length=1)]
    uv_exposures: list[float]
    uv_gain: float
    t_uv: list[float]
    white_balance_k: codec.Positive | None = None
    uv_fused: ImageField | None = None
    verify: dict[str, float]
    _wire: dict[str, dict[str, Any]] = {}

    def __repr__(self) -> str:
        return f"CameraShot(t_std={self.t_std}, uv={len(self.uv)} images, verify={self.verify})"

    def _check(self) -> None:
        for what, image in [("std image", self.std), *((f"uv image {i}", uv) for i, uv in enumerate(self.uv))]:
            check_array(image, what, encoded=True)
        if len(self.uv_exposures) != len(self.uv) or len(self.t_uv) != len(self.uv):
            raise codec.ProtocolError(
                f"fields 'uv', 'uv_exposures' and 't_uv' must have one entry per UV exposure,"
                f" got {len(self.uv)}, {len(self.uv_exposures)} and {len(self.t_uv)}"
            )
        if self.uv_fused is not None:
            check_array(self.uv_fused, "fused uv image", encoded=True)
        for key in VERIFY_KEYS:
            if key not in self.verify:
                raise codec.ProtocolError(f"field 'verify' has no {key!r}")
        msgspec.structs.force_setattr(self, "verify", {key: self.verify[key] for key in VERIFY_KEYS})

    def to_map(self, enc: str = "raw") -> dict[str, Any]:
        if enc not in self._wire:
            wire = super().to_map(enc)
            for key in ("std", "uv_fused"):
                wire[key] = None if wire[key] is None else images.encode_image(wire[key], enc)
            wire["uv"] = [images.encode_image(image, enc) for image in self.uv]
            self._wire[enc] = wire
        return self._wire[enc]


class PairMessage(PairHeader, frozen=True, kw_only=True, eq=False):
    """One verified capture: every camera's std and UV images, one message.

    Published at :func:`~luvd.protocol.pair_key` ``(rig, robot, seq)``.
    ``meta`` is the request's, unchanged. ``coalesced_with`` lists the other
    robots whose requests shared this light cycle. ``lights`` maps each plug
    name to ``{"role": "uv" | "white"}``. Equality is identity, as for shots.
    """

    request_id: codec.RequestId
    meta: Annotated[dict[str, Any], codec.ADDED] = {}
    t_request: float
    t_published: float
    coalesced_with: Annotated[list[codec.RobotName], codec.ADDED] = []
    lights: dict[codec.LightName, dict[str, Any]]
    cameras: Annotated[dict[codec.CameraName, CameraShot], msgspec.Meta(min_length=1)]

    def _check(self) -> None:
        codec.check_meta(self.meta, codec.ProtocolError)
        for name, light in self.lights.items():
            if light.get("role") not in LIGHT_ROLES:
                raise codec.ProtocolError(
                    f"field 'lights.{name}.role' must be one of {LIGHT_ROLES}, got {codec.show(light.get('role'))}"
                )
        msgspec.structs.force_setattr(self, "lights", {n: {"role": light["role"]} for n, light in self.lights.items()})

    @property
    def key(self) -> str:
        return pair_key(self.rig, self.robot, self.seq)

    def encode(self, enc: str = "raw") -> bytes:
        """``enc`` is the rig's ``publish.encoding``: ``raw`` or ``png``."""
        return super().encode(enc)

    @classmethod
    def decode(cls, data: bytes, *, pixels: bool = True) -> Self:
        """Validate and build a pair; ``pixels=False`` leaves PNG images compressed (see :class:`EncodedImage`)."""
        return _PAIR.decode(data, pixels=pixels)  # type: ignore[return-value]


_PAIR: Final = codec.Codec(PairMessage, "pair", "pair")
