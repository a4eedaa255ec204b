"""``luvd router``: its config checks, and a rig whose every process dials it, across its restart."""

from __future__ import annotations

import asyncio
import logging
import os
import signal
import socket
import sys
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

import pytest
from luvd_clients.robot import RigClient

from luvd import protocol
from luvd.bus import Bus, client_config
from luvd.bus.router import load_router_config
from luvd.errors import ConfigError
from luvd.sim.harness import SimRig, free_port, wait_for_port
from tests.support import HANG_S

REPO = Path(__file__).resolve().parents[2]


def router_file(tmp_path: Path, port: int, extra: str = "") -> Path:
    path = tmp_path / "router.json5"
    path.write_text(f'{{ mode: "router", listen: {{ endpoints: ["tcp/127.0.0.1:{port}"] }}, {extra} }}')
    return path


def test_the_shipped_router_config_loads_with_scouting_off() -> None:
    config = load_router_config(REPO / "deploy" / "zenoh" / "router.json5")
    assert config.get_json("mode") == '"router"'
    assert config.get_json("scouting/multicast/enabled") == "false"


def test_scouting_left_out_is_off_and_asked_for_is_warned_about(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    assert load_router_config(router_file(tmp_path, 7447)).get_json("scouting/multicast/enabled") == "false"
    caplog.set_level(logging.WARNING, logger="luvd.bus.router")
    loaded = load_router_config(router_file(tmp_path, 7447, "scouting: { multicast: { enabled: true } }"))
    assert loaded.get_json("scouting/multicast/enabled") == "true"
    assert "multicast scouting on" in caplog.text


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ('{ mode: "router", listn: {} }', "unknown field `listn`"),
        ('{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:7447"] } }', 'mode: is "peer"'),
        ('{ mode: "router" }', "listen.endpoints: is empty"),
        ("{ mode: ", "cannot read it"),
    ],
)
def test_a_bad_file_is_named_with_the_key_and_the_fix(tmp_path: Path, text: str, fragment: str) -> None:
    path = tmp_path / "router.json5"
    path.write_text(text)
    with pytest.raises(ConfigError, match=fragment) as info:
        load_router_config(path)
    assert str(path) in str(info.value)
    with pytest.raises(ConfigError, match="no such file"):
        load_router_config(tmp_path / "missing.json5")


@asynccontextmanager
async def router(config: Path, port: int) -> AsyncIterator[asyncio.subprocess.Process]:
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "luvd",
        "router",
        "--config",
        str(config),
        stdout=asyncio.subprocess.DEVNULL,
        stderr=asyncio.subprocess.PIPE,
    )
    try:
        await wait_for_port("127.0.0.1", port, timeout=HANG_S, procs=[proc])
        yield proc
    finally:
        if proc.returncode is None:
            proc.send_signal(signal.SIGTERM)
            await asyncio.wait_for(proc.wait(), HANG_S)


@pytest.mark.slow
async def test_a_rig_through_the_router_captures_again_after_the_router_restarts(tmp_path: Path) -> None:
    port = free_port()
    config = router_file(tmp_path, port)
    via_router = {"mode": "client", "listen": [], "connect": [f"tcp/127.0.0.1:{port}"]}
    async with (
        router(config, port) as first,
        SimRig(daemon="process", zenoh=via_router) as rig,
        Bus(client_config(rig.cfg.zenoh)) as bus,
        RigClient(rig.cfg.rig, bus=bus) as robot,
    ):
        pairs = bus.subscribe(protocol.pairs_selector(rig.cfg.rig), capacity=8, policy="block")
        await robot.wait_for_daemon(timeout=HANG_S)
        before = await robot.capture("routed-bot")
        got = await asyncio.wait_for(pairs.get(), HANG_S)
        assert protocol.parse_pair_key(got.key_expr)[2] == before.reply.seq
        first.send_signal(signal.SIGTERM)
        assert await asyncio.wait_for(first.wait(), HANG_S) == 0
        async with router(config, port):
            # Nobody reconnects by hand: the daemon's, the robot's and this
            # subscriber's sessions redial the router by themselves.
            await robot.wait_for_daemon(timeout=HANG_S)
            after = await robot.capture("routed-bot")
            assert after.reply.seq > before.reply.seq
            while True:
                got = await asyncio.wait_for(pairs.get(), HANG_S)
                if protocol.parse_pair_key(got.key_expr)[2] == after.reply.seq:
                    break


async def test_under_systemd_the_router_says_ready_once_it_listens_and_stopping_at_the_end(tmp_path: Path) -> None:
    port = free_port()
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(tmp_path / "notify.sock"))
    sock.settimeout(HANG_S)
    try:
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "luvd",
            "router",
            "--config",
            str(router_file(tmp_path, port)),
            env={**os.environ, "NOTIFY_SOCKET": str(tmp_path / "notify.sock")},
            stdout=asyncio.subprocess.DEVNULL,
            stderr=asyncio.subprocess.DEVNULL,
        )
        ready = (await asyncio.to_thread(sock.recv, 4096)).decode()
        assert "READY=1" in ready.split("\n")
        with socket.create_connection(("127.0.0.1", port), timeout=HANG_S):
            pass  # it listens by the time it says so
        proc.send_signal(signal.SIGTERM)
        assert "STOPPING=1" in (await asyncio.to_thread(sock.recv, 4096)).decode()
        assert await asyncio.wait_for(proc.wait(), HANG_S) == 0
    finally:
        sock.close()
