"""docs/protocol.md as a contract: the daemon driven with raw Zenoh and msgpack, and nothing of luvd's.

A robot author has only the page. So this suite imports no luvd module:
it runs ``luvd serve`` and two ``luvd sim-plug`` processes on a copy of
the embedded simulated rig, talks to them through zenoh-python and
msgpack, and checks what comes back against the page's tables: field
names, types, which are required, and the rules stated beside them.
"""

from __future__ import annotations

import re
import signal
import uuid
from typing import Any

import msgpack
import pytest
import zenoh

from tests.conformance.conftest import CODES, HANG_S, RIG, Daemon, first, next_status

HEX32 = re.compile(r"[0-9a-f]{32}")
STATES = {"starting", "idle", "capturing", "degraded", "stopping"}


def image_ok(image: dict[str, Any]) -> None:
    """An image map as the Images table says."""
    assert set(image) >= {"enc", "shape", "dtype", "data"}
    assert image["enc"] in ("raw", "png") and image["dtype"] in ("uint8", "uint16")
    shape = image["shape"]
    assert len(shape) in (2, 3) and all(type(n) is int and 1 <= n <= 16384 for n in shape)
    if image["enc"] == "raw":
        size = 1 if image["dtype"] == "uint8" else 2
        for n in shape:
            size *= n
        assert type(image["data"]) is bytes and len(image["data"]) == size


def request(**fields: Any) -> dict[str, Any]:
    return {"v": 1, "robot": "conf-bot", "request_id": f"conf:{uuid.uuid4().hex}", **fields}


def test_a_capture_answers_the_success_reply_and_publishes_the_pair_of_the_tables(daemon: Daemon) -> None:
    meta = {"task": "towel", "episode": 17, "pose": [0.5, -1.25], "nested": {"a": None, "b": [True, b"\x00"]}}
    sub = daemon.session.declare_subscriber(f"luv/{RIG}/pair/conf-bot/*")
    try:
        body = request(meta=meta, deadline_ms=8000)
        replies = daemon.get(f"luv/{RIG}/capture/conf-bot", msgpack.packb(body))
        assert len(replies) == 1 and replies[0].ok is not None
        assert str(replies[0].ok.key_expr) == f"luv/{RIG}/capture/conf-bot"  # the key the get was sent on
        reply = msgpack.unpackb(replies[0].ok.payload.to_bytes())
        assert reply["v"] == 1 and reply["ok"] is True
        assert reply["request_id"] == body["request_id"] and reply["robot"] == "conf-bot"
        assert HEX32.fullmatch(reply["pair_id"]) and type(reply["seq"]) is int and reply["seq"] >= 0
        assert reply["key"] == f"luv/{RIG}/pair/conf-bot/{reply['seq']}"
        assert reply["cameras"] == ["cam0"]
        assert set(reply["timings"]) >= {"queued_ms", "std_ms", "uv_ms", "cycle_ms", "total_ms"}
        assert all(type(v) is float for v in reply["timings"].values())
        assert reply["attempts"] >= 1 and reply["coalesced"] >= 1
        sample = first(sub, "pair on the reply's key")
    finally:
        sub.undeclare()
    assert str(sample.key_expr) == reply["key"]
    pair = msgpack.unpackb(sample.payload.to_bytes())
    assert pair["v"] == 1 and pair["pair_id"] == reply["pair_id"] and pair["seq"] == reply["seq"]
    assert pair["rig"] == RIG and pair["robot"] == "conf-bot" and pair["request_id"] == body["request_id"]
    assert pair["meta"] == meta  # its values unchanged
    assert pair["t_request"] <= pair["t_published"]
    assert pair["coalesced_with"] == []
    assert {name: light["role"] for name, light in pair["lights"].items()} == {"uv": "uv", "white": "white"}
    shot = pair["cameras"]["cam0"]
    image_ok(shot["std"])
    for image in shot["uv"]:
        image_ok(image)
    assert len(shot["uv"]) == len(shot["uv_exposures"]) == len(shot["t_uv"]) >= 1
    assert set(shot["verify"]) >= {"white_ratio", "uv_ratio", "motion"}
    # The UV exposures follow the std one; t_uv follows uv, not time (the page says so).
    assert all(t > shot["t_std"] for t in shot["t_uv"])
    assert reply["seq"] > 2**32  # seq needs 64 bits: it starts at the daemon's start in unix ms


BAD = [
    ("not msgpack", None, b"\xc1\xc1", "msgpack", None),
    ("not a map", None, msgpack.packb([1, 2]), "map", None),
    ("no v", {"robot": "conf-bot", "request_id": "e1"}, None, "'v'", "e1"),
    ("v 2", {"v": 2, "robot": "conf-bot", "request_id": "e1"}, None, "v=2", "e1"),
    ("unknown field", request(deadline=5, request_id="e1"), None, "deadline_ms", "e1"),
    ("int field name", {**request(request_id="e1"), 7: 1}, None, "str", "e1"),
    ("another robot", request(robot="other-bot", request_id="e1"), None, "'robot'", "e1"),
    ("bad robot name", request(robot="a/b", request_id="e1"), None, "robot", "e1"),
    ("bad request id", request(request_id="a b"), None, "request_id", None),
    ("cameras empty", request(cameras=[], request_id="e1"), None, "cameras", "e1"),
    ("cameras twice", request(cameras=["cam0", "cam0"], request_id="e1"), None, "cameras", "e1"),
    ("unknown camera", request(cameras=["nope"], request_id="e1"), None, "nope", "e1"),
    ("meta not a map", request(meta=[1], request_id="e1"), None, "meta", "e1"),
    (
        "meta 9 deep",
        request(meta={"a": {"a": {"a": {"a": {"a": {"a": {"a": {"a": {}}}}}}}}}, request_id="e1"),
        None,
        "meta",
        "e1",
    ),
    ("meta int key", request(meta={"a": {1: 2}}, request_id="e1"), None, "meta.a", "e1"),
    ("meta too big", request(meta={"b": b"x" * 5000}, request_id="e1"), None, "4096", "e1"),
    ("deadline 0", request(deadline_ms=0, request_id="e1"), None, "deadline_ms", "e1"),
    ("deadline float", request(deadline_ms=5.0, request_id="e1"), None, "deadline_ms", "e1"),
    ("deadline too long", request(deadline_ms=120_001, request_id="e1"), None, "deadline_ms", "e1"),
    ("over 64 KiB", request(meta={"b": b"x" * 70_000}, request_id="e1"), None, "65536", None),
]


@pytest.mark.parametrize(("case", "body", "raw", "word", "echoed"), BAD, ids=[b[0] for b in BAD])
def test_every_decoding_rule_is_an_invalid_request_naming_the_field(
    daemon: Daemon, case: str, body: Any, raw: bytes | None, word: str, echoed: str | None
) -> None:
    ok, answer = daemon.ask(body, raw=raw)
    assert not ok
    assert answer["v"] == 1 and answer["ok"] is False and answer["code"] == "INVALID_REQUEST"
    assert word in answer["message"], answer
    assert answer["request_id"] == echoed  # the echo rule


def test_a_wildcard_capture_key_is_refused_and_a_deadline_that_cannot_be_met_says_so(daemon: Daemon) -> None:
    replies = daemon.get(f"luv/{RIG}/capture/*", msgpack.packb(request()))
    assert len(replies) == 1 and replies[0].err is not None
    assert msgpack.unpackb(replies[0].err.payload.to_bytes())["code"] == "INVALID_REQUEST"
    ok, answer = daemon.ask(request(deadline_ms=1))
    assert not ok and answer["code"] == "DEADLINE_EXCEEDED" and answer["code"] in CODES


def test_status_and_live_frames_hold_the_fields_of_their_tables(daemon: Daemon) -> None:
    status = next_status(daemon, lambda s: True)
    required = {"v", "rig", "version", "state", "t", "uptime_s", "queue", "lights", "cameras", "uv_on"}
    assert required | {"pairs_published", "errors"} <= set(status)
    assert status["state"] in STATES and type(status["uv_on"]) is bool
    assert set(status["queue"]) >= {"length", "per_robot"}
    for light in status["lights"].values():
        assert light["role"] in ("uv", "white") and type(light["reachable"]) is bool
    assert all(set(c) >= {"ok", "warnings"} for c in status["cameras"].values())
    assert set(status["errors"]) <= CODES
    sub = daemon.session.declare_subscriber(f"luv/{RIG}/live/cam0")
    try:
        sample = first(sub, "live frame")
    finally:
        sub.undeclare()
    frame = msgpack.unpackb(sample.payload.to_bytes())
    assert frame["v"] == 1 and frame["rig"] == RIG and frame["camera"] == "cam0"
    assert frame["lighting"] == "white" and type(frame["seq"]) is int
    image_ok(frame["image"])


def test_a_daemon_that_stops_says_stopping_last_and_drops_its_token(daemon: Daemon) -> None:
    sub = daemon.session.declare_subscriber(f"luv/{RIG}/status")
    token = daemon.session.liveliness().declare_subscriber(f"luv/{RIG}/@daemon")
    try:
        daemon.proc.send_signal(signal.SIGTERM)
        assert daemon.proc.wait(HANG_S) == 0
        states = []
        while (sample := sub.try_recv()) is not None:
            states.append(msgpack.unpackb(sample.payload.to_bytes())["state"])
        assert states and states[-1] == "stopping", states
        first(token, "end of the daemon's token", lambda event: event.kind == zenoh.SampleKind.DELETE)
    finally:
        sub.undeclare()
        token.undeclare()
