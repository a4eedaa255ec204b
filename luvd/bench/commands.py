"""``luvd bench ...`` on the command line: one subcommand per benchmark."""

from __future__ import annotations

import argparse
from pathlib import Path

from luvd.commands import Subcommands, deferred
from luvd.errors import LuvdError


def _json_flags(b: argparse.ArgumentParser, name: str) -> None:
    b.add_argument("--json", action="store_true", help="print the results as JSON")
    b.add_argument("--out", type=Path, default=Path(f"bench-{name}.json"), help="where to write the JSON")


def add_command(sub: Subcommands) -> None:
    s = sub.add_parser("bench", help="benchmarks on the simulated rig")
    bench = s.add_subparsers(metavar="BENCH")
    b = bench.add_parser("cycle", help="cycle time against the physical floor and the original code")
    b.add_argument("--pairs", type=int, default=30, help="captures per measurement (default 30)")
    _json_flags(b, "cycle")
    b.set_defaults(run=_bench_cycle)
    b = bench.add_parser("label", help="labelling time per UV image against the bare OpenCV primitives")
    b.add_argument(
        "--config", type=Path, help="rig TOML file whose [labels] to time (default: the embedded simulated rig)"
    )
    b.add_argument("--repeats", type=int, default=60, help="timed runs per figure (default 60)")
    b.add_argument(
        "--workers",
        type=int,
        default=2,
        help="also measure labelled pairs/s with 1 and N luvd label processes (default 2; 0 skips)",
    )
    b.add_argument("--worker-pairs", type=int, default=150, help="pairs per worker run (default 150)")
    _json_flags(b, "label")
    b.set_defaults(run=_bench_label)
    b = bench.add_parser("store", help="storage writer throughput and memory for 1280x720 pairs with labels")
    b.add_argument("--pairs", type=int, default=150, help="pairs per run (default 150)")
    b.add_argument(
        "--runs", type=int, default=3, help="runs with PNG on the wire, the median is the figure (default 3)"
    )
    b.add_argument(
        "--dir", type=Path, help="where the bench datasets go, on the disk to measure (default: the temp dir)"
    )
    _json_flags(b, "store")
    b.set_defaults(run=_bench_store)
    b = bench.add_parser(
        "view", help="what luvd view and its browsers cost the rig: cycle time and CPU, with and without"
    )
    b.add_argument("--pairs", type=int, default=20, help="captures per phase (default 20)")
    b.add_argument("--browsers", type=int, default=3, help="headless Chromium pages watching (default 3)")
    _json_flags(b, "view")
    b.set_defaults(run=_bench_view)
    b = bench.add_parser("bus", help="pair delivery rate and latency: one host, and across hosts over TCP and TLS")
    b.add_argument("--pairs", type=int, default=60, help="pairs in the flat-out burst (default 60)")
    b.add_argument("--rate", type=float, default=5.0, help="pairs per second in the latency phase (default 5)")
    _json_flags(b, "bus")
    b.set_defaults(run=_bench_bus)
    b = bench.add_parser("train", help="U-Net training step time and images per second, bf16 against fp32")
    _json_flags(b, "train")
    b.set_defaults(run=deferred("luvd.bench.train", "run_bench"), command="bench train")
    b = bench.add_parser("infer", help="live inference fps at 640x360 and frame-to-prediction latency over Zenoh")
    _json_flags(b, "infer")
    b.set_defaults(run=deferred("luvd.bench.infer", "run_bench"), command="bench infer")
    b = bench.add_parser("protocol", help="microseconds per message of the protocol's codecs, beside bare msgpack")
    b.add_argument(
        "--baseline",
        type=Path,
        help="another implementation of luvd/protocol.py to time in the same run (git show REV:luvd/protocol.py > FILE)",
    )
    b.add_argument("--repeats", type=int, default=7, help="timed runs per figure, the median is the figure (default 7)")
    _json_flags(b, "protocol")
    b.set_defaults(run=deferred("luvd.bench.protocol", "run_bench"), command="bench protocol")


async def _bench_cycle(args: argparse.Namespace) -> int:
    from luvd.bench.cycle import run_cycle_bench

    return await run_cycle_bench(pairs=args.pairs, as_json=args.json, out=args.out)


async def _bench_store(args: argparse.Namespace) -> int:
    from luvd.bench.store import run_store_bench

    if args.pairs < 1:
        raise LuvdError(f"--pairs must be at least 1, got {args.pairs}")
    if args.runs < 1:
        raise LuvdError(f"--runs must be at least 1, got {args.runs}")
    return await run_store_bench(pairs=args.pairs, runs=args.runs, as_json=args.json, out=args.out, directory=args.dir)


async def _bench_bus(args: argparse.Namespace) -> int:
    from luvd.bench.bus import run_bus_bench

    if args.pairs < 2 or not args.rate > 0:
        raise LuvdError(f"--pairs must be at least 2 and --rate positive, got {args.pairs} and {args.rate}")
    return await run_bus_bench(pairs=args.pairs, rate=args.rate, as_json=args.json, out=args.out)


async def _bench_view(args: argparse.Namespace) -> int:
    from luvd.bench.view import run_view_bench

    return await run_view_bench(pairs=args.pairs, browsers=args.browsers, as_json=args.json, out=args.out)


async def _bench_label(args: argparse.Namespace) -> int:
    from luvd.bench.label import run_label_bench

    if args.workers == 1 or args.workers < 0:
        raise LuvdError(f"luvd bench label: --workers must be 0 (skip) or 2 or more, got {args.workers}")
    if args.worker_pairs < 1:
        raise LuvdError(f"luvd bench label: --worker-pairs must be at least 1, got {args.worker_pairs}")
    return await run_label_bench(
        config=args.config,
        repeats=args.repeats,
        as_json=args.json,
        out=args.out,
        workers=args.workers,
        worker_pairs=args.worker_pairs,
    )
