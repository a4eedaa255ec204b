"""The losses: right where the prediction is right, large where it misses small objects, float32 under bf16."""

from __future__ import annotations

import math

import pytest
import torch

from luvd.learn import heatmaps
from luvd.learn.losses import bce_dice_loss, dice_loss, heatmap_loss, loss_for


def small_object() -> torch.Tensor:
    target = torch.zeros(2, 1, 64, 64)
    target[0, 0, 10:12, 20:22] = 1.0  # 4 pixels of 8192: a corner dot
    return target


def test_bce_dice_is_near_zero_for_a_confident_right_answer_and_large_for_a_wrong_one() -> None:
    target = small_object()
    right = (target * 2 - 1) * 20.0
    assert float(bce_dice_loss(right, target)) < 1e-3
    assert float(bce_dice_loss(-right, target)) > 10.0


def test_dice_makes_missing_a_small_object_expensive_where_bce_barely_notices() -> None:
    target = small_object()
    nothing = torch.full_like(target, -8.0)  # "no object anywhere"
    bce_only = float(bce_dice_loss(nothing, target, dice_weight=0.0))
    assert bce_only < 0.01
    assert float(bce_dice_loss(nothing, target)) > 0.8  # (smooth=1 against 4 pixels keeps it under 1)


def test_dice_of_an_empty_class_predicted_empty_is_perfect_not_nan() -> None:
    empty = torch.zeros(1, 2, 16, 16)
    loss = dice_loss(torch.full_like(empty, -30.0), empty)
    assert math.isfinite(float(loss)) and float(loss) < 1e-6


def test_heatmap_loss_is_lowest_at_the_target_and_weights_the_points() -> None:
    heat = torch.from_numpy(heatmaps.render([(20.3, 11.6), (40.0, 50.5)], (64, 64)))[None, None]
    at_target = torch.logit(heat.clamp(1e-4, 1 - 1e-4))
    best = float(heatmap_loss(at_target, heat))
    for shift in (-1.0, 1.0):
        assert float(heatmap_loss(at_target + shift, heat)) > best
    nothing = torch.full_like(heat, -8.0)
    # Without the weighting the background wins: predicting no point at all costs little.
    assert float(heatmap_loss(nothing, heat, pos_weight=50.0)) > 5 * float(heatmap_loss(nothing, heat, pos_weight=0.0))


def test_losses_compute_in_float32_and_give_gradients_under_bf16() -> None:
    target = small_object()
    logits = torch.zeros_like(target, requires_grad=True)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        low = logits.to(torch.bfloat16)
        for fn in (bce_dice_loss, heatmap_loss):
            loss = fn(low, target)
            assert loss.dtype == torch.float32
            loss.backward()
    assert logits.grad is not None and torch.isfinite(logits.grad).all() and logits.grad.abs().sum() > 0


def test_loss_for_picks_the_task_loss_and_weighs_the_bce_term() -> None:
    target = small_object()
    logits = torch.randn_like(target)
    bce = float(bce_dice_loss(logits, target, dice_weight=0.0))
    dice = float(dice_loss(logits, target))
    assert float(loss_for("seg")(logits, target)) == pytest.approx(bce + dice)
    assert float(loss_for("seg", bce_weight=0.1)(logits, target)) == pytest.approx(0.1 * bce + dice)
    assert loss_for("keypoints") is heatmap_loss
    with pytest.raises(ValueError, match="unknown task"):
        loss_for("detect")
