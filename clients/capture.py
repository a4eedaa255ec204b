"""``luvd capture``: the robot client on the command line, for one verified pair."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from luvd import protocol
from luvd.bus import client_config
from luvd.commands import Subcommands
from luvd.config import load_rig
from luvd.errors import LuvdError

from .robot import RigClient


def add_command(sub: Subcommands) -> None:
    s = sub.add_parser("capture", help="ask a running daemon for one verified pair")
    s.add_argument("--config", type=Path, help="rig TOML file (default: the embedded simulated rig)")
    s.add_argument("--robot", required=True, help="this robot's name, [A-Za-z0-9_-]{1,64}")
    s.add_argument("--camera", action="append", dest="cameras", help="camera to capture (repeatable; default all)")
    s.add_argument("--meta", action="append", default=[], metavar="KEY=VALUE", help="metadata copied into the pair")
    s.add_argument("--timeout", type=float, default=10.0, help="seconds before DEADLINE_EXCEEDED (default 10)")
    s.add_argument("--json", action="store_true", help="print the reply as JSON")
    s.set_defaults(run=run)


def parse_meta(items: list[str]) -> dict[str, Any]:
    """``KEY=VALUE`` flags as a map; a value that parses as JSON is kept as that value."""
    meta: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise LuvdError(f"--meta {item!r}: expected KEY=VALUE")
        try:
            meta[key] = json.loads(value)
        except ValueError:
            meta[key] = value
    return meta


async def run(args: argparse.Namespace) -> int:
    cfg = load_rig(args.config)
    protocol.validate_name("robot", args.robot)  # a bad name is the user's to fix, daemon or not
    meta = parse_meta(args.meta)
    async with RigClient(cfg.rig, client_config(cfg.zenoh)) as rig:
        await rig.wait_for_daemon(timeout=min(args.timeout, 10.0))
        result = await rig.capture(args.robot, meta=meta, cameras=args.cameras, timeout=args.timeout)
    reply = result.reply
    if args.json:
        print(json.dumps({**reply.to_map(), "round_trip_ms": result.round_trip_ms}))
    else:
        t = reply.timings
        print(
            f"pair {reply.seq} at {reply.key}: cycle {t['cycle_ms']:.0f} ms, "
            f"round trip {result.round_trip_ms:.0f} ms, {reply.attempts} attempt(s)"
        )
    return 0
