"""``luvd router``: the Zenoh router that carries a multi-host rig.

There is no zenohd binary to install here, so the backbone is a Zenoh
session in router mode, run from a JSON5 file in Zenoh's own format
(``deploy/zenoh/router.json5``; with TLS and access control
``deploy/zenoh/router-tls.json5``). The daemon, robots, workers and viewers
are its clients: they dial it, and redial by themselves when it restarts
(:func:`luvd.bus.zenoh_config` sets their retry period), so a router
restart costs a second of traffic, not a restart of everything.

Multicast scouting stays off unless the file turns it on by name: a
router that finds strangers' sessions on a shared lab network routes the
rig's frames to them. Under systemd it says READY once it listens.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import re
from pathlib import Path

import zenoh

from luvd.commands import Subcommands
from luvd.errors import ConfigError, LuvdError
from luvd.runtime.notify import Notifier
from luvd.runtime.tasks import run_until_signalled

log = logging.getLogger(__name__)


class RouterError(LuvdError):
    """The router cannot start (its endpoint is taken, a certificate will not load)."""


def zenoh_reason(exc: zenoh.ZError) -> str:
    """Zenoh's words for a bad config, without its Rust debug wrapping and source paths."""
    text = re.sub(r" at /\S+\.rs:\d+\.?$", "", str(exc).strip())
    found = re.search(r'msg: "(.*?)", location: Some\(Location \{ line: (\d+), column: (\d+)', text, re.DOTALL)
    return f"line {found.group(2)}, column {found.group(3)}: {found.group(1)}" if found else text


def load_router_config(path: Path) -> zenoh.Config:
    """The router's Zenoh config from ``path``, checked, with scouting off unless asked for."""
    where = str(path)
    if not path.is_file():
        raise ConfigError(where, [("(file)", "no such file; start from deploy/zenoh/router.json5")])
    try:
        config = zenoh.Config.from_file(where)
    except zenoh.ZError as exc:
        raise ConfigError(where, [("(file)", f"Zenoh cannot read it: {zenoh_reason(exc)}")]) from None
    mode = config.get_json("mode")
    if mode not in ('"router"', "null"):
        raise ConfigError(where, [("mode", f'is {mode}; a router needs mode: "router"')])
    config.insert_json5("mode", '"router"')
    listen = config.get_json("listen/endpoints")
    if listen in ("[]", "null") or listen.startswith("{"):  # "{...}": Zenoh's per-mode default, every interface
        raise ConfigError(where, [("listen.endpoints", 'is empty; add where clients dial, e.g. ["tcp/0.0.0.0:7447"]')])
    multicast = config.get_json("scouting/multicast/enabled")
    if multicast == "null":
        config.insert_json5("scouting/multicast/enabled", "false")
    elif multicast == "true":
        log.warning(
            "%s turns multicast scouting on: the router will find (and route to) any Zenoh session on this network",
            path,
        )
    return config


async def serve_router(config: zenoh.Config, stop: asyncio.Event, *, notifier: Notifier | None = None) -> None:
    """Route until ``stop`` is set."""
    notifier = notifier or Notifier()
    endpoints = config.get_json("listen/endpoints")
    try:
        session = await asyncio.to_thread(zenoh.open, config)
    except zenoh.ZError as exc:
        raise RouterError(f"the router cannot listen on {endpoints}: {zenoh_reason(exc)}") from None
    try:
        log.info("router %s listening on %s", session.zid(), endpoints)
        notifier.ready(f"routing on {endpoints}")
        await stop.wait()
        notifier.stopping()
    finally:
        await asyncio.to_thread(session.close)
        notifier.close()


def add_command(sub: Subcommands) -> None:
    """Register ``luvd router``."""
    p = sub.add_parser("router", help="run the Zenoh router of a multi-host rig")
    p.add_argument("--config", type=Path, required=True, help="Zenoh JSON5 config (see deploy/zenoh/router.json5)")
    p.set_defaults(run=run)


#: What the router's own log says unless RUST_LOG says otherwise: warnings
#: include every refused TLS handshake (a foreign CA, an expired certificate).
ROUTER_LOG_LEVEL = "warn"


async def run(args: argparse.Namespace) -> int:
    config = load_router_config(args.config)
    # Zenoh logs to stdout (the journal, under systemd): plain text, no colour codes.
    os.environ.setdefault("NO_COLOR", "1")
    zenoh.init_log_from_env_or(ROUTER_LOG_LEVEL)
    await run_until_signalled(lambda stop: serve_router(config, stop))
    return 0
