"""The command line of luvd.learn, without torch.

``luvd`` builds every subcommand's parser at start-up, and the daemon, the
labeller and the storage writer must start without torch (it is the
optional ``luvd[train]`` extra, and importing it costs a second and a few
hundred MB). So the parsers live here, and each command's module, which
imports torch, is imported only when that command runs.
"""

from __future__ import annotations

from pathlib import Path

from luvd.commands import Subcommands, deferred
from luvd.learn import recipe


def add_eval(sub: Subcommands) -> None:
    """Register ``luvd eval``."""
    p = sub.add_parser("eval", help="score a trained model against a labelled dataset (IoU per class, keypoint error)")
    p.add_argument("model", type=Path, metavar="MODEL", help="the model file (luvd train --out)")
    p.add_argument(
        "dataset", type=Path, metavar="DATASET", help="a labelled dataset, best a test set from luvd testset"
    )
    p.add_argument(
        "--camera", default=None, help="which camera's images (default: the model's, from its card; else cam0)"
    )
    p.add_argument(
        "--threshold",
        type=float,
        default=0.5,
        help="probability that makes a mask pixel or a peak (default 0.5,"
        " where a seg model's per-class cuts, chosen on its validation split, already sit)",
    )
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument("--out", type=Path, default=None, help="also write the JSON to this file")
    p.set_defaults(run=deferred("luvd.learn.evaluate"), command="eval")


def add_train(sub: Subcommands) -> None:
    """Register ``luvd train``."""
    p = sub.add_parser("train", help="train a U-Net on a dataset's labels (masks or keypoints), on the CPU")
    p.add_argument("dataset", type=Path, metavar="DATASET", help="the dataset directory written by luvd store")
    p.add_argument(
        "--task",
        required=True,
        choices=("seg", "keypoints"),
        help="seg: one mask per class; keypoints: one heatmap per keypoint class",
    )
    p.add_argument("--out", type=Path, required=True, help="the model file to write (its card goes beside it)")
    p.add_argument("--epochs", type=int, default=None, help=f"epochs (default {recipe.EPOCHS}, or what fits --minutes)")
    p.add_argument("--minutes", type=float, default=None, help="time budget: the run is planned to end within it")
    p.add_argument(
        "--size",
        type=int,
        default=recipe.CROP_PX,
        help=f"training crop side in pixels, native resolution (default {recipe.CROP_PX})",
    )
    p.add_argument("--batch", type=int, default=recipe.BATCH, help=f"crops per step (default {recipe.BATCH})")
    p.add_argument("--depth", type=int, default=recipe.DEPTH, help=f"U-Net levels (default {recipe.DEPTH})")
    p.add_argument(
        "--base", type=int, default=recipe.BASE, help=f"U-Net channels at full resolution (default {recipe.BASE})"
    )
    p.add_argument("--lr", type=float, default=recipe.LR, help=f"peak AdamW learning rate (default {recipe.LR:g})")
    p.add_argument(
        "--bce-weight",
        type=float,
        default=recipe.BCE_WEIGHT,
        help=f"weight of the BCE term beside Dice in the mask loss (default {recipe.BCE_WEIGHT:g}: at 1, a"
        " broad class such as a towel drowns the thin ones)",
    )
    p.add_argument(
        "--seed", type=int, default=0, help="seed of the split, the initial weights and every draw (default 0)"
    )
    p.add_argument("--camera", default=None, help="camera whose images to learn (default: the first of the first pair)")
    p.add_argument("--classes", default=None, help="comma-separated classes to learn (default: all the task can)")
    p.add_argument(
        "--repeats", type=int, default=recipe.REPEATS, help=f"crops of each pair per epoch (default {recipe.REPEATS})"
    )
    p.add_argument("--workers", type=int, default=0, help="DataLoader worker processes (default 0)")
    p.add_argument(
        "--cache-mb",
        type=float,
        default=2048.0,
        help="decoded images and labels kept in memory, per process (default 2048; 0 decodes every time)",
    )
    p.add_argument("--fp32", action="store_true", help="no bf16 autocast (3-4x slower on CPUs with AVX-512)")
    p.add_argument(
        "--stop-after", type=int, default=None, metavar="N", help="stop after epoch N (checkpointed; --resume goes on)"
    )
    p.add_argument("--resume", action="store_true", help="continue from OUT.ckpt with the same settings")
    p.add_argument("--json", action="store_true", help="print the model card as JSON")
    p.set_defaults(run=deferred("luvd.learn.train", "run_train"), command="train")
