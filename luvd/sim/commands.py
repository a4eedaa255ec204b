"""The simulator's command: ``luvd sim-plug``, one simulated Kasa plug on loopback."""

from __future__ import annotations

import argparse
from pathlib import Path

from luvd.commands import Subcommands


def add_command(sub: Subcommands) -> None:
    s = sub.add_parser("sim-plug", help="run one simulated Kasa plug on loopback")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, required=True)
    s.add_argument("--alias", default=None)
    s.add_argument("--world", type=Path, default=None, help="world directory shared with simulated cameras")
    s.add_argument("--latency-ms", type=float, nargs=2, default=(40.0, 80.0), metavar=("LOW", "HIGH"))
    s.add_argument("--ramp-ms", type=float, default=10.0)
    s.set_defaults(run=_sim_plug)


async def _sim_plug(args: argparse.Namespace) -> int:
    from luvd.sim.plug import run_plug

    await run_plug(
        args.host,
        args.port,
        alias=args.alias or f"luvd-sim-{args.port}",
        world_dir=args.world,
        relay_latency_s=(args.latency_ms[0] / 1000.0, args.latency_ms[1] / 1000.0),
        led_ramp_s=args.ramp_ms / 1000.0,
    )
    return 0
