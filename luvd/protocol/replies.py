"""Replies (daemon -> robot): one per capture request, a success or an error, told apart by ``ok``."""

from __future__ import annotations

import re
from typing import Annotated, Final, Self

import msgspec

from luvd.errors import ERROR_CLASSES, WIRE_CODES, CaptureError
from luvd.protocol import codec

TIMING_KEYS: Final = ("queued_ms", "std_ms", "uv_ms", "cycle_ms", "total_ms")
_PAIR_KEY: Final = re.compile(r"luv/[A-Za-z0-9_-]{1,64}/pair/([A-Za-z0-9_-]{1,64})/([0-9]+)")


class CaptureReply(codec.Message, frozen=True, kw_only=True):
    """The pair was captured, verified and published at ``key`` (see docs/protocol.md, Success reply).

    ``timings`` are milliseconds, one per :data:`TIMING_KEYS`; ``coalesced``
    counts the requests that shared the cycle, this one included.
    """

    ok: bool = True
    request_id: codec.RequestId
    robot: codec.RobotName
    pair_id: codec.PairId
    seq: codec.Seq
    key: str
    cameras: Annotated[list[codec.CameraName], msgspec.Meta(min_length=1)]
    timings: dict[str, float]
    attempts: codec.Positive = 1
    coalesced: codec.Positive = 1

    def _check(self) -> None:
        if self.ok is not True:
            raise codec.ProtocolError("field 'ok' must be true in a success reply")
        match = _PAIR_KEY.fullmatch(self.key)
        if match is None or match.group(1) != self.robot or int(match.group(2)) != self.seq:
            raise codec.ProtocolError(
                f"field 'key' {codec.show(self.key)} is not the pair key of robot {self.robot!r}, seq {self.seq}"
            )
        for key in TIMING_KEYS:
            if key not in self.timings:
                raise codec.ProtocolError(f"field 'timings' has no {key!r}")

    @classmethod
    def decode(cls, data: bytes) -> Self:
        if not isinstance(reply := decode_reply(data), cls):
            raise codec.ProtocolError(f"expected a success reply, got an error reply: {reply}")
        return reply


class ErrorReply(codec.Message, frozen=True, kw_only=True):
    """A capture failed: ``code`` is stable, ``message`` is for humans; ``request_id`` is ``None`` if unknown."""

    ok: bool = False
    request_id: codec.RequestId | None
    code: str
    message: str

    def _check(self) -> None:
        if self.ok is not False:
            raise codec.ProtocolError("field 'ok' must be false in an error reply")
        if self.code not in WIRE_CODES:
            raise codec.ProtocolError(f"field 'code' {codec.show(self.code)} is not an error code of protocol v1")

    def __str__(self) -> str:
        return f"{self.code}: {self.message}"

    @classmethod
    def from_exception(cls, exc: CaptureError, request_id: str | None) -> Self:
        """The reply for a failed capture; a ``request_id`` that is not a valid id (a bad request's) goes as nil.

        Only the wire codes may be sent: a :class:`CaptureError` with another
        code (the base class, or the client-only ``RIG_UNREACHABLE``) is a bug
        in the daemon, and raises ``ValueError``.
        """
        if exc.code not in WIRE_CODES:
            raise ValueError(f"{type(exc).__name__} has code {exc.code!r}, which is never sent on the wire")
        if type(request_id) is not str or codec.REQUEST_ID_RE.search(request_id) is None:
            request_id = None
        return cls(request_id=request_id, code=exc.code, message=str(exc) or type(exc).__name__)

    def to_exception(self) -> CaptureError:
        """The exception the daemon raised, rebuilt on the client side."""
        return ERROR_CLASSES[self.code](self.message)

    @classmethod
    def decode(cls, data: bytes) -> Self:
        if not isinstance(reply := decode_reply(data), cls):
            raise codec.ProtocolError("expected an error reply, got a success reply")
        return reply


_SUCCESS: Final = codec.Codec(CaptureReply, "reply", "reply")
_ERROR: Final = codec.Codec(ErrorReply, "reply", "reply")


def decode_reply(data: bytes) -> CaptureReply | ErrorReply:
    """The daemon's answer to a capture request, by its ``ok``; unknown fields are ignored, any other defect raises."""
    ok = _SUCCESS.head(data).ok
    if type(ok) is not bool:
        reason = (
            "is missing"
            if ok is msgspec.UNSET
            else "must not be nil"
            if ok is None
            else f"must be a bool, {codec.got(ok)}"
        )
        raise codec.ProtocolError(f"field 'reply.ok' {reason}")
    return (_SUCCESS if ok else _ERROR).decode(data)
