"""The daemon's commands: ``luvd serve``, ``luvd status`` and ``luvd uv-off``."""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from pathlib import Path

from luvd.commands import Subcommands
from luvd.config import load_rig
from luvd.errors import LuvdError

CONFIG_HELP = "rig TOML file (default: the embedded simulated rig)"


def add_serve(sub: Subcommands) -> None:
    s = sub.add_parser("serve", help="run the daemon for one rig")
    s.add_argument("--config", type=Path, help=CONFIG_HELP)
    s.set_defaults(run=_serve)


def add_status(sub: Subcommands) -> None:
    s = sub.add_parser("status", help="print a running daemon's status once")
    s.add_argument("--config", type=Path, help=CONFIG_HELP)
    s.add_argument("--timeout", type=float, default=5.0)
    s.set_defaults(run=_status)


def add_uv_off(sub: Subcommands) -> None:
    s = sub.add_parser(
        "uv-off", help="switch every UV plug of the rig off and read it back (the daemon unit's ExecStopPost)"
    )
    s.add_argument("--config", type=Path, help=CONFIG_HELP)
    s.set_defaults(run=_uv_off)


async def _serve(args: argparse.Namespace) -> int:
    from luvd.capture.daemon import Daemon
    from luvd.runtime.tasks import run_until_signalled

    await run_until_signalled(Daemon(load_rig(args.config)).run)
    return 0


async def _uv_off(args: argparse.Namespace) -> int:
    from luvd.capture.uv_off import uv_off

    for name in await uv_off(load_rig(args.config)):
        print(f"UV plug {name!r}: off")
    return 0


async def _status(args: argparse.Namespace) -> int:
    from luvd import protocol
    from luvd.bus import Bus, client_config
    from luvd.bus.identity import expiry_warnings

    cfg = load_rig(args.config)
    async with Bus(client_config(cfg.zenoh)) as bus:
        inbox = bus.subscribe(protocol.status_key(cfg.rig), capacity=1)
        try:
            sample = await asyncio.wait_for(inbox.get(), args.timeout)
        except TimeoutError:
            raise LuvdError(
                f"no status from rig {cfg.rig!r} within {args.timeout:.0f} s; is the daemon running?"
            ) from None
        status = protocol.Status.decode(sample.payload.to_bytes())
    print(json.dumps(status.to_map(), indent=2, default=str))
    # The daemon's own warnings, then this host's: its CA and certificate may end before the daemon's.
    for warning in [*status.warnings, *(f"here: {w}" for w in expiry_warnings(cfg.zenoh.tls))]:
        print(f"warning: {warning}", file=sys.stderr)
    return 0
