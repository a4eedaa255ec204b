"""A daemon on the embedded simulated rig, for each module of the suite; nothing of luvd's is imported."""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgpack
import pytest
import zenoh

REPO = Path(__file__).resolve().parents[2]
RIG = "sim"
HANG_S = 30.0
#: The error codes of the page's table: the set is part of the version.
CODES = {"INVALID_REQUEST", "QUEUE_FULL", "DEADLINE_EXCEEDED", "LIGHTS_UNAVAILABLE", "CAMERA_UNAVAILABLE"}
CODES |= {"LIGHTING_NOT_VERIFIED", "SCENE_MOVED", "SHUTTING_DOWN"}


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
        assert next_status(d, lambda s: s["state"] == "idle")["rig"] == RIG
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


def first(sub: Any, what: str, pred: Any = lambda sample: True, timeout: float = HANG_S) -> Any:
    """The first sample ``sub`` receives that satisfies ``pred``; failing, after ``timeout``, with ``what``."""
    deadline = time.monotonic() + timeout
    while True:
        sample = sub.try_recv()
        if sample is not None and pred(sample):
            return sample
        assert time.monotonic() < deadline, f"no {what} within {timeout:.0f} s"
        if sample is None:
            time.sleep(0.02)  # polling a subscriber without callbacks


def next_status(d: Daemon, pred: Any, timeout: float = HANG_S) -> dict[str, Any]:
    sub = d.session.declare_subscriber(f"luv/{RIG}/status")
    try:
        sample = first(sub, "such status", lambda s: pred(msgpack.unpackb(s.payload.to_bytes())), timeout)
        return dict(msgpack.unpackb(sample.payload.to_bytes()))
    finally:
        sub.undeclare()
