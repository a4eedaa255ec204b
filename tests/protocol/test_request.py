"""Capture requests: strict decoding with a reason per defect, and fuzzing of the decoder."""

from __future__ import annotations

from typing import Any

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from luvd.errors import InvalidRequest
from luvd.protocol import (
    MAX_REQUEST_BYTES,
    CaptureRequest,
    decode_capture_request,
)
from luvd.protocol import request as request_module
from tests.protocol.helpers import BAD_NAMES, examples, msgpack_values, pack, scalars

LIMITS = {"max_meta_bytes": 4096, "max_deadline_ms": 120_000}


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


def test_meta_nests_eight_containers_deep_counting_meta_and_empty_ones_but_no_scalar() -> None:
    def nested(levels: int, innermost: object) -> object:
        value = innermost
        for _ in range(levels - 1):
            value = {"a": value}
        return value

    # meta is level 1, and each map or array inside it one level more; a scalar is no level.
    for meta in (nested(8, {"k": 1}), nested(8, {"k": None}), nested(8, {}), nested(7, {"k": []}), nested(8, [1])):
        assert decode_capture_request(pack(valid_map(meta=meta)), **LIMITS).meta == meta
    for meta in (nested(8, {"k": {}}), nested(8, {"k": [1]}), nested(9, {})):
        with pytest.raises(InvalidRequest, match="deeper than 8 levels"):
            decode_capture_request(pack(valid_map(meta=meta)), **LIMITS)


def test_the_meta_limit_counts_the_bytes_as_sent() -> None:
    # As float32 the meta is 4,009 bytes; re-encoded as float64 it would be 7,209.
    meta = {"pose": [1.5] * 800}
    data = msgpack.packb(valid_map(meta=meta), use_single_float=True)
    sent = len(msgpack.packb(meta, use_single_float=True))
    assert decode_capture_request(data, max_meta_bytes=sent, max_deadline_ms=120_000).meta == meta
    with pytest.raises(InvalidRequest, match=f"'meta' is {sent} bytes"):
        decode_capture_request(data, max_meta_bytes=sent - 1, max_deadline_ms=120_000)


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
    ("int-map-key", pack({**valid_map(), 1: 1}), ("field names must be str", "int 1")),
    ("int-map-key-alone", b"\x81\x01\x01", ("no field 'v'",)),
    ("meta-int-key", pack(valid_map(meta={"a": {1: 2}})), ("meta.a", "str keys", "int 1")),
    ("meta-array-too-long", pack(valid_map(meta={"a": [0] * 4097})), ("meta.a", "4097 entries", "4096")),
    ("meta-map-too-long", pack(valid_map(meta={"a": {str(i): 0 for i in range(1025)}})), ("meta.a", "1025", "1024")),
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


@settings(max_examples=examples(500), deadline=None)
@given(st.binary(max_size=300))
def test_any_bytes_decode_or_raise_invalid_request(data: bytes) -> None:
    decodes_or_rejects(data)


@settings(max_examples=examples(300), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(msgpack_values)
def test_any_msgpack_value_decodes_or_raises_invalid_request(value: object) -> None:
    decodes_or_rejects(pack(value))


@settings(max_examples=examples(500), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(near_valid)
def test_any_near_valid_map_decodes_or_raises_invalid_request(value: dict[str, Any]) -> None:
    decodes_or_rejects(pack(value))


@settings(max_examples=examples(200), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(requests)
def test_any_valid_request_round_trips(request: CaptureRequest) -> None:
    decoded = decode_capture_request(request.encode(), max_meta_bytes=MAX_REQUEST_BYTES, max_deadline_ms=120_000)
    assert decoded == request


@settings(max_examples=examples(500), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(near_valid.map(pack), requests.map(CaptureRequest.encode), st.binary(max_size=64)))
def test_msgspec_vouches_only_for_what_the_reference_path_accepts_the_same(data: bytes) -> None:
    vouched = request_module._vouched(data)
    if vouched is not None:
        assert request_module._reference(data) == vouched
