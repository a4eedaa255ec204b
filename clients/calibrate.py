"""``luvd calibrate``: pairs from a running daemon or from files, to printed or written ``[labels]``.

Calibration itself is :mod:`luvd.labelling.calibrate`, a library that
needs no rig; this is the program around it, and the only part that can
ask a live rig for pairs, through the robot client. OpenCV is kept to one
thread by the command (``cv2.setNumThreads(1)``).
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from pathlib import Path

import cv2

from luvd import protocol
from luvd.bus import Bus, Inbox, Message, client_config
from luvd.commands import Subcommands
from luvd.config import LabelConfig, RigConfig, load_rig
from luvd.labelling.calibrate.errors import CalibrationError
from luvd.labelling.calibrate.hues import COLOUR_HUES, parse_hints
from luvd.labelling.calibrate.report import save_report
from luvd.labelling.calibrate.rigfile import labels_section, write_labels
from luvd.labelling.calibrate.sweep import Sweep, load_pairs, load_sweep, save_sweeps
from luvd.labelling.calibrate.thresholds import calibrate

from .robot import RigClient

__all__ = ["add_command", "capture_sweep", "run"]


def add_command(sub: Subcommands) -> None:
    """Register ``luvd calibrate`` on the CLI's subparsers."""
    s = sub.add_parser(
        "calibrate",
        help="pick the UV exposure, the camera's leak model and each paint's HSV rules automatically",
        description=(
            "Without --std/--dir, ask the running daemon of --config for --pairs pairs (move the scene between them). "
            "With --dir DIR, calibrate on every pair of a pair folder (NAME_std.png with NAME_uv.png or "
            "NAME_uv_<exposure>.png; see docs/configuration.md); with --std and --uv, on one pair. Pairs are pooled. "
            "Prints the [labels] TOML, or rewrites the rig file in place with --write."
        ),
    )
    s.add_argument(
        "--config", type=Path, help="rig TOML file whose classes to calibrate (default: none; --class names them)"
    )
    s.add_argument("--camera", help="camera whose leak model to write (default: the rig's first, or cam0)")
    s.add_argument("--robot", default="calibrate", help="robot name for the capture requests (default calibrate)")
    s.add_argument("--pairs", type=int, default=None, help="pairs to capture from a live rig and pool (default 3)")
    s.add_argument("--timeout", type=float, default=10.0, help="seconds per capture (default 10)")
    s.add_argument("--std", type=Path, help="one saved std frame (PNG)")
    s.add_argument("--uv", type=Path, action="append", default=[], help="its UV frame (PNG), once per exposure")
    s.add_argument("--exposure", type=float, action="append", default=[], help="exposure of each --uv, in order")
    s.add_argument("--dir", type=Path, help="a pair folder: every pair in it is pooled")
    s.add_argument(
        "--class",
        dest="hints",
        action="append",
        default=[],
        metavar="NAME=COLOUR[:keypoints]",
        help=f"calibrate class NAME, which wears COLOUR paint ({', '.join(COLOUR_HUES)} or an OpenCV hue); "
        "a mask unless :keypoints follows; repeatable. Without any, the classes of --config",
    )
    s.add_argument(
        "--on",
        choices=["labeller", "picked"],
        default="labeller",
        help="pick thresholds on what the labeller sees under [labels] hdr (default), "
        "or on the picked exposure alone (a rig that will capture only that one)",
    )
    s.add_argument(
        "--no-leave-one-out",
        dest="loo",
        action="store_false",
        help="skip the leave-one-out estimate of the IoU the rules will get (one calibration per pair)",
    )
    s.add_argument("--write", action="store_true", help="rewrite --config's [labels] in place, comments kept")
    s.add_argument("--report", type=Path, metavar="PATH.png", help="save a report image")
    s.add_argument(
        "--save", type=Path, metavar="DIR", help="save the pairs used as a pair folder, to calibrate again offline"
    )
    s.set_defaults(run=run)


async def run(args: argparse.Namespace) -> int:
    """``luvd calibrate``: see :func:`add_command` for the flags."""
    cv2.setNumThreads(1)
    if args.write and args.config is None:
        raise CalibrationError("--write needs --config FILE: there is no rig file to rewrite")
    hints, kinds = parse_hints(args.hints)
    cfg = load_rig(args.config) if args.config is not None else None
    if cfg is None and not hints and args.dir is None and args.std is None:
        cfg = load_rig(None)  # a live capture needs a rig: the embedded simulated one
    base = cfg.labels if cfg is not None and args.config is not None else LabelConfig()
    camera = args.camera or (next(iter(cfg.cameras)) if cfg is not None and cfg.cameras else "cam0")
    sweeps = await _sweeps_from_args(args, cfg, camera)
    if args.save is not None:
        save_sweeps(sweeps, args.save)
    cal = await asyncio.to_thread(
        lambda: calibrate(sweeps, base, hints, kinds=kinds, on=args.on, camera=camera, leave_one_out=args.loo)
    )
    for line in cal.warnings:
        print(f"luvd calibrate: warning: {line}", file=sys.stderr)
    if args.report is not None:
        save_report(cal, args.report)
    summary = "\n".join(f"# {line}" for line in cal.summary())
    if args.write:
        path = write_labels(args.config, cal)
        print(f"{summary}\n# wrote [labels] of {path}")
    else:
        text = args.config.read_text(encoding="utf-8") if args.config is not None else ""
        print(f"{summary}\n{labels_section(text, cal)}", end="")
    return 0


async def _sweeps_from_args(args: argparse.Namespace, cfg: RigConfig | None, camera: str) -> list[Sweep]:
    files = args.dir is not None or args.std is not None or bool(args.uv)
    if files and args.pairs is not None:
        raise CalibrationError("--pairs asks a live rig for pairs; with files, put every pair in one --dir pair folder")
    if args.dir is not None:
        if args.std is not None or args.uv:
            raise CalibrationError("give either --dir or --std/--uv, not both")
        return load_pairs(args.dir)
    if args.std is not None or args.uv:
        if args.std is None:
            raise CalibrationError("--uv needs --std: the std frame tells reflection from glow")
        return [load_sweep(args.std, args.uv, args.exposure)]
    if args.exposure:
        raise CalibrationError("--exposure only applies to --uv files; a live rig reports its own exposures")
    pairs = 3 if args.pairs is None else args.pairs
    if pairs < 1:
        raise CalibrationError(f"--pairs must be at least 1, got {pairs}")
    assert cfg is not None
    return await capture_sweep(cfg, camera=camera, robot=args.robot, timeout=args.timeout, pairs=pairs)


async def capture_sweep(
    cfg: RigConfig, *, camera: str | None = None, robot: str = "calibrate", timeout: float = 10.0, pairs: int = 1
) -> list[Sweep]:
    """Sweeps from a running daemon, one per pair: each pair's UV exposures are its sweep.

    Calibration pools the pairs; move the scene between them, if a robot
    can, so they show more paint and more of what is not paint.
    """
    protocol.validate_name("robot", robot)
    cam = camera or next(iter(cfg.cameras))
    if cam not in cfg.cameras:
        raise CalibrationError(f"no camera {cam!r} in rig {cfg.rig!r}; it has {', '.join(cfg.cameras)}")
    got: list[protocol.CameraShot] = []
    async with Bus(client_config(cfg.zenoh)) as bus:
        client = RigClient(cfg.rig, bus=bus)
        await client.wait_for_daemon(timeout=min(timeout, 10.0))
        # Subscribed before asking: a pair published before its reply is read would be missed.
        inbox = bus.subscribe(protocol.pairs_selector(cfg.rig, robot), capacity=4)
        for n in range(pairs):
            result = await client.capture(robot, meta={"purpose": "calibrate", "n": n}, cameras=[cam], timeout=timeout)
            got.append(await _pair_shot(inbox, result.pair_id, cam, timeout))
    return [
        Sweep(
            protocol.pixels(s.std),
            tuple(protocol.pixels(image) for image in s.uv),
            tuple(float(e) for e in s.uv_exposures),
            source=f"{cfg.rig}-{cam}-{n}",
        )
        for n, s in enumerate(got)
    ]


async def _pair_shot(inbox: Inbox[Message], pair_id: str, camera: str, timeout: float) -> protocol.CameraShot:
    """The camera's shot from the pair ``pair_id``, skipping any other pair of this robot."""
    deadline = time.monotonic() + timeout
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise CalibrationError(f"pair {pair_id} was captured but never arrived within {timeout:.0f} s")
        try:
            msg = await asyncio.wait_for(inbox.get(), remaining)
        except TimeoutError:
            continue
        pair = protocol.PairMessage.decode(msg.payload.to_bytes())
        if pair.pair_id == pair_id:
            return pair.cameras[camera]
