"""What every message shares: its field types, the checks behind them, the way in and out of msgpack.

msgspec parses and type-checks in C; the rest is here. It checks nothing
when a message is built in Python, so :class:`Part` compiles each class's
annotations (``Meta`` ranges and patterns too) into checks that
``__post_init__`` runs after building and after decoding alike. Its errors
name paths like ``$.lights[...]``, so a rejected message is walked again by
those checks for a reason naming the field, its key and its value. And it
takes a field with a default for optional, so a message decodes through a
generated *wire form* where only a field that admits nil (or is :data:`ADDED`) may be absent.
"""

from __future__ import annotations

import datetime
import functools
import operator
import re
import sys
import types
import typing
from collections.abc import Callable
from typing import Annotated, Any, ClassVar, Final, Literal, Self, TypeVar, get_args, get_origin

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
_FLOAT_MAX: Final = sys.float_info.max
#: Numbers a daemon may hand over; they leave as Python floats, since msgpack cannot pack numpy scalars.
_NUMBER: Final = (int, float, np.integer, np.floating)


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


def check_name(kind: str, value: object, err: type[Exception], where: str = "") -> str:
    if type(value) is not str:
        raise err(f"{where}{kind} name must be a str, {got(value)}")
    if _NAME_RE.fullmatch(value) is None:
        raise err(
            f"{where}invalid {kind} name {show(value)}: a {kind} name is 1 to 64 characters,"
            " each a letter A-Z/a-z, a digit, '_' or '-'"
        )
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
# Field types. ``Meta`` states a rule to msgspec and to the checks below;
# its ``extra`` words the reason ("name": the kind of name; "reason": a
# template for a value out of range) or maps a value that travels as a
# struct ("wire": that struct; "from_wire": what rebuilds the value).


def name(kind: str) -> Any:
    """A rig, robot, camera, ... name: one chunk of a key expression."""
    return Annotated[str, msgspec.Meta(pattern=rf"\A{NAME_PATTERN[1:-1]}\Z", extra={"name": kind})]


def worded(text: str, **rule: Any) -> msgspec.Meta:
    """``Meta(**rule)`` whose values out of range get the reason ``text`` (with ``{field}``, ``{got}``, ``{value}``)."""
    return msgspec.Meta(**rule, extra={"reason": text})


RigName, RobotName, CameraName = name("rig"), name("robot"), name("camera")
LightName, WorkerName, ClassName = name("light"), name("worker"), name("class")
Seq = Annotated[int, worded("{field} must be between 0 and 2**64-1, {got}", ge=0)]
Count = Annotated[int, msgspec.Meta(ge=0)]
Positive = Annotated[int, msgspec.Meta(ge=1)]
NonNegative = Annotated[float, msgspec.Meta(ge=0.0, le=_FLOAT_MAX)]
Fraction = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
NonEmpty = Annotated[str, msgspec.Meta(min_length=1)]
PairId = Annotated[str, worded("{field} must be 32 lowercase hex digits, {got}", pattern=r"\A[0-9a-f]{32}\Z")]
REQUEST_ID_RE: Final = re.compile(r"\A[A-Za-z0-9_.:-]{1,128}\Z")
ID_RULE: Final = "a request id is 1 to 128 characters, each a letter, a digit, '_', '.', ':' or '-'"
RequestId = Annotated[str, worded("{field} is invalid ({value}): " + ID_RULE, pattern=REQUEST_ID_RE.pattern)]
Side = Annotated[int, msgspec.Meta(ge=1, le=MAX_IMAGE_SIDE)]
Shape2 = Annotated[tuple[Side, Side], worded(f"{{field}} must be [h, w] with sides 1 to {MAX_IMAGE_SIDE}, {{got}}")]
Point = Annotated[tuple[float, float], worded("{field} must be [x, y], {got}")]
#: A field publishers may leave out (or send as nil) though its default is not ``None``: one added later.
ADDED: Final = msgspec.Meta(extra={"added": True})


# --------------------------------------------------------------------------
# Checks compiled from annotations: (value, path, local) -> the value as it
# travels. A wrong type names ``path``, from the message's root; a value out
# of range names ``local``, the field as its constructor knows it.

_Check = Callable[[Any, str, str], Any]


class _Bad(Exception):
    """One field's defect, worded; ``content`` is false for a wrong type."""

    def __init__(self, reason: str, *, content: bool = True) -> None:
        super().__init__(reason)
        self.content = content


def _wrong(noun: str, value: object, path: str) -> typing.NoReturn:
    reason = "must not be nil" if value is None else f"must be {noun}, {got(value)}"
    raise _Bad(f"field {path!r} {reason}", content=False)


def _split(tp: Any) -> tuple[Any, dict[str, Any], dict[str, Any]]:
    """``(type, rule, extra)`` of a type, its ``Meta`` merged if it is ``Annotated``."""
    if get_origin(tp) is not Annotated:
        return tp, {}, {}
    metas = [m for m in get_args(tp)[1:] if isinstance(m, msgspec.Meta)]
    rule = {k: getattr(m, k) for m in metas for k in ("ge", "le", "min_length", "max_length")}
    extra = {k: v for m in metas for k, v in (m.extra or {}).items()}
    return get_args(tp)[0], {k: v for k, v in rule.items() if v is not None}, extra


def _rule(tp: Any, wire: bool) -> _Check:
    """The check of a field: of decoded plain data if ``wire`` (where a part is a map), else of a built value."""
    tp, rule, extra = _split(tp)
    check = _base(extra["wire"] if wire and "wire" in extra else tp, rule, extra, wire)
    if "reason" not in extra:
        return check

    def reworded(value: Any, path: str, local: str) -> Any:
        try:
            return check(value, path, local)
        except _Bad as bad:
            if not bad.content:
                raise
            raise _Bad(extra["reason"].format(field=f"field {local!r}", got=got(value), value=show(value))) from None

    return reworded


def _base(tp: Any, rule: dict[str, Any], extra: dict[str, Any], wire: bool) -> _Check:
    origin, args = get_origin(tp), get_args(tp)
    if origin in (typing.Union, types.UnionType):
        members = [a for a in args if a is not type(None)]
        inner = _rule(members[0], wire) if len(members) == 1 else _instance(tuple(members))
        return lambda value, path, local: value if value is None else inner(value, path, local)
    if origin is Literal:

        def literal(value: Any, path: str, local: str) -> Any:
            if not any(value == a and type(value) is type(a) for a in args):
                raise _Bad(f"field {local!r} must be one of {args}, got {show(value)}")
            return value

        return literal
    if origin in (list, tuple, dict):
        return _container(origin, args, rule, wire)
    if wire and isinstance(tp, type) and issubclass(tp, msgspec.Struct):

        def struct(value: Any, path: str, local: str) -> Any:
            if type(value) is not dict:
                _wrong("a map", value, path)
            _walk(getattr(tp, "_Wire", tp), value, path, local)
            return value

        return struct
    if tp in (int, float, str, bool, bytes):
        return _scalar(tp, rule, extra.get("name"))
    return (lambda value, path, local: value) if tp is Any else _instance((tp,))


def _instance(classes: tuple[type, ...]) -> _Check:
    def check(value: Any, path: str, local: str) -> Any:
        if not isinstance(value, classes):
            noun = " or ".join(c.__name__ for c in classes)
            raise _Bad(f"field {path!r} must be a {noun}, got {type(value).__name__}", content=False)
        return value

    return check


def _container(origin: Any, args: tuple[Any, ...], rule: dict[str, Any], wire: bool) -> _Check:
    """A list, tuple or map; one that comes in another container type or with other items leaves as a new one."""
    fixed = origin is tuple and args[-1] is not Ellipsis
    items = [_rule(a, wire) for a in (args if fixed or origin is dict else args[:1])]
    lo, hi, noun = rule.get("min_length"), rule.get("max_length"), _split(args[0])[2].get("name", "entry")

    def check(value: Any, path: str, local: str) -> Any:
        if type(value) not in ((dict,) if origin is dict else (list, tuple)):
            _wrong("a map" if origin is dict else "an array", value, path)
        if fixed and len(value) != len(items):
            raise _Bad(f"field {local!r} must be an array of {len(items)}, {got(value)}")
        if lo is not None and len(value) < lo:
            raise _Bad(f"field {local!r} must hold at least one {noun}")
        if hi is not None and len(value) > hi:
            raise _Bad(f"field {local!r} holds at most {hi} entries, got {len(value)}")
        try:  # the entries' own paths only once one fails: building them costs more than checking
            return entries(value, path, local, False)
        except _Bad:
            return entries(value, path, local, True)

    def entries(value: Any, path: str, local: str, named: bool) -> Any:
        if origin is dict:
            for k in value:
                if type(k) is not str:
                    raise _Bad(f"field {path!r} must have str map keys, {got(k)}", content=False)
                items[0](k, path, local)
            if named:
                out: Any = {k: items[1](v, f"{path}.{k}", f"{local}.{k}") for k, v in value.items()}
            else:
                out = {k: items[1](v, path, local) for k, v in value.items()}
            return value if all(out[k] is v for k, v in value.items()) else out
        if fixed or named:
            out = [items[i if fixed else 0](v, f"{path}[{i}]", f"{local}[{i}]") for i, v in enumerate(value)]
        else:
            out = [items[0](v, path, local) for v in value]
        return value if type(value) is origin and all(a is b for a, b in zip(out, value, strict=True)) else origin(out)

    return check


def _scalar(tp: type, rule: dict[str, Any], kind: str | None) -> _Check:
    """An int within msgpack's 64 bits; any real number is a float, and leaves as one (an int too, as on the wire)."""
    noun = {int: "an int", float: "a float", str: "a str", bool: "a bool", bytes: "bin"}[tp]
    ge, le, lo, hi = (rule.get(k) for k in ("ge", "le", "min_length", "max_length"))
    ge, le = (_INT64_MIN if ge is None else ge, le or UINT64_MAX) if tp is int else (ge, le or _FLOAT_MAX)
    words = {
        int: f"an int >= {ge}" if le == UINT64_MAX else f"an int from {ge} to {le}",
        float: f"a finite float at least {ge}" if le == _FLOAT_MAX else f"a finite float between {ge} and {le}",
        str: "a non-empty str" if hi is None else f"a str of {lo} to {hi} characters",
    }.get(tp)

    def check(value: Any, path: str, local: str) -> Any:
        if tp is float and type(value) is not bool and isinstance(value, _NUMBER):
            value = float(value)
        elif type(value) is not tp:
            _wrong(noun, value, path)
        if kind is not None:
            if _NAME_RE.fullmatch(value) is None:
                check_name(kind, value, _Bad, f"field {local!r}: ")
        elif (
            (tp is int and not (ge <= value <= le and _INT64_MIN <= value <= UINT64_MAX))
            or (tp is float and ge is not None and not ge <= value <= le)  # false for nan too
            or (tp is str and (len(value) < (lo or 0) or (hi is not None and len(value) > hi)))
        ):
            raise _Bad(f"field {local!r} must be {words}, {got(value)}")
        return value

    return check


def _optional(field: msgspec.structs.FieldInfo) -> bool:
    """Whether a publisher may leave ``field`` out, or send it as nil."""
    tp, _, extra = _split(field.type)
    return bool(extra.get("added")) or type(None) in get_args(tp)


def _walk(cls: type[msgspec.Struct], value: dict[Any, Any], path: str, local: str = "") -> None:
    """Raise the first defect of a decoded map, field by field, as ``cls`` declares them."""
    checks = dict(cls.__wire_checks__)  # type: ignore[attr-defined]
    for key in value:
        if type(key) is not str:
            raise _Bad(f"field {path!r} must have str map keys, {got(key)}", content=False)
    for field in msgspec.structs.fields(cls):
        if (key := field.encode_name) not in value and not _optional(field) and not key.startswith("_"):
            raise _Bad(f"field '{path}.{key}' is missing", content=False)
        if key in value and (value[key] is not None or not _optional(field)):
            checks[field.name](value[key], f"{path}.{key}", f"{local}.{key}" if local else key)


S = TypeVar("S", bound=msgspec.Struct)


def convert(value: object, cls: type[S], where: str) -> S:
    """Plain data, such as a map from a decoded message, as ``cls``; a defect is a :class:`ProtocolError`."""
    try:
        _base(cls, {}, {}, wire=True)(value, where, "")
    except _Bad as bad:
        raise ProtocolError(str(bad)) from None
    return msgspec.convert(value, cls)


# --------------------------------------------------------------------------
# Message parts and messages.


class Checked(msgspec.Struct, frozen=True, kw_only=True):
    """A struct whose annotations are compiled into checks once, when its class is made."""

    #: The checks of a built struct's fields, and of a decoded map's.
    __checks__: ClassVar[tuple[tuple[str, _Check], ...]] = ()
    __wire_checks__: ClassVar[tuple[tuple[str, _Check], ...]] = ()

    def __init_subclass__(cls, **config: Any) -> None:
        super().__init_subclass__(**config)
        hints = typing.get_type_hints(cls, include_extras=True)
        fields = {n: tp for n, tp in hints.items() if get_origin(tp) is not ClassVar}
        cls.__checks__ = tuple((n, _rule(tp, wire=False)) for n, tp in fields.items())
        cls.__wire_checks__ = tuple((n, _rule(tp, wire=True)) for n, tp in fields.items())


class Part(Checked, frozen=True, kw_only=True):
    """A message or a piece of one: checked when built, in Python or by a decoder."""

    def __post_init__(self) -> None:
        try:
            for field, check in self.__checks__:
                if (checked := check(value := getattr(self, field), field, field)) is not value:
                    msgspec.structs.force_setattr(self, field, checked)
        except _Bad as bad:
            raise ProtocolError(str(bad)) from None
        self._check()

    def _check(self) -> None:
        """The rules that relate fields to each other, which no annotation states."""

    def to_map(self, enc: str = "raw") -> dict[str, Any]:
        """The wire map as plain Python data; ``enc`` says how images travel (see :func:`~luvd.protocol.encode_image`)."""
        return {f: _plain(getattr(self, f), enc) for f in self.__struct_fields__ if not f.startswith("_")}


def _plain(value: Any, enc: str) -> Any:
    if isinstance(value, Part):
        return value.to_map(enc)
    if type(value) is dict:
        return {k: _plain(v, enc) for k, v in value.items()}
    return [_plain(v, enc) for v in value] if type(value) in (list, tuple) else value


class Message(Part, frozen=True, kw_only=True):
    """A whole message: its version comes first on the wire."""

    _codec: ClassVar[Any]  # its Codec
    v: int = PROTOCOL_VERSION

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.v != PROTOCOL_VERSION:
            raise ProtocolError(f"unsupported protocol version v={self.v!r}")

    def encode(self, enc: str = "raw") -> bytes:
        return ENCODER.encode(self.to_map(enc))

    @classmethod
    def decode(cls, data: bytes) -> Self:
        """One message of this kind, checked as :class:`Codec` does; a defect is a :class:`ProtocolError`."""
        return cls._codec.decode(data)  # type: ignore[no-any-return]


# --------------------------------------------------------------------------
# Decoding.

ENCODER: Final = msgspec.msgpack.Encoder()
ANY: Final = msgspec.msgpack.Decoder()
M = TypeVar("M", bound=Part)
_Convert = Callable[[Any, str, dict[str, Any]], Any]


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
        wire, convert = _wire_form(cls)
        self._decoder = msgspec.msgpack.Decoder(wire)
        self._convert: _Convert = convert or (lambda value, path, context: value)

    def head(self, data: object) -> _Head:
        """The message's head, its version checked: judged first, whatever else is wrong."""
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise ProtocolError(f"{self.what} must be bytes (msgpack), got {type(data).__name__}")
        head: _Head = self._parse(_HEAD, data)
        check_version(head.v, ProtocolError, self.what)
        return head

    def decode(self, data: bytes, **context: Any) -> M:
        """``context`` reaches each field's ``from_wire`` (``pixels``, for images)."""
        self.head(data)
        return self._convert(self._parse(self._decoder, data), self.where, context)  # type: ignore[no-any-return]

    def _parse(self, decoder: msgspec.msgpack.Decoder[Any], data: bytes | bytearray | memoryview) -> Any:
        try:
            return decoder.decode(data)
        except msgspec.ValidationError as exc:
            reason = self._explain(data) or f"{self.what}: {exc}"
        except (msgspec.DecodeError, RecursionError) as exc:
            reason = self._garbled(exc)
        raise ProtocolError(reason)

    def _garbled(self, exc: Exception) -> str:
        return f"{self.what} is not valid msgpack ({type(exc).__name__}: {show(str(exc), 120)})"

    def _explain(self, data: bytes | bytearray | memoryview) -> str | None:
        try:
            value = ANY.decode(data)
        except (msgspec.DecodeError, RecursionError) as exc:
            return self._garbled(exc)
        if type(value) is not dict:
            return f"{self.what} must be a msgpack map, {got(value)}"
        try:
            _walk(getattr(self.cls, "_Wire", self.cls), value, self.where)
        except _Bad as bad:
            return str(bad)
        return None


def _wire_form(tp: Any) -> tuple[Any, _Convert | None]:
    """The type msgspec decodes for ``tp``, and what makes a ``tp`` of its result (``None``: nothing to do).

    A field marked with a "wire" struct travels as that; a part with a
    ``_Wire`` struct as that, rebuilt by its ``_from_wire``; any other part
    as a generated twin where a field the publisher must send has no default.
    """
    extra, origin, args = _split(tp)[2], get_origin(tp), get_args(tp)
    if "wire" in extra:
        return extra["wire"], lambda value, path, ctx: extra["from_wire"](value, path, **ctx)
    if origin in (Annotated, typing.Union, types.UnionType, list, tuple, dict):
        forms = [(a, None) if a is Ellipsis or isinstance(a, msgspec.Meta) else _wire_form(a) for a in args]
        wires, union = tuple(f for f, _ in forms), origin in (typing.Union, types.UnionType)
        wire = (
            functools.reduce(operator.or_, wires)
            if union
            else Annotated[wires]
            if origin is Annotated
            else origin[wires]
        )
        convert = forms[-1][1] if origin is dict else next((c for _, c in forms if c), None)
        if convert is None or origin is Annotated:
            return wire, convert
        if origin is dict:
            return wire, lambda value, path, ctx: {k: convert(v, f"{path}.{k}", ctx) for k, v in value.items()}
        if union:
            return wire, lambda value, path, ctx: None if value is None else convert(value, path, ctx)
        return wire, lambda value, path, ctx: origin(convert(v, f"{path}[{i}]", ctx) for i, v in enumerate(value))
    if not (isinstance(tp, type) and issubclass(tp, Part)):
        return tp, None
    if hasattr(tp, "_Wire"):
        return tp._Wire, lambda value, path, ctx: tp._from_wire(value, path)  # type: ignore[attr-defined]
    hints = typing.get_type_hints(tp, include_extras=True)
    fields = [(f.name, *_wire_form(hints[f.name]), _optional(f), f.required) for f in msgspec.structs.fields(tp)]
    fields = [field for field in fields if not field[0].startswith("_")]
    twin = msgspec.defstruct(
        f"{tp.__name__}Wire", [(n, w | None, None) if opt else (n, w) for n, w, _, opt, _ in fields], kw_only=True
    )

    def build(value: Any, path: str, ctx: dict[str, Any]) -> Any:
        kwargs = {}
        for field, _, convert, optional, required in fields:
            if (wire := getattr(value, field)) is None and optional and not required:
                continue  # absent or nil: the field's default
            kwargs[field] = wire if convert is None else convert(wire, f"{path}.{field}", ctx)
        return tp(**kwargs)

    return twin, build
