"""``luvd export coco|masks DIR``: the flags, shared by both exports."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from luvd.commands import Subcommands
from luvd.config import load_rig
from luvd.dataset.reader import open_dataset
from luvd.export.coco import coco_export
from luvd.export.masks import masks_export
from luvd.export.splits import parse_fractions


def add_command(sub: Subcommands) -> None:
    """Register ``luvd export`` with its two formats."""
    p = sub.add_parser("export", help="export a dataset for other trainers: COCO JSON or per-class mask folders")
    formats = p.add_subparsers(metavar="FORMAT")
    for name, what in (
        ("coco", "COCO instances JSON with RLE masks and keypoints"),
        ("masks", "per-class PNG mask folders"),
    ):
        f = formats.add_parser(name, help=what)
        f.add_argument("dir", type=Path, metavar="DIR", help="a luvd dataset directory (luvd store --out)")
        f.add_argument("--out", type=Path, help=f"where to write (default: DIR/exports/{name})")
        f.add_argument("--split", default="0.8,0.1,0.1", help="train,val,test fractions by pair (default 0.8,0.1,0.1)")
        f.add_argument("--seed", type=int, default=0, help="which pairs go to which split (default 0)")
        if name == "coco":
            f.add_argument(
                "--config",
                type=Path,
                help="rig TOML whose [labels] name the categories (default: the dataset's classes)",
            )
        f.set_defaults(run=_run, format=name)


async def _run(args: argparse.Namespace) -> int:
    ds = open_dataset(args.dir)
    out = args.out or args.dir / "exports" / args.format
    fractions = parse_fractions(args.split)
    if args.format == "coco":
        labels = load_rig(args.config).labels if args.config else None
        written = coco_export(ds, out, labels=labels, fractions=fractions, seed=args.seed)
        print(json.dumps({name: str(path) for name, path in written.items()}, indent=2))
    else:
        counts = masks_export(ds, out, fractions=fractions, seed=args.seed)
        print(json.dumps({"out": str(out), "images": counts}, indent=2))
    return 0
