"""Colour thresholds to labels: ranges, floors, cleanup, keypoints and quality figures."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from luvd.config import LabelConfig, load_rig
from luvd.labelling import Labeller
from luvd.sim.scene import generate_scene, render


def bgr_of_hsv(h: int, s: int, v: int) -> tuple[int, int, int]:
    px = cv2.cvtColor(np.array([[[h, s, v]]], np.uint8), cv2.COLOR_HSV2BGR)[0, 0]
    return int(px[0]), int(px[1]), int(px[2])


def canvas(w: int = 320, h: int = 200) -> np.ndarray:
    return np.full((h, w, 3), 6, np.uint8)  # a UV frame's dark background


def labeller(**classes: dict) -> Labeller:
    return Labeller(LabelConfig.model_validate({"classes": classes}))


def test_a_hue_range_that_wraps_takes_both_ends_of_red() -> None:
    img = canvas()
    img[10:40, 10:40] = bgr_of_hsv(175, 220, 220)
    img[10:40, 60:90] = bgr_of_hsv(4, 220, 220)
    img[10:40, 110:140] = bgr_of_hsv(90, 220, 220)
    got = labeller(red={"ranges": [{"h": [170, 10], "s": [80, 255], "v": [100, 255]}]}).label(img).classes["red"]
    expected = np.zeros(img.shape[:2], np.uint8)
    expected[10:40, 10:40] = expected[10:40, 60:90] = 255
    assert np.array_equal(got.mask, expected)
    assert got.area == 2 * 30 * 30 and got.bbox == (10, 10, 80, 30)


def test_class_floors_keep_a_dim_glow_of_the_same_hue_out() -> None:
    # A white cloth's optical brighteners glow the blue paint's hue, dimmer.
    img = canvas()
    img[20:60, 20:60] = bgr_of_hsv(120, 200, 230)  # paint
    img[20:60, 100:160] = bgr_of_hsv(114, 150, 90)  # glowing cloth
    rule = {"ranges": [{"h": [110, 130]}], "min_s": 80, "min_v": 150}
    got = labeller(blue=rule).label(img).classes["blue"]
    assert got.area == 40 * 40 and got.bbox == (20, 20, 40, 40)


def test_min_area_drops_specks_and_keeps_a_one_pixel_cable() -> None:
    img = canvas()
    green = bgr_of_hsv(80, 220, 220)
    for x in range(20, 300, 40):
        img[150:152, x : x + 2] = green  # 4-pixel specks
    cv2.line(img, (10, 20), (300, 120), green, 1)  # thin, long: hundreds of pixels, no polygon area
    got = labeller(cable={"ranges": [{"h": [65, 100], "v": [100, 255]}], "cleanup": {"min_area_px": 40}}).label(img)
    mask = got.classes["cable"].mask
    assert not mask[140:160].any()
    line = np.zeros_like(mask)
    cv2.line(line, (10, 20), (300, 120), 255, 1)
    assert np.array_equal(mask, line)


def test_fill_holes_fills_a_ring_and_only_when_asked() -> None:
    img = canvas()
    cv2.circle(img, (100, 100), 40, bgr_of_hsv(80, 220, 220), thickness=6)
    rule = {"ranges": [{"h": [65, 100], "v": [100, 255]}]}
    ring = labeller(c=rule).label(img).classes["c"]
    filled = labeller(c={**rule, "cleanup": {"fill_holes": True}}).label(img).classes["c"]
    assert ring.mask[100, 100] == 0 and filled.mask[100, 100] == 255
    assert filled.area > 3 * ring.area
    assert np.array_equal(filled.mask & ring.mask, ring.mask)


def test_keypoints_are_blob_centroids_and_the_count_is_checked() -> None:
    img = canvas(400, 300)
    truth = [(50.0, 40.0), (330.5, 60.0), (70.0, 250.5), (350.0, 240.0)]
    blue = bgr_of_hsv(120, 210, 240)
    for x, y in truth:
        cv2.circle(img, (round(x * 4), round(y * 4)), 7 * 4, blue, -1, cv2.LINE_AA, shift=2)
    rule = {"kind": "keypoints", "ranges": [{"h": [110, 130], "v": [150, 255]}], "expected_count": 4}
    got = labeller(corner=rule).label(img).classes["corner"]
    assert got.count_ok is True and len(got.keypoints) == 4
    for x, y in truth:
        assert min(np.hypot(x - kx, y - ky) for kx, ky in got.keypoints) < 0.5
    img[150:170, 190:210] = blue  # a fifth blob: still labelled, but flagged
    got = labeller(corner=rule).label(img).classes["corner"]
    assert len(got.keypoints) == 5 and got.count_ok is False


def test_a_region_of_interest_limits_the_label() -> None:
    img = canvas()
    img[:, :] = bgr_of_hsv(80, 220, 220)
    got = labeller(c={"ranges": [{"h": [65, 100]}], "roi": [10, 20, 30, 40]}).label(img).classes["c"]
    assert got.area == 30 * 40 and got.bbox == (10, 20, 30, 40)


def test_quality_figures_contrast_and_clipping() -> None:
    img = canvas()
    img[20:60, 20:60] = bgr_of_hsv(80, 220, 200)
    img[20:30, 20:60] = (30, 255, 40)  # clipped green channel, same hue band
    got = labeller(c={"ranges": [{"h": [55, 100], "s": [80, 255], "v": [100, 255]}]}).label(img).classes["c"]
    assert got.area == 40 * 40
    assert got.saturated == pytest.approx(10 * 40 / (40 * 40))
    assert got.contrast > 20  # glow ~200-255 against a background of 6
    empty = labeller(c={"ranges": [{"h": [10, 20]}]}).label(img).classes["c"]
    assert (empty.area, empty.bbox, empty.keypoints, empty.contrast, empty.saturated) == (0, None, (), 1.0, 0.0)


def reference_mask(img: np.ndarray, rule: dict) -> np.ndarray:
    """The textbook way: a 3-channel inRange per range, then connected components."""
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    mask = np.zeros(img.shape[:2], np.uint8)
    for r in rule["ranges"]:
        lo, hi = r["h"]
        hues = [(lo, hi)] if lo <= hi else [(lo, 180), (0, hi)]
        for h0, h1 in hues:
            mask |= cv2.inRange(hsv, (h0, r["s"][0], r["v"][0]), (h1, r["s"][1], r["v"][1]))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    small = [i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] < rule["cleanup"]["min_area_px"]]
    mask[np.isin(labels, small)] = 0
    return mask


@pytest.mark.parametrize("task,seed", [("cables", 3), ("needles", 4), ("mixed", 5), ("mixed", 6)])
def test_masks_match_the_textbook_pipeline_on_simulated_scenes(task: str, seed: int) -> None:
    scene = generate_scene(task, seed, 640, 360)
    rng = np.random.default_rng(seed)
    # Low light and noise: plenty of specks for the area filter to remove.
    img = render(scene, white=0.0, uv=1.0, ambient=0.02, exposure=0.5, gain=2.0, noise=6.0, rng=rng)
    rules = {
        "cable": {"ranges": [{"h": [65, 100], "s": [80, 255], "v": [100, 255]}], "cleanup": {"min_area_px": 12}},
        "needle": {"ranges": [{"h": [130, 20], "s": [80, 255], "v": [100, 255]}], "cleanup": {"min_area_px": 6}},
    }
    got = labeller(**rules).label(img)
    for name, rule in rules.items():
        assert np.array_equal(got.classes[name].mask, reference_mask(img, rule)), name


def test_the_shipped_sim_rules_label_the_simulated_paints() -> None:
    labels = load_rig().labels
    lab = Labeller(labels)
    scene = generate_scene("mixed", 11, 1280, 720)
    img = render(scene, white=0.0, uv=1.0, ambient=0.02, exposure=1.0, gain=1.0, noise=2.0, rng=np.random.default_rng(1))
    got = lab.label(img)
    for name, truth in scene.masks.items():
        mask = got.classes[name].mask > 0
        assert (mask & truth).sum() / (mask | truth).sum() > 0.95, name
    corners = np.array(got.classes["towel_corner"].keypoints)
    assert len(corners) == 4 and got.classes["towel_corner"].count_ok
    error = np.linalg.norm(scene.keypoints["towel_corner"][:, None] - corners[None], axis=2).min(axis=1)
    assert error.max() < 1.0
    # Labels from one image to the next reuse buffers but never share them.
    again = lab.label(np.zeros_like(img))
    assert got.classes["cable"].area > 0 and again.classes["cable"].area == 0


def test_labeller_rejects_what_is_not_a_bgr_image() -> None:
    lab = labeller(c={"ranges": [{"h": [0, 10]}]})
    for bad in (np.zeros((10, 10), np.uint8), np.zeros((10, 10, 3), np.float32), np.zeros((10, 10, 4), np.uint8)):
        with pytest.raises(ValueError, match="BGR uint8"):
            lab.label(bad)


def test_the_threshold_hash_follows_the_rules_only() -> None:
    a = LabelConfig.model_validate({"classes": {"c": {"ranges": [{"h": [0, 10]}]}}})
    b = LabelConfig.model_validate({"classes": {"c": {"ranges": [{"h": [0, 10]}]}}})
    c = LabelConfig.model_validate({"classes": {"c": {"ranges": [{"h": [0, 11]}]}}})
    assert a.threshold_hash() == b.threshold_hash() != c.threshold_hash()
    assert len(a.threshold_hash()) == 16
