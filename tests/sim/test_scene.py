"""The synthetic LUV scenes: layout, ground truth and the camera model."""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np
import pytest

from luvd.cameras.base import Frame
from luvd.config import load_rig
from luvd.photometry import look
from luvd.sim.scene import HSV_RANGES, PAINTS, TASKS, K, Scene, generate_scene, paint_threshold, render

W, H = 640, 360
CLASSES = {
    "towel": {"towel", "towel_corner"},
    "cables": {"cable"},
    "needles": {"needle"},
    "mixed": {"towel", "towel_corner", "cable", "needle"},
}
ALLOWED_HUES = {"towel": {"yellow"}, "towel_corner": {"green", "blue"}, "cable": {"red", "green"}, "needle": {"red"}}
BLOCKS = ("red_block", "yellow_block", "green_block", "blue_block")


@lru_cache(maxsize=None)
def scene(task: str, seed: int, painted: bool = True) -> Scene:
    return generate_scene(task, seed, W, H, painted=painted)


def frame(sc: Scene, *, white=0.0, uv=0.0, ambient=0.03, exposure=1.0, gain=1.0, noise=2.0, seed=0):
    return render(
        sc, white=white, uv=uv, ambient=ambient, exposure=exposure, gain=gain, noise=noise,
        rng=np.random.default_rng(seed),
    )


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def look_of(image: np.ndarray) -> float:
    """The mean luma the sequencer judges a frame's lighting by."""
    return look(Frame(image, 0.0, 0.0, 0)).level


# --------------------------------------------------------------------------- layout


@pytest.mark.parametrize("task", TASKS)
def test_same_seed_same_scene(task):
    a = generate_scene(task, 7, W, H)
    b = generate_scene(task, 7, W, H)
    assert np.array_equal(a.white, b.white)
    assert np.array_equal(a.uv, b.uv)
    assert a.masks.keys() == b.masks.keys()
    for k in a.masks:
        assert np.array_equal(a.masks[k], b.masks[k])
        assert np.array_equal(a.keypoints[k], b.keypoints[k])
    assert a.paint_hue == b.paint_hue


@pytest.mark.parametrize("task", TASKS)
def test_different_seeds_differ(task):
    a, b = scene(task, 0), scene(task, 1)
    assert not np.array_equal(a.white, b.white)
    assert any(not np.array_equal(a.masks[k], b.masks[k]) for k in a.masks)


def test_layers_are_float_images_and_read_only():
    sc = scene("mixed", 0)
    for layer in (sc.white, sc.uv):
        assert layer.shape == (H, W, 3) and layer.dtype == np.float32
        assert not layer.flags.writeable
    assert 0.0 <= sc.white.min() and sc.white.max() <= 1.0
    assert sc.uv.min() >= 0.0
    with pytest.raises(ValueError):
        sc.white[0, 0, 0] = 1.0


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_task_has_paint_of_the_right_kind(task, seed):
    sc = scene(task, seed)
    assert set(sc.masks) == CLASSES[task]
    assert set(sc.paint_hue) == CLASSES[task]
    assert set(sc.keypoints) == CLASSES[task]
    for cls, m in sc.masks.items():
        assert m.shape == (H, W) and m.dtype == bool
        assert m.sum() > 30, cls
        assert sc.paint_hue[cls] in ALLOWED_HUES[cls]
        assert sc.keypoints[cls].dtype == np.float32 and sc.keypoints[cls].shape[1] == 2
    if task == "mixed":  # each class its own colour, so one threshold per class
        assert len(set(sc.paint_hue.values())) == 4
    # every scene carries the distractors
    for kind in (*BLOCKS, "white_cloth", "dark_object"):
        assert sc.regions[kind].sum() > 100, kind


@pytest.mark.parametrize("seed", range(6))
def test_cables_and_needles_are_thin(seed):
    for task, cls, dt_limit, width_limit in (("cables", "cable", 3.3, 4.5), ("needles", "needle", 2.3, 3.0)):
        m = scene(task, seed).masks[cls].astype(np.uint8)
        dt = cv2.distanceTransform(m, cv2.DIST_L2, 5)
        assert np.percentile(dt[m > 0], 99) <= dt_limit, (task, seed)
        contours, _ = cv2.findContours(m, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
        perimeter = sum(cv2.arcLength(c, True) for c in contours)
        assert 2 * m.sum() / perimeter <= width_limit, (task, seed)  # mean stroke width


def test_cables_are_long_and_some_loop():
    loops = 0
    for seed in range(6):
        m = scene("cables", seed).masks["cable"].astype(np.uint8)
        assert m.sum() > 600
        # a loop encloses background: the mask has a hole
        _, hierarchy = cv2.findContours(m, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
        loops += int((hierarchy[0][:, 3] >= 0).any())
    assert loops >= 3


@pytest.mark.parametrize("task", ["towel", "mixed"])
@pytest.mark.parametrize("seed", range(4))
def test_towel_has_four_corner_keypoints_on_the_towel(task, seed):
    sc = scene(task, seed)
    kp = sc.keypoints["towel_corner"]
    assert kp.shape == (4, 2)
    assert (kp[:, 0] >= 0).all() and (kp[:, 0] < W).all()
    assert (kp[:, 1] >= 0).all() and (kp[:, 1] < H).all()
    xi, yi = np.round(kp).astype(int).T
    assert sc.regions["towel"][yi, xi].all()
    assert sc.masks["towel_corner"][yi, xi].all()  # each keypoint sits in its paint dot
    n, _ = cv2.connectedComponents(sc.masks["towel_corner"].astype(np.uint8))
    assert n - 1 == 4  # one small dot per corner
    assert sc.masks["towel_corner"].sum() < 0.02 * sc.regions["towel"].sum()
    # the towel is large and the corners spread over it
    assert sc.regions["towel"].sum() > 0.1 * W * H
    assert np.ptp(kp[:, 0]) > 0.25 * W and np.ptp(kp[:, 1]) > 0.25 * H


@pytest.mark.parametrize("task", ["towel", "mixed"])
@pytest.mark.parametrize("seed", range(4))
def test_the_whole_towel_is_painted_yellow_with_blue_dots_on_top(task, seed):
    sc = scene(task, seed)
    towel, dots = sc.masks["towel"], sc.masks["towel_corner"]
    assert sc.paint_hue["towel"] == "yellow"
    assert np.array_equal(towel, sc.regions["towel"])  # all the cloth that shows, dots included
    uv = frame(sc, uv=1.0, seed=seed)
    yellow, blue = paint_threshold(uv, "yellow"), paint_threshold(uv, "blue")
    body = towel & ~dots
    assert yellow[body].mean() > 0.99 and blue[dots].mean() > 0.7  # the top coat is what glows
    assert (yellow & dots).sum() < 0.1 * dots.sum()
    assert not (yellow & ~towel).any()  # no yellow glow off the cloth: not the blocks, not the table
    hsv = cv2.cvtColor(uv, cv2.COLOR_BGR2HSV)
    assert 25 <= np.median(hsv[..., 0][body]) <= 35 and np.percentile(hsv[..., 1][body], 5) > 150


def test_painted_and_unpainted_share_the_layout():
    for task in TASKS:
        p, u = scene(task, 3), scene(task, 3, painted=False)
        assert p.painted and not u.painted
        for k in p.masks:
            assert np.array_equal(p.masks[k], u.masks[k])
            assert np.array_equal(p.keypoints[k], u.keypoints[k])
        for k in p.regions:
            assert np.array_equal(p.regions[k], u.regions[k])
        paint = np.logical_or.reduce(list(p.masks.values()))
        assert np.array_equal(p.white[~paint], u.white[~paint])  # white layers differ only by the tint


# --------------------------------------------------------------------------- lighting


@pytest.mark.parametrize("task", TASKS)
def test_paint_is_nearly_invisible_under_white_light(task):
    for seed in range(2):
        p, u = scene(task, seed), scene(task, seed, painted=False)
        fp = frame(p, white=1.0, noise=0.0).astype(np.int16)
        fu = frame(u, white=1.0, noise=0.0).astype(np.int16)
        for cls, m in p.masks.items():
            diff = np.abs(fp - fu)[m].mean()
            assert 0.3 < diff < 6.0, (task, seed, cls, diff)  # a faint tint, a few levels
        paint = np.logical_or.reduce(list(p.masks.values()))
        assert not np.abs(fp - fu)[~paint].any()


def _threshold_scenes():
    for task in ("cables", "needles", "mixed"):
        for seed in range(5):
            yield task, seed


@pytest.mark.parametrize(("task", "seed"), list(_threshold_scenes()))
def test_hsv_threshold_on_uv_frame_recovers_paint(task, seed):
    sc = scene(task, seed)
    uv = frame(sc, uv=1.0, seed=seed)
    for cls in ("cable", "needle"):
        if cls in sc.masks:
            got = paint_threshold(uv, sc.paint_hue[cls])
            assert iou(got, sc.masks[cls]) >= 0.7, (task, seed, cls)


@pytest.mark.parametrize("seed", range(4))
def test_hsv_threshold_finds_towel_corners(seed):
    for task in ("towel", "mixed"):
        sc = scene(task, seed)
        got = paint_threshold(frame(sc, uv=1.0, seed=seed), sc.paint_hue["towel_corner"])
        assert iou(got, sc.masks["towel_corner"]) >= 0.7, (task, seed)
        n, _, _, centroids = cv2.connectedComponentsWithStats(got.astype(np.uint8))
        assert n - 1 == 4
        kp = sc.keypoints["towel_corner"]
        d = np.linalg.norm(centroids[1:, None, :] - kp[None], axis=2).min(axis=0)
        assert (d < 1.5).all(), (task, seed, d)


def test_threshold_ranges_follow_luv():
    (red_lo, red_hi), (red2_lo, red2_hi) = HSV_RANGES["red"]
    assert red_lo[0] == 0 and red_hi[0] == 20 and red2_lo[0] == 130 and red2_hi[0] == 180
    assert HSV_RANGES["green"][0][0][0] == 65 and HSV_RANGES["green"][0][1][0] == 100
    assert HSV_RANGES["blue"][0][0][0] == 110 and HSV_RANGES["blue"][0][1][0] == 130
    for ranges in HSV_RANGES.values():
        for lo, _ in ranges:
            assert lo[1] >= 80 and lo[2] >= 100
    # LUV had no yellow: its band keeps clear of red's and green's
    ((y_lo, y_hi),) = HSV_RANGES["yellow"]
    assert red_hi[0] < y_lo[0] <= 25 and 35 <= y_hi[0] < HSV_RANGES["green"][0][0][0]
    assert set(PAINTS.values()) == set(HSV_RANGES)


@pytest.mark.parametrize("task", ["cables", "needles", "mixed"])
def test_threshold_ignores_distractors(task):
    # red and green paint: the look-alike blocks stay dark, the white cloth glows blue
    for seed in range(5):
        sc = scene(task, seed)
        uv = frame(sc, uv=1.0, seed=seed)
        for cls, hue in sc.paint_hue.items():
            if hue == "blue":
                continue
            got = paint_threshold(uv, hue)
            for kind in (*BLOCKS, "white_cloth", "dark_object", "table"):
                region = sc.regions[kind]
                assert (got & region).sum() <= 0.002 * max(region.sum(), 1), (task, seed, cls, kind)
            paint_of_hue = np.logical_or.reduce([sc.masks[c] for c, h in sc.paint_hue.items() if h == hue])
            assert (got & ~paint_of_hue).sum() <= 10


def test_blue_paint_is_brighter_than_blue_glowing_white_cloth():
    sc = scene("mixed", 0)
    assert sc.paint_hue["towel_corner"] == "blue"
    uv = frame(sc, uv=1.0)
    got = paint_threshold(uv, "blue")
    assert (got & sc.regions["white_cloth"]).sum() == 0
    hsv = cv2.cvtColor(uv, cv2.COLOR_BGR2HSV)
    cloth_v = np.percentile(hsv[..., 2][sc.regions["white_cloth"]], 99)
    paint_v = np.percentile(hsv[..., 2][sc.masks["towel_corner"]], 5)
    assert paint_v > cloth_v + 40


@pytest.mark.parametrize("task", TASKS)
def test_unpainted_scene_has_no_paint_glow(task):
    for seed in range(3):
        u = scene(task, seed, painted=False)
        uv = frame(u, uv=1.0, seed=seed)
        for cls, hue in u.paint_hue.items():
            got = paint_threshold(uv, hue)
            assert got.sum() <= 0.01 * u.masks[cls].sum(), (task, seed, cls)


def test_materials_under_uv():
    sc = scene("cables", 0, painted=False)
    white = frame(sc, white=1.0, noise=0.0)
    uv = frame(sc, uv=1.0, noise=0.0)
    hsv_w = cv2.cvtColor(white, cv2.COLOR_BGR2HSV)
    hsv_u = cv2.cvtColor(uv, cv2.COLOR_BGR2HSV)
    cloth, red, dark, table = (sc.regions[k] for k in ("white_cloth", "red_block", "dark_object", "table"))
    # the white cloth is white in daylight and glows blue under UV
    assert hsv_w[..., 2][cloth].mean() > 180 and hsv_w[..., 1][cloth].mean() < 40
    assert 105 <= np.median(hsv_u[..., 0][cloth]) <= 125
    assert hsv_u[..., 2][cloth].mean() > 3 * hsv_u[..., 2][table].mean()
    # the red block is bright red in daylight and stays dark under UV
    assert hsv_w[..., 2][red].mean() > 150 and np.median(hsv_w[..., 0][red]) <= 10
    assert hsv_u[..., 2][red].mean() < 25
    # dark objects glow, but only weakly
    dark_v = hsv_u[..., 2][dark].mean()
    assert 4 < dark_v < 30
    assert hsv_w[..., 2][dark].mean() < 30


def test_paint_glows_bright_and_saturated():
    sc = scene("mixed", 1)
    hsv = cv2.cvtColor(frame(sc, uv=1.0), cv2.COLOR_BGR2HSV)
    for cls, m in sc.masks.items():
        assert np.percentile(hsv[..., 1][m], 5) > 150, cls
        assert np.percentile(hsv[..., 2][m], 5) > 150, cls


@pytest.mark.parametrize("task", ["towel", "mixed"])
def test_a_painted_towel_leaves_uv_frames_darker_than_white_light(task):
    # The simulated rig's sequencer would take a brighter UV frame for white light left on.
    limit = load_rig().capture.verify.uv_max_white_ratio
    for seed in range(8):
        sc = scene(task, seed)
        white = look_of(frame(sc, white=1.0, ambient=0.02))
        uv = look_of(frame(sc, uv=1.0, ambient=0.02))
        assert uv < 0.95 * limit * white, (task, seed, uv / white)


@pytest.mark.parametrize("task", TASKS)
def test_frame_statistics(task):
    for seed in range(3):
        sc = scene(task, seed)
        white = frame(sc, white=1.0, ambient=0.02)
        uv = frame(sc, uv=1.0, ambient=0.02)
        dark = frame(sc, ambient=0.02)
        assert 100 < white.mean() < 160, white.mean()
        assert (white == 255).mean() < 0.01  # highlights not clipped
        # away from the painted towel (which glows all over) UV frames are dim
        off = ~sc.regions["towel"] if "towel" in sc.regions else np.ones((H, W), bool)
        assert 6 < uv[off].mean() < 40 and uv[off].mean() < white[off].mean() / 4
        assert dark.mean() < 8


# --------------------------------------------------------------------------- camera model


def test_render_output():
    sc = scene("towel", 0)
    f = frame(sc, white=0.5, uv=0.5)
    assert f.shape == (H, W, 3) and f.dtype == np.uint8


def test_exposure_and_gain_are_linear_until_saturation():
    sc = scene("mixed", 0)
    base = frame(sc, white=0.6, uv=0.4, noise=0.0).astype(np.float64)
    for kw in ({"exposure": 2.0}, {"gain": 2.0}, {"exposure": 1.5, "gain": 1.5}):
        k = kw.get("exposure", 1.0) * kw.get("gain", 1.0)
        f = frame(sc, white=0.6, uv=0.4, noise=0.0, **kw).astype(np.float64)
        ok = f < 250
        assert ok.mean() > 0.3
        assert np.abs(f[ok] - k * base[ok]).max() <= 0.5 * k + 0.5 + 1e-9
        assert (f[~ok] >= 250).all()
        # clipped at 255, no wrap-around
        sat = k * base >= 256
        assert sat.any() and (f[sat] == 255).all()
    # a quarter of the exposure is a quarter of the brightness
    q = frame(sc, white=0.6, uv=0.4, noise=0.0, exposure=0.25).astype(np.float64)
    ok = base < 250
    assert np.abs(4 * q[ok] - base[ok]).max() <= 2.5


def test_mixed_lighting_is_the_sum_of_both_lamps():
    sc = scene("cables", 2)
    both = frame(sc, white=0.3, uv=0.7, ambient=0.0, noise=0.0).astype(np.int16)
    w = frame(sc, white=0.3, ambient=0.0, noise=0.0).astype(np.int16)
    u = frame(sc, uv=0.7, ambient=0.0, noise=0.0).astype(np.int16)
    assert np.abs(both - (w + u)).max() <= 1
    # ambient light is always there
    dark = frame(sc, ambient=0.05, noise=0.0)
    assert dark.mean() > 2 and frame(sc, ambient=0.0, noise=0.0).max() == 0


def test_k_gives_a_well_exposed_white_frame():
    sc = scene("towel", 1, painted=False)
    expected = K * (1.0 + 0.02) * sc.white.mean()
    assert abs(frame(sc, white=1.0, ambient=0.02, noise=0.0).mean() - expected) < 1.0


@pytest.mark.parametrize("gain", [1.0, 3.0])
def test_noise_std_scales_with_gain(gain):
    sc = scene("towel", 0)
    kw = dict(white=1.0, exposure=1.0 / gain, gain=gain, noise=2.0)  # same signal at either gain
    a = frame(sc, seed=1, **kw).astype(np.float64)
    b = frame(sc, seed=2, **kw).astype(np.float64)
    clean = frame(sc, white=1.0, noise=0.0).astype(np.float64)
    ok = (clean > 30) & (clean < 220)
    std = (a - b)[ok].std() / np.sqrt(2)
    assert abs(std - 2.0 * gain) < 0.15 * 2.0 * gain + 0.3, std
    assert abs((a - clean)[ok].mean()) < 0.2  # zero-mean
    assert not np.array_equal(a, b)


def test_noise_is_reproducible_from_the_generator():
    sc = scene("needles", 0)
    assert np.array_equal(frame(sc, uv=1.0, seed=5), frame(sc, uv=1.0, seed=5))


def test_render_rejects_bad_arguments():
    sc = scene("towel", 0)
    for bad in ({"exposure": -1.0}, {"gain": float("nan")}, {"white": -0.1}, {"noise": float("inf")}):
        with pytest.raises(ValueError):
            frame(sc, **bad)


def test_generate_rejects_bad_arguments():
    with pytest.raises(ValueError):
        generate_scene("sock", 0, W, H)
    with pytest.raises(ValueError):
        generate_scene("towel", 0, 32, 32)


def test_other_sizes_work():
    sc = generate_scene("mixed", 0, 320, 240)
    assert sc.white.shape == (240, 320, 3)
    assert all(m.any() for m in sc.masks.values())
    f = render(sc, white=0.0, uv=1.0, ambient=0.02, exposure=1.0, gain=1.0, noise=2.0, rng=np.random.default_rng(0))
    assert f.shape == (240, 320, 3)


# --------------------------------------------------------------------------- shifting


@pytest.mark.parametrize(("dx", "dy"), [(5, -3), (-4, 6), (0, 0)])
def test_shifted_moves_objects_masks_and_keypoints(dx, dy):
    sc = scene("mixed", 2)
    sh = sc.shifted(dx, dy)
    assert sh.task == sc.task and sh.seed == sc.seed and sh.paint_hue == sc.paint_hue
    m = 10  # compare away from the borders
    src = (slice(m, H - m), slice(m, W - m))
    dst = (slice(m + dy, H - m + dy), slice(m + dx, W - m + dx))
    for cls in sc.masks:
        assert np.array_equal(sh.masks[cls][dst], sc.masks[cls][src])
        assert np.allclose(sh.keypoints[cls], sc.keypoints[cls] + np.array([dx, dy], np.float32))
    moved = sc.regions["table"][src] == 0  # objects move with their pixels
    assert np.array_equal(sh.white[dst][moved], sc.white[src][moved])
    # the table stays put where nothing covers it before or after
    bare = sc.regions["table"] & sh.regions["table"]
    assert np.array_equal(sh.white[bare], sc.white[bare])
    # and the moved paint still thresholds to the moved ground truth
    uv = frame(sh, uv=1.0)
    for cls in ("cable", "needle"):
        assert iou(paint_threshold(uv, sh.paint_hue[cls]), sh.masks[cls]) >= 0.7
    if dx or dy:
        assert not np.array_equal(sh.white, sc.white)
    else:
        assert np.array_equal(sh.white, sc.white) and np.allclose(sh.uv, sc.uv)


def test_shifts_are_cached_and_compose():
    sc = scene("cables", 3)
    assert sc.shifted(2, 1) is sc.shifted(2, 1)
    assert sc.shifted(0, 0) is sc
    twice, once = sc.shifted(2, 0).shifted(3, -1), sc.shifted(5, -1)
    inner = (slice(10, H - 10), slice(10, W - 10))
    assert np.array_equal(twice.masks["cable"][inner], once.masks["cable"][inner])
    assert np.allclose(twice.white[inner], once.white[inner])
    assert np.allclose(twice.uv[inner], once.uv[inner], atol=1e-5)


def test_shifted_unpainted_stays_unpainted():
    u = scene("cables", 1, painted=False).shifted(3, 3)
    assert not u.painted
    got = paint_threshold(frame(u, uv=1.0), u.paint_hue["cable"])
    assert got.sum() <= 0.01 * u.masks["cable"].sum()
