"""A small network of hosts in Linux network namespaces, for multi-host tests and benchmarks.

Each host is a namespace with its own loopback and one interface (``eth0``)
on a private /24, plugged into a bridge that lives in a namespace of its
own: nothing touches the machine's real network, and deleting the
namespaces takes every interface with them. Needs root (``ip netns``);
:func:`unavailable` says why not, for a skip message.

Processes run inside a host through ``ip netns exec``; a host's processes
reach each other on its 127.0.0.1 and other hosts on their addresses.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import shutil
import subprocess
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from types import TracebackType
from typing import Self

from luvd.errors import LuvdError
from luvd.runtime.tasks import terminate

IP = shutil.which("ip") or "/usr/sbin/ip"


class NetnsError(LuvdError):
    """A namespace, link or address could not be set up."""


def _ip(*args: str) -> None:
    try:
        out = subprocess.run([IP, *args], capture_output=True, text=True, timeout=30, check=False)
    except subprocess.TimeoutExpired:
        raise NetnsError(f"ip {' '.join(args)}: no answer within 30 s") from None
    if out.returncode != 0:
        raise NetnsError(f"ip {' '.join(args)}: {out.stderr.strip() or out.returncode}")


def unavailable() -> str | None:
    """Why namespaces cannot be made here, or ``None`` if they can."""
    if not os.path.exists(IP):
        return "no ip command (iproute2)"
    if os.geteuid() != 0:
        return "network namespaces need root"
    probe = f"luvd-probe-{uuid.uuid4().hex[:8]}"
    try:
        _ip("netns", "add", probe)
    except NetnsError as exc:
        return f"ip netns does not work here: {exc}"
    with contextlib.suppress(NetnsError):
        _ip("netns", "del", probe)
    return None


@dataclass
class Network:
    """``hosts`` namespaces on ``10.<subnet>.0.0/24``, addresses ``.1`` up in the order given.

    ``async with Network(["router", "daemon"]) as net: net.address("router")``.
    """

    hosts: Sequence[str]
    subnet: int = 77
    tag: str = field(default_factory=lambda: uuid.uuid4().hex[:6])
    _made: list[str] = field(default_factory=list)
    _procs: list[asyncio.subprocess.Process] = field(default_factory=list)

    def ns(self, host: str) -> str:
        return f"luvd-{self.tag}-{host}"

    def address(self, host: str) -> str:
        return f"10.{self.subnet}.0.{list(self.hosts).index(host) + 1}"

    async def __aenter__(self) -> Self:
        build = asyncio.ensure_future(asyncio.to_thread(self._build))
        try:
            await asyncio.shield(build)
        except asyncio.CancelledError:
            # The thread builds on regardless: let it finish, then take it all down.
            with contextlib.suppress(Exception):
                await build
            await asyncio.to_thread(self._teardown)
            raise
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.close()

    def _build(self) -> None:
        switch = f"luvd-{self.tag}-sw"
        try:
            _ip("netns", "add", switch)
            self._made.append(switch)
            _ip("-n", switch, "link", "add", "br0", "type", "bridge")
            _ip("-n", switch, "link", "set", "br0", "up")
            for i, host in enumerate(self.hosts):
                ns = self.ns(host)
                _ip("netns", "add", ns)
                self._made.append(ns)
                outer = f"v{self.tag}{i}"  # <= 15 characters, unique while this network lives
                _ip("link", "add", outer, "type", "veth", "peer", "name", "eth0", "netns", ns)
                _ip("link", "set", outer, "netns", switch)
                _ip("-n", switch, "link", "set", outer, "master", "br0", "up")
                _ip("-n", ns, "addr", "add", f"{self.address(host)}/24", "dev", "eth0")
                _ip("-n", ns, "link", "set", "eth0", "up")
                _ip("-n", ns, "link", "set", "lo", "up")
        except BaseException:
            self._teardown()
            raise

    async def run(self, host: str, *argv: str, **kwargs: object) -> asyncio.subprocess.Process:
        """Start ``argv`` inside ``host``; it is killed when the network closes, if still running."""
        proc = await asyncio.create_subprocess_exec(IP, "netns", "exec", self.ns(host), *argv, **kwargs)  # type: ignore[arg-type]
        self._procs.append(proc)
        return proc

    async def close(self) -> None:
        try:
            for proc in self._procs:
                with contextlib.suppress(Exception):
                    await terminate(proc)
        finally:
            await asyncio.to_thread(self._teardown)

    def _teardown(self) -> None:
        for ns in reversed(self._made):
            with contextlib.suppress(NetnsError):
                _ip("netns", "del", ns)
        self._made.clear()
