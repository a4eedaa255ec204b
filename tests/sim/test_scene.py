"""The synthetic LUV scenes: geometry and ground truth, materials, light, lens and sensor."""

from __future__ import annotations

from functools import cache

import cv2
import numpy as np
import pytest

from luvd.scenes import (
    CLASS_KINDS,
    DEFAULT_PAINTS,
    TASKS,
    K,
    Scene,
    generate_scene,
    render,
)
from luvd.scenes.optics import LEAK, _field, _vignette
from luvd.scenes.paints import NAMED_GLOWS, substrate_gain
from luvd.scenes.raster import Canvas, Disc, Stroke

W, H = 640, 360
CLASSES = {
    "towel": {"towel", "towel_corner"},
    "cables": {"cable"},
    "needles": {"needle"},
    "mixed": {"towel", "towel_corner", "cable", "needle"},
}


@cache
def scene(task: str, seed: int, painted: bool = True) -> Scene:
    return generate_scene(task, seed, W, H, painted=painted)


def frame(sc: Scene, *, white=0.0, uv=0.0, ambient=0.02, exposure=1.0, gain=1.0, noise=2.0, seed=0):
    return render(
        sc,
        white=white,
        uv=uv,
        ambient=ambient,
        exposure=exposure,
        gain=gain,
        noise=noise,
        rng=np.random.default_rng(seed),
    )


def hsv(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_BGR2HSV)


def interior(mask: np.ndarray, px: int = 3) -> np.ndarray:
    """A region's pixels at least ``px`` away from its edge: out of reach of the blur."""
    return cv2.erode(mask.astype(np.uint8), np.ones((2 * px + 1,) * 2, np.uint8)) > 0


# --------------------------------------------------------------------------- layout and truth


@pytest.mark.parametrize("task", TASKS)
def test_same_seed_same_scene(task):
    a, b = generate_scene(task, 7, W, H), generate_scene(task, 7, W, H)
    assert np.array_equal(a.white, b.white) and np.array_equal(a.uv, b.uv)
    assert a.masks.keys() == b.masks.keys()
    for k in a.masks:
        assert np.array_equal(a.masks[k], b.masks[k])
        assert np.array_equal(a.keypoints[k], b.keypoints[k])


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
    assert sc.white.min() >= 0.0 and sc.uv.min() >= 0.0
    with pytest.raises(ValueError):
        sc.white[0, 0, 0] = 1.0


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_task_has_its_classes_and_every_trap(task, seed):
    sc = scene(task, seed)
    assert set(sc.masks) == CLASSES[task] == set(sc.keypoints) == set(sc.paint_hue)
    for cls, m in sc.masks.items():
        assert m.shape == (H, W) and m.dtype == bool and m.sum() > 30, cls
        assert sc.paint_hue[cls] == DEFAULT_PAINTS[cls]
    for kind in ("lookalike_block", "lookalike_ball", "white_cloth", "dark_object"):
        assert sc.regions[kind].sum() > 50, kind


def test_paints_and_classes_are_configurable_per_rig():
    sc = generate_scene("mixed", 3, W, H, paints={"towel_corner": "yellow", "cable": 95, "needle": "red"})
    assert set(sc.masks) == {"towel_corner", "cable", "needle"}  # the towel is there, unpainted
    assert sc.regions["towel"].sum() > 1000
    uv = hsv(frame(sc, uv=1.0, noise=0.0))
    towel_only = interior(sc.regions["towel"], 4) & ~cv2.dilate(
        sc.masks["towel_corner"].astype(np.uint8), np.ones((9, 9), np.uint8)
    ).astype(bool)
    corner = interior(sc.masks["towel_corner"], 2)
    assert uv[..., 2][corner].mean() > 4 * uv[..., 2][towel_only].mean()  # only the dots glow
    assert 22 <= np.median(uv[..., 0][corner]) <= 38  # yellow
    cable = interior(sc.masks["cable"], 1)
    assert abs(int(np.median(uv[..., 0][cable])) - 95) <= 4  # a hue, not a name
    with pytest.raises(ValueError, match="cannot paint"):
        generate_scene("mixed", 3, W, H, paints={"rope": "red"})
    with pytest.raises(ValueError, match="unknown paint colour"):
        generate_scene("mixed", 3, W, H, paints={"cable": "teal"})


def test_truth_is_the_pixels_more_than_half_covered():
    canvas = Canvas(40, 60)
    dot = canvas.claim(Disc((20.3, 15.7), 6.2), "dot")
    line = canvas.claim(Stroke(np.array([[2.0, 30.0], [55.0, 35.0]]), 2.5), "line")
    canvas.coverage()
    for c in (dot, line):
        assert c.cover is not None and set(np.unique(c.cover * 16)) <= set(range(17))
    # A disc's coverage sums to its area and is centred on its centre, to a hundredth of a pixel.
    assert dot.cover.sum() == pytest.approx(np.pi * 6.2**2, rel=0.05)
    ys, xs = np.nonzero(dot.cover)
    wts = dot.cover[ys, xs]
    assert (xs * wts).sum() / wts.sum() + dot.box[0] == pytest.approx(20.3, abs=0.05)
    assert (ys * wts).sum() / wts.sum() + dot.box[1] == pytest.approx(15.7, abs=0.05)


def test_occlusion_is_exact():
    """A part covers what lies under it: no pixel is truth for two classes, but the dots on the towel."""
    for seed in range(4):
        sc = scene("mixed", seed)
        towel = sc.masks["towel"] & ~sc.masks["towel_corner"]
        for a, b in (("cable", "needle"), ("cable", "towel_corner"), ("needle", "towel_corner")):
            assert not (sc.masks[a] & sc.masks[b]).any(), (seed, a, b)
        assert not (sc.masks["cable"] & towel).any() and not (sc.masks["needle"] & towel).any()
        assert (sc.masks["towel_corner"] <= sc.masks["towel"]).all()  # the dots lie on the painted cloth


def test_keypoint_markers_are_blobs_of_paint_centred_on_their_keypoints():
    for seed in range(3):
        sc = scene("towel", seed)
        n, _labels, _, centroids = cv2.connectedComponentsWithStats(sc.masks["towel_corner"].astype(np.uint8))
        assert n - 1 == 4
        for x, y in sc.keypoints["towel_corner"]:
            d = np.hypot(centroids[1:, 0] - x, centroids[1:, 1] - y)
            assert d.min() < 0.5


def test_needles_are_thin_and_cables_long():
    for seed in range(4):
        needle = scene("needles", seed).masks["needle"].astype(np.uint8)
        contours, _ = cv2.findContours(needle, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
        width = 2 * needle.sum() / sum(cv2.arcLength(c, True) for c in contours)
        assert 0.8 <= width <= 3.0
        assert scene("cables", seed).masks["cable"].sum() > 600


def test_some_parts_are_partly_covered():
    covered = 0
    for seed in range(8):
        sc = scene("cables", seed)
        if "occluder" in sc.regions:
            near = cv2.dilate(sc.regions["occluder"].astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
            covered += int((near & sc.masks["cable"]).any())
    assert covered >= 2


def test_unpainted_scenes_share_the_layout_and_glow_nowhere_on_their_parts():
    p, u = scene("mixed", 2), scene("mixed", 2, painted=False)
    for k in p.masks:
        assert np.array_equal(p.masks[k], u.masks[k])
    for cls, m in u.masks.items():
        inside = interior(m, 1) if interior(m, 1).sum() > 20 else m  # a thin needle has no interior
        assert (u.uv[inside].max(axis=1) < 0.3).all(), cls  # only the lamp's leak, reflected
        assert (p.uv[inside].max(axis=1) > 0.15).mean() > 0.9, cls


def test_paint_is_nearly_invisible_under_white_light():
    p, u = scene("mixed", 1), scene("mixed", 1, painted=False)
    a, b = frame(p, white=1.0, noise=0.0), frame(u, white=1.0, noise=0.0)
    for cls, m in p.masks.items():
        diff = np.abs(a[m].astype(int) - b[m].astype(int)).mean()
        assert diff < 8, cls


# --------------------------------------------------------------------------- materials and light


def test_lookalikes_show_their_colour_only_by_the_leak():
    """An inert object in a paint's colour: under UV only the leak (and the room) light it, in proportion."""
    for seed in range(3):
        sc = scene("mixed", seed)
        for kind in ("lookalike_block", "lookalike_ball"):
            inside = interior(sc.regions[kind], 3)
            ratio = sc.uv[inside] / np.maximum(sc.white[inside], 1e-3)
            assert np.median(ratio[:, 0]) == pytest.approx(LEAK[0] * sc.optics.uv_power, rel=0.6)
            uv = frame(sc, uv=1.0, noise=0.0)
            assert hsv(uv)[..., 2][inside].mean() > 6  # visible: not black
            std = frame(sc, white=1.0, noise=0.0)
            assert hsv(std)[..., 1][inside].mean() > 100  # and saturated in its own colour under white light


def test_white_cloth_and_paper_glow_blue():
    sc = scene("cables", 0, painted=False)
    uv, std = hsv(frame(sc, uv=1.0, noise=0.0)), hsv(frame(sc, white=1.0, noise=0.0))
    for kind in [k for k in ("white_cloth", "paper") if k in sc.regions]:
        inside = interior(sc.regions[kind], 3)
        assert std[..., 2][inside].mean() > 160 and std[..., 1][inside].mean() < 40
        assert 105 <= np.median(uv[..., 0][inside]) <= 125
        assert uv[..., 2][inside].mean() > 3 * uv[..., 2][interior(sc.regions["table"], 3)].mean()


def test_paint_on_a_dark_surface_glows_dimly():
    assert substrate_gain(np.array([0.05, 0.05, 0.05])) < 0.4 * substrate_gain(np.array([0.9, 0.9, 0.9]))
    dims = []
    for seed in range(12):
        sc = scene("cables", seed)
        v = sc.uv.max(axis=2)
        n, labels = cv2.connectedComponents(sc.masks["cable"].astype(np.uint8))
        for i in range(1, n):
            part = interior(labels == i, 1)
            if part.sum() > 20:
                dims.append(float(np.median(v[part])))
    assert min(dims) < 0.5 * max(dims)


def test_the_uv_lamps_light_unevenly_and_the_lens_vignettes():
    sc = scene("mixed", 0)
    field = _field(sc.optics.uv_lamps, W, H)
    assert field.max() / field.min() > 1.2
    vig = _vignette(0.7, W, H)
    assert vig[H // 2, W // 2] == pytest.approx(1.0, abs=0.01)
    assert vig[0, 0] == pytest.approx(0.7, abs=0.02)


def test_exposure_varies_from_scene_to_scene():
    powers = {round(generate_scene("needles", s, 96, 64).optics.uv_power, 3) for s in range(10)}
    assert max(powers) / min(powers) > 1.2


def test_the_lens_turns_an_edge_into_a_ramp_whose_middle_is_the_outline():
    sc = scene("towel", 0)
    glow = sc.uv.max(axis=2)
    m = sc.masks["towel"]
    edge = m & ~interior(m, 1)
    inner, outer = interior(m, 4), interior(~m, 4)
    plateau = np.median(glow[inner])
    # on the outline: neither the glow inside nor the dark outside, but about half way
    assert 0.25 * plateau < np.median(glow[edge]) < 0.85 * plateau
    assert np.median(glow[outer]) < 0.2 * plateau


# --------------------------------------------------------------------------- camera model


def test_render_output():
    f = frame(scene("towel", 0), white=0.5, uv=0.5)
    assert f.shape == (H, W, 3) and f.dtype == np.uint8


def test_k_gives_a_well_exposed_white_frame():
    for task in TASKS:
        f = frame(scene(task, 0), white=1.0, noise=0.0)
        assert 60 < f.mean() < 170 and (f == 255).mean() < 0.01


def test_exposure_and_gain_are_linear_until_saturation():
    sc = scene("cables", 1)
    a = frame(sc, white=1.0, exposure=0.5, noise=0.0).astype(float)
    b = frame(sc, white=1.0, exposure=0.25, gain=2.0, noise=0.0).astype(float)
    c = frame(sc, white=1.0, exposure=1.0, noise=0.0).astype(float)
    ok = c < 250
    assert np.abs(a - b).max() <= 1
    assert np.abs(2 * a[ok] - c[ok]).mean() < 1.0


def test_mixed_lighting_is_the_sum_of_both_lamps():
    sc = scene("mixed", 0)
    both = frame(sc, white=0.4, uv=0.6, noise=0.0).astype(float)
    parts = frame(sc, white=0.4, noise=0.0, ambient=0.02).astype(float) + frame(sc, uv=0.6, noise=0.0, ambient=0.0)
    assert np.abs(both - parts)[both < 250].mean() < 1.0


@pytest.mark.parametrize("gain", [1.0, 2.0, 4.0])
def test_noise_grows_with_gain_and_with_the_signal(gain):
    sc = scene("cables", 0)
    clean = frame(sc, white=1.0 / gain, noise=0.0, gain=gain).astype(float)
    noisy = frame(sc, white=1.0 / gain, noise=2.0, gain=gain, seed=3).astype(float)
    d = noisy - clean
    dark, bright = (clean > 10) & (clean < 60), (clean > 150) & (clean < 230)
    assert d[bright].std() > d[dark].std()  # shot noise: brighter is noisier
    read = 2.0 * gain
    expected = np.sqrt(read**2 + 0.032 * gain * clean[bright].mean())
    assert d[bright].std() == pytest.approx(expected, rel=0.25)


def test_noise_is_reproducible_from_the_generator():
    sc = scene("mixed", 0)
    assert np.array_equal(frame(sc, uv=1.0, seed=5), frame(sc, uv=1.0, seed=5))
    assert not np.array_equal(frame(sc, uv=1.0, seed=5), frame(sc, uv=1.0, seed=6))


def test_render_and_generate_reject_bad_arguments():
    sc = scene("mixed", 0)
    with pytest.raises(ValueError, match="exposure"):
        render(sc, white=1.0, uv=0.0, ambient=0.0, exposure=-1.0, gain=1.0, noise=0.0, rng=np.random.default_rng())
    with pytest.raises(ValueError, match="task"):
        generate_scene("sponges", 0, W, H)
    with pytest.raises(ValueError, match="64x64"):
        generate_scene("mixed", 0, 32, 32)
    with pytest.raises(ValueError, match="glow_range"):
        generate_scene("mixed", 0, W, H, glow_range=(2.0, 1.0))


def test_other_sizes_work():
    for w, h in ((320, 180), (1280, 720)):
        sc = generate_scene("mixed", 4, w, h)
        assert sc.white.shape == (h, w, 3)
        assert all(m.shape == (h, w) for m in sc.masks.values())


def test_glow_range_scenes_span_weak_and_strong_paint():
    sc = generate_scene("cables", 2, W, H, glow_range=(0.5, 4.0))
    v = sc.uv.max(axis=2)
    n, labels = cv2.connectedComponents(sc.masks["cable"].astype(np.uint8))
    peaks = [float(v[labels == i].max()) for i in range(1, n) if (labels == i).sum() > 20]
    assert max(peaks) / min(peaks) > 2.0


# --------------------------------------------------------------------------- moving


@pytest.mark.parametrize("dx,dy", [(6, 4), (-6, -4), (6, -4)])
def test_shifted_moves_objects_masks_and_keypoints(dx, dy):
    sc = scene("mixed", 0)
    moved = sc.shifted(dx, dy)
    for cls, m in sc.masks.items():
        expect = np.zeros_like(m)
        src = m[max(0, -dy) : H - max(0, dy), max(0, -dx) : W - max(0, dx)]
        expect[max(0, dy) : H - max(0, -dy), max(0, dx) : W - max(0, -dx)] = src
        assert np.array_equal(moved.masks[cls], expect)
        assert np.allclose(moved.keypoints[cls], sc.keypoints[cls] + (dx, dy))
    # the table stays: where nothing lies before or after, the frame is unchanged
    bare = interior(sc.regions["table"] & moved.regions["table"], 3)
    assert np.allclose(moved.white[bare], sc.white[bare], atol=0.02)
    assert not np.allclose(moved.white, sc.white)


def test_shifts_are_cached_and_unpainted_stays_unpainted():
    sc = scene("mixed", 1)
    assert sc.shifted(6, 4) is sc.shifted(6, 4)
    assert sc.shifted(0, 0) is sc
    u = scene("mixed", 1, painted=False).shifted(6, 4)
    for cls, m in u.masks.items():
        assert (u.uv[m].max(axis=1) < 0.3).all(), cls


def test_named_paints_have_the_hues_the_docs_give():
    hues = {name: int(hsv(np.uint8([[np.array(g) / max(g) * 200]]))[0, 0, 0]) for name, g in NAMED_GLOWS.items()}
    assert abs(hues["red"] - 6) <= 3 and abs(hues["yellow"] - 30) <= 3 and abs(hues["green"] - 78) <= 3
    assert abs(hues["pink"] - 160) <= 3 and abs(hues["blue"] - 121) <= 3
    assert set(CLASS_KINDS) == set(DEFAULT_PAINTS)
    assert K > 0
