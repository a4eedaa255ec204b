"""Replies: success and error round trips, and the reasons a bad reply gets."""

from __future__ import annotations

from typing import Any

import msgpack
import pytest

from luvd import errors
from luvd.errors import ERROR_CLASSES, WIRE_CODES, CaptureError, InvalidRequest
from luvd.protocol import (
    PROTOCOL_VERSION,
    CaptureReply,
    ErrorReply,
    ProtocolError,
    decode_reply,
)
from tests.protocol.helpers import make_reply, pack


def test_capture_reply_round_trip() -> None:
    reply = make_reply()
    decoded = decode_reply(reply.encode())
    assert decoded == reply
    assert decoded.ok is True
    assert CaptureReply.decode(reply.encode()) == reply
    wire = msgpack.unpackb(reply.encode())
    assert wire["ok"] is True and wire["v"] == PROTOCOL_VERSION


@pytest.mark.parametrize("request_id", ["arm-1:000123", None])
def test_error_reply_round_trip(request_id: str | None) -> None:
    reply = ErrorReply(request_id=request_id, code="QUEUE_FULL", message="queue is full (32 waiting)")
    decoded = decode_reply(reply.encode())
    assert decoded == reply
    assert decoded.ok is False
    assert ErrorReply.decode(reply.encode()) == reply


@pytest.mark.parametrize("code", sorted(WIRE_CODES))
def test_every_wire_code_survives_the_wire(code: str) -> None:
    exc = ERROR_CLASSES[code](f"because {code}")
    reply = ErrorReply.from_exception(exc, "r1")
    back = ErrorReply.decode(reply.encode()).to_exception()
    assert type(back) is type(exc) and back.code == code and str(back) == f"because {code}"


def test_from_exception_refuses_codes_not_on_the_wire() -> None:
    with pytest.raises(ValueError, match="RIG_UNREACHABLE"):
        ErrorReply.from_exception(errors.RigUnreachable("no daemon"), "r1")
    with pytest.raises(ValueError):
        ErrorReply.from_exception(CaptureError("?"), "r1")


def test_from_exception_drops_an_invalid_request_id() -> None:
    reply = ErrorReply.from_exception(InvalidRequest("bad"), "a/b")
    assert reply.request_id is None and reply.code == "INVALID_REQUEST"


def test_reply_decoders_ignore_unknown_fields() -> None:
    wire = make_reply().to_map() | {"future": {"x": 1}}
    assert decode_reply(pack(wire)) == make_reply()
    wire = ErrorReply(request_id="r", code="SCENE_MOVED", message="m").to_map() | {"retry_after_ms": 10}
    assert decode_reply(pack(wire)) == ErrorReply(request_id="r", code="SCENE_MOVED", message="m")


@pytest.mark.parametrize(
    ("wire", "fragment"),
    [
        ({"ok": True}, "'v'"),
        ({"v": 2, "ok": True}, "v=2"),
        ({"v": 1}, "ok"),
        ({"v": 1, "ok": 1}, "ok"),
        (make_reply().to_map() | {"seq": "42"}, "seq"),
        (make_reply().to_map() | {"timings": {"queued_ms": 1.0}}, "std_ms"),
        (make_reply().to_map() | {"pair_id": "xyz"}, "pair_id"),
        (make_reply().to_map() | {"key": "luv/lab/pair/other/42"}, "key"),
        ({k: v for k, v in make_reply().to_map().items() if k != "robot"}, "robot"),
        ({"v": 1, "ok": False, "request_id": None, "code": "NOPE", "message": "m"}, "code"),
        ({"v": 1, "ok": False, "request_id": None, "code": "QUEUE_FULL"}, "message"),
    ],
)
def test_bad_replies_raise_protocol_error(wire: dict[str, Any], fragment: str) -> None:
    with pytest.raises(ProtocolError, match=fragment):
        decode_reply(pack(wire))


def test_success_and_error_decoders_check_ok() -> None:
    with pytest.raises(ProtocolError):
        CaptureReply.decode(ErrorReply(request_id=None, code="QUEUE_FULL", message="m").encode())
    with pytest.raises(ProtocolError):
        ErrorReply.decode(make_reply().encode())
