"""Capture requests (robot -> daemon): strict, since they come from robots we do not control.

Any defect, an unknown field included, is an :class:`~luvd.errors.InvalidRequest`
whose reason names the field: it goes back to a robot author who cannot
see the daemon's logs. msgspec decides a request alone when it can vouch
for it (each field once, ``meta`` in its shortest msgpack form, so no
duplicate key hides in it); anything else goes the reference way, through
``msgpack`` with a duplicate-key hook, which words the reason.
"""

from __future__ import annotations

import difflib
from typing import Annotated, Any, Final, Self

import msgpack
import msgspec

from luvd.errors import InvalidRequest
from luvd.protocol import codec

#: A capture request larger than this is rejected before it is unpacked, so
#: a hostile payload costs the daemon nothing but a length check.
MAX_REQUEST_BYTES: Final = 64 * 1024
#: The widest limits any rig config allows (``publish.max_meta_bytes``, ``capture.max_deadline_ms``).
MAX_META_BYTES: Final = 65536
MAX_DEADLINE_MS: Final = 3_600_000
MAX_CAMERAS: Final = 64
_FIELDS: Final = ("cameras", "deadline_ms", "meta", "request_id", "robot", "v")


def _version() -> int:
    return codec.PROTOCOL_VERSION  # a factory, not a default: omit_defaults must never leave the version out


class CaptureRequest(msgspec.Struct, frozen=True, kw_only=True, omit_defaults=True, forbid_unknown_fields=True):
    """A robot asks for one verified pair; fields at their defaults stay off the wire.

    ``cameras`` ``None`` means every camera; ``deadline_ms`` ``None`` means
    the daemon's default. The deadline covers queueing and the light cycle.
    """

    v: int = msgspec.field(default_factory=_version)
    robot: str
    request_id: str
    cameras: list[str] | None = None
    meta: dict[str, Any] = {}
    deadline_ms: int | None = None

    def __post_init__(self) -> None:
        if self.v != codec.PROTOCOL_VERSION:
            raise InvalidRequest(
                f"unsupported protocol version v={self.v!r}; this side speaks v{codec.PROTOCOL_VERSION}"
            )
        codec.check_name("robot", self.robot, InvalidRequest, "field 'robot': ")
        if type(self.request_id) is not str:
            raise InvalidRequest(f"field 'request_id' must be a str, {codec.got(self.request_id)}")
        if codec.REQUEST_ID_RE.search(self.request_id) is None:
            raise InvalidRequest(f"field 'request_id' is invalid ({codec.show(self.request_id)}): {codec.ID_RULE}")
        if (cameras := self.cameras) is not None:
            if type(cameras) is not list:
                raise InvalidRequest(f"field 'cameras' must be an array of camera names or nil, {codec.got(cameras)}")
            if not cameras:
                raise InvalidRequest("field 'cameras' is empty; leave it out (or nil) to capture every camera")
            if len(cameras) > MAX_CAMERAS:
                raise InvalidRequest(f"field 'cameras' names {len(cameras)} cameras; the limit is {MAX_CAMERAS}")
            for i, camera in enumerate(cameras):
                codec.check_name("camera", camera, InvalidRequest, f"field 'cameras'[{i}]: ")
            if len(set(cameras)) != len(cameras):
                dupes = sorted({c for c in cameras if cameras.count(c) > 1})
                raise InvalidRequest(f"field 'cameras' names {', '.join(map(repr, dupes))} more than once")
        if type(self.meta) is not dict:
            raise InvalidRequest(f"field 'meta' must be a map, {codec.got(self.meta)}")
        codec.check_meta(self.meta, InvalidRequest)
        if (deadline := self.deadline_ms) is not None:
            if type(deadline) is not int:
                raise InvalidRequest(f"field 'deadline_ms' must be an int (milliseconds) or nil, {codec.got(deadline)}")
            if deadline <= 0:
                raise InvalidRequest(f"field 'deadline_ms' must be a positive number of milliseconds, got {deadline}")

    def to_map(self) -> dict[str, Any]:
        """The wire map; optional fields at their defaults are left out."""
        return msgspec.to_builtins(self, builtin_types=(bytes,))  # type: ignore[no-any-return]

    def encode(self) -> bytes:
        return codec.ENCODER.encode(self)

    @classmethod
    def decode(cls, data: bytes) -> Self:
        """Decode with the widest limits any rig allows; the daemon uses :func:`decode_capture_request` with its own."""
        return decode_capture_request(data, max_meta_bytes=MAX_META_BYTES, max_deadline_ms=MAX_DEADLINE_MS)  # type: ignore[return-value]


class _Sent(msgspec.Struct, forbid_unknown_fields=True):
    """A request as sent: a field left out is ``UNSET``, so that presence (and so duplicates) can be told.

    Names and ids are matched once, by :class:`CaptureRequest`: msgspec
    would match each pattern again, through Python's ``re``, at several
    times the cost of the rest of the decode.
    """

    v: int | msgspec.UnsetType = msgspec.UNSET
    robot: str | msgspec.UnsetType = msgspec.UNSET
    request_id: str | msgspec.UnsetType = msgspec.UNSET
    cameras: Annotated[list[str], msgspec.Meta(min_length=1, max_length=MAX_CAMERAS)] | None | msgspec.UnsetType = (
        msgspec.UNSET
    )
    meta: msgspec.Raw | msgspec.UnsetType = msgspec.UNSET
    deadline_ms: Annotated[int, msgspec.Meta(ge=1)] | None | msgspec.UnsetType = msgspec.UNSET


_SENT: Final = msgspec.msgpack.Decoder(_Sent)


def decode_capture_request(data: bytes, *, max_meta_bytes: int, max_deadline_ms: int) -> CaptureRequest:
    """Decode a capture request strictly, or raise :class:`InvalidRequest` with a reason naming the field.

    Rejected: bad msgpack, not a map, a duplicate key, a missing or unknown
    ``v``, an unknown field (a typo such as ``deadline`` must not be silently
    ignored), a wrong type (a bool is not an int, nor a float), a bad name or
    request id, duplicate cameras, ``meta`` over ``max_meta_bytes`` as
    msgpack, a deadline not positive or over ``max_deadline_ms``, and, before
    unpacking, a payload over :data:`MAX_REQUEST_BYTES`.
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise InvalidRequest(f"a capture request must be bytes (msgpack), got {type(data).__name__}")
    if (size := memoryview(data).nbytes) > MAX_REQUEST_BYTES:
        raise InvalidRequest(f"capture request is {size} bytes; the limit is {MAX_REQUEST_BYTES}")
    request, meta_size = _vouched(data) or _reference(data)
    if meta_size > max_meta_bytes:
        raise InvalidRequest(f"field 'meta' is {meta_size} bytes as msgpack; this rig's limit is {max_meta_bytes}")
    if request.deadline_ms is not None and request.deadline_ms > max_deadline_ms:
        raise InvalidRequest(
            f"field 'deadline_ms' is {request.deadline_ms} ms; this rig's limit is {max_deadline_ms} ms"
        )
    return request


def _vouched(data: bytes | bytearray | memoryview) -> tuple[CaptureRequest, int] | None:
    """The request and the size of its ``meta`` as sent, if msgspec can vouch for both; else ``None``.

    The map's header says how many keys it holds: as many as fields
    decoded means none came twice. ``meta`` re-encoded to the very bytes it
    came as holds no duplicate either.
    """
    try:
        sent = _SENT.decode(data)
        meta = {} if sent.meta is msgspec.UNSET else codec.ANY.decode(sent.meta)
        request = CaptureRequest(
            robot=sent.robot,  # type: ignore[arg-type]
            request_id=sent.request_id,  # type: ignore[arg-type]
            cameras=None if sent.cameras is msgspec.UNSET else sent.cameras,
            meta={} if meta is None else meta,
            deadline_ms=None if sent.deadline_ms is msgspec.UNSET else sent.deadline_ms,
        )
    except (msgspec.MsgspecError, RecursionError, InvalidRequest, TypeError):
        return None
    keys = data[0] & 0x0F if data[0] & 0xF0 == 0x80 else int.from_bytes(data[1 : 3 if data[0] == 0xDE else 5], "big")
    packed = codec.ENCODER.encode(request.meta) if request.meta else b""
    fields = msgspec.structs.astuple(sent)
    if (
        len(fields) - fields.count(msgspec.UNSET) != keys
        or sent.v != codec.PROTOCOL_VERSION
        or (packed and packed != memoryview(sent.meta))  # type: ignore[arg-type]
    ):
        return None
    return request, len(packed)


class _MetaAsSent(msgspec.Struct):
    meta: msgspec.Raw | msgspec.UnsetType = msgspec.UNSET


_META_AS_SENT: Final = msgspec.msgpack.Decoder(_MetaAsSent)


def _sent_size(data: bytes | bytearray | memoryview) -> int:
    """The bytes ``meta`` took in a request already judged sound: its limit is on what the robot sent."""
    meta = _META_AS_SENT.decode(data).meta
    return 0 if meta is msgspec.UNSET or bytes(meta) == b"\xc0" else len(meta)


class _DuplicateKey(Exception):
    pass


def _pairs_to_dict(pairs: list[tuple[Any, Any]]) -> dict[Any, Any]:
    # msgpack silently keeps the last of duplicate keys; a request with two
    # "robot" entries is ambiguous, so requests reject it instead.
    result = dict(pairs)
    if len(result) != len(pairs):
        seen: set[Any] = set()
        for key, _ in pairs:
            if key in seen:
                raise _DuplicateKey(key)
            seen.add(key)
    return result


def _reference(data: bytes | bytearray | memoryview) -> tuple[CaptureRequest, int]:
    """The request, or the reason it is not one: each check in the documented order."""
    try:
        m = msgpack.unpackb(
            data,
            raw=False,
            # Any key type and no container limits here: the field checks below
            # name the field (the 64 KiB cap already bounds every container).
            strict_map_key=False,
            object_pairs_hook=_pairs_to_dict,
        )
    except _DuplicateKey as exc:
        raise InvalidRequest(f"capture request has duplicate map key {codec.show(exc.args[0])}") from None
    except Exception as exc:  # noqa: BLE001 - any parser failure is the sender's fault
        # msgpack raises ValueError, FormatError, StackError, ExtraData, ...;
        # the robot needs to know only that its bytes are not one msgpack map.
        raise InvalidRequest(
            f"capture request is not valid msgpack ({type(exc).__name__}: {codec.show(str(exc), 120)})"
        ) from None
    if type(m) is not dict:
        raise InvalidRequest(f"a capture request must be a msgpack map, {codec.got(m)}")
    codec.check_version(m.get("v", msgspec.UNSET), InvalidRequest, "capture request")
    for key in m:
        if key not in _FIELDS:
            raise InvalidRequest(_unknown_field(key))
    for key in ("robot", "request_id"):
        if key not in m:
            raise InvalidRequest(f"capture request has no field {key!r}")
    meta = m.get("meta")
    request = CaptureRequest(  # construction checks types and content; the limits are the rig's
        robot=m["robot"],
        request_id=m["request_id"],
        cameras=m.get("cameras"),
        meta={} if meta is None else meta,
        deadline_ms=m.get("deadline_ms"),
    )
    return request, _sent_size(data)


def _unknown_field(key: object) -> str:
    """Reject an unknown field by name, suggesting the one probably meant."""
    if type(key) is not str:
        return f"capture request field names must be str, {codec.got(key)}"
    close = difflib.get_close_matches(key, _FIELDS, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return f"unknown field {codec.show(key)} in capture request{hint}; known fields: {', '.join(_FIELDS)}"
