"""Wire protocol v1: names, keys, strict request decoding, message round trips."""

from __future__ import annotations

from typing import Any

import msgpack
import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from luvd import errors
from luvd.errors import (
    ERROR_CLASSES,
    WIRE_CODES,
    CaptureError,
    InvalidRequest,
    LuvdError,
)
from luvd.protocol import (
    MAX_REQUEST_BYTES,
    PROTOCOL_VERSION,
    CameraShot,
    CameraStatus,
    CaptureReply,
    CaptureRequest,
    EncodedImage,
    ErrorReply,
    LightStatus,
    LiveFrame,
    PairMessage,
    ProtocolError,
    QueueStatus,
    Status,
    capture_key,
    daemon_token_key,
    decode_capture_request,
    decode_image,
    decode_reply,
    encode_image,
    label_key,
    live_key,
    live_selector,
    pair_key,
    pairs_selector,
    pred_key,
    status_key,
    validate_name,
    worker_token_key,
)

LIMITS = {"max_meta_bytes": 4096, "max_deadline_ms": 120_000}

BAD_NAMES = [
    "a/b",
    "*",
    "**",
    "$*",
    "a$*",
    "",
    "x" * 65,
    "robot$",
    "a b",
    " a",
    "rôbot",
    "ロボ",
    "a\n",
    "a.b",
    "a:b",
    "@daemon",
]


def pack(obj: object) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def valid_map(**changes: Any) -> dict[str, Any]:
    m: dict[str, Any] = {
        "v": 1,
        "robot": "arm-1",
        "request_id": "arm-1:000123",
        "cameras": ["cam0", "cam1"],
        "meta": {"task": "towel", "pose": [0.1, 0.2, 0.3], "episode": 17},
        "deadline_ms": 5000,
    }
    m.update(changes)
    return m


def without(key: str) -> dict[str, Any]:
    m = valid_map()
    del m[key]
    return m


def reject(data: bytes, *fragments: str) -> str:
    with pytest.raises(InvalidRequest) as info:
        decode_capture_request(data, **LIMITS)
    reason = str(info.value)
    for fragment in fragments:
        assert fragment in reason, f"{fragment!r} not in reason {reason!r}"
    assert info.value.code == "INVALID_REQUEST"
    return reason


# ---------------------------------------------------------------- names, keys


@pytest.mark.parametrize("name", ["a", "A", "0", "-", "_", "arm-1", "cam_0", "x" * 64, "Robot-7_b"])
def test_valid_names_pass(name: str) -> None:
    assert validate_name("robot", name) == name


@pytest.mark.parametrize("name", BAD_NAMES)
def test_bad_names_raise_with_kind_and_value(name: str) -> None:
    with pytest.raises(InvalidRequest) as info:
        validate_name("camera", name)
    reason = str(info.value)
    assert "camera" in reason
    assert repr(name)[:20] in reason


@pytest.mark.parametrize("value", [None, 5, True, b"arm", ["arm"], 1.5])
def test_non_str_names_raise(value: object) -> None:
    with pytest.raises(InvalidRequest, match="rig name must be a str"):
        validate_name("rig", value)


def test_long_bad_name_is_truncated_in_reason() -> None:
    with pytest.raises(InvalidRequest) as info:
        validate_name("robot", "/" * 10_000)
    assert len(str(info.value)) < 300


def test_keys() -> None:
    assert capture_key("lab") == "luv/lab/capture"
    assert pair_key("lab", "arm-1", 42) == "luv/lab/pair/arm-1/42"
    assert pairs_selector("lab") == "luv/lab/pair/*/*"
    assert pairs_selector("lab", "arm-1") == "luv/lab/pair/arm-1/*"
    assert live_key("lab", "cam0") == "luv/lab/live/cam0"
    assert live_selector("lab") == "luv/lab/live/*"
    assert status_key("lab") == "luv/lab/status"
    assert daemon_token_key("lab") == "luv/lab/@daemon"
    assert label_key("lab", "arm-1", 7) == "luv/lab/label/arm-1/7"
    assert pred_key("lab", "cam0") == "luv/lab/pred/cam0"
    assert worker_token_key("lab", "labeller", "w1") == "luv/lab/@worker/labeller/w1"


# Every key builder, with a marker where each name goes.
KEY_BUILDERS = [
    (capture_key, ("R",)),
    (pair_key, ("R", "arm", 1)),
    (pair_key, ("lab", "R", 1)),
    (pairs_selector, ("R",)),
    (pairs_selector, ("lab", "R")),
    (live_key, ("R", "cam0")),
    (live_key, ("lab", "R")),
    (live_selector, ("R",)),
    (status_key, ("R",)),
    (daemon_token_key, ("R",)),
    (label_key, ("R", "arm", 1)),
    (label_key, ("lab", "R", 1)),
    (pred_key, ("R", "cam0")),
    (pred_key, ("lab", "R")),
    (worker_token_key, ("R", "labeller", "w1")),
    (worker_token_key, ("lab", "R", "w1")),
    (worker_token_key, ("lab", "labeller", "R")),
]


@pytest.mark.parametrize("bad", BAD_NAMES)
@pytest.mark.parametrize(("builder", "args"), KEY_BUILDERS, ids=lambda x: getattr(x, "__name__", str(x)))
def test_bad_names_never_reach_a_key(builder: Any, args: tuple[Any, ...], bad: str) -> None:
    good = builder(*["x" if a == "R" else a for a in args])
    assert good.startswith(("luv/x/", "luv/lab/"))
    with pytest.raises(InvalidRequest):
        builder(*[bad if a == "R" else a for a in args])


@pytest.mark.parametrize("seq", [-1, True, 1.0, "1", None])
@pytest.mark.parametrize("builder", [pair_key, label_key])
def test_bad_seq_never_reaches_a_key(builder: Any, seq: object) -> None:
    with pytest.raises(InvalidRequest, match="seq"):
        builder("lab", "arm", seq)


@given(st.text(max_size=80))
def test_any_text_is_a_valid_name_or_rejected(text: str) -> None:
    try:
        key = live_key("lab", text)
    except InvalidRequest:
        return
    assert key == f"luv/lab/live/{text}"
    assert not set(text) - set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-")
    assert 1 <= len(text) <= 64


# ---------------------------------------------------------------- capture request


def test_request_round_trip_full() -> None:
    request = CaptureRequest(
        robot="arm-1",
        request_id="arm-1:000123",
        cameras=["cam0", "cam1"],
        meta={"task": "towel", "pose": [0.1, 0.2], "blob": b"\x00\xff", "nested": {"a": None, "b": True}},
        deadline_ms=5000,
    )
    decoded = decode_capture_request(request.encode(), **LIMITS)
    assert decoded == request
    assert CaptureRequest.decode(request.encode()) == request


def test_request_round_trip_minimal_leaves_optional_fields_out() -> None:
    request = CaptureRequest(robot="arm-1", request_id="r1")
    assert msgpack.unpackb(request.encode()) == {"v": 1, "robot": "arm-1", "request_id": "r1"}
    decoded = decode_capture_request(request.encode(), **LIMITS)
    assert decoded == request
    assert decoded.cameras is None and decoded.meta == {} and decoded.deadline_ms is None


def test_request_accepts_nil_for_optional_fields() -> None:
    decoded = decode_capture_request(pack(valid_map(cameras=None, meta=None, deadline_ms=None)), **LIMITS)
    assert decoded.cameras is None and decoded.meta == {} and decoded.deadline_ms is None


def test_request_accepts_bytearray_and_memoryview() -> None:
    data = pack(valid_map())
    assert decode_capture_request(bytearray(data), **LIMITS) == decode_capture_request(memoryview(data), **LIMITS)


def test_request_limits_are_inclusive() -> None:
    meta = {"k": "x" * 100}
    size = len(pack(meta))
    ok = decode_capture_request(pack(valid_map(meta=meta, deadline_ms=777)), max_meta_bytes=size, max_deadline_ms=777)
    assert ok.meta == meta and ok.deadline_ms == 777
    reject_at = {"max_meta_bytes": size - 1, "max_deadline_ms": 777}
    with pytest.raises(InvalidRequest, match="meta"):
        decode_capture_request(pack(valid_map(meta=meta)), **reject_at)
    with pytest.raises(InvalidRequest, match="deadline_ms"):
        decode_capture_request(pack(valid_map(deadline_ms=778)), max_meta_bytes=4096, max_deadline_ms=777)


STRICT_CASES: list[tuple[str, bytes, tuple[str, ...]]] = [
    ("garbage", b"\xc1\xc1\xc1", ("msgpack",)),
    ("empty", b"", ("msgpack",)),
    ("truncated", pack(valid_map())[:-5], ("msgpack",)),
    ("trailing-bytes", pack(valid_map()) + b"\x00", ("msgpack",)),
    ("non-map-array", pack([1, 2, 3]), ("map", "array")),
    ("non-map-int", pack(7), ("map", "int")),
    ("non-map-str", pack("robot"), ("map", "str")),
    ("missing-v", pack(without("v")), ("'v'",)),
    ("v-2", pack(valid_map(v=2)), ("v=2", "v1")),
    ("v-0", pack(valid_map(v=0)), ("v=0",)),
    ("v-str", pack(valid_map(v="1")), ("'v'", "str")),
    ("v-bool", pack(valid_map(v=True)), ("'v'", "bool")),
    ("v-float", pack(valid_map(v=1.0)), ("'v'", "float")),
    ("unknown-field-typo", pack(valid_map(deadline=5000)), ("'deadline'", "deadline_ms")),
    ("unknown-field", pack(valid_map(priority=1)), ("'priority'",)),
    ("bin-field-name", pack({**valid_map(), b"robot": "x"}), ("field names must be str",)),
    ("int-map-key", b"\x81\x01\x01", ("msgpack",)),
    ("missing-robot", pack(without("robot")), ("'robot'",)),
    ("missing-request-id", pack(without("request_id")), ("'request_id'",)),
    ("robot-int", pack(valid_map(robot=5)), ("robot", "int")),
    ("robot-nil", pack(valid_map(robot=None)), ("robot", "nil")),
    ("robot-bin", pack(valid_map(robot=b"arm")), ("robot", "bin")),
    ("request-id-int", pack(valid_map(request_id=12)), ("request_id", "int")),
    ("request-id-empty", pack(valid_map(request_id="")), ("request_id",)),
    ("request-id-long", pack(valid_map(request_id="r" * 129)), ("request_id",)),
    ("request-id-slash", pack(valid_map(request_id="a/b")), ("request_id", "'a/b'")),
    ("request-id-space", pack(valid_map(request_id="a b")), ("request_id",)),
    ("cameras-str", pack(valid_map(cameras="cam0")), ("cameras", "str")),
    ("cameras-map", pack(valid_map(cameras={"cam0": 1})), ("cameras", "map")),
    ("cameras-empty", pack(valid_map(cameras=[])), ("cameras", "empty")),
    ("cameras-duplicate", pack(valid_map(cameras=["cam0", "cam1", "cam0"])), ("cameras", "'cam0'", "more than once")),
    ("camera-bad-name", pack(valid_map(cameras=["cam0", "cam/1"])), ("cameras", "camera", "'cam/1'")),
    ("camera-wildcard", pack(valid_map(cameras=["**"])), ("cameras", "'**'")),
    ("camera-int", pack(valid_map(cameras=[0])), ("cameras", "int")),
    ("too-many-cameras", pack(valid_map(cameras=[f"c{i}" for i in range(65)])), ("cameras", "65")),
    ("meta-array", pack(valid_map(meta=[1, 2])), ("meta", "array")),
    ("meta-str", pack(valid_map(meta="x")), ("meta", "str")),
    ("meta-ext", pack(valid_map(meta={"t": msgpack.ExtType(5, b"x")})), ("meta.t", "ext")),
    ("meta-timestamp", pack(valid_map(meta={"t": msgpack.Timestamp(1, 0)})), ("meta.t", "ext")),
    ("meta-nested-bin-key", pack(valid_map(meta={"a": {b"k": 1}})), ("meta.a", "str keys")),
    ("meta-bin-key", pack(valid_map(meta={b"k": 1})), ("meta", "str keys")),
    ("meta-too-deep", pack(valid_map(meta={"a": [[[[[[[[1]]]]]]]]})), ("meta", "deeper")),
    ("meta-oversized", pack(valid_map(meta={"blob": b"x" * 5000})), ("meta", "4096")),
    ("deadline-zero", pack(valid_map(deadline_ms=0)), ("deadline_ms", "positive")),
    ("deadline-negative", pack(valid_map(deadline_ms=-5)), ("deadline_ms", "positive")),
    ("deadline-too-large", pack(valid_map(deadline_ms=120_001)), ("deadline_ms", "120000")),
    ("deadline-huge", pack(valid_map(deadline_ms=2**64 - 1)), ("deadline_ms",)),
    ("deadline-bool", pack(valid_map(deadline_ms=True)), ("deadline_ms", "bool")),
    ("deadline-float", pack(valid_map(deadline_ms=5000.0)), ("deadline_ms", "float")),
    ("deadline-str", pack(valid_map(deadline_ms="5000")), ("deadline_ms", "str")),
    ("huge-payload", pack(valid_map(meta={"blob": b"x" * MAX_REQUEST_BYTES})), ("bytes", str(MAX_REQUEST_BYTES))),
    ("deep-nesting", b"\x91" * 50_000 + b"\x00", ("msgpack",)),
    ("duplicate-key", b"\x84\xa1v\x01\xa5robot\xa1a\xaarequest_id\xa1r\xa5robot\xa1b", ("duplicate", "'robot'")),
    ("array-length-bomb", b"\xdd\xff\xff\xff\xff", ("msgpack",)),
]


@pytest.mark.parametrize(("data", "fragments"), [c[1:] for c in STRICT_CASES], ids=[c[0] for c in STRICT_CASES])
def test_strict_request_decoding(data: bytes, fragments: tuple[str, ...]) -> None:
    reject(data, *fragments)


@pytest.mark.parametrize("name", BAD_NAMES)
def test_bad_robot_names_are_rejected_by_name(name: str) -> None:
    reason = reject(pack(valid_map(robot=name)), "robot")
    assert repr(name)[:20] in reason


def test_request_must_be_bytes() -> None:
    with pytest.raises(InvalidRequest, match="bytes"):
        decode_capture_request("not bytes", **LIMITS)  # type: ignore[arg-type]


def test_requests_built_in_python_are_checked_too() -> None:
    with pytest.raises(InvalidRequest, match="robot"):
        CaptureRequest(robot="a/b", request_id="r")
    with pytest.raises(InvalidRequest, match="deadline_ms"):
        CaptureRequest(robot="a", request_id="r", deadline_ms=0)
    with pytest.raises(InvalidRequest, match="cameras"):
        CaptureRequest(robot="a", request_id="r", cameras=["c", "c"])
    with pytest.raises(InvalidRequest, match="meta"):
        CaptureRequest(robot="a", request_id="r", meta={"big": 2**70})


# Strategies for msgpack values and for valid requests.
scalars = (
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**63), max_value=2**64 - 1)
    | st.floats(allow_nan=False)
    | st.text(max_size=20)
    | st.binary(max_size=20)
)
msgpack_values = st.recursive(
    scalars,
    lambda children: (
        st.lists(children, max_size=4)
        | st.dictionaries(st.text(max_size=8) | st.binary(max_size=4), children, max_size=4)
    ),
    max_leaves=12,
)
meta_values = st.recursive(
    scalars,
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=10,
)
names = st.from_regex(r"[A-Za-z0-9_-]{1,64}", fullmatch=True)
request_ids = st.from_regex(r"[A-Za-z0-9_.:-]{1,128}", fullmatch=True)
requests = st.builds(
    CaptureRequest,
    robot=names,
    request_id=request_ids,
    cameras=st.none() | st.lists(names, min_size=1, max_size=5, unique=True),
    meta=st.dictionaries(st.text(max_size=10), meta_values, max_size=5),
    deadline_ms=st.none() | st.integers(min_value=1, max_value=120_000),
)
field_names = st.sampled_from(["v", "robot", "request_id", "cameras", "meta", "deadline_ms", "deadline", "x"])
near_valid = st.dictionaries(field_names, st.just(1) | st.just("arm") | st.just(["cam0"]) | msgpack_values, max_size=7)


def decodes_or_rejects(data: bytes) -> None:
    try:
        request = decode_capture_request(data, **LIMITS)
    except InvalidRequest as exc:
        assert str(exc)
    else:
        assert isinstance(request, CaptureRequest)


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=300))
def test_any_bytes_decode_or_raise_invalid_request(data: bytes) -> None:
    decodes_or_rejects(data)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(msgpack_values)
def test_any_msgpack_value_decodes_or_raises_invalid_request(value: object) -> None:
    decodes_or_rejects(pack(value))


@settings(max_examples=500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(near_valid)
def test_any_near_valid_map_decodes_or_raises_invalid_request(value: dict[str, Any]) -> None:
    decodes_or_rejects(pack(value))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(requests)
def test_any_valid_request_round_trips(request: CaptureRequest) -> None:
    decoded = decode_capture_request(request.encode(), max_meta_bytes=MAX_REQUEST_BYTES, max_deadline_ms=120_000)
    assert decoded == request


# ---------------------------------------------------------------- replies


def make_reply(**changes: Any) -> CaptureReply:
    fields: dict[str, Any] = {
        "request_id": "arm-1:000123",
        "robot": "arm-1",
        "pair_id": "0123456789abcdef0123456789abcdef",
        "seq": 42,
        "key": "luv/lab/pair/arm-1/42",
        "cameras": ["cam0", "cam1"],
        "timings": {"queued_ms": 1.5, "std_ms": 120.0, "uv_ms": 300.25, "cycle_ms": 450.0, "total_ms": 452.0},
        "attempts": 2,
        "coalesced": 3,
    }
    fields.update(changes)
    return CaptureReply(**fields)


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


def test_protocol_error_is_a_luvd_error_with_its_own_code() -> None:
    assert issubclass(ProtocolError, LuvdError) and not issubclass(ProtocolError, CaptureError)
    assert ProtocolError.code == "PROTOCOL"
    with pytest.raises(ProtocolError, match="msgpack"):
        decode_reply(b"\xc1")


def test_success_and_error_decoders_check_ok() -> None:
    with pytest.raises(ProtocolError):
        CaptureReply.decode(ErrorReply(request_id=None, code="QUEUE_FULL", message="m").encode())
    with pytest.raises(ProtocolError):
        ErrorReply.decode(make_reply().encode())


# ---------------------------------------------------------------- images

rng = np.random.default_rng(1)


def random_image(shape: tuple[int, ...], dtype: Any = np.uint8) -> np.ndarray:
    return rng.integers(0, np.iinfo(dtype).max, size=shape, endpoint=True, dtype=dtype)


@pytest.mark.parametrize("enc", ["raw", "png"])
@pytest.mark.parametrize(
    ("shape", "dtype"),
    [
        ((36, 64, 3), np.uint8),
        ((36, 64), np.uint8),
        ((36, 64, 1), np.uint8),
        ((36, 64, 4), np.uint8),
        ((36, 64, 3), np.uint16),
        ((36, 64), np.uint16),
    ],
)
def test_image_round_trip_is_exact(enc: str, shape: tuple[int, ...], dtype: Any) -> None:
    image = random_image(shape, dtype)
    wire = encode_image(image, enc)
    assert wire["enc"] == enc and wire["shape"] == list(shape) and wire["dtype"] == np.dtype(dtype).name
    assert type(wire["data"]) is bytes
    back = decode_image(msgpack.unpackb(pack(wire)))
    assert back.shape == image.shape and back.dtype == image.dtype
    assert np.array_equal(back, image)


@settings(max_examples=60, deadline=None)
@given(
    st.sampled_from(["raw", "png"]),
    st.sampled_from([np.uint8, np.uint16]),
    st.tuples(st.integers(1, 17), st.integers(1, 17), st.sampled_from([None, 1, 3, 4])),
    st.data(),
)
def test_any_image_round_trips_exactly(
    enc: str, dtype: Any, dims: tuple[int, int, int | None], data: st.DataObject
) -> None:
    shape = dims[:2] if dims[2] is None else dims
    image = data.draw(arrays(dtype, shape))
    back = decode_image(msgpack.unpackb(pack(encode_image(image, enc))))
    assert back.shape == image.shape and back.dtype == image.dtype and np.array_equal(back, image)


def test_png_is_a_real_png_and_raw_is_little_endian_c_order() -> None:
    image = np.zeros((2, 3), dtype=np.uint16)
    image[0, 1] = 0x0102
    raw = encode_image(image, "raw")["data"]
    assert raw[2:4] == b"\x02\x01" and len(raw) == 12
    assert encode_image(random_image((4, 4, 3)), "png")["data"].startswith(b"\x89PNG\r\n\x1a\n")


def test_non_contiguous_arrays_encode() -> None:
    image = random_image((20, 30, 3))[::2, ::-1]
    for enc in ("raw", "png"):
        assert np.array_equal(decode_image(encode_image(image, enc)), image)


@pytest.mark.parametrize("enc", ["jpeg", "jpg", "RAW", ""])
def test_no_lossy_or_unknown_encodings(enc: str) -> None:
    with pytest.raises(ValueError):
        encode_image(random_image((4, 4, 3)), enc)


@pytest.mark.parametrize(
    "array",
    [
        np.zeros((4, 4), np.float32),
        np.zeros((4, 4), np.int16),
        np.zeros((4, 4, 2), np.uint8),
        np.zeros((4,), np.uint8),
        np.zeros((0, 4, 3), np.uint8),
        np.zeros((2, 2, 2, 2), np.uint8),
    ],
)
def test_encode_image_rejects_unsupported_arrays(array: np.ndarray) -> None:
    with pytest.raises(ProtocolError):
        encode_image(array, "raw")


def test_raw_decode_is_a_read_only_view() -> None:
    back = decode_image(encode_image(random_image((4, 5, 3)), "raw"))
    assert not back.flags.writeable


def image_map(**changes: Any) -> dict[str, Any]:
    wire = encode_image(random_image((6, 8, 3)), "raw")
    wire.update(changes)
    return wire


def png_map(image: np.ndarray, **changes: Any) -> dict[str, Any]:
    wire = encode_image(image, "png")
    wire.update(changes)
    return wire


@pytest.mark.parametrize(
    ("wire", "fragment"),
    [
        (image_map(shape=[6, 8]), "needs 48"),
        (image_map(shape=[6, 8, 1]), "needs 48"),
        (image_map(shape=[6, 8, 4]), "needs 192"),
        (image_map(dtype="uint16"), "needs 288"),
        (image_map(data=image_map()["data"][:-1]), "143 bytes"),
        (image_map(enc="jpeg"), "enc"),
        (image_map(dtype="float32"), "dtype"),
        (image_map(dtype="int8"), "dtype"),
        (image_map(shape=[6, 8, 2]), "shape"),
        (image_map(shape=[6, 8, 3, 1]), "shape"),
        (image_map(shape=[0, 8, 3]), "shape"),
        (image_map(shape=[6]), "shape"),
        (image_map(shape=[6, True, 3]), "shape"),
        (image_map(shape="6x8"), "shape"),
        (image_map(shape=[16384, 16384, 4], dtype="uint16"), "limit"),
        (image_map(data="not bytes"), "data"),
        ({"enc": "raw", "shape": [1, 1]}, "dtype"),
        (png_map(random_image((6, 8, 3)), shape=[8, 6, 3]), "PNG is 6 x 8"),
        (png_map(random_image((6, 8, 3)), shape=[6, 8]), "PNG decodes"),
        (png_map(random_image((6, 8, 3)), shape=[6, 8, 3], dtype="uint16"), "PNG decodes"),
        (png_map(random_image((6, 8), np.uint16), dtype="uint8"), "PNG decodes"),
        (image_map(enc="png"), "not a PNG"),
        (
            png_map(
                random_image((6, 8, 3)),
                data=b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00\x00\x00\x08\x00\x00\x00\x06garbage",
            ),
            "decoded",
        ),
    ],
)
def test_decode_image_rejects_mismatches(wire: dict[str, Any], fragment: str) -> None:
    with pytest.raises(ProtocolError, match=fragment):
        decode_image(wire)


def png_still_compressed(wire: dict[str, Any]) -> EncodedImage:
    """What ``pixels=False`` makes of one wire image (through a pair, the public way in)."""
    pair = make_pair()
    body = pair.to_map("png")
    body["cameras"]["cam1"]["std"] = wire
    image = PairMessage.decode(msgpack.packb(body), pixels=False).cameras["cam1"].std
    assert isinstance(image, EncodedImage)
    return image


def chunk_offset(data: bytes, kind: bytes) -> int:
    at = 8
    while data[at + 4 : at + 8] != kind:
        at += 12 + int.from_bytes(data[at : at + 4], "big")
    return at


def corrupt_header(data: bytes) -> bytes:
    """The interlace byte flipped: the header still parses, but its CRC no longer holds."""
    return data[:28] + bytes([data[28] ^ 1]) + data[29:]


@pytest.mark.parametrize(
    ("shape", "dtype"), [((6, 8, 3), np.uint8), ((6, 8), np.uint8), ((6, 8, 1), np.uint16), ((6, 8, 4), np.uint8)]
)
def test_a_png_kept_compressed_is_the_same_file_and_decodes_to_the_same_pixels(
    shape: tuple[int, ...], dtype: Any
) -> None:
    array = random_image(shape, dtype)
    wire = encode_image(array, "png")
    image = png_still_compressed(wire)
    assert image.data == wire["data"] and image.shape == shape and image.dtype == np.dtype(dtype).name
    assert np.array_equal(image.decode(), array)
    # Out again: as the same PNG, or as raw pixels.
    assert encode_image(image, "png")["data"] == wire["data"]
    assert decode_image(encode_image(image, "raw")).tobytes() == array.tobytes()


@pytest.mark.parametrize(
    ("wire", "fragment"),
    [
        (png_map(random_image((6, 8, 3)), shape=[8, 6, 3]), "PNG is 6 x 8"),
        (png_map(random_image((6, 8, 3)), shape=[6, 8]), "colour type 2"),
        (png_map(random_image((6, 8, 3)), dtype="uint16"), "bit depth 8"),
        (png_map(random_image((6, 8), np.uint16), dtype="uint8"), "bit depth 16"),
        (image_map(enc="png"), "not a PNG"),
    ],
)
def test_a_png_kept_compressed_is_still_checked_against_its_header(wire: dict[str, Any], fragment: str) -> None:
    with pytest.raises(ProtocolError, match=fragment):
        png_still_compressed(wire)


def test_a_png_kept_compressed_must_be_whole_and_have_an_intact_header() -> None:
    data = encode_image(random_image((6, 8, 3)), "png")["data"]
    with pytest.raises(ProtocolError, match="header fails its CRC"):
        png_still_compressed(png_map(random_image((6, 8, 3)), data=corrupt_header(data)))
    for cut in (chunk_offset(data, b"IEND"), len(data) - 1):
        with pytest.raises(ProtocolError, match="truncated"):
            png_still_compressed(png_map(random_image((6, 8, 3)), data=data[:cut]))


def test_pixels_false_leaves_raw_images_as_arrays() -> None:
    pair = make_pair()
    back = PairMessage.decode(pair.encode("raw"), pixels=False)
    assert_pairs_equal(pair, back)
    assert all(isinstance(shot.std, np.ndarray) for shot in back.cameras.values())


# ---------------------------------------------------------------- pair


def make_shot(fused: bool = True, n_uv: int = 3) -> CameraShot:
    return CameraShot(
        std=random_image((24, 32, 3)),
        t_std=1_700_000_000.125,
        std_exposure=100.0,
        std_gain=20.0,
        uv=[random_image((24, 32, 3)) for _ in range(n_uv)],
        uv_exposures=[100.0, 60.0, 20.0][:n_uv],
        uv_gain=20.0,
        t_uv=[1_700_000_000.5 + i * 0.1 for i in range(n_uv)],
        white_balance_k=4600 if fused else None,
        uv_fused=random_image((24, 32), np.uint16) if fused else None,
        verify={"white_ratio": 0.97, "uv_ratio": 0.21, "motion": 0.8},
    )


def make_pair() -> PairMessage:
    return PairMessage(
        pair_id="0123456789abcdef0123456789abcdef",
        seq=42,
        rig="lab",
        robot="arm-1",
        request_id="arm-1:000123",
        meta={"task": "towel", "pose": [0.1, 0.2]},
        t_request=1_700_000_000.0,
        t_published=1_700_000_001.0,
        coalesced_with=["arm-2"],
        lights={"uv": {"role": "uv"}, "white": {"role": "white"}},
        cameras={"cam0": make_shot(fused=True), "cam1": make_shot(fused=False, n_uv=1)},
    )


def assert_pairs_equal(a: PairMessage, b: PairMessage) -> None:
    for name in (
        "v",
        "pair_id",
        "seq",
        "rig",
        "robot",
        "request_id",
        "meta",
        "t_request",
        "t_published",
        "coalesced_with",
        "lights",
    ):
        assert getattr(a, name) == getattr(b, name), name
    assert a.cameras.keys() == b.cameras.keys()
    for cam in a.cameras:
        x, y = a.cameras[cam], b.cameras[cam]
        assert np.array_equal(x.std, y.std) and x.std.dtype == y.std.dtype
        assert len(x.uv) == len(y.uv) and all(np.array_equal(p, q) for p, q in zip(x.uv, y.uv))
        assert (x.uv_fused is None) == (y.uv_fused is None)
        if x.uv_fused is not None:
            assert np.array_equal(x.uv_fused, y.uv_fused) and x.uv_fused.dtype == y.uv_fused.dtype
        for name in (
            "t_std",
            "std_exposure",
            "std_gain",
            "uv_exposures",
            "uv_gain",
            "t_uv",
            "white_balance_k",
            "verify",
        ):
            assert getattr(x, name) == getattr(y, name), name


@pytest.mark.parametrize("enc", ["raw", "png"])
def test_pair_round_trip(enc: str) -> None:
    pair = make_pair()
    data = pair.encode(enc)
    back = PairMessage.decode(data)
    assert_pairs_equal(pair, back)
    assert back.key == "luv/lab/pair/arm-1/42"
    assert msgpack.unpackb(data)["cameras"]["cam0"]["std"]["enc"] == enc


def test_pair_with_a_different_image_does_not_compare_equal() -> None:
    pair = make_pair()
    other = PairMessage.decode(pair.encode())
    other.cameras["cam0"].uv[1] = other.cameras["cam0"].uv[1] + 1
    with pytest.raises(AssertionError):
        assert_pairs_equal(pair, other)


def test_coalesced_pairs_encode_each_shot_once(monkeypatch: pytest.MonkeyPatch) -> None:
    from luvd.protocol import images as image_module

    calls: list[str] = []
    real = image_module.encode_image

    def counting(array: np.ndarray, enc: str) -> dict[str, Any]:
        calls.append(enc)
        return real(array, enc)

    monkeypatch.setattr(image_module, "encode_image", counting)
    pair = make_pair()
    twin = PairMessage(
        **{
            **{
                k: getattr(pair, k)
                for k in ("pair_id", "seq", "rig", "request_id", "t_request", "t_published", "lights", "cameras")
            },
            "robot": "arm-2",
        }
    )
    images = sum(1 + len(shot.uv) + (shot.uv_fused is not None) for shot in pair.cameras.values())
    first = pair.encode("png")
    twin.encode("png")
    assert calls == ["png"] * images
    pair.encode("raw")
    assert calls.count("raw") == images
    assert pair.encode("png") == first


def test_numpy_scalars_are_encoded_as_floats() -> None:
    shot = make_shot()
    shot = CameraShot(
        **{
            **{k: getattr(shot, k) for k in ("std", "uv", "t_uv", "uv_fused", "white_balance_k")},
            "t_std": np.float64(1.5),
            "std_exposure": np.float32(100),
            "std_gain": np.int64(20),
            "uv_exposures": [np.float32(100.0), np.float32(60.0), np.float32(20.0)],
            "uv_gain": np.float32(2),
            "verify": {"white_ratio": np.float32(0.5), "uv_ratio": np.float64(0.25), "motion": np.float32(1)},
        }
    )
    pair = PairMessage(
        **{
            **{k: getattr(make_pair(), k) for k in ("pair_id", "seq", "rig", "robot", "request_id", "lights")},
            "t_request": np.float64(1.0),
            "t_published": np.float32(2.0),
            "cameras": {"cam0": shot},
        }
    )
    back = PairMessage.decode(pair.encode()).cameras["cam0"]
    assert back.verify == {"white_ratio": 0.5, "uv_ratio": 0.25, "motion": 1.0}
    assert back.uv_exposures == [100.0, 60.0, 20.0] and back.std_gain == 20.0
    reply = make_reply(timings={k: np.float32(1.5) for k in ("queued_ms", "std_ms", "uv_ms", "cycle_ms", "total_ms")})
    assert decode_reply(reply.encode()).timings["uv_ms"] == 1.5


def test_messages_with_images_compare_by_identity() -> None:
    pair = make_pair()
    assert pair == pair and pair != make_pair()  # noqa: PLR0124 - reflexivity is what is tested
    assert pair != msgspec.structs.replace(pair)  # same fields, another message
    assert make_shot() != make_shot()
    assert make_live() != make_live()  # a field-wise == would raise on the arrays


def test_pair_decoder_ignores_unknown_fields_but_not_unknown_v() -> None:
    pair = make_pair()
    wire = pair.to_map()
    wire["future"] = [1, 2]
    wire["cameras"]["cam0"]["exposure_unit"] = "us"
    wire["cameras"]["cam0"]["verify"]["hue"] = 0.1
    wire["lights"]["uv"]["watts"] = 30
    assert_pairs_equal(pair, PairMessage.decode(pack(wire)))
    wire["v"] = 2
    with pytest.raises(ProtocolError, match="v=2"):
        PairMessage.decode(pack(wire))


def test_pair_optional_fields_may_be_absent() -> None:
    wire = make_pair().to_map()
    del (
        wire["meta"],
        wire["coalesced_with"],
        wire["cameras"]["cam0"]["uv_fused"],
        wire["cameras"]["cam0"]["white_balance_k"],
    )
    back = PairMessage.decode(pack(wire))
    assert back.meta == {} and back.coalesced_with == [] and back.cameras["cam0"].uv_fused is None


def mutate_pair(change: Any) -> bytes:
    wire = make_pair().to_map()
    change(wire)
    return pack(wire)


@pytest.mark.parametrize(
    ("change", "fragment"),
    [
        (lambda w: w.pop("pair_id"), "pair_id"),
        (lambda w: w.update(seq=-1), "seq"),
        (lambda w: w.update(rig="a/b"), "rig"),
        (lambda w: w.update(cameras={}), "cameras"),
        (lambda w: w["cameras"].update({"c*": w["cameras"]["cam0"]}), "camera"),
        (lambda w: w["lights"]["uv"].update(role="infrared"), "role"),
        (lambda w: w["cameras"]["cam0"]["t_uv"].pop(), "t_uv"),
        (lambda w: w["cameras"]["cam0"]["uv"].clear(), "uv"),
        (lambda w: w["cameras"]["cam0"]["verify"].pop("motion"), "motion"),
        (lambda w: w["cameras"]["cam0"].update(t_std="now"), "t_std"),
        (lambda w: w["cameras"]["cam0"]["std"].update(shape=[1, 1, 3]), "std"),
        (lambda w: w.update(meta={"t": msgpack.ExtType(1, b"")}), "meta"),
    ],
)
def test_bad_pairs_raise_protocol_error(change: Any, fragment: str) -> None:
    with pytest.raises(ProtocolError, match=fragment):
        PairMessage.decode(mutate_pair(change))


# ---------------------------------------------------------------- live, status


def make_live(**changes: Any) -> LiveFrame:
    fields: dict[str, Any] = {
        "rig": "lab",
        "camera": "cam0",
        "seq": 9,
        "t": 1_700_000_000.5,
        "exposure": 100.0,
        "gain": 20.0,
        "image": random_image((24, 32, 3)),
    }
    fields.update(changes)
    return LiveFrame(**fields)


@pytest.mark.parametrize("enc", ["raw", "png"])
def test_live_frame_round_trip(enc: str) -> None:
    frame = make_live()
    back = LiveFrame.decode(frame.encode(enc))
    assert (back.rig, back.camera, back.seq, back.t, back.lighting, back.exposure, back.gain) == (
        "lab",
        "cam0",
        9,
        1_700_000_000.5,
        "white",
        100.0,
        20.0,
    )
    assert np.array_equal(back.image, frame.image)
    assert back.key == "luv/lab/live/cam0"


def test_live_frame_is_never_uv() -> None:
    with pytest.raises(ProtocolError, match="lighting"):
        make_live(lighting="uv")
    wire = make_live().to_map() | {"lighting": "uv"}
    with pytest.raises(ProtocolError, match="lighting"):
        LiveFrame.decode(pack(wire))


def test_live_frame_ignores_unknown_fields_rejects_unknown_v() -> None:
    wire = make_live().to_map() | {"fps": 10.0}
    assert LiveFrame.decode(pack(wire)).seq == 9
    with pytest.raises(ProtocolError, match="v=3"):
        LiveFrame.decode(pack(wire | {"v": 3}))
    with pytest.raises(ProtocolError, match="gain"):
        LiveFrame.decode(pack(wire | {"gain": True}))


def make_status(**changes: Any) -> Status:
    fields: dict[str, Any] = {
        "rig": "lab",
        "version": "0.1.0",
        "state": "capturing",
        "t": 1_700_000_000.0,
        "uptime_s": 12.5,
        "queue": QueueStatus(length=3, per_robot={"arm-1": 2, "arm-2": 1}),
        "lights": {
            "uv": LightStatus(role="uv", on=True, reachable=True, deadman=True),
            "white": LightStatus(role="white", on=None, reachable=False, deadman=None),
        },
        "cameras": {"cam0": CameraStatus(ok=True, warnings=["white balance is not settable"])},
        "uv_on": True,
        "pairs_published": 17,
        "errors": {"SCENE_MOVED": 2},
        "last_cycle_ms": 450.5,
        "pairs_per_robot": {"arm-1": 12, "arm-2": 5},
        "verification_failures": {"SCENE_MOVED": 3, "LIGHTING_NOT_VERIFIED": 1},
    }
    fields.update(changes)
    return Status(**fields)


@pytest.mark.parametrize("last", [450.5, None])
def test_status_round_trip(last: float | None) -> None:
    status = make_status(last_cycle_ms=last)
    assert Status.decode(status.encode()) == status


def test_status_ignores_unknown_fields_rejects_bad_ones() -> None:
    wire = make_status().to_map()
    wire["load"] = 0.5
    wire["lights"]["uv"]["watts"] = 30
    assert Status.decode(pack(wire)) == make_status()
    for change, fragment in [
        ({"state": "sleeping"}, "state"),
        ({"v": 0}, "v=0"),
        ({"uv_on": 1}, "uv_on"),
        ({"queue": {"length": 1}}, "per_robot"),
        ({"cameras": {"cam0": {"ok": True, "warnings": [1]}}}, "warnings"),
        ({"lights": {"uv": {"role": "uv", "on": "yes", "reachable": True}}}, "on"),
        ({"errors": {"SCENE_MOVED": 1.5}}, "errors"),
        ({"pairs_per_robot": {"arm-1": "many"}}, "pairs_per_robot"),
        ({"pairs_per_robot": {"bad robot": 1}}, "pairs_per_robot"),
        ({"verification_failures": [1]}, "verification_failures"),
    ]:
        with pytest.raises(ProtocolError, match=fragment):
            Status.decode(pack(wire | change))


def test_status_from_a_daemon_without_per_robot_counts_decodes_them_empty() -> None:
    wire = make_status().to_map()
    del wire["pairs_per_robot"], wire["verification_failures"]
    decoded = Status.decode(pack(wire))
    assert decoded.pairs_per_robot == {} and decoded.verification_failures == {}


DAEMON_DECODERS = [decode_reply, PairMessage.decode, LiveFrame.decode, Status.decode]


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.binary(max_size=200)
    | msgpack_values.map(pack)
    | msgpack_values.map(lambda v: pack({"v": 1, "ok": True, "x": v}))
)
def test_daemon_message_decoders_raise_only_protocol_error(data: bytes) -> None:
    for decoder in DAEMON_DECODERS:
        try:
            decoder(data)
        except ProtocolError:
            pass


# ---------------------------------------------------------------- labels, labeller status

from luvd.protocol import (  # the label section keeps its own imports
    CameraLabels,
    ClassLabels,
    LabellerStatus,
    LabelMessage,
    labels_selector,
    parse_label_key,
    parse_pair_key,
    parse_worker_token_key,
    worker_status_key,
    worker_status_selector,
    worker_tokens_selector,
)


def test_label_and_worker_keys() -> None:
    assert labels_selector("lab") == "luv/lab/label/*/*"
    assert labels_selector("lab", "arm-1") == "luv/lab/label/arm-1/*"
    assert worker_tokens_selector("lab", "labeller") == "luv/lab/@worker/labeller/*"
    assert worker_status_key("lab", "labeller", "w1") == "luv/lab/worker/labeller/w1/status"
    assert worker_status_selector("lab", "labeller") == "luv/lab/worker/labeller/*/status"


@pytest.mark.parametrize("bad", BAD_NAMES)
@pytest.mark.parametrize(
    ("builder", "args"),
    [
        (labels_selector, ("R",)),
        (labels_selector, ("lab", "R")),
        (worker_tokens_selector, ("R", "labeller")),
        (worker_tokens_selector, ("lab", "R")),
        (worker_status_key, ("R", "labeller", "w1")),
        (worker_status_key, ("lab", "R", "w1")),
        (worker_status_key, ("lab", "labeller", "R")),
        (worker_status_selector, ("R", "labeller")),
        (worker_status_selector, ("lab", "R")),
    ],
    ids=lambda x: getattr(x, "__name__", str(x)),
)
def test_bad_names_never_reach_a_label_or_worker_key(builder: Any, args: tuple[Any, ...], bad: str) -> None:
    builder(*["x" if a == "R" else a for a in args])
    with pytest.raises(InvalidRequest):
        builder(*[bad if a == "R" else a for a in args])


def test_keys_parse_back() -> None:
    assert parse_pair_key(pair_key("lab", "arm-1", 42)) == ("lab", "arm-1", 42)
    assert parse_label_key(label_key("lab", "arm-1", 0)) == ("lab", "arm-1", 0)
    assert parse_pair_key(pair_key("lab", "a", 2**64 - 1)) == ("lab", "a", 2**64 - 1)
    assert parse_worker_token_key(worker_token_key("lab", "labeller", "w-1")) == ("lab", "labeller", "w-1")


@pytest.mark.parametrize(
    "key",
    [
        "luv/lab/pair/arm/007",
        "luv/lab/pair/arm/-1",
        "luv/lab/pair/arm/x",
        "luv/lab/pair/arm/",
        "luv/lab/pair/arm/1/2",
        "luv/lab/label/arm/1",
        "luv/lab/pair/a*/1",
        f"luv/lab/pair/arm/{2**64}",
        "luv/lab/pair/arm/1 ",
        7,
    ],
)
def test_malformed_pair_keys_raise_protocol_error(key: Any) -> None:
    with pytest.raises(ProtocolError, match="not a pair key"):
        parse_pair_key(key)


def test_malformed_token_keys_raise_protocol_error() -> None:
    for key in [
        "luv/lab/@worker/labeller",
        "luv/lab/@daemon",
        "luv/lab/@worker/labeller/a/b",
        "luv/lab/worker/labeller/a",
    ]:
        with pytest.raises(ProtocolError, match="worker token"):
            parse_worker_token_key(key)


def make_mask(shape: tuple[int, int] = (24, 32)) -> np.ndarray:
    mask = np.zeros(shape, np.uint8)
    mask[3:9, 4:14] = 255
    mask[15:20, 20:31] = 255
    return mask


def make_class(kind: str = "mask", empty: bool = False) -> ClassLabels:
    mask = np.zeros((24, 32), np.uint8) if empty else make_mask()
    return ClassLabels.from_mask(
        mask,
        kind=kind,
        area=0 if empty else 60 + 55,
        bbox=None if empty else (4, 3, 27, 17),
        keypoints=((8.5, 5.5), (25.0, 17.0)) if kind == "keypoints" and not empty else (),
        contrast=1.0 if empty else 4.25,
        saturated=0.0 if empty else 0.125,
        count_ok=None if kind == "mask" else (not empty),
    )


def make_label(**changes: Any) -> LabelMessage:
    fields: dict[str, Any] = {
        "pair_id": "0123456789abcdef0123456789abcdef",
        "seq": 42,
        "rig": "lab",
        "robot": "arm-1",
        "worker": "gpu-box_1",
        "labeller_version": "0.1.0",
        "threshold_hash": "e445a034a9ead41e",
        "hdr": "best",
        "t_labelled": 1_700_000_002.5,
        "label_ms": 7.25,
        "cameras": {
            "cam0": CameraLabels(
                shape=(24, 32),
                classes={"cable": make_class(), "towel_corner": make_class("keypoints")},
                fuse_ms=1.5,
                label_ms=2.5,
            ),
            "cam1": CameraLabels(shape=(24, 32), classes={"cable": make_class(empty=True)}, fuse_ms=0.0, label_ms=1.0),
        },
    }
    fields.update(changes)
    return LabelMessage(**fields)


def assert_labels_equal(a: LabelMessage, b: LabelMessage) -> None:
    for name in (
        "v",
        "pair_id",
        "seq",
        "rig",
        "robot",
        "worker",
        "labeller_version",
        "threshold_hash",
        "hdr",
        "t_labelled",
        "label_ms",
    ):
        assert getattr(a, name) == getattr(b, name), name
    assert a.cameras.keys() == b.cameras.keys()
    for cam in a.cameras:
        x, y = a.cameras[cam], b.cameras[cam]
        assert (x.shape, x.fuse_ms, x.label_ms) == (y.shape, y.fuse_ms, y.label_ms)
        assert x.classes.keys() == y.classes.keys()
        for name in x.classes:
            p, q = x.classes[name], y.classes[name]
            for f in ("kind", "shape", "mask_png", "area", "bbox", "keypoints", "contrast", "saturated", "count_ok"):
                assert getattr(p, f) == getattr(q, f), f"{cam}.{name}.{f}"
            assert np.array_equal(p.mask(), q.mask())


def test_label_round_trip_keeps_masks_exact() -> None:
    label = make_label()
    back = LabelMessage.decode(label.encode())
    assert_labels_equal(label, back)
    assert back.key == "luv/lab/label/arm-1/42"
    assert np.array_equal(back.cameras["cam0"].classes["cable"].mask(), make_mask())
    assert not back.cameras["cam1"].classes["cable"].mask().any()
    wire = msgpack.unpackb(label.encode())
    mask = wire["cameras"]["cam0"]["classes"]["cable"]["mask"]
    assert (mask["enc"], mask["shape"], mask["dtype"]) == ("png", [24, 32], "uint8")
    assert mask["data"].startswith(b"\x89PNG\r\n\x1a\n")
    assert wire["cameras"]["cam0"]["classes"]["towel_corner"]["keypoints"] == [[8.5, 5.5], [25.0, 17.0]]
    assert wire["cameras"]["cam1"]["classes"]["cable"]["bbox"] is None


def test_label_decoder_ignores_unknown_fields_but_not_unknown_v() -> None:
    wire = make_label().to_map()
    wire["gpu"] = "none"
    wire["cameras"]["cam0"]["exposures_used"] = [0, 1]
    wire["cameras"]["cam0"]["classes"]["cable"]["length_px"] = 120.5
    assert_labels_equal(make_label(), LabelMessage.decode(pack(wire)))
    with pytest.raises(ProtocolError, match="v=2"):
        LabelMessage.decode(pack(wire | {"v": 2}))


def mutate_label(change: Any) -> bytes:
    wire = make_label().to_map()
    change(wire)
    return pack(wire)


def cable(w: dict[str, Any]) -> dict[str, Any]:
    return w["cameras"]["cam0"]["classes"]["cable"]


@pytest.mark.parametrize(
    ("change", "fragment"),
    [
        (lambda w: w.pop("pair_id"), "pair_id"),
        (lambda w: w.update(seq=True), "seq"),
        (lambda w: w.update(worker="w/1"), "worker"),
        (lambda w: w.update(hdr="median"), "hdr"),
        (lambda w: w.update(threshold_hash=""), "threshold_hash"),
        (lambda w: w.update(label_ms="fast"), "label_ms"),
        (lambda w: w.update(cameras={}), "cameras"),
        (lambda w: w["cameras"].update({"c*": w["cameras"]["cam0"]}), "camera"),
        (lambda w: w["cameras"]["cam0"]["classes"].update({"a b": cable(w)}), "class"),
        (lambda w: w["cameras"]["cam0"].update(shape=[24]), "shape"),
        (lambda w: w["cameras"]["cam0"].update(shape=[12, 32]), "mask on a"),
        (lambda w: cable(w).update(kind="polygon"), "kind"),
        (lambda w: cable(w)["mask"].update(enc="raw"), "png"),
        (lambda w: cable(w)["mask"].update(dtype="uint16"), "uint8"),
        (lambda w: cable(w)["mask"].update(shape=[24, 31]), "PNG is 24 x 32"),
        (lambda w: cable(w)["mask"].update(data=b"\x89PNG junk"), "not a PNG"),
        (lambda w: cable(w)["mask"].update(data="png"), "bin"),
        (
            lambda w: cable(w)["mask"].update(data=encode_image(np.zeros((24, 32, 3), np.uint8), "png")["data"]),
            "greyscale",
        ),
        (lambda w: cable(w).update(area=-1), "area"),
        (lambda w: cable(w).update(area=24 * 32 + 1), "area"),
        (lambda w: cable(w).update(area=1.0), "area"),
        (lambda w: cable(w).update(bbox=None), "bbox"),
        (lambda w: cable(w).update(bbox=[4, 3, 27]), "bbox"),
        (lambda w: cable(w).update(bbox=[30, 3, 27, 17]), "within"),
        (lambda w: cable(w).update(bbox=[4, 3, 0, 17]), "within"),
        (lambda w: cable(w).update(keypoints=[[1.0, 2.0]]), "empty for a class of kind 'mask'"),
        (lambda w: w["cameras"]["cam0"]["classes"]["towel_corner"].update(keypoints=[[1.0]]), "keypoints"),
        (lambda w: w["cameras"]["cam0"]["classes"]["towel_corner"].update(keypoints=[[99.0, 1.0]]), "keypoints"),
        (lambda w: cable(w).update(contrast=float("nan")), "contrast"),
        (lambda w: cable(w).update(saturated=1.5), "saturated"),
        (lambda w: cable(w).update(count_ok=1), "count_ok"),
        (lambda w: cable(w).pop("keypoints"), "keypoints"),
    ],
)
def test_bad_labels_raise_protocol_error(change: Any, fragment: str) -> None:
    with pytest.raises(ProtocolError, match=fragment):
        LabelMessage.decode(mutate_label(change))


def test_label_area_zero_needs_no_box_and_a_box_needs_area() -> None:
    with pytest.raises(ProtocolError, match="nil when 'area' is 0"):
        ClassLabels.from_mask(make_mask(), kind="mask", area=0, bbox=(4, 3, 27, 17))


def test_a_mask_with_other_values_is_refused_when_decompressed() -> None:
    grey = make_mask()
    grey[0, 0] = 128
    labels = ClassLabels.from_mask(grey, kind="mask", area=116, bbox=(0, 0, 31, 20))
    back = LabelMessage.decode(
        make_label(cameras={"cam0": CameraLabels(shape=(24, 32), classes={"c": labels})}).encode()
    )
    with pytest.raises(ProtocolError, match="only 0 and 255"):
        back.cameras["cam0"].classes["c"].mask()


def test_from_mask_refuses_what_is_not_a_mask() -> None:
    for bad in [np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4), np.uint16), [[0, 255]]]:
        with pytest.raises(ProtocolError, match="2-D uint8"):
            ClassLabels.from_mask(bad, kind="mask", area=0, bbox=None)  # type: ignore[arg-type]


def make_worker_status(**changes: Any) -> LabellerStatus:
    fields: dict[str, Any] = {
        "rig": "lab",
        "worker": "w1",
        "version": "0.1.0",
        "state": "behind",
        "t": 1_700_000_000.0,
        "uptime_s": 3.5,
        "peers": ["w1", "w2"],
        "received": 20,
        "owned": 11,
        "taken_over": 2,
        "labelled": 8,
        "skipped": 1,
        "failed": 1,
        "behind": 1,
        "expired": 0,
        "dropped": {"behind": 1, "overflow": 3},
        "queued": 0,
        "queue_limit": 4,
        "window": 9,
        "last_label_ms": 6.5,
    }
    fields.update(changes)
    return LabellerStatus(**fields)


@pytest.mark.parametrize("last", [6.5, None])
def test_labeller_status_round_trip(last: float | None) -> None:
    status = make_worker_status(last_label_ms=last)
    assert LabellerStatus.decode(status.encode()) == status
    assert status.dropped_total == 4


def test_labeller_status_ignores_unknown_fields_rejects_bad_ones() -> None:
    wire = make_worker_status().to_map()
    wire["gpu_mem"] = 0
    assert LabellerStatus.decode(pack(wire)) == make_worker_status()
    for change, fragment in [
        ({"state": "idle"}, "state"),
        ({"v": 9}, "v=9"),
        ({"labelled": -1}, "labelled"),
        ({"behind": True}, "behind"),
        ({"peers": ["w/1"]}, "peers"),
        ({"dropped": {"behind": 1.0}}, "dropped"),
        ({"dropped": {1: 1}}, "map key"),
        ({"queue_limit": 0}, "queue_limit"),
        ({"worker": "*"}, "worker"),
    ]:
        with pytest.raises(ProtocolError, match=fragment):
            LabellerStatus.decode(pack(wire | change))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.binary(max_size=200)
    | msgpack_values.map(pack)
    | msgpack_values.map(lambda v: pack({"v": 1, "cameras": {"c": v}}))
)
def test_label_decoders_raise_only_protocol_error(data: bytes) -> None:
    for decoder in (LabelMessage.decode, LabellerStatus.decode):
        try:
            decoder(data)
        except ProtocolError:
            pass


# ---------------------------------------------------------------- live inference

from luvd.protocol import (  # the inference section keeps its own imports
    INFER_KIND,
    InferStatus,
    PredClass,
    PredMessage,
    PredQuality,
    pred_quality_key,
    pred_quality_selector,
    pred_selector,
)


def test_pred_keys() -> None:
    assert pred_key("lab", "cam0") == "luv/lab/pred/cam0"
    assert pred_selector("lab") == "luv/lab/pred/*"
    assert pred_quality_key("lab", "arm-1", 42) == "luv/lab/pred/quality/arm-1/42"
    assert pred_quality_selector("lab") == "luv/lab/pred/quality/*/*"
    assert pred_quality_selector("lab", "arm-1") == "luv/lab/pred/quality/arm-1/*"
    assert worker_status_key("lab", INFER_KIND, "cam0") == "luv/lab/worker/infer/cam0/status"
    for bad in BAD_NAMES:
        with pytest.raises(InvalidRequest):
            pred_quality_key("lab", bad, 1)
    with pytest.raises(InvalidRequest):
        pred_quality_key("lab", "arm-1", -1)


def make_pred(**changes: Any) -> PredMessage:
    fields: dict[str, Any] = {
        "rig": "lab",
        "camera": "cam0",
        "seq": 17,
        "t": 1_700_000_000.25,
        "t_pred": 1_700_000_000.3,
        "worker": "cam0",
        "model": "cable-v3",
        "model_hash": "0123456789abcdef",
        "task": "keypoints",
        "threshold": 0.5,
        "shape": (24, 32),
        "classes": {
            "cable": PredClass.from_mask(make_mask(), score=0.97),
            "corner": PredClass.from_mask(
                np.zeros((24, 32), np.uint8), score=0.25, keypoints=((8.5, 5.5), (31.0, 0.0))
            ),
        },
        "infer_ms": 34.5,
        "total_ms": 41.0,
        "skipped": 3,
    }
    fields.update(changes)
    return PredMessage(**fields)


def assert_preds_equal(a: PredMessage, b: PredMessage) -> None:
    for name in (
        "v",
        "rig",
        "camera",
        "seq",
        "t",
        "t_pred",
        "worker",
        "model",
        "model_hash",
        "task",
        "threshold",
        "shape",
        "infer_ms",
        "total_ms",
        "skipped",
    ):
        assert getattr(a, name) == getattr(b, name), name
    assert a.classes.keys() == b.classes.keys()
    for name in a.classes:
        p, q = a.classes[name], b.classes[name]
        assert (p.shape, p.mask_png, p.area, p.score, p.keypoints) == (
            q.shape,
            q.mask_png,
            q.area,
            q.score,
            q.keypoints,
        )
        assert np.array_equal(p.mask(), q.mask())


def test_pred_round_trip_keeps_masks_exact() -> None:
    pred = make_pred()
    back = PredMessage.decode(pred.encode())
    assert_preds_equal(pred, back)
    assert back.key == "luv/lab/pred/cam0" and back.latency_ms == pytest.approx(50.0)
    assert back.classes["cable"].area == 115 and np.array_equal(back.classes["cable"].mask(), make_mask())
    wire = msgpack.unpackb(pred.encode())
    mask = wire["classes"]["cable"]["mask"]
    assert (mask["enc"], mask["shape"], mask["dtype"]) == ("png", [24, 32], "uint8")
    assert wire["classes"]["corner"]["keypoints"] == [[8.5, 5.5], [31.0, 0.0]] and wire["t"] == 1_700_000_000.25


def test_pred_decoder_ignores_unknown_fields_but_not_unknown_v() -> None:
    wire = make_pred().to_map()
    wire["gpu"] = "none"
    wire["classes"]["cable"]["logit_mean"] = 1.5
    del wire["skipped"]  # optional: 0 when absent
    assert_preds_equal(make_pred(skipped=0), PredMessage.decode(pack(wire)))
    with pytest.raises(ProtocolError, match="v=2"):
        PredMessage.decode(pack(wire | {"v": 2}))


def mutate_pred(change: Any) -> bytes:
    wire = make_pred().to_map()
    change(wire)
    return pack(wire)


def pcable(w: dict[str, Any]) -> dict[str, Any]:
    return w["classes"]["cable"]


@pytest.mark.parametrize(
    ("change", "fragment"),
    [
        (lambda w: w.pop("t"), "'pred.t' is missing"),
        (lambda w: w.update(seq=-1), "seq"),
        (lambda w: w.update(seq=1.0), "seq"),
        (lambda w: w.update(camera="c/0"), "camera"),
        (lambda w: w.update(worker="*"), "worker"),
        (lambda w: w.update(model=""), "model"),
        (lambda w: w.update(model_hash="0123"), "model_hash"),
        (lambda w: w.update(task="detect"), "task"),
        (lambda w: w.update(threshold=1.5), "threshold"),
        (lambda w: w.update(t=float("inf")), "'t'"),
        (lambda w: w.update(shape=[24]), "shape"),
        (lambda w: w.update(shape=[12, 32]), "mask on a"),
        (lambda w: w.update(classes={}), "at least one class"),
        (lambda w: w["classes"].update({"a b": pcable(w)}), "class"),
        (lambda w: w.update(infer_ms=-1.0), "infer_ms"),
        (lambda w: w.update(skipped=-1), "skipped"),
        (lambda w: w.update(task="seg"), "predicts none"),
        (lambda w: pcable(w)["mask"].update(enc="raw"), "png"),
        (lambda w: pcable(w)["mask"].update(dtype="uint16"), "uint8"),
        (lambda w: pcable(w)["mask"].update(shape=[24, 31]), "PNG is 24 x 32"),
        (lambda w: pcable(w)["mask"].update(data=b"\x89PNG junk"), "not a PNG"),
        (
            lambda w: pcable(w)["mask"].update(data=encode_image(np.zeros((24, 32, 3), np.uint8), "png")["data"]),
            "greyscale",
        ),
        (lambda w: pcable(w).update(area=24 * 32 + 1), "area"),
        (lambda w: pcable(w).update(area=True), "area"),
        (lambda w: pcable(w).update(score=1.01), "score"),
        (lambda w: pcable(w).update(score=None), "score"),
        (lambda w: pcable(w).update(keypoints=[[1.0]]), "keypoints"),
        (lambda w: pcable(w).update(keypoints=[[99.0, 1.0]]), "keypoints"),
        (lambda w: pcable(w).update(keypoints=[[1.0, 1.0]] * 257), "at most 256"),
        (lambda w: pcable(w).pop("keypoints"), "keypoints"),
    ],
)
def test_bad_preds_raise_protocol_error(change: Any, fragment: str) -> None:
    with pytest.raises(ProtocolError, match=fragment):
        PredMessage.decode(mutate_pred(change))


def make_quality(**changes: Any) -> PredQuality:
    fields: dict[str, Any] = {
        "pair_id": "0123456789abcdef0123456789abcdef",
        "seq": 42,
        "rig": "lab",
        "robot": "arm-1",
        "worker": "cam0",
        "model": "cable-v3",
        "model_hash": "0123456789abcdef",
        "threshold": 0.5,
        "threshold_hash": "e445a034a9ead41e",
        "t": 1_700_000_003.0,
        "infer_ms": 70.5,
        "cameras": {"cam0": {"cable": 0.8125, "towel": None}, "cam1": {"cable": 0.5}},
        "miou": 0.65625,
    }
    fields.update(changes)
    return PredQuality(**fields)


@pytest.mark.parametrize("miou", [0.65625, None])
def test_pred_quality_round_trip(miou: float | None) -> None:
    quality = make_quality(miou=miou)
    assert PredQuality.decode(quality.encode()) == quality
    assert quality.key == "luv/lab/pred/quality/arm-1/42"


def test_pred_quality_ignores_unknown_fields_rejects_bad_ones() -> None:
    wire = make_quality().to_map()
    wire["dice"] = {"cam0": {}}
    assert PredQuality.decode(pack(wire)) == make_quality()
    for change, fragment in [
        ({"v": 9}, "v=9"),
        ({"pair_id": "XYZ"}, "pair_id"),
        ({"seq": True}, "seq"),
        ({"robot": "a/b"}, "robot"),
        ({"model_hash": "G" * 16}, "model_hash"),
        ({"threshold_hash": ""}, "threshold_hash"),
        ({"cameras": {}}, "cameras"),
        ({"cameras": {"c*": {}}}, "camera"),
        ({"cameras": {"cam0": {"cable": 1.5}}}, "cable"),
        ({"cameras": {"cam0": {"cable": "high"}}}, "cable"),
        ({"cameras": {"cam0": {"a b": 0.5}}}, "class"),
        ({"cameras": {"cam0": [0.5]}}, "map"),
        ({"miou": -0.1}, "miou"),
    ]:
        with pytest.raises(ProtocolError, match=fragment):
            PredQuality.decode(pack(wire | change))


def make_infer_status(**changes: Any) -> InferStatus:
    fields: dict[str, Any] = {
        "rig": "lab",
        "worker": "cam0",
        "version": "0.1.0",
        "state": "running",
        "t": 1_700_000_000.0,
        "uptime_s": 12.5,
        "camera": "cam0",
        "model": "cable-v3",
        "model_hash": "0123456789abcdef",
        "task": "seg",
        "threshold": 0.5,
        "frames_received": 120,
        "frames_predicted": 100,
        "frames_skipped": 18,
        "pairs_received": 4,
        "labels_received": 4,
        "quality_published": 3,
        "unmatched": 1,
        "malformed": 1,
        "failed": 1,
        "last_infer_ms": 35.5,
        "iou": {"cable": 0.75, "towel": None},
        "miou": 0.75,
        "quality_n": 3,
        "quality_window": 100,
    }
    fields.update(changes)
    return InferStatus(**fields)


@pytest.mark.parametrize(("last", "miou"), [(35.5, 0.75), (None, None)])
def test_infer_status_round_trip(last: float | None, miou: float | None) -> None:
    status = make_infer_status(last_infer_ms=last, miou=miou)
    assert InferStatus.decode(status.encode()) == status


def test_infer_status_ignores_unknown_fields_rejects_bad_ones() -> None:
    wire = make_infer_status().to_map()
    wire["gpu_mem"] = 0
    assert InferStatus.decode(pack(wire)) == make_infer_status()
    for change, fragment in [
        ({"state": "idle"}, "state"),
        ({"v": 9}, "v=9"),
        ({"frames_skipped": -1}, "frames_skipped"),
        ({"malformed": 1.0}, "malformed"),
        ({"quality_window": 0}, "quality_window"),
        ({"camera": "*"}, "camera"),
        ({"task": "detect"}, "task"),
        ({"iou": {"cable": 2.0}}, "cable"),
        ({"iou": [1]}, "iou"),
        ({"miou": "x"}, "miou"),
    ]:
        with pytest.raises(ProtocolError, match=fragment):
            InferStatus.decode(pack(wire | change))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.binary(max_size=200)
    | msgpack_values.map(pack)
    | msgpack_values.map(lambda v: pack({"v": 1, "classes": {"c": v}}))
    | msgpack_values.map(lambda v: pack({"v": 1, "cameras": {"c": v}, "iou": v}))
)
def test_inference_decoders_raise_only_protocol_error(data: bytes) -> None:
    for decoder in (PredMessage.decode, PredQuality.decode, InferStatus.decode):
        try:
            decoder(data)
        except ProtocolError:
            pass
