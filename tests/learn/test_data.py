"""The training samples: targets stay on the image through every augmentation, and draws are reproducible."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch

from luvd.learn import heatmaps
from luvd.learn.data import (
    NO_AUGMENT,
    Augment,
    ClassMissingError,
    ClassSpec,
    DatasetNotFoundError,
    LuvSamples,
    NoLabelledPairsError,
    UnknownTaskError,
    cast_objects,
    draw_affine,
    open_labelled,
    summarize,
    task_classes,
)
from luvd.learn.model import to_input
from tests.learn import THRESHOLD_HASH, write_dataset

CABLE, CORNER = ClassSpec("cable", "mask"), ClassSpec("corner", "keypoints")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("learn") / "ds", 4)


def samples(root: Path, task: str = "seg", **options) -> LuvSamples:
    ds, _ = open_labelled(root)
    classes = [CABLE, CORNER] if task == "seg" else [CORNER]
    return LuvSamples(ds, camera="cam0", task=task, classes=classes, **options)


def draws(epochs: int, *sets: LuvSamples) -> Iterator[tuple[int, int]]:
    """Every ``(epoch, index)`` of sample sets over one dataset, each set moved to that epoch first."""
    for epoch in range(epochs):
        for s in sets:
            s.set_epoch(epoch)
        for index in range(len(sets[0])):
            yield epoch, index


def green(image: np.ndarray) -> np.ndarray:
    """Where the bar's paint is (its BGR is (50, 190, 60); the table is grey below 130)."""
    b, g, r = (image[..., i].astype(int) for i in range(3))
    return (g > 130) & (g - b > 60) & (g - r > 60)


def test_summary_finds_classes_kinds_and_threshold_hash(dataset: Path) -> None:
    ds, total = open_labelled(dataset)
    summary = summarize(ds, pairs=total)
    assert summary.camera == "cam0" and summary.pairs == summary.labelled == 4
    assert summary.classes == (CABLE, CORNER)
    assert summary.threshold_hashes == (THRESHOLD_HASH,)
    # seg learns every class's mask (a keypoint class has one too); keypoints only the keypoint classes.
    assert task_classes(summary.classes, "seg") == [CABLE]  # dots are not a segmentation target
    assert task_classes([CORNER], "seg") == [CORNER]  # unless there is nothing else
    assert task_classes(summary.classes, "keypoints") == [CORNER]
    assert task_classes(summary.classes, "seg", ["corner"]) == [CORNER]


def test_bad_input_gets_errors_that_name_the_fix(dataset: Path, tmp_path: Path) -> None:
    with pytest.raises(DatasetNotFoundError, match="luvd store"):
        open_labelled(tmp_path / "nowhere")
    (tmp_path / "plain").mkdir()
    with pytest.raises(DatasetNotFoundError, match="luvd dataset"):
        open_labelled(tmp_path / "plain")
    with pytest.raises(NoLabelledPairsError, match="none of its 2 pairs is labelled"):
        open_labelled(write_dataset(tmp_path / "unlabelled", 2, labelled=0))
    with pytest.raises(UnknownTaskError, match="--task seg"):
        task_classes([CABLE], "detect")
    with pytest.raises(ClassMissingError, match="'towel'.*cable, corner"):
        task_classes([CABLE, CORNER], "seg", ["towel"])
    with pytest.raises(ClassMissingError, match="no keypoint class"):
        task_classes([CABLE], "keypoints")
    with pytest.raises(ClassMissingError, match="mask class"):
        task_classes([CABLE, CORNER], "keypoints", ["cable"])


def test_validation_samples_are_the_full_image_and_its_masks(dataset: Path) -> None:
    s = samples(dataset, train=False)
    item = s.ds[1]
    image, target = s.arrays(1)
    assert np.array_equal(image, item.std("cam0"))
    assert np.array_equal(target[0], item.mask("cam0", "cable") / 255.0)
    assert np.array_equal(target[1], item.mask("cam0", "corner") / 255.0)
    x, y = s[1]
    assert torch.equal(x, to_input(image)[0]) and y.dtype == torch.float32 and y.shape == (2, 64, 64)


def test_a_flip_moves_the_mask_and_the_keypoints_with_the_image(dataset: Path) -> None:
    flip = Augment(rotate_deg=0.0, scale=(1.0, 1.0), translate=0.0, flip=1.0, brightness=0.0, focus=0.0, paint_cast=0.0)
    seg = samples(dataset, size=64, augment=flip)
    kp = samples(dataset, "keypoints", size=64, augment=flip)
    item = seg.ds[0]
    image, target = seg.arrays(0)
    # A 64 crop of a 64x64 image, flipped about its centre: exactly the mirror image.
    assert np.array_equal(image, item.std("cam0")[:, ::-1])
    assert np.array_equal(target[0], item.mask("cam0", "cable")[:, ::-1] / 255.0)
    _, heat = kp.arrays(0)
    mirrored = sorted((63.0 - x, y) for x, y in item.keypoints("cam0", "corner"))
    found = sorted(heatmaps.peaks(heat[0]))
    assert len(found) == len(mirrored) >= 2
    assert np.allclose(found, mirrored, atol=0.05)


def test_random_augmentations_keep_image_masks_and_keypoints_aligned(dataset: Path) -> None:
    strong = Augment(rotate_deg=180.0, scale=(0.7, 1.4), translate=0.15, flip=0.5, brightness=0.0)
    seg = samples(dataset, size=48, augment=strong)
    kp = samples(dataset, "keypoints", size=48, augment=strong)
    checked = 0
    for epoch, index in draws(3, seg, kp):
        image, target = seg.arrays(index)
        painted, mask = green(image), target[0] > 0.5
        if mask.sum() < 20:
            continue  # the bar left the crop
        # Linear interpolation blurs the bar's edge by a pixel; the bulk must coincide.
        iou = (painted & mask).sum() / (painted | mask).sum()
        assert iou > 0.7, (epoch, index, iou)
        checked += 1
        kp_image, heat = kp.arrays(index)
        for x, y in heatmaps.peaks(heat[0]):
            b, g = int(kp_image[round(y), round(x), 0]), int(kp_image[round(y), round(x), 1])
            assert b > 150 and b > g, (epoch, index, x, y)  # a peak sits on a blue dot
    assert checked >= 6


def test_focused_crops_are_centred_on_what_is_labelled(dataset: Path) -> None:
    focus = Augment(rotate_deg=0.0, scale=(1.0, 1.0), translate=0.0, flip=0.0, brightness=0.0, focus=1.0, exact=1.0)
    kp = samples(dataset, "keypoints", size=16, augment=focus)
    seg = samples(dataset, size=16, augment=focus)
    for index in range(len(kp)):
        _, heat = kp.arrays(index)
        assert heat[0, 7:9, 7:9].max() > 0.9  # a point at the crop's centre
        _, masks = seg.arrays(index)
        assert masks[:, 7:9, 7:9].max() == 1.0  # a labelled pixel there


def _is_window_of(crop: np.ndarray, source: np.ndarray) -> bool:
    """Whether ``crop`` is a window of ``source`` or of its mirror image, zero outside it."""
    k = crop.shape[0]
    for src in (source, source[:, ::-1]):
        padded = np.pad(src, ((k, k), (k, k), (0, 0)))
        windows = np.lib.stride_tricks.sliding_window_view(padded, (k, k, 3))[..., 0, :, :, :]
        if (windows == crop).all(axis=(-3, -2, -1)).any():
            return True
    return False


def test_exact_crops_copy_source_pixels_and_the_rest_get_soft_targets(dataset: Path) -> None:
    rng = np.random.default_rng(7)
    strong = {
        "rotate_deg": 30.0,
        "scale": (0.7, 1.4),
        "translate": 0.2,
        "flip": 0.5,
        "brightness": 0.0,
        "focus": 0.5,
        "paint_cast": 0.0,
    }
    for _ in range(50):
        m = draw_affine(rng, (64, 64), 32, Augment(**strong, exact=1.0), centre=tuple(rng.uniform(0, 63, 2)))
        assert abs(m[0, 0]) == 1.0 and m[1, 1] == 1.0 and m[0, 1] == m[1, 0] == 0.0
        assert np.array_equal(m[:, 2], np.round(m[:, 2]))  # a whole-pixel shift
    exact = samples(dataset, size=32, augment=Augment(**strong, exact=1.0))
    warped = samples(dataset, size=32, augment=Augment(**strong, exact=0.0))
    soft = 0
    for epoch, index in draws(3, exact, warped):
        image, target = exact.arrays(index)
        assert set(np.unique(target)) <= {0.0, 1.0}
        assert _is_window_of(image, exact.ds[index].std("cam0")), (epoch, index)
        t = warped.arrays(index)[1]
        soft += int(((t > 0) & (t < 1)).sum())
    assert soft > 0  # resampled crops' edges hold the covered share, between 0 and 1


def test_draws_depend_on_seed_epoch_and_index_only(dataset: Path) -> None:
    a, b = samples(dataset, size=32, seed=3), samples(dataset, size=32, seed=3)
    a.set_epoch(2)
    b.set_epoch(2)
    assert all(np.array_equal(a.arrays(i)[0], b.arrays(i)[0]) for i in (3, 0, 2))
    first = a.arrays(1)[0]
    a.set_epoch(3)
    assert not np.array_equal(a.arrays(1)[0], first)
    assert not np.array_equal(
        samples(dataset, size=32, seed=4).arrays(1)[0], samples(dataset, size=32, seed=5).arrays(1)[0]
    )


def test_brightness_changes_the_image_and_never_the_targets(dataset: Path) -> None:
    plain = samples(dataset, size=64, augment=NO_AUGMENT)
    bright = samples(
        dataset,
        size=64,
        augment=Augment(rotate_deg=0.0, scale=(1.0, 1.0), translate=0.0, flip=0.0, brightness=0.3, focus=0.0),
    )
    (i0, t0), (i1, t1) = plain.arrays(2), bright.arrays(2)
    assert not np.array_equal(i0, i1) and np.array_equal(t0, t1)


def test_loader_batches_are_the_same_with_and_without_workers(dataset: Path) -> None:
    s = samples(dataset, size=32, repeats=2)
    s.set_epoch(1)
    assert len(s) == 8
    batches = {}
    for workers in (0, 2):
        loader = torch.utils.data.DataLoader(s, batch_size=4, sampler=[5, 1, 7, 2, 0, 3, 6, 4], num_workers=workers)
        batches[workers] = list(loader)
    assert len(batches[0]) == 2
    for (x0, y0), (x2, y2) in zip(batches[0], batches[2]):
        assert x0.shape == (4, 3, 32, 32) and y0.shape == (4, 2, 32, 32)
        assert torch.equal(x0, x2) and torch.equal(y0, y2)


def test_the_decode_cache_keeps_samples_identical_and_its_budget(dataset: Path) -> None:
    import pickle

    plain = samples(dataset, size=32)
    cached = samples(dataset, size=32, cache_mb=64)
    one_pair = samples(
        dataset, size=32, cache_mb=1.5 * 64 * 64 * 5 / 2**20
    )  # room for one 64x64 pair (image + 2 masks)
    for s in (plain, cached, one_pair):
        s.set_epoch(1)
    for _ in range(2):  # the second pass reads from the cache
        for index in range(len(plain)):
            (a, ta), (b, tb), (c, tc) = plain.arrays(index), cached.arrays(index), one_pair.arrays(index)
            assert np.array_equal(a, b) and np.array_equal(ta, tb) and np.array_equal(a, c) and np.array_equal(ta, tc)
    assert len(plain._cache) == 0 and len(cached._cache) == len(plain.ds) and len(one_pair._cache) == 1
    image, _ = cached._cache[0]
    assert not image.flags.writeable  # shared by every later sample: nothing may draw on it
    clone = pickle.loads(pickle.dumps(cached))  # what a DataLoader worker gets
    assert len(clone._cache) == 0 and clone.cache_bytes == cached.cache_bytes


def test_focused_crops_skip_a_class_that_covers_much_of_the_frame(dataset: Path) -> None:
    s = samples(dataset, size=16)
    towel = np.zeros((100, 100), np.uint8)
    towel[:, :50] = 255  # half the frame
    needle = np.zeros_like(towel)
    needle[80, 70:73] = 255
    rng = np.random.default_rng(0)
    centres = {s._focus([towel, needle], rng) for _ in range(40)}
    assert centres <= {(70.0, 80.0), (71.0, 80.0), (72.0, 80.0)} and len(centres) == 3
    assert s._focus([towel, np.zeros_like(towel)], rng)[0] < 50  # alone, a broad class still gets them


def test_paint_casts_touch_only_labelled_pixels_and_stay_within_their_amount() -> None:
    rng = np.random.default_rng(3)
    image = rng.integers(60, 200, (32, 32, 3)).astype(np.uint8)
    targets = np.zeros((2, 32, 32), np.float32)
    targets[0, 4:8, 4:20] = 1.0
    targets[1, 20:22, 10:30] = 1.0
    targets[1, 22, 10:30] = 0.5  # a resampled edge: half the cast
    out = cast_objects(image, targets, np.random.default_rng(5), 0.05)
    outside = targets.max(axis=0) == 0
    assert np.array_equal(out[outside], image[outside])
    ratio = out[~outside].astype(float) / image[~outside]
    assert np.all(np.abs(ratio - 1.0) <= 0.05 + 1.0 / 60) and np.abs(ratio - 1.0).max() > 0.01
    assert np.array_equal(out, cast_objects(image, targets, np.random.default_rng(5), 0.05))
    gain_a = out[5, 5].astype(float) / image[5, 5]
    gain_b = out[20, 12].astype(float) / image[20, 12]
    assert not np.allclose(gain_a, gain_b, atol=0.02)  # each class its own cast


def test_training_crops_get_paint_casts_on_labelled_pixels_only(dataset: Path) -> None:
    still = {
        "rotate_deg": 0.0,
        "scale": (1.0, 1.0),
        "translate": 0.0,
        "flip": 0.0,
        "brightness": 0.0,
        "focus": 0.0,
        "exact": 1.0,
    }
    plain = samples(dataset, size=64, augment=Augment(**still, paint_cast=0.0))
    cast = samples(dataset, size=64, augment=Augment(**still, paint_cast=0.1))
    changed = 0
    for _, index in draws(4, plain, cast):
        (a, ta), (b, tb) = plain.arrays(index), cast.arrays(index)
        assert np.array_equal(ta, tb)
        differs = (a != b).any(axis=-1)
        assert not (differs & (ta.max(axis=0) == 0)).any()
        changed += int(differs.any())
    assert 0 < changed < 16  # about half the crops
