"""What every message shares: its field types, and the way in and out of msgpack, checked by msgspec in C.

A message's annotations (``Meta`` ranges and patterns included) are its
rules. msgspec checks them only when it decodes or converts, so each part
class gets two twins made from its annotations: a *built* form that checks a
struct made in Python, and a *wire* form that msgspec decodes, where a field
with a default is still required unless it admits nil or is :data:`ADDED`.
What relates fields to each other is each class's ``_check``, run whenever
a struct is made. msgspec's reasons are reworded for people: field paths
rooted at the message, msgpack's type names, and patterns named by their rule.
"""

from __future__ import annotations

import datetime
import functools
import operator
import re
import sys
import types
import typing
from typing import Annotated, Any, ClassVar, Final, Self, TypeAlias, TypeVar, get_args, get_origin

import msgpack
import msgspec
import numpy as np

from luvd.config.base import NAME_PATTERN
from luvd.errors import LuvdError

PROTOCOL_VERSION: Final = 1
UINT64_MAX: Final = (1 << 64) - 1
_INT64_MIN: Final = -(1 << 63)
#: Nesting depth of ``meta`` (the map itself is depth 1), and the largest containers a request may hold.
MAX_META_DEPTH: Final = 8
MAX_ARRAY_LEN: Final = 4096
MAX_MAP_LEN: Final = 1024
MAX_IMAGE_SIDE: Final = 16384


class ProtocolError(LuvdError):
    """A message from the daemon side breaks the protocol; never sent on the wire (robots get ``INVALID_REQUEST``)."""

    code = "PROTOCOL"


def show(value: object, limit: int = 70) -> str:
    """``repr`` of a bad value, truncated: the value may be 64 KiB of junk."""
    text = f"Ext({value.code}, {value.data!r})" if isinstance(value, msgspec.msgpack.Ext) else repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


_KINDS: Final = {type(None): "nil", bool: "bool", int: "int", float: "float", str: "str", dict: "map", list: "array"}
_KINDS.update({tuple: "array", bytes: "bin", bytearray: "bin", memoryview: "bin"})
_KINDS.update(dict.fromkeys((msgpack.ExtType, msgpack.Timestamp, msgspec.msgpack.Ext, datetime.datetime), "ext"))


def got(value: object) -> str:
    """A bad value as a robot author knows it: its msgpack type, then its ``repr``."""
    return f"got {_KINDS.get(type(value), type(value).__name__)} {show(value)}"


_NAME_RE: Final = re.compile(NAME_PATTERN)  # fullmatch only: with match, "$" would accept a trailing newline
REQUEST_ID_RE: Final = re.compile(r"\A[A-Za-z0-9_.:-]{1,128}\Z")
ID_RULE: Final = "a request id is 1 to 128 characters, each a letter, a digit, '_', '.', ':' or '-'"
NAME_RULE: Final = "1 to 64 characters, each a letter A-Z/a-z, a digit, '_' or '-'"


def check_name(kind: str, value: object, err: type[Exception], where: str = "") -> str:
    if type(value) is not str:
        raise err(f"{where}{kind} name must be a str, {got(value)}")
    if _NAME_RE.fullmatch(value) is None:
        raise err(f"{where}invalid {kind} name {show(value)}: a {kind} name is {NAME_RULE}")
    return value


def check_meta(meta: Any, err: type[LuvdError], path: str = "meta", depth: int = 1) -> None:
    """``meta`` goes into the pair and the dataset sidecar: plain data, str keys, no ext, ints of 64 bits.

    Scalars are judged in their container's loop and paths are built only
    for containers, since a request's ``meta`` is checked on every capture.
    """
    if depth > MAX_META_DEPTH:
        raise err(f"field {path!r} nests deeper than {MAX_META_DEPTH} levels")
    if (kind := type(meta)) not in (dict, list, tuple):  # not isinstance: ExtType is a tuple
        raise err(f"field {path!r} must hold only nil, bool, int, float, str, bin, array or map, {got(meta)}")
    if len(meta) > (limit := MAX_MAP_LEN if kind is dict else MAX_ARRAY_LEN):
        raise err(f"field {path!r} holds {len(meta)} entries; the limit is {limit}")
    for key, value in meta.items() if kind is dict else enumerate(meta):
        if kind is dict and type(key) is not str:
            raise err(f"field {path!r} must have str keys, {got(key)}")
        if value is None or type(value) in (bool, float, str, bytes):
            continue
        if type(value) is not int:
            check_meta(value, err, f"{path}.{key}" if kind is dict else f"{path}[{key}]", depth + 1)
        elif not _INT64_MIN <= value <= UINT64_MAX:
            raise err(f"field {path!r} holds an int outside msgpack's 64-bit range")


# --------------------------------------------------------------------------
# Field types. A ``Meta`` whose extra holds "wire" marks a value that
# travels as that struct (an image); "added" marks a field that publishers
# may leave out, or send as nil, though its default is not ``None``.


def _named(kind: str) -> Any:
    """A rig, robot, ... name; the kind is a comment in the pattern, as msgspec's reason shows the pattern, not the field."""
    return Annotated[
        str, msgspec.Meta(pattern=rf"\A(?#{kind}){NAME_PATTERN[1:-1]}\Z", extra={"rule": f"a {kind} name"})
    ]


def _matching(pattern: str, rule: str) -> Any:
    return Annotated[str, msgspec.Meta(pattern=pattern, extra={"rule": rule})]


RigName = _named("rig")
RobotName = _named("robot")
CameraName = _named("camera")
LightName = _named("light")
WorkerName = _named("worker")
ClassName = _named("class")
PairId = _matching(r"\A[0-9a-f]{32}\Z", "32 lowercase hex digits")
ModelHash = _matching(r"\A[0-9a-f]{16}\Z", "16 lowercase hex digits")
RequestId = _matching(REQUEST_ID_RE.pattern, ID_RULE.removeprefix("a request id is "))
_RULES: Final = {  # a pattern, and how a reason words it
    m.pattern: m.extra["rule"] + (f" of {NAME_RULE}" if "name" in m.extra["rule"] else "")
    for t in (RigName, RobotName, CameraName, LightName, WorkerName, ClassName, PairId, ModelHash, RequestId)
    for m in get_args(t)[1:]
}
Seq: TypeAlias = Annotated[int, msgspec.Meta(ge=0)]  # and at most 2**64-1, as msgpack holds no more
Count: TypeAlias = Annotated[int, msgspec.Meta(ge=0)]
Positive: TypeAlias = Annotated[int, msgspec.Meta(ge=1)]
NonNegative: TypeAlias = Annotated[float, msgspec.Meta(ge=0.0, le=sys.float_info.max)]
Fraction: TypeAlias = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
NonEmpty: TypeAlias = Annotated[str, msgspec.Meta(min_length=1)]
Shape2: TypeAlias = tuple[
    Annotated[int, msgspec.Meta(ge=1, le=MAX_IMAGE_SIDE)], Annotated[int, msgspec.Meta(ge=1, le=MAX_IMAGE_SIDE)]
]
Point: TypeAlias = tuple[float, float]
ADDED: Final = msgspec.Meta(extra={"added": True})
#: An added field also left off the wire while at its default, so that a
#: message that does not use it keeps the very bytes it had before the field.
SPARSE: Final = msgspec.Meta(extra={"added": True, "sparse": True})

_AT: Final = re.compile(r"(?P<text>.*?)(?: - at `(?P<key>key` in `)?\$(?P<path>[^`]*)`)?", re.S)
_STEP: Final = re.compile(r"\[\.\.\.\]|\[\d+\]|\.[^.\[]+")
_NOUNS: Final = {"object": "a map", "array": "an array", "bytes": "bin", "null": "nil", "int": "an int"}
_NOUNS.update({"str": "a str", "float": "a float", "bool": "a bool"})


def explain(exc: msgspec.ValidationError, plain: Any, cls: type[Any], root: str, what: str = "message") -> str:
    """msgspec's reason for refusing ``plain`` as ``cls``, worded for a person, its path rooted at ``root``.

    msgspec writes ``[...]`` for an entry of a map; the entry is found by
    trying ``plain`` with that map cut down to one entry at a time.
    """
    match = _AT.fullmatch(str(exc))
    assert match is not None  # the pattern matches any text
    text, (path, value) = match["text"], _locate(plain, str(exc), match["path"] or "", cls, bool(match["key"]))
    path = f"{root}{path}".lstrip(".")
    if missing := re.fullmatch(r"Object missing required field `(.*)`", text):
        return f"field {'.'.join(filter(None, (path, missing[1])))!r} is missing"
    for pattern, words in _RULES.items():
        text = text.replace(f"`str` matching regex {pattern!r}", words)
    text = re.sub(r"`(\w+)`", lambda noun: _NOUNS.get(noun[1], noun[1]), text.replace("Expected ", "must be ", 1))
    text = text.replace("of length >= 1", "holding at least one entry").replace("of length <=", "holding at most")
    text = text.replace("Invalid enum value", "must be one of its values, got")
    if value is not _UNKNOWN and "got" not in text:
        text += f", {got(value)}"
    if match["key"]:
        return f"field {path or what!r} has a map key that {text}"
    return f"field {path!r} {text}" if path else f"{what} {text}"


_UNKNOWN: Final = object()


def _locate(plain: Any, error: str, path: str, cls: type[Any], key: bool) -> tuple[str, Any]:
    """``path`` with each ``[...]`` named, and the value there (``_UNKNOWN`` if it cannot be told); for ``key``, the key."""

    def culprit(parent: Any, slot: Any) -> Any:
        whole = parent[slot]
        for k in whole:
            parent[slot] = {k: whole[k]}
            try:
                msgspec.convert(plain, cls)
            except msgspec.ValidationError as exc:
                if str(exc) == error:
                    return k
            finally:
                parent[slot] = whole
        raise LookupError(path)

    named, parent, slot, node = "", {"": plain}, "", plain
    try:
        for step in _STEP.findall(path):
            here: Any = culprit(parent, slot) if step == "[...]" else step[1:] if step[0] == "." else int(step[1:-1])
            named += f"[{here}]" if type(here) is int else f".{here}"
            parent, slot, node = node, here, node[here]
        return (named, culprit(parent, slot)) if key else (named, node)
    except (LookupError, TypeError):
        return path, _UNKNOWN


# --------------------------------------------------------------------------
# Message parts and messages.

S = TypeVar("S", bound=msgspec.Struct)


def convert(value: object, cls: type[S], where: str) -> S:
    """Plain data, such as a map from a decoded message, as ``cls``; a defect is a :class:`ProtocolError`."""
    try:
        return msgspec.convert(value, cls)
    except msgspec.ValidationError as exc:
        raise ProtocolError(explain(exc, value, cls, where)) from None


_SCALARS: Final = frozenset({str, int, float, bool, bytes, type(None)})


class Wire(msgspec.Struct, kw_only=True):
    """A part as it travels: msgspec decodes it and checks it in C, then :meth:`build` makes the Python form."""

    __real__: ClassVar[type[Part]]
    #: The fields where nil (or absence) means the Python default.
    __nils__: ClassVar[frozenset[str]] = frozenset()

    def build(self, path: str, context: dict[str, Any]) -> Any:
        """``context`` reaches what builds each image (``pixels``, for pairs)."""
        fields = {f: getattr(self, f) for f in self.__struct_fields__}
        fields = {
            f: _built(v, f"{path}.{f}", context)
            for f, v in fields.items()
            if (v is not None and v is not msgspec.UNSET) or f not in self.__nils__
        }
        return self.__real__(**fields)


def _built(value: Any, path: str, context: dict[str, Any]) -> Any:
    if type(value) in _SCALARS:
        return value
    if isinstance(value, Wire):
        return value.build(path, context)
    if type(value) is dict:
        return {k: _built(v, f"{path}.{k}", context) for k, v in value.items()}
    return [_built(v, f"{path}[{i}]", context) for i, v in enumerate(value)] if type(value) is list else value


def _form(tp: Any, wire: bool) -> Any:
    """The type of a field in a twin: a part or an image becomes its wire struct, or, built, anything.

    A built part was checked when it was made, and an image by its message's
    ``_check``; that each is of the right kind, the wire form checks on encoding.
    """
    origin, args = get_origin(tp), get_args(tp)
    if origin is Annotated:
        extra = _extra(tp)
        return (extra["wire"] if wire else Any) if "wire" in extra else Annotated[(_form(args[0], wire), *args[1:])]
    if origin in (typing.Union, types.UnionType):
        return functools.reduce(operator.or_, (_form(a, wire) for a in args))
    if origin in (list, tuple, dict):
        return origin[tuple(a if a is Ellipsis else _form(a, wire) for a in args)]
    if isinstance(tp, type) and issubclass(tp, Part):
        return _twins(tp)[1] if wire else Any
    return tp


@functools.cache
def _twins(cls: type[Part]) -> tuple[type[msgspec.Struct], type[Wire]]:
    """The built and wire forms of a part class, made on first use: msgspec sets a struct's fields after its class hooks."""
    hints = typing.get_type_hints(cls, include_extras=True)
    fields = [(f, _form(hints[f.name], wire=False)) for f in msgspec.structs.fields(cls) if not f.name.startswith("_")]
    built = msgspec.defstruct(f"{cls.__name__}Built", [(f.name, tp) for f, tp in fields])
    wire: Any = cls.__dict__.get("_Wire")
    if wire is None:
        added = {f.name for f, _ in fields if _optional(hints[f.name])}
        sparse = {f.name for f, _ in fields if _extra(hints[f.name]).get("sparse")}
        forms = [(f.name, _form(hints[f.name], wire=True)) for f, _ in fields]
        twin = [
            (n, tp | None | msgspec.UnsetType, msgspec.UNSET)
            if n in sparse
            else (n, tp | None, None)
            if n in added
            else (n, tp)
            for n, tp in forms
        ]
        nils = frozenset(f.name for f, _ in fields if f.name in added and not f.required)
        wire = msgspec.defstruct(f"{cls.__name__}Wire", twin, bases=(Wire,), kw_only=True, namespace={"__nils__": nils})
    wire.__real__ = cls
    return built, wire


def _extra(tp: Any) -> dict[str, Any]:
    """The ``Meta`` extras of a field's type."""
    if get_origin(tp) is not Annotated:
        return {}
    return {k: v for m in get_args(tp)[1:] if isinstance(m, msgspec.Meta) for k, v in (m.extra or {}).items()}


@functools.cache
def _sparse(cls: type[Part]) -> dict[str, Any]:
    """The :data:`SPARSE` fields of a part class, with their defaults."""
    hints = typing.get_type_hints(cls, include_extras=True)
    return {
        f.name: f.default_factory() if f.default is msgspec.NODEFAULT else f.default
        for f in msgspec.structs.fields(cls)
        if _extra(hints[f.name]).get("sparse")
    }


def _optional(tp: Any) -> bool:
    """Whether a publisher may leave a field of type ``tp`` out, or send it as nil."""
    if get_origin(tp) is Annotated:
        return bool(_extra(tp).get("added")) or _optional(get_args(tp)[0])
    return type(None) in get_args(tp)


def _py(value: Any) -> Any:
    """Numbers from numpy as Python's, which msgspec checks and msgpack packs; containers looked into."""
    if type(value) in _SCALARS:
        return value
    if isinstance(value, np.generic):
        return value.item()
    if type(value) is dict:
        return {k: _py(v) for k, v in value.items()}
    return [_py(v) for v in value] if type(value) in (list, tuple) else value


class Part(msgspec.Struct, frozen=True, kw_only=True):
    """A message or a piece of one: checked whenever it is made, in Python or by a decoder."""

    _Wire: ClassVar[type[Wire]]  # a hand-made wire form, for a part that travels in another shape

    def __post_init__(self) -> None:
        built, _ = _twins(type(self))
        try:
            checked = msgspec.convert(fields := {f: _py(getattr(self, f)) for f in built.__struct_fields__}, built)
        except msgspec.ValidationError as exc:
            raise ProtocolError(explain(exc, fields, built, "")) from None
        for field in built.__struct_fields__:
            msgspec.structs.force_setattr(self, field, getattr(checked, field))
        self._check()

    def _check(self) -> None:
        """The rules that relate fields to each other, which no annotation states."""

    def to_map(self, enc: str = "raw") -> dict[str, Any]:
        """The wire map as plain Python data; ``enc`` says how images travel (see :func:`~luvd.protocol.encode_image`)."""
        sparse, out = _sparse(type(self)), {}
        for f in self.__struct_fields__:
            value = getattr(self, f)
            if not f.startswith("_") and not (f in sparse and value == sparse[f]):
                out[f] = _plain(value, enc)
        return out


def _plain(value: Any, enc: str) -> Any:
    if isinstance(value, Part):
        return value.to_map(enc)
    if type(value) is dict:
        return {k: _plain(v, enc) for k, v in value.items()}
    return [_plain(v, enc) for v in value] if type(value) in (list, tuple) else value


ENCODER: Final = msgspec.msgpack.Encoder()
ANY: Final = msgspec.msgpack.Decoder()
M = TypeVar("M", bound=Part)


class Message(Part, frozen=True, kw_only=True):
    """A whole message: its version comes first on the wire."""

    _codec: ClassVar[Any]  # its Codec
    v: int = PROTOCOL_VERSION

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.v != PROTOCOL_VERSION:
            raise ProtocolError(f"unsupported protocol version v={self.v!r}")

    def encode(self, enc: str = "raw") -> bytes:
        """The wire bytes, every field checked once more in its wire form: nothing the decoders refuse goes out."""
        wire = convert(self.to_map(enc), _twins(type(self))[1], self._codec.where)
        try:
            return ENCODER.encode(wire)
        except OverflowError as exc:
            raise ProtocolError(f"{self._codec.what} holds an int outside msgpack's 64-bit range ({exc})") from None

    @classmethod
    def decode(cls, data: bytes) -> Self:
        """One message of this kind, checked as :class:`Codec` does; a defect is a :class:`ProtocolError`."""
        return cls._codec.decode(data)  # type: ignore[no-any-return]


class _Head(msgspec.Struct):
    """What is read before the message: its version and, for a reply, which kind it is."""

    v: Any = msgspec.UNSET
    ok: Any = msgspec.UNSET


_HEAD: Final = msgspec.msgpack.Decoder(_Head)


def check_version(v: object, err: type[LuvdError], what: str) -> None:
    if v is msgspec.UNSET:
        raise err(f"{what} has no field 'v' (the protocol version); this side speaks v{PROTOCOL_VERSION}")
    if type(v) is not int:
        raise err(f"field 'v' must be an int, {got(v)}")
    if v != PROTOCOL_VERSION:
        raise err(f"unsupported protocol version v={v} in {what}; this side speaks v{PROTOCOL_VERSION}")


class Codec(typing.Generic[M]):
    """The decoder of one kind of message, made once at import; that class's ``decode`` reads through it.

    ``what`` names the message in reasons, ``where`` roots its field paths.
    """

    def __init__(self, cls: type[M], what: str, where: str) -> None:
        self.cls, self.what, self.where = cls, what, where
        cls._codec = self  # type: ignore[attr-defined]
        self._decoder = msgspec.msgpack.Decoder(_twins(cls)[1])

    def head(self, data: object) -> _Head:
        """The message's head, its version checked: judged first, whatever else is wrong."""
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise ProtocolError(f"{self.what} must be bytes (msgpack), got {type(data).__name__}")
        head: _Head = self._parse(_HEAD, data)
        check_version(head.v, ProtocolError, self.what)
        return head

    def decode(self, data: bytes, **context: Any) -> M:
        """``context`` reaches what builds each image (``pixels``, for pairs)."""
        self.head(data)
        return self._parse(self._decoder, data).build(self.where, context)  # type: ignore[no-any-return]

    def _parse(self, decoder: msgspec.msgpack.Decoder[Any], data: bytes | bytearray | memoryview) -> Any:
        try:
            try:
                return decoder.decode(data)
            except msgspec.ValidationError as exc:  # msgspec judges the types before the bytes after the message
                form = _Head if decoder is _HEAD else _twins(self.cls)[1]
                why = explain(exc, ANY.decode(data), form, self.where, self.what)
        except (msgspec.DecodeError, RecursionError) as exc:
            why = f"{self.what} is not valid msgpack ({type(exc).__name__}: {show(str(exc), 120)})"
        raise ProtocolError(why)
