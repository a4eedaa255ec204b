"""The simulator's command: ``luvd sim-plug``, one simulated Kasa (IOT) or Tapo-style (SMART) plug on loopback."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from luvd.commands import Subcommands


def add_command(sub: Subcommands) -> None:
    s = sub.add_parser("sim-plug", help="run one simulated Kasa plug on loopback")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, required=True)
    s.add_argument(
        "--protocol",
        choices=("iot", "smart"),
        default="iot",
        help="iot: legacy Kasa, XOR over TCP; smart: Tapo and newer Kasa, KLAP v2 over HTTP (needs credentials)",
    )
    s.add_argument("--model", choices=("P110", "KP125M"), default="P110", help="the SMART device to answer as")
    s.add_argument(
        "--encryption",
        choices=("klap", "aes"),
        default="klap",
        help="the SMART transport: klap (KLAP v2, most firmware) or aes (older firmware)",
    )
    s.add_argument("--username", default=None, help="the SMART plug's account e-mail")
    s.add_argument("--password", default=None, help="the SMART plug's account password")
    s.add_argument(
        "--discoverable",
        action="store_true",
        help="answer python-kasa's discovery (UDP: the plug's own port for IOT, 20002 for SMART; one such plug a host)",
    )
    s.add_argument("--alias", default=None)
    s.add_argument("--world", type=Path, default=None, help="world directory shared with simulated cameras")
    s.add_argument("--latency-ms", type=float, nargs=2, default=(40.0, 80.0), metavar=("LOW", "HIGH"))
    s.add_argument("--ramp-ms", type=float, default=10.0)
    s.set_defaults(run=_sim_plug)


async def _sim_plug(args: argparse.Namespace) -> int:
    from luvd.sim.plug import run_plug
    from luvd.sim.smart import run_smart_plug

    physical = {
        "alias": args.alias or f"luvd-sim-{args.port}",
        "world_dir": args.world,
        "relay_latency_s": (args.latency_ms[0] / 1000.0, args.latency_ms[1] / 1000.0),
        "led_ramp_s": args.ramp_ms / 1000.0,
        "discoverable": args.discoverable,
    }
    if args.protocol == "iot":
        await run_plug(args.host, args.port, **physical)
        return 0
    if args.username is None or args.password is None:
        print("luvd sim-plug: --protocol smart needs --username and --password (the plug's account)", file=sys.stderr)
        return 2
    account = {"username": args.username, "password": args.password}
    await run_smart_plug(args.host, args.port, **account, model=args.model, encryption=args.encryption, **physical)
    return 0
