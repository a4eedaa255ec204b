"""Zenoh session settings."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from luvd.config.base import Section


class TlsConfig(Section):
    """Paths for TLS links; mutual TLS when ``mtls`` is set."""

    root_ca: str
    certificate: str | None = None
    private_key: str | None = None
    mtls: bool = False


class ZenohConfig(Section):
    """How the process joins the bus.

    Multicast scouting stays off unless a user turns it on: labs share
    networks, and a daemon that finds strangers' routers by itself is a
    daemon that publishes frames to them.
    """

    mode: Literal["peer", "client", "router"] = "peer"
    listen: list[str] = Field(default_factory=list)
    connect: list[str] = Field(default_factory=list)
    multicast_scouting: bool = False
    shared_memory: bool = True
    #: MiB of shared memory the session publishes large payloads through
    #: (committed when it first publishes one). Pairs that do not fit, or
    #: find it full, go by TCP instead: Zenoh's own 16 MiB holds one raw
    #: 720p pair, so a second in flight (a subscriber a little behind)
    #: already went by TCP. Clients, which publish only labels and
    #: requests, keep Zenoh's default (see ``luvd.bus.client_config``).
    shared_memory_mib: int = Field(default=128, ge=1, le=16384)
    #: How fast a dead peer is noticed; Zenoh's default is 10 s.
    lease_ms: int = Field(default=3000, ge=500, le=60000)
    #: -1 waits for a router forever; 0 fails at once if none answers.
    connect_timeout_ms: int = Field(default=-1, ge=-1)
    tls: TlsConfig | None = None
