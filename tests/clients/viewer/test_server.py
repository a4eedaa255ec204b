"""The viewer's web server over real HTTP on loopback: the page, its files, and who may open /ws."""

from __future__ import annotations

import asyncio
import socket
from collections.abc import AsyncIterator
from pathlib import Path

import aiohttp
import pytest
import pytest_asyncio
from luvd_clients.viewer.hub import ViewerError, ViewerHub
from luvd_clients.viewer.server import host_names, serving
from luvd_clients.viewer.updates import unpack

from luvd.sim.harness import sim_rig_config


@pytest_asyncio.fixture
async def site(tmp_path: Path) -> AsyncIterator[str]:
    """The web server of a hub that is not watching any rig: its snapshot is all it has."""
    hub = ViewerHub(sim_rig_config(world_dir=tmp_path))
    async with serving(hub, "127.0.0.1", 0) as port:
        yield f"127.0.0.1:{port}"


async def test_the_page_and_its_files_are_served_and_nothing_else(site: str) -> None:
    async with aiohttp.ClientSession() as http:
        async with http.get(f"http://{site}/") as r:
            assert r.status == 200 and r.content_type == "text/html"
            assert "<title>luvd viewer</title>" in await r.text()
        for name, kind in (("viewer.js", "javascript"), ("viewer.css", "text/css"), ("favicon.svg", "image/svg")):
            async with http.get(f"http://{site}/static/{name}") as r:
                assert r.status == 200 and kind in r.content_type, (name, r.content_type)
        for path in ("/static/../hub.py", "/static/%2e%2e/hub.py", "/static/nothing.js", "/hub.py"):
            async with http.get(f"http://{site}{path}") as r:
                assert r.status in (403, 404), path


async def test_a_page_of_this_origin_gets_the_rig_as_it_is_on_connecting(site: str) -> None:
    async with (
        aiohttp.ClientSession() as http,
        http.ws_connect(f"http://{site}/ws", headers={"Origin": f"http://{site}"}) as ws,
    ):
        first = unpack(await ws.receive_bytes(timeout=5))[0]
        second = unpack(await ws.receive_bytes(timeout=5))[0]
    assert first["type"] == "hello" and first["rig"] == "sim" and [c["name"] for c in first["cameras"]] == ["cam0"]
    assert second["type"] == "rig" and second["state"] == "connecting"


@pytest.mark.parametrize(
    "headers",
    [{"Origin": "http://evil.example"}, {"Host": "evil.example"}],
    ids=["another origin", "a rebound DNS name"],
)
async def test_a_websocket_from_elsewhere_is_refused(site: str, headers: dict[str, str]) -> None:
    port = site.split(":")[1]
    if "Host" in headers:
        headers = {"Host": f"{headers['Host']}:{port}", "Origin": f"http://{headers['Host']}:{port}"}
    async with aiohttp.ClientSession() as http:
        with pytest.raises(aiohttp.WSServerHandshakeError) as info:
            await http.ws_connect(f"http://{site}/ws", headers=headers)
    assert info.value.status == 403


async def test_a_port_in_use_is_named_with_the_fix(tmp_path: Path) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        hub = ViewerHub(sim_rig_config(world_dir=tmp_path))
        with pytest.raises(ViewerError, match=f"port {port} on 127.0.0.1 is in use.*--port"):
            async with serving(hub, "127.0.0.1", port):
                pass


def test_the_names_a_page_may_use_are_localhost_on_loopback_and_this_machine_beyond_it() -> None:
    assert host_names("127.0.0.1") == {"localhost"}
    wide = host_names("0.0.0.0", ["Rig.Lab."])
    assert {"localhost", "rig.lab", socket.gethostname().lower()} <= wide


async def test_a_name_given_with_allow_host_may_open_the_socket(tmp_path: Path) -> None:
    hub = ViewerHub(sim_rig_config(world_dir=tmp_path))
    async with serving(hub, "127.0.0.1", 0, allow_hosts=["rig.lab"]) as port, aiohttp.ClientSession() as http:
        named = {"Host": f"rig.lab:{port}", "Origin": f"http://rig.lab:{port}"}
        async with http.ws_connect(f"http://127.0.0.1:{port}/ws", headers=named) as ws:
            assert unpack(await ws.receive_bytes(timeout=5))[0]["type"] == "hello"


async def test_stopping_does_not_wait_for_a_browser_that_stopped_reading(tmp_path: Path) -> None:
    hub = ViewerHub(sim_rig_config(world_dir=tmp_path))
    stopped = False

    async def serve_then_stop() -> None:
        nonlocal stopped
        async with serving(hub, "127.0.0.1", 0) as port:
            reader, writer = await asyncio.open_connection("127.0.0.1", port)
            writer.write(
                f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n".encode()
            )
            await writer.drain()
            assert b"101" in await reader.readline()  # upgraded; from here on it reads nothing
            while not hub.browsers:
                await asyncio.sleep(0.01)  # the handler attaches right after the upgrade
            big = b"\xff" * (2 << 20)
            for i in range(16):  # far more than the socket buffers hold
                hub._send(f"live/cam{i}", "live", {"seq": i}, [("frame", "image/jpeg", big)])
                await asyncio.sleep(0)
        writer.close()
        stopped = True

    await asyncio.wait_for(serve_then_stop(), 15.0)
    assert stopped
