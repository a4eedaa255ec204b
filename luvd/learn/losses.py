"""The training losses: BCE + Dice for masks, weighted BCE for keypoint heatmaps.

Both take raw logits ``N x C x H x W`` (the network's output) and float
targets of the same shape, and return a scalar. They compute in float32
even under bf16 autocast: a sum over a 256x256 batch loses too many digits
in bf16's 8-bit mantissa.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import torch
from torch.nn import functional as F

from luvd.learn import recipe


def dice_loss(logits: torch.Tensor, target: torch.Tensor, *, smooth: float = 1.0) -> torch.Tensor:
    """``1 - soft Dice`` per class over the whole batch, averaged over classes.

    Dice scores overlap relative to the object's size, so a thin cable or a
    corner dot (a fraction of a percent of the pixels) counts as much as a
    towel; summing over the batch rather than per image keeps crops that
    miss an object from dominating with a 0/0. ``smooth`` makes an empty
    class predicted empty score 1, not NaN.
    """
    probs = torch.sigmoid(logits.float())
    target = target.float()
    dims = (0, 2, 3)
    inter = (probs * target).sum(dims)
    total = probs.sum(dims) + target.sum(dims)
    return (1.0 - (2.0 * inter + smooth) / (total + smooth)).mean()


#: Training's default weight of the BCE term beside Dice (why: :data:`luvd.learn.recipe.BCE_WEIGHT`).
SEG_BCE_WEIGHT = recipe.BCE_WEIGHT


def bce_dice_loss(
    logits: torch.Tensor, target: torch.Tensor, *, bce_weight: float = 1.0, dice_weight: float = 1.0
) -> torch.Tensor:
    """Mask loss: ``bce_weight`` times mean binary cross-entropy plus ``dice_weight`` times :func:`dice_loss`.

    BCE alone is dominated by the background on sparse masks and learns to
    predict nothing; Dice alone gives poor gradients early on (every pixel
    sees the same global ratio). Together they train fast and end with
    masks whose IoU is what Dice optimises.
    """
    bce = F.binary_cross_entropy_with_logits(logits.float(), target.float())
    return bce_weight * bce + dice_weight * dice_loss(logits, target)


def heatmap_loss(logits: torch.Tensor, target: torch.Tensor, *, pos_weight: float = 50.0) -> torch.Tensor:
    """Keypoint loss: BCE-with-logits against the Gaussian heatmaps, weighted ``1 + pos_weight * target``.

    Why not the penalty-reduced focal loss of CornerNet/CenterNet: it needs
    pixels that are exactly 1 at each point, but labelled keypoints are
    sub-pixel blob centroids, so a rendered peak is below 1 and the sub-pixel
    position lives in the bump's shape. Soft BCE learns that shape, which
    :func:`luvd.learn.heatmaps.peaks` refines back to sub-pixel points, and
    its optimum is sigmoid = target, so a peak comes out near 1, well above
    the 0.5 that ``peaks`` thresholds at. A few points among 65 k pixels
    would let the background win, hence the weight, which grows with the
    target so that pixels on a bump count ``pos_weight`` times more; the
    weighted mean keeps the loss's scale independent of how many points a
    crop holds.
    """
    target = target.float()
    weight = 1.0 + pos_weight * target
    bce = F.binary_cross_entropy_with_logits(logits.float(), target, reduction="none")
    return (weight * bce).sum() / weight.sum()


def loss_for(task: str, *, bce_weight: float = 1.0) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    """The loss function of a task (``seg`` or ``keypoints``); ``bce_weight`` weighs a mask loss's BCE term."""
    if task == "seg":
        return functools.partial(bce_dice_loss, bce_weight=bce_weight)
    if task == "keypoints":
        return heatmap_loss
    raise ValueError(f"unknown task {task!r}")
