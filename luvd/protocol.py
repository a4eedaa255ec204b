"""Wire protocol v1: key expressions and messages (see docs/protocol.md).

Everything the daemon and its clients exchange goes through this module, so
that one set of rules decides what is valid on the bus:

* Names (rig, robot, camera) become parts of Zenoh key expressions. A name
  holding ``/``, ``*`` or ``$*`` would address other keys or become a
  wildcard, so every key is built here, from names that passed
  :func:`validate_name`, and nowhere else.
* Messages are msgpack maps with a ``v`` field. Capture requests come from
  robots we do not control, so :func:`decode_capture_request` is strict: any
  defect, an unknown field included, is an :class:`~luvd.errors.InvalidRequest`
  with a reason that names the field. Messages the daemon publishes are
  decoded leniently about *unknown* fields (the daemon may add optional
  fields without a version bump) but strictly about known ones, and a
  defect there is a :class:`ProtocolError`.
* The classes are frozen dataclasses checked by hand rather than pydantic
  models: a capture request must decode in a few microseconds, and the
  checks here produce the exact wire-level reasons a robot author needs.

Construction validates content (names, ids, ranges) in ``__post_init__``;
decoders check msgpack types and then construct, so both paths share one set
of rules. Constructing a request raises :class:`~luvd.errors.InvalidRequest`;
constructing a daemon message with bad content raises :class:`ProtocolError`.
"""

from __future__ import annotations

import difflib
import math
import re
import zlib
from dataclasses import dataclass, field
from typing import Any, ClassVar, Final, Self

import cv2
import msgpack
import numpy as np

from luvd.config.base import NAME_PATTERN
from luvd.errors import ERROR_CLASSES, WIRE_CODES, CaptureError, InvalidRequest, LuvdError

PROTOCOL_VERSION: Final = 1

#: A capture request larger than this is rejected before it is unpacked, so
#: a hostile payload costs the daemon nothing but a length check.
MAX_REQUEST_BYTES: Final = 64 * 1024
#: The widest limits any rig config allows (``publish.max_meta_bytes`` and
#: ``capture.max_deadline_ms``); used by :meth:`CaptureRequest.decode`.
MAX_META_BYTES: Final = 65536
MAX_DEADLINE_MS: Final = 3_600_000
#: Nesting depth of ``meta`` (the map itself is depth 1). Deep nesting has no
#: use in a label sidecar and only costs recursion.
MAX_META_DEPTH: Final = 8
#: A request may name at most this many cameras.
MAX_CAMERAS: Final = 64
#: Bounds on one image, checked *before* a PNG is decompressed so that a
#: small message cannot make a client allocate gigabytes.
MAX_IMAGE_SIDE: Final = 16384
MAX_IMAGE_BYTES: Final = 1 << 28

IMAGE_ENCODINGS: Final = ("raw", "png")
IMAGE_DTYPES: Final = ("uint8", "uint16")
STATUS_STATES: Final = ("starting", "idle", "capturing", "degraded", "stopping")
LIGHT_ROLES: Final = ("uv", "white")
TIMING_KEYS: Final = ("queued_ms", "std_ms", "uv_ms", "cycle_ms", "total_ms")
VERIFY_KEYS: Final = ("white_ratio", "uv_ratio", "motion")

# Multi-byte samples are little-endian on the wire, whatever the host.
_DTYPES: Final = {"uint8": np.dtype("u1"), "uint16": np.dtype("<u2")}
_PNG_SIGNATURE: Final = b"\x89PNG\r\n\x1a\n"
_CHANNELS: Final = (1, 3, 4)

# fullmatch, never match: with match, "$" would accept a trailing newline.
_NAME_RE: Final = re.compile(NAME_PATTERN)
_REQUEST_ID_RE: Final = re.compile(r"[A-Za-z0-9_.:-]{1,128}")
_PAIR_ID_RE: Final = re.compile(r"[0-9a-f]{32}")
_PAIR_KEY_RE: Final = re.compile(r"luv/[A-Za-z0-9_-]{1,64}/pair/([A-Za-z0-9_-]{1,64})/([0-9]+)")

#: Numbers a daemon may hand over; to_map() turns them into Python floats,
#: since msgpack cannot pack numpy scalars such as float32.
_NUMBER: Final = (int, float, np.integer, np.floating)

_INT64_MIN: Final = -(1 << 63)
_UINT64_MAX: Final = (1 << 64) - 1


class ProtocolError(LuvdError):
    """A message received from the daemon side does not follow the protocol.

    Clients raise it for malformed replies, pairs, live frames and status
    messages; it is never sent on the wire (robots get ``INVALID_REQUEST``).
    """

    code = "PROTOCOL"


# --------------------------------------------------------------------------
# Small helpers for reasons a human can act on.


def _show(value: object, limit: int = 70) -> str:
    """``repr`` of a bad value, truncated: the value may be 64 KiB of junk."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _kind(value: object) -> str:
    """The msgpack type name of a decoded value, as a robot author knows it."""
    if value is None:
        return "nil"
    t = type(value)
    if t is bool:
        return "bool"
    if t is int:
        return "int"
    if t is float:
        return "float"
    if t is str:
        return "str"
    if t in (bytes, bytearray, memoryview):
        return "bin"
    if t in (list, tuple):
        return "array"
    if t is dict:
        return "map"
    if isinstance(value, (msgpack.ExtType, msgpack.Timestamp)):
        return "ext"
    return t.__name__


def _got(value: object) -> str:
    return f"got {_kind(value)} {_show(value)}"


def _unknown_field(key: object, known: frozenset[str], what: str) -> str:
    """Reject an unknown field by name, suggesting the one probably meant."""
    if type(key) is not str:
        return f"{what} field names must be str, {_got(key)}"
    close = difflib.get_close_matches(key, sorted(known), n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return f"unknown field {_show(key)} in {what}{hint}; known fields: {', '.join(sorted(known))}"


def _check_name(kind: str, value: object, err: type[LuvdError], where: str = "") -> str:
    if type(value) is not str:
        raise err(f"{where}{kind} name must be a str, {_got(value)}")
    if _NAME_RE.fullmatch(value) is None:
        raise err(
            f"{where}invalid {kind} name {_show(value)}: a {kind} name is 1 to 64 characters,"
            " each a letter A-Z/a-z, a digit, '_' or '-'"
        )
    return value


def validate_name(kind: str, value: object) -> str:
    """Return ``value`` if it is a valid rig, robot or camera name.

    Names become single chunks of key expressions, so they may hold only
    ``[A-Za-z0-9_-]``, 1 to 64 of them: never ``/`` (another level), ``*``,
    ``**`` or ``$*`` (wildcards), nor anything that Zenoh would reject.
    Anything else raises :class:`~luvd.errors.InvalidRequest` naming ``kind``
    and showing the bad value.
    """
    return _check_name(kind, value, InvalidRequest)


def _check_seq(value: object, err: type[LuvdError], where: str = "seq") -> int:
    if type(value) is not int:
        raise err(f"{where} must be an int, {_got(value)}")
    if not 0 <= value <= _UINT64_MAX:
        raise err(f"{where} must be between 0 and 2**64-1, got {value}")
    return value


def _check_request_id(value: object, err: type[LuvdError], where: str = "request_id") -> str:
    if type(value) is not str:
        raise err(f"field {where!r} must be a str, {_got(value)}")
    if _REQUEST_ID_RE.fullmatch(value) is None:
        raise err(
            f"field {where!r} is invalid ({_show(value)}): a request id is 1 to 128 characters,"
            " each a letter, a digit, '_', '.', ':' or '-'"
        )
    return value


# --------------------------------------------------------------------------
# Key expressions. Built only from validated names; see docs/protocol.md.


def capture_key(rig: str) -> str:
    """The queryable robots send capture requests to (a Zenoh ``get``)."""
    return f"luv/{validate_name('rig', rig)}/capture"


def pair_key(rig: str, robot: str, seq: int) -> str:
    """Where the pair with daemon sequence number ``seq`` is published."""
    return f"luv/{validate_name('rig', rig)}/pair/{validate_name('robot', robot)}/{_check_seq(seq, InvalidRequest)}"


def pairs_selector(rig: str, robot: str | None = None) -> str:
    """Subscribe to every pair of one robot, or of all robots when ``None``."""
    who = "*" if robot is None else validate_name("robot", robot)
    return f"luv/{validate_name('rig', rig)}/pair/{who}/*"


def live_key(rig: str, camera: str) -> str:
    """One camera's live stream (white-lit frames only)."""
    return f"luv/{validate_name('rig', rig)}/live/{validate_name('camera', camera)}"


def live_selector(rig: str) -> str:
    """Every camera's live stream."""
    return f"luv/{validate_name('rig', rig)}/live/*"


def status_key(rig: str) -> str:
    """The daemon's periodic :class:`Status`."""
    return f"luv/{validate_name('rig', rig)}/status"


def daemon_token_key(rig: str) -> str:
    """The liveliness token the daemon holds while it serves the rig."""
    return f"luv/{validate_name('rig', rig)}/@daemon"


def label_key(rig: str, robot: str, seq: int) -> str:
    """Where the labeller publishes the labels of pair ``seq``."""
    return f"luv/{validate_name('rig', rig)}/label/{validate_name('robot', robot)}/{_check_seq(seq, InvalidRequest)}"


def pred_key(rig: str, camera: str) -> str:
    """Where live inference publishes predictions for one camera."""
    return f"luv/{validate_name('rig', rig)}/pred/{validate_name('camera', camera)}"


def worker_token_key(rig: str, kind: str, name: str) -> str:
    """The liveliness token of one worker (``kind`` e.g. ``labeller``)."""
    return (
        f"luv/{validate_name('rig', rig)}/@worker/{validate_name('worker kind', kind)}/{validate_name('worker', name)}"
    )


def labels_selector(rig: str, robot: str | None = None) -> str:
    """Subscribe to the labels of one robot's pairs, or of every robot's when ``None``."""
    who = "*" if robot is None else validate_name("robot", robot)
    return f"luv/{validate_name('rig', rig)}/label/{who}/*"


def worker_tokens_selector(rig: str, kind: str) -> str:
    """Every liveliness token of one kind of worker: who is alive to share the work."""
    return f"luv/{validate_name('rig', rig)}/@worker/{validate_name('worker kind', kind)}/*"


def worker_status_key(rig: str, kind: str, name: str) -> str:
    """Where one worker publishes its periodic status (a :class:`LabellerStatus` for labellers)."""
    return f"luv/{validate_name('rig', rig)}/worker/{validate_name('worker kind', kind)}/{validate_name('worker', name)}/status"


def worker_status_selector(rig: str, kind: str) -> str:
    """The status of every worker of one kind."""
    return f"luv/{validate_name('rig', rig)}/worker/{validate_name('worker kind', kind)}/*/status"


_SEQ_CHUNK: Final = r"(0|[1-9][0-9]{0,19})"
_LABEL_KEY_RE: Final = re.compile(rf"luv/([A-Za-z0-9_-]{{1,64}})/label/([A-Za-z0-9_-]{{1,64}})/{_SEQ_CHUNK}")
_PAIR_KEY_PARSE_RE: Final = re.compile(rf"luv/([A-Za-z0-9_-]{{1,64}})/pair/([A-Za-z0-9_-]{{1,64}})/{_SEQ_CHUNK}")
_WORKER_TOKEN_RE: Final = re.compile(r"luv/([A-Za-z0-9_-]{1,64})/@worker/([A-Za-z0-9_-]{1,64})/([A-Za-z0-9_-]{1,64})")


def _parse_seq_key(regex: re.Pattern[str], key: object, what: str) -> tuple[str, str, int]:
    match = regex.fullmatch(key) if type(key) is str else None
    if match is None or int(match.group(3)) > _UINT64_MAX:
        raise ProtocolError(f"{_show(key)} is not a {what} key (luv/<rig>/{what}/<robot>/<seq>)")
    return match.group(1), match.group(2), int(match.group(3))


def parse_pair_key(key: str) -> tuple[str, str, int]:
    """``(rig, robot, seq)`` of a pair key, as :func:`pair_key` builds it.

    Subscribers learn which pair a sample is from its key alone, without
    unpacking megabytes of images. ``seq`` must be written as
    :func:`pair_key` writes it (no sign, no leading zeros); anything else is
    a :class:`ProtocolError`.
    """
    return _parse_seq_key(_PAIR_KEY_PARSE_RE, key, "pair")


def parse_label_key(key: str) -> tuple[str, str, int]:
    """``(rig, robot, seq)`` of a label key, as :func:`label_key` builds it."""
    return _parse_seq_key(_LABEL_KEY_RE, key, "label")


def parse_worker_token_key(key: str) -> tuple[str, str, str]:
    """``(rig, kind, name)`` of a worker's liveliness token key."""
    match = _WORKER_TOKEN_RE.fullmatch(key) if type(key) is str else None
    if match is None:
        raise ProtocolError(f"{_show(key)} is not a worker token key (luv/<rig>/@worker/<kind>/<name>)")
    return match.group(1), match.group(2), match.group(3)


# --------------------------------------------------------------------------
# msgpack in and out.


def _pack(obj: object) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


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


def _unpack_request(data: object) -> dict[Any, Any]:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise InvalidRequest(f"a capture request must be bytes (msgpack), got {type(data).__name__}")
    size = len(data) if not isinstance(data, memoryview) else data.nbytes
    if size > MAX_REQUEST_BYTES:
        raise InvalidRequest(f"capture request is {size} bytes; the limit is {MAX_REQUEST_BYTES}")
    try:
        obj = msgpack.unpackb(
            data,
            raw=False,
            strict_map_key=True,
            object_pairs_hook=_pairs_to_dict,
            max_str_len=MAX_REQUEST_BYTES,
            max_bin_len=MAX_REQUEST_BYTES,
            max_ext_len=MAX_REQUEST_BYTES,
            max_array_len=4096,
            max_map_len=1024,
        )
    except _DuplicateKey as exc:
        raise InvalidRequest(f"capture request has duplicate map key {_show(exc.args[0])}") from None
    except Exception as exc:  # noqa: BLE001 - any parser failure is the sender's fault
        # msgpack raises ValueError, FormatError, StackError, ExtraData, ...;
        # the robot needs to know only that its bytes are not one msgpack map.
        raise InvalidRequest(
            f"capture request is not valid msgpack ({type(exc).__name__}: {_show(str(exc), 120)})"
        ) from None
    if type(obj) is not dict:
        raise InvalidRequest(f"a capture request must be a msgpack map, {_got(obj)}")
    return obj


def _unpack_message(data: object, what: str) -> dict[Any, Any]:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ProtocolError(f"{what} must be bytes (msgpack), got {type(data).__name__}")
    try:
        obj = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except Exception as exc:  # noqa: BLE001
        raise ProtocolError(f"{what} is not valid msgpack ({type(exc).__name__}: {_show(str(exc), 120)})") from None
    if type(obj) is not dict:
        raise ProtocolError(f"{what} must be a msgpack map, {_got(obj)}")
    return obj


def _open_message(data: object, what: str, where: str) -> _Fields:
    """Unpack a message from the daemon and check its version, for field access."""
    m = _unpack_message(data, what)
    _check_version(m, ProtocolError, what)
    return _Fields(m, where)


def _check_version(m: dict[Any, Any], err: type[LuvdError], what: str) -> None:
    if "v" not in m:
        raise err(f"{what} has no field 'v' (the protocol version); this side speaks v{PROTOCOL_VERSION}")
    v = m["v"]
    if type(v) is not int:
        raise err(f"field 'v' must be an int, {_got(v)}")
    if v != PROTOCOL_VERSION:
        raise err(f"unsupported protocol version v={v} in {what}; this side speaks v{PROTOCOL_VERSION}")


class _Fields:
    """Typed reads from one received map, naming the field path in errors.

    Unknown keys are ignored: this reads daemon-published messages, which may
    grow optional fields within one protocol version.
    """

    __slots__ = ("_map", "_where")

    def __init__(self, value: object, where: str) -> None:
        if type(value) is not dict:
            raise ProtocolError(f"{where} must be a map, {_got(value)}")
        self._map: dict[Any, Any] = value
        self._where = where

    def path(self, key: str) -> str:
        return f"{self._where}.{key}"

    def get(self, key: str, optional: bool = False) -> Any:
        value = self._map.get(key)
        if value is None and not optional:
            if key in self._map:
                raise ProtocolError(f"field {self.path(key)!r} must not be nil")
            raise ProtocolError(f"field {self.path(key)!r} is missing")
        return value

    def string(self, key: str) -> str:
        return _want_str(self.get(key), self.path(key))

    def integer(self, key: str) -> int:
        return _want_int(self.get(key), self.path(key))

    def opt_integer(self, key: str) -> int | None:
        value = self.get(key, optional=True)
        return None if value is None else _want_int(value, self.path(key))

    def number(self, key: str) -> float:
        return _want_float(self.get(key), self.path(key))

    def opt_number(self, key: str) -> float | None:
        value = self.get(key, optional=True)
        return None if value is None else _want_float(value, self.path(key))

    def flag(self, key: str) -> bool:
        return _want_bool(self.get(key), self.path(key))

    def opt_flag(self, key: str) -> bool | None:
        value = self.get(key, optional=True)
        return None if value is None else _want_bool(value, self.path(key))

    def array(self, key: str) -> list[Any]:
        value = self.get(key)
        if type(value) is not list:
            raise ProtocolError(f"field {self.path(key)!r} must be an array, {_got(value)}")
        return value

    def mapping(self, key: str) -> dict[Any, Any]:
        value = self.get(key)
        if type(value) is not dict:
            raise ProtocolError(f"field {self.path(key)!r} must be a map, {_got(value)}")
        return value

    def sub(self, key: str) -> _Fields:
        return _Fields(self.get(key), self.path(key))


def _want_str(value: object, path: str) -> str:
    if type(value) is not str:
        raise ProtocolError(f"field {path!r} must be a str, {_got(value)}")
    return value


def _want_int(value: object, path: str) -> int:
    if type(value) is not int:
        raise ProtocolError(f"field {path!r} must be an int, {_got(value)}")
    return value


def _want_float(value: object, path: str) -> float:
    # An int is accepted where a float is meant: encoders in other languages
    # often write 0.0 or 100.0 as an int.
    if type(value) is float:
        return value
    if type(value) is int:
        return float(value)
    raise ProtocolError(f"field {path!r} must be a float, {_got(value)}")


def _want_bool(value: object, path: str) -> bool:
    if type(value) is not bool:
        raise ProtocolError(f"field {path!r} must be a bool, {_got(value)}")
    return value


def _str_list(value: list[Any], path: str) -> list[str]:
    return [_want_str(item, f"{path}[{i}]") for i, item in enumerate(value)]


def _float_list(value: list[Any], path: str) -> list[float]:
    return [_want_float(item, f"{path}[{i}]") for i, item in enumerate(value)]


def _check_meta(meta: object, err: type[LuvdError], path: str = "meta", depth: int = 1) -> None:
    """``meta`` is copied into the pair and the dataset sidecar: plain data only.

    Maps need str keys at every level, there is no ext type (a timestamp ext
    has no meaning to a labeller), ints fit in msgpack's 64 bits and the
    nesting is bounded.
    """
    if depth > MAX_META_DEPTH:
        raise err(f"field {path!r} nests deeper than {MAX_META_DEPTH} levels")
    if type(meta) is dict:
        for key, value in meta.items():
            if type(key) is not str:
                raise err(f"field {path!r} must have str keys, {_got(key)}")
            _check_meta(value, err, f"{path}.{key}", depth + 1)
    elif type(meta) is list or type(meta) is tuple:  # not isinstance: ExtType is a namedtuple
        for i, value in enumerate(meta):
            _check_meta(value, err, f"{path}[{i}]", depth + 1)
    elif type(meta) is int:
        if not _INT64_MIN <= meta <= _UINT64_MAX:
            raise err(f"field {path!r} holds an int outside msgpack's 64-bit range")
    elif meta is None or type(meta) in (bool, float, str, bytes):
        pass
    else:
        raise err(f"field {path!r} must hold only nil, bool, int, float, str, bin, array or map, {_got(meta)}")


def _check_meta_root(meta: object, err: type[LuvdError]) -> None:
    if type(meta) is not dict:
        raise err(f"field 'meta' must be a map, {_got(meta)}")
    _check_meta(meta, err)


def _check_names_map(value: dict[Any, Any], kind: str, path: str) -> None:
    for key in value:
        _check_name(kind, key, ProtocolError, f"field {path!r}: ")


# --------------------------------------------------------------------------
# Capture request (robot -> daemon): strict.

_REQUEST_FIELDS: Final = frozenset({"v", "robot", "request_id", "cameras", "meta", "deadline_ms"})


@dataclass(frozen=True, slots=True, kw_only=True)
class CaptureRequest:
    """A robot asks for one verified pair.

    ``cameras`` ``None`` means every camera; ``deadline_ms`` ``None`` means
    the daemon's default. The deadline covers queueing and the light cycle.
    """

    robot: str
    request_id: str
    cameras: list[str] | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    deadline_ms: int | None = None
    v: int = PROTOCOL_VERSION

    def __post_init__(self) -> None:
        if self.v != PROTOCOL_VERSION:
            raise InvalidRequest(f"unsupported protocol version v={self.v!r}; this side speaks v{PROTOCOL_VERSION}")
        _check_name("robot", self.robot, InvalidRequest, "field 'robot': ")
        _check_request_id(self.request_id, InvalidRequest)
        cameras = self.cameras
        if cameras is not None:
            if type(cameras) is not list:
                raise InvalidRequest(f"field 'cameras' must be an array of camera names or nil, {_got(cameras)}")
            if not cameras:
                raise InvalidRequest("field 'cameras' is empty; leave it out (or nil) to capture every camera")
            if len(cameras) > MAX_CAMERAS:
                raise InvalidRequest(f"field 'cameras' names {len(cameras)} cameras; the limit is {MAX_CAMERAS}")
            for i, camera in enumerate(cameras):
                _check_name("camera", camera, InvalidRequest, f"field 'cameras'[{i}]: ")
            if len(set(cameras)) != len(cameras):
                dupes = sorted({c for c in cameras if cameras.count(c) > 1})
                raise InvalidRequest(f"field 'cameras' names {', '.join(map(repr, dupes))} more than once")
        _check_meta_root(self.meta, InvalidRequest)
        deadline = self.deadline_ms
        if deadline is not None:
            if type(deadline) is not int:
                raise InvalidRequest(f"field 'deadline_ms' must be an int (milliseconds) or nil, {_got(deadline)}")
            if deadline <= 0:
                raise InvalidRequest(f"field 'deadline_ms' must be a positive number of milliseconds, got {deadline}")

    def to_map(self) -> dict[str, Any]:
        """The wire map; optional fields at their defaults are left out."""
        m: dict[str, Any] = {"v": self.v, "robot": self.robot, "request_id": self.request_id}
        if self.cameras is not None:
            m["cameras"] = self.cameras
        if self.meta:
            m["meta"] = self.meta
        if self.deadline_ms is not None:
            m["deadline_ms"] = self.deadline_ms
        return m

    def encode(self) -> bytes:
        return _pack(self.to_map())

    @classmethod
    def decode(cls, data: bytes) -> Self:
        """Decode with the widest limits any rig allows.

        The daemon uses :func:`decode_capture_request` with its own limits.
        """
        return cls._decode(data, max_meta_bytes=MAX_META_BYTES, max_deadline_ms=MAX_DEADLINE_MS)

    @classmethod
    def _decode(cls, data: bytes, *, max_meta_bytes: int, max_deadline_ms: int) -> Self:
        m = _unpack_request(data)
        _check_version(m, InvalidRequest, "capture request")
        for key in m:
            if key not in _REQUEST_FIELDS:
                raise InvalidRequest(_unknown_field(key, _REQUEST_FIELDS, "capture request"))
        for key in ("robot", "request_id"):
            if key not in m:
                raise InvalidRequest(f"capture request has no field {key!r}")
        meta = m.get("meta")
        # Construction checks types and content; the limits are the rig's.
        request = cls(
            robot=m["robot"],
            request_id=m["request_id"],
            cameras=m.get("cameras"),
            meta={} if meta is None else meta,
            deadline_ms=m.get("deadline_ms"),
        )
        if request.meta:
            # Measured by re-packing: only valid content can be packed, and
            # this is the size the pair will carry.
            size = len(_pack(request.meta))
            if size > max_meta_bytes:
                raise InvalidRequest(f"field 'meta' is {size} bytes as msgpack; this rig's limit is {max_meta_bytes}")
        if request.deadline_ms is not None and request.deadline_ms > max_deadline_ms:
            raise InvalidRequest(
                f"field 'deadline_ms' is {request.deadline_ms} ms; this rig's limit is {max_deadline_ms} ms"
            )
        return request


def decode_capture_request(data: bytes, *, max_meta_bytes: int, max_deadline_ms: int) -> CaptureRequest:
    """Decode a capture request strictly, or raise :class:`InvalidRequest`.

    Every defect gets its own reason naming the field, since the reason goes
    back to a robot author who cannot see the daemon's logs: bad msgpack, not
    a map, missing or unknown ``v``, an unknown field (a typo such as
    ``deadline`` must not be silently ignored), a wrong type (a bool is not
    an int, a float is not an int), a bad name or request id, duplicate
    cameras, ``meta`` over ``max_meta_bytes`` (its msgpack size) or a
    deadline that is not positive or above ``max_deadline_ms``. Payloads
    over :data:`MAX_REQUEST_BYTES` are rejected before unpacking.
    """
    return CaptureRequest._decode(data, max_meta_bytes=max_meta_bytes, max_deadline_ms=max_deadline_ms)


# --------------------------------------------------------------------------
# Replies (daemon -> robot).


def _check_timings(timings: object, err: type[LuvdError]) -> None:
    if type(timings) is not dict:
        raise err(f"field 'timings' must be a map, {_got(timings)}")
    for key in TIMING_KEYS:
        if key not in timings:
            raise err(f"field 'timings' has no {key!r}")
        if not isinstance(timings[key], _NUMBER) or isinstance(timings[key], bool):
            raise err(f"field 'timings.{key}' must be a float (ms), {_got(timings[key])}")


@dataclass(frozen=True, slots=True, kw_only=True)
class CaptureReply:
    """The pair was captured, verified and published at ``key``.

    ``timings`` (milliseconds): ``queued_ms`` from arrival to the start of the
    cycle, ``std_ms`` and ``uv_ms`` for each lighting phase, ``cycle_ms`` for
    the whole light cycle and ``total_ms`` from arrival to reply.
    ``coalesced`` counts the requests that shared the cycle, this one included.
    """

    ok: ClassVar[bool] = True

    request_id: str
    robot: str
    pair_id: str
    seq: int
    key: str
    cameras: list[str]
    timings: dict[str, float]
    attempts: int = 1
    coalesced: int = 1
    v: int = PROTOCOL_VERSION

    def __post_init__(self) -> None:
        err = ProtocolError
        if self.v != PROTOCOL_VERSION:
            raise err(f"unsupported protocol version v={self.v!r}")
        _check_request_id(self.request_id, err)
        _check_name("robot", self.robot, err, "field 'robot': ")
        _check_pair_id(self.pair_id)
        _check_seq(self.seq, err, "field 'seq'")
        match = _PAIR_KEY_RE.fullmatch(self.key) if type(self.key) is str else None
        if match is None or match.group(1) != self.robot or int(match.group(2)) != self.seq:
            raise err(f"field 'key' {_show(self.key)} is not the pair key of robot {self.robot!r}, seq {self.seq}")
        if type(self.cameras) is not list or not self.cameras:
            raise err("field 'cameras' must be a non-empty array of camera names")
        for i, camera in enumerate(self.cameras):
            _check_name("camera", camera, err, f"field 'cameras'[{i}]: ")
        _check_timings(self.timings, err)
        if type(self.attempts) is not int or self.attempts < 1:
            raise err(f"field 'attempts' must be an int >= 1, {_got(self.attempts)}")
        if type(self.coalesced) is not int or self.coalesced < 1:
            raise err(f"field 'coalesced' must be an int >= 1, {_got(self.coalesced)}")

    def to_map(self) -> dict[str, Any]:
        return {
            "v": self.v,
            "ok": True,
            "request_id": self.request_id,
            "robot": self.robot,
            "pair_id": self.pair_id,
            "seq": self.seq,
            "key": self.key,
            "cameras": self.cameras,
            "timings": {key: float(value) for key, value in self.timings.items()},
            "attempts": self.attempts,
            "coalesced": self.coalesced,
        }

    def encode(self) -> bytes:
        return _pack(self.to_map())

    @classmethod
    def decode(cls, data: bytes) -> Self:
        reply = decode_reply(data)
        if not isinstance(reply, cls):
            raise ProtocolError(f"expected a success reply, got an error reply: {reply}")
        return reply

    @classmethod
    def _from_fields(cls, f: _Fields) -> Self:
        timings = f.sub("timings")
        return cls(
            request_id=f.string("request_id"),
            robot=f.string("robot"),
            pair_id=f.string("pair_id"),
            seq=f.integer("seq"),
            key=f.string("key"),
            cameras=_str_list(f.array("cameras"), f.path("cameras")),
            timings={key: timings.number(key) for key in TIMING_KEYS},
            attempts=f.integer("attempts"),
            coalesced=f.integer("coalesced"),
        )


@dataclass(frozen=True, slots=True, kw_only=True)
class ErrorReply:
    """A capture failed; ``code`` is stable, ``message`` is for humans.

    ``request_id`` is ``None`` when the request could not be decoded far
    enough to know it.
    """

    ok: ClassVar[bool] = False

    request_id: str | None
    code: str
    message: str
    v: int = PROTOCOL_VERSION

    def __post_init__(self) -> None:
        err = ProtocolError
        if self.v != PROTOCOL_VERSION:
            raise err(f"unsupported protocol version v={self.v!r}")
        if self.request_id is not None:
            _check_request_id(self.request_id, err)
        if self.code not in WIRE_CODES:
            raise err(f"field 'code' {_show(self.code)} is not an error code of protocol v1")
        if type(self.message) is not str:
            raise err(f"field 'message' must be a str, {_got(self.message)}")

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
        if request_id is not None and (type(request_id) is not str or _REQUEST_ID_RE.fullmatch(request_id) is None):
            request_id = None
        return cls(request_id=request_id, code=exc.code, message=str(exc) or type(exc).__name__)

    def to_exception(self) -> CaptureError:
        """The exception the daemon raised, rebuilt on the client side."""
        return ERROR_CLASSES[self.code](self.message)

    def to_map(self) -> dict[str, Any]:
        return {"v": self.v, "ok": False, "request_id": self.request_id, "code": self.code, "message": self.message}

    def encode(self) -> bytes:
        return _pack(self.to_map())

    @classmethod
    def decode(cls, data: bytes) -> Self:
        reply = decode_reply(data)
        if not isinstance(reply, cls):
            raise ProtocolError("expected an error reply, got a success reply")
        return reply

    @classmethod
    def _from_fields(cls, f: _Fields) -> Self:
        request_id = f.get("request_id", optional=True)
        if request_id is not None:
            _want_str(request_id, f.path("request_id"))
        return cls(request_id=request_id, code=f.string("code"), message=f.string("message"))


def decode_reply(data: bytes) -> CaptureReply | ErrorReply:
    """Decode the daemon's answer to a capture request (dispatch on ``ok``).

    Unknown fields are ignored; a missing or wrong-typed known field, or an
    unknown ``v``, raises :class:`ProtocolError`.
    """
    f = _open_message(data, "reply", "reply")
    if f.flag("ok"):
        return CaptureReply._from_fields(f)
    return ErrorReply._from_fields(f)


# --------------------------------------------------------------------------
# Images.


@dataclass(frozen=True, slots=True)
class EncodedImage:
    """A PNG image kept as it came off the wire, its header checked, its pixels not.

    For subscribers that only move images: the storage writer writes the
    bytes as they are, and decompressing six 720p PNGs would cost it more
    than writing them. :meth:`PairMessage.decode` yields these only when
    asked (``pixels=False``); everything else sees arrays.
    """

    data: bytes
    shape: tuple[int, ...]
    dtype: str  # "uint8" or "uint16"

    def decode(self) -> np.ndarray:
        return _png_pixels(self.data, self.shape, self.dtype, "image")


#: An image in a shot: an array, or (decoded with ``pixels=False``) a PNG not yet decompressed.
Image = np.ndarray | EncodedImage


def _check_array(array: object, err: type[LuvdError], what: str = "image", *, encoded: bool = False) -> None:
    """``encoded``: an :class:`EncodedImage` passes too (its header was checked when it was decoded)."""
    if encoded and isinstance(array, EncodedImage):
        return
    if not isinstance(array, np.ndarray):
        raise err(f"{what} must be a numpy array, got {type(array).__name__}")
    if array.dtype.kind != "u" or array.dtype.itemsize not in (1, 2):
        raise err(f"{what} must be uint8 or uint16, got {array.dtype}")
    if array.ndim not in (2, 3) or (array.ndim == 3 and array.shape[2] not in _CHANNELS):
        raise err(f"{what} must be H x W or H x W x C with C in {_CHANNELS}, got shape {array.shape}")
    if min(array.shape[:2]) < 1 or max(array.shape[:2]) > MAX_IMAGE_SIDE:
        raise err(f"{what} sides must be 1 to {MAX_IMAGE_SIDE} pixels, got shape {array.shape}")


def encode_image(array: Image, enc: str) -> dict[str, Any]:
    """The wire map of one image: ``{enc, shape, dtype, data}``.

    ``raw`` is the C-order samples, little-endian (what shared memory moves
    fastest); ``png`` is lossless and smaller across hosts. There is no JPEG:
    its hue shifts and chroma subsampling damage thin UV masks. PNG uses
    OpenCV's default parameters, its fastest setting. Colour images are BGR
    (OpenCV order) in ``raw``; a PNG file stores them as RGB, as PNG does.

    An unknown ``enc`` is a caller's bug (``ValueError``); an array the wire
    cannot carry (dtype, shape, channels) is a :class:`ProtocolError`. An
    :class:`EncodedImage` goes out as the PNG it is, or decompressed for ``raw``.
    """
    if enc not in IMAGE_ENCODINGS:
        raise ValueError(
            f"image encoding must be one of {IMAGE_ENCODINGS}, got {enc!r} (JPEG is never used: it is lossy)"
        )
    if isinstance(array, EncodedImage):
        if enc == "png":
            return {"enc": enc, "shape": list(array.shape), "dtype": array.dtype, "data": array.data}
        array = array.decode()
    _check_array(array, ProtocolError)
    name = "uint8" if array.dtype.itemsize == 1 else "uint16"
    if enc == "raw":
        data = np.ascontiguousarray(array, dtype=_DTYPES[name]).tobytes()
    else:
        ok, buf = cv2.imencode(".png", np.ascontiguousarray(array))
        if not ok:
            raise ProtocolError(f"OpenCV could not PNG-encode an image of shape {array.shape}")
        data = buf.tobytes()
    return {"enc": enc, "shape": list(array.shape), "dtype": name, "data": data}


def decode_image(obj: dict[str, Any]) -> np.ndarray:
    """The array in one wire image map, checked against its declared shape.

    A ``raw`` image is a read-only view of the message bytes (no copy); copy
    it before writing to it. A PNG header is checked against ``shape``
    before it is decompressed.
    """
    image = _decode_image(obj, "image")
    assert isinstance(image, np.ndarray)
    return image


def _decode_image(obj: object, where: str, *, pixels: bool = True) -> Image:
    """One wire image; with ``pixels=False`` a PNG stays an :class:`EncodedImage`."""
    f = _Fields(obj, where)
    enc = f.string("enc")
    if enc not in IMAGE_ENCODINGS:
        raise ProtocolError(f"field {f.path('enc')!r} must be one of {IMAGE_ENCODINGS}, got {_show(enc)}")
    dtype_name = f.string("dtype")
    if dtype_name not in _DTYPES:
        raise ProtocolError(f"field {f.path('dtype')!r} must be one of {IMAGE_DTYPES}, got {_show(dtype_name)}")
    dtype = _DTYPES[dtype_name]
    shape_list = f.array("shape")
    shape = tuple(_want_int(n, f"{f.path('shape')}[{i}]") for i, n in enumerate(shape_list))
    if (
        len(shape) not in (2, 3)
        or (len(shape) == 3 and shape[2] not in _CHANNELS)
        or not all(1 <= side <= MAX_IMAGE_SIDE for side in shape[:2])
    ):
        raise ProtocolError(
            f"field {f.path('shape')!r} must be [h, w] or [h, w, c] with sides 1 to {MAX_IMAGE_SIDE}"
            f" and c in {_CHANNELS}, got {_show(shape_list)}"
        )
    nbytes = math.prod(shape) * dtype.itemsize
    if nbytes > MAX_IMAGE_BYTES:
        raise ProtocolError(f"{where} would be {nbytes} bytes decoded; the limit is {MAX_IMAGE_BYTES}")
    data = f.get("data")
    if type(data) is not bytes:
        raise ProtocolError(f"field {f.path('data')!r} must be bin, {_got(data)}")
    if enc == "raw":
        if len(data) != nbytes:
            raise ProtocolError(
                f"{where}: raw data is {len(data)} bytes but shape {list(shape)} of {dtype_name} needs {nbytes}"
            )
        return np.frombuffer(data, dtype=dtype).reshape(shape)
    if len(data) < 24 or not data.startswith(_PNG_SIGNATURE) or data[12:16] != b"IHDR":
        raise ProtocolError(f"{where}: data is not a PNG file")
    width = int.from_bytes(data[16:20], "big")
    height = int.from_bytes(data[20:24], "big")
    if (height, width) != shape[:2]:
        raise ProtocolError(f"{where}: PNG is {height} x {width} but shape says {list(shape)}")
    if not pixels:
        _check_png_file(data, shape, dtype_name, where)
        return EncodedImage(data, shape, dtype_name)
    return _png_pixels(data, shape, dtype_name, where)


#: PNG colour type for each channel count we carry (grey, RGB, RGBA).
_PNG_COLOUR_TYPES: Final = {1: 0, 3: 2, 4: 6}
#: Every PNG file ends with this chunk: length 0, type IEND, and its (fixed) CRC.
_PNG_IEND: Final = b"\x00\x00\x00\x00IEND\xaeB`\x82"


def _check_png_file(data: bytes, shape: tuple[int, ...], dtype_name: str, where: str) -> None:
    """In constant time: the header is intact and matches ``shape`` and ``dtype``, and the file is whole.

    A storage writer takes 200 MB a second of PNG this way when it catches
    up, so nothing here reads the image data: a message is checked whole
    by its transport (TCP, TLS or local shared memory), a truncated PNG
    lacks its end chunk, and what the writer stores gets a digest in the
    dataset index, against which ``luvd dataset info`` checks it later.
    """
    depth, colour = data[24], data[25]
    channels = shape[2] if len(shape) == 3 else 1
    want_depth = 8 if dtype_name == "uint8" else 16
    if depth != want_depth or colour != _PNG_COLOUR_TYPES.get(channels):
        raise ProtocolError(
            f"{where}: PNG has bit depth {depth} and colour type {colour}, but the message says {list(shape)} {dtype_name}"
        )
    if len(data) < 33 + len(_PNG_IEND) or zlib.crc32(data[12:29]) != int.from_bytes(data[29:33], "big"):
        raise ProtocolError(f"{where}: PNG header fails its CRC")
    if not data.endswith(_PNG_IEND):
        raise ProtocolError(f"{where}: PNG data is truncated (it does not end with an IEND chunk)")


def _png_pixels(data: bytes, shape: tuple[int, ...], dtype_name: str, where: str) -> np.ndarray:
    dtype = _DTYPES[dtype_name]
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ProtocolError(f"{where}: PNG data could not be decoded")
    if image.ndim == 2 and len(shape) == 3 and shape[2] == 1:
        image = image.reshape(shape)
    if image.shape != shape or image.dtype != dtype:
        raise ProtocolError(
            f"{where}: PNG decodes to shape {list(image.shape)} {image.dtype}, but the message says {list(shape)} {dtype_name}"
        )
    return image


# --------------------------------------------------------------------------
# Pair (daemon -> subscribers).


def _check_pair_header(m: Any) -> None:
    """The fields a pair and everything about a pair carry: version, id, seq, rig, robot."""
    err = ProtocolError
    if m.v != PROTOCOL_VERSION:
        raise err(f"unsupported protocol version v={m.v!r}")
    _check_pair_id(m.pair_id)
    _check_seq(m.seq, err, "field 'seq'")
    _check_name("rig", m.rig, err, "field 'rig': ")
    _check_name("robot", m.robot, err, "field 'robot': ")


def _check_pair_id(value: object) -> None:
    if type(value) is not str or _PAIR_ID_RE.fullmatch(value) is None:
        raise ProtocolError(f"field 'pair_id' must be 32 lowercase hex digits, {_got(value)}")


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class CameraShot:
    """One camera's part of a pair.

    Times are unix seconds at the start of each exposure; exposure and gain
    are in the camera driver's own units. ``uv`` holds one image per UV
    exposure, in the order of ``uv_exposures`` and ``t_uv``. ``verify``
    records what the sequencer measured: ``white_ratio`` and ``uv_ratio``
    (brightness per unit exposure x gain relative to calibration) and
    ``motion`` (the fraction of the image that changed during the capture).

    A shot is an immutable snapshot: its wire form is computed once per
    encoding and reused, because the robots of a coalesced cycle get pairs
    built from the same shots, and PNG compression is the costly part.
    Equality is identity (arrays have no single truth value).
    """

    std: Image
    t_std: float
    std_exposure: float
    std_gain: float
    uv: list[Image]
    uv_exposures: list[float]
    uv_gain: float
    t_uv: list[float]
    verify: dict[str, float]
    white_balance_k: int | None = None
    uv_fused: Image | None = None
    _wire: dict[str, dict[str, Any]] = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        err = ProtocolError
        _check_array(self.std, err, "std image", encoded=True)
        if type(self.uv) is not list or not self.uv:
            raise err("field 'uv' must be a non-empty list of images")
        for i, image in enumerate(self.uv):
            _check_array(image, err, f"uv image {i}", encoded=True)
        if len(self.uv_exposures) != len(self.uv) or len(self.t_uv) != len(self.uv):
            raise err(
                f"fields 'uv', 'uv_exposures' and 't_uv' must have one entry per UV exposure,"
                f" got {len(self.uv)}, {len(self.uv_exposures)} and {len(self.t_uv)}"
            )
        if self.uv_fused is not None:
            _check_array(self.uv_fused, err, "fused uv image", encoded=True)
        for key in VERIFY_KEYS:
            if key not in self.verify:
                raise err(f"field 'verify' has no {key!r}")
        if self.white_balance_k is not None and (type(self.white_balance_k) is not int or self.white_balance_k <= 0):
            raise err(f"field 'white_balance_k' must be a positive int or nil, {_got(self.white_balance_k)}")

    def to_map(self, enc: str) -> dict[str, Any]:
        cached = self._wire.get(enc)
        if cached is None:
            cached = self._wire[enc] = self._build_map(enc)
        return cached

    def _build_map(self, enc: str) -> dict[str, Any]:
        return {
            "std": encode_image(self.std, enc),
            "t_std": float(self.t_std),
            "std_exposure": float(self.std_exposure),
            "std_gain": float(self.std_gain),
            "uv": [encode_image(image, enc) for image in self.uv],
            "uv_exposures": [float(x) for x in self.uv_exposures],
            "uv_gain": float(self.uv_gain),
            "t_uv": [float(x) for x in self.t_uv],
            "white_balance_k": self.white_balance_k,
            "uv_fused": None if self.uv_fused is None else encode_image(self.uv_fused, enc),
            "verify": {key: float(self.verify[key]) for key in VERIFY_KEYS},
        }

    @classmethod
    def _from_fields(cls, f: _Fields, *, pixels: bool = True) -> Self:
        verify = f.sub("verify")
        fused = f.get("uv_fused", optional=True)
        return cls(
            std=_decode_image(f.get("std"), f.path("std"), pixels=pixels),
            t_std=f.number("t_std"),
            std_exposure=f.number("std_exposure"),
            std_gain=f.number("std_gain"),
            uv=[_decode_image(image, f"{f.path('uv')}[{i}]", pixels=pixels) for i, image in enumerate(f.array("uv"))],
            uv_exposures=_float_list(f.array("uv_exposures"), f.path("uv_exposures")),
            uv_gain=f.number("uv_gain"),
            t_uv=_float_list(f.array("t_uv"), f.path("t_uv")),
            verify={key: verify.number(key) for key in VERIFY_KEYS},
            white_balance_k=f.opt_integer("white_balance_k"),
            uv_fused=None if fused is None else _decode_image(fused, f.path("uv_fused"), pixels=pixels),
        )


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class PairMessage:
    """One verified capture: every camera's std and UV images, one message.

    Published at :func:`pair_key` ``(rig, robot, seq)``. ``meta`` is the
    request's, unchanged. ``coalesced_with`` lists the other robots whose
    requests shared this light cycle. ``lights`` maps each plug name to
    ``{"role": "uv" | "white"}``. Equality is identity, as for shots.
    """

    pair_id: str
    seq: int
    rig: str
    robot: str
    request_id: str
    t_request: float
    t_published: float
    lights: dict[str, dict[str, str]]
    cameras: dict[str, CameraShot]
    meta: dict[str, Any] = field(default_factory=dict)
    coalesced_with: list[str] = field(default_factory=list)
    v: int = PROTOCOL_VERSION

    def __post_init__(self) -> None:
        err = ProtocolError
        _check_pair_header(self)
        _check_request_id(self.request_id, err)
        _check_meta_root(self.meta, err)
        for i, robot in enumerate(self.coalesced_with):
            _check_name("robot", robot, err, f"field 'coalesced_with'[{i}]: ")
        for name, light in self.lights.items():
            _check_name("light", name, err, "field 'lights': ")
            if light.get("role") not in LIGHT_ROLES:
                raise err(f"field 'lights.{name}.role' must be one of {LIGHT_ROLES}, got {_show(light.get('role'))}")
        if not self.cameras:
            raise err("field 'cameras' must hold at least one camera")
        for name in self.cameras:
            _check_name("camera", name, err, "field 'cameras': ")

    @property
    def key(self) -> str:
        return pair_key(self.rig, self.robot, self.seq)

    def to_map(self, enc: str = "raw") -> dict[str, Any]:
        return {
            "v": self.v,
            "pair_id": self.pair_id,
            "seq": self.seq,
            "rig": self.rig,
            "robot": self.robot,
            "request_id": self.request_id,
            "meta": self.meta,
            "t_request": float(self.t_request),
            "t_published": float(self.t_published),
            "coalesced_with": self.coalesced_with,
            "lights": {name: {"role": light["role"]} for name, light in self.lights.items()},
            "cameras": {name: shot.to_map(enc) for name, shot in self.cameras.items()},
        }

    def encode(self, enc: str = "raw") -> bytes:
        """``enc`` is the rig's ``publish.encoding``: ``raw`` or ``png``."""
        return _pack(self.to_map(enc))

    @classmethod
    def decode(cls, data: bytes, *, pixels: bool = True) -> Self:
        """Validate and build a pair; ``pixels=False`` leaves PNG images compressed (see :class:`EncodedImage`)."""
        f = _open_message(data, "pair", "pair")
        lights = f.mapping("lights")
        cameras = f.mapping("cameras")
        _check_names_map(lights, "light", f.path("lights"))
        _check_names_map(cameras, "camera", f.path("cameras"))
        meta = f.get("meta", optional=True)
        coalesced = f.get("coalesced_with", optional=True)
        return cls(
            pair_id=f.string("pair_id"),
            seq=f.integer("seq"),
            rig=f.string("rig"),
            robot=f.string("robot"),
            request_id=f.string("request_id"),
            t_request=f.number("t_request"),
            t_published=f.number("t_published"),
            lights={
                name: {"role": _Fields(light, f"pair.lights.{name}").string("role")} for name, light in lights.items()
            },
            cameras={
                name: CameraShot._from_fields(_Fields(shot, f"pair.cameras.{name}"), pixels=pixels)
                for name, shot in cameras.items()
            },
            meta={} if meta is None else meta,
            coalesced_with=[] if coalesced is None else _str_list(f.array("coalesced_with"), f.path("coalesced_with")),
        )


# --------------------------------------------------------------------------
# Live frame (daemon -> viewers, inference).


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class LiveFrame:
    """A white-lit frame from the idle stream; never a UV frame.

    ``seq`` counts this camera's live frames; ``t`` is the exposure start in
    unix seconds; exposure and gain are in the driver's units.
    """

    rig: str
    camera: str
    seq: int
    t: float
    exposure: float
    gain: float
    image: np.ndarray
    lighting: str = "white"
    v: int = PROTOCOL_VERSION

    def __post_init__(self) -> None:
        err = ProtocolError
        if self.v != PROTOCOL_VERSION:
            raise err(f"unsupported protocol version v={self.v!r}")
        _check_name("rig", self.rig, err, "field 'rig': ")
        _check_name("camera", self.camera, err, "field 'camera': ")
        _check_seq(self.seq, err, "field 'seq'")
        if self.lighting != "white":
            raise err(
                f"field 'lighting' must be 'white' (the live stream never carries UV), got {_show(self.lighting)}"
            )
        _check_array(self.image, err)

    @property
    def key(self) -> str:
        return live_key(self.rig, self.camera)

    def to_map(self, enc: str = "raw") -> dict[str, Any]:
        return {
            "v": self.v,
            "rig": self.rig,
            "camera": self.camera,
            "seq": self.seq,
            "t": float(self.t),
            "lighting": self.lighting,
            "exposure": float(self.exposure),
            "gain": float(self.gain),
            "image": encode_image(self.image, enc),
        }

    def encode(self, enc: str = "raw") -> bytes:
        return _pack(self.to_map(enc))

    @classmethod
    def decode(cls, data: bytes) -> Self:
        f = _open_message(data, "live frame", "live")
        return cls(
            rig=f.string("rig"),
            camera=f.string("camera"),
            seq=f.integer("seq"),
            t=f.number("t"),
            lighting=f.string("lighting"),
            exposure=f.number("exposure"),
            gain=f.number("gain"),
            image=_decode_image(f.get("image"), f.path("image")),
        )


# --------------------------------------------------------------------------
# Status (daemon -> anyone).


@dataclass(frozen=True, slots=True, kw_only=True)
class QueueStatus:
    """Requests waiting, in total and per robot."""

    length: int
    per_robot: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True, slots=True, kw_only=True)
class LightStatus:
    """One plug. ``on`` and ``deadman`` are ``None`` when unknown (unreachable
    plug, or a plug without a countdown rule for ``deadman``)."""

    role: str
    on: bool | None
    reachable: bool
    deadman: bool | None = None


@dataclass(frozen=True, slots=True, kw_only=True)
class CameraStatus:
    """One camera; ``warnings`` are what its driver could not set."""

    ok: bool
    warnings: list[str] = field(default_factory=list)


@dataclass(frozen=True, slots=True, kw_only=True)
class RetentionStatus:
    """The daemon's retention window: the newest pairs it keeps for late subscribers.

    ``pairs`` and ``bytes`` are held now, within ``limit_pairs`` and
    ``limit_bytes``; ``first_seq`` is the oldest pair held and ``last_seq``
    the newest published (``None`` before the first). Every pair of this
    daemon run has ``seq >= seq_start``, so a storage writer can tell which
    of its pairs belong to this run and which missing ones it can still
    fetch. ``evicted`` pairs have left the window since start.
    """

    pairs: int
    bytes: int
    limit_pairs: int
    limit_bytes: int
    seq_start: int
    first_seq: int | None = None
    last_seq: int | None = None
    evicted: int = 0

    def to_map(self) -> dict[str, Any]:
        return {
            "pairs": self.pairs,
            "bytes": self.bytes,
            "limit_pairs": self.limit_pairs,
            "limit_bytes": self.limit_bytes,
            "seq_start": self.seq_start,
            "first_seq": self.first_seq,
            "last_seq": self.last_seq,
            "evicted": self.evicted,
        }

    @classmethod
    def _from_fields(cls, f: _Fields) -> Self:
        return cls(
            pairs=f.integer("pairs"),
            bytes=f.integer("bytes"),
            limit_pairs=f.integer("limit_pairs"),
            limit_bytes=f.integer("limit_bytes"),
            seq_start=f.integer("seq_start"),
            first_seq=f.opt_integer("first_seq"),
            last_seq=f.opt_integer("last_seq"),
            evicted=f.opt_integer("evicted") or 0,
        )


@dataclass(frozen=True, slots=True, kw_only=True)
class Status:
    """The daemon's periodic report, published at :func:`status_key`.

    ``errors`` counts error replies by code since start; ``last_cycle_ms`` is
    ``None`` until the first cycle; ``retention`` is ``None`` from daemons
    that predate it.
    """

    rig: str
    version: str
    state: str
    t: float
    uptime_s: float
    queue: QueueStatus
    lights: dict[str, LightStatus]
    cameras: dict[str, CameraStatus]
    uv_on: bool
    pairs_published: int
    errors: dict[str, int] = field(default_factory=dict)
    last_cycle_ms: float | None = None
    light_changes: int = 0
    retention: RetentionStatus | None = None
    pairs_per_robot: dict[str, int] = field(default_factory=dict)
    verification_failures: dict[str, int] = field(default_factory=dict)
    v: int = PROTOCOL_VERSION

    def __post_init__(self) -> None:
        err = ProtocolError
        if self.v != PROTOCOL_VERSION:
            raise err(f"unsupported protocol version v={self.v!r}")
        _check_name("rig", self.rig, err, "field 'rig': ")
        for robot in self.pairs_per_robot:
            _check_name("robot", robot, err, "field 'pairs_per_robot': ")
        if self.state not in STATUS_STATES:
            raise err(f"field 'state' must be one of {STATUS_STATES}, got {_show(self.state)}")
        for robot in self.queue.per_robot:
            _check_name("robot", robot, err, "field 'queue.per_robot': ")
        for name, light in self.lights.items():
            _check_name("light", name, err, "field 'lights': ")
            if light.role not in LIGHT_ROLES:
                raise err(f"field 'lights.{name}.role' must be one of {LIGHT_ROLES}, got {_show(light.role)}")
        for name in self.cameras:
            _check_name("camera", name, err, "field 'cameras': ")

    def to_map(self) -> dict[str, Any]:
        return {
            "v": self.v,
            "rig": self.rig,
            "version": self.version,
            "state": self.state,
            "t": float(self.t),
            "uptime_s": float(self.uptime_s),
            "queue": {"length": self.queue.length, "per_robot": self.queue.per_robot},
            "lights": {
                name: {"role": s.role, "on": s.on, "reachable": s.reachable, "deadman": s.deadman}
                for name, s in self.lights.items()
            },
            "cameras": {name: {"ok": s.ok, "warnings": s.warnings} for name, s in self.cameras.items()},
            "uv_on": self.uv_on,
            "pairs_published": self.pairs_published,
            "errors": self.errors,
            "last_cycle_ms": None if self.last_cycle_ms is None else float(self.last_cycle_ms),
            "light_changes": self.light_changes,
            "retention": None if self.retention is None else self.retention.to_map(),
            "pairs_per_robot": self.pairs_per_robot,
            "verification_failures": self.verification_failures,
        }

    def encode(self) -> bytes:
        return _pack(self.to_map())

    @classmethod
    def decode(cls, data: bytes) -> Self:
        f = _open_message(data, "status", "status")
        queue = f.sub("queue")
        per_robot = queue.mapping("per_robot")
        lights = f.mapping("lights")
        cameras = f.mapping("cameras")
        errors = f.mapping("errors")
        # Optional: daemons before them sent neither.
        per_robot_pairs = f.mapping("pairs_per_robot") if f.get("pairs_per_robot", optional=True) is not None else {}
        failures = (
            f.mapping("verification_failures") if f.get("verification_failures", optional=True) is not None else {}
        )
        for mapping, path in (
            (per_robot, queue.path("per_robot")),
            (lights, f.path("lights")),
            (cameras, f.path("cameras")),
            (errors, f.path("errors")),
            (per_robot_pairs, f.path("pairs_per_robot")),
            (failures, f.path("verification_failures")),
        ):
            for key in mapping:
                _want_str(key, f"{path} key")
        light_fields = {name: _Fields(light, f"status.lights.{name}") for name, light in lights.items()}
        camera_fields = {name: _Fields(cam, f"status.cameras.{name}") for name, cam in cameras.items()}
        return cls(
            rig=f.string("rig"),
            version=f.string("version"),
            state=f.string("state"),
            t=f.number("t"),
            uptime_s=f.number("uptime_s"),
            queue=QueueStatus(
                length=queue.integer("length"),
                per_robot={robot: _want_int(n, f"status.queue.per_robot.{robot}") for robot, n in per_robot.items()},
            ),
            lights={
                name: LightStatus(
                    role=lf.string("role"),
                    on=lf.opt_flag("on"),
                    reachable=lf.flag("reachable"),
                    deadman=lf.opt_flag("deadman"),
                )
                for name, lf in light_fields.items()
            },
            cameras={
                name: CameraStatus(ok=cf.flag("ok"), warnings=_str_list(cf.array("warnings"), cf.path("warnings")))
                for name, cf in camera_fields.items()
            },
            uv_on=f.flag("uv_on"),
            pairs_published=f.integer("pairs_published"),
            errors={code: _want_int(n, f"status.errors.{code}") for code, n in errors.items()},
            last_cycle_ms=f.opt_number("last_cycle_ms"),
            light_changes=f.opt_integer("light_changes") or 0,
            retention=None
            if f.get("retention", optional=True) is None
            else RetentionStatus._from_fields(f.sub("retention")),
            pairs_per_robot={r: _want_int(n, f"status.pairs_per_robot.{r}") for r, n in per_robot_pairs.items()},
            verification_failures={c: _want_int(n, f"status.verification_failures.{c}") for c, n in failures.items()},
        )


# --------------------------------------------------------------------------
# Labels (labeller workers -> storage, viewers).

#: What one labelled class is: a segmentation mask, or keypoints at the
#: centroids of its blobs (with the mask of those blobs).
LABEL_KINDS: Final = ("mask", "keypoints")
#: How a pair's UV exposures were fused into the image the thresholds saw.
HDR_METHODS: Final = ("best", "mertens", "first")
#: The worker kind of labellers, in their token and status keys.
LABELLER_KIND: Final = "labeller"
LABELLER_STATES: Final = ("running", "behind", "stopping")
#: Why a labeller let a pair go unlabelled; counted in ``dropped``.
DROP_REASONS: Final = ("behind", "overflow", "stopping")


def _check_png_header(data: object, shape: tuple[int, int], err: type[LuvdError], where: str) -> bytes:
    """A PNG file of ``shape``, judged by its header alone (no decompression).

    Receivers that only route or store labels never pay for inflating masks.
    """
    if type(data) is not bytes:
        raise err(f"{where} must be bin (a PNG file), {_got(data)}")
    if len(data) < 24 or not data.startswith(_PNG_SIGNATURE) or data[12:16] != b"IHDR":
        raise err(f"{where} is not a PNG file")
    width = int.from_bytes(data[16:20], "big")
    height = int.from_bytes(data[20:24], "big")
    if (height, width) != shape:
        raise err(f"{where}: PNG is {height} x {width} but the label is {shape[0]} x {shape[1]}")
    if data[24] != 8 or data[25] != 0:
        raise err(f"{where}: a mask is an 8-bit greyscale PNG (bit depth {data[24]}, colour type {data[25]})")
    return data


def _check_shape2(shape: object, err: type[LuvdError], where: str) -> tuple[int, int]:
    if (
        type(shape) is not tuple
        or len(shape) != 2
        or not all(type(n) is int and 1 <= n <= MAX_IMAGE_SIDE for n in shape)
    ):
        raise err(f"{where} must be [h, w] with sides 1 to {MAX_IMAGE_SIDE}, got {_show(shape)}")
    return shape  # type: ignore[return-value]


def _finite(value: object, err: type[LuvdError], where: str, lo: float = 0.0, hi: float = math.inf) -> None:
    if not isinstance(value, _NUMBER) or isinstance(value, bool) or not math.isfinite(value) or not lo <= value <= hi:
        bounds = f"between {lo} and {hi}" if math.isfinite(hi) else f"at least {lo}"
        raise err(f"{where} must be a finite float {bounds}, {_got(value)}")


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class ClassLabels:
    """One class's labels on one camera's image.

    ``mask_png`` is the mask as an 8-bit greyscale PNG (0 or 255 per pixel,
    the image's ``shape``): lossless, and a storage writer can save it as it
    came. :meth:`mask` decompresses it. ``bbox`` is ``(x, y, w, h)`` of the
    mask, ``None`` exactly when ``area`` is 0. ``keypoints`` are ``(x, y)``
    blob centroids in pixels, for ``kind == "keypoints"`` only. ``contrast``
    is the mean V inside the mask over the mean V outside it (1 means the
    paint does not stand out); ``saturated`` the fraction of mask pixels with
    a clipped channel; ``count_ok`` whether the expected number of keypoints
    was found (``None`` when the class expects no count).
    """

    kind: str
    shape: tuple[int, int]
    mask_png: bytes
    area: int
    bbox: tuple[int, int, int, int] | None
    keypoints: tuple[tuple[float, float], ...] = ()
    contrast: float = 1.0
    saturated: float = 0.0
    count_ok: bool | None = None

    def __post_init__(self) -> None:
        err = ProtocolError
        if self.kind not in LABEL_KINDS:
            raise err(f"field 'kind' must be one of {LABEL_KINDS}, got {_show(self.kind)}")
        h, w = _check_shape2(self.shape, err, "field 'shape'")
        _check_png_header(self.mask_png, self.shape, err, "field 'mask'")
        if type(self.area) is not int or not 0 <= self.area <= h * w:
            raise err(f"field 'area' must be an int from 0 to {h * w} (pixels), {_got(self.area)}")
        if self.bbox is None:
            if self.area:
                raise err(f"field 'bbox' is nil but 'area' is {self.area}: a non-empty mask has a box")
        else:
            box = self.bbox
            if type(box) is not tuple or len(box) != 4 or not all(type(n) is int for n in box):
                raise err(f"field 'bbox' must be [x, y, w, h] (4 ints) or nil, {_got(box)}")
            x, y, bw, bh = box
            if not (0 <= x and 0 <= y and bw >= 1 and bh >= 1 and x + bw <= w and y + bh <= h):
                raise err(f"field 'bbox' {list(box)} does not lie within the {w} x {h} image")
            if not self.area:
                raise err("field 'bbox' must be nil when 'area' is 0")
        if type(self.keypoints) is not tuple:
            raise err(f"field 'keypoints' must be an array of [x, y], {_got(self.keypoints)}")
        if self.keypoints and self.kind != "keypoints":
            raise err(f"field 'keypoints' must be empty for a class of kind {self.kind!r}")
        for i, point in enumerate(self.keypoints):
            if type(point) is not tuple or len(point) != 2:
                raise err(f"field 'keypoints'[{i}] must be [x, y], {_got(point)}")
            _finite(point[0], err, f"field 'keypoints'[{i}] x", 0.0, float(w))
            _finite(point[1], err, f"field 'keypoints'[{i}] y", 0.0, float(h))
        _finite(self.contrast, err, "field 'contrast'")
        _finite(self.saturated, err, "field 'saturated'", 0.0, 1.0)
        if self.count_ok is not None and type(self.count_ok) is not bool:
            raise err(f"field 'count_ok' must be a bool or nil, {_got(self.count_ok)}")

    @classmethod
    def from_mask(cls, mask: np.ndarray, **fields: Any) -> Self:
        """Build from a 0/255 ``uint8`` mask, PNG-encoding it (OpenCV defaults)."""
        if not isinstance(mask, np.ndarray) or mask.dtype != np.uint8 or mask.ndim != 2:
            raise ProtocolError(f"a mask must be a 2-D uint8 array, got {getattr(mask, 'shape', type(mask).__name__)}")
        ok, buf = cv2.imencode(".png", np.ascontiguousarray(mask))
        if not ok:
            raise ProtocolError(f"OpenCV could not PNG-encode a mask of shape {mask.shape}")
        return cls(shape=(int(mask.shape[0]), int(mask.shape[1])), mask_png=buf.tobytes(), **fields)

    def mask(self) -> np.ndarray:
        """The mask, decompressed and checked: ``uint8``, ``shape``, only 0 and 255."""
        image = cv2.imdecode(np.frombuffer(self.mask_png, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        if image is None or image.shape != self.shape or image.dtype != np.uint8:
            raise ProtocolError(f"the mask PNG does not decode to a {self.shape[0]} x {self.shape[1]} uint8 image")
        if cv2.countNonZero(image) != cv2.countNonZero(cv2.compare(image, 255, cv2.CMP_EQ)):
            raise ProtocolError("a mask holds only 0 and 255, this one holds other values")
        return image

    def to_map(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "mask": {"enc": "png", "shape": list(self.shape), "dtype": "uint8", "data": self.mask_png},
            "area": self.area,
            "bbox": None if self.bbox is None else list(self.bbox),
            "keypoints": [[float(x), float(y)] for x, y in self.keypoints],
            "contrast": float(self.contrast),
            "saturated": float(self.saturated),
            "count_ok": self.count_ok,
        }

    @classmethod
    def _from_fields(cls, f: _Fields) -> Self:
        mask = f.sub("mask")
        if mask.string("enc") != "png":
            raise ProtocolError(f"field {mask.path('enc')!r} must be 'png' (masks are always PNG)")
        if mask.string("dtype") != "uint8":
            raise ProtocolError(f"field {mask.path('dtype')!r} must be 'uint8'")
        shape_list = mask.array("shape")
        shape = tuple(_want_int(n, f"{mask.path('shape')}[{i}]") for i, n in enumerate(shape_list))
        _check_shape2(shape, ProtocolError, f"field {mask.path('shape')!r}")
        _check_png_header(mask.get("data"), shape, ProtocolError, f"field {mask.path('data')!r}")  # type: ignore[arg-type]
        bbox = f.get("bbox", optional=True)
        keypoints = f.array("keypoints")
        return cls(
            kind=f.string("kind"),
            shape=shape,  # type: ignore[arg-type]
            mask_png=mask.get("data"),
            area=f.integer("area"),
            bbox=None
            if bbox is None
            else tuple(_want_int(n, f"{f.path('bbox')}[{i}]") for i, n in enumerate(f.array("bbox"))),  # type: ignore[arg-type]
            keypoints=tuple(_point(p, f"{f.path('keypoints')}[{i}]") for i, p in enumerate(keypoints)),
            contrast=f.number("contrast"),
            saturated=f.number("saturated"),
            count_ok=f.opt_flag("count_ok"),
        )


def _point(value: object, path: str) -> tuple[float, float]:
    if type(value) is not list or len(value) != 2:
        raise ProtocolError(f"field {path!r} must be [x, y], {_got(value)}")
    return (_want_float(value[0], path), _want_float(value[1], path))


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class CameraLabels:
    """Every class's labels on one camera of a pair.

    ``shape`` is ``(h, w)`` of the labelled image (the camera's); every
    class's mask has it. ``fuse_ms`` is what fusing the UV exposures took,
    ``label_ms`` what the thresholds took.
    """

    shape: tuple[int, int]
    classes: dict[str, ClassLabels]
    fuse_ms: float = 0.0
    label_ms: float = 0.0

    def __post_init__(self) -> None:
        err = ProtocolError
        _check_shape2(self.shape, err, "field 'shape'")
        for name, labels in self.classes.items():
            _check_name("class", name, err, "field 'classes': ")
            if labels.shape != self.shape:
                raise err(f"class {name!r} has a {labels.shape} mask on a {self.shape} image")
        _finite(self.fuse_ms, err, "field 'fuse_ms'")
        _finite(self.label_ms, err, "field 'label_ms'")

    def to_map(self) -> dict[str, Any]:
        return {
            "shape": list(self.shape),
            "classes": {name: labels.to_map() for name, labels in self.classes.items()},
            "fuse_ms": float(self.fuse_ms),
            "label_ms": float(self.label_ms),
        }

    @classmethod
    def _from_fields(cls, f: _Fields) -> Self:
        shape = tuple(_want_int(n, f"{f.path('shape')}[{i}]") for i, n in enumerate(f.array("shape")))
        classes = f.mapping("classes")
        _check_names_map(classes, "class", f.path("classes"))
        return cls(
            shape=shape,  # type: ignore[arg-type]
            classes={
                name: ClassLabels._from_fields(_Fields(c, f"{f.path('classes')}.{name}")) for name, c in classes.items()
            },
            fuse_ms=f.number("fuse_ms"),
            label_ms=f.number("label_ms"),
        )


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class LabelMessage:
    """The labels of one pair, every camera in one message.

    Published at :func:`label_key` ``(rig, robot, seq)`` by the labeller
    ``worker``. ``labeller_version`` and ``threshold_hash`` say which code
    and which colour rules made the masks, so a dataset can tell labels made
    with other rules apart. ``hdr`` is the fusion actually applied.
    ``label_ms`` is the whole job, fusion, thresholds and PNG encoding for
    every camera. Decoding checks every mask's PNG header against its shape
    but leaves the pixels compressed until :meth:`ClassLabels.mask`.
    """

    pair_id: str
    seq: int
    rig: str
    robot: str
    worker: str
    labeller_version: str
    threshold_hash: str
    hdr: str
    t_labelled: float
    label_ms: float
    cameras: dict[str, CameraLabels]
    v: int = PROTOCOL_VERSION

    def __post_init__(self) -> None:
        err = ProtocolError
        _check_pair_header(self)
        _check_name("worker", self.worker, err, "field 'worker': ")
        for key in ("labeller_version", "threshold_hash"):
            value = getattr(self, key)
            if type(value) is not str or not value:
                raise err(f"field {key!r} must be a non-empty str, {_got(value)}")
        if self.hdr not in HDR_METHODS:
            raise err(f"field 'hdr' must be one of {HDR_METHODS}, got {_show(self.hdr)}")
        _finite(self.t_labelled, err, "field 't_labelled'")
        _finite(self.label_ms, err, "field 'label_ms'")
        if not self.cameras:
            raise err("field 'cameras' must hold at least one camera")
        for name in self.cameras:
            _check_name("camera", name, err, "field 'cameras': ")

    @property
    def key(self) -> str:
        return label_key(self.rig, self.robot, self.seq)

    def to_map(self) -> dict[str, Any]:
        return {
            "v": self.v,
            "pair_id": self.pair_id,
            "seq": self.seq,
            "rig": self.rig,
            "robot": self.robot,
            "worker": self.worker,
            "labeller_version": self.labeller_version,
            "threshold_hash": self.threshold_hash,
            "hdr": self.hdr,
            "t_labelled": float(self.t_labelled),
            "label_ms": float(self.label_ms),
            "cameras": {name: cam.to_map() for name, cam in self.cameras.items()},
        }

    def encode(self) -> bytes:
        return _pack(self.to_map())

    @classmethod
    def decode(cls, data: bytes) -> Self:
        f = _open_message(data, "label", "label")
        cameras = f.mapping("cameras")
        _check_names_map(cameras, "camera", f.path("cameras"))
        return cls(
            pair_id=f.string("pair_id"),
            seq=f.integer("seq"),
            rig=f.string("rig"),
            robot=f.string("robot"),
            worker=f.string("worker"),
            labeller_version=f.string("labeller_version"),
            threshold_hash=f.string("threshold_hash"),
            hdr=f.string("hdr"),
            t_labelled=f.number("t_labelled"),
            label_ms=f.number("label_ms"),
            cameras={
                name: CameraLabels._from_fields(_Fields(cam, f"label.cameras.{name}")) for name, cam in cameras.items()
            },
        )


# --------------------------------------------------------------------------
# Labeller status (labeller workers -> anyone).


def _check_count(value: object, err: type[LuvdError], where: str) -> None:
    if type(value) is not int or value < 0:
        raise err(f"{where} must be an int >= 0, {_got(value)}")


_LABELLER_COUNTERS: Final = ("received", "owned", "taken_over", "labelled", "skipped", "failed", "behind", "expired")


@dataclass(frozen=True, slots=True, kw_only=True)
class LabellerStatus:
    """A labeller worker's periodic report, at :func:`worker_status_key`.

    Counters run since the worker started. ``received`` pairs were looked
    at; ``owned`` became this worker's to label (``taken_over`` of them from
    a worker that went away); each owned pair ends ``labelled``, ``skipped``
    (somebody else's label was already there), ``failed`` (it could not be
    decoded or labelled), dropped (``dropped.behind``, ``dropped.stopping``)
    or is still ``queued``. ``behind`` counts owned pairs that arrived with
    the queue full (each pushed the oldest waiting pair out);
    ``dropped.overflow`` counts pair messages lost in the subscriber's inbox
    before they could be looked at. ``recovered`` counts pairs fetched from
    the daemon's retention because they went by while the worker's link was
    down (0 from workers that predate it). ``expired`` counts pairs held for
    another worker that left the window without a label being seen.
    ``peers`` are the labellers this one shares the work with, itself
    included once its own token is visible.
    """

    rig: str
    worker: str
    version: str
    state: str
    t: float
    uptime_s: float
    peers: list[str]
    received: int = 0
    owned: int = 0
    taken_over: int = 0
    labelled: int = 0
    skipped: int = 0
    failed: int = 0
    behind: int = 0
    expired: int = 0
    recovered: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    queued: int = 0
    queue_limit: int = 1
    window: int = 0
    last_label_ms: float | None = None
    v: int = PROTOCOL_VERSION

    def __post_init__(self) -> None:
        err = ProtocolError
        if self.v != PROTOCOL_VERSION:
            raise err(f"unsupported protocol version v={self.v!r}")
        _check_name("rig", self.rig, err, "field 'rig': ")
        _check_name("worker", self.worker, err, "field 'worker': ")
        if self.state not in LABELLER_STATES:
            raise err(f"field 'state' must be one of {LABELLER_STATES}, got {_show(self.state)}")
        for i, peer in enumerate(self.peers):
            _check_name("worker", peer, err, f"field 'peers'[{i}]: ")
        for key in (*_LABELLER_COUNTERS, "queued", "window", "recovered"):
            _check_count(getattr(self, key), err, f"field {key!r}")
        if type(self.queue_limit) is not int or self.queue_limit < 1:
            raise err(f"field 'queue_limit' must be an int >= 1, {_got(self.queue_limit)}")
        for reason, n in self.dropped.items():
            if type(reason) is not str:
                raise err(f"field 'dropped' keys must be str, {_got(reason)}")
            _check_count(n, err, f"field 'dropped.{reason}'")

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())

    def to_map(self) -> dict[str, Any]:
        m: dict[str, Any] = {
            "v": self.v,
            "rig": self.rig,
            "worker": self.worker,
            "version": self.version,
            "state": self.state,
            "t": float(self.t),
            "uptime_s": float(self.uptime_s),
            "peers": self.peers,
        }
        m.update({key: getattr(self, key) for key in _LABELLER_COUNTERS})
        m.update(
            {
                "dropped": self.dropped,
                "queued": self.queued,
                "queue_limit": self.queue_limit,
                "window": self.window,
                "last_label_ms": None if self.last_label_ms is None else float(self.last_label_ms),
                "recovered": self.recovered,
            }
        )
        return m

    def encode(self) -> bytes:
        return _pack(self.to_map())

    @classmethod
    def decode(cls, data: bytes) -> Self:
        f = _open_message(data, "labeller status", "labeller_status")
        dropped = f.mapping("dropped")
        for key in dropped:
            _want_str(key, f"{f.path('dropped')} key")
        return cls(
            rig=f.string("rig"),
            worker=f.string("worker"),
            version=f.string("version"),
            state=f.string("state"),
            t=f.number("t"),
            uptime_s=f.number("uptime_s"),
            peers=_str_list(f.array("peers"), f.path("peers")),
            **{key: f.integer(key) for key in _LABELLER_COUNTERS},  # type: ignore[arg-type]
            dropped={reason: _want_int(n, f"{f.path('dropped')}.{reason}") for reason, n in dropped.items()},
            queued=f.integer("queued"),
            queue_limit=f.integer("queue_limit"),
            window=f.integer("window"),
            last_label_ms=f.opt_number("last_label_ms"),
            recovered=f.opt_integer("recovered") or 0,
        )


# --------------------------------------------------------------------------
# Store status (storage writers -> anyone).

#: The worker kind of storage writers, in their token and status keys.
STORE_KIND: Final = "store"
STORE_STATES: Final = ("starting", "running", "error", "stopping")
#: What the dataset's storage can do now: ``full`` (no space or quota),
#: ``unwritable`` (permissions, read-only), ``error`` (anything else).
DISK_STATES: Final = ("ok", "full", "unwritable", "error")
#: At most this many gap ranges travel in a status (the most recent).
MAX_GAP_RANGES: Final = 16

_STORE_COUNTERS: Final = (
    "received_pairs",
    "received_labels",
    "written_pairs",
    "written_labels",
    "duplicates",
    "failed",
    "queued",
    "deferred",
    "recovered",
    "gaps",
    "pairs_stored",
)


@dataclass(frozen=True, slots=True, kw_only=True)
class StoreStatus:
    """A storage writer's periodic report, at :func:`worker_status_key` with kind ``store``.

    Counters run since the writer started. ``received_*`` messages were
    looked at (live, from the publishers' caches, or fetched for a gap);
    each is then ``written_*``, a ``duplicates`` (already in the dataset),
    ``failed`` (undecodable) or still ``queued``. ``deferred`` counts
    messages let go on arrival because the queue was full or the disk
    failing, to be fetched again from the retention window (``recovered``
    counts those fetched). ``gaps`` counts pair seqs of this daemon run that
    the dataset lacks and the daemon no longer retains: lost. ``disk`` and
    ``last_error`` say why writing stalls.
    """

    rig: str
    worker: str
    version: str
    state: str
    t: float
    uptime_s: float
    out: str
    disk: str = "ok"
    last_error: str | None = None
    received_pairs: int = 0
    received_labels: int = 0
    written_pairs: int = 0
    written_labels: int = 0
    duplicates: int = 0
    failed: int = 0
    queued: int = 0
    queue_limit: int = 1
    deferred: int = 0
    recovered: int = 0
    gaps: int = 0
    gap_ranges: list[tuple[int, int]] = field(default_factory=list)
    pairs_stored: int = 0
    v: int = PROTOCOL_VERSION

    def __post_init__(self) -> None:
        err = ProtocolError
        if self.v != PROTOCOL_VERSION:
            raise err(f"unsupported protocol version v={self.v!r}")
        _check_name("rig", self.rig, err, "field 'rig': ")
        _check_name("worker", self.worker, err, "field 'worker': ")
        if self.state not in STORE_STATES:
            raise err(f"field 'state' must be one of {STORE_STATES}, got {_show(self.state)}")
        if self.disk not in DISK_STATES:
            raise err(f"field 'disk' must be one of {DISK_STATES}, got {_show(self.disk)}")
        if type(self.out) is not str or not self.out:
            raise err(f"field 'out' must be a non-empty str, {_got(self.out)}")
        if self.last_error is not None and type(self.last_error) is not str:
            raise err(f"field 'last_error' must be a str or nil, {_got(self.last_error)}")
        for key in _STORE_COUNTERS:
            _check_count(getattr(self, key), err, f"field {key!r}")
        if type(self.queue_limit) is not int or self.queue_limit < 1:
            raise err(f"field 'queue_limit' must be an int >= 1, {_got(self.queue_limit)}")
        if len(self.gap_ranges) > MAX_GAP_RANGES:
            raise err(f"field 'gap_ranges' holds at most {MAX_GAP_RANGES} ranges, got {len(self.gap_ranges)}")
        for i, span in enumerate(self.gap_ranges):
            if (
                type(span) is not tuple
                or len(span) != 2
                or not all(type(n) is int and n >= 0 for n in span)
                or span[0] > span[1]
            ):
                raise err(f"field 'gap_ranges'[{i}] must be [first, last] with 0 <= first <= last, {_got(span)}")

    def to_map(self) -> dict[str, Any]:
        m: dict[str, Any] = {
            "v": self.v,
            "rig": self.rig,
            "worker": self.worker,
            "version": self.version,
            "state": self.state,
            "t": float(self.t),
            "uptime_s": float(self.uptime_s),
            "out": self.out,
            "disk": self.disk,
            "last_error": self.last_error,
        }
        m.update({key: getattr(self, key) for key in _STORE_COUNTERS})
        m["queue_limit"] = self.queue_limit
        m["gap_ranges"] = [list(span) for span in self.gap_ranges]
        return m

    def encode(self) -> bytes:
        return _pack(self.to_map())

    @classmethod
    def decode(cls, data: bytes) -> Self:
        f = _open_message(data, "store status", "store_status")
        ranges = []
        for i, span in enumerate(f.array("gap_ranges")):
            where = f"{f.path('gap_ranges')}[{i}]"
            if type(span) is not list or len(span) != 2:
                raise ProtocolError(f"field {where!r} must be [first, last], {_got(span)}")
            ranges.append((_want_int(span[0], where), _want_int(span[1], where)))
        last_error = f.get("last_error", optional=True)
        return cls(
            rig=f.string("rig"),
            worker=f.string("worker"),
            version=f.string("version"),
            state=f.string("state"),
            t=f.number("t"),
            uptime_s=f.number("uptime_s"),
            out=f.string("out"),
            disk=f.string("disk"),
            last_error=None if last_error is None else _want_str(last_error, f.path("last_error")),
            **{key: f.integer(key) for key in _STORE_COUNTERS},  # type: ignore[arg-type]
            queue_limit=f.integer("queue_limit"),
            gap_ranges=ranges,
        )


# --------------------------------------------------------------------------
# Live inference (inference workers -> viewers, dashboards, storage).

#: The worker kind of live inference workers, in their token and status keys.
INFER_KIND: Final = "infer"
INFER_STATES: Final = ("running", "stopping")
#: What a model predicts: one mask per class, or one keypoint heatmap per class.
PRED_TASKS: Final = ("seg", "keypoints")
#: The most keypoints one class of one prediction may carry: a heatmap of
#: noise has thousands of peaks, and nobody downstream wants them.
MAX_PRED_KEYPOINTS: Final = 256

_MODEL_HASH_RE: Final = re.compile(r"[0-9a-f]{16}")
_MAX_MODEL_ID: Final = 256


def pred_selector(rig: str) -> str:
    """Every camera's predictions (not the quality metrics, which are deeper)."""
    return f"luv/{validate_name('rig', rig)}/pred/*"


def pred_quality_key(rig: str, robot: str, seq: int) -> str:
    """Where live inference publishes its IoU against the labels of pair ``seq``.

    Under ``pred/quality/``, with the pair's robot and seq, so a dashboard
    subscribes to ``luv/<rig>/pred/quality/**`` and storage can match each
    metric to its pair by key alone, as for labels.
    """
    return (
        f"luv/{validate_name('rig', rig)}/pred/quality/{validate_name('robot', robot)}"
        f"/{_check_seq(seq, InvalidRequest)}"
    )


def pred_quality_selector(rig: str, robot: str | None = None) -> str:
    """The quality metrics of one robot's pairs, or of every robot's when ``None``."""
    who = "*" if robot is None else validate_name("robot", robot)
    return f"luv/{validate_name('rig', rig)}/pred/quality/{who}/*"


def _check_model(m: Any, err: type[LuvdError]) -> None:
    """``model`` names the model for humans; ``model_hash`` tells two models apart."""
    if type(m.model) is not str or not m.model or len(m.model) > _MAX_MODEL_ID:
        raise err(f"field 'model' must be a str of 1 to {_MAX_MODEL_ID} characters, {_got(m.model)}")
    if type(m.model_hash) is not str or _MODEL_HASH_RE.fullmatch(m.model_hash) is None:
        raise err(f"field 'model_hash' must be 16 lowercase hex digits, {_got(m.model_hash)}")


def _check_task(task: object, err: type[LuvdError]) -> None:
    if task not in PRED_TASKS:
        raise err(f"field 'task' must be one of {PRED_TASKS}, got {_show(task)}")


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class PredClass:
    """One class's prediction on one frame.

    ``mask_png`` is the probability thresholded at the message's
    ``threshold``: an 8-bit greyscale PNG of 0 and 255 at the frame's
    ``shape``, as a label's mask is, so a viewer overlays both the same way.
    ``area`` counts its 255 pixels. ``keypoints`` are ``(x, y)`` heatmap
    peaks in pixels, strongest first, for keypoint models only (at most
    :data:`MAX_PRED_KEYPOINTS`). ``score`` is the highest probability of the
    class anywhere in the frame: a confidence that needs no mask decoding.
    """

    shape: tuple[int, int]
    mask_png: bytes
    area: int
    score: float
    keypoints: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        err = ProtocolError
        h, w = _check_shape2(self.shape, err, "field 'shape'")
        _check_png_header(self.mask_png, self.shape, err, "field 'mask'")
        if type(self.area) is not int or not 0 <= self.area <= h * w:
            raise err(f"field 'area' must be an int from 0 to {h * w} (pixels), {_got(self.area)}")
        _finite(self.score, err, "field 'score'", 0.0, 1.0)
        if type(self.keypoints) is not tuple:
            raise err(f"field 'keypoints' must be an array of [x, y], {_got(self.keypoints)}")
        if len(self.keypoints) > MAX_PRED_KEYPOINTS:
            raise err(f"field 'keypoints' holds at most {MAX_PRED_KEYPOINTS} points, got {len(self.keypoints)}")
        for i, point in enumerate(self.keypoints):
            if type(point) is not tuple or len(point) != 2:
                raise err(f"field 'keypoints'[{i}] must be [x, y], {_got(point)}")
            _finite(point[0], err, f"field 'keypoints'[{i}] x", 0.0, float(w))
            _finite(point[1], err, f"field 'keypoints'[{i}] y", 0.0, float(h))

    @classmethod
    def from_mask(cls, mask: np.ndarray, **fields: Any) -> Self:
        """Build from a 0/255 ``uint8`` mask, PNG-encoding it; ``area`` is counted here."""
        if not isinstance(mask, np.ndarray) or mask.dtype != np.uint8 or mask.ndim != 2:
            raise ProtocolError(f"a mask must be a 2-D uint8 array, got {getattr(mask, 'shape', type(mask).__name__)}")
        ok, buf = cv2.imencode(".png", np.ascontiguousarray(mask))
        if not ok:
            raise ProtocolError(f"OpenCV could not PNG-encode a mask of shape {mask.shape}")
        fields.setdefault("area", int(cv2.countNonZero(mask)))
        return cls(shape=(int(mask.shape[0]), int(mask.shape[1])), mask_png=buf.tobytes(), **fields)

    def mask(self) -> np.ndarray:
        """The mask, decompressed and checked: ``uint8``, ``shape``, only 0 and 255."""
        image = cv2.imdecode(np.frombuffer(self.mask_png, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        if image is None or image.shape != self.shape or image.dtype != np.uint8:
            raise ProtocolError(f"the mask PNG does not decode to a {self.shape[0]} x {self.shape[1]} uint8 image")
        if cv2.countNonZero(image) != cv2.countNonZero(cv2.compare(image, 255, cv2.CMP_EQ)):
            raise ProtocolError("a mask holds only 0 and 255, this one holds other values")
        return image

    def to_map(self) -> dict[str, Any]:
        return {
            "mask": {"enc": "png", "shape": list(self.shape), "dtype": "uint8", "data": self.mask_png},
            "area": self.area,
            "score": float(self.score),
            "keypoints": [[float(x), float(y)] for x, y in self.keypoints],
        }

    @classmethod
    def _from_fields(cls, f: _Fields) -> Self:
        mask = f.sub("mask")
        if mask.string("enc") != "png":
            raise ProtocolError(f"field {mask.path('enc')!r} must be 'png' (masks are always PNG)")
        if mask.string("dtype") != "uint8":
            raise ProtocolError(f"field {mask.path('dtype')!r} must be 'uint8'")
        shape = tuple(_want_int(n, f"{mask.path('shape')}[{i}]") for i, n in enumerate(mask.array("shape")))
        _check_shape2(shape, ProtocolError, f"field {mask.path('shape')!r}")
        _check_png_header(mask.get("data"), shape, ProtocolError, f"field {mask.path('data')!r}")  # type: ignore[arg-type]
        keypoints = f.array("keypoints")
        if len(keypoints) > MAX_PRED_KEYPOINTS:
            raise ProtocolError(f"field {f.path('keypoints')!r} holds at most {MAX_PRED_KEYPOINTS} points")
        return cls(
            shape=shape,  # type: ignore[arg-type]
            mask_png=mask.get("data"),
            area=f.integer("area"),
            score=f.number("score"),
            keypoints=tuple(_point(p, f"{f.path('keypoints')}[{i}]") for i, p in enumerate(keypoints)),
        )


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class PredMessage:
    """A model's prediction on one live frame, at :func:`pred_key` ``(rig, camera)``.

    ``seq`` and ``t`` are the source :class:`LiveFrame`'s, so a viewer lays
    the masks over the very frame they came from, and ``t_pred - t`` is the
    latency from exposure to prediction. ``skipped`` counts this camera's
    frames since the previous prediction that were never predicted: the
    worker always takes the newest frame, and says how many it passed over.
    ``infer_ms`` is the network alone; ``total_ms`` adds decoding the frame
    and encoding the masks. Every class of the model has an entry.
    """

    rig: str
    camera: str
    seq: int
    t: float
    t_pred: float
    worker: str
    model: str
    model_hash: str
    task: str
    threshold: float
    shape: tuple[int, int]
    classes: dict[str, PredClass]
    infer_ms: float
    total_ms: float
    skipped: int = 0
    v: int = PROTOCOL_VERSION

    def __post_init__(self) -> None:
        err = ProtocolError
        if self.v != PROTOCOL_VERSION:
            raise err(f"unsupported protocol version v={self.v!r}")
        _check_name("rig", self.rig, err, "field 'rig': ")
        _check_name("camera", self.camera, err, "field 'camera': ")
        _check_name("worker", self.worker, err, "field 'worker': ")
        _check_seq(self.seq, err, "field 'seq'")
        _finite(self.t, err, "field 't'")
        _finite(self.t_pred, err, "field 't_pred'")
        _check_model(self, err)
        _check_task(self.task, err)
        _finite(self.threshold, err, "field 'threshold'", 0.0, 1.0)
        _check_shape2(self.shape, err, "field 'shape'")
        if not self.classes:
            raise err("field 'classes' must hold at least one class")
        for name, pred in self.classes.items():
            _check_name("class", name, err, "field 'classes': ")
            if not isinstance(pred, PredClass):
                raise err(f"class {name!r} must be a PredClass, got {type(pred).__name__}")
            if pred.shape != self.shape:
                raise err(f"class {name!r} has a {pred.shape} mask on a {self.shape} frame")
            if pred.keypoints and self.task != "keypoints":
                raise err(f"class {name!r} has keypoints, but task {self.task!r} predicts none")
        _finite(self.infer_ms, err, "field 'infer_ms'")
        _finite(self.total_ms, err, "field 'total_ms'")
        _check_count(self.skipped, err, "field 'skipped'")

    @property
    def key(self) -> str:
        return pred_key(self.rig, self.camera)

    @property
    def latency_ms(self) -> float:
        """From the frame's exposure to this prediction (clocks of two hosts, if two)."""
        return (self.t_pred - self.t) * 1e3

    def to_map(self) -> dict[str, Any]:
        return {
            "v": self.v,
            "rig": self.rig,
            "camera": self.camera,
            "seq": self.seq,
            "t": float(self.t),
            "t_pred": float(self.t_pred),
            "worker": self.worker,
            "model": self.model,
            "model_hash": self.model_hash,
            "task": self.task,
            "threshold": float(self.threshold),
            "shape": list(self.shape),
            "classes": {name: pred.to_map() for name, pred in self.classes.items()},
            "infer_ms": float(self.infer_ms),
            "total_ms": float(self.total_ms),
            "skipped": self.skipped,
        }

    def encode(self) -> bytes:
        return _pack(self.to_map())

    @classmethod
    def decode(cls, data: bytes) -> Self:
        f = _open_message(data, "prediction", "pred")
        shape = tuple(_want_int(n, f"{f.path('shape')}[{i}]") for i, n in enumerate(f.array("shape")))
        classes = f.mapping("classes")
        _check_names_map(classes, "class", f.path("classes"))
        return cls(
            rig=f.string("rig"),
            camera=f.string("camera"),
            seq=f.integer("seq"),
            t=f.number("t"),
            t_pred=f.number("t_pred"),
            worker=f.string("worker"),
            model=f.string("model"),
            model_hash=f.string("model_hash"),
            task=f.string("task"),
            threshold=f.number("threshold"),
            shape=shape,  # type: ignore[arg-type]
            classes={
                name: PredClass._from_fields(_Fields(c, f"{f.path('classes')}.{name}")) for name, c in classes.items()
            },
            infer_ms=f.number("infer_ms"),
            total_ms=f.number("total_ms"),
            skipped=f.opt_integer("skipped") or 0,
        )


def _check_ious(value: object, err: type[LuvdError], where: str) -> None:
    """A map class -> IoU in [0, 1], or nil where neither mask has a pixel (IoU undefined)."""
    if type(value) is not dict:
        raise err(f"{where} must be a map, {_got(value)}")
    for name, iou in value.items():
        _check_name("class", name, err, f"{where}: ")
        if iou is not None:
            _finite(iou, err, f"{where}.{name}", 0.0, 1.0)


def _iou_map(value: object, path: str) -> dict[str, float | None]:
    if type(value) is not dict:
        raise ProtocolError(f"field {path!r} must be a map, {_got(value)}")
    return {
        _want_str(name, f"{path} key"): None if iou is None else _want_float(iou, f"{path}.{name}")
        for name, iou in value.items()
    }


@dataclass(frozen=True, slots=True, kw_only=True)
class PredQuality:
    """How well the deployed model agrees with the fresh UV labels of one pair.

    Published by an inference worker at :func:`pred_quality_key` once it
    has both a pair and its :class:`LabelMessage` (same ``pair_id``): it
    predicts on each camera's std image and compares the thresholded masks
    with the label's. ``cameras`` maps camera -> class -> IoU, for the
    classes both the model and the labels have; an IoU is ``None`` when
    neither mask has a pixel (nothing to agree on). ``miou`` is the mean of
    the defined IoUs, ``None`` if there is none. ``threshold_hash`` is the
    label's, so a change of colour rules is told from a change of model.
    """

    pair_id: str
    seq: int
    rig: str
    robot: str
    worker: str
    model: str
    model_hash: str
    threshold: float
    threshold_hash: str
    t: float
    infer_ms: float
    cameras: dict[str, dict[str, float | None]]
    miou: float | None = None
    v: int = PROTOCOL_VERSION

    def __post_init__(self) -> None:
        err = ProtocolError
        _check_pair_header(self)
        _check_name("worker", self.worker, err, "field 'worker': ")
        _check_model(self, err)
        _finite(self.threshold, err, "field 'threshold'", 0.0, 1.0)
        if type(self.threshold_hash) is not str or not self.threshold_hash:
            raise err(f"field 'threshold_hash' must be a non-empty str, {_got(self.threshold_hash)}")
        _finite(self.t, err, "field 't'")
        _finite(self.infer_ms, err, "field 'infer_ms'")
        if type(self.cameras) is not dict or not self.cameras:
            raise err("field 'cameras' must hold at least one camera")
        for name, ious in self.cameras.items():
            _check_name("camera", name, err, "field 'cameras': ")
            _check_ious(ious, err, f"field 'cameras.{name}'")
        if self.miou is not None:
            _finite(self.miou, err, "field 'miou'", 0.0, 1.0)

    @property
    def key(self) -> str:
        return pred_quality_key(self.rig, self.robot, self.seq)

    def to_map(self) -> dict[str, Any]:
        return {
            "v": self.v,
            "pair_id": self.pair_id,
            "seq": self.seq,
            "rig": self.rig,
            "robot": self.robot,
            "worker": self.worker,
            "model": self.model,
            "model_hash": self.model_hash,
            "threshold": float(self.threshold),
            "threshold_hash": self.threshold_hash,
            "t": float(self.t),
            "infer_ms": float(self.infer_ms),
            "cameras": {
                cam: {name: None if iou is None else float(iou) for name, iou in ious.items()}
                for cam, ious in self.cameras.items()
            },
            "miou": None if self.miou is None else float(self.miou),
        }

    def encode(self) -> bytes:
        return _pack(self.to_map())

    @classmethod
    def decode(cls, data: bytes) -> Self:
        f = _open_message(data, "prediction quality", "pred_quality")
        cameras = f.mapping("cameras")
        _check_names_map(cameras, "camera", f.path("cameras"))
        return cls(
            pair_id=f.string("pair_id"),
            seq=f.integer("seq"),
            rig=f.string("rig"),
            robot=f.string("robot"),
            worker=f.string("worker"),
            model=f.string("model"),
            model_hash=f.string("model_hash"),
            threshold=f.number("threshold"),
            threshold_hash=f.string("threshold_hash"),
            t=f.number("t"),
            infer_ms=f.number("infer_ms"),
            cameras={cam: _iou_map(ious, f"{f.path('cameras')}.{cam}") for cam, ious in cameras.items()},
            miou=f.opt_number("miou"),
        )


_INFER_COUNTERS: Final = (
    "frames_received",
    "frames_predicted",
    "frames_skipped",
    "pairs_received",
    "labels_received",
    "quality_published",
    "unmatched",
    "malformed",
    "failed",
    "quality_n",
)


@dataclass(frozen=True, slots=True, kw_only=True)
class InferStatus:
    """An inference worker's periodic report, at :func:`worker_status_key` with kind ``infer``.

    Counters run since the worker started. ``frames_received`` live frames
    reached it; each was predicted (``frames_predicted``), passed over for a
    newer one (``frames_skipped``: the ring held one frame, and a newer one
    took its place), ``malformed`` or ``failed``. ``unmatched`` counts pairs
    and labels that left the worker's small matching window without their
    partner (no labeller runs, or a label came very late). ``iou`` is the
    mean IoU per class over the last ``quality_n`` quality measurements (at
    most ``quality_window``), and ``miou`` their mean: the deployed model's
    running agreement with the UV labels.
    """

    rig: str
    worker: str
    version: str
    state: str
    t: float
    uptime_s: float
    camera: str
    model: str
    model_hash: str
    task: str
    threshold: float
    frames_received: int = 0
    frames_predicted: int = 0
    frames_skipped: int = 0
    pairs_received: int = 0
    labels_received: int = 0
    quality_published: int = 0
    unmatched: int = 0
    malformed: int = 0
    failed: int = 0
    last_infer_ms: float | None = None
    iou: dict[str, float | None] = field(default_factory=dict)
    miou: float | None = None
    quality_n: int = 0
    quality_window: int = 1
    v: int = PROTOCOL_VERSION

    def __post_init__(self) -> None:
        err = ProtocolError
        if self.v != PROTOCOL_VERSION:
            raise err(f"unsupported protocol version v={self.v!r}")
        _check_name("rig", self.rig, err, "field 'rig': ")
        _check_name("worker", self.worker, err, "field 'worker': ")
        _check_name("camera", self.camera, err, "field 'camera': ")
        if self.state not in INFER_STATES:
            raise err(f"field 'state' must be one of {INFER_STATES}, got {_show(self.state)}")
        _check_model(self, err)
        _check_task(self.task, err)
        _finite(self.threshold, err, "field 'threshold'", 0.0, 1.0)
        for key in _INFER_COUNTERS:
            _check_count(getattr(self, key), err, f"field {key!r}")
        if type(self.quality_window) is not int or self.quality_window < 1:
            raise err(f"field 'quality_window' must be an int >= 1, {_got(self.quality_window)}")
        if self.last_infer_ms is not None:
            _finite(self.last_infer_ms, err, "field 'last_infer_ms'")
        _check_ious(self.iou, err, "field 'iou'")
        if self.miou is not None:
            _finite(self.miou, err, "field 'miou'", 0.0, 1.0)

    def to_map(self) -> dict[str, Any]:
        m: dict[str, Any] = {
            "v": self.v,
            "rig": self.rig,
            "worker": self.worker,
            "version": self.version,
            "state": self.state,
            "t": float(self.t),
            "uptime_s": float(self.uptime_s),
            "camera": self.camera,
            "model": self.model,
            "model_hash": self.model_hash,
            "task": self.task,
            "threshold": float(self.threshold),
        }
        m.update({key: getattr(self, key) for key in _INFER_COUNTERS})
        m.update(
            {
                "last_infer_ms": None if self.last_infer_ms is None else float(self.last_infer_ms),
                "iou": {name: None if iou is None else float(iou) for name, iou in self.iou.items()},
                "miou": None if self.miou is None else float(self.miou),
                "quality_window": self.quality_window,
            }
        )
        return m

    def encode(self) -> bytes:
        return _pack(self.to_map())

    @classmethod
    def decode(cls, data: bytes) -> Self:
        f = _open_message(data, "infer status", "infer_status")
        return cls(
            rig=f.string("rig"),
            worker=f.string("worker"),
            version=f.string("version"),
            state=f.string("state"),
            t=f.number("t"),
            uptime_s=f.number("uptime_s"),
            camera=f.string("camera"),
            model=f.string("model"),
            model_hash=f.string("model_hash"),
            task=f.string("task"),
            threshold=f.number("threshold"),
            **{key: f.integer(key) for key in _INFER_COUNTERS},  # type: ignore[arg-type]
            last_infer_ms=f.opt_number("last_infer_ms"),
            iou=_iou_map(f.mapping("iou"), f.path("iou")),
            miou=f.opt_number("miou"),
            quality_window=f.integer("quality_window"),
        )
