"""HDR fusion of a pair's UV exposures: semantics, errors, the bench and label quality."""

from __future__ import annotations

from functools import cache

import cv2
import numpy as np
import pytest

from luvd.config import load_rig
from luvd.labelling.evaluate import DEFAULT_EXPOSURES, HDR_GLOW_RANGE, hdr_comparison
from luvd.labelling.hdr import MERTENS_WEIGHTS, SATURATED_AT, Fuser, fuse
from luvd.scenes import TASKS, generate_scene, render

EXPOSURES = list(DEFAULT_EXPOSURES)


def exposure_set(radiance: np.ndarray, exposures=EXPOSURES, noise: float = 0.0, seed: int = 0) -> list[np.ndarray]:
    """A camera's frames of a linear radiance image (float BGR, levels at exposure 1)."""
    rng = np.random.default_rng(seed)
    out = []
    for e in exposures:
        x = radiance * e + (rng.standard_normal(radiance.shape) * noise if noise else 0.0)
        out.append(np.clip(np.rint(x), 0, 255).astype(np.uint8))
    return out


def hsv(px) -> np.ndarray:
    return cv2.cvtColor(np.asarray(px, np.uint8).reshape(1, 1, 3), cv2.COLOR_BGR2HSV)[0, 0].astype(int)


@cache
def uv_set(task: str, seed: int, w: int = 640, h: int = 360) -> tuple[np.ndarray, ...]:
    sc = generate_scene(task, seed, w, h, glow_range=HDR_GLOW_RANGE)
    rng = np.random.default_rng(seed)
    return tuple(
        render(sc, white=0.0, uv=1.0, ambient=0.02, exposure=e, gain=1.0, noise=2.0, rng=rng) for e in EXPOSURES
    )


# --------------------------------------------------------------------------- semantics


def test_first_is_the_first_image_as_is():
    imgs = list(uv_set("mixed", 0))
    assert fuse(imgs, EXPOSURES, "first") is imgs[0]


@pytest.mark.parametrize("method", ["first", "best", "mertens"])
def test_every_method_gives_a_bgr_uint8_image_of_the_input_size(method):
    imgs = list(uv_set("towel", 1))
    out = fuse(imgs, EXPOSURES, method)
    assert out.dtype == np.uint8 and out.shape == imgs[0].shape


def test_best_keeps_every_unclipped_pixel_of_the_reference_exposure():
    """The first exposure is the longest here: where it is not clipped,
    nothing better exists, and thresholds tuned on it must see it unchanged."""
    imgs = list(uv_set("mixed", 2))
    out = fuse(imgs, EXPOSURES, "best")
    ok = (imgs[0] < SATURATED_AT).all(axis=2)
    assert ok.mean() > 0.95 and not ok.all()  # the HDR scene does clip, a little
    assert np.array_equal(out[ok], imgs[0][ok])


def test_best_recovers_clipped_glow_on_the_reference_scale_with_its_hue():
    """Strong blue paint clips at the long exposure: per-channel clipping
    bends its hue and washes out saturation; the fused pixel must have the
    real glow's hue and saturation, and V at the top of the range."""
    glow = np.array([0.95, 0.20, 0.22]) * 235.0 * 5.0  # 5x nominal blue paint
    radiance = np.tile(glow, (8, 8, 1))
    imgs = exposure_set(radiance)
    truth = hsv(np.rint(glow * 0.2))  # the unclipped 0.2 exposure
    clipped = hsv(imgs[0][0, 0])
    assert clipped[1] < 80  # the long exposure alone fails a S >= 80 floor
    fused = fuse(imgs, EXPOSURES, "best")
    got = hsv(fused[0, 0])
    assert abs(got[0] - truth[0]) <= 1
    assert abs(got[1] - truth[1]) <= 3
    assert got[2] == 255


def test_best_scales_to_the_first_exposure_whatever_the_order():
    """Reference is the first exposure; pixels dim in it take a longer one
    (better signal to noise), scaled down to the reference scale."""
    radiance = np.full((16, 16, 3), (60.0, 30.0, 20.0))
    exps = [0.5, 1.0, 0.25]
    imgs = exposure_set(radiance, exps)
    out = fuse(imgs, exps, "best")
    # at the reference scale (0.5) the pixel is 30, 15, 10
    assert np.abs(out.astype(int) - (30, 15, 10)).max() <= 1
    # and with noise, the longer exposure's better SNR shows
    noisy = exposure_set(radiance, exps, noise=4.0, seed=3)
    fused = fuse(noisy, exps, "best").astype(float)
    assert fused[..., 0].std() < noisy[0][..., 0].astype(float).std() * 0.75


def test_best_where_every_exposure_clips_takes_the_shortest():
    radiance = np.full((4, 4, 3), (9000.0, 2000.0, 1000.0))
    imgs = exposure_set(radiance)
    assert all((i >= SATURATED_AT).any(axis=2).all() for i in imgs)
    out = fuse(imgs, EXPOSURES, "best")
    assert (out.max(axis=2) == 255).all()


def test_a_fuser_reuses_its_buffers_and_follows_size_changes():
    f = Fuser("best")
    a = list(uv_set("cables", 0))
    b = [cv2.resize(x, (320, 180), interpolation=cv2.INTER_NEAREST) for x in a]
    ra = f.fuse(a, EXPOSURES).copy()
    rb = f.fuse(b, EXPOSURES)
    assert rb.shape == (180, 320, 3)
    assert np.array_equal(f.fuse(a, EXPOSURES), ra)
    assert np.array_equal(f.fuse(a, EXPOSURES), fuse(a, EXPOSURES, "best"))


def test_mertens_uses_the_original_codes_weights():
    f = Fuser("mertens")
    f.fuse(list(uv_set("towel", 0)), EXPOSURES)
    m = f._mertens
    assert m is not None
    assert (m.getContrastWeight(), m.getSaturationWeight(), m.getExposureWeight()) == pytest.approx((0.1, 1.0, 2.0))
    assert MERTENS_WEIGHTS == {"contrast_weight": 0.1, "saturation_weight": 1.0, "exposure_weight": 2.0}


def test_mertens_output_is_scaled_and_clipped_not_wrapped():
    imgs = list(uv_set("needles", 0))
    raw = cv2.createMergeMertens(0.1, 1.0, 2.0).process(imgs)
    expected = np.clip(np.rint(raw * 255.0), 0, 255).astype(np.uint8)
    got = fuse(imgs, EXPOSURES, "mertens")
    assert np.abs(got.astype(int) - expected.astype(int)).max() <= 1


# --------------------------------------------------------------------------- errors


def test_bad_sets_are_rejected_with_a_clear_message():
    img = np.zeros((8, 8, 3), np.uint8)
    with pytest.raises(ValueError, match="2 images but 1 exposures"):
        fuse([img, img], [1.0], "best")
    with pytest.raises(ValueError, match=r"images\[1\] is 4x8, images\[0\] is 8x8"):
        fuse([img, np.zeros((8, 4, 3), np.uint8)], [1.0, 0.5], "best")
    with pytest.raises(ValueError, match=r"images\[1\] must be BGR uint8"):
        fuse([img, img.astype(np.uint16)], [1.0, 0.5], "mertens")
    with pytest.raises(ValueError, match=r"images\[0\] must be BGR uint8"):
        fuse([np.zeros((8, 8), np.uint8)], [1.0], "first")
    with pytest.raises(ValueError, match="no images"):
        fuse([], [], "best")
    with pytest.raises(ValueError, match=r"exposures\[1\] must be a finite number > 0"):
        fuse([img, img], [1.0, 0.0], "best")
    with pytest.raises(ValueError, match="unknown HDR method 'hdr'"):
        fuse([img], [1.0], "hdr")


# --------------------------------------------------------------------------- label quality


@pytest.mark.parametrize("task", TASKS)
def test_fused_masks_are_about_as_good_as_the_best_single_exposure(task):
    """On wide-glow scenes (weak paint on dark materials needs the long
    exposure, strong paint clips it), ``best`` fusion labels within a little
    of the best single exposure of each scene, at 1280x720, without knowing
    which one that is: parts brighter than 255 on the reference scale are
    cut on their true glow (``Fuser.over``), not on a profile flattened at 255.
    At the rig's own 640x360, which its rules were calibrated for."""
    rig = load_rig()
    r = hdr_comparison(
        rig.labels, leak=rig.labels.leak_for("cam0"), tasks=[task], seeds=range(2), width=640, height=360
    )
    for scene in r["scenes"]:
        assert scene["fused"]["best"] >= max(scene["single"]) - 0.025, scene
        assert scene["fused"]["best"] >= scene["single"][0] - 0.015, (
            scene
        )  # about as good as the long one where it serves


def test_fusion_beats_single_exposures_over_many_scenes():
    """Over more (smaller) scenes, ``best`` beats every fixed exposure on
    average, and the long exposure alone by far. Mertens blends on image
    pyramids, on no exposure's scale: the local cut copes with the scale,
    but the blend softens a clipped part's profile, so it is only required
    to beat the long exposure alone."""
    rig = load_rig()
    r = hdr_comparison(rig.labels, leak=rig.labels.leak_for("cam0"), seeds=range(3), width=640, height=360)
    assert r["best_mean"] > max(r["single_mean"])  # no one exposure suits these scenes
    assert r["best_mean"] > r["single_mean"][0] + 0.05
    assert r["mertens_mean"] > r["single_mean"][0] + 0.02
