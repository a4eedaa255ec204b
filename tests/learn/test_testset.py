"""The held-out test set: ground truth equal to the scene's, no paint on the images, seeds apart from training."""

from __future__ import annotations

import argparse
import asyncio
from pathlib import Path

import numpy as np
import pytest

from luvd.dataset import DatasetWriter, open_dataset
from luvd.dataset.info import summarize
from luvd.learn.testset import (
    CAMERA,
    DEFAULT_FIRST_SEED,
    GROUND_TRUTH,
    HeldOutError,
    add_command,
    is_ground_truth,
    seeds,
    write_testset,
)
from luvd.scenes import PAINTS, generate_scene, render
from tests.dataset.helpers import make_labels, make_pair

W, H = 128, 96
TASKS = ("mixed", "cables", "towel", "needles")


@pytest.fixture(scope="module")
def testset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("testset")
    write_testset(root, pairs=8, width=W, height=H, tasks=TASKS)
    return root


def _scenes(root: Path):
    for item in open_dataset(root):
        meta = item.meta["meta"]
        yield item, meta, generate_scene(meta["task"], meta["seed"], W, H, painted=False)


def test_labels_are_the_scenes_ground_truth(testset: Path) -> None:
    ds = open_dataset(testset)
    assert len(ds) == 8 and ds.problems == ()
    tasks = []
    for item, meta, scene in _scenes(testset):
        tasks.append(meta["task"])
        assert item.labelled and item.cameras == [CAMERA]
        assert sorted(item.classes(CAMERA)) == sorted(PAINTS)  # every class, empty where the scene has none
        for cls in PAINTS:
            truth = scene.masks.get(cls, np.zeros((H, W), bool))
            assert np.array_equal(item.mask(CAMERA, cls) != 0, truth), (meta, cls)
        expected = scene.keypoints.get("towel_corner", np.zeros((0, 2)))
        got = np.array(item.keypoints(CAMERA, "towel_corner")).reshape(-1, 2)
        np.testing.assert_allclose(got, expected, atol=1e-4)
        assert item.class_labels(CAMERA, "towel_corner")["kind"] == "keypoints"
        assert item.class_labels(CAMERA, "cable")["kind"] == "mask"
        assert item.class_labels(CAMERA, "towel")["kind"] == "mask"
        assert item.meta["labels"]["worker"] == GROUND_TRUTH
    assert tasks == [TASKS[i % 4] for i in range(8)]  # tasks taken in turn
    assert any(len(item.keypoints(CAMERA, "towel_corner")) == 4 for item in ds)
    assert any((item.mask(CAMERA, "towel") != 0).mean() > 0.1 for item in ds)  # the whole cloth, not its dots


def test_images_are_unpainted(testset: Path) -> None:
    """The std image is the unpainted render (plus noise), not the tinted painted one; UV shows no paint glow."""
    clean = {"white": 1.0, "uv": 0.0, "ambient": 0.02, "exposure": 1.0, "gain": 1.0, "noise": 0.0}
    to_unpainted, to_painted = [], []
    glow_test, glow_painted = 0, 0
    for item, meta, scene in _scenes(testset):
        painted = generate_scene(meta["task"], meta["seed"], W, H, painted=True)
        std = item.std(CAMERA).astype(np.float32)
        uv = item.uv(CAMERA)[0]
        plain = render(scene, **clean, rng=np.random.default_rng(0)).astype(np.float32)
        tinted = render(painted, **clean, rng=np.random.default_rng(0)).astype(np.float32)
        dark = {"white": 0.0, "uv": 1.0, "ambient": 0.02, "exposure": 1.0, "gain": 1.0, "noise": 0.0}
        uv_plain = render(scene, **dark, rng=np.random.default_rng(0)).astype(np.int32)
        uv_painted = render(painted, **dark, rng=np.random.default_rng(0)).astype(np.int32)
        for mask in scene.masks.values():
            to_unpainted.append(np.abs(std - plain)[mask])
            to_painted.append(np.abs(std - tinted)[mask])
            glow_test += int(((uv.astype(np.int32) - uv_plain).max(axis=2)[mask] > 25).sum())
            glow_painted += int(((uv_painted - uv_plain).max(axis=2)[mask] > 25).sum())
    err_plain = float(np.concatenate(to_unpainted).mean())
    err_tint = float(np.concatenate(to_painted).mean())
    assert err_plain < 3.0  # noise alone: read sigma 2 and shot noise give a mean |error| of about 2
    assert err_tint > err_plain + 0.5
    assert glow_test == 0
    assert glow_painted > 1000  # the same scenes painted would glow


def test_seeds_are_disjoint_from_training() -> None:
    training = range(1 << 30)  # every seed a demo robot can draw (randrange(2**30))
    test = seeds(200, exclude=training)
    assert test.start == DEFAULT_FIRST_SEED and len(test) == 200
    assert not set(test) & set(range(500)) and test.start >= training.stop
    assert seeds(5, 1000, exclude=range(1000)) == range(1000, 1005)
    with pytest.raises(HeldOutError, match=r"overlap .* at 998\.\.999; pick --seed 1000"):
        seeds(5, 998, exclude=range(1000))
    with pytest.raises(HeldOutError, match="at least 1 pair"):
        seeds(0)


def test_written_seeds_avoid_the_excluded_range(tmp_path: Path) -> None:
    with pytest.raises(HeldOutError, match="overlap"):
        write_testset(tmp_path / "bad", pairs=3, first_seed=10, width=W, height=H, exclude=range(11))
    assert not (tmp_path / "bad").exists()  # refused before anything was written
    summary = write_testset(tmp_path / "ok", pairs=3, first_seed=11, width=W, height=H, exclude=range(11))
    assert summary["seeds"] == [11, 13]
    got = sorted(item.meta["meta"]["seed"] for item in open_dataset(tmp_path / "ok"))
    assert got == [11, 12, 13]


def test_is_a_sound_dataset_marked_as_ground_truth(testset: Path, tmp_path: Path) -> None:
    info = summarize(testset)
    assert info["ok"] and info["pairs"] == 8 and info["labelled"] == 8
    assert [lab["threshold_hash"] for lab in info["labellers"]] == [GROUND_TRUTH]
    assert all(is_ground_truth(item) for item in open_dataset(testset))
    with DatasetWriter(tmp_path / "luv") as writer:  # LUV labels from a labeller
        pair = make_pair(cameras=("cam0",))
        writer.add_pair(pair)
        writer.add_labels(make_labels(pair))
    assert not any(is_ground_truth(item) for item in open_dataset(tmp_path / "luv"))


def test_rerun_adds_nothing_and_other_datasets_are_refused(testset: Path, tmp_path: Path) -> None:
    again = write_testset(testset, pairs=8, width=W, height=H, tasks=TASKS)
    assert again["written"] == 0 and again["dataset_pairs"] == 8
    with DatasetWriter(tmp_path / "capture") as writer:
        writer.add_pair(make_pair(cameras=("cam0",)))
    with pytest.raises(HeldOutError, match="robot.*arm-1.*directory of its own"):
        write_testset(tmp_path / "capture", pairs=2, width=W, height=H)
    with pytest.raises(HeldOutError, match="unknown task"):
        write_testset(tmp_path / "x", pairs=2, tasks=["towels"])


def test_all_uv_stores_the_rigs_exposures(tmp_path: Path) -> None:
    write_testset(tmp_path / "one", pairs=1, width=W, height=H)
    write_testset(tmp_path / "all", pairs=1, width=W, height=H, all_uv=True)
    assert len(open_dataset(tmp_path / "one")[0].uv(CAMERA)) == 1
    uvs = open_dataset(tmp_path / "all")[0].uv(CAMERA)
    assert len(uvs) == 5 and uvs[0].mean() > uvs[-1].mean()  # 100 .. 20: shorter exposures are darker


def test_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser()
    add_command(parser.add_subparsers())
    out = tmp_path / "cli"
    args = parser.parse_args(
        [
            "testset",
            str(out),
            "--pairs",
            "2",
            "--width",
            "96",
            "--height",
            "64",
            "--tasks",
            "towel,cables",
            "--exclude-seeds",
            "0:499",
            "--json",
        ]
    )
    assert asyncio.run(args.run(args)) == 0
    assert '"ground_truth": true' in capsys.readouterr().out
    assert [item.meta["meta"]["task"] for item in open_dataset(out)] == ["towel", "cables"]
    with pytest.raises(SystemExit):
        parser.parse_args(["testset", str(out), "--exclude-seeds", "9:1"])
