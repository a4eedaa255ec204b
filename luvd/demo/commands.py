"""``luvd demo`` on the command line."""

from __future__ import annotations

import argparse
from pathlib import Path

from luvd.commands import Subcommands
from luvd.config import load_rig


def add_command(sub: Subcommands) -> None:
    s = sub.add_parser("demo", help="a complete simulated rig with robots capturing pairs")
    s.add_argument("--config", type=Path, help="rig TOML file (default: the embedded simulated rig)")
    s.add_argument("--robots", type=int, default=2, help="simulated robots (default 2)")
    s.add_argument("--pairs", type=int, default=10, help="pairs per robot (default 10)")
    s.add_argument("--json", action="store_true", help="print the summary as JSON")
    s.add_argument("--out", type=Path, help="dataset directory to write (default: a new temporary directory)")
    s.add_argument(
        "--view",
        type=int,
        default=None,
        metavar="PORT",
        help="also serve the rig as a web page on 127.0.0.1:PORT (luvd view), and keep it up until Ctrl-C",
    )
    s.add_argument(
        "--model",
        type=Path,
        default=None,
        help="run live inference with this model file (from luvd train), for the page's overlay",
    )
    s.add_argument(
        "--plugs",
        choices=("iot", "smart", "strip"),
        default=None,
        help="make every simulated plug speak this protocol: iot (legacy Kasa, XOR over TCP) or smart "
        "(Tapo and newer Kasa, KLAP v2 over HTTP), or put every lamp on its own socket of one HS300 strip; "
        "default: as the rig file says",
    )
    s.set_defaults(run=_demo)


async def _demo(args: argparse.Namespace) -> int:
    from luvd.demo.run import run_demo

    return await run_demo(
        load_rig(args.config),
        robots=args.robots,
        pairs=args.pairs,
        as_json=args.json,
        out=args.out,
        view_port=args.view,
        model=args.model,
        plugs=args.plugs,
    )
