"""The viewer's web side: one page, its static files, and a WebSocket per browser.

aiohttp runs on the same event loop as the hub's Zenoh bridges, so an
update goes from a Zenoh message to every browser without a thread hop
or a lock. Each browser has its own sender task draining its own
:class:`~clients.viewer.updates.Outbox`: a browser on a slow link waits on
its own socket and sees fewer frames; nobody else notices.

The page is served on loopback unless told otherwise: it has no login,
and anyone who can reach the port can watch the rig. Browsers let any web
page open a WebSocket anywhere, so ``/ws`` answers only pages of its own
origin, and on loopback only requests addressed to a loopback name: a
page from elsewhere (or one that rebinds its DNS name to 127.0.0.1) gets
403 instead of the rig's pictures.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import ipaddress
import logging
from collections.abc import AsyncIterator
from importlib import resources
from pathlib import Path
from urllib.parse import urlsplit

from aiohttp import WSCloseCode, WSMsgType, web

from .hub import ViewerError, ViewerHub

log = logging.getLogger(__name__)

STATIC = Path(str(resources.files(__package__) / "static"))
#: Seconds between WebSocket pings: a browser that vanished (laptop lid
#: closed) is noticed and its outbox let go within two of them.
HEARTBEAT_S = 10.0
_HUB: web.AppKey[ViewerHub] = web.AppKey("hub", ViewerHub)
_SOCKETS: web.AppKey[set[web.WebSocketResponse]] = web.AppKey("sockets", set)
_LOOPBACK_ONLY: web.AppKey[bool] = web.AppKey("loopback_only", bool)
LOOPBACK_NAMES = frozenset({"localhost", "127.0.0.1", "::1"})


def make_app(hub: ViewerHub, *, loopback_only: bool = True) -> web.Application:
    """The page at ``/``, its files at ``/static/``, updates at ``/ws``.

    ``loopback_only``: the server listens on loopback, so a request whose
    ``Host`` is not a loopback name came through a rebound DNS name.
    """
    app = web.Application()
    app[_HUB] = hub
    app[_SOCKETS] = set()
    app[_LOOPBACK_ONLY] = loopback_only
    app.router.add_get("/", _index)
    app.router.add_get("/ws", _socket)
    app.router.add_static("/static/", STATIC, follow_symlinks=False)
    app.on_shutdown.append(_close_sockets)
    return app


async def _index(request: web.Request) -> web.FileResponse:
    return web.FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-cache"})


def _refusal(request: web.Request) -> str | None:
    """Why this WebSocket request must be refused, or ``None``."""
    host = urlsplit(f"//{request.host}").hostname or ""
    if request.app[_LOOPBACK_ONLY] and host not in LOOPBACK_NAMES and not _is_loopback(host):
        return f"Host {request.host!r} is not a loopback name"
    origin = request.headers.get("Origin")
    if origin is not None and urlsplit(origin).netloc != request.host:
        return f"Origin {origin!r} is not this page's"
    return None


async def _socket(request: web.Request) -> web.WebSocketResponse:
    hub = request.app[_HUB]
    refusal = _refusal(request)
    if refusal is not None:
        log.warning("refused a WebSocket from %s: %s", request.remote, refusal)
        raise web.HTTPForbidden(text=f"{refusal}: open the page from this server")
    ws = web.WebSocketResponse(heartbeat=HEARTBEAT_S)
    await ws.prepare(request)
    outbox = hub.attach()
    sockets = request.app[_SOCKETS]
    sockets.add(ws)
    log.info("browser %s connected (%d watching)", request.remote, len(hub.browsers))

    async def send() -> None:
        while True:
            for data in await outbox.take():
                await ws.send_bytes(data)

    sender = asyncio.create_task(send(), name="ws-send")
    try:
        async for message in ws:  # the page sends nothing; reading notices the close
            if message.type == WSMsgType.ERROR:
                break
    finally:
        sender.cancel()
        with contextlib.suppress(asyncio.CancelledError, ConnectionError):
            await sender
        hub.detach(outbox)
        sockets.discard(ws)
        log.info("browser %s left (%d watching)", request.remote, len(hub.browsers))
    return ws


async def _close_sockets(app: web.Application) -> None:
    for ws in list(app[_SOCKETS]):
        await ws.close(code=WSCloseCode.GOING_AWAY, message=b"the viewer is stopping")


@contextlib.asynccontextmanager
async def serving(hub: ViewerHub, host: str, port: int) -> AsyncIterator[int]:
    """The page served on ``host:port`` for as long as the block runs; yields the port (0 picks one)."""
    runner = web.AppRunner(make_app(hub, loopback_only=_is_loopback(host)), access_log=None, shutdown_timeout=2.0)
    await runner.setup()
    try:
        site = web.TCPSite(runner, host, port)
        try:
            await site.start()
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise ViewerError(f"port {port} on {host} is in use: stop what holds it, or pass --port") from None
            raise ViewerError(f"cannot serve on {host}:{port}: {exc.strerror or exc}") from None
        bound = int(runner.addresses[0][1]) if runner.addresses else port
        if not _is_loopback(host):
            log.warning("serving on %s: the page has no login, so anyone who reaches port %d can watch the rig",
                        host, bound)
        yield bound
    finally:
        await runner.cleanup()


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"
