"""Capture requests (robot -> daemon): strict, because they come from robots we do not control.

Any defect, an unknown field included, is an :class:`~luvd.errors.InvalidRequest`
with a reason that names the field. The reasons go back to robot authors
who cannot see the daemon's logs, so they are worded here by hand, and a
request msgspec cannot take as it is (a defect, a duplicate key, a value
whose msgpack form is not the shortest) is judged again by the reference
path, which unpacks it with ``msgpack`` and gives the reason. msgspec
alone decides a well-formed request, in a few microseconds.
"""

from __future__ import annotations

import difflib
from typing import Annotated, Any, Final, Self

import msgpack
import msgspec

from ..errors import InvalidRequest
from .codec import (
    ANY,
    ENCODER,
    MAX_ARRAY_LEN,
    MAX_MAP_LEN,
    PROTOCOL_VERSION,
    REQUEST_ID_RE,
    CameraName,
    RequestId,
    RobotName,
    check_meta,
    check_name,
    check_version,
    got,
    show,
)

#: A capture request larger than this is rejected before it is unpacked, so
#: a hostile payload costs the daemon nothing but a length check.
MAX_REQUEST_BYTES: Final = 64 * 1024
#: The widest limits any rig config allows (``publish.max_meta_bytes`` and
#: ``capture.max_deadline_ms``); used by :meth:`CaptureRequest.decode`.
MAX_META_BYTES: Final = 65536
MAX_DEADLINE_MS: Final = 3_600_000
#: A request may name at most this many cameras.
MAX_CAMERAS: Final = 64

_FIELDS: Final = frozenset({"v", "robot", "request_id", "cameras", "meta", "deadline_ms"})


def _version() -> int:
    """A factory rather than a default, so that ``omit_defaults`` never leaves the version out."""
    return PROTOCOL_VERSION


class CaptureRequest(msgspec.Struct, frozen=True, kw_only=True, omit_defaults=True):
    """A robot asks for one verified pair.

    ``cameras`` ``None`` means every camera; ``deadline_ms`` ``None`` means
    the daemon's default. The deadline covers queueing and the light cycle.
    Optional fields at their defaults stay off the wire.
    """

    v: int = msgspec.field(default_factory=_version)
    robot: str
    request_id: str
    cameras: list[str] | None = None
    meta: dict[str, Any] = {}
    deadline_ms: int | None = None

    def __post_init__(self) -> None:
        if self.v != PROTOCOL_VERSION:
            raise InvalidRequest(f"unsupported protocol version v={self.v!r}; this side speaks v{PROTOCOL_VERSION}")
        check_name("robot", self.robot, InvalidRequest, "field 'robot': ")
        if type(self.request_id) is not str:
            raise InvalidRequest(f"field 'request_id' must be a str, {got(self.request_id)}")
        if REQUEST_ID_RE.search(self.request_id) is None:
            raise InvalidRequest(
                f"field 'request_id' is invalid ({show(self.request_id)}): a request id is 1 to 128 characters,"
                " each a letter, a digit, '_', '.', ':' or '-'"
            )
        cameras = self.cameras
        if cameras is not None:
            if type(cameras) is not list:
                raise InvalidRequest(f"field 'cameras' must be an array of camera names or nil, {got(cameras)}")
            if not cameras:
                raise InvalidRequest("field 'cameras' is empty; leave it out (or nil) to capture every camera")
            if len(cameras) > MAX_CAMERAS:
                raise InvalidRequest(f"field 'cameras' names {len(cameras)} cameras; the limit is {MAX_CAMERAS}")
            for i, camera in enumerate(cameras):
                check_name("camera", camera, InvalidRequest, f"field 'cameras'[{i}]: ")
            if len(set(cameras)) != len(cameras):
                dupes = sorted({c for c in cameras if cameras.count(c) > 1})
                raise InvalidRequest(f"field 'cameras' names {', '.join(map(repr, dupes))} more than once")
        if type(self.meta) is not dict:
            raise InvalidRequest(f"field 'meta' must be a map, {got(self.meta)}")
        check_meta(self.meta, InvalidRequest)
        deadline = self.deadline_ms
        if deadline is not None:
            if type(deadline) is not int:
                raise InvalidRequest(f"field 'deadline_ms' must be an int (milliseconds) or nil, {got(deadline)}")
            if deadline <= 0:
                raise InvalidRequest(f"field 'deadline_ms' must be a positive number of milliseconds, got {deadline}")

    def to_map(self) -> dict[str, Any]:
        """The wire map; optional fields at their defaults are left out."""
        return msgspec.to_builtins(self, builtin_types=(bytes,))  # type: ignore[no-any-return]

    def encode(self) -> bytes:
        return ENCODER.encode(self)

    @classmethod
    def decode(cls, data: bytes) -> Self:
        """Decode with the widest limits any rig allows.

        The daemon uses :func:`decode_capture_request` with its own limits.
        """
        return decode_capture_request(data, max_meta_bytes=MAX_META_BYTES, max_deadline_ms=MAX_DEADLINE_MS)  # type: ignore[return-value]


class _Sent(msgspec.Struct, forbid_unknown_fields=True):
    """A request as it was sent: a field left out stays ``UNSET``, so that presence and duplicates can be told.

    The types carry the request's rules, so msgspec turns most defects away
    in C; :class:`CaptureRequest` words the reason.
    """

    v: int | msgspec.UnsetType = msgspec.UNSET
    robot: RobotName | msgspec.UnsetType = msgspec.UNSET
    request_id: RequestId | msgspec.UnsetType = msgspec.UNSET
    cameras: (
        Annotated[list[CameraName], msgspec.Meta(min_length=1, max_length=MAX_CAMERAS)] | None | msgspec.UnsetType
    ) = msgspec.UNSET
    meta: msgspec.Raw | msgspec.UnsetType = msgspec.UNSET
    deadline_ms: Annotated[int, msgspec.Meta(ge=1)] | None | msgspec.UnsetType = msgspec.UNSET


_SENT: Final = msgspec.msgpack.Decoder(_Sent)


def decode_capture_request(data: bytes, *, max_meta_bytes: int, max_deadline_ms: int) -> CaptureRequest:
    """Decode a capture request strictly, or raise :class:`InvalidRequest`.

    Every defect gets its own reason naming the field, since the reason goes
    back to a robot author who cannot see the daemon's logs: bad msgpack, not
    a map, a duplicate key, missing or unknown ``v``, an unknown field (a
    typo such as ``deadline`` must not be silently ignored), a wrong type (a
    bool is not an int, a float is not an int), a bad name or request id,
    duplicate cameras, ``meta`` over ``max_meta_bytes`` (its msgpack size)
    or a deadline that is not positive or above ``max_deadline_ms``.
    Payloads over :data:`MAX_REQUEST_BYTES` are rejected before unpacking.
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise InvalidRequest(f"a capture request must be bytes (msgpack), got {type(data).__name__}")
    size = len(data) if not isinstance(data, memoryview) else data.nbytes
    if size > MAX_REQUEST_BYTES:
        raise InvalidRequest(f"capture request is {size} bytes; the limit is {MAX_REQUEST_BYTES}")
    request, meta_size = _fast(data)
    if request is None:
        request, meta_size = _reference(data)
    if meta_size > max_meta_bytes:
        raise InvalidRequest(f"field 'meta' is {meta_size} bytes as msgpack; this rig's limit is {max_meta_bytes}")
    if request.deadline_ms is not None and request.deadline_ms > max_deadline_ms:
        raise InvalidRequest(
            f"field 'deadline_ms' is {request.deadline_ms} ms; this rig's limit is {max_deadline_ms} ms"
        )
    return request


def _fast(data: bytes | bytearray | memoryview) -> tuple[CaptureRequest | None, int]:
    """The request and the msgpack size of its ``meta``, if msgspec can vouch for it alone; else ``(None, 0)``.

    It can when the map holds each field once (its length says how many
    keys it has), ``v`` is 1 and ``meta`` re-encodes to exactly the bytes
    it came as: then nothing in it was a duplicate key, and its size is the
    one the pair will carry. Anything else is for :func:`_reference`.
    """
    try:
        sent = _SENT.decode(data)
    except (msgspec.MsgspecError, RecursionError):
        return None, 0
    fields = {f: getattr(sent, f) for f in sent.__struct_fields__}
    present = sum(value is not msgspec.UNSET for value in fields.values())
    if present != _map_length(data) or sent.v != PROTOCOL_VERSION or msgspec.UNSET in (sent.robot, sent.request_id):
        return None, 0
    meta, packed = {}, b""
    if sent.meta is not msgspec.UNSET:
        try:
            meta = ANY.decode(sent.meta)
        except (msgspec.MsgspecError, RecursionError):
            return None, 0
        meta = {} if meta is None else meta
        packed = ENCODER.encode(meta) if meta else b""
        if type(meta) is not dict or (meta and packed != memoryview(sent.meta)):
            return None, 0
    try:
        request = CaptureRequest(
            robot=sent.robot,  # type: ignore[arg-type]
            request_id=sent.request_id,  # type: ignore[arg-type]
            cameras=None if sent.cameras is msgspec.UNSET else sent.cameras,
            meta=meta,
            deadline_ms=None if sent.deadline_ms is msgspec.UNSET else sent.deadline_ms,
        )
    except InvalidRequest:
        return None, 0
    return request, len(packed)


def _map_length(data: bytes | bytearray | memoryview) -> int:
    """The number of entries of the msgpack map ``data`` starts with (it is one: it decoded as a struct)."""
    first = data[0]
    if first & 0xF0 == 0x80:
        return first & 0x0F
    width = 2 if first == 0xDE else 4
    return int.from_bytes(data[1 : 1 + width], "big")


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
    """The request or the reason it is not one, each check in the documented order."""
    try:
        m = msgpack.unpackb(
            data,
            raw=False,
            strict_map_key=True,
            object_pairs_hook=_pairs_to_dict,
            max_str_len=MAX_REQUEST_BYTES,
            max_bin_len=MAX_REQUEST_BYTES,
            max_ext_len=MAX_REQUEST_BYTES,
            max_array_len=MAX_ARRAY_LEN,
            max_map_len=MAX_MAP_LEN,
        )
    except _DuplicateKey as exc:
        raise InvalidRequest(f"capture request has duplicate map key {show(exc.args[0])}") from None
    except Exception as exc:  # noqa: BLE001 - any parser failure is the sender's fault
        # msgpack raises ValueError, FormatError, StackError, ExtraData, ...;
        # the robot needs to know only that its bytes are not one msgpack map.
        raise InvalidRequest(
            f"capture request is not valid msgpack ({type(exc).__name__}: {show(str(exc), 120)})"
        ) from None
    if type(m) is not dict:
        raise InvalidRequest(f"a capture request must be a msgpack map, {got(m)}")
    check_version(m.get("v", msgspec.UNSET), InvalidRequest, "capture request")
    for key in m:
        if key not in _FIELDS:
            raise InvalidRequest(_unknown_field(key))
    for key in ("robot", "request_id"):
        if key not in m:
            raise InvalidRequest(f"capture request has no field {key!r}")
    meta = m.get("meta")
    # Construction checks types and content; the limits are the rig's.
    request = CaptureRequest(
        robot=m["robot"],
        request_id=m["request_id"],
        cameras=m.get("cameras"),
        meta={} if meta is None else meta,
        deadline_ms=m.get("deadline_ms"),
    )
    # Measured by re-packing: only valid content can be packed, and this is the size the pair will carry.
    return request, len(ENCODER.encode(request.meta)) if request.meta else 0


def _unknown_field(key: object) -> str:
    """Reject an unknown field by name, suggesting the one probably meant."""
    if type(key) is not str:
        return f"capture request field names must be str, {got(key)}"
    close = difflib.get_close_matches(key, sorted(_FIELDS), n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return f"unknown field {show(key)} in capture request{hint}; known fields: {', '.join(sorted(_FIELDS))}"
