"""COCO and mask-folder exports of a real dataset written by the real writer."""

from __future__ import annotations

import json
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from luvd_clients.labeller import LabellerWorker, WorkerSettings
from pycocotools.coco import COCO

from luvd import protocol
from luvd.cli import main
from luvd.config import load_rig
from luvd.dataset import DatasetWriter
from luvd.dataset.reader import open_dataset
from luvd.export import ExportError, coco_export, masks_export
from luvd.scenes import generate_scene, render

W, H = 160, 96
LABELLED, UNLABELLED = 12, 2


def shot(seed: int) -> protocol.CameraShot:
    scene = generate_scene("mixed", seed, W, H)
    rng = np.random.default_rng(seed)
    exposures = [1.0, 0.5]
    uv = [render(scene, white=0.0, uv=1.0, ambient=0.02, exposure=e, gain=1.0, noise=2.0, rng=rng) for e in exposures]
    std = render(scene, white=1.0, uv=0.0, ambient=0.02, exposure=1.0, gain=1.0, noise=2.0, rng=rng)
    return protocol.CameraShot(
        std=std,
        t_std=1.0,
        std_exposure=100.0,
        std_gain=1.0,
        uv=uv,
        uv_exposures=exposures,
        uv_gain=1.0,
        t_uv=[1.1, 1.2],
        verify={"white_ratio": 1.0, "uv_ratio": 0.2, "motion": 0.0},
    )


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("ds")
    cfg = load_rig()
    worker = LabellerWorker(cfg, WorkerSettings(name="export-test"))
    with DatasetWriter(root) as writer:
        for seq in range(LABELLED + UNLABELLED):
            robot = "arm-a" if seq % 2 else "arm-b"
            pair = protocol.PairMessage(
                pair_id=f"{seq + 1:032x}",
                seq=seq,
                rig=cfg.rig,
                robot=robot,
                request_id=f"{robot}:{seq}",
                t_request=time.time(),
                t_published=time.time(),
                lights={"uv": {"role": "uv"}},
                cameras={"cam0": shot(seq)},
            )
            writer.add_pair(pair)
            if seq < LABELLED:
                writer.add_labels(worker.label(pair))
    return root


def test_coco_files_load_in_pycocotools_and_match_the_dataset(dataset: Path, tmp_path: Path) -> None:
    ds = open_dataset(dataset)
    written = coco_export(ds, tmp_path, labels=load_rig().labels, seed=3)
    seen: set[str] = set()
    keypoints_seen = 0
    for name, path in written.items():
        coco = COCO(str(path))
        cats = {c["name"]: c for c in coco.loadCats(coco.getCatIds())}
        assert list(cats) == ["towel", "towel_corner", "cable", "needle"]  # the config's order
        assert len(cats["towel_corner"]["keypoints"]) == 4 and "keypoints" not in cats["cable"]
        for image in coco.loadImgs(coco.getImgIds()):
            assert image["pair_id"] not in seen, f"{image['pair_id']} in two splits"
            seen.add(image["pair_id"])
            item = ds.get(image["pair_id"])
            assert (dataset / image["file_name"]).is_file() and (image["height"], image["width"]) == (H, W)
            for ann in coco.loadAnns(coco.getAnnIds(imgIds=image["id"])):
                cls = coco.loadCats(ann["category_id"])[0]["name"]
                truth = item.mask("cam0", cls) > 0
                assert np.array_equal(coco.annToMask(ann).astype(bool), truth), (name, cls)
                assert ann["area"] == truth.sum()
                if cls == "towel_corner":
                    points = np.array(ann["keypoints"]).reshape(-1, 3)
                    found = item.keypoints("cam0", cls)
                    n = len(found)
                    assert ann["num_keypoints"] == n and len(points) == 4  # padded to the expected count
                    keypoints_seen += n
                    assert np.allclose(points[:n, :2], np.asarray(found).reshape(-1, 2), atol=0.01)
                    assert (points[:n, 2] == 2).all()
                    assert (points[n:] == 0).all()  # the rest not labelled (visibility 0)
    labelled = {item.pair_id for item in ds.filter(labelled=True)}
    assert seen == labelled and len(labelled) == LABELLED  # unlabelled pairs are left out
    assert keypoints_seen > 0


def test_splits_are_by_pair_and_follow_the_seed(dataset: Path, tmp_path: Path) -> None:
    ds = open_dataset(dataset)

    def assignment(seed: int, out: Path) -> dict[str, str]:
        written = coco_export(ds, out, seed=seed)
        return {
            img["pair_id"]: name for name, path in written.items() for img in json.loads(path.read_text())["images"]
        }

    first, again = assignment(0, tmp_path / "a"), assignment(0, tmp_path / "b")
    assert first == again and len(first) == LABELLED
    assert assignment(1, tmp_path / "c") != first  # 12 pairs: another seed moves some
    only = coco_export(ds, tmp_path / "d", fractions=(1.0,))
    assert list(only) == ["train"]


def test_mask_folders_hold_every_class_for_every_image(dataset: Path, tmp_path: Path) -> None:
    ds = open_dataset(dataset)
    counts = masks_export(ds, tmp_path, fractions=(0.5, 0.5), seed=2)
    assert sum(counts.values()) == LABELLED and set(counts) <= {"train", "val"}
    for split, n in counts.items():
        images = sorted((tmp_path / split / "images").iterdir())
        assert len(images) == n
        for cls in ("towel", "towel_corner", "cable", "needle"):
            masks = sorted((tmp_path / split / "masks" / cls).iterdir())
            assert [m.name for m in masks] == [i.name for i in images]
        for image in images:
            robot, seq, camera = image.stem.rsplit("-", 2)
            item = next(i for i in ds if i.robot == robot and i.seq == int(seq))
            assert np.array_equal(cv2.imread(str(image), cv2.IMREAD_UNCHANGED), item.std(camera))
            mask = cv2.imread(str(tmp_path / split / "masks" / "cable" / image.name), cv2.IMREAD_UNCHANGED)
            assert np.array_equal(mask, item.mask(camera, "cable"))


def test_the_cli_exports_next_to_the_dataset_and_the_dataset_still_opens(
    dataset: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["export", "coco", str(dataset)]) == 0
    written = json.loads(capsys.readouterr().out)
    assert all(Path(p).is_file() and Path(p).parent == dataset / "exports" / "coco" for p in written.values())
    assert main(["export", "masks", str(dataset), "--split", "1"]) == 0
    assert (dataset / "exports" / "masks" / "train" / "images").is_dir()
    with DatasetWriter(dataset) as writer:  # reopening the dataset leaves the exports alone
        assert len(writer) == LABELLED + UNLABELLED
    assert (dataset / "exports" / "coco").is_dir()
    assert main(["export", "coco", str(dataset), "--split", "0.8,x"]) == 1


def test_a_dataset_without_labels_has_nothing_to_export(tmp_path: Path) -> None:
    with DatasetWriter(tmp_path / "empty"):
        pass
    with pytest.raises(ExportError, match="no labelled pairs"):
        coco_export(open_dataset(tmp_path / "empty"), tmp_path / "out")
