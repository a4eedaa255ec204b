"""Colour thresholds to labels: ranges, floors, cleanup, keypoints and quality figures."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from luvd.config import LabelConfig, load_rig
from luvd.labelling import Labeller, threshold
from luvd.scenes import generate_scene, render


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
    rig = load_rig()
    lab = Labeller(rig.labels, rig.labels.leak_for("cam0"))
    inter: dict[str, int] = {}
    union: dict[str, int] = {}
    for seed in (11, 12, 13):
        scene = generate_scene("mixed", seed, 640, 360)
        rng = np.random.default_rng(seed)
        std = render(scene, white=1.0, uv=0.0, ambient=0.02, exposure=1.0, gain=1.0, noise=2.0, rng=rng)
        img = render(scene, white=0.0, uv=1.0, ambient=0.02, exposure=1.0, gain=1.0, noise=2.0, rng=rng)
        got = lab.label(img, std)
        for name, truth in scene.masks.items():
            mask = got.classes[name].mask > 0
            inter[name] = inter.get(name, 0) + int((mask & truth).sum())
            union[name] = union.get(name, 0) + int((mask | truth).sum())
        corners = np.array(got.classes["towel_corner"].keypoints)
        assert len(corners) == 4 and got.classes["towel_corner"].count_ok
        error = np.linalg.norm(scene.keypoints["towel_corner"][:, None] - corners[None], axis=2).min(axis=1)
        assert error.max() < 1.0
    for name, common in inter.items():  # needles are 1-2 pixels wide at 640x360: their edges are most of them
        assert common / union[name] > (0.75 if name == "needle" else 0.93), name
    # Labels from one image to the next reuse buffers but never share them.
    again = lab.label(np.zeros_like(img), std)
    assert got.classes["cable"].area > 0 and again.classes["cable"].area == 0
    with pytest.raises(ValueError, match="pass std"):
        lab.label(img)


def blurred(img: np.ndarray, sigma: float = 0.8) -> np.ndarray:
    return cv2.GaussianBlur(img, (0, 0), sigma)


def test_a_local_cut_takes_each_part_at_half_its_own_glow() -> None:
    """Bright and dim paint, blurred: one global floor cannot serve both; half of each part's own peak can."""
    truth = np.zeros((200, 320), bool)
    truth[40:80, 40:120] = truth[120:160, 40:120] = True
    img = canvas()
    img[40:80, 40:120] = bgr_of_hsv(80, 230, 230)  # bright paint
    img[120:160, 40:120] = bgr_of_hsv(80, 230, 50)  # the same paint, dim: on dark cloth
    img = blurred(img, 1.2)
    local = labeller(c={"ranges": [{"h": [65, 95], "s": [80, 255], "v": [8, 255]}], "cut": 0.5, "peak_v": 25})
    got = local.label(img).classes["c"].mask > 0
    assert (got ^ truth).sum() <= 0.01 * truth.sum()  # each edge at its own half maximum
    low = labeller(c={"ranges": [{"h": [65, 95], "s": [80, 255], "v": [8, 255]}]}).label(img).classes["c"].mask > 0
    assert (low & ~truth).sum() > 0.05 * truth.sum()  # a floor just above the noise takes the blurred rims
    high = labeller(c={"ranges": [{"h": [65, 95], "s": [80, 255], "v": [115, 255]}]}).label(img).classes["c"].mask > 0
    assert not high[120:160].any()  # one high enough for the bright part misses the dim one


def test_a_local_cut_drops_parts_whose_peak_is_below_the_floor() -> None:
    img = canvas()
    img[40:80, 40:120] = bgr_of_hsv(80, 230, 200)
    img[120:160, 40:120] = bgr_of_hsv(80, 230, 20)  # a weak glow, not paint
    got = labeller(c={"ranges": [{"h": [65, 95], "s": [80, 255], "v": [4, 255]}], "cut": 0.5, "peak_v": 40})
    mask = got.label(img).classes["c"].mask
    assert mask[40:80, 40:120].all() and not mask[100:].any()


def test_the_leak_model_removes_a_lookalike_and_keeps_the_paint() -> None:
    """Under UV a red block shows its std colour times the leak; red paint glows far above what its std explains."""
    leak = (0.10, 0.05, 0.12)
    std = np.full((200, 320, 3), 120, np.uint8)
    std[40:100, 40:100] = (30, 40, 220)  # a red block, bright red in white light
    std[120:160, 200:260] = (150, 150, 150)  # a grey needle with red paint on it: nearly colourless
    uv = (std.astype(np.float32) * np.array(leak, np.float32)).astype(np.uint8)
    uv[120:160, 200:260] = bgr_of_hsv(4, 230, 200)
    rule = {"ranges": [{"h": [170, 12], "s": [80, 255], "v": [10, 255]}]}
    plain = labeller(red=rule).label(uv).classes["red"].mask
    assert plain[40:100, 40:100].all()  # from the UV image alone the block is red paint
    cfg = LabelConfig.model_validate({"classes": {"red": rule}, "leak": {"cam0": {"ratio": leak}}})
    got = Labeller(cfg, cfg.leak_for("cam0")).label(uv, std).classes["red"].mask
    assert not got[40:100, 40:100].any() and got[120:160, 200:260].all()
    assert cfg.leak_for("cam1") is None and cfg.leak_for(None) is None


def test_a_marker_painted_on_another_paint_is_unmixed_at_its_border() -> None:
    """A pink dot on a yellow towel: the border mixes both glows into red, which no hue range sorts out."""
    pink, yellow = (0.72, 0.18, 1.0), (0.13, 1.0, 1.0)
    big = np.zeros((800, 1280, 3), np.float32)
    big[:, :] = np.array(yellow) * 180
    truth_big = np.zeros((800, 1280), np.uint8)
    cv2.circle(truth_big, (640, 400), 7 * 4, 1, -1)
    big[truth_big > 0] = np.array(pink) * 180
    img = blurred(cv2.resize(big, (320, 200), interpolation=cv2.INTER_AREA), 0.8)
    img = np.clip(img, 0, 255).astype(np.uint8)
    truth = cv2.resize(truth_big.astype(np.float32), (320, 200), interpolation=cv2.INTER_AREA) > 0.5
    dot = {
        "kind": "keypoints",
        "ranges": [{"h": [150, 170], "s": [60, 255], "v": [8, 255]}],
        "cut": 0.5,
        "peak_v": 30,
        "glow": pink,
        "cleanup": {"fill_holes": True},
    }
    towel = {"ranges": [{"h": [22, 40], "s": [60, 255], "v": [8, 255]}], "cut": 0.5, "peak_v": 30, "glow": yellow}
    needle = {"ranges": [{"h": [175, 20], "s": [60, 255], "v": [8, 255]}], "cut": 0.5, "peak_v": 30}
    mixed = labeller(dot=dot, towel=towel, needle=needle).label(img).classes
    unmixed = labeller(dot={**dot, "on": "towel"}, towel=towel, needle=needle).label(img).classes
    err_mixed = ((mixed["dot"].mask > 0) ^ truth).sum()
    err_unmixed = ((unmixed["dot"].mask > 0) ^ truth).sum()
    assert err_unmixed <= 0.04 * truth.sum() < err_mixed
    assert mixed["needle"].area > 0 and unmixed["needle"].area == 0  # the red rim is nobody's needle
    ((x, y),) = unmixed["dot"].keypoints
    assert abs(x - 159.875) < 0.3 and abs(y - 99.875) < 0.3


def test_speckle_is_labelled_with_work_bounded_by_the_image() -> None:
    rng = np.random.default_rng(0)
    img = canvas(640, 360)
    specks = rng.random((360, 640)) < 0.05
    img[specks] = bgr_of_hsv(80, 220, 220)
    rule = {"ranges": [{"h": [65, 100], "s": [80, 255], "v": [100, 255]}], "cleanup": {"min_area_px": 3}}
    mask = cv2.inRange(cv2.cvtColor(img, cv2.COLOR_BGR2HSV), (65, 80, 100), (100, 255, 255))
    assert len(cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)[0]) > threshold.BLOB_BUDGET
    got = labeller(c=rule).label(img).classes["c"].mask
    assert np.array_equal(got, reference_mask(img, rule))
    keys = labeller(c={**rule, "kind": "keypoints"}).label(img).classes["c"]
    n = cv2.connectedComponentsWithStats(reference_mask(img, rule), connectivity=8)[0] - 1
    assert len(keys.keypoints) == n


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
