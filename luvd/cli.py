"""The ``luvd`` command line: one program, a subcommand per job."""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import sys
from pathlib import Path
from typing import Any

from .config import load_rig
from .errors import CaptureError, ConfigError, LuvdError

log = logging.getLogger("luvd")


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=getattr(logging, args.log_level.upper()),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    if not hasattr(args, "run"):
        parser.print_help()
        return 2
    try:
        return int(asyncio.run(args.run(args)) or 0)
    except ConfigError as exc:
        print(f"luvd: configuration error\n{exc}", file=sys.stderr)
        return 2
    except CaptureError as exc:
        print(f"luvd: {exc.code}: {exc}", file=sys.stderr)
        return 1
    except LuvdError as exc:
        print(f"luvd: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="luvd", description="Capture daemon for LUV (Labels from UltraViolet).")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    sub = p.add_subparsers(metavar="COMMAND")

    s = sub.add_parser("serve", help="run the daemon for one rig")
    s.add_argument("--config", type=Path, help="rig TOML file (default: the embedded simulated rig)")
    s.set_defaults(run=_serve)

    s = sub.add_parser("capture", help="ask a running daemon for one verified pair")
    s.add_argument("--config", type=Path, help="rig TOML file (default: the embedded simulated rig)")
    s.add_argument("--robot", required=True, help="this robot's name, [A-Za-z0-9_-]{1,64}")
    s.add_argument("--camera", action="append", dest="cameras", help="camera to capture (repeatable; default all)")
    s.add_argument("--meta", action="append", default=[], metavar="KEY=VALUE", help="metadata copied into the pair")
    s.add_argument("--timeout", type=float, default=10.0, help="seconds before DEADLINE_EXCEEDED (default 10)")
    s.add_argument("--json", action="store_true", help="print the reply as JSON")
    s.set_defaults(run=_capture)

    s = sub.add_parser("status", help="print a running daemon's status once")
    s.add_argument("--config", type=Path, help="rig TOML file (default: the embedded simulated rig)")
    s.add_argument("--timeout", type=float, default=5.0)
    s.set_defaults(run=_status)

    s = sub.add_parser(
        "uv-off", help="switch every UV plug of the rig off and read it back (the daemon unit's ExecStopPost)"
    )
    s.add_argument("--config", type=Path, help="rig TOML file (default: the embedded simulated rig)")
    s.set_defaults(run=_uv_off)

    s = sub.add_parser("sim-plug", help="run one simulated Kasa plug on loopback")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, required=True)
    s.add_argument("--alias", default=None)
    s.add_argument("--world", type=Path, default=None, help="world directory shared with simulated cameras")
    s.add_argument("--latency-ms", type=float, nargs=2, default=(40.0, 80.0), metavar=("LOW", "HIGH"))
    s.add_argument("--ramp-ms", type=float, default=10.0)
    s.set_defaults(run=_sim_plug)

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
    s.set_defaults(run=_demo)

    from clients.infer import add_command as add_infer
    from clients.labeller import add_command as add_label
    from clients.store import add_command as add_store
    from clients.viewer import add_command as add_view

    from .certs import add_command as add_certs
    from .dataset.info import add_command as add_dataset
    from .export import add_command as add_export
    from .labelling.calibrate import add_command as add_calibrate
    from .labelling.evaluate import add_command as add_eval_labels
    from .learn.commands import add_eval, add_train, deferred
    from .learn.testset import add_command as add_testset
    from .router import add_command as add_router
    from .sim.pairs import add_command as add_sim_pairs

    add_label(sub)
    add_store(sub)
    add_eval_labels(sub)
    add_calibrate(sub)
    add_dataset(sub)
    add_export(sub)
    add_testset(sub)
    add_sim_pairs(sub)
    add_train(sub)
    add_eval(sub)
    add_infer(sub)
    add_view(sub)
    add_router(sub)
    add_certs(sub)

    s = sub.add_parser("bench", help="benchmarks on the simulated rig")
    bench = s.add_subparsers(metavar="BENCH")
    b = bench.add_parser("cycle", help="cycle time against the physical floor and the original code")
    b.add_argument("--pairs", type=int, default=30, help="captures per measurement (default 30)")
    b.add_argument("--json", action="store_true", help="print the results as JSON")
    b.add_argument("--out", type=Path, default=Path("bench-cycle.json"), help="where to write the JSON")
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
    b.add_argument("--json", action="store_true", help="print the results as JSON")
    b.add_argument("--out", type=Path, default=Path("bench-label.json"), help="where to write the JSON")
    b.set_defaults(run=_bench_label)
    b = bench.add_parser("store", help="storage writer throughput and memory for 1280x720 pairs with labels")
    b.add_argument("--pairs", type=int, default=150, help="pairs per run (default 150)")
    b.add_argument(
        "--runs", type=int, default=3, help="runs with PNG on the wire, the median is the figure (default 3)"
    )
    b.add_argument(
        "--dir", type=Path, help="where the bench datasets go, on the disk to measure (default: the temp dir)"
    )
    b.add_argument("--json", action="store_true", help="print the results as JSON")
    b.add_argument("--out", type=Path, default=Path("bench-store.json"), help="where to write the JSON")
    b.set_defaults(run=_bench_store)
    b = bench.add_parser(
        "view", help="what luvd view and its browsers cost the rig: cycle time and CPU, with and without"
    )
    b.add_argument("--pairs", type=int, default=20, help="captures per phase (default 20)")
    b.add_argument("--browsers", type=int, default=3, help="headless Chromium pages watching (default 3)")
    b.add_argument("--json", action="store_true", help="print the results as JSON")
    b.add_argument("--out", type=Path, default=Path("bench-view.json"), help="where to write the JSON")
    b.set_defaults(run=_bench_view)
    b = bench.add_parser("bus", help="pair delivery rate and latency: one host, and across hosts over TCP and TLS")
    from .bench.bus import add_arguments as bus_arguments

    bus_arguments(b)
    b.set_defaults(run=_bench_bus)
    b = bench.add_parser("train", help="U-Net training step time and images per second, bf16 against fp32")
    b.add_argument("--json", action="store_true", help="print the results as JSON")
    b.add_argument("--out", type=Path, default=Path("bench-train.json"), help="where to write the JSON")
    b.set_defaults(run=deferred("luvd.bench.train", "run_bench"), command="bench train")
    b = bench.add_parser("infer", help="live inference fps at 640x360 and frame-to-prediction latency over Zenoh")
    b.add_argument("--json", action="store_true", help="print the results as JSON")
    b.add_argument("--out", type=Path, default=Path("bench-infer.json"), help="where to write the JSON")
    b.set_defaults(run=deferred("luvd.bench.infer", "run_bench"), command="bench infer")
    b = bench.add_parser("protocol", help="microseconds per message of the protocol's codecs, beside bare msgpack")
    b.add_argument(
        "--baseline",
        type=Path,
        help="another implementation of luvd/protocol.py to time in the same run (git show REV:luvd/protocol.py > FILE)",
    )
    b.add_argument("--repeats", type=int, default=7, help="timed runs per figure, the median is the figure (default 7)")
    b.add_argument("--json", action="store_true", help="print the results as JSON")
    b.add_argument("--out", type=Path, default=Path("bench-protocol.json"), help="where to write the JSON")
    b.set_defaults(run=deferred("luvd.bench.protocol", "run_bench"), command="bench protocol")
    return p


async def _serve(args: argparse.Namespace) -> int:
    from .daemon import Daemon
    from .tasks import run_until_signalled

    await run_until_signalled(Daemon(load_rig(args.config)).run)
    return 0


def _parse_meta(items: list[str]) -> dict[str, Any]:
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


async def _capture(args: argparse.Namespace) -> int:
    from clients.robot import RigClient

    from . import protocol
    from .bus import client_config

    cfg = load_rig(args.config)
    protocol.validate_name("robot", args.robot)  # a bad name is the user's to fix, daemon or not
    meta = _parse_meta(args.meta)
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


async def _uv_off(args: argparse.Namespace) -> int:
    from .uv_off import uv_off

    for name in await uv_off(load_rig(args.config)):
        print(f"UV plug {name!r}: off")
    return 0


async def _status(args: argparse.Namespace) -> int:
    from . import protocol
    from .bus import Bus, client_config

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
    return 0


async def _sim_plug(args: argparse.Namespace) -> int:
    from .sim.plug import run_plug

    await run_plug(
        args.host,
        args.port,
        alias=args.alias or f"luvd-sim-{args.port}",
        world_dir=args.world,
        relay_latency_s=(args.latency_ms[0] / 1000.0, args.latency_ms[1] / 1000.0),
        led_ramp_s=args.ramp_ms / 1000.0,
    )
    return 0


async def _demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    return await run_demo(
        load_rig(args.config),
        robots=args.robots,
        pairs=args.pairs,
        as_json=args.json,
        out=args.out,
        view_port=args.view,
        model=args.model,
    )


async def _bench_cycle(args: argparse.Namespace) -> int:
    from .bench.cycle import run_cycle_bench

    return await run_cycle_bench(pairs=args.pairs, as_json=args.json, out=args.out)


async def _bench_store(args: argparse.Namespace) -> int:
    from .bench.store import run_store_bench

    if args.pairs < 1:
        raise LuvdError(f"--pairs must be at least 1, got {args.pairs}")
    if args.runs < 1:
        raise LuvdError(f"--runs must be at least 1, got {args.runs}")
    return await run_store_bench(pairs=args.pairs, runs=args.runs, as_json=args.json, out=args.out, directory=args.dir)


async def _bench_bus(args: argparse.Namespace) -> int:
    from .bench.bus import run_bus_bench

    if args.pairs < 2 or not args.rate > 0:
        raise LuvdError(f"--pairs must be at least 2 and --rate positive, got {args.pairs} and {args.rate}")
    return await run_bus_bench(pairs=args.pairs, rate=args.rate, as_json=args.json, out=args.out)


async def _bench_view(args: argparse.Namespace) -> int:
    from .bench.view import run_view_bench

    return await run_view_bench(pairs=args.pairs, browsers=args.browsers, as_json=args.json, out=args.out)


async def _bench_label(args: argparse.Namespace) -> int:
    from .bench.label import run_label_bench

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
