"""``luvd eval``: scores from known predictions, on a small unpainted test set, and its errors."""

from __future__ import annotations

import argparse
import asyncio
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from luvd.dataset import DatasetWriter, open_dataset
from luvd.errors import LuvdError
from luvd.learn import heatmaps
from luvd.learn.commands import add_eval
from luvd.learn.evaluate import (
    PAPER,
    TARGETS,
    EvalError,
    Scores,
    blob_centres,
    evaluate,
)
from luvd.learn.model import Model
from luvd.learn.testset import CAMERA, write_testset
from tests.dataset.helpers import make_labels, make_pair

W, H = 128, 96
PAIRS = 6
CLASSES = ["cable", "towel", "towel_corner", "needle"]


@pytest.fixture(scope="module")
def testset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("eval") / "test"
    write_testset(root, pairs=PAIRS, width=W, height=H, tasks=("mixed", "cables", "towel"))
    return root


def constant_model(task: str, classes: list[str], logit: float, **card: object) -> Model:
    """A real (tiny) network whose every output is ``logit``: its head ignores the features."""
    model = Model.new(task, classes, depth=1, base=4, card=dict(card))  # type: ignore[arg-type]
    with torch.no_grad():
        model.net.head.weight.zero_()
        model.net.head.bias.fill_(logit)
    return model


def corners(root: Path) -> int:
    """True towel-corner keypoints in the set (4 per scene with a towel)."""
    return sum(len(item.keypoints(CAMERA, "towel_corner")) for item in open_dataset(root))


def truth(root: Path) -> dict[str, list[np.ndarray]]:
    out: dict[str, list[np.ndarray]] = {c: [] for c in CLASSES}
    for item in open_dataset(root):
        for c in CLASSES:
            out[c].append(item.mask(CAMERA, c) != 0)
    return out


def test_the_ground_truth_scores_perfectly(testset: Path) -> None:
    """Fed the truth itself (masks, and points read from them as a seg model's are), every figure is perfect."""
    scores = Scores({"cable": "mask", "towel": "mask", "towel_corner": "keypoints", "needle": "mask"})
    for item in open_dataset(testset):
        for cls in CLASSES:
            mask = item.mask(CAMERA, cls) != 0
            scores.add_mask(cls, mask, mask)
        dots = item.mask(CAMERA, "towel_corner") != 0
        scores.add_keypoints("towel_corner", blob_centres(dots), item.keypoints(CAMERA, "towel_corner"), counted=False)
    s = scores.summary()
    assert s["iou"] == dict.fromkeys(CLASSES, 1.0)
    assert s["iou_mean_per_image"] == dict.fromkeys(CLASSES, 1.0)
    assert corners(testset) == 16  # four scenes with a towel (mixed and towel, twice each), 4 corners each
    assert s["kp_missed"] == 0 and s["kp_extra"] == 0 and s["kp_matched"] == 16
    assert s["kp_err_px"] < 0.5  # dot centroids against the true centres: rasterisation only
    assert s["targets"] == dict.fromkeys(TARGETS, True)
    # towels are judged on the whole cloth's mask; the corner dots only by keypoint error
    assert {cls for cls, _ in TARGETS.values()} == {"cable", "towel", "needle"}
    assert all(s["classes"][cls]["images"] == PAIRS for cls in CLASSES)
    assert s["classes"]["towel"]["present"] == 4 and s["classes"]["towel"]["truth_px"] > 0.1 * 4 * H * W


def test_keypoint_error_from_known_peaks() -> None:
    """Heatmap peaks 3-4-5 px off the truth score 5 px; a stray peak far away is one extra and one miss."""
    true = [(20.0, 30.0), (60.0, 40.0), (100.0, 70.0)]
    shifted = [(x + 3.0, y + 4.0) for x, y in true[:2]] + [(10.0, 85.0)]
    found = heatmaps.peaks(heatmaps.render(shifted, (H, W)), threshold=0.5)
    assert len(found) == 3
    scores = Scores({"towel_corner": "keypoints"})
    m = scores.add_keypoints("towel_corner", found, true)
    assert m.missing == 1 and m.extra == 1
    s = scores.summary()
    assert s["kp_err_px"] == pytest.approx(5.0, abs=0.05)
    assert (s["kp_matched"], s["kp_missed"], s["kp_extra"]) == (2, 1, 1)
    assert s["iou"] == {"towel_corner": None}  # no mask was scored


def test_blob_centres() -> None:
    mask = np.zeros((H, W), bool)
    mask[10:20, 10:30] = True  # 200 px, centre (19.5, 14.5)
    mask[50:56, 80:86] = True  # 36 px, centre (82.5, 52.5)
    mask[90, 5] = True  # a speck
    assert blob_centres(mask) == [(19.5, 14.5), (82.5, 52.5)]
    assert blob_centres(mask, min_area_px=50) == [(19.5, 14.5)]


def test_a_model_that_says_yes_everywhere(testset: Path) -> None:
    """Every pixel predicted: micro IoU is the truth's share of all pixels, per image its share of that image."""
    report = evaluate(constant_model("seg", CLASSES, 10.0), testset)
    masks = truth(testset)
    assert report["ground_truth"] is True and report["pairs"] == PAIRS
    for cls in CLASSES:
        px = [int(m.sum()) for m in masks[cls]]
        assert report["iou"][cls] == pytest.approx(sum(px) / (PAIRS * H * W), abs=1e-4)
        present = [p / (H * W) for p in px if p]
        assert report["iou_mean_per_image"][cls] == pytest.approx(float(np.mean(present)), abs=1e-4)
        c = report["classes"][cls]
        assert c["present"] == len(present) and c["pred_px"] == PAIRS * H * W
        assert c["pred_px_absent"] == (PAIRS - len(present)) * H * W
    assert report["targets"] == dict.fromkeys(TARGETS, False) and report["ok"] is False
    # One blob over the whole image: at most one corner per towel scene is within reach of its centre.
    assert report["kp_extra"] == PAIRS - report["kp_matched"]
    assert report["kp_missed"] == corners(testset) - report["kp_matched"]
    assert report["ms_per_image"] > 0 and report["paper"] == PAPER
    assert report["model"]["task"] == "seg" and report["model"]["classes"] == CLASSES


def test_a_model_that_says_no_everywhere(testset: Path) -> None:
    report = evaluate(constant_model("seg", CLASSES, -10.0), testset)
    assert report["iou"] == dict.fromkeys(CLASSES, 0.0)
    assert report["iou_mean_per_image"] == dict.fromkeys(CLASSES, 0.0)
    assert (report["kp_matched"], report["kp_missed"], report["kp_extra"]) == (0, corners(testset), 0)
    assert report["kp_err_px"] is None


def test_a_keypoints_model(testset: Path) -> None:
    report = evaluate(constant_model("keypoints", ["towel_corner"], -10.0), testset)
    assert (report["kp_missed"], report["kp_extra"]) == (corners(testset), 0)
    assert report["iou"] == {"towel_corner": None}  # heatmaps are no masks
    assert report["targets"] == dict.fromkeys(TARGETS) and report["ok"] is True  # nothing measured, nothing missed
    with pytest.raises(EvalError, match="labels cable as masks"):
        evaluate(constant_model("keypoints", ["cable"], -10.0), testset)


def test_labels_that_are_not_ground_truth_are_said_so(tmp_path: Path) -> None:
    with DatasetWriter(tmp_path / "luv") as writer:
        for seq in range(2):
            pair = make_pair(seq=seq, cameras=("cam0",))
            writer.add_pair(pair)
            writer.add_labels(make_labels(pair))
    report = evaluate(constant_model("seg", ["cable"], 10.0), tmp_path / "luv")
    assert report["ground_truth"] is False and "LUV labels" in report["labels"]
    assert report["dataset"]["labels_by"][0]["worker"] == "w1"
    assert 0.0 < report["iou"]["cable"] < 1.0


def test_a_model_trained_on_the_dataset_is_flagged(testset: Path, tmp_path: Path) -> None:
    own = evaluate(constant_model("seg", ["cable"], 10.0, dataset={"path": str(testset)}, camera=CAMERA), testset)
    assert own["trained_on_this_dataset"] is True and own["dataset"]["camera"] == CAMERA
    other = evaluate(constant_model("seg", ["cable"], 10.0, dataset={"path": str(tmp_path)}), testset)
    assert other["trained_on_this_dataset"] is False


def test_errors(testset: Path, tmp_path: Path) -> None:
    model = constant_model("seg", ["cable"], 0.0)
    with pytest.raises(LuvdError, match="no such model file"):
        evaluate(tmp_path / "missing.pt", testset)
    with pytest.raises(EvalError, match="no such dataset directory"):
        evaluate(model, tmp_path / "nowhere")
    with DatasetWriter(tmp_path / "empty"):
        pass
    with pytest.raises(EvalError, match=r"no labelled pairs .*0 pair"):
        evaluate(model, tmp_path / "empty")
    with DatasetWriter(tmp_path / "unlabelled") as writer:
        writer.add_pair(make_pair(cameras=("cam0",)))
    with pytest.raises(EvalError, match=r"no labelled pairs .*1 pair"):
        evaluate(model, tmp_path / "unlabelled")
    with pytest.raises(EvalError, match=r"camera 'cam9' is not in 6 of 6 .*cameras: cam0"):
        evaluate(model, testset, camera="cam9")
    with pytest.raises(EvalError, match=r"rope \(missing on 6 of 6 pairs\).*labels cable, needle, towel, towel_corner"):
        evaluate(constant_model("seg", ["cable", "rope"], 0.0), testset)
    with pytest.raises(EvalError, match="threshold"):
        evaluate(model, testset, threshold=1.0)


def test_command(testset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "model.pt"
    constant_model("seg", CLASSES, 10.0, threshold_hashes=["abc123"]).save(path)
    parser = argparse.ArgumentParser()
    add_eval(parser.add_subparsers())
    out = tmp_path / "reports" / "eval.json"
    args = parser.parse_args(["eval", str(path), str(testset), "--json", "--out", str(out)])
    assert asyncio.run(args.run(args)) == 1  # targets missed
    printed = json.loads(capsys.readouterr().out)
    saved = json.loads(out.read_text())
    assert printed["iou"] == saved["iou"] and saved["pairs"] == PAIRS
    for key in (
        "iou",
        "iou_mean_per_image",
        "kp_err_px",
        "kp_missed",
        "kp_extra",
        "pairs",
        "ms_per_image",
        "targets",
        "ground_truth",
    ):
        assert key in saved
    assert saved["model"]["path"] == str(path) and saved["model"]["threshold_hashes"] == ["abc123"]
    args = parser.parse_args(["eval", str(path), str(testset)])
    assert asyncio.run(args.run(args)) == 1
    text = capsys.readouterr().out
    assert "iou towel >= 0.90: MISSED" in text and "ground truth" in text
