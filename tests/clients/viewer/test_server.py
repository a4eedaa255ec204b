"""The viewer's web server over real HTTP on loopback: the page, its files, and who may open /ws."""

from __future__ import annotations

import socket
from collections.abc import AsyncIterator
from pathlib import Path

import aiohttp
import pytest
import pytest_asyncio

from clients.viewer.hub import ViewerError, ViewerHub
from clients.viewer.server import serving
from clients.viewer.updates import unpack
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
    async with aiohttp.ClientSession() as http, http.ws_connect(f"http://{site}/ws",
                                                                 headers={"Origin": f"http://{site}"}) as ws:
        first = unpack(await ws.receive_bytes(timeout=5))[0]
        second = unpack(await ws.receive_bytes(timeout=5))[0]
    assert first["type"] == "hello" and first["rig"] == "sim" and [c["name"] for c in first["cameras"]] == ["cam0"]
    assert second["type"] == "rig" and second["state"] == "connecting"


@pytest.mark.parametrize("headers", [{"Origin": "http://evil.example"}, {"Host": "evil.example"}],
                         ids=["another origin", "a rebound DNS name"])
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
