"""The viewer's web side: one page, its static files, and a WebSocket per browser.

aiohttp runs on the same event loop as the hub's Zenoh bridges, so an
update goes from a Zenoh message to every browser without a thread hop
or a lock. Each browser has its own sender task draining its own
:class:`~luvd_clients.viewer.updates.Outbox`: a browser on a slow link waits on
its own socket and sees fewer frames; nobody else notices.

The page is served on loopback unless told otherwise: it has no login,
and anyone who can reach the port can watch the rig. Browsers let any web
page open a WebSocket anywhere, so ``/ws`` answers only pages of its own
origin, addressed by a name the viewer knows: an IP address, ``localhost``,
this machine's host name, or one given with ``--allow-host``. A page from
elsewhere, or one that rebinds its own DNS name to this machine, gets 403
instead of the rig's pictures.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import ipaddress
import logging
import socket
from collections.abc import AsyncIterator, Iterable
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
_HOST_NAMES: web.AppKey[frozenset[str]] = web.AppKey("host_names", frozenset)
#: Seconds a stopping viewer gives its browsers' sockets to close.
CLOSE_S = 1.0


def host_names(bind: str, allow: Iterable[str] = ()) -> frozenset[str]:
    """The DNS names a page may reach the viewer by (IP addresses always may).

    On loopback only ``localhost``: no other name leads there unless it was
    rebound. Beyond it, also this machine's own names.
    """
    names = {"localhost", *allow}
    if not _is_loopback(bind):
        names |= {socket.gethostname(), socket.getfqdn()}
    return frozenset(n.lower().rstrip(".") for n in names if n)


def make_app(hub: ViewerHub, *, names: frozenset[str] = frozenset({"localhost"})) -> web.Application:
    """The page at ``/``, its files at ``/static/``, updates at ``/ws`` for pages reaching it by ``names``."""
    app = web.Application()
    app[_HUB] = hub
    app[_SOCKETS] = set()
    app[_HOST_NAMES] = names
    app.router.add_get("/", _index)
    app.router.add_get("/ws", _socket)
    app.router.add_static("/static/", STATIC, follow_symlinks=False)
    app.on_shutdown.append(_close_sockets)
    return app


async def _index(request: web.Request) -> web.FileResponse:
    return web.FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-cache"})


def _refusal(request: web.Request) -> str | None:
    """Why this WebSocket request must be refused, or ``None``."""
    host = (urlsplit(f"//{request.host}").hostname or "").rstrip(".")
    if not _is_ip(host) and host not in request.app[_HOST_NAMES]:
        return f"Host {request.host!r} is not a name of this viewer (--allow-host adds one)"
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
    # No permessage-deflate: the pictures are JPEG and PNG already, and
    # deflating them again per browser would cost CPU for nothing.
    ws = web.WebSocketResponse(heartbeat=HEARTBEAT_S, compress=False)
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
    """Say goodbye to every browser at once, without waiting on one that stopped reading."""

    async def close(ws: web.WebSocketResponse) -> None:
        with contextlib.suppress(TimeoutError, ConnectionError):
            await asyncio.wait_for(
                ws.close(code=WSCloseCode.GOING_AWAY, message=b"the viewer is stopping", drain=False), CLOSE_S
            )

    await asyncio.gather(*(close(ws) for ws in list(app[_SOCKETS])))


@contextlib.asynccontextmanager
async def serving(hub: ViewerHub, host: str, port: int, allow_hosts: Iterable[str] = ()) -> AsyncIterator[int]:
    """The page served on ``host:port`` for as long as the block runs; yields the port (0 picks one)."""
    app = make_app(hub, names=host_names(host, allow_hosts))
    runner = web.AppRunner(app, access_log=None, shutdown_timeout=2.0)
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
            log.warning(
                "serving on %s: the page has no login, so anyone who reaches port %d can watch the rig", host, bound
            )
        yield bound
    finally:
        await runner.cleanup()


def _is_ip(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"
