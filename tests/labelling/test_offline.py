"""The offline tools on a pair folder: ``luvd label --dir``, then ``luvd eval-labels --dir``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from luvd.config import load_rig
from luvd.dataset.pairfolder import PairFolderError, scan
from luvd.labelling.folder_eval import parse_gt_classes, score_folder
from luvd.labelling.offline import label_folder
from luvd.scenes.pairs import GT_IDS, write_sim_pairs

REPO = Path(__file__).resolve().parents[2]
W, H = 320, 180
GT = "towel=1+2,towel_corner=2,cable=3,needle=4"


@pytest.fixture(scope="module")
def pairs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("pairs")
    write_sim_pairs(
        root, scenes=4, first_seed=77, tasks=("mixed", "towel", "cables", "needles"), width=W, height=H, workers=1
    )
    return root


def luvd(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "luvd", *argv], check=False, capture_output=True, text=True, timeout=300, cwd=REPO
    )


def test_sim_pairs_write_the_documented_layout(pairs: Path) -> None:
    found = scan(pairs)
    assert [p.name for p in found] == ["cables79", "mixed77", "needles80", "towel78"]
    assert all(p.exposures == (100.0, 80.0, 60.0, 40.0, 20.0) for p in found)
    classes = json.loads((pairs / "classes.json").read_text())
    assert classes["gt_classes"] == GT and classes["gt_ids"] == GT_IDS
    ids = cv2.imread(str(pairs / "mixed77_gt.png"), cv2.IMREAD_UNCHANGED)
    assert ids.dtype == np.uint8 and set(np.unique(ids)) <= {0, 1, 2, 3, 4}
    kp = json.loads((pairs / "towel78_kp.json").read_text())
    assert len(kp["towel_corner"]) == 4


def test_label_then_eval_round_trip_through_the_commands(pairs: Path, tmp_path: Path) -> None:
    out = tmp_path / "labels"
    proc = luvd("label", "--dir", str(pairs), "--out", str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["pairs"] == 4 and summary["leak"] and summary["workers"] >= 1
    rig = load_rig()
    for name in ("mixed77", "towel78", "cables79", "needles80"):
        meta = json.loads((out / f"{name}_labels.json").read_text())
        assert set(meta["classes"]) == set(rig.labels.classes)
        assert meta["threshold_hash"] == rig.labels.threshold_hash()
        for cls, c in meta["classes"].items():
            mask = cv2.imread(str(out / f"{name}_{cls}.png"), cv2.IMREAD_UNCHANGED)
            assert mask.shape == (H, W) and set(np.unique(mask)) <= {0, 255}
            assert int((mask > 0).sum()) == c["area"]
            if c["area"]:
                x, y, w, h = c["bbox"]
                ys, xs = np.nonzero(mask)
                assert (x, y, w, h) == (xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1)
    proc = luvd("eval-labels", "--dir", str(pairs), "--labels", str(out), "--gt-classes", GT, "--json")
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["pairs"] == 4 and set(report["classes"]) == {"towel", "towel_corner", "cable", "needle"}
    for cls, c in report["classes"].items():
        assert {"iou", "iou_mean", "fp_ratio", "fn_ratio", "gt_px", "label_px", "images"} <= set(c)
        assert c["iou"] is not None and 0.5 < c["iou"] <= 1.0, cls
    kp = report["keypoints"]["towel_corner"]
    assert kp["matched"] + kp["missing"] == 8 and kp["err_px_mean"] is not None
    # the pooled IoU is what the files say
    inter = union = 0
    for name in ("mixed77", "cables79"):
        ids = cv2.imread(str(pairs / f"{name}_gt.png"), cv2.IMREAD_UNCHANGED)
        pred = cv2.imread(str(out / f"{name}_cable.png"), cv2.IMREAD_UNCHANGED) > 0
        truth = ids == GT_IDS["cable"]
        inter += int((truth & pred).sum())
        union += int((truth | pred).sum())
    assert report["classes"]["cable"]["iou"] == pytest.approx(inter / union, abs=1e-4)


def test_one_worker_and_two_give_the_same_labels(pairs: Path, tmp_path: Path) -> None:
    labels = load_rig().labels
    a = label_folder(pairs, labels, tmp_path / "a", camera="cam0", workers=1)
    b = label_folder(pairs, labels, tmp_path / "b", camera="cam0", workers=2)
    assert a["pairs"] == b["pairs"] == 4 and b["workers"] == 2
    for png in sorted((tmp_path / "a").glob("*.png")):
        assert np.array_equal(cv2.imread(str(png)), cv2.imread(str(tmp_path / "b" / png.name))), png.name


def test_gt_classes_and_missing_labels_are_clear_errors(pairs: Path, tmp_path: Path) -> None:
    assert parse_gt_classes("towel=1+2, cable=3") == {"towel": (1, 2), "cable": (3,)}
    for bad in ("towel", "towel=", "towel=0", "towel=a", ""):
        with pytest.raises(PairFolderError, match="gt-classes"):
            parse_gt_classes(bad)
    with pytest.raises(PairFolderError, match="luvd label --dir"):
        score_folder(pairs, tmp_path / "none", {"cable": (3,)})
    proc = luvd("eval-labels", "--dir", str(pairs), "--labels", str(tmp_path / "none"), "--gt-classes", "cable=3")
    assert proc.returncode == 1 and "Traceback" not in proc.stderr and "no labels for pair" in proc.stderr
    proc = luvd("label", "--dir", str(pairs))
    assert proc.returncode == 1 and "--dir and --out go together" in proc.stderr


def test_a_rig_without_classes_is_refused(pairs: Path, tmp_path: Path) -> None:
    labels = load_rig().labels.model_copy(update={"classes": {}})
    with pytest.raises(PairFolderError, match="nothing to label"):
        label_folder(pairs, labels, tmp_path, camera="cam0")
