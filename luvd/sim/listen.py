"""What every simulated plug's network side needs: a listening socket, and ids that survive a restart."""

from __future__ import annotations

import hashlib
import socket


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
