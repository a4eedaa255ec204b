"""Replies (daemon -> robot): one per capture request, a success or an error, told apart by ``ok``."""

from __future__ import annotations

import re
from typing import Annotated, Final, Literal, Self

import msgspec

from ..errors import ERROR_CLASSES, WIRE_CODES, CaptureError
from .codec import (
    REQUEST_ID_RE,
    CameraName,
    Codec,
    Message,
    PairId,
    Positive,
    ProtocolError,
    RequestId,
    RobotName,
    Seq,
    got,
    show,
)

TIMING_KEYS: Final = ("queued_ms", "std_ms", "uv_ms", "cycle_ms", "total_ms")
_PAIR_KEY_RE: Final = re.compile(r"luv/[A-Za-z0-9_-]{1,64}/pair/([A-Za-z0-9_-]{1,64})/([0-9]+)")


class CaptureReply(Message, frozen=True, kw_only=True):
    """The pair was captured, verified and published at ``key``.

    ``timings`` (milliseconds): ``queued_ms`` from arrival to the start of the
    cycle, ``std_ms`` and ``uv_ms`` for each lighting phase, ``cycle_ms`` for
    the whole light cycle and ``total_ms`` from arrival to reply.
    ``coalesced`` counts the requests that shared the cycle, this one included.
    """

    ok: Literal[True] = True
    request_id: RequestId
    robot: RobotName
    pair_id: PairId
    seq: Seq
    key: str
    cameras: Annotated[list[CameraName], msgspec.Meta(min_length=1)]
    timings: dict[str, float]
    attempts: Positive = 1
    coalesced: Positive = 1

    def _check(self) -> None:
        match = _PAIR_KEY_RE.fullmatch(self.key)
        if match is None or match.group(1) != self.robot or int(match.group(2)) != self.seq:
            raise ProtocolError(
                f"field 'key' {show(self.key)} is not the pair key of robot {self.robot!r}, seq {self.seq}"
            )
        for key in TIMING_KEYS:
            if key not in self.timings:
                raise ProtocolError(f"field 'timings' has no {key!r}")

    @classmethod
    def decode(cls, data: bytes) -> Self:
        reply = decode_reply(data)
        if not isinstance(reply, cls):
            raise ProtocolError(f"expected a success reply, got an error reply: {reply}")
        return reply


class ErrorReply(Message, frozen=True, kw_only=True):
    """A capture failed; ``code`` is stable, ``message`` is for humans.

    ``request_id`` is ``None`` when the request could not be decoded far
    enough to know it.
    """

    ok: Literal[False] = False
    request_id: RequestId | None
    code: str
    message: str

    def _check(self) -> None:
        if self.code not in WIRE_CODES:
            raise ProtocolError(f"field 'code' {show(self.code)} is not an error code of protocol v1")

    def __str__(self) -> str:
        return f"{self.code}: {self.message}"

    @classmethod
    def from_exception(cls, exc: CaptureError, request_id: str | None) -> Self:
        """The reply for a failed capture.

        Only the wire codes may be sent; a :class:`CaptureError` with another
        code (the base class, or the client-only ``RIG_UNREACHABLE``) is a
        bug in the daemon and raises ``ValueError``. A ``request_id`` that is
        not a valid id (it came from a bad request) is sent as nil.
        """
        if exc.code not in WIRE_CODES:
            raise ValueError(f"{type(exc).__name__} has code {exc.code!r}, which is never sent on the wire")
        if request_id is not None and (type(request_id) is not str or REQUEST_ID_RE.search(request_id) is None):
            request_id = None
        return cls(request_id=request_id, code=exc.code, message=str(exc) or type(exc).__name__)

    def to_exception(self) -> CaptureError:
        """The exception the daemon raised, rebuilt on the client side."""
        return ERROR_CLASSES[self.code](self.message)

    @classmethod
    def decode(cls, data: bytes) -> Self:
        reply = decode_reply(data)
        if not isinstance(reply, cls):
            raise ProtocolError("expected an error reply, got a success reply")
        return reply


_SUCCESS: Final = Codec(CaptureReply, "reply", "reply")
_ERROR: Final = Codec(ErrorReply, "reply", "reply")


def decode_reply(data: bytes) -> CaptureReply | ErrorReply:
    """Decode the daemon's answer to a capture request (dispatch on ``ok``).

    Unknown fields are ignored; a missing or wrong-typed known field, or an
    unknown ``v``, raises :class:`ProtocolError`.
    """
    ok = _SUCCESS.head(data).ok
    if ok is msgspec.UNSET:
        raise ProtocolError("field 'reply.ok' is missing")
    if type(ok) is not bool:
        raise ProtocolError(
            "field 'reply.ok' must not be nil" if ok is None else f"field 'reply.ok' must be a bool, {got(ok)}"
        )
    return (_SUCCESS if ok else _ERROR).decode(data)
