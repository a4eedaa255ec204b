"""The echo rule for error replies, and the sender a refused request is logged under."""

from __future__ import annotations

import msgpack
import pytest

from luvd.capture.intake import claimed_robot, request_id_of
from luvd.protocol import MAX_REQUEST_BYTES


def pack(obj: object) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def entries(*items: object) -> bytes:
    """A map of ``items`` (key, value, key, value...) as msgpack, duplicates kept."""
    return bytes([0x80 | len(items) // 2]) + b"".join(pack(x) for x in items)


@pytest.mark.parametrize(
    ("payload", "echoed"),
    [
        (pack({"v": 2, "robot": 7, "request_id": "r-1", "junk": [1]}), "r-1"),  # the rest may be anything
        (pack({1: 2, "request_id": "r-1"}), "r-1"),  # a key that is no str does not hide the id
        (pack({"request_id": "r-1", "meta": {3: {}}}), "r-1"),
        (entries("request_id", "a", "request_id", "a"), None),  # two entries: ambiguous, even if equal
        (pack({"request_id": "a b"}), None),  # not a valid id
        (pack({"request_id": "a\nb"}), None),
        (pack({"request_id": b"r-1"}), None),  # bin, not str
        (pack({"request_id": "r" * 129}), None),
        (pack({"robot": "a"}), None),
        (pack([{"request_id": "r-1"}]), None),  # not a map
        (pack({"request_id": "r-1"}) + b"\x00", None),  # not exactly one value
        (pack({"request_id": "r-1", "meta": {"blob": b"x" * MAX_REQUEST_BYTES}}), None),  # over the size limit
        (b"", None),
        (b"\xc1", None),
    ],
)
def test_an_error_reply_echoes_the_one_valid_request_id_of_a_readable_map(payload: bytes, echoed: str | None) -> None:
    assert request_id_of(payload) == echoed


def test_a_refused_request_is_logged_under_the_robot_it_names_if_that_is_a_name() -> None:
    assert claimed_robot(pack({"robot": "arm1", "request_id": 5})) == "arm1"
    assert claimed_robot(pack({"robot": "arm\n1"})) is None
    assert claimed_robot(entries("robot", "a", "robot", "b")) is None
    assert claimed_robot(b"\xc1") is None
