"""``luvd train`` on tiny real datasets: the loss falls, IoU beats the trivial answer, resume is exact, the card is whole."""

from __future__ import annotations

import argparse
import asyncio
import itertools
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from luvd.dataset import open_dataset, split
from luvd.learn import recipe
from luvd.learn.commands import add_train
from luvd.learn.data import ClassMissingError, NoLabelledPairsError, UnknownTaskError
from luvd.learn.losses import SEG_BCE_WEIGHT
from luvd.learn.model import Model
from luvd.learn.train import (
    CUT_GRID,
    SPLIT,
    ResumeError,
    TrainConfig,
    TrainError,
    WarmupCosine,
    card_path,
    checkpoint_path,
    config_from_args,
    epochs_that_fit,
    train,
)
from tests.learn import THRESHOLD_HASH, write_dataset

#: A small, quick network: 64x64 crops, depth 3, base 8.
SMALL = {"size": 64, "batch": 4, "depth": 3, "base": 8, "lr": 1e-2}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("train") / "ds", 16)


def config(dataset: Path, out: Path, task: str = "seg", **overrides) -> TrainConfig:
    return TrainConfig(dataset=dataset, task=task, out=out, **{**SMALL, "epochs": 3, **overrides})


def trivial_iou(dataset: Path, cls: str) -> float:
    """The IoU of predicting the class everywhere on the validation split (the best constant answer)."""
    _, val, _ = split(open_dataset(dataset), SPLIT, seed=0)
    masks = np.stack([item.mask("cam0", cls) > 0 for item in val])
    return float(masks.mean())


def test_seg_training_cuts_the_loss_and_beats_the_trivial_iou(dataset: Path, tmp_path: Path) -> None:
    result = train(config(dataset, tmp_path / "seg.pt", epochs=10, repeats=2), show_progress=False)
    losses = [h["train_loss"] for h in result.history]
    assert len(losses) == 10
    assert losses[-1] < 0.7 * losses[0], losses
    assert result.history[-1]["val_loss"] < 0.8 * result.history[0]["val_loss"]
    iou = result.card["metrics"]["iou"]["cable"]
    assert iou > max(0.6, 2 * trivial_iou(dataset, "cable")), iou
    # The saved model predicts what validation measured.
    model = Model.load(result.model_path)
    item = split(open_dataset(dataset), SPLIT, seed=0)[1][0]
    pred = model.predict(item.std("cam0"))[0] > 0.5
    truth = item.mask("cam0", "cable") > 0
    assert (pred & truth).sum() / (pred | truth).sum() > 0.5


def test_keypoint_training_finds_the_points_to_a_pixel(dataset: Path, tmp_path: Path) -> None:
    result = train(config(dataset, tmp_path / "kp.pt", task="keypoints", epochs=10, repeats=2), show_progress=False)
    losses = [h["train_loss"] for h in result.history]
    assert losses[-1] < 0.7 * losses[0], losses
    metrics = result.card["metrics"]
    assert result.model.classes == ["corner"]
    assert metrics["recall"] >= 0.5 and metrics["error_px"] < 1.5, metrics


def test_resume_continues_exactly_where_the_checkpoint_left_off(dataset: Path, tmp_path: Path) -> None:
    tiny = {"depth": 2, "base": 4, "epochs": 3}
    whole = train(config(dataset, tmp_path / "whole.pt", **tiny), show_progress=False)
    out = tmp_path / "parts.pt"
    first = train(config(dataset, out, stop_after=1, **tiny), show_progress=False)
    assert first.card["training"]["epochs_done"] == 1 and not first.card["training"]["finished"]
    ckpt = torch.load(checkpoint_path(out), weights_only=True)
    assert ckpt["epoch"] == 1 and set(ckpt) >= {"model", "optimizer", "scheduler", "rng", "history"}
    rest = train(config(dataset, out, resume=True, **tiny), show_progress=False)
    assert [h["epoch"] for h in rest.history] == [1, 2, 3]
    assert rest.card["training"]["finished"]
    a, b = whole.model.net.state_dict(), rest.model.net.state_dict()
    for key in a:
        assert torch.allclose(a[key].float(), b[key].float(), atol=1e-6), key
    assert [h["train_loss"] for h in rest.history] == pytest.approx([h["train_loss"] for h in whole.history], rel=1e-5)


def test_resume_refuses_other_settings_or_a_missing_checkpoint(dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "m.pt"
    with pytest.raises(ResumeError, match="no checkpoint"):
        train(config(dataset, out, resume=True, depth=2, base=4), show_progress=False)
    train(config(dataset, out, depth=2, base=4, epochs=2, stop_after=1), show_progress=False)
    with pytest.raises(ResumeError, match="lr: checkpoint 0.01, now 0.02"):
        train(config(dataset, out, resume=True, depth=2, base=4, epochs=2, lr=0.02), show_progress=False)


def test_the_model_card_says_what_the_model_was_trained_on(dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "model.pt"
    result = train(config(dataset, out, depth=2, base=4, epochs=1), show_progress=False)
    assert result.card_path == card_path(out) == tmp_path / "model.card.json"
    card = json.loads(result.card_path.read_text())
    assert card == Model.load(out).card == json.loads(json.dumps(result.card))
    assert card["task"] == "seg" and card["camera"] == "cam0"
    assert card["classes"] == [{"name": "cable", "kind": "mask"}]  # the dots of keypoint classes only by name
    assert card["dataset"]["path"] == str(dataset.resolve()) and card["dataset"]["pairs"] == 16
    assert sum(card["dataset"][k] for k in ("train", "val", "test")) == 16
    assert card["threshold_hashes"] == [THRESHOLD_HASH]
    assert card["arch"]["depth"] == 2 and card["arch"]["base"] == 4 and card["arch"]["params"] > 0
    assert card["training"]["batch"] == 4 and card["training"]["size"] == 64 and card["training"]["seed"] == 0
    assert card["training"]["optimizer"] == "AdamW" and card["training"]["channels_last"] is True
    assert card["time"]["seconds"] > 0 and card["time"]["started"] <= card["time"]["finished"]
    assert set(card["metrics"]["iou"]) == {"cable"} and card["metrics"]["loss"] > 0
    assert len(card["history"]) == 1
    # The cut was chosen on the validation split and is in the weights: the
    # metrics, taken at 0.5 from the saved model, are the best of the sweep.
    cuts = card["cuts"]
    assert cuts["chosen_on"] == card["metrics"]["split"] == "val" and set(cuts["threshold"]) == {"cable"}
    assert cuts["threshold"]["cable"] in CUT_GRID
    assert card["metrics"]["iou"]["cable"] >= cuts["iou_at_0.5_before"]["cable"] - 1e-9


def test_a_time_budget_plans_the_run_to_fit(dataset: Path, tmp_path: Path) -> None:
    result = train(config(dataset, tmp_path / "t.pt", depth=2, base=4, epochs=None, minutes=1e-4), show_progress=False)
    training = result.card["training"]
    assert training["epochs_done"] == training["epochs_planned"] == 1 and training["finished"]


def test_bad_requests_are_clear_errors(dataset: Path, tmp_path: Path) -> None:
    with pytest.raises(UnknownTaskError, match="--task seg"):
        train(config(dataset, tmp_path / "m.pt", task="detect"), show_progress=False)
    with pytest.raises(ClassMissingError, match="'towel'"):
        train(config(dataset, tmp_path / "m.pt", classes=["towel"]), show_progress=False)
    with pytest.raises(NoLabelledPairsError, match="labelled"):
        train(config(write_dataset(tmp_path / "raw", 2, labelled=0), tmp_path / "m.pt"), show_progress=False)
    with pytest.raises(TrainError, match="--size"):
        train(config(dataset, tmp_path / "m.pt", size=50), show_progress=False)
    with pytest.raises(TrainError, match="--bce-weight"):
        train(config(dataset, tmp_path / "m.pt", bce_weight=-1.0), show_progress=False)
    assert not (tmp_path / "m.pt").exists()


def test_a_timed_run_plans_the_epochs_that_fit() -> None:
    # After a slow first epoch (decoding every pair) 24 fit; after a warm
    # second one the run stretches to 30, never past the cap.
    assert epochs_that_fit(1, 805.0, 35.0, 10_000) == 24
    assert epochs_that_fit(2, 778.0, 27.0, 10_000) == 30
    assert epochs_that_fit(2, 778.0, 27.0, 25) == 25
    assert epochs_that_fit(3, -5.0, 27.0, 100) == 3  # over the budget already: stop here


def test_the_schedule_warms_up_then_decays_to_zero() -> None:
    opt = torch.optim.AdamW([torch.nn.Parameter(torch.zeros(1))], lr=1.0)
    sched = WarmupCosine(opt, total_steps=100, warmup_steps=10)
    lrs = []
    for _ in range(100):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert lrs[0] == pytest.approx(0.1) and max(lrs) == pytest.approx(1.0) and lrs.index(max(lrs)) == 9
    assert lrs[-1] < 0.01 and all(a >= b for a, b in itertools.pairwise(lrs[9:]))


def test_the_command_line_defaults_are_the_training_defaults(tmp_path: Path) -> None:
    # luvd.learn.commands may not import torch, so both read luvd.learn.recipe.
    parser = argparse.ArgumentParser(prog="luvd")
    add_train(parser.add_subparsers())
    args = parser.parse_args(["train", str(tmp_path), "--task", "seg", "--out", str(tmp_path / "m.pt")])
    got, want = config_from_args(args), TrainConfig(dataset=tmp_path, task="seg", out=tmp_path / "m.pt")
    assert got == want and got.bce_weight == SEG_BCE_WEIGHT
    assert (got.base, got.depth, got.size, got.batch, got.repeats) == (
        recipe.BASE,
        recipe.DEPTH,
        recipe.CROP_PX,
        recipe.BATCH,
        recipe.REPEATS,
    )
    assert got.augment.focus == recipe.FOCUS and got.size % 2**got.depth == 0


def test_the_command_trains_and_prints_the_card(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    parser = argparse.ArgumentParser(prog="luvd")
    add_train(parser.add_subparsers())
    out = tmp_path / "cli.pt"
    args = parser.parse_args(
        [
            "train",
            str(dataset),
            "--task",
            "keypoints",
            "--out",
            str(out),
            "--epochs",
            "1",
            "--size",
            "64",
            "--batch",
            "4",
            "--depth",
            "2",
            "--base",
            "4",
            "--json",
        ]
    )
    assert asyncio.run(args.run(args)) == 0
    card = json.loads(capsys.readouterr().out)
    assert card["task"] == "keypoints" and card["classes"] == [{"name": "corner", "kind": "keypoints"}]
    assert out.is_file() and checkpoint_path(out).is_file() and card_path(out).is_file()
    with pytest.raises(SystemExit):
        parser.parse_args(["train", str(dataset), "--task", "detect", "--out", str(out)])
