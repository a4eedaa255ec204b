"""What every simulated plug's network side needs: a listening socket, discovery answers, ids that survive a restart."""

from __future__ import annotations

import asyncio
import hashlib
import logging
import socket
from collections.abc import Callable
from typing import Any

log = logging.getLogger(__name__)


def bind(host: str, port: int) -> socket.socket:
    """A listening socket; SO_REUSEADDR so a restart gets the same port back."""
    family, type_, proto, _, addr = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)[0]
    sock = socket.socket(family, type_, proto)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(addr)
        sock.listen(16)
        sock.setblocking(False)
    except BaseException:
        sock.close()
        raise
    return sock


def identity(host: str, port: int) -> tuple[str, str]:
    """``(mac, digest)``: stable per host:port, so a restarted plug is recognisably the same plug.

    The MAC (colons, upper case) is locally administered (02:...), so it can
    never clash with a real TP-Link plug on the same network; the 64 hex
    digits are cut into the device's other ids.
    """
    digest = hashlib.sha256(f"luvd-sim-plug:{host}:{port}".encode()).hexdigest().upper()
    return ":".join(["02", *(digest[i : i + 2] for i in range(0, 10, 2))]), digest


class _Answering(asyncio.DatagramProtocol):
    def __init__(self, answer: Callable[[bytes], bytes | None]) -> None:
        self.answer = answer
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        try:
            reply = self.answer(data)
        except Exception:  # noqa: BLE001 - a bad datagram costs its answer, never the plug
            log.debug("discovery datagram from %s not answered", addr, exc_info=True)
            return
        if reply is not None and self.transport is not None:
            self.transport.sendto(reply, addr)


async def answer_datagrams(host: str, port: int, answer: Callable[[bytes], bytes | None]) -> asyncio.DatagramTransport:
    """Answer discovery datagrams sent to ``host:port`` (UDP) with ``answer`` (``None``: stay silent)."""
    transport, _ = await asyncio.get_running_loop().create_datagram_endpoint(
        lambda: _Answering(answer), local_addr=(host, port)
    )
    return transport
