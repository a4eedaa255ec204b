"""The simulator's command: ``luvd sim-plug``, one simulated Kasa (IOT) plug or strip, or Tapo-style (SMART) plug, on loopback."""

from __future__ import annotations

import argparse
import sys
import typing
from pathlib import Path

from luvd.commands import Subcommands


def add_command(sub: Subcommands) -> None:
    s = sub.add_parser("sim-plug", help="run one simulated Kasa plug on loopback")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, required=True)
    s.add_argument(
        "--protocol",
        choices=("iot", "smart"),
        default=None,
        help="(default: the model's, else iot) iot: legacy Kasa, XOR over TCP; smart: Tapo and newer Kasa, KLAP v2 over HTTP (needs credentials)",
    )
    s.add_argument(
        "--model",
        choices=("HS103", "HS300", "P110", "KP125M"),
        default=None,
        help="the device to answer as: HS103 (the IOT default) or the HS300 strip, P110 (the SMART default) or KP125M",
    )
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
    from luvd.sim.plug import SimPlug
    from luvd.sim.smart import SMART_MODELS, SmartModel, SmartSimPlug
    from luvd.sim.strip import SimStrip

    physical = {
        "alias": args.alias or f"luvd-sim-{args.port}",
        "world_dir": args.world,
        "relay_latency_s": (args.latency_ms[0] / 1000.0, args.latency_ms[1] / 1000.0),
        "led_ramp_s": args.ramp_ms / 1000.0,
        "discoverable": args.discoverable,
    }
    protocol = args.protocol or ("smart" if args.model in SMART_MODELS else "iot")
    model = args.model or ("HS103" if protocol == "iot" else "P110")
    if (protocol == "smart") != (model in SMART_MODELS):
        other = "iot" if protocol == "smart" else "smart"
        print(f"luvd sim-plug: --model {model} speaks {other}, not {protocol}; leave --protocol out", file=sys.stderr)
        return 2
    if protocol == "iot":
        await (SimStrip if model == "HS300" else SimPlug)(args.host, args.port, **physical).serve_forever()
        return 0
    if args.username is None or args.password is None:
        print("luvd sim-plug: --protocol smart needs --username and --password (the plug's account)", file=sys.stderr)
        return 2
    account = {"username": args.username, "password": args.password}
    smart = typing.cast("SmartModel", model)
    plug = SmartSimPlug(args.host, args.port, **account, model=smart, encryption=args.encryption, **physical)
    await plug.serve_forever()
    return 0
