"""docs/protocol.md as a contract: the daemon driven with raw Zenoh and msgpack, and nothing of luvd's.

A robot author has only the page. So this suite imports no luvd module:
it runs ``luvd serve`` and two ``luvd sim-plug`` processes on a copy of
the embedded simulated rig, talks to them through zenoh-python and
msgpack, and checks what comes back against the page's tables: field
names, types, which are required, and the rules stated beside them.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgpack
import pytest
import zenoh

REPO = Path(__file__).resolve().parents[2]
RIG = "sim"
HANG_S = 30.0
HEX32 = re.compile(r"[0-9a-f]{32}")
STATES = {"starting", "idle", "capturing", "degraded", "stopping"}
CODES = {"INVALID_REQUEST", "QUEUE_FULL", "DEADLINE_EXCEEDED", "LIGHTS_UNAVAILABLE", "CAMERA_UNAVAILABLE"}
CODES |= {"LIGHTING_NOT_VERIFIED", "SCENE_MOVED", "SHUTTING_DOWN", "INTERNAL"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def rig_file(tmp: Path, listen: int, uv: int, white: int) -> Path:
    """The embedded simulated rig on free ports, its world in ``tmp``, its status 4 times a second."""
    text = (REPO / "luvd" / "rigs" / "sim.toml").read_text()
    text = text.replace("tcp/127.0.0.1:7447", f"tcp/127.0.0.1:{listen}")
    text = text.replace("port = 19999", f"port = {uv}").replace("port = 19998", f"port = {white}")
    text = text.replace("\n[sim]\n", f'\n[sim]\nworld_dir = "{tmp / "world"}"\n', 1)
    text = text.replace("\n[publish]\n", "\n[publish]\nstatus_period_s = 0.25\n", 1)
    path = tmp / "rig.toml"
    path.write_text(text)
    return path


class Daemon:
    def __init__(self, session: zenoh.Session, proc: subprocess.Popen[bytes], log: Path) -> None:
        self.session, self.proc, self.log = session, proc, log

    def get(self, key: str, payload: bytes | None, timeout: float = HANG_S) -> list[zenoh.Reply]:
        return list(self.session.get(key, payload=payload, timeout=timeout))

    def ask(self, body: Any, robot: str = "conf-bot", *, raw: bytes | None = None) -> tuple[bool, dict[str, Any]]:
        """One request on ``robot``'s key: ``(ok, reply map)``; exactly one reply, and from the daemon."""
        payload = raw if raw is not None else msgpack.packb(body)
        replies = self.get(f"luv/{RIG}/capture/{robot}", payload)
        assert len(replies) == 1, replies
        reply = replies[0]
        sample = reply.ok if reply.ok is not None else reply.err
        assert sample is not None
        answer = msgpack.unpackb(sample.payload.to_bytes())
        return reply.ok is not None, answer


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Daemon]:
    tmp = tmp_path_factory.mktemp("conformance")
    (tmp / "world").mkdir()
    listen, uv, white = free_port(), free_port(), free_port()
    rig = rig_file(tmp, listen, uv, white)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    procs: list[subprocess.Popen[bytes]] = []
    log = tmp / "daemon.log"
    for alias, port in (("uv", uv), ("white", white)):
        procs.append(
            subprocess.Popen(
                [sys.executable, "-m", "luvd", "sim-plug", "--port", str(port), "--alias", alias]
                + ["--world", str(tmp / "world"), "--latency-ms", "40", "80", "--ramp-ms", "10"],
                env=env,
                stderr=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
            )
        )
    with open(log, "wb") as err:
        procs.append(
            subprocess.Popen([sys.executable, "-m", "luvd", "serve", "--config", str(rig)], env=env, stderr=err)
        )
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{listen}"]')
    config.insert_json5("scouting/multicast/enabled", "false")
    try:
        session = None
        deadline = time.monotonic() + HANG_S
        while session is None:
            try:
                session = zenoh.open(config)
            except zenoh.ZError:
                assert time.monotonic() < deadline, log.read_text()[-3000:]
                time.sleep(0.2)  # the daemon is still starting; it listens only once up
        # Ready when its token is visible and it reports idle (calibrated).
        while not any(r.ok is not None for r in session.liveliness().get(f"luv/{RIG}/@daemon", timeout=1.0)):
            assert time.monotonic() < deadline, log.read_text()[-3000:]
        d = Daemon(session, procs[-1], log)
        status = next_status(d, lambda s: s["state"] == "idle")
        assert status["rig"] == RIG
        yield d
    finally:
        for proc in reversed(procs):
            with contextlib.suppress(ProcessLookupError):
                proc.terminate()
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(15)
            if proc.poll() is None:
                proc.kill()
        if session is not None:
            session.close()


def next_status(d: Daemon, pred: Any, timeout: float = HANG_S) -> dict[str, Any]:
    sub = d.session.declare_subscriber(f"luv/{RIG}/status")
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            sample = sub.try_recv()
            if sample is None:
                time.sleep(0.02)  # polling a subscriber without callbacks
                continue
            status = msgpack.unpackb(sample.payload.to_bytes())
            if pred(status):
                return dict(status)
        raise AssertionError("no such status")
    finally:
        sub.undeclare()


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
        deadline = time.monotonic() + HANG_S
        while (sample := sub.try_recv()) is None:
            assert time.monotonic() < deadline, "no pair on the reply's key"
            time.sleep(0.02)  # polling a subscriber without callbacks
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
        deadline = time.monotonic() + HANG_S
        while (sample := sub.try_recv()) is None:
            assert time.monotonic() < deadline, "no live frame"
            time.sleep(0.02)  # polling a subscriber without callbacks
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
        deadline = time.monotonic() + HANG_S
        while (event := token.try_recv()) is None or event.kind != zenoh.SampleKind.DELETE:
            assert time.monotonic() < deadline, "the daemon's token stayed"
            time.sleep(0.02)  # polling a subscriber without callbacks
    finally:
        sub.undeclare()
        token.undeclare()
