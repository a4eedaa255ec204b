"""``luvd calibrate``: the flags, and the run from a sweep to printed or written ``[labels]``.

OpenCV is kept to one thread by the command (``cv2.setNumThreads(1)``).
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from pathlib import Path

import cv2

from ...config import RigConfig, load_rig
from ...config.load import EMBEDDED_SIM
from .errors import CalibrationError
from .hues import COLOUR_HUES, parse_hints
from .live import capture_sweep
from .report import save_report
from .rigfile import labels_section, write_labels
from .sweep import Sweep, load_sweep, load_sweep_dir, save_sweep
from .thresholds import calibrate

__all__ = ["add_command", "run"]


def add_command(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Register ``luvd calibrate`` on the CLI's subparsers."""
    s = sub.add_parser(
        "calibrate",
        help="pick the UV exposure and each paint's HSV thresholds automatically",
        description=(
            "Without --std/--dir, ask the running daemon of --config for a pair (its UV exposures are the sweep). "
            "With --std and --uv (once per exposure; exposures from --exposure or from file names like uv_80.png), "
            "or --dir DIR holding std.png and uv_<exposure>.png, calibrate from files. Prints the [labels] TOML, "
            "or rewrites the rig file in place with --write."
        ),
    )
    s.add_argument("--config", type=Path, help="rig TOML file (default: the embedded simulated rig)")
    s.add_argument("--camera", help="camera to calibrate (default: the rig's first)")
    s.add_argument("--robot", default="calibrate", help="robot name for the capture request (default calibrate)")
    s.add_argument("--pairs", type=int, default=1, help="pairs to capture and pool (default 1)")
    s.add_argument("--timeout", type=float, default=10.0, help="seconds per capture (default 10)")
    s.add_argument("--std", type=Path, help="saved std frame (PNG)")
    s.add_argument("--uv", type=Path, action="append", default=[], help="saved UV frame (PNG), once per exposure")
    s.add_argument("--exposure", type=float, action="append", default=[], help="exposure of each --uv, in order")
    s.add_argument("--dir", type=Path, help="directory with std.png and uv_<exposure>.png")
    s.add_argument("--class", dest="hints", action="append", default=[], metavar="NAME=COLOUR",
                   help=f"class NAME wears COLOUR paint ({', '.join(COLOUR_HUES)} or an OpenCV hue); repeatable")
    s.add_argument("--on", choices=["labeller", "picked"], default="labeller",
                   help="pick thresholds on what the labeller sees under [labels] hdr (default), "
                   "or on the picked exposure alone (a rig that will capture only that one)")
    s.add_argument("--write", action="store_true", help="rewrite --config's [labels] in place, comments kept")
    s.add_argument("--report", type=Path, metavar="PATH.png", help="save a report image")
    s.add_argument("--save", type=Path, metavar="DIR", help="save the sweep used, to calibrate again offline")
    s.set_defaults(run=run)


async def run(args: argparse.Namespace) -> int:
    """``luvd calibrate``: see :func:`add_command` for the flags."""
    cv2.setNumThreads(1)
    if args.write and args.config is None:
        raise CalibrationError("--write needs --config FILE: the embedded simulated rig is not yours to rewrite")
    if args.pairs < 1:
        raise CalibrationError(f"--pairs must be at least 1, got {args.pairs}")
    hints = parse_hints(args.hints)
    cfg = load_rig(args.config)
    sweep = await _sweep_from_args(args, cfg)
    if args.save is not None:
        save_sweep(sweep, args.save)
    cal = await asyncio.to_thread(lambda: calibrate(sweep, cfg.labels, hints, on=args.on))
    for line in cal.warnings:
        print(f"luvd calibrate: warning: {line}", file=sys.stderr)
    if args.report is not None:
        save_report(cal, args.report)
    summary = "\n".join(f"# {line}" for line in cal.summary())
    if args.write:
        path = write_labels(args.config, cal)
        print(f"{summary}\n# wrote [labels] of {path}")
    else:
        text = (args.config or EMBEDDED_SIM).read_text(encoding="utf-8")
        print(f"{summary}\n{labels_section(text, cal)}", end="")
    return 0


async def _sweep_from_args(args: argparse.Namespace, cfg: RigConfig) -> Sweep:
    if args.dir is not None:
        if args.std is not None or args.uv:
            raise CalibrationError("give either --dir or --std/--uv, not both")
        return load_sweep_dir(args.dir)
    if args.std is not None or args.uv:
        if args.std is None:
            raise CalibrationError("--uv needs --std: the std frame tells reflection from glow")
        return load_sweep(args.std, args.uv, args.exposure)
    if args.exposure:
        raise CalibrationError("--exposure only applies to --uv files; a live rig reports its own exposures")
    return await capture_sweep(cfg, camera=args.camera, robot=args.robot, timeout=args.timeout, pairs=args.pairs)
