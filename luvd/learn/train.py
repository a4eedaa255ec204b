"""``luvd train DATASET --task seg|keypoints --out model.pt``: a U-Net from LUV labels, on the CPU.

The loop is plain torch, shaped by the CPUs it runs on: ``channels_last``
always, and bf16 autocast where the CPU has bf16 units (3-4x faster than
fp32 with AMX); ``torch.set_num_threads`` uses every core. Samples are
native-resolution crops, small and centred on thin parts, from the defaults
of :mod:`luvd.learn.recipe`, where the measurements behind them are.

AdamW with a linear warm-up and a cosine decay to zero, planned over every
step of the run. With ``--minutes`` the plan is cut to the epochs that fit,
measured on the first one, so a time-boxed run still ends with a fully
decayed learning rate rather than being cut off at its peak.

After every epoch the model is validated on the full images of the
validation split (IoU per class for ``seg``, keypoint error for
``keypoints``) and a checkpoint is written beside the model (``model.pt``
-> ``model.pt.ckpt``: weights, optimizer, scheduler, epoch, RNG state,
history). ``--resume`` continues from it exactly: every random draw of a
sample is a function of ``(seed, epoch, index)``, and the epoch order of
``(seed, epoch)``, so an interrupted and resumed run gives the same weights
as an uninterrupted one (with the same thread count).

The model file comes with a model card (``model.pt`` -> ``model.card.json``,
also inside the file as ``Model.card``): the dataset and its pair counts,
classes and kinds, the labellers' threshold hashes, task, architecture,
settings, time, and the validation metrics.

A segmentation model's cut is chosen per class on the validation split
(``cuts`` in the card: thin needles are best cut lower than broad towels)
and moved into the head's bias, so whatever uses the model cuts at 0.5.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import torch
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from torch.nn import functional as F

from luvd import __version__
from luvd.dataset import split
from luvd.errors import LuvdError
from luvd.learn import heatmaps, recipe
from luvd.learn.data import (
    Augment,
    ClassSpec,
    DatasetSummary,
    LuvSamples,
    NoLabelledPairsError,
    open_labelled,
    summarize,
    task_classes,
)
from luvd.learn.losses import SEG_BCE_WEIGHT, loss_for
from luvd.learn.model import TASKS, Model, Task, bf16_supported, fast_cpu

CKPT_FORMAT = "luvd-train-checkpoint"
CKPT_VERSION = 1
#: Thresholds a segmentation model's per-class cut is chosen from, on its validation split.
CUT_GRID: tuple[float, ...] = tuple(round(0.1 + 0.05 * i, 2) for i in range(17))
CARD_FORMAT = "luvd-model-card"
SPLIT = (0.8, 0.1, 0.1)


class TrainError(LuvdError):
    """Training cannot start or go on as asked; the message names what and the fix."""


class ResumeError(TrainError):
    """``--resume`` without a usable checkpoint, or with settings other than the checkpoint's."""


@dataclass
class TrainConfig:
    """Everything a run depends on. The settings that shape the weights must match on ``resume``."""

    dataset: Path
    task: Task
    out: Path
    epochs: int | None = None
    minutes: float | None = None
    size: int = recipe.CROP_PX
    batch: int = recipe.BATCH
    depth: int = recipe.DEPTH
    base: int = recipe.BASE
    lr: float = recipe.LR
    weight_decay: float = 1e-4
    warmup: float = 0.05
    bce_weight: float = SEG_BCE_WEIGHT
    #: A segmentation head's initial output probability. Masks are mostly
    #: background; a head that starts at 0.5 spends its first epochs learning
    #: that, and thin classes start later (needles: epoch 7 instead of 4).
    head_prior: float | None = 0.01
    seed: int = 0
    camera: str | None = None
    classes: list[str] | None = None
    repeats: int = recipe.REPEATS
    sigma: float = heatmaps.DEFAULT_SIGMA
    augment: Augment = field(default_factory=Augment)
    bf16: bool = True
    workers: int = 0
    #: Decoded images and labels kept in memory (per process); they do not change the weights.
    cache_mb: float = 2048.0
    threads: int | None = None
    resume: bool = False
    #: Stop (checkpointed) after this many epochs in all, to split a run into sessions.
    stop_after: int | None = None

    #: Epochs when neither ``epochs`` nor ``minutes`` is given.
    DEFAULT_EPOCHS = recipe.EPOCHS
    #: Epoch cap of a run bounded by ``minutes`` alone.
    MAX_EPOCHS = 10_000

    def planned_epochs(self) -> int:
        if self.epochs is not None:
            return self.epochs
        return self.MAX_EPOCHS if self.minutes is not None else self.DEFAULT_EPOCHS

    def check(self) -> None:
        from luvd.learn.data import UnknownTaskError

        if self.task not in TASKS:
            raise UnknownTaskError(f"unknown task {self.task!r}; use --task seg (masks) or --task keypoints (heatmaps)")
        for name, value, low in (("epochs", self.epochs, 1), ("batch", self.batch, 1), ("repeats", self.repeats, 1)):
            if value is not None and value < low:
                raise TrainError(f"--{name} must be at least {low}, got {value}")
        if self.minutes is not None and not (math.isfinite(self.minutes) and self.minutes > 0):
            raise TrainError(f"--minutes must be a positive number, got {self.minutes}")
        if self.size < 16 or self.size % 16:
            raise TrainError(f"--size must be a multiple of 16 of at least 16, got {self.size}")
        if self.size % (2**self.depth):
            raise TrainError(f"--size {self.size} must be a multiple of 2**depth = {2**self.depth}")
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise TrainError(f"--lr must be a positive number, got {self.lr}")
        if self.head_prior is not None and not 0.0 < self.head_prior < 1.0:
            raise TrainError(f"head_prior must be a probability in (0, 1), got {self.head_prior}")
        if not (self.bce_weight >= 0 and math.isfinite(self.bce_weight)):
            raise TrainError(f"--bce-weight must be a number of at least 0, got {self.bce_weight}")

    def weights_settings(self) -> dict[str, Any]:
        """The settings the weights depend on: the card's ``training``, and what ``resume`` compares."""
        return {
            "epochs": self.epochs,
            "minutes": self.minutes,
            "size": self.size,
            "batch": self.batch,
            "repeats": self.repeats,
            "lr": self.lr,
            "weight_decay": self.weight_decay,
            "warmup": self.warmup,
            "optimizer": "AdamW",
            "schedule": "linear warm-up, cosine to 0",
            "loss": "bce+dice" if self.task == "seg" else "weighted bce on gaussian heatmaps",
            "bce_weight": self.bce_weight if self.task == "seg" else None,
            "head_prior": self.head_prior if self.task == "seg" else None,
            "sigma": self.sigma if self.task == "keypoints" else None,
            "seed": self.seed,
            "augment": self.augment.to_dict(),
            "bf16": self.bf16 and bf16_supported(),
            "channels_last": True,
            "split": {"fractions": list(SPLIT), "seed": self.seed},
        }


@dataclass
class TrainResult:
    """What a run produced."""

    model: Model
    card: dict[str, Any]
    model_path: Path
    card_path: Path
    checkpoint_path: Path
    history: list[dict[str, Any]]


def checkpoint_path(out: Path) -> Path:
    """``model.pt`` -> ``model.pt.ckpt``: beside the model, named after it."""
    return out.with_name(out.name + ".ckpt")


def card_path(out: Path) -> Path:
    """``model.pt`` -> ``model.card.json``."""
    return out.with_suffix(".card.json")


# --------------------------------------------------------------------------
# The learning-rate schedule.


class WarmupCosine(torch.optim.lr_scheduler.LRScheduler):
    """Linear warm-up over ``warmup_steps``, then cosine to 0 at ``total_steps``.

    ``total_steps`` may be changed after the first epoch (``--minutes``
    re-plans the run) while the warm-up stays as long as it was; both are
    part of the state dict, so a resumed run keeps the plan.
    """

    def __init__(self, optimizer: torch.optim.Optimizer, total_steps: int, warmup_steps: int) -> None:
        self.total_steps = max(1, int(total_steps))
        self.warmup_steps = max(1, int(warmup_steps))
        super().__init__(optimizer)

    def factor(self, step: int) -> float:
        warm = min(self.warmup_steps, self.total_steps)
        if step < warm:
            return (step + 1) / warm
        t = min(1.0, (step - warm) / max(1, self.total_steps - warm))
        return 0.5 * (1.0 + math.cos(math.pi * t))

    def get_lr(self) -> list[float | torch.Tensor]:
        f = self.factor(self.last_epoch)
        return [base * f for base in self.base_lrs]


def epochs_that_fit(done: int, remaining_s: float, epoch_s: float, cap: int) -> int:
    """The epochs a ``--minutes`` run plans in all: those done, and as many more of ``epoch_s`` as fit, up to ``cap``."""
    return min(cap, done + max(0, int(remaining_s // max(epoch_s, 1e-9))))


# --------------------------------------------------------------------------
# Validation.


def pad_to(x: torch.Tensor, multiple: int) -> torch.Tensor:
    """Pad ``N x C x H x W`` on the bottom and right to multiples (edge pixels), as ``Model.predict`` does."""
    h, w = x.shape[-2:]
    ph, pw = (-h) % multiple, (-w) % multiple
    if ph or pw:
        x = F.pad(x, (0, pw, 0, ph), mode="replicate")
    return x.contiguous(memory_format=torch.channels_last)


def match_points(
    pred: Sequence[tuple[float, float]], truth: Sequence[tuple[float, float]], radius: float
) -> list[float]:
    """Distances of greedy nearest pairs closer than ``radius`` (each point used once)."""
    if not len(pred) or not len(truth):
        return []
    p, t = np.asarray(pred, np.float64), np.asarray(truth, np.float64)
    d = np.linalg.norm(p[:, None, :] - t[None, :, :], axis=-1)
    out = []
    for flat in np.argsort(d, axis=None):
        i, j = np.unravel_index(flat, d.shape)
        if d[i, j] >= radius:
            break
        if np.isfinite(d[i, j]):
            out.append(float(d[i, j]))
            d[i, :] = np.inf
            d[:, j] = np.inf
    return out


@torch.inference_mode()
def validate(
    model: Model,
    samples: LuvSamples,
    loss_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    *,
    bf16: bool,
    match_px: float | None = None,
    sweep: bool = False,
) -> dict[str, Any]:
    """Loss and metrics over full validation images, one at a time (their sizes may differ).

    ``seg``: IoU per class of the thresholded (0.5) masks, pooled over all
    images (a class absent everywhere and predicted nowhere has no IoU:
    ``None``); with ``sweep``, also ``cuts``: per class the threshold of
    :data:`CUT_GRID` with the best IoU, and that IoU. ``keypoints``: points read back with
    :func:`luvd.learn.heatmaps.peaks`, matched greedily to the labels within
    ``match_px`` (default ``4 * sigma``); the mean error of the matches in
    pixels, recall and precision per class.
    """
    model.net.eval()
    radius = match_px if match_px is not None else max(4.0, 4.0 * samples.sigma)
    n_cls = len(samples.classes)
    inter, union = np.zeros(n_cls), np.zeros(n_cls)
    grid = np.array(CUT_GRID)[:, None, None, None]
    inter_g, union_g = np.zeros((len(CUT_GRID), n_cls)), np.zeros((len(CUT_GRID), n_cls))
    errors: list[list[float]] = [[] for _ in range(n_cls)]
    n_truth, n_pred = np.zeros(n_cls), np.zeros(n_cls)
    losses = []
    for index in range(len(samples.ds)):
        x, y = samples[index]
        h, w = x.shape[-2:]
        with fast_cpu(bf16):
            logits = model.net(pad_to(x[None], model.net.multiple))
        logits = logits.float()[..., :h, :w]
        losses.append(float(loss_fn(logits, y[None])))
        probs = torch.sigmoid(logits)[0].numpy()
        target = y.numpy()
        if samples.task == "seg":
            p, t = probs > 0.5, target > 0.5
            inter += (p & t).sum(axis=(1, 2))
            union += (p | t).sum(axis=(1, 2))
            if sweep:
                pg = probs[None] > grid
                inter_g += (pg & t).sum(axis=(2, 3))
                union_g += (pg | t).sum(axis=(2, 3))
        else:
            for c, truth in enumerate(samples.keypoints(index)):
                found = heatmaps.peaks(probs[c])
                errors[c].extend(match_points(found, truth, radius))
                n_truth[c] += len(truth)
                n_pred[c] += len(found)
    out: dict[str, Any] = {"loss": float(np.mean(losses)) if losses else None, "images": len(losses)}
    names = [c.name for c in samples.classes]
    if samples.task == "seg":
        iou = {n: (float(i / u) if u else None) for n, i, u in zip(names, inter, union)}
        scored = [v for v in iou.values() if v is not None]
        out["iou"] = iou
        out["mean_iou"] = float(np.mean(scored)) if scored else None
        if sweep:
            out["cuts"] = {n: _best_cut(inter_g[:, c], union_g[:, c]) for c, n in enumerate(names)}
    else:
        per = {}
        for c, n in enumerate(names):
            per[n] = {
                "error_px": float(np.mean(errors[c])) if errors[c] else None,
                "recall": float(len(errors[c]) / n_truth[c]) if n_truth[c] else None,
                "precision": float(len(errors[c]) / n_pred[c]) if n_pred[c] else None,
                "points": int(n_truth[c]),
            }
        matched = [e for errs in errors for e in errs]
        out["keypoints"] = per
        out["match_px"] = radius
        out["error_px"] = float(np.mean(matched)) if matched else None
        out["recall"] = float(len(matched) / n_truth.sum()) if n_truth.sum() else None
    return out


def _best_cut(inter: np.ndarray, union: np.ndarray) -> dict[str, float | None]:
    """The grid threshold with the best IoU (the one nearest 0.5 among equals); 0.5 for a class never seen."""
    if not union.any():
        return {"threshold": 0.5, "iou": None}
    iou = np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)
    best = max(range(len(CUT_GRID)), key=lambda i: (round(float(iou[i]), 6), -abs(CUT_GRID[i] - 0.5)))
    return {"threshold": CUT_GRID[best], "iou": float(iou[best])}


def _headline(task: str, metrics: dict[str, Any]) -> str:
    if task == "seg":
        v = metrics.get("mean_iou")
        return "val IoU " + ("-" if v is None else f"{v:.3f}")
    e, r = metrics.get("error_px"), metrics.get("recall")
    return "kp err " + ("-" if e is None else f"{e:.2f}px") + " recall " + ("-" if r is None else f"{r:.2f}")


# --------------------------------------------------------------------------
# Checkpoints.


def _atomic_save(obj: Any, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def _atomic_write_text(text: str, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _identity(cfg: TrainConfig, summary: DatasetSummary, classes: Sequence[ClassSpec]) -> dict[str, Any]:
    """What a checkpoint must agree on to be resumed: data, task, classes, architecture, settings."""
    return {
        "dataset": str(summary.root.resolve()),
        "camera": summary.camera,
        "task": cfg.task,
        "classes": [[c.name, c.kind] for c in classes],
        "arch": {"depth": cfg.depth, "base": cfg.base},
        "training": cfg.weights_settings(),
    }


def _load_checkpoint(path: Path, identity: dict[str, Any]) -> dict[str, Any]:
    if not path.is_file():
        raise ResumeError(f"{path}: no checkpoint to resume from; run without --resume to start afresh")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises many kinds for a damaged file
        raise ResumeError(
            f"{path}: unreadable checkpoint ({type(exc).__name__}: {exc}); delete it or run without --resume"
        ) from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != CKPT_FORMAT or ckpt.get("v") != CKPT_VERSION:
        raise ResumeError(f"{path}: not a luvd training checkpoint (v{CKPT_VERSION}); run without --resume")
    theirs = json.loads(ckpt["identity"])
    diffs = _differences(theirs, json.loads(json.dumps(identity)))
    if diffs:
        raise ResumeError(
            f"{path}: the checkpoint was trained with other settings ({'; '.join(diffs[:4])});"
            " resume with the original ones, or run without --resume (or with another --out) to start afresh"
        )
    return ckpt


def _differences(a: Any, b: Any, prefix: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for key in sorted(set(a) | set(b)):
            out += _differences(a.get(key), b.get(key), f"{prefix}{key}.")
        return out
    return [] if a == b else [f"{prefix.rstrip('.')}: checkpoint {a!r}, now {b!r}"]


# --------------------------------------------------------------------------
# The loop.


def train(cfg: TrainConfig, *, console: Console | None = None, show_progress: bool = True) -> TrainResult:
    """Train, checkpointing every epoch; write the model and its card. Synchronous (CPU-bound)."""
    cfg.check()
    labelled, total_pairs = open_labelled(cfg.dataset)
    summary = summarize(labelled, pairs=total_pairs, camera=cfg.camera)
    classes = task_classes(summary.classes, cfg.task, cfg.classes)
    train_ds, val_ds, test_ds = split(labelled, SPLIT, seed=cfg.seed)
    if not len(train_ds):
        raise NoLabelledPairsError(
            f"{cfg.dataset}: the split (seed {cfg.seed}) leaves no labelled pair for training out of {len(labelled)};"
            " record more pairs or try another --seed"
        )
    val_on = "val"
    if not len(val_ds):
        val_ds, val_on = train_ds, "train"  # too few pairs for a validation split: say so in the card
    console = console or Console(stderr=True)
    identity = _identity(cfg, summary, classes)
    ckpt_file = checkpoint_path(cfg.out)

    threads_before = torch.get_num_threads()
    threads = cfg.threads or os.cpu_count() or 1
    torch.set_num_threads(threads)
    try:
        return _run(
            cfg,
            summary,
            classes,
            train_ds,
            val_ds,
            test_ds,
            val_on,
            identity,
            ckpt_file,
            threads,
            console,
            show_progress,
        )
    finally:
        torch.set_num_threads(threads_before)


def _run(
    cfg: TrainConfig,
    summary: DatasetSummary,
    classes: list[ClassSpec],
    train_ds: Any,
    val_ds: Any,
    test_ds: Any,
    val_on: str,
    identity: dict[str, Any],
    ckpt_file: Path,
    threads: int,
    console: Console,
    show_progress: bool,
) -> TrainResult:
    bf16 = cfg.bf16 and bf16_supported()
    common: dict[str, Any] = {
        "camera": summary.camera,
        "task": cfg.task,
        "classes": classes,
        "size": cfg.size,
        "seed": cfg.seed,
        "sigma": cfg.sigma,
    }
    train_samples = LuvSamples(
        train_ds, train=True, augment=cfg.augment, repeats=cfg.repeats, cache_mb=cfg.cache_mb, **common
    )
    val_samples = LuvSamples(val_ds, train=False, cache_mb=cfg.cache_mb / 4, **common)
    loss_fn = loss_for(cfg.task, bce_weight=cfg.bce_weight)

    torch.manual_seed(cfg.seed)
    model = Model.new(cfg.task, [c.name for c in classes], depth=cfg.depth, base=cfg.base)
    if cfg.task == "seg" and cfg.head_prior is not None:
        assert model.net.head.bias is not None
        with torch.no_grad():
            model.net.head.bias.fill_(math.log(cfg.head_prior / (1.0 - cfg.head_prior)))
    optimizer = torch.optim.AdamW(model.net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = math.ceil(len(train_samples) / cfg.batch)
    planned = cfg.planned_epochs()
    warm = round(cfg.warmup * planned * steps_per_epoch)
    if cfg.minutes is not None:
        warm = min(warm, steps_per_epoch)  # the plan is not known before one epoch is timed
    scheduler = WarmupCosine(optimizer, planned * steps_per_epoch, warm)
    start_epoch, history, elapsed_before = 0, [], 0.0
    if cfg.resume:
        ckpt = _load_checkpoint(ckpt_file, identity)
        model.net.load_state_dict(ckpt["model"])
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        torch.set_rng_state(ckpt["rng"]["torch"])
        start_epoch, planned = int(ckpt["epoch"]), int(ckpt["planned_epochs"])
        history, elapsed_before = json.loads(ckpt["history"]), float(ckpt["elapsed_s"])
        console.print(f"resuming {ckpt_file} after epoch {start_epoch} of {planned}")

    started = time.time()
    t0 = time.perf_counter()
    budget_s = cfg.minutes * 60.0 if cfg.minutes is not None else None
    last_epoch = min(planned, cfg.stop_after) if cfg.stop_after is not None else planned
    metrics: dict[str, Any] = history[-1]["val"] if history else {}
    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[stats]}"),
    )
    epoch = start_epoch
    with Progress(*columns, console=console, disable=not show_progress) as progress:
        bar = progress.add_task(
            f"train {cfg.task}",
            total=planned * steps_per_epoch,
            completed=start_epoch * steps_per_epoch,
            stats=_headline(cfg.task, metrics),
        )
        while epoch < last_epoch:
            t_epoch = time.perf_counter()
            model.net.train()
            train_samples.set_epoch(epoch)
            order = np.random.default_rng([cfg.seed & 0xFFFFFFFF, epoch, 0x0DE7]).permutation(len(train_samples))
            loader = torch.utils.data.DataLoader(
                train_samples, batch_size=cfg.batch, sampler=order.tolist(), num_workers=cfg.workers, drop_last=False
            )
            total, count = 0.0, 0
            for x, y in loader:
                x = x.contiguous(memory_format=torch.channels_last)
                with fast_cpu(bf16):
                    logits = model.net(x)
                loss = loss_fn(logits, y)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                scheduler.step()
                total += float(loss.detach()) * len(x)
                count += len(x)
                progress.update(bar, advance=1, stats=f"loss {total / count:.4f}  {_headline(cfg.task, metrics)}")
            metrics = validate(model, val_samples, loss_fn, bf16=bf16)
            epoch += 1
            seconds = time.perf_counter() - t_epoch
            history.append(
                {
                    "epoch": epoch,
                    "train_loss": total / max(1, count),
                    "val_loss": metrics["loss"],
                    "lr": optimizer.param_groups[0]["lr"],
                    "seconds": round(seconds, 3),
                    "val": metrics,
                }
            )
            replan = epoch == start_epoch + 1 or (start_epoch == 0 and epoch == 2)
            if budget_s is not None and replan and epoch < planned:
                # Re-plan the whole run to what fits the time budget, so the LR still decays to 0.
                # Again after epoch 2, the first with the decoded pairs cached: the first
                # epoch decodes every image and took 35 s where the rest take 27, which
                # planned a 14-minute run 5 epochs short. The cosine is then near its top,
                # so stretching it moves the learning rate by under 1 %.
                cap = planned if epoch == start_epoch + 1 else cfg.planned_epochs()
                fits = epochs_that_fit(epoch, budget_s - (time.perf_counter() - t0), seconds, cap)
                if fits != planned:
                    planned = fits
                    scheduler.total_steps = planned * steps_per_epoch
                    last_epoch = min(planned, cfg.stop_after) if cfg.stop_after is not None else planned
                    progress.update(bar, total=planned * steps_per_epoch)
            elapsed = elapsed_before + (time.perf_counter() - t0)
            _atomic_save(
                {
                    "format": CKPT_FORMAT,
                    "v": CKPT_VERSION,
                    "identity": json.dumps(identity),
                    "epoch": epoch,
                    "planned_epochs": planned,
                    "model": model.net.state_dict(),
                    "optimizer": optimizer.state_dict(),
                    "scheduler": scheduler.state_dict(),
                    "rng": {"torch": torch.get_rng_state()},
                    "history": json.dumps(history),
                    "elapsed_s": elapsed,
                },
                ckpt_file,
            )
            progress.update(bar, stats=f"loss {total / max(1, count):.4f}  {_headline(cfg.task, metrics)}")
            if budget_s is not None and time.perf_counter() - t0 >= budget_s:
                break
    if not metrics:  # resumed a finished run: validate what it left
        metrics = validate(model, val_samples, loss_fn, bf16=bf16)
    cuts: dict[str, Any] | None = None
    if cfg.task == "seg" and val_on == "val":
        # Each class's best cut, chosen on the validation split and moved into
        # the head's bias (UNet.cut_at): every consumer then cuts at 0.5. The
        # checkpoint keeps the uncut weights, so a resumed run cuts afresh.
        swept = validate(model, val_samples, loss_fn, bf16=bf16, sweep=True)
        chosen = {c.name: float(swept["cuts"][c.name]["threshold"]) for c in classes}
        model.net.cut_at([chosen[c.name] for c in classes])
        metrics = validate(model, val_samples, loss_fn, bf16=bf16)
        cuts = {"chosen_on": val_on, "grid": list(CUT_GRID), "threshold": chosen, "iou_at_0.5_before": swept["iou"]}

    seconds = elapsed_before + (time.perf_counter() - t0)
    card = {
        "format": CARD_FORMAT,
        "v": 1,
        "task": cfg.task,
        "classes": [{"name": c.name, "kind": c.kind} for c in classes],
        "camera": summary.camera,
        "dataset": {
            "path": str(summary.root.resolve()),
            "pairs": summary.pairs,
            "labelled": summary.labelled,
            "train": len(train_ds),
            "val": len(val_ds) if val_on == "val" else 0,
            "test": len(test_ds),
            "validated_on": val_on,
        },
        "threshold_hashes": list(summary.threshold_hashes),
        "labeller_versions": list(summary.labeller_versions),
        "arch": {"name": "unet", **model.arch, "params": sum(p.numel() for p in model.net.parameters())},
        "input": {
            "image": f"std image of camera {summary.camera!r}, BGR uint8, to_input (RGB in [-0.5, 0.5])",
            "scale": "native camera resolution: predict whole frames as they are",
            "train_crop": cfg.size,
        },
        "training": {
            **cfg.weights_settings(),
            "epochs_planned": planned,
            "epochs_done": epoch,
            "steps": epoch * steps_per_epoch,
            "steps_per_epoch": steps_per_epoch,
            "threads": threads,
            "finished": epoch >= planned,
        },
        "time": {
            "started": datetime.fromtimestamp(started, UTC).isoformat(timespec="seconds"),
            "finished": datetime.now(UTC).isoformat(timespec="seconds"),
            "seconds": round(seconds, 1),
        },
        "metrics": {"split": val_on, **metrics},
        "cuts": cuts,
        "history": [
            {k: v for k, v in h.items() if k != "val"} | {"headline": _headline(cfg.task, h["val"])} for h in history
        ],
        "software": {
            "luvd": __version__,
            "torch": str(torch.__version__),
            "python": platform.python_version(),
            "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        },
    }
    card = json.loads(json.dumps(card))  # plain JSON types: the same card in the file, beside it and in memory
    model.card = card
    model.save(cfg.out)
    card_file = card_path(cfg.out)
    _atomic_write_text(json.dumps(card, indent=2) + "\n", card_file)
    return TrainResult(model, card, cfg.out, card_file, ckpt_file, history)


# --------------------------------------------------------------------------
# The command.


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The :class:`TrainConfig` of parsed ``luvd train`` arguments."""
    classes = [c.strip() for c in args.classes.split(",") if c.strip()] if args.classes else None
    return TrainConfig(
        dataset=args.dataset,
        task=args.task,
        out=args.out,
        epochs=args.epochs,
        minutes=args.minutes,
        size=args.size,
        batch=args.batch,
        depth=args.depth,
        base=args.base,
        lr=args.lr,
        bce_weight=args.bce_weight,
        seed=args.seed,
        camera=args.camera,
        classes=classes,
        repeats=args.repeats,
        workers=args.workers,
        cache_mb=args.cache_mb,
        bf16=not args.fp32,
        resume=args.resume,
        stop_after=args.stop_after,
    )


async def run_train(args: argparse.Namespace) -> int:
    """``luvd train`` (parsed in :mod:`luvd.learn.commands`): train, then print the card (``--json``) or a summary. CPU-bound, so it runs inline."""
    cfg = config_from_args(args)
    console = Console(stderr=True)
    result = train(cfg, console=console, show_progress=True)
    if args.json:
        print(json.dumps(result.card, indent=2))
        return 0
    card = result.card
    console.print(f"model {result.model_path} ({card['arch']['params']:,} parameters), card {result.card_path}")
    console.print(
        f"  {card['task']} on {card['dataset']['train']} pairs, {card['training']['epochs_done']} epochs in"
        f" {card['time']['seconds']:.0f} s; {_headline(card['task'], card['metrics'])} on {card['metrics']['split']}"
    )
    for name, value in (card["metrics"].get("iou") or card["metrics"].get("keypoints") or {}).items():
        console.print(f"  {name}: {value}")
    return 0


__all__ = [
    "ResumeError",
    "TrainConfig",
    "TrainError",
    "TrainResult",
    "WarmupCosine",
    "card_path",
    "checkpoint_path",
    "config_from_args",
    "run_train",
    "train",
    "validate",
]
