"""Names and key expressions: bad names never reach a key, keys parse back."""

from __future__ import annotations

from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from luvd.errors import InvalidRequest
from luvd.protocol import (
    INFER_KIND,
    ProtocolError,
    capture_key,
    capture_selector,
    daemon_token_key,
    label_key,
    labels_selector,
    live_key,
    live_selector,
    pair_key,
    pairs_selector,
    parse_capture_key,
    parse_label_key,
    parse_pair_key,
    parse_worker_token_key,
    pred_key,
    pred_quality_key,
    pred_quality_selector,
    pred_selector,
    status_key,
    validate_name,
    worker_status_key,
    worker_status_selector,
    worker_token_key,
    worker_tokens_selector,
)
from tests.protocol.helpers import BAD_NAMES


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
    assert capture_key("lab", "arm-1") == "luv/lab/capture/arm-1"
    assert capture_selector("lab") == "luv/lab/capture/**"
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


KEY_BUILDERS = [
    (capture_key, ("R",)),
    (capture_key, ("lab", "R")),
    (capture_selector, ("R",)),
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


def test_a_capture_key_names_its_rig_and_robot_and_the_shared_key_none() -> None:
    assert parse_capture_key("luv/lab/capture/arm-1") == ("lab", "arm-1")
    assert parse_capture_key("luv/lab/capture") == ("lab", None)


@pytest.mark.parametrize(
    "key",
    [
        "luv/lab/capture/*",
        "luv/lab/capture/**",
        "luv/lab/capture/a/b",
        "luv/**",
        "luv/lab/pair/a/1",
        "luv/lab/capture/",
    ],
)
def test_a_wildcard_or_deeper_key_is_no_capture_key(key: str) -> None:
    with pytest.raises(ProtocolError, match="is not a capture key"):
        parse_capture_key(key)
