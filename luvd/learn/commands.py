"""The command line of luvd.learn, without torch.

``luvd`` builds every subcommand's parser at start-up, and the daemon, the
labeller and the storage writer must start without torch (it is the
optional ``luvd[train]`` extra, and importing it costs a second and a few
hundred MB). So the parsers live here, and each command's module, which
imports torch, is imported only when that command runs.
"""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Awaitable, Callable
from pathlib import Path

from ..errors import LuvdError

Run = Callable[[argparse.Namespace], Awaitable[int]]


def deferred(module: str, name: str = "run") -> Run:
    """A command's ``run`` that imports ``module`` when called, saying what to install if torch is missing."""

    async def run(args: argparse.Namespace) -> int:
        try:
            target: Run = getattr(importlib.import_module(module), name)
        except ModuleNotFoundError as exc:
            if exc.name != "torch":
                raise
            raise LuvdError(
                f"'luvd {args.command}' needs torch, which is not installed; install the CPU build and the extra:"
                " pip install torch==2.13.0 && pip install 'luvd[train]'"
            ) from None
        return await target(args)

    return run


def add_eval(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Register ``luvd eval``."""
    p = sub.add_parser("eval", help="score a trained model against a labelled dataset (IoU per class, keypoint error)")
    p.add_argument("model", type=Path, metavar="MODEL", help="the model file (luvd train --out)")
    p.add_argument("dataset", type=Path, metavar="DATASET", help="a labelled dataset, best a test set from luvd testset")
    p.add_argument("--camera", default=None, help="which camera's images (default: the model's, from its card; else cam0)")
    p.add_argument("--threshold", type=float, default=0.5, help="probability that makes a mask pixel or a peak (default 0.5)")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument("--out", type=Path, default=None, help="also write the JSON to this file")
    p.set_defaults(run=deferred("luvd.learn.evaluate"), command="eval")
